"""Where a whole `cprl-train` process spends its time: start, imports, setup, each phase of
Algorithm C1's loop (cprl/train.py names them), the first update (compile) and the exit.

One fresh process per measurement, as throughput.py: the phases are wrapped in timers, the
training itself is unchanged. Prints per-env-step milliseconds of each phase after the first
update, and the fixed costs in seconds.

    python benchmarks/loop_breakdown.py --algo sac --steps 4000
    python benchmarks/loop_breakdown.py --algo cprl --steps 4000 --set fused_update=true

Run it on idle cores: the numbers are wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PHASES = ("_choose_actions", "_step_envs", "_sample_batch", "update", "_evaluate_and_save",
          "_save_checkpoint", "write_rows")


def worker(args) -> dict:
    t_start = time.perf_counter()
    import torch

    from cprl import registry
    from cprl import train as train_mod
    t_imports = time.perf_counter()
    cls = registry.get(args.algo)
    totals = {name: 0.0 for name in PHASES}
    counts = {name: 0 for name in PHASES}
    first_update = {}

    def timed(name, fn):
        def wrapper(*a, **kw):
            t = time.perf_counter()
            out = fn(*a, **kw)
            if name == "update":
                if not first_update:  # the compile: its values complete, kept apart
                    for v in out.values():
                        v.sum().item()
                    first_update["s"] = time.perf_counter() - t
                    first_update["gc_s"], first_update["gc_n"] = gc_time["s"], gc_time["n"]
                    return out
            totals[name] += time.perf_counter() - t
            counts[name] += 1
            return out
        return wrapper

    import gc
    gc_time = {"s": 0.0, "n": 0, "t0": 0.0}

    def on_gc(phase, info):  # Python's cyclic collector, charged to whichever phase ran it
        if phase == "start":
            gc_time["t0"] = time.perf_counter()
        else:
            gc_time["s"] += time.perf_counter() - gc_time["t0"]
            gc_time["n"] += 1
    gc.callbacks.append(on_gc)
    for name in PHASES[:3] + PHASES[4:6]:
        setattr(train_mod, name, timed(name, getattr(train_mod, name)))
    cls.update = timed("update", cls.update)
    train_mod._UpdateStats.write_rows = timed("write_rows", train_mod._UpdateStats.write_rows)
    overrides = {"learning_starts": args.warmup, "log_every": 1000, "eval_every": args.steps,
                 "eval_episodes": 1, "checkpoint_every": 10**9, "tensorboard": False,
                 "threads": args.threads}
    overrides.update(args.set)
    cfg = registry.make_config(args.algo, args.env, 0, args.steps, overrides)
    t_cfg = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        t_train = time.perf_counter()
        train_mod.train(cfg, [Path(tmp) / "s0"], checkpoint_dir=Path(tmp) / "ckpt",
                        progress=False)
        t_end = time.perf_counter()
    import resource

    max_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    loop = sum(totals.values()) + first_update.get("s", 0.0)
    return {"algo": args.algo, "fused": cfg.uses_fused_update, "threads": torch.get_num_threads(),
            "imports_s": t_imports - t_start, "config_s": t_cfg - t_imports,
            "train_s": t_end - t_train, "first_update_s": first_update.get("s", 0.0),
            "setup_and_other_s": (t_end - t_train) - loop,
            "phase_s": totals, "phase_calls": counts, "gc_s": gc_time["s"],
            "gc_collections": gc_time["n"], "gc_s_to_first_update": first_update.get("gc_s", 0),
            "gc_collections_to_first_update": first_update.get("gc_n", 0), "max_rss_mb": max_rss_mb}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algo", default="sac")
    p.add_argument("--env", default="Hopper-v5")
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--warmup", type=int, default=1000)
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--cache", default="", help="TORCHINDUCTOR_CACHE_DIR (default: Inductor's)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        from cprl.config import parse_set_args

        args.set = parse_set_args(args.set)
        print(json.dumps(worker(args)))
        return
    cmd = [sys.executable, __file__, "--worker", "--algo", args.algo, "--env", args.env,
           "--steps", str(args.steps), "--warmup", str(args.warmup), "--threads",
           str(args.threads)] + [x for kv in args.set for x in ("--set", kv)]
    env = dict(os.environ)
    if args.cache:
        env["TORCHINDUCTOR_CACHE_DIR"] = args.cache
    start = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    process_s = time.perf_counter() - start
    if out.returncode:
        raise SystemExit(out.stderr[-3000:])
    r = json.loads(out.stdout.strip().splitlines()[-1])
    updates = r["phase_calls"]["update"] or 1
    steps = args.steps
    print(f"{args.algo} ({'fused' if r['fused'] else 'eager'}), {args.env}, {steps} steps, "
          f"{r['threads']} thread(s): whole process {process_s:.1f} s")
    print(f"  interpreter start + imports {r['imports_s']:.2f} s (imports measured inside), "
          f"exit and the rest {process_s - r['imports_s'] - r['config_s'] - r['train_s']:.2f} s")
    print(f"  first update {r['first_update_s']:.2f} s; setup, eval, other "
          f"{r['setup_and_other_s']:.2f} s")
    for name, total in r["phase_s"].items():
        n = r["phase_calls"][name]
        if n:
            print(f"  {name:<20} {total:7.2f} s  {n:6d} calls  {1e3 * total / n:7.3f} ms/call")
    print(f"  Python's garbage collector: {r['gc_collections']} collections, {r['gc_s']:.2f} s; "
          f"{r['gc_collections_to_first_update']} of them, "
          f"{r['gc_s_to_first_update']:.2f} s, up to the first update's end; "
          f"peak memory {r['max_rss_mb']:.0f} MB")
    print(f"  per update-step: update {1e3 * r['phase_s']['update'] / updates:.3f} ms")
    print(json.dumps({"process_s": process_s, **r}))


if __name__ == "__main__":
    main()
