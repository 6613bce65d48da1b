"""`report.html`: one self-contained page (no external URL; figures as base64 PNG data URIs).

The page ends with a small inline script that, once the page has loaded, marks the root
element with `data-images-status="all-decoded"` when every <img> is complete, has a natural
size and draws an opaque last pixel row (else "broken"), plus the counts (the gait
animations, animated WebP, separately too); the browser test reads those marks.
"""

from __future__ import annotations

import base64
import datetime as _dt
from html import escape
from pathlib import Path

import pandas as pd

from analysis.figures import FigureFile
from analysis.load import Results
from analysis.style import method_label
from analysis.tables import Table, TableKind, method_rows, sorted_sweeps, sorted_tasks

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 2em;
       color: #222; max-width: 1500px; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; }
table { border-collapse: collapse; margin: .6em 0 1.2em; font-size: .92em; }
th, td { border: 1px solid #ccc; padding: .25em .6em; text-align: left; vertical-align: top; }
th { background: #f2f2f2; }
td.num { text-align: right; white-space: nowrap; }
td.bold { font-weight: bold; background: #fff6d6; }
.note { color: #555; font-size: .9em; }
.warn { color: #8a4b00; }
figure { margin: 1em 0 2em; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { color: #444; font-size: .92em; max-width: 1100px; }
code { background: #f5f5f5; padding: 0 .2em; }
"""

SCRIPT = """
// Marks the root element once every figure has been checked: data-images-status is
// 'all-decoded' when each image is complete, has a natural size, and its last pixel row
// draws opaque. The figures are opaque PNGs, so a transparent last row means the
// data ended early (a truncated PNG still reports its size from its header alone).
function lastRowOpaque(im) {
  try {
    var w = im.naturalWidth, c = document.createElement('canvas');
    c.width = w; c.height = 1;
    var ctx = c.getContext('2d');
    ctx.drawImage(im, 0, im.naturalHeight - 1, w, 1, 0, 0, w, 1);
    var d = ctx.getImageData(0, 0, w, 1).data;
    for (var i = 3; i < d.length; i += 4) { if (d[i] === 0) { return false; } }
    return true;
  } catch (e) { return false; }
}
window.addEventListener('load', function () {
  // synchronous on purpose: drawImage decodes on the spot, so the marks are set before
  // the load event returns (headless --dump-dom reads them right after)
  var imgs = Array.prototype.slice.call(document.images);
  var decoded = function (im) {
    return im.complete && im.naturalWidth > 0 && im.naturalHeight > 0 && lastRowOpaque(im);
  };
  var n = imgs.filter(decoded).length;
  var anims = imgs.filter(function (im) { return im.classList.contains('gait-animation'); });
  var root = document.documentElement;
  root.setAttribute('data-images-total', String(imgs.length));
  root.setAttribute('data-images-decoded', String(n));
  root.setAttribute('data-animations-total', String(anims.length));
  root.setAttribute('data-animations-decoded', String(anims.filter(decoded).length));
  root.setAttribute('data-images-status', n === imgs.length ? 'all-decoded' : 'broken');
  var mark = document.getElementById('image-status');
  if (mark) { mark.textContent = n + ' of ' + imgs.length + ' figures decoded'; }
});
"""


def _table(headers: list[str], rows: list[list[str]], attrs: str = "",
           classes: list[list[str]] | None = None) -> str:
    out = [f"<table{attrs}>", "<thead><tr>" + "".join(f"<th>{escape(h)}</th>" for h in headers)
           + "</tr></thead>", "<tbody>"]
    for i, row in enumerate(rows):
        cells = []
        for j, value in enumerate(row):
            cls = classes[i][j] if classes else ""
            cells.append(f"<td class=\"{cls}\">{escape(str(value))}</td>" if cls
                         else f"<td>{escape(str(value))}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def _result_table(kind: TableKind, t: Table) -> str:
    rows, classes = [], []
    for i in range(len(t.rows)):
        row, cls = [t.row_label(i)], [""]
        for env in t.columns:
            c = t.cells[(i, env)]
            row.append(c.text)
            cls.append("num bold" if c.bold else "num")
        rows.append(row)
        classes.append(cls)
    attrs = (f' class="result" data-table="{escape(kind.kind)}"'
             f' data-sweep="{escape(t.sweep)}"')
    heading = (escape(t.heading) if t.heading
               else f"Sweep <code>{escape(t.sweep or '(none)')}</code>")
    html = [f"<h3>{heading}</h3>",
            _table(["Method", *t.columns], rows, attrs, classes)]
    html += [f'<p class="note">{escape(n)}</p>' for n in t.notes]
    return "\n".join(html)


def seeds_per_cell(results: Results, finals: pd.DataFrame) -> list[list[str]]:
    """Rows (sweep, method, task, seeds in the tables, seeds left out and why)."""
    out = []
    frame = finals.copy()
    for sweep in sorted_sweeps(frame["sweep"]):
        part = frame[frame["sweep"] == sweep]
        for algo, grid in method_rows(part):
            for env in sorted_tasks(part["env"]):
                g = part[(part["algo"] == algo) & (part["grid"] == grid) & (part["env"] == env)]
                if g.empty:
                    continue
                used = g[g["used"]]
                left = g[~g["used"]]
                out.append([sweep or "(none)", method_label(algo, grid), env,
                            str(len(used)), " ".join(map(str, sorted(used["seed"]))),
                            " ".join(map(str, sorted(left["seed"]))) + (
                                " (in progress)" if len(left) else "")])
    return out


def build_html(results: Results, finals: pd.DataFrame, tables: list[TableKind],
               figures: list[FigureFile], notes: list[str], files: list[str],
               settings: dict[str, str], summaries: list | None = None,
               gaits_html: str = "", provenance_html: str = "") -> str:
    """`summaries`: (title, note, headers, rows, id) tables of single findings, such as the
    claims table, shown before the method × task tables; `gaits_html`: the gait section;
    `provenance_html`: what made the runs (analysis/provenance.py), after the tables."""
    runs = results.runs_table
    n_complete = int((runs["status"] == "complete").sum())
    n_progress = int((runs["status"] == "in progress").sum())
    parts = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
             "<title>CPRL report</title>", f"<style>{CSS}</style>", "</head>", "<body>",
             "<h1>CPRL report</h1>",
             f'<p class="note">Results folder <code>{escape(str(results.root))}</code>; '
             f"generated {escape(_dt.datetime.now().isoformat(timespec='seconds'))}. "
             '<span id="image-status"></span></p>']

    # --- summary
    parts += ['<h2 id="summary">Summary</h2>',
              f"<p>Runs found: <b>{len(runs)}</b> ({n_complete} complete, {n_progress} in "
              f"progress). Runs skipped: <b>{len(results.skipped)}</b>. Sweeps: "
              f"{escape(', '.join(s or '(none)' for s in sorted_sweeps(runs['sweep'])))}."
              "</p>"]
    parts.append(_table(["setting", "value"], [[k, v] for k, v in settings.items()],
                        ' id="settings"'))
    if results.skipped:
        parts += ["<h3>Runs skipped</h3>",
                  _table(["folder", "reason"],
                         [[s.path, s.reason] for s in results.skipped], ' id="skipped"')]
    else:
        parts.append("<p>No folder was skipped.</p>")
    if notes:
        parts += ["<h3>Items not built, and other notes</h3>", "<ul>"]
        parts += [f'<li class="warn">{escape(n)}</li>' for n in notes]
        parts.append("</ul>")
    parts += ["<h3>Seeds per cell</h3>",
              _table(["sweep", "method", "task", "seeds in tables", "seeds",
                      "left out of the final tables"],
                      seeds_per_cell(results, finals), ' id="seeds-per-cell"')]
    parts += ["<details><summary>Runs found</summary>",
              _table(["run", "sweep", "algo", "env", "grid", "seed", "status",
                      "last eval step", "evals", "notes"],
                     [[r.run_id, r.sweep, r.algo, r.env, r.grid, str(r.seed), r.status,
                       f"{r.last_eval_step:g}", str(r.n_evals), r.notes]
                      for r in runs.itertuples()], ' id="runs"'),
              "</details>"]

    # --- tables
    parts.append('<h2 id="tables">Tables</h2>')
    for title, note, headers, rows, table_id in summaries or []:
        parts += [f"<h3>{escape(title)}</h3>", f'<p class="note">{escape(note)}</p>',
                  _table(headers, rows, f' id="{escape(table_id)}"') if rows else
                  '<p class="warn">No data for this table.</p>']
    for kind in tables:
        parts.append(f"<h3>{escape(kind.title)}</h3>")
        parts += [f'<p class="note">{escape(n)}</p>' for n in kind.notes]
        if not kind.sections:
            parts.append(f'<p class="warn" data-table-empty="{escape(kind.kind)}">'
                         "No data for this table.</p>")
        for t in kind.sections:
            parts.append(_result_table(kind, t))

    # --- what made the runs (analysis/provenance.py), already HTML
    if provenance_html:
        parts.append(provenance_html)

    # --- figures
    parts.append('<h2 id="figures">Figures</h2>')
    if not figures:
        parts.append('<p class="warn">No figure could be made.</p>')
    for f in figures:
        data = base64.b64encode(Path(f.png).read_bytes()).decode("ascii")
        parts += [f'<figure id="{escape(f.name)}">',
                  f'<img alt="{escape(f.item)}: {escape(f.caption)}" '
                  f'src="data:image/png;base64,{data}">',
                  f"<figcaption><b>{escape(f.item)}.</b> {escape(f.caption)} "
                  f"(<code>figures/{escape(f.name)}.png</code>, <code>.pdf</code>)"
                  "</figcaption>", "</figure>"]

    # --- gait animations and strips (analysis/video.py), already HTML
    if gaits_html:
        parts.append(gaits_html)

    # --- files
    parts += ['<h2 id="files">Files written</h2>', "<ul>"]
    parts += [f"<li><code>{escape(p)}</code></li>" for p in files]
    parts += ["</ul>", f"<script>{SCRIPT}</script>", "</body>", "</html>", ""]
    return "\n".join(parts)
