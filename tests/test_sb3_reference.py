"""benchmarks/sb3_reference.py: SB3 SAC measured by the harness's own evaluation, written as
SPEC section 7 files that the report and the sweep check read as a reference run."""

from __future__ import annotations

import json
import subprocess
import sys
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
    assert again.returncode == 0 and "0 run(s) to train, 1 finished earlier" in again.stderr


def test_sb3_reference_refuses_an_unknown_env(tmp_path):
    proc = subprocess.run([sys.executable, str(SCRIPT), "--envs", "Hopper-v9", "--out",
                           str(tmp_path / "x")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "--envs" in proc.stderr
    assert not (tmp_path / "x").exists()
