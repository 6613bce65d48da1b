"""Readable, unique, filesystem-safe trial names.

A grid trial of one seed is named `<algo>_<env>_s<seed>[_<grid tags>]`, e.g.
`cprl_Walker2d-v5_s0_In-5.0` for the grid point I_n = -5.0. Every grid key is in the name
(a single-valued one too, so that names stay the same when a grid grows); nothing else is.
A grid tag is the key without underscores followed by the value (`In-5.0`, `batchsize256`).

A seed group (vectorize_seeds > 1) is named with all its seeds, `..._s0+1+2_...`; each of its
seeds keeps its own run folder named as a one-seed trial would be.

A search trial adds Ray's trial id, which keeps the name unique and stable across resumes:
`cprl_Walker2d-v5_s0+1+2_Im-1.234_In-5.678_ab12cd34` (values to 4 significant digits).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from typing import Any

_UNSAFE = re.compile(r"[^A-Za-z0-9._+-]")


def safe(text: str) -> str:
    """Replace every character outside [A-Za-z0-9._+-] by '-'."""
    return _UNSAFE.sub("-", text)


def format_value(value: Any, digits: int | None = None) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "none"
    if isinstance(value, float):
        return repr(value) if digits is None else f"{value:.{digits}g}"
    if isinstance(value, dict):  # env_kwargs: {"ctrl_cost_weight": 0.0} -> ctrl_cost_weight=0.0
        return "+".join(f"{k}={format_value(v, digits)}" for k, v in value.items()) or "none"
    return str(value)


def abbreviations(keys: Iterable[str]) -> dict[str, str]:
    """Key -> its tag prefix: the key without underscores, unless that is ambiguous."""
    keys = list(keys)
    short = {key: key.replace("_", "") for key in keys}
    counts: dict[str, int] = {}
    for tag in short.values():
        counts[tag.lower()] = counts.get(tag.lower(), 0) + 1
    return {key: tag if counts[tag.lower()] == 1 else key for key, tag in short.items()}


def point_tag(point: Mapping[str, Any], abbrev: Mapping[str, str],
              digits: int | None = None) -> str:
    return "_".join(safe(abbrev[key] + format_value(value, digits))
                    for key, value in point.items())


def seed_tag(seeds: list[int]) -> str:
    return "s" + "+".join(str(s) for s in seeds)


def join(*parts: str) -> str:
    return "_".join(safe(p) for p in parts if p)


def trial_names(algo: str, env: str, seeds: list[int], point: Mapping[str, Any],
                abbrev: Mapping[str, str], suffix: str = "",
                digits: int | None = None) -> tuple[str, list[str]]:
    """(trial name, one run folder name per seed)."""
    tag = point_tag(point, abbrev, digits)
    name = join(algo, env, seed_tag(seeds), tag, suffix)
    runs = [join(algo, env, seed_tag([s]), tag, suffix) for s in seeds]
    return name, runs
