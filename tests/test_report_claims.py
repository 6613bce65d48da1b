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
