"""Runs check_dashboard.py when Chromium is installed: the dashboard renders in a real browser."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


@pytest.mark.skipif(not any(shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")),
                    reason="chromium not installed")
def test_dashboard_renders_in_chromium(tmp_path):
    out = tmp_path / "dashboard.png"
    r = subprocess.run([sys.executable, str(HERE / "check_dashboard.py"), "--seconds", "30",
                        "--out", str(out), "--timeout", "150"],
                       capture_output=True, text=True, timeout=400, cwd=HERE.parent.parent)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert out.stat().st_size > 50_000
