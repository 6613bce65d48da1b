"""report.html opened from disk in a real headless Chromium: every figure decodes and every
table is there, and the gait animation (an animated WebP data URI) decodes. Install the
browser with `.ci/install_browser.sh` (Debian's `chromium`).

Skips only when chromium is missing and the CI variable is unset; under CI it must run.
The screenshots are kept as test-artifacts/report.png and report_gaits.png (gitignored).
"""

from __future__ import annotations

import base64
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import imageio.v3 as iio
import pytest
from conftest import write_rollout_run

from analysis import cli
from analysis.synthetic import write_run

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "test-artifacts"
TABLE_KINDS = ("table_d2_return", "table_d2_iqm", "table_d3_cot", "table_d5_bz2",
               "table_d5_bz2_actions")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def find_chromium() -> str | None:
    for candidate in ("/usr/bin/chromium", shutil.which("chromium"),
                      shutil.which("chromium-browser")):
        if candidate and Path(candidate).exists():
            return candidate
    return None


def _chromium() -> str:
    found = find_chromium()
    if found:
        return found
    if os.environ.get("CI"):
        pytest.fail("CI is set but chromium is missing: run .ci/install_browser.sh")
    pytest.skip("chromium not installed (run .ci/install_browser.sh); CI unset, so skipping")


def _run_browser(browser: str, *args: str) -> subprocess.CompletedProcess:
    with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
        return subprocess.run([browser, *FLAGS, f"--user-data-dir={profile}", *args],
                              capture_output=True, text=True, timeout=180)


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("browser_results")
    for algo in ("cprl", "sac"):
        for seed in (0, 1):
            write_run(root / "main" / f"{algo}_s{seed}", algo, "Walker2d-v5", seed, 6000)
    assert cli.main([str(root), "--strict", "--bootstrap-reps", "500"]) == 0
    return root / "report" / "report.html"


def test_report_html_in_headless_chromium(report):
    browser = _chromium()
    n_png = len(list((report.parent / "figures").glob("*.png")))
    assert n_png >= 5
    url = report.resolve().as_uri()
    dom = _run_browser(browser, "--virtual-time-budget=5000", "--dump-dom", url)
    assert dom.returncode == 0, dom.stderr[-2000:]
    html = dom.stdout
    assert "<html" in html, dom.stderr[-2000:]
    status = re.search(r'data-images-status="([^"]+)"', html)
    assert status, "the page's image check did not run"
    assert status.group(1) == "all-decoded"
    assert f'data-images-total="{n_png}"' in html and f'data-images-decoded="{n_png}"' in html
    assert html.count("<img") == n_png
    for kind in TABLE_KINDS:
        assert re.search(rf'<table class="result" data-table="{kind}"', html), kind
    for table_id in ("settings", "seeds-per-cell", "runs"):
        assert f'id="{table_id}"' in html
    assert f"{n_png} of {n_png} figures decoded" in html

    # negative control: the same page with one figure cut in half must read "broken"
    page = report.read_text()
    start = page.index("data:image/png;base64,") + len("data:image/png;base64,")
    end = page.index('"', start)
    cut = report.with_name("report_cut.html")
    cut.write_text(page[: start + (end - start) // 2] + page[end:])
    dom = _run_browser(browser, "--virtual-time-budget=5000", "--dump-dom", cut.as_uri())
    assert 'data-images-status="broken"' in dom.stdout, dom.stderr[-2000:]
    assert f'data-images-decoded="{n_png - 1}"' in dom.stdout
    cut.unlink()

    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "report.png"
    if shot.exists():
        shot.unlink()
    result = _run_browser(browser, "--virtual-time-budget=5000", f"--screenshot={shot}",
                          "--window-size=1400,3000", url)
    assert result.returncode == 0, result.stderr[-2000:]
    assert shot.is_file() and shot.stat().st_size > 10_000


def test_gait_animation_decodes_in_headless_chromium(tmp_path, needs_rendering):
    """Real rollouts (tests/conftest.py) give the report a gait animation: Chromium decodes
    it, and its frames are all there."""
    browser = _chromium()
    root = tmp_path / "results"
    write_rollout_run(root / "walk" / "cprl_s0", "Hopper-v5", "cprl", 0, amp=0.4, period=25)
    write_rollout_run(root / "walk" / "sac_s0", "Hopper-v5", "sac", 0, amp=0.6, period=15)
    assert cli.main([str(root), "--strict", "--bootstrap-reps", "200"]) == 0
    report = root / "report" / "report.html"
    page = report.read_text()
    tags = re.findall(r'<img class="gait-animation" data-frames="(\d+)"[^>]*'
                      r'src="data:image/webp;base64,([^"]+)"', page)
    assert len(tags) == 1
    frames = iio.imread(base64.b64decode(tags[0][1]), index=..., extension=".webp",
                        plugin="pillow")
    assert len(frames) == int(tags[0][0]) > 1
    dom = _run_browser(browser, "--virtual-time-budget=5000", "--dump-dom",
                       report.resolve().as_uri())
    assert dom.returncode == 0, dom.stderr[-2000:]
    html = dom.stdout
    assert 'data-animations-total="1"' in html and 'data-animations-decoded="1"' in html
    assert re.search(r'data-images-status="all-decoded"', html), dom.stderr[-2000:]
    n_img = page.count("<img")
    assert f'data-images-total="{n_img}"' in html and f'data-images-decoded="{n_img}"' in html
    ARTIFACTS.mkdir(exist_ok=True)
    shot = ARTIFACTS / "report_gaits.png"
    result = _run_browser(browser, "--virtual-time-budget=3000", f"--screenshot={shot}",
                          "--window-size=1400,1200", report.resolve().as_uri() + "#gaits")
    assert result.returncode == 0, result.stderr[-2000:]


def test_missing_browser_fails_under_ci_and_skips_otherwise(monkeypatch):
    monkeypatch.setattr(sys.modules[__name__], "find_chromium", lambda: None)
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI is set but chromium is missing"):
        _chromium()
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception, match="chromium not installed"):
        _chromium()
