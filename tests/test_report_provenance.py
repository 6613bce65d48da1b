"""The report's provenance (issue 18): each run's provenance.json loaded, tables/provenance.md
(per sweep, runs per distinct combination, runs without it listed), the note under every
table whose runs came from different commits or versions, and the shipped results/repro."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest

from analysis import cli
from analysis import provenance as prov
from analysis.load import load_results
from analysis.synthetic import provenance_entry, write_run

REPRO = Path(__file__).resolve().parents[1] / "results" / "repro"
STEPS = 8000
A, B, C = "a" * 40, "b" * 40, "c" * 40
T1, T2 = "2.13.0+cpu", "2.14.0"
SB3 = {"stable-baselines3": "2.9.2"}


def _sections(md: str) -> dict[str, str]:
    """A report Markdown file's text per sweep section ('## Sweep `x`')."""
    parts = re.split(r"^## Sweep `([^`]*)`$", md, flags=re.M)
    return {parts[i]: parts[i + 1] for i in range(1, len(parts), 2)}


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _write_mixed(root: Path) -> Path:
    """Sweep `main` (Hopper): runs from commits A, B and C (the SB3 runs), torch T1 and T2,
    one dirty tree. Sweep `same` (Walker2d): one commit and one set of versions, one torch
    version not recorded. Sweep `partial`: two runs with provenance, one without, one with an
    unreadable file."""
    main = root / "main"
    write_run(main / "cprl_s0", "cprl", "Hopper-v5", 0, STEPS, provenance=provenance_entry(A))
    write_run(main / "cprl_s1", "cprl", "Hopper-v5", 1, STEPS,
              provenance=provenance_entry(A, dirty=True))
    write_run(main / "sac_s0", "sac", "Hopper-v5", 0, STEPS, provenance=provenance_entry(A))
    write_run(main / "sac_s1", "sac", "Hopper-v5", 1, STEPS,
              provenance=provenance_entry(B, torch=T2))
    for seed in (0, 1):
        write_run(main / f"sb3_sac_s{seed}", "sb3_sac", "Hopper-v5", seed, STEPS,
                  provenance=provenance_entry(C, **SB3), reference=True)
    same = root / "same"
    write_run(same / "cprl_s0", "cprl", "Walker2d-v5", 0, STEPS,
              provenance=provenance_entry(A, torch=None))
    write_run(same / "cprl_s1", "cprl", "Walker2d-v5", 1, STEPS, provenance=provenance_entry(A))
    write_run(same / "sac_s0", "sac", "Walker2d-v5", 0, STEPS, provenance=provenance_entry(A))
    partial = root / "partial"
    for seed in (0, 1):
        write_run(partial / f"sac_s{seed}", "sac", "Hopper-v5", seed, STEPS,
                  provenance=provenance_entry(A))
    write_run(partial / "sac_s2", "sac", "Hopper-v5", 2, STEPS)
    write_run(partial / "sac_s3", "sac", "Hopper-v5", 3, STEPS)
    (partial / "sac_s3" / "provenance.json").write_text('{"schema": 1, "attempts": [{')
    return root


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    root = _write_mixed(tmp_path_factory.mktemp("results"))
    out = root.parent / f"{root.name}-report"
    assert cli.main([str(root), "--out", str(out), "--strict", "--no-video",
                     "--bootstrap-reps", "200"]) == 0
    return root, out


# ----- loading -----

def test_runs_carry_their_provenance_and_a_bad_file_does_not_drop_the_run(tmp_path):
    root = _write_mixed(tmp_path)
    results = load_results(root)
    runs = {r.run_id: r for r in results.runs}
    assert len(runs) == 13 and not results.skipped
    assert runs["main/sac_s1"].attempts[0]["code"]["git_commit"] == B
    assert runs["main/sac_s1"].provenance["schema"] == 1
    assert runs["partial/sac_s2"].provenance is None
    assert runs["partial/sac_s2"].provenance_problem == ""
    bad = runs["partial/sac_s3"]
    assert bad.provenance is None and "invalid JSON" in bad.provenance_problem
    assert any("provenance.json" in n for n in bad.notes)
    (root / "main" / "cprl_s0" / "provenance.json").write_text('{"schema": 1, "attempts": []}')
    (root / "main" / "cprl_s1" / "provenance.json").write_text('[1, 2]')
    runs = {r.run_id: r for r in load_results(root).runs}
    assert runs["main/cprl_s0"].provenance is None
    assert "no attempts" in runs["main/cprl_s0"].provenance_problem
    assert "attempts" in runs["main/cprl_s1"].provenance_problem


# ----- the provenance table -----

def test_provenance_table_counts_runs_per_combination(mixed):
    root, out = mixed
    rows = _rows(out / "tables" / "provenance.csv")
    main = {(r["code"], r["torch"], r["stable-baselines3"]): int(r["runs"])
            for r in rows if r["sweep"] == "main"}
    assert main == {("aaaaaaa", T1, "—"): 2, ("aaaaaaa (dirty)", T1, "—"): 1,
                    ("bbbbbbb", T2, "—"): 1, ("ccccccc", T1, "2.9.2"): 2}
    same = {(r["code"], r["torch"]): int(r["runs"]) for r in rows if r["sweep"] == "same"}
    assert same == {("aaaaaaa", T1): 2, ("aaaaaaa", "unknown"): 1}
    assert sum(int(r["runs"]) for r in rows) == len(load_results(root).runs)
    ids = {r["code"]: r["run_ids"] for r in rows if r["sweep"] == "main"}
    assert ids["ccccccc"] == "main/sb3_sac_s0 main/sb3_sac_s1"
    for r in rows:
        if r["sweep"] != "partial":
            assert r["recorded"] == "at run time" and r["cpu_model"] == "Made-up CPU @ 2.0GHz"
            assert r["threads"] == "1" and r["python"] == "3.12.3"


def test_provenance_markdown_per_sweep_lists_runs_without_provenance(mixed):
    _, out = mixed
    md = (out / "tables" / "provenance.md").read_text()
    sections = _sections(md)
    assert set(sections) == {"main", "same", "partial"}
    assert "stable-baselines3" in sections["main"]
    assert "stable-baselines3" not in sections["same"]  # no run of that sweep names it
    assert "| 2 | at run time | ccccccc |" in sections["main"]
    partial = sections["partial"]
    assert "Runs without provenance.json (1): partial/sac_s2" in partial
    assert "partial/sac_s3" in partial and "invalid JSON" in partial
    rows = [r for r in _rows(out / "tables" / "provenance.csv") if r["sweep"] == "partial"]
    assert {r["code"]: int(r["runs"]) for r in rows} == {
        "aaaaaaa": 2, prov.NO_FILE: 1, prov.UNREADABLE: 1}
    assert [r["code"] for r in rows][-2:] in ([prov.NO_FILE, prov.UNREADABLE],
                                              [prov.UNREADABLE, prov.NO_FILE])
    html = (out / "report.html").read_text()
    assert 'id="provenance"' in html and 'class="provenance" data-sweep="main"' in html
    assert "Runs without provenance.json (1): partial/sac_s2" in html


# ----- the note under the tables -----

def test_the_mixed_note_is_under_every_table_of_that_sweep_only(mixed):
    _, out = mixed
    tables = out / "tables"
    d2 = _sections((tables / "table_d2_return.md").read_text())
    assert ("Runs compared here come from 3 code commits (aaaaaaa: 3 runs, ccccccc: 2 runs, "
            "bbbbbbb: 1 run) / torch 2.13.0+cpu (5 runs) and 2.14.0 (1 run)") in d2["main"]
    assert "mujoco" not in d2["main"] and "gymnasium" not in d2["main"]
    assert "provenance" not in d2["same"]  # one commit; an unknown torch is no difference
    assert "2 of the 4 runs compared here have no readable provenance.json" in d2["partial"]
    assert "code commits" not in d2["partial"]
    for name in ("table_d2_iqm", "table_d3_cot", "table_d5_bz2", "table_d5_bz2_actions",
                 "table_d5_bz2_per_step", "table_d5_bz2_actions_per_step"):
        sections = _sections((tables / f"{name}.md").read_text())
        assert "3 code commits" in sections["main"], name
        assert "provenance" not in sections["same"], name
    html = (out / "report.html").read_text()
    assert html.count("Runs compared here come from 3 code commits") >= 7


def test_claims_and_reference_get_their_own_runs_note(mixed):
    _, out = mixed
    claims = (out / "tables" / "claims.md").read_text()
    head, _, tail = claims.partition("\n## Provenance\n")
    assert tail, "claims.md has no Provenance section"
    assert "provenance" not in head.lower()
    # The claims compare this harness's methods only: the SB3 runs (commit C) are not in it.
    assert ("Sweep `main`: Runs compared here come from 2 code commits (aaaaaaa: 3 runs, "
            "bbbbbbb: 1 run)") in tail
    assert "ccccccc" not in tail and "`same`" not in tail
    reference = (out / "tables" / "reference.md").read_text()
    assert "\n## Provenance\n" in reference
    assert ("Sweep `main`: Runs compared here come from 3 code commits (ccccccc: 2 runs, "
            "aaaaaaa: 1 run, bbbbbbb: 1 run)") in reference


def test_no_note_when_every_run_shares_commit_and_versions(tmp_path):
    root = tmp_path / "results"
    for algo in ("cprl", "sac"):
        for seed in (0, 1):
            write_run(root / "main" / f"{algo}_s{seed}", algo, "Hopper-v5", seed, STEPS,
                      provenance=[provenance_entry(A), provenance_entry(A, start_step=4000)])
    out = tmp_path / "report"
    assert cli.main([str(root), "--out", str(out), "--strict", "--no-video",
                     "--bootstrap-reps", "200"]) == 0
    for md in (out / "tables").glob("*.md"):
        if md.name != "provenance.md":
            assert "provenance" not in md.read_text().lower(), md.name
    rows = _rows(out / "tables" / "provenance.csv")
    assert [(r["code"], int(r["runs"])) for r in rows] == [("aaaaaaa", 4)]


def test_compare_note_counts_each_run_once_per_value_and_ignores_unknowns(tmp_path):
    write_run(tmp_path / "s" / "r0", "sac", "Hopper-v5", 0, STEPS,
              provenance=[provenance_entry(A), provenance_entry(B, start_step=4000)])
    write_run(tmp_path / "s" / "r1", "sac", "Hopper-v5", 1, STEPS,
              provenance=provenance_entry(A, mujoco=None, gymnasium="1.5.0"))
    write_run(tmp_path / "s" / "r2", "sac", "Hopper-v5", 2, STEPS,
              provenance=provenance_entry(None))  # outside a checkout: the package version
    runs = load_results(tmp_path).runs
    note = prov.compare_note(runs)
    assert note.startswith("Runs compared here come from 3 code versions (aaaaaaa: 2 runs, "
                           "bbbbbbb: 1 run, package 0.1.0: 1 run)")
    assert "gymnasium 1.4.0 (2 runs) and 1.5.0 (1 run)" in note
    assert "mujoco" not in note  # 4.1.0 or unknown: no difference
    assert prov.run_row(runs[0])["code"] == "aaaaaaa + bbbbbbb"
    assert prov.compare_note(runs[1:2]) is None
    assert prov.sweep_notes(runs) == {"s": note}
    md = tmp_path / "t.md"
    md.write_text("# T\n\n| a |\n| --- |\n| 1 |\n")
    prov.append_note(md, {})
    assert md.read_text() == "# T\n\n| a |\n| --- |\n| 1 |\n"
    prov.append_note(md, prov.sweep_notes(runs))
    assert md.read_text().endswith(f"\n\n## Provenance\n\n- Sweep `s`: {note}\n")


# ----- the shipped results -----

@pytest.mark.xdist_group("shipped")
def test_shipped_repro_report_names_both_commits(shipped_report):
    out = shipped_report  # cprl-report results/ (conftest.py), built once per session
    md = _sections((out / "tables" / "provenance.md").read_text())["repro"]
    assert "17b1914" in md and "bf6b40f" in md and "afterwards" in md
    assert prov.NO_FILE not in md and prov.UNREADABLE not in md
    rows = [r for r in _rows(out / "tables" / "provenance.csv") if r["sweep"] == "repro"]
    n_runs = len(list(REPRO.glob("*/config.json")))
    assert sum(int(r["runs"]) for r in rows) == n_runs
    sb3 = sum(int(r["runs"]) for r in rows if r["code"].startswith("bf6b40f"))
    assert sb3 == sum(json.loads(p.read_text())["algo"] == "sb3_sac"
                      for p in REPRO.glob("*/config.json"))
    d2 = _sections((out / "tables" / "table_d2_return.md").read_text())["repro"]
    note = [line for line in d2.splitlines() if "code commits" in line]
    assert len(note) == 1 and "17b1914" in note[0] and "bf6b40f" in note[0]
