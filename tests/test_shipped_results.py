"""The reproduction shipped in `results/repro/` (issue 10) rebuilds as committed: the sweep
check passes on every shipped trial, and `cprl-report` shows every shipped method, the SB3
reference (every task, every seed) and every figure the sweep calls for.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import yaml
from conftest import rendering_problem

from analysis.cli import main as report_main
from analysis.style import display_name
from cprl.sweep import check

REPRO = Path(__file__).resolve().parents[1] / "results" / "repro"
SWEEP = yaml.safe_load((REPRO / "sweep.yaml").read_text())
REFERENCE = "sb3_sac"


def shipped_runs() -> list[dict]:
    """config.json of every run folder shipped (sweep trials and reference runs)."""
    return [json.loads(p.read_text()) for p in sorted(REPRO.glob("*/config.json"))]


def shipped_groups() -> list[str]:
    return sorted(p.parent.name for p in REPRO.glob(".groups/*/trial.json")
                  if json.loads(p.read_text())["status"] == "finished")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro") / "report"
    video = rendering_problem() is None
    assert report_main([str(REPRO), "--out", str(out)] + ([] if video else ["--no-video"])) == 0
    return out, video


def test_shipped_groups_are_whole_and_pass_the_check():
    groups = shipped_groups()
    assert groups, "results/repro ships no finished trial"
    problems, _, _ = check.check_sweep(REPRO)
    for group in groups:
        trial = group.split("_s")[0]  # e.g. cprl_Hopper-v5 (not lzsac_Hopper-v5 for sac)
        mine = re.compile(rf"(^|/)({re.escape(group)}|{re.escape(trial)}_s\d+)[:/]")
        hits = [p for p in problems if mine.search(p)]
        assert hits == [], hits
        record = json.loads((REPRO / ".groups" / group / "trial.json").read_text())
        assert record["last_step"] == SWEEP["steps"]
        for run_dir in record["run_dirs"]:
            assert (REPRO / Path(run_dir).name / "trajectories.npz").exists()


def test_every_shipped_method_and_the_reference_are_in_the_tables(report):
    out, _ = report
    table = (out / "tables" / "table_d2_return.md").read_text()
    rows = {line.split("|")[1].strip(): line for line in table.splitlines()
            if line.startswith("| ") and not line.startswith("| Method")}
    runs = shipped_runs()
    assert any(r["algo"] == REFERENCE for r in runs), "no SB3 reference run shipped"
    for algo in sorted({r["algo"] for r in runs}):
        name = display_name(algo)  # the reference's name says "(reference)"
        assert name in rows, (name, list(rows))
        for env in {r["env"] for r in runs if r["algo"] == algo}:
            n = sum(r["algo"] == algo and r["env"] == env for r in runs)
            col = SWEEP["envs"].index(env) + 2
            assert f"(n={n})" in rows[name].split("|")[col], (algo, env, rows[name])
    claims = (out / "tables" / "claims.md").read_text()
    if any(r["algo"] == "cprl" for r in runs):
        assert "KL bound" in claims and "InfoNCE bound" in claims
    if {"sac", REFERENCE} <= {r["algo"] for r in runs}:
        assert "SB3" in (out / "tables" / "reference.md").read_text()


def test_every_figure_is_drawn(report):
    out, video = report
    runs = shipped_runs()
    envs = sorted({r["env"] for r in runs})
    wanted = ["fig_d2_learning_curves_repro", "fig_d3_cot_repro", "fig_d5_bz2_repro"]
    wanted += [f"fig_d4_actions_repro_{env}" for env in envs]
    wanted += [f"fig_d8_bounds_repro_{env}" for env in envs
               if any(r["algo"] == "cprl" and r["env"] == env for r in runs)]
    if video:
        wanted += [f"fig_gait_repro_{r['env']}_{r['algo']}" for r in runs]
    for stem in sorted(set(wanted)):
        png = out / "figures" / f"{stem}.png"
        assert png.exists(), stem
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert (out / "figures" / f"{stem}.pdf").read_bytes()[:5] == b"%PDF-"
    html = (out / "report.html").read_text()
    for algo in {r["algo"] for r in runs}:
        assert display_name(algo) in html


def test_the_shipped_sweep_is_complete():
    assert check.main([str(REPRO)]) == 0
    runs = {(r["algo"], r["env"], r["seed"]) for r in shipped_runs()}
    for algo in SWEEP["algos"]:
        for env in SWEEP["envs"]:
            for seed in SWEEP["seeds"]:
                assert (algo, env, seed) in runs, (algo, env, seed)


def test_the_shipped_reference_has_every_seed():
    runs = {(r["algo"], r["env"], r["seed"]) for r in shipped_runs()}
    for env in SWEEP["envs"]:
        for seed in SWEEP["seeds"]:
            assert (REFERENCE, env, seed) in runs, (REFERENCE, env, seed)
