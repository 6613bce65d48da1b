"""Two default runs on one machine: thread policies side by side (issue 12, item 1).

For each policy, in one invocation: run A alone, run B alone, then A and B started together.
Each run is a whole fresh `cprl-train` process (sac on InvertedPendulum-v5 by default, the
same work every time), and its time is the process's wall time.

- `alone`: A's time alone, relative to policy `cores` (today's default) alone: >= 0.9 wanted.
- `pair`: the two alone times summed over the wall time of the pair: the aggregate of two runs
  side by side relative to one after the other: >= 0.8 wanted.

Policies:
- `cores`: one torch thread per core of the affinity mask and OpenMP's own wait policy
  (threads spin before they sleep): the old default;
- `one`: one thread;
- `passive`: one thread per core with OMP_WAIT_POLICY=PASSIVE (threads sleep at once);
- `spin10k`: one thread per core, GOMP_SPINCOUNT=10000 (spin briefly, then sleep);
- `default`: whatever `threads: 0` does now (the harness's default), nothing else set: the
  cores shared among the live cprl runs (cprl/cores.py), so one thread each for a pair on 2
  cores and every core for a run alone.

    python benchmarks/threads.py --repeats 2 --json benchmarks/out/threads.json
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

POLICIES = {
    "cores": ({}, ["--set", f"threads={len(os.sched_getaffinity(0))}"]),
    "one": ({}, ["--set", "threads=1"]),
    "passive": ({"OMP_WAIT_POLICY": "PASSIVE"},
                ["--set", f"threads={len(os.sched_getaffinity(0))}"]),
    # GNU OpenMP spins GOMP_SPINCOUNT times (300,000 by default) before it sleeps; a short spin
    # keeps most of the wake-up speed of spinning without burning a shared core for long.
    "spin10k": ({"GOMP_SPINCOUNT": "10000"},
                ["--set", f"threads={len(os.sched_getaffinity(0))}"]),
    "default": ({}, []),
}


def command(args, out: Path, seed: int, policy: str) -> tuple[list[str], dict]:
    extra_env, flags = POLICIES[policy]
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS",
                                                            "OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    env.update(extra_env)
    cmd = ["cprl-train", "--algo", args.algo, "--env", args.env, "--seed", str(seed),
           "--steps", str(args.steps), "--out", str(out), "--quiet",
           "--set", f"learning_starts={args.learning_starts}", "--set", "eval_episodes=1",
           "--set", f"eval_every={args.steps}", "--set", f"checkpoint_every={args.steps}",
           *flags]
    return cmd, env


def timed(jobs: list[tuple[list[str], dict]]) -> list[float]:
    """Start every job at once; each one's wall time."""
    start = time.perf_counter()
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True) for cmd, env in jobs]
    times = []
    for p in procs:
        _, err = p.communicate()
        if p.returncode != 0:
            raise RuntimeError(err)
        times.append(time.perf_counter() - start)
    return times


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algo", default="sac")
    p.add_argument("--env", default="InvertedPendulum-v5")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--learning-starts", type=int, default=500)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--policies", nargs="+", default=list(POLICIES), choices=list(POLICIES))
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    raw: dict[str, dict[str, list[float]]] = {k: {"a": [], "b": [], "pair": []}
                                              for k in args.policies}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):  # policies interleaved, so drift hits them all alike
            for policy in args.policies:
                folder = Path(tmp) / f"{policy}{r}"
                a = timed([command(args, folder / "a", 0, policy)])[0]
                b = timed([command(args, folder / "b", 1, policy)])[0]
                pair = max(timed([command(args, folder / "pa", 0, policy),
                                  command(args, folder / "pb", 1, policy)]))
                raw[policy]["a"].append(a)
                raw[policy]["b"].append(b)
                raw[policy]["pair"].append(pair)
                print(f"{policy:8s} repeat {r}: A alone {a:6.1f} s, B alone {b:6.1f} s, "
                      f"together {pair:6.1f} s", file=sys.stderr, flush=True)
    base = statistics.median(raw["cores"]["a"]) if "cores" in raw else None
    rows = []
    print(f"\n{args.algo} on {args.env}, {args.steps} steps per run, median of {args.repeats}; "
          f"{len(os.sched_getaffinity(0))} cores\n")
    print("| policy | A alone (s) | alone vs `cores` | A + B one after the other (s) | "
          "A + B together (s) | aggregate ratio |")
    print("| --- | --- | --- | --- | --- | --- |")
    for policy, t in raw.items():
        a, b, pair = (statistics.median(t[k]) for k in ("a", "b", "pair"))
        row = {"policy": policy, "alone_s": a, "sequential_s": a + b, "together_s": pair,
               "alone_vs_cores": (base / a) if base else None,
               "aggregate_ratio": (a + b) / pair, "raw": t}
        rows.append(row)
        rel = f"{row['alone_vs_cores']:.2f}×" if base else "n/a"
        print(f"| {policy} | {a:.1f} | {rel} | {a + b:.1f} | {pair:.1f} | "
              f"{row['aggregate_ratio']:.2f}× |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
