"""The claims table, the reference comparison, the per-step bzip2 sizes and reference runs in
the report and the sweep check, against small hand-computed cases."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from analysis import claims
from analysis.load import load_results
from analysis.synthetic import write_run
from analysis.tables import Options, bz2_table, return_table, run_finals
from cprl.sweep.check import reference_runs
from cprl.sweep.runner import discard


def _finals(rows, column="final_return"):
    frame = pd.DataFrame(rows, columns=["algo", "env", "seed", column])
    frame["sweep"], frame["grid"], frame["status"], frame["used"] = "repro", "", "complete", True
    frame["run_id"] = [f"{a}_{e}_{s}" for a, e, s in zip(frame.algo, frame.env, frame.seed,
                                                          strict=True)]
    for c in ("final_return", "cot", "bz2", "bz2_per_step"):
        if c not in frame:
            frame[c] = np.nan
    return frame


class _NoRuns:
    runs: list = []


def test_bootstrap_seed_means_resample_within_each_group():
    a, b = np.array([1.0, 2.0, 3.0]), np.array([10.0, 20.0])
    draws = claims.bootstrap_seed_means([a, b], reps=500, seed=3)
    rng = np.random.default_rng(3)  # the same draws, written out
    ia = rng.integers(0, 3, size=(500, 3))
    ib = rng.integers(0, 2, size=(500, 2))
    np.testing.assert_allclose(draws[:, 0], a[ia].mean(axis=1))
    np.testing.assert_allclose(draws[:, 1], b[ib].mean(axis=1))
    # every replicate mean lies within its own group's range: no mixing across strata
    assert draws[:, 0].min() >= 1 and draws[:, 0].max() <= 3 and draws[:, 1].min() >= 10


@pytest.mark.parametrize("cprl, sac, verdict", [
    ([10.0, 11.0, 12.0], [1.0, 2.0, 3.0], claims.HOLDS),
    ([1.0, 2.0, 3.0], [10.0, 11.0, 12.0], claims.FAILS),
    ([1.0, 5.0, 9.0], [2.0, 5.0, 8.0], claims.UNCLEAR),
])
def test_return_claim_difference_interval_and_verdict(cprl, sac, verdict):
    finals = _finals([("cprl", "Hopper-v5", i, v) for i, v in enumerate(cprl)]
                     + [("sac", "Hopper-v5", i, v) for i, v in enumerate(sac)])
    table = claims.claims_table(_NoRuns(), finals, 300_000, reps=2000, seed=0)
    (row,) = table[table["measure"] == "final return"].itertuples()
    assert row.difference == pytest.approx(np.mean(cprl) - np.mean(sac))
    draws = claims.bootstrap_seed_means([np.array(cprl), np.array(sac)], 2000, 0)
    lo, hi = np.quantile(draws[:, 0] - draws[:, 1], [0.025, 0.975])
    assert (row.ci_low, row.ci_high) == pytest.approx((lo, hi))
    assert row.verdict == verdict


def test_lowest_cot_claim_compares_with_the_best_baseline_in_every_replicate():
    finals = _finals([("cprl", "Hopper-v5", i, v) for i, v in enumerate([1.0, 1.1, 1.2])]
                     + [("sac", "Hopper-v5", i, v) for i, v in enumerate([3.0, 3.1, 3.2])]
                     + [("rpc", "Hopper-v5", i, v) for i, v in enumerate([1.5, 1.6, 1.7])]
                     + [("sb3_sac", "Hopper-v5", i, 0.1) for i in range(3)],  # a reference
                     column="cot")
    table = claims.claims_table(_NoRuns(), finals, 300_000, reps=1000, seed=1)
    (row,) = table[table["claim"] == "CPRL's CoT is the lowest"].itertuples()
    assert row.other == pytest.approx(1.6)  # rpc, not the reference's 0.1
    assert row.difference == pytest.approx(1.1 - 1.6)
    draws = claims.bootstrap_seed_means(
        [np.array([1.0, 1.1, 1.2]), np.array([1.5, 1.6, 1.7]), np.array([3.0, 3.1, 3.2])],
        1000, 1)  # baselines in sorted order: rpc, sac
    lo, hi = np.quantile(draws[:, 0] - draws[:, 1:].min(axis=1), [0.025, 0.975])
    assert (row.ci_low, row.ci_high) == pytest.approx((lo, hi))
    assert row.verdict == claims.HOLDS


def test_bzip2_claim_uses_bytes_per_step_on_terminating_tasks_only():
    rows = []
    for env in ("Hopper-v5", "HalfCheetah-v5"):
        for algo in ("cprl", "sac"):
            rows += [(algo, env, s, 0.0) for s in range(2)]
    finals = _finals(rows)
    finals["bz2"] = np.where(finals["algo"] == "cprl", 1000.0, 5000.0)
    finals["bz2_per_step"] = np.where(finals["algo"] == "cprl", 9.0, 5.0)
    table = claims.claims_table(_NoRuns(), finals, 300_000, reps=500)
    bz = table[table["claim"] == "CPRL's bzip2 size is the smallest"].set_index("task")
    # Hopper terminates: a short episode is small in total, so compare per step (CPRL worse)
    assert bz.loc["Hopper-v5", "measure"] == "bzip2 bytes per step"
    assert bz.loc["Hopper-v5", "verdict"] == claims.FAILS
    assert bz.loc["HalfCheetah-v5", "measure"] == "bzip2 bytes per episode"
    assert bz.loc["HalfCheetah-v5", "verdict"] == claims.HOLDS


def test_bound_claims_from_train_csv_final_window(tmp_path):
    for seed in range(3):
        write_run(tmp_path / "repro" / f"cprl_Hopper-v5_s{seed}", "cprl", "Hopper-v5", seed,
                  20_000)
    results = load_results(tmp_path)
    finals = run_finals(results, Options())
    table = claims.claims_table(results, finals, 300_000, reps=500)
    nce = table[table["claim"] == "InfoNCE bound converges to I_m"].iloc[0]
    expected = []
    for run in results.runs:  # final window of a 20K run: steps > 18K
        t = run.train[run.train["step"] > 18_000]
        expected.append(t["nce"].mean())
    assert nce["cprl"] == pytest.approx(np.mean(expected))
    assert nce["difference"] == pytest.approx(np.mean(expected) + 1.4)
    kl = table[table["claim"] == "KL bound (−KL) converges to I_n"].iloc[0]
    assert kl["cprl"] < 0  # drawn as −KL, as in Fig. D8


@pytest.mark.parametrize("gap, band, side", [
    (-0.0003, 0.5, "on the constraint"),  # a hair below, as the default KL bound ends
    (0.3, 0.5, "on the constraint"),
    (0.9, 0.14, "above: constraint met"),
    (-0.88, 0.14, "below: constraint broken"),  # the InfoNCE bound at I_n = -1
])
def test_a_bound_inside_the_band_is_on_its_constraint_not_broken(gap, band, side):
    assert claims.constraint_side(gap, band) == side


def test_reference_is_dashed_marked_and_left_out_of_the_bold_rule():
    finals = _finals([("cprl", "Hopper-v5", 0, 10.0), ("cprl", "Hopper-v5", 1, 12.0),
                      ("sac", "Hopper-v5", 0, 5.0), ("sac", "Hopper-v5", 1, 7.0),
                      ("sb3_sac", "Hopper-v5", 0, 100.0), ("sb3_sac", "Hopper-v5", 1, 102.0)])
    kind = return_table(finals, Options())
    (table,) = kind.sections
    labels = [table.row_label(i) for i in range(3)]
    assert labels == ["CPRL", "SAC", "SB3 SAC (reference)"]
    assert table.cells[(0, "Hopper-v5")].bold  # CPRL stays bold next to a better reference
    assert not table.cells[(2, "Hopper-v5")].bold
    assert any("reference" in n for n in kind.notes)
    from analysis.figures import _style_for

    styles = _style_for([("cprl", ""), ("sb3_sac", "")])
    assert styles[("sb3_sac", "")]["linestyle"] == "--"
    assert styles[("cprl", "")]["linestyle"] == "-"


def test_reference_table_ratio_of_last_three_evaluations(tmp_path):
    for seed in range(2):
        for algo in ("sac", "sb3_sac"):
            write_run(tmp_path / "repro" / f"{algo}_Hopper-v5_s{seed}", algo, "Hopper-v5", seed)
    results = load_results(tmp_path)
    table = claims.reference_table(results, reps=500)
    (row,) = table.itertuples()
    means = {}
    for algo in ("sac", "sb3_sac"):
        means[algo] = np.mean([r.evals["return_mean"].tail(3).mean() for r in results.runs
                               if r.algo == algo])
    assert (row.ours, row.reference) == ("sac", "sb3_sac")
    assert row.ratio == pytest.approx(means["sac"] / means["sb3_sac"])
    assert row.verdict == ("meets the target" if row.ratio >= 0.8 else "below the target")


def test_per_step_bzip2_columns_and_old_results_without_them(tmp_path):
    write_run(tmp_path / "new" / "sac_Hopper-v5_s0", "sac", "Hopper-v5", 0)
    write_run(tmp_path / "old" / "sac_Hopper-v5_s0", "sac", "Hopper-v5", 0, old_format=True)
    results = load_results(tmp_path)
    old = next(r for r in results.runs if r.sweep == "old")
    new = next(r for r in results.runs if r.sweep == "new")
    assert old.evals["bz2_bytes_per_step"].isna().all()
    assert any("per-step" in n for n in old.notes)
    assert not any("per-step" in n for n in new.notes)
    finals = run_finals(results, Options())
    row = finals[finals["sweep"] == "new"].iloc[0]
    assert row["bz2_per_step"] == pytest.approx(new.evals["bz2_bytes_per_step"].iloc[-1])
    kind = bz2_table(finals, Options(), per_step=True)
    assert [t.sweep for t in kind.sections] == ["new"]  # the old run has no per-step sizes


def test_reference_runs_are_named_by_the_check_and_kept_by_restart(tmp_path):
    sweep = tmp_path / "repro"
    ref = write_run(sweep / "sb3_sac_Hopper-v5_s0", "sb3_sac", "Hopper-v5", 0)
    config = json.loads((ref / "config.json").read_text())
    (ref / "config.json").write_text(json.dumps({**config, "reference": True}))
    trial = write_run(sweep / "sac_Hopper-v5_s0", "sac", "Hopper-v5", 0)
    assert [p.name for p, _ in reference_runs(sweep)] == ["sb3_sac_Hopper-v5_s0"]
    assert discard(sweep) == 1
    assert ref.is_dir() and not trial.exists()


# ----------------------------------------------------------------------------- a grid sweep

GRID = [(-5.0, -1.4), (-1.0, -1.4), (-10.0, -1.4), (-5.0, -1.0), (-5.0, -2.0)]  # (I_n, I_m)


def _grid_sweep(root, seeds=(0, 1, 2), points=GRID, others=("non_infonce", "non_cp", "sac")):
    """sweeps/repro_ablations.yaml's layout with synthetic files: CPRL over its I_n and I_m
    grid points, its ablations and SAC, 3 seeds each."""
    sweep = root / "repro_ablations"
    for s in seeds:
        for i_n, i_m in points:
            write_run(sweep / f"cprl_Walker2d-v5_s{s}_In{i_n}_Im{i_m}", "cprl", "Walker2d-v5",
                      s, I_n=i_n, I_m=i_m)
        for algo in others:
            write_run(sweep / f"{algo}_Walker2d-v5_s{s}", algo, "Walker2d-v5", s)
    return sweep


def _final_from_eval_csv(run_dir) -> float:
    """Table D2's final score, recomputed from eval.csv: runs this short (T <= 300k) average
    their evaluations over the last 10% of T."""
    config = json.loads((run_dir / "config.json").read_text())
    evals = pd.read_csv(run_dir / "eval.csv")
    return float(evals.loc[evals["step"] > 0.9 * config["steps"], "return_mean"].mean())


def _claims_of(root):
    results = load_results(root)
    finals = run_finals(results, Options())
    return claims.claims_table(results, finals, 300_000, reps=2000, seed=0)


def test_claims_compare_the_default_cprl_point_alone_not_the_grid_pooled(tmp_path):
    sweep = _grid_sweep(tmp_path)
    table = _claims_of(tmp_path)
    row = table[table["claim"] == "CPRL's return ≥ SAC's"].iloc[0]
    cprl = np.array([_final_from_eval_csv(sweep / f"cprl_Walker2d-v5_s{s}_In-5.0_Im-1.4")
                     for s in range(3)])
    sac = np.array([_final_from_eval_csv(sweep / f"sac_Walker2d-v5_s{s}") for s in range(3)])
    assert row.n_cprl == 3  # 3 seeds of one grid point, not the 15 runs of the grid
    assert row.cprl == pytest.approx(cprl.mean())
    assert row.difference == pytest.approx(cprl.mean() - sac.mean())
    # every comparison row (return, CoT, bzip2) uses the 3 default runs
    comparisons = table[table["measure"].isin(["final return", "CoT (J/m)",
                                               "bzip2 bytes per step"])]
    assert set(comparisons["n_cprl"]) == {3}
    assert {"CPRL's return ≥ Non-InfoNCE's", "CPRL's return ≥ Non-CP's"} <= set(table["claim"])


def _ratio_interval(x, x0, reps=2000, seed=0):
    """The bootstrap of claims.bootstrap_seed_means, written out: seeds resampled within each
    group, the ratio of the replicate means."""
    rng = np.random.default_rng(seed)
    a = x[rng.integers(0, x.size, size=(reps, x.size))].mean(axis=1)
    b = x0[rng.integers(0, x0.size, size=(reps, x0.size))].mean(axis=1)
    return np.quantile(a / b, [0.025, 0.975])


def test_constraint_claims_against_an_independent_computation_from_eval_csv(tmp_path):
    sweep = _grid_sweep(tmp_path)
    table = _claims_of(tmp_path)

    def finals(i_n, i_m):
        return np.array([_final_from_eval_csv(sweep / f"cprl_Walker2d-v5_s{s}_In{i_n}_Im{i_m}")
                         for s in range(3)])

    default = finals(-5.0, -1.4)
    expected = {"I_n = -1 collapses (return < 0.5× I_n = -5's)": (finals(-1.0, -1.4), True),
                "I_n = -10 performs like I_n = -5 (return ratio in [0.8, 1.25])":
                    (finals(-10.0, -1.4), False),
                "I_m = -1 performs like I_m = -1.4 (return ratio in [0.8, 1.25])":
                    (finals(-5.0, -1.0), False),
                "I_m = -2 performs like I_m = -1.4 (return ratio in [0.8, 1.25])":
                    (finals(-5.0, -2.0), False)}
    rows = table[table["measure"].str.startswith("final return, ratio")]
    assert set(rows["claim"]) == set(expected)
    for claim, (x, collapse) in expected.items():
        row = rows[rows["claim"] == claim].iloc[0]
        lo, hi = _ratio_interval(x, default)
        assert row.difference == pytest.approx(x.mean() / default.mean())
        assert (row.ci_low, row.ci_high) == pytest.approx((lo, hi))
        if collapse:
            want = "holds" if hi < 0.5 else "fails" if lo >= 0.5 else "cannot be told apart"
        else:
            want = ("holds" if 0.8 <= lo and hi <= 1.25 else
                    "fails" if hi < 0.8 or lo > 1.25 else "cannot be told apart")
        assert row.verdict == want
    # the synthetic I_n = -1 runs sit at a tenth of the default's level: a collapse
    assert rows[rows["claim"].str.contains("collapses")].iloc[0].verdict == "holds"


def test_constraint_alike_rule_fails_and_collapse_rule_fails_on_hand_cases():
    assert claims._ratio_verdict(0.1, 0.4, collapse=True) == claims.HOLDS
    assert claims._ratio_verdict(0.6, 0.9, collapse=True) == claims.FAILS
    assert claims._ratio_verdict(0.3, 0.7, collapse=True) == claims.UNCLEAR
    assert claims._ratio_verdict(0.85, 1.2, collapse=False) == claims.HOLDS
    assert claims._ratio_verdict(0.5, 0.7, collapse=False) == claims.FAILS
    assert claims._ratio_verdict(1.3, 1.6, collapse=False) == claims.FAILS
    assert claims._ratio_verdict(0.7, 1.1, collapse=False) == claims.UNCLEAR
    assert claims._ratio_verdict(float("nan"), 1.0, collapse=False) == claims.UNCLEAR


def test_bounds_are_checked_at_every_grid_point_against_its_own_constraint(tmp_path):
    _grid_sweep(tmp_path)
    table = _claims_of(tmp_path)
    bounds = table[table["claim"].str.contains("converges")]
    assert len(bounds) == 2 * len(GRID)
    for i_n, i_m in GRID:
        at = f"at I_m={i_m}, I_n={i_n}"
        nce = bounds[bounds["claim"] == f"InfoNCE bound converges to I_m {at}"].iloc[0]
        kl = bounds[bounds["claim"] == f"KL bound (−KL) converges to I_n {at}"].iloc[0]
        assert nce.other == i_m and kl.other == i_n
    # the default point's rows come first
    assert bounds.iloc[0].claim.endswith("at I_m=-1.4, I_n=-5.0")


def test_a_grid_without_the_default_point_gives_no_comparison_rows_and_says_so(tmp_path):
    _grid_sweep(tmp_path, points=[(-1.0, -1.4), (-10.0, -1.4)], others=("sac",))
    results = load_results(tmp_path)
    notes: list[str] = []
    table = claims.claims_table(results, run_finals(results, Options()), 300_000, reps=500,
                                notes=notes)
    assert not (table["measure"] == "final return").any()
    assert any("no grid point at SPEC's defaults" in n and "cprl on Walker2d-v5" in n
               for n in notes)


def test_a_return_row_does_not_move_when_another_baseline_joins(tmp_path):
    """Each 'CPRL's return >= X's' row is bootstrapped from CPRL's and X's seeds alone, so its
    interval is what anyone recomputes from those two groups, whichever baselines ran."""
    def row(root, others):
        _grid_sweep(root, points=[(-5.0, -1.4)], others=others)
        table = _claims_of(root)
        return table[table["claim"] == "CPRL's return ≥ Non-InfoNCE's"].iloc[0]

    alone = row(tmp_path / "a", ("non_infonce",))
    joined = row(tmp_path / "b", ("non_cp", "sac", "non_infonce"))
    assert (joined.ci_low, joined.ci_high) == pytest.approx((alone.ci_low, alone.ci_high))
    assert alone.verdict == joined.verdict
