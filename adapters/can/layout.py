"""The CAN layout, read once from ``hydrotwin.dbc`` (the only place it is written down).

At import the DBC's messages, as cantools parses them, are turned into a fixed table per
message: byte offsets, ``struct`` codes, scales, signedness and the raw limits of each signal's
physical range. Decoders use this table with ``struct``/numpy; cantools is never called per
frame.

cantools' parse is kept beside the DBC in ``hydrotwin.dbc.json`` with the DBC's SHA-256, and
used where the hash is the DBC's own: ``import cantools`` imports python-can, and with it its
MF4 support (asammdf, pandas), about 0.2 s of CPU of a replay's 1.5 s start-up that a ``.log``
replay has no other use for. A DBC whose text differs from the hash (its line ends aside) is
parsed by cantools as before; ``python -m hydrotwin.adapters.can.layout`` writes the file again,
and a test holds it to cantools' parse.
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
import sys
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

from hydrotwin.twin.units import M3S_PER_LPM, PA_PER_BAR, RAD_S_PER_RPM, UNITS

DBC_PATH = Path(__file__).with_name("hydrotwin.dbc")
PARSE_PATH = DBC_PATH.with_name(DBC_PATH.name + ".json")

# Message names and their per-node id base (DBC holds node 1: base + 1).
PRESSURE, MOTION, DRIVE, TWIN_STATE = "HYD_PRESSURE", "HYD_MOTION", "HYD_DRIVE", "TWIN_STATE"
MESSAGES = (PRESSURE, MOTION, DRIVE, TWIN_STATE)
NODE_MIN, NODE_MAX = 1, 127

# DBC unit string -> factor to the SI unit of the Sample field (temperature stays in C).
DBC_UNIT_TO_SI: dict[str | None, float] = {
    None: 1.0, "": 1.0, "bar": PA_PER_BAR, "mm": UNITS["mm"][1], "L/min": M3S_PER_LPM, "%": UNITS["pct"][1],
    "degC": 1.0, "rpm": RAD_S_PER_RPM, "Nm": 1.0, "m3/(s Pa)": 1.0,
}

# DBC signal -> (Sample field, bit index in the message's status byte or None).
SENSOR_SIGNALS: dict[str, dict[str, tuple[str, int | None]]] = {
    PRESSURE: {"p_pump": ("p_pump_pa", 0), "p_cyl": ("p_cyl_pa", 1), "p_tank": ("p_tank_pa", 2)},
    MOTION: {"x_piston": ("x_m", 0), "q_pump": ("q_pump_m3_per_s", 1), "valve_cmd": ("valve_cmd", None)},
    DRIVE: {"t_oil": ("t_oil_c", 0), "n_shaft": ("n_shaft_rad_per_s", 1), "tq_shaft": ("tq_shaft_nm", 2)},
}

_CODES = {(8, False): "B", (8, True): "b", (16, False): "H", (16, True): "h",
          (32, False): "I", (32, True): "i"}


@dataclass(frozen=True, slots=True)
class SignalLayout:
    name: str
    byte: int            # first byte in the 8 data bytes
    length: int          # bits (8, 16 or 32)
    signed: bool
    scale: float         # DBC scale: physical = raw * scale + offset (DBC unit)
    offset: float
    minimum: float       # physical range in DBC units
    maximum: float
    unit: str
    si: float            # DBC unit -> SI factor
    raw_min: int         # raw limits of the physical range (inclusive)
    raw_max: int
    type_min: int        # limits of the raw type
    type_max: int


@dataclass(frozen=True, slots=True)
class MessageLayout:
    name: str
    base_id: int         # id of node n is base_id + n
    length: int
    signals: tuple[SignalLayout, ...]
    fmt: struct.Struct   # unpacks all signals in ``signals`` order
    index: dict[str, int]  # signal name -> position in ``signals``

    def frame_id(self, node: int) -> int:
        return self.base_id + node

    def sig(self, name: str) -> SignalLayout:
        return self.signals[self.index[name]]


def cantools_parse(dbc_path: Path = DBC_PATH) -> dict:
    """MESSAGES' fields as cantools parses ``dbc_path``: plain numbers and strings (JSON)."""
    import cantools

    db = cantools.database.load_file(str(dbc_path))
    out = {}
    for name in MESSAGES:
        m = db.get_message_by_name(name)
        out[name] = {"frame_id": m.frame_id, "length": m.length, "is_extended_frame": bool(m.is_extended_frame),
                     "signals": [{"name": g.name, "start": g.start, "length": g.length,
                                  "byte_order": g.byte_order, "is_signed": bool(g.is_signed),
                                  "scale": g.scale, "offset": g.offset, "minimum": g.minimum,
                                  "maximum": g.maximum, "unit": g.unit} for g in m.signals]}
    return out


def dbc_sha256(dbc_path: Path = DBC_PATH) -> str:
    """The DBC's SHA-256, its line ends as LF (a checkout with CRLF parses the same)."""
    return hashlib.sha256(dbc_path.read_bytes().replace(b"\r\n", b"\n")).hexdigest()


def parse(dbc_path: Path = DBC_PATH, parse_path: Path = PARSE_PATH) -> dict:
    """cantools' parse of ``dbc_path``: the one kept in ``parse_path`` if it was made from these
    bytes, else cantools' own."""
    try:
        kept = json.loads(parse_path.read_text(encoding="utf-8"))
        if kept["dbc_sha256"] == dbc_sha256(dbc_path):
            return kept["messages"]
    except (OSError, ValueError, KeyError, TypeError):
        pass  # no file, or not one of ours: the DBC itself
    return cantools_parse(dbc_path)


def write_parse(dbc_path: Path = DBC_PATH, parse_path: Path = PARSE_PATH) -> None:
    """Keep cantools' parse of ``dbc_path`` in ``parse_path``, with the DBC's hash."""
    doc = {"dbc": dbc_path.name, "dbc_sha256": dbc_sha256(dbc_path), "messages": cantools_parse(dbc_path)}
    parse_path.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


def _signal(sig) -> SignalLayout:
    if sig.byte_order != "little_endian" or sig.start % 8 or (sig.length, sig.is_signed) not in _CODES:
        raise ValueError(f"{DBC_PATH.name}: signal {sig.name} is not a byte-aligned Intel 8/16/32-bit field")
    scale, offset = float(sig.scale), float(sig.offset)
    if sig.is_signed:
        tmin, tmax = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    else:
        tmin, tmax = 0, (1 << sig.length) - 1
    lo = float(sig.minimum) if sig.minimum is not None else tmin * scale + offset
    hi = float(sig.maximum) if sig.maximum is not None else tmax * scale + offset
    # raw limits: the raw values whose physical value lies in [lo, hi] (tolerant to decimal rounding)
    eps = 1e-6
    rmin = max(tmin, math.ceil((lo - offset) / scale - eps))
    rmax = min(tmax, math.floor((hi - offset) / scale + eps))
    unit = sig.unit or ""
    if unit not in DBC_UNIT_TO_SI:
        raise ValueError(f"{DBC_PATH.name}: signal {sig.name}: unknown unit {unit!r}")
    return SignalLayout(sig.name, sig.start // 8, sig.length, bool(sig.is_signed), scale, offset,
                        lo, hi, unit, DBC_UNIT_TO_SI[unit], rmin, rmax, tmin, tmax)


def _message(name: str, fields: dict) -> MessageLayout:
    msg = SimpleNamespace(**fields)  # the parse's fields by the names cantools gives them
    if msg.is_extended_frame or msg.length != 8 or (msg.frame_id & 0x7F) != 1:
        raise ValueError(f"{DBC_PATH.name}: {name} must be an 8-byte standard frame of node 1")
    sigs = tuple(sorted((_signal(SimpleNamespace(**s)) for s in msg.signals), key=lambda s: s.byte))
    fmt, pos = "<", 0
    for s in sigs:
        if s.byte < pos:
            raise ValueError(f"{DBC_PATH.name}: {name}.{s.name} overlaps")
        fmt += "x" * (s.byte - pos) + _CODES[(s.length, s.signed)]
        pos = s.byte + s.length // 8
    fmt += "x" * (msg.length - pos)
    return MessageLayout(name, msg.frame_id - 1, msg.length, sigs, struct.Struct(fmt),
                         {s.name: i for i, s in enumerate(sigs)})


def layouts(messages: dict) -> dict[str, MessageLayout]:
    """The tables of a parse (``parse()``'s)."""
    return {name: _message(name, messages[name]) for name in MESSAGES}


LAYOUT: dict[str, MessageLayout] = layouts(parse())
BASE_IDS: dict[int, str] = {m.base_id: m.name for m in LAYOUT.values()}


def classify_id(can_id: int) -> tuple[str, int] | None:
    """(message name, node) for an 11-bit id of the contract, else None."""
    name = BASE_IDS.get(can_id & ~0x7F)
    node = can_id & 0x7F
    if name is None or node < NODE_MIN:
        return None
    return name, node


if __name__ == "__main__":  # python -m hydrotwin.adapters.can.layout: keep the DBC's parse again
    write_parse()
    print(f"{PARSE_PATH}: cantools' parse of {DBC_PATH.name}", file=sys.stderr)
