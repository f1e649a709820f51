"""Units at the edges: parse unit-suffixed names (``bore_mm``) and convert to SI once.

Inside the twin every quantity is SI (Pa gauge, m, m3/s, kg, N, W, J) except temperature,
which stays in degrees Celsius because the paper's Eqs. (7)-(8) are written in (T - T_ref) C.
A field's own name carries its SI unit (``bore_m``, ``flow_m3_per_s``); a config key carries
any unit of the same dimension (``bore_mm``, ``flow_lpm``).
"""

from __future__ import annotations

import math

# unit token -> (dimension, factor to SI, offset to SI); SI value = value * factor + offset
UNITS: dict[str, tuple[str, float, float]] = {
    # length
    "m": ("length", 1.0, 0.0),
    "mm": ("length", 1e-3, 0.0),
    "cm": ("length", 1e-2, 0.0),
    # area
    "m2": ("area", 1.0, 0.0),
    "mm2": ("area", 1e-6, 0.0),
    "cm2": ("area", 1e-4, 0.0),
    # volume
    "m3": ("volume", 1.0, 0.0),
    "l": ("volume", 1e-3, 0.0),
    "cm3": ("volume", 1e-6, 0.0),
    # volume per revolution
    "m3_per_rev": ("displacement", 1.0, 0.0),
    "cm3_per_rev": ("displacement", 1e-6, 0.0),
    # pressure
    "pa": ("pressure", 1.0, 0.0),
    "kpa": ("pressure", 1e3, 0.0),
    "mpa": ("pressure", 1e6, 0.0),
    "bar": ("pressure", 1e5, 0.0),
    # flow
    "m3_per_s": ("flow", 1.0, 0.0),
    "lpm": ("flow", 1e-3 / 60.0, 0.0),
    # leakage coefficient
    "m3_per_s_pa": ("leakage", 1.0, 0.0),
    "lpm_per_bar": ("leakage", 1e-3 / 60.0 / 1e5, 0.0),
    # mass, force, damping, stiffness
    "kg": ("mass", 1.0, 0.0),
    "n": ("force", 1.0, 0.0),
    "kn": ("force", 1e3, 0.0),
    "n_s_per_m": ("damping", 1.0, 0.0),
    "n_per_m": ("stiffness", 1.0, 0.0),
    "kn_per_mm": ("stiffness", 1e6, 0.0),
    "m_per_s2": ("acceleration", 1.0, 0.0),
    # fluid properties
    "kg_per_m3": ("density", 1.0, 0.0),
    "pa_s": ("viscosity", 1.0, 0.0),
    "mpa_s": ("viscosity", 1e-3, 0.0),
    # temperature (kept in C inside, see module docstring)
    "c": ("temperature", 1.0, 0.0),
    "k": ("temperature", 1.0, -273.15),
    "per_c": ("per_temperature", 1.0, 0.0),
    # speed, time, power, energy, heat
    "rad_per_s": ("angular_speed", 1.0, 0.0),
    "rpm": ("angular_speed", 2.0 * math.pi / 60.0, 0.0),
    "s": ("time", 1.0, 0.0),
    "ms": ("time", 1e-3, 0.0),
    "min": ("time", 60.0, 0.0),
    "w": ("power", 1.0, 0.0),
    "kw": ("power", 1e3, 0.0),
    "j": ("energy", 1.0, 0.0),
    "kj": ("energy", 1e3, 0.0),
    "j_per_k": ("heat_capacity", 1.0, 0.0),
    "kj_per_k": ("heat_capacity", 1e3, 0.0),
    "w_per_k": ("conductance", 1.0, 0.0),
    "kw_per_k": ("conductance", 1e3, 0.0),
    "pct": ("fraction", 0.01, 0.0),
    "frac": ("fraction", 1.0, 0.0),
}

# longest tokens first so "m3_per_s_pa" wins over "pa" and "s"
_TOKENS = sorted(UNITS, key=len, reverse=True)


def split_unit(name: str) -> tuple[str, str | None]:
    """Split ``bore_mm`` into (``bore``, ``mm``); a name with no known unit suffix gives None."""
    lower = name.lower()
    for tok in _TOKENS:
        if lower.endswith("_" + tok) and len(lower) > len(tok) + 1:
            return name[: -(len(tok) + 1)], tok
    return name, None


def to_si(value: float, unit: str) -> float:
    """Convert ``value`` given in ``unit`` to the SI unit of its dimension."""
    _, factor, offset = UNITS[unit]
    return value * factor + offset


def dimension(unit: str) -> str:
    return UNITS[unit][0]


# Edge conversions used by adapters and reports: the factors of the table above, by name.
PA_PER_BAR = UNITS["bar"][1]
M3S_PER_LPM = UNITS["lpm"][1]
RAD_S_PER_RPM = UNITS["rpm"][1]
