"""Where one gradient update's time goes, and how far it is from its matmul floor.

For each method and update path (eager, fused): the median time of one update at Hopper-v5
sizes (obs 11, act 3, 2x256 MLPs, batch 256) from random batches, and a torch.profiler
breakdown of the same updates by op, and of their matmuls by shape, each shape's GFLOP/s
beside a hot 256^3 GEMM timed in the same invocation. The matmul floor is the time of the
update's matmuls alone: every bmm/baddbmm/mm/addmm call the eager update makes (recorded
with its shapes by a dispatch hook), replayed back to back in a loop of their own, the best
of 50 loops. Its ratio to the update time is the figure issue 20 asks for (target <= 1.5x).
The fused graph can come in below it: Inductor computes the smallest matmuls (the critic's
1-wide output, the 14-wide input layers) inside its own fused loops, which the replay runs
as matmul calls.

    python benchmarks/profile_update.py --algos sac cprl --paths eager fused
    python benchmarks/profile_update.py --algos cprl --paths eager --top 25
    python benchmarks/profile_update.py --paths fused --inductor max_autotune=true \
        --inductor max_autotune_gemm_backends=CPP,ATEN   # Inductor's C++ GEMM against MKL

Run it on an idle machine: every number is a median over `--updates` updates after
`--warmup` (the fused path compiles in its first update, which is left out).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile
from torch.utils._python_dispatch import TorchDispatchMode

OBS, ACT = 11, 3
MATMULS = {"aten.bmm.default", "aten.baddbmm.default", "aten.mm.default",
           "aten.addmm.default"}
ADD_FIRST = {"aten.baddbmm.default", "aten.addmm.default"}


def parse_setting(item: str) -> tuple[str, object]:
    """An Inductor setting KEY=VALUE, true/false and integers typed; ValueError without "="."""
    key, sep, value = item.partition("=")
    if not sep or not key:
        raise ValueError(f"expected KEY=VALUE, got {item!r}")
    typed = {"true": True, "false": False}.get(value.lower(), value)
    if isinstance(typed, str) and typed.lstrip("-").isdigit():
        typed = int(typed)
    return key, typed


def make_agent(algo: str, fused: bool, batch: int, k: int, env: str = "Hopper-v5",
               obs: int = OBS, act: int = ACT, settings: dict | None = None):
    from cprl.registry import get, make_config

    overrides = {**(settings or {}), "fused_update": fused, "batch_size": batch}
    if k > 1:
        overrides["seeds"] = list(range(k))
    cfg = make_config(algo, env, 0, 10_000, overrides)
    return get(algo)(cfg, obs, act, list(range(k)), torch.device("cpu")), cfg


def random_batches(k: int, batch: int, n: int, obs: int = OBS, act: int = ACT):
    from cprl.buffer import Batch

    g = torch.Generator().manual_seed(0)
    return [Batch.from_parts(torch.randn(k, batch, obs, generator=g),
                             torch.rand(k, batch, act, generator=g) * 2 - 1,
                             torch.randn(k, batch, generator=g),
                             (torch.rand(k, batch, generator=g) < 0.01).float(),
                             torch.randn(k, batch, obs, generator=g)) for _ in range(n)]


def time_updates(agent, batches, streams) -> list[float]:
    times = []
    for batch in batches:
        t = time.perf_counter()
        metrics = agent.update(batch, streams)
        next(iter(metrics.values())).sum().item()  # the update is complete
        times.append(time.perf_counter() - t)
    return times


class RecordMatmuls(TorchDispatchMode):
    """Every matmul the update dispatches, with its arguments' shapes and strides."""

    def __init__(self):
        super().__init__()
        self.calls = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if str(func) in MATMULS:
            self.calls.append((func, [a.detach().clone() if isinstance(a, torch.Tensor)
                                      else a for a in args], dict(kwargs or {})))
        return func(*args, **(kwargs or {}))


def matmul_floor(agent, batch, streams, repeats: int) -> tuple[float, int, float]:
    """(seconds, number of matmuls, GFLOP) of one eager update's matmuls, replayed alone."""
    with RecordMatmuls() as rec:
        agent.update(batch, streams)
    flop = 0.0
    for func, args, _ in rec.calls:
        # baddbmm(bias, x, w) and addmm(bias, x, w) take the bias first
        a, b = (args[1], args[2]) if str(func) in ADD_FIRST else (args[0], args[1])
        flop += 2.0 * a.numel() * b.shape[-1]
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        for func, args, kwargs in rec.calls:
            func(*args, **kwargs)
        times.append(time.perf_counter() - t)
    return min(times), len(rec.calls), flop / 1e9  # a floor: the best of the repeats


def op_table(agent, batches, streams, top: int) -> tuple[list[dict], list[dict]]:
    """The top ops by self time per update, and the matmuls among them by shape."""
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        time_updates(agent, batches, streams)
    n = len(batches)
    rows = [{"op": e.key, "self_ms_per_update": e.self_cpu_time_total / 1e3 / n,
             "calls_per_update": e.count / n}
            for e in prof.key_averages()]
    rows.sort(key=lambda r: -r["self_ms_per_update"])
    return rows[:top], matmul_shapes(prof, n)


def matmul_shapes(prof, n: int) -> list[dict]:
    """Matmul time per update by shape (members x M x K x N) and its GFLOP/s: where the
    update's matmul time goes, to set beside a 256^3 GEMM timed in the same invocation."""
    rows = []
    for e in prof.key_averages(group_by_input_shape=True):
        name = f"aten.{e.key.split('::')[-1]}.default"
        if name not in MATMULS or not e.input_shapes:
            continue
        shapes = e.input_shapes[1:3] if name in ADD_FIRST else e.input_shapes[:2]
        (*members, m, k), n_out = shapes[0], shapes[1][-1]
        members = members[0] if members else 1
        ms = e.self_cpu_time_total / 1e3 / n
        flop = 2.0 * members * m * k * n_out * e.count / n
        rows.append({"op": e.key, "shape": f"{members}x{m}x{k}x{n_out}",
                     "calls_per_update": e.count / n, "ms_per_update": ms,
                     "gflop_per_s": flop / (ms * 1e6) if ms else 0.0})
    rows.sort(key=lambda r: -r["ms_per_update"])
    return rows


def gemm_rate(size: int = 256, loops: int = 500) -> float:
    """GFLOP/s of a hot size^3 GEMM (the same operands every call): best of 5."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    best = float("inf")
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(loops):
            a @ b
        best = min(best, time.perf_counter() - t)
    return 2.0 * size ** 3 * loops / best / 1e9


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    # lzsac's bonus reads the replay buffer's action histories, which random batches lack
    p.add_argument("--algos", nargs="+", default=["sac", "cprl"],
                   choices=["sac", "cprl", "rpc", "vib", "non_infonce", "non_cp"])
    p.add_argument("--paths", nargs="+", default=["eager", "fused"], choices=["eager", "fused"])
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--seeds", type=int, default=1, help="K seeds vectorized")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--warmup", type=int, default=20)
    p.add_argument("--updates", type=int, default=200)
    p.add_argument("--top", type=int, default=15)
    p.add_argument("--inductor", action="append", default=[], metavar="KEY=VALUE",
                   help="a torch._inductor.config setting for the fused path (true/false, "
                   "numbers and strings as written); the fused step's own options "
                   "(cprl.fused.inductor_options, e.g. cpp_wrapper) take precedence: "
                   "benchmarks/inductor_ab.py sets those")
    p.add_argument("--json", default="benchmarks/out/profile_update.json")
    args = p.parse_args(argv)
    import torch._inductor.config as inductor_config

    for item in args.inductor:
        try:
            key, typed = parse_setting(item)
        except ValueError as err:
            p.error(f"--inductor: {err}")
        setattr(inductor_config, key, typed)
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)

    from cprl.provenance import code_version, cpu_model
    from cprl.rng import SeedStreams

    out = {**code_version(), "cpu": cpu_model(), "threads": args.threads,
           "inductor": args.inductor,
           "torch": torch.__version__, "python": platform.python_version(),
           "batch": args.batch, "seeds": args.seeds, "results": []}
    batches = random_batches(args.seeds, args.batch, args.warmup + args.updates)
    for algo in args.algos:
        floor = None
        for path in args.paths:
            torch.manual_seed(0)
            agent, _ = make_agent(algo, path == "fused", args.batch, args.seeds)
            streams = SeedStreams(list(range(args.seeds)), torch.device("cpu"))
            time_updates(agent, batches[:args.warmup], streams)
            times = time_updates(agent, batches[args.warmup:], streams)
            update_ms = statistics.median(times) * 1e3
            if floor is None:  # the eager update's matmuls (the fused graph calls the same)
                ref, _ = make_agent(algo, False, args.batch, args.seeds)
                floor = matmul_floor(ref, batches[0], streams, 50)
            ops, shapes = op_table(agent, batches[args.warmup:args.warmup + 50], streams,
                                   args.top)
            row = {"algo": algo, "path": path, "update_ms": update_ms,
                   "matmul_floor_ms": floor[0] * 1e3, "matmuls": floor[1],
                   "gflop": floor[2], "x_floor": update_ms / (floor[0] * 1e3), "ops": ops,
                   "matmul_shapes": shapes}
            out["results"].append(row)
            print(f"\n{algo} ({path}): {update_ms:.2f} ms per update, matmul floor "
                  f"{floor[0] * 1e3:.2f} ms ({floor[1]} matmuls, {floor[2]:.3f} GFLOP): "
                  f"{row['x_floor']:.2f}x the floor")
            print("| op | self ms / update | calls / update |\n| --- | --- | --- |")
            for r in ops:
                print(f"| {r['op']} | {r['self_ms_per_update']:.3f} | "
                      f"{r['calls_per_update']:.1f} |")
            print("\n| matmul | shape | calls / update | ms / update | GFLOP/s |\n"
                  "| --- | --- | --- | --- | --- |")
            for r in shapes:
                print(f"| {r['op']} | {r['shape']} | {r['calls_per_update']:.1f} | "
                      f"{r['ms_per_update']:.3f} | {r['gflop_per_s']:.1f} |")
    out["gemm_256_gflop_per_s"] = gemm_rate()
    print(f"\nA hot 256^3 GEMM: {out['gemm_256_gflop_per_s']:.1f} GFLOP/s")
    print(f"\n{out['cpu']}, {args.threads} threads, torch {torch.__version__}")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
