"""A machine's own CAN layout: the ``[can]`` section of a config file (load and validate).

```toml
[can]
dbc = "machine.dbc"      # relative to the config file; anything cantools loads (.dbc .kcd .sym .arxml)
j1939 = true             # 29-bit ids matched by PGN whatever the priority; source address = actuator
# counter = "EHYD1.Counter"  # optional: a rolling counter where the machine has one
# twin_state = { message = "TWINST", eta_v = "VolEff", eta_m = "MechEff", leak_coeff_40c = "Leak", flags = "Flags" }
# source_address = "0x2A"  # J1939: our source address for TWIN_STATE (default 0x2A)
[can.signals]            # twin channel = "MESSAGE.SIGNAL"
p_pump_bar = "EHYD1.PumpOutletPressure"
[can.actuators]          # optional names; default sa<hex> (J1939) or node<n>
"0x21" = "excavator-7/boom"
```

The DBC's unit strings are converted to the twin's SI channels through one table
(``UNITS``); cantools is the source of truth for each signal's layout (``machine_decoder`` turns
it into numpy decoding). Every mistake is one line naming the file and the key.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from hydrotwin.twin.sample import SENSORS

from hydrotwin.adapters.errors import UserError

# twin channel key -> (SENSORS field, dimension); the key's suffix is the channel's edge unit
CHANNELS: dict[str, tuple[str, str]] = {
    "p_pump_bar": ("p_pump_pa", "pressure"),
    "p_cyl_bar": ("p_cyl_pa", "pressure"),
    "p_tank_bar": ("p_tank_pa", "pressure"),
    "x_mm": ("x_m", "length"),
    "q_pump_lpm": ("q_pump_m3_per_s", "flow"),
    "valve_pct": ("valve_cmd", "fraction"),
    "t_oil_c": ("t_oil_c", "temperature"),
    "n_rpm": ("n_shaft_rad_per_s", "angular_speed"),
    "tq_nm": ("tq_shaft_nm", "torque"),
}
REQUIRED = ("p_pump_bar", "p_cyl_bar", "x_mm")
# the twin's edge sensor names (``[envelope] absent_sensors``) of each channel
EDGE_NAME = {"p_pump_bar": "p_pump", "p_cyl_bar": "p_cyl", "p_tank_bar": "p_tank", "x_mm": "x",
             "q_pump_lpm": "q_pump", "valve_pct": "valve_cmd", "t_oil_c": "t_oil",
             "n_rpm": "n_shaft", "tq_nm": "tq_shaft"}

# DBC unit string (lower case, spaces removed) -> (dimension, factor to SI, offset to SI);
# temperature stays in C inside the twin (see hydrotwin.twin.units)
UNITS: dict[str, tuple[str, float, float]] = {
    "pa": ("pressure", 1.0, 0.0), "kpa": ("pressure", 1e3, 0.0), "mpa": ("pressure", 1e6, 0.0),
    "bar": ("pressure", 1e5, 0.0), "mbar": ("pressure", 1e2, 0.0),
    "psi": ("pressure", 6894.757293168361, 0.0),
    "m": ("length", 1.0, 0.0), "mm": ("length", 1e-3, 0.0), "cm": ("length", 1e-2, 0.0),
    "l/min": ("flow", 1e-3 / 60.0, 0.0), "lpm": ("flow", 1e-3 / 60.0, 0.0),
    "m3/s": ("flow", 1.0, 0.0), "m^3/s": ("flow", 1.0, 0.0), "l/s": ("flow", 1e-3, 0.0),
    "degc": ("temperature", 1.0, 0.0), "°c": ("temperature", 1.0, 0.0), "c": ("temperature", 1.0, 0.0),
    "deg_c": ("temperature", 1.0, 0.0), "k": ("temperature", 1.0, -273.15),
    "rpm": ("angular_speed", 2.0 * math.pi / 60.0, 0.0), "1/min": ("angular_speed", 2.0 * math.pi / 60.0, 0.0),
    "rad/s": ("angular_speed", 1.0, 0.0),
    "nm": ("torque", 1.0, 0.0), "n.m": ("torque", 1.0, 0.0), "n·m": ("torque", 1.0, 0.0),
    "n*m": ("torque", 1.0, 0.0), "knm": ("torque", 1e3, 0.0),
    "%": ("fraction", 0.01, 0.0),
}
_UNIT_HINT = {"pressure": "bar, kPa, MPa, psi", "length": "mm, m", "flow": "L/min, m3/s",
              "temperature": "degC, K", "angular_speed": "rpm", "torque": "Nm", "fraction": "%"}

DEFAULT_TWIN_SA = 0x2A


def unit_to_si(unit: str | None, dimension: str, what: str) -> tuple[float, float]:
    """(factor, offset) from a DBC unit to the SI unit of ``dimension``; UserError naming
    ``what`` (file: key: MESSAGE.SIGNAL) for an unknown or incompatible unit. A valve command
    without a unit is taken as a fraction (-1..1)."""
    u = (unit or "").strip().lower().replace(" ", "")
    if not u and dimension == "fraction":
        return 1.0, 0.0
    ent = UNITS.get(u)
    if ent is None:
        raise UserError(f"{what}: unknown unit {unit!r} (a {dimension.replace('_', ' ')} "
                        f"needs one of {_UNIT_HINT[dimension]})")
    if ent[0] != dimension:
        raise UserError(f"{what}: unit {unit!r} is a {ent[0].replace('_', ' ')}, not a "
                        f"{dimension.replace('_', ' ')} ({_UNIT_HINT[dimension]})")
    return ent[1], ent[2]


@dataclass(frozen=True)
class MappedSignal:
    channel: str          # twin channel key ("p_pump_bar")
    column: int           # index in SENSORS
    message: str
    signal: str
    factor: float         # DBC physical -> SI
    offset: float


@dataclass(frozen=True)
class MachineMap:
    """A validated ``[can]`` section: the cantools database and what each channel reads."""

    where: str
    dbc_path: Path
    db: object                                  # cantools.database.Database
    j1939: bool
    signals: tuple[MappedSignal, ...]
    actuators: dict[int, str] = field(default_factory=dict)
    # TWIN_STATE in the machine's own message: (message, ((field, signal), ...)), if mapped
    twin_state: tuple[str, tuple[tuple[str, str], ...]] | None = None
    source_address: int = DEFAULT_TWIN_SA       # J1939: ours, for TWIN_STATE
    # optional rolling counter ("MESSAGE", "SIGNAL"): its message is then the sample clock
    counter: tuple[str, str] | None = None

    @property
    def messages(self) -> tuple[str, ...]:
        """Mapped message names in order of first use."""
        return tuple(dict.fromkeys(s.message for s in self.signals))

    @property
    def absent(self) -> tuple[str, ...]:
        """Edge sensor names (``absent_sensors``) of the channels the machine does not have."""
        have = {s.channel for s in self.signals}
        return tuple(EDGE_NAME[c] for c in CHANNELS if c not in have)

    def actuator_name(self, key: int) -> str:
        """The actuator of a source address (J1939) or node number."""
        name = self.actuators.get(key)
        if name:
            return name
        return f"sa{key:02x}" if self.j1939 else f"node{key}"


def _int_key(raw: str, where: str, qual: str) -> int:
    try:
        v = int(raw, 0)
    except (TypeError, ValueError):
        raise UserError(f"{where}: {qual}: expected a number such as \"0x21\", got {raw!r}") from None
    if not 0 <= v <= 0xFD:
        raise UserError(f"{where}: {qual}: must be in 0..0xFD, got {raw}")
    return v


def load_dbc(path: Path, where: str, key: str = "can.dbc"):
    import cantools

    if not path.exists():
        raise UserError(f"{where}: {key}: {path}: file not found")
    try:
        return cantools.database.load_file(str(path), strict=False)
    except Exception as exc:  # cantools raises many types for a file it cannot parse
        msg = " ".join(str(exc).split())[:200]
        raise UserError(f"{where}: {key}: {path.name} does not parse: {msg}") from None


def machine_from_dict(table: dict, where: str, base_dir: Path) -> MachineMap:
    """A ``MachineMap`` from the parsed ``[can]`` table of the file ``where``."""
    if not isinstance(table, dict):
        raise UserError(f"{where}: can: expected a table [can]")
    known = {"dbc", "j1939", "signals", "actuators", "twin_state", "source_address", "counter"}
    for k in table:
        if k not in known:
            raise UserError(f"{where}: can.{k}: unknown key (known: {', '.join(sorted(known))})")
    dbc = table.get("dbc")
    if not isinstance(dbc, str) or not dbc:
        raise UserError(f"{where}: can.dbc: expected the path of a database file")
    j1939 = table.get("j1939", False)
    if not isinstance(j1939, bool):
        raise UserError(f"{where}: can.j1939: expected true or false")
    dbc_path = (base_dir / dbc) if not Path(dbc).is_absolute() else Path(dbc)
    db = load_dbc(dbc_path, where)
    sigs = table.get("signals")
    if not isinstance(sigs, dict) or not sigs:
        raise UserError(f"{where}: can.signals: expected a table of channel = \"MESSAGE.SIGNAL\"")
    seen: dict[tuple[str, str], str] = {}
    mapped: list[MappedSignal] = []
    for ch, ref in sigs.items():
        qual = f"can.signals.{ch}"
        if ch not in CHANNELS:
            raise UserError(f"{where}: {qual}: unknown channel (known: {', '.join(CHANNELS)})")
        if not isinstance(ref, str) or ref.count(".") != 1:
            raise UserError(f"{where}: {qual}: expected \"MESSAGE.SIGNAL\", got {ref!r}")
        mname, sname = ref.split(".")
        try:
            msg = db.get_message_by_name(mname)
        except KeyError:
            raise UserError(f"{where}: {qual}: message {mname!r} is not in {dbc_path.name}") from None
        try:
            sig = msg.get_signal_by_name(sname)
        except KeyError:
            raise UserError(f"{where}: {qual}: message {mname} has no signal {sname!r}") from None
        if (mname, sname) in seen:
            raise UserError(f"{where}: {qual}: {ref} is already mapped to {seen[(mname, sname)]}")
        seen[(mname, sname)] = ch
        if j1939 and not msg.is_extended_frame:
            raise UserError(f"{where}: {qual}: {mname} has an 11-bit id (0x{msg.frame_id:X}) "
                            "but can.j1939 = true needs 29-bit ids")
        col, dim = SENSORS.index(CHANNELS[ch][0]), CHANNELS[ch][1]
        factor, offset = unit_to_si(sig.unit, dim, f"{where}: {qual}: {ref}")
        mapped.append(MappedSignal(ch, col, mname, sname, factor, offset))
    # a channel mapped twice is a TOML duplicate key (tomllib refuses it: see machine_from_toml)
    missing = [c for c in REQUIRED if c not in sigs]
    if missing:
        raise UserError(f"{where}: can.signals.{missing[0]}: required channel missing "
                        f"(pump pressure, cap pressure and position are needed)")
    acts_raw = table.get("actuators", {})
    if not isinstance(acts_raw, dict):
        raise UserError(f"{where}: can.actuators: expected a table of \"0x21\" = \"machine/actuator\"")
    actuators: dict[int, str] = {}
    for k, v in acts_raw.items():
        qual = f"can.actuators.{k}"
        if not isinstance(v, str) or not v or any(c in v for c in " *$#?"):
            raise UserError(f"{where}: {qual}: expected a name such as \"excavator-7/boom\"")
        actuators[_int_key(k, where, qual)] = v
    twin_state = _twin_state(table.get("twin_state"), db, where, dbc_path.name)
    counter = _counter(table.get("counter"), db, {s.message for s in mapped}, where)
    sa = table.get("source_address", DEFAULT_TWIN_SA)
    sa = _int_key(sa, where, "can.source_address") if isinstance(sa, str) else sa
    if isinstance(sa, bool) or not isinstance(sa, int) or not 0 <= sa <= 0xFD:
        raise UserError(f"{where}: can.source_address: expected 0..0xFD")
    return MachineMap(where, dbc_path, db, j1939, tuple(mapped), actuators, twin_state, sa, counter)


def _counter(raw, db, mapped_messages: set[str], where: str) -> tuple[str, str] | None:
    """``counter = "MESSAGE.SIGNAL"``: an unsigned integer signal of a mapped message."""
    if raw is None:
        return None
    if not isinstance(raw, str) or raw.count(".") != 1:
        raise UserError(f"{where}: can.counter: expected \"MESSAGE.SIGNAL\", got {raw!r}")
    mname, sname = raw.split(".")
    if mname not in mapped_messages:
        raise UserError(f"{where}: can.counter: {mname} is not a message the signal map uses")
    try:
        sig = db.get_message_by_name(mname).get_signal_by_name(sname)
    except KeyError:
        raise UserError(f"{where}: can.counter: message {mname} has no signal {sname!r}") from None
    if sig.is_signed or getattr(sig, "is_float", False) or sig.scale != 1 or sig.offset != 0 \
            or not 2 <= sig.length <= 32:
        raise UserError(f"{where}: can.counter: {raw} is not a plain unsigned 2-32 bit counter")
    return mname, sname


TWIN_STATE_FIELDS = ("leak_coeff_40c", "eta_v", "eta_m", "flags")


def _twin_state(raw, db, where: str, dbc_name: str):
    """``twin_state = {message = "TWINST", eta_v = "VolEfficiency", ...}`` validated."""
    if raw is None:
        return None
    if not isinstance(raw, dict) or not isinstance(raw.get("message"), str):
        raise UserError(f"{where}: can.twin_state: expected {{message = \"NAME\", eta_v = \"SIGNAL\", ...}} "
                        f"(fields {', '.join(TWIN_STATE_FIELDS)})")
    try:
        msg = db.get_message_by_name(raw["message"])
    except KeyError:
        raise UserError(f"{where}: can.twin_state.message: {raw['message']!r} is not in {dbc_name}") from None
    pairs = []
    for k, v in raw.items():
        if k == "message":
            continue
        if k not in TWIN_STATE_FIELDS:
            raise UserError(f"{where}: can.twin_state.{k}: unknown field (known: {', '.join(TWIN_STATE_FIELDS)})")
        try:
            msg.get_signal_by_name(v)
        except (KeyError, TypeError):
            raise UserError(f"{where}: can.twin_state.{k}: message {msg.name} has no signal {v!r}") from None
        pairs.append((k, v))
    return msg.name, tuple(pairs)


def machine_from_toml(text: str, where: str, base_dir: Path) -> MachineMap | None:
    """The ``[can]`` section of a config's text, or None without one."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        # tomllib's message for a channel given twice: "Cannot overwrite a value (at line N ...)"
        raise UserError(f"{where}: invalid TOML (a channel mapped twice?): {exc}") from None
    table = doc.get("can")
    return None if table is None else machine_from_dict(table, where, base_dir)


def load_machine(path: str | Path | None) -> MachineMap | None:
    """The machine layout of a config file, or None (the built-in contract applies)."""
    if path is None:
        return None
    from hydrotwin.adapters.config_files import read_text

    p = Path(path)
    return machine_from_toml(read_text(p, "config file"), str(p), p.parent)
