"""`cprl-export RUN_DIR [--out FILE] [--format onnx]`: a trained policy as one ONNX graph,
from observation to action, for controllers that run ONNX Runtime (C++, ROS, embedded) or
plain numpy instead of this harness.

The graph is the deterministic policy of RUN_DIR/policy.pt, the one `cprl-eval` acts with
(`cprl.Policy.__call__`): for the latent methods (cprl, rpc, vib, non_infonce, non_cp) the
encoder's bounded mean z = b·tanh(m/b), then, for every method, the actor's mean, tanh, and
the affine map of [-1, 1] onto the env's action bounds. Input `obs` (float32, [batch,
obs_dim]) and output `action` (float32, [batch, act_dim]) have a dynamic batch axis. The
model's metadata_props say what it is: algo, env (and env_kwargs), seed, step, obs_dim,
act_dim, action_low, action_high (JSON lists), the commit of the attempt that trained it
(provenance.json), and the check below.

**Checked before it is written.** ONNX Runtime runs the graph on the observations of the
run's stored evaluation episodes (trajectories.npz `ep{i}_states`; a policy.pt without them
gets one fresh episode of its env, reset as the evaluation would reset episode 0), as one
batch and as a batch of one, and its actions must equal `policy(obs)` within a maximum
absolute difference of 1e-5. The difference found is printed. The file is written under a
temporary name, checked, and renamed into place only when it passes: a failed check leaves
nothing.

Exit status: 0 written; 2 bad input, a failed check, or the export extra missing (one line,
nothing written); 1 an internal error; 130 interrupted (nothing written).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
import os
import re
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cprl.errors import cli_main, one_line

PROG = "cprl-export"
FORMATS = ("onnx",)
TOLERANCE = 1e-5  # max |ONNX Runtime - policy(obs)| for the check to pass
FORMAT_NAME, FORMAT_VERSION = "cprl-onnx-policy", 1
EXTRA = 'pip install -c constraints-cpu.txt -e ".[export]"'
MAX_FRESH_STEPS = 1000  # a fresh check episode of an env without a time limit stops here


class ExportError(Exception):
    """Bad input or a failed check: one line, exit status 2, nothing written."""


def require_export_packages() -> None:
    """onnx, onnxruntime and onnxscript (torch's exporter), or one line naming the extra."""
    missing = []
    for name in ("onnx", "onnxruntime", "onnxscript"):
        try:
            __import__(name)
        except ImportError:
            missing.append(name)
    if missing:
        raise ExportError(f"ONNX export needs {', '.join(missing)}: install the export "
                          f"extra, {EXTRA}")


# ----------------------------------------------------------------------------- the graph

_LAYER_KEY = re.compile(r"^net\.layers\.(\d+)\.(weight|bias)$")


def _layers(state: dict, name: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """(weight [in, out], bias [out]) per layer of a saved one-member MLP state dict."""
    found: dict[int, dict[str, np.ndarray]] = {}
    for key, value in state.items():
        match = _LAYER_KEY.match(key)
        if match is None:
            raise ExportError(f"the saved {name} has a tensor {key!r} that no MLP layer of "
                              "this exporter holds")
        found.setdefault(int(match[1]), {})[match[2]] = value[0].detach().cpu().numpy()
    if not found or sorted(found) != list(range(len(found))) or any(
            set(v) != {"weight", "bias"} for v in found.values()):
        raise ExportError(f"the saved {name} is not a complete MLP (layers {sorted(found)})")
    return [(found[i]["weight"], found[i]["bias"].reshape(-1)) for i in range(len(found))]


def acting_graph(policy):
    """The deterministic policy of `policy` (a `cprl.Policy`) as a plain torch module,
    obs [batch, obs_dim] -> action [batch, act_dim], no member axis, for the exporter."""
    import torch
    from torch import nn

    class MLP(nn.Module):
        def __init__(self, layers):
            super().__init__()
            self.weights = nn.ParameterList(
                [nn.Parameter(torch.from_numpy(w.copy()), requires_grad=False) for w, _ in layers])
            self.biases = nn.ParameterList(
                [nn.Parameter(torch.from_numpy(b.copy()), requires_grad=False) for _, b in layers])

        def forward(self, x):
            last = len(self.weights) - 1
            for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
                x = torch.relu(x @ w + b) if i < last else x @ w + b
            return x

    class ActingGraph(nn.Module):
        def __init__(self):
            super().__init__()
            networks, cfg = policy.networks, policy.config
            self.encoder = MLP(_layers(networks["encoder"], "encoder")) \
                if "encoder" in networks else None
            self.actor = MLP(_layers(networks["actor"], "actor"))
            self.latent_dim, self.mean_bound = int(cfg["latent_dim"]), float(cfg["mean_bound"])
            self.act_dim = policy.act_dim
            low = torch.from_numpy(policy.action_low.astype(np.float32))
            high = torch.from_numpy(policy.action_high.astype(np.float32))
            self.register_buffer("low", low)
            self.register_buffer("half_span", 0.5 * (high - low))

        def forward(self, obs):
            x = obs
            if self.encoder is not None:  # the encoder's mean: b * tanh(m / b)
                m = self.encoder(obs)[:, :self.latent_dim]
                x = self.mean_bound * torch.tanh(m / self.mean_bound)
            a = torch.tanh(self.actor(x)[:, :self.act_dim])
            return self.low + (a + 1.0) * self.half_span

    return ActingGraph().eval()


# ----------------------------------------------------------------------------- the check

def check_observations(policy) -> tuple[np.ndarray, str]:
    """The observations of the run's stored evaluation episodes, or of one fresh episode."""
    path = policy.run_dir / "trajectories.npz" if policy.run_dir is not None else None
    if path is not None and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as data:
                keys = sorted((k for k in data.files if re.fullmatch(r"ep\d+_states", k)),
                              key=lambda k: int(k[2:-7]))
                states = [np.asarray(data[k], dtype=np.float32) for k in keys]
        except Exception as err:  # a damaged archive
            raise ExportError(f"{path}: unreadable ({type(err).__name__}: "
                              f"{one_line(err, 120)})") from None
        states = [s.reshape(-1, policy.obs_dim) for s in states if s.size]
        if states:
            return (np.concatenate(states),
                    f"the {len(states)} stored evaluation episode(s) of {path}")
    from cprl.train import eval_reset_seed

    env = policy.make_env()
    try:
        obs, _ = env.reset(seed=eval_reset_seed(policy.seed, policy.step, 0))
        seen = []
        for _ in range(MAX_FRESH_STEPS):
            seen.append(np.asarray(obs, dtype=np.float32).reshape(-1))
            obs, _, terminated, truncated, _ = env.step(policy(obs))
            if terminated or truncated:
                break
    finally:
        env.close()
    return np.stack(seen), f"one fresh episode of {policy.env_id} (no stored episodes)"


def max_difference(session, observations: np.ndarray, expected: np.ndarray) -> float:
    """max |ONNX Runtime - expected| over the whole batch and over a batch of one."""
    batch = session.run(["action"], {"obs": observations})[0]
    single = session.run(["action"], {"obs": observations[:1]})[0]
    if batch.shape != expected.shape or single.shape != expected[:1].shape:
        return float("inf")
    gap = np.abs(batch.astype(np.float64) - expected)
    gap_one = np.abs(single.astype(np.float64) - expected[:1])
    worst = max(float(gap.max()), float(gap_one.max()))
    return worst if np.isfinite(batch).all() else float("inf")


# ----------------------------------------------------------------------------- metadata

def provenance_code(run_dir: Path | None, step: int) -> dict:
    """The code of the attempt that trained up to `step` (provenance.json), or {}."""
    if run_dir is None:
        return {}
    from cprl import provenance

    try:
        data = provenance.read(run_dir)
    except provenance.ProvenanceError:
        return {}
    attempts = [a for a in (data or {}).get("attempts", []) if isinstance(a, dict)]
    made = [a for a in attempts if int(a.get("start_step", 0)) < step] or attempts
    return dict(made[-1].get("code") or {}) if made else {}


def metadata(policy, check: dict) -> dict[str, str]:
    """The model's metadata_props: what it is, where it comes from, how it was checked."""
    from cprl.version import __version__

    code = provenance_code(policy.run_dir, policy.step)
    return {
        "format": FORMAT_NAME, "format_version": str(FORMAT_VERSION),
        "algo": policy.algo, "env": policy.env_id,
        "env_kwargs": json.dumps(policy.env_kwargs, sort_keys=True),
        "seed": str(policy.seed), "step": str(policy.step),
        "obs_dim": str(policy.obs_dim), "act_dim": str(policy.act_dim),
        "action_low": json.dumps(policy.action_low.astype(float).tolist()),
        "action_high": json.dumps(policy.action_high.astype(float).tolist()),
        "input": "obs: float32 [batch, obs_dim]",
        "output": "action: float32 [batch, act_dim], in the env's action bounds",
        "policy": "deterministic: tanh of the actor's mean"
                  + (", on the encoder's mean" if "encoder" in policy.networks else "")
                  + ", mapped affinely onto [action_low, action_high]",
        "commit": str(code.get("git_commit") or ""),
        "commit_dirty": json.dumps(code.get("git_dirty")),
        "package_version": str(code.get("package_version") or ""),
        "cprl_version": __version__,
        "check_max_abs_diff": repr(check["max_abs_diff"]),
        "check_tolerance": repr(TOLERANCE),
        "check_observations": str(check["observations"]),
    }


# ----------------------------------------------------------------------------- export

@dataclass
class Exported:
    path: Path
    max_abs_diff: float
    observations: int
    source: str
    size_bytes: int


def _onnx_model(graph, example: np.ndarray):
    """torch.onnx.export (the dynamo exporter) of `graph`, quietly, as a ModelProto."""
    import torch

    batch = torch.export.Dim("batch", min=1)
    # The exporter reports its passes on stdout and its registry (torchvision ops it skips)
    # through logging; neither is about this graph.
    log = logging.getLogger("torch.onnx")
    level = log.level
    log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            program = torch.onnx.export(graph, (torch.from_numpy(example),), dynamo=True,
                                        input_names=["obs"], output_names=["action"],
                                        dynamic_shapes={"obs": {0: batch}}, verbose=False)
    finally:
        log.setLevel(level)
    return program.model_proto


def _make_folder(out: Path) -> None:
    """`out`'s folder, made if missing; `ExportError` (one line) when it cannot be."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        blocker = next((p for p in (out.parent, *out.parent.parents)
                        if p.exists() and not p.is_dir()), None)
        why = f"{blocker} is a file, not a folder" if blocker else err.strerror or str(err)
        raise ExportError(f"{out}: cannot make its folder ({why}); nothing written") from None


@contextlib.contextmanager
def _writing(out: Path):
    """An OSError while writing `out` (permissions, a full disk) as `ExportError`."""
    try:
        yield
    except OSError as err:
        raise ExportError(f"{out}: cannot write it ({err.strerror or one_line(err)}); "
                          "nothing written") from None


def export_onnx(policy, out: str | Path) -> Exported:
    """Export `policy` (a `cprl.Policy`) to the ONNX file `out`, checked (see the module
    docstring) before it is renamed into place. `ExportError` when the check fails."""
    require_export_packages()
    import onnx
    import onnxruntime

    out = Path(out)
    observations, source = check_observations(policy)
    expected = policy(observations).astype(np.float64)
    # Two example rows, so the exporter cannot take the batch axis for a constant 1.
    model = _onnx_model(acting_graph(policy), np.resize(observations, (2, policy.obs_dim)))
    model.doc_string = (f"cprl {policy.algo} policy on {policy.env_id} (step {policy.step}), "
                        "observation to action")
    _make_folder(out)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")

    def checked() -> float:  # the file's own bytes, through ONNX Runtime
        with _writing(out):
            onnx.save(model, tmp)
        session = onnxruntime.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
        gap = max_difference(session, observations, expected)
        if not gap <= TOLERANCE:
            raise ExportError(f"the ONNX graph's actions differ from policy(obs) by up to "
                              f"{gap:.3g} (> {TOLERANCE:g}) on {len(observations)} "
                              f"observations of {source}; {out} not written")
        return gap

    try:
        onnx.checker.check_model(model)
        gap = checked()
        # The metadata holds the check's result; the file with it is checked once more.
        onnx.helper.set_model_props(model, metadata(policy, {"max_abs_diff": gap,
                                                             "observations": len(observations)}))
        checked()
        with _writing(out):
            os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return Exported(out, gap, len(observations), source, out.stat().st_size)


# ----------------------------------------------------------------------------- the CLI

class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        raise ExportError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Export a trained run's policy (RUN_DIR/policy.pt) as "
                "one ONNX graph from observation to action, checked against the harness's "
                "own actions before it is written.",
                epilog="Run it with ONNX Runtime alone: python examples/run_onnx.py FILE.onnx")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR",
                   help="a run folder (one seed's) or a policy.pt")
    p.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="output file (default: policy.onnx beside the policy.pt)")
    p.add_argument("--format", choices=FORMATS, default="onnx", help="onnx (the only one)")
    return p


def run(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from cprl.api import load_policy
    from cprl.policy import PolicyError

    try:
        policy = load_policy(args.run_dir)
    except PolicyError as err:
        raise ExportError(str(err)) from None
    out: Path = args.out if args.out is not None else policy.path.with_name("policy.onnx")
    if out.is_dir():
        raise ExportError(f"--out {out}: is a folder")
    if out.suffix.lower() != ".onnx":
        raise ExportError(f"--out {out}: an ONNX file's name ends in .onnx")
    result = export_onnx(policy, out)
    print(f"{PROG}: checked on {result.observations} observations of {result.source}: "
          f"max |ONNX Runtime - policy(obs)| = {result.max_abs_diff:.3g} <= {TOLERANCE:g}")
    print(f"{PROG}: wrote {out} ({policy.algo} on {policy.env_id}, step {policy.step:,}: "
          f"{policy.obs_dim} observations -> {policy.act_dim} actions, "
          f"{result.size_bytes / 1e6:.2f} MB)")
    return 0


def main(argv: list[str] | None = None) -> int:
    return cli_main(PROG, run, argv, (ExportError,))


if __name__ == "__main__":
    sys.exit(main())
