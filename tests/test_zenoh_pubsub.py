"""Real Zenoh sessions on loopback (scouting off): telemetry publish -> subscribe -> decode."""

import json
import math
import subprocess
import sys
import textwrap

import pytest

from hydrotwin.adapters.zenoh import binary_batch
from hydrotwin.adapters.zenoh.session import open_session
from hydrotwin.adapters.zenoh.telemetry import (
    FIELDS, JsonPublishers, TelemetryDecoder, ZenohTelemetryPublisher, ZenohTelemetrySource, json_bytes,
    publish_json,
)
from hydrotwin.twin.sample import Sample
from zenoh_util import pair_options


def make_sample(i: int, actuator: str = "m1/boom") -> Sample:
    return Sample(t_s=0.01 * i, seq=i, p_pump_pa=150e5 + 1234.5 * i, p_cyl_pa=148e5,
                  p_tank_pa=1.1e5, x_m=0.0001 * i, q_pump_m3_per_s=45.0 / 60000, valve_cmd=0.5,
                  t_oil_c=40.0 + 0.001 * i, n_shaft_rad_per_s=157.08, tq_shaft_nm=87.3,
                  actuator=actuator)


def assert_close(a: Sample, b: Sample) -> None:
    assert (a.seq, a.actuator, a.fault) == (b.seq, b.actuator, b.fault)
    assert abs(a.t_s - b.t_s) <= 1e-6
    for f in FIELDS:
        va, vb = getattr(a, f.attr), getattr(b, f.attr)
        assert abs(va - vb) <= (f.resolution / 2 * 1.001 + abs(va / f.to_si) * 1e-14) * f.to_si


def drain(src, n, timeout_s=10.0):
    out = []
    while len(out) < n:
        rec = src.recv(timeout_s)
        if rec is None:
            break
        out.append(rec)
    return out


def test_round_trip_two_sessions_one_process():
    listen, connect = pair_options()
    with ZenohTelemetrySource(listen) as src, ZenohTelemetryPublisher(connect) as sink:
        assert sink.wait_matching("m1/boom", 10)
        sent = [make_sample(i) for i in range(200)]
        for s in sent:
            sink.send(s)
        recs = drain(src, len(sent))
    assert len(recs) == 200
    assert all(r.key == "hydraulics/m1/boom/telemetry" for r in recs)
    d = TelemetryDecoder()
    got = [s for r in recs for s in d.decode_record(r)]
    assert d.rejected_total == 0 and len(got) == 200
    for a, b in zip(sent, got):
        assert_close(a, b)
    assert recs == sorted(recs, key=lambda r: r.rt)


@pytest.mark.parametrize("layout", ["rows", "columns", "binary"])
def test_batched_arrays_for_a_fleet(layout):
    listen, connect = pair_options()
    fleet = [f"m{m}/a{a}" for m in range(3) for a in range(2)]
    with ZenohTelemetrySource(listen) as src, ZenohTelemetryPublisher(connect, layout=layout) as sink:
        assert all(sink.wait_matching(act, 10) for act in fleet)
        batch = [make_sample(i, act) for i in range(10) for act in fleet]
        sink.send_batch(batch)
        recs = drain(src, len(fleet))
    assert sorted(r.key for r in recs) == sorted(f"hydraulics/{a}/telemetry" for a in fleet)
    if layout == "binary":
        assert all(binary_batch.is_binary(r.payload) for r in recs)
    else:
        shape = list if layout == "rows" else dict
        assert all(isinstance(json.loads(r.payload), shape) for r in recs)
    d = TelemetryDecoder()
    got = [s for r in recs for s in d.decode_record(r)]
    cols = [TelemetryDecoder().decode_columns(r.key, r.payload) for r in recs]
    assert sum(map(len, cols)) == 60
    assert len(got) == 60 and d.rejected_total == 0
    for act in fleet:
        mine = [s for s in got if s.actuator == act]
        assert [s.seq for s in mine] == list(range(10))
        for s in mine:
            assert_close(make_sample(s.seq, act), s)


def test_bad_payloads_over_the_wire_are_counted_not_fatal():
    listen, connect = pair_options()
    key = "hydraulics/m1/boom/telemetry"
    bad = [b"{", b'{"seq":1,"t":NaN}', b"x" * (10 * 1024 * 1024), b'{"t":1}', b"\xff\xfe",
           b'{"seq":1,"t":1,"x_mm":1e999}']
    with ZenohTelemetrySource(listen) as src, ZenohTelemetryPublisher(connect) as sink:
        assert sink.wait_matching(key=key)
        for p in bad:
            sink.put_raw(key, p)
        sink.send(make_sample(7))
        recs = drain(src, len(bad) + 1, timeout_s=20)
    assert len(recs) == len(bad) + 1
    assert len(recs[2].payload) == 10 * 1024 * 1024  # arrived whole, then refused unparsed
    d = TelemetryDecoder()
    got = [s for r in recs for s in d.decode_record(r)]
    assert [s.seq for s in got] == [7]
    assert d.rejected == {"invalid_json": 1, "nan_or_infinity": 1, "too_large": 1,
                          "missing_seq": 1, "not_utf8": 1, "huge_number": 1}


def test_publish_json_twin_state_and_alarm():
    listen, connect = pair_options()
    with ZenohTelemetrySource(listen, "hydraulics/*/*/twin/*") as src, open_session(connect) as s:
        pub_probe = s.declare_publisher("hydraulics/m1/boom/twin/state")
        from zenoh_util import wait_until
        assert wait_until(lambda: pub_probe.matching_status)
        publish_json(s, "hydraulics/m1/boom/twin/state", {"t": 1.0, "eta_v": 0.93, "x": math.nan})
        publish_json(s, "hydraulics/m1/boom/twin/alarm", {"alarm": "leak", "level": (1, 2)})
        pub_probe.undeclare()
        recs = drain(src, 2)
    assert [r.key for r in recs] == ["hydraulics/m1/boom/twin/state", "hydraulics/m1/boom/twin/alarm"]
    assert json.loads(recs[0].payload) == {"t": 1.0, "eta_v": 0.93, "x": None}
    assert json.loads(recs[1].payload) == {"alarm": "leak", "level": [1, 2]}


def test_json_publishers_put_what_publish_json_puts():
    """The state sink's declared publishers: the same JSON values and encoding as publish_json,
    one publisher per key, undeclared on close."""
    listen, connect = pair_options()
    with ZenohTelemetrySource(listen, "hydraulics/*/*/twin/*") as src, open_session(connect) as s:
        out = JsonPublishers(s)
        probe = s.declare_publisher("hydraulics/m1/boom/twin/state")
        from zenoh_util import wait_until
        assert wait_until(lambda: probe.matching_status.matching)
        probe.undeclare()
        out.put("hydraulics/m1/boom/twin/state", {"t": 1.0, "eta_v": 0.93, "x": math.nan})
        out.put("hydraulics/m1/boom/twin/state", {"t": 1.1, "big": 2**70, "v": -math.inf})
        out.put("hydraulics/m1/boom/twin/alarm", {"alarm": "leak", "level": (1, 2)})
        assert len(out._pubs) == 2
        recs = drain(src, 3)
        out.close()
        assert not out._pubs
    assert [json.loads(r.payload) for r in recs] == [
        {"t": 1.0, "eta_v": 0.93, "x": None}, {"t": 1.1, "big": 2**70, "v": None},
        {"alarm": "leak", "level": [1, 2]}]


def test_json_bytes_are_the_standard_librarys_values():
    """orjson (where installed) writes the values json.dumps would, floats to the last bit."""
    import numpy as np

    rng = np.random.default_rng(5)
    vals = np.concatenate([rng.standard_normal(500) * 10.0 ** rng.integers(-15, 15, 500),
                           [0.0, -0.0, 5e-324, 1e-5, 1e16, 1e22, 0.1]])
    obj = {"x": [float(v) for v in vals], "n": np.float64(0.25), "bad": [math.nan, math.inf]}
    got = json.loads(json_bytes(obj))
    assert got["x"] == [float(v) for v in vals] and got["n"] == 0.25 and got["bad"] == [None, None]
    assert json.loads(json_bytes(obj)) == json.loads(json.dumps(
        {"x": [float(v) for v in vals], "n": 0.25, "bad": [None, None]}))


def test_json_bytes_of_a_state_are_its_sanitised_copys():
    """A state as the sink sends it (NaN, infinities, tuples, nested lists, big and small
    numbers) gives the same bytes whether orjson takes it whole or after the sanitiser."""
    orjson = pytest.importorskip("orjson")
    from hydrotwin.adapters.zenoh.telemetry import _jsonable

    state = {"t": 12.345678, "actuator": "m1/boom", "eta_v": math.nan, "x_mm": -math.inf,
             "flags": 5, "active": ["leak", "stale"], "pair": (1.5, None), "nested": {"a": [math.nan, 1e-5]},
             "big": 2**63 - 1, "tiny": 5e-324, "neg0": -0.0, "ok": True}
    assert json_bytes(state) == orjson.dumps(_jsonable(state))
    assert json.loads(json_bytes(state)) == json.loads(json.dumps(_jsonable(state), allow_nan=False))
    assert json_bytes({1: 2, "b": 2**70}) == json.dumps({"1": 2, "b": 2**70}, separators=(",", ":")).encode()


PUBLISHER = textwrap.dedent("""
    import sys
    from hydrotwin.adapters.zenoh.session import SessionOptions
    from hydrotwin.adapters.zenoh.telemetry import ZenohTelemetryPublisher
    from hydrotwin.twin.sample import Sample
    ep, n = sys.argv[1], int(sys.argv[2])
    with ZenohTelemetryPublisher(SessionOptions(mode="client", connect=(ep,))) as sink:
        if not sink.wait_matching("m9/arm", 20):
            sys.exit(4)
        for i in range(n):
            sink.send(Sample(t_s=i * 0.001, seq=i, x_m=i * 1e-4, p_pump_pa=1e5 * (i % 300),
                             actuator="m9/arm"))
        sink.send_batch([Sample(t_s=1.0, seq=n + k, actuator="m9/arm") for k in range(3)])
    print("sent", n)
""")


def test_round_trip_between_two_processes():
    listen, _ = pair_options()
    ep = listen.listen[0]
    n = 500
    with ZenohTelemetrySource(listen) as src:
        proc = subprocess.Popen([sys.executable, "-c", PUBLISHER, ep, str(n)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            recs = drain(src, n + 1, timeout_s=30)
            out, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert proc.returncode == 0, err
    assert out.strip() == f"sent {n}"
    d = TelemetryDecoder()
    got = [s for r in recs for s in d.decode_record(r)]
    assert d.rejected_total == 0
    assert [s.seq for s in got] == list(range(n + 3))
    for s in got[:n]:
        assert s.x_m == pytest.approx(s.seq * 1e-4, abs=5e-7)
        assert s.p_pump_pa == pytest.approx(1e5 * (s.seq % 300), abs=50)
        assert s.actuator == "m9/arm"


def test_source_iteration_ends_on_idle_and_duration():
    listen, connect = pair_options()
    with ZenohTelemetrySource(listen, idle_s=0.3) as src, ZenohTelemetryPublisher(connect) as sink:
        assert sink.wait_matching("m1/boom")
        sink.send(make_sample(1))
        assert [r.key for r in src] == ["hydraulics/m1/boom/telemetry"]
    with ZenohTelemetrySource(listen, duration_s=0.2) as src:
        assert list(src) == []


def test_a_stopped_receiver_still_takes_what_arrived():
    """What a session has received when the service stops is taken, not dropped: the receive
    thread, once stopped, drains its source before it ends."""
    import time

    from hydrotwin.adapters.runtime.pipeline import ReceiveThread, RecordQueue

    listen, connect = pair_options()
    with ZenohTelemetrySource(listen) as src, ZenohTelemetryPublisher(connect) as sink:
        assert sink.wait_matching("m1/boom", 10)
        for i in range(300):
            sink.send(make_sample(i))
        deadline = time.monotonic() + 10
        while src._sub.try_recv() is None and time.monotonic() < deadline:  # the first is here
            time.sleep(0.01)
        time.sleep(0.5)  # and the rest with it (loopback)
        q = RecordQueue(1000)
        th = ReceiveThread("zenoh", src.recv, q, "zenoh")
        th.stop_flag.set()  # stopped before it ever ran
        th.run()
    assert th.received == 299 and q.qsize() == 299 and th.dropped == 0
    seqs = [s.seq for _, r in q.drain() for s in TelemetryDecoder().decode_record(r)]
    assert seqs == list(range(1, 300))
