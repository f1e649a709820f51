"""Zenoh telemetry: the JSON wire contract, its decoder (with reject counters), source and sink.

Key: ``hydraulics/<machine>/<actuator>/telemetry``. Payload: one UTF-8 JSON object per sample,
or a JSON array of such objects (a batch, for fleets)::

    {"seq": 17, "t": 12.345, "p_pump_bar": 151.2, "p_cyl_bar": 148.9, "p_tank_bar": 1.1,
     "x_mm": 212.5, "q_pump_lpm": 45.1, "valve_pct": 100.0, "t_oil_c": 40.2,
     "n_rpm": 1500.0, "tq_nm": 87.3}

or, for fleets, a batch as columns: one JSON object whose fields are arrays of equal length,
element i of each array being sample i (half the bytes of an array of objects, and a little
over half its decode cost; ``benchmarks.speed_targets``)::

    {"seq": [17, 18], "t": [12.345, 12.346], "p_pump_bar": [151.2, null], ...}

``seq`` (integer, 0 <= seq < 2**64) and ``t`` (sender time, s) are required. A sensor field that
is missing or null is a dropout of that sensor (NaN in the Sample). A sensor value outside
``SENSOR_RANGES`` is a dropout AND sets that sensor's bit in ``Sample.fault``. An optional
integer ``fault`` carries the sender's own fault bits (``hydrotwin.twin.sample.SENSOR_BITS``).

The decoder never raises on bad input. It counts in ``rejected`` (a Counter) every message or
sample it drops, by reason (``REJECT_REASONS``), and in ``flagged`` what it accepted but noted:
``unknown_key`` (an unknown field is IGNORED, the sample kept, so senders may add fields) and
``out_of_range`` (per sensor value turned into a dropout). Message-level reasons (size, UTF-8,
JSON syntax, NaN, huge numbers, nesting, top-level shape) count once per message; sample-level
reasons count once per object, so one bad object in a batch does not drop the others. A column
batch is judged sample by sample like an array of objects (a null element is that sample's
dropout; a sensor's array left out, a dropout of every sample); only arrays of different
lengths reject it whole.

A third layout, for fleets, carries the same samples as packed little-endian arrays that need no
parse (``binary_batch``: magic ``b"\\x89HTB"``, then seq, t, each sensor's column and the fault
bits). The decoder tells it by its magic, judges it by the same contract, and adds two
message-level reasons of its own, ``bad_header`` and ``wrong_size``.
"""

from __future__ import annotations

import functools
import json
import math
import time
from collections import Counter
from collections.abc import Iterable, Iterator
from itertools import chain
from dataclasses import dataclass

import numpy as np

from hydrotwin.twin.sample import (SENSOR_BITS, SENSORS, Sample, SampleColumns, columns_from_samples, fault_bits,
                                   samples_from_columns)
from hydrotwin.twin.units import M3S_PER_LPM, PA_PER_BAR, RAD_S_PER_RPM

from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.recording_base import ZenohRecord
from hydrotwin.adapters.zenoh import binary_batch
from hydrotwin.adapters.zenoh.session import SessionOptions, open_session, release

TELEMETRY_KEY_TEMPLATE = "hydraulics/{machine}/{actuator}/telemetry"
TELEMETRY_SUBSCRIPTION = "hydraulics/*/*/telemetry"
STATE_KEY_TEMPLATE = "hydraulics/{machine}/{actuator}/twin/state"
ALARM_KEY_TEMPLATE = "hydraulics/{machine}/{actuator}/twin/alarm"

MAX_PAYLOAD_BYTES = 4 * 1024 * 1024  # a batch of ~15 000 samples; bigger is rejected unparsed
MAX_BATCH = 20_000
SINK_BATCH = 10_000  # samples per published array (~2 MB, under MAX_PAYLOAD_BYTES)
MAX_INT_DIGITS = 20  # longer integer literals are "huge_number" (Python refuses > 4300 anyway)


@dataclass(frozen=True, slots=True)
class Field:
    """One wire field: its JSON name, the Sample attribute, edge->SI factor, resolution sent."""

    wire: str
    attr: str
    to_si: float
    resolution: float  # at the edge unit; the encoder rounds to this
    lo: float  # plausible physical range at the edge unit (inclusive)
    hi: float


# Wire order follows hydrotwin.twin.sample.SENSORS.
FIELDS: tuple[Field, ...] = (
    Field("p_pump_bar", "p_pump_pa", PA_PER_BAR, 1e-3, -1.0, 1000.0),  # < -1 bar g is below vacuum
    Field("p_cyl_bar", "p_cyl_pa", PA_PER_BAR, 1e-3, -1.0, 1000.0),
    Field("p_tank_bar", "p_tank_pa", PA_PER_BAR, 1e-3, -1.0, 1000.0),
    Field("x_mm", "x_m", 1e-3, 1e-3, -100.0, 10_000.0),
    Field("q_pump_lpm", "q_pump_m3_per_s", M3S_PER_LPM, 1e-3, -1000.0, 10_000.0),
    Field("valve_pct", "valve_cmd", 0.01, 1e-2, -100.0, 100.0),
    Field("t_oil_c", "t_oil_c", 1.0, 1e-2, -60.0, 200.0),
    Field("n_rpm", "n_shaft_rad_per_s", RAD_S_PER_RPM, 1e-2, -20_000.0, 20_000.0),
    Field("tq_nm", "tq_shaft_nm", 1.0, 1e-2, -100_000.0, 100_000.0),
)
assert tuple(f.attr for f in FIELDS) == SENSORS and len(FIELDS) == binary_batch.N_SENSORS
SENSOR_RANGES: dict[str, tuple[float, float]] = {f.wire: (f.lo, f.hi) for f in FIELDS}
T_RESOLUTION_S = 1e-6
KNOWN_KEYS = frozenset({"seq", "t", "fault", *(f.wire for f in FIELDS)})
ALL_FAULT_BITS = (1 << len(SENSORS)) - 1

REJECT_REASONS = (
    "too_large",        # payload over max_bytes: rejected before parsing
    "not_utf8",         # payload is not UTF-8
    "invalid_json",     # JSON syntax error (includes an empty payload)
    "nan_or_infinity",  # NaN / Infinity / -Infinity literals (not JSON, Python would accept them)
    "huge_number",      # a number literal that overflows a float, or an integer over 20 digits
    "too_deep",         # nesting too deep to parse
    "duplicate_key",    # the same key twice in one object
    "not_object",       # top level (or a batch element) is not a JSON object
    "empty_batch",      # an empty array
    "batch_too_long",   # an array with more than max_batch elements
    "column_length",    # a column batch whose arrays differ in length
    "missing_seq",      # no "seq" (or null)
    "missing_t",        # no "t" (or null)
    "wrong_type",       # a field of the wrong JSON type (e.g. a string, a bool, a float seq)
    "bad_seq",          # seq negative or >= 2**64
    "bad_t",            # |t| > 1e12 s
    "bad_fault",        # fault not an integer in [0, 2**9)
    "bad_key",          # the Zenoh key is not hydraulics/<machine>/<actuator>/telemetry
    "bad_header",       # a binary batch's version, flags or reserved bytes are not this contract's
    "wrong_size",       # a binary batch's length is not the one its header gives
)


class _Reject(Exception):
    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(reason)
        self.reason = reason
        self.detail = detail


def _no_constant(name: str):
    raise _Reject("nan_or_infinity", name)


def _float(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise _Reject("huge_number", text[:40])
    return v


def _int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise _Reject("huge_number", text[:40] + "...")
    return int(text)


def _pairs(pairs: list[tuple[str, object]]) -> dict:
    d = dict(pairs)
    if len(d) != len(pairs):
        seen: set[str] = set()
        dup = next(k for k, _ in pairs if k in seen or seen.add(k))
        raise _Reject("duplicate_key", dup)
    return d


# no per-number hooks (half the parse time): decode_columns checks their cases afterwards
_LOOSE = json.JSONDecoder(parse_constant=_no_constant)
try:  # the fast path's parse with orjson where installed (hydrotwin[fleet]): the same values
    import orjson as _ORJSON  # in about a quarter of the time (benchmarks.speed_targets)
except ImportError:
    _ORJSON = None
_DECODER = json.JSONDecoder(parse_float=_float, parse_int=_int, parse_constant=_no_constant,
                            object_pairs_hook=_pairs)


# the fast path's row layout and per-sensor constants (from FIELDS, in SENSORS order)
_ROW_KEYS = ("seq", "t", "fault", *(f.wire for f in FIELDS))
assert frozenset(_ROW_KEYS) == KNOWN_KEYS
_ROW_TYPES = frozenset({int, float, type(None)})


def _is_column_batch(obj) -> bool:
    """A parsed payload that is a column batch: an object whose ``t`` is an array."""
    return type(obj) is dict and type(obj.get("t")) is list


def check_layout(layout: str) -> str:
    """``layout`` if it is one of ``BATCH_LAYOUTS``, else ValueError."""
    if layout not in BATCH_LAYOUTS:
        raise ValueError(f"layout must be one of {BATCH_LAYOUTS}")
    return layout


@functools.lru_cache(maxsize=65536)  # a fleet's keys recur with every message
def actuator_from_key(key: str) -> str | None:
    """``hydraulics/m1/boom/telemetry`` -> ``m1/boom``; None if the key has another shape."""
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != "hydraulics" or parts[3] != "telemetry":
        return None
    if not parts[1] or not parts[2] or any(c in key for c in "*$#?"):
        return None
    return f"{parts[1]}/{parts[2]}"


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class TelemetryDecoder:
    """Bytes from a telemetry key -> Samples (SI); counts rejects, never raises on bad input."""

    def __init__(self, *, max_bytes: int = MAX_PAYLOAD_BYTES, max_batch: int = MAX_BATCH,
                 ranges: dict[str, tuple[float, float]] | None = None) -> None:
        self.max_bytes = max_bytes
        self.max_batch = max_batch
        self.ranges = dict(SENSOR_RANGES if ranges is None else ranges)
        # the fast path's per-sensor constants, in wire order
        self._lo = np.array([self.ranges[f.wire][0] for f in FIELDS])
        self._hi = np.array([self.ranges[f.wire][1] for f in FIELDS])
        self._to_si = np.array([f.to_si for f in FIELDS])
        # a binary batch's t row and sensor rows checked in one comparison
        self._te_lo = np.array([-1e12, *self._lo])[:, None]
        self._te_hi = np.array([1e12, *self._hi])[:, None]
        self.rejected: Counter[str] = Counter()
        self.flagged: Counter[str] = Counter()
        self.messages = 0
        self.accepted = 0
        self.last_reject: str | None = None  # one line: key, reason, detail

    @property
    def rejected_total(self) -> int:
        return sum(self.rejected.values())

    def _reject(self, key: str, reason: str, detail: str = "", where: str = "") -> None:
        self.rejected[reason] += 1
        self.last_reject = f"{key}{where}: {reason}" + (f" ({detail})" if detail else "")

    def decode(self, key: str, payload: bytes | bytearray | memoryview | str) -> list[Sample]:
        """Decode one message; returns the accepted Samples (possibly none)."""
        if binary_batch.is_binary(payload):
            cols = self._binary_columns(key, payload)
            return [] if cols is None else samples_from_columns(cols)
        parsed = self._parse(key, payload)
        return [] if parsed is None else self._samples(key, *parsed)

    def decode_columns(self, key: str, payload: bytes | bytearray | memoryview | str) -> SampleColumns | None:
        """``decode`` as columns (None if nothing was accepted): the same samples and counts.

        A message of well-formed objects (known keys only; numbers or null; seq an int in
        [0, 2**63); t within 1e12 s; fault an int of the sensor bits) is checked and converted
        as a whole with numpy; any other message goes through ``decode``'s per-object path, so
        every reject keeps its reason and one bad object still drops only itself.
        """
        if binary_batch.is_binary(payload):
            return self._binary_columns(key, payload)
        fast = self._fast_parse(key, payload)
        if fast is not None:
            cols = self._fast_columns(*fast)
            if cols is not None:
                self.messages += 1
                return cols
        parsed = self._parse(key, payload)
        if parsed is None:
            return None
        samples = self._samples(key, *parsed)
        return columns_from_samples(parsed[0], samples) if samples else None

    def decode_columns_many(self, messages: list[tuple[str, object]]) -> list[SampleColumns | None]:
        """``decode_columns`` of each (key, payload) of ``messages``, in order: the same columns
        and counts (tests/test_binary_batch.py). The binary batches of one size with the plain
        header (no fault column) whose every value is in range, the common message of a fleet,
        are read and checked together, a dozen numpy calls for all instead of for each; any
        other message is taken as ``decode_columns`` takes it, in its turn."""
        out: list[SampleColumns | None] = [None] * len(messages)
        group: list[tuple[int, str, str]] = []  # (index, key, actuator)
        head = None
        parts = []
        for i, (key, payload) in enumerate(messages):
            if head is None and binary_batch.is_binary(payload):
                head = binary_batch.plain_header(payload, self.max_batch)
            actuator = actuator_from_key(key) if head is not None else None
            if (actuator is not None and len(payload) == head[1]
                    and payload[:binary_batch.HEADER_BYTES] == head[0]
                    and head[1] <= self.max_bytes):
                group.append((i, key, actuator))
                parts.append(payload)
        if group:
            seq, te = binary_batch.unpack_plain(b"".join(parts), head[2])
            inr = (te >= self._te_lo) & (te <= self._te_hi)  # t and sensors: False where NaN
            whole = (np.count_nonzero(inr.reshape(len(group), -1), axis=1) == inr[0].size).tolist()
            si = te[:, 1:].transpose(0, 2, 1) * self._to_si
            t = np.array(te[:, 0])
            bad = np.zeros(si.shape, dtype=bool)
            for j, (i, key, actuator) in enumerate(group):
                if whole[j]:
                    self.messages += 1
                    self.accepted += len(seq[j])
                    out[i] = SampleColumns(actuator, seq[j], t[j], si[j], bad[j], "sender")
        for i, (key, payload) in enumerate(messages):
            if out[i] is None:  # not read with the group: the one-message way, in its turn
                out[i] = self.decode_columns(key, payload)
        return out

    def _fast_parse(self, key: str, payload) -> tuple[str, object, str] | None:
        """(actuator, parsed, text) by the plain C parser, or None to take the strict path."""
        actuator = actuator_from_key(key)
        # the size check is the strict path's (a str's UTF-8 may be up to 4 bytes a character)
        if actuator is None or len(payload) > self.max_bytes // 4:
            return None
        try:
            if _ORJSON is not None:  # NaN literals, bad UTF-8, ints past 64 bits raise: strict path
                text = payload if isinstance(payload, (str, bytes)) else bytes(payload)
                obj = _ORJSON.loads(text)
            else:
                text = payload if isinstance(payload, str) else bytes(payload).decode("utf-8")
                obj = _LOOSE.decode(text)
        except (ValueError, RecursionError, _Reject):
            return None
        if isinstance(obj, list) and not 0 < len(obj) <= self.max_batch:
            return None
        return actuator, obj, text

    def _fast_columns(self, actuator: str, obj, text: str) -> SampleColumns | None:
        """The whole message at once, or None where any part needs the per-object path."""
        if _is_column_batch(obj):
            return self._fast_column_batch(actuator, obj, text)
        items = obj if isinstance(obj, list) else [obj]
        if not all(type(it) is dict and KNOWN_KEYS.issuperset(it) for it in items):
            return None
        # parsed without the strict hooks: a key given twice leaves fewer keys than key tokens.
        # Every key token has its colon, and colons elsewhere (in strings) only add to the count
        if text.count(":" if isinstance(text, str) else b":") != sum(map(len, items)):
            return None
        rows = [tuple(map(it.get, _ROW_KEYS)) for it in items]
        cols = list(zip(*rows))
        if not _ROW_TYPES.issuperset(set(map(type, chain.from_iterable(rows)))):
            return None  # a string, bool, list or object somewhere
        if set(map(type, cols[0])) != {int} or None in cols[1] or float in set(map(type, cols[2])):
            return None  # seq not an int, t missing, fault not an int
        try:
            raw = np.array(rows, dtype=float)  # null -> NaN; an int past float's range raises
        except OverflowError:
            return None
        return self._checked_columns(actuator, cols[0], cols[1], cols[2], raw)

    def _fast_column_batch(self, actuator: str, obj: dict, text: str) -> SampleColumns | None:
        """A column batch at once (the checks of ``_fast_columns``, array by array)."""
        if not KNOWN_KEYS.issuperset(obj) or text.count(
                ":" if isinstance(text, str) else b":") != len(obj):
            return None  # an unknown or a duplicate key: the strict path flags or rejects it
        arrays = list(obj.values())
        if set(map(type, arrays)) != {list}:
            return None
        n = len(arrays[0])
        if not 0 < n <= self.max_batch or set(map(len, arrays)) != {n}:
            return None
        if not _ROW_TYPES.issuperset(set(map(type, chain.from_iterable(arrays)))):
            return None
        seq_col, fault_col = obj.get("seq"), obj.get("fault", ())
        if (seq_col is None or set(map(type, seq_col)) != {int} or None in obj["t"]
                or float in set(map(type, fault_col))):
            return None
        none = [None] * n
        try:
            raw = np.array([obj.get(k, none) for k in _ROW_KEYS], dtype=float).T
        except OverflowError:
            return None
        return self._checked_columns(actuator, seq_col, obj["t"], fault_col, raw)

    def _checked_columns(self, actuator: str, seq_list, t_list, fault_list,
                         raw: np.ndarray) -> SampleColumns | None:
        """Parsed columns -> SampleColumns, or None for the strict path. ``seq_list``: ints;
        ``t_list``: numbers; ``fault_list``: ints or None, or empty for none; ``raw`` [n, seq t
        fault sensors...] as floats (NaN for null). The checks on a few numbers are done on
        the lists: a numpy call costs more than a Python min over 20 of them."""
        if (min(seq_list) < 0 or max(seq_list) >= 2**63
                or not (-1e12 <= min(t_list) and max(t_list) <= 1e12)):
            return None  # seq past int64 (the strict path takes it up to 2**64), or t too large
        n = len(seq_list)
        if any(fault_list):
            fault = [0 if f is None else f for f in fault_list]
            if min(fault) < 0 or max(fault) > ALL_FAULT_BITS:
                return None
            bits = fault_bits(fault)
        else:
            bits = None
        vals = raw[:, 3:]
        out_of_range = (vals < self._lo) | (vals > self._hi)  # False where NaN
        n_out = int(np.count_nonzero(out_of_range))
        if n_out:
            # what the strict hooks would reject (literals past float, ints of over 20 digits)
            # is far out of every range: anything that large goes down the strict path
            if (np.abs(vals) >= 1e20).any():
                return None
            self.flagged["out_of_range"] += n_out
        bad = np.isnan(vals)  # Sample.fault's bits: dropouts, range, the sender's
        if n_out:
            bad |= out_of_range
        if bits is not None:
            bad |= bits
        si = vals * self._to_si
        si[bad] = np.nan
        self.accepted += n
        return SampleColumns(actuator, np.array(seq_list, dtype=np.int64), raw[:, 1], si,
                             bad, "sender")

    def _binary_columns(self, key: str, payload) -> SampleColumns | None:
        """A binary batch (``binary_batch``) judged by the contract: the header and size whole,
        then t and fault sample by sample, then the sensors' ranges as in ``_checked_columns``."""
        self.messages += 1
        actuator = actuator_from_key(key)
        if actuator is None:
            self._reject(key, "bad_key")
            return None
        if len(payload) > self.max_bytes:
            self._reject(key, "too_large", f"{len(payload)} bytes > {self.max_bytes}")
            return None
        got = binary_batch.unpack(payload, self.max_batch)
        if isinstance(got[0], str):
            self._reject(key, *got)
            return None
        seq, te, fault = got
        n = len(seq)
        inr = (te >= self._te_lo) & (te <= self._te_hi)  # t and sensors in range: False where NaN
        # count_nonzero, not .all(): a C call where .all() goes through numpy's Python wrapper
        all_in = np.count_nonzero(inr) == inr.size  # the common case: no dropout, none out of range
        fault_ok = None if fault is None else fault <= ALL_FAULT_BITS
        if ((not all_in and np.count_nonzero(inr[0]) < n)
                or (fault_ok is not None and np.count_nonzero(fault_ok) < n)):
            all_in = False
            keep = inr[0] if fault_ok is None else inr[0] & fault_ok
            t = te[0]
            missing = np.isnan(t)
            # the strict path's order: a missing t before a bad one, t before fault
            reason = np.where(missing, "missing_t", np.where(inr[0], "bad_fault", "bad_t"))
            for r, k in zip(*np.unique(reason[~keep], return_counts=True)):
                self.rejected[str(r)] += int(k)
            i = int(np.flatnonzero(~keep)[-1])
            detail = "" if missing[i] else (f"{int(fault[i])}" if reason[i] == "bad_fault" else f"{float(t[i])!r}")
            self.last_reject = f"{key}[{i}]: {reason[i]}" + (f" ({detail})" if detail else "")
            if not keep.any():
                return None
            seq, te, inr = seq[keep], te[:, keep], inr[:, keep]
            fault = None if fault is None else fault[keep]
        edge = te[1:].T
        bad = ~inr[1:].T  # a dropout (NaN) or out of range
        any_bad = not all_in and np.count_nonzero(bad) > 0
        if any_bad:
            n_out = int(np.count_nonzero(bad)) - int(np.count_nonzero(np.isnan(edge)))
            if n_out:
                self.flagged["out_of_range"] += n_out
        if fault is not None and fault.any():
            bad |= fault_bits(fault)
            any_bad = True
        si = edge * self._to_si
        if any_bad:
            si[bad] = np.nan
        self.accepted += len(seq)
        return SampleColumns(actuator, seq, np.array(te[0]), si, bad, "sender")

    def _parse(self, key: str, payload) -> tuple[str, object] | None:
        """Message-level checks and the JSON parse: (actuator, object or array) or None."""
        self.messages += 1
        actuator = actuator_from_key(key)
        if actuator is None:
            self._reject(key, "bad_key")
            return None
        if isinstance(payload, str):
            size = len(payload.encode("utf-8", "surrogatepass"))
            text = payload
        else:
            size = len(payload)
            text = None
        if size > self.max_bytes:
            self._reject(key, "too_large", f"{size} bytes > {self.max_bytes}")
            return None
        if text is None:
            try:
                text = bytes(payload).decode("utf-8")
            except UnicodeDecodeError as exc:
                self._reject(key, "not_utf8", f"byte {exc.start}")
                return None
        try:
            obj = _DECODER.decode(text)
        except _Reject as exc:
            self._reject(key, exc.reason, exc.detail)
            return None
        except json.JSONDecodeError as exc:
            self._reject(key, "invalid_json", f"line {exc.lineno} col {exc.colno}: {exc.msg}")
            return None
        except RecursionError:
            self._reject(key, "too_deep")
            return None
        except (ValueError, TypeError) as exc:  # e.g. int() limits
            self._reject(key, "huge_number" if "digit" in str(exc) else "invalid_json",
                         str(exc)[:80])
            return None
        if isinstance(obj, list):
            if not obj:
                self._reject(key, "empty_batch")
                return None
            if len(obj) > self.max_batch:
                self._reject(key, "batch_too_long", f"{len(obj)} > {self.max_batch}")
                return None
        return actuator, obj

    def _samples(self, key: str, actuator: str, obj) -> list[Sample]:
        batch = isinstance(obj, list)
        if _is_column_batch(obj):
            obj = self._column_rows(key, obj)
            if obj is None:
                return []
            batch = True
        items = obj if batch else [obj]
        out: list[Sample] = []
        for i, item in enumerate(items):
            where = f"[{i}]" if batch else ""
            try:
                out.append(self._sample(item, actuator))
            except _Reject as exc:
                self._reject(key, exc.reason, exc.detail, where)
        self.accepted += len(out)
        return out

    def _column_rows(self, key: str, obj: dict) -> list[dict] | None:
        """A column batch as the array of objects it stands for (None: rejected as a whole).
        Each object gets element i of every array; an unknown key is kept as it is, so that it
        is flagged once per sample, as in an array of objects."""
        arrays = {k: v for k, v in obj.items() if k in KNOWN_KEYS}
        for k, v in arrays.items():
            if not isinstance(v, list):
                self._reject(key, "wrong_type", f"column {k} is {type(v).__name__}, not an array")
                return None
        lengths = {len(v) for v in arrays.values()}
        if len(lengths) > 1:
            self._reject(key, "column_length", ", ".join(f"{k}: {len(v)}" for k, v in arrays.items()))
            return None
        n = lengths.pop()
        if n == 0:
            self._reject(key, "empty_batch")
            return None
        if n > self.max_batch:
            self._reject(key, "batch_too_long", f"{n} > {self.max_batch}")
            return None
        other = {k: v for k, v in obj.items() if k not in KNOWN_KEYS}
        return [{**other, **{k: v[i] for k, v in arrays.items()}} for i in range(n)]

    def decode_record(self, record: ZenohRecord) -> list[Sample]:
        return self.decode(record.key, record.payload)

    def _sample(self, item, actuator: str) -> Sample:
        if not isinstance(item, dict):
            raise _Reject("not_object", type(item).__name__)
        seq = item.get("seq")
        t = item.get("t")
        if seq is None:
            raise _Reject("missing_seq")
        if t is None:
            raise _Reject("missing_t")
        if not isinstance(seq, int) or isinstance(seq, bool):
            raise _Reject("wrong_type", f"seq is {type(seq).__name__}")
        if not 0 <= seq < 2**64:
            raise _Reject("bad_seq", str(seq)[:30])
        if not _is_num(t):
            raise _Reject("wrong_type", f"t is {type(t).__name__}")
        if not abs(t) <= 1e12:
            raise _Reject("bad_t", str(t)[:30])
        fault = item.get("fault", 0)
        if fault is None:
            fault = 0
        if not isinstance(fault, int) or isinstance(fault, bool):
            raise _Reject("wrong_type", f"fault is {type(fault).__name__}")
        if not 0 <= fault <= ALL_FAULT_BITS:
            raise _Reject("bad_fault", str(fault)[:30])
        s = Sample(t_s=float(t), seq=seq, actuator=actuator)
        for f in FIELDS:
            v = item.get(f.wire)
            if v is None:  # a missing or null field is a dropout of that sensor (the contract)
                fault |= SENSOR_BITS[f.attr]
                continue
            if not _is_num(v):
                raise _Reject("wrong_type", f"{f.wire} is {type(v).__name__}")
            lo, hi = self.ranges[f.wire]
            if not lo <= v <= hi:
                self.flagged["out_of_range"] += 1
                fault |= SENSOR_BITS[f.attr]
                continue
            setattr(s, f.attr, float(v) * f.to_si)
        for k in item:
            if k not in KNOWN_KEYS:
                self.flagged["unknown_key"] += 1
        # a sensor the sender flagged faulty gives no value either
        for f in FIELDS:
            if fault & SENSOR_BITS[f.attr]:
                setattr(s, f.attr, math.nan)
        s.fault = fault
        return s

    def summary(self) -> str:
        """One line for logs: messages, accepted samples, rejects by reason."""
        rej = ", ".join(f"{r}={n}" for r, n in sorted(self.rejected.items())) or "none"
        flg = ", ".join(f"{r}={n}" for r, n in sorted(self.flagged.items()))
        return (f"{self.messages} messages, {self.accepted} samples accepted, rejected: {rej}"
                + (f"; flagged: {flg}" if flg else ""))


# ---------------------------------------------------------------- encoding


_DECIMALS = [max(0, -math.floor(math.log10(f.resolution) + 1e-9)) for f in FIELDS]
_T_DECIMALS = max(0, -math.floor(math.log10(T_RESOLUTION_S) + 1e-9))
_FROM_SI = np.array([1.0 / f.to_si for f in FIELDS])
# one wire object; %r of a float is its shortest repr (JSON but for nan, which becomes null)
_OBJ_TEMPLATE = '{"seq":%d,"t":%r' + "".join(f',"{f.wire}":%r' for f in FIELDS) + '%s}'


def _edge_arrays(t_s, values: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Times and each field's column at the edge unit, rounded to its resolution; NaN where
    not finite (the JSON encoders write it as null)."""
    with np.errstate(over="ignore", invalid="ignore"):
        edge = np.asarray(values, dtype=float).reshape(-1, len(FIELDS)) * _FROM_SI
        cols = []
        for j, d in enumerate(_DECIMALS):
            c = np.round(edge[:, j], d)
            c[~np.isfinite(c)] = np.nan
            cols.append(c)
        t = np.round(np.asarray(t_s, dtype=float), _T_DECIMALS)
        t[~np.isfinite(t)] = np.nan
    return t, cols


def _edge_lists(t_s, values: np.ndarray) -> tuple[list[float], list[list[float]]]:
    """``_edge_arrays`` as Python floats."""
    t, cols = _edge_arrays(t_s, values)
    return t.tolist(), [c.tolist() for c in cols]


def _ints(v) -> list[int]:
    return v.tolist() if hasattr(v, "tolist") else [int(q) for q in v]


def sample_texts(seq, t_s, values: np.ndarray, fault) -> list[str]:
    """The one telemetry encoder: the wire objects of n samples as JSON text, rounded to each
    field's resolution (edge units). ``seq``, ``t_s`` (s), ``fault`` (bits, 0 = no key): n each;
    ``values`` [n, len(FIELDS)] in SI, wire order; NaN, inf or too large for its field -> null."""
    ts, cols = _edge_lists(t_s, values)
    tmpl = _OBJ_TEMPLATE
    out = []
    for i, (q, t, f) in enumerate(zip(_ints(seq), ts, _ints(fault))):
        text = tmpl % (q, t, *[c[i] for c in cols], f',"fault":{f}' if f else "")
        out.append(text.replace("nan", "null") if "nan" in text else text)
    return out


def columns_text(seq, t_s, values: np.ndarray, fault) -> str:
    """``sample_texts``'s samples as one column batch (the same values, rounded alike); the
    ``fault`` array only where some sample has a fault bit."""
    ts, cols = _edge_lists(t_s, values)
    faults = _ints(fault)
    parts = [f'"seq":[{",".join(map(str, _ints(seq)))}]', f'"t":[{",".join(map(repr, ts))}]']
    parts += [f'"{f.wire}":[{",".join(map(repr, c))}]' for f, c in zip(FIELDS, cols)]
    if any(faults):
        parts.append(f'"fault":[{",".join(map(str, faults))}]')
    text = "{" + ",".join(parts) + "}"
    return text.replace("nan", "null") if "nan" in text else text


def binary_payload(seq, t_s, values: np.ndarray, fault) -> bytes:
    """``sample_texts``'s samples as one binary batch (``binary_batch``): the same values,
    rounded alike (NaN where the JSON has null)."""
    t, cols = _edge_arrays(t_s, values)
    edge = np.stack(cols, axis=1) if cols else np.empty((0, len(FIELDS)))
    return binary_batch.pack(_ints(seq), t, edge, _ints(fault))


def rows_payload(seq, t_s, values: np.ndarray, fault) -> bytes:
    """``sample_texts``'s samples as one JSON array of objects."""
    return ("[" + ",".join(sample_texts(seq, t_s, values, fault)) + "]").encode("ascii")


def columns_payload(seq, t_s, values: np.ndarray, fault) -> bytes:
    """``columns_text`` as bytes."""
    return columns_text(seq, t_s, values, fault).encode("ascii")


# The batch layouts, each by its encoder of (seq, t_s, values [n, FIELDS] SI, fault) -> payload:
# an array of objects, one object of arrays, packed arrays (binary_batch). One decoder reads all.
BATCH_ENCODERS = {"rows": rows_payload, "columns": columns_payload, "binary": binary_payload}
BATCH_LAYOUTS = tuple(BATCH_ENCODERS)


def encode_samples(samples: Sample | Iterable[Sample], layout: str = "rows") -> bytes:
    """One Sample -> a JSON object; an iterable -> a batch: a JSON array of objects
    (``layout`` "rows"), one object of arrays ("columns") or a binary batch ("binary", which
    makes a batch of one Sample too)."""
    one = isinstance(samples, Sample)
    ss = [samples] if one else list(samples)
    args = ([s.seq for s in ss], [s.t_s for s in ss],
            np.array([s.values() for s in ss], dtype=float).reshape(-1, len(FIELDS)),
            [s.fault for s in ss])
    if one and layout != "binary":
        return sample_texts(*args)[0].encode("ascii")
    return BATCH_ENCODERS[check_layout(layout)](*args)


def sample_to_obj(s: Sample) -> dict:
    """A Sample as its wire object (edge units, rounded to each field's resolution)."""
    return json.loads(encode_samples(s))


def split_actuator(actuator: str, default_machine: str = "bench") -> tuple[str, str]:
    """``"m1/boom"`` -> ("m1", "boom"); ``"node3"`` -> (default_machine, "node3")."""
    machine, sep, name = actuator.partition("/")
    if not sep:
        return default_machine, actuator or "actuator"
    return machine, name


def telemetry_key(actuator: str, template: str = TELEMETRY_KEY_TEMPLATE,
                  default_machine: str = "bench") -> str:
    machine, name = split_actuator(actuator, default_machine)
    return template.format(machine=machine, actuator=name)


def _jsonable(obj):
    """NaN/Infinity -> null, tuples -> lists, dataclasses left to the caller."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalars
        return _jsonable(obj.item())
    return obj


def json_bytes(obj) -> bytes:
    """Strict JSON (NaN/Infinity become null) as UTF-8 bytes: compact, with orjson where
    installed (the same values as the standard library's, in a fifth of the time)."""
    if _ORJSON is not None:
        try:
            # orjson writes NaN and infinities as null and tuples as arrays, as _jsonable makes
            # them; what it refuses (numpy scalars, non-str keys, ints past 64 bits) goes below
            return _ORJSON.dumps(obj)
        except TypeError:
            pass
    plain = _jsonable(obj)
    if _ORJSON is not None:
        try:
            return _ORJSON.dumps(plain)
        except TypeError:  # orjson.JSONEncodeError: an int past 64 bits; the standard library takes it
            pass
    return json.dumps(plain, separators=(",", ":"), allow_nan=False).encode("utf-8")


def publish_json(session, key: str, obj) -> None:
    """Put ``obj`` as strict JSON on ``key`` (for twin/state, twin/alarm and the like)."""
    session.put(key, json_bytes(obj), encoding="application/json")


class JsonPublishers:
    """Strict JSON puts on many keys through one declared Zenoh publisher per key: a declared
    publisher's put skips the per-put key resolution of ``session.put`` (the state of a hundred
    actuators at 10 Hz is a thousand puts a second). Same encoding and congestion control as
    ``publish_json``."""

    def __init__(self, session) -> None:
        self.session = session
        self._pubs: dict[str, object] = {}

    def put(self, key: str, obj) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            import zenoh

            pub = self._pubs[key] = self.session.declare_publisher(
                key, encoding=zenoh.Encoding("application/json"))
        pub.put(json_bytes(obj))

    def close(self) -> None:
        from hydrotwin.adapters.zenoh.session import release

        for pub in self._pubs.values():
            release(pub)
        self._pubs.clear()


# ---------------------------------------------------------------- source and sink


class ZenohTelemetrySource:
    """Raw telemetry records from Zenoh: iterate ``ZenohRecord(rt, key, payload)``.

    Opens its own session from ``options`` (or uses ``session`` if given, and then does not
    close it). Samples queue in a FIFO channel of ``capacity``; iteration polls it with short
    sleeps and ends after ``close()``, after ``duration_s`` or after ``idle_s`` without data.
    """

    def __init__(self, options: SessionOptions | None = None,
                 key_expr: str = TELEMETRY_SUBSCRIPTION, *, capacity: int = 65536,
                 session=None, duration_s: float | None = None,
                 idle_s: float | None = None) -> None:
        import zenoh

        self.key_expr = key_expr
        self.duration_s = duration_s
        self.idle_s = idle_s
        self._own = session is None
        self._session = open_session(options) if session is None else session
        try:
            self._sub = self._session.declare_subscriber(
                key_expr, zenoh.handlers.FifoChannel(capacity))
        except Exception as exc:
            self.close()
            raise UserError(f"cannot subscribe to {key_expr!r}: {' '.join(str(exc).split())}") from None
        self._closed = False
        self.received = 0

    @property
    def session(self):
        return self._session

    def recv(self, timeout_s: float | None = None) -> ZenohRecord | None:
        """The next record, or None after ``timeout_s`` (None: wait until closed)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        pause = 0.0005
        while not self._closed:
            zs = self._sub.try_recv()
            if zs is not None:
                self.received += 1
                return ZenohRecord(time.time(), str(zs.key_expr), zs.payload.to_bytes())
            if deadline is not None and time.monotonic() >= deadline:
                return None
            time.sleep(pause)
            pause = min(pause * 2, 0.005)
        return None

    def __iter__(self) -> Iterator[ZenohRecord]:
        start = last = time.monotonic()
        while not self._closed:
            now = time.monotonic()
            if self.duration_s is not None and now - start >= self.duration_s:
                return
            if self.idle_s is not None and now - last >= self.idle_s:
                return
            rec = self.recv(0.05)
            if rec is not None:
                last = time.monotonic()
                yield rec

    def close(self) -> None:
        self._closed = True
        release(getattr(self, "_sub", None), session=self._session if self._own else None)
        self._sub = None
        if self._own:
            self._session = None

    def __enter__(self) -> ZenohTelemetrySource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ZenohTelemetryPublisher:
    """Publish Samples as telemetry: ``send(sample)`` one JSON object, ``send_batch`` batches
    (``layout`` "rows": arrays of objects; "columns": objects of arrays; "binary": binary
    batches, ``binary_batch``).

    The key comes from ``key_template`` with ``{machine}`` and ``{actuator}`` taken from
    ``Sample.actuator`` ("machine/actuator"; a bare "node3" uses ``default_machine``).
    """

    def __init__(self, options: SessionOptions | None = None,
                 key_template: str = TELEMETRY_KEY_TEMPLATE, *, session=None,
                 default_machine: str = "bench", layout: str = "rows") -> None:
        self.layout = check_layout(layout)
        self.key_template = key_template
        self.default_machine = default_machine
        self._own = session is None
        self._session = open_session(options) if session is None else session
        self._pubs: dict[str, object] = {}
        self._listeners: list = []
        # key -> whether a subscriber matches it now (kept by a matching listener per publisher)
        self._matching: dict[str, bool] = {}
        self.sent_messages = 0
        self.sent_samples = 0
        self.matched_messages = 0  # put while some subscriber matched the key: could be seen

    @property
    def session(self):
        return self._session

    def key_for(self, actuator: str) -> str:
        return telemetry_key(actuator, self.key_template, self.default_machine)

    def _publisher(self, key: str):
        pub = self._pubs.get(key)
        if pub is None:
            import zenoh

            try:
                pub = self._session.declare_publisher(
                    key, encoding=zenoh.Encoding(
                        "application/octet-stream" if self.layout == "binary" else "application/json"),
                    congestion_control=zenoh.CongestionControl.BLOCK)
            except Exception as exc:
                raise UserError(f"cannot publish on {key!r}: {' '.join(str(exc).split())}") from None
            self._pubs[key] = pub

            def changed(status, key=key) -> None:  # on a Zenoh thread: one assignment
                self._matching[key] = bool(status.matching)

            # ``pub.matching_status`` is a MatchingStatus object (always truthy): its
            # ``.matching`` is the answer; the listener keeps it without a call per put
            try:
                self._listeners.append(pub.declare_matching_listener(changed))
            except Exception:  # a session closing underneath: the status below still holds
                pass
            self._matching[key] = self._is_matching(pub)
        return pub

    @staticmethod
    def _is_matching(pub) -> bool:
        try:
            return bool(pub.matching_status.matching)
        except Exception:  # the session is closing
            return False

    def matching(self, key: str) -> bool:
        """Whether some subscriber matches ``key`` now."""
        return self._is_matching(self._publisher(key))

    def wait_matching(self, actuator: str = "", timeout_s: float = 5.0, *, key: str = "") -> bool:
        """Wait until some subscriber matches the key of ``actuator`` (or ``key``); False on
        timeout. Publishing before that loses the samples (Zenoh keeps no history)."""
        pub = self._publisher(key or self.key_for(actuator))
        deadline = time.monotonic() + timeout_s
        while True:
            if self._is_matching(pub):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)

    def put_raw(self, key: str, payload: bytes) -> None:
        """Publish bytes as they are (replay of recorded payloads)."""
        self._publisher(key).put(payload)
        self.sent_messages += 1
        if self._matching.get(key):
            self.matched_messages += 1

    def delivery_line(self) -> str:
        """One line: how many of the messages put a subscriber could have seen."""
        lost = self.sent_messages - self.matched_messages
        return (f"{self.matched_messages} of {self.sent_messages} messages put while a subscriber "
                "matched" + (f" ({lost} put with none: nobody could see them)" if lost else ""))

    def send(self, sample: Sample) -> None:
        self.put_raw(self.key_for(sample.actuator), encode_samples(sample))
        self.sent_samples += 1

    def send_batch(self, samples: Iterable[Sample]) -> None:
        """One batch per key (samples grouped by actuator, order kept), in ``layout``."""
        groups: dict[str, list[Sample]] = {}
        for s in samples:
            groups.setdefault(self.key_for(s.actuator), []).append(s)
        for key, group in groups.items():
            for i in range(0, len(group), SINK_BATCH):
                chunk = group[i:i + SINK_BATCH]
                self.put_raw(key, encode_samples(chunk, self.layout))
                self.sent_samples += len(chunk)

    def close(self) -> None:
        release(*self._listeners, *self._pubs.values(), session=self._session if self._own else None)
        self._listeners.clear()
        self._pubs.clear()
        if self._own:
            self._session = None

    def __enter__(self) -> ZenohTelemetryPublisher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
