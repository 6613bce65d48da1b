"""`cprl-export` (cprl/export.py): one ONNX graph from observation to action for every method
with a policy.pt, equal to `policy(obs)` within 1e-5 under ONNX Runtime, with a dynamic batch
axis and metadata; checked before it is written (a failed check leaves nothing); bad input
in one line; examples/run_onnx.py drives the env with torch made unimportable."""

from __future__ import annotations

import contextlib
import io
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime
import pytest
from conftest import POLICY_ALGOS

import cprl
from cprl import export

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.xdist_group("policy_runs")  # one worker builds policy_runs

CHECKED = re.compile(r"checked on (\d+) observations of (.+): max \|ONNX Runtime - "
                     r"policy\(obs\)\| = (\S+) <= 1e-05")


def states(run: Path) -> np.ndarray:
    with np.load(run / "trajectories.npz", allow_pickle=False) as data:
        return np.concatenate([data[k] for k in data.files if k.endswith("_states")])


def run_export(capsys, *args) -> tuple[int, str, str]:
    code = export.main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def exported(policy_runs, tmp_path_factory) -> dict[str, tuple[Path, str]]:
    """Every method's run exported by `cprl-export RUN --out FILE`: (FILE, its stdout)."""
    root = tmp_path_factory.mktemp("onnx")
    out = {}
    for algo in POLICY_ALGOS:
        stdout = io.StringIO()
        with contextlib.redirect_stdout(stdout):
            code = export.main([str(policy_runs[algo]), "--out", str(root / f"{algo}.onnx"),
                                "--format", "onnx"])
        assert code == 0, algo
        out[algo] = root / f"{algo}.onnx", stdout.getvalue()
    return out


@pytest.mark.parametrize("algo", POLICY_ALGOS)
def test_every_method_exports_to_onnx_equal_to_policy(policy_runs, exported, algo):
    run, (out, stdout) = policy_runs[algo], exported[algo]
    found = CHECKED.search(stdout)
    assert found and found[2] == f"the 2 stored evaluation episode(s) of {run}/trajectories.npz"
    assert float(found[3]) <= 1e-5 and f"wrote {out} ({algo} on Hopper-v5, step 200" in stdout

    policy = cprl.load_policy(run)
    obs = states(run)
    assert int(found[1]) == len(obs)
    session = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    (inp,), (outp,) = session.get_inputs(), session.get_outputs()
    assert (inp.name, outp.name) == ("obs", "action")
    assert inp.shape[1] == 11 and isinstance(inp.shape[0], str)  # a dynamic batch axis
    for batch in (obs, obs[:1], obs[:5]):
        got = session.run(None, {"obs": batch})[0]
        assert got.dtype == np.float32 and got.shape == (len(batch), 3)
        assert np.abs(got.astype(np.float64) - policy(batch)).max() <= 1e-5
    meta = {p.key: p.value for p in onnx.load(out).metadata_props}
    code = json.loads((run / "provenance.json").read_text())["attempts"][-1]["code"]
    assert {key: meta[key] for key in ("algo", "env", "env_kwargs", "seed", "step", "obs_dim",
                                       "act_dim")} == {
        "algo": algo, "env": "Hopper-v5", "env_kwargs": "{}", "seed": "1", "step": "200",
        "obs_dim": "11", "act_dim": "3"}
    assert json.loads(meta["action_low"]) == [-1.0] * 3
    assert json.loads(meta["action_high"]) == [1.0] * 3
    assert meta["commit"] == (code.get("git_commit") or "")
    assert f"{float(meta['check_max_abs_diff']):.3g}" == found[3]
    print(f"{algo}: max |ONNX Runtime - policy(obs)| = {meta['check_max_abs_diff']}")


def other_graph(path: Path):
    """An `export._onnx_model` stand-in that returns the graph of `path` (no exporter run)."""
    return lambda graph, example: onnx.load(path)


def test_a_lone_policy_file_is_checked_on_a_fresh_episode(policy_runs, exported, tmp_path,
                                                          capsys, monkeypatch):
    """Without stored episodes (a policy.pt alone), the check runs one fresh episode; the
    file goes beside the policy.pt by default."""
    lone = tmp_path / "lone"
    lone.mkdir()
    shutil.copy(policy_runs["non_cp"] / "policy.pt", lone)
    monkeypatch.setattr(export, "_onnx_model", other_graph(exported["non_cp"][0]))
    code, stdout, stderr = run_export(capsys, lone / "policy.pt")
    assert code == 0, stderr
    assert "one fresh episode of Hopper-v5 (no stored episodes)" in stdout
    assert f"wrote {lone / 'policy.onnx'}" in stdout
    assert sorted(p.name for p in lone.iterdir()) == ["policy.onnx", "policy.pt"]
    meta = {p.key: p.value for p in onnx.load(lone / "policy.onnx").metadata_props}
    assert meta["commit"] == "" and meta["algo"] == "non_cp"  # no provenance.json here


def test_a_failed_check_writes_nothing(policy_runs, exported, tmp_path, capsys, monkeypatch):
    """A graph whose actions are not the policy's (rpc's graph for the sac policy)."""
    monkeypatch.setattr(export, "_onnx_model", other_graph(exported["rpc"][0]))
    out = tmp_path / "x.onnx"
    code, stdout, stderr = run_export(capsys, policy_runs["sac"], "--out", out)
    assert code == 2 and stdout == ""
    assert re.search(r"differ from policy\(obs\) by up to \S+ \(> 1e-05\) on \d+ "
                     r"observations of the 2 stored evaluation episode", stderr), stderr
    assert "not written" in stderr and len(stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_without_the_export_extra_it_says_which_to_install(policy_runs, tmp_path, capsys,
                                                           monkeypatch):
    monkeypatch.setitem(sys.modules, "onnxscript", None)  # import onnxscript: ImportError
    code, _, stderr = run_export(capsys, policy_runs["sac"], "--out", tmp_path / "x.onnx")
    assert code == 2
    assert "needs onnxscript: install the export extra, pip install" in stderr
    assert '".[export]"' in stderr and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args, words", [
    (["{tmp}/nowhere"], "no such file or folder"),
    (["{sac}", "--out", "{tmp}/x.onnnx"], "an ONNX file's name ends in .onnx"),
    (["{sac}", "--out", "{tmp}"], "is a folder"),
    (["{sac}", "--format", "tflite"], "invalid choice: 'tflite'"),
    (["{tmp}/damaged.pt"], "unreadable, damaged or not a policy file"),
    (["{sac}", "--out", "{tmp}/damaged.pt/x.onnx"], "damaged.pt is a file, not a folder"),
])
def test_bad_input_gets_one_line_and_writes_nothing(policy_runs, tmp_path, capsys, args,
                                                    words):
    (tmp_path / "damaged.pt").write_bytes(b"garbage")
    args = [a.format(tmp=tmp_path, sac=policy_runs["sac"]) for a in args]
    code, stdout, stderr = run_export(capsys, *args)
    assert code == 2 and stdout == "" and words in stderr
    assert len(stderr.strip().splitlines()) == 1 and stderr.startswith("cprl-export: error: ")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["damaged.pt"]
    assert not (policy_runs["sac"] / "policy.onnx").exists()


# Runs examples/run_onnx.py with every import of torch failing.
NO_TORCH = """
import runpy, sys
class NoTorch:
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ImportError("torch is not installed here")
sys.meta_path.insert(0, NoTorch())
sys.argv = sys.argv[1:]
try:
    runpy.run_path(sys.argv[0], run_name="__main__")
finally:
    assert "torch" not in sys.modules
"""


def test_run_onnx_example_drives_the_env_without_torch(policy_runs, exported):
    run, onnx_file = policy_runs["cprl"], exported["cprl"][0]
    with np.load(run / "trajectories.npz") as data:
        seed, energy = int(data["seeds"][0]), float(data["energy"][0])
        ret = float(np.sum(data["ep0_rewards"]))
    result = subprocess.run([sys.executable, "-c", NO_TORCH, "examples/run_onnx.py",
                             str(onnx_file), "--seed", str(seed)], cwd=REPO,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "cprl policy (step 200) on Hopper-v5" in result.stdout
    found = re.search(rf"episode 0 \(reset seed {seed}\): return (\S+), energy (\S+) J",
                      result.stdout)
    assert found, result.stdout
    # ONNX Runtime's actions differ from torch's in the last bits only: the same episode.
    assert float(found[1]) == pytest.approx(ret, abs=2e-3)
    assert float(found[2]) == pytest.approx(energy, abs=2e-3)
