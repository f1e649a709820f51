"""The binary column batch (``adapters/zenoh/binary_batch``): the JSON contract's samples, bit for
bit, and its judgement sample by sample, against the strict per-object JSON decode."""

import dataclasses
import math
import struct

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hydrotwin.adapters.zenoh import binary_batch
from hydrotwin.adapters.zenoh.telemetry import FIELDS, SENSOR_RANGES, TelemetryDecoder, encode_samples, json_bytes
from hydrotwin.twin.sample import SENSOR_BITS, Sample

KEY = "hydraulics/m1/boom/telemetry"
COLS = ("seq", "t_s", "values", "faulty")


def _sample(i: int, **kw) -> Sample:
    base = dict(p_pump_pa=151.2e5, p_cyl_pa=148.9e5, p_tank_pa=1.1e5, x_m=0.2125,
                q_pump_m3_per_s=45.1e-3 / 60, valve_cmd=0.5, t_oil_c=40.2, n_shaft_rad_per_s=157.08,
                tq_shaft_nm=87.3, actuator="m1/boom")
    return Sample(t_s=100.0 + i * 1e-3, seq=i, **{**base, **kw})


def _raw(seq, t, edge, fault=None) -> bytes:
    """A binary batch of exactly these numbers (no rounding), the header by hand."""
    n = len(seq)
    flags = 0 if fault is None else 1
    out = (binary_batch.MAGIC + struct.pack("<BBHII", 1, flags, 0, n, 0)
           + np.asarray(seq, "<u8").tobytes() + np.asarray(t, "<f8").tobytes()
           + np.ascontiguousarray(np.asarray(edge, "<f8").T).tobytes())
    return out + (b"" if fault is None else np.asarray(fault, "<u2").tobytes())


def _json_reference(seq, t, edge, fault) -> bytes:
    """The same samples as a JSON array of objects, for the strict per-object decode: NaN as
    null; an infinity as 1e300 (JSON has none; as far out of every range and of t's bound)."""
    def num(v):
        return None if math.isnan(v) else (math.copysign(1e300, v) if math.isinf(v) else v)
    objs = []
    for i in range(len(seq)):
        o = {"seq": int(seq[i]), "t": num(float(t[i]))}
        if fault is not None:
            o["fault"] = int(fault[i])
        o.update({f.wire: num(float(edge[i][j])) for j, f in enumerate(FIELDS)})
        objs.append(o)
    return json_bytes(objs)


def _columns_equal(a, b) -> None:
    for f in COLS:
        x, y = getattr(a, f), getattr(b, f)
        assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True), f


_value = st.one_of(st.just(math.nan), st.floats(-2e4, 2e4), st.just(math.inf), st.just(-math.inf),
                   st.floats(-1e30, 1e30))
_time = st.one_of(st.floats(-1e9, 1e9), st.just(math.nan), st.just(math.inf), st.floats(-1e13, 1e13))


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 12).flatmap(lambda n: st.tuples(
    st.lists(st.integers(0, 2**64 - 1), min_size=n, max_size=n),
    st.lists(_time, min_size=n, max_size=n),
    st.lists(st.lists(_value, min_size=len(FIELDS), max_size=len(FIELDS)), min_size=n, max_size=n),
    st.one_of(st.none(), st.lists(st.integers(0, 2**16 - 1) | st.integers(0, 511), min_size=n, max_size=n)))))
def test_binary_is_judged_as_the_json_objects_it_stands_for(case):
    """Random numbers, dropouts, infinities, values out of range, bad times and fault words:
    the binary batch gives the samples and counts that the same samples give as JSON objects
    through the strict per-object decode."""
    seq, t, edge, fault = case
    ref, got, got_cols = TelemetryDecoder(), TelemetryDecoder(), TelemetryDecoder()
    want = ref.decode(KEY, _json_reference(seq, t, edge, fault))
    payload = _raw(seq, t, edge, fault)
    have = got.decode(KEY, payload)
    cols = got_cols.decode_columns(KEY, payload)
    norm = [dataclasses.replace(s, seq=s.seq % 2**63) for s in want]  # seq_array's modulo
    assert [repr(s) for s in have] == [repr(s) for s in norm]
    assert (got.rejected, got.flagged, got.accepted) == (ref.rejected, ref.flagged, ref.accepted)
    assert (got_cols.rejected, got_cols.flagged, got_cols.accepted) == (ref.rejected, ref.flagged, ref.accepted)
    assert (cols is None) == (not want)
    if want:
        assert cols.seq.tolist() == [s.seq for s in norm]
        assert np.array_equal(cols.values, np.array([s.values() for s in norm]), equal_nan=True)
        assert np.array_equal(cols.faulty, np.array([[bool(s.fault & SENSOR_BITS[f.attr]) for f in FIELDS]
                                                     for s in norm]).reshape(-1, len(FIELDS)))
    if ref.last_reject is not None:
        assert got.last_reject.split(" (")[0] == ref.last_reject.split(" (")[0]  # key[i]: reason


def _sample_strategy():
    def val(f):
        return st.one_of(st.just(math.nan), st.floats(f.lo, f.hi).map(lambda v, f=f: v * f.to_si))
    return st.builds(Sample, t_s=st.floats(-1e9, 1e9), seq=st.integers(0, 2**63 - 1),
                     fault=st.integers(0, 511), actuator=st.just("m1/boom"),
                     **{f.attr: val(f) for f in FIELDS})


@settings(max_examples=150, deadline=None)
@given(st.lists(_sample_strategy(), min_size=1, max_size=30))
def test_encoded_binary_carries_the_json_columns_samples(samples):
    """``encode_samples(..., "binary")`` rounds as the JSON encoders do: the same SampleColumns
    to the last bit as the column batch, and the same Samples as the array of objects."""
    cols, rows, binary = (encode_samples(samples, lay) for lay in ("columns", "rows", "binary"))
    assert binary_batch.is_binary(binary) and not binary_batch.is_binary(cols)
    dc, db = TelemetryDecoder(), TelemetryDecoder()
    _columns_equal(dc.decode_columns(KEY, cols), db.decode_columns(KEY, binary))
    assert (dc.accepted, dc.flagged, dc.rejected) == (db.accepted, db.flagged, db.rejected)
    assert ([repr(s) for s in TelemetryDecoder().decode(KEY, rows)]
            == [repr(s) for s in TelemetryDecoder().decode(KEY, binary)])


def test_one_bad_sample_drops_only_itself():
    """A NaN t, a t past 1e12 s and a fault word past the sensor bits each drop their own
    sample (named by index); a NaN is a dropout, an out-of-range or infinite value a flagged
    dropout; the sender's fault bits blank their sensors; the rest is kept."""
    ss = [_sample(i) for i in range(8)]
    payload = bytearray(encode_samples(ss, "binary"))
    assert payload[5] == 0  # no fault column yet: rebuild with one
    seq = [s.seq for s in ss]
    t = [s.t_s for s in ss]
    edge = np.frombuffer(bytes(payload), "<f8", 9 * 8, 16 + 16 * 8).reshape(9, 8).T.copy()
    fault = [0] * 8
    t[1] = math.nan
    t[2] = 2e12
    fault[3] = 1 << 9
    edge[4, 3] = math.nan  # x_mm dropout
    edge[5, 1] = 5000.0  # p_cyl_bar out of range
    edge[6, 8] = -math.inf  # tq_nm
    fault[7] = SENSOR_BITS["p_pump_pa"]
    d = TelemetryDecoder()
    cols = d.decode_columns(KEY, _raw(seq, t, edge, fault))
    assert cols.seq.tolist() == [0, 4, 5, 6, 7]
    assert d.rejected == {"missing_t": 1, "bad_t": 1, "bad_fault": 1}
    assert d.last_reject == f"{KEY}[3]: bad_fault (512)"
    assert d.flagged == {"out_of_range": 2} and d.accepted == 5
    bad = {tuple(r) for r in np.argwhere(cols.faulty).tolist()}
    assert bad == {(1, 3), (2, 1), (3, 8), (4, 0)}
    assert np.isnan(cols.values[cols.faulty]).all() and np.isfinite(cols.values[~cols.faulty]).all()
    assert cols.values[0, 0] == 151.2 * 1e5  # bar -> Pa on the way in


def test_seq_past_int64_is_taken_modulo_2_63():
    seq = [2**63 + 5, 2**64 - 1, 7]
    edge = np.full((3, len(FIELDS)), 1.0)
    cols = TelemetryDecoder().decode_columns(KEY, _raw(seq, [1.0, 1.001, 1.002], edge))
    assert cols.seq.tolist() == [5, 2**63 - 1, 7] and cols.seq.dtype == np.int64


def test_bad_messages_among_good_ones_lose_nothing_else():
    """A stream of good binary batches with damaged ones between: every good sample decoded,
    every damaged message counted once by its reason, one line each."""
    good = [encode_samples([_sample(20 * k + i) for i in range(20)], "binary") for k in range(5)]
    bad = [good[0][:-8], good[0][:8], b"\x89HTB" + b"\x07" + good[0][5:], good[0] + b"xx"]
    d = TelemetryDecoder()
    got = []
    for k, p in enumerate(good):
        c = d.decode_columns(KEY, p)
        got += c.seq.tolist()
        if k < len(bad):
            assert d.decode_columns(KEY, bad[k]) is None
            assert "\n" not in d.last_reject and d.last_reject.startswith(KEY + ": ")
    assert got == list(range(100)) and d.accepted == 100 and d.messages == 9
    assert d.rejected == {"wrong_size": 3, "bad_header": 1}


def test_ranges_of_the_decoder_apply():
    """A decoder with its own ranges flags by them in a binary batch as in JSON."""
    ranges = {**SENSOR_RANGES, "p_cyl_bar": (0.0, 100.0)}
    ss = [_sample(i) for i in range(3)]
    a, b = TelemetryDecoder(ranges=ranges), TelemetryDecoder(ranges=ranges)
    _columns_equal(a.decode_columns(KEY, encode_samples(ss, "columns")),
                   b.decode_columns(KEY, encode_samples(ss, "binary")))
    assert a.flagged == b.flagged == {"out_of_range": 3}


def _decoder_state(d: TelemetryDecoder) -> tuple:
    return (d.messages, d.accepted, dict(d.rejected), dict(d.flagged), d.last_reject)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from(["good", "good", "good", "good20", "dropout", "range", "fault",
                                 "bad_t", "short", "header", "other_n", "bad_key", "json", "text"]),
                min_size=1, max_size=40), st.integers(0, 2**32 - 1))
def test_many_messages_decode_as_each_alone(kinds, seed):
    """``decode_columns_many`` (what a live worker hands each drain of its queue to) against
    ``decode_columns`` of one message at a time: the same columns, dtypes and counts, and the
    same last reject, whatever the mix (binary batches of two sizes, with dropouts, values out
    of range, fault columns, bad times, damaged headers and sizes, a bad key, JSON text)."""
    rng = np.random.default_rng(seed)
    msgs = []
    for k, kind in enumerate(kinds):
        n = 20 if kind == "good20" else 7 if kind == "other_n" else 12
        ss = [_sample(100 * k + i, p_pump_pa=float(rng.uniform(10e5, 200e5))) for i in range(n)]
        key = "hydraulics/m1/boom/telemetry" if kind != "bad_key" else "hydraulics/boom"
        if kind == "json":
            msgs.append((key, encode_samples(ss, "columns")))
            continue
        if kind == "text":
            msgs.append((key, encode_samples(ss, "rows").decode()))
            continue
        p = encode_samples(ss, "binary")
        seq = np.frombuffer(p, "<u8", n, 16)
        te = np.frombuffer(p, "<f8", 10 * n, 16 + 8 * n).reshape(10, n).copy()
        if kind == "dropout":
            te[1 + rng.integers(0, 9), rng.integers(0, n)] = np.nan
        elif kind == "range":
            te[1, rng.integers(0, n)] = 1e9
        elif kind == "bad_t":
            te[0, rng.integers(0, n)] = 1e13
        fault = np.where(rng.random(n) < 0.3, 4, 0) if kind == "fault" else None
        p = _raw(seq, te[0], te[1:].T, fault)
        if kind == "short":
            p = p[:-8]
        elif kind == "header":
            p = p[:6] + b"\x01" + p[7:]
        msgs.append((key, p))
    one, many = TelemetryDecoder(), TelemetryDecoder()
    want = [one.decode_columns(k, p) for k, p in msgs]
    got = many.decode_columns_many(msgs)
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert (g is None) == (w is None)
        if g is not None:
            assert g.actuator == w.actuator and g.clock == w.clock
            _columns_equal(g, w)
            assert g.values.tobytes() == w.values.tobytes()
    assert _decoder_state(many) == _decoder_state(one)
