"""Rendering speed: seconds per 1000-step episode at 320x240 with `cprl-render`, where the
time goes, and the time the report's gait animations add.

    python benchmarks/render_speed.py                        # a 1000-step HalfCheetah-v5 episode
    python benchmarks/render_speed.py --run RUN_DIR --episode 0
    python benchmarks/render_speed.py --report results/repro # the report's added time

**Episode** (default): a HalfCheetah-v5 episode (it never terminates, so it is always 1000
steps) from an open-loop periodic policy, written as a run folder in the trainer's format
(or `--run` for a real run). Each measurement runs in a fresh process, so a GL context, its
settings and Mesa's thread count (`LP_NUM_THREADS`) start clean:

- `cprl-render (mp4)`: the whole command, end to end (replay, render, caption, encode), on
  the full episode: the number docs/performance.md quotes.
- the parts, per frame, on `--frames` frames (default 200), scaled to 1000: the checked
  replay (physics only); drawing with the settings `cprl-render` uses (`RenderSettings()`:
  4x multisampling, a 1024 shadow map); with MuJoCo's defaults (4096 shadow map); without
  shadows and reflections; without multisampling; at Gymnasium's default 480x480; with one
  llvmpipe thread; Gymnasium's own `env.render()` (a fresh renderer at 320x240 inside
  `gym.make(..., render_mode="rgb_array")`), the way the issue measured 15 frames/s;
  the caption; and each encoder (libx264 veryfast, Pillow GIF, Pillow WebP).

**Report** (`--report RESULTS`): `cprl-report RESULTS --out TMP` three times as whole
processes: `--no-video`, then with gaits from a cold cache, then again (warm cache). The
added time is the difference to `--no-video`.

Prints a table and writes JSON to benchmarks/out/render_speed.json. Measure on an idle
machine: rendering on the CPU competes with anything else running.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "out"


# ----------------------------------------------------------------------------- the episode

def write_cheetah_run(folder: Path, seed: int = 0) -> Path:
    """A run folder holding one 1000-step HalfCheetah-v5 episode (trainer's format)."""
    import numpy as np

    from cprl.envs import make_env
    folder.mkdir(parents=True, exist_ok=True)
    env = make_env("HalfCheetah-v5")
    obs, info = env.reset(seed=seed)
    x0, energy, states, actions, rewards, t, done = info["x_root"], 0.0, [], [], [], 0, False
    while not done:
        a = (0.9 * np.sin(2 * np.pi * t / 8 + np.arange(6))).astype(np.float32)
        states.append(np.asarray(obs, dtype=np.float32))
        actions.append(a)
        obs, r, terminated, truncated, info = env.step(a)
        rewards.append(float(r))
        energy += info["energy"]
        t += 1
        done = terminated or truncated
    np.savez(folder / "trajectories.npz", seeds=np.array([seed]), energy=np.array([energy]),
             distance=np.array([info["x_root"] - x0]), ep0_states=np.stack(states),
             ep0_actions=np.stack(actions), ep0_rewards=np.asarray(rewards))
    (folder / "config.json").write_text(json.dumps({"algo": "open-loop",
                                                    "env": "HalfCheetah-v5", "seed": seed}))
    return folder


# ----------------------------------------------------------------------------- children

def _child(spec: dict) -> dict:
    """One measurement, in this (fresh) process."""
    import numpy as np

    from cprl import render as rd
    run, episode, kind = Path(spec["run"]), spec["episode"], spec["kind"]
    width, height, frames = spec.get("width", 320), spec.get("height", 240), spec["frames"]
    if kind == "cli":
        out = Path(spec["tmp"]) / f"episode{episode}.mp4"
        t0 = time.perf_counter()
        code = rd.main([str(run), "--episode", str(episode), "--out", str(out),
                        "--width", str(width), "--height", str(height)])
        seconds = time.perf_counter() - t0
        assert code == 0
        return {"seconds": seconds, "frames": rd.load_episode(run, episode).length}
    ep = rd.load_episode(run, episode)
    env = rd.make_mujoco_env(ep.env_id)
    t0 = time.perf_counter()
    rep = rd.replay(ep, env)
    replay_s = time.perf_counter() - t0
    n = min(frames, rep.length)
    steps = np.linspace(1, rep.length, n).astype(int)
    if kind == "replay":
        return {"seconds": replay_s, "frames": rep.length}
    if kind == "gymnasium":
        import gymnasium as gym
        genv = gym.make(ep.env_id, render_mode="rgb_array", width=width, height=height)
        genv.reset(seed=ep.reset_seed)
        genv.render()  # the first call makes the context
        t0 = time.perf_counter()
        for t in range(n):
            genv.step(ep.actions[t])
            genv.render()
        seconds = time.perf_counter() - t0
        genv.close()
        return {"seconds": seconds, "frames": n}
    settings = rd.RenderSettings(**spec.get("settings", {}))
    renderer = rd.Renderer(env.unwrapped.model, width, height, rd.default_camera(env),
                           settings)
    renderer.frame(rep, 0)  # warm: shaders, textures
    t0 = time.perf_counter()
    drawn = [renderer.frame(rep, int(t)) for t in steps]
    render_s = time.perf_counter() - t0
    renderer.close()
    if kind == "draw":
        return {"seconds": render_s, "frames": n}
    if kind == "caption":
        t0 = time.perf_counter()
        for f, t in zip(drawn, steps, strict=True):
            rd.caption(f, rd.frame_caption(ep.algo, ep.env_id, rep, int(t)))
        return {"seconds": time.perf_counter() - t0, "frames": n}
    if kind == "encode":
        out = Path(spec["tmp"]) / f"enc{spec['ext']}"
        t0 = time.perf_counter()
        rd.write_frames(out, iter(drawn), 50.0)
        return {"seconds": time.perf_counter() - t0, "frames": n,
                "bytes": out.stat().st_size}
    raise ValueError(kind)


def measure(spec: dict, env: dict | None = None) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)],
                          capture_output=True, text=True, env={**os.environ, **(env or {})},
                          cwd=ROOT)
    if proc.returncode != 0:
        raise RuntimeError(f"{spec['kind']} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def episode_benchmark(args) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="render-speed-"))
    try:
        run = args.run or write_cheetah_run(tmp / "cheetah")
        base = {"run": str(run), "episode": args.episode, "frames": args.frames,
                "tmp": str(tmp)}
        rows = []

        def add(label, spec, env=None, per_episode=True):
            result = measure({**base, **spec}, env)
            per_frame = result["seconds"] / result["frames"]
            row = {"part": label, "frames": result["frames"], "seconds": result["seconds"],
                   "s_per_frame": per_frame, "s_per_1000_steps": per_frame * 1000,
                   **({"bytes": result["bytes"]} if "bytes" in result else {})}
            rows.append(row)
            # ms per frame is the same number as s per 1000-step episode
            print(f"{label:60s} {per_frame * 1000:7.1f} ms/frame = s per 1000 steps",
                  flush=True)

        add("cprl-render, end to end (mp4, 320x240, whole episode)", {"kind": "cli"})
        add("checked replay (physics only)", {"kind": "replay"})
        add("draw: cprl-render's settings (4x MSAA, 1024 shadow map)", {"kind": "draw"})
        add("draw: MuJoCo's defaults (4x MSAA, 4096 shadow map)",
            {"kind": "draw", "settings": {"shadow_size": 4096}})
        add("draw: no shadows, no reflections",
            {"kind": "draw", "settings": {"shadows": False, "reflections": False}})
        add("draw: no multisampling", {"kind": "draw", "settings": {"samples": 0}})
        add("draw: 480x480 (Gymnasium's default size)",
            {"kind": "draw", "width": 480, "height": 480})
        add("draw: one llvmpipe thread (LP_NUM_THREADS=1)", {"kind": "draw"},
            env={"LP_NUM_THREADS": "1"})
        add("Gymnasium env.render() at 320x240 (MuJoCo defaults)", {"kind": "gymnasium"})
        add("caption (Pillow)", {"kind": "caption"})
        for ext, label in ((".mp4", "libx264 veryfast"), (".gif", "Pillow GIF"),
                           (".webp", "Pillow WebP")):
            add(f"encode {ext} ({label})", {"kind": "encode", "ext": ext})
        return {"episode": {"run": str(args.run or "HalfCheetah-v5 open-loop rollout"),
                            "rows": rows}}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def report_benchmark(results: Path) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="render-speed-report-"))
    try:
        out = tmp / "report"
        rows = []
        for label, extra in (("cprl-report --no-video", ["--no-video"]),
                             ("cprl-report, gaits from a cold cache", []),
                             ("cprl-report, gaits from the warm cache", [])):
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "analysis.cli", str(results),
                                   "--out", str(out), *extra], capture_output=True, text=True,
                                  cwd=ROOT)
            seconds = time.perf_counter() - t0
            if proc.returncode != 0:
                raise RuntimeError(f"{label} failed:\n{proc.stderr[-3000:]}")
            rows.append({"part": label, "seconds": seconds})
            print(f"{label:42s} {seconds:7.1f} s", flush=True)
        base = rows[0]["seconds"]
        for row in rows[1:]:
            row["added_seconds"] = row["seconds"] - base
            print(f"added by the gaits ({row['part'].split(', ')[1]}): "
                  f"{row['added_seconds']:.1f} s")
        return {"report": {"results": str(results), "rows": rows}}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", type=Path, default=None, help="a run folder (default: a "
                   "1000-step HalfCheetah-v5 rollout)")
    p.add_argument("--episode", type=int, default=0)
    p.add_argument("--frames", type=int, default=200,
                   help="frames per part measurement (default 200)")
    p.add_argument("--report", type=Path, default=None,
                   help="time cprl-report on this results folder instead")
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child is not None:
        print(json.dumps(_child(json.loads(args.child))))
        return 0
    info = {"machine": {"cpus": os.cpu_count(), "MUJOCO_GL": os.environ.get("MUJOCO_GL"),
                        "LP_NUM_THREADS": os.environ.get("LP_NUM_THREADS")}}
    info.update(report_benchmark(args.report) if args.report else episode_benchmark(args))
    OUT.mkdir(parents=True, exist_ok=True)
    name = "render_speed_report.json" if args.report else "render_speed.json"
    (OUT / name).write_text(json.dumps(info, indent=2))
    print(f"wrote {OUT / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
