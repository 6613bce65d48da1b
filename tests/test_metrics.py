"""Cost of Transport (Eq. D1), its summary, and the bzip2 sizes of Fig. D5, by hand."""

from __future__ import annotations

import bz2
import io
import math

import numpy as np
import pytest

from cprl.metrics import bzip2_sizes, cost_of_transport, cot_summary, episode_distance


def test_episode_distance():
    assert episode_distance(1.5, 4.0) == 2.5
    assert episode_distance(2.0, 1.0) == -1.0


@pytest.mark.parametrize(
    "energy, distance, expected",
    [
        (100.0, 2.0, 50.0),
        (3.0, 0.2, 15.0),
        (0.0, 5.0, 0.0),
        (10.0, 0.1000001, 10.0 / 0.1000001),  # just above the threshold
    ],
)
def test_cot_is_energy_over_distance(energy, distance, expected):
    assert cost_of_transport(energy, distance) == pytest.approx(expected, rel=1e-15)


@pytest.mark.parametrize("distance", [0.1, 0.05, 0.0, -0.5, -3.0, math.nan])
def test_cot_is_nan_at_or_below_min_distance(distance):
    assert math.isnan(cost_of_transport(100.0, distance))


def test_cot_min_distance_is_a_parameter():
    assert math.isnan(cost_of_transport(10.0, 0.5, min_distance=1.0))
    assert cost_of_transport(10.0, 0.05, min_distance=0.0) == pytest.approx(200.0)


def test_cot_summary_skips_non_finite_entries():
    mean, se = cot_summary([2.0, math.nan, 4.0, math.inf, 6.0, math.nan])
    # finite: 2, 4, 6 -> mean 4, sample variance (4 + 0 + 4) / 2 = 4, SE = 2 / sqrt(3)
    assert mean == pytest.approx(4.0)
    assert se == pytest.approx(2.0 / math.sqrt(3.0))


def test_cot_summary_small_cases():
    mean, se = cot_summary([math.nan, 7.5])
    assert mean == 7.5 and math.isnan(se)
    mean, se = cot_summary([math.nan, math.nan])
    assert math.isnan(mean) and math.isnan(se)
    mean, se = cot_summary([])
    assert math.isnan(mean) and math.isnan(se)
    mean, se = cot_summary([1.0, 3.0])  # variance 2, SE = sqrt(2) / sqrt(2) = 1
    assert (mean, se) == (pytest.approx(2.0), pytest.approx(1.0))


def _direct_sizes(states, actions):
    """SPEC section 4, written out: round to one decimal, np.savez to memory, bz2.compress."""
    s, a = np.round(states, 1), np.round(actions, 1)
    both, alone = io.BytesIO(), io.BytesIO()
    np.savez(both, states=s, actions=a)
    np.savez(alone, actions=a)
    return len(bz2.compress(both.getvalue())), len(bz2.compress(alone.getvalue()))


def _random_trajectory(T=500, obs=11, act=3, seed=0):
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(T, obs)).astype(np.float32)
    actions = rng.uniform(-1, 1, size=(T, act)).astype(np.float32)
    return states, actions


def test_bzip2_sizes_match_the_direct_computation():
    states, actions = _random_trajectory()
    sizes = bzip2_sizes(states, actions)
    assert sizes == _direct_sizes(states, actions)
    assert all(isinstance(n, int) for n in sizes)
    assert sizes[0] > sizes[1] > 0
    assert bzip2_sizes(states, actions) == sizes  # deterministic


def test_bzip2_sizes_round_to_one_decimal_and_keep_the_dtype():
    states, actions = _random_trajectory(seed=1)
    # Rounding first changes nothing: the function rounds itself.
    assert bzip2_sizes(np.round(states, 1), np.round(actions, 1)) == bzip2_sizes(states, actions)
    # float64 files are bigger, so the dtype passed in matters.
    as64 = bzip2_sizes(states.astype(np.float64), actions.astype(np.float64))
    assert as64 == _direct_sizes(states.astype(np.float64), actions.astype(np.float64))
    assert as64 != bzip2_sizes(states, actions)


def test_constant_trajectory_compresses_smaller():
    states, actions = _random_trajectory()
    constant_states = np.full_like(states, 0.3)
    constant_actions = np.full_like(actions, -0.7)
    random_sizes = bzip2_sizes(states, actions)
    constant_sizes = bzip2_sizes(constant_states, constant_actions)
    assert constant_sizes == _direct_sizes(constant_states, constant_actions)
    assert constant_sizes[0] < random_sizes[0]
    assert constant_sizes[1] < random_sizes[1]
