"""vcan0 goes down and comes back under a running ``serve`` (issue #6, link faults).

(a) What python-can's socketcan ``recv`` really does when the interface goes down: the bound
    raw socket reports ENETDOWN once (``CanOperationError``) ahead of the frames still queued
    on it (they are read after the error), then is silent; a socket bound while the interface
    is down reports ENETDOWN at once; once up again the old socket receives.
(b) serve's ``Service`` (in this process) on ``can:socketcan:vcan0`` receives a bench stream
    sent by a separate stdlib-only sender process (frames made by ``hydrotwin.adapters.rig.runner``; a frame
    the kernel refuses while the link is down is lost, as on a real bus). ``ip link set vcan0
    down`` for ~1 s, then up: one ``bus lost`` stderr line, stale raised (events file and the
    Rerun events TextLog) and cleared, the source reopened, and the first frame after the link
    came back recorded within 2 s of it (kernel receive time); every frame the sender got onto
    the bus is in serve's recording (the socket is kept, its queue read after the error) but
    the few still in the kernel's backlog at the instant the link went down.

Guest Python is ~25x slower: the stream is paced at 1/4 real time; no other timing assertions.
"""

from __future__ import annotations

import argparse
import errno
import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from conftest import WAIT_S

pytestmark = pytest.mark.vcan

RESUME_S = 2.0

SENDER = r"""
import errno, socket, struct, sys, time
iface, path, speed = sys.argv[1], sys.argv[2], float(sys.argv[3])
frames = []
for ln in open(path):
    t, i, d = ln.split()
    frames.append((float(t), int(i, 16), bytes.fromhex(d)))
s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
s.bind((iface,))
print("ready", flush=True)
sys.stdin.readline()
t0, w0 = frames[0][0], time.monotonic()
sent = failed = 0
for t, i, d in frames:
    delay = w0 + (t - t0) / speed - time.monotonic()
    if delay > 0:
        time.sleep(delay)
    frame = struct.pack("=IB3x8s", i, len(d), d.ljust(8, b"\0"))
    while True:
        try:
            s.send(frame)
            sent += 1
        except OSError as e:
            if e.errno == errno.ENOBUFS:
                time.sleep(0.001)
                continue
            failed += 1  # ENETDOWN: the link is down, the frame is lost
        break
print(sent, failed, flush=True)
"""


def ip_link(channel: str, state: str) -> None:
    subprocess.run(["ip", "link", "set", channel, state], check=True, timeout=60)


def test_socketcan_recv_when_link_goes_down(vcan_channel):
    bus = can.Bus(interface="socketcan", channel=vcan_channel)
    tx = can.Bus(interface="socketcan", channel=vcan_channel)
    try:
        tx.send(can.Message(arbitration_id=0x123, data=b"\x00", is_extended_id=False))
        time.sleep(0.5)  # queued on bus, not read yet
        ip_link(vcan_channel, "down")
        with pytest.raises(can.CanOperationError) as ei:
            bus.recv(timeout=WAIT_S)
        assert ei.value.error_code == errno.ENETDOWN
        m = bus.recv(timeout=WAIT_S)  # the error came first; the queued frame is still there
        assert m is not None and bytes(m.data) == b"\x00"
        assert bus.recv(timeout=0.5) is None  # reported once, then silent
        late = can.Bus(interface="socketcan", channel=vcan_channel)  # binds while down
        try:
            with pytest.raises(can.CanOperationError):
                late.recv(timeout=WAIT_S)
        finally:
            late.shutdown()
        with pytest.raises(can.CanOperationError):
            tx.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        ip_link(vcan_channel, "up")
        tx.send(can.Message(arbitration_id=0x123, data=b"\x02", is_extended_id=False))
        m = bus.recv(timeout=WAIT_S)
        assert m is not None and bytes(m.data) == b"\x02"  # the old socket works again
    finally:
        ip_link(vcan_channel, "up")
        bus.shutdown()
        tx.shutdown()


def _bench_frames(path: Path, duration_s: float) -> int:
    from hydrotwin.adapters.rig.runner import Bench, CanEncoder
    from hydrotwin.twin.params import Params
    from hydrotwin.adapters.rig.scenario_files import load_scenario as load

    bench = Bench(Params(), load("nominal"), seed=4)
    enc = CanEncoder(1, 1_800_000_000.0)
    n = 0
    with path.open("w") as f:
        for chunk in bench.chunks(duration_s):
            msgs, _ = enc.encode(chunk)
            for m in msgs:
                f.write(f"{m.timestamp:.6f} {m.arbitration_id:X} {bytes(m.data).hex()}\n")
                n += 1
    return n


def _events(path: Path) -> list[dict]:
    return [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]


def test_serve_through_vcan_down_and_up(tmp_path, vcan_channel, capfd):
    from hydrotwin.adapters.can.recordings import read_recording
    from hydrotwin.adapters.cli.commands import serve_cmd

    frames = tmp_path / "frames.txt"
    n_frames = _bench_frames(frames, 2.5)
    ev, rrd, rec = tmp_path / "ev.jsonl", tmp_path / "run.rrd", tmp_path / "rx.log"
    p = argparse.ArgumentParser()
    serve_cmd.add_arguments(p)
    args = p.parse_args(["--from", f"can:socketcan:{vcan_channel}", "--events", str(ev),
                         "--rrd", str(rrd), "--record", str(rec), "--quiet"])
    svc = serve_cmd.Service(args)
    src = svc.sources[0]  # (its bus opened by open_bus, with the deep receive buffer)
    out: dict = {}
    th = threading.Thread(target=lambda: out.update(svc.run()), daemon=True)
    th.start()
    sender = subprocess.Popen([sys.executable, "-c", SENDER, vcan_channel, str(frames), "0.25"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert sender.stdout.readline().strip() == "ready"
        sender.stdin.write("go\n")
        sender.stdin.flush()
        deadline = time.monotonic() + WAIT_S
        while svc.threads[0].received < 500:
            assert time.monotonic() < deadline, "no frames reached serve"
            time.sleep(0.1)
        time.sleep(1.0)
        ip_link(vcan_channel, "down")
        time.sleep(1.0)
        ip_link(vcan_channel, "up")
        t_up = time.time()
        line = sender.stdout.readline().split()
        assert sender.wait(timeout=WAIT_S * 4) == 0
        sent, failed = int(line[0]), int(line[1])
        assert sent + failed == n_frames and failed > 0, line
        # the slow guest Python reads behind the stream: let it drain the socket, then stop. A
        # few frames may never arrive (see below), so "drained" is also "no frame for 5 s"
        deadline = time.monotonic() + WAIT_S * 4
        last_n, last_change = -1, time.monotonic()
        while svc.threads[0].received < sent and time.monotonic() < deadline:
            n = svc.threads[0].received
            if n != last_n:
                last_n, last_change = n, time.monotonic()
            elif time.monotonic() - last_change > 5.0:
                break
            time.sleep(0.2)
        time.sleep(1.0)
    finally:
        ip_link(vcan_channel, "up")
        if sender.poll() is None:
            sender.kill()
        svc.stop.set()
        th.join(timeout=WAIT_S * 4)
    assert not th.is_alive() and out, "serve did not stop"
    err = capfd.readouterr().err
    assert err.count("bus lost") == 1, err
    assert out["outages"] == 1 and src.reconnects == 1, (out, err)

    msgs, damage = read_recording(rec)
    assert not damage and out["received"] == len(msgs)
    # every frame the sender got onto the bus, but the few in the kernel's receive backlog at
    # the instant the link went down (6 of 4536 in one run: vcan delivers through netif_rx)
    assert 0 <= sent - len(msgs) <= 25, (len(msgs), sent)
    ts = [m.timestamp for m in msgs]
    after = [t for t in ts if t >= t_up]
    assert after and after[0] - t_up < RESUME_S, (after[:1], t_up)
    states = [e["state"] for e in _events(ev) if e["kind"] == "stale"]
    assert states[:2] == ["raised", "cleared"], states
    import rerun as rr

    texts = []
    for chunk in rr.chunk.RrdReader(str(rrd)).stream():
        if chunk.entity_path.endswith("/events"):
            for col, vals in chunk.to_record_batch().to_pydict().items():
                if col.endswith(":text"):
                    texts += [v[0] if isinstance(v, list) else v for v in vals if v]
    assert any(t.startswith("stale raised") for t in texts), texts
    assert any(t.startswith("stale cleared") for t in texts), texts
    print(f"vcan down/up: {len(msgs)} of {n_frames} frames recorded ({failed} refused while down), "
          f"first frame {after[0] - t_up:.3f} s after the link came up")


def test_open_bus_gives_socketcan_the_deep_receive_buffer(vcan_channel):
    """serve, record and play open SocketCAN through ``open_bus``: its raw socket gets
    ``RCVBUF_BYTES`` (forced as root; the kernel doubles it), where the default holds about 280
    frames and a receiver stalled for a third of a second lost frames of a 1 kHz stream."""
    from hydrotwin.adapters.can.bus import RCVBUF_BYTES, open_bus

    bus = open_bus(f"can:socketcan:{vcan_channel}")
    try:
        assert bus.socket.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF) >= RCVBUF_BYTES
    finally:
        bus.shutdown()
