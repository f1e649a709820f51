"""Telemetry JSON contract: decoding into SI Samples, every reject reason, encoder round trip."""

import dataclasses
import json
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hydrotwin.adapters.zenoh import binary_batch
from hydrotwin.adapters.zenoh.telemetry import (
    FIELDS, KNOWN_KEYS, MAX_PAYLOAD_BYTES, REJECT_REASONS, SENSOR_RANGES, T_RESOLUTION_S, TelemetryDecoder, encode_samples,
    sample_to_obj, telemetry_key,
)
from hydrotwin.twin.sample import SENSOR_BITS, Sample

KEY = "hydraulics/m1/boom/telemetry"
GOOD = {"seq": 17, "t": 12.345, "p_pump_bar": 151.2, "p_cyl_bar": 148.9, "p_tank_bar": 1.1,
        "x_mm": 212.5, "q_pump_lpm": 45.1, "valve_pct": -50.0, "t_oil_c": 40.2,
        "n_rpm": 1500.0, "tq_nm": 87.3}


def _binary(n=1, t=1.0, fault=0, version=1, flags=None, reserved=0) -> bytes:
    """A binary batch of ``n`` copies of GOOD (seq 0..n-1, time ``t``), its header written by
    hand (the layout of ``binary_batch``'s docstring) so that it can be made wrong."""
    has_fault = bool(fault) if flags is None else bool(flags & 1)
    head = binary_batch.MAGIC + struct.pack("<BBHII", version, int(has_fault) if flags is None else flags,
                                            reserved, n, 0)
    edge = np.array([[GOOD[f.wire] for f in FIELDS]] * n, dtype="<f8")
    body = (np.arange(n, dtype="<u8").tobytes() + np.full(n, t, "<f8").tobytes()
            + np.ascontiguousarray(edge.T).tobytes())
    return head + body + (np.full(n, fault, "<u2").tobytes() if has_fault else b"")


def dec(payload, key=KEY, **kw):
    d = TelemetryDecoder(**kw)
    if isinstance(payload, (dict, list)):
        payload = json.dumps(payload).encode()
    return d, d.decode(key, payload)


def test_good_sample_in_si():
    d, out = dec(GOOD)
    assert d.rejected_total == 0 and d.accepted == 1
    (s,) = out
    assert s.actuator == "m1/boom" and s.seq == 17 and s.t_s == 12.345
    assert s.p_pump_pa == pytest.approx(151.2e5, rel=1e-15)
    assert s.p_tank_pa == pytest.approx(1.1e5, rel=1e-15)
    assert s.x_m == pytest.approx(0.2125, rel=1e-15)
    assert s.q_pump_m3_per_s == pytest.approx(45.1e-3 / 60, rel=1e-15)
    assert s.valve_cmd == pytest.approx(-0.5)
    assert s.t_oil_c == pytest.approx(40.2)
    assert s.n_shaft_rad_per_s == pytest.approx(1500 * 2 * math.pi / 60)
    assert s.tq_shaft_nm == pytest.approx(87.3)
    assert s.fault == 0


def test_missing_and_null_are_dropouts_with_their_fault_bit():
    # the contract: a missing or null field is a dropout of that sensor
    obj = {"seq": 1, "t": 0.5, "p_pump_bar": None, "x_mm": 10}
    d, (s,) = dec(obj)
    assert math.isnan(s.p_pump_pa) and math.isnan(s.q_pump_m3_per_s)
    assert s.x_m == pytest.approx(0.01) and d.rejected_total == 0
    assert s.fault & SENSOR_BITS["p_pump_pa"] and s.fault & SENSOR_BITS["q_pump_m3_per_s"]
    assert not s.fault & SENSOR_BITS["x_m"]


def test_out_of_range_is_dropout_and_fault_bit():
    obj = dict(GOOD, p_cyl_bar=-5.0, t_oil_c=1e300, valve_pct=100.5)
    d, (s,) = dec(obj)
    assert math.isnan(s.p_cyl_pa) and math.isnan(s.t_oil_c) and math.isnan(s.valve_cmd)
    assert s.fault == SENSOR_BITS["p_cyl_pa"] | SENSOR_BITS["t_oil_c"] | SENSOR_BITS["valve_cmd"]
    assert s.p_pump_pa == pytest.approx(151.2e5)
    assert d.flagged["out_of_range"] == 3 and d.rejected_total == 0


def test_sender_fault_bits_blank_the_sensor():
    obj = dict(GOOD, fault=SENSOR_BITS["x_m"])
    _, (s,) = dec(obj)
    assert math.isnan(s.x_m) and s.fault == SENSOR_BITS["x_m"]


def test_unknown_keys_are_ignored_but_counted():
    d, (s,) = dec(dict(GOOD, humidity=3, extra={"a": 1}))
    assert s.seq == 17 and d.flagged["unknown_key"] == 2 and d.rejected_total == 0


def test_batch_keeps_good_objects():
    batch = [dict(GOOD, seq=i, t=i * 0.01) for i in range(5)]
    batch[2] = {"t": 1.0}  # missing seq
    batch.insert(3, "text")
    d, out = dec(batch)
    assert [s.seq for s in out] == [0, 1, 3, 4]
    assert d.rejected == {"missing_seq": 1, "not_object": 1}
    assert "[2]" in d.last_reject or "[3]" in d.last_reject


BIG_INT = "1" + "0" * 30
REJECTS = [
    (b"x" * (10 * 1024 * 1024), "too_large"),
    (b'{"seq":1,"t":1,"p_pump_bar":"\xff"}', "not_utf8"),
    (b"", "invalid_json"),
    (b'{"seq":1,"t":', "invalid_json"),
    (b"{'seq':1,'t':1}", "invalid_json"),
    (b'{"seq":1,"t":1}garbage', "invalid_json"),
    (b'{"seq":1,"t":NaN}', "nan_or_infinity"),
    (b'{"seq":1,"t":1,"p_pump_bar":Infinity}', "nan_or_infinity"),
    (b'{"seq":1,"t":1,"p_pump_bar":-Infinity}', "nan_or_infinity"),
    (b'{"seq":1,"t":1,"x_mm":1e400}', "huge_number"),
    (('{"seq":%s,"t":1}' % BIG_INT).encode(), "huge_number"),
    (('{"seq":1,"t":1,"x_mm":%s}' % ("9" * 5000)).encode(), "huge_number"),
    (b"[" * 200_000 + b"]" * 200_000, "too_deep"),
    (b'{"seq":1,"seq":2,"t":1}', "duplicate_key"),
    (b"42", "not_object"),
    (b'"text"', "not_object"),
    (b"null", "not_object"),
    (b"[1]", "not_object"),
    (b"[]", "empty_batch"),
    (b'{"t":1.0}', "missing_seq"),
    (b'{"seq":null,"t":1.0}', "missing_seq"),
    (b'{"seq":1}', "missing_t"),
    (b'{"seq":"1","t":1}', "wrong_type"),
    (b'{"seq":1.0,"t":1}', "wrong_type"),
    (b'{"seq":true,"t":1}', "wrong_type"),
    (b'{"seq":1,"t":"1"}', "wrong_type"),
    (b'{"seq":1,"t":1,"p_pump_bar":"150"}', "wrong_type"),
    (b'{"seq":1,"t":1,"p_pump_bar":false}', "wrong_type"),
    (b'{"seq":1,"t":1,"x_mm":[1]}', "wrong_type"),
    (b'{"seq":1,"t":1,"fault":"x"}', "wrong_type"),
    (b'{"seq":-1,"t":1}', "bad_seq"),
    (b'{"seq":18446744073709551616,"t":1}', "bad_seq"),
    (b'{"seq":1,"t":1e13}', "bad_t"),
    (b'{"seq":1,"t":1,"fault":1024}', "bad_fault"),
    # column batches: arrays of different lengths, a column that is not an array, none long
    (b'{"seq":[1,2],"t":[1.0]}', "column_length"),
    (b'{"seq":[1,2],"t":[1.0,1.1],"x_mm":[3]}', "column_length"),
    (b'{"seq":1,"t":[1.0]}', "wrong_type"),
    (b'{"seq":[],"t":[]}', "empty_batch"),
    (b'{"seq":[1],"t":[1.0],"p_pump_bar":["150"]}', "wrong_type"),
    (b'{"seq":[-1],"t":[1.0]}', "bad_seq"),
    (b'{"seq":[1],"t":[null]}', "missing_t"),
    # binary batches (binary_batch): the header and the size judged whole, t and fault per sample
    (_binary(version=2), "bad_header"),
    (_binary(flags=2), "bad_header"),
    (_binary(reserved=1), "bad_header"),
    (_binary()[:-1], "wrong_size"),
    (_binary() + b"\0", "wrong_size"),
    (_binary()[:10], "wrong_size"),
    (_binary(n=0), "empty_batch"),
    (_binary(t=math.nan), "missing_t"),
    (_binary(t=1e13), "bad_t"),
    (_binary(t=-math.inf), "bad_t"),
    (_binary(fault=512), "bad_fault"),
]


@pytest.mark.parametrize("payload,reason", REJECTS, ids=[r for _, r in REJECTS])
def test_rejects_by_reason(payload, reason):
    d, out = dec(payload)
    assert out == [] and d.rejected == {reason: 1}
    assert reason in REJECT_REASONS
    assert d.last_reject.startswith(KEY) and "\n" not in d.last_reject


def test_every_reason_is_exercised():
    assert {r for _, r in REJECTS} | {"bad_key", "batch_too_long"} == set(REJECT_REASONS)


def test_too_large_is_rejected_before_parsing():
    # exactly at the limit it is parsed (and here it is valid JSON padded with spaces)
    body = json.dumps(GOOD).encode()
    at_limit = body + b" " * (MAX_PAYLOAD_BYTES - len(body))
    d, out = dec(at_limit)
    assert len(out) == 1
    d, out = dec(at_limit + b" ")
    assert out == [] and d.rejected == {"too_large": 1}
    big = _binary(n=3)
    d, out = dec(big, max_bytes=len(big) - 1)
    assert out == [] and d.rejected == {"too_large": 1}
    assert len(dec(big, max_bytes=len(big))[1]) == 3


@pytest.mark.parametrize("payload", [[GOOD] * 11, _binary(n=11)], ids=["json", "binary"])
def test_batch_too_long(payload):
    d, out = dec(payload, max_batch=10)
    assert out == [] and d.rejected == {"batch_too_long": 1}


@pytest.mark.parametrize("payload", [GOOD, _binary()], ids=["json", "binary"])
@pytest.mark.parametrize("key", ["hydraulics/m1/telemetry", "hydraulics/m1/a/b/telemetry",
                                 "other/m1/a/telemetry", "hydraulics/m1/a/state"])
def test_bad_key(key, payload):
    d, out = dec(payload, key=key)
    assert out == [] and d.rejected == {"bad_key": 1}


def test_counters_accumulate_and_summary():
    d = TelemetryDecoder()
    for p in (b"{", b"{", b"[]", json.dumps(GOOD).encode()):
        d.decode(KEY, p)
    assert d.messages == 4 and d.accepted == 1 and d.rejected == {"invalid_json": 2, "empty_batch": 1}
    assert "invalid_json=2" in d.summary()


finite = st.floats(allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_crash(data):
    d = TelemetryDecoder()
    out = d.decode(KEY, data)
    assert d.accepted == len(out)


@settings(max_examples=200, deadline=None)
@given(st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
                    lambda c: st.lists(c, max_size=4) | st.dictionaries(
                        st.sampled_from(["seq", "t", "x_mm", "p_pump_bar", "fault", "zz"]), c,
                        max_size=6), max_leaves=20))
def test_random_json_never_crashes(obj):
    d = TelemetryDecoder()
    out = d.decode(KEY, json.dumps(obj).encode())  # NaN/inf floats come out as NaN literals: rejected
    items = obj if isinstance(obj, list) else [obj]
    if isinstance(obj, dict) and isinstance(obj.get("t"), list):  # a column batch: its rows
        arrays = {k: v for k, v in obj.items() if k in KNOWN_KEYS}
        if all(isinstance(v, list) for v in arrays.values()) and len({len(v) for v in arrays.values()}) == 1:
            items = [{k: v[i] for k, v in arrays.items()} for i in range(len(obj["t"]))]
    # each object is accepted or rejected once, or the message is rejected once as a whole
    assert d.accepted == len(out)
    assert len(out) + d.rejected_total == len(items) or (out == [] and d.rejected_total == 1)
    # what is accepted are the input's objects, in order, with their seq and t
    it = iter((i["seq"], i["t"]) for i in items if isinstance(i, dict) and "seq" in i and "t" in i)
    assert all(any(s.seq == q and s.t_s == t for q, t in it) for s in out)
    assert all(s.actuator == "m1/boom" for s in out)


def _sample_strategy():
    def val(f):
        return st.one_of(st.just(math.nan), st.floats(f.lo, f.hi).map(lambda v, f=f: v * f.to_si))
    return st.builds(
        Sample, t_s=st.floats(-1e9, 1e9), seq=st.integers(0, 2**64 - 1),
        actuator=st.just("m1/boom"),
        **{f.attr: val(f) for f in FIELDS})


@settings(max_examples=300, deadline=None)
@given(_sample_strategy())
def test_encode_decode_within_resolution(s):
    d = TelemetryDecoder()
    (back,) = d.decode(telemetry_key(s.actuator), encode_samples(s))
    assert d.rejected_total == 0
    # a NaN goes out as null, and null on the wire is a dropout: its fault bit comes back set
    dropped = sum(SENSOR_BITS[f.attr] for f in FIELDS if math.isnan(getattr(s, f.attr)))
    assert back.seq == s.seq and back.actuator == s.actuator and back.fault == dropped
    assert abs(back.t_s - s.t_s) <= T_RESOLUTION_S / 2 * (1 + 1e-6) + abs(s.t_s) * 1e-15
    for f in FIELDS:
        a, b = getattr(s, f.attr), getattr(back, f.attr)
        if math.isnan(a):
            assert math.isnan(b)
        else:
            # half a resolution step at the edge unit, plus float rounding
            tol = (f.resolution / 2 + abs(a / f.to_si) * 1e-14) * f.to_si * (1 + 1e-9)
            assert abs(b - a) <= tol, (f.wire, a, b)


def test_encode_batch_and_fault():
    s1 = Sample(t_s=1.0, seq=1, x_m=0.1, actuator="m1/boom")
    s2 = Sample(t_s=2.0, seq=2, x_m=0.2, fault=SENSOR_BITS["x_m"], actuator="m1/boom")
    obj = json.loads(encode_samples([s1, s2]))
    assert isinstance(obj, list) and obj[0]["x_mm"] == 100.0 and "fault" not in obj[0]
    assert obj[1]["fault"] == SENSOR_BITS["x_m"]
    d = TelemetryDecoder()
    out = d.decode(KEY, encode_samples([s1, s2]))
    others = sum(SENSOR_BITS[f.attr] for f in FIELDS if f.attr != "x_m")  # null: dropouts
    assert [s.seq for s in out] == [1, 2] and out[0].fault == others
    assert out[1].fault == others | SENSOR_BITS["x_m"] and math.isnan(out[1].x_m)


def test_sample_to_obj_names_match_contract():
    obj = sample_to_obj(Sample(t_s=0.0))
    assert list(obj) == ["seq", "t", "p_pump_bar", "p_cyl_bar", "p_tank_bar", "x_mm",
                         "q_pump_lpm", "valve_pct", "t_oil_c", "n_rpm", "tq_nm"]
    assert all(obj[k] is None for k in list(obj)[2:])


def test_keys():
    assert telemetry_key("m1/boom") == "hydraulics/m1/boom/telemetry"
    assert telemetry_key("node3") == "hydraulics/bench/node3/telemetry"


# --------------------------------------------------- decode_columns: decode's samples, as arrays

def _both(payload):
    """decode and decode_columns on the same payload: (samples as arrays, counters) of each."""
    import numpy as np

    a, b = TelemetryDecoder(), TelemetryDecoder()
    samples = a.decode(KEY, payload)
    cols = b.decode_columns(KEY, payload)
    want = ([s.seq % 2**63 for s in samples], [s.t_s for s in samples],
            np.array([s.values() for s in samples], float).reshape(-1, len(FIELDS)), [s.fault for s in samples])
    got = (([], [], np.empty((0, len(FIELDS))), []) if cols is None else
           (cols.seq.tolist(), cols.t_s.tolist(), cols.values,
            (cols.faulty.astype(int) << np.arange(len(FIELDS))).sum(axis=1).tolist()))  # bits -> words
    counters = lambda d: (dict(d.rejected), dict(d.flagged), d.accepted, d.messages)  # noqa: E731
    return want, got, counters(a), counters(b)


def _assert_same(payload):
    import numpy as np

    want, got, ca, cb = _both(payload)
    assert got[0] == want[0] and got[1] == want[1] and got[3] == want[3]
    assert np.array_equal(got[2], want[2], equal_nan=True)  # bit for bit, NaN where NaN
    assert ca == cb


@pytest.mark.parametrize("payload", [p for p, _ in REJECTS] + [
    json.dumps(GOOD).encode(),
    json.dumps([dict(GOOD, seq=i, t=i * 1e-3) for i in range(20)]).encode(),
    json.dumps([dict(GOOD, seq=i, p_cyl_bar=None, fault=2) for i in range(3)]).encode(),
    json.dumps([dict(GOOD, x_mm=-500.0, t_oil_c=250, n_rpm=150)] * 2).encode(),
    json.dumps([GOOD, {"seq": 1, "t": 2}, dict(GOOD, zz=1)]).encode(),  # an unknown key: slow path
    json.dumps([GOOD, "text", dict(GOOD, seq=-1)]).encode(),
    json.dumps([dict(GOOD, seq=2**63 + 5)]).encode(),  # past int64: per object, modulo 2**63
    b'[{"seq":1,"t":1},{"seq":2, "seq" :3,"t":1}]',  # a duplicate key, spaced: still rejected
    b'[{"seq":1,"t":1,"zz":"a:b"}]', b'[{"seq":1,"t":1,"x_mm":1e19}, {"seq":2,"t":1,"x_mm":' + b"9" * 21 + b"}]",
], ids=lambda p: p[:40].decode("utf-8", "replace"))
def test_decode_columns_is_decode(payload):
    _assert_same(payload)


_field_value = st.one_of(st.none(), st.integers(-10**6, 10**6), st.floats(-2e4, 2e4, allow_nan=False),
                         st.booleans(), st.text(max_size=2), st.floats(-1e300, 1e300))
_objects = st.fixed_dictionaries(
    {"seq": st.one_of(st.integers(0, 300), st.integers(-2, 2**64 + 1), st.none(), st.floats(0, 9)),
     "t": st.one_of(st.floats(-1e6, 1e6), st.integers(-5, 5), st.floats(-1e13, 1e13), st.none())},
    optional={"fault": st.one_of(st.integers(0, 511), st.integers(-3, 2000), st.none(), st.booleans()),
              "zz": st.integers(), **{f.wire: _field_value for f in FIELDS}})


@settings(max_examples=300, deadline=None)
@given(st.one_of(_objects, st.lists(_objects, min_size=1, max_size=8)))
def test_decode_columns_is_decode_on_random_messages(obj):
    _assert_same(json.dumps(obj).encode())


@settings(max_examples=100, deadline=None)
@given(st.lists(_sample_strategy(), min_size=1, max_size=30))
def test_column_batch_decodes_to_the_array_of_objects(samples):
    """The two batch layouts carry the same samples: equal values to the last bit, the same
    fault bits, by the per-object decode and by the whole-message fast path alike."""
    samples = [dataclasses.replace(s, fault=(i * 37) % 512) for i, s in enumerate(samples)]
    rows, cols = encode_samples(samples), encode_samples(samples, "columns")
    obj = json.loads(cols)
    assert isinstance(obj, dict) and all(len(v) == len(samples) for v in obj.values())
    assert len(cols) < len(rows) or len(samples) < 3
    da, db = TelemetryDecoder(), TelemetryDecoder()
    a, b = da.decode(KEY, rows), db.decode(KEY, cols)
    assert [repr(s) for s in a] == [repr(s) for s in b] and len(a) == len(samples)  # repr: exact
    ca, cb = da.decode_columns(KEY, rows), db.decode_columns(KEY, cols)
    for f in ("seq", "t_s", "values", "faulty"):
        assert np.array_equal(getattr(ca, f), getattr(cb, f), equal_nan=True), f
    assert (da.accepted, da.flagged, da.rejected) == (db.accepted, db.flagged, db.rejected)


def test_column_batch_judged_sample_by_sample():
    """One bad element drops its own sample (named by its index), a left-out sensor is every
    sample's dropout, an unknown key is flagged once per sample as in an array of objects."""
    msg = {"seq": [1, 2, -3, 4], "t": [1.0, 1.001, 1.002, None], "x_mm": [10.0, None, 30.0, 40.0],
           "p_cyl_bar": [1.0, 2.0, 3.0, 2000.0], "zz": 5}
    d = TelemetryDecoder()
    out = d.decode(KEY, json.dumps(msg).encode())
    assert [s.seq for s in out] == [1, 2]
    assert d.rejected == {"bad_seq": 1, "missing_t": 1} and d.last_reject.endswith("[3]: missing_t")
    assert d.flagged == {"unknown_key": 2}  # once per sample taken, as for an object
    assert out[0].x_m == 0.01 and math.isnan(out[1].x_m) and out[1].fault & SENSOR_BITS["x_m"]
    assert all(math.isnan(s.p_pump_pa) and s.fault & SENSOR_BITS["p_pump_pa"] for s in out)
    d2 = TelemetryDecoder()
    cols = d2.decode_columns(KEY, json.dumps(msg).encode())
    assert cols.seq.tolist() == [1, 2] and d2.rejected == d.rejected and d2.flagged == d.flagged
    # a sensor out of its range is a dropout and flagged, on the fast path too
    msg = {"seq": [1, 2], "t": [1.0, 1.001], "p_cyl_bar": [2000.0, 3.0]}
    d3 = TelemetryDecoder()
    cols = d3.decode_columns(KEY, json.dumps(msg).encode())
    assert d3.flagged == {"out_of_range": 1} and math.isnan(cols.values[0, 1])
    assert cols.values[1, 1] == 3.0 * 1e5 and cols.faulty[0, 1] and not cols.faulty[1, 1]


def test_a_decoders_own_ranges_hold_on_the_fast_path():
    msg = json.dumps([{"seq": 1, "t": 1.0, "p_cyl_bar": 300.0}, {"seq": 2, "t": 1.0, "p_cyl_bar": 3.0}])
    d = TelemetryDecoder(ranges={**SENSOR_RANGES, "p_cyl_bar": (0.0, 250.0)})
    cols = d.decode_columns(KEY, msg.encode())
    assert d.flagged == {"out_of_range": 1} and math.isnan(cols.values[0, 1]) and cols.values[1, 1] == 3e5
