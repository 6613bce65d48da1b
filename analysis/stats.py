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


# ----------------------------------------------------------------------------- across tasks
# Agarwal et al., "Deep RL at the Edge of the Statistical Precipice" (NeurIPS 2021): scores
# normalized per task, the IQM over all runs of all tasks, the probability of improvement, and
# intervals from a bootstrap stratified by task. Used by analysis/aggregate.py.


def normalize_by_reference(values: Sequence[float], reference: Sequence[float]) -> np.ndarray:
    """A task's scores over the reference's mean there: x_i / mean(r), r = the reference's
    (SB3 SAC's) final scores on that task (finite ones). NaN when the reference has no value
    or its mean is not positive (a ratio to a non-positive level means nothing)."""
    x = np.asarray(values, dtype=float)
    r = np.asarray(reference, dtype=float)
    r = r[np.isfinite(r)]
    if r.size == 0 or not r.mean() > 0:
        return np.full(x.shape, np.nan)
    return x / r.mean()


def probability_of_improvement(x: np.ndarray, y: np.ndarray,
                               lower_is_better: bool = False) -> np.ndarray:
    """P(X > Y) on one task: the Mann-Whitney statistic U / (n·m) over the two samples,

        P = (1 / (n·m)) Σ_i Σ_j [ 1(x_i > y_j) + ½·1(x_i = y_j) ]

    (ties count one half). With `lower_is_better` it is P(X < Y) (a cost: CoT, bzip2 size).
    The last axis holds the samples, so x (…, n) and y (…, m) give one P per leading index
    (a bootstrap's replicates at once)."""
    x = np.asarray(x, dtype=float)[..., :, None]
    y = np.asarray(y, dtype=float)[..., None, :]
    wins = (x < y) if lower_is_better else (x > y)
    return wins.mean(axis=(-2, -1)) + 0.5 * (x == y).mean(axis=(-2, -1))


def bootstrap_probability_of_improvement(
    pairs: Sequence[tuple[Sequence[float], Sequence[float]]],
    reps: int = 10_000,
    confidence: float = 0.95,
    seed: int = 0,
    lower_is_better: bool = False,
) -> tuple[float, float, float]:
    """The average probability of improvement over tasks, P = (1/K) Σ_k P_k(X > Y), and its
    percentile interval under a bootstrap stratified by task.

    `pairs` holds, per task k, (x_k, y_k): the two methods' final scores on it (finite
    ones). Each replicate draws, task by task in the given order, first n_k indices into
    x_k, then m_k into y_k, with replacement (`rng.integers(0, n, size=(reps, n))`, one
    `numpy.random.default_rng(seed)` for the whole call), and averages the tasks' P_k.
    Returns (P, low, high); NaNs when no task has both samples."""
    rng = np.random.default_rng(seed)
    point, draws = [], []
    for x, y in pairs:
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        x, y = x[np.isfinite(x)], y[np.isfinite(y)]
        if x.size == 0 or y.size == 0:
            continue
        point.append(float(probability_of_improvement(x, y, lower_is_better)))
        xs = x[rng.integers(0, x.size, size=(reps, x.size))]
        ys = y[rng.integers(0, y.size, size=(reps, y.size))]
        draws.append(probability_of_improvement(xs, ys, lower_is_better))
    if not point:
        return float("nan"), float("nan"), float("nan")
    theta = np.mean(draws, axis=0)
    lo, hi = np.quantile(theta, [(1 - confidence) / 2, (1 + confidence) / 2])
    return float(np.mean(point)), float(lo), float(hi)


# ----------------------------------------------------------------------------- periodicity

PERIODICITY_MIN_STEPS = 64  # shorter episodes have too few frequency bins to tell
PERIODICITY_BAND = 3  # the strongest frequency, to one bin either side (leakage)


def spectral_peak_share(sequence: Sequence[float]) -> float:
    """How periodic one actuator's action sequence a_1..a_T is: the share of its spectral
    power (mean removed) in its strongest frequency.

        x_t = a_t − mean(a),   P_k = |Σ_t x_t e^{−2πi·k·t/T}|²,   k = 1..⌊T/2⌋
        share = max_k (P_{k−1} + P_k + P_{k+1}) / Σ_k P_k

    The band of three adjacent bins holds the peak of a sine whose period does not divide
    T (its power leaks into the neighbouring bin): a pure sine scores ≥ 0.85 whatever its
    period, white noise about (3 + ln T/2) / (T/2) (0.02 at T = 1000), a square wave its
    fundamental's 8/π² ≈ 0.81. NaN for a constant sequence (no power) or T < 2·band."""
    a = np.asarray(sequence, dtype=float)
    if a.size < 2 * PERIODICITY_BAND:
        return float("nan")
    power = np.abs(np.fft.rfft(a - a.mean()))[1:] ** 2
    total = power.sum()
    if not total > 1e-12 * max(1.0, float(np.sum(a * a))):
        return float("nan")
    band = np.convolve(power, np.ones(PERIODICITY_BAND), mode="valid")
    return float(band.max() / total)


def actuator_periodicity(actions: np.ndarray) -> np.ndarray:
    """`spectral_peak_share` of every actuator (column) of one episode's (T, act_dim)
    actions; all NaN for an episode shorter than PERIODICITY_MIN_STEPS."""
    a = np.asarray(actions, dtype=float).reshape(len(actions), -1)
    if len(a) < PERIODICITY_MIN_STEPS:
        return np.full(a.shape[1], np.nan)
    return np.array([spectral_peak_share(a[:, j]) for j in range(a.shape[1])])


def periodicity_score(episodes: Sequence[np.ndarray]) -> float:
    """A run's periodicity: the mean over its stored episodes (those of ≥
    PERIODICITY_MIN_STEPS steps) of the mean over actuators (constant ones left out) of
    `spectral_peak_share`. NaN when no episode qualifies."""
    per_episode = []
    for actions in episodes:
        shares = actuator_periodicity(actions)
        if np.isfinite(shares).any():
            per_episode.append(float(np.nanmean(shares)))
    return float(np.mean(per_episode)) if per_episode else float("nan")
