"""benchmarks/sb3_reference.py: SB3 SAC measured by the harness's own evaluation, written as
SPEC section 7 files that the report and the sweep check read as a reference run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from cprl.logger import EVAL_COLUMNS, TRAIN_COLUMNS  # noqa: E402
from cprl.sweep.check import check_run, reference_runs  # noqa: E402
from cprl.train import eval_reset_seed  # noqa: E402

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "sb3_reference.py"
ARGS = ["--envs", "Hopper-v5", "--seeds", "3", "--steps", "600", "--learning-starts", "200",
        "--eval-every", "300", "--eval-episodes", "2", "--log-every", "100"]


def test_sb3_runs_are_written_and_evaluated_like_ours(tmp_path):
    out = tmp_path / "repro"
    proc = subprocess.run([sys.executable, str(SCRIPT), *ARGS, "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    run = out / "sb3_sac_Hopper-v5_s3"
    assert sorted(p.name for p in out.iterdir()) == ["sb3_sac_Hopper-v5_s3"]  # no .partial
    config = json.loads((run / "config.json").read_text())
    assert config["algo"] == "sb3_sac" and config["reference"] is True
    assert config["env_kwargs"] == {}  # --env-kwargs, as our runs' env_kwargs
    assert config["sb3"]["net_arch"] == [256, 256] and config["sb3_version"]
    assert config["target_entropy"] == -3.0  # -dim(A) of Hopper
    lines = (run / "eval.csv").read_text().splitlines()
    assert tuple(lines[0].split(",")) == EVAL_COLUMNS
    assert [int(r.split(",")[0]) for r in lines[1:]] == [300, 600]
    train_header = (run / "train.csv").read_text().splitlines()[0]
    assert tuple(train_header.split(",")) == TRAIN_COLUMNS
    # the harness's evaluation: its reset seeds, and episodes that replay to the stored states
    with np.load(run / "trajectories.npz") as npz:
        assert npz["seeds"].tolist() == [eval_reset_seed(3, 600, i) for i in range(2)]
        assert np.isfinite(npz["energy"]).all()
    assert check_run(run, "sb3_sac", "Hopper-v5", 3, 600) == []
    assert [p.name for p, _ in reference_runs(out)] == [run.name]
    # the same command again: finished runs are skipped
    again = subprocess.run([sys.executable, str(SCRIPT), *ARGS, "--out", str(out)],
                           capture_output=True, text=True, timeout=600)
    assert again.returncode == 0
    assert "0 run(s) to train (0 from a checkpoint), 1 finished earlier" in again.stderr


def _rows(path: Path) -> list[int]:
    return [int(line.split(",")[0]) for line in path.read_text().splitlines()[1:]]


def test_a_killed_sb3_run_resumes_from_its_checkpoint_without_lost_or_repeated_rows(tmp_path):
    out = tmp_path / "repro"
    args = ["--envs", "Hopper-v5", "--seeds", "3", "--steps", "1200", "--learning-starts", "200",
            "--eval-every", "300", "--checkpoint-every", "300", "--eval-episodes", "1",
            "--log-every", "100", "--no-tensorboard", "--out", str(out)]
    partial = out / ".sb3_sac_Hopper-v5_s3.partial"
    state = partial / "checkpoint" / "state.pt"
    proc = subprocess.Popen([sys.executable, str(SCRIPT), *args], stderr=subprocess.PIPE,
                            start_new_session=True)
    deadline = time.monotonic() + 300
    while not state.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the worker too: no chance to tidy up
    proc.wait()
    assert state.exists() and not (out / "sb3_sac_Hopper-v5_s3").exists()
    import torch

    saved = torch.load(state, weights_only=True)
    first = saved["logged_through"]
    assert saved["collected"] == first - 1 and first % 300 == 0 and first < 1200
    assert _rows(partial / "eval.csv")[-1] >= first  # rows past the checkpoint are dropped

    again = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True,
                           text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert "1 run(s) to train (1 from a checkpoint)" in again.stderr
    run = out / "sb3_sac_Hopper-v5_s3"
    assert not partial.exists() and not (run / "checkpoint").exists()
    assert _rows(run / "eval.csv") == [300, 600, 900, 1200]
    assert _rows(run / "train.csv") == list(range(300, 1201, 100))  # updates start after 200
    attempts = json.loads((run / "provenance.json").read_text())["attempts"]
    assert [a["start_step"] for a in attempts] == [0, first - 1]
    assert check_run(run, "sb3_sac", "Hopper-v5", 3, 1200) == []


def test_checkpoint_state_restores_networks_optimizers_temperature_buffer_and_rngs(tmp_path):
    import importlib.util

    import torch
    from stable_baselines3 import SAC

    spec = importlib.util.spec_from_file_location("sb3_reference", SCRIPT)
    sb3_reference = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sb3_reference)

    def model():
        return SAC("MlpPolicy", "Pendulum-v1", learning_starts=50, batch_size=32,
                   buffer_size=1000, policy_kwargs={"net_arch": [16]}, seed=1, device="cpu")

    trained = model()
    trained.learn(120)
    state = sb3_reference.checkpoint_state(trained, 119, 120, 1.5)
    torch.save(state, tmp_path / "state.pt")
    # what the trained run would draw next: SB3's sampling, its buffer, its warm-up actions
    draws = torch.rand(3), np.random.randint(1 << 30), trained.action_space.sample()
    sb3_reference.SB3Replay(trained.replay_buffer).save(tmp_path / "buffer")
    restored = model()  # a fresh one: its own weights, an empty buffer, seed 1's streams
    sb3_reference.restore_state(restored, torch.load(tmp_path / "state.pt", weights_only=True))
    sb3_reference.SB3Replay(restored.replay_buffer).load(tmp_path / "buffer")

    for a, b in zip(trained.policy.state_dict().values(), restored.policy.state_dict().values(),
                    strict=True):
        assert torch.equal(a, b)
    for name in ("actor", "critic"):
        moments = [s["exp_avg"] for s in getattr(trained, name).optimizer.state_dict()["state"]
                   .values()]
        again = [s["exp_avg"] for s in getattr(restored, name).optimizer.state_dict()["state"]
                 .values()]
        assert moments and all(torch.equal(x, y) for x, y in zip(moments, again, strict=True))
    assert torch.equal(trained.log_ent_coef, restored.log_ent_coef)
    assert trained.log_ent_coef.item() != 0.0  # the temperature did move
    assert restored.num_timesteps == 119 and restored._n_updates == trained._n_updates
    assert restored.replay_buffer.pos == trained.replay_buffer.pos == 120
    assert np.array_equal(restored.replay_buffer.observations[:120],
                          trained.replay_buffer.observations[:120])
    assert not restored.replay_buffer.next_observations[120:].any()
    # building `restored` reseeded the global streams; restore_state put them back
    assert torch.equal(draws[0], torch.rand(3)) and draws[1] == np.random.randint(1 << 30)
    assert np.array_equal(draws[2], restored.action_space.sample())


def test_sb3_reference_refuses_an_unknown_env(tmp_path):
    proc = subprocess.run([sys.executable, str(SCRIPT), "--envs", "Hopper-v9", "--out",
                           str(tmp_path / "x")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "--envs" in proc.stderr
    assert not (tmp_path / "x").exists()
