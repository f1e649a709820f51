"""Duty cycles and faults as data, and the TOML text that describes them (pure: no I/O).

A scenario is a cycle of phases (lift / hold / lower / idle), repeated (or not) for a default
duration, with faults (steps and ramps of seal leakage, pump leakage, cooler capacity and
payload) and optional parameter overrides. ``parse_scenario(text, where)`` builds one from TOML
text; ``hydrotwin.adapters.rig.scenario_files.load_builtin(name)`` reads the ones shipped with the package.

TOML layout (keys carry units like ``hydrotwin.twin.params``: ``duration_s``, ``duration_min``)::

    description = "..."          # optional
    duration_s = 60              # required: default simulated duration
    repeat = true                # repeat the phase list as cycles (default true); if false the
                                 # last phase simply continues after the list ends
    initial_temp_c = 40          # optional, overrides params.thermal.initial_c
    ambient_c = 25               # optional, overrides params.thermal.ambient_c
    initial_x_m = 0              # optional piston start position (0 = resting on the bottom stop)
    payload_schedule_kg = [500, 800]   # optional: moving mass of cycle k is entry k % len

    [[phase]]
    kind = "lift"                # lift | hold | lower | idle
    duration_s = 2.2
    valve = 1.0                  # spool opening fraction 0..1 (lift: +, lower: -; hold/idle: 0)
    ramp_s = 0.15                # linear command ramp from the previous phase's command
    unload = false               # pump line dumped to tank (default: true only for idle)

    [[fault]]
    kind = "seal_wear"           # seal_wear (C_t x), pump_wear (C_p x), cooler (capacity 0..1),
                                 # payload (moving mass, to_kg)
    at_s = 60                    # start time
    ramp_s = 600                 # 0 = step
    to = 50.0                    # value reached at at_s + ramp_s (payload: to_kg = 800)

    [params.thermal]             # any twin.params section, as in a --config file
    heat_capacity_kj_per_k = 250

Top-level tables the scenario does not own (e.g. ``[[sensor_fault]]``, read by the bench) are
kept verbatim in ``Scenario.extra``; an unknown key inside an owned table is an error naming
the key and the file.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np

from hydrotwin.twin.params import ConfigError, Params, check_number, params_from_dict
from hydrotwin.twin.units import dimension, split_unit

PHASE_KINDS: tuple[str, ...] = ("lift", "hold", "lower", "idle")  # phase_code = index
FAULT_KINDS: tuple[str, ...] = ("seal_wear", "pump_wear", "cooler", "payload")
DEFAULT_RAMP_S = 0.15


@dataclass(frozen=True)
class Phase:
    """One phase of a duty cycle. ``valve_cmd`` is signed: + meters pump to cap (lift),
    - cap to tank (lower), 0 closed (hold, idle)."""

    kind: str
    duration_s: float
    valve_cmd: float
    ramp_s: float = DEFAULT_RAMP_S
    unload: bool = False

    @property
    def code(self) -> int:
        return PHASE_KINDS.index(self.kind)


@dataclass(frozen=True)
class Fault:
    """A step (``ramp_s == 0``) or linear ramp of one plant quantity from its value at ``at_s``
    to ``to``: a multiplier for seal_wear / pump_wear, capacity fraction for cooler, kg for
    payload."""

    kind: str
    at_s: float
    to: float
    ramp_s: float = 0.0


@dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float
    phases: tuple[Phase, ...]
    repeat: bool = True
    faults: tuple[Fault, ...] = ()
    description: str = ""
    initial_temp_c: float | None = None
    ambient_c: float | None = None
    initial_x_m: float = 0.0
    payload_schedule_kg: tuple[float, ...] = ()
    params_doc: dict[str, Any] = field(default_factory=dict)  # raw [params.*] tables
    extra: dict[str, Any] = field(default_factory=dict)  # top-level tables we do not own
    where: str = "<scenario>"

    @property
    def cycle_s(self) -> float:
        return float(sum(p.duration_s for p in self.phases))

    def params(self, base: Params | None = None) -> Params:
        """``base`` overlaid with the scenario's [params.*] tables, initial and ambient temperature."""
        p = params_from_dict(self.params_doc, self.where, base or Params())
        th = p.thermal
        if self.initial_temp_c is not None:
            th = replace(th, initial_c=self.initial_temp_c)
        if self.ambient_c is not None:
            th = replace(th, ambient_c=self.ambient_c)
        return replace(p, thermal=th)


def steady(name: str = "steady", valve_cmd: float = 1.0, duration_s: float = 10.0,
           unload: bool = False) -> Scenario:
    """A one-phase scenario (no repeat): valve ramped to ``valve_cmd`` and held there."""
    kind = "lift" if valve_cmd > 0 else "lower" if valve_cmd < 0 else ("idle" if unload else "hold")
    return Scenario(name=name, duration_s=duration_s, repeat=False,
                    phases=(Phase(kind, duration_s, valve_cmd, DEFAULT_RAMP_S, unload),))


# ---------------------------------------------------------------------------- schedule


class Inputs(NamedTuple):
    """Exogenous inputs of the plant at times ``t`` (arrays of the same shape)."""

    valve_cmd: np.ndarray  # signed spool command, -1..1
    unload_cmd: np.ndarray  # 0/1 dump valve command
    mass_kg: np.ndarray  # moving mass (payload plus moving parts)
    seal_factor: np.ndarray  # C_t multiplier
    pump_wear_factor: np.ndarray  # C_p multiplier
    cooler_factor: np.ndarray  # cooler capacity 0..1
    phase_code: np.ndarray  # index into PHASE_KINDS
    phase_index: np.ndarray  # index into Scenario.phases
    cycle_index: np.ndarray


class Schedule:
    """Evaluates a scenario's inputs at any times (vectorised; exact piecewise-linear)."""

    def __init__(self, scenario: Scenario, base_mass_kg: float):
        self.scenario = scenario
        self.base_mass_kg = float(base_mass_kg)
        ph = scenario.phases
        self._dur = np.array([p.duration_s for p in ph])
        self._start = np.concatenate(([0.0], np.cumsum(self._dur)[:-1]))
        self._cycle = float(self._dur.sum())
        self._cmd = np.array([p.valve_cmd for p in ph])
        # the command each phase ramps from: the previous phase's (cycle 0 phase 0: closed)
        self._prev = np.roll(self._cmd, 1)
        self._ramp = np.array([p.ramp_s for p in ph])
        self._unload = np.array([1.0 if p.unload else 0.0 for p in ph])
        self._code = np.array([p.code for p in ph], dtype=np.int8)
        self._faults = {k: sorted((f for f in scenario.faults if f.kind == k), key=lambda f: f.at_s)
                        for k in FAULT_KINDS}

    def _locate(self, t: np.ndarray):
        n = len(self._dur)
        if self.scenario.repeat:
            cyc = np.floor(t / self._cycle)
            tc = t - cyc * self._cycle
            j = np.clip(np.searchsorted(self._start, tc, side="right") - 1, 0, n - 1)
        else:
            cyc = np.zeros_like(t)
            j = np.clip(np.searchsorted(self._start, t, side="right") - 1, 0, n - 1)
            tc = t
        return cyc.astype(np.int64), j, tc - self._start[j]

    def _base_mass(self, cyc: np.ndarray) -> np.ndarray:
        sched = self.scenario.payload_schedule_kg
        if sched:
            return np.asarray(sched, dtype=float)[cyc % len(sched)]
        return np.full(cyc.shape, self.base_mass_kg)

    def _faulted(self, kind: str, t: np.ndarray, base: np.ndarray, upto: int | None = None) -> np.ndarray:
        faults = self._faults[kind][:upto]
        value = base
        for i, f in enumerate(faults):
            t0 = np.array([f.at_s])
            frm = float(self._faulted(kind, t0, self._base_at(kind, t0), i)[0])
            frac = np.clip((t - f.at_s) / f.ramp_s, 0.0, 1.0) if f.ramp_s > 0 else 1.0
            value = np.where(t >= f.at_s, frm + (f.to - frm) * frac, value)
        return value

    def _base_at(self, kind: str, t: np.ndarray) -> np.ndarray:
        if kind == "payload":
            return self._base_mass(self._locate(t)[0])
        return np.ones_like(t)

    def inputs(self, t) -> Inputs:
        t = np.asarray(t, dtype=float)
        cyc, j, tau = self._locate(t)
        ramp = self._ramp[j]
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(ramp > 0, np.clip(tau / np.where(ramp > 0, ramp, 1.0), 0.0, 1.0), 1.0)
        prev = np.where((cyc == 0) & (j == 0), 0.0, self._prev[j])
        cmd = prev + (self._cmd[j] - prev) * frac
        ones = np.ones_like(t)
        return Inputs(
            valve_cmd=cmd,
            unload_cmd=self._unload[j],
            mass_kg=self._faulted("payload", t, self._base_mass(cyc)),
            seal_factor=self._faulted("seal_wear", t, ones),
            pump_wear_factor=self._faulted("pump_wear", t, ones),
            cooler_factor=self._faulted("cooler", t, ones),
            phase_code=self._code[j],
            phase_index=j,
            cycle_index=cyc,
        )


# ---------------------------------------------------------------------------- TOML parsing

# table -> {base name: dimension | "str" | "bool" | "number" | "list:<dimension>"}
_TOP = {"name": "str", "description": "str", "duration": "time", "repeat": "bool",
        "initial_temp": "temperature", "ambient": "temperature", "initial_x": "length",
        "payload_schedule": "list:mass"}
_PHASE = {"kind": "str", "duration": "time", "valve": "fraction", "ramp": "time", "unload": "bool"}
_FAULT = {"kind": "str", "at": "time", "ramp": "time", "to": "number"}  # payload: to_kg
_OWNED_TABLES = ("phase", "fault", "params")


def _fail(where: str, msg: str) -> ConfigError:
    return ConfigError(f"{where}: {msg}")


def _read_table(table: dict[str, Any], spec: dict[str, str], where: str, ctx: str) -> dict[str, Any]:
    """Validate ``table`` against ``spec``; returns {base: SI value or str/bool}.

    A key is its base name plus a unit of the spec's dimension (``duration_min``); plain
    kinds (str, bool, number, fraction) are also accepted without a unit. A number given with a
    unit is stored under ``base + "@" + dimension`` (used by ``to_kg``)."""
    out: dict[str, Any] = {}
    for key, raw in table.items():
        qual = f"{ctx}{key}"
        kind = spec.get(key)
        if kind in ("str", "bool", "number", "fraction"):
            base, unit = key, None
        else:
            base, unit = split_unit(key)
            kind = spec.get(base) if unit else None
            if kind is None:
                if key in spec:
                    dim = spec[key].removeprefix("list:")
                    raise _fail(where, f"{qual}: missing unit (write e.g. {key}_{_EXAMPLE.get(dim, 's')})")
                raise _fail(where, f"{qual}: unknown key (known: {', '.join(_known(spec))})")
            if kind in ("str", "bool"):
                raise _fail(where, f"{qual}: unknown key (known: {', '.join(_known(spec))})")
            if kind == "number":
                kind = dimension(unit)
                base = f"{base}@{kind}"
        if base in out:
            raise _fail(where, f"{qual}: given twice (with different units)")
        out[base] = _value(raw, kind, unit, where, qual)
    return out


_EXAMPLE = {"time": "s", "temperature": "c", "length": "m", "mass": "kg", "fraction": "pct"}


def _known(spec: dict[str, str]) -> list[str]:
    names = []
    for base, kind in spec.items():
        k = kind.removeprefix("list:")
        names.append(f"{base}_{_EXAMPLE[k]}" if k in _EXAMPLE and k != "fraction" else base)
    return sorted(names)


def _value(raw: Any, kind: str, unit: str | None, where: str, qual: str) -> Any:
    if kind == "str":
        if not isinstance(raw, str):
            raise _fail(where, f"{qual}: expected a string, got {raw!r}")
        return raw
    if kind == "bool":
        if not isinstance(raw, bool):
            raise _fail(where, f"{qual}: expected true or false, got {raw!r}")
        return raw
    if kind.startswith("list:"):
        if not isinstance(raw, list) or not raw:
            raise _fail(where, f"{qual}: expected a non-empty list of numbers")
        return tuple(_value(r, kind[5:], unit, where, qual) for r in raw)
    if unit is not None and dimension(unit) != kind:
        raise _fail(where, f"{qual}: unit '{unit}' is a {dimension(unit)}, expected a {kind}")
    return check_number(raw, qual, where, unit, sign="signed")  # signs are checked per field


def parse_scenario(text: str, where: str = "<scenario>", name: str | None = None) -> Scenario:
    """Build a ``Scenario`` from TOML text; ``where`` names the file in one-line errors."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _fail(where, f"invalid TOML: {exc}") from None
    return scenario_from_dict(doc, where, name)


def scenario_from_dict(doc: dict[str, Any], where: str = "<scenario>", name: str | None = None) -> Scenario:
    top_plain = {k: v for k, v in doc.items() if not _is_table(v) or k in ("payload_schedule_kg",)}
    tables = {k: v for k, v in doc.items() if k not in top_plain}
    top = _read_table(top_plain, _TOP, where, "")
    extra = {k: v for k, v in tables.items() if k not in _OWNED_TABLES}

    if "duration" not in top:
        raise _fail(where, "duration_s: missing (the scenario's default duration)")
    duration = top["duration"]
    if duration <= 0:
        raise _fail(where, f"duration_s: must be positive, got {duration}")

    raw_phases = tables.get("phase")
    if not isinstance(raw_phases, list) or not raw_phases:
        raise _fail(where, "[[phase]]: at least one phase is required")
    phases = tuple(_phase(t, i, where) for i, t in enumerate(raw_phases))

    raw_faults = tables.get("fault", [])
    if not isinstance(raw_faults, list):
        raise _fail(where, "fault: expected an array of tables [[fault]]")
    faults = tuple(_fault(t, i, where) for i, t in enumerate(raw_faults))

    params_doc = tables.get("params", {})
    if not isinstance(params_doc, dict):
        raise _fail(where, "params: expected tables [params.<section>]")
    sc = Scenario(
        name=top.get("name", name or where), duration_s=duration, phases=phases,
        repeat=top.get("repeat", True), faults=faults, description=top.get("description", ""),
        initial_temp_c=top.get("initial_temp"), ambient_c=top.get("ambient"),
        initial_x_m=top.get("initial_x", 0.0),
        payload_schedule_kg=top.get("payload_schedule", ()),
        params_doc=params_doc, extra=extra, where=where)
    for m in sc.payload_schedule_kg:
        if m <= 0:
            raise _fail(where, f"payload_schedule_kg: masses must be positive, got {m}")
    p = sc.params()  # validates [params.*] (raises ConfigError naming the key)
    if not 0.0 <= sc.initial_x_m <= p.cylinder.stroke_m:
        raise _fail(where, f"initial_x_m: must be within the stroke 0..{p.cylinder.stroke_m} m")
    return sc


def _is_table(v: Any) -> bool:
    return isinstance(v, dict) or (isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v))


def _kinded(t: Any, name: str, i: int, spec: dict[str, str], kinds: tuple[str, ...],
            where: str) -> tuple[str, dict[str, Any], str]:
    """One ``[[phase]]`` or ``[[fault]]`` table read against ``spec``: its key prefix, its values
    and its ``kind`` (which must be one of ``kinds``)."""
    ctx = f"{name}[{i}]."
    if not isinstance(t, dict):
        raise _fail(where, f"{name}[{i}]: expected a table")
    v = _read_table(t, spec, where, ctx)
    kind = v.get("kind")
    if kind not in kinds:
        raise _fail(where, f"{ctx}kind: must be one of {', '.join(kinds)}, got {kind!r}")
    return ctx, v, kind


def _phase(t: Any, i: int, where: str) -> Phase:
    ctx, v, kind = _kinded(t, "phase", i, _PHASE, PHASE_KINDS, where)
    if "duration" not in v:
        raise _fail(where, f"{ctx}duration_s: missing")
    if v["duration"] <= 0:
        raise _fail(where, f"{ctx}duration_s: must be positive, got {v['duration']}")
    moving = kind in ("lift", "lower")
    valve = v.get("valve", 1.0 if moving else 0.0)
    if not 0.0 <= valve <= 1.0:
        raise _fail(where, f"{ctx}valve: opening fraction must be in 0..1, got {valve}")
    if not moving and valve != 0.0:
        raise _fail(where, f"{ctx}valve: a {kind} phase keeps the valve closed (omit valve)")
    if moving and valve == 0.0:
        raise _fail(where, f"{ctx}valve: a {kind} phase needs an opening > 0")
    ramp = v.get("ramp", DEFAULT_RAMP_S)
    if ramp < 0:
        raise _fail(where, f"{ctx}ramp_s: must not be negative, got {ramp}")
    cmd = valve if kind == "lift" else -valve if kind == "lower" else 0.0
    return Phase(kind, v["duration"], cmd, ramp, v.get("unload", kind == "idle"))


def _fault(t: Any, i: int, where: str) -> Fault:
    ctx, v, kind = _kinded(t, "fault", i, _FAULT, FAULT_KINDS, where)
    at, ramp = v.get("at", 0.0), v.get("ramp", 0.0)
    if at < 0 or ramp < 0:
        raise _fail(where, f"{ctx}{'at_s' if at < 0 else 'ramp_s'}: must not be negative")
    others = [k for k in v if k.startswith("to@") and k != "to@mass"]
    if others:
        raise _fail(where, f"{ctx}{others[0]}: wrong unit for to (multipliers take none, payload kg)")
    if kind == "payload":
        if "to@mass" not in v:
            raise _fail(where, f"{ctx}to_kg: a payload fault needs to_kg (the new moving mass)")
        to = v["to@mass"]
        if to <= 0:
            raise _fail(where, f"{ctx}to_kg: must be a positive mass, got {to}")
    else:
        if "to@mass" in v:
            raise _fail(where, f"{ctx}to_kg: only payload faults take a mass (use to = multiplier)")
        if "to" not in v:
            raise _fail(where, f"{ctx}to: missing (the multiplier reached at at_s + ramp_s)")
        to = v["to"]
        if to < 0 or (kind == "cooler" and to > 1):
            raise _fail(where, f"{ctx}to: must be {'in 0..1' if kind == 'cooler' else '>= 0'}, got {to}")
    return Fault(kind, at, to, ramp)


__all__ = ["PHASE_KINDS", "FAULT_KINDS", "Phase", "Fault", "Scenario", "Schedule", "Inputs",
           "parse_scenario", "scenario_from_dict", "steady"]
