"""The aggregation maths of the report. Pure functions of numbers; no files, no pandas I/O.

Notation: a run has evaluations (s_k, v_k) at env steps s_k and a training length T
(config `steps`). A cell (method × task) has one final score x_i per seed, i = 1..n.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd
from scipy import stats as sps

DEFAULT_FINAL_WINDOW = 300_000
SHORT_RUN_FRACTION = 0.1


def final_window(total_steps: float, window: float = DEFAULT_FINAL_WINDOW) -> float:
    """Width w of the final window.

    w = window when T > window, else w = 0.1·T (a run no longer than the window falls back
    to its last 10%, so the final score never averages the whole learning curve).
    """
    if total_steps > window:
        return float(window)
    return SHORT_RUN_FRACTION * float(total_steps)


def final_window_mask(steps: Sequence[float], total_steps: float,
                      window: float = DEFAULT_FINAL_WINDOW,
                      end: float | None = None) -> np.ndarray:
    """Evaluations inside the final window: s_k > E − w with E = T (the half-open interval
    (T−w, T], which holds exactly w / eval_every evaluations of a regular schedule). A run
    still in progress passes its last evaluation step as E; w still comes from T."""
    s = np.asarray(steps, dtype=float)
    anchor = float(total_steps) if end is None else float(end)
    return s > anchor - final_window(total_steps, window)


def final_score(steps: Sequence[float], values: Sequence[float], total_steps: float,
                window: float = DEFAULT_FINAL_WINDOW,
                end: float | None = None) -> tuple[float, int, bool]:
    """A run's final score: the mean of v_k over evaluations in the final window.

        score = (1/|K|) Σ_{k∈K} v_k,  K = {k : s_k > E − w, v_k finite},  E = T or `end`

    Returns (score, |K|, fell_back). When no evaluation at all lies in the window (a sparse
    schedule), the last evaluation stands in and fell_back is True. Non-finite values (an
    undefined CoT) are left out; when all are, the score is NaN (never a made-up number).
    """
    s = np.asarray(steps, dtype=float)
    v = np.asarray(values, dtype=float)
    if s.size == 0:
        return float("nan"), 0, False
    mask = final_window_mask(s, total_steps, window, end)
    fell_back = not mask.any()
    if fell_back:
        mask = s == s.max()
    chosen = v[mask & np.isfinite(v)]
    if chosen.size == 0:
        return float("nan"), 0, fell_back
    return float(chosen.mean()), int(chosen.size), fell_back


def mean_se(values: Sequence[float]) -> tuple[float, float, int]:
    """Mean and standard error over seeds, of the finite values only.

        mean = (1/n) Σ x_i,   SE = s / √n,   s² = (1/(n−1)) Σ (x_i − mean)²

    Returns (mean, SE, n). SE is NaN for n = 1 (undefined, not zero); both NaN for n = 0.
    """
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return float("nan"), float("nan"), 0
    if n == 1:
        return float(x[0]), float("nan"), 1
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(n)), n


def bold_mask(means: Sequence[float], ses: Sequence[float]) -> np.ndarray:
    """Table D2's bold rule within one column (one task).

    Cell i is bold when mean_i + SE_i ≥ mean_j − SE_j for every other cell j with a value.
    An undefined SE (a single seed) counts as 0, the narrowest interval, so it helps
    neither that cell nor its rivals. Cells without a mean are never bold; a cell alone
    in its column is bold (no rival beats it).
    """
    m = np.asarray(means, dtype=float)
    e = np.nan_to_num(np.asarray(ses, dtype=float), nan=0.0)
    present = np.isfinite(m)
    upper, lower = m + e, m - e
    out = np.zeros(m.shape, dtype=bool)
    for i in np.flatnonzero(present):
        rivals = present.copy()
        rivals[i] = False
        out[i] = bool(np.all(upper[i] >= lower[rivals]))
    return out


def iqm(values: Sequence[float], axis: int | None = None) -> float | np.ndarray:
    """Interquartile mean: the mean after cutting ⌊0.25·n⌋ values from each end of the
    sorted sample (scipy.stats.trim_mean(x, 0.25), the convention of Agarwal et al. 2021).
    For n ≤ 3 nothing is cut and the IQM equals the mean."""
    return sps.trim_mean(np.asarray(values, dtype=float), 0.25, axis=axis)


def stratified_bootstrap_ci(
    strata: Sequence[Sequence[float]],
    statistic: Callable[..., np.ndarray] = iqm,
    reps: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile interval of `statistic` under a stratified bootstrap.

    Each replicate b draws, independently within every stratum k, n_k values with
    replacement from that stratum's n_k values, concatenates the strata and evaluates
    θ*_b = statistic(sample, axis=1). The interval is the (1−c)/2 and (1+c)/2 quantiles of
    θ*_1..θ*_B (linear interpolation). In the report a stratum is a task and its values are
    the seeds' final scores; a per-cell interval has a single stratum, where this reduces
    to the ordinary bootstrap over seeds. Deterministic for a given `seed`
    (numpy.random.default_rng).
    """
    rng = np.random.default_rng(seed)
    samples = []
    for stratum in strata:
        x = np.asarray(stratum, dtype=float)
        x = x[np.isfinite(x)]
        if x.size == 0:
            continue
        idx = rng.integers(0, x.size, size=(reps, x.size))
        samples.append(x[idx])
    if not samples:
        return float("nan"), float("nan")
    theta = np.asarray(statistic(np.concatenate(samples, axis=1), axis=1), dtype=float)
    lo, hi = np.quantile(theta, [(1 - confidence) / 2, (1 + confidence) / 2])
    return float(lo), float(hi)


def normalize_by_max(means: Sequence[float], ses: Sequence[float] | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Fig. D5's normalization within one task: divide every method's mean (and SE) by the
    largest method mean, M = max_j mean_j, so the largest method reads 1.0.

    Cells without a value stay NaN; when M is not a positive number (no data) all are NaN.
    """
    m = np.asarray(means, dtype=float)
    e = np.full(m.shape, np.nan) if ses is None else np.asarray(ses, dtype=float)
    finite = m[np.isfinite(m)]
    if finite.size == 0 or not finite.max() > 0:
        nan = np.full(m.shape, np.nan)
        return nan, nan.copy()
    top = finite.max()
    return m / top, e / top


def curve_mean_se(frame: pd.DataFrame, value: str, step: str = "step",
                  unit: str = "run_id") -> pd.DataFrame:
    """A learning curve over seeds: at every step, mean and SE (as in `mean_se`) of `value`
    over the runs (`unit`) that have a finite value there. Columns: step, mean, se, n."""
    data = frame[[unit, step, value]].dropna(subset=[value])
    rows = []
    for s, group in data.groupby(step, sort=True):
        mean, se, n = mean_se(group[value].to_numpy())
        rows.append((float(s), mean, se, n))
    return pd.DataFrame(rows, columns=["step", "mean", "se", "n"])
