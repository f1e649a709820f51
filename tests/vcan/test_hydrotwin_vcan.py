"""hydrotwin on a real SocketCAN ``vcan0``, checked against can-utils as the independent peer.

(a) ``hydrotwin bench`` (a process) -> vcan0 -> serve's ``Service`` while ``candump -L``
    records: candump saw exactly the frames the bench sent (its own ``--record``), serve
    recorded the same frames and made one sample of each pressure/motion pair.
(b) ``cansend`` frames made with cantools from the DBC -> python-can socketcan bus ->
    ``CanDecoder``: values decode right, rejects counted by reason.
(c) a ``hydrotwin bench`` ``.log`` played by ``canplayer`` (our logs name the interface
    ``can0``; mapped to vcan0) arrives at python-can and candump frame for frame.

Everything runs ~25x slower in the TCG VM: short simulated runs, generous timeouts, no timing
assertions.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import threading
from pathlib import Path

import can
import cantools
import pytest

from hydrotwin.adapters.can.bus import deepen_bus_buffer
from hydrotwin.adapters.can.layout import DBC_PATH
from hydrotwin.adapters.runtime.decode import CanDecoder

from conftest import WAIT_S, receiver_count

pytestmark = pytest.mark.vcan

REPO = Path(__file__).resolve().parents[2]
START = 1_800_000_000.0
PROC_TIMEOUT_S = 240  # a hydrotwin CLI takes ~18 s just to start in the VM


def _exe(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} not found (apt-get install can-utils)")
    return path


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "hydrotwin", *args]


def _env() -> dict:
    return {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}


def _frames(msgs) -> list[tuple[int, bool, bytes]]:
    return [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in msgs]


def _count_lines(path: Path) -> int:
    try:
        return sum(1 for ln in path.read_text().splitlines() if ln.strip())
    except FileNotFoundError:
        return 0


def _wait(cond, timeout_s: float, what: str) -> None:
    import time
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        time.sleep(0.1)


def _bench_cmd(argv: list[str]) -> int:
    """``hydrotwin bench ARGV`` in this process (no other command's import cost)."""
    import argparse

    from hydrotwin.adapters.cli.commands import bench_cmd

    p = argparse.ArgumentParser()
    bench_cmd.add_arguments(p)
    return bench_cmd.run(p.parse_args(argv))


# ------------------------------------------------------------------------------ (a)

def test_bench_to_serve_over_vcan_with_candump_peer(tmp_path, candump, vcan_channel):
    # serve's Service runs in this process (a serve CLI needs ~1 min to start in the VM); the
    # bench is its own process, candump the independent peer
    import argparse

    from hydrotwin.adapters.cli.commands import serve_cmd

    events, served, sent = tmp_path / "events.jsonl", tmp_path / "served.log", tmp_path / "sent.log"
    p = argparse.ArgumentParser()
    serve_cmd.add_arguments(p)
    args = p.parse_args(["--from", f"can:socketcan:{vcan_channel}", "--events", str(events),
                         "--record", str(served), "--quiet"])
    n0 = receiver_count(vcan_channel)
    svc = serve_cmd.Service(args)
    assert receiver_count(vcan_channel) > n0
    s: dict = {}
    th = threading.Thread(target=lambda: s.update(svc.run()), daemon=True)
    th.start()
    try:
        dump = candump()
        duration = 2.0
        bench = subprocess.run(
            _cli("bench", "--scenario", "nominal", "--to", f"can:socketcan:{vcan_channel}",
                 "--duration", str(duration), "--speed", "0.5", "--seed", "3",
                 "--start-time", str(START), "--record", str(sent)),
            cwd=REPO, env=_env(), capture_output=True, text=True, timeout=PROC_TIMEOUT_S)
        assert bench.returncode == 0, bench.stderr
        n_samples = int(round(duration * 1000))
        n_frames = 2 * n_samples + n_samples // 10
        assert f"{n_samples} samples, {n_frames} frames" in bench.stderr
        dump.wait_lines(n_frames, timeout_s=WAIT_S)
        got = dump.stop()
        # serve's recorder flushes every 0.5 s: wait until it holds every frame, then stop it
        _wait(lambda: _count_lines(served) >= n_frames, PROC_TIMEOUT_S,
              f"serve recorded {_count_lines(served)} of {n_frames} frames")
    finally:
        svc.stop.set()
        th.join(timeout=PROC_TIMEOUT_S)
    assert not th.is_alive() and s, "serve did not stop"

    # candump (an independent receiver) saw exactly what the bench says it sent, in order
    expected = list(can.LogReader(str(sent)))
    assert len(got) == len(expected) == n_frames
    assert _frames(got) == _frames(expected)
    assert {m.channel for m in got} == {vcan_channel}
    # serve's raw recording holds the same frames
    assert _frames(can.LogReader(str(served))) == _frames(expected)
    # candump's frames decode with cantools (the DBC) to what our decoder makes of them (the
    # drive age limit is off: at --speed 0.5 in a slow VM, 100 Hz readings are > 50 ms apart)
    db = cantools.database.load_file(str(DBC_PATH))
    dec = CanDecoder(drive_max_age_s=math.inf)
    samples = [s for m in got for s in dec.feed(m)] + dec.flush()
    assert len(samples) == n_samples and not +dec.rejects
    press = [m for m in got if m.arbitration_id == 0x181]
    motion = [m for m in got if m.arbitration_id == 0x281]
    for i in range(0, n_samples, 97):
        p = db.decode_message(0x181, bytes(press[i].data), decode_choices=False)
        mo = db.decode_message(0x281, bytes(motion[i].data), decode_choices=False)
        assert p["seq"] == mo["seq"] == samples[i].seq == i % 256
        assert samples[i].p_pump_pa == pytest.approx(p["p_pump"] * 1e5, abs=1e-6)
        assert samples[i].p_cyl_pa == pytest.approx(p["p_cyl"] * 1e5, abs=1e-6)
        assert samples[i].x_m == pytest.approx(mo["x_piston"] * 1e-3, abs=1e-9)
        assert samples[i].q_pump_m3_per_s == pytest.approx(mo["q_pump"] / 60000, abs=1e-12)
    # serve made a sample of every pair and dropped nothing; by wall time its drive readings
    # may be stale (see above), nothing else is rejected
    assert s["received"] == n_frames and s["samples"] == n_samples, s
    assert set(s["rejected"]) <= {"drive_stale"} and list(s["actuators"]) == ["node1"], s
    assert events.exists()


# ------------------------------------------------------------------------------ (b)

def _hex(msg_name: str, db, **values) -> tuple[int, str]:
    m = db.get_message_by_name(msg_name)
    return m.frame_id, m.encode(values).hex().upper()


def test_cansend_frames_decoded_and_rejects_counted(vcan_bus, vcan_channel):
    cansend = _exe("cansend")
    db = cantools.database.load_file(str(DBC_PATH))
    drive = _hex("HYD_DRIVE", db, t_oil=45.67, n_shaft=1500.25, tq_shaft=-12.34, seq=3, status=0)
    p7 = _hex("HYD_PRESSURE", db, p_pump=123.45, p_cyl=98.76, p_tank=1.23, seq=7, status=0)
    m7 = _hex("HYD_MOTION", db, x_piston=250.5, q_pump=40.12, valve_cmd=-35, seq=7, status=0)
    p8 = _hex("HYD_PRESSURE", db, p_pump=150.0, p_cyl=0, p_tank=2.0, seq=8, status=0b010)  # p_cyl flagged
    m8 = _hex("HYD_MOTION", db, x_piston=251.0, q_pump=40.0, valve_cmd=0, seq=8, status=0)
    frames = [
        f"{drive[0]:03X}#{drive[1]}", f"{p7[0]:03X}#{p7[1]}", f"{m7[0]:03X}#{m7[1]}",
        "123#DEADBEEF",                                  # not an id of the contract
        f"{p8[0]:03X}#{p8[1][:12]}",                     # pressure id, 6 bytes
        f"00000181#{p7[1]}",                             # the pressure id as an extended id
        f"{p8[0]:03X}#{p8[1]}", f"{m8[0]:03X}#{m8[1]}",
    ]
    for f in frames:
        subprocess.run([cansend, vcan_channel, f], check=True, timeout=60)
    got = []
    while len(got) < len(frames) and (m := vcan_bus.recv(timeout=60)) is not None:
        got.append(m)
    assert len(got) == len(frames)
    dec = CanDecoder(drive_max_age_s=600.0)  # cansend takes seconds per frame in the VM
    samples = [s for m in got for s in dec.feed(m)] + dec.flush()
    assert [s.seq for s in samples] == [7, 8]
    a, b = samples
    assert a.actuator == "node1" and a.fault == 0
    assert a.p_pump_pa == pytest.approx(123.45e5) and a.p_cyl_pa == pytest.approx(98.76e5)
    assert a.p_tank_pa == pytest.approx(1.23e5)
    assert a.x_m == pytest.approx(0.2505) and a.q_pump_m3_per_s == pytest.approx(40.12 / 60000)
    assert a.valve_cmd == pytest.approx(-0.35)
    assert a.t_oil_c == pytest.approx(45.67) and a.tq_shaft_nm == pytest.approx(-12.34)
    assert a.n_shaft_rad_per_s == pytest.approx(1500.25 * 2 * math.pi / 60)
    assert math.isnan(b.p_cyl_pa) and b.p_pump_pa == pytest.approx(150e5) and b.fault
    assert +dec.rejects == {"unknown_id": 1, "wrong_length": 1, "extended_id": 1, "fault_bit": 1}


# ------------------------------------------------------------------------------ (c)

def test_our_log_played_by_canplayer(tmp_path, vcan_bus, candump, vcan_channel):
    canplayer = _exe("canplayer")
    log = tmp_path / "run.log"
    assert _bench_cmd(["--to", str(log), "--fast", "--duration", "1", "--seed", "5",
                       "--start-time", str(START)]) == 0
    ours = list(can.LogReader(str(log)))
    assert len(ours) == 2100
    ifnames = {ln.split()[1] for ln in log.read_text().splitlines() if ln.strip()}
    assert ifnames == {"can0"}  # the interface name our writer puts in; canplayer maps it
    deepen_bus_buffer(vcan_bus)  # root in the VM: a slow guest Python drops nothing
    got: list[can.Message] = []
    done = threading.Event()

    def rx() -> None:
        while not done.is_set() or len(got) < len(ours):
            m = vcan_bus.recv(0.5)
            if m is None and done.is_set():
                return
            if m is not None:
                got.append(m)

    th = threading.Thread(target=rx, daemon=True)
    th.start()
    dump = candump()
    subprocess.run([canplayer, "-I", str(log), f"{vcan_channel}=can0"], check=True, timeout=PROC_TIMEOUT_S)
    dump.wait_lines(len(ours), timeout_s=WAIT_S)
    done.set()
    th.join(timeout=WAIT_S)
    seen = dump.stop()
    assert _frames(seen) == _frames(ours)
    assert _frames(got) == _frames(ours)
    # and the twin's decoder makes the bench's 1000 samples of them
    dec = CanDecoder(drive_max_age_s=math.inf)
    assert len([s for m in got for s in dec.feed(m)] + dec.flush()) == 1000 and not +dec.rejects
