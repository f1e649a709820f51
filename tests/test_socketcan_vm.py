"""Run the SocketCAN tests (tests/vcan, marker ``vcan``) inside the QEMU VM.

This host's kernel has no CAN, so ``tests/vm/run.sh`` boots one VM (TCG, the
host's / read-only under a RAM overlay, a real ``vcan0``) for the whole
directory and runs pytest there with this interpreter.

Runs when vcan0 is absent here and either the VM artifacts are built
(``tests/vm/build.sh``) or ``HYDROTWIN_VM=1`` (then builds them if needed).
``HYDROTWIN_VM=0`` skips it. Missing qemu or artifacts skip it, unless
``CI`` is set and ``HYDROTWIN_VM_REQUIRED=1``, where they fail it.

The guest pytest runs without its cache plugin (the root is read-only
underneath) and without the hypothesis plugin (its import alone costs ~10 s
under TCG; hypothesis itself still works in a test that imports it).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VM_DIR = REPO / "tests" / "vm"
CACHE = Path(os.environ.get("HYDROTWIN_VM_CACHE", REPO / ".cache" / "vm"))
# a watchdog on a hung VM, not a speed check: the whole directory takes 200-400 s under TCG
# beside the rest of the suite, and more on a slow spell of a shared host
VM_TIMEOUT_S = int(os.environ.get("HYDROTWIN_VM_TIMEOUT", "900"))

pytestmark = pytest.mark.slow


def _unavailable(reason: str) -> None:
    """Skip, or fail where CI demands the VM."""
    if os.environ.get("CI") and os.environ.get("HYDROTWIN_VM_REQUIRED") == "1":
        pytest.fail(f"VM required (CI, HYDROTWIN_VM_REQUIRED=1) but {reason}")
    pytest.skip(reason)


def _artifacts_built() -> bool:
    return (CACHE / "vmlinux").is_file() and (CACHE / "initramfs.cpio").is_file()


def test_vcan_suite_in_vm(tmp_path: Path) -> None:
    want = os.environ.get("HYDROTWIN_VM", "")
    if want == "0":
        pytest.skip("HYDROTWIN_VM=0")
    if Path("/sys/class/net/vcan0").exists():
        pytest.skip("vcan0 exists here: tests/vcan run directly, no VM needed")
    if shutil.which("qemu-system-x86_64") is None:
        _unavailable("qemu-system-x86_64 not found (bash .ci/vm-setup.sh installs it)")
    if not _artifacts_built():
        if want != "1":
            _unavailable(f"VM artifacts not built in {CACHE} (run tests/vm/build.sh, or set HYDROTWIN_VM=1)")
        build = subprocess.run(["bash", str(VM_DIR / "build.sh")], capture_output=True, text=True, timeout=900)
        if build.returncode != 0:
            pytest.fail(f"tests/vm/build.sh failed: {build.stderr.strip()}")

    log = tmp_path / "console.log"
    cmd = [
        "bash", str(VM_DIR / "run.sh"), "--quiet", "--log", str(log), "--timeout", str(VM_TIMEOUT_S), "--",
        sys.executable, "-m", "pytest", "-o", "addopts=", "-q", "-m", "vcan", "tests/vcan",
        "-p", "no:cacheprovider", "-p", "no:hypothesispytest", "-rfEs",
    ]  # fmt: skip  (addopts reset: pyproject adds -q, and -qq would hide the "N passed" line)
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=VM_TIMEOUT_S + 60)
    console = log.read_text(errors="replace").replace("\r", "") if log.exists() else ""
    print(console)  # shown by pytest on failure
    assert proc.returncode == 0, (
        f"VM pytest exited {proc.returncode}; {proc.stderr.strip()}\n--- guest console ---\n{console[-20000:]}"
    )
    # The guest must really have run the tests with its vcan0, not skipped them.
    assert " passed" in console, console[-5000:]
    assert "no SocketCAN" not in console, console[-5000:]
