"""``hydrotwin record --from zenoh:...`` and ``hydrotwin play FILE.jsonl --to zenoh:...`` with real
Zenoh sessions on loopback (scouting off): bench -> Zenoh -> record, and play -> Zenoh ->
ZenohTelemetrySource. Payload bytes must come through unchanged; timing is checked only within
generous bounds."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hydrotwin.adapters.cli.main import main
from hydrotwin.adapters.cli.commands.play_cmd import ZenohKeys, play_zenoh
from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.zenoh.jsonl_recording import JsonlRecordingWriter, read_recording, segment_paths
from hydrotwin.adapters.recording_base import ZenohRecord
from hydrotwin.adapters.zenoh.session import SessionOptions
from hydrotwin.adapters.zenoh.telemetry import TelemetryDecoder, ZenohTelemetrySource
from zenoh_util import free_port, wait_until

REPO = Path(__file__).resolve().parents[1]
HYDROTWIN = [sys.executable, "-m", "hydrotwin"]
START = 1_800_000_000.0


def drain(src, n: int, timeout_s: float = 10.0) -> list[ZenohRecord]:
    out = []
    while len(out) < n and (r := src.recv(timeout_s)) is not None:
        out.append(r)
    return out


def drain_in_thread(src, n: int, timeout_s: float = 30.0):
    """Receive while the caller plays (the source stamps ``rt`` when a record is taken)."""
    out: list[ZenohRecord] = []
    th = threading.Thread(target=lambda: out.extend(drain(src, n, timeout_s)), daemon=True)
    th.start()
    return out, th


def test_bench_to_zenoh_recorded_by_record_command(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "rec.jsonl.gz"
    sent = tmp_path / "sent.jsonl"
    rec = subprocess.Popen(HYDROTWIN + ["record", "--from", "zenoh:hydraulics/**", "--out", str(out),
                                        "--rotate-size", "0.05", "--zenoh-listen", ep],
                           cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_until(out.exists, 30), "record did not start"
        t0 = time.time()
        rc = main(["bench", "--to", "zenoh:hydraulics/**", "--actuator", "m1/boom", "--duration", "2",
                   "--batch", "10", "--seed", "2", "--start-time", str(START), "--record", str(sent),
                   "--zenoh-mode", "client", "--zenoh-connect", ep, "--wait-subscriber", "20"])
        t1 = time.time()
        assert rc == 0
        want, damage = read_recording(sent)
        assert not damage and len(want) == 200

        def count():
            return sum(len(read_recording(p)[0]) for p in segment_paths(out))
        wait_until(lambda: count() >= len(want), 10)  # the writer flushes every 0.5 s
        rec.send_signal(signal.SIGTERM)
        _, err = rec.communicate(timeout=30)
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait()
    assert rec.returncode == 0, err
    assert "recorded 200 records" in err and "segments" in err
    segs = segment_paths(out)
    assert len(segs) > 1  # rotated by size
    got, damage = read_recording(out)
    assert damage == []
    # the payload bytes and keys exactly as the bench published them, in order
    assert [(r.key, r.payload) for r in got] == [(r.key, r.payload) for r in want]
    # receive times: wall clock of this run, in order, spread like the bench's sample clock
    rts = [r.rt for r in got]
    assert rts == sorted(rts) and t0 - 1 <= rts[0] and rts[-1] <= t1 + 1
    span_sent = want[-1].rt - want[0].rt
    assert span_sent == pytest.approx(1.99, abs=1e-6)
    assert 0.5 * span_sent <= rts[-1] - rts[0] <= 2 * span_sent + 1.0
    from hydrotwin.adapters.zenoh.jsonl_recording import JsonlRecordingReader
    r0 = JsonlRecordingReader(segs[0])
    list(r0)
    assert r0.header["key_expr"] == "hydraulics/**" and r0.header["segment"] == 0
    d = TelemetryDecoder()
    samples = [s for r in got for s in d.decode_record(r)]
    assert d.rejected_total == 0 and [s.seq for s in samples] == list(range(2000))


def _recording(path: Path, keys=("hydraulics/m1/boom/telemetry",), n=60, dt=0.02) -> list[ZenohRecord]:
    """Irregularly spaced records (every 5th gap tripled), payloads incl. bad JSON and binary."""
    recs = []
    t = START
    for i in range(n):
        t += dt * (3 if i % 5 == 4 else 1)
        payload = (b'{"seq": %d, "x": 1.5}' % i) if i % 7 else bytes([0xFF, 0x00, i % 256]) + b"\n{"
        recs.append(ZenohRecord(round(t, 6), keys[i % len(keys)], payload))
    with JsonlRecordingWriter(path) as w:
        for r in recs:
            w.write(r)
    return recs


def test_play_jsonl_to_zenoh_bytes_and_timing(tmp_path):
    path = tmp_path / "in.jsonl"
    recs = _recording(path)
    ep = f"tcp/127.0.0.1:{free_port()}"
    with ZenohTelemetrySource(SessionOptions(listen=(ep,)), "hydraulics/**") as src:
        got, th = drain_in_thread(src, len(recs))
        t0 = time.monotonic()
        assert main(["play", str(path), "--to", "zenoh:hydraulics/**", "--speed", "2",
                     "--zenoh-mode", "client", "--zenoh-connect", ep, "--wait-subscriber", "20"]) == 0
        wall = time.monotonic() - t0
        th.join(30)
    assert [(r.key, r.payload) for r in got] == [(r.key, r.payload) for r in recs]
    span = (recs[-1].rt - recs[0].rt) / 2  # at speed 2
    assert wall >= 0.8 * span
    got_span = got[-1].rt - got[0].rt
    assert 0.7 * span <= got_span <= 1.5 * span + 0.5
    # gaps keep their shape: the tripled gaps are the long ones, on the whole
    gaps = [b.rt - a.rt for a, b in zip(got, got[1:])]
    long = [g for i, g in enumerate(gaps) if (i + 1) % 5 == 4]
    short = [g for i, g in enumerate(gaps) if (i + 1) % 5 != 4]
    assert sum(long) / len(long) > 1.5 * sum(short) / len(short)


def test_play_key_template_and_expression(tmp_path):
    path = tmp_path / "two.jsonl.gz"
    keys = ("hydraulics/m1/boom/telemetry", "hydraulics/m2/arm/telemetry", "other/thing")
    recs = _recording(path, keys, n=30, dt=0.001)
    ep = f"tcp/127.0.0.1:{free_port()}"
    with ZenohTelemetrySource(SessionOptions(listen=(ep,)), "**") as src:
        common = ["--fast", "--zenoh-mode", "client", "--zenoh-connect", ep, "--wait-subscriber", "20"]
        assert main(["play", str(path), "--to", "zenoh:replay/{machine}/{actuator}"] + common) == 0
        got1 = drain(src, 20)
        assert main(["play", str(path), "--to", "zenoh:hydraulics/m2/**"] + common) == 0
        got2 = drain(src, 10)
        assert main(["play", str(path), "--to", "zenoh:copy/{key}"] + common) == 0
        got3 = drain(src, 30)
        assert main(["play", str(path), "--to", "zenoh:one/key"] + common) == 0
        got4 = drain(src, 30)
        assert src.recv(0.3) is None
    tel = [r for r in recs if r.key.startswith("hydraulics/")]
    assert [(r.key, r.payload) for r in got1] == [
        ("replay/" + "/".join(r.key.split("/")[1:3]), r.payload) for r in tel]
    assert [(r.key, r.payload) for r in got2] == [(r.key, r.payload) for r in recs if "/m2/" in r.key]
    assert [(r.key, r.payload) for r in got3] == [("copy/" + r.key, r.payload) for r in recs]
    assert [(r.key, r.payload) for r in got4] == [("one/key", r.payload) for r in recs]


def test_play_zenoh_library_stop_and_keys():
    keys = ZenohKeys("hydraulics/*/boom/telemetry")
    assert keys.key_for("hydraulics/m1/boom/telemetry") == "hydraulics/m1/boom/telemetry"
    assert keys.key_for("hydraulics/m1/arm/telemetry") is None
    with pytest.raises(UserError, match="unknown template field"):
        ZenohKeys("x/{sensor}")
    with pytest.raises(UserError, match="wildcards"):
        ZenohKeys("x/*/{key}")
    stop = threading.Event()
    put = []
    recs = [ZenohRecord(START + i, "a/b", b"%d" % i) for i in range(100)]  # 1 s apart
    threading.Timer(0.3, stop.set).start()
    t0 = time.monotonic()
    counts = play_zenoh(recs, lambda k, p: put.append(p), ZenohKeys("a/b"), speed=1.0, stop=stop)
    assert time.monotonic() - t0 < 5 and counts["sent"] == len(put) == 1


def test_cli_errors_are_one_line(tmp_path, capsys):
    path = tmp_path / "in.jsonl"
    _recording(path, n=3)
    assert main(["play", str(path), "--to", "can:virtual:x", "--fast"]) == 2
    assert main(["record", "--from", "zenoh:hydraulics/**", "--out", str(tmp_path / "x.log")]) == 2
    assert main(["play", str(path), "--to", "zenoh:a/{nope}", "--fast"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(ln.startswith("hydrotwin ") and ": error: " in ln for ln in err), err
    assert "holds zenoh traffic" in err[0] and "holds can traffic" in err[1]


def test_play_damaged_jsonl_exits_3(tmp_path):
    path = tmp_path / "d.jsonl"
    _recording(path, n=5)
    with path.open("ab") as f:
        f.write(b"garbage\n")
    ep = f"tcp/127.0.0.1:{free_port()}"
    r = subprocess.run(HYDROTWIN + ["play", str(path), "--to", "zenoh:x/y", "--fast",
                                    "--wait-subscriber", "0", "--zenoh-listen", ep],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 3 and f"{path}:7" in r.stderr and "Traceback" not in r.stderr
