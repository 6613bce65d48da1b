"""The default thread count shares the cores among live cprl runs (cprl/cores.py, issue 12)."""

import subprocess
import sys
import textwrap

import pytest
import torch

import cprl.cores as cores_mod
from cprl.config import make_config
from cprl.cores import CoreShare
from cprl.train import resolve_threads, train

pytestmark = pytest.mark.skipif(cores_mod.fcntl is None, reason="needs fcntl (POSIX)")

HOLDER = textwrap.dedent("""
    import sys, time
    from cprl.cores import CoreShare
    share = CoreShare(sys.argv[1])
    print("ready", flush=True)
    time.sleep(60)
""")


def start_holder(folder):
    """Another process that registers as a live run in `folder` and waits."""
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder)], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == "ready"
    return proc


@pytest.fixture
def four_cores(monkeypatch):
    monkeypatch.setattr(cores_mod, "affinity_cores", lambda: {0, 1, 2, 3})
    monkeypatch.setattr("cprl.train.affinity_cores", lambda: {0, 1, 2, 3})
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)


def test_runs_in_one_process_share_and_give_back(tmp_path, four_cores):
    def threads(share):
        return resolve_threads(0, share.live_runs())[0]

    a = CoreShare(tmp_path)
    assert (a.live_runs(), threads(a)) == (1, 4)  # alone: every core
    b = CoreShare(tmp_path)
    assert (a.live_runs(), b.live_runs()) == (2, 2)
    assert (threads(a), threads(b)) == (2, 2)
    c = CoreShare(tmp_path)
    assert threads(a) == 1  # 4 cores // 3 runs
    b.close()
    c.close()
    assert (a.live_runs(), threads(a)) == (1, 4)  # the others left: all cores again
    a.close()
    assert list(tmp_path.iterdir()) == []


def test_another_process_counts_while_alive_and_not_once_killed(tmp_path, four_cores):
    mine = CoreShare(tmp_path)
    holder = start_holder(tmp_path)
    try:
        assert mine.live_runs() == 2
        holder.kill()  # SIGKILL: it never removes its own entry
        holder.wait()
        assert len(list(tmp_path.glob("*.run"))) == 2  # its file is still there ...
        assert mine.live_runs() == 1  # ... but its lock died with it
        assert len(list(tmp_path.glob("*.run"))) == 1  # and the stale entry is cleared
    finally:
        holder.kill()
        mine.close()


def test_runs_on_other_cores_do_not_count(tmp_path, monkeypatch):
    monkeypatch.setattr(cores_mod, "affinity_cores", lambda: {0, 1})
    mine = CoreShare(tmp_path)
    monkeypatch.setattr(cores_mod, "affinity_cores", lambda: {2, 3})
    elsewhere = CoreShare(tmp_path)
    monkeypatch.setattr(cores_mod, "affinity_cores", lambda: {1, 2})
    overlapping = CoreShare(tmp_path)
    assert mine.live_runs() == 2  # itself and `overlapping`, not `elsewhere`
    assert elsewhere.live_runs() == 2
    assert overlapping.live_runs() == 3
    for s in (mine, elsewhere, overlapping):
        s.close()


def _threads_seen(tmp_path, monkeypatch, **overrides):
    """Train a short run with one other live run registered; threads seen at each eval."""
    monkeypatch.setattr(cores_mod, "run_dir", lambda: tmp_path / "register")
    monkeypatch.setattr("cprl.train.affinity_cores", lambda: {0, 1, 2, 3})
    monkeypatch.setattr(cores_mod, "affinity_cores", lambda: {0, 1, 2, 3})
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    other = CoreShare(tmp_path / "register")
    seen, entries = [], []

    def on_eval(rows):
        seen.append(torch.get_num_threads())
        entries.append(len(list((tmp_path / "register").glob("*.run"))))
        if len(seen) == 1:
            other.close()  # the other run ends: the next check gives this one every core

    before = torch.get_num_threads()
    try:
        # Ten updates only: the monkeypatched 4 cores are 4 threads on what may be a 2-core
        # machine, where each oversubscribed update costs ~0.2 s (125 s for 500 on an EPYC).
        cfg = make_config("sac", "InvertedPendulum-v5", seed=0, steps=600,
                          overrides={"learning_starts": 590, "batch_size": 32, "eval_every": 300,
                                     "eval_episodes": 1, "log_every": 100, "hidden_size": 16,
                                     "checkpoint_every": 600, **overrides})
        train(cfg, tmp_path / "run", on_eval=on_eval, progress=False)
    finally:
        other.close()
        torch.set_num_threads(before)
    return seen, entries, list((tmp_path / "register").glob("*.run"))


def test_default_threads_follow_the_live_runs(tmp_path, monkeypatch):
    seen, entries, left = _threads_seen(tmp_path, monkeypatch, threads=0)
    assert seen == [2, 4]  # half of 4 cores beside the other run, then all 4 once it ended
    assert entries == [2, 1]  # the run registered itself while it trained ...
    assert left == []  # ... and removed its entry when it finished


def test_explicit_threads_neither_register_nor_change(tmp_path, monkeypatch):
    seen, entries, _ = _threads_seen(tmp_path, monkeypatch, threads=3)
    assert seen == [3, 3]
    assert entries == [1, 0]  # only the other run's entry, never one of its own


def test_an_unwritable_register_counts_the_run_alone(tmp_path, four_cores):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the register folder should be")
    share = CoreShare(blocker / "register")  # mkdir fails: OSError
    assert share.path is None and share.live_runs() == 1
    assert resolve_threads(0, share.live_runs())[0] == 4
    share.close()
