"""Config keys carry units: every field of every section is set by its own name, a unit-carrying
field by any unit of its dimension (the keys refused are among
``tests/test_twin_core.py::test_twin_config_errors_name_file_and_key``)."""

from __future__ import annotations

import math
from dataclasses import fields

import pytest

from hydrotwin.twin.actuator import TwinConfig
from hydrotwin.twin.config import SECTIONS, config_from_toml
from hydrotwin.twin.params import Params, field_for_key
from hydrotwin.twin.units import UNITS, dimension, split_unit


def _sections() -> dict[str, type]:
    cfg = TwinConfig()
    out: dict[str, type] = {f.name: f.default_factory for f in fields(Params)}
    out.update({name: TwinConfig if attr == "" else type(getattr(cfg, attr))
                for name, attr in SECTIONS.items() if attr is not None})
    return out


SECTION_CLASSES = _sections()


@pytest.mark.parametrize("section", sorted(SECTION_CLASSES))
def test_every_field_is_set_by_its_own_name(section):
    """A field's own name is a key for that field and no other (two fields of one base, such
    as ``low_p_pa`` and ``low_p_s``, are both reachable)."""
    cls = SECTION_CLASSES[section]
    for f in fields(cls):
        fname, _ = field_for_key(cls, f.name, "t.toml", section)
        assert fname == f.name, (section, f.name, fname)


@pytest.mark.parametrize("section", sorted(SECTION_CLASSES))
def test_every_unit_of_a_fields_dimension_reaches_that_field(section):
    cls = SECTION_CLASSES[section]
    for f in fields(cls):
        if "unit" in f.metadata:
            continue
        base, unit = split_unit(f.name)
        if unit is None:
            continue
        for other, (dim, _, _) in UNITS.items():
            if dim == dimension(unit):
                assert field_for_key(cls, f"{base}_{other}", "t.toml", section) == (f.name, other)


@pytest.mark.parametrize("text,field,value", [
    # the estimator's pressure and time of a low-pressure run share the base "low_p"
    ("low_p_bar = 15", "low_p_pa", 15e5),
    ("low_p_ms = 400", "low_p_s", 0.4),
    # speeds: m/s and mm/s, not "m" then a time
    ("min_lift_speed_mm_per_s = 15", "min_lift_speed_m_per_s", 0.015),
    ("sigma_v_stop_m_per_s = 1e-5", "sigma_v_stop_m_per_s", 1e-5),
    ("sigma_n_rpm = 1", "sigma_n_rad_per_s", 2 * math.pi / 60),
    ("sigma_cont_lpm = 0.06", "sigma_cont_m3_per_s", 1e-6),
    # a random walk per sqrt(min) is 1/sqrt(60) of the same per sqrt(s), not 60 times it
    ("flow_gain_track_per_sqrt_min = 0.06", "flow_gain_track_per_sqrt_s", 0.06 / math.sqrt(60)),
    ("q_eta_m = 4e-6", "q_eta_m", 4e-6),
])
def test_estimator_keys_with_compound_units(text, field, value):
    _, cfg = config_from_toml(f"[estimator]\n{text}\n", "t.toml")
    assert getattr(cfg.estimator, field) == pytest.approx(value, rel=1e-12)
