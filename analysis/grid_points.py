"""Which grid point of a method is "the method": the one at SPEC's defaults.

A sweep can hold several grid points of one method (Fig. D7's I_m and I_n grids). The paper's
claims are about the method at its defaults (CPRL at I_n = -5, I_m = -1.4), so a claim row
compares that point alone, never the grid points pooled (issue 18). Only the D7 rows compare
grid points with each other.
"""

from __future__ import annotations

from functools import cache
from typing import Any

from analysis.load import Results, format_value


@cache
def config_defaults() -> dict[str, Any]:
    from cprl.config import Config

    return Config().to_dict()


def is_default(values: dict[str, Any]) -> bool:
    """Whether every varying key of a grid point holds SPEC's default."""
    defaults = config_defaults()
    return all(k in defaults and format_value(v) == format_value(defaults[k])
               for k, v in values.items())


def default_points(results: Results) -> dict[tuple[str, str, str], str | None]:
    """(sweep, algo, env) -> the grid label that stands for the method: "" when it has one
    grid point, the label of the point at SPEC's defaults when it has several, and None when
    none of its points is at the defaults."""
    out: dict[tuple[str, str, str], str | None] = {}
    for r in results.runs:
        key = (r.sweep, r.algo, r.task)
        if not results.grid_keys.get(key):
            out[key] = ""
        elif is_default(r.grid_values):
            out[key] = r.grid
        else:
            out.setdefault(key, None)
    return out


def at_defaults(frame, points: dict[tuple[str, str, str], str | None]):
    """The rows of a frame (columns sweep, algo, env, grid) at each method's default point
    (a method `points` does not know has one point, "")."""
    keep = [points.get((s, a, e), "") == g for s, a, e, g in
            zip(frame["sweep"], frame["algo"], frame["env"], frame["grid"], strict=True)]
    return frame[keep]
