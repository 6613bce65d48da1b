"""Throughput benchmark: env steps/s with one update per step, side by side with SB3 SAC.

Each measurement is a whole fresh process: `learning_starts` random steps, then `--steps`
env steps with one gradient update each; the rate counts only the second phase (evaluation
excluded). Our algos and Stable-Baselines3 SAC (same 2x256 networks, batch, update ratio and
thread count) alternate A B A B within one invocation, and the ratio is taken between medians.

    python benchmarks/throughput.py --env Hopper-v5 --algos sac cprl --steps 2000 --repeats 3
    python benchmarks/throughput.py --vectorized 5        # K seeds in one process vs separate

SB3 is an optional extra: pip install -c constraints-cpu.txt -e ".[bench]".
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def worker_ours(args) -> dict:
    from cprl.registry import make_config
    from cprl.train import train

    overrides = {"learning_starts": args.warmup, "log_every": args.steps, "eval_every":
                 args.warmup + args.steps, "eval_episodes": 1, "checkpoint_every": 10**9,
                 "threads": args.threads, "batch_size": args.batch, "device": args.device}
    if args.seeds > 1:
        overrides["seeds"] = list(range(args.seeds))
    # log_every = steps with learning_starts = warmup: one train row covers exactly the
    # updating phase. Warmup must be a multiple of steps for that; we enforce warmup = steps.
    cfg = make_config(args.algo, args.env, 0, args.warmup + args.steps, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        dirs = [Path(tmp) / f"s{s}" for s in cfg.seed_list]
        start = time.perf_counter()
        train(cfg, dirs, checkpoint_dir=Path(tmp) / "ckpt", progress=False)
        wall = time.perf_counter() - start
        import csv

        with open(dirs[0] / "train.csv") as f:
            rows = list(csv.DictReader(f))
    sps = float(rows[-1]["sps"])
    return {"impl": "ours", "algo": args.algo, "sps": sps, "seeds": args.seeds,
            "aggregate_sps": sps * args.seeds, "wall_s": wall}


def worker_sb3(args) -> dict:
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(args.threads or len(os.sched_getaffinity(0)))

    class Clock(BaseCallback):
        def __init__(self):
            super().__init__()
            self.t0 = self.t1 = None

        def _on_step(self) -> bool:
            if self.num_timesteps == args.warmup:
                self.t0 = time.perf_counter()
            if self.num_timesteps == args.warmup + args.steps:
                self.t1 = time.perf_counter()
            return True

    import gymnasium as gym

    model = SAC("MlpPolicy", gym.make(args.env), learning_starts=args.warmup,
                batch_size=args.batch, buffer_size=1_000_000, train_freq=1, gradient_steps=1,
                policy_kwargs={"net_arch": [256, 256]}, device=args.device, seed=0, verbose=0)
    clock = Clock()
    model.learn(args.warmup + args.steps, callback=clock)
    return {"impl": "sb3", "algo": "sb3_sac", "sps": args.steps / (clock.t1 - clock.t0),
            "seeds": 1, "aggregate_sps": args.steps / (clock.t1 - clock.t0)}


def run_worker(kind: str, algo: str, args, seeds: int = 1) -> dict:
    cmd = [sys.executable, __file__, "--worker", kind, "--algo", algo, "--env", args.env,
           "--steps", str(args.steps), "--threads", str(args.threads), "--batch",
           str(args.batch), "--device", args.device, "--seeds", str(seeds)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"worker {kind}/{algo} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def median(values):
    return statistics.median(values) if values else float("nan")


def compare_to_sb3(args) -> dict:
    results: dict[str, list[float]] = {a: [] for a in args.algos}
    results["sb3_sac"] = []
    for rep in range(args.repeats):
        for algo in args.algos:  # A B A B: each of ours, then SB3, every repeat
            results[algo].append(run_worker("ours", algo, args)["sps"])
            print(f"  repeat {rep + 1}: {algo:<12} {results[algo][-1]:7.1f} steps/s",
                  file=sys.stderr)
            if not args.no_sb3:
                results["sb3_sac"].append(run_worker("sb3", "sac", args)["sps"])
                print(f"  repeat {rep + 1}: {'sb3_sac':<12} {results['sb3_sac'][-1]:7.1f} "
                      "steps/s", file=sys.stderr)
    ref = median(results["sb3_sac"])
    table = {name: {"median_sps": median(v), "runs": v,
                    "ratio_to_sb3": median(v) / ref if ref == ref else None}
             for name, v in results.items() if v}
    return table


def compare_vectorized(args) -> dict:
    """K seeds in one process vs K separate single-seed processes run two at a time."""
    k, algo = args.vectorized, args.algos[0]
    rows = {"vectorized": [], "separate": []}
    for _ in range(args.repeats):
        # Whole-process wall time on both sides: K seeds x (warmup + steps) env steps.
        start = time.perf_counter()
        run_worker("ours", algo, args, seeds=k)
        rows["vectorized"].append(k * 2 * args.steps / (time.perf_counter() - start))
        start = time.perf_counter()
        cmd = [sys.executable, __file__, "--worker", "ours", "--algo", algo, "--env", args.env,
               "--steps", str(args.steps), "--threads", "1", "--batch", str(args.batch),
               "--device", args.device, "--seeds", "1"]
        pending = list(range(k))
        running = []
        while pending or running:
            while pending and len(running) < 2:
                pending.pop()
                running.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL))
            running[0].wait()
            running.pop(0)
        rows["separate"].append(k * 2 * args.steps / (time.perf_counter() - start))
    vec, sep = median(rows["vectorized"]), median(rows["separate"])
    return {"k": k, "algo": algo, "vectorized_aggregate_sps": vec,
            "separate_aggregate_sps": sep, "ratio": vec / sep, "runs": rows}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="Hopper-v5")
    p.add_argument("--algos", nargs="+", default=["sac", "cprl"])
    p.add_argument("--steps", type=int, default=2000, help="env steps with updates")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=0, help="torch threads, both sides (0: all)")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--device", default="cpu")
    p.add_argument("--no-sb3", action="store_true")
    p.add_argument("--vectorized", type=int, default=0, metavar="K")
    p.add_argument("--json", default="benchmarks/out/throughput.json")
    p.add_argument("--worker", choices=["ours", "sb3"], help=argparse.SUPPRESS)
    p.add_argument("--algo", help=argparse.SUPPRESS)
    p.add_argument("--seeds", type=int, default=1, help=argparse.SUPPRESS)
    args = p.parse_args()
    args.warmup = args.steps

    if args.worker:
        result = worker_ours(args) if args.worker == "ours" else worker_sb3(args)
        print(json.dumps(result))
        return

    meta = {"env": args.env, "steps": args.steps, "batch": args.batch, "threads": args.threads,
            "device": args.device, "cores": len(os.sched_getaffinity(0)),
            "command": " ".join(sys.argv)}
    if args.vectorized:
        report = {"meta": meta, "vectorized": compare_vectorized(args)}
        v = report["vectorized"]
        print(f"| {v['k']} seeds of {v['algo']} | aggregate env steps/s |\n| --- | --- |\n"
              f"| one vectorized process | {v['vectorized_aggregate_sps']:.1f} |\n"
              f"| separate processes, two at a time | {v['separate_aggregate_sps']:.1f} |\n"
              f"| ratio | {v['ratio']:.2f}x |")
    else:
        table = compare_to_sb3(args)
        report = {"meta": meta, "results": table}
        print(f"{args.env}, batch {args.batch}, one update per env step, "
              f"{args.steps} steps after learning starts, median of {args.repeats}:\n")
        print("| impl | env steps/s | ratio to SB3 SAC |\n| --- | --- | --- |")
        for name, row in table.items():
            ratio = "" if row["ratio_to_sb3"] is None else f"{row['ratio_to_sb3']:.2f}x"
            print(f"| {name} | {row['median_sps']:.1f} | {ratio} |")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
