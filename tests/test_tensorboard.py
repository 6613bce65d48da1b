"""RUN_DIR/tb/: TensorBoard scalars of every eval.csv and train.csv row, read back with
TensorBoard's own reader; a resume purges what followed the checkpoint; one folder per seed;
sweep trials and SB3 reference runs get it too; `tensorboard=false` writes none."""

from __future__ import annotations

import csv
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from cprl.cli import main as train_main
from cprl.config import make_config
from cprl.logger import EVAL_COLUMNS, TRAIN_COLUMNS
from cprl.train import train

TINY = {"learning_starts": 100, "batch_size": 32, "eval_every": 100, "eval_episodes": 2,
        "log_every": 50, "checkpoint_every": 100, "hidden_size": 32, "threads": 1}
ENV = "InvertedPendulum-v5"
REPO = Path(__file__).resolve().parents[1]


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def read_events(folder: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar event as written: no sampling, and no purge of points that go back (so a
    duplicate or backwards step would show)."""
    acc = EventAccumulator(str(folder), size_guidance={"scalars": 0}, purge_orphaned_data=False)
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def expected_events(run: Path, drop_last: bool = False) -> dict[str, list[tuple[int, float]]]:
    """What tb/ must hold: each non-empty cell of eval.csv and train.csv (every column but
    `step`) at its row's step, as float32. `drop_last`: without each file's last row."""
    out: dict[str, list[tuple[int, float]]] = {}
    for name, columns in (("eval", EVAL_COLUMNS), ("train", TRAIN_COLUMNS)):
        rows = read_csv(run / f"{name}.csv")
        for row in rows[:-1] if drop_last else rows:
            step = int(row["step"])
            for column in columns[1:]:
                if row[column] != "":
                    out.setdefault(f"{name}/{column}", []).append(
                        (step, float(np.float32(float(row[column])))))
    return out


def assert_events_match_csvs(run: Path) -> dict[str, list[tuple[int, float]]]:
    events = read_events(run / "tb")
    want = expected_events(run)
    assert set(events) == set(want)
    for tag, points in want.items():
        assert events[tag] == points, tag  # every step once, in order, the same value
        steps = [s for s, _ in events[tag]]
        assert steps == sorted(set(steps)), tag
    return events


def test_every_csv_cell_is_a_scalar_at_its_step(tmp_path):
    run = tmp_path / "run"
    train(make_config("cprl", ENV, 0, 300, TINY), run, progress=False)
    events = assert_events_match_csvs(run)
    # every column of both files, prefixed by its file (cprl fills all but CoT on this task)
    assert {"eval/return_mean", "eval/bz2_bytes_per_step", "train/critic_loss", "train/kl",
            "train/nce", "train/alpha", "train/beta", "train/sps"} <= set(events)
    assert [s for s, _ in events["eval/return_mean"]] == [100, 200, 300]
    assert [s for s, _ in events["train/critic_loss"]] == [150, 200, 250, 300]
    assert len(list((run / "tb").iterdir())) == 1  # one event file


def test_resume_purges_the_events_after_the_checkpoint(tmp_path):
    run = tmp_path / "run"
    cfg = make_config("sac", ENV, 0, 500, {**TINY, "checkpoint_every": 200})
    calls = iter(range(10**6))
    train(cfg, run, progress=False, should_stop=lambda: next(calls) >= 299)  # stop at step 300
    before = read_events(run / "tb")
    assert before["eval/return_mean"][-1][0] == 300  # events past the checkpoint (step 200)
    assert before["train/critic_loss"][-1][0] == 300
    assert torch.load(run / "checkpoint" / "state.pt", weights_only=True)["step"] == 200

    train(cfg, run, progress=False)
    events = assert_events_match_csvs(run)
    assert [s for s, _ in events["eval/return_mean"]] == [100, 200, 300, 400, 500]
    assert [s for s, _ in events["train/sps"]] == list(range(150, 501, 50))
    assert len(list((run / "tb").iterdir())) == 1  # the old event file went with the purge
    # a finished run returns at once and leaves its events alone
    files = {p.name: p.stat().st_mtime_ns for p in (run / "tb").iterdir()}
    assert train(cfg, run, progress=False).already_finished
    assert {p.name: p.stat().st_mtime_ns for p in (run / "tb").iterdir()} == files


def test_sigkill_then_the_same_command(tmp_path):
    """Events reach the disk with their rows (flushed), and the resumed curves have no point
    twice and none going back."""
    out = tmp_path / "killed"
    sets = [arg for key, value in {**TINY, "checkpoint_every": 200}.items()
            for arg in ("--set", f"{key}={value}")]
    args = [sys.executable, "-m", "cprl.cli", "--algo", "sac", "--env", ENV, "--steps", "700",
            "--out", str(out), "--quiet", *sets]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    state = out / "checkpoint" / "state.pt"
    deadline = time.monotonic() + 240
    try:
        while time.monotonic() < deadline:  # kill once a checkpoint exists and rows follow it
            rows = read_csv(out / "eval.csv") if (out / "eval.csv").exists() else []
            if state.exists() and rows and int(rows[-1]["step"]) >= 300:
                break
            if proc.poll() is not None:
                pytest.fail("the run ended before it could be killed")
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert 200 <= torch.load(state, weights_only=True)["step"] < 700
    # Each row's events are flushed as it is written, so a kill can only catch the last row of
    # a file (written to the CSV, its events not yet): every earlier row is on disk.
    written = read_events(out / "tb")
    for tag, points in expected_events(out, drop_last=True).items():
        assert written[tag][:len(points)] == points, tag

    done = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    events = assert_events_match_csvs(out)
    assert [s for s, _ in events["eval/return_mean"]] == list(range(100, 701, 100))
    assert [s for s, _ in events["train/critic_loss"]] == list(range(150, 701, 50))


def test_resume_of_a_run_whose_config_json_predates_the_key(tmp_path):
    """An older run folder (config.json without `tensorboard`) resumes as tensorboard=true and
    gets a tb/ rebuilt from its CSVs."""
    run = tmp_path / "old"
    cfg = make_config("sac", ENV, 0, 300, {**TINY, "checkpoint_every": 200})
    calls = iter(range(10**6))
    train(cfg, run, progress=False, should_stop=lambda: next(calls) >= 249)
    config = json.loads((run / "config.json").read_text())
    del config["tensorboard"]
    (run / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    shutil.rmtree(run / "tb")  # what an older harness left: no events at all
    assert train(cfg, run, progress=False).finished
    assert_events_match_csvs(run)


def test_sweep_reads_a_missing_key_as_its_default(tmp_path):
    from cprl.sweep import spec

    sweep = spec.validate({"name": "old", "algos": ["sac"], "envs": [ENV], "seeds": [0],
                           "steps": 300, "config": dict(TINY)}, cwd=tmp_path)
    (trial,) = sweep.trials()
    (run,) = trial.run_dirs(sweep.sweep_dir)
    run.mkdir(parents=True)
    old = make_config("sac", ENV, 0, 300, TINY, check_env=False).to_dict()
    del old["tensorboard"]
    (run / "config.json").write_text(json.dumps(old))
    spec.reconcile_existing(sweep, sweep.trials())  # no conflict
    off = spec.validate({"name": "off", "algos": ["sac", "cprl"], "envs": [ENV], "seeds": [0],
                         "steps": 300, "config": {**TINY, "tensorboard": False}}, cwd=tmp_path)
    assert all(t.overrides["tensorboard"] is False for t in off.trials())  # every algo


def test_vectorized_run_writes_one_tb_folder_per_seed(tmp_path):
    cfg = make_config("sac", ENV, 0, 200, {**TINY, "seeds": "4,5"})
    runs = [tmp_path / "s4", tmp_path / "s5"]
    train(cfg, runs, progress=False)
    per_seed = [assert_events_match_csvs(run) for run in runs]
    assert per_seed[0]["train/critic_loss"] != per_seed[1]["train/critic_loss"]
    # seed 5's folder holds seed 5's values: its first evaluation (the initial policy) is the
    # one a separate run of seed 5 logs, and not seed 4's
    alone = read_events(_run_alone(tmp_path / "alone", 5))
    first = {tag: points[0] for tag, points in alone.items() if tag.startswith("eval/")}
    for tag, (step, value) in first.items():
        assert per_seed[1][tag][0][0] == step == 100
        assert per_seed[1][tag][0][1] == pytest.approx(value, rel=1e-5), tag
    assert any(per_seed[0][tag][0][1] != value for tag, (_, value) in first.items())


def _run_alone(run: Path, seed: int) -> Path:
    train(make_config("sac", ENV, seed, 100, TINY), run, progress=False)
    return run / "tb"


def test_sweep_trial_writes_tb_in_each_run_folder(tmp_path, monkeypatch):
    """A sweep trial (the trainable's TrialRun, here outside Ray) calls train(): a seed group
    gets a tb/ in each of its run folders."""
    import ray

    from cprl.sweep.spec import Trial
    from cprl.sweep.trainable import TrialRun

    def outside_ray():
        raise RuntimeError("not in a Ray worker")  # never start a local Ray from a test

    monkeypatch.setattr(ray, "get_runtime_context", outside_ray)
    trial = Trial("group", "sac", ENV, [0, 1], {}, dict(TINY), ["a", "b"])
    reports = []
    TrialRun(trial, {"sweep_dir": str(tmp_path), "steps": 200, "sweep": "t"}, None,
             reports.append).run()
    assert reports
    for name in ("a", "b"):
        assert_events_match_csvs(tmp_path / name)
    assert not (tmp_path / ".groups" / "group" / "tb").exists()


def test_tensorboard_false_writes_no_tb_folder(tmp_path):
    out = tmp_path / "run"
    assert train_main(["--algo", "sac", "--env", ENV, "--steps", "200", "--out", str(out),
                       "--quiet", "--set", "tensorboard=false",
                       *[a for k, v in TINY.items() for a in ("--set", f"{k}={v}")]]) == 0
    assert json.loads((out / "config.json").read_text())["tensorboard"] is False
    assert len(read_csv(out / "eval.csv")) == 2 and not (out / "tb").exists()


def _sb3_reference():
    pytest.importorskip("stable_baselines3")
    path = REPO / "benchmarks" / "sb3_reference.py"
    module_spec = importlib.util.spec_from_file_location("sb3_reference", path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    return module


def test_sb3_reference_run_writes_the_same_events(tmp_path):
    ref = _sb3_reference()
    # Through the script's own parser, so a new option cannot leave this test's arguments behind.
    assert ref.main(["--worker", ENV, "0", "--steps", "200", "--learning-starts", "100",
                     "--eval-every", "100", "--eval-episodes", "2", "--log-every", "50",
                     "--out", str(tmp_path)]) == 0
    run = tmp_path / ref.run_name(ENV, 0)
    events = assert_events_match_csvs(run)
    assert {"eval/return_mean", "train/critic_loss", "train/entropy_coef"} <= set(events)
    assert "train/kl" not in events  # an empty column has no scalars


def test_sb3_reference_forwards_no_tensorboard_to_its_workers(tmp_path, monkeypatch):
    ref = _sb3_reference()
    started = []

    class Done:
        returncode = 0

        def __init__(self, cmd):
            started.append(cmd)

        def poll(self):
            return 0

    monkeypatch.setattr(ref, "subprocess", SimpleNamespace(Popen=Done))
    assert ref.main(["--envs", ENV, "--seeds", "0", "--no-tensorboard", "--out",
                     str(tmp_path)]) == 0
    assert "--no-tensorboard" in started[0]
    assert ref.main(["--envs", ENV, "--seeds", "0", "--out", str(tmp_path)]) == 0
    assert "--no-tensorboard" not in started[1]
