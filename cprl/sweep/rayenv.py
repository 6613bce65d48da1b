"""Environment for a lean, quiet Ray. Ray reads some of it when it is imported, so this module
imports nothing of Ray and `quiet_ray_env()` runs before anything imports it."""

from __future__ import annotations

import os


def quiet_ray_env(local: bool) -> None:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage stats sent anywhere
    os.environ["TUNE_DISABLE_AUTO_CALLBACK_LOGGERS"] = "1"  # no json/csv/tensorboard loggers
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # with verbose=0 Tune then prints nothing
    # How often Tune snapshots its experiment (trial states, the searcher's study); a search
    # resumes from the last snapshot (see runner.py).
    os.environ.setdefault("TUNE_GLOBAL_CHECKPOINT_S", "2")
    os.environ.setdefault("TUNE_WARN_EXCESSIVE_EXPERIMENT_CHECKPOINT_SYNC_THRESHOLD_S", "0")
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    # The raylet adds 15 to its workers' niceness by default, so a trial starves beside any
    # ordinary process (a test, another run): seen on 2 cores, a trial got about 22% of a core
    # beside one nice-0 process. Trials are the work: run them at the driver's own priority.
    os.environ.setdefault("RAY_worker_niceness", "0")
    if local:
        # A laptop sweep talks to itself only: every Ray server binds to 127.0.0.1 and Ray does
        # not look for an outward address (on Linux this is Ray's "no cluster" switch).
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
