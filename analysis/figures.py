"""Figs. D2-D8 as PNG and PDF, with matplotlib's Agg backend and one style throughout.

Each builder returns the figures it made and notes on what it could not make and why.
Figures are made per sweep (and per task where the paper's figure is per task), so runs
from different sweeps are never pooled. Colours come from `style.color(algo)`; grid points
of one method share its colour and differ by line style.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib as mpl  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import FuncFormatter  # noqa: E402

from analysis import stats  # noqa: E402
from analysis.grid_points import at_defaults, config_defaults, default_points  # noqa: E402
from analysis.load import LoadError, Results, Run, format_value, load_episodes  # noqa: E402
from analysis.periodicity import (  # noqa: E402
    D4_ACTUATORS,
    RunPeriodicity,
    d4_actuators,
    method_profile,
    periodicity_of_runs,
)
from analysis.style import (  # noqa: E402
    ABLATION_ALGOS,
    ACROSS,
    LINESTYLES,
    MPL_RC,
    algo_sort_key,
    color,
    is_reference,
    method_label,
    sweep_sort_key,
    task_sort_key,
)
from analysis.tables import (  # noqa: E402
    decimals_for,
    fmt,
    grid_sort_key,
    method_rows,
    sorted_sweeps,
    sorted_tasks,
)

STEP_LABEL = "Environment steps"
RETURN_LABEL = "Return (mean over eval episodes)"
HATCHES = (None, "//", "..", "xx")


@dataclass
class FigureFile:
    name: str  # file stem, e.g. "fig_d2_learning_curves_main"
    item: str  # paper item, e.g. "Fig. D2"
    caption: str
    png: Path
    pdf: Path


@dataclass
class FigureSet:
    figures: list[FigureFile] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


@dataclass
class FigureOptions:
    d4_actuators: tuple[int, ...] | None = None  # None: the periodicity rule (periodicity.py)
    d4_episode: int | None = None  # None: each run's median-return episode
    d4_steps: int = 200


def safe_name(text: str) -> str:
    """A file-name-safe slug ('' becomes 'runs')."""
    slug = re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_")
    return slug or "runs"


def sweep_label(sweep: str) -> str:
    return sweep if sweep else "(no sweep)"


def sweep_phrase(sweep: str) -> str:
    """"sweep NAME" in titles and captions; the across-sweep view (analysis/across.py) reads
    "all sweeps of one protocol"."""
    return "all sweeps of one protocol" if sweep == ACROSS else f"sweep {sweep_label(sweep)}"


def _save(fig: Figure, folder: Path, name: str, item: str, caption: str) -> FigureFile:
    folder.mkdir(parents=True, exist_ok=True)
    png, pdf = folder / f"{name}.png", folder / f"{name}.pdf"
    with mpl.rc_context(MPL_RC):
        fig.savefig(png, format="png")
        # The PNG draw has settled the layout; keep it for the PDF instead of solving again.
        fig.set_layout_engine("none")
        fig.savefig(pdf, format="pdf")
    return FigureFile(name, item, caption, png, pdf)


def _new_figure(n_panels: int, ncols: int = 3, panel=(4.6, 3.4), **kw):
    ncols = max(1, min(ncols, n_panels))
    nrows = math.ceil(n_panels / ncols)
    with mpl.rc_context(MPL_RC):
        fig = Figure(figsize=(panel[0] * ncols, panel[1] * nrows), layout="constrained")
        axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False, **kw)).ravel()
    for ax in axes[n_panels:]:
        ax.set_visible(False)
    return fig, axes[:n_panels]


def _style_for(rows: list[tuple[str, str]]) -> dict[tuple[str, str], dict]:
    """Colour by algo, line style by the grid point's rank within its algo."""
    out, rank = {}, {}
    for algo, grid in rows:
        k = rank.get(algo, 0)
        rank[algo] = k + 1
        # A reference implementation is always dashed, so it never reads as one of ours.
        linestyle = "--" if is_reference(algo) else LINESTYLES[k % len(LINESTYLES)]
        out[(algo, grid)] = {"color": color(algo), "linestyle": linestyle, "rank": k}
    return out


def _plot_curve(ax, frame: pd.DataFrame, value: str, label: str, style: dict,
                transform=None) -> bool:
    curve = stats.curve_mean_se(frame, value)
    if curve.empty:
        return False
    x, m, se = curve["step"].to_numpy(), curve["mean"].to_numpy(), curve["se"].to_numpy()
    if transform is not None:
        m = transform(m)
    ax.plot(x, m, label=label, lw=1.6, color=style["color"], linestyle=style["linestyle"])
    band = np.isfinite(se)
    if band.any():
        ax.fill_between(x, np.where(band, m - se, np.nan), np.where(band, m + se, np.nan),
                        color=style["color"], alpha=0.2, lw=0)
    return True


def _figure_legend(fig: Figure, axes) -> None:
    handles, labels = {}, []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in handles:
                handles[lab] = h
                labels.append(lab)
    if handles:
        with mpl.rc_context(MPL_RC):
            fig.legend([handles[lab] for lab in labels], labels, loc="outside lower center",
                       ncols=min(4, len(labels)), frameon=False)


def step_tick(x: float, _pos=None) -> str:
    """Env-step tick labels: 0, 500, 20K, 1.5M."""
    a = abs(x)
    if a >= 1e6:
        return f"{x / 1e6:g}M"
    if a >= 1e3:
        return f"{x / 1e3:g}K"
    return f"{x:g}"


def _sci_steps(ax) -> None:
    ax.xaxis.set_major_formatter(FuncFormatter(step_tick))


# ----------------------------------------------------------------------------- D2 and D6

def _curves_figure(evals: pd.DataFrame, rows, title: str, tasks: list[str] | None = None):
    tasks = sorted_tasks(evals["env"]) if tasks is None else list(tasks)
    styles = _style_for(rows)
    fig, axes = _new_figure(len(tasks))
    for ax, env in zip(axes, tasks, strict=True):
        if not (evals["env"] == env).any():
            ax.text(0.5, 0.5, "no runs yet", transform=ax.transAxes, ha="center",
                    va="center", color="#777777")
            ax.set_xticks([])
            ax.set_yticks([])
        for algo, grid in rows:
            part = evals[(evals["env"] == env) & (evals["algo"] == algo)
                         & (evals["grid"] == grid)]
            if not part.empty:
                _plot_curve(ax, part, "return_mean", method_label(algo, grid),
                            styles[(algo, grid)])
        ax.set_title(env)
        ax.set_xlabel(STEP_LABEL)
        ax.set_ylabel(RETURN_LABEL)
        _sci_steps(ax)
    fig.suptitle(title)
    _figure_legend(fig, axes)
    return fig


def fig_d2(results: Results, folder: Path, evals: pd.DataFrame | None = None,
           tasks: list[str] | None = None) -> FigureSet:
    """Fig. D2: learning curves per task, mean ± SE over seeds (shaded), per sweep.
    `evals`: the rows to draw (default every run's; the across-sweep view passes its own),
    `tasks`: the panels (default each sweep's tasks; a task without runs reads "no runs
    yet")."""
    out = FigureSet()
    evals = results.evals if evals is None else evals
    for sweep in sorted_sweeps(evals["sweep"]):
        part = evals[evals["sweep"] == sweep]
        fig = _curves_figure(part, method_rows(part),
                             f"Learning curves, {sweep_phrase(sweep)}", tasks)
        out.figures.append(_save(
            fig, folder, f"fig_d2_learning_curves_{safe_name(sweep)}", "Fig. D2",
            f"Learning curves ({sweep_phrase(sweep)}): mean over seeds of the "
            "evaluation return, shaded ± SE."))
    return out


def fig_d6(results: Results, folder: Path) -> FigureSet:
    """Fig. D6: CPRL vs Non-InfoNCE vs Non-CP learning curves, per sweep holding an ablation.
    Each method at its default grid point: a sweep that also holds Fig. D7's grid compares
    the default CPRL (I_n -5, I_m -1.4) with the ablations, never every grid point."""
    out = FigureSet()
    evals = at_defaults(results.evals, default_points(results))
    found = False
    for sweep in sorted_sweeps(evals["sweep"]):
        part = evals[(evals["sweep"] == sweep) & evals["algo"].isin(ABLATION_ALGOS)]
        if not part["algo"].isin(("non_infonce", "non_cp")).any():
            continue
        found = True
        rows = method_rows(part)
        fig = _curves_figure(part, rows, f"Ablations, {sweep_phrase(sweep)}")
        out.figures.append(_save(
            fig, folder, f"fig_d6_ablation_{safe_name(sweep)}", "Fig. D6",
            f"CPRL and its ablations ({sweep_phrase(sweep)}): mean ± SE over seeds."))
    if not found:
        out.notes.append("Fig. D6: no sweep holds non_infonce or non_cp runs")
    return out


# ----------------------------------------------------------------------------- D3 and D5

def _bars(ax, labels, values, errors, colors, hatches) -> None:
    x = np.arange(len(labels))
    heights = np.nan_to_num(np.asarray(values, dtype=float), nan=0.0)
    err = np.nan_to_num(np.asarray(errors, dtype=float), nan=0.0)
    ax.bar(x, heights, yerr=err, color=colors, capsize=3, edgecolor="black", lw=0.5,
           hatch=hatches)
    for i, v in enumerate(values):
        if not np.isfinite(v):
            ax.text(x[i], 0, "n/a", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(x, labels, rotation=30, ha="right")
    ax.grid(axis="x", visible=False)


def fig_d3(finals: pd.DataFrame, folder: Path) -> FigureSet:
    """Fig. D3: CoT bars per task and method (mean ± SE over seeds), per sweep."""
    out = FigureSet()
    used = finals[finals["used"]]
    for sweep in sorted_sweeps(used["sweep"]):
        part = used[used["sweep"] == sweep]
        tasks = [t for t in sorted_tasks(part["env"])
                 if np.isfinite(part.loc[part["env"] == t, "cot"].to_numpy(float)).any()]
        if not tasks:
            out.notes.append(f"Fig. D3, {sweep_phrase(sweep)}: no CoT values "
                             "(non-MuJoCo tasks, or CoT undefined)")
            continue
        rows = method_rows(part)
        fig, axes = _new_figure(len(tasks), panel=(max(3.2, 0.7 * len(rows) + 1.5), 3.6))
        for ax, env in zip(axes, tasks, strict=True):
            values, errors = [], []
            for algo, grid in rows:
                g = part[(part["env"] == env) & (part["algo"] == algo) & (part["grid"] == grid)]
                m, se, _ = stats.mean_se(g["cot"].to_numpy(float))
                values.append(m)
                errors.append(se)
            styles = _style_for(rows)
            _bars(ax, [method_label(a, g) for a, g in rows], values, errors,
                  [color(a) for a, _ in rows],
                  [HATCHES[styles[r]["rank"] % len(HATCHES)] or "" for r in rows])
            ax.set_title(env)
            ax.set_ylabel("CoT (J/m), lower is better")
        fig.suptitle(f"Cost of transport, {sweep_phrase(sweep)}")
        out.figures.append(_save(
            fig, folder, f"fig_d3_cot_{safe_name(sweep)}", "Fig. D3",
            f"Cost of transport per task ({sweep_phrase(sweep)}): mean ± SE over seeds "
            "of each run's final-window CoT."))
    return out


def fig_d5(finals: pd.DataFrame, folder: Path) -> FigureSet:
    """Fig. D5: bzip2 sizes normalized per task by the largest method mean, per sweep; panels
    for states + actions and actions only, as totals (the paper's) and per step (size / T,
    SPEC section 4; results from before those columns have no per-step panels), each with an
    'all tasks' group averaging the normalized sizes over the tasks every method has."""
    out = FigureSet()
    used = finals[finals["used"]]
    for sweep in sorted_sweeps(used["sweep"]):
        part = used[used["sweep"] == sweep]
        rows = method_rows(part)
        panels = []
        for column, title in (("bz2", "States + actions"), ("bz2_action", "Actions only"),
                              ("bz2_per_step", "States + actions, per step"),
                              ("bz2_action_per_step", "Actions only, per step")):
            tasks = [t for t in sorted_tasks(part["env"])
                     if np.isfinite(part.loc[part["env"] == t, column].to_numpy(float)).any()]
            if tasks:
                panels.append((column, title, tasks))
        if not panels:
            out.notes.append(f"Fig. D5, {sweep_phrase(sweep)}: no bzip2 values "
                             "(non-MuJoCo tasks)")
            continue
        n_groups = max(len(p[2]) for p in panels) + 1
        fig, axes = _new_figure(len(panels), ncols=min(2, len(panels)),
                                panel=(max(6.0, 0.25 * n_groups * len(rows) + 2.5), 3.4))
        for ax, (column, title, tasks) in zip(axes, panels, strict=True):
            norm = np.full((len(rows), len(tasks)), np.nan)
            nse = np.full_like(norm, np.nan)
            for j, env in enumerate(tasks):
                means, ses = [], []
                for algo, grid in rows:
                    g = part[(part["env"] == env) & (part["algo"] == algo)
                             & (part["grid"] == grid)]
                    m, se, _ = stats.mean_se(g[column].to_numpy(float))
                    means.append(m)
                    ses.append(se)
                norm[:, j], nse[:, j] = stats.normalize_by_max(means, ses)
            complete = np.all(np.isfinite(norm), axis=0)
            groups = list(tasks)
            if complete.any() and len(tasks) > 1:
                groups.append("All tasks")
                norm = np.column_stack([norm, norm[:, complete].mean(axis=1)])
                nse = np.column_stack([nse, np.full(len(rows), np.nan)])
            width = 0.8 / len(rows)
            styles = _style_for(rows)
            x = np.arange(len(groups))
            for i, (algo, grid) in enumerate(rows):
                ax.bar(x + (i - (len(rows) - 1) / 2) * width, np.nan_to_num(norm[i]),
                       width, yerr=np.nan_to_num(nse[i]), color=color(algo),
                       label=method_label(algo, grid), edgecolor="black", lw=0.4, capsize=2,
                       hatch=HATCHES[styles[(algo, grid)]["rank"] % len(HATCHES)])
            ax.set_xticks(x, groups, rotation=20, ha="right")
            ax.set_ylim(0, 1.15)
            ax.set_ylabel("bzip2 size / largest method")
            ax.set_title(title)
            ax.grid(axis="x", visible=False)
        fig.suptitle(f"Normalized bzip2 size, {sweep_phrase(sweep)}")
        _figure_legend(fig, axes)
        out.figures.append(_save(
            fig, folder, f"fig_d5_bz2_{safe_name(sweep)}", "Fig. D5",
            f"bzip2 size of evaluation trajectories ({sweep_phrase(sweep)}), normalized "
            "per task by the largest method mean; 'All tasks' averages the normalized sizes "
            "over the tasks every method has. Top: total size per episode (the paper's "
            "measure); bottom: size per step, the measure for tasks that terminate."))
    return out


# ----------------------------------------------------------------------------- D4

D4_ALGOS = ("cprl", "rpc", "sac")  # the paper's Fig. D4 (the across-sweep view draws these)


def _lower_median_first(items: list, key) -> list:
    """`items` sorted by `key`, reordered from the lower median outwards."""
    ordered = sorted(items, key=key)
    mid = (len(ordered) - 1) // 2
    return [ordered[i] for i in sorted(range(len(ordered)), key=lambda i: (abs(i - mid), i))]


def _d4_panel(runs: list[Run], finals: pd.DataFrame, episode: int | None, notes: list[str]):
    """(run, episode index, its actions, number of stored episodes) of one method: the
    run with the lower-median final return among its runs in the final tables (all its
    runs when none is), then outwards, until one reads; its lower-median-return episode
    unless `episode` names one."""
    final = {rid: (bool(u), float(v)) for rid, u, v in
             zip(finals["run_id"], finals["used"], finals["final_return"], strict=True)}
    used = [r for r in runs if final.get(r.run_id, (False, 0.0))[0]]
    pool = used or runs

    def score(r):
        v = final.get(r.run_id, (False, math.nan))[1]
        return (v if math.isfinite(v) else -math.inf, r.seed, r.run_id)

    for r in _lower_median_first(pool, score):
        try:
            episodes = load_episodes(r.trajectories)
        except LoadError as err:
            notes.append(f"Fig. D4: {r.run_id}: {err}")
            continue
        if episode is None:
            returns = [ret if math.isfinite(ret) else -math.inf for _, ret in episodes]
            index = sorted(range(len(returns)), key=lambda i: (returns[i], i))[
                (len(returns) - 1) // 2]
        elif 0 <= episode < len(episodes):
            index = episode
        else:
            notes.append(f"Fig. D4: {r.run_id}: no episode {episode} "
                         f"({len(episodes)} stored)")
            continue
        return r, index, episodes[index][0], len(episodes), pool
    return None


def fig_d4(results: Results, folder: Path, options: FigureOptions,
           finals: pd.DataFrame | None = None,
           periodicity: dict[str, RunPeriodicity] | None = None,
           algos: tuple[str, ...] | None = None) -> FigureSet:
    """Fig. D4: action sequences of chosen actuators in one stored evaluation episode
    (trajectories.npz, last evaluation), one panel per method, per (sweep, task).

    - `finals`: the rows whose sweep/task/method cells are drawn (default: every run, by
      `tables.run_finals`); the across-sweep view passes its own. `algos`: only these
      methods (the across view: cprl, rpc, sac, as the paper).
    - Run: per method, the lower-median final return among its runs in the final tables
      (then outwards until one reads); episode: its lower-median return, or
      `options.d4_episode`.
    - Actuators: `options.d4_actuators`, else the rule of `periodicity.d4_actuators`: the
      three whose periodicity differs most between the methods drawn."""
    from analysis.tables import Options, run_finals

    out = FigureSet()
    if finals is None:
        finals = run_finals(results, Options())
    if periodicity is None:
        periodicity = periodicity_of_runs(results)
    by_id = {r.run_id: r for r in results.runs}
    by_cell: dict[tuple[str, str], dict[tuple[str, str], list[Run]]] = {}
    for rid, sweep, algo, env, grid in zip(finals["run_id"], finals["sweep"], finals["algo"],
                                           finals["env"], finals["grid"], strict=True):
        r = by_id.get(rid)
        if r is None or r.trajectories is None or (algos is not None and algo not in algos):
            continue
        by_cell.setdefault((sweep, env), {}).setdefault((algo, grid), []).append(r)
    if not by_cell:
        out.notes.append("Fig. D4: no run has a trajectories.npz")
        return out
    for (sweep, env) in sorted(by_cell, key=lambda k: (sweep_sort_key(k[0]), task_sort_key(k[1]))):
        methods = by_cell[(sweep, env)]
        rows = method_rows(pd.DataFrame({"algo": [p[0] for p in methods],
                                         "grid": [p[1] for p in methods]}))
        panels = []
        for algo, grid in rows:
            found = _d4_panel(methods[(algo, grid)], finals, options.d4_episode, out.notes)
            if found is not None:
                panels.append((algo, grid, *found))
        if not panels:
            continue
        dim = max(p[4].shape[1] for p in panels)
        profiles = [method_profile([periodicity[r.run_id] for r in p[6]
                                    if r.run_id in periodicity]) for p in panels]
        profiles = [q for q in profiles if q is not None and q.size == dim]
        if options.d4_actuators is not None:
            chosen = list(options.d4_actuators)
            how = "chosen with --d4-actuators"
        elif profiles:
            chosen = d4_actuators(profiles)
            how = (f"the {len(chosen)} whose periodicity (share of spectral power in the "
                   "strongest frequency) differs most between the methods shown")
        else:
            chosen = list(range(min(D4_ACTUATORS, dim)))
            how = "the first ones: no method has a periodicity profile"
        bad = [a for a in chosen if not 0 <= a < dim]
        if bad:
            out.notes.append(f"Fig. D4, {env}: actuator index(es) {bad} out of range "
                             f"(action dim {dim}), left out")
        chosen = [a for a in chosen if 0 <= a < dim]
        if not chosen:
            continue
        # one panel per method, its actuators stacked on one scale (an offset per actuator)
        fig, axes = _new_figure(len(panels), ncols=1, panel=(8.0, 0.6 + 0.75 * len(chosen)))
        shown = np.concatenate([p[4][: options.d4_steps, chosen].ravel() for p in panels])
        low, high = float(np.nanmin(shown)), float(np.nanmax(shown))
        span = (high - low if high > low else 1.0) * 1.15
        offsets = [-k * span for k in range(len(chosen))]
        for i, (ax, (algo, grid, r, episode, actions, n_episodes, _)) in enumerate(
                zip(axes, panels, strict=True)):
            score = periodicity.get(r.run_id)
            where = (f", periodicity {score.score:.2f}" if score is not None
                     and math.isfinite(score.score) else "")
            source = f"sweep {r.sweep}, " if sweep == ACROSS else ""
            t = np.arange(min(len(actions), options.d4_steps))
            for a, off in zip(chosen, offsets, strict=True):
                ax.plot(t, actions[: len(t), a] + off, color=color(algo), lw=1.0)
            ax.set_yticks([off + (low + high) / 2 for off in offsets],
                          [f"actuator {a}" for a in chosen])
            ax.set_ylim(offsets[-1] + low - 0.1 * span, high + 0.1 * span)
            ax.set_xlim(0, options.d4_steps)
            ax.grid(axis="y", visible=False)
            ax.set_title(f"{method_label(algo, grid)} ({source}seed {r.seed}, episode "
                         f"{episode} of {n_episodes}{where})", fontsize=10)
            ax.tick_params(labelbottom=i == len(panels) - 1)
        axes[-1].set_xlabel("Control step within the episode")
        fig.suptitle(f"Action sequences, {env}, {sweep_phrase(sweep)}")
        which = ("episode " + str(options.d4_episode) if options.d4_episode is not None
                 else "the median-return episode")
        out.figures.append(_save(
            fig, folder, f"fig_d4_actions_{safe_name(sweep)}_{safe_name(env)}", "Fig. D4",
            f"Actions of actuators {', '.join(map(str, chosen))} ({how}) over the first "
            f"{options.d4_steps} control steps of {which} of each method's median-return "
            f"run, from its last evaluation; {env} ({sweep_phrase(sweep)}). The actuators "
            f"are stacked, each on the same scale (actions {low:.2f} to {high:.2f}); the "
            "panel titles give each run's periodicity score (mean over its stored episodes "
            "and actuators)."))
    return out


# ----------------------------------------------------------------------------- D7

def _axis_values(values) -> list:
    uniq = list({format_value(v): v for v in values}.values())
    try:
        return sorted(uniq, key=float)
    except (TypeError, ValueError):
        return sorted(uniq, key=format_value)


def _group_key(item) -> tuple:
    (sweep, algo, env), _ = item
    return (sweep_sort_key(sweep), algo_sort_key(algo), task_sort_key(env))


def _axis_label(key: str) -> str:
    return {"I_m": "I_m (NCE bound constraint, nats)",
            "I_n": "I_n (KL bound constraint, nats)"}.get(key, key)


def _d7_axes(keys: list[str]) -> tuple[str | None, str | None]:
    """(x key, y key) of the D7 map: I_m across and I_n up when both vary; the first two
    keys otherwise; (key, None) for one key; (None, None) for more than two keys."""
    if len(keys) == 2 and set(keys) == {"I_m", "I_n"}:
        return "I_m", "I_n"
    if len(keys) == 2:
        return keys[0], keys[1]
    if len(keys) == 1:
        return keys[0], None
    return None, None


def d7_matrix(points, xkey: str | None, ykey: str | None):
    """The D7 heat map's data: (x values, y values, mean, n), mean[i, j] and n[i, j] for
    y value i and x value j. `points` are (grid label, grid values, mean, n) per grid point.
    With more than two varying keys (xkey None) the x values are the full grid labels."""
    if xkey is None:
        xs, ys = [g for g, _, _, _ in points], [None]
        where = {g: (0, j) for j, g in enumerate(xs)}
    else:
        xs = _axis_values(v[xkey] for _, v, _, _ in points)
        ys = [None] if ykey is None else _axis_values(v[ykey] for _, v, _, _ in points)
        xi = {format_value(v): j for j, v in enumerate(xs)}
        yi = {format_value(v): i for i, v in enumerate(ys)}
        where = {g: (yi[format_value(v[ykey])] if ykey else 0, xi[format_value(v[xkey])])
                 for g, v, _, _ in points}
    mean = np.full((len(ys), len(xs)), np.nan)
    count = np.zeros(mean.shape, dtype=int)
    for grid, _, m, n in points:
        if n:
            mean[where[grid]], count[where[grid]] = m, n
    return xs, ys, mean, count


def _d7_heat_map(fig: Figure, ax, points, xkey, ykey) -> None:
    xs, ys, mean, count = d7_matrix(points, xkey, ykey)
    with mpl.rc_context(MPL_RC):
        image = ax.imshow(np.ma.masked_invalid(mean), cmap="viridis", aspect="auto",
                          origin="lower")
        fig.colorbar(image, ax=ax).set_label("Final return (mean over seeds)")
    ax.set_facecolor("#dddddd")
    for i in range(len(ys)):
        for j in range(len(xs)):
            text = (f"{fmt(mean[i, j], decimals_for(mean[i, j]))}\n(n={count[i, j]})"
                    if count[i, j] else "no runs")
            # dark text on the light (upper) half of viridis, light text on the dark half
            light = count[i, j] and image.norm(mean[i, j]) < 0.55
            ax.text(j, i, text, ha="center", va="center", fontsize=8,
                    color="white" if light else "black")
    if xkey is None:
        ax.set_xticks(range(len(xs)), xs, rotation=30, ha="right")
        ax.set_xlabel("grid point")
    else:
        ax.set_xticks(range(len(xs)), [format_value(v) for v in xs])
        ax.set_xlabel(_axis_label(xkey))
    if ykey is None:
        ax.set_yticks([])
    else:
        ax.set_yticks(range(len(ys)), [format_value(v) for v in ys])
        ax.set_ylabel(_axis_label(ykey))
    ax.grid(False)
    ax.set_title("Final return over the grid")


def _d7_scatter(fig: Figure, ax, points, xkey, ykey) -> None:
    """A sparse grid (a search sweep): one marker per grid point, coloured by its final
    return; points without a finished run are hollow."""
    done = [(v[xkey], v[ykey], m) for _, v, m, n in points if n]
    todo = [(v[xkey], v[ykey]) for _, v, _, n in points if not n]
    with mpl.rc_context(MPL_RC):
        if done:
            x, y, m = (np.asarray(c, dtype=float) for c in zip(*done, strict=True))
            sc = ax.scatter(x, y, c=m, cmap="viridis", s=60, edgecolor="black", lw=0.5)
            fig.colorbar(sc, ax=ax).set_label("Final return (mean over seeds)")
        if todo:
            x, y = (np.asarray(c, dtype=float) for c in zip(*todo, strict=True))
            ax.scatter(x, y, facecolor="none", edgecolor="grey", s=60,
                       label="no finished run")
            ax.legend(fontsize=8)
    ax.set_xlabel(_axis_label(xkey))
    ax.set_ylabel(_axis_label(ykey))
    ax.set_title("Final return per sampled point")


def fig_d7(results: Results, finals: pd.DataFrame, folder: Path) -> FigureSet:
    """Fig. D7: sensitivity to the grid (I_m, I_n or any swept key), per (sweep, algo, task)
    with two or more grid points: a learning curve per grid point, and a heat map of the
    final return (mean over the used seeds, with n) over the grid. A sparse two-key grid (a
    search sweep: fewer than half the cells of the full product filled) is drawn as a
    scatter plot instead."""
    out = FigureSet()
    evals = results.evals
    used = finals[finals["used"]]
    runs = {r.run_id: r for r in results.runs}
    for (sweep, algo, env), keys in sorted(results.grid_keys.items(), key=_group_key):
        if not keys:
            continue
        part = evals[(evals["sweep"] == sweep) & (evals["algo"] == algo)
                     & (evals["env"] == env)]
        grids = sorted(part["grid"].unique(), key=grid_sort_key)
        if len(grids) < 2:
            continue
        fig = Figure(figsize=(12.5, 4.4), layout="constrained")
        with mpl.rc_context(MPL_RC):
            ax_curve, ax_map = fig.subplots(1, 2, width_ratios=(1.25, 1))
        cmap = matplotlib.colormaps["viridis"]
        for k, grid in enumerate(grids):
            style = {"color": cmap(k / max(1, len(grids) - 1) * 0.9),
                     "linestyle": LINESTYLES[k % 2]}
            _plot_curve(ax_curve, part[part["grid"] == grid], "return_mean", grid, style)
        ax_curve.set_xlabel(STEP_LABEL)
        ax_curve.set_ylabel(RETURN_LABEL)
        ax_curve.set_title("Learning curves per grid point (± SE)")
        if len(grids) <= 12:  # below the panel, so that it never hides a curve
            ax_curve.legend(fontsize=7, ncols=2 if len(grids) > 3 else 1, loc="upper center",
                            bbox_to_anchor=(0.5, -0.16), frameon=False)
        _sci_steps(ax_curve)
        cell_runs = used[(used["sweep"] == sweep) & (used["algo"] == algo)
                         & (used["env"] == env)]
        # every grid point, finished or not, from the first run of each
        points = []
        for grid in grids:
            rid = part.loc[part["grid"] == grid, "run_id"].iloc[0]
            m, _, n = stats.mean_se(cell_runs.loc[cell_runs["grid"] == grid,
                                                  "final_return"].to_numpy(float))
            points.append((grid, runs[rid].grid_values, m, n))
        xkey, ykey = _d7_axes(keys)
        sparse = False
        if xkey is not None and ykey is not None:
            n_x = len({format_value(v[xkey]) for _, v, _, _ in points})
            n_y = len({format_value(v[ykey]) for _, v, _, _ in points})
            numeric = all(isinstance(v[k], (int, float)) and not isinstance(v[k], bool)
                          for _, v, _, _ in points for k in (xkey, ykey))
            sparse = numeric and len(points) < 0.5 * n_x * n_y
        if sparse:
            _d7_scatter(fig, ax_map, points, xkey, ykey)
        else:
            _d7_heat_map(fig, ax_map, points, xkey, ykey)
        fig.suptitle(f"Sensitivity of {method_label(algo, '')} on {env}, sweep "
                     f"{sweep_label(sweep)}")
        out.figures.append(_save(
            fig, folder,
            f"fig_d7_sensitivity_{safe_name(sweep)}_{safe_name(algo)}_{safe_name(env)}",
            "Fig. D7",
            f"Sensitivity to {', '.join(keys)} ({method_label(algo, '')}, {env}, sweep "
            f"{sweep_label(sweep)}): learning curves per grid point, and the final return "
            "per grid point (mean over seeds)."))
    out.figures += fig_d7_constraints(results, finals, folder).figures
    if not out.figures:
        out.notes.append("Fig. D7: no (sweep, algo, task) has two or more grid points")
    return out


D7_KEYS = ("I_m", "I_n")  # the paper's panels: left I_m, right I_n


def d7_slices(results: Results, sweep: str, algo: str, env: str) -> dict[str, list]:
    """The paper's D7 layout reads a grid one constraint at a time: for each of I_m and I_n,
    the grid points whose other varying keys sit at SPEC's defaults, as (value, grid label)
    sorted by value; only keys with two or more such points."""
    keys = results.grid_keys.get((sweep, algo, env), [])
    defaults = config_defaults()
    points = {r.grid: r.grid_values for r in results.runs
              if (r.sweep, r.algo, r.task) == (sweep, algo, env)}
    out = {}
    for key in D7_KEYS:
        if key not in keys:
            continue
        line = [(float(v[key]), g) for g, v in points.items()
                if all(format_value(v[k]) == format_value(defaults.get(k))
                       for k in keys if k != key)]
        if len(line) >= 2:
            out[key] = sorted(line)
    return out


def fig_d7_constraints(results: Results, finals: pd.DataFrame, folder: Path,
                       reps: int = 10_000, seed: int = 0) -> FigureSet:
    """Fig. D7 in the paper's layout, per (sweep, algo, task) with a grid over I_m or I_n:
    one row per constraint, learning curves per value (mean ± SE over seeds) on the left and
    the final return against the value on the right (seeds' mean with its 95% percentile
    bootstrap interval over seeds; the seeds as dots)."""
    out = FigureSet()
    evals = results.evals
    used = finals[finals["used"]]
    for (sweep, algo, env), _ in sorted(results.grid_keys.items(), key=_group_key):
        slices = d7_slices(results, sweep, algo, env)
        if not slices:
            continue
        part = evals[(evals["sweep"] == sweep) & (evals["algo"] == algo)
                     & (evals["env"] == env)]
        cell = used[(used["sweep"] == sweep) & (used["algo"] == algo) & (used["env"] == env)]
        with mpl.rc_context(MPL_RC):
            fig = Figure(figsize=(11.0, 3.9 * len(slices)), layout="constrained")
            axes = np.atleast_2d(fig.subplots(len(slices), 2, squeeze=False,
                                              width_ratios=(1.4, 1)))
        cmap = matplotlib.colormaps["viridis"]
        for (ax_curve, ax_final), (key, line) in zip(axes, slices.items(), strict=True):
            xs, means, los, his = [], [], [], []
            for k, (value, grid) in enumerate(line):
                style = {"color": cmap(k / max(1, len(line) - 1) * 0.9),
                         "linestyle": LINESTYLES[k % 2]}
                _plot_curve(ax_curve, part[part["grid"] == grid], "return_mean",
                            f"{key} = {value:g}", style)
                x = cell.loc[cell["grid"] == grid, "final_return"].to_numpy(float)
                x = x[np.isfinite(x)]
                if x.size:
                    lo, hi = stats.stratified_bootstrap_ci([x], np.mean, reps, seed=seed)
                    xs.append(value), means.append(x.mean()), los.append(lo), his.append(hi)
                    ax_final.scatter(np.full(x.size, value), x, s=12, color=style["color"],
                                     alpha=0.6, zorder=2)
            if xs:
                m, lo, hi = (np.asarray(v) for v in (means, los, his))
                ax_final.errorbar(xs, m, yerr=[m - lo, hi - m], color="black", marker="o",
                                  capsize=4, lw=1.2, zorder=3, label="mean, 95% CI")
                ax_final.legend(fontsize=8)
            ax_curve.set_xlabel(STEP_LABEL)
            ax_curve.set_ylabel(RETURN_LABEL)
            ax_curve.set_title(f"{_axis_label(key)}: learning curves (± SE)")
            ax_curve.legend(fontsize=8)
            _sci_steps(ax_curve)
            ax_final.set_xticks([v for v, _ in line], [f"{v:g}" for v, _ in line])
            ax_final.set_xlabel(_axis_label(key))
            ax_final.set_ylabel("Final return")
            ax_final.set_title(f"Final return against {key}")
        fig.suptitle(f"Information constraints of {method_label(algo, '')} on {env}, sweep "
                     f"{sweep_label(sweep)}")
        out.figures.append(_save(
            fig, folder,
            f"fig_d7_constraints_{safe_name(sweep)}_{safe_name(algo)}_{safe_name(env)}",
            "Fig. D7",
            f"The paper's Fig. D7 layout ({method_label(algo, '')}, {env}, sweep "
            f"{sweep_label(sweep)}): one row per constraint ({', '.join(slices)}), the other "
            "at its default. Left: learning curves per value, mean ± SE over seeds. Right: "
            "final return per value, the seeds (dots) and their mean with a 95% percentile "
            f"bootstrap interval ({reps} replicates, seed {seed})."))
    return out


# ----------------------------------------------------------------------------- D8

D8_ALGOS = ("cprl", "non_infonce")


def fig_d8(results: Results, folder: Path) -> FigureSet:
    """Fig. D8: the KL bound (drawn as −KL, against I_n) and the NCE bound (against I_m)
    from train.csv, mean ± SE over seeds, and the multipliers α and β, per (sweep, task),
    for the methods whose constraints are I_m / I_n (cprl, non_infonce)."""
    out = FigureSet()
    train = results.train
    if train.empty:
        out.notes.append("Fig. D8: no run has train.csv rows")
        return out
    train = train[train["algo"].isin(D8_ALGOS)]
    has_bound = train[["kl", "nce"]].notna().any(axis=1)
    train = train[has_bound | train["run_id"].isin(train.loc[has_bound, "run_id"])]
    if train.empty:
        out.notes.append("Fig. D8: no cprl/non_infonce run logged kl or nce in train.csv")
        return out
    configs = {r.run_id: r.config for r in results.runs}
    groups = sorted(train.groupby(["sweep", "env"]),
                    key=lambda kv: (sweep_sort_key(kv[0][0]), task_sort_key(kv[0][1])))
    for (sweep, env), part in groups:
        rows = method_rows(part)
        styles = _style_for(rows)
        fig, axes = _new_figure(4, ncols=2, panel=(5.4, 3.4), sharex=True)
        panels = (("kl", "KL bound −KL (nats)", "I_n", lambda v: -v),
                  ("nce", "InfoNCE bound (nats)", "I_m", None),
                  ("alpha", "α (NCE multiplier)", None, None),
                  ("beta", "β (KL multiplier)", None, None))
        for ax, (column, ylabel, constraint, transform) in zip(axes, panels, strict=True):
            drawn = False
            for algo, grid in rows:
                sub = part[(part["algo"] == algo) & (part["grid"] == grid)]
                drawn |= _plot_curve(ax, sub, column, method_label(algo, grid),
                                     styles[(algo, grid)], transform)
            if constraint is not None:
                levels = sorted({float(configs[rid][constraint]) for rid in
                                 part["run_id"].unique()
                                 if isinstance(configs[rid].get(constraint), (int, float))})
                for level in levels:
                    ax.axhline(level, color="black", ls="--", lw=1.0)
                    ax.annotate(f"{constraint} = {level:g}", (1.0, level),
                                xycoords=("axes fraction", "data"), ha="right",
                                va="bottom", fontsize=8)
            if column in ("alpha", "beta") and drawn:
                values = part[column].dropna()
                # log axis when the multiplier spans more than a decade (it starts at 1e-6)
                if (values > 0).all() and values.max() > 10 * values.min():
                    ax.set_yscale("log")
            if not drawn:
                ax.text(0.5, 0.5, f"no {column} logged", transform=ax.transAxes,
                        ha="center", va="center")
            ax.set_ylabel(ylabel)
            if column in ("alpha", "beta"):
                ax.set_xlabel(STEP_LABEL)
            _sci_steps(ax)
        fig.suptitle(f"Predictive-information bounds, {env}, {sweep_phrase(sweep)}")
        _figure_legend(fig, axes)
        out.figures.append(_save(
            fig, folder, f"fig_d8_bounds_{safe_name(sweep)}_{safe_name(env)}", "Fig. D8",
            f"KL bound (−KL, dashed line I_n) and InfoNCE bound (dashed line I_m) during "
            f"training, and the multipliers α and β; {env}, {sweep_phrase(sweep)}; "
            "mean ± SE over seeds."))
    return out
