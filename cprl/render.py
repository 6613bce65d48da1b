"""`cprl-render RUN_DIR [--episode I] [--out FILE] [--width W --height H --fps F]`.

Replays one stored evaluation episode of a run (its `trajectories.npz`, SPEC section 7)
in a headless MuJoCo env and writes it as a video:

1. **Replay, checked.** `make_env(config env)` (the trainer's own env, energy meter
   included), `reset(seed=seeds[I])`, then the stored env actions `ep{I}_actions` one by one.
   Every observation must equal the stored `ep{I}_states` row bit for bit (as float32, the
   way the trainer stored it), every reward the stored reward, and the episode must end
   exactly after its last stored action. The first difference stops everything: exit 2,
   one line naming the episode and the step, nothing written. This pass steps physics only
   and keeps MuJoCo's full integration state after every step.
2. **Render.** One off-screen renderer (`Renderer`: one GL context, one scene, one
   `MjrContext`, reused for every frame) draws those saved states on a scratch `MjData`,
   so drawing can never disturb the replay. Frame t (t = 1..T) is the state after action t:
   the file holds exactly T frames. The camera tracks the robot's root body (MuJoCo's
   tracking camera on `cprl.envs.root_body_id`), at the task's own distance and elevation
   from Gymnasium's `default_camera_config` (where it sets no distance, as on Swimmer-v5,
   two robot spans away: `default_camera`). A small caption gives the method (config.json
   `algo`), the task, the step, the running return and the running energy (the energy
   meter's `info["energy"]`, J).
3. **Encode** by extension through imageio: `.mp4` (H.264, imageio-ffmpeg's libx264,
   preset veryfast, CRF 23, yuv420p, streamed frame by frame), `.gif` and `.webp`
   (Pillow; these two keep the frames in memory until the file is written). The file is
   written under a temporary name in the output folder and renamed into place when
   complete.

`MUJOCO_GL` defaults to `egl` (set here when unset); `osmesa` and `glfw` are honoured.
Where no off-screen GL context can be made, that is its own one-line error (exit 2).

Exit status: 0 written; 2 bad input, a replay that differs, or no off-screen rendering
(one line, nothing written); 1 an internal error; 130 interrupted (nothing written).

This is a top layer next to the CLIs: it imports `cprl.envs`; nothing in `cprl` imports it.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco

import argparse  # noqa: E402
import functools  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
from collections.abc import Iterable, Iterator  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from cprl.envs import is_mujoco, make_env, root_body_id  # noqa: E402
from cprl.errors import cli_main, one_line  # noqa: E402

PROG = "cprl-render"
FORMATS = (".mp4", ".gif", ".webp")
STATE = mujoco.mjtState.mjSTATE_INTEGRATION  # everything mj_step reads
MAX_SIDE = 4096
GIF_MAX_FPS = 50  # GIF delays are whole centiseconds; browsers slow delays under 20 ms

# Encoder settings (see docs/performance.md, Rendering speed, for why).
X264_PARAMS = ["-preset", "veryfast", "-crf", "23", "-movflags", "+faststart"]
WEBP_QUALITY, WEBP_METHOD = 80, 4


class RenderError(Exception):
    """Bad input: one line, exit status 2, nothing written."""


class ReplayMismatch(RenderError):
    """The replayed episode differs from the stored one."""


class RenderUnavailable(RenderError):
    """No off-screen OpenGL context can be made here."""


# ----------------------------------------------------------------------------- episodes

@dataclass
class Episode:
    """One stored evaluation episode of a run, as trajectories.npz holds it."""

    run_dir: Path
    index: int
    n_episodes: int
    env_id: str
    algo: str
    reset_seed: int
    states: np.ndarray  # (T, obs) float32: the observation before each action
    actions: np.ndarray  # (T, act) float32 env actions
    rewards: np.ndarray  # (T,)
    energy: float  # stored E (J), NaN when absent
    distance: float  # stored d (m), NaN when absent
    env_kwargs: dict = field(default_factory=dict)  # config.json's env_kwargs (gym.make's)

    @property
    def length(self) -> int:
        return len(self.actions)

    @property
    def name(self) -> str:
        return f"{self.run_dir}/trajectories.npz episode {self.index}"


def read_config(run_dir: Path) -> dict:
    path = Path(run_dir) / "config.json"
    if not Path(run_dir).is_dir():
        raise RenderError(f"{run_dir}: no such run folder")
    if not path.is_file():
        raise RenderError(f"{run_dir}: no config.json (not a run folder)")
    try:
        config = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise RenderError(f"{path}: unreadable ({one_line(err, 120)})") from err
    if not isinstance(config, dict) or not isinstance(config.get("env"), str):
        raise RenderError(f"{path}: has no env id")
    if not isinstance(config.get("env_kwargs", {}), dict):
        raise RenderError(f"{path}: env_kwargs is not a mapping")
    return config


def episode_returns(path: Path) -> np.ndarray:
    """The undiscounted return of every stored episode of a trajectories.npz."""
    try:
        with np.load(path, allow_pickle=False) as data:
            n = len(data["seeds"])
            returns = np.array([float(np.sum(data[f"ep{i}_rewards"])) for i in range(n)])
    except Exception as err:  # a damaged archive, or a key missing
        raise RenderError(f"{path}: unreadable ({type(err).__name__}: "
                          f"{one_line(err, 120)})") from err
    if not len(returns):
        raise RenderError(f"{path}: holds no episode")
    return returns


def load_episode(run_dir: Path, index: int) -> Episode:
    """Episode `index` of RUN_DIR/trajectories.npz; `RenderError` for anything unusable."""
    run_dir = Path(run_dir)
    config = read_config(run_dir)
    path = run_dir / "trajectories.npz"
    if not path.is_file():
        raise RenderError(f"{run_dir}: no trajectories.npz (the run has not evaluated yet)")
    try:
        with np.load(path, allow_pickle=False) as data:
            files = set(data.files)
            if "seeds" not in files:
                raise RenderError(f"{path}: no seeds array")
            seeds = np.asarray(data["seeds"])
            n = len(seeds)
            if not 0 <= index < n:
                span = f"0-{n - 1}" if n else "none"
                raise RenderError(f"episode {index} is out of range: {path} holds {n} "
                                  f"episode(s) ({span})")
            keys = [f"ep{index}_{k}" for k in ("states", "actions", "rewards")]
            missing = [k for k in keys if k not in files]
            if missing:
                raise RenderError(f"{path}: no {', '.join(missing)}")
            states, actions, rewards = (np.asarray(data[k]) for k in keys)
            energy = float(data["energy"][index]) if "energy" in files else math.nan
            distance = float(data["distance"][index]) if "distance" in files else math.nan
    except RenderError:
        raise
    except Exception as err:  # a damaged archive
        raise RenderError(f"{path}: unreadable ({type(err).__name__}: "
                          f"{one_line(err, 120)})") from err
    if actions.ndim == 1:
        actions = actions[:, None]
    if actions.ndim != 2 or len(actions) == 0:
        raise RenderError(f"{path}: ep{index}_actions has shape {actions.shape}")
    if len(states) != len(actions) or len(rewards) != len(actions):
        raise ReplayMismatch(f"{path} episode {index}: {len(states)} states, "
                             f"{len(actions)} actions and {len(rewards)} rewards; "
                             "the file is damaged")
    return Episode(run_dir=run_dir, index=index, n_episodes=n, env_id=config["env"],
                   algo=str(config.get("algo", "?")), reset_seed=int(seeds[index]),
                   states=states, actions=actions, rewards=np.asarray(rewards, float),
                   energy=energy, distance=distance,
                   env_kwargs=dict(config.get("env_kwargs") or {}))


def make_mujoco_env(env_id: str, env_kwargs: dict | None = None):
    """`cprl.envs.make_env(env_id, env_kwargs)`, refusing ids that are not MuJoCo tasks."""
    try:
        env = make_env(env_id, env_kwargs)
    except Exception as err:
        raise RenderError(f"cannot make env {env_id!r}: {type(err).__name__}: "
                          f"{one_line(err, 150)}") from err
    if not is_mujoco(env):
        env.close()
        raise RenderError(f"{env_id} is not a MuJoCo task; only MuJoCo envs can be rendered")
    return env


# ----------------------------------------------------------------------------- replay

@dataclass
class Replay:
    """A checked replay: MuJoCo's integration state before each step and after the last."""

    episode: Episode
    states: np.ndarray  # (T+1, n): state t is the one action t starts from; T is the end
    returns: np.ndarray  # (T+1,) running return after t steps
    energy: np.ndarray  # (T+1,) running energy after t steps (J)
    terminated: bool  # ended by termination (not by the time limit)
    dt: float  # control step (s)
    substeps: int  # physics steps per control step

    @property
    def length(self) -> int:
        return self.episode.length

    def stepped(self, model: mujoco.MjModel, data: mujoco.MjData, t: int,
                substeps: int = 0) -> None:
        """Put state t into `data`, then advance `substeps` physics steps under action t
        (the frames between two control steps, for a gait strip)."""
        mujoco.mj_setState(model, data, self.states[t], STATE)
        if substeps:
            data.ctrl[:] = self.episode.actions[t]
            for _ in range(substeps):
                mujoco.mj_step(model, data)


def _differs(what: str, ep: Episode, step: int, detail: str = "") -> ReplayMismatch:
    return ReplayMismatch(
        f"{ep.name} does not replay: {what} first differs at step {step} of "
        f"{ep.length}{detail}; the file is damaged, or another MuJoCo/Gymnasium version "
        "made it")


def replay(ep: Episode, env=None) -> Replay:
    """Step the stored actions from the stored reset seed and check every observation exactly
    and every reward to float32 rounding; `ReplayMismatch` names the first step that
    differs."""
    own = env is None
    if own:
        env = make_mujoco_env(ep.env_id, ep.env_kwargs)
    try:
        base = env.unwrapped
        model, data = base.model, base.data
        space = env.action_space
        if tuple(ep.actions.shape[1:]) != tuple(space.shape):
            raise ReplayMismatch(f"{ep.name}: the actions have shape {ep.actions.shape[1:]}, "
                                 f"{ep.env_id} takes {space.shape}; not this task's episode")
        n = len(ep.actions)
        states = np.empty((n + 1, mujoco.mj_stateSize(model, STATE)))
        returns, energy = np.zeros(n + 1), np.zeros(n + 1)
        obs, info = env.reset(seed=ep.reset_seed)
        x0 = info.get("x_root", math.nan)
        if tuple(ep.states.shape[1:]) != tuple(np.shape(obs)):
            raise _differs("the observation", ep, 0,
                           f" (stored shape {ep.states.shape[1:]}, the env's {np.shape(obs)})")
        done = terminated = False
        for t in range(n):
            if done:
                raise _differs("the episode's end", ep, t,
                               f" (the env ended the episode after {t} steps)")
            seen = np.asarray(obs, dtype=np.float32)
            if not np.array_equal(seen, ep.states[t], equal_nan=True):
                gap = float(np.nanmax(np.abs(seen.astype(float) - ep.states[t])))
                raise _differs("the observation", ep, t, f" (max |difference| {gap:.3g})")
            mujoco.mj_getState(model, data, states[t], STATE)
            obs, reward, terminated, truncated, info = env.step(ep.actions[t])
            # Observations must match bit for bit; a reward only to float32 rounding: runs
            # written before evaluation stepped with float32 actions (before 2026-12-16)
            # stepped with the same values as float64, which changes only the rounding of
            # Gymnasium's control cost (up to a few 1e-8), never the physics.
            if not math.isclose(float(reward), float(ep.rewards[t]), rel_tol=1e-6,
                                abs_tol=1e-6):
                raise _differs("the reward", ep, t,
                               f" ({float(reward)!r} against {float(ep.rewards[t])!r})")
            returns[t + 1] = returns[t] + float(reward)
            energy[t + 1] = energy[t] + float(info.get("energy", 0.0))
            done = bool(terminated or truncated)
        mujoco.mj_getState(model, data, states[n], STATE)
        if not done:
            raise _differs("the episode's end", ep, n,
                           " (the env did not end the episode after the last stored action)")
        for label, got, stored in (("energy", energy[n], ep.energy),
                                   ("distance", info.get("x_root", math.nan) - x0,
                                    ep.distance)):
            if math.isfinite(stored) and not math.isclose(got, stored, rel_tol=1e-9,
                                                          abs_tol=1e-12):
                raise ReplayMismatch(f"{ep.name} does not replay: every observation matches "
                                     f"but the episode's {label} is {got!r}, the file says "
                                     f"{stored!r}")
        return Replay(episode=ep, states=states, returns=returns, energy=energy,
                      terminated=bool(terminated), dt=float(base.dt),
                      substeps=int(base.frame_skip))
    finally:
        if own:
            env.close()


# ----------------------------------------------------------------------------- rendering

@dataclass(frozen=True)
class RenderSettings:
    """What the renderer draws; part of the report's cache key.

    MuJoCo's defaults are made for screens and GPUs: 4x multisampling off-screen and a
    4096x4096 shadow map, which a software renderer (Mesa llvmpipe behind EGL on a machine
    without a GPU) fills for every frame. A 1024 shadow map is ample for frames of a few
    hundred pixels; the benchmark (benchmarks/render_speed.py) measures each choice."""

    samples: int = 4  # off-screen multisampling (model.vis.quality.offsamples)
    shadow_size: int = 1024  # model.vis.quality.shadowsize (MuJoCo's default: 4096)
    shadows: bool = True
    reflections: bool = True


def _gl_context_class():
    """MuJoCo's GLContext for MUJOCO_GL, chosen now rather than when mujoco was imported
    (a process that imported mujoco before MUJOCO_GL was set still renders through EGL)."""
    backend = os.environ.get("MUJOCO_GL", "").strip().lower() or "egl"
    if backend in ("disable", "disabled", "off", "false", "0"):
        raise RenderUnavailable(f"off-screen rendering is unavailable: MUJOCO_GL={backend} "
                                "turns it off")
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        elif backend == "osmesa":
            from mujoco.osmesa import GLContext
        elif backend in ("glfw", "glx", "enable", "enabled", "on", "true", "1"):
            from mujoco.glfw import GLContext
        else:
            raise RenderUnavailable(f"MUJOCO_GL={backend!r}: use egl, osmesa or glfw")
    except RenderUnavailable:
        raise
    except Exception as err:
        raise RenderUnavailable(_unavailable(backend, err)) from err
    return backend, GLContext


def _unavailable(backend: str, err: BaseException) -> str:
    hint = (" (Debian: apt-get install libegl1 libgl1-mesa-dri)" if backend == "egl" else "")
    return one_line(f"off-screen rendering is unavailable (MUJOCO_GL={backend}): "
                     f"{type(err).__name__}: {err}{hint}", 400)


# Where a task's Gymnasium camera sets no distance (Swimmer-v5), the camera stands this many
# robot spans away: about the ratio of the tasks that set one (Ant 4 m, Humanoid 4 m, Hopper 3 m).
# MuJoCo's own default, 1.5 x the model's extent, counts the floor and leaves Swimmer a speck.
SPANS_AWAY = 2.0


def robot_span(model: mujoco.MjModel) -> float:
    """The robot's size at its initial pose (m): the farthest pair of its geoms' bounding
    spheres, over the geoms of every body but the world (the floor)."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    robot = np.flatnonzero(model.geom_bodyid != 0)
    centres, radii = data.geom_xpos[robot], model.geom_rbound[robot]
    gaps = np.linalg.norm(centres[:, None] - centres[None], axis=-1) + radii[:, None] + radii[None]
    return float(gaps.max())


def default_camera(env) -> dict:
    """Distance, elevation and azimuth of the task's Gymnasium camera, where it has one; a
    distance of `SPANS_AWAY` robot spans where it sets none."""
    renderer = getattr(env.unwrapped, "mujoco_renderer", None)
    config = dict(getattr(renderer, "default_cam_config", None) or {})
    camera = {k: float(config[k]) for k in ("distance", "elevation", "azimuth") if k in config}
    camera.setdefault("distance", SPANS_AWAY * robot_span(env.unwrapped.model))
    return camera


class Renderer:
    """One off-screen MuJoCo renderer at one size, reused for every frame of a model.

    Frames are drawn from states put on a scratch `MjData`, never from the env's own data.
    The camera is MuJoCo's tracking camera on the robot's root body."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int,
                 camera: dict | None = None, settings: RenderSettings = RenderSettings()):
        self.model, self.width, self.height = model, int(width), int(height)
        self._gl = self._con = None
        backend, context_class = _gl_context_class()
        # Render at the requested size only: the off-screen buffer is exactly one frame.
        model.vis.global_.offwidth = self.width
        model.vis.global_.offheight = self.height
        model.vis.quality.offsamples = settings.samples
        model.vis.quality.shadowsize = settings.shadow_size
        try:
            self._gl = context_class(self.width, self.height)
            self._gl.make_current()
            self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
            if self._con.currentBuffer != mujoco.mjtFramebuffer.mjFB_OFFSCREEN:
                raise RuntimeError("no off-screen framebuffer")
        except Exception as err:
            self.close()
            raise RenderUnavailable(_unavailable(backend, err)) from err
        self._scene = mujoco.MjvScene(model, maxgeom=max(1000, 4 * model.ngeom))
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = settings.shadows
        self._scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = settings.reflections
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        self._data = mujoco.MjData(model)
        cam = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(model, cam)
        cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        cam.trackbodyid = root_body_id(model)
        cam.fixedcamid = -1
        cam.elevation = -20.0
        for key, value in (camera or {}).items():
            setattr(cam, key, value)
        self._camera = cam

    @property
    def data(self) -> mujoco.MjData:
        """The scratch data frames are drawn from."""
        return self._data

    def draw(self) -> np.ndarray:
        """A (H, W, 3) uint8 frame of the scratch data's current state."""
        model, data = self.model, self._data
        mujoco.mj_forward(model, data)  # kinematics, subtree CoM (the camera's target)
        self._gl.make_current()
        mujoco.mjv_updateScene(model, data, self._option, None, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._con)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._con)
        return self._rgb[::-1].copy()  # OpenGL's rows run bottom-up

    def frame(self, rep: Replay, t: int, substeps: int = 0) -> np.ndarray:
        rep.stepped(self.model, self._data, t, substeps)
        return self.draw()

    def close(self) -> None:
        if self._con is not None and self._gl is not None:
            try:
                self._gl.make_current()
                self._con.free()
            except Exception:
                pass
        self._con = None
        if self._gl is not None:
            try:
                self._gl.free()
            except Exception:
                pass
        self._gl = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        self.close()


@functools.lru_cache(maxsize=8)
def _font(size: int):
    from PIL import ImageFont
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError, ImportError):  # Pillow without FreeType: the bitmap font
        return ImageFont.load_default()


def caption(frame: np.ndarray, lines: list[str], size: int | None = None) -> np.ndarray:
    """`frame` with `lines` in small white text on a darkened band along its top."""
    from PIL import Image, ImageDraw
    size = size or max(9, round(frame.shape[0] / 20))
    band = min(frame.shape[0], len(lines) * (size + 3) + 4)
    out = frame.copy()
    out[:band] = (out[:band].astype(np.uint16) * 2 // 5).astype(np.uint8)
    image = Image.fromarray(out)
    draw = ImageDraw.Draw(image)
    for i, line in enumerate(lines):
        draw.text((4, 2 + i * (size + 3)), line, fill=(255, 255, 255), font=_font(size))
    return np.asarray(image)


def frame_caption(algo: str, env_id: str, rep: Replay, t: int) -> list[str]:
    return [f"{algo} \u00b7 {env_id}",
            f"step {t}/{rep.length}   return {rep.returns[t]:.1f}   "
            f"energy {rep.energy[t]:.1f} J"]


# ----------------------------------------------------------------------------- encoding

def effective_fps(fps: float, ext: str) -> float:
    """The rate the file will play at (GIF delays are whole centiseconds)."""
    if ext == ".gif":
        return 100.0 / max(2, round(100.0 / fps))
    return fps


def write_frames(path: Path, frames: Iterable[np.ndarray], fps: float) -> int:
    """Encode `frames` into `path` by its extension, atomically; return the frame count.

    The file appears only when complete: it is written as a hidden temporary in the same
    folder and renamed; on any error (or Ctrl-C) the temporary is removed."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in FORMATS:
        raise RenderError(f"{path}: unknown extension {path.suffix!r}; use "
                          f"{', '.join(FORMATS)}")
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.part{ext}")
    count = 0
    try:
        if ext == ".mp4":
            import imageio.v2 as iio2
            writer = iio2.get_writer(tmp, format="FFMPEG", mode="I", fps=fps,
                                     codec="libx264", pixelformat="yuv420p", quality=None,
                                     macro_block_size=2, ffmpeg_log_level="error",
                                     output_params=X264_PARAMS)
            try:
                for frame in frames:
                    writer.append_data(frame)
                    count += 1
            finally:
                writer.close()
        else:
            import imageio.v3 as iio
            if ext == ".gif":
                options = {"duration": 10 * max(2, round(100.0 / fps)), "loop": 0}
            else:
                options = {"duration": max(1, round(1000.0 / fps)), "loop": 0,
                           "quality": WEBP_QUALITY, "method": WEBP_METHOD}
            with iio.imopen(tmp, "w", plugin="pillow", extension=ext) as file:
                for frame in frames:
                    file.write(frame, is_batch=False, **options)
                    count += 1
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return count


# ----------------------------------------------------------------------------- CLI

class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        raise RenderError(message)


def _size(text: str) -> int:
    try:
        value = int(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from err
    if not 16 <= value <= MAX_SIDE:
        raise argparse.ArgumentTypeError(f"must be 16..{MAX_SIDE}, got {value}")
    return value


def _fps(text: str) -> float:
    try:
        value = float(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from err
    if not 0 < value <= 240:
        raise argparse.ArgumentTypeError(f"must be in (0, 240], got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Replay a stored evaluation episode of a run "
                "(RUN_DIR/trajectories.npz) in a headless MuJoCo env, check it against the "
                "stored observations, and write it as a video.")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a run folder")
    p.add_argument("--episode", type=int, default=0,
                   help="episode of the last evaluation (default 0)")
    p.add_argument("--out", type=Path, default=None,
                   help="output file: .mp4, .gif or .webp (default RUN_DIR/episode<I>.mp4)")
    p.add_argument("--width", type=_size, default=320, help="frame width (default 320)")
    p.add_argument("--height", type=_size, default=240, help="frame height (default 240)")
    p.add_argument("--fps", type=_fps, default=None,
                   help=f"frames per second (default: the task's real-time rate 1/dt, at "
                        f"most {GIF_MAX_FPS})")
    return p


def run(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    out: Path = args.out if args.out is not None else args.run_dir / f"episode{args.episode}.mp4"
    ext = out.suffix.lower()
    if ext not in FORMATS:
        raise RenderError(f"{out}: unknown extension {out.suffix!r}; use "
                          f"{', '.join(FORMATS)}")
    if ext == ".mp4" and (args.width % 2 or args.height % 2):
        raise RenderError(f"--width {args.width} --height {args.height}: H.264 (.mp4) needs "
                          "even sizes")
    if ext == ".gif" and args.fps is not None and args.fps > GIF_MAX_FPS:
        raise RenderError(f"--fps {args.fps:g}: GIF frame delays are whole centiseconds and "
                          f"browsers slow delays under 20 ms; use at most {GIF_MAX_FPS} for "
                          ".gif, or .mp4 / .webp")
    if out.exists() and out.is_dir():
        raise RenderError(f"--out {out}: is a folder")
    ep = load_episode(args.run_dir, args.episode)
    env = make_mujoco_env(ep.env_id, ep.env_kwargs)
    try:
        rep = replay(ep, env)
        fps = args.fps or min(1.0 / rep.dt, GIF_MAX_FPS)
        camera = default_camera(env)
        with Renderer(env.unwrapped.model, args.width, args.height, camera) as renderer:
            tty = sys.stderr.isatty()

            def frames() -> Iterator[np.ndarray]:
                for t in range(1, rep.length + 1):
                    if tty and (t % 10 == 0 or t == rep.length):
                        print(f"\r{PROG}: frame {t}/{rep.length}", end="", file=sys.stderr,
                              flush=True)
                    yield caption(renderer.frame(rep, t),
                                  frame_caption(ep.algo, ep.env_id, rep, t))

            out.parent.mkdir(parents=True, exist_ok=True)
            try:
                count = write_frames(out, frames(), fps)
            finally:
                if tty:
                    print(file=sys.stderr)
    finally:
        env.close()
    end = "terminated" if rep.terminated else "time limit"
    print(f"{PROG}: wrote {out}: {ep.name} ({ep.env_id}, {ep.algo}), {count} frames, "
          f"{args.width}x{args.height} at {effective_fps(fps, ext):g} fps; the replay matched "
          f"all {ep.length} stored observations; return {rep.returns[-1]:.1f}, energy "
          f"{rep.energy[-1]:.1f} J, ended by {end}")
    return 0


def main(argv: list[str] | None = None) -> int:
    return cli_main(PROG, run, argv, (RenderError,))


if __name__ == "__main__":
    sys.exit(main())
