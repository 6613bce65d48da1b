"""benchmarks/gemm_libraries.py: both libraries timed on every shape, on the same product."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import gemm_libraries  # noqa: E402


def test_every_shape_is_timed_in_both_libraries_with_consistent_rates():
    rows = gemm_libraries.measure(threads=1, loops=3)
    assert [r["shape"] for r in rows] == [f"{m}x{k}x{n}" for m, k, n in gemm_libraries.SHAPES]
    for r, (m, k, n) in zip(rows, gemm_libraries.SHAPES, strict=True):
        assert r["threads"] == 1 and r["torch_us"] > 0 and r["numpy_us"] > 0
        gflop = 2 * m * k * n / 1e9
        assert abs(r["torch_gflops"] - gflop / (r["torch_us"] * 1e-6)) < 1e-6 * r["torch_gflops"]
        assert abs(r["numpy_gflops"] - gflop / (r["numpy_us"] * 1e-6)) < 1e-6 * r["numpy_gflops"]


def test_a_wrong_product_is_caught(monkeypatch):
    import numpy as np

    real = np.matmul
    monkeypatch.setattr(np, "matmul", lambda a, b, out: real(a, b, out=out).__iadd__(1.0))
    try:
        gemm_libraries.measure(threads=1, loops=1)
    except RuntimeError as e:
        assert "disagree on 256x256x256" in str(e)
    else:
        raise AssertionError("a product that differs was not caught")


def test_a_thread_count_below_one_is_refused_by_name(capsys, tmp_path):
    out = tmp_path / "g.json"
    try:
        gemm_libraries.main(["--threads", "0", "--json", str(out)])
    except SystemExit as e:
        assert e.code == 2
    else:
        raise AssertionError("--threads 0 was accepted")
    assert "--threads: every count must be at least 1, got 0" in capsys.readouterr().err
    assert not out.exists()
