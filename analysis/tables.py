"""Table D2 (mean ± SE, and IQM with a bootstrap interval), CoT and normalized bzip2 tables.

Every table is built per sweep: rows are methods (algo, plus the grid point when the sweep
has several), columns are tasks. A table kind is written once as Markdown, CSV (long, one
row per cell, full precision) and LaTeX (booktabs), with one section per sweep.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from analysis import stats
from analysis.load import Results
from analysis.style import (
    algo_sort_key,
    is_reference,
    method_label,
    sweep_sort_key,
    task_sort_key,
)

DASH = "—"


@dataclass
class Options:
    final_window: float = stats.DEFAULT_FINAL_WINDOW
    include_incomplete: bool = False
    bootstrap_reps: int = 10_000
    bootstrap_seed: int = 0


# ----------------------------------------------------------------------------- per run

def run_finals(results: Results, options: Options) -> pd.DataFrame:
    """One row per run: its final-window scores (see stats.final_score) of the return, the
    CoT and both bzip2 sizes, and `used`: whether it enters the final tables (complete
    runs; in-progress ones too with --include-incomplete). The window of a run in progress
    ends at its last evaluation, with the width its planned length gives."""
    rows = []
    for r in results.runs:
        steps = r.evals["step"].to_numpy()
        row = {"run_id": r.run_id, "sweep": r.sweep, "algo": r.algo, "env": r.task,
               "grid": r.grid, "seed": r.seed, "status": r.status,
               "used": r.status == "complete" or options.include_incomplete}
        for name, column in (("final_return", "return_mean"), ("cot", "cot_mean"),
                             ("bz2", "bz2_bytes"), ("bz2_action", "bz2_action_bytes"),
                             ("bz2_per_step", "bz2_bytes_per_step"),
                             ("bz2_action_per_step", "bz2_action_bytes_per_step")):
            value, n, fell_back = stats.final_score(
                steps, r.evals[column].to_numpy(), r.total_steps, options.final_window,
                end=None if r.status == "complete" else r.last_step)
            row[name] = value
            if name == "final_return":
                row["n_window_evals"] = n
                row["window_fallback"] = fell_back
        rows.append(row)
    columns = ["run_id", "sweep", "algo", "env", "grid", "seed", "status", "used",
               "final_return", "n_window_evals", "window_fallback", "cot", "bz2", "bz2_action",
               "bz2_per_step", "bz2_action_per_step"]
    return pd.DataFrame(rows, columns=columns)


def grid_sort_key(grid: str) -> tuple:
    """Sort grid labels by their numeric values where they have them."""
    key = []
    for part in grid.split(",") if grid else []:
        name, _, value = part.partition("=")
        try:
            key.append((name, 0, float(value), ""))
        except ValueError:
            key.append((name, 1, 0.0, value))
    return tuple(key)


def method_rows(frame: pd.DataFrame) -> list[tuple[str, str]]:
    """The (algo, grid) pairs of a frame in display order."""
    pairs = {(a, g) for a, g in zip(frame["algo"], frame["grid"], strict=True)}
    return sorted(pairs, key=lambda p: (algo_sort_key(p[0]), grid_sort_key(p[1])))


def sorted_sweeps(sweeps) -> list[str]:
    return sorted(set(sweeps), key=sweep_sort_key)


def sorted_tasks(envs) -> list[str]:
    return sorted(set(envs), key=task_sort_key)


# ----------------------------------------------------------------------------- formatting

def decimals_for(x: float) -> int:
    """Display precision: 0 decimals from 100 up, 1 from 10, 2 from 1, else 3."""
    a = abs(x)
    if not math.isfinite(a):
        return 0
    return 0 if a >= 100 else 1 if a >= 10 else 2 if a >= 1 else 3


def fmt(x: float, decimals: int) -> str:
    text = f"{x:.{decimals}f}"
    return "0" if text.strip("-0.") == "" and decimals == 0 else text


def mean_se_text(mean: float, se: float, n: int, decimals: int | None = None) -> str:
    """'5964 ± 266 (n=5)'; a single seed has no SE: '5964 (n=1)'. Up to two more
    decimals than `decimals_for(mean)` are shown so that a small SE is not printed as 0."""
    d = decimals_for(mean) if decimals is None else decimals
    if math.isfinite(se) and 0 < se < 10.0 ** -d:
        d = min(d + 2, -math.floor(math.log10(se)))
    if math.isfinite(se):
        return f"{fmt(mean, d)} ± {fmt(se, d)} (n={n})"
    return f"{fmt(mean, d)} (n={n})"


# ----------------------------------------------------------------------------- tables

@dataclass
class Cell:
    text: str
    bold: bool = False


@dataclass
class Table:
    """One sweep's section of a table kind."""

    kind: str
    title: str
    sweep: str
    columns: list[str]
    rows: list[tuple[str, str]]  # (algo, grid)
    cells: dict[tuple[int, str], Cell]
    long: pd.DataFrame
    notes: list[str] = field(default_factory=list)
    heading: str = ""  # the section's heading instead of "Sweep `NAME`"

    @property
    def section_title(self) -> str:
        return self.heading or f"Sweep `{self.sweep or '(none)'}`"

    def row_label(self, i: int) -> str:
        return method_label(*self.rows[i])


@dataclass
class TableKind:
    kind: str
    title: str
    paper_item: str
    sections: list[Table]
    notes: list[str] = field(default_factory=list)


def _cell_groups(finals: pd.DataFrame, value: str):
    """Yield (sweep, sub-frame) for the used runs, sweeps sorted."""
    used = finals[finals["used"]]
    for sweep in sorted_sweeps(used["sweep"]):
        yield sweep, used[used["sweep"] == sweep]


def _seeds(group: pd.DataFrame, value: str) -> tuple[np.ndarray, list[int], int]:
    ok = group[np.isfinite(group[value].to_numpy(dtype=float))]
    return ok[value].to_numpy(dtype=float), sorted(ok["seed"].tolist()), len(group)


def _columns(frame: pd.DataFrame, tasks: list[str] | None) -> list[str]:
    """A section's task columns: its own tasks in paper order, or the given ones (the
    across-sweep view keeps all six paper tasks, "—" where none has runs yet)."""
    return sorted_tasks(frame["env"]) if tasks is None else list(tasks)


def return_table(finals: pd.DataFrame, options: Options,
                 tasks: list[str] | None = None) -> TableKind:
    """Table D2: per cell, mean ± SE over seeds of the runs' final-window returns; bold by
    the SPEC rule within each task column. `tasks`: the columns (default: the section's
    own tasks)."""
    sections = []
    for sweep, frame in _cell_groups(finals, "final_return"):
        rows, columns = method_rows(frame), _columns(frame, tasks)
        cells, records = {}, []
        for env in columns:
            column = []
            for algo, grid in rows:
                group = frame[(frame["algo"] == algo) & (frame["grid"] == grid)
                              & (frame["env"] == env)]
                x, seeds, _ = _seeds(group, "final_return")
                mean, se, n = stats.mean_se(x)
                column.append({"algo": algo, "grid": grid, "env": env, "mean": mean,
                               "se": se, "n": n, "seeds": " ".join(map(str, seeds))})
            # The bold rule compares this harness's methods; a reference run takes no part.
            ours = [i for i, c in enumerate(column) if not is_reference(c["algo"])]
            bold = np.zeros(len(column), dtype=bool)
            bold[ours] = stats.bold_mask([column[i]["mean"] for i in ours],
                                         [column[i]["se"] for i in ours])
            for i, record in enumerate(column):
                record["bold"] = bool(bold[i])
                cells[(i, env)] = (Cell(mean_se_text(record["mean"], record["se"],
                                                     record["n"]), record["bold"])
                                   if record["n"] else Cell(DASH))
            records += column
        long = pd.DataFrame(records)
        long.insert(0, "sweep", sweep)
        sections.append(Table("d2_return", "Final return (mean ± SE over seeds)", sweep,
                              columns, rows, cells, long,
                              _missing_notes(rows, columns, frame)))
    notes = [_window_note(options)]
    if finals["algo"].map(is_reference).any():
        notes.append("Rows marked (reference) are another implementation, shown for comparison "
                     "and left out of the bold rule.")
    return TableKind("table_d2_return", "Table D2: final return, mean ± SE over seeds",
                     "Table D2", sections, notes)


def iqm_table(finals: pd.DataFrame, options: Options,
              tasks: list[str] | None = None) -> TableKind:
    """Table D2 (robust companion): IQM of the seeds' final returns with a 95% percentile
    interval from a stratified bootstrap over seeds (the task is the stratum)."""
    sections = []
    for sweep, frame in _cell_groups(finals, "final_return"):
        rows, columns = method_rows(frame), _columns(frame, tasks)
        cells, records = {}, []
        for env in columns:
            for i, (algo, grid) in enumerate(rows):
                group = frame[(frame["algo"] == algo) & (frame["grid"] == grid)
                              & (frame["env"] == env)]
                x, seeds, _ = _seeds(group, "final_return")
                n = int(x.size)
                value = float(stats.iqm(x)) if n else math.nan
                lo = hi = math.nan
                if n >= 2:
                    lo, hi = stats.stratified_bootstrap_ci(
                        [x], stats.iqm, reps=options.bootstrap_reps,
                        seed=options.bootstrap_seed)
                if n == 0:
                    text = DASH
                else:
                    d = decimals_for(value)
                    interval = (f" [{fmt(lo, d)}, {fmt(hi, d)}]" if math.isfinite(lo)
                                else "")
                    text = f"{fmt(value, d)}{interval} (n={n})"
                cells[(i, env)] = Cell(text)
                records.append({"algo": algo, "grid": grid, "env": env, "iqm": value,
                                "ci_low": lo, "ci_high": hi, "n": n,
                                "seeds": " ".join(map(str, seeds))})
        long = pd.DataFrame(records)
        long.insert(0, "sweep", sweep)
        sections.append(Table("d2_iqm", "Final return, IQM [95% bootstrap CI]", sweep,
                              columns, rows, cells, long,
                              _missing_notes(rows, columns, frame)))
    note = (f"IQM = scipy.stats.trim_mean(x, 0.25) over seeds; 95% percentile interval of "
            f"{options.bootstrap_reps} stratified-bootstrap replicates (bootstrap "
            f"seed {options.bootstrap_seed}); no interval for a single seed.")
    return TableKind("table_d2_iqm", "Table D2 (IQM): final return, IQM with 95% "
                     "stratified-bootstrap interval", "Table D2", sections,
                     [_window_note(options), note])


def _value_table(finals: pd.DataFrame, options: Options, value: str, kind: str, title: str,
                 paper_item: str, normalize: bool, what: str,
                 columns: list[str] | None = None) -> TableKind:
    """`columns`: the task columns to keep (a task without runs stays as "—"; one whose
    runs have no value, e.g. a non-MuJoCo task's CoT, is dropped with a note)."""
    sections, notes = [], []
    for sweep, frame in _cell_groups(finals, value):
        rows, all_tasks = method_rows(frame), _columns(frame, columns)
        present = set(frame["env"])
        tasks = [t for t in all_tasks if t not in present
                 or np.isfinite(frame.loc[frame["env"] == t, value].to_numpy(float)).any()]
        dropped = [t for t in all_tasks if t not in tasks]
        section_notes = []
        if dropped:
            section_notes.append(f"no {what} values for {', '.join(dropped)} "
                                 "(non-MuJoCo task, or undefined)")
        if not tasks:
            notes.append(f"sweep {sweep or '(none)'}: no {what} values, table left out")
            continue
        cells, records = {}, []
        for env in tasks:
            stats_rows = []
            for algo, grid in rows:
                group = frame[(frame["algo"] == algo) & (frame["grid"] == grid)
                              & (frame["env"] == env)]
                x, seeds, n_runs = _seeds(group, value)
                mean, se, n = stats.mean_se(x)
                stats_rows.append((algo, grid, mean, se, n, seeds, n_runs))
            means = [s[2] for s in stats_rows]
            ses = [s[3] for s in stats_rows]
            norm, norm_se = (stats.normalize_by_max(means, ses) if normalize
                             else (np.asarray(means), np.asarray(ses)))
            for i, (algo, grid, mean, se, n, seeds, n_runs) in enumerate(stats_rows):
                if n:
                    d = 3 if normalize else decimals_for(mean)
                    text = mean_se_text(float(norm[i]), float(norm_se[i]), n, d)
                elif n_runs:
                    text = f"undefined ({n_runs} run{'s' if n_runs > 1 else ''})"
                else:
                    text = DASH
                cells[(i, env)] = Cell(text)
                record = {"algo": algo, "grid": grid, "env": env, "mean": mean, "se": se,
                          "n": n, "runs": n_runs, "seeds": " ".join(map(str, seeds))}
                if normalize:
                    record.update({"normalized": float(norm[i]),
                                   "normalized_se": float(norm_se[i])})
                records.append(record)
        long = pd.DataFrame(records)
        long.insert(0, "sweep", sweep)
        sections.append(Table(kind, title, sweep, tasks, rows, cells, long,
                              section_notes + _missing_notes(rows, tasks, frame)))
    return TableKind(f"table_{kind}", title, paper_item, sections,
                     [_window_note(options)] + notes)


def cot_table(finals: pd.DataFrame, options: Options,
              tasks: list[str] | None = None) -> TableKind:
    """CoT per method × task: mean ± SE over seeds of each run's final-window mean CoT
    (evaluations with an undefined CoT are left out; lower is better, so no bold)."""
    return _value_table(finals, options, "cot", "d3_cot",
                        "Cost of transport (J/m), mean ± SE over seeds", "Fig. D3",
                        False, "CoT", tasks)


def bz2_table(finals: pd.DataFrame, options: Options, actions_only: bool = False,
              per_step: bool = False, tasks: list[str] | None = None) -> TableKind:
    """Normalized bzip2 size per method × task (Fig. D5): the seeds' mean of each run's
    final-window mean size, divided (with its SE) by the largest method mean of the task.

    `per_step`: each episode's size / its length T (SPEC section 4), the measure for any
    predictability comparison on a task that terminates, where the total follows T."""
    value = ("bz2_action" if actions_only else "bz2") + ("_per_step" if per_step else "")
    kind = "d5_bz2" + ("_actions" if actions_only else "") + ("_per_step" if per_step else "")
    what = "actions only" if actions_only else "states + actions"
    title = (f"Normalized bzip2 size per step, {what} (largest method = 1)" if per_step
             else f"Normalized bzip2 size, {what} (largest method = 1)")
    table = _value_table(finals, options, value, kind, title, "Fig. D5", True, "bzip2",
                         tasks)
    table.notes.append("Per step: the mean over episodes of size / T, so a short episode does "
                       "not look compressible; compare terminating tasks by these." if per_step
                       else "Total size per episode, as the paper's Fig. D5; on a task that "
                       "terminates it grows with the episode length (see the per-step table).")
    return table


def periodicity_table(finals: pd.DataFrame, options: Options,
                      tasks: list[str] | None = None) -> TableKind:
    """How periodic each method's actions are (analysis/periodicity.py): mean ± SE over seeds
    of each run's score, from the stored episodes of its last evaluation."""
    table = _value_table(finals, options, "periodicity", "periodicity",
                         "Periodicity of the actions, mean ± SE over seeds", "Fig. D4", False,
                         "periodicity", tasks)
    table.notes[:] = ["Per run: the share of each actuator's spectral power (mean removed) in "
                      "its strongest frequency (±1 bin), averaged over actuators and the "
                      "stored episodes of its last evaluation (≥ 64 steps); 1 is a pure sine, "
                      "about 0.02 white noise over 1000 steps."] + table.notes[1:]
    return table


LEARN_LINE = 0.6  # "does every method learn?": below this multiple of SAC's, look closer
LEARN_BASELINE = "sac"


def learn_table(finals: pd.DataFrame, options: Options,
                tasks: list[str] | None = None) -> TableKind:
    """Does every method learn? Per cell: the method's mean final return (Table D2's mean)
    as a multiple of SAC's on the same task and sweep,

        ratio = mean_i x_i(method) / mean_j x_j(SAC),

    marked when below LEARN_LINE (0.6×). Undefined where SAC has no runs or a mean ≤ 0."""
    sections = []
    for sweep, frame in _cell_groups(finals, "final_return"):
        rows, columns = method_rows(frame), _columns(frame, tasks)
        base_grid = next((g for a, g in rows if a == LEARN_BASELINE), None)
        cells, records = {}, []
        for env in columns:
            base = frame[(frame["algo"] == LEARN_BASELINE) & (frame["grid"] == base_grid)
                         & (frame["env"] == env)]
            base_mean, _, base_n = stats.mean_se(base["final_return"].to_numpy(float))
            for i, (algo, grid) in enumerate(rows):
                group = frame[(frame["algo"] == algo) & (frame["grid"] == grid)
                              & (frame["env"] == env)]
                x, seeds, _ = _seeds(group, "final_return")
                mean, _, n = stats.mean_se(x)
                ratio = mean / base_mean if n and base_n and base_mean > 0 else math.nan
                below = bool(math.isfinite(ratio) and ratio < LEARN_LINE)
                if not n:
                    text = DASH
                elif not base_n:
                    text = "no SAC runs"
                elif not base_mean > 0:
                    text = "n/a (SAC's mean ≤ 0)"
                else:
                    text = f"{ratio:.2f}×" + (f" (< {LEARN_LINE:g}×)" if below else "")
                cells[(i, env)] = Cell(text, below)
                records.append({"algo": algo, "grid": grid, "env": env, "mean": mean,
                                "n": n, "sac_mean": base_mean, "sac_n": base_n,
                                "ratio": ratio, "below_line": below,
                                "seeds": " ".join(map(str, seeds))})
        long = pd.DataFrame(records)
        long.insert(0, "sweep", sweep)
        sections.append(Table("learn", "Final return as a multiple of SAC's", sweep,
                              columns, rows, cells, long,
                              _missing_notes(rows, columns, frame)))
    note = (f"Does every method learn? Each cell: the method's mean final return (Table D2) "
            f"over SAC's on the same task; below {LEARN_LINE:g}× (in bold) calls for a closer "
            "look.")
    return TableKind("table_learn", "Does every method learn? Final return as a multiple of "
                     "SAC's", "Table D2", sections, [_window_note(options), note])


def _window_note(options: Options) -> str:
    return (f"Per run: mean over the evaluations with step > T − w, w = "
            f"{options.final_window:g} steps (runs of T ≤ w: w = 10% of T).")


def _missing_notes(rows, tasks, frame: pd.DataFrame) -> list[str]:
    """What has no runs: whole tasks ("no runs yet for any method on X") first, then
    single cells ("no runs for METHOD × TASK")."""
    empty = [env for env in tasks if not (frame["env"] == env).any()]
    missing = []
    for env in tasks:
        if env in empty:
            continue
        for algo, grid in rows:
            if not ((frame["algo"] == algo) & (frame["grid"] == grid)
                    & (frame["env"] == env)).any():
                missing.append(f"{method_label(algo, grid)} × {env}")
    notes = [f"no runs yet for any method on {', '.join(empty)}"] if empty else []
    return notes + ([f"no runs for {', '.join(missing)}"] if missing else [])


def build_tables(finals: pd.DataFrame, options: Options,
                 tasks: list[str] | None = None) -> list[TableKind]:
    """Every method × task table kind, in the report's order. `tasks`: fixed columns."""
    return [return_table(finals, options, tasks), iqm_table(finals, options, tasks),
            learn_table(finals, options, tasks), cot_table(finals, options, tasks),
            bz2_table(finals, options, tasks=tasks),
            bz2_table(finals, options, actions_only=True, tasks=tasks),
            bz2_table(finals, options, per_step=True, tasks=tasks),
            bz2_table(finals, options, actions_only=True, per_step=True, tasks=tasks),
            periodicity_table(finals, options, tasks)]


# ----------------------------------------------------------------------------- rendering

def _md_escape(text: str) -> str:
    return text.replace("|", "\\|")


def to_markdown(kind: TableKind) -> str:
    out = [f"# {kind.title}", ""]
    out += [f"_{n}_" for n in kind.notes] + [""]
    if not kind.sections:
        out += ["No data for this table.", ""]
    for t in kind.sections:
        out += [f"## {t.section_title}", ""]
        out.append("| Method | " + " | ".join(map(_md_escape, t.columns)) + " |")
        out.append("| --- |" + " --- |" * len(t.columns))
        for i in range(len(t.rows)):
            texts = []
            for env in t.columns:
                c = t.cells[(i, env)]
                texts.append(f"**{_md_escape(c.text)}**" if c.bold else _md_escape(c.text))
            out.append(f"| {_md_escape(t.row_label(i))} | " + " | ".join(texts) + " |")
        out.append("")
        out += [f"- {n}" for n in t.notes]
        if t.notes:
            out.append("")
    return "\n".join(out)


_TEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
        "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
        "^": r"\textasciicircum{}"}


def tex_escape(text: str) -> str:
    out = "".join(_TEX.get(ch, ch) for ch in text)
    return out.replace("±", r"$\pm$").replace(DASH, "--").replace("×", r"$\times$")


def to_latex(kind: TableKind) -> str:
    out = [f"% {kind.title} ({kind.paper_item}). Generated by cprl-report; needs booktabs."]
    for t in kind.sections:
        out += ["\\begin{table}[t]", "\\centering", "\\small",
                f"\\caption{{{tex_escape(t.title)}; "
                f"{tex_escape(t.heading or 'sweep ' + (t.sweep or '(none)'))}}}",
                "\\begin{tabular}{l" + "c" * len(t.columns) + "}", "\\toprule",
                " & ".join(["Method"] + [tex_escape(c) for c in t.columns]) + " \\\\",
                "\\midrule"]
        for i in range(len(t.rows)):
            texts = []
            for env in t.columns:
                c = t.cells[(i, env)]
                texts.append(f"\\textbf{{{tex_escape(c.text)}}}" if c.bold
                             else tex_escape(c.text))
            out.append(" & ".join([tex_escape(t.row_label(i))] + texts) + " \\\\")
        out += ["\\bottomrule", "\\end{tabular}", "\\end{table}", ""]
    return "\n".join(out)


def to_csv_frame(kind: TableKind) -> pd.DataFrame:
    if not kind.sections:
        return pd.DataFrame(columns=["sweep", "method", "algo", "grid", "env"])
    frames = []
    for t in kind.sections:
        long = t.long.copy()
        long.insert(1, "method", [method_label(a, g) for a, g in
                                  zip(long["algo"], long["grid"], strict=True)])
        index = {(a, g): i for i, (a, g) in enumerate(t.rows)}
        long["text"] = [t.cells[(index[(a, g)], e)].text for a, g, e in
                        zip(long["algo"], long["grid"], long["env"], strict=True)]
        frames.append(long)
    return pd.concat(frames, ignore_index=True)


def write_table(kind: TableKind, folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"{kind.kind}.md", folder / f"{kind.kind}.csv", folder / f"{kind.kind}.tex"]
    paths[0].write_text(to_markdown(kind), encoding="utf-8")
    to_csv_frame(kind).to_csv(paths[1], index=False)
    paths[2].write_text(to_latex(kind), encoding="utf-8")
    return paths
