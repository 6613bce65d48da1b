"""policy.pt and `cprl-eval`: the saved policy's format, exact reproduction of a run's last
evaluation (sac, cprl, and one seed of a seed-vectorized run), more episodes and other
reset seeds, a folder cprl-render replays, and bad input (exit 2, one line, nothing
written)."""

from __future__ import annotations

import csv
import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from cprl import render as rd
from cprl.cli import main as train_main
from cprl.evaluate import main as eval_main
from cprl.logger import EVAL_COLUMNS
from cprl.train import eval_reset_seed

TINY = {"learning_starts": 100, "batch_size": 32, "eval_every": 100, "eval_episodes": 2,
        "log_every": 50, "checkpoint_every": 300, "hidden_size": 32, "threads": 1,
        "buffer_size": 1000, "tensorboard": False}
STEPS = 300


def sets(overrides):
    return [arg for k, v in overrides.items() for arg in ("--set", f"{k}={v}")]


def train(out: Path, algo: str, seed: str = "0", extra: dict | None = None) -> Path:
    assert train_main(["--algo", algo, "--env", "Hopper-v5", "--seed", seed, "--steps",
                       str(STEPS), "--out", str(out), "--quiet",
                       *sets({**TINY, **(extra or {})})]) == 0
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """Tiny Hopper-v5 runs (their episodes end within a few dozen steps, with a CoT)."""
    root = tmp_path_factory.mktemp("eval")
    group = train(root / "group", "cprl", extra={"seeds": "4,5"})
    return {"sac": train(root / "sac", "sac", seed="3"), "cprl": train(root / "cprl", "cprl"),
            "s4": group / "s4", "s5": group / "s5"}


def last_row(path: Path) -> list[str]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == EVAL_COLUMNS
    return rows[-1]


def arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {key: data[key] for key in data.files}


def copy_run(run: Path, to: Path) -> Path:
    shutil.copytree(run, to, ignore=shutil.ignore_patterns("checkpoint*", "eval"))
    return to


def write_policy(path: Path, state: dict) -> None:
    buf = io.BytesIO()
    torch.save(state, buf)
    path.write_bytes(buf.getvalue())


# ----------------------------------------------------------------------------- policy.pt

@pytest.mark.parametrize("name, networks", [("sac", {"actor"}), ("cprl", {"actor", "encoder"}),
                                            ("s5", {"actor", "encoder"})])
def test_policy_holds_what_acting_needs_and_nothing_more(runs, name, networks):
    run = runs[name]
    state = torch.load(run / "policy.pt", weights_only=True)
    config = json.loads((run / "config.json").read_text())
    assert state["format"] == "cprl-policy" and state["version"] == 1
    assert state["config"] == config and state["algo"] == config["algo"]
    assert state["seed"] == config["seed"] and state["env"] == "Hopper-v5"
    assert state["step"] == int(last_row(run / "eval.csv")[0]) == STEPS
    assert (state["obs_dim"], state["act_dim"]) == (11, 3)
    assert set(state["networks"]) == networks
    for tensors in state["networks"].values():
        assert all(t.shape[0] == 1 for t in tensors.values())  # one seed's slice
    assert state["networks"]["actor"]["net.layers.0.weight"].shape == (
        1, 11 if name == "sac" else 10, 32)
    assert state["evaluation"]["members"] == (2 if name == "s5" else 1)
    assert not list(run.glob("*.tmp"))


def test_each_seed_of_a_vectorized_run_saves_its_own_networks(runs):
    s4, s5 = (torch.load(runs[s] / "policy.pt", weights_only=True) for s in ("s4", "s5"))
    assert (s4["seed"], s5["seed"]) == (4, 5)
    assert (s4["evaluation"]["member"], s5["evaluation"]["member"]) == (0, 1)
    for net in ("actor", "encoder"):
        for key, value in s4["networks"][net].items():
            assert not torch.equal(value, s5["networks"][net][key])


# ----------------------------------------------------------------------------- reproduction

@pytest.mark.parametrize("name", ["sac", "cprl", "s5"])
def test_reproduces_the_runs_last_evaluation_exactly(runs, tmp_path, name, capsys):
    run, out = runs[name], tmp_path / "out"
    assert eval_main([str(run), "--episodes", str(TINY["eval_episodes"]), "--out",
                      str(out)]) == 0
    assert "episodes 0-1 are the run's last evaluation's" in capsys.readouterr().out
    assert last_row(out / "eval.csv") == last_row(run / "eval.csv")  # every cell, as text
    ours, theirs = arrays(out / "trajectories.npz"), arrays(run / "trajectories.npz")
    assert set(ours) == set(theirs)
    for key, value in theirs.items():
        assert value.dtype == ours[key].dtype
        assert np.array_equal(ours[key], value, equal_nan=True), key
    assert np.isfinite(theirs["energy"]).all()
    assert (out / "config.json").read_text() == (run / "config.json").read_text()


def test_default_output_folder_and_the_run_untouched(runs, tmp_path):
    run = copy_run(runs["sac"], tmp_path / "run")
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    assert eval_main([str(run)]) == 0  # default: the run's eval_episodes, its own seeds
    out = run / "eval" / f"step{STEPS}_episodes2_seed3"
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "eval.csv", "eval.json",
                                                     "trajectories.npz"]
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
    info = json.loads((out / "eval.json").read_text())
    assert info["step"] == STEPS and info["episodes_of_the_runs_last_evaluation"] == 2
    assert eval_main([str(run)]) == 0  # again: its own earlier output is replaced
    assert last_row(out / "eval.csv") == last_row(run / "eval.csv")


def test_more_episodes_continue_the_seed_formula(runs, tmp_path):
    run, out = runs["cprl"], tmp_path / "more"
    assert eval_main([str(run), "--episodes", "4", "--out", str(out)]) == 0
    ours, theirs = arrays(out / "trajectories.npz"), arrays(run / "trajectories.npz")
    assert ours["seeds"].tolist() == [eval_reset_seed(0, STEPS, i) for i in range(4)]
    assert ours["seeds"][:2].tolist() == theirs["seeds"].tolist()
    for i in range(2):
        for part in ("states", "actions", "rewards"):
            assert np.array_equal(ours[f"ep{i}_{part}"], theirs[f"ep{i}_{part}"])
    assert "ep3_actions" in ours


def test_seed_draws_other_reset_seeds(runs, tmp_path):
    out = tmp_path / "other"
    assert eval_main([str(runs["sac"]), "--seed", "9", "--out", str(out)]) == 0
    seeds = arrays(out / "trajectories.npz")["seeds"].tolist()
    assert seeds == [eval_reset_seed(9, STEPS, i) for i in range(2)]
    assert json.loads((out / "eval.json").read_text())[
        "episodes_of_the_runs_last_evaluation"] == 0


def test_cprl_render_replays_the_output(runs, tmp_path):
    out = tmp_path / "out"
    assert eval_main([str(runs["cprl"]), "--episodes", "3", "--out", str(out)]) == 0
    for i in range(3):
        replayed = rd.replay(rd.load_episode(out, i))  # checked step by step, exactly
        assert replayed.length == len(arrays(out / "trajectories.npz")[f"ep{i}_actions"])


def test_cprl_render_writes_a_video_of_the_output(runs, tmp_path, needs_rendering):
    out = tmp_path / "out"
    assert eval_main([str(runs["sac"]), "--out", str(out)]) == 0
    assert rd.main([str(out), "--episode", "1", "--width", "64", "--height", "48", "--out",
                    str(out / "ep1.gif")]) == 0
    assert (out / "ep1.gif").stat().st_size > 0


def test_help_names_the_papers_episode_counts():
    result = subprocess.run([sys.executable, "-m", "cprl.evaluate", "--help"],
                            capture_output=True, text=True, check=True)
    for words in ("--episodes 30", "bzip2", "--episodes 20", "Cost of Transport",
                  "eval_reset_seed", "sb3_reference.py"):
        assert words in " ".join(result.stdout.split())


# ----------------------------------------------------------------------------- bad input

def _edit_config(**changes):
    def edit(run: Path) -> None:
        path = run / "config.json"
        path.write_text(json.dumps({**json.loads(path.read_text()), **changes}, indent=2))
    return edit


def _edit_policy(change):
    def edit(run: Path) -> None:
        state = torch.load(run / "policy.pt", weights_only=True)
        change(state)
        write_policy(run / "policy.pt", state)
    return edit


def _wider(state):  # a policy whose own config agrees with config.json, but not its weights
    state["config"]["hidden_size"] = 64


def _other_task(state):
    state["obs_dim"] = 17


def _sb3(run: Path) -> None:
    (run / "policy.pt").unlink()
    run.joinpath("config.json").write_text(json.dumps({
        "algo": "sb3_sac", "env": "Hopper-v5", "seed": 0, "steps": 300, "reference": True,
        "implementation": "stable-baselines3"}))


BAD = {
    "no policy": (lambda run: (run / "policy.pt").unlink(), "no policy.pt"),
    "another algo": (_edit_config(algo="cprl"), "a sac policy, but config.json says algo"),
    "another hidden size": (_edit_config(hidden_size=64), "trained with hidden_size=32"),
    "another env": (_edit_config(env="Walker2d-v5"), "trained with env='Hopper-v5'"),
    "weights of another size": (
        lambda run: (_edit_config(hidden_size=64)(run), _edit_policy(_wider)(run)),
        "its actor does not fit the config (hidden_size=64"),
    "obs dims of another task": (_edit_policy(_other_task),
                                 "acts on 17 observations and 3 actions; Hopper-v5 has 11"),
    "truncated": (lambda run: (run / "policy.pt").write_bytes(
        (run / "policy.pt").read_bytes()[:3000]), "unreadable, damaged or not a policy file"),
    "garbage": (lambda run: (run / "policy.pt").write_bytes(b"\x00garbage" * 100),
                "unreadable, damaged or not a policy file"),
    "another torch file": (lambda run: write_policy(run / "policy.pt", {"actor": 1}),
                           "not a cprl policy file"),
    "newer format": (_edit_policy(lambda s: s.update(version=2)), "format version 2"),
    "damaged field": (_edit_policy(lambda s: s.pop("step")), "damaged ('step' missing"),
    "sb3 reference run": (_sb3, "a Stable-Baselines3 reference run "
                                "(benchmarks/sb3_reference.py); it keeps no policy.pt"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_policy_exits_2_with_one_line_and_writes_nothing(runs, tmp_path, capsys, case):
    change, message = BAD[case]
    run = copy_run(runs["sac"], tmp_path / "run")
    change(run)
    before = sorted(p.name for p in run.iterdir())
    out = tmp_path / "out"
    assert eval_main([str(run), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cprl-eval: error: ") and err.count("\n") == 1, err
    assert message in err, err
    assert not out.exists()
    assert sorted(p.name for p in run.iterdir()) == before  # no default eval/ folder either


@pytest.mark.parametrize("args, message", [
    (["--episodes", "0"], "--episodes: must be at least 1, got 0"),
    (["--episodes", "x"], "--episodes: expected an integer"),
    (["--seed", "-1"], "--seed: must be at least 0"),
    (["--out", "{run}"], "is the run folder"),
])
def test_bad_arguments_exit_2_with_one_line(runs, tmp_path, capsys, args, message):
    run = copy_run(runs["sac"], tmp_path / "run")
    args = [a.format(run=run) for a in args]
    out = ["--out", str(tmp_path / "out")] if "--out" not in args else []
    assert eval_main([str(run), *args, *out]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cprl-eval: error: ") and err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "out").exists() and not (run / "eval").exists()


def test_missing_folder_and_a_run_as_out(runs, tmp_path, capsys):
    assert eval_main([str(tmp_path / "nowhere"), "--out", str(tmp_path / "out")]) == 2
    assert "no such run folder" in capsys.readouterr().err
    assert eval_main([str(runs["s4"].parent), "--out", str(tmp_path / "out")]) == 2
    assert "not a run folder; its seed folders s4, s5 are" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    other = copy_run(runs["cprl"], tmp_path / "other")  # a training run's folder as --out
    before = (other / "eval.csv").read_bytes()
    assert eval_main([str(runs["sac"]), "--out", str(other)]) == 2
    assert "holds a run" in capsys.readouterr().err
    assert (other / "eval.csv").read_bytes() == before
