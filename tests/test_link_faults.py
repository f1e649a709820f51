"""The link goes away and comes back (issue #6): CAN bus lost and reopened, Zenoh router restarted.

(a) CAN on this host: python-can's virtual bus cannot fail, so a real loopback udp_multicast bus
    has its socket closed underneath the running service (a real receive error), and reopening it
    is made to fail for 1 s (an interface that is absent: the one simulated part). The service
    logs one ``bus lost`` and one ``bus back`` line, backs off between reopen attempts, raises
    stale (events file and the Rerun events TextLog), clears it when frames flow again, and the
    first frame after the fault ends arrives within 2 s. (The real thing, ``ip link set vcan0
    down``, runs in the SocketCAN VM: tests/vcan/test_vcan_link.py.)
(b) Zenoh: a router process (benchmarks/zenoh_router.py), ``hydrotwin serve`` and ``hydrotwin bench``
    as client processes; the router is killed with SIGKILL and restarted on the same port after
    1 s. Both clients reconnect, data resumes within 2 s of the restart, and what the bench
    published is in serve's recording but for one contiguous run put while the router was gone.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import rerun as rr

from hydrotwin.adapters.can.recordings import read_recording
from hydrotwin.adapters.cli.commands import serve_cmd
from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.zenoh.jsonl_recording import read_recording as read_jsonl
from hydrotwin.twin.actuator import TwinConfig
from zenoh_util import free_port, wait_until

REPO = Path(__file__).resolve().parents[1]
HYDROTWIN = [sys.executable, "-m", "hydrotwin"]
RESUME_S = 2.0  # the requirement: data again within 2 s of the link coming back


def events_of(path: Path) -> list[dict]:
    return [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]


def stale_events(events: list[dict], actuator: str) -> list[str]:
    return [e["state"] for e in events if e["kind"] == "stale" and e["actuator"] == actuator]


STALE_S = TwinConfig().stale_s  # the silence before stale


def silences(rts: list[float], stale_s: float) -> tuple[int, int]:
    """Gaps in received times that must raise stale (longer than ``stale_s`` by more than a
    10 Hz tick and scheduling jitter) and that may (longer than ``stale_s`` less the jitter)."""
    gaps = [b - a for a, b in zip(rts, rts[1:])]
    return sum(g > stale_s + 0.25 for g in gaps), sum(g > stale_s - 0.15 for g in gaps)


def rrd_event_texts(path: Path) -> list[str]:
    """Every TextLog text under an ``.../events`` entity of a Rerun recording."""
    out: list[str] = []
    for chunk in rr.chunk.RrdReader(str(path)).stream():
        if not chunk.entity_path.endswith("/events"):
            continue
        d = chunk.to_record_batch().to_pydict()
        for col, vals in d.items():
            if col.endswith(":text"):
                out += [v[0] if isinstance(v, list) else v for v in vals if v]
    return out


def serve_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    serve_cmd.add_arguments(p)
    return p.parse_args(argv)


# ------------------------------------------------------------------------------ (a) CAN

def test_can_bus_lost_and_back_udp_multicast(tmp_path, capfd):
    addr = f"can:udp_multicast:239.74.166.{100 + free_port() % 100}"
    events, rrd, rec, summ = (tmp_path / n for n in ("ev.jsonl", "run.rrd", "rx.log", "s.json"))
    svc = serve_cmd.Service(serve_args(["--from", addr, "--events", str(events), "--rrd", str(rrd),
                                        "--record", str(rec), "--quiet"]))
    src = svc.sources[0]
    real_open, attempts, gone = src._open, [], threading.Event()

    def open_unless_gone(address, **kw):  # the simulated part: the interface is absent for a while
        attempts.append(time.monotonic())
        if gone.is_set():
            raise UserError(f"{address}: cannot open: No such device (simulated)")
        return real_open(address, **kw)

    src._open = open_unless_gone
    out: dict = {}
    th = threading.Thread(target=lambda: out.update(svc.run()), daemon=True)
    th.start()
    bench = subprocess.Popen(HYDROTWIN + ["bench", "--scenario", "nominal", "--to", addr,
                                          "--duration", "7", "--seed", "2"],
                             cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_until(lambda: svc.threads[0].received > 2000, 60), "no frames arrived"
        time.sleep(1.0)
        gone.set()
        t_down = time.time()
        src.bus.socket.close()  # a real receive error on a real bus
        time.sleep(1.0)
        gone.clear()
        t_up = time.time()
        _, berr = bench.communicate(timeout=60)
        assert bench.returncode == 0, berr
        time.sleep(1.0)  # silence after the bench: stale again (end of data)
    finally:
        if bench.poll() is None:
            bench.kill()
        svc.stop.set()
        th.join(timeout=60)
    assert not th.is_alive() and out
    serve_cmd.write_json(summ, out)
    err = capfd.readouterr().err
    assert err.count("bus lost") == 1 and err.count("bus back") == 1, err
    assert out["outages"] == 1 and src.reconnects == 1
    # backoff: reopen attempts while absent, spaced 0.1 s doubling, capped at 1 s
    gaps = [b - a for a, b in zip(attempts, attempts[1:])]
    assert len(attempts) >= 3, attempts
    assert all(b >= 0.9 * a for a, b in zip(gaps, gaps[1:])), gaps
    assert max(gaps) <= src.backoff_max + 0.5, gaps

    msgs, damage = read_recording(rec)
    assert not damage
    ts = [m.timestamp for m in msgs]
    assert ts == sorted(ts)
    assert not [t for t in ts if t_down + 0.05 < t < t_up], "frames while the socket was closed"
    after = [t for t in ts if t >= t_up]
    assert after and after[0] - t_up < RESUME_S, (after[:1], t_up)
    assert out["received"] == len(msgs)  # the recorder saw every frame received
    # the gap: stale raised during the outage, cleared when frames came back, raised at the end
    ev = events_of(events)
    assert stale_events(ev, "node1")[:2] == ["raised", "cleared"], ev
    texts = rrd_event_texts(rrd)
    assert any(t.startswith("stale raised") for t in texts), texts
    assert any(t.startswith("stale cleared") for t in texts), texts
    verify = subprocess.run([str(Path(sys.executable).with_name("rerun")), "rrd", "verify", str(rrd)],
                            capture_output=True, text=True, timeout=120)
    assert verify.returncode == 0, verify.stderr


# ------------------------------------------------------------------------------ (b) Zenoh

def start_router(port: int) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, str(REPO / "benchmarks" / "zenoh_router.py"), str(port)],
                         cwd=REPO, stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    return p


def contiguous_loss(sent: list[bytes], got: list[bytes]) -> tuple[int, int]:
    """(start, length) of the one run of ``sent`` missing from ``got``; AssertionError if
    ``got`` is not ``sent`` with at most one contiguous run taken out."""
    i = 0
    while i < len(got) and got[i] == sent[i]:
        i += 1
    n = len(sent) - len(got)
    assert n >= 0 and got[i:] == sent[i + n:], "lost or reordered beyond one contiguous run"
    return i, n


@pytest.mark.slow
def test_zenoh_router_killed_and_restarted(tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    client = ["--zenoh-mode", "client", "--zenoh-connect", ep]
    ev, summ, rec, sent = (tmp_path / n for n in ("ev.jsonl", "s.json", "rx.jsonl", "sent.jsonl"))
    router = start_router(port)
    serve = bench = None
    try:
        serve = subprocess.Popen(HYDROTWIN + ["serve", "--from", "zenoh:hydraulics/**/telemetry",
                                              "--to", "zenoh:hydraulics/**/twin", "--events", str(ev),
                                              "--summary", str(summ), "--record", str(rec), "--quiet",
                                              *client], cwd=REPO, stderr=subprocess.PIPE, text=True)
        assert wait_until(rec.exists, 60)
        bench = subprocess.Popen(HYDROTWIN + ["bench", "--scenario", "nominal", "--to",
                                              "zenoh:hydraulics/bench/arm/telemetry", "--duration", "8",
                                              "--batch", "10", "--record", str(sent),
                                              "--wait-subscriber", "30", *client],
                                 cwd=REPO, stderr=subprocess.PIPE, text=True)
        assert wait_until(lambda: rec.stat().st_size > 20_000, 60), "no telemetry arrived"
        time.sleep(1.5)
        router.send_signal(signal.SIGKILL)
        router.wait(timeout=10)
        t_kill = time.time()
        time.sleep(1.0)
        router = start_router(port)
        t_restart = time.time()
        _, berr = bench.communicate(timeout=90)
        assert bench.returncode == 0, berr
        time.sleep(1.5)
        serve.send_signal(signal.SIGTERM)
        _, serr = serve.communicate(timeout=60)
        assert serve.returncode == 0, serr
    finally:
        for p in (bench, serve, router):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    got, dmg = read_jsonl(rec)
    put, _ = read_jsonl(sent)
    assert not dmg
    start, n_lost = contiguous_loss([r.payload for r in put], [r.payload for r in got])
    assert 0 < n_lost < len(put) // 2
    lost_rt = [r.rt for r in put[start:start + n_lost]]
    assert t_kill - 0.5 < lost_rt[0] and lost_rt[-1] < t_restart + RESUME_S, (lost_rt[0], lost_rt[-1])
    after = [r.rt for r in got if r.rt >= t_restart]
    assert after and after[0] - t_restart < RESUME_S, (after[:1], t_restart)
    s = json.loads(summ.read_text())
    assert s["received"] == len(got) and "queue_full" not in s["rejected"], s
    states = stale_events(events_of(ev), "bench/arm")
    # stale says where the telemetry fell silent: the outage, and any stall of the bench or of
    # the service itself on a loaded host (both record a gap in what was received), and the
    # silence after the bench's end (a raise left standing)
    assert states == ["raised", "cleared"] * (len(states) // 2) + ["raised"] * (len(states) % 2), states
    episodes = states.count("raised") - (states[-1] == "raised")
    must, may = silences([r.rt for r in got], STALE_S)
    assert 1 <= must <= episodes <= may, (states, must, may)
