"""Algorithm names -> agent classes. Add a method by adding one line here."""

from __future__ import annotations

from cprl.agents.cprl import CPRL
from cprl.agents.latent import LatentSAC
from cprl.agents.lzsac import LZSAC
from cprl.agents.non_infonce import NonInfoNCE
from cprl.agents.rpc import RPC
from cprl.agents.sac import SAC
from cprl.agents.vib import VIB
from cprl.config import ConfigError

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
    except KeyError:
        raise ConfigError("algo", f"unknown algorithm {name!r}; known: "
                                  f"{', '.join(ALGOS)}") from None


def describe() -> str:
    width = max(map(len, ALGOS))
    return "\n".join(f"{name:<{width}}  {cls.description}" for name, cls in ALGOS.items())
