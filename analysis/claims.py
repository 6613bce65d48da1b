"""The paper's claims, tested on the results at hand: `tables/claims.{md,csv}`.

One row per claim and task, per sweep that holds CPRL runs:

- **Return.** CPRL's final return is at least each baseline's. Interval: the difference of the
  seed means, CPRL minus the baseline.
- **CoT.** CPRL's Cost of Transport is the lowest. Interval: CPRL's mean minus the lowest
  baseline mean (recomputed in every replicate).
- **bzip2.** CPRL's trajectories are the most compressible. The same interval on the bzip2
  size: per step on tasks that terminate (SPEC section 4: the total follows the episode
  length there), the total elsewhere.
- **Bounds.** The InfoNCE bound converges to I_m and the KL bound (−KL) to I_n (Fig. D8).
  The value is the seeds' mean of each run's final-window train.csv mean, minus the
  constraint. "Converges" means within ±10% of |constraint|.

Every interval is a 95% percentile interval of a stratified bootstrap: in each replicate every
method's seeds are drawn with replacement within that method (the stratum), and the statistic
is recomputed from the replicate's seed means. A claim **holds** when the whole interval lies
on its side, **fails** when the whole interval lies on the other side, and **cannot be told
apart** otherwise. For the bounds, a claim holds when the interval lies inside the ±10% band
and fails when it lies outside it. Reference implementations (style.REFERENCE_ALGOS) are not
baselines here.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from analysis import stats
from analysis.load import Results
from analysis.style import display_name, is_reference, is_terminating
from analysis.tables import decimals_for, fmt, sorted_sweeps, sorted_tasks

COLUMNS = ["sweep", "claim", "task", "measure", "cprl", "other", "difference", "ci_low",
           "ci_high", "n_cprl", "n_other", "verdict", "shows"]
BOUND_TOLERANCE = 0.10  # "converged": within 10% of |constraint|
HOLDS, FAILS, UNCLEAR = "holds", "fails", "cannot be told apart"


def bootstrap_seed_means(groups: list[np.ndarray], reps: int, seed: int) -> np.ndarray:
    """[reps, len(groups)]: each group's mean over its seeds drawn with replacement."""
    rng = np.random.default_rng(seed)
    out = np.empty((reps, len(groups)))
    for j, x in enumerate(groups):
        idx = rng.integers(0, x.size, size=(reps, x.size))
        out[:, j] = x[idx].mean(axis=1)
    return out


def _interval(theta: np.ndarray) -> tuple[float, float]:
    lo, hi = np.quantile(theta, [0.025, 0.975])
    return float(lo), float(hi)


def _verdict(lo: float, hi: float, higher_is_better: bool) -> str:
    """For a difference CPRL − other: does the interval lie on the claim's side of 0?"""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return UNCLEAR
    good, bad = (lo > 0, hi < 0) if higher_is_better else (hi < 0, lo > 0)
    return HOLDS if good else FAILS if bad else UNCLEAR


def _text(x: float, d: int | None = None) -> str:
    return fmt(x, decimals_for(x) if d is None else d) if math.isfinite(x) else "n/a"


def _seed_values(finals: pd.DataFrame, algo: str, env: str, column: str) -> np.ndarray:
    part = finals[(finals["algo"] == algo) & (finals["env"] == env)]
    x = part[column].to_numpy(float)
    return x[np.isfinite(x)]


def _comparison_rows(sweep, frame, env, baselines, claim, column, measure, higher, reps, seed):
    """Rows for CPRL against the baselines on one measure and task."""
    cprl = _seed_values(frame, "cprl", env, column)
    others = {b: _seed_values(frame, b, env, column) for b in baselines}
    others = {b: x for b, x in others.items() if x.size}
    if cprl.size == 0 or not others:
        return []
    names = list(others)
    draws = bootstrap_seed_means([cprl, *others.values()], reps, seed)
    if claim == "return":  # one row per baseline
        rows = []
        for j, b in enumerate(names, start=1):
            diff = cprl.mean() - others[b].mean()
            lo, hi = _interval(draws[:, 0] - draws[:, j])
            verdict = _verdict(lo, hi, higher)
            rows.append([sweep, f"CPRL's return ≥ {display_name(b)}'s", env, measure,
                         cprl.mean(), others[b].mean(), diff, lo, hi, cprl.size,
                         others[b].size, verdict,
                         f"CPRL − {display_name(b)} = {_text(diff)} [{_text(lo)}, "
                         f"{_text(hi)}] ({cprl.size} vs {others[b].size} seeds)"])
        return rows
    # the lowest among all: CPRL minus the best (lowest) baseline, per replicate
    means = {b: x.mean() for b, x in others.items()}
    best = min(means, key=means.get)
    diff = cprl.mean() - means[best]
    lo, hi = _interval(draws[:, 0] - draws[:, 1:].min(axis=1))
    verdict = _verdict(lo, hi, higher)
    d = max(decimals_for(cprl.mean()), 2)
    return [[sweep, claim, env, measure, cprl.mean(), means[best], diff, lo, hi, cprl.size,
             others[best].size, verdict,
             f"CPRL {_text(cprl.mean(), d)} vs lowest baseline {display_name(best)} "
             f"{_text(means[best], d)}: difference {_text(diff, d)} [{_text(lo, d)}, "
             f"{_text(hi, d)}]"]]


def _bound_rows(sweep, results: Results, env, final_window, reps, seed):
    """The bounds' final-window means against their constraints, CPRL runs of one task."""
    rows = []
    runs = [r for r in results.runs if r.sweep == sweep and r.algo == "cprl" and r.env == env
            and r.train is not None and r.status == "complete"]
    for column, constraint, label, sign in (("nce", "I_m", "InfoNCE bound", 1.0),
                                            ("kl", "I_n", "KL bound (−KL)", -1.0)):
        values, levels = [], set()
        for r in runs:
            t = r.train.dropna(subset=[column])
            if t.empty or not isinstance(r.config.get(constraint), (int, float)):
                continue
            mask = stats.final_window_mask(t["step"].to_numpy(), r.total_steps, final_window)
            values.append(sign * float(t.loc[mask, column].mean()))
            levels.add(float(r.config[constraint]))
        if not values or len(levels) != 1:
            continue  # a grid over the constraint: Fig. D7/D8 show it, not one claim row
        level = levels.pop()
        x = np.asarray(values)
        gap = x - level
        draws = bootstrap_seed_means([gap], reps, seed)[:, 0]
        lo, hi = _interval(draws)
        band = BOUND_TOLERANCE * abs(level)
        verdict = HOLDS if (-band <= lo and hi <= band) else (
            FAILS if (lo > band or hi < -band) else UNCLEAR)
        met = "met" if x.mean() >= level else "broken"
        rows.append([sweep, f"{label} converges to {constraint}", env,
                     f"final-window train.csv mean − {constraint}", x.mean(), level,
                     gap.mean(), lo, hi, x.size, 0, verdict,
                     f"{label} {_text(x.mean(), 2)} against {constraint}: {level:g} (constraint "
                     f"{met}); gap {_text(gap.mean(), 2)} [{_text(lo, 2)}, {_text(hi, 2)}], "
                     f"band ±{band:.2g}"])
    return rows


def claims_table(results: Results, finals: pd.DataFrame, final_window: float,
                 reps: int = 10_000, seed: int = 0) -> pd.DataFrame:
    used = finals[finals["used"]]
    rows = []
    for sweep in sorted_sweeps(used["sweep"]):
        frame = used[used["sweep"] == sweep]
        if "cprl" not in set(frame["algo"]):
            continue
        baselines = sorted(a for a in set(frame["algo"]) if a != "cprl" and not is_reference(a))
        for env in sorted_tasks(frame["env"]):
            rows += _comparison_rows(sweep, frame, env, baselines, "return", "final_return",
                                     "final return", True, reps, seed)
        for env in sorted_tasks(frame["env"]):
            rows += _comparison_rows(sweep, frame, env, baselines, "CPRL's CoT is the lowest",
                                     "cot", "CoT (J/m)", False, reps, seed)
        for env in sorted_tasks(frame["env"]):
            per_step = is_terminating(env)
            column = "bz2_per_step" if per_step else "bz2"
            measure = ("bzip2 bytes per step" if per_step
                       else "bzip2 bytes per episode")
            rows += _comparison_rows(sweep, frame, env, baselines,
                                     "CPRL's bzip2 size is the smallest", column, measure,
                                     False, reps, seed)
        for env in sorted_tasks(frame["env"]):
            rows += _bound_rows(sweep, results, env, final_window, reps, seed)
    return pd.DataFrame(rows, columns=COLUMNS)


def to_markdown(table: pd.DataFrame, note: str) -> str:
    out = ["# The paper's claims at this scale", "", f"_{note}_", ""]
    if table.empty:
        return "\n".join(out + ["No sweep holds CPRL runs with baselines.", ""])
    for sweep in table["sweep"].unique():
        part = table[table["sweep"] == sweep]
        out += [f"## Sweep `{sweep or '(none)'}`", "",
                "| claim | task | measure | what this scale shows (95% CI) | verdict |",
                "| --- | --- | --- | --- | --- |"]
        for r in part.itertuples():
            out.append(f"| {r.claim} | {r.task} | {r.measure} | {r.shows} | **{r.verdict}** |")
        out.append("")
    return "\n".join(out)


def claims_note(reps: int, seed: int, final_window: float) -> str:
    return (f"Final scores as in Table D2 (final window {final_window:g} steps, or the last 10% "
            f"of shorter runs). 95% percentile intervals from {reps} stratified-bootstrap "
            f"replicates (seeds resampled within each method; bootstrap seed {seed}). Holds / "
            f"fails: the whole interval on the claim's side / the other side; otherwise the data "
            f"cannot tell. Bounds: converged when the interval lies within "
            f"±{BOUND_TOLERANCE:.0%} of |constraint|. bzip2 uses bytes per step on tasks that "
            f"terminate.")


def write_claims(table: pd.DataFrame, folder: Path, note: str) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    md, csv = folder / "claims.md", folder / "claims.csv"
    md.write_text(to_markdown(table, note), encoding="utf-8")
    table.to_csv(csv, index=False)
    return [md, csv]


# ----------------------------------------------------------------------------- reference

REFERENCE_COLUMNS = ["sweep", "task", "ours", "reference", "ours_mean", "reference_mean",
                     "ratio", "ratio_ci_low", "ratio_ci_high", "n_ours", "n_reference",
                     "target", "verdict"]
LAST_EVALS = 3  # the measure: each run's mean over its last three evaluations
TARGET_RATIO = 0.8


def last_evals_mean(results: Results, sweep: str, algo: str, env: str) -> np.ndarray:
    """Per complete run: the mean return of its last LAST_EVALS evaluations."""
    out = [r.evals["return_mean"].tail(LAST_EVALS).mean() for r in results.runs
           if r.sweep == sweep and r.algo == algo and r.env == env and r.status == "complete"]
    return np.asarray([x for x in out if math.isfinite(x)])


def reference_table(results: Results, reps: int = 10_000, seed: int = 0) -> pd.DataFrame:
    """Our method against its reference implementation (style.REFERENCE_OF), per task: the
    seeds' mean of each run's last three evaluations, the ratio ours / reference with a
    stratified-bootstrap interval, and whether the ratio reaches 0.8."""
    from analysis.style import REFERENCE_OF

    runs = results.runs_table
    rows = []
    for sweep in sorted_sweeps(runs["sweep"]):
        part = runs[runs["sweep"] == sweep]
        for ref, ours in REFERENCE_OF.items():
            for env in sorted_tasks(part.loc[part["algo"] == ref, "env"]):
                a = last_evals_mean(results, sweep, ours, env)
                b = last_evals_mean(results, sweep, ref, env)
                if not (a.size and b.size):
                    continue
                ratio = a.mean() / b.mean() if b.mean() > 0 else math.nan
                draws = bootstrap_seed_means([a, b], reps, seed)
                with np.errstate(divide="ignore", invalid="ignore"):
                    lo, hi = (_interval(draws[:, 0] / draws[:, 1]) if (draws[:, 1] > 0).all()
                              else (math.nan, math.nan))
                verdict = ("meets the target" if ratio >= TARGET_RATIO else
                           "below the target") if math.isfinite(ratio) else "undefined"
                rows.append([sweep, env, ours, ref, a.mean(), b.mean(), ratio, lo, hi, a.size,
                             b.size, f"≥ {TARGET_RATIO}×", verdict])
    return pd.DataFrame(rows, columns=REFERENCE_COLUMNS)


def reference_markdown(table: pd.DataFrame) -> str:
    out = ["# Our methods against their reference implementations", "",
           f"_Per run: the mean return of its last {LAST_EVALS} evaluations; the seeds' mean; "
           "ratio ours / reference with a 95% stratified-bootstrap interval._", ""]
    if table.empty:
        return "\n".join(out + ["No reference runs.", ""])
    out += ["| sweep | task | ours | reference | ratio [95% CI] | target | verdict |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in table.itertuples():
        out.append(f"| {r.sweep} | {r.task} | {display_name(r.ours)} {_text(r.ours_mean)} "
                   f"(n={r.n_ours}) | {display_name(r.reference)} {_text(r.reference_mean)} "
                   f"(n={r.n_reference}) | {_text(r.ratio, 2)} [{_text(r.ratio_ci_low, 2)}, "
                   f"{_text(r.ratio_ci_high, 2)}] | {r.target} | {r.verdict} |")
    return "\n".join(out + [""])


def write_reference(table: pd.DataFrame, folder: Path) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    md, csv = folder / "reference.md", folder / "reference.csv"
    md.write_text(reference_markdown(table), encoding="utf-8")
    table.to_csv(csv, index=False)
    return [md, csv]
