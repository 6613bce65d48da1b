"""The report's aggregation maths against small hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from analysis import stats
from analysis.tables import Options, bz2_table, iqm_table, mean_se_text, return_table

# ----------------------------------------------------------------------------- final window


def test_final_window_long_run_uses_last_300k():
    steps = np.arange(10_000, 1_000_001, 10_000)
    values = steps / 1000.0  # 10 .. 1000
    score, n, fell_back = stats.final_score(steps, values, 1_000_000)
    # evaluations at 710K..1M: 30 of them, mean of 710, 720, ..., 1000 = 855
    assert n == 30
    assert score == pytest.approx(855.0)
    assert not fell_back


def test_final_window_configurable():
    steps = np.arange(10_000, 1_000_001, 10_000)
    score, n, _ = stats.final_score(steps, steps / 1000.0, 1_000_000, window=100_000)
    assert n == 10
    assert score == pytest.approx(np.mean(np.arange(910, 1001, 10)))


def test_short_run_falls_back_to_last_ten_percent():
    steps = np.arange(10_000, 100_001, 10_000)  # a 100K run: 300K window does not fit
    values = np.arange(1.0, 11.0)
    assert stats.final_window(100_000) == pytest.approx(10_000)
    score, n, _ = stats.final_score(steps, values, 100_000)
    assert (score, n) == (10.0, 1)  # only the eval at 100K lies in (90K, 100K]
    # a 400-step run evaluated at 200 and 400: window (360, 400]
    assert stats.final_score([200, 400], [-1500.0, -1200.0], 400)[:2] == (-1200.0, 1)
    # a run exactly as long as the window also falls back: (270K, 300K]
    steps = np.arange(10_000, 300_001, 10_000)
    score, n, _ = stats.final_score(steps, steps.astype(float), 300_000)
    assert n == 3 and score == pytest.approx(290_000.0)


def test_half_open_window_excludes_its_left_edge():
    mask = stats.final_window_mask([700_000, 710_000, 1_000_000], 1_000_000)
    assert mask.tolist() == [False, True, True]


def test_window_of_a_run_in_progress_ends_at_its_last_eval():
    steps = np.arange(10_000, 500_001, 10_000)  # a 1M run, now at 500K
    score, n, fell_back = stats.final_score(steps, steps / 1000.0, 1_000_000, end=500_000)
    assert (n, fell_back) == (30, False)  # (200K, 500K]
    assert score == pytest.approx(np.mean(np.arange(210, 501, 10)))


def test_no_eval_in_window_uses_last_eval_and_says_so():
    score, n, fell_back = stats.final_score([300, 600, 900], [1.0, 2.0, 3.0], 1000)
    assert (score, n, fell_back) == (3.0, 1, True)


def test_final_score_skips_undefined_values_and_never_invents_one():
    steps = [80, 90, 100]
    assert stats.final_score(steps, [1.0, np.nan, 5.0], 100, window=30)[:2] == (3.0, 2)
    score, n, _ = stats.final_score(steps, [np.nan, np.nan, np.nan], 100, window=30)
    assert math.isnan(score) and n == 0
    assert math.isnan(stats.final_score([], [], 100)[0])


# ----------------------------------------------------------------------------- mean ± SE


def test_mean_se_by_hand():
    mean, se, n = stats.mean_se([1.0, 2.0, 3.0, 4.0])
    # s^2 = (2.25 + 0.25 + 0.25 + 2.25) / 3 = 5/3; SE = sqrt(5/3) / 2
    assert (mean, n) == (2.5, 4)
    assert se == pytest.approx(math.sqrt(5 / 3) / 2)
    mean, se, n = stats.mean_se([1.0, np.nan, 3.0])
    assert (mean, n) == (2.0, 2) and se == pytest.approx(1.0)


def test_mean_se_single_and_empty():
    mean, se, n = stats.mean_se([5.0])
    assert (mean, n) == (5.0, 1) and math.isnan(se)
    mean, se, n = stats.mean_se([])
    assert n == 0 and math.isnan(mean) and math.isnan(se)


def test_mean_se_text():
    assert mean_se_text(5964.2, 265.7, 5) == "5964 ± 266 (n=5)"
    assert mean_se_text(5964.2, math.nan, 1) == "5964 (n=1)"
    assert mean_se_text(1.0234, 0.0012, 3) == "1.023 ± 0.001 (n=3)"  # SE not shown as 0


# ----------------------------------------------------------------------------- bold rule


def test_bold_rule_by_hand():
    # uppers 11, 10, 6; lowers 9, 8, 4
    assert stats.bold_mask([10, 9, 5], [1, 1, 1]).tolist() == [True, True, False]
    # equality counts: upper of the second (9) >= lower of the first (9)
    assert stats.bold_mask([10, 8], [1, 1]).tolist() == [True, True]
    assert stats.bold_mask([10, 7.9], [1, 1]).tolist() == [True, False]


def test_bold_rule_missing_cells_and_single_seed():
    # a NaN mean is never bold and is no rival
    assert stats.bold_mask([np.nan, 3, 1], [0, 0.5, 0.5]).tolist() == [False, True, False]
    # an undefined SE counts as 0: upper 10 >= 9.1, but 9.9 < 10
    assert stats.bold_mask([10, 9.5], [np.nan, 0.4]).tolist() == [True, False]
    assert stats.bold_mask([4.0], [np.nan]).tolist() == [True]  # alone in its column


def test_paper_table_d2_walker_column():
    # Table D2, Walker2d: CPRL 5964±266, LZSAC 4930±207, RPC 5512±48, VIB 5278±85
    bold = stats.bold_mask([5964, 4930, 5512, 5278], [266, 207, 48, 85])
    assert bold.tolist() == [True, False, False, False]
    # Ant: CPRL 6164±136 and VIB 5953±219 overlap -> both bold; RPC 5431+497 = 5928 falls
    # short of CPRL's lower bound 6028
    bold = stats.bold_mask([6164, 4280, 5431, 5953], [136, 167, 497, 219])
    assert bold.tolist() == [True, False, False, True]


# ----------------------------------------------------------------------------- IQM, bootstrap


def test_iqm_by_hand():
    assert stats.iqm([1, 2, 3, 4, 100]) == pytest.approx(3.0)  # cut one each end
    assert stats.iqm([8, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)  # middle 3,4,5,6
    assert stats.iqm([1, 2, 9]) == pytest.approx(4.0)  # n <= 3: the mean


def test_bootstrap_constant_sample_has_a_point_interval():
    assert stats.stratified_bootstrap_ci([[7.0, 7.0, 7.0]], reps=200) == (7.0, 7.0)


def test_bootstrap_two_point_mean():
    # the mean of 2 draws from {0, 1} is 0, 0.5 or 1 with p = 1/4, 1/2, 1/4:
    # its 2.5% and 97.5% quantiles are 0 and 1
    lo, hi = stats.stratified_bootstrap_ci([[0.0, 1.0]], np.mean, reps=4000, seed=1)
    assert (lo, hi) == (0.0, 1.0)


def test_bootstrap_is_stratified():
    # every replicate draws 3 values from each stratum, so the pooled mean is always 5;
    # an unstratified bootstrap of the same six values would vary
    lo, hi = stats.stratified_bootstrap_ci([[0.0, 0.0, 0.0], [10.0, 10.0, 10.0]], np.mean,
                                           reps=500)
    assert lo == pytest.approx(5.0) and hi == pytest.approx(5.0)


def test_bootstrap_fixed_seed_is_reproducible():
    x = [3.1, 4.7, 2.2, 5.9, 4.4]
    a = stats.stratified_bootstrap_ci([x], reps=2000, seed=3)
    b = stats.stratified_bootstrap_ci([x], reps=2000, seed=3)
    assert a == b
    lo, hi = a
    assert min(x) <= lo <= stats.iqm(x) <= hi <= max(x)
    # an independent loop over the same generator stream gives the same interval
    rng = np.random.default_rng(3)
    idx = rng.integers(0, 5, size=(2000, 5))
    theta = [stats.iqm(np.asarray(x)[row]) for row in idx]
    assert (lo, hi) == pytest.approx(tuple(np.quantile(theta, [0.025, 0.975])))


# ----------------------------------------------------------------------------- normalization


def test_normalize_by_largest_method():
    norm, se = stats.normalize_by_max([100.0, 50.0, 80.0, np.nan], [10.0, 5.0, 8.0, np.nan])
    assert norm[:3].tolist() == pytest.approx([1.0, 0.5, 0.8])
    assert se[:3].tolist() == pytest.approx([0.1, 0.05, 0.08])
    assert math.isnan(norm[3])
    norm, _ = stats.normalize_by_max([np.nan, np.nan])
    assert np.isnan(norm).all()


def test_curve_mean_se():
    frame = pd.DataFrame({"run_id": ["a", "a", "b", "b", "c"],
                          "step": [1, 2, 1, 2, 1], "v": [1.0, 2.0, 3.0, 4.0, 5.0]})
    curve = stats.curve_mean_se(frame, "v")
    assert curve["mean"].tolist() == [3.0, 3.0]
    assert curve["n"].tolist() == [3, 2]
    assert curve["se"].tolist() == pytest.approx([2 / math.sqrt(3), 1.0])


# ----------------------------------------------------------------------------- tables


def _finals(rows):
    frame = pd.DataFrame(rows, columns=["algo", "env", "seed", "final_return", "bz2"])
    frame["sweep"], frame["grid"], frame["status"], frame["used"] = "main", "", "complete", True
    frame["run_id"] = [f"{a}_{e}_{s}" for a, e, s in zip(frame.algo, frame.env, frame.seed,
                                                          strict=True)]
    frame["bz2_action"] = frame["bz2"] / 2
    frame["cot"] = np.nan
    return frame


def test_return_table_cells_bold_and_seed_counts():
    finals = _finals([
        ("cprl", "Hopper-v5", 0, 10.0, 100.0), ("cprl", "Hopper-v5", 1, 12.0, 120.0),
        ("sac", "Hopper-v5", 0, 5.0, 200.0), ("sac", "Hopper-v5", 1, 7.0, 240.0),
        ("sac", "Ant-v5", 0, 3.0, 50.0),
    ])
    kind = return_table(finals, Options())
    (table,) = kind.sections
    assert table.columns == ["Hopper-v5", "Ant-v5"]  # paper order
    assert [table.row_label(i) for i in range(2)] == ["CPRL", "SAC"]
    hop_cprl, hop_sac = table.cells[(0, "Hopper-v5")], table.cells[(1, "Hopper-v5")]
    assert hop_cprl.text == "11.0 ± 1.0 (n=2)" and hop_cprl.bold
    assert hop_sac.text == "6.00 ± 1.00 (n=2)" and not hop_sac.bold
    assert table.cells[(0, "Ant-v5")].text == "—"  # no CPRL run on Ant: nothing invented
    assert table.cells[(1, "Ant-v5")].text == "3.00 (n=1)"
    assert any("CPRL × Ant-v5" in n for n in table.notes)


def test_unused_runs_stay_out_and_bz2_is_normalized_per_task():
    finals = _finals([
        ("cprl", "Hopper-v5", 0, 10.0, 100.0), ("cprl", "Hopper-v5", 1, 12.0, 140.0),
        ("sac", "Hopper-v5", 0, 5.0, 200.0), ("sac", "Hopper-v5", 1, 7.0, 240.0),
        ("sac", "Hopper-v5", 2, 1e9, 1e9),
    ])
    finals.loc[finals["seed"] == 2, "used"] = False  # in progress
    (table,) = bz2_table(finals, Options()).sections
    # means 120 and 220 -> 120/220 and 1; SEs 20/220 and 20/220
    assert table.cells[(0, "Hopper-v5")].text == "0.545 ± 0.091 (n=2)"
    assert table.cells[(1, "Hopper-v5")].text == "1.000 ± 0.091 (n=2)"
    (actions,) = bz2_table(finals, Options(), actions_only=True).sections
    assert actions.long["normalized"].tolist() == pytest.approx([120 / 220, 1.0])


def test_iqm_table_interval():
    finals = _finals([("cprl", "Hopper-v5", s, v, 1.0) for s, v in enumerate([1, 2, 3, 4, 100])]
                     + [("sac", "Hopper-v5", 0, 5.0, 1.0)])
    (table,) = iqm_table(finals, Options(bootstrap_reps=2000, bootstrap_seed=0)).sections
    row = table.long.set_index("algo")
    assert row.loc["cprl", "iqm"] == pytest.approx(3.0)
    lo, hi = stats.stratified_bootstrap_ci([[1, 2, 3, 4, 100]], reps=2000, seed=0)
    assert (row.loc["cprl", "ci_low"], row.loc["cprl", "ci_high"]) == (lo, hi)
    assert math.isnan(row.loc["sac", "ci_low"])  # one seed: no interval
    assert table.cells[(1, "Hopper-v5")].text == "5.00 (n=1)"
