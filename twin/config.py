"""One config file for the whole twin: circuit parameters plus how the twin estimates and judges.

Sections ``[cylinder]``, ``[pump]``, ... are ``hydrotwin.twin.params`` (see there). Twin sections:
``[twin]`` (``TwinConfig``: baseline learning time, stale timeout, clock), ``[envelope]``
(tolerances, zones, leakage multiples), ``[estimator]`` (noise levels, gates), ``[blocks]``
(averaging), ``[verdicts]`` (per-cycle efficiency verdicts, ``hydrotwin.twin.verdicts``). Keys carry
units where they have one (``temp_warn_c = 55``, ``pressure_alarm_bar = 210``,
``eff_debounce_s = 5``); two-element ranges are lists (``map_t_range_c = [30, 70]``).
Every bad key or value is one line naming the file and key. ``SECTIONS`` is the one registry of
the non-circuit sections; every command reads the whole file through ``config_from_toml``.
"""

from __future__ import annotations

import tomllib
from dataclasses import fields, replace
from typing import Any

from hydrotwin.twin import ekf_kernels
from hydrotwin.twin.blocks import BlockConfig
from hydrotwin.twin.envelope import EnvelopeConfig
from hydrotwin.twin.estimator import EstimatorConfig
from hydrotwin.twin.params import ConfigError, Params, check_number, field_for_key, params_from_dict
from hydrotwin.twin.actuator import TwinConfig
from hydrotwin.twin.verdicts import VerdictConfig

# Every section a config file may hold besides the circuit's (the fields of ``Params``), one
# entry each: section -> the ``TwinConfig`` field it fills ("" = ``TwinConfig`` itself), or
# None for a section read outside the twin (by an adapter, from the same file): the twin only
# checks that it is a table. Every command reads the whole file and uses what it needs, so a
# section in neither table is an error for all of them alike. A new section is one entry here.
SECTIONS: dict[str, str | None] = {
    "twin": "",             # TwinConfig: baseline learning, stale timeout, clock
    "envelope": "envelope",  # EnvelopeConfig: tolerances, zones, leakage multiples
    "estimator": "estimator",  # EstimatorConfig: noise levels, gates
    "blocks": "block",      # BlockConfig: averaging
    "verdicts": "verdicts",  # VerdictConfig: per-cycle efficiency verdicts
    "can": None,            # hydrotwin.adapters.can.machine: a machine's own DBC and signal map
}
TWIN_SECTIONS = SECTIONS  # the name before the registry held every non-circuit section


def circuit_sections() -> tuple[str, ...]:
    """The circuit's sections (``hydrotwin.twin.params.Params``), in file order."""
    return tuple(f.name for f in fields(Params))


def known_sections() -> tuple[str, ...]:
    """Every section a config file may hold: the circuit's, then the registry's."""
    return circuit_sections() + tuple(SECTIONS)
_SIGNED = {"temp_warn_c", "temp_alarm_c", "map_t_range_c", "stuck_exempt"}
_CHOICES = {"clock": ("seq", "sender"), "circuit": ("actuator", "pump"),
            "kernels": ekf_kernels.CHOICES}
_EDGE_SENSORS = ("p_pump", "p_cyl", "p_tank", "x", "q_pump", "valve_cmd", "t_oil", "n_shaft",
                 "tq_shaft")


def _convert(raw: Any, unit: str | None, qual: str, where: str, signed: bool) -> float:
    return check_number(raw, qual, where, unit, "signed" if signed else "non_negative")


def _fill(obj: Any, table: dict[str, Any], where: str, section: str) -> Any:
    """A copy of dataclass ``obj`` with the fields a TOML table sets (keys carry units)."""
    updates: dict[str, Any] = {}
    for key, raw in table.items():
        qual = f"{section}.{key}"
        fname, unit = field_for_key(obj, key, where, section)
        default = getattr(obj, fname)
        signed = fname in _SIGNED
        if fname in _CHOICES:
            if raw not in _CHOICES[fname]:
                raise ConfigError(f"{where}: {qual}: must be one of {', '.join(_CHOICES[fname])}")
            updates[fname] = raw
        elif fname == "absent_sensors":
            if not isinstance(raw, list) or any(r not in _EDGE_SENSORS for r in raw):
                raise ConfigError(f"{where}: {qual}: expected a list of sensor names "
                                  f"({', '.join(_EDGE_SENSORS)})")
            updates[fname] = tuple(raw)
        elif isinstance(default, tuple):
            if not isinstance(raw, list) or len(raw) != len(default):
                raise ConfigError(f"{where}: {qual}: expected a list of {len(default)} numbers")
            updates[fname] = tuple(_convert(r, unit, qual, where, signed) for r in raw)
        elif isinstance(default, int) and not isinstance(default, bool):
            if isinstance(raw, bool) or not isinstance(raw, int) or raw <= 0:
                raise ConfigError(f"{where}: {qual}: expected a positive whole number, got {raw!r}")
            updates[fname] = raw
        elif default is None or isinstance(default, float):
            updates[fname] = _convert(raw, unit, qual, where, signed)
        else:
            raise ConfigError(f"{where}: {qual}: cannot be set from a config file")
    return replace(obj, **updates)


def config_from_dict(doc: dict[str, Any], where: str = "<config>") -> tuple[Params, TwinConfig]:
    """(Params, TwinConfig) from a parsed TOML document."""
    circuit = set(circuit_sections())
    for name, table in doc.items():
        if name not in circuit and name not in SECTIONS:
            raise ConfigError(f"{where}: [{name}]: unknown section (known: {', '.join(known_sections())})")
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: {name}: expected a table [{name}]")
    params = params_from_dict({k: v for k, v in doc.items() if k in circuit}, where)
    cfg = TwinConfig()
    for name, attr in SECTIONS.items():
        table = doc.get(name)
        if table is None or attr is None:
            continue
        if attr == "":
            cfg = _fill(cfg, table, where, name)
        else:
            cfg = replace(cfg, **{attr: _fill(getattr(cfg, attr), table, where, name)})
    e = cfg.envelope
    if e.temp_alarm_c < e.temp_warn_c or e.pressure_alarm_pa < e.pressure_warn_pa \
            or e.leak_alarm_ratio < e.leak_warn_ratio:
        raise ConfigError(f"{where}: envelope: an alarm limit is below its warning limit")
    return params, cfg


def config_from_toml(text: str, where: str = "<config>") -> tuple[Params, TwinConfig]:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: invalid TOML: {exc}") from None
    return config_from_dict(doc, where)
