"""What made the runs (each run's `provenance.json`, SPEC section 7): `tables/provenance.md`
and the note under every table whose runs came from different code or versions.

**The provenance table** (`tables/provenance.{md,csv}`, a section of `report.html`): per sweep,
one row per distinct combination of what made a run, with the number of runs that share it.
A run's combination is read off all its attempts (a resume is an attempt): the code (the
7-character commit, "(dirty)" when an attempt had uncommitted changes to tracked files,
"(dirty: unknown)" when that was not recorded; outside a checkout the package version), the
versions of python, torch, numpy, gymnasium, mujoco, ray and, for the reference runs,
stable-baselines3, the CPU model, the thread count and the device, and how the file was
recorded (at run time, or afterwards for a backfilled file). Values that differ between a run's
attempts are joined with " + ". A value recorded as null reads "unknown"; a package that an
entry does not name at all (stable-baselines3 outside the reference runs) reads "—". Runs
without a readable provenance.json are a row of their own and are listed by name.

**The note** (`compare_note`): given the runs one table compares within one sweep, a line when
they came from more than one code commit, or more than one version of torch, mujoco or
gymnasium (the packages that shape the numbers most), or when some of them have no
provenance. Unknown values are no difference by themselves: a run whose torch version was not
recorded does not make its table mixed. Notes are per sweep, as the tables are.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from html import escape
from pathlib import Path
from typing import Any

import pandas as pd

from analysis.load import Results, Run
from analysis.style import is_reference, sweep_sort_key

VERSIONS = ("python", "torch", "numpy", "gymnasium", "mujoco", "ray")
EXTRA_VERSIONS = ("stable-baselines3",)  # named only by the runs that use it
NOTE_VERSIONS = ("torch", "mujoco", "gymnasium")  # a difference in these is noted
UNKNOWN = "unknown"
ABSENT = "—"
NO_FILE = "no provenance.json"
UNREADABLE = "unreadable provenance.json"
COLUMNS = ["sweep", "runs", "recorded", "code", *VERSIONS, *EXTRA_VERSIONS, "cpu_model",
           "threads", "device", "run_ids"]
HEADERS = {"runs": "runs", "recorded": "recorded", "code": "code", "cpu_model": "CPU model",
           "threads": "threads", "device": "device"}
TABLE_NOTE = ("From each run's provenance.json, all its attempts (a resume is an attempt; values "
              "that differ between them are joined with \" + \"). code: the commit, \"(dirty)\" "
              "when tracked files had uncommitted changes; unknown: not recorded; —: not used. "
              "Runs of one config on different code, versions or CPU models need not give the "
              "same numbers.")


# ----------------------------------------------------------------------------- one run

def _text(value: Any) -> str:
    return UNKNOWN if value is None else str(value)


def _joined(values: Iterable[str]) -> str:
    return " + ".join(dict.fromkeys(values))  # distinct, in the order of the attempts


def code_id(entry: dict) -> str | None:
    """An attempt's code: the 7-character commit, else "package <version>", else None."""
    code = entry.get("code")
    if not isinstance(code, dict):
        return None
    commit = code.get("git_commit")
    if isinstance(commit, str) and commit:
        return commit[:7]
    version = code.get("package_version")
    if version is not None:
        return f"package {version}"
    return None


def code_text(attempts: list[dict]) -> str:
    """The code cell of a run: each distinct commit with its dirty flag."""
    parts = []
    for ident in dict.fromkeys(code_id(e) for e in attempts):
        if ident is None:
            parts.append(UNKNOWN)
            continue
        if ident.startswith("package "):
            parts.append(ident)
            continue
        flags = [(e.get("code") or {}).get("git_dirty") for e in attempts
                 if code_id(e) == ident]
        suffix = (" (dirty)" if any(f is True for f in flags) else
                  "" if all(f is False for f in flags) else " (dirty: unknown)")
        parts.append(ident + suffix)
    return " + ".join(parts)


def version_values(entry: dict, name: str) -> str:
    versions = entry.get("versions")
    if not isinstance(versions, dict) or name not in versions:
        return UNKNOWN if name not in EXTRA_VERSIONS else ABSENT
    return _text(versions[name])


def run_row(run: Run) -> dict[str, str]:
    """The provenance cells of one run (every column but sweep, runs and run_ids)."""
    attempts = run.attempts
    if not attempts:
        what = UNREADABLE if run.provenance_problem else NO_FILE
        return {"recorded": ABSENT, "code": what,
                **{k: ABSENT for k in (*VERSIONS, *EXTRA_VERSIONS)},
                "cpu_model": ABSENT, "threads": ABSENT, "device": ABSENT}
    row = {"recorded": _joined(_text(e.get("recorded")) for e in attempts),
           "code": code_text(attempts)}
    for name in (*VERSIONS, *EXTRA_VERSIONS):
        row[name] = _joined(version_values(e, name) for e in attempts)
    for key in ("cpu_model", "threads", "device"):
        row[key] = _joined(_text(e.get(key)) for e in attempts)
    return row


# ----------------------------------------------------------------------------- the table

def provenance_table(results: Results) -> pd.DataFrame:
    """One row per (sweep, distinct combination): the number of runs and their run ids."""
    groups: dict[tuple[str, tuple], list[str]] = {}
    for run in results.runs:
        row = run_row(run)
        key = (run.sweep, tuple(row[c] for c in COLUMNS[2:-1]))
        groups.setdefault(key, []).append(run.run_id)
    records = []
    for (sweep, cells), ids in groups.items():
        record = {"sweep": sweep, "runs": len(ids), **dict(zip(COLUMNS[2:-1], cells,
                                                               strict=True))}
        record["run_ids"] = " ".join(sorted(ids))
        records.append(record)
    frame = pd.DataFrame(records, columns=COLUMNS)
    if frame.empty:
        return frame
    missing = frame["code"].isin([NO_FILE, UNREADABLE])
    order = sorted(range(len(frame)), key=lambda i: (
        sweep_sort_key(frame["sweep"].iat[i]), bool(missing.iat[i]),
        tuple(frame[c].iat[i] for c in COLUMNS[2:-1])))
    return frame.iloc[order].reset_index(drop=True)


def _md(text: str) -> str:
    return str(text).replace("|", "\\|")


def _shown_columns(part: pd.DataFrame) -> list[str]:
    """The columns worth showing for one sweep: an extra package only where a run names it."""
    return [c for c in COLUMNS[1:-1]
            if c not in EXTRA_VERSIONS or (part[c] != ABSENT).any()]


def _missing_lines(results: Results, sweep: str) -> list[str]:
    runs = [r for r in results.runs if r.sweep == sweep and not r.attempts]
    lines = []
    none = sorted(r.run_id for r in runs if not r.provenance_problem)
    if none:
        lines.append(f"Runs without provenance.json ({len(none)}): {', '.join(none)}")
    for r in sorted((r for r in runs if r.provenance_problem), key=lambda r: r.run_id):
        lines.append(f"Run {r.run_id}: {r.provenance_problem}")
    return lines


def to_markdown(table: pd.DataFrame, results: Results) -> str:
    out = ["# Provenance: what made the runs", "", f"_{TABLE_NOTE}_", ""]
    if table.empty:
        return "\n".join(out + ["No runs.", ""])
    for sweep in dict.fromkeys(table["sweep"]):
        part = table[table["sweep"] == sweep]
        columns = _shown_columns(part)
        out += [f"## Sweep `{sweep or '(none)'}`", "",
                "| " + " | ".join(HEADERS.get(c, c) for c in columns) + " |",
                "| " + " | ".join("---" for _ in columns) + " |"]
        for r in part.to_dict("records"):
            out.append("| " + " | ".join(_md(r[c]) for c in columns) + " |")
        out.append("")
        lines = _missing_lines(results, sweep)
        out += [f"- {_md(line)}" for line in lines] + ([""] if lines else [])
    return "\n".join(out)


def to_html(table: pd.DataFrame, results: Results) -> str:
    """The report page's Provenance section (one table per sweep)."""
    from analysis.html import _table

    parts = ['<h2 id="provenance">Provenance</h2>', f'<p class="note">{escape(TABLE_NOTE)}</p>']
    if table.empty:
        return "\n".join(parts + ['<p class="warn">No runs.</p>'])
    for sweep in dict.fromkeys(table["sweep"]):
        part = table[table["sweep"] == sweep]
        columns = _shown_columns(part)
        parts += [f"<h3>Sweep <code>{escape(sweep or '(none)')}</code></h3>",
                  _table([HEADERS.get(c, c) for c in columns],
                         [[str(r[c]) for c in columns] for r in part.to_dict("records")],
                         f' class="provenance" data-sweep="{escape(sweep)}"')]
        parts += [f'<p class="warn">{escape(line)}</p>'
                  for line in _missing_lines(results, sweep)]
    return "\n".join(parts)


def write_provenance(table: pd.DataFrame, results: Results, folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    md, csv = folder / "provenance.md", folder / "provenance.csv"
    md.write_text(to_markdown(table, results), encoding="utf-8")
    table.to_csv(csv, index=False)
    return [md, csv]


# ----------------------------------------------------------------------------- the note

def _runs(n: int) -> str:
    return f"{n} run{'' if n == 1 else 's'}"


def _counts(runs: list[Run], value) -> tuple[Counter, int]:
    """Per known value, the number of runs with an attempt of it; and the runs (with
    provenance) for which it is unknown in every attempt."""
    counts: Counter = Counter()
    unknown = 0
    for run in runs:
        values = {value(e) for e in run.attempts} - {None}
        counts.update(values)
        unknown += not values
    return counts, unknown


def _listing(counts: Counter, unknown: int, fmt) -> list[str]:
    items = [fmt(v, n) for v, n in sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))]
    if unknown:
        items.append(fmt(UNKNOWN, unknown))
    return items


def _and(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def compare_note(runs: Iterable[Run]) -> str | None:
    """The note for the runs one table compares in one sweep, None when nothing differs:
    more than one code commit, or more than one version of torch, mujoco or gymnasium, or
    runs without a readable provenance.json."""
    runs = list(runs)
    if not runs:
        return None
    known = [r for r in runs if r.attempts]
    differences = []
    counts, unknown = _counts(known, code_id)
    if len(counts) > 1:
        what = ("code commits" if all(not c.startswith("package ") for c in counts)
                else "code versions")
        differences.append(f"{len(counts)} {what} ("
                           + ", ".join(_listing(counts, unknown,
                                                lambda v, n: f"{v}: {_runs(n)}")) + ")")
    for name in NOTE_VERSIONS:
        def version(entry, name=name):
            versions = entry.get("versions")
            return versions.get(name) if isinstance(versions, dict) else None
        counts, unknown = _counts(known, version)
        if len(counts) > 1:
            differences.append(f"{name} " + _and(_listing(counts, unknown,
                                                          lambda v, n: f"{v} ({_runs(n)})")))
    missing = len(runs) - len(known)
    parts = []
    if differences:
        parts.append("Runs compared here come from " + " / ".join(differences))
    if missing == len(runs):
        parts.append("The run compared here has no readable provenance.json" if missing == 1
                     else f"None of the {missing} runs compared here has a readable "
                     "provenance.json")
    elif missing:
        parts.append(f"{missing} of the {len(runs)} runs compared here "
                     f"{'has' if missing == 1 else 'have'} no readable provenance.json")
    if not parts:
        return None
    return "; ".join(parts) + "; see tables/provenance.md."


def sweep_notes(runs: Iterable[Run]) -> dict[str, str]:
    """`compare_note` per sweep of `runs` (sweeps without a note left out), sweeps sorted."""
    by_sweep: dict[str, list[Run]] = {}
    for run in runs:
        by_sweep.setdefault(run.sweep, []).append(run)
    notes = {}
    for sweep in sorted(by_sweep, key=sweep_sort_key):
        note = compare_note(by_sweep[sweep])
        if note is not None:
            notes[sweep] = note
    return notes


def note_lines(notes: dict[str, str]) -> list[str]:
    """`sweep_notes` as one line per sweep: "Sweep `x`: <note>"."""
    return [f"Sweep `{sweep or '(none)'}`: {note}" for sweep, note in notes.items()]


def append_note(md_path: Path, notes: dict[str, str] | list[str] | str) -> None:
    """Append a "Provenance" section with `notes` (one line per sweep) to a written Markdown
    table, e.g. tables/claims.md; nothing when there is no note."""
    lines = (note_lines(notes) if isinstance(notes, dict) else
             [notes] if isinstance(notes, str) else list(notes))
    if not lines:
        return
    text = md_path.read_text(encoding="utf-8").rstrip("\n")
    text += "\n\n## Provenance\n\n" + "\n".join(f"- {line}" for line in lines) + "\n"
    md_path.write_text(text, encoding="utf-8")


def append_section(md_path: Path, text: str) -> None:
    """Append a Markdown section (e.g. the across-sweep sources) to a written file."""
    body = md_path.read_text(encoding="utf-8").rstrip("\n")
    md_path.write_text(body + "\n\n" + text.rstrip("\n") + "\n", encoding="utf-8")


# ----------------------------------------------------------------------------- which runs

def _by_id(results: Results) -> dict[str, Run]:
    return {r.run_id: r for r in results.runs}


def table_runs(results: Results, finals: pd.DataFrame, section) -> list[Run]:
    """The runs a `tables.Table` section compares: the used runs of its sweep at its rows'
    (algo, grid) points and its columns' tasks."""
    by_id = _by_id(results)
    rows, tasks = set(section.rows), set(section.columns)
    used = finals[finals["used"] & (finals["sweep"] == section.sweep)]
    return [by_id[i] for i, a, g, e in zip(used["run_id"], used["algo"], used["grid"],
                                           used["env"], strict=True)
            if (a, g) in rows and e in tasks and i in by_id]


def annotate_kind(kind, results: Results, finals: pd.DataFrame) -> None:
    """Add the provenance note of each section of a `tables.TableKind` to its notes (so it
    is written under that sweep's table in Markdown and HTML)."""
    for section in kind.sections:
        note = compare_note(table_runs(results, finals, section))
        if note is not None and note not in section.notes:
            section.notes.append(note)


def runs_of_sweeps(results: Results, finals: pd.DataFrame | None, sweeps: Iterable[str],
                   algos: Iterable[str] | None = None, references: bool = True,
                   complete_only: bool = False) -> list[Run]:
    """The runs of `sweeps` a summary table compares: those used in the final tables (or,
    with `finals` None, all; with `complete_only`, the complete ones), optionally only of
    `algos`, and without the reference runs when `references` is False."""
    sweeps = set(sweeps)
    algos = set(algos) if algos is not None else None
    used = (set(finals.loc[finals["used"], "run_id"]) if finals is not None else None)
    return [r for r in results.runs
            if r.sweep in sweeps and (used is None or r.run_id in used)
            and (algos is None or r.algo in algos)
            and (references or not is_reference(r.algo))
            and (not complete_only or r.status == "complete")]
