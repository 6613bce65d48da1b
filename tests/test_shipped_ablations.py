"""The ablations shipped in `results/repro_ablations/` (issue 18) rebuild as committed: every
shipped trial passes the sweep check and has provenance, `cprl-report` keeps its grid points
apart and draws Fig. D6 and D7 from them, and every claims row of those figures has the verdict
that an independent computation from eval.csv gives.

The report is `cprl-report results/ --no-video`, built once per session (conftest.py's
`shipped_report`); its rows of this sweep are those with sweep `repro_ablations`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cprl.sweep import check, spec

pytestmark = pytest.mark.xdist_group("shipped")

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "results" / "repro_ablations"
SWEEP = spec.load(REPO / "sweeps" / "repro_ablations.yaml", cwd=REPO)
TRIALS = {t.name: t for t in SWEEP.trials()}
REFERENCE = "sb3_sac"
DEFAULT = {"I_n": -5.0, "I_m": -1.4}
REPS, SEED = 10_000, 0  # the report's defaults


def finished_trials() -> list[str]:
    return sorted(p.parent.name for p in SHIPPED.glob(".groups/*/trial.json")
                  if json.loads(p.read_text())["status"] == "finished")


def shown(t) -> dict:
    """The grid values the report names a trial by: the keys that vary among the shipped
    trials of its algo (a key the shipped runs all share is no grid key yet)."""
    points = [TRIALS[n].grid for n in finished_trials() if TRIALS[n].algo == t.algo]
    return {k: v for k, v in t.grid.items() if len({p.get(k) for p in points}) > 1}


def final_return(run: str) -> float:
    """Table D2's final score from eval.csv: at T = 100k <= 300k, the mean of the
    evaluations in the last 10% of the run."""
    evals = pd.read_csv(SHIPPED / run / "eval.csv")
    return float(evals.loc[evals["step"] > 0.9 * SWEEP.steps, "return_mean"].mean())


def finals_of(algo: str, grid: dict) -> np.ndarray:
    """The seeds' final returns of one shipped trial (an empty array when it is not shipped)."""
    for name in finished_trials():
        t = TRIALS[name]
        if t.algo == algo and {**DEFAULT, **t.grid} == {**DEFAULT, **grid}:
            return np.array([final_return(r) for r in t.run_names])
    return np.array([])


def interval(stat, groups) -> tuple[float, float]:
    """claims.bootstrap_seed_means, written out: each group's seeds resampled within it."""
    rng = np.random.default_rng(SEED)
    draws = [g[rng.integers(0, g.size, size=(REPS, g.size))].mean(axis=1) for g in groups]
    with np.errstate(divide="ignore", invalid="ignore"):
        lo, hi = np.quantile(stat(*draws), [0.025, 0.975])
    return float(lo), float(hi)


@pytest.fixture(scope="module")
def report(shipped_report):
    if not finished_trials():
        pytest.fail("results/repro_ablations ships no finished trial")
    return shipped_report


def test_shipped_trials_are_whole_have_provenance_and_pass_the_check():
    names = finished_trials()
    assert names and set(names) <= set(TRIALS)
    problems, _, _ = check.check_sweep(SHIPPED)
    for name in names:
        runs = TRIALS[name].run_names
        mine = [p for p in problems if any(f"{r}/" in p or f"{r}:" in p for r in runs)
                or name in p]
        assert mine == [], mine
        for run in runs:
            attempts = json.loads((SHIPPED / run / "provenance.json").read_text())["attempts"]
            assert attempts and all(a["recorded"] == "at run time" for a in attempts)
            assert all(len(a["code"]["git_commit"]) == 40 for a in attempts)
            assert not (SHIPPED / run / "checkpoint").exists()


def test_table_d2_keeps_every_shipped_grid_point_apart(report):
    table = pd.read_csv(report / "tables" / "table_d2_return.csv")
    table = table[table["sweep"] == "repro_ablations"].fillna({"grid": ""})
    for name in finished_trials():
        t = TRIALS[name]
        want = ",".join(f"{k}={v}" for k, v in sorted(shown(t).items()))
        cell = table[(table["algo"] == t.algo) & (table["grid"] == want)]
        assert len(cell) == 1 and cell["n"].item() == 3, (name, want)


def test_fig_d6_and_d7_are_drawn_from_the_shipped_runs(report):
    algos = {TRIALS[n].algo for n in finished_trials()}
    figures = {p.stem for p in (report / "figures").glob("*.png")}
    if {"non_infonce", "non_cp"} & algos and finals_of("cprl", DEFAULT).size:
        assert "fig_d6_ablation_repro_ablations" in figures
    cprl_points = [TRIALS[n].grid for n in finished_trials() if TRIALS[n].algo == "cprl"]
    lines = [sum(p["I_m"] == -1.4 for p in cprl_points), sum(p["I_n"] == -5.0
                                                             for p in cprl_points)]
    if max(lines) >= 2:
        assert "fig_d7_constraints_repro_ablations_cprl_Walker2d-v5" in figures


def _claims(report) -> pd.DataFrame:
    claims = pd.read_csv(report / "tables" / "claims.csv")
    return claims[claims["sweep"] == "repro_ablations"]


def test_d6_claim_rows_match_eval_csv(report):
    claims = _claims(report)
    cprl = finals_of("cprl", DEFAULT)
    for algo, label in (("non_infonce", "Non-InfoNCE"), ("non_cp", "Non-CP"), ("sac", "SAC")):
        other = finals_of(algo, {})
        rows = claims[claims["claim"] == f"CPRL's return ≥ {label}'s"]
        if not (cprl.size and other.size):
            assert rows.empty
            continue
        (row,) = rows.itertuples()
        lo, hi = interval(lambda a, b: a - b, [cprl, other])
        assert row.n_cprl == cprl.size == 3  # the default point alone, never the grid pooled
        assert row.difference == pytest.approx(cprl.mean() - other.mean())
        assert (row.ci_low, row.ci_high) == pytest.approx((lo, hi))
        assert row.verdict == ("holds" if lo > 0 else "fails" if hi < 0
                               else "cannot be told apart")


def test_d7_claim_rows_match_eval_csv(report):
    claims = _claims(report)
    base = finals_of("cprl", DEFAULT)
    expected = 0
    for key, values in (("I_n", (-1.0, -10.0)), ("I_m", (-1.0, -2.0))):
        for value in values:
            x = finals_of("cprl", {key: value})
            if not (x.size and base.size):
                continue
            expected += 1
            collapse = (key, value) == ("I_n", -1.0)
            text = f"{key} = {value:g} collapses" if collapse else f"{key} = {value:g} performs"
            (row,) = claims[claims["claim"].str.startswith(text)].itertuples()
            lo, hi = (interval(lambda a, b: a / b, [x, base]) if base.mean() > 0
                      else (math.nan, math.nan))
            assert row.difference == pytest.approx(x.mean() / base.mean())
            if not math.isfinite(lo):
                assert row.verdict == "cannot be told apart"
                continue
            assert (row.ci_low, row.ci_high) == pytest.approx((lo, hi))
            if collapse:
                want = "holds" if hi < 0.5 else "fails" if lo >= 0.5 else "cannot be told apart"
            else:
                want = ("holds" if 0.8 <= lo and hi <= 1.25 else
                        "fails" if hi < 0.8 or lo > 1.25 else "cannot be told apart")
            assert row.verdict == want, (row.claim, lo, hi)
    ratio_rows = claims[claims["measure"].str.startswith("final return, ratio")]
    assert len(ratio_rows) == expected


def test_bounds_are_checked_at_every_shipped_grid_point(report):
    claims = _claims(report)
    for name in finished_trials():
        t = TRIALS[name]
        if t.algo != "cprl":
            continue
        at = "at " + ", ".join(f"{k}={v}" for k, v in sorted(shown(t).items()))
        for bound in ("InfoNCE bound converges to I_m", "KL bound (−KL) converges to I_n"):
            assert (claims["claim"] == f"{bound} {at}").sum() == 1, (bound, at)


def test_the_shipped_sweep_and_reference_are_complete():
    assert check.main([str(SHIPPED)]) == 0
    assert finished_trials() == sorted(TRIALS)
    for seed in SWEEP.seeds:
        assert (SHIPPED / f"{REFERENCE}_Walker2d-v5_s{seed}" / "eval.csv").exists()


def last_three(run: str) -> float:
    """The reference table's measure: a run's mean return over its last three evaluations."""
    return float(pd.read_csv(SHIPPED / run / "eval.csv")["return_mean"].tail(3).mean())


def test_our_sac_against_sb3_on_walker2d_matches_eval_csv(report):
    ours = np.array([last_three(r) for r in TRIALS["sac_Walker2d-v5_s0+1+2"].run_names
                     if (SHIPPED / r / "eval.csv").exists()])
    theirs = np.array([last_three(f"{REFERENCE}_Walker2d-v5_s{s}") for s in SWEEP.seeds
                       if (SHIPPED / f"{REFERENCE}_Walker2d-v5_s{s}" / "eval.csv").exists()])
    rows = pd.read_csv(report / "tables" / "reference.csv")
    rows = rows[(rows["sweep"] == "repro_ablations") & (rows["task"] == "Walker2d-v5")
                & (rows["ours"] == "sac")]
    if not ("sac_Walker2d-v5_s0+1+2" in finished_trials() and theirs.size):
        assert rows.empty
        return
    (row,) = rows.itertuples()
    assert (row.n_ours, row.n_reference) == (ours.size, theirs.size) == (3, 3)
    assert row.ratio == pytest.approx(ours.mean() / theirs.mean())
    assert (row.ratio_ci_low, row.ratio_ci_high) == pytest.approx(
        interval(lambda a, b: a / b, [ours, theirs]))
    assert row.verdict == ("meets the target" if row.ratio >= 0.8 else "below the target")
