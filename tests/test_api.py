"""The Python API (cprl/api.py): `cprl.load_policy` -> `Policy`, whose `policy(obs)` is exactly
what the evaluation (and so cprl-eval) acts with; `policy.sample`; `cprl.train_run`; bad input
in one line; `import cprl` stays cheap. (The README's Python example: tests/test_readme.py.)"""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import cprl
from cprl.errors import ConfigError
from cprl.policy import PolicyError

pytestmark = pytest.mark.xdist_group("policy_runs")  # one worker builds policy_runs


def stored(run: Path) -> dict[str, np.ndarray]:
    with np.load(run / "trajectories.npz", allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


# ----------------------------------------------------------------------------- acting

@pytest.mark.parametrize("name", ["sac", "cprl", "s5"])
def test_policy_acts_exactly_as_the_evaluation(policy_runs, name):
    """policy(obs) gives, bit for bit, the float32 env actions the run's last evaluation
    stepped with (trajectories.npz), one observation at a time and as a batch; a plain loop
    over policy.make_env() replays the stored episodes exactly."""
    run = policy_runs[name]
    policy = cprl.load_policy(run)
    data = stored(run)
    env = policy.make_env()
    for i, seed in enumerate(data["seeds"]):
        states, actions = data[f"ep{i}_states"], data[f"ep{i}_actions"]
        batch = policy(states)
        assert batch.dtype == np.float32 and batch.shape == actions.shape
        assert np.array_equal(batch, actions)
        one = policy(states[0].astype(np.float64))
        assert one.shape == actions[0].shape and np.array_equal(one, actions[0])
        obs, info = env.reset(seed=int(seed))
        rewards, energy, done = [], 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            rewards.append(reward)
            energy += info["energy"]  # the training's energy meter
            done = terminated or truncated
        assert np.array_equal(rewards, data[f"ep{i}_rewards"])
        assert energy == data["energy"][i]
    env.close()


def test_policy_describes_its_run(policy_runs):
    run = policy_runs["s4"]
    policy = cprl.load_policy(run / "policy.pt")  # the file, as the folder
    config = json.loads((run / "config.json").read_text())
    assert (policy.algo, policy.env_id, policy.seed, policy.step) == ("cprl", "Hopper-v5", 4, 200)
    assert policy.config == config and config["env_kwargs"] == policy.env_kwargs == {}
    assert (policy.obs_dim, policy.act_dim) == (11, 3) and policy.run_dir == run
    assert np.array_equal(policy.action_low, -np.ones(3, np.float32))
    assert "cprl on Hopper-v5, seed 4, step 200" in repr(policy)
    assert policy.evaluation["members"] == 2  # a seed of a 2-seed run acts among 2 members


def test_policy_restores_the_callers_thread_count(policy_runs):
    policy = cprl.load_policy(policy_runs["sac"])  # evaluated with 1 thread
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        policy(np.zeros(11))
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_sample_is_stochastic_reproducible_and_in_bounds(policy_runs):
    policy = cprl.load_policy(policy_runs["cprl"])
    states = stored(policy_runs["cprl"])["ep0_states"]
    a = policy.sample(states, np.random.default_rng(3))
    assert a.dtype == np.float32 and a.shape == (len(states), 3)
    assert np.array_equal(a, policy.sample(states, np.random.default_rng(3)))
    assert np.array_equal(a, policy.sample(states, 3))
    assert not np.array_equal(a, policy.sample(states, 4))
    assert not np.array_equal(a, policy(states))
    assert np.all(np.abs(a) <= 1.0)
    assert policy.sample(states[0]).shape == (3,)


# ----------------------------------------------------------------------------- bad input

def _one_line(err) -> str:
    text = str(err.value)
    assert "\n" not in text and len(text) < 600
    return text


@pytest.mark.parametrize("obs, words", [
    (np.zeros(10), "shape (10,)"),
    (np.zeros((2, 3, 11)), "shape (2, 3, 11)"),
    (np.zeros((0, 11)), "shape (0, 11)"),
    (np.zeros(11, dtype=np.int64), "dtype int64"),
    (np.array(["a"] * 11), "dtype <U1"),
    ([[1.0] * 11, [1.0]], "not an array"),
])
def test_bad_observations_get_one_line(policy_runs, obs, words):
    policy = cprl.load_policy(policy_runs["sac"])
    for act in (policy, policy.sample):
        with pytest.raises(ValueError) as err:
            act(obs)
        assert words in _one_line(err)


def _save(path: Path, state) -> None:
    buf = io.BytesIO()
    torch.save(state, buf)
    path.write_bytes(buf.getvalue())


@pytest.mark.parametrize("damage, words", [
    (None, "no such file or folder"),
    (lambda p: p.write_bytes(b"not a torch file"), "unreadable, damaged or not a policy file"),
    (lambda p: p.write_bytes(p.read_bytes()[:300]), "unreadable, damaged or not a policy file"),
    (lambda p: _save(p, {**torch.load(p, weights_only=True), "version": 2}),
     "format version 2; this cprl reads up to 1 (a newer cprl wrote it)"),
    (lambda p: _save(p, {**torch.load(p, weights_only=True), "algo": "rpc"}), "damaged"),
])
def test_bad_policy_files_get_one_line(policy_runs, tmp_path, damage, words):
    path = tmp_path / "policy.pt"
    if damage is not None:
        shutil.copy(policy_runs["sac"] / "policy.pt", path)
        damage(path)
    with pytest.raises(PolicyError) as err:
        cprl.load_policy(path)
    assert words in _one_line(err)


def test_a_seed_vectorized_runs_folder_names_its_seed_folders(policy_runs):
    with pytest.raises(PolicyError) as err:
        cprl.load_policy(policy_runs["s4"].parent)
    assert "no policy.pt; each seed has its own, in s4, s5" in _one_line(err)


# ----------------------------------------------------------------------------- training

def test_train_run_writes_resumes_and_validates(tmp_path):
    cfg = cprl.Config(algo="sac", env="Pendulum-v1", steps=60, learning_starts=40,
                      batch_size=8, eval_every=30, eval_episodes=1, hidden_size=8,
                      threads=1, buffer_size=100, tensorboard=False, checkpoint_every=30)
    out = tmp_path / "p"
    assert cprl.train_run(cfg, out, progress=False) == [out]
    rows = (out / "eval.csv").read_text().splitlines()
    assert len(rows) == 3 and (out / "policy.pt").is_file()
    assert cprl.train_run(cfg.to_dict(), out, progress=False) == [out]  # finished: nothing
    assert (out / "eval.csv").read_text().splitlines() == rows
    with pytest.raises(ConfigError) as err:
        cprl.train_run({**cfg.to_dict(), "algo": "nope"}, tmp_path / "q")
    assert _one_line(err).startswith("algo: unknown algorithm 'nope'")
    with pytest.raises(ConfigError) as err:
        cprl.train_run({**cfg.to_dict(), "env_kwargs": {"no_such": 1}}, tmp_path / "q")
    assert _one_line(err).startswith("env_kwargs: ")
    assert not (tmp_path / "q").exists()


def test_import_cprl_is_cheap_and_its_api_is_lazy():
    code = ("import sys, cprl; heavy = [m for m in ('torch', 'gymnasium', 'mujoco') "
            "if m in sys.modules]; assert not heavy, heavy; "
            "assert {'load_policy', 'Policy', 'train_run', 'Config'} <= set(dir(cprl))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    from cprl import api, export

    assert (cprl.load_policy, cprl.Policy, cprl.train_run) == (
        api.load_policy, api.Policy, api.train_run)
    assert cprl.export_onnx is export.export_onnx
    with pytest.raises(AttributeError):
        cprl.no_such_name  # noqa: B018
