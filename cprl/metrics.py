"""Evaluation measurements (SPEC section 4): Cost of Transport (Eq. D1) and bzip2 sizes (Fig. D5).

Pure functions of numbers and arrays; the energy and root positions come from
`cprl.envs.EnergyMeter`.
"""

from __future__ import annotations

import bz2
import io
import math
from collections.abc import Sequence

import numpy as np


def episode_distance(x_start: float, x_end: float) -> float:
    """d = x(T) - x(0) of the root body (Eq. D1). Backwards motion gives d < 0."""
    return float(x_end) - float(x_start)


def cost_of_transport(energy: float, distance: float, min_distance: float = 0.1) -> float:
    """CoT = E / d (Eq. D1), or `math.nan` when d <= `min_distance` metres.

    A short or backwards episode has no meaningful CoT; nan records that instead of a huge
    or negative number, and `cot_summary` leaves it out.
    """
    if not distance > min_distance:  # also catches a nan distance
        return math.nan
    return float(energy) / float(distance)


def cot_summary(cots: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error (std with ddof=1 over sqrt(n)) of the finite CoTs.

    The mean is nan when no CoT is finite, the standard error when fewer than two are.
    """
    values = np.asarray(cots, dtype=np.float64).ravel()
    values = values[np.isfinite(values)]
    n = values.size
    mean = float(values.mean()) if n else math.nan
    se = float(values.std(ddof=1) / math.sqrt(n)) if n >= 2 else math.nan
    return mean, se


def _bz2_npz_size(**arrays: np.ndarray) -> int:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return len(bz2.compress(buf.getvalue()))


def bzip2_sizes(states: np.ndarray, actions: np.ndarray) -> tuple[int, int]:
    """bzip2-compressed sizes in bytes of one trajectory: (states and actions, actions alone).

    As SPEC section 4 (Fig. D5): round the states (T x obs) and actions (T x act) to one
    decimal, `np.savez` them into memory (keys `states`, `actions`), and take the length of
    `bz2.compress` of those bytes; the same for the actions alone (key `actions`). The arrays
    keep the dtype passed in, which is part of the file (the trainer passes float32).

    The sizes are deterministic: `np.savez` writes each member through `ZipFile.open(name,
    "w")`, which stamps the fixed DOS date 1980-01-01 rather than the current time.
    """
    states = np.round(np.asarray(states), 1)
    actions = np.round(np.asarray(actions), 1)
    return _bz2_npz_size(states=states, actions=actions), _bz2_npz_size(actions=actions)
