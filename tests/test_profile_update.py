"""benchmarks/profile_update.py: its matmul-by-shape table accounts for exactly the matmuls
the update makes. No timing is asserted (shared machines)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import profile_update  # noqa: E402


def test_the_shape_table_holds_every_matmul_of_the_update_and_its_flops(tmp_path):
    out = tmp_path / "profile.json"
    assert profile_update.main(["--algos", "sac", "--paths", "eager", "--threads", "1",
                                "--warmup", "1", "--updates", "3", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    (row,) = result["results"]
    shapes = row["matmul_shapes"]
    # The profiler's matmuls, by shape, against the dispatch hook's record of one update:
    # the same number of calls and the same FLOPs (2 * members * M * K * N per call).
    assert sum(r["calls_per_update"] for r in shapes) == row["matmuls"]
    flop = 0.0
    for r in shapes:
        members, m, k, n = map(int, r["shape"].split("x"))
        flop += 2.0 * members * m * k * n * r["calls_per_update"]
    assert flop / 1e9 == pytest.approx(row["gflop"], rel=1e-12)
    # SAC's critic: 2 twins x 256 rows x (11 + 3) inputs -> 256 hidden units, one of its shapes
    assert any(r["shape"] == "2x256x14x256" for r in shapes)
    assert all(r["gflop_per_s"] > 0 for r in shapes) and result["gemm_256_gflop_per_s"] > 0
