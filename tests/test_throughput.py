"""benchmarks/throughput.py: the worker's clock, the medians and ratios of the tables, and the
parent's input checks. No timing is asserted (the machines are shared): only what the
numbers are made of."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "throughput.py"
spec = importlib.util.spec_from_file_location("throughput", SCRIPT)
throughput = importlib.util.module_from_spec(spec)
spec.loader.exec_module(throughput)


def row(process_s, first=0.1, steady=100.0):
    return {"process_s": process_s, "first_update_s": first, "steady_updates_per_s": steady}


def test_speedups_are_peer_median_over_own_median():
    runs = {"sac": {"warm": [row(10.0), row(30.0), row(20.0)], "cold": []},
            "sb3_sac": {"warm": [row(50.0), row(40.0), row(45.0)], "cold": []},
            "sbx_sac": {"warm": [row(30.0, first=0.5), row(32.0, first=0.7), row(31.0, 0.6)],
                        "cold": [row(60.0, first=9.0), row(62.0, first=11.0),
                                 row(61.0, first=10.0)]}}
    table = throughput.summarize(runs)
    assert table["sac"]["process_s"] == 20.0
    assert table["sac"]["speedup"] == {"sb3_sac": 45.0 / 20.0, "sbx_sac": 31.0 / 20.0}
    assert table["sb3_sac"]["speedup"]["sb3_sac"] == 1.0
    assert table["sbx_sac"]["first_update_s"] == 0.6
    assert table["sbx_sac"]["cold_first_update_s"] == 10.0
    assert table["sbx_sac"]["cold_process_s"] == 61.0
    assert table["sac"]["cold_process_s"] is None  # eager: no cache, no cold row

    class Args:
        env, warmup, repeats = "Hopper-v5", 1000, 3
    text = throughput.markdown(table, 3000, Args)
    assert "| sac | 20.0 | 2.25× | 1.55× | 0.10 | 100.0 |" in text
    assert "| sbx_sac | 10.00 | 0.60 | 61.0 | 31.0 |" in text  # the compilation table
    assert "| sac | " not in text.split("Compilation")[1]


def test_the_floor_is_matmul_flops_at_the_best_gemm_rate_plus_the_env_steps():
    runs = {"sac": {"warm": [row(40.0)], "cold": [], "algo": "sac"},
            "lzsac": {"warm": [row(90.0)], "cold": [], "algo": "lzsac"},
            "sb3_sac": {"warm": [row(80.0)], "cold": [], "algo": "sac"}}
    table = throughput.summarize(runs)

    class Args:
        env, warmup, repeats, threads = "Hopper-v5", 1000, 1, 2
        gflops = {"sac": 0.5, "lzsac": None}
    # the faster GEMM rate (100 GFLOP/s) and the faster env step (0.1 ms) of the two
    rates = [{"gemm_gflops": 80.0, "env_step_ms": 0.1}, {"gemm_gflops": 100.0,
                                                         "env_step_ms": 0.2}]
    throughput.add_floors(table, Args, 10_000, rates, Args.gflops)
    floor = 9_000 * 0.5 / 100.0 + 10_000 * 0.1e-3  # 45 s of matmuls + 1 s of env steps
    assert table["sac"]["floor_s"] == pytest.approx(floor)
    assert table["sac"]["x_floor"] == pytest.approx(40.0 / floor)
    assert table["sb3_sac"]["x_floor"] == pytest.approx(80.0 / floor)  # sac's floor
    assert table["lzsac"]["x_floor"] is None  # no FLOP count: no floor
    text = throughput.markdown(table, 10_000, Args)
    assert f"| sac | 40.0 | 2.00× | 0.10 | 100.0 | {floor:.1f} | {40.0 / floor:.2f}× |" in text
    assert "| lzsac | 90.0 | 0.89× | 0.10 | 100.0 | – | – |" in text
    assert "at 100.0 GFLOP/s" in text
    # the floor ratio a run would have at a peer's time: sb3_sac's 80 s over sac's floor
    assert table["sac"]["x_floor_at_peer_time"] == {"sb3_sac": pytest.approx(80.0 / floor)}
    assert "lzsac" not in text.split("At sb3_sac's time")[1]  # no floor, not listed
    assert f"At sb3_sac's time (80.0 s) a run is {80.0 / floor:.2f}× the sac floor" in text


def test_the_clock_splits_the_first_update_from_the_later_ones():
    clock = throughput.UpdateClock()
    clock.before_first, clock.after_first, clock.end = 10.0, 12.5, 22.5
    result = clock.result(steps=1101, warmup=100)  # 1001 updates: the first, then 1000
    assert result == {"first_update_s": 2.5, "steady_updates_per_s": 100.0}


def test_our_worker_times_a_real_run():
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--worker", "ours", "--algo", "sac", "--env",
         "InvertedPendulum-v5", "--steps", "80", "--warmup", "40", "--threads", "1"],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["impl"] == "ours" and result["algo"] == "sac"
    assert result["first_update_s"] > 0 and result["steady_updates_per_s"] > 0


@pytest.mark.parametrize("argv, message", [
    (["--steps", "1001"], "--steps 1001: must exceed --warmup + 1 (1001)"),
    (["--set", "nonsense"], "--set: expected key=value"),
    (["--set", "no_such_key=1"], "no_such_key"),
])
def test_bad_arguments_are_named(argv, message, tmp_path):
    proc = subprocess.run([sys.executable, str(SCRIPT), *argv, "--json",
                           str(tmp_path / "t.json")], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode != 0
    assert message in proc.stderr
    assert not (tmp_path / "t.json").exists()


def test_paths_put_each_method_on_each_update_path_side_by_side():
    class Args:
        algos, peers, set = ["sac", "lzsac"], ["sb3"], {"hidden_size": "64"}
        paths = ["eager", "fused"]
    impls = throughput.implementations(Args)
    assert [name for *_, name in impls] == ["sac (eager)", "sac (fused)", "lzsac (eager)",
                                            "sb3_sac"]  # lzsac has no fused update
    assert impls[1][2] == {"hidden_size": "64", "fused_update": "true"}
    assert throughput.compiles("ours", "sac", impls[1][2], "Hopper-v5", 3000, 1000)
    assert not throughput.compiles("ours", "sac", impls[0][2], "Hopper-v5", 3000, 1000)
    assert throughput.compiles("sbx", "sac", {}, "Hopper-v5", 3000, 1000)
    # no --paths: the config's own default, auto, decides by the run's length
    assert not throughput.compiles("ours", "sac", {}, "Hopper-v5", 10_000, 1000)
    assert throughput.compiles("ours", "sac", {}, "Hopper-v5", 30_000, 1000)
    Args.paths = []
    assert [name for *_, name in throughput.implementations(Args)] == ["sac", "lzsac",
                                                                        "sb3_sac"]
