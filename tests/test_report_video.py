"""The report's Gaits section (analysis/video.py): one animation per (sweep, MuJoCo task)
with every method in step, a gait strip per method in figures/, the run and episode
choices, the cache across reruns, --no-video, no off-screen GL, and damaged or synthetic
trajectories. Runs come from real env rollouts (tests/conftest.py)."""

from __future__ import annotations

import base64
import re
import shutil
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pandas as pd
import pytest
from conftest import rendering_problem, write_rollout_run

from analysis import cli, video
from analysis.synthetic import write_run
from analysis.video import gait_cycle, median_index
from cprl import render as rd

AMPS = {"s0": 0.3, "s1": 0.6, "s2": 0.45}


def make_results(root: Path) -> Path:
    for name, amp in AMPS.items():
        write_rollout_run(root / "walk" / f"sac_{name}", "Hopper-v5", "sac", int(name[1]),
                          amp=amp, period=15)
    write_rollout_run(root / "walk" / "cprl_s0", "Hopper-v5", "cprl", 0, amp=0.4, period=25)
    write_run(root / "walk" / "sac_pendulum_s0", "sac", "Pendulum-v1", 0, 4000)
    return root


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    if rendering_problem() is not None:
        pytest.skip(rendering_problem())  # the tests below say so under CI
    root = make_results(tmp_path_factory.mktemp("gaits"))
    assert cli.main([str(root), "--bootstrap-reps", "100"]) == 0
    return root


def animations(page: str) -> list[tuple[dict, bytes]]:
    out = []
    for tag in re.findall(r'<img class="gait-animation"[^>]*>', page):
        attrs = dict(re.findall(r'([a-z-]+)="([^"]*)"', tag))
        assert attrs["src"].startswith("data:image/webp;base64,")
        out.append((attrs, base64.b64decode(attrs["src"].split(",", 1)[1])))
    return out


def test_one_animation_per_task_with_every_method_in_step(built, needs_rendering):
    report = built / "report"
    page = (report / "report.html").read_text()
    anims = animations(page)
    assert len(anims) == 1  # Hopper-v5; Pendulum-v1 is not MuJoCo
    attrs, data = anims[0]
    frames = iio.imread(data, index=..., extension=".webp", plugin="pillow")
    # 4 s of Hopper (dt 0.008) every 6th step: 83 frames, both panels in every frame
    assert attrs["data-frames"] == "83" and len(frames) == 83 and attrs["data-panels"] == "2"
    options = video.GaitOptions()
    assert frames.shape[2] == 2 * options.width and frames.shape[1] > options.height
    assert "No animation for tasks that are not MuJoCo: <code>Pendulum-v1</code>" in page
    for algo in ("cprl", "sac"):
        png = report / "figures" / f"fig_gait_walk_Hopper-v5_{algo}.png"
        assert png.is_file() and png.with_suffix(".pdf").is_file()
        strip = iio.imread(png)
        assert strip.shape[1] == options.strip_frames * (options.width * 3 // 5)
    assert page.count('class="gait-strip"') == 2
    # self-contained: nothing but data URIs
    assert not re.search(r"""(src|href)=["'](?!data:)""", page)


def test_the_median_run_and_its_median_episode_are_shown(built, needs_rendering):
    page = (built / "report" / "report.html").read_text()
    finals = {name: float(pd.read_csv(built / "walk" / f"sac_{name}" / "eval.csv")
                          ["return_mean"].iloc[-1]) for name in AMPS}
    ranked = sorted(finals, key=finals.get)
    median = ranked[(len(ranked) - 1) // 2]
    returns = rd.episode_returns(built / "walk" / f"sac_{median}" / "trajectories.npz")
    episode = video.median_index(list(returns))
    assert re.search(rf"SAC: run <code>walk/sac_{median}</code> \(seed {median[1]}, final "
                     rf"return {finals[median]:.1f}, the median of 3 run\(s\)\), episode "
                     rf"{episode} of 3 \(return {returns[episode]:.1f}", page)


def test_rerun_renders_only_what_changed(built, tmp_path, monkeypatch, needs_rendering):
    root = tmp_path / "copy"
    shutil.copytree(built, root)
    cache = root / "report" / video.CACHE_DIR
    assert len(list(cache.glob("*.npz"))) == 2 and len(list(cache.glob("*.webp"))) == 1

    class NoRenderer:
        def __init__(self, *args, **kwargs):
            raise AssertionError("rendered although the cache holds every clip")

    with monkeypatch.context() as patch:
        patch.setattr(rd, "Renderer", NoRenderer)
        assert cli.main([str(root), "--bootstrap-reps", "100", "--strict"]) == 0
    page = (root / "report" / "report.html").read_text()
    assert "2 clip(s) from the cache, 0 rendered" in page and len(animations(page)) == 1
    assert animations(page)[0][1] == animations(
        (built / "report" / "report.html").read_text())[0][1]
    # new trajectories for cprl: only its clip is rendered again, and the stale entry goes
    write_rollout_run(root / "walk" / "cprl_s0", "Hopper-v5", "cprl", 0, amp=0.35, period=25)
    assert cli.main([str(root), "--bootstrap-reps", "100"]) == 0
    page = (root / "report" / "report.html").read_text()
    assert "1 clip(s) from the cache, 1 rendered" in page
    cache = root / "report" / video.CACHE_DIR
    assert len(list(cache.glob("*.npz"))) == 2 and len(list(cache.glob("*.webp"))) == 1


def test_no_video_skips_the_section_with_a_note(tmp_path):
    root = make_results(tmp_path / "res")
    out = tmp_path / "out"
    assert cli.main([str(root), "--out", str(out), "--no-video", "--bootstrap-reps", "100"]) == 0
    page = (out / "report.html").read_text()
    assert not animations(page) and 'id="gaits"' not in page
    assert "Gait animations and strips skipped (--no-video)" in page
    assert not list((out / "figures").glob("fig_gait_*"))
    assert list((out / "figures").glob("fig_d2_*.png")) and not (out / video.CACHE_DIR).exists()


def test_no_offscreen_gl_is_one_note_and_the_rest_is_built(tmp_path, monkeypatch, capsys):
    class NoDisplay:
        def __init__(self, *args):
            raise RuntimeError("Cannot initialize a EGL device display")

    monkeypatch.setattr(rd, "_gl_context_class", lambda: ("egl", NoDisplay))
    root = make_results(tmp_path / "res")
    out = tmp_path / "out"
    assert cli.main([str(root), "--out", str(out), "--bootstrap-reps", "100"]) == 0
    page = (out / "report.html").read_text()
    notes = re.findall(r'<li class="warn">([^<]*)</li>', page)
    gait_notes = [n for n in notes if "ait" in n]
    assert len(gait_notes) == 1
    assert gait_notes[0].startswith("Gait animations and strips not built: off-screen "
                                    "rendering is unavailable (MUJOCO_GL=egl): RuntimeError")
    assert not animations(page) and not list((out / "figures").glob("fig_gait_*"))
    for stem in ("fig_d2_", "fig_d4_"):
        assert list((out / "figures").glob(f"{stem}*.png")), stem
    assert (out / "tables" / "table_d2_return.md").is_file()
    assert "off-screen rendering is unavailable" in capsys.readouterr().err


def test_a_run_that_does_not_replay_gives_way_to_the_next(tmp_path, needs_rendering):
    root = make_results(tmp_path / "res")
    finals = {name: float(pd.read_csv(root / "walk" / f"sac_{name}" / "eval.csv")
                          ["return_mean"].iloc[-1]) for name in AMPS}
    ranked = sorted(finals, key=finals.get)
    median, next_one = ranked[1], ranked[0]  # lower median first, then outwards
    path = root / "walk" / f"sac_{median}" / "trajectories.npz"
    with np.load(path) as data:
        arrays = {k: data[k].copy() for k in data.files}
    for i in range(3):
        arrays[f"ep{i}_states"][1] += 1e-3
    np.savez(path, **arrays)
    assert cli.main([str(root), "--bootstrap-reps", "100"]) == 0
    page = (root / "report" / "report.html").read_text()
    assert f"SAC: run <code>walk/sac_{next_one}</code>" in page and len(animations(page)) == 1
    assert re.search(rf"walk/sac_{next_one} stands in for walk/sac_{median}: \S+ episode \d "
                     r"does not replay: the observation first differs at step 1", page)


def test_synthetic_trajectories_are_one_note_per_task(tmp_path):
    """Made-up trajectories (analysis.synthetic) do not replay: one note, no animation."""
    root = tmp_path / "res"
    for algo in ("cprl", "sac"):
        for seed in (0, 1):
            write_run(root / "main" / f"{algo}_s{seed}", algo, "Walker2d-v5", seed, 6000)
    assert cli.main([str(root), "--bootstrap-reps", "100"]) == 0
    page = (root / "report" / "report.html").read_text()
    notes = [n for n in re.findall(r'<li class="warn">([^<]*)</li>', page) if "gaits" in n]
    assert len(notes) == 1 and not animations(page)
    assert notes[0].startswith("gaits, sweep main, Walker2d-v5: no animation for CPRL, SAC: "
                               "none of their runs replays (4 tried;")


def test_gait_cycle_finds_the_period_of_the_actions():
    t = np.arange(1000)[:, None]
    rng = np.random.default_rng(0)
    actions = np.sin(2 * np.pi * t / 12.5 + np.arange(3)) + 0.1 * rng.normal(size=(1000, 3))
    start, period, how = gait_cycle(actions, dt=0.05)
    assert period == pytest.approx(12.5, abs=0.3) and "period of the actions" in how
    assert 250 <= start <= 1000 - period
    noise = rng.normal(size=(1000, 3))
    start, period, how = gait_cycle(noise, dt=0.05)
    assert period == 20 and "fixed 1 s window" in how
    short = np.zeros((10, 2))
    start, period, _ = gait_cycle(short, dt=0.008)
    assert start == 0 and period == 10


def test_median_index_is_the_lower_median():
    assert median_index([5.0, 1.0, 3.0]) == 2
    assert median_index([4.0, 1.0, 3.0, 2.0]) == 3  # sorted 1,2,3,4: lower median 2
    assert median_index([7.0]) == 0
