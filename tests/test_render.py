"""`cprl-render`: checked replay of stored episodes, one frame per step in every format,
damaged trajectories and bad input (exit 2, one line, nothing written), no off-screen GL,
and the tracking camera."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import imageio.v2 as iio2
import imageio.v3 as iio
import mujoco
import numpy as np
import pytest

from cprl import render as rd
from cprl.cli import main as train_main
from cprl.envs import make_env, root_body_id

TINY = {"learning_starts": 100, "batch_size": 32, "eval_every": 100, "eval_episodes": 2,
        "log_every": 50, "checkpoint_every": 300, "hidden_size": 32, "threads": 1,
        "buffer_size": 1000}
SIZE = ["--width", "96", "--height", "72"]


def sets(overrides):
    return [arg for k, v in overrides.items() for arg in ("--set", f"{k}={v}")]


def train(out: Path, env: str, algo: str = "sac", steps: int = 300) -> Path:
    assert train_main(["--algo", algo, "--env", env, "--seed", "0", "--steps", str(steps),
                       "--out", str(out), "--quiet", *sets(TINY)]) == 0
    return out


@pytest.fixture(scope="module")
def hopper(tmp_path_factory) -> Path:
    """A fresh tiny cprl-train run on Hopper-v5 (its episodes end in a few dozen steps)."""
    return train(tmp_path_factory.mktemp("render") / "hopper", "Hopper-v5")


def episode_length(run: Path, episode: int) -> int:
    with np.load(run / "trajectories.npz") as data:
        return len(data[f"ep{episode}_actions"])


def count_frames(path: Path) -> tuple[int, tuple]:
    if path.suffix == ".mp4":
        reader = iio2.get_reader(path, format="FFMPEG")
        try:
            n = reader.count_frames()
            shape = reader.get_data(0).shape
            assert reader.get_meta_data()["codec"] == "h264"
        finally:
            reader.close()
        return n, shape
    frames = iio.imread(path, index=..., plugin="pillow")
    return len(frames), frames.shape[1:]


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".part" in p.name)


# ----------------------------------------------------------------------------- formats

@pytest.mark.parametrize("ext", [".mp4", ".gif", ".webp"])
def test_one_frame_per_step_in_each_format(hopper, ext, needs_rendering, capsys):
    out = hopper.parent / f"ep1{ext}"
    assert rd.main([str(hopper), "--episode", "1", "--out", str(out), *SIZE]) == 0
    n, shape = count_frames(out)
    assert n == episode_length(hopper, 1)
    assert shape[:2] == (72, 96)
    line = capsys.readouterr().out.strip()
    assert f"{n} frames" in line and f"matched all {n} stored observations" in line
    assert not leftovers(hopper.parent)


def test_default_output_and_picture(hopper, needs_rendering):
    assert rd.main([str(hopper), *SIZE]) == 0
    out = hopper / "episode0.mp4"
    assert count_frames(out)[0] == episode_length(hopper, 0)
    frame = iio2.get_reader(out, format="FFMPEG").get_data(3)
    assert frame.std() > 10  # a drawn scene, not a blank buffer
    assert frame[:8].mean() < frame[20:].mean()  # the caption's darkened band on top


def test_camera_tracks_the_root_body(needs_rendering):
    """The camera looks at the robot wherever it runs: far down the track too."""
    env = make_env("HalfCheetah-v5")
    env.reset(seed=0)
    model = env.unwrapped.model
    root = root_body_id(model)
    with rd.Renderer(model, 96, 72, rd.default_camera(env)) as renderer:
        camera = renderer._camera
        assert camera.type == mujoco.mjtCamera.mjCAMERA_TRACKING
        assert camera.trackbodyid == root
        assert camera.distance == 4.0  # HalfCheetah-v5's own default camera distance
        frames = []
        for x in (0.0, 25.0):
            mujoco.mj_resetData(model, renderer.data)
            renderer.data.qpos[0] = x
            frames.append(renderer.draw())
            np.testing.assert_allclose(camera.lookat, renderer.data.subtree_com[root])
        assert camera.lookat[0] > 25
    # the robot is drawn in the same place: the sky above the floor is the same
    assert np.abs(frames[0][:10].astype(float) - frames[1][:10]).mean() < 5
    env.close()


def test_camera_distance_where_gymnasium_sets_none():
    """Swimmer-v5's Gymnasium camera sets no distance: the camera stands two robot spans away
    (its three 1 m links, end to end, plus the capsules' ends), not at MuJoCo's 1.5 x the
    model's extent (which counts the floor). Tasks that set one keep theirs."""
    swimmer = make_env("Swimmer-v5")
    model = swimmer.unwrapped.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    robot = [g for g in range(model.ngeom) if model.geom_bodyid[g] != 0]
    by_hand = max(np.linalg.norm(data.geom_xpos[i] - data.geom_xpos[j])
                  + model.geom_rbound[i] + model.geom_rbound[j] for i in robot for j in robot)
    assert 3.0 < by_hand < 3.5
    assert rd.robot_span(model) == pytest.approx(by_hand)
    assert rd.default_camera(swimmer)["distance"] == pytest.approx(rd.SPANS_AWAY * by_hand)
    assert rd.default_camera(swimmer)["distance"] < 1.5 * model.stat.extent  # MuJoCo default
    ant = make_env("Ant-v5")
    assert rd.default_camera(ant)["distance"] == 4.0  # Ant-v5's own
    swimmer.close()
    ant.close()


# ----------------------------------------------------------------------------- damage

def tamper(src: Path, dst: Path, change) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("checkpoint", "*.mp4", "*.gif",
                                                            "*.webp"))
    with np.load(dst / "trajectories.npz") as data:
        arrays = {k: data[k].copy() for k in data.files}
    change(arrays)
    np.savez(dst / "trajectories.npz", **arrays)
    return dst


def run_cli(args, capsys) -> tuple[int, str]:
    code = rd.main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, captured.err


def _bump_state(a):
    a["ep0_states"][5, 2] += 1e-3


def _bump_action(a):
    a["ep0_actions"][3, 0] += 0.05


def _bump_reward(a):
    a["ep0_rewards"][4] += 1.0


def _cut(a):
    for k in ("states", "actions", "rewards"):
        a[f"ep0_{k}"] = a[f"ep0_{k}"][:-3]


def _seed(a):
    a["seeds"][0] += 1


@pytest.mark.parametrize("change, what, step", [
    (_bump_state, "the observation", "5"),
    (_bump_action, "the reward", "3"),  # a changed action costs more control at once
    (_bump_reward, "the reward", "4"),
    (_cut, "the episode's end", None),
    (_seed, "the observation", "0"),
])
def test_tampered_trajectory_exits_2_and_writes_nothing(hopper, tmp_path, change, what,
                                                        step, capsys):
    run = tamper(hopper, tmp_path / "damaged", change)
    out = tmp_path / "damaged.mp4"
    code, err = run_cli([run, "--out", out, *SIZE], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cprl-render: error:")
    assert "episode 0 does not replay" in lines[0] and what in lines[0]
    n = episode_length(run, 0)
    assert f"at step {step if step is not None else n} of {n}" in lines[0]
    assert not out.exists() and not leftovers(tmp_path)


# ----------------------------------------------------------------------------- bad input

@pytest.fixture(scope="module")
def pendulum(tmp_path_factory) -> Path:
    return train(tmp_path_factory.mktemp("render") / "pendulum", "Pendulum-v1", steps=200)


def test_bad_input_is_one_line_exit_2_and_nothing_written(hopper, pendulum, tmp_path,
                                                          capsys):
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(hopper / "config.json", bare / "config.json")
    shutil.copy(hopper / "eval.csv", bare / "eval.csv")
    cases = [
        ([bare], "no trajectories.npz"),
        ([tmp_path / "missing"], "no such run folder"),
        ([pendulum, "--out", tmp_path / "p.mp4"], "Pendulum-v1 is not a MuJoCo task"),
        ([hopper, "--episode", "7", "--out", tmp_path / "e.mp4"],
         "episode 7 is out of range"),
        ([hopper, "--episode", "-1", "--out", tmp_path / "e.mp4"],
         "episode -1 is out of range"),
        ([hopper, "--out", tmp_path / "e.avi"], "unknown extension '.avi'"),
        ([hopper, "--out", tmp_path / "e.mp4", "--width", "97"], "needs even sizes"),
        ([hopper, "--out", tmp_path / "e.gif", "--fps", "100"], "at most 50"),
        ([hopper, "--width", "8"], "must be 16..4096"),
        ([hopper, "--fps", "0"], "must be in (0, 240]"),
    ]
    before = sorted(p.name for p in hopper.iterdir())
    for args, expected in cases:
        code, err = run_cli(args, capsys)
        lines = err.strip().splitlines()
        assert code == 2, args
        assert len(lines) == 1 and expected in lines[0], (args, err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bare"]
    assert sorted(p.name for p in bare.iterdir()) == ["config.json", "eval.csv"]
    assert sorted(p.name for p in hopper.iterdir()) == before
    assert not list(pendulum.glob("episode*"))


def test_damaged_archive_is_one_line(hopper, tmp_path, capsys):
    run = tmp_path / "cut"
    shutil.copytree(hopper, run, ignore=shutil.ignore_patterns("checkpoint", "*.mp4"))
    data = (run / "trajectories.npz").read_bytes()
    (run / "trajectories.npz").write_bytes(data[: len(data) // 2])
    code, err = run_cli([run], capsys)
    assert code == 2 and "unreadable" in err and len(err.strip().splitlines()) == 1
    assert not (run / "episode0.mp4").exists()


# ----------------------------------------------------------------------------- no GL

def test_no_offscreen_gl_is_its_own_one_line_error(hopper, tmp_path):
    """A real EGL failure (an EGL device that does not exist), in a fresh process."""
    out = tmp_path / "x.mp4"
    env = {**os.environ, "MUJOCO_GL": "egl", "MUJOCO_EGL_DEVICE_ID": "99"}
    proc = subprocess.run([sys.executable, "-m", "cprl.render", str(hopper), "--out",
                           str(out)], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert "off-screen rendering is unavailable (MUJOCO_GL=egl)" in lines[0]
    assert not out.exists() and not leftovers(tmp_path)


def test_rendering_turned_off(hopper, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MUJOCO_GL", "off")
    code, err = run_cli([hopper, "--out", tmp_path / "x.webp"], capsys)
    assert code == 2 and "off-screen rendering is unavailable: MUJOCO_GL=off" in err
    assert not list(tmp_path.iterdir())


# ----------------------------------------------------------------------------- replays

def test_replay_states_reproduce_the_observations(hopper):
    """The saved MuJoCo states are the ones the stored observations came from."""
    ep = rd.load_episode(hopper, 0)
    rep = rd.replay(ep)
    env = make_env("Hopper-v5")
    env.reset(seed=0)
    base = env.unwrapped
    for t in (0, ep.length // 2, ep.length - 1):
        rep.stepped(base.model, base.data, t)
        mujoco.mj_forward(base.model, base.data)
        np.testing.assert_array_equal(base._get_obs().astype(np.float32), ep.states[t])
    assert rep.returns[-1] == pytest.approx(ep.rewards.sum())
    assert rep.energy[-1] == pytest.approx(ep.energy, rel=1e-9)
    env.close()
