"""serve and demo end to end in one process on python-can's virtual bus: TWIN_STATE frames back
on the bus at 10 Hz, the demo's files, and the Zenoh state/alarm topics."""

import argparse
import json
import os
import subprocess
import sys

import can
import pytest

from hydrotwin.adapters.rig.runner import Bench, CanEncoder
from hydrotwin.adapters.can.codec import decode_twin_state
from hydrotwin.adapters.can.layout import LAYOUT, TWIN_STATE
from hydrotwin.adapters.cli.commands.serve_cmd import Service
from hydrotwin.adapters.rig.scenario_files import load_builtin
from serve_util import serve_bench
from hydrotwin.twin.envelope import FLAG_BITS

FLAG_LEAKAGE = FLAG_BITS["leakage"]


def _args(addr, tmp, **kw):
    ns = dict(sources=[addr], targets=[addr], config=None, baseline=None, save_baseline=None,
              events=str(tmp / "events.jsonl"), rrd=None, summary=None, node=None, viewer=None,
              record=str(tmp / "telemetry.log"), duration=None, queue=1_000_000, quiet=True,
              zenoh_config=None, zenoh_mode="peer", zenoh_listen=None, zenoh_connect=None)
    ns.update(kw)
    return argparse.Namespace(**ns)


def test_serve_publishes_twin_state_on_the_bus_it_reads(tmp_path):
    addr = f"can:virtual:serve-test-{os.getpid()}"
    svc = Service(_args(addr, tmp_path), wall_watchdog=False)
    listener = can.Bus(interface="virtual", channel=addr.split(":", 2)[2])
    bus = can.Bus(interface="virtual", channel=addr.split(":", 2)[2], preserve_timestamps=True)
    bench = Bench(None, load_builtin("seal-failure"), seed=2)
    enc = CanEncoder(1, start_time=1.8e9)
    states = []

    summary = serve_bench(svc, bench, enc, bus, 75.0)
    while (m := listener.recv(0.0)) is not None:
        if m.arbitration_id == LAYOUT[TWIN_STATE].frame_id(1):
            states.append(decode_twin_state(m))
    listener.shutdown()
    bus.shutdown()
    assert summary["samples"] == 75_000 and summary["rejected"].get("queue_full", 0) == 0
    # 10 Hz of twin time, seq counting and wrapping
    assert abs(len(states) - 750) <= 5
    assert all((b.seq - a.seq) % 256 == 1 for a, b in zip(states, states[1:]))
    late = states[-50:]
    # eta_v at the present pump pressure: about 0.92 loaded, near 1 with the pump unloaded
    assert all(0.85 < s.eta_v <= 1.0 and 0.8 < s.eta_m < 0.95 for s in late)
    assert all(s.flags & FLAG_LEAKAGE for s in late)  # the seal failed at 60 s
    assert not any(s.flags & FLAG_LEAKAGE for s in states[100:550])  # healthy 10-55 s
    # TWIN_STATE carries C_t at 40 C: about 20x the healthy 1e-12 at the end
    assert 1.5e-11 < late[-1].leak_coeff_m3_per_s_pa < 2.5e-11
    # and the raw telemetry was recorded frame for frame
    n = sum(1 for _ in can.LogReader(str(tmp_path / "telemetry.log")))
    assert n == enc.frames


@pytest.mark.slow
def test_demo_writes_its_files_and_finds_the_seal_failure(tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "hydrotwin", "demo", "--out", str(out),
                        "--duration", "75"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert "leakage" in r.stdout and "rerun" in r.stdout
    for f in ("twin.rrd", "events.jsonl", "telemetry.log", "summary.json"):
        assert (out / f).stat().st_size > 0, f
    s = json.loads((out / "summary.json").read_text())
    assert s["actuators"]["node1"]["alarms"].get("leakage", 0) >= 1
    assert not s["actuators"]["node1"]["alarms"].get("stale")
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert any(e["kind"] == "leakage" and e["severity"] == "alarm" for e in events)
    rerun = os.path.join(os.path.dirname(sys.executable), "rerun")
    v = subprocess.run([rerun, "rrd", "verify", str(out / "twin.rrd")], capture_output=True,
                       text=True, env={**os.environ, "RERUN_ANALYTICS": "0"}, timeout=120)
    assert v.returncode == 0, v.stderr
    # the recorded telemetry replays to the same verdict
    rp = subprocess.run([sys.executable, "-m", "hydrotwin", "replay", str(out / "telemetry.log"),
                         "--fast", "--quiet", "--summary", str(tmp_path / "rs.json")],
                        capture_output=True, text=True, timeout=600)
    assert rp.returncode == 0, rp.stderr
    rs = json.loads((tmp_path / "rs.json").read_text())
    a, b = rs["actuators"]["node1"], s["actuators"]["node1"]
    assert a["alarms"] == b["alarms"] and a["leak_coeff_40c"] == b["leak_coeff_40c"]
