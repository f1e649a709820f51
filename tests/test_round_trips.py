"""One bench stream (fixed seed and start time) through every kind of address reaches the twin's
decoders as the same samples: can:virtual (one process), can:udp_multicast on loopback and Zenoh
on loopback (two processes, real time, short), and every recording format. And a replay of what
``serve --record`` recorded gives the live run's estimates and events exactly."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from hydrotwin.adapters.rig.runner import dbc_resolutions
from hydrotwin.adapters.can.recordings import read_recording
from hydrotwin.adapters.cli.main import main
from hydrotwin.adapters.runtime.decode import CanDecoder, ZenohDecoder
from hydrotwin.adapters.zenoh.jsonl_recording import read_recording as read_jsonl
from hydrotwin.adapters.zenoh.telemetry import FIELDS
from hydrotwin.twin.sample import SENSORS
from zenoh_util import free_port, wait_until

REPO = Path(__file__).resolve().parents[1]
HYDROTWIN = [sys.executable, "-m", "hydrotwin"]
START = 1_800_000_000.0
BENCH = ["bench", "--scenario", "sensor-faults", "--seed", "11", "--start-time", str(START)]
RES = dbc_resolutions()
ZRES = {f.attr: f.resolution * f.to_si for f in FIELDS}

pytestmark = pytest.mark.slow


def decode_can(msgs) -> tuple[np.ndarray, np.ndarray, dict]:
    dec = CanDecoder(drive_max_age_s=math.inf)  # timing is not what is compared here
    s = [x for m in msgs for x in dec.feed(m)] + dec.flush()
    return np.array([x.seq for x in s]), np.array([x.values() for x in s], float), dict(+dec.rejects)


def decode_zenoh(recs) -> tuple[np.ndarray, np.ndarray, dict]:
    dec = ZenohDecoder()
    s = [x for r in recs for x in dec.feed(r)]
    return np.array([x.seq for x in s]), np.array([x.values() for x in s], float), dict(+dec.rejects)


def same(a, b, tol: dict | None = None) -> None:
    (sa, va, _), (sb, vb, _) = a, b
    assert len(sa) == len(sb) and np.array_equal(sa % 256, sb % 256)
    assert np.array_equal(np.isnan(va), np.isnan(vb))
    ok = ~np.isnan(va)
    t = np.array([(tol or {}).get(n, 0.0) for n in SENSORS])
    diff = np.where(ok, np.abs(np.nan_to_num(va) - np.nan_to_num(vb)), 0.0)
    assert (diff <= t[None, :] * 0.5 + 1e-9 * np.abs(np.nan_to_num(va))).all()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    p = tmp_path_factory.mktemp("ref") / "ref.log"
    assert main(BENCH + ["--to", str(p), "--fast", "--duration", "2"]) == 0
    msgs, damage = read_recording(p)
    assert not damage
    return decode_can(msgs)


@pytest.mark.parametrize("suffix", [".log.gz", ".asc", ".blf", ".mf4"])
def test_can_files(tmp_path, reference, suffix):
    p = tmp_path / f"x{suffix}"
    assert main(BENCH + ["--to", str(p), "--fast", "--duration", "2"]) == 0
    msgs, damage = read_recording(p)
    assert not damage
    same(reference, decode_can(msgs))


def test_jsonl_file_within_wire_resolution(tmp_path, reference):
    p = tmp_path / "x.jsonl"
    assert main(BENCH + ["--to", str(p), "--fast", "--duration", "2"]) == 0
    recs, damage = read_jsonl(p)
    assert not damage
    zs, zv, zrej = decode_zenoh(recs)
    assert zrej == {}
    # the first 2 s of sensor-faults lose no frame: CAN sample i is sample seq i (unwrapped)
    assert np.array_equal(zs, np.arange(len(reference[0])))
    ca = reference[1]
    tol = np.array([max(RES.get(n, 0), ZRES.get(n, 0)) for n in SENSORS])
    assert np.array_equal(np.isnan(ca), np.isnan(zv))
    ok = ~np.isnan(ca)
    assert (np.abs(ca - zv)[ok] <= np.broadcast_to(tol, ca.shape)[ok] * 0.5 + 1e-9).all()


def test_can_virtual_one_process(reference):
    rx = can.Bus(interface="virtual", channel="rt-virt", receive_own_messages=False)
    try:
        assert main(BENCH + ["--to", "can:virtual:rt-virt", "--fast", "--duration", "2"]) == 0
        msgs = []
        while (m := rx.recv(0.2)) is not None:
            msgs.append(m)
    finally:
        rx.shutdown()
    same(reference, decode_can(msgs))


def _record_proc(addr: str, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(HYDROTWIN + ["record", "--from", addr, "--out", str(out), *extra],
                            cwd=REPO, stderr=subprocess.PIPE, text=True)


def _stop(proc: subprocess.Popen) -> str:
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    return err


def test_udp_multicast_two_processes(tmp_path, reference):
    addr = f"can:udp_multicast:239.74.163.{100 + free_port() % 100}"
    out = tmp_path / "rx.log"
    rec = _record_proc(addr, out)
    try:
        assert wait_until(out.exists, 30)
        time.sleep(0.5)
        assert main(BENCH + ["--to", addr, "--duration", "2"]) == 0  # real time
        wait_until(lambda: len(read_recording(out)[0]) >= 4200 - 50, 5)
    finally:
        err = _stop(rec)
    msgs, damage = read_recording(out)
    assert not damage, err
    same(reference, decode_can(msgs))


def test_zenoh_two_processes(tmp_path, reference):
    ep = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "rx.jsonl"
    rec = _record_proc("zenoh:hydraulics/**", out, "--zenoh-listen", ep)
    try:
        assert wait_until(out.exists, 30)
        assert main(BENCH + ["--to", "zenoh:hydraulics/bench/arm/telemetry", "--duration", "2",
                             "--zenoh-mode", "client", "--zenoh-connect", ep,
                             "--wait-subscriber", "20", "--record", str(tmp_path / "sent.jsonl")]) == 0
        n = len(read_jsonl(tmp_path / "sent.jsonl")[0])
        wait_until(lambda: len(read_jsonl(out)[0]) >= n, 10)
    finally:
        _stop(rec)
    got, damage = read_jsonl(out)
    sent, _ = read_jsonl(tmp_path / "sent.jsonl")
    assert not damage and [r.payload for r in got] == [r.payload for r in sent]
    # and the same samples as a Zenoh file of the same stream
    p = tmp_path / "x.jsonl"
    assert main(BENCH + ["--to", str(p), "--fast", "--duration", "2"]) == 0
    a, b = decode_zenoh(got), decode_zenoh(read_jsonl(p)[0])
    assert np.array_equal(a[0], b[0]) and np.array_equal(np.isnan(a[1]), np.isnan(b[1]))
    assert np.allclose(np.nan_to_num(a[1]), np.nan_to_num(b[1]), rtol=0, atol=0)


def test_replay_of_serve_record_matches_live_run(tmp_path):
    addr = f"can:udp_multicast:239.74.164.{100 + free_port() % 100}"
    live_sum, live_ev, rec = tmp_path / "live.json", tmp_path / "live.jsonl", tmp_path / "served.log"
    serve = subprocess.Popen(HYDROTWIN + ["serve", "--from", addr, "--summary", str(live_sum),
                                          "--events", str(live_ev), "--record", str(rec), "--quiet"],
                             cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_until(rec.exists, 30)
        time.sleep(0.5)
        assert main(["bench", "--scenario", "seal-failure", "--seed", "1", "--to", addr,
                     "--duration", "6", "--start-time", str(START)]) == 0
        wait_until(lambda: len(read_recording(rec)[0]) >= 12600, 5)
    finally:
        serve.send_signal(signal.SIGINT)
        _, err = serve.communicate(timeout=60)
    assert serve.returncode == 0, err
    rp_sum, rp_ev = tmp_path / "replay.json", tmp_path / "replay.jsonl"
    assert main(["replay", str(rec), "--fast", "--quiet", "--summary", str(rp_sum),
                 "--events", str(rp_ev)]) == 0
    a, b = json.loads(live_sum.read_text()), json.loads(rp_sum.read_text())
    for d in (a, b):
        d.pop("wall_s")
        d.pop("received", None)
        d.pop("outages", None)
    assert a["samples"] == 6000, a
    # The one true difference: the live run saw the data stop (bench done, serve still running)
    # and its wall-clock watchdog raised "stale" after 0.5 s; a replay has no silence. Nothing
    # else may differ: the twin's sample clock is the seq counter, so receive jitter is moot.
    stale = a["actuators"]["node1"]["warnings"].pop("stale", 0)  # stale is a warning
    assert stale <= 1
    a["actuators"]["node1"]["raised"] = [r for r in a["actuators"]["node1"]["raised"]
                                         if r["kind"] != "stale"]
    assert a == b
    live = [ln for ln in live_ev.read_bytes().splitlines(keepends=True) if b'"kind":"stale"' not in ln]
    assert b"".join(live) == rp_ev.read_bytes()
    assert len(live_ev.read_bytes().splitlines()) - len(live) == stale
