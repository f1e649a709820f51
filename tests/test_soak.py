"""CI-sized runs of benchmarks/soak.py (the full runs: ``python benchmarks/soak.py sim --sim-minutes 60``,
``python benchmarks/soak.py live --live-seconds 600``; figures in the README)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SOAK = [sys.executable, str(REPO / "benchmarks" / "soak.py")]

pytestmark = pytest.mark.slow


def test_soak_sim_short():
    r = subprocess.run(SOAK + ["sim", "--sim-minutes", "1.5"], cwd=REPO, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert re.search(r"windows without a raise: 0$", r.stdout, re.M), r.stdout
    assert re.search(r"^  accounting frames = .*: yes$", r.stdout, re.M), r.stdout
    assert re.search(r"^  exception escaped: no$", r.stdout, re.M), r.stdout


def test_soak_live_short(tmp_path):
    r = subprocess.run(SOAK + ["live", "--live-seconds", "25", "--bench-every", "8", "--router-every", "14",
                               "--workdir", str(tmp_path)], cwd=REPO, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert re.search(r"nothing lost from the recording: yes; samples [1-9]", r.stdout), r.stdout
