"""The run configuration: every key, its default and its source, validated in one place.

`config.json` holds exactly these fields. `--set key=value` and the sweep files use the same
names. Defaults follow paper Table D1 and SPEC section 3.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field, fields
from typing import Any


class ConfigError(ValueError):
    """A bad config value. `str(err)` is one line that names the field."""

    def __init__(self, field_name: str, message: str):
        self.field = field_name
        super().__init__(f"{field_name}: {message}")


@dataclass
class Config:
    # --- the run ---
    algo: str = "cprl"
    env: str = "Hopper-v5"
    seed: int = 0
    steps: int = 1_000_000
    # Seeds trained in one process (seed-vectorized). Empty: just `seed`.
    seeds: list[int] = field(default_factory=list)

    # --- Algorithm C1 / Table D1 ---
    learning_starts: int = 10_000  # uniform-random steps before updates start
    batch_size: int = 256
    buffer_size: int = 1_000_000
    gamma: float = 0.99
    tau: float = 0.005  # target EMA, every step (Eq. C6)
    reward_scale: float = 0.1
    updates_per_step: int = 1
    critic_lr: float = 3e-4
    actor_lr: float = 3e-4  # policy, and encoder/model/score (one loss, Eq. C5)
    temperature_lr: float = 3e-4
    dual_lr: float = 3e-4  # alpha, beta, lambda (Eq. C7-C8)
    hidden_size: int = 256
    init_temperature: float = 1.0
    target_entropy: float | None = None  # None: -dim(A)
    log_std_min: float = -5.0
    log_std_max: float = 2.0

    # --- representation (CPRL and the encoder baselines) ---
    latent_dim: int = 10
    mean_bound: float = 30.0  # mean = bound * tanh(m / bound)
    std_min: float = 0.1
    std_max: float = 10.0
    model_input_grad: bool = False  # gradient into the encoder through the model's input z_t

    # --- constraints and duals ---
    I_m: float = -1.4  # NCE >= I_m (Table D1's -0.14 read as -1.4)
    I_n: float = -5.0  # -KL >= I_n  (Table D1's 5.0 read as -5.0)
    kl_constraint: float = 1.0  # rpc / vib: KL <= c nats
    dual_init: float = 1e-6
    dual_min: float = 1e-6
    dual_max: float = 1e6

    # --- lzsac ---
    lz_quantization: float = 100.0
    lz_window_min: int = 3
    lz_window_max: int = 49
    lz_compressor: str = "lz4"
    lz_bonus: str = "saved"  # saved: 4*dim(A) - delta bytes (SPEC 3); official: -delta bytes

    # --- measurement and bookkeeping ---
    eval_every: int = 10_000
    eval_episodes: int = 30
    log_every: int = 1_000
    checkpoint_every: int = 50_000
    device: str = "cpu"
    threads: int = 0  # torch intra-op threads; 0: one per available core

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=False)

    @property
    def seed_list(self) -> list[int]:
        return list(self.seeds) if self.seeds else [self.seed]


FIELD_TYPES: dict[str, Any] = {f.name: f.type for f in fields(Config)}
KEYS = tuple(FIELD_TYPES)
# Keys the CLI sets with its own flags; --set may not set them.
RUN_KEYS = ("algo", "env", "seed", "steps")


def parse_int(value: Any) -> int:
    """Ints, integral floats and numeric strings such as '1e6' or '1_000_000' (YAML reads 1e6
    as a string); a ValueError for anything else, bools included."""
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, str):
        try:
            number = float(value.replace("_", ""))
        except ValueError:
            number = math.nan
        if number.is_integer():
            return int(number)
    raise ValueError(f"must be an integer, got {value!r}")


def _coerce(name: str, value: Any) -> Any:
    """Coerce a value (a CLI string or a YAML/JSON scalar) to the field's type."""
    kind = FIELD_TYPES[name]
    optional = "None" in kind
    if isinstance(value, str):
        text = value.strip()
        if optional and text.lower() in ("none", "null", ""):
            return None
    elif value is None:
        if optional:
            return None
        raise ConfigError(name, f"must be {kind.replace(' | None', '')}, got null")
    base = kind.replace(" | None", "")
    if base == "bool":
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in ("true", "1", "yes", "on"):
            return True
        if isinstance(value, str) and value.strip().lower() in ("false", "0", "no", "off"):
            return False
        raise ConfigError(name, f"must be true or false, got {value!r}")
    if base == "int":
        try:
            return parse_int(value)
        except ValueError as err:
            raise ConfigError(name, str(err)) from None
    if base == "float":
        if isinstance(value, bool):
            raise ConfigError(name, f"must be a number, got {value!r}")
        if isinstance(value, (int, float)):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                pass
        raise ConfigError(name, f"must be a number, got {value!r}")
    if base == "str":
        if isinstance(value, str):
            return value.strip()
        raise ConfigError(name, f"must be a string, got {value!r}")
    if base == "list[int]":
        items = value
        if isinstance(value, str):
            items = [v for v in value.replace("[", "").replace("]", "").split(",") if v.strip()]
        if not isinstance(items, (list, tuple)):
            raise ConfigError(name, f"must be a list of integers, got {value!r}")
        return [_coerce("seed", v) for v in items]
    raise AssertionError(f"unhandled field type {kind} for {name}")


def validate(cfg: Config, check_env: bool = True) -> Config:
    """Reject impossible values with a one-line ConfigError naming the field."""
    from cprl import registry  # local: the registry imports the agents

    registry.get(cfg.algo)  # raises ConfigError("algo", ...) listing the known names

    positive = ("steps", "batch_size", "buffer_size", "eval_every", "eval_episodes",
                "log_every", "checkpoint_every", "hidden_size", "latent_dim",
                "updates_per_step", "lz_window_min")
    for name in positive:
        if getattr(cfg, name) <= 0:
            raise ConfigError(name, f"must be positive, got {getattr(cfg, name)}")
    if cfg.learning_starts < 0:
        raise ConfigError("learning_starts", f"must be >= 0, got {cfg.learning_starts}")
    if cfg.seed < 0:
        raise ConfigError("seed", f"must be >= 0, got {cfg.seed}")
    if any(s < 0 for s in cfg.seeds):
        raise ConfigError("seeds", f"must all be >= 0, got {cfg.seeds}")
    if len(set(cfg.seeds)) != len(cfg.seeds):
        raise ConfigError("seeds", f"has a duplicate seed: {cfg.seeds}")
    if cfg.batch_size < 2:
        raise ConfigError("batch_size", "must be >= 2 (InfoNCE needs negatives)")
    if not 0.0 <= cfg.gamma < 1.0:
        raise ConfigError("gamma", f"must lie in [0, 1), got {cfg.gamma}")
    if not 0.0 < cfg.tau <= 1.0:
        raise ConfigError("tau", f"must lie in (0, 1], got {cfg.tau}")
    for name in ("critic_lr", "actor_lr", "temperature_lr", "dual_lr", "init_temperature",
                 "reward_scale", "mean_bound", "std_min", "lz_quantization"):
        value = getattr(cfg, name)
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(name, f"must be a positive finite number, got {value}")
    if cfg.std_max <= cfg.std_min:
        raise ConfigError("std_max", f"must exceed std_min={cfg.std_min}, got {cfg.std_max}")
    if cfg.log_std_max <= cfg.log_std_min:
        raise ConfigError("log_std_max", f"must exceed log_std_min={cfg.log_std_min}")
    if not 0 < cfg.dual_min <= cfg.dual_init <= cfg.dual_max:
        raise ConfigError("dual_init", "must satisfy 0 < dual_min <= dual_init <= dual_max")
    # The bounds' signs make some constraints impossible: NCE <= 0, so NCE >= I_m needs
    # I_m < 0 (NCE = 0 needs infinite logits); KL >= 0, so -KL >= I_n needs I_n <= 0.
    for name in ("I_m", "I_n", "kl_constraint"):
        if not math.isfinite(getattr(cfg, name)):
            raise ConfigError(name, f"must be finite, got {getattr(cfg, name)}")
    if cfg.I_m >= 0:
        raise ConfigError("I_m", f"NCE <= 0 always, so NCE >= I_m needs I_m < 0; got {cfg.I_m}")
    if cfg.I_n > 0:
        raise ConfigError("I_n", f"KL >= 0 always, so -KL >= I_n needs I_n <= 0; got {cfg.I_n}")
    if cfg.kl_constraint < 0:
        raise ConfigError("kl_constraint", f"KL >= 0 always, so KL <= c needs c >= 0; "
                                           f"got {cfg.kl_constraint}")
    if cfg.lz_window_max < cfg.lz_window_min:
        raise ConfigError("lz_window_max", f"must be >= lz_window_min={cfg.lz_window_min}")
    if cfg.lz_compressor not in ("lz4", "zlib", "bz2"):
        raise ConfigError("lz_compressor", f"must be one of lz4, zlib, bz2; got "
                                           f"{cfg.lz_compressor!r}")
    if cfg.lz_bonus not in ("saved", "official"):
        raise ConfigError("lz_bonus", f"must be one of saved, official; got {cfg.lz_bonus!r}")
    if cfg.threads < 0:
        raise ConfigError("threads", f"must be >= 0, got {cfg.threads}")
    if cfg.device != "cpu" and not cfg.device.startswith("cuda"):
        raise ConfigError("device", f"must be cpu or cuda[:N], got {cfg.device!r}")
    if cfg.device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError("device", f"{cfg.device!r} requested but CUDA is not available")
    if check_env:
        from cprl.envs import check_env_id

        check_env_id(cfg.env)
    return cfg


def make_config(algo: str = "cprl", env: str = "Hopper-v5", seed: int = 0,
                steps: int = 1_000_000, overrides: dict[str, Any] | None = None,
                check_env: bool = True) -> Config:
    """Build and validate a Config. Raises ConfigError (one line, names the field)."""
    values: dict[str, Any] = {"algo": algo, "env": env, "seed": seed, "steps": steps}
    for key, value in (overrides or {}).items():
        if key not in FIELD_TYPES:
            raise ConfigError(key, f"unknown config key; known keys: {', '.join(KEYS)}")
        values[key] = value
    coerced = {key: _coerce(key, value) for key, value in values.items()}
    return validate(Config(**coerced), check_env=check_env)


def parse_set_args(pairs: list[str]) -> dict[str, str]:
    """Parse ['key=value', ...] from --set into a dict (values stay strings until coerced)."""
    out: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ConfigError("--set", f"expected key=value, got {pair!r}")
        if key in RUN_KEYS:
            raise ConfigError(key, f"set it with --{key}, not --set")
        if key not in FIELD_TYPES:
            raise ConfigError(key, f"unknown config key; known keys: {', '.join(KEYS)}")
        out[key] = value
    return out


def config_from_dict(data: dict[str, Any]) -> Config:
    """Rebuild a Config from config.json (unknown keys are an error)."""
    overrides = {k: v for k, v in data.items() if k not in RUN_KEYS}
    return make_config(data["algo"], data["env"], data["seed"], data["steps"], overrides,
                       check_env=False)
