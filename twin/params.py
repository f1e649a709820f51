"""Parameters of the actuator circuit: Table I of the paper plus what a consistent circuit needs.

Every field is SI and its name ends in its SI unit (``bore_m``, ``crack_pa``); dimensionless
fields carry no unit. Temperatures are in C (see ``hydrotwin.twin.units``). Pressures are gauge.

The paper's Table I gives the cylinder, load, fluid and reference efficiencies. A circuit that
reproduces its steady state also needs a pump (displacement, speed, leakage), a relief valve,
a directional valve orifice, line and dead volumes, end stops and a thermal model; those values
are the ones ``../shared/seed/NOTES.md`` derives (32.26 cm3/rev at 1500 rpm, C_p = 3.14e-12,
relief 180 bar with 5 bar override, A_v = 6.38 mm2, 0.5 L line, 0.3 L dead volume).

Load a TOML file with ``params_from_toml`` (sections named as the fields of ``Params``, keys
with units, e.g. ``[cylinder] bore_mm = 60``).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, is_dataclass, replace
from typing import Any

from hydrotwin.twin.units import UNITS, dimension, split_unit, to_si


class ConfigError(ValueError):
    """A bad configuration value; the message is one line naming the file and key."""


@dataclass(frozen=True)
class Cylinder:
    """Single-rod cylinder lifting on its cap side (Table I: d = 60 mm, L = 0.5 m)."""

    bore_m: float = 0.060
    rod_m: float = 0.035
    stroke_m: float = 0.50
    dead_volume_m3: float = 0.3e-3  # cap-side volume at x = 0 (port, hose): NOTES.md V0
    leak_coeff_m3_per_s_pa: float = 1e-12  # C_t of Table I, at 40 C
    damping_n_s_per_m: float = 1000.0  # B of Table I
    end_stop_stiffness_n_per_m: float = 2e8
    end_stop_damping_n_s_per_m: float = 2e5
    end_stop_damping_depth_m: float = 1e-4  # plant: damping ramps in over this penetration

    @property
    def area_m2(self) -> float:
        """Piston (cap side) area A_p = pi d^2 / 4."""
        return math.pi * self.bore_m**2 / 4.0

    @property
    def swept_volume_m3(self) -> float:
        """V_t = A_p L, the paper's chamber volume."""
        return self.area_m2 * self.stroke_m


@dataclass(frozen=True)
class Load:
    mass_kg: float = 500.0  # m of Table I: the payload plus moving parts
    gravity_m_per_s2: float = 9.81


@dataclass(frozen=True)
class Fluid:
    bulk_modulus_pa: float = 1.5e9  # beta_e
    density_kg_per_m3: float = 870.0  # rho
    viscosity_ref_pa_s: float = 0.040  # mu_0 at T_0 (ISO VG 46 at 40 C, about 46 cSt)
    viscosity_ref_temp_c: float = 40.0  # T_0 of Eq. (7)
    alpha_per_c: float = 0.02  # Eq. (7) viscosity-temperature coefficient
    cavitation_floor_pa: float = -0.95e5  # gauge; vapour pressure of the oil near vacuum
    cavitation_coeff_m3_per_s_pa: float = 1e-7  # plant: make-up flow per Pa below the floor
    tank_pressure_pa: float = 0.0


@dataclass(frozen=True)
class Pump:
    """Fixed-displacement pump: Q_p = D n - C_p p_s mu(40 C)/mu(T)."""

    displacement_m3_per_rev: float = 32.26e-6
    speed_rad_per_s: float = 1500.0 * 2.0 * math.pi / 60.0
    leak_coeff_m3_per_s_pa: float = 3.14e-12  # C_p at 40 C: eta_v(180 bar) = 0.93
    line_volume_m3: float = 0.5e-3

    @property
    def theoretical_flow_m3_per_s(self) -> float:
        return self.displacement_m3_per_rev * self.speed_rad_per_s / (2.0 * math.pi)


@dataclass(frozen=True)
class Relief:
    crack_pa: float = 180e5
    override_pa: float = 5e5  # pressure rise above cracking that passes the full pump flow
    full_flow_m3_per_s: float = 48.39e-3 / 60.0
    smoothing_pa: float = 0.25e5  # plant: softplus width of the cracking corner (solver-friendly)


@dataclass(frozen=True)
class Unloader:
    """Plant: unloading (dump) valve, pump line to tank while idle (a few bar at full flow)."""

    area_m2: float = 47e-6  # C_d from Valve: 3 bar drop at 45 L/min
    time_constant_s: float = 0.05


@dataclass(frozen=True)
class Valve:
    """Proportional 4/3 directional valve, meter-in to the cap side, cap side to tank to lower."""

    discharge_coeff: float = 0.61  # C_d
    area_max_m2: float = 6.38e-6  # A_v fully open: 161 bar drop at 45 L/min
    laminar_dp_pa: float = 1e5  # below this the orifice law is regularised (linear)
    time_constant_s: float = 0.03  # spool first-order lag
    leak_coeff_m3_per_s_pa: float = 0.0  # closed-centre spool leakage, off by default


@dataclass(frozen=True)
class Thermal:
    """Lumped oil temperature: losses heat the oil, a cooler removes heat to ambient."""

    heat_capacity_j_per_k: float = 350e3  # about 120 L of oil plus tank steel
    cooler_conductance_w_per_k: float = 650.0  # cooler UA at full capacity
    ambient_c: float = 25.0
    initial_c: float = 40.0
    thermostat_c: float = -50.0  # plant: cooler bypassed below this, fully on 2 K above


@dataclass(frozen=True)
class EfficiencyMap:
    """The paper's efficiency map, Eqs. (7)-(9), with k_p = 0.05, k_T = 0.004, k_mu = 0.08.

    ``form`` selects the reading of Eqs. (8)-(9): ``"offset"`` (default, NOTES.md) references
    pressure to p_ref and viscosity as (mu/mu_ref - 1), which gives 81.84 % at 180 bar / 40 C
    as the paper's text states; ``"literal"`` is the equations as printed (71.9 % there).
    """

    eta_v0: float = 0.93
    eta_m0: float = 0.88
    k_p: float = 0.05
    k_temp: float = 0.004
    k_mu: float = 0.08
    rated_pa: float = 200e5  # P_rated
    ref_pa: float = 180e5  # reference pressure of the offset reading
    ref_temp_c: float = 40.0  # T_ref
    form: str = "offset"


@dataclass(frozen=True)
class DesignPoint:
    """The operating point of the paper's Section III/IV calculations."""

    pressure_pa: float = 180e5
    flow_m3_per_s: float = 45e-3 / 60.0


@dataclass(frozen=True)
class Accumulator:
    """Section VII-B example of Eq. (12)."""

    p1_pa: float = 160e5
    p2_pa: float = 80e5
    v1_m3: float = 2e-3
    gamma: float = 1.4
    eta_a: float = 0.85


@dataclass(frozen=True)
class Params:
    cylinder: Cylinder = field(default_factory=Cylinder)
    load: Load = field(default_factory=Load)
    fluid: Fluid = field(default_factory=Fluid)
    pump: Pump = field(default_factory=Pump)
    relief: Relief = field(default_factory=Relief)
    unloader: Unloader = field(default_factory=Unloader)
    valve: Valve = field(default_factory=Valve)
    thermal: Thermal = field(default_factory=Thermal)
    efficiency: EfficiencyMap = field(default_factory=EfficiencyMap)
    design: DesignPoint = field(default_factory=DesignPoint)
    accumulator: Accumulator = field(default_factory=Accumulator)


# Fields that may be zero or negative; every other numeric field must be > 0.
_SIGNED = {"cavitation_floor_pa", "tank_pressure_pa", "ambient_c", "initial_c", "thermostat_c",
           "viscosity_ref_temp_c", "ref_temp_c",
           "leak_coeff_m3_per_s_pa", "k_p", "k_temp", "k_mu", "laminar_dp_pa"}
_NON_NEGATIVE = {"leak_coeff_m3_per_s_pa", "k_p", "k_temp", "k_mu", "laminar_dp_pa",
                 "tank_pressure_pa", "end_stop_damping_n_s_per_m"}
_FRACTIONS = {"eta_v0", "eta_m0", "eta_a", "discharge_coeff"}
_CHOICES = {"form": ("offset", "literal")}


def field_for_key(cls: Any, key: str, where: str, section: str) -> tuple[str, str | None]:
    """The field of dataclass ``cls`` that TOML key ``key`` sets, and the unit the key carries
    (None for a field without a unit); a one-line ConfigError naming the key otherwise."""
    # base name -> the fields of that base: one without a unit, or one per dimension (a base
    # may carry two: ``low_p_pa`` and ``low_p_s``, told apart by the key's unit). A field's
    # ``metadata["unit"]`` overrides its name's suffix (``NO_UNIT``: it ends like a unit but has none)
    by_base: dict[str, list[tuple[str, str | None]]] = {}
    for f in fields(cls):
        base, unit = split_unit(f.name)
        if "unit" in f.metadata:
            unit = f.metadata["unit"]
        by_base.setdefault(base if unit else f.name, []).append((f.name, unit))
    qual = f"{section}.{key}"
    base, unit = split_unit(key)
    for fname, u in by_base.get(key, ()):
        if u is None:
            return fname, None
    if unit is not None and base in by_base:
        cands = [(fname, u) for fname, u in by_base[base] if u is not None]
        for fname, si_unit in cands:
            if dimension(unit) == dimension(si_unit):
                return fname, unit
        if cands:
            want = " or ".join(f"a {dimension(u)} (e.g. {base}_{u})" for _, u in cands)
            raise ConfigError(f"{where}: {qual}: unit '{unit}' is a {dimension(unit)}, expected {want}")
    if key in by_base:
        raise ConfigError(f"{where}: {qual}: missing unit (write e.g. {key}_{by_base[key][0][1]})")
    known = ", ".join(sorted(b + (f"_<{dimension(u)}>" if u else "")
                             for b, fs in by_base.items() for _, u in fs))
    raise ConfigError(f"{where}: {qual}: unknown key (known: {known})")


def check_number(raw: Any, qual: str, where: str, unit: str | None = None,
                 sign: str = "positive", fraction: bool = False) -> float:
    """The one check of a number a TOML file gives (circuit parameters, the twin's config,
    scenarios, sensor faults): a real number, finite, converted to SI from ``unit``, with the
    ``sign`` its field allows (``positive``, ``non_negative`` or ``signed``) and, for a
    ``fraction``, in (0, 1]. A one-line ConfigError naming the file and the key otherwise."""
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise ConfigError(f"{where}: {qual}: expected a number, got {raw!r}")
    if not math.isfinite(raw):
        raise ConfigError(f"{where}: {qual}: value must be finite, got {raw}")
    value = to_si(float(raw), unit) if unit else float(raw)
    if sign == "non_negative" and value < 0:
        raise ConfigError(f"{where}: {qual}: must not be negative, got {raw}")
    if sign == "positive" and value <= 0:
        raise ConfigError(f"{where}: {qual}: must be positive, got {raw}")
    if fraction and not 0 < value <= 1:
        raise ConfigError(f"{where}: {qual}: must be in (0, 1], got {raw}")
    return value


def _fill(cls: type, table: dict[str, Any], where: str, section: str) -> dict[str, Any]:
    """SI field values of dataclass ``cls`` from a TOML table whose keys carry units."""
    values: dict[str, Any] = {}
    for key, raw in table.items():
        qual = f"{section}.{key}"
        fname, unit = field_for_key(cls, key, where, section)
        if fname in _CHOICES:
            if raw not in _CHOICES[fname]:
                raise ConfigError(f"{where}: {qual}: must be one of {', '.join(_CHOICES[fname])}")
            values[fname] = raw
            continue
        sign = ("non_negative" if fname in _NON_NEGATIVE else "signed" if fname in _SIGNED
                else "positive")
        values[fname] = check_number(raw, qual, where, unit, sign, fraction=fname in _FRACTIONS)
    return values


def params_from_dict(doc: dict[str, Any], where: str = "<config>", base: Params | None = None) -> Params:
    """Overlay the sections of a parsed TOML document on ``base`` (default: the paper's values)."""
    base = base or Params()
    updates: dict[str, Any] = {}
    sections = {f.name: f for f in fields(Params)}
    for name, table in doc.items():
        if name not in sections:
            raise ConfigError(f"{where}: [{name}]: unknown section (known: {', '.join(sections)})")
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: {name}: expected a table [{name}]")
        current = getattr(base, name)
        updates[name] = replace(current, **_fill(type(current), table, where, name))
    params = replace(base, **updates)
    _check_consistency(params, where)
    return params


def _check_consistency(p: Params, where: str) -> None:
    if p.cylinder.rod_m >= p.cylinder.bore_m:
        raise ConfigError(f"{where}: cylinder.rod: rod diameter must be smaller than the bore")


def params_from_toml(text: str, where: str = "<config>", base: Params | None = None) -> Params:
    """Parse TOML text (``where`` names the file in errors)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: invalid TOML: {exc}") from None
    return params_from_dict(doc, where, base)


def as_dict(obj: Any) -> dict[str, Any]:
    """Nested plain dict of a parameter dataclass (SI values), for JSON output."""
    if is_dataclass(obj):
        return {f.name: as_dict(getattr(obj, f.name)) for f in fields(obj)}
    return obj


__all__ = ["Params", "Cylinder", "Load", "Fluid", "Pump", "Relief", "Unloader", "Valve", "Thermal",
           "EfficiencyMap", "DesignPoint", "Accumulator", "ConfigError",
           "params_from_toml", "params_from_dict", "as_dict", "UNITS"]
