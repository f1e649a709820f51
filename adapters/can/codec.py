"""Encode Samples and twin state into CAN frames and decode them back, from the DBC layout.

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

from hydrotwin.twin.sample import SENSOR_BITS, Sample

from hydrotwin.adapters.can.layout import (DRIVE, LAYOUT, MOTION, NODE_MAX, NODE_MIN, PRESSURE, SENSOR_SIGNALS, TWIN_STATE,
                         MessageLayout)

# TWIN_STATE.flags bits
FLAG_LEAKAGE = 1 << 0
FLAG_EFFICIENCY = 1 << 1
FLAG_OVER_TEMPERATURE = 1 << 2
FLAG_OVER_PRESSURE = 1 << 3
FLAG_SENSOR_FAULT = 1 << 4
FLAG_STALE_INPUT = 1 << 5

def _check_node(node: int) -> None:
    if not (NODE_MIN <= node <= NODE_MAX):
        raise ValueError(f"CAN node id {node} outside {NODE_MIN}..{NODE_MAX}")


def _raw(value: float, s) -> int:
    r = round((value / s.si - s.offset) / s.scale)
    return min(max(r, s.type_min), s.type_max)


def _encode_sensors(name: str, sample: Sample, node: int, seq: int, timestamp: float | None) -> can.Message:
    _check_node(node)
    lay = LAYOUT[name]
    raws = []
    status = 0
    for s in lay.signals:
        if s.name == "seq":
            raws.append(seq & 0xFF)
        elif s.name == "status":
            raws.append(None)  # filled below
        else:
            field, bit = SENSOR_SIGNALS[name][s.name]
            v = getattr(sample, field)
            bad = (sample.fault & SENSOR_BITS[field]) or not math.isfinite(v)
            if bad and bit is not None:
                status |= 1 << bit
                raws.append(0)
            elif bad:  # no status bit (valve_cmd): send hold
                raws.append(0)
            else:
                raws.append(_raw(v, s))
    raws = [status if r is None else r for r in raws]
    return can.Message(arbitration_id=lay.frame_id(node), is_extended_id=False,
                       data=lay.fmt.pack(*raws),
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
    _check_node(node)
    lay = LAYOUT[TWIN_STATE]
    vals = {"leak_coeff": state.leak_coeff_m3_per_s_pa, "eta_v": state.eta_v, "eta_m": state.eta_m}
    raws = []
    for s in lay.signals:
        if s.name in vals:
            v = vals[s.name]
            raws.append(_raw(v, s) if math.isfinite(v) else s.type_max)
        elif s.name == "flags":
            raws.append(state.flags & 0xFF)
        else:
            raws.append(state.seq & 0xFF)
    return can.Message(arbitration_id=lay.frame_id(node), is_extended_id=False,
                       data=lay.fmt.pack(*raws), timestamp=timestamp or 0.0)


def decode_raw(lay: MessageLayout, data: bytes) -> tuple[int, ...]:
    """Raw integers of all signals of ``lay`` in ``lay.signals`` order (data must be 8 bytes)."""
    return lay.fmt.unpack_from(data)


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


def node_of(msg: can.Message) -> int:
    return msg.arbitration_id & 0x7F


__all__ = [
    "encode", "encode_pressure", "encode_motion", "encode_drive", "TwinState", "encode_twin_state",
    "decode_twin_state", "decode_raw", "decode_physical", "FLAG_LEAKAGE", "FLAG_EFFICIENCY",
    "FLAG_OVER_TEMPERATURE", "FLAG_OVER_PRESSURE", "FLAG_SENSOR_FAULT", "FLAG_STALE_INPUT",
    "DRIVE", "MOTION", "PRESSURE", "TWIN_STATE", "node_of",
]
