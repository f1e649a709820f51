"""Units at the edges: parse unit-suffixed names (``bore_mm``) and convert to SI once.

Inside the twin every quantity is SI (Pa gauge, m, m3/s, kg, N, W, J) except temperature,
which stays in degrees Celsius because the paper's Eqs. (7)-(8) are written in (T - T_ref) C.
A field's own name carries its SI unit (``bore_m``, ``flow_m3_per_s``); a config key carries
any unit of the same dimension (``bore_mm``, ``flow_lpm``).
"""

from __future__ import annotations

import math

# dimension -> {unit token: factor to SI}; the SI unit of each dimension has factor 1
_FACTORS: dict[str, dict[str, float]] = {
    "length": {"m": 1.0, "mm": 1e-3, "cm": 1e-2},
    "area": {"m2": 1.0, "mm2": 1e-6, "cm2": 1e-4},
    "volume": {"m3": 1.0, "l": 1e-3, "cm3": 1e-6},
    "displacement": {"m3_per_rev": 1.0, "cm3_per_rev": 1e-6},  # volume per revolution
    "pressure": {"pa": 1.0, "kpa": 1e3, "mpa": 1e6, "bar": 1e5},
    "flow": {"m3_per_s": 1.0, "lpm": 1e-3 / 60.0},
    "leakage": {"m3_per_s_pa": 1.0, "lpm_per_bar": 1e-3 / 60.0 / 1e5},  # leakage coefficient
    "mass": {"kg": 1.0},
    "force": {"n": 1.0, "kn": 1e3},
    "damping": {"n_s_per_m": 1.0},
    "stiffness": {"n_per_m": 1.0, "kn_per_mm": 1e6},
    "speed": {"m_per_s": 1.0, "mm_per_s": 1e-3},
    "acceleration": {"m_per_s2": 1.0},
    "density": {"kg_per_m3": 1.0},
    "viscosity": {"pa_s": 1.0, "mpa_s": 1e-3},
    "temperature": {"c": 1.0, "k": 1.0},  # kept in C inside (module docstring); k has an offset
    "per_temperature": {"per_c": 1.0},
    "angular_speed": {"rad_per_s": 1.0, "rpm": 2.0 * math.pi / 60.0},
    "time": {"s": 1.0, "ms": 1e-3, "min": 60.0},
    # a random walk's intensity: a drift of x per sqrt(s) is x / sqrt(60) per sqrt(min)
    "per_sqrt_time": {"per_sqrt_s": 1.0, "per_sqrt_min": 1.0 / math.sqrt(60.0)},
    "power": {"w": 1.0, "kw": 1e3},
    "energy": {"j": 1.0, "kj": 1e3},
    "heat_capacity": {"j_per_k": 1.0, "kj_per_k": 1e3},
    "conductance": {"w_per_k": 1.0, "kw_per_k": 1e3},
    "fraction": {"pct": 0.01, "frac": 1.0},
}
_OFFSETS = {"k": -273.15}

# unit token -> (dimension, factor to SI, offset to SI); SI value = value * factor + offset
UNITS: dict[str, tuple[str, float, float]] = {
    tok: (dim, f, _OFFSETS.get(tok, 0.0)) for dim, toks in _FACTORS.items() for tok, f in toks.items()}

# longest tokens first so "m3_per_s_pa" wins over "pa" and "s"
_TOKENS = sorted(UNITS, key=len, reverse=True)


# dataclass field metadata for a field whose name ends like a unit but carries none
# (``q_eta_m``: the random walk of eta_m, not metres)
NO_UNIT = {"unit": None}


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
