"""CI: check what `cprl-report` wrote for the micro-sweep (every algo, InvertedPendulum-v5),
gait animation and strips included."""

import csv
import re
import sys
from html import unescape
from pathlib import Path

ALGOS = ("sac", "cprl", "rpc", "vib", "lzsac", "non_infonce", "non_cp")


def main(report: Path) -> int:
    problems = []
    html = (report / "report.html").read_text()
    if re.search(r"""(src|href)=["']https?://""", html):
        problems.append("report.html refers to an external URL")
    if html.count("<table") < 2:
        problems.append("report.html has fewer than two tables")
    for kind in ("md", "csv", "tex"):
        if not (report / "tables" / f"table_d2_return.{kind}").exists():
            problems.append(f"missing tables/table_d2_return.{kind}")
    with open(report / "tables" / "table_d2_return.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for algo in ALGOS:
        cells = [r for r in rows if r["algo"] == algo]
        if not cells:
            problems.append(f"Table D2 has no cell for {algo}")
        elif any(r["n"] != "2" for r in cells):
            problems.append(f"Table D2 cell of {algo} does not have both seeds")
    # the across-sweep Table D2 (issue 27, analysis/across.py) takes only runs at SPEC's
    # defaults; the micro-sweep's runs hold batch_size 64 and hidden_size 64, so none of its
    # tables may be built, and the report must say which keys kept each method out
    # (tests/test_report_cli.py builds them from synthetic runs at the defaults)
    for name in ("table_d2_return_all_sweeps.csv", "aggregate.md", "aggregate.csv",
                 "sources_all_sweeps.csv"):
        if (report / "tables" / name).exists():
            problems.append(f"tables/{name} built from runs off SPEC's defaults")
    kept_out = re.findall(r"left out: (\S+) on InvertedPendulum-v5 \(sweep ci_micro\): not at "
                          r"SPEC's defaults \(batch_size=64, hidden_size=64\)", unescape(html))
    if len(set(kept_out)) != 5:  # Table D2's five methods; the ablations never enter
        problems.append(f"report.html says why {len(set(kept_out))} of the 5 methods are kept "
                        "out of the across-sweep tables, not 5")
    # what made the runs (provenance.json): every trial of the micro-sweep wrote one
    for kind in ("md", "csv"):
        if not (report / "tables" / f"provenance.{kind}").exists():
            problems.append(f"missing tables/provenance.{kind}")
    if (report / "tables" / "provenance.csv").exists():
        with open(report / "tables" / "provenance.csv", newline="") as f:
            made = list(csv.DictReader(f))
        if sum(int(r["runs"]) for r in made) != 2 * len(ALGOS):
            problems.append("tables/provenance.csv does not count every run")
        lacking = [r["run_ids"] for r in made if "provenance.json" in r["code"]]
        if lacking:
            problems.append(f"runs without a readable provenance.json: {' '.join(lacking)}")
    figures = sorted(p.name for p in (report / "figures").glob("*.png"))
    for stem in ("fig_d2_", "fig_d5_", "fig_d6_", "fig_d8_"):
        if not any(name.startswith(stem) for name in figures):
            problems.append(f"no {stem}*.png figure")
    # the gait animation of InvertedPendulum-v5 (a MuJoCo task) and a strip per algo
    if html.count('<img class="gait-animation"') != 1:
        problems.append("report.html does not hold exactly one gait animation")
    for algo in ALGOS:
        if not any(n.startswith("fig_gait_") and n.endswith(f"_{algo}.png") for n in figures):
            problems.append(f"no gait strip fig_gait_*_{algo}.png")
    for png in (report / "figures").glob("*.png"):
        if not png.with_suffix(".pdf").exists():
            problems.append(f"{png.name} has no PDF twin")
    for line in problems:
        print(f"check_report: {line}", file=sys.stderr)
    print(f"check_report: {len(figures)} figures, {'FAILED' if problems else 'ok'}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1])))
