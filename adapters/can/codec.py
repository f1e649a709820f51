"""Encode Samples and twin state into CAN frames and decode them back, from the DBC layout.

``MessagePacker`` is the one encoder (vectorised over frames, driven by the layout table read
from the DBC): the virtual bench packs whole chunks with ``PACKERS``, TWIN_STATE and the
per-sample functions below pack one frame with the same code.

``encode(sample, node)`` gives the 1 kHz pair (HYD_PRESSURE, HYD_MOTION); HYD_DRIVE goes out on
its own 100 Hz schedule with ``encode_drive``. A NaN value, or a sensor whose bit is set in
``sample.fault``, is sent as raw 0 with its status bit set. Values are rounded to the signal
resolution and clipped to what the raw field can hold (a value outside the DBC physical range
but inside the field is sent as is, so a receiver rejects it: that is how faults are injected).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can
import numpy as np

from hydrotwin.twin.sample import SENSOR_BITS, SENSORS, Sample

from hydrotwin.adapters.can.layout import (DRIVE, LAYOUT, MOTION, NODE_MAX, NODE_MIN, PRESSURE, SENSOR_SIGNALS,
                                          TWIN_STATE, MessageLayout)

_NP_CODES = {(8, False): "u1", (8, True): "i1", (16, False): "<u2", (16, True): "<i2",
             (32, False): "<u4", (32, True): "<i4"}
_CHANNEL = {name: i for i, name in enumerate(SENSORS)}


def _check_node(node: int) -> None:
    if not (NODE_MIN <= node <= NODE_MAX):
        raise ValueError(f"CAN node id {node} outside {NODE_MIN}..{NODE_MAX}")


class MessagePacker:
    """The one CAN encoder: SI values of any number of frames of one DBC message -> their data
    bytes, through a numpy record type built from the layout table. raw = round((value / si -
    offset) / scale), clipped to the raw field; a bad (NaN or flagged) value is sent as ``fill``."""

    def __init__(self, name: str) -> None:
        lay = LAYOUT[name]
        self.lay = lay
        self.dtype = np.dtype({"names": [s.name for s in lay.signals],
                               "formats": [_NP_CODES[(s.length, s.signed)] for s in lay.signals],
                               "offsets": [s.byte for s in lay.signals], "itemsize": lay.length})

    def raw(self, signal: str, values_si: np.ndarray, bad: np.ndarray, fill: int = 0) -> np.ndarray:
        s = self.lay.sig(signal)
        with np.errstate(invalid="ignore"):
            raw = np.rint((np.where(bad, 0.0, values_si) / s.si - s.offset) / s.scale)
        raw = np.clip(raw, s.type_min, s.type_max)
        raw[bad] = fill
        return raw

    def pack(self, n: int, raws: dict[str, np.ndarray]) -> bytes:
        """``n`` frames' data bytes (8 each) from raw arrays per signal (missing ones: 0)."""
        arr = np.zeros(n, dtype=self.dtype)
        for name, raw in raws.items():
            arr[name] = raw
        return arr.tobytes()


class SensorPacker(MessagePacker):
    """A sensor message (HYD_PRESSURE, HYD_MOTION, HYD_DRIVE) from rows of ``SENSORS`` values: a
    NaN or flagged value is sent as raw 0 with its status bit set (valve_cmd has none: 0 = hold)."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.cols = [(sig, _CHANNEL[f], bit) for sig, (f, bit) in SENSOR_SIGNALS[name].items()]

    def pack_rows(self, values: np.ndarray, faulty: np.ndarray, seq: np.ndarray) -> bytes:
        """``values``, ``faulty`` [n, len(SENSORS)]; ``seq`` [n] (sent mod 256)."""
        raws: dict[str, np.ndarray] = {}
        status = np.zeros(len(seq), dtype=np.uint8)
        for sig, col, bit in self.cols:
            v = values[:, col]
            bad = faulty[:, col] | ~np.isfinite(v)
            raws[sig] = self.raw(sig, v, bad)
            if bit is not None:
                status |= bad.astype(np.uint8) << bit
        raws["seq"] = np.asarray(seq) & 0xFF
        raws["status"] = status
        return self.pack(len(seq), raws)


PACKERS: dict[str, SensorPacker] = {m: SensorPacker(m) for m in (PRESSURE, MOTION, DRIVE)}
_TWIN_STATE = MessagePacker(TWIN_STATE)


def _encode_sensors(name: str, sample: Sample, node: int, seq: int, timestamp: float | None) -> can.Message:
    _check_node(node)
    values = np.array([[getattr(sample, f) for f in SENSORS]], dtype=float)
    faulty = np.array([[bool(sample.fault & SENSOR_BITS[f]) for f in SENSORS]])
    data = PACKERS[name].pack_rows(values, faulty, np.array([seq]))
    return can.Message(arbitration_id=LAYOUT[name].frame_id(node), is_extended_id=False, data=data,
                       timestamp=sample.t_s if timestamp is None else timestamp)


def encode_pressure(sample: Sample, node: int, timestamp: float | None = None) -> can.Message:
    """HYD_PRESSURE of ``sample`` (seq = sample.seq mod 256)."""
    return _encode_sensors(PRESSURE, sample, node, sample.seq, timestamp)


def encode_motion(sample: Sample, node: int, timestamp: float | None = None) -> can.Message:
    """HYD_MOTION of ``sample`` (seq = sample.seq mod 256)."""
    return _encode_sensors(MOTION, sample, node, sample.seq, timestamp)


def encode_drive(sample: Sample, node: int, seq: int, timestamp: float | None = None) -> can.Message:
    """HYD_DRIVE from ``sample``'s t_oil, n_shaft, tq_shaft; ``seq`` is the drive counter."""
    return _encode_sensors(DRIVE, sample, node, seq, timestamp)


def encode(sample: Sample, node: int) -> list[can.Message]:
    """The 1 kHz pair of ``sample``: [HYD_PRESSURE, HYD_MOTION], pressure first."""
    return [encode_pressure(sample, node), encode_motion(sample, node)]


@dataclass(frozen=True, slots=True)
class TwinState:
    """TWIN_STATE content in SI: leakage coefficient m3/(s Pa), efficiencies as fractions."""

    leak_coeff_m3_per_s_pa: float
    eta_v: float
    eta_m: float
    flags: int = 0
    seq: int = 0


def encode_twin_state(state: TwinState, node: int, timestamp: float | None = None) -> can.Message:
    """TWIN_STATE of ``node``; a non-finite estimate is sent as the raw maximum, outside the
    DBC range, so a receiver reads it as NaN."""
    _check_node(node)
    p = _TWIN_STATE
    raws = {}
    for name, x in (("leak_coeff", state.leak_coeff_m3_per_s_pa), ("eta_v", state.eta_v), ("eta_m", state.eta_m)):
        v = np.array([x], dtype=float)
        raws[name] = p.raw(name, v, ~np.isfinite(v), fill=p.lay.sig(name).type_max)
    raws["flags"] = np.array([state.flags & 0xFF])
    raws["seq"] = np.array([state.seq & 0xFF])
    return can.Message(arbitration_id=p.lay.frame_id(node), is_extended_id=False,
                       data=p.pack(1, raws), timestamp=timestamp or 0.0)


def decode_physical(lay: MessageLayout, data: bytes) -> dict[str, float]:
    """Physical values in DBC units (what cantools' ``decode_message`` gives, without choices)."""
    raws = lay.fmt.unpack_from(data)
    return {s.name: r * s.scale + s.offset for s, r in zip(lay.signals, raws)}


def decode_twin_state(msg: can.Message) -> TwinState | None:
    """TwinState of a TWIN_STATE frame of any node, None if it is not one (or not 8 bytes);
    a field out of its DBC range decodes as NaN."""
    lay = LAYOUT[TWIN_STATE]
    if (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd
            or (msg.arbitration_id & ~0x7F) != lay.base_id or len(msg.data) != 8):
        return None
    raws = lay.fmt.unpack_from(msg.data)
    out = {}
    for s, r in zip(lay.signals, raws):
        if s.name in ("flags", "seq"):
            out[s.name] = r
        else:
            out[s.name] = (r * s.scale + s.offset) * s.si if s.raw_min <= r <= s.raw_max else math.nan
    return TwinState(out["leak_coeff"], out["eta_v"], out["eta_m"], out["flags"], out["seq"])


__all__ = [
    "encode", "encode_pressure", "encode_motion", "encode_drive", "TwinState", "encode_twin_state",
    "decode_twin_state", "decode_physical", "MessagePacker", "SensorPacker", "PACKERS",
    "DRIVE", "MOTION", "PRESSURE", "TWIN_STATE",
]
