"""CAN buses from addresses; udp_multicast pinned to loopback; play/record end to end; kill -9."""

from __future__ import annotations

import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from hydrotwin.adapters.can.assembler import SampleAssembler
from hydrotwin.adapters.can.bus import LoopbackUdpMulticastBus, open_bus
from hydrotwin.adapters.can.codec import encode
from hydrotwin.adapters.can.recordings import CanRecordingWriter, read_recording
from hydrotwin.adapters.cli.main import main
from hydrotwin.adapters.cli.commands.record_cmd import record
from hydrotwin.adapters.runtime.live_sources import CanLiveSource
from hydrotwin.adapters.errors import UserError
from hydrotwin.twin.sample import Sample

HYDROTWIN = [sys.executable, "-m", "hydrotwin"]


def _group(i: int) -> str:
    return f"239.74.{163 + (os.getpid() % 50)}.{i}"  # distinct groups per test run and test


@pytest.mark.parametrize("addr", ["can:nosuch:x", "can:socketcan:definitely_not_there0",
                                  "can:udp_multicast:10.1.2.3", "can:udp_multicast:ff02::1",
                                  "zenoh:a/b", "can:virtual"])
def test_bad_addresses_are_one_line_user_errors(addr):
    with pytest.raises(UserError) as e:
        open_bus(addr)
    assert "\n" not in str(e.value)


def test_udp_multicast_socket_pinned_to_loopback():
    group = _group(1)
    bus = open_bus(f"can:udp_multicast:{group}")
    try:
        assert isinstance(bus, LoopbackUdpMulticastBus)
        s = bus.socket
        assert socket.inet_ntoa(s.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, 4)) == "127.0.0.1"
        assert s.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0
        assert s.getsockname()[0] == group
        # the kernel's membership list: the group is joined on lo only
        hexgroup = "%08X" % struct.unpack("<I", socket.inet_aton(group))[0]
        dev, joined_on = None, []
        for line in Path("/proc/net/igmp").read_text().splitlines()[1:]:
            if not line.startswith("\t"):
                dev = line.split()[1]
            elif line.split()[0] == hexgroup:
                joined_on.append(dev)
        assert joined_on == ["lo"]
    finally:
        bus.shutdown()


def test_virtual_bus_between_threads():
    tx, rx = open_bus("can:virtual:t1"), open_bus("can:virtual:t1")
    got = []

    def receive():
        asm = SampleAssembler(3)
        while len(got) < 100:
            m = rx.recv(2.0)
            if m is None:
                break
            got.extend(asm.feed(m))
    th = threading.Thread(target=receive)
    th.start()
    try:
        for i in range(100):
            for m in encode(Sample(t_s=0, seq=i, p_pump_pa=1e6 + i * 1e3), 3):
                tx.send(m)
        th.join(10)
    finally:
        tx.shutdown()
        rx.shutdown()
    assert [s.seq for s in got] == [i % 256 for i in range(100)]
    assert all(abs(s.p_pump_pa - (1e6 + s.seq * 1e3)) < 500 for s in got)


SENDER = r"""
import sys, can
from hydrotwin.adapters.can.bus import open_bus
bus = open_bus(sys.argv[1])
n = int(sys.argv[2])
import time
time.sleep(float(sys.argv[3]))
for i in range(n):
    bus.send(can.Message(arbitration_id=0x181, data=i.to_bytes(8, "little"), is_extended_id=False))
    if i % 50 == 0:
        time.sleep(0.001)
bus.shutdown()
"""


def test_udp_multicast_between_processes():
    addr = f"can:udp_multicast:{_group(2)}"
    rx = open_bus(addr)
    try:
        p = subprocess.Popen([sys.executable, "-c", SENDER, addr, "500", "0.3"], cwd=Path(__file__).parents[1])
        got = []
        end = time.monotonic() + 20
        while len(got) < 500 and time.monotonic() < end:
            m = rx.recv(0.5)
            if m is not None:
                got.append(int.from_bytes(m.data, "little"))
        p.wait(20)
    finally:
        rx.shutdown()
    assert p.returncode == 0
    assert got == list(range(500))


def test_play_to_virtual_and_record(tmp_path):
    src = tmp_path / "in.log"
    t0 = 1000.0
    msgs = []
    for i in range(300):
        for m in encode(Sample(t_s=t0 + i * 1e-3, seq=i, p_pump_pa=2e6), 1):
            msgs.append(m)
    with CanRecordingWriter(src) as w:
        for m in msgs:
            w.write(m)
    out = tmp_path / "out.blf"
    source = CanLiveSource("can:virtual:pr")
    writer = CanRecordingWriter(out)
    stop = threading.Event()
    th = threading.Thread(target=lambda: record(source, writer, stop=stop))
    th.start()
    try:
        assert main(["play", str(src), "--to", "can:virtual:pr", "--speed", "2"]) == 0
        deadline = time.monotonic() + 10
        while writer.records < len(msgs) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        stop.set()
        th.join(10)
        writer.close()
        source.close()
    got, damage = read_recording(out)
    assert damage == []
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(m.arbitration_id, bytes(m.data)) for m in msgs]


def test_record_survives_kill_9(tmp_path):
    """A recorder killed with SIGKILL leaves a .log readable up to at most ~1 s before the kill."""
    addr = f"can:udp_multicast:{_group(3)}"
    out = tmp_path / "k.log"
    rec = subprocess.Popen(HYDROTWIN + ["record", "--from", addr, "--out", str(out)],
                           cwd=Path(__file__).parents[1], stderr=subprocess.PIPE)
    tx = open_bus(addr)
    sent_at = []  # (monotonic time, counter)
    try:
        deadline = time.monotonic() + 20
        i = 0
        while time.monotonic() < deadline:
            tx.send(can.Message(arbitration_id=0x181, data=i.to_bytes(8, "little"), is_extended_id=False))
            sent_at.append((time.monotonic(), i))
            i += 1
            time.sleep(0.001)
            if i % 200 == 0 and out.exists() and out.stat().st_size > 20_000 and i > 3000:
                break
        t_kill = time.monotonic()
        rec.send_signal(signal.SIGKILL)
        rec.wait(10)
    finally:
        tx.shutdown()
    got, damage = read_recording(out)
    assert all(d.reason.startswith("truncated last line") for d in damage)
    last = int.from_bytes(got[-1].data, "little")
    # the frame sent 1 s before the kill (plus scheduling slack of 0.5 s) must be in the file
    need = max(c for t, c in sent_at if t <= t_kill - 1.5)
    assert last >= need
    counters = [int.from_bytes(m.data, "little") for m in got]
    assert counters == sorted(counters)


def test_record_command_stops_on_sigterm_and_duration(tmp_path):
    addr = f"can:udp_multicast:{_group(4)}"
    out = tmp_path / "t.asc"
    rec = subprocess.Popen(HYDROTWIN + ["record", "--from", addr, "--out", str(out)],
                           cwd=Path(__file__).parents[1], stderr=subprocess.PIPE, text=True)
    tx = open_bus(addr)
    try:
        for _ in range(50):
            if out.exists():
                break
            time.sleep(0.1)
        time.sleep(0.3)
        for i in range(100):
            tx.send(can.Message(arbitration_id=0x281, data=bytes(8), is_extended_id=False))
        time.sleep(0.5)
        rec.send_signal(signal.SIGTERM)
        _, err = rec.communicate(timeout=60)
    finally:
        tx.shutdown()
    assert rec.returncode == 0, err
    got, damage = read_recording(out)
    assert damage == [] and len(got) == 100  # End TriggerBlock written: a clean stop
    out2 = tmp_path / "d.log"
    r = subprocess.run(HYDROTWIN + ["record", "--from", addr, "--out", str(out2), "--duration", "0.5"],
                       cwd=Path(__file__).parents[1], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0 and "recorded 0 records" in r.stderr


def test_play_damaged_file_exits_3(tmp_path):
    p = tmp_path / "d.log"
    p.write_text("(1.0) can0 181#0000000000000000\nnot a frame\n(1.001) can0 281#0000000000000000\n")
    r = subprocess.run(HYDROTWIN + ["play", str(p), "--to", "can:virtual:x", "--fast"],
                       cwd=Path(__file__).parents[1], capture_output=True, text=True, timeout=30)
    assert r.returncode == 3 and f"{p}:2" in r.stderr and "Traceback" not in r.stderr


def test_pacer_keeps_record_time_and_stops_on_the_event():
    """play's pacing: record time scaled by speed, cut short (False) when stop is set."""
    from hydrotwin.adapters.runtime.pipeline import Pacer

    assert Pacer(None).wait(0.0) and Pacer(None).wait(1e9)  # no pacing: never waits
    stop = threading.Event()
    p = Pacer(2.0, stop)
    t = time.monotonic()
    assert p.wait(100.0) and p.wait(100.1)  # 0.1 s of record time at 2x: about 0.05 s
    assert time.monotonic() - t >= 0.045
    threading.Timer(0.1, stop.set).start()
    t = time.monotonic()
    assert p.wait(1100.0) is False  # would be 500 s; the stop ends it
    assert time.monotonic() - t < 5.0


def test_a_bus_with_a_socket_gets_the_deep_receive_buffer_through_its_descriptor():
    """``deepen_bus_buffer`` works on a duplicate of the bus's public ``fileno()``: the bus's own
    socket gets the buffer (as large as the kernel grants: rmem_max caps it unless forced), the
    bus keeps working, and a bus without a descriptor (virtual) is left alone."""
    from hydrotwin.adapters.can.bus import deepen_bus_buffer

    group = "239.74.163.41"
    rx = open_bus(f"can:udp_multicast:{group}")
    tx = open_bus(f"can:udp_multicast:{group}")
    try:
        sock = rx.socket
        before = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # shrink it, then deepen it
        small = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        granted = deepen_bus_buffer(rx)
        assert granted == sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) > small
        assert granted >= before  # as deep as open_bus made it
        tx.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        m = rx.recv(2.0)  # the descriptor is still the bus's: the duplicate was closed alone
        assert m is not None and m.arbitration_id == 0x123
    finally:
        rx.shutdown()
        tx.shutdown()
    virt = can.Bus(interface="virtual", channel="deepen-test")
    try:
        assert deepen_bus_buffer(virt) is None
    finally:
        virt.shutdown()
