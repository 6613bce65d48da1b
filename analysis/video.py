"""Gait animations and gait strips for `report.html` (the report's "Gaits" section).

For each (sweep, MuJoCo task) the report shows every method moving, side by side and in
step, and writes one still strip per method into `figures/` (beside Fig. D4):

- **Which run and episode.** Per method (algo; all its grid points together), the runs with
  a `trajectories.npz` that enter the final tables are ordered by final return; the lower
  median is taken (seed order breaks ties). Of its stored episodes (the last evaluation),
  the lower-median return is taken. When that episode does not replay exactly, the next
  run closest to the median stands in, with a note. Runs still in progress are used only
  when a method has no complete one (the caption says so).
- **Replay.** `cprl.render.replay`: the stored reset seed and actions in the trainer's own
  env, every observation checked bit for bit; only checked replays are drawn.
- **Animation.** One animated WebP per (sweep, task), one panel per method (a grid of up to
  `columns` panels a row), so that every method shows the same number of frames and the
  same control step in every frame: the first `seconds` of simulated time from the reset,
  every `stride`-th control step with stride = round(1 / (dt · fps)), each frame shown for
  stride · dt (real time). An episode that ends sooner holds its last frame ("ended at
  step T"). Each panel's caption gives the method, the step, the running return and the
  running energy. Embedded as a `data:image/webp` URI, so the page stays self-contained.
- **Strip.** 8 frames over one gait cycle, `figures/fig_gait_<sweep>_<env>_<algo>.{png,pdf}`.
  The cycle's length is the period of the actions: the first strong peak (>= 0.3) of their
  mean autocorrelation over actuators after it first crosses zero, refined to a fraction of
  a step by a parabola through the peak, measured on the episode without its first quarter
  (the start from rest). The strip starts mid-way through that part. Where the actions show
  no such peak, a fixed 1 s window stands in (said in the caption). The 8 frames are spaced
  evenly over the cycle at physics-substep resolution (MuJoCo steps from the stored state
  under the stored action), so short cycles (HalfCheetah: a few control steps) still get 8
  distinct frames.
- **Cache.** Rendered frames are cached in `report/.video-cache/`, keyed by a SHA-256 of the
  run's `trajectories.npz`, the episode, these options, the camera, the render settings and
  the MuJoCo and Gymnasium versions; encoded animations likewise by their panels. The report
  is built in a temporary folder, so the cache is read from the previous report folder and
  the entries used are written into the new one: a rerun renders again only what changed.
- **No rendering.** Where no off-screen GL context can be made, one note says so and the
  rest of the report is built. `cprl-report --no-video` skips all of this.
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import math
from dataclasses import asdict, dataclass, field
from html import escape
from pathlib import Path

import numpy as np

from analysis.figures import safe_name, sweep_label
from analysis.load import Results, Run, task_label
from analysis.style import algo_sort_key, display_name, method_label, sweep_sort_key, task_sort_key
from cprl import render as rd

CACHE_DIR = ".video-cache"
CACHE_VERSION = 1
STRIP_MIN_PEAK = 0.3  # autocorrelation a period must reach
WEBP_QUALITY, WEBP_METHOD = 70, 4


@dataclass(frozen=True)
class GaitOptions:
    seconds: float = 4.0  # simulated time shown by each animation
    fps: float = 20.0  # target frame rate; the stride is rounded to whole control steps
    width: int = 240  # one panel
    height: int = 180
    strip_frames: int = 8
    columns: int = 4  # panels per row of an animation
    settings: rd.RenderSettings = field(default_factory=rd.RenderSettings)


@dataclass
class Panel:
    """One method's clip and strip, from one checked replay."""

    algo: str
    label: str
    run: Run
    episode: int
    n_episodes: int
    ep_return: float
    final_return: float
    n_runs: int  # runs the median was taken over
    in_progress: bool
    key: str
    frames: np.ndarray  # (n distinct, H, W, 3) clip frames
    meta: dict  # steps, index map, returns, energy, length, terminated, strip facts
    strip: np.ndarray  # (strip_frames, H, W, 3)


@dataclass
class Gaits:
    html: str = ""
    notes: list[str] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    animations: int = 0
    cache: dict[str, bytes] = field(default_factory=dict)  # file name -> bytes

    def save_cache(self, report_dir: Path) -> None:
        """Write the cache entries this report used into its folder."""
        if not self.cache:
            return
        folder = Path(report_dir) / CACHE_DIR
        folder.mkdir(parents=True, exist_ok=True)
        for name, data in self.cache.items():
            (folder / name).write_bytes(data)


# ----------------------------------------------------------------------------- choices

def median_index(values: list[float]) -> int:
    """Index of the lower median of `values` (stable: ties keep their order)."""
    order = sorted(range(len(values)), key=lambda i: values[i])
    return order[(len(order) - 1) // 2]


def _by_closeness(items: list, key) -> list:
    """`items` sorted by `key`, then reordered: the lower median first, then outwards."""
    ordered = sorted(items, key=key)
    mid = (len(ordered) - 1) // 2
    rank = sorted(range(len(ordered)), key=lambda i: (abs(i - mid), i))
    return [ordered[i] for i in rank]


def gait_cycle(actions: np.ndarray, dt: float) -> tuple[int, float, str]:
    """(start step, period in control steps, how it was found) of one gait cycle."""
    actions = np.asarray(actions, dtype=float).reshape(len(actions), -1)
    n_total = len(actions)
    fixed = max(1.0, min(float(n_total), round(1.0 / dt)))
    lo = n_total // 4 if n_total >= 64 else 0
    x = actions[lo:]
    x = x - x.mean(axis=0)
    keep = x.std(axis=0) > 1e-6
    n = len(x)
    how = "no clear period in the actions: a fixed 1 s window"
    period = fixed
    if n >= 16 and keep.any():
        x = x[:, keep]
        spectrum = np.fft.rfft(x, 2 * n, axis=0)
        acf = np.fft.irfft(np.abs(spectrum) ** 2, axis=0)[: n // 2 + 1]
        acf = (acf / acf[0]).mean(axis=1)
        below = np.nonzero(acf < 0)[0]
        if len(below) and below[0] + 1 < len(acf):
            zero = int(below[0])
            peak = zero + int(np.argmax(acf[zero:]))
            # a multiple of the period can peak a little higher: prefer the fundamental
            for m in (4, 3, 2):
                cand = int(round(peak / m))
                if cand > zero:
                    lo_c, hi_c = max(zero, cand - 1), min(len(acf) - 1, cand + 1)
                    best = lo_c + int(np.argmax(acf[lo_c:hi_c + 1]))
                    if acf[best] >= 0.85 * acf[peak]:
                        peak = best
                        break
            if acf[peak] >= STRIP_MIN_PEAK and peak >= 2:
                period = float(peak)
                if 0 < peak < len(acf) - 1:
                    y0, y1, y2 = acf[peak - 1], acf[peak], acf[peak + 1]
                    denom = y0 - 2 * y1 + y2
                    if denom < 0:
                        period += float(np.clip(0.5 * (y0 - y2) / denom, -0.5, 0.5))
                how = (f"the period of the actions (autocorrelation {acf[peak]:.2f} at "
                       f"{period:.1f} steps)")
    start = lo + max(0, int((n - period) // 2))
    start = int(max(0, min(start, n_total - period)))
    return start, period, how


# ----------------------------------------------------------------------------- rendering

def _hash_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _versions() -> dict:
    import gymnasium
    import mujoco
    return {"mujoco": mujoco.__version__, "gymnasium": gymnasium.__version__}


def _key(*parts) -> str:
    text = json.dumps(parts, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def clip_plan(dt: float, options: GaitOptions) -> tuple[int, int]:
    """(stride in control steps, number of frames) of an animation of this task."""
    stride = max(1, round(1.0 / (dt * options.fps)))
    return stride, max(1, round(options.seconds / (stride * dt)))


def render_panel(rep: rd.Replay, renderer: rd.Renderer, options: GaitOptions
                 ) -> tuple[np.ndarray, dict, np.ndarray]:
    """Clip frames (distinct ones), their facts, and the strip frames of one replay."""
    T = rep.length
    stride, n = clip_plan(rep.dt, options)
    wanted = [min(k * stride, T) for k in range(n)]
    distinct = sorted(set(wanted))
    frames = np.stack([renderer.frame(rep, t) for t in distinct])
    start, period, how = gait_cycle(rep.episode.actions, rep.dt)
    strip = []
    positions = []
    for k in range(options.strip_frames):
        sub = int(round((start + k * period / options.strip_frames) * rep.substeps))
        t, j = divmod(sub, rep.substeps)
        if t >= T:
            t, j = T, 0
        positions.append(t * rep.substeps + j)
        strip.append(renderer.frame(rep, t, j))
    meta = {"steps": wanted, "index": [distinct.index(s) for s in wanted],
            "returns": [float(rep.returns[s]) for s in wanted],
            "energy": [float(rep.energy[s]) for s in wanted],
            "length": T, "terminated": rep.terminated, "dt": rep.dt,
            "substeps": rep.substeps, "stride": stride,
            "strip_start": start, "strip_period": period, "strip_how": how,
            "strip_positions": positions}
    return frames, meta, np.stack(strip)


def _pack(frames: np.ndarray, meta: dict, strip: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.savez_compressed(buffer, frames=frames, strip=strip,
                        meta=np.array(json.dumps(meta)))
    return buffer.getvalue()


def _unpack(data: bytes) -> tuple[np.ndarray, dict, np.ndarray]:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        return z["frames"], json.loads(str(z["meta"])), z["strip"]


class _Cache:
    def __init__(self, previous: Path | None, out: Gaits):
        self.folder = None if previous is None else Path(previous) / CACHE_DIR
        self.out = out
        self.hits = self.misses = 0

    def get(self, name: str) -> bytes | None:
        if self.folder is None:
            return None
        try:
            data = (self.folder / name).read_bytes()
        except OSError:
            return None
        return data

    def put(self, name: str, data: bytes) -> None:
        self.out.cache[name] = data


# ----------------------------------------------------------------------------- composing

def _panel_frame(panel: Panel, k: int) -> np.ndarray:
    meta = panel.meta
    step = meta["steps"][k]
    frame = panel.frames[meta["index"][k]]
    ended = k * meta["stride"] > meta["length"]  # the episode is over: its last frame holds
    where = f"ended at step {step}" if ended else f"step {step}"
    return rd.caption(frame, [panel.label, f"{where}  return {_num(meta['returns'][k])}  "
                                           f"energy {_num(meta['energy'][k])} J"])


def _num(x: float) -> str:
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.1f}"


def compose(panels: list[Panel], env: str, options: GaitOptions) -> list[np.ndarray]:
    """The animation's frames: a grid of panels under a bar giving task and time."""
    n = len(panels[0].meta["steps"])
    cols = min(len(panels), options.columns)
    rows = math.ceil(len(panels) / cols)
    w, h, bar = options.width, options.height, max(14, options.height // 12)
    dt, stride = panels[0].meta["dt"], panels[0].meta["stride"]
    out = []
    for k in range(n):
        canvas = np.full((bar + rows * h, cols * w, 3), 255, dtype=np.uint8)
        canvas[:bar] = 40
        for i, panel in enumerate(panels):
            r, c = divmod(i, cols)
            canvas[bar + r * h: bar + (r + 1) * h, c * w:(c + 1) * w] = _panel_frame(panel, k)
        header = rd.caption(canvas[:bar], [f"{env}   t = {k * stride * dt:.2f} s "
                                           f"(control step {k * stride})"],
                            size=max(9, bar - 5))
        canvas[:bar] = header
        out.append(canvas)
    return out


def encode_webp(frames: list[np.ndarray], duration_ms: int) -> bytes:
    import imageio.v3 as iio
    return iio.imwrite("<bytes>", np.stack(frames), extension=".webp", plugin="pillow",
                       duration=duration_ms, loop=0, quality=WEBP_QUALITY,
                       method=WEBP_METHOD)


def strip_image(panel: Panel, env: str, options: GaitOptions) -> np.ndarray:
    """The 8 strip frames side by side (the middle 3/5 of each) under a title line, each with
    its time offset."""
    meta = panel.meta
    dt, sub = meta["dt"], meta["substeps"]
    first = meta["strip_positions"][0]
    # the tracking camera keeps the robot in the middle: each tile keeps the middle 3/5
    w = panel.strip.shape[2]
    keep = slice((w - w * 3 // 5) // 2, (w - w * 3 // 5) // 2 + w * 3 // 5)
    tiles = [rd.caption(np.ascontiguousarray(f[:, keep]), [f"+{(p - first) * dt / sub:.2f} s"])
             for f, p in zip(panel.strip, meta["strip_positions"], strict=True)]
    row = np.concatenate(tiles, axis=1)
    bar = max(16, options.height // 10)
    title = np.full((bar, row.shape[1], 3), 40, dtype=np.uint8)
    start, period = meta["strip_start"], meta["strip_period"]
    title = rd.caption(title, [f"{panel.label} on {env}: one gait cycle from step {start}, "
                               f"{period:.1f} control steps = {period * dt:.2f} s "
                               f"({meta['strip_how']})"], size=max(9, bar - 6))
    return np.concatenate([title, row], axis=0)


def _save_strip(image: np.ndarray, stem: Path) -> list[Path]:
    from PIL import Image
    pil = Image.fromarray(image)
    png, pdf = stem.with_suffix(".png"), stem.with_suffix(".pdf")
    pil.save(png, optimize=True)
    pil.save(pdf, "PDF", resolution=100.0)
    return [png, pdf]


# ----------------------------------------------------------------------------- the section

def _mujoco_env(env_id: str, envs: dict, env_kwargs: dict | None = None):
    """The task's env (made once per report and task), or None when it is not a MuJoCo task
    or cannot be made with the run's env_kwargs (the replay checks every observation, so an
    env made differently from the trainer's is never drawn)."""
    key = task_label(env_id, env_kwargs or {})
    if key not in envs:
        try:
            envs[key] = (rd.make_mujoco_env(env_id, env_kwargs) if env_kwargs
                         else rd.make_mujoco_env(env_id))
        except rd.RenderError:
            envs[key] = None
    return envs[key]


def _candidates(runs: list[Run], finals) -> tuple[list[tuple[Run, float]], bool]:
    final = {rid: (bool(u), float(v)) for rid, u, v in
             zip(finals["run_id"], finals["used"], finals["final_return"], strict=True)}
    with_traj = [r for r in runs if r.trajectories is not None]
    used = [(r, final.get(r.run_id, (False, math.nan))[1]) for r in with_traj
            if final.get(r.run_id, (False, math.nan))[0]]
    in_progress = not used
    pool = used or [(r, final.get(r.run_id, (False, math.nan))[1]) for r in with_traj]
    pool = [(r, v if math.isfinite(v) else -math.inf) for r, v in pool]
    return _by_closeness(pool, key=lambda p: (p[1], p[0].seed, p[0].run_id)), in_progress


def _panel_for(algo: str, runs: list[Run], finals, env, renderers: dict, env_id: str,
               options: GaitOptions, cache: _Cache) -> tuple[Panel | None, list[str]]:
    """The method's panel from the run closest to its median that replays, and the
    failures met on the way ("run_id: reason")."""
    ordered, in_progress = _candidates(runs, finals)
    failures: list[str] = []
    for run, final_return in ordered:
        try:
            returns = rd.episode_returns(run.trajectories)
            episode = median_index(list(returns))
            key = _key(CACHE_VERSION, _hash_file(run.trajectories), episode, env_id,
                       asdict(options), rd.default_camera(env), _versions())
            cached = cache.get(key + ".npz")
            meta = None
            if cached is not None:
                try:
                    frames, meta, strip = _unpack(cached)
                    cache.hits += 1
                except Exception:  # a damaged cache entry is rendered again
                    meta = None
            if meta is None:
                ep = rd.load_episode(run.path, episode)
                rep = rd.replay(ep, env)
                if env_id not in renderers:
                    renderers[env_id] = rd.Renderer(env.unwrapped.model, options.width,
                                                    options.height, rd.default_camera(env),
                                                    options.settings)
                frames, meta, strip = render_panel(rep, renderers[env_id], options)
                cached = _pack(frames, meta, strip)
                cache.misses += 1
            cache.put(key + ".npz", cached)
        except rd.RenderUnavailable:
            raise
        except rd.RenderError as err:
            failures.append(f"{run.run_id}: {err}")
            continue
        label = method_label(algo, run.grid) if run.grid else display_name(algo)
        return Panel(algo=algo, label=label, run=run, episode=episode,
                     n_episodes=len(returns), ep_return=float(returns[episode]),
                     final_return=final_return, n_runs=len(ordered),
                     in_progress=in_progress, key=key, frames=frames, meta=meta,
                     strip=strip), failures
    return None, failures


def build_gaits(results: Results, finals, fig_dir: Path, previous: Path | None = None,
                options: GaitOptions = GaitOptions()) -> Gaits:
    """Render the Gaits section. `previous`: the earlier report folder (its cache)."""
    gaits = Gaits()
    cache = _Cache(previous, gaits)
    fig_dir = Path(fig_dir)
    envs: dict = {}
    renderers: dict = {}
    groups: dict[tuple[str, str], list[Run]] = {}
    for run in results.runs:
        groups.setdefault((run.sweep, run.task), []).append(run)
    order = sorted(groups, key=lambda k: (sweep_sort_key(k[0]), task_sort_key(k[1])))
    sections, not_mujoco = [], set()
    try:
        for sweep, task in order:
            runs = groups[(sweep, task)]
            env_id = task
            env = _mujoco_env(runs[0].env, envs, runs[0].env_kwargs)
            if env is None and runs[0].env_kwargs:
                gaits.notes.append(f"gaits, sweep {sweep_label(sweep)}, {task}: not drawn: "
                                   "no MuJoCo env could be made with these env_kwargs")
                continue
            if env is None:
                not_mujoco.add(task)
                continue
            by_algo: dict[str, list[Run]] = {}
            for run in runs:
                by_algo.setdefault(run.algo, []).append(run)
            panels, missing, stand_ins = [], [], []
            for algo in sorted(by_algo, key=algo_sort_key):
                panel, failures = _panel_for(algo, by_algo[algo], finals, env, renderers,
                                             env_id, options, cache)
                if panel is not None:
                    panels.append(panel)
                    stand_ins += [f"{panel.run.run_id} stands in for {f}" for f in failures]
                else:
                    missing.append((algo, failures))
            where = f"gaits, sweep {sweep_label(sweep)}, {env_id}"
            if missing:
                names = ", ".join(display_name(a) for a, _ in missing)
                first = next((f[0] for _, f in missing if f), "no trajectories.npz")
                count = sum(len(f) for _, f in missing)
                gaits.notes.append(f"{where}: no animation for {names}: none of their runs "
                                   f"replays ({count} tried; e.g. {first})")
            gaits.notes += [f"{where}: {s}" for s in stand_ins]
            if not panels:
                continue
            sections.append(_section(sweep, env_id, panels, fig_dir, options, cache, gaits))
    except rd.RenderUnavailable as err:
        gaits.notes = [f"Gait animations and strips not built: {err}"]
        gaits.files, gaits.cache, gaits.animations = [], {}, 0
        for path in fig_dir.glob("fig_gait_*"):
            path.unlink()
        return gaits
    finally:
        for renderer in renderers.values():
            renderer.close()
        for env in envs.values():
            if env is not None:
                env.close()
    gaits.html = _html(sections, sorted(not_mujoco, key=task_sort_key), options, cache)
    return gaits


def _section(sweep: str, env_id: str, panels: list[Panel], fig_dir: Path,
             options: GaitOptions, cache: _Cache, gaits: Gaits) -> str:
    meta = panels[0].meta
    duration_ms = max(1, round(1000 * meta["stride"] * meta["dt"]))
    key = _key(CACHE_VERSION, [p.key for p in panels], [p.label for p in panels], env_id,
               asdict(options), duration_ms)
    webp = cache.get(key + ".webp")
    if webp is None:
        webp = encode_webp(compose(panels, env_id, options), duration_ms)
    cache.put(key + ".webp", webp)
    gaits.animations += 1
    n_frames = len(meta["steps"])
    fig_dir.mkdir(parents=True, exist_ok=True)
    stem_base = f"fig_gait_{safe_name(sweep)}_{safe_name(env_id)}"
    who = []
    strips = []
    for p in panels:
        stem = fig_dir / f"{stem_base}_{safe_name(p.algo)}"  # one per algo, grid pooled
        files = _save_strip(strip_image(p, env_id, options), stem)
        gaits.files += files
        png = files[0]
        ended = (f"terminated at step {p.meta['length']}" if p.meta["terminated"]
                 else f"{p.meta['length']} steps (time limit)")
        note = " (in progress: no complete run has trajectories)" if p.in_progress else ""
        who.append(f"{p.label}: run <code>{escape(p.run.run_id)}</code> (seed {p.run.seed}, "
                   f"final return {p.final_return:.1f}, the median of {p.n_runs} run(s)"
                   f"{note}), episode {p.episode} of {p.n_episodes} (return "
                   f"{p.ep_return:.1f}, the median; {ended})")
        data = base64.b64encode(png.read_bytes()).decode("ascii")
        strips.append(
            f'<figure id="{escape(png.stem)}" class="gait-strip">'
            f'<img alt="{escape(p.label)} on {escape(env_id)}: one gait cycle" '
            f'src="data:image/png;base64,{data}">'
            f"<figcaption><b>Gait strip.</b> {escape(p.label)} on {escape(env_id)}: "
            f"8 frames over one gait cycle, from control step {p.meta['strip_start']}, "
            f"{p.meta['strip_period']:.1f} steps ({escape(p.meta['strip_how'])}) "
            f"(<code>figures/{escape(png.name)}</code>, <code>.pdf</code>)</figcaption>"
            "</figure>")
    data = base64.b64encode(webp).decode("ascii")
    anchor = f"gait_{safe_name(sweep)}_{safe_name(env_id)}"
    seconds = n_frames * meta["stride"] * meta["dt"]
    return "\n".join([
        f"<h3>Sweep <code>{escape(sweep or '(none)')}</code>, {escape(env_id)}</h3>",
        f'<figure id="{escape(anchor)}" class="gait">',
        f'<img class="gait-animation" data-frames="{n_frames}" data-panels="{len(panels)}" '
        f'alt="{escape(env_id)}: ' + ", ".join(escape(p.label) for p in panels)
        + f' side by side" src="data:image/webp;base64,{data}">',
        f"<figcaption><b>Gaits on {escape(env_id)}</b> (sweep "
        f"{escape(sweep_label(sweep))}): the first {seconds:.2f} s of each method's "
        f"median episode at real speed, {n_frames} frames of {duration_ms} ms (every "
        f"{meta['stride']}-th control step), in step across methods; tracking camera on "
        "the root body. " + "; ".join(who) + ".</figcaption>",
        "</figure>", *strips])


def _html(sections: list[str], not_mujoco: list[str], options: GaitOptions,
          cache: _Cache) -> str:
    parts = ['<h2 id="gaits">Gaits</h2>',
             '<p class="note">Each animation replays stored evaluation episodes '
             "(<code>trajectories.npz</code>) in MuJoCo, checked observation by observation "
             "against the stored ones, and draws them off-screen; <code>cprl-render</code> "
             "does the same for any single episode. Per method: the median-return run, "
             "then its median-return episode. Strips: 8 frames over one gait cycle, the "
             f"period of the actions. Panels {options.width}x{options.height}; "
             f"{cache.hits} clip(s) from the cache, {cache.misses} rendered.</p>"]
    if not_mujoco:
        parts.append('<p class="note">No animation for tasks that are not MuJoCo: '
                     + ", ".join(f"<code>{escape(e)}</code>" for e in not_mujoco) + ".</p>")
    if not sections and not not_mujoco:
        parts.append('<p class="warn">No animation could be made.</p>')
    parts += sections
    return "\n".join(parts)


def describe(options: GaitOptions) -> str:
    """The settings line of report.html."""
    return (f"per (sweep, MuJoCo task): the median-return run of each method, its "
            f"median-return episode; first {options.seconds:g} s at real speed (about "
            f"{options.fps:g} frames/s), {options.width}x{options.height} per panel; strips "
            f"of {options.strip_frames} frames over one gait cycle")
