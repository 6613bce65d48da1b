"""Peak RSS of a Humanoid-v5 trial with a full 1M-transition replay buffer.

A real trial needs ~10^6 env steps to fill its buffer; this script builds the same agent, env
and buffer as `cprl.train.train`, fills the buffer with 10^6 transitions (real Humanoid
observations, repeated, since their values don't change the memory), then runs updates,
an evaluation-sized forward pass and a checkpoint, and reports the peak resident set size.

    /usr/bin/time -v python benchmarks/memory.py --algo cprl
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from cprl.buffer import ReplayBuffer
from cprl.envs import make_env
from cprl.registry import get, make_config
from cprl.rng import SeedStreams
from cprl.train import write_checkpoint


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--algo", default="cprl")
    p.add_argument("--env", default="Humanoid-v5")
    p.add_argument("--size", type=int, default=1_000_000)
    p.add_argument("--updates", type=int, default=20)
    args = p.parse_args()

    cfg = make_config(args.algo, args.env, 0, args.size, {"buffer_size": args.size})
    env = make_env(args.env)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    device = torch.device("cpu")
    agent = get(args.algo)(cfg, obs_dim, act_dim, [0], device)
    buffer = ReplayBuffer(1, args.size, obs_dim, act_dim, device)
    after_build = rss_mb()

    # 1000 real observations, cycled; episodes of 1000 steps end with a truncation.
    obs, _ = env.reset(seed=0)
    pool = []
    for _ in range(1000):
        pool.append(obs.astype(np.float32))
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            obs, _ = env.reset()
    pool = np.stack(pool)
    start = time.perf_counter()
    rng = np.random.default_rng(0)
    for t in range(args.size):
        i = t % 1000
        buffer.add(pool[i][None], rng.uniform(-1, 1, (1, act_dim)), np.zeros(1),
                   np.zeros(1, bool), np.array([i == 999]), pool[(i + 1) % 1000][None],
                   np.array([i]))
    fill_s = time.perf_counter() - start
    after_fill = rss_mb()
    streams = SeedStreams([0], device)
    for _ in range(args.updates):
        agent.update(buffer.sample(cfg.batch_size, streams), streams)
    after_updates = rss_mb()
    with tempfile.TemporaryDirectory() as tmp:
        write_checkpoint(Path(tmp) / "checkpoint", {"agent": agent.checkpoint_state()}, buffer)
        checkpoint_mb = sum(f.stat().st_size for f in Path(tmp).rglob("*") if f.is_file()) / 2**20
    after_checkpoint = rss_mb()
    report = {"algo": args.algo, "env": args.env, "buffer_transitions": args.size,
              "buffer_bytes_allocated": buffer.nbytes(), "fill_seconds": round(fill_s, 1),
              "peak_rss_mb": {"after_build": round(after_build), "after_fill": round(after_fill),
                              "after_updates": round(after_updates),
                              "after_checkpoint": round(after_checkpoint)},
              "checkpoint_mb": round(checkpoint_mb)}
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
