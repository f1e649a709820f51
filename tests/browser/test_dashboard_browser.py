"""Runs check_dashboard.py when Chromium is installed: the dashboard renders in a real browser,
after the demo's seal failure, and every panel has content (saturated pixels, not only axes)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


@pytest.mark.skipif(not any(shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")),
                    reason="chromium not installed")
def test_dashboard_renders_in_chromium(tmp_path):
    out = tmp_path / "dashboard.png"
    before = _web_viewers()
    # the demo's seal failure (C_t x20 at 60 s): the alarm log and the alarm markers have rows
    r = subprocess.run([sys.executable, str(HERE / "check_dashboard.py"), "--seconds", "75",
                        "--scenario", "seal-failure", "--out", str(out), "--timeout", "150"],
                       capture_output=True, text=True, timeout=400, cwd=HERE.parent.parent)
    left = _web_viewers() - before
    for pid in left:  # do not leave it burning a core for the rest of the run
        os.kill(pid, signal.SIGKILL)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    # every panel (trends, alarms, signals, 3-D views, loss bars, event log) has drawn pixels
    assert "every panel drawn" in r.stdout and "empty: none" in r.stdout, r.stdout[-3000:]
    assert out.stat().st_size > 50_000
    assert not left, "the rerun web viewer outlived the check"


def _web_viewers() -> set[int]:
    """Pids of running ``rerun --serve-web`` processes."""
    pids = set()
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and b"--serve-web" in (d / "cmdline").read_bytes().split(b"\0"):
                pids.add(int(d.name))
        except OSError:
            continue
    return pids
