"""report.html opened from disk in a real headless Chromium: every figure decodes and every
table is there. Install the browser with `.ci/install_browser.sh` (Debian's `chromium`).

Skips only when chromium is missing and the CI variable is unset; under CI it must run.
The screenshot is kept as test-artifacts/report.png (gitignored).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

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


def test_missing_browser_fails_under_ci_and_skips_otherwise(monkeypatch):
    monkeypatch.setattr(sys.modules[__name__], "find_chromium", lambda: None)
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI is set but chromium is missing"):
        _chromium()
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception, match="chromium not installed"):
        _chromium()
