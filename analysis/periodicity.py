"""How periodic each run's actions are, from its stored evaluation episodes
(`trajectories.npz`, `ep{i}_actions`): the measure behind "CPRL's actions are the most
periodic" (analysis/aggregate.py) and the rule that picks Fig. D4's actuators (figures.py).

The measure (fixed before any action data was looked at; formula in
`stats.spectral_peak_share`): per actuator, the share of its spectral power (mean removed) in
its strongest frequency, to one frequency bin either side; a run's score is the mean over its
stored episodes of ≥ `stats.PERIODICITY_MIN_STEPS` steps of the mean over actuators (constant
actuators, which have no spectrum, left out). 1 is a pure sine, about 0.02 white noise over
1000 steps.

Fig. D4's actuators ("chosen to show qualitatively different behaviours", the paper's
caption): the `D4_ACTUATORS` actuators whose periodicity differs most between the methods
drawn, spread_j = max_m p̄_mj − min_m p̄_mj, with p̄_mj actuator j's share averaged over
method m's runs and their stored episodes; ties (and a single method, where every spread is
0) go to the higher mean share over the methods, then the lower index.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from analysis import stats
from analysis.load import LoadError, Results, Run, load_episodes

D4_ACTUATORS = 3


@dataclass
class RunPeriodicity:
    score: float  # stats.periodicity_score over the stored episodes
    per_actuator: np.ndarray  # (act_dim,) each actuator's share, averaged over the episodes
    episodes: int  # stored episodes long enough to count
    problem: str = ""  # why there is no score ("" when there is one)


def run_periodicity(run: Run) -> RunPeriodicity:
    """The periodicity of one run's stored evaluation episodes."""
    if run.trajectories is None:
        return RunPeriodicity(float("nan"), np.array([]), 0, "no trajectories.npz")
    try:
        episodes = [actions for actions, _ in load_episodes(run.trajectories)]
    except LoadError as err:
        return RunPeriodicity(float("nan"), np.array([]), 0, str(err))
    shares = [stats.actuator_periodicity(a) for a in episodes]
    shares = [s for s in shares if np.isfinite(s).any()]
    if not shares:
        return RunPeriodicity(float("nan"), np.array([]), 0,
                              f"no stored episode of ≥ {stats.PERIODICITY_MIN_STEPS} steps "
                              "with a moving actuator")
    per_actuator = (_nanmean(np.vstack(shares)) if len({len(s) for s in shares}) == 1
                    else np.array([]))
    return RunPeriodicity(stats.periodicity_score(episodes), per_actuator, len(shares))


def periodicity_of_runs(results: Results) -> dict[str, RunPeriodicity]:
    """run_id -> its periodicity, for every run of `results`."""
    return {r.run_id: run_periodicity(r) for r in results.runs}


def method_profile(values: list[RunPeriodicity]) -> np.ndarray | None:
    """p̄_m: the per-actuator shares of one method's runs, averaged over them (None when no
    run has them, or the runs disagree on the action dimension)."""
    rows = [v.per_actuator for v in values if v.per_actuator.size]
    if not rows or len({r.size for r in rows}) != 1:
        return None
    return _nanmean(np.vstack(rows))


def d4_actuators(profiles: list[np.ndarray], k: int = D4_ACTUATORS) -> list[int]:
    """Fig. D4's actuators: the k with the largest spread of periodicity between the
    methods' profiles (see the module docstring), sorted by index."""
    matrix = np.vstack(profiles)  # (methods, act_dim)
    with warnings.catch_warnings():  # an actuator constant in every method: all NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        spread = np.nanmax(matrix, axis=0) - np.nanmin(matrix, axis=0)
    spread = np.nan_to_num(spread, nan=-1.0)
    mean = np.nan_to_num(_nanmean(matrix), nan=-1.0)
    order = sorted(range(matrix.shape[1]), key=lambda j: (-spread[j], -mean[j], j))
    return sorted(order[:k])


def _nanmean(matrix: np.ndarray) -> np.ndarray:
    """Column means over the finite entries (NaN for a column without any)."""
    finite = np.isfinite(matrix)
    count = finite.sum(axis=0)
    total = np.where(finite, matrix, 0.0).sum(axis=0)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)
