"""CPRL harness: SAC with cumulative predictive-information regularization, and baselines.

The Python API (cprl/api.py) is reached from here lazily, so `import cprl` stays cheap (no
torch, no gymnasium) until one of these names is used:

- `cprl.load_policy(path)` -> `cprl.Policy`: a trained policy as a numpy function;
- `cprl.train_run(cprl.Config(...), out)`: `cprl-train` from Python;
- `cprl.Config`, `cprl.make_config`: the run configuration;
- `cprl.export_onnx(policy, path)`: `cprl-export`'s checked ONNX export.
"""

from cprl.version import __version__

__all__ = ["__version__", "Config", "ConfigError", "Policy", "PolicyError", "export_onnx",
           "load_policy", "make_config", "train_run"]


def __getattr__(name: str):
    # Plain imports (not importlib with a computed name), so tests/test_layers.py sees them:
    # the package's face sits above every layer, and nothing in cprl imports it.
    if name in ("load_policy", "Policy", "PolicyError", "train_run"):
        from cprl import api as module
    elif name == "export_onnx":
        from cprl import export as module
    elif name == "Config":
        from cprl import config as module
    elif name == "ConfigError":
        from cprl import errors as module
    elif name == "make_config":
        from cprl import registry as module
    else:
        raise AttributeError(f"module 'cprl' has no attribute {name!r}")
    value = getattr(module, name)
    globals()[name] = value  # looked up once
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
