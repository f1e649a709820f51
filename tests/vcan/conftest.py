"""Fixtures for tests that need a real SocketCAN ``vcan0``.

Every test here is skipped where ``/sys/class/net/vcan0`` is absent (this
project's dev hosts and CI have no CAN in their kernel);
``tests/test_socketcan_vm.py`` runs this directory inside the QEMU VM of
``tests/vm/`` instead. Mark tests ``@pytest.mark.vcan``.

Reusable pieces:

* ``vcan_channel`` -- the interface name (``vcan0``).
* ``vcan_bus`` -- an open python-can ``socketcan`` bus on it, shut down after.
* ``candump`` -- factory: ``dump = candump()`` starts ``candump -L vcan0`` as an
  independent peer and returns once its socket is registered;
  ``dump.stop()`` returns the frames it saw as ``can.Message`` (parsed by
  python-can's ``CanutilsLogReader``); ``dump.lines`` has the raw lines.
* ``wait_for_receivers(channel, more_than=n)`` -- wait until the kernel lists
  more than ``n`` receivers on ``channel`` (``receiver_count`` gives ``n``).

Note: python-can reports every frame received on vcan with ``is_rx=False``
(vcan echoes frames as if sent locally), so never filter on ``is_rx``.
Guest Python is ~25x slower under TCG: use generous timeouts, never timing
assertions.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

VCAN = os.environ.get("HYDROTWIN_VCAN", "vcan0")
RCVLIST = Path("/proc/net/can/rcvlist_all")
WAIT_S = 60.0  # generous: the VM runs without KVM
CANDUMP_RCVBUF = 16 << 20


def vcan_present(channel: str = VCAN) -> bool:
    """True where the SocketCAN interface exists."""
    return Path("/sys/class/net", channel).exists()


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Skip this directory's tests where there is no vcan interface."""
    if not vcan_present():
        pytest.skip(f"no SocketCAN {VCAN} here; tests/test_socketcan_vm.py runs these in a QEMU VM")


def receiver_count(channel: str = VCAN) -> int:
    """Receivers the kernel lists for ``channel`` in /proc/net/can/rcvlist_all.

    Counts receiver rows only: an idle device shows as ``(vcan0: no entry)``.
    """
    try:
        text = RCVLIST.read_text()
    except FileNotFoundError:
        return 0
    count = 0
    for line in text.splitlines():
        cols = line.split()
        # "   vcan0     000    00000000  <function>  <userdata>  <matches>  raw"
        if len(cols) >= 6 and cols[0] == channel and cols[-2].isdigit():
            count += 1
    return count


def wait_for_receivers_impl(channel: str = VCAN, more_than: int = 0, timeout_s: float = WAIT_S) -> int:
    """Block until ``channel`` has more than ``more_than`` receivers; return the count."""
    deadline = time.monotonic() + timeout_s
    while True:
        n = receiver_count(channel)
        if n > more_than:
            return n
        if time.monotonic() > deadline:
            raise TimeoutError(f"{channel}: still {n} receiver(s) after {timeout_s:.0f} s")
        time.sleep(0.05)


@dataclass
class Candump:
    """A running ``candump -L`` writing to a temporary log file."""

    channel: str
    proc: subprocess.Popen
    path: Path
    lines: list[str] = field(default_factory=list)

    def stop(self) -> list:
        """Stop candump (SIGINT, it flushes on exit) and return the frames it logged."""
        import can

        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=WAIT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.lines = [ln for ln in self.path.read_text().splitlines() if ln.strip()]
        return list(can.CanutilsLogReader(self.path))

    def wait_lines(self, n: int, timeout_s: float = WAIT_S) -> None:
        """Wait until candump has logged at least ``n`` lines (needs line-buffered output)."""
        deadline = time.monotonic() + timeout_s
        while sum(1 for ln in self.path.read_text().splitlines() if ln.strip()) < n:
            if time.monotonic() > deadline:
                raise TimeoutError(f"candump logged fewer than {n} lines in {timeout_s:.0f} s")
            time.sleep(0.05)


@pytest.fixture
def vcan_channel() -> str:
    return VCAN


@pytest.fixture
def wait_for_receivers():
    """The ``wait_for_receivers_impl(channel, more_than, timeout_s)`` helper."""
    return wait_for_receivers_impl


@pytest.fixture
def vcan_bus(vcan_channel: str) -> Iterator:
    """An open python-can SocketCAN bus on vcan0 (CAN FD enabled)."""
    import can

    bus = can.Bus(interface="socketcan", channel=vcan_channel, fd=True)
    try:
        yield bus
    finally:
        bus.shutdown()


@pytest.fixture
def candump(vcan_channel: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator:
    """Factory starting ``candump -L <channel> [extra args]`` and waiting until it listens."""
    exe = shutil.which("candump")
    if exe is None:
        pytest.skip("candump not found (apt-get install can-utils)")
    started: list[Candump] = []
    workdir = Path(tempfile.mkdtemp(dir=tmp_path_factory.getbasetemp(), prefix="candump-"))

    def start(*extra: str, channel: str = vcan_channel) -> Candump:
        path = workdir / f"candump-{len(started)}.log"
        before = receiver_count(channel)
        out = path.open("w")
        # stdbuf makes the log line-buffered so wait_lines() can follow it; -r gives its socket
        # a receive buffer (forced: root in the VM) that holds a whole test's frames, so that a
        # candump starved by a slow guest drops none (the default holds ~200 frames: 0.1 s of
        # a 1 kHz bench)
        cmd = [exe, "-L", "-r", str(CANDUMP_RCVBUF), *extra, channel]
        if shutil.which("stdbuf"):
            cmd = ["stdbuf", "-oL", *cmd]
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.PIPE)
        out.close()
        dump = Candump(channel, proc, path)
        started.append(dump)
        try:
            wait_for_receivers_impl(channel, more_than=before)
        except TimeoutError:
            err = proc.stderr.read().decode(errors="replace") if proc.poll() is not None else ""
            raise RuntimeError(f"candump did not start listening on {channel}: {err.strip()}") from None
        return dump

    yield start
    for dump in started:
        if dump.proc.poll() is None:
            dump.proc.kill()
            dump.proc.wait()
        if dump.proc.stderr:
            dump.proc.stderr.close()
