"""The reproduction shipped in `results/repro/` (issue 10) rebuilds as committed: the sweep
check passes on every shipped trial, and `cprl-report` shows every shipped method, the SB3
reference (every task, every seed) and every figure the sweep calls for. And the Table D2
across sweeps (issue 27) takes each cell from the one sweep that holds it at the default
point: Walker2d-v5's cprl and sac from `results/repro_ablations/`, Hopper-v5's and
HalfCheetah-v5's from `results/repro/`.

The report is `cprl-report results/ --no-video`, built once per session (conftest.py's
`shipped_report`); the gaits are tested on real rollouts in test_report_video.py.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pandas as pd
import pytest
import yaml

from analysis.style import display_name
from cprl.sweep import check

pytestmark = pytest.mark.xdist_group("shipped")

RESULTS = Path(__file__).resolve().parents[1] / "results"
REPRO = RESULTS / "repro"
SWEEP = yaml.safe_load((REPRO / "sweep.yaml").read_text())
REFERENCE = "sb3_sac"


def shipped_runs(folder: Path = REPRO) -> list[dict]:
    """config.json of every run folder shipped (sweep trials and reference runs)."""
    return [json.loads(p.read_text()) for p in sorted(folder.glob("*/config.json"))]


def shipped_groups() -> list[str]:
    return sorted(p.parent.name for p in REPRO.glob(".groups/*/trial.json")
                  if json.loads(p.read_text())["status"] == "finished")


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


def test_every_shipped_method_and_the_reference_are_in_the_tables(shipped_report):
    out = shipped_report
    table = pd.read_csv(out / "tables" / "table_d2_return.csv")
    table = table[table["sweep"] == "repro"]
    runs = shipped_runs()
    assert any(r["algo"] == REFERENCE for r in runs), "no SB3 reference run shipped"
    for algo in sorted({r["algo"] for r in runs}):
        for env in {r["env"] for r in runs if r["algo"] == algo}:
            n = sum(r["algo"] == algo and r["env"] == env for r in runs)
            cell = table[(table["algo"] == algo) & (table["env"] == env)]
            assert len(cell) == 1 and cell["n"].item() == n, (algo, env)
            assert cell["method"].item() == display_name(algo)  # "(reference)" for SB3
    claims = pd.read_csv(out / "tables" / "claims.csv")
    claims = claims[claims["sweep"] == "repro"]
    if any(r["algo"] == "cprl" for r in runs):
        assert claims["claim"].str.contains("KL bound").any()
        assert claims["claim"].str.contains("InfoNCE bound").any()
    if {"sac", REFERENCE} <= {r["algo"] for r in runs}:
        reference = pd.read_csv(out / "tables" / "reference.csv")
        assert set(reference.loc[reference["sweep"] == "repro", "task"]) == set(SWEEP["envs"])


def test_every_figure_is_drawn(shipped_report):
    out = shipped_report
    runs = shipped_runs()
    envs = sorted({r["env"] for r in runs})
    wanted = ["fig_d2_learning_curves_repro", "fig_d3_cot_repro", "fig_d5_bz2_repro"]
    wanted += [f"fig_d4_actions_repro_{env}" for env in envs]
    wanted += [f"fig_d8_bounds_repro_{env}" for env in envs
               if any(r["algo"] == "cprl" and r["env"] == env for r in runs)]
    wanted += ["fig_d2_learning_curves_all_sweeps", "fig_d3_cot_all_sweeps",
               "fig_d5_bz2_all_sweeps"] + [f"fig_d4_actions_all_sweeps_{env}" for env in envs]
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


def _final(folder: Path) -> float:
    """Table D2's score at T = 100k <= 300k: the mean return over the last 10% of the run."""
    evals = pd.read_csv(folder / "eval.csv")
    return float(evals.loc[evals["step"] > 0.9 * 100_000, "return_mean"].mean())


def test_the_across_sweep_table_d2_takes_each_cell_from_its_sweep(shipped_report):
    d2 = pd.read_csv(shipped_report / "tables" / "table_d2_return_all_sweeps.csv")
    assert list(dict.fromkeys(d2["env"])) == ["Walker2d-v5", "Swimmer-v5", "Hopper-v5",
                                              "Ant-v5", "HalfCheetah-v5", "Humanoid-v5"]
    d2["source_grid"] = d2["source_grid"].fillna("")  # "" is written as an empty field
    d2 = d2[d2["n"] > 0].set_index(["algo", "env"])
    for algo in ("cprl", "sac", REFERENCE):  # Walker2d-v5: repro_ablations, default point
        row = d2.loc[(algo, "Walker2d-v5")]
        assert row["source_sweep"] == "repro_ablations"
        assert row["source_grid"] == ("I_m=-1.4,I_n=-5.0" if algo == "cprl" else "")
        folders = [RESULTS / "repro_ablations" / (
            f"{algo}_Walker2d-v5_s{s}_In-5.0_Im-1.4" if algo == "cprl"
            else f"{algo}_Walker2d-v5_s{s}") for s in (0, 1, 2)]
        assert row["n"] == 3  # the default point alone, never the five grid points pooled
        assert row["mean"] == pytest.approx(sum(map(_final, folders)) / 3)
    for (algo, env), row in d2.iterrows():
        if env in ("Hopper-v5", "HalfCheetah-v5"):
            assert (row["source_sweep"], row["source_grid"]) == ("repro", "")
            mine = [RESULTS / "repro" / f"{algo}_{env}_s{s}" for s in (0, 1, 2)]
            assert row["mean"] == pytest.approx(sum(map(_final, mine)) / 3), (algo, env)
    assert not {"non_infonce", "non_cp"} & set(d2.index.get_level_values("algo"))
    provenance = (shipped_report / "tables" / "provenance.md").read_text()
    assert "## Across sweeps: the source of each cell" in provenance
