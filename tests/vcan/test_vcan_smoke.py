"""Smoke test of the SocketCAN path: python-can <-> vcan0 <-> can-utils.

can-utils (candump, cansend) are the independent peer: frames python-can
sends must show up in candump's log, and a frame cansend puts on the bus must
reach python-can.
"""

from __future__ import annotations

import shutil
import subprocess

import can
import pytest

pytestmark = pytest.mark.vcan

FRAMES = [
    can.Message(arbitration_id=0x123, data=bytes.fromhex("DEADBEEF"), is_extended_id=False),
    can.Message(arbitration_id=0x1ABCDEF0, data=bytes(range(8)), is_extended_id=True),
    can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
    can.Message(
        arbitration_id=0x456,
        data=bytes(range(64)),
        is_extended_id=False,
        is_fd=True,
        bitrate_switch=True,
    ),
]


def test_python_can_frames_seen_by_candump(vcan_bus, candump):
    dump = candump()
    for msg in FRAMES:
        vcan_bus.send(msg, timeout=5)
    dump.wait_lines(len(FRAMES))
    seen = dump.stop()

    assert len(seen) == len(FRAMES), dump.lines
    for sent, got in zip(FRAMES, seen):
        assert got.channel == "vcan0"
        assert got.arbitration_id == sent.arbitration_id
        assert got.is_extended_id == sent.is_extended_id
        assert bytes(got.data) == bytes(sent.data)
        assert got.is_fd == sent.is_fd
    # The raw candump -L text, independently of python-can's reader.
    assert dump.lines[0].split()[1:] == ["vcan0", "123#DEADBEEF"]
    assert dump.lines[1].split()[1:] == ["vcan0", "1ABCDEF0#0001020304050607"]
    assert dump.lines[2].split()[1:] == ["vcan0", "7FF#"]
    fd_frame = dump.lines[3].split()[2]  # 456##<flags><data>
    assert fd_frame.startswith("456##")
    assert int(fd_frame[5], 16) & 0x1, "BRS flag missing"
    assert fd_frame[6:] == bytes(range(64)).hex().upper()


def test_cansend_frame_received_by_python_can(vcan_bus):
    cansend = shutil.which("cansend")
    if cansend is None:
        pytest.skip("cansend not found (apt-get install can-utils)")
    subprocess.run([cansend, "vcan0", "123#DEADBEEF"], check=True, timeout=60)
    msg = vcan_bus.recv(timeout=60)
    assert msg is not None, "no frame from cansend"
    # Never filter on msg.is_rx: python-can marks vcan frames as not received.
    assert msg.arbitration_id == 0x123
    assert not msg.is_extended_id
    assert not msg.is_fd
    assert bytes(msg.data) == bytes.fromhex("DEADBEEF")
    assert msg.channel == "vcan0"
