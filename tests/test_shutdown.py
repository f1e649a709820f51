"""SIGTERM at any moment, and kill -9 while recording (issue #6).

A bench process streams the sensor-faults scenario at real time over a loopback udp_multicast
bus; ``hydrotwin serve --events --rrd --record FILE.log --summary`` processes are started on it
one after another and sent SIGTERM at different moments, from right after the process starts
(while it is still importing) to seconds into the stream. Each must exit 0 with every output
whole: events valid JSON lines, the .rrd passes ``rerun rrd verify`` and reads back, the .log
reads with python-can's ``LogReader`` to the end (or is absent where nothing was received: no
empty recording is left behind), the summary valid JSON that accounts for what was recorded.

``kill -9`` (no chance to flush): the .log and the events file hold everything received up to at
most 1 s before the kill, and nothing but (at most) one torn last line is damaged.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
import rerun as rr

from hydrotwin.adapters.can.recordings import read_recording
from zenoh_util import free_port, wait_until

REPO = Path(__file__).resolve().parents[1]
HYDROTWIN = [sys.executable, "-m", "hydrotwin"]
RERUN = Path(sys.executable).with_name("rerun")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def stream():
    """A bench streaming on a loopback multicast group for the whole module."""
    addr = f"can:udp_multicast:239.74.167.{100 + free_port() % 100}"
    bench = subprocess.Popen(HYDROTWIN + ["bench", "--scenario", "sensor-faults", "--to", addr,
                                          "--duration", "600", "--seed", "5"],
                             cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        yield addr
    finally:
        bench.send_signal(signal.SIGTERM)
        _, err = bench.communicate(timeout=30)
        assert bench.returncode == 0, err


def serve(addr: str, d: Path, *extra: str) -> tuple[subprocess.Popen, dict[str, Path]]:
    d.mkdir()
    files = {k: d / n for k, n in (("events", "ev.jsonl"), ("rrd", "run.rrd"), ("record", "rx.log"),
                                   ("summary", "s.json"))}
    argv = ["serve", "--from", addr, "--quiet", *extra]
    for k, p in files.items():
        argv += [f"--{k}", str(p)]
    return subprocess.Popen(HYDROTWIN + argv, cwd=REPO, stderr=subprocess.PIPE, text=True), files


def check_outputs(files: dict[str, Path]) -> dict:
    for ln in files["events"].read_text().splitlines():
        json.loads(ln)
    v = subprocess.run([str(RERUN), "rrd", "verify", str(files["rrd"])], capture_output=True, text=True,
                       timeout=120, env={**os.environ, "RERUN_ANALYTICS": "0"})
    assert v.returncode == 0, v.stderr
    for _ in rr.chunk.RrdReader(str(files["rrd"])).stream():
        pass
    # serve leaves no empty recording behind: no file means nothing was received (the summary
    # must say so), as when the stop comes before the first frame on a slow start.
    # LogReader raises on a damaged line
    frames = list(can.LogReader(str(files["record"]))) if files["record"].exists() else []
    _, damage = read_recording(files["record"]) if frames else ([], [])
    assert not damage
    s = json.loads(files["summary"].read_text())
    assert s["received"] == len(frames), s
    assert s["frames"] + s["rejected"].get("queue_full", 0) == s["received"], s
    return s


# moments after Popen: during the interpreter's imports, while the service opens its sinks,
# at the first frames, and well into the stream (plus two random ones)
_rng = random.Random(6)
DELAYS = [0.1, 0.3, 0.8, 1.5, 3.0, 6.0] + [round(_rng.uniform(0.0, 5.0), 2) for _ in range(2)]


@pytest.mark.parametrize("delay", DELAYS)
def test_sigterm_at_any_moment(stream, tmp_path, delay):
    proc, files = serve(stream, tmp_path / "run")
    if delay >= 6.0:
        # "well into the stream" is judged by what was received, not by the clock: on a loaded
        # machine six seconds may not be far into anything
        assert wait_until(lambda: files["record"].exists()
                          and files["record"].stat().st_size > 150_000, 120)
    else:
        time.sleep(delay)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == -signal.SIGTERM:
        # the signal came while the interpreter itself was still starting, before any Python
        # code could install a handler: then nothing was opened, so nothing can be lost
        assert not any(p.exists() for p in files.values()), (delay, err)
        return
    assert proc.returncode == 0, (delay, proc.returncode, err)
    assert "Traceback" not in err, err
    s = check_outputs(files)
    if delay >= 6.0:
        assert s["samples"] > 1000, s


def test_kill9_while_recording(stream, tmp_path):
    proc, files = serve(stream, tmp_path / "run")
    try:
        assert wait_until(lambda: files["record"].exists() and files["record"].stat().st_size > 200_000, 60)
        time.sleep(5.0)  # sensor-faults: events come within seconds
    finally:
        t_kill = time.time()
        proc.kill()
        proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    text = files["record"].read_text()
    lines = text.splitlines()
    whole = lines if text.endswith("\n") else lines[:-1]  # at most one torn last line
    cut = tmp_path / "whole.log"
    cut.write_text("".join(ln + "\n" for ln in whole))
    frames = list(can.CanutilsLogReader(str(cut)))
    assert frames and frames[-1].timestamp >= t_kill - 1.0, (frames[-1].timestamp, t_kill)
    # the events file holds whole JSON lines (at most a torn last one); whether the window had
    # an event depends on where the shared bench stream is, so only their form is checked here
    ev = files["events"].read_text()
    ev_lines = ev.splitlines() if ev.endswith("\n") else ev.splitlines()[:-1]
    for ln in ev_lines:
        json.loads(ln)


def _listening(port: int) -> bool:
    import socket
    with socket.socket() as sk:
        sk.settimeout(0.2)
        return sk.connect_ex(("127.0.0.1", port)) == 0


def test_kill9_while_recording_zenoh_jsonl(tmp_path):
    from hydrotwin.adapters.zenoh.jsonl_recording import read_recording as read_jsonl

    ep = f"tcp/127.0.0.1:{free_port()}"
    rec, ev = tmp_path / "rx.jsonl", tmp_path / "ev.jsonl"
    proc = subprocess.Popen(HYDROTWIN + ["serve", "--from", "zenoh:hydraulics/**/telemetry", "--record",
                                         str(rec), "--events", str(ev), "--quiet", "--zenoh-listen", ep],
                            cwd=REPO, stderr=subprocess.PIPE, text=True)
    # a client session needs its router up: start the bench once serve listens
    port = int(ep.rsplit(":", 1)[1])
    assert wait_until(lambda: _listening(port) or proc.poll() is not None, 120), "serve never listened"
    bench = subprocess.Popen(HYDROTWIN + ["bench", "--scenario", "sensor-faults", "--to",
                                          "zenoh:hydraulics/bench/arm/telemetry", "--duration", "60",
                                          "--batch", "10", "--wait-subscriber", "30", "--zenoh-mode", "client",
                                          "--zenoh-connect", ep], cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_until(lambda: rec.exists() and rec.stat().st_size > 100_000, 60)
        time.sleep(3.0)
    finally:
        t_kill = time.time()
        proc.kill()
        proc.communicate(timeout=30)
        bench.kill()
        bench.communicate(timeout=30)
    text = rec.read_bytes()
    cut = tmp_path / "whole.jsonl"
    cut.write_bytes(text if text.endswith(b"\n") else text[: text.rfind(b"\n") + 1])
    got, damage = read_jsonl(cut)
    assert got and not damage
    assert got[-1].rt >= t_kill - 1.0, (got[-1].rt, t_kill)
