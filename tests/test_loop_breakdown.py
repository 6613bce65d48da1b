"""benchmarks/loop_breakdown.py: its timers wrap the loop's phases without changing the run,
and every call of each phase is counted once. No timing is asserted (shared machines)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "loop_breakdown.py"


def test_each_phase_is_counted_once_per_call_and_the_parts_fit_in_the_whole(tmp_path):
    out = subprocess.run([sys.executable, str(SCRIPT), "--algo", "sac", "--steps", "1040",
                          "--warmup", "1000", "--threads", "1", "--set", "fused_update=false"],
                         capture_output=True, text=True, check=True, cwd=tmp_path)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    calls = r["phase_calls"]
    assert calls["_choose_actions"] == calls["_step_envs"] == 1040  # every env step
    assert calls["_sample_batch"] == 40  # one batch per update, after the 1,000 random steps
    assert calls["update"] == 39  # the first update is timed apart (it compiles, if fused)
    assert calls["_evaluate_and_save"] == 1 and calls["_save_checkpoint"] == 1  # the last step
    assert r["fused"] is False and r["threads"] == 1
    parts = sum(r["phase_s"].values()) + r["first_update_s"]
    assert 0 < parts <= r["train_s"] <= r["process_s"]
    assert r["setup_and_other_s"] >= 0
