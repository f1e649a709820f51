"""The Zenoh telemetry fast path parses with orjson where installed: the same samples, values to
the last bit and reject counts as the standard library's parser, on random batched messages and
on the cases either parser refuses (NaN literals, ints past 64 bits, bad UTF-8, duplicates)."""

import json
import random
import warnings

import numpy as np
import pytest

import hydrotwin.adapters.zenoh.telemetry as T

orjson = pytest.importorskip("orjson")

KEY = "hydraulics/site-a/a1/telemetry"
WIRE = [f.wire for f in T.FIELDS]


def messages(seed: int, n: int = 400) -> list[bytes]:
    rng = random.Random(seed)
    out = []
    for i in range(n):
        rows = []
        for j in range(rng.randint(1, 25)):
            row = {"seq": i * 25 + j, "t": 1.8e9 + rng.random() * 1e4, "fault": rng.choice([0, 0, 0, 1, 4])}
            for w in rng.sample(WIRE, rng.randint(1, len(WIRE))):
                row[w] = rng.choice([None, rng.uniform(-1e3, 1e3), rng.uniform(0, 300),
                                     float(f"{rng.uniform(0, 500):.17g}"), 5e-324, 1e19, rng.randint(0, 400)])
            rows.append(row)
        text = json.dumps(rows if len(rows) > 1 or rng.random() < 0.5 else rows[0])
        kind = rng.random()
        if kind < 0.03:
            text = text.replace("null", "NaN", 1)
        elif kind < 0.06:
            text = text.replace('"fault": 0', '"fault": 123456789012345678901234567890', 1)
        elif kind < 0.09:
            text = text.replace('"t":', '"t": 1, "t":', 1)  # a duplicate key
        elif kind < 0.12:
            text = text.replace('"seq": ', '"seq": -', 1)
        data = text.encode()
        if 0.12 <= kind < 0.14:
            data = data[:5] + b"\xff" + data[5:]
        elif 0.14 <= kind < 0.16:
            data = data[: len(data) // 2]
        out.append(data)
    return out


def decode_all(payloads, parser) -> tuple[list, T.TelemetryDecoder]:
    saved = T._ORJSON
    T._ORJSON = parser
    try:
        dec = T.TelemetryDecoder()
        with warnings.catch_warnings():  # a fault int past int64 warns in the cast (then rejected)
            warnings.simplefilter("ignore", RuntimeWarning)
            return [dec.decode_columns(KEY, p) for p in payloads], dec
    finally:
        T._ORJSON = saved


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_orjson_fast_path_equals_the_standard_parser(seed):
    payloads = messages(seed)
    a, da = decode_all(payloads, orjson)
    b, db = decode_all(payloads, None)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert (x is None) == (y is None)
        if x is None:
            continue
        assert x.actuator == y.actuator and x.clock == y.clock
        for f in ("seq", "t_s", "values", "faulty"):
            assert np.array_equal(getattr(x, f), getattr(y, f), equal_nan=True), f
    assert (da.messages, da.accepted) == (db.messages, db.accepted)
    assert dict(da.flagged) == dict(db.flagged)
    assert dict(da.rejected) == dict(db.rejected) and da.last_reject == db.last_reject
    assert da.accepted > 0 and sum(db.rejected.values()) > 0  # both sides of the path were taken


def row_and_column_messages(seed: int, n: int = 300) -> list[tuple[bytes, bytes]]:
    """The same random batches as an array of objects and as one object of arrays (a key left
    out of an object is null in its column: both mean that sensor's dropout)."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        rows = []
        for j in range(rng.randint(1, 25)):
            row = {"seq": i * 25 + j, "t": 1.8e9 + rng.random() * 1e4, "fault": rng.choice([0, 0, 0, 1, 4, None])}
            for w in WIRE:
                row[w] = rng.choice([None, rng.uniform(-1e3, 1e3), rng.uniform(0, 300),
                                     float(f"{rng.uniform(0, 500):.17g}"), 5e-324, 1e19, rng.randint(0, 400)])
            rows.append(row)
        if rng.random() < 0.1:
            rows[rng.randrange(len(rows))]["seq"] = -1  # one bad sample: dropped alone
        cols = {k: [r[k] for r in rows] for k in rows[0]}
        out.append((json.dumps(rows).encode(), json.dumps(cols).encode()))
    return out


@pytest.mark.parametrize("seed", [4, 5])
@pytest.mark.parametrize("parser", ["orjson", "json"])
def test_column_batches_equal_arrays_of_objects(seed, parser):
    pairs = row_and_column_messages(seed)
    a, da = decode_all([r for r, _ in pairs], orjson if parser == "orjson" else None)
    b, db = decode_all([c for _, c in pairs], orjson if parser == "orjson" else None)
    for x, y in zip(a, b):
        assert (x is None) == (y is None)
        if x is not None:
            for f in ("seq", "t_s", "values", "faulty"):
                assert np.array_equal(getattr(x, f), getattr(y, f), equal_nan=True), f
    assert (da.messages, da.accepted, da.flagged, da.rejected) == (db.messages, db.accepted, db.flagged, db.rejected)
    assert da.flagged["out_of_range"] > 0 and da.rejected["bad_seq"] > 0
