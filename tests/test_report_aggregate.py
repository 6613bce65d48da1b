"""The across-task statistics (issue 27) against hand-computed values, the periodicity measure
on synthetic sequences, Fig. D4's actuator rule, and the aggregate table's verdicts and its
honesty about missing tasks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from analysis import aggregate, stats
from analysis.across import select
from analysis.load import load_results
from analysis.periodicity import d4_actuators, periodicity_of_runs
from analysis.synthetic import write_run
from analysis.tables import Options, run_finals

# ----------------------------------------------------------------------------- P(X > Y)


def test_probability_of_improvement_with_ties_by_hand():
    x, y = np.array([1.0, 2.0, 3.0]), np.array([2.0, 2.0, 0.0])
    # 9 pairs: x wins (1,0) (2,0) (3,2) (3,2) (3,0) = 5, ties (2,2) (2,2) = 2, so (5 + 1) / 9
    assert stats.probability_of_improvement(x, y) == pytest.approx(6 / 9)
    # lower is better: x < y in (1,2) (1,2) = 2, the same 2 ties: (2 + 1) / 9
    assert stats.probability_of_improvement(x, y, lower_is_better=True) == pytest.approx(3 / 9)
    # the two directions with the ties counted once each add to one
    assert stats.probability_of_improvement(y, x) == pytest.approx(1 - 6 / 9)
    # one P per leading index: a batch of replicates at once
    batch = stats.probability_of_improvement(np.stack([x, y]), np.stack([y, x]))
    np.testing.assert_allclose(batch, [6 / 9, 3 / 9])


def test_average_probability_over_tasks_and_its_stratified_bootstrap():
    a = (np.array([1.0, 2.0, 3.0]), np.array([2.0, 2.0, 0.0]))  # P = 2/3
    b = (np.array([5.0]), np.array([1.0, 5.0]))  # P = (1 + 1/2) / 2 = 3/4
    p, lo, hi = stats.bootstrap_probability_of_improvement([a, b], reps=400, seed=7)
    assert p == pytest.approx((2 / 3 + 3 / 4) / 2)
    # the replicates, written out: per task, x's then y's indices, one generator
    rng = np.random.default_rng(7)
    per_task = []
    for x, y in (a, b):
        xs = x[rng.integers(0, x.size, size=(400, x.size))]
        ys = y[rng.integers(0, y.size, size=(400, y.size))]
        wins = (xs[:, :, None] > ys[:, None, :]).mean(axis=(1, 2))
        ties = (xs[:, :, None] == ys[:, None, :]).mean(axis=(1, 2))
        per_task.append(wins + 0.5 * ties)
    want = np.quantile(np.mean(per_task, axis=0), [0.025, 0.975])
    assert (lo, hi) == pytest.approx(tuple(want))
    # a task where one side has nothing is left out; none at all is NaN, never 0.5
    assert stats.bootstrap_probability_of_improvement([a, (np.array([1.0]), np.array([]))],
                                                      reps=50)[0] == pytest.approx(2 / 3)
    assert all(math.isnan(v) for v in stats.bootstrap_probability_of_improvement([]))


# ----------------------------------------------------------------------------- IQM, strata


def test_iqm_over_two_strata_by_hand_and_its_bootstrap():
    task_a, task_b = np.array([0.0, 1.0, 2.0, 3.0]), np.array([10.0, 11.0, 12.0, 13.0])
    # 8 pooled values: cut 2 from each end, the mean of 2, 3, 10, 11
    assert stats.iqm(np.concatenate([task_a, task_b])) == pytest.approx(6.5)
    lo, hi = stats.stratified_bootstrap_ci([task_a, task_b], stats.iqm, reps=300, seed=3)
    rng = np.random.default_rng(3)
    sample = np.concatenate([task_a[rng.integers(0, 4, size=(300, 4))],
                             task_b[rng.integers(0, 4, size=(300, 4))]], axis=1)
    theta = np.sort(sample, axis=1)[:, 2:6].mean(axis=1)  # IQM of 8 by hand
    assert (lo, hi) == pytest.approx(tuple(np.quantile(theta, [0.025, 0.975])))
    # strata are kept: every replicate holds 4 values of each task, so its middle 50% is
    # always 2 of task A's and 2 of task B's, and the IQM stays within [5, 8]
    assert 5.0 <= lo <= hi <= 8.0


def test_normalization_by_the_reference_mean():
    np.testing.assert_allclose(stats.normalize_by_reference([2.0, 4.0], [1.0, 3.0]), [1, 2])
    assert np.isnan(stats.normalize_by_reference([2.0], [-1.0, 0.5])).all()  # mean ≤ 0
    assert np.isnan(stats.normalize_by_reference([2.0], [])).all()


# ----------------------------------------------------------------------------- periodicity


def test_a_sine_scores_high_and_white_noise_low():
    t = np.arange(1000)
    for period in (12.5, 20.0, 33.3, 95.24, 7.1):  # dividing T or not: ≥ 0.85 either way
        assert stats.spectral_peak_share(np.sin(2 * np.pi * t / period + 0.4)) > 0.85
    rng = np.random.default_rng(0)
    noise = [stats.spectral_peak_share(rng.normal(size=1000)) for _ in range(20)]
    assert max(noise) < 0.05
    square = stats.spectral_peak_share(np.sign(np.sin(2 * np.pi * t / 40 + 0.1)))
    assert square == pytest.approx(8 / np.pi ** 2, abs=0.02)  # its fundamental's share
    assert math.isnan(stats.spectral_peak_share(np.full(500, 0.3)))  # no power at all
    # a constant offset changes nothing (the mean is removed)
    assert stats.spectral_peak_share(np.sin(t / 5.0) + 7) == pytest.approx(
        stats.spectral_peak_share(np.sin(t / 5.0)))


def test_run_score_averages_actuators_and_long_enough_episodes():
    t = np.arange(400)[:, None]
    rng = np.random.default_rng(1)
    periodic = np.hstack([np.sin(t / 4.0), np.cos(t / 9.0), np.full((400, 1), 0.5)])
    noisy = rng.normal(size=(400, 3))
    short = np.sin(np.arange(30)[:, None] / 3.0) * np.ones((1, 3))
    shares = stats.actuator_periodicity(periodic)
    assert shares[:2].min() > 0.85 and math.isnan(shares[2])  # the constant one left out
    assert np.isnan(stats.actuator_periodicity(short)).all()  # < 64 steps
    score = stats.periodicity_score([periodic, noisy, short])
    assert score == pytest.approx((np.nanmean(shares)
                                   + stats.actuator_periodicity(noisy).mean()) / 2)
    assert math.isnan(stats.periodicity_score([short]))


def test_d4_actuators_differ_most_between_methods():
    cprl = np.array([0.9, 0.5, 0.1, 0.3, np.nan])
    sac = np.array([0.1, 0.5, 0.2, 0.3, np.nan])
    # spreads 0.8, 0, 0.1, 0, none: actuators 0 and 2, then the tie 1 vs 3 goes to the
    # higher mean share (0.5 > 0.3); an actuator constant everywhere comes last
    assert d4_actuators([cprl, sac]) == [0, 1, 2]
    assert d4_actuators([cprl, sac], k=5) == [0, 1, 2, 3, 4]
    assert d4_actuators([cprl]) == [0, 1, 3]  # one method: the most periodic ones


# ----------------------------------------------------------------------------- the table


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Two tasks of one protocol in two sweeps; SB3 SAC only on Hopper-v5."""
    root = tmp_path_factory.mktemp("agg")
    kw = {"steps": 20_000, "episode_len": 128, "episodes": 2}
    for seed in (0, 1, 2):
        for algo in ("cprl", "sac", "sb3_sac"):
            write_run(root / "a" / f"{algo}_h_s{seed}", algo, "Hopper-v5", seed, **kw)
        for algo in ("cprl", "sac"):
            write_run(root / "b" / f"{algo}_c_s{seed}", algo, "HalfCheetah-v5", seed, **kw)
    results = load_results(root)
    finals = run_finals(results, Options())
    periodicity = periodicity_of_runs(results)
    finals["periodicity"] = [periodicity[i].score for i in finals["run_id"]]
    across = select(results, finals)
    return across, aggregate.aggregate_table(across, reps=300, seed=0)


def test_aggregate_verdicts_follow_the_interval(tiny):
    across, table = tiny
    claims = table[table["section"] == "claims"].set_index("claim")
    # synthetic CPRL is ahead of SAC on every run of both tasks: P = 1, interval [1, 1]
    row = claims.loc["CPRL's return ≥ SAC's across 2 of the six tasks"]
    assert (row["value"], row["ci_low"], row["ci_high"]) == (1.0, 1.0, 1.0)
    assert row["verdict"] == "holds" and row["n_tasks"] == 2 and row["n_runs"] == 6
    assert claims.loc["CPRL's CoT < SAC's across 2 of the six tasks", "verdict"] == "holds"
    assert claims.loc["CPRL's return is the highest across 2 of the six tasks",
                      "verdict"] == "holds"
    # recomputed: the mean over tasks of U / (n·m)
    hop = [aggregate.values(across.finals, a, "Hopper-v5", "return") for a in ("cprl", "sac")]
    assert stats.probability_of_improvement(*hop) == 1.0


def test_aggregate_says_what_is_missing(tiny):
    _, table = tiny
    norm = table[table["section"] == "normalized"]
    cprl = norm[(norm["method"] == "cprl") & norm["measure"].str.contains("return")].iloc[0]
    assert cprl["tasks"] == "Hopper-v5" and cprl["n_tasks"] == 1 and cprl["n_runs"] == 3
    assert "HalfCheetah-v5: no SB3 SAC runs" in cprl["missing"]
    assert "Humanoid-v5: no runs" in cprl["missing"]  # a paper task with no runs yet
    claims = table[table["section"] == "claims"]
    assert not claims["claim"].str.contains("across the six tasks").any()  # 2 are in
    assert "Walker2d-v5: no runs yet" in claims.iloc[0]["missing"]
    note = aggregate.aggregate_note(tiny[0], 300, 0)
    assert "no runs yet: Walker2d-v5, Swimmer-v5, Ant-v5, Humanoid-v5" in note
