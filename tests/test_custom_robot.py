"""examples/custom_robot: a MuJoCo robot of this repository's own (Rover-v0) trains through
`cprl-train --env examples.custom_robot:Rover-v0`, with env_kwargs, and everything a user
looks for works on it: energy and CoT filled, cprl-eval reproduces the last evaluation,
cprl-render replays (and draws) an episode, cprl-export passes its check, and
examples/run_onnx.py drives it."""

from __future__ import annotations

import csv
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cprl
from cprl import export
from cprl import render as rd
from cprl.cli import main as train_main
from cprl.evaluate import main as eval_main

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.xdist_group("custom_robot")  # one worker trains the rover, once
ENV = "examples.custom_robot:Rover-v0"
# Not the defaults (ctrl_cost_weight 0.1, 200 steps): every tool must pass them on to gym.make.
ENV_KWARGS = {"ctrl_cost_weight": 0.05, "max_episode_steps": 100}
STEPS = 2000
SETTINGS = {"learning_starts": 500, "batch_size": 64, "eval_every": 1000, "eval_episodes": 2,
            "hidden_size": 64, "log_every": 500, "checkpoint_every": 1000, "threads": 1,
            "tensorboard": False, "env_kwargs": json.dumps(ENV_KWARGS)}


@pytest.fixture(scope="module")
def rover(tmp_path_factory) -> Path:
    """cprl on Rover-v0 for 2,000 steps (1,500 updates of 2x64 networks): it learns to
    drive forward."""
    out = tmp_path_factory.mktemp("rover") / "run"
    sets = [arg for key, value in SETTINGS.items() for arg in ("--set", f"{key}={value}")]
    assert train_main(["--algo", "cprl", "--env", ENV, "--steps", str(STEPS), "--out",
                       str(out), "--quiet", *sets]) == 0
    return out


def rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


def test_energy_and_cot_are_filled(rover):
    config = json.loads((rover / "config.json").read_text())
    assert config["env"] == ENV and config["env_kwargs"] == ENV_KWARGS
    last = rows(rover / "eval.csv")[-1]
    traj = arrays(rover / "trajectories.npz")
    print(f"Rover-v0, cprl, {STEPS} steps: return {float(last['return_mean']):.1f} +- "
          f"{float(last['return_std']):.1f}, energy {traj['energy'].round(2).tolist()} J, "
          f"distance {traj['distance'].round(2).tolist()} m, CoT {float(last['cot_mean']):.3f}")
    assert int(last["step"]) == STEPS and float(last["length_mean"]) == 100
    assert np.all(traj["energy"] > 0) and np.all(traj["distance"] > 0.1)  # it drives forward
    cot = float(last["cot_mean"])
    assert math.isfinite(cot) and cot > 0
    assert cot == pytest.approx(np.mean(traj["energy"] / traj["distance"]))


def test_cprl_eval_reproduces_the_last_evaluation(rover, tmp_path):
    out = tmp_path / "eval"
    assert eval_main([str(rover), "--out", str(out)]) == 0
    with open(out / "eval.csv") as ours, open(rover / "eval.csv") as theirs:
        assert ours.read().splitlines()[-1] == theirs.read().splitlines()[-1]
    ours, theirs = arrays(out / "trajectories.npz"), arrays(rover / "trajectories.npz")
    assert set(ours) == set(theirs)
    assert all(np.array_equal(ours[k], theirs[k]) for k in theirs)


def test_policy_acts_as_the_evaluation_in_the_robots_bounds(rover):
    """Bounds of +-0.4: the float32 rounding of the mapped action is the evaluation's."""
    policy = cprl.load_policy(rover)
    assert np.allclose(policy.action_low, -0.4) and policy.env_kwargs == ENV_KWARGS
    env = policy.make_env()
    assert env.unwrapped.ctrl_cost_weight == 0.05
    env.close()
    traj = arrays(rover / "trajectories.npz")
    for i in range(2):
        assert np.array_equal(policy(traj[f"ep{i}_states"]), traj[f"ep{i}_actions"])


def test_cprl_render_replays_an_episode(rover):
    """Checked step by step against the stored observations and rewards, and the episode's
    end (neither would match unless the replay's env got the run's env_kwargs)."""
    for i in range(2):
        rep = rd.replay(rd.load_episode(rover, i))
        assert rep.length == 100 and rep.energy[-1] == pytest.approx(
            arrays(rover / "trajectories.npz")["energy"][i])


def test_cprl_render_draws_it(rover, tmp_path, needs_rendering, capsys):
    out = tmp_path / "rover.gif"
    assert rd.main([str(rover), "--out", str(out), "--width", "64", "--height", "48"]) == 0
    assert "100 frames" in capsys.readouterr().out and out.stat().st_size > 0


def test_cprl_export_and_run_onnx(rover, tmp_path, capsys):
    onnx_file = tmp_path / "rover.onnx"
    assert export.main([str(rover), "--out", str(onnx_file)]) == 0
    stdout = capsys.readouterr().out
    found = re.search(r"checked on 200 observations of the 2 stored evaluation episode\(s\) "
                      r"of .*: max \|ONNX Runtime - policy\(obs\)\| = (\S+) <= 1e-05", stdout)
    assert found, stdout
    print(f"Rover-v0 export: max |ONNX Runtime - policy(obs)| = {found[1]}")
    traj = arrays(rover / "trajectories.npz")
    result = subprocess.run([sys.executable, "examples/run_onnx.py", str(onnx_file), "--seed",
                             str(int(traj["seeds"][0]))], cwd=REPO, capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert f"on {ENV} {ENV_KWARGS}" in result.stdout
    ret = re.search(r"return (\S+), energy (\S+) J", result.stdout)
    assert float(ret[1]) == pytest.approx(traj["ep0_rewards"].sum(), rel=1e-3)
    assert float(ret[2]) == pytest.approx(traj["energy"][0], rel=1e-3)


def test_the_env_id_imports_from_the_current_folder(tmp_path):
    """A console script's sys.path holds its bin folder, not the working folder; from the
    repository root the example package is found all the same (`python -I`: no cwd on the
    path), and from elsewhere the error says why, in one line."""
    code = ("import os, sys; from cprl.envs import check_env_id, make_env; "
            "from cprl.errors import ConfigError\n"
            "try:\n    check_env_id(sys.argv[1])\nexcept ConfigError as err:\n    print(err)\n"
            f"os.chdir({str(REPO)!r}); env = make_env(sys.argv[1]); "
            "print(env.observation_space.shape, env.action_space.shape)")
    result = subprocess.run([sys.executable, "-I", "-c", code, ENV], cwd=tmp_path,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    refused, made = result.stdout.splitlines()
    assert refused.startswith("env: cannot make 'examples.custom_robot:Rover-v0': "
                              "ModuleNotFoundError") and "run from the folder" in refused
    assert made == "(9,) (3,)"
