"""benchmarks/trim_trajectories.py: what a shipped Humanoid/Ant run keeps (results/README.md)."""
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from analysis.load import load_results
from cprl import render as rd

REPO = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("trim", REPO / "benchmarks" / "trim_trajectories.py")
trim_mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(trim_mod)


def test_trim_keeps_every_action_and_the_median_episode_that_replays(tmp_path, rollout_run):
    run = rollout_run(tmp_path / "sweep" / "cprl_Hopper-v5_s0", "Hopper-v5", "cprl",
                      episodes=5)
    path = run / "trajectories.npz"
    with np.load(path) as data:
        full = {k: data[k] for k in data.files}
    returns = [float(np.sum(full[f"ep{i}_rewards"])) for i in range(5)]
    median = sorted(range(5), key=lambda i: returns[i])[2]  # the lower median of five

    before, after, keep = trim_mod.trim(run)
    assert keep == median and after < before
    with np.load(path) as data:
        trimmed = {k: data[k] for k in data.files}
    assert set(trimmed) == set(full) - {f"ep{i}_states" for i in range(5) if i != median}
    for key, value in trimmed.items():
        np.testing.assert_array_equal(value, full[key], err_msg=key)  # nothing else changes

    # The kept episode still replays bit for bit; a trimmed one says what it lacks.
    rep = rd.replay(rd.load_episode(run, median))
    assert rep.returns[-1] == pytest.approx(returns[median])
    other = (median + 1) % 5
    with pytest.raises(rd.RenderError, match=f"no ep{other}_states"):
        rd.load_episode(run, other)
    # The report still loads the run and its actions (Fig. D4, periodicity).
    [loaded] = load_results(tmp_path / "sweep").runs
    assert loaded.trajectories == path

    # Idempotent: a second trim keeps the same episode and the same arrays.
    assert trim_mod.trim(run)[2] == median
    with np.load(path) as data:
        assert {k: data[k].tobytes() for k in data.files} == {k: v.tobytes()
                                                              for k, v in trimmed.items()}
