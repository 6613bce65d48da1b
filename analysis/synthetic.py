"""Synthetic results folders in the exact SPEC section 7 layout, for tests and demos.

    python -m analysis.synthetic DIR      # writes a small demo results folder
    cprl-report DIR                       # and reports on it

The numbers are made up (smooth curves plus seeded noise); only the file formats are real.
"""

from __future__ import annotations

import csv
import io
import json
import sys
import zlib
from pathlib import Path

import numpy as np

from analysis.load import EVAL_COLUMNS, TRAIN_COLUMNS

LEVEL = {"cprl": 1.0, "rpc": 0.9, "vib": 0.85, "lzsac": 0.8, "sac": 0.75,
         "non_infonce": 0.85, "non_cp": 0.7, "sb3_sac": 0.78}
SCALE = {"Walker2d-v5": 5000.0, "Hopper-v5": 3000.0, "Swimmer-v5": 120.0, "Ant-v5": 5000.0,
         "HalfCheetah-v5": 12000.0, "Humanoid-v5": 6000.0, "InvertedPendulum-v5": 1000.0}
MUJOCO_LOCOMOTION = set(SCALE) - {"InvertedPendulum-v5"}
ACT_DIM = {"Walker2d-v5": 6, "Hopper-v5": 3, "Swimmer-v5": 2, "Ant-v5": 8,
           "HalfCheetah-v5": 6, "Humanoid-v5": 17, "InvertedPendulum-v5": 1, "Pendulum-v1": 1}


def base_config(algo: str, env: str, seed: int, steps: int, **overrides) -> dict:
    """A config.json like the trainer's (a representative subset of its keys)."""
    config = {
        "algo": algo, "env": env, "seed": seed, "steps": steps, "seeds": [],
        "learning_starts": 1000, "batch_size": 256, "buffer_size": 1_000_000,
        "gamma": 0.99, "tau": 0.005, "reward_scale": 0.1, "latent_dim": 10,
        "I_m": -1.4, "I_n": -5.0, "kl_constraint": 1.0, "dual_init": 1e-6,
        "eval_every": 2000, "eval_episodes": 5, "log_every": 500, "checkpoint_every": 50_000,
        "device": "cpu", "threads": 0,
    }
    config.update(overrides)
    return config


def _rng(*parts) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(json.dumps(parts, default=str).encode()))


def _csv_text(columns, rows) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow(["" if v is None or (isinstance(v, float) and np.isnan(v)) else v
                         for v in row])
    return buffer.getvalue()


def provenance_entry(commit: str | None = "0" * 40, dirty: bool | None = False,
                     torch: str | None = "2.13.0+cpu", mujoco: str | None = "4.1.0",
                     gymnasium: str | None = "1.4.0", cpu: str | None = "Made-up CPU @ 2.0GHz",
                     threads: int = 1, start_step: int = 0, recorded: str = "at run time",
                     **versions) -> dict:
    """One provenance.json attempt in `cprl.provenance`'s layout (made-up values; `versions`
    adds or overrides package versions, e.g. `**{"stable-baselines3": "2.9.2"}`)."""
    code = ({"git_commit": commit, "git_dirty": dirty} if commit is not None
            else {"git_commit": None, "git_dirty": None, "package_version": "0.1.0"})
    return {"recorded": recorded, "start_time": "2026-12-17T10:00:00+00:00",
            "start_step": start_step, "code": code,
            "versions": {"python": "3.12.3", "torch": torch, "numpy": "2.3.4",
                         "gymnasium": gymnasium, "mujoco": mujoco, "ray": "2.52.0",
                         **versions},
            "cpu_model": cpu, "threads": threads, "device": "cpu"}


def write_run(folder: Path, algo: str, env: str, seed: int, steps: int = 20_000,
              eval_every: int = 2000, log_every: int = 500, upto: int | None = None,
              episodes: int = 2, episode_len: int = 60, old_format: bool = False,
              provenance: list[dict] | dict | None = None, **overrides) -> Path:
    """Write one run folder. `upto` < steps makes a run in progress (rows up to `upto`).
    `old_format`: eval.csv without the per-step bzip2 columns (files from before 2026-12-16).
    `provenance`: the attempt(s) of its provenance.json (see `provenance_entry`); none is
    written without it."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    config = base_config(algo, env, seed, steps, eval_every=eval_every, log_every=log_every,
                         **overrides)
    (folder / "config.json").write_text(json.dumps(config, indent=2))
    if provenance is not None:
        attempts = [provenance] if isinstance(provenance, dict) else list(provenance)
        (folder / "provenance.json").write_text(
            json.dumps({"schema": 1, "attempts": attempts}, indent=2) + "\n")
    rng = _rng(algo, env, seed, config.get("I_m"), config.get("I_n"))
    last = steps if upto is None else upto
    level = LEVEL.get(algo, 0.6) * SCALE.get(env, 1000.0)
    if algo == "cprl" and config["I_n"] == -1.0:
        level *= 0.1
    mujoco = env in MUJOCO_LOCOMOTION
    rows = []
    for step in range(eval_every, last + 1, eval_every):
        progress = 1 - np.exp(-3 * step / steps)
        ret = level * progress + rng.normal(0, 0.03 * level)
        cot = (2.0 - LEVEL.get(algo, 0.6)) * (1.5 - 0.5 * progress) if mujoco else None
        bz2 = (30_000 * (1.6 - LEVEL.get(algo, 0.6)) + rng.normal(0, 300)) if mujoco else None
        bz2a = bz2 * 0.4 if mujoco else None
        rows.append([step, round(ret, 3), round(abs(0.05 * ret), 3), 1000.0,
                     None if cot is None else round(cot, 4),
                     None if cot is None else round(0.05 * cot, 4),
                     None if bz2 is None else round(bz2, 1),
                     None if bz2a is None else round(bz2a, 1),
                     None if bz2 is None else bz2 / 1000.0,
                     None if bz2a is None else bz2a / 1000.0])
    columns = EVAL_COLUMNS
    if old_format:
        columns = EVAL_COLUMNS[:8]
        rows = [r[:8] for r in rows]
    (folder / "eval.csv").write_text(_csv_text(columns, rows))
    has_kl = algo in ("cprl", "rpc", "vib", "non_infonce")
    has_nce = algo == "cprl"
    train_rows = []
    for step in range(log_every, last + 1, log_every):
        p = step / steps
        kl = -config["I_n"] * (1 + 2 * np.exp(-6 * p)) + rng.normal(0, 0.1) if has_kl else None
        nce = config["I_m"] * (1 + 1.5 * np.exp(-6 * p)) + rng.normal(0, 0.05) if has_nce \
            else None
        alpha = 1e-6 * np.exp(12 * p) if has_nce else (1.0 if algo == "non_infonce" else None)
        beta = 1e-6 * np.exp(10 * p) if algo in ("cprl", "non_infonce") else None
        train_rows.append([step, 1.0 / (1 + p), -level * p / 10, kl,
                           None if nce is None else min(nce, 0.0), alpha, beta,
                           0.2 * np.exp(-2 * p), 150.0])
    (folder / "train.csv").write_text(_csv_text(TRAIN_COLUMNS, train_rows))
    if upto is None:
        dim = ACT_DIM.get(env, 2)
        t = np.arange(episode_len)[:, None]
        arrays = {"seeds": np.arange(episodes, dtype=np.int64) + 1000 * seed,
                  "energy": rng.uniform(50, 100, episodes),
                  "distance": rng.uniform(1, 10, episodes)}
        for i in range(episodes):
            phase = rng.uniform(0, np.pi, dim)
            actions = np.tanh(np.sin(0.3 * t + phase) + 0.1 * rng.normal(size=(episode_len,
                                                                                 dim)))
            arrays[f"ep{i}_states"] = rng.normal(size=(episode_len, 5))
            arrays[f"ep{i}_actions"] = actions
            arrays[f"ep{i}_rewards"] = rng.normal(size=episode_len)
        np.savez(folder / "trajectories.npz", **arrays)
    return folder


def make_demo(root: Path, seeds=(0, 1, 2), envs=("Walker2d-v5", "Hopper-v5"),
              steps: int = 20_000) -> Path:
    """A demo results folder: a main sweep, an ablation sweep and an I_m × I_n grid."""
    root = Path(root)
    for algo in ("cprl", "rpc", "sac"):
        for env in envs:
            for seed in seeds:
                write_run(root / "main" / f"{algo}_{env}_s{seed}", algo, env, seed, steps)
    for algo in ("cprl", "non_infonce", "non_cp"):
        for seed in seeds[:2]:
            write_run(root / "ablation_components" / f"{algo}_{envs[0]}_s{seed}", algo,
                      envs[0], seed, steps)
    for i_m in (-1.0, -1.4):
        for i_n in (-1.0, -5.0):
            for seed in seeds[:2]:
                write_run(root / "grid" / f"cprl_{envs[0]}_s{seed}_Im{i_m}_In{i_n}", "cprl",
                          envs[0], seed, steps, I_m=i_m, I_n=i_n)
    return root


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print("usage: python -m analysis.synthetic DIR", file=sys.stderr)
        sys.exit(2)
    print(make_demo(Path(sys.argv[1])))
