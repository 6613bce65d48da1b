"""Throughput benchmark: whole-process training time, ours side by side with SB3 and SBX SAC.

One measurement is one fresh process (interpreter start, imports, env, networks, training,
exit), timed from outside: `--warmup` uniform-random env steps, then one gradient update per
env step up to `--steps` env steps in all, no evaluation. Every implementation runs once per
repeat, in the same order each repeat (A B C A B C), and ratios are between medians.

    python benchmarks/throughput.py --steps 3000 10000 --repeats 3 --algos sac cprl
    python benchmarks/throughput.py --steps 2000 --algos sac --peers sb3 --repeats 5
    python benchmarks/throughput.py --steps 3000 --algos sac cprl --paths eager fused
    python benchmarks/throughput.py --vectorized 5 --algos cprl   # K seeds in one process

The peers have our sizes: 2x256 ReLU MLPs, batch 256, buffer 1M, learning starts after
`--warmup` random steps, one update per env step, twin critics, automatic temperature.

- `sb3`: Stable-Baselines3 SAC (PyTorch, eager), with `--threads` torch threads.
- `sbx`: SBX SAC (the `sbx-rl` package: JAX, the whole update jit-compiled by XLA).

Compilation is reported apart. Each worker times its first update (where XLA, or
torch.compile on a fused path, compiles) and its later updates. An implementation that
compiles runs twice per repeat: with a cold cache (a fresh, empty cache folder) and with a
warm one (a folder that an untimed run filled first). The main table uses the warm runs; an
eager implementation has no cache, and its one run serves both.

`--threads N` pins every worker to the same N cores (and gives torch N threads), so JAX's
thread pool gets the same cores as PyTorch's; 0 (the default) leaves every core to each.
SB3 and SBX are optional: pip install -c constraints-cpu.txt -e ".[bench]".

The floor (issue 29) is what the run cannot go below on this CPU: its updates' matmul FLOPs
(every bmm/baddbmm/mm/addmm of one eager update, counted by profile_update.py's dispatch
hook) at the GEMM rate of a 256x256x256 fp32 matmul, plus the env's own steps (gym.make's
env, random actions, resets included). Both rates are measured in this invocation, before
and after the runs, at the workers' thread count; the faster of the two counts. `x floor`
is the whole process over it. SB3 and SBX SAC get sac's floor.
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

PEERS = ("sb3", "sbx")
PEER_NAMES = {"sb3": "sb3_sac", "sbx": "sbx_sac"}


# ----------------------------------------------------------------------------- workers
# Each worker trains once in this process and prints one JSON line: its first update's time
# and the rate of the updates after it. The parent adds the whole process's wall time.

class UpdateClock:
    """Times of the first update and of everything after it, from three marks: after env
    step warmup+1 (before the first update), after the first update, at the end."""

    def __init__(self):
        self.before_first = self.after_first = self.end = None

    def result(self, steps: int, warmup: int) -> dict:
        later_updates = steps - warmup - 1
        return {"first_update_s": self.after_first - self.before_first,
                "steady_updates_per_s": later_updates / (self.end - self.after_first)}


def worker_ours(args) -> dict:
    from cprl import registry
    from cprl.train import train

    clock, cls = UpdateClock(), registry.get(args.algo)
    plain_update = cls.update

    def timed_update(agent, batch, streams):
        if clock.before_first is None:
            clock.before_first = time.perf_counter()
            metrics = plain_update(agent, batch, streams)
            for value in metrics.values():  # the first update is complete, values included
                value.sum().item()
            clock.after_first = clock.end = time.perf_counter()
            return metrics
        metrics = plain_update(agent, batch, streams)
        clock.end = time.perf_counter()  # after the last update: the final evaluation is out
        return metrics

    cls.update = timed_update
    # One evaluation episode at the end (train() always evaluates the last step): inside
    # the process time, outside the update clock. SB3 and SBX do not evaluate.
    overrides = {"learning_starts": args.warmup, "log_every": args.steps,
                 "eval_every": args.steps, "eval_episodes": 1, "checkpoint_every": 10**9,
                 "threads": args.threads, "batch_size": args.batch, "device": args.device,
                 "tensorboard": False}
    overrides.update(args.set)
    if args.seeds > 1:
        overrides["seeds"] = list(range(args.seeds))
    cfg = registry.make_config(args.algo, args.env, 0, args.steps, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        dirs = [Path(tmp) / f"s{s}" for s in cfg.seed_list]
        train(cfg, dirs, checkpoint_dir=Path(tmp) / "ckpt", progress=False)
    return {"impl": "ours", "algo": args.algo, "seeds": args.seeds,
            **clock.result(args.steps, args.warmup)}


def _peer_callback(base_class, clock: UpdateClock, warmup: int, steps: int):
    """An SB3-API callback that sets the clock's marks (SB3 and SBX share the API: the first
    update runs after env step warmup+1 has been collected)."""

    class Marks(base_class):
        def _on_step(self) -> bool:
            t, n = time.perf_counter(), self.num_timesteps
            if n == warmup + 1:
                clock.before_first = t
            elif n == warmup + 2:
                clock.after_first = t  # (includes one env step, as every later step does)
            if n == steps:
                clock.end = t
            return True

    return Marks()


def peer_kwargs(args) -> dict:
    return {"learning_starts": args.warmup, "batch_size": args.batch, "buffer_size": 1_000_000,
            "train_freq": 1, "gradient_steps": 1, "policy_kwargs": {"net_arch": [256, 256]},
            "seed": 0, "verbose": 0}


def worker_sb3(args) -> dict:
    import gymnasium as gym
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(args.threads or len(os.sched_getaffinity(0)))
    clock = UpdateClock()
    model = SAC("MlpPolicy", gym.make(args.env), device=args.device, **peer_kwargs(args))
    model.learn(args.steps, callback=_peer_callback(BaseCallback, clock, args.warmup,
                                                   args.steps))
    return {"impl": "sb3", "algo": "sac", "seeds": 1, **clock.result(args.steps, args.warmup)}


def worker_sbx(args) -> dict:
    import gymnasium as gym
    import jax
    from sbx import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    clock = UpdateClock()
    model = SAC("MlpPolicy", gym.make(args.env), **peer_kwargs(args))
    model.learn(args.steps, callback=_peer_callback(BaseCallback, clock, args.warmup,
                                                   args.steps))
    return {"impl": "sbx", "algo": "sac", "seeds": 1, "jax": jax.__version__,
            "jax_devices": [str(d) for d in jax.devices()],
            **clock.result(args.steps, args.warmup)}


WORKERS = {"ours": worker_ours, "sb3": worker_sb3, "sbx": worker_sbx}


# ----------------------------------------------------------------------------- the parent

def compiles(impl: str, algo: str, settings: dict, env: str, steps: int, warmup: int) -> bool:
    """Whether this implementation compiles at its first update (and so has a cache): for
    ours, the update path that the worker's config resolves to (fused_update may be auto)."""
    if impl != "ours":
        return impl == "sbx"
    from cprl import registry

    settings = {"learning_starts": warmup, **settings}
    return registry.make_config(algo, env, 0, steps, settings,
                                check_env=False).uses_fused_update


def implementations(args) -> list[tuple[str, str, dict, str]]:
    """(impl, algo, config keys for our runs, table name): each of ours on each --paths
    value (its own config default when none is given), then the peers."""
    ours = []
    for algo in args.algos:
        if not args.paths:
            ours.append(("ours", algo, dict(args.set), algo))
        for path in args.paths:
            if algo == "lzsac" and path == "fused":
                continue  # lzsac has no fused update
            fused = "true" if path == "fused" else "false"
            ours.append(("ours", algo, {**args.set, "fused_update": fused}, f"{algo} ({path})"))
    return ours + [(p, "sac", {}, PEER_NAMES[p]) for p in args.peers]  # sac's floor too


def cache_env(folder: Path) -> dict:
    """Point every compiler cache at `folder`: torch.compile's (Inductor: FX graphs,
    AOTAutograd, C++ kernels) and JAX's persistent cache (every compiled program kept)."""
    return {"TORCHINDUCTOR_CACHE_DIR": str(folder / "inductor"),
            "JAX_COMPILATION_CACHE_DIR": str(folder / "jax"),
            "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
            "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}


def run_worker(impl: str, algo: str, args, steps: int, cache: Path, seeds: int = 1,
               threads: int | None = None, settings: dict | None = None) -> dict:
    threads = args.threads if threads is None else threads
    cmd = [sys.executable, __file__, "--worker", impl, "--algo", algo, "--env", args.env,
           "--steps", str(steps), "--warmup", str(args.warmup), "--threads", str(threads),
           "--batch", str(args.batch), "--device", args.device, "--seeds", str(seeds)]
    for key, value in (args.set if settings is None else settings).items():
        cmd += ["--set", f"{key}={value}"]
    env = {**os.environ, **cache_env(cache)}
    if threads:
        env["OMP_NUM_THREADS"] = str(threads)
    preexec = (lambda: os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:threads])) \
        if threads else None
    start = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env,
                         preexec_fn=preexec)
    wall = time.perf_counter() - start
    if out.returncode != 0:
        raise SystemExit(f"throughput: worker {impl}/{algo} failed:\n{out.stderr[-3000:]}")
    return {**json.loads(out.stdout.strip().splitlines()[-1]), "process_s": wall}


def gemm_gflops(threads: int, n: int = 256) -> float:
    """fp32 n x n x n matmul rate with `threads` torch threads: best of 7 loops of 200."""
    import torch

    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(50):
        a @ b
    best = float("inf")
    for _ in range(7):
        t = time.perf_counter()
        for _ in range(200):
            a @ b
        best = min(best, (time.perf_counter() - t) / 200)
    return 2.0 * n ** 3 / best / 1e9


def env_step_s(env_id: str, steps: int = 3000) -> float:
    """Seconds per step of the plain env (gym.make), uniform-random actions, resets counted."""
    import gymnasium as gym
    import numpy as np

    env = gym.make(env_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(steps)]
    t = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(np.asarray(a))
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - t
    env.close()
    return elapsed / steps


def update_gflop(algo: str, env_id: str, batch: int, settings: dict) -> float | None:
    """Matmul GFLOP of one eager update of `algo` at the env's sizes (None for lzsac: its
    bonus reads action histories that random batches lack)."""
    if algo == "lzsac":
        return None
    import gymnasium as gym
    import numpy as np
    import torch
    from profile_update import make_agent, matmul_floor, random_batches

    from cprl.rng import SeedStreams

    env = gym.make(env_id)
    obs, act = int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))
    env.close()
    keys = {k: v for k, v in settings.items() if k != "fused_update"}
    agent, _ = make_agent(algo, False, batch, 1, env_id, obs, act, keys)
    streams = SeedStreams([0], torch.device("cpu"))
    return matmul_floor(agent, random_batches(1, batch, 1, obs, act)[0], streams, 1)[2]


def measure_floor_rates(args) -> dict:
    threads = args.threads or len(os.sched_getaffinity(0))
    return {"threads": threads, "gemm_gflops": gemm_gflops(threads),
            "env_step_ms": 1e3 * env_step_s(args.env)}


def add_floors(table: dict, args, steps: int, rates: list[dict], gflops: dict) -> None:
    """Each row's floor and its ratio to it (see the module docstring)."""
    gemm = max(r["gemm_gflops"] for r in rates)
    env_ms = min(r["env_step_ms"] for r in rates)
    updates = steps - args.warmup
    for row in table.values():
        flop = gflops.get(row.get("algo_for_floor"))
        if flop is None:
            row["floor_s"] = row["x_floor"] = None
            continue
        row["floor_s"] = updates * flop / gemm + steps * env_ms / 1e3
        row["x_floor"] = row["process_s"] / row["floor_s"]
        row["floor_parts"] = {"update_gflop": flop, "gemm_gflops": gemm,
                              "env_step_ms": env_ms, "updates": updates}
        # What a ratio over a peer asks of the floor ratio: at the peer's time, the run would
        # be this many times its own floor (issue 29's targets over SBX, read off directly).
        row["x_floor_at_peer_time"] = {peer: table[peer]["process_s"] / row["floor_s"]
                                       for peer in PEER_NAMES.values() if peer in table}


def median(values):
    return statistics.median(values) if values else float("nan")


def measure(args, steps: int, scratch: Path) -> dict:
    """Every implementation, `--repeats` times, alternating; cold and warm for compilers."""
    impls = implementations(args)
    runs: dict[str, dict[str, list[dict]]] = {}

    def warm_cache(name: str) -> Path:  # no spaces: Inductor's compiler command splits on them
        return scratch / ("warm-" + "".join(c if c.isalnum() else "_" for c in name))

    for impl, algo, settings, name in impls:
        runs[name] = {"warm": [], "cold": [], "algo": algo, "settings": settings}
        if compiles(impl, algo, settings, args.env, steps, args.warmup):
            # fill the warm cache, untimed
            run_worker(impl, algo, args, steps, warm_cache(name), settings=settings)
    for rep in range(args.repeats):
        for impl, algo, settings, name in impls:
            compiled = compiles(impl, algo, settings, args.env, steps, args.warmup)
            kinds = ("cold", "warm") if compiled else ("warm",)
            for kind in kinds:
                cache = (warm_cache(name) if kind == "warm"
                         else Path(tempfile.mkdtemp(dir=scratch, prefix="cold-")))
                row = run_worker(impl, algo, args, steps, cache, settings=settings)
                runs[name][kind].append(row)
                print(f"  {steps} steps, repeat {rep + 1}: {name:<12} {kind}: "
                      f"{row['process_s']:7.1f} s (first update {row['first_update_s']:.2f} s, "
                      f"then {row['steady_updates_per_s']:.1f} updates/s)", file=sys.stderr)
    return summarize(runs)


def summarize(runs: dict[str, dict[str, list[dict]]]) -> dict:
    """Medians per implementation, and each implementation's speed-up over each peer
    (peer's median process time / its own)."""
    table = {}
    for name, kinds in runs.items():
        warm = kinds["warm"]
        table[name] = {
            "algo_for_floor": kinds.get("algo"),
            "process_s": median([r["process_s"] for r in warm]),
            "first_update_s": median([r["first_update_s"] for r in warm]),
            "steady_updates_per_s": median([r["steady_updates_per_s"] for r in warm]),
            "cold_process_s": median([r["process_s"] for r in kinds["cold"]]) if kinds["cold"]
            else None,
            "cold_first_update_s": (median([r["first_update_s"] for r in kinds["cold"]])
                                    if kinds["cold"] else None),
            "runs": {"warm": kinds["warm"], "cold": kinds["cold"]}}
    for row in table.values():
        row["speedup"] = {peer: table[peer]["process_s"] / row["process_s"]
                          for peer in PEER_NAMES.values() if peer in table}
    return table


def markdown(table: dict, steps: int, args) -> str:
    peers = [p for p in PEER_NAMES.values() if p in table]
    floors = any(row.get("x_floor") for row in table.values())
    cols = (["implementation", "whole process (s)"] + [f"× {p}" for p in peers]
            + ["first update (s)", "later updates/s"] + (["floor (s)", "× floor"] if floors
                                                         else []))
    lines = [f"{args.env}, {steps:,} env steps ({args.warmup:,} random, then one update per "
             f"step), median of {args.repeats} whole processes, warm caches:", "",
             "| " + " | ".join(cols) + " |", "| " + " | ".join(["---"] * len(cols)) + " |"]
    for name, row in table.items():
        cells = ([name, f"{row['process_s']:.1f}"] + [f"{row['speedup'][p]:.2f}×" for p in peers]
                 + [f"{row['first_update_s']:.2f}", f"{row['steady_updates_per_s']:.1f}"])
        if floors:
            cells += ([f"{row['floor_s']:.1f}", f"{row['x_floor']:.2f}×"] if row.get("x_floor")
                      else ["–", "–"])
        lines.append("| " + " | ".join(cells) + " |")
    parts = next((r["floor_parts"] for r in table.values() if r.get("floor_parts")), None)
    if parts:
        lines += ["", f"Floor: {parts['updates']:,} updates x the method's matmul GFLOP per "
                  f"update at {parts['gemm_gflops']:.1f} GFLOP/s (256^3 fp32 GEMM, "
                  f"{args.threads or 'all'} thread(s)), plus {steps:,} env steps at "
                  f"{parts['env_step_ms']:.3f} ms; GFLOP per update: "
                  + ", ".join(f"{a} {g:.3f}" for a, g in sorted(args.gflops.items())
                              if g is not None) + "."]
    at_peer = {}  # one line per peer: the floor ratio of each method's floor at its time
    for row in table.values():
        for peer, ratio in (row.get("x_floor_at_peer_time") or {}).items():
            at_peer.setdefault(peer, {})[row["algo_for_floor"]] = ratio
    for peer, ratios in at_peer.items():
        lines += ["",
            f"At {peer}'s time ({table[peer]['process_s']:.1f} s) a run is "
            + ", ".join(f"{r:.2f}× the {a} floor" for a, r in sorted(ratios.items()))
            + f"; to be x times as fast as {peer}, a run must come within that ratio / x of "
            "its floor."]
    compiled = {n: r for n, r in table.items() if r["cold_process_s"] is not None}
    if compiled:
        lines += ["", "Compilation (cold: an empty cache folder; warm: one an earlier run filled):",
                  "", "| implementation | first update, cold (s) | first update, warm (s) | "
                  "whole process, cold (s) | whole process, warm (s) |",
                  "| --- | --- | --- | --- | --- |"]
        for name, r in compiled.items():
            lines.append(f"| {name} | {r['cold_first_update_s']:.2f} | {r['first_update_s']:.2f}"
                         f" | {r['cold_process_s']:.1f} | {r['process_s']:.1f} |")
    return "\n".join(lines)


def compare_vectorized(args, steps: int, scratch: Path) -> dict:
    """K seeds in one process against K single-seed processes run two at a time (one thread
    each), aggregate env steps per second over whole processes on both sides."""
    k, algo = args.vectorized, args.algos[0]
    rows = {"vectorized": [], "separate": []}
    for _ in range(args.repeats):
        start = time.perf_counter()
        run_worker("ours", algo, args, steps, scratch / "vec", seeds=k)
        rows["vectorized"].append(k * steps / (time.perf_counter() - start))
        start = time.perf_counter()
        pending, running = list(range(k)), []
        cmd = [sys.executable, __file__, "--worker", "ours", "--algo", algo, "--env",
               args.env, "--steps", str(steps), "--warmup", str(args.warmup), "--threads",
               "1", "--batch", str(args.batch), "--device", args.device, "--seeds", "1"]
        for key, value in args.set.items():
            cmd += ["--set", f"{key}={value}"]
        env = {**os.environ, **cache_env(scratch / "vec"), "OMP_NUM_THREADS": "1"}
        while pending or running:
            while pending and len(running) < 2:
                pending.pop()
                running.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, env=env))
            running[0].wait()
            running.pop(0)
        rows["separate"].append(k * steps / (time.perf_counter() - start))
    vec, sep = median(rows["vectorized"]), median(rows["separate"])
    return {"k": k, "algo": algo, "steps": steps, "vectorized_aggregate_sps": vec,
            "separate_aggregate_sps": sep, "ratio": vec / sep, "runs": rows}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="Hopper-v5")
    p.add_argument("--algos", nargs="+", default=["sac", "cprl"])
    p.add_argument("--peers", nargs="*", default=list(PEERS), choices=PEERS)
    p.add_argument("--steps", nargs="+", type=int, default=[3000, 10000],
                   help="env steps per run, random warm-up included (one table per value)")
    p.add_argument("--warmup", type=int, default=1000, help="uniform-random env steps first")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=0, help="cores and torch threads, every "
                   "implementation (0: all cores)")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--device", default="cpu")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a config key for our runs, e.g. --set hidden_size=64")
    p.add_argument("--paths", nargs="*", default=[], choices=["eager", "fused"],
                   help="run each of ours on these update paths (fused_update false/true), "
                   "side by side; none: each method's config default")
    p.add_argument("--vectorized", type=int, default=0, metavar="K")
    p.add_argument("--json", default="benchmarks/out/throughput.json")
    p.add_argument("--worker", choices=list(WORKERS), help=argparse.SUPPRESS)
    p.add_argument("--algo", help=argparse.SUPPRESS)
    p.add_argument("--seeds", type=int, default=1, help=argparse.SUPPRESS)
    args = p.parse_args()
    from cprl.config import parse_set_args
    from cprl.errors import ConfigError

    try:
        args.set = parse_set_args(args.set)  # strings, validated by the Config in each run
    except ConfigError as err:
        raise SystemExit(f"throughput: {err}") from None

    if args.worker:
        args.steps = args.steps[0]
        print(json.dumps(WORKERS[args.worker](args)))
        return

    for steps in args.steps:
        if steps <= args.warmup + 1:
            raise SystemExit(f"throughput: --steps {steps}: must exceed --warmup + 1 "
                             f"({args.warmup + 1})")
    import torch

    from cprl.provenance import code_version, cpu_model

    meta = {**code_version(), "env": args.env, "warmup": args.warmup, "batch": args.batch,
            "threads": args.threads, "device": args.device,
            "cores": len(os.sched_getaffinity(0)), "cpu": cpu_model(),
            "torch": torch.__version__, "set": args.set, "command": " ".join(sys.argv)}
    print(f"throughput: {meta['cpu']}, {meta['cores']} cores, torch {meta['torch']}",
          file=sys.stderr)
    report: dict = {"meta": meta, "lengths": {}}
    rates = [measure_floor_rates(args)]
    args.gflops = {algo: update_gflop(algo, args.env, args.batch, args.set)
                   for algo in sorted(set(args.algos) | ({"sac"} if args.peers else set()))}
    print(f"throughput: floor rates before the runs: {rates[0]}, GFLOP per update "
          f"{args.gflops}", file=sys.stderr)
    tables = {}
    with tempfile.TemporaryDirectory(prefix="cprl-throughput-") as tmp:
        scratch = Path(tmp)
        for steps in args.steps:
            if args.vectorized:
                v = compare_vectorized(args, steps, scratch)
                report["lengths"][str(steps)] = {"vectorized": v}
                print(f"\n{args.env}, {steps:,} env steps per seed, median of {args.repeats}:\n"
                      f"\n| {v['k']} seeds of {v['algo']} | aggregate env steps/s |\n"
                      f"| --- | --- |\n| one vectorized process | "
                      f"{v['vectorized_aggregate_sps']:.1f} |\n| separate processes, two at a "
                      f"time | {v['separate_aggregate_sps']:.1f} |\n| ratio | {v['ratio']:.2f}× |")
                continue
            tables[steps] = measure(args, steps, scratch)
    if tables:
        rates.append(measure_floor_rates(args))
        print(f"throughput: floor rates after the runs: {rates[1]}", file=sys.stderr)
        report["floor_rates"] = rates
        report["update_gflop"] = args.gflops
    for steps, table in tables.items():
        add_floors(table, args, steps, rates, args.gflops)
        report["lengths"][str(steps)] = table
        print("\n" + markdown(table, steps, args))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
