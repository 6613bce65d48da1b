"""cprl-sweep on real Ray: a tiny sweep, resume after SIGKILL of the driver, an injected trial
fault retried from its checkpoint, the Optuna search (and its resume), and a two-node Ray
cluster on this machine. Everything binds to 127.0.0.1.

The sweeps run as subprocesses of the real command (`python -m cprl.sweep.cli`). Tests that
need no Ray of their own share one two-node cluster (`cluster` fixture, --address).
"""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

# Before anything imports Ray: loopback only, no usage stats.
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")

from cprl.sweep.check import check_sweep, expected_eval_steps  # noqa: E402

# One Ray at a time: under pytest-xdist these tests share one worker (pyproject's addopts).
pytestmark = pytest.mark.xdist_group("ray")

TINY = {"eval_every": 100, "eval_episodes": 1, "learning_starts": 100, "batch_size": 32,
        "hidden_size": 32, "log_every": 50, "checkpoint_every": 100}
ENV = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0",
       "PYTHONUNBUFFERED": "1"}


def write_sweep(tmp_path: Path, name: str, **fields) -> Path:
    data = {"name": name, "algos": ["sac"], "envs": ["Pendulum-v1"], "seeds": [0], "steps": 300,
            "config": dict(TINY), "resources": {"cpu": 1}, "storage": str(tmp_path / "results")}
    data.update(fields)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def sweep_cmd(path: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "cprl.sweep.cli", str(path), *args]


def run_sweep(path: Path, *args: str, env=None, timeout=300) -> subprocess.CompletedProcess:
    proc = subprocess.run(sweep_cmd(path, *args), cwd=path.parent, env={**ENV, **(env or {})},
                          capture_output=True, text=True, timeout=timeout)
    print(proc.stdout, proc.stderr)
    return proc


def eval_steps(run_dir: Path) -> list[int]:
    with open(run_dir / "eval.csv", newline="") as f:
        return [int(row["step"]) for row in csv.DictReader(f)]


def train_steps(run_dir: Path) -> list[int]:
    with open(run_dir / "train.csv", newline="") as f:
        return [int(row["step"]) for row in csv.DictReader(f)]


def record(trial_dir: Path) -> dict:
    return json.loads((trial_dir / "trial.json").read_text())


def assert_complete(sweep_dir: Path, n_trials: int) -> None:
    problems, trials, _ = check_sweep(sweep_dir)
    assert problems == [] and trials == n_trials, problems


def wait_for(predicate, timeout: float, what: str, proc=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        if proc is not None and proc.poll() is not None:
            out, err = proc.communicate()
            pytest.fail(f"the sweep ended (rc {proc.returncode}) before {what}:\n{out}\n{err}")
        time.sleep(0.1)
    pytest.fail(f"timed out waiting for {what}")


def kill_driver(proc: subprocess.Popen) -> None:
    """SIGKILL the driver's whole process group (it started Ray's own processes in it)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:  # it already ended (wait_for has reported why)
        pass
    proc.wait(timeout=30)


LOOPBACK = {"0100007F", "0000000000000000FFFF00000100007F", "00000000000000000000000001000000"}


def descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            children.setdefault(ppid, []).append(int(entry))
    out, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in out:
                out.add(child)
                todo.append(child)
    return out


def listening_addresses(pids: set[int]) -> list[tuple[str, int]]:
    """(hex local address, pid) of every TCP socket in LISTEN state owned by `pids`."""
    inodes: dict[str, int] = {}
    for pid in pids:
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
                if link.startswith("socket:["):
                    inodes[link[8:-1]] = pid
        except OSError:
            continue
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            cells = line.split()
            if cells[3] == "0A" and cells[9] in inodes:  # 0A: LISTEN
                out.append((cells[1].split(":")[0], inodes[cells[9]]))
    return out


@pytest.fixture(scope="module")
def cluster():
    """A real two-node Ray cluster on this machine: a head and one added node, 1 CPU each."""
    import ray._private.ray_constants as ray_constants
    from ray.cluster_utils import Cluster

    ray_constants.ENABLE_RAY_CLUSTER = False  # loopback only, even if Ray came in early
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    c.add_node(num_cpus=1)
    c.wait_for_nodes()
    try:
        yield c
    finally:
        c.shutdown()


def test_tiny_sweep_local_ray(tmp_path):
    """Two trials on a local Ray; rerunning a finished sweep starts nothing."""
    path = write_sweep(tmp_path, "tiny", seeds=[0, 1])
    proc = run_sweep(path)
    assert proc.returncode == 0, proc.stderr
    root = tmp_path / "results" / "tiny"
    for seed in (0, 1):
        run = root / f"sac_Pendulum-v1_s{seed}"
        assert {"config.json", "eval.csv", "train.csv", "trajectories.npz", "trial.json"} <= {
            p.name for p in run.iterdir()}
        assert (run / "checkpoint" / "state.pt").exists()
        assert eval_steps(run) == [100, 200, 300]
        config = json.loads((run / "config.json").read_text())
        assert config["seed"] == seed and config["threads"] == 1 and "sweep" not in config
        rec = record(run)
        assert rec["status"] == "finished" and rec["attempts"][0]["node_ip"] == "127.0.0.1"
        # The trial runs at the priority of the command that started it (Ray's default adds
        # 15 to its workers' niceness).
        assert rec["attempts"][0]["niceness"] == os.nice(0)
    assert (root / ".ray").is_dir() and (root / "sweep.yaml").exists()
    assert "2 trials: 2 finished" in proc.stdout
    assert "steps/s" in proc.stderr  # the live view
    assert_complete(root, 2)

    before = {p: p.stat().st_mtime_ns for p in root.rglob("eval.csv")}
    again = run_sweep(path)
    assert again.returncode == 0
    assert "nothing to run" in again.stderr and "Ray" not in again.stderr
    assert {p: p.stat().st_mtime_ns for p in root.rglob("eval.csv")} == before


def test_dry_run_shows_status_of_existing_trials(tmp_path, capsys):
    from cprl.sweep.cli import main

    path = write_sweep(tmp_path, "dry", seeds=[0, 1])
    run = tmp_path / "results" / "dry" / "sac_Pendulum-v1_s1"
    run.mkdir(parents=True)
    (run / "trial.json").write_text(json.dumps({"status": "finished"}))
    assert main([str(path), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "sac_Pendulum-v1_s0  0           pending" in out
    assert "sac_Pendulum-v1_s1  1           finished" in out
    assert sorted(p.name for p in run.iterdir()) == ["trial.json"]


def test_resume_after_sigkill_of_the_driver(tmp_path):
    """Kill -9 the driver mid-sweep; the same command finishes it: the finished trial is not
    rerun, the unfinished one continues from its checkpoint, no eval row lost or doubled."""
    steps = 2400
    config = {**TINY, "eval_every": 300, "checkpoint_every": 300, "log_every": 100}
    del config["learning_starts"]
    # learning_starts = steps: no updates at all, so that trial is quick; the other is slow.
    path = write_sweep(tmp_path, "kill", steps=steps, config=config,
                       grid={"learning_starts": [steps, 100]})
    root = tmp_path / "results" / "kill"
    fast = root / f"sac_Pendulum-v1_s0_learningstarts{steps}"
    slow = root / "sac_Pendulum-v1_s0_learningstarts100"
    proc = subprocess.Popen(sweep_cmd(path), cwd=tmp_path, env=ENV, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        def ready():
            fast_rec = (fast / "trial.json").exists() and record(fast)["status"] == "finished"
            return fast_rec and (slow / "checkpoint" / "state.pt").exists()

        wait_for(ready, 240, "one trial finished and the other checkpointed", proc)
        assert record(slow)["status"] == "running"
        # The driver's private local Ray listens on the loopback address only.
        sockets = listening_addresses(descendants(proc.pid) | {proc.pid})
        assert len(sockets) >= 3 and {addr for addr, _ in sockets} <= LOOPBACK, sockets
    finally:
        kill_driver(proc)
    partial = eval_steps(slow)
    assert partial and partial[-1] < steps

    done = run_sweep(path)
    assert done.returncode == 0, done.stderr
    assert "1 of 2 trials to run (1 finished earlier)" in done.stderr
    assert len(record(fast)["attempts"]) == 1  # not rerun
    attempts = record(slow)["attempts"]
    assert len(attempts) == 2
    assert attempts[1]["first_eval_step"] > 300  # continued from its checkpoint
    for run in (fast, slow):
        assert eval_steps(run) == expected_eval_steps(steps, 300)
        t = train_steps(run)
        assert t == sorted(set(t))
    assert_complete(root, 2)


def test_ctrl_c_then_resume(tmp_path, cluster):
    """Ctrl-C (SIGINT) ends the sweep gracefully with status 130; the same command resumes."""
    path = write_sweep(tmp_path, "ctrlc", steps=1500, config={**TINY, "checkpoint_every": 100})
    run = tmp_path / "results" / "ctrlc" / "sac_Pendulum-v1_s0"
    proc = subprocess.Popen(sweep_cmd(path, "--address", cluster.address), cwd=tmp_path,
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: (run / "checkpoint" / "state.pt").exists(), 240, "a checkpoint", proc)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted; run the same command again to resume" in err
    assert "Traceback" not in err
    partial = eval_steps(run)
    assert partial[-1] < 1500
    done = run_sweep(path, "--address", cluster.address)
    assert done.returncode == 0, done.stderr
    assert eval_steps(run) == expected_eval_steps(1500, 100)
    assert record(run)["attempts"][-1]["first_eval_step"] > 100
    assert_complete(tmp_path / "results" / "ctrlc", 1)


def test_injected_fault_is_retried_from_its_checkpoint(tmp_path, cluster):
    path = write_sweep(tmp_path, "fault", steps=600, max_failures=1,
                       config={**TINY, "eval_every": 200, "checkpoint_every": 200})
    proc = run_sweep(path, "--address", cluster.address,
                     env={"CPRL_SWEEP_FAULT_AFTER_STEP": "200"})
    assert proc.returncode == 0, proc.stderr
    run = tmp_path / "results" / "fault" / "sac_Pendulum-v1_s0"
    attempts = record(run)["attempts"]
    assert [a["outcome"] for a in attempts] == ["error", "finished"]
    assert "injected fault" in attempts[0]["error"]
    assert attempts[0]["first_eval_step"] == 200
    assert attempts[1]["first_eval_step"] == 400  # resumed at the step-200 checkpoint
    assert eval_steps(run) == [200, 400, 600]
    assert "retrying" in proc.stderr
    assert_complete(tmp_path / "results" / "fault", 1)

    # Without retries the fault fails the trial: exit status 1, the error named.
    path = write_sweep(tmp_path, "fault0", steps=400, max_failures=0,
                       config={**TINY, "eval_every": 200, "checkpoint_every": 200})
    proc = run_sweep(path, "--address", cluster.address,
                     env={"CPRL_SWEEP_FAULT_AFTER_STEP": "200"})
    assert proc.returncode == 1
    assert "injected fault" in proc.stderr
    run = tmp_path / "results" / "fault0" / "sac_Pendulum-v1_s0"
    assert record(run)["status"] == "error"
    # ... and running it again retries it from its checkpoint (the fault fires only once).
    proc = run_sweep(path, "--address", cluster.address,
                     env={"CPRL_SWEEP_FAULT_AFTER_STEP": "200"})
    assert proc.returncode == 0, proc.stderr
    assert eval_steps(run) == [200, 400]


def test_two_node_cluster(tmp_path, cluster):
    """Trials of one sweep land on both nodes of a real cluster, results complete."""
    path = write_sweep(tmp_path, "nodes", seeds=[0, 1], steps=300)
    proc = run_sweep(path, "--address", cluster.address)
    assert proc.returncode == 0, proc.stderr
    assert "2 node(s)" in proc.stderr
    root = tmp_path / "results" / "nodes"
    node_ids = {record(root / f"sac_Pendulum-v1_s{s}")["attempts"][-1]["node_id"]
                for s in (0, 1)}
    cluster_ids = {node.node_id for node in cluster.list_all_nodes()}
    assert len(node_ids) == 2 and node_ids <= cluster_ids
    assert_complete(root, 2)

    # Every server of both nodes (GCS, raylets, object managers, agents, workers) listens on
    # the loopback address only.
    sockets = listening_addresses(descendants(os.getpid()))
    assert len(sockets) >= 4
    assert {addr for addr, _ in sockets} <= LOOPBACK, sockets

    # --restart discards the results (trial folders and Ray state) and runs everything anew.
    (root / "sac_Pendulum-v1_s0" / "stale.txt").write_text("from the first run")
    again = run_sweep(path, "--address", cluster.address, "--restart")
    assert again.returncode == 0, again.stderr
    assert "--restart: removed" in again.stderr
    assert not (root / "sac_Pendulum-v1_s0" / "stale.txt").exists()
    assert all(len(record(root / f"sac_Pendulum-v1_s{s}")["attempts"]) == 1 for s in (0, 1))
    assert_complete(root, 2)


SEARCH = {"metric": "return_last", "mode": "max", "num_samples": 2,
          "space": {"tau": {"low": 0.001, "high": 0.02, "log": True},
                    "gamma": {"choices": [0.9, 0.99]}},
          "scheduler": "asha", "grace_period": 200}


def test_optuna_search_two_samples(tmp_path, cluster):
    path = write_sweep(tmp_path, "search", seeds=[0, 1], steps=400, search=SEARCH)
    proc = run_sweep(path, "--address", cluster.address)
    assert proc.returncode == 0, proc.stderr
    root = tmp_path / "results" / "search"
    groups = sorted((root / ".groups").iterdir())
    assert len(groups) == 2
    for group in groups:
        rec = record(group)
        assert rec["status"] in ("finished", "stopped")
        assert set(rec["grid"]) == {"tau", "gamma"} and 0.001 <= rec["grid"]["tau"] <= 0.02
        for run in rec["run_dirs"]:
            config = json.loads((root / run / "config.json").read_text())
            assert config["tau"] == rec["grid"]["tau"] and config["seeds"] == []
    assert list((root / ".ray" / "search").glob("searcher-state-*.pkl"))
    assert_complete(root, 2)


def test_optuna_search_survives_sigkill(tmp_path):
    """The study survives a SIGKILL of the driver: the restored search keeps its trials and
    samples only the rest; a finished trial is not trained again."""
    search = {**SEARCH, "num_samples": 3, "scheduler": None}
    search.pop("grace_period")
    path = write_sweep(tmp_path, "study", steps=300, search=search)
    root = tmp_path / "results" / "study"
    proc = subprocess.Popen(sweep_cmd(path, "--max-concurrent", "1"), cwd=tmp_path, env=ENV,
                            start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    first: dict = {}
    try:
        def one_finished():
            for trial_dir in root.glob("sac_*"):
                if (trial_dir / "trial.json").exists() and \
                        record(trial_dir)["status"] == "finished":
                    first["dir"] = trial_dir
                    return True
            return False

        wait_for(one_finished, 240, "a search trial finished", proc)
        time.sleep(4)  # past Ray's next experiment snapshot (every 2 s)
    finally:
        kill_driver(proc)
    first_eval = (first["dir"] / "eval.csv").read_bytes()

    done = run_sweep(path, "--max-concurrent", "1")
    assert done.returncode == 0, done.stderr
    assert "resuming the search" in done.stderr
    trials = sorted(p for p in root.glob("sac_*") if (p / "trial.json").exists())
    assert len(trials) == 3, trials  # the study's own trials, not 3 new ones on top
    assert first["dir"] in trials
    assert (first["dir"] / "eval.csv").read_bytes() == first_eval  # not trained again
    assert all(a["outcome"] in ("finished", "already_finished")
               for a in record(first["dir"])["attempts"])
    assert_complete(root, 3)
