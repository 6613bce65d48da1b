"""Algorithm names -> agent classes. Add a method by adding one line here.

This layer knows the methods, so it also holds the one check the config schema cannot make:
that `algo` names a registered method (`make_config`).
"""

from __future__ import annotations

from typing import Any

from cprl import config
from cprl.agents.cprl import CPRL
from cprl.agents.latent import LatentSAC
from cprl.agents.lzsac import LZSAC
from cprl.agents.non_infonce import NonInfoNCE
from cprl.agents.rpc import RPC
from cprl.agents.sac import SAC
from cprl.agents.vib import VIB
from cprl.errors import ConfigError

ALGOS: dict[str, type[SAC]] = {
    "sac": SAC,
    "cprl": CPRL,
    "rpc": RPC,
    "vib": VIB,
    "lzsac": LZSAC,
    "non_infonce": NonInfoNCE,
    "non_cp": LatentSAC,
}


def get(name: str) -> type[SAC]:
    try:
        return ALGOS[name]
    except (KeyError, TypeError):
        raise ConfigError("algo", f"unknown algorithm {name!r}; known: "
                                  f"{', '.join(ALGOS)}") from None


def describe() -> str:
    width = max(map(len, ALGOS))
    return "\n".join(f"{name:<{width}}  {cls.description}" for name, cls in ALGOS.items())


def make_config(algo: str = "cprl", env: str = "Hopper-v5", seed: Any = 0,
                steps: Any = 1_000_000, overrides: dict[str, Any] | None = None,
                check_env: bool = True) -> config.Config:
    """`cprl.config.make_config` after checking that `algo` is a registered method: what the
    CLIs and the sweeps build a run's config with. Raises ConfigError naming the field."""
    if isinstance(algo, str):  # another type gets the schema's "must be a string"
        get(algo.strip())
    return config.make_config(algo, env, seed, steps, overrides, check_env=check_env)
