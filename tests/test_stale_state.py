"""Stale is state: while an actuator's input is silent the twin says so in its outputs.

The twin judges silence itself (``Twin.tick(now)`` with the service's clock; serve calls it
about ten times a second): stale is raised once, and every state period of the silence is an
output with the stale flag and the last estimate held. The sinks only pass it on: TWIN_STATE
frames keep coming at 10 Hz with the stale bit (a real python-can virtual bus), the Zenoh state
message and the queryable carry it in ``flags`` and ``active`` (real loopback sessions). The
clock here is a number the test advances, not the wall clock: nothing is timed.
"""

from __future__ import annotations

import json
import math

import can
import numpy as np
import pytest

from hydrotwin.adapters.can.codec import decode_twin_state
from hydrotwin.adapters.runtime.pipeline import Pipeline
from hydrotwin.adapters.runtime.sinks import CanTwinStateSink, EventsFileSink, ZenohStateSink
from hydrotwin.adapters.zenoh.session import open_session
from hydrotwin.twin.actuator import Twin
from hydrotwin.twin.envelope import FLAG_BITS
from hydrotwin.twin.params import Params
from hydrotwin.twin.sample import SENSORS

from zenoh_util import pair_options, wait_until

STALE = FLAG_BITS["stale"]
T0 = 100.0


def samples(n: int, start: int, seed: int = 0):
    """(seq mod 256, t, values): a machine holding a load, 1 kHz, from sample ``start``."""
    rng = np.random.default_rng(seed + start)
    k = np.arange(start, start + n)
    base = {"p_pump_pa": 150e5, "p_cyl_pa": 100e5, "p_tank_pa": 2e5, "x_m": 0.2,
            "q_pump_m3_per_s": 40 / 60000, "valve_cmd": 0.0, "t_oil_c": 40.0,
            "n_shaft_rad_per_s": 157.0, "tq_shaft_nm": 60.0}
    noise = {"p_pump_pa": 0.5e5, "p_cyl_pa": 0.5e5, "p_tank_pa": 0.1e5, "x_m": 5e-5,
             "q_pump_m3_per_s": 0.4 / 60000, "valve_cmd": 0.0, "t_oil_c": 0.1,
             "n_shaft_rad_per_s": 0.1, "tq_shaft_nm": 0.2}
    v = np.column_stack([base[s] + noise[s] * rng.standard_normal(n) for s in SENSORS])
    return k % 256, T0 + k * 1e-3, v


def run_silence(twin_or_pipe, now0: float, seconds: float, step: float = 0.1):
    """Ticks every ``step`` of the caller's clock over a silence; all outputs."""
    out = []
    for i in range(1, int(round(seconds / step)) + 1):
        out += twin_or_pipe.tick(now0 + i * step)
    return out


def test_the_twin_outputs_stale_at_10_hz_while_silent_and_clears_on_data():
    twin = Twin(Params())
    outs = twin.feed_arrays("node1", *samples(3000, 0))
    assert outs and outs[-1].estimate is not None
    last_t, est = twin.actuators["node1"].last_t, outs[-1].estimate
    assert twin.tick(1000.0) == []  # the samples so far were heard at 1000.0
    assert run_silence(twin, 1000.0, 0.5) == []  # 0.5 s of silence: not stale yet
    got = run_silence(twin, 1000.5, 2.5)
    times = np.array([o.block.t_s for o in got])
    # one output per 0.1 s of twin time, on its grid, from stale_s after the last sample
    assert np.allclose(np.diff(times), 0.1) and len(got) == 25
    assert times[0] > last_t + 0.5 and times[-1] == pytest.approx(last_t + 3.0, abs=0.1)
    assert all(o.flags & STALE and o.block.received == 0 and o.estimate is est for o in got)
    events = [e for o in got for e in o.events]
    assert [(e.kind, e.state) for e in events] == [("stale", "raised")]
    # data again: the next block clears it
    outs = twin.feed_arrays("node1", *samples(100, 6000))
    assert [(e.kind, e.state) for o in outs for e in o.events] == [("stale", "cleared")]
    assert not outs[-1].flags & STALE
    assert twin.tick(1003.1) == [] and twin.tick(1003.2) == []  # heard: not stale


def test_the_end_of_the_stream_is_no_resumption():
    """A partial block held when the input fell silent is flushed at the stop: its samples are
    from before the silence, so stale stays raised (it once cleared at a time before its raise,
    "telemetry resumed" with nothing resumed); fresh samples after that do clear it."""
    twin = Twin(Params())
    twin.feed_arrays("node1", *samples(3010, 0))  # 150 blocks and 10 samples of the next
    twin.tick(1000.0)
    raised = [e for o in run_silence(twin, 1000.0, 2.0) for e in o.events]
    assert [(e.kind, e.state) for e in raised] == [("stale", "raised")]
    flushed = twin.flush()
    assert flushed and all(o.flags & STALE for o in flushed)
    assert [e for o in flushed for e in o.events if e.kind == "stale"] == []
    outs = twin.feed_arrays("node1", *samples(100, 6000))
    cleared = [e for o in outs for e in o.events if e.kind == "stale"]
    assert [e.state for e in cleared] == ["cleared"] and cleared[0].t > raised[0].t


def test_ticks_never_burst_after_a_stalled_caller():
    twin = Twin(Params())
    twin.feed_arrays("node1", *samples(1000, 0))
    twin.tick(0.0)
    got = twin.tick(60.0)  # the service's loop stalled for a minute
    assert 1 <= len(got) <= 50 and [e.state for o in got for e in o.events] == ["raised"]
    assert all(o.flags & STALE for o in got)


def test_twin_state_frames_keep_coming_with_the_stale_bit_and_zenoh_state_says_stale(tmp_path):
    listen, connect = pair_options()
    tx = can.Bus(interface="virtual", channel="stale-state", receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel="stale-state", receive_own_messages=False)
    states: list[dict] = []
    with open_session(listen) as s_twin, open_session(connect) as s_obs:
        sub = s_obs.declare_subscriber("hydraulics/bench/node1/twin/state",
                                       lambda smp: states.append(json.loads(bytes(smp.payload.to_bytes()))))
        zsink = ZenohStateSink(s_twin)
        pipe = Pipeline(Twin(Params()), [CanTwinStateSink(tx, owns_bus=False), zsink,
                                         EventsFileSink(tmp_path / "ev.jsonl")])
        try:
            from hydrotwin.adapters.runtime.decode import SampleColumns

            def push(n, start):
                seq, t, v = samples(n, start)
                pipe.push(SampleColumns("node1", seq, t, v, np.zeros(v.shape, bool), "seq"))

            def frames():
                out = []
                while (m := rx.recv(timeout=0.0)) is not None:
                    out.append(decode_twin_state(m))
                return [f for f in out if f is not None]

            push(2000, 0)
            live = frames()
            assert len(live) == 20 and not any(f.flags & STALE for f in live)  # 10 Hz of 2 s
            pipe.tick(50.0)
            run_silence(pipe, 50.0, 3.0)  # the input silent for 3 s
            silent = frames()
            assert len(silent) == 25 and all(f.flags & STALE for f in silent)
            assert wait_until(lambda: any("stale" in st["active"] for st in states))
            last = [st for st in states if "stale" in st["active"]][-1]
            assert last["flags"] & STALE and last["actuator"] == "node1"
            replies = list(s_obs.get("hydraulics/bench/node1/twin/state", timeout=5.0))
            (body,) = [json.loads(bytes(r.ok.payload.to_bytes())) for r in replies if r.ok is not None]
            assert "stale" in body["active"] and body["flags"] & STALE
            assert [a["state"] for a in body["recent_alarms"] if a["kind"] == "stale"] == ["raised"]

            n = len(states)  # before the data: its states may arrive while the frames are read
            push(1000, 6000)  # data again
            back = frames()
            assert back and not any(f.flags & STALE for f in back)
            assert wait_until(lambda: any("stale" not in st["active"] for st in states[n:]))
            assert "stale" not in states[-1]["active"]
        finally:
            pipe.finish()
            sub.undeclare()
            tx.shutdown()
            rx.shutdown()
    ev = [json.loads(x) for x in (tmp_path / "ev.jsonl").read_text().splitlines()]
    assert [(e["kind"], e["state"]) for e in ev if e["kind"] == "stale"] == [("stale", "raised"),
                                                                         ("stale", "cleared")]
