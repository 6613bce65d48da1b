"""provenance.json (SPEC section 7, issue 18): what a real `train()` run records, resume and
restart, the dirty flag on a throwaway git repository, `check_provenance`, and an unreadable
file on resume."""

from __future__ import annotations

import datetime as _dt
import getpass
import json
import platform
import shutil
import socket
import subprocess
from importlib import metadata
from pathlib import Path

import pytest
import torch

import cprl
from cprl import provenance
from cprl.config import make_config
from cprl.sweep.check import check_provenance
from cprl.train import train

TINY = {"learning_starts": 100, "batch_size": 32, "eval_every": 100, "eval_episodes": 2,
        "log_every": 50, "checkpoint_every": 100, "hidden_size": 32, "threads": 1}
STEPS = 200
CODE_ROOT = Path(cprl.__file__).resolve().parent.parent  # where `cprl` is imported from


def _git(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["git", "-C", str(cwd), "-c", "user.name=t", "-c",
                           "user.email=t@example.invalid", "-c", "commit.gpgsign=false", *args],
                          capture_output=True, text=True, check=False)


def _checkout_top(root: Path) -> Path | None:
    out = _git(root, "rev-parse", "--show-toplevel")
    return Path(out.stdout.strip()).resolve() if out.returncode == 0 else None


def _read(run_dir: Path) -> dict:
    return json.loads((run_dir / provenance.FILE).read_text())


def _stopper(at_step: int):
    """should_stop for train(): True at env step `at_step` (it is asked once per step)."""
    calls = iter(range(1, 10**9))
    return lambda: next(calls) >= at_step


def _config():
    return make_config("sac", "InvertedPendulum-v5", 0, STEPS, TINY)


@pytest.fixture(scope="module")
def stopped_run(tmp_path_factory):
    """A run stopped at step 150, after its checkpoint at step 100 (copied by each user)."""
    out = tmp_path_factory.mktemp("stopped") / "run"
    result = train(_config(), out, progress=False, should_stop=_stopper(150))
    assert not result.finished
    return out


def _copy(run: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(run, tmp_path / "run"))


# ----- a fresh run -----

def test_fresh_run_records_one_attempt_with_commit_versions_and_no_names(tmp_path):
    out = tmp_path / "fresh"
    before = _dt.datetime.now(_dt.UTC).replace(microsecond=0)
    result = train(_config(), out, progress=False)
    assert result.finished
    text = (out / provenance.FILE).read_text()
    data = json.loads(text)
    assert data["schema"] == provenance.SCHEMA
    assert len(data["attempts"]) == 1
    entry = data["attempts"][0]
    assert set(provenance.ENTRY_KEYS) <= set(entry)
    assert entry["recorded"] == "at run time" and entry["start_step"] == 0
    assert entry["threads"] == torch.get_num_threads() == 1 and entry["device"] == "cpu"
    started = _dt.datetime.fromisoformat(entry["start_time"])
    assert before <= started <= _dt.datetime.now(_dt.UTC)
    # The code: this checkout's commit and dirty flag (tracked files only), else the package.
    if _checkout_top(CODE_ROOT) == CODE_ROOT:
        head = _git(CODE_ROOT, "rev-parse", "HEAD").stdout.strip()
        status = _git(CODE_ROOT, "status", "--porcelain", "--untracked-files=no").stdout
        assert entry["code"] == {"git_commit": head, "git_dirty": bool(status.strip())}
    else:
        assert entry["code"]["git_commit"] is None
        assert entry["code"]["package_version"] == metadata.version(provenance.PACKAGE)
    # The versions, as the installed distributions name them.
    assert entry["versions"]["python"] == platform.python_version()
    for name in provenance.PACKAGES:
        try:
            expected = metadata.version(name)
        except metadata.PackageNotFoundError:
            expected = None
        assert entry["versions"][name] == expected, name
    assert isinstance(entry["cpu_model"], str) and entry["cpu_model"]
    # No host, user or path names anywhere in the file.
    names = [str(tmp_path), str(out), str(Path.home()), str(CODE_ROOT)]
    host, user = socket.gethostname(), getpass.getuser()
    names += [n for n in (host, user) if len(n) >= 4 and n not in ("root", "user", "cpu")]
    for name in names:
        assert name not in text, name

    def strings(value):
        if isinstance(value, dict):
            for v in value.values():
                yield from strings(v)
        elif isinstance(value, list):
            for v in value:
                yield from strings(v)
        elif isinstance(value, str):
            yield value
    assert not [s for s in strings(data) if s.startswith(("/", "~")) or "\\" in s]
    assert check_provenance(out) == []


# ----- resume and restart -----

def test_resume_appends_an_attempt_that_starts_at_the_checkpoint_step(stopped_run, tmp_path):
    out = _copy(stopped_run, tmp_path)
    first = _read(out)["attempts"]
    assert len(first) == 1 and first[0]["start_step"] == 0
    checkpoint_step = torch.load(out / "checkpoint" / "state.pt", weights_only=True)["step"]
    assert checkpoint_step == 100
    assert train(_config(), out, progress=False).finished
    attempts = _read(out)["attempts"]
    assert len(attempts) == 2
    assert attempts[0] == first[0]  # the first attempt is kept as it was
    assert attempts[1]["start_step"] == checkpoint_step
    assert set(provenance.ENTRY_KEYS) <= set(attempts[1])
    assert attempts[1]["start_time"] >= attempts[0]["start_time"]
    assert check_provenance(out) == []


def test_restart_without_a_checkpoint_begins_the_file_anew(tmp_path):
    out = tmp_path / "early"
    train(_config(), out, progress=False, should_stop=_stopper(50))  # before any checkpoint
    assert not (out / "checkpoint" / "state.pt").exists()
    assert len(_read(out)["attempts"]) == 1
    assert train(_config(), out, progress=False).finished  # starts over from step 0
    attempts = _read(out)["attempts"]
    assert len(attempts) == 1 and attempts[0]["start_step"] == 0


def test_unreadable_file_on_resume_raises_and_is_left_alone(stopped_run, tmp_path):
    out = _copy(stopped_run, tmp_path)
    (out / provenance.FILE).write_text('{"schema": 1, "attempts": [')
    with pytest.raises(provenance.ProvenanceError, match="unreadable"):
        train(_config(), out, progress=False)
    assert (out / provenance.FILE).read_text() == '{"schema": 1, "attempts": ['
    (out / provenance.FILE).write_text('{"schema": 1}')  # valid JSON, no attempts list
    with pytest.raises(provenance.ProvenanceError, match="attempts"):
        train(_config(), out, progress=False)
    assert (out / provenance.FILE).read_text() == '{"schema": 1}'


def test_record_appends_and_a_fresh_record_starts_over(tmp_path):
    entry = provenance.attempt(2, "cpu", 0)
    provenance.record(tmp_path, entry, fresh=True)
    provenance.record(tmp_path, {**entry, "start_step": 300}, fresh=False)
    assert [a["start_step"] for a in _read(tmp_path)["attempts"]] == [0, 300]
    provenance.record(tmp_path, entry, fresh=True)
    assert [a["start_step"] for a in _read(tmp_path)["attempts"]] == [0]
    (tmp_path / provenance.FILE).write_text("not json")
    with pytest.raises(provenance.ProvenanceError):
        provenance.record(tmp_path, entry, fresh=False)
    assert (tmp_path / provenance.FILE).read_text() == "not json"


# ----- the code version -----

@pytest.fixture
def repo(tmp_path):
    root = tmp_path / "repo"
    root.mkdir()
    if _git(root, "init", "-q").returncode != 0:
        pytest.skip("git is not available")
    (root / "a.py").write_text("x = 1\n")
    assert _git(root, "add", "a.py").returncode == 0
    assert _git(root, "commit", "-q", "-m", "first").returncode == 0, "git commit failed"
    return root


def test_code_version_of_a_clean_checkout(repo):
    head = _git(repo, "rev-parse", "HEAD").stdout.strip()
    assert len(head) == 40
    assert provenance.code_version(repo) == {"git_commit": head, "git_dirty": False}


def test_an_untracked_file_alone_leaves_the_tree_clean(repo):
    (repo / "results.csv").write_text("step\n1\n")
    assert provenance.code_version(repo)["git_dirty"] is False


def test_a_modified_tracked_file_makes_the_tree_dirty(repo):
    head = _git(repo, "rev-parse", "HEAD").stdout.strip()
    (repo / "a.py").write_text("x = 2\n")
    assert provenance.code_version(repo) == {"git_commit": head, "git_dirty": True}
    assert _git(repo, "add", "a.py").returncode == 0  # staged, not committed: still dirty
    assert provenance.code_version(repo)["git_dirty"] is True
    assert _git(repo, "commit", "-q", "-m", "second").returncode == 0
    after = provenance.code_version(repo)
    assert after["git_dirty"] is False and after["git_commit"] != head


def test_outside_a_checkout_the_package_version(tmp_path, repo):
    plain = tmp_path / "plain"
    plain.mkdir()
    expected = metadata.version(provenance.PACKAGE)
    for folder in (plain, repo / "sub"):  # no repository; a folder inside one, not its top
        folder.mkdir(exist_ok=True)
        code = provenance.code_version(folder)
        assert code["git_commit"] is None and code["git_dirty"] is None
        assert code["package_version"] == expected


# ----- check_provenance -----

def test_check_provenance_reports_missing_unreadable_and_incomplete_files(tmp_path):
    path = tmp_path / provenance.FILE
    assert any("missing" in p for p in check_provenance(tmp_path))
    path.write_text("{broken")
    assert any("unreadable" in p for p in check_provenance(tmp_path))
    path.write_text(json.dumps({"schema": 1, "attempts": []}))
    assert any("no attempts" in p for p in check_provenance(tmp_path))
    entry = provenance.attempt(1, "cpu", 0)
    lacking = {k: v for k, v in entry.items() if k not in ("cpu_model", "threads")}
    lacking["versions"] = {k: v for k, v in entry["versions"].items() if k != "torch"}
    path.write_text(json.dumps({"schema": 1, "attempts": [entry, lacking]}))
    problems = check_provenance(tmp_path)
    assert len(problems) == 2
    assert "attempts[1]" in problems[0] and "cpu_model" in problems[0] \
        and "threads" in problems[0]
    assert "attempts[1]" in problems[1] and "torch" in problems[1]
    path.write_text(json.dumps({"schema": 1, "attempts": [
        {**entry, "code": {"git_commit": None, "git_dirty": None}}]}))
    assert any("no git commit or package version" in p for p in check_provenance(tmp_path))


def test_check_provenance_passes_a_good_file(tmp_path):
    provenance.record(tmp_path, provenance.attempt(1, "cpu", 0), fresh=True)
    provenance.record(tmp_path, provenance.attempt(1, "cpu", 500), fresh=False)
    assert check_provenance(tmp_path) == []


def test_cpu_model_names_the_family_model_and_simd_level(tmp_path, monkeypatch):
    """Two CPUs of one model name (a Zen 3 with AVX2, a Zen 4 with AVX-512: both "AMD EPYC")
    round float kernels differently; cpu_model tells them apart."""
    import torch

    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\ncpu family\t: 25\n"
                       "model\t\t: 17\nmodel name\t: AMD EPYC\n\nprocessor\t: 1\n"
                       "cpu family\t: 99\nmodel\t\t: 98\nmodel name\t: Other\n")
    real_path = provenance.Path
    monkeypatch.setattr(provenance, "Path", lambda p: cpuinfo if p == "/proc/cpuinfo"
                        else real_path(p))
    capability = torch.backends.cpu.get_cpu_capability()
    assert provenance.cpu_model() == f"AMD EPYC (family 25 model 17, torch {capability})"
