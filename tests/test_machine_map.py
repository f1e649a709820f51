"""The [can] section: DBC and signal map loaded and checked; units from the DBC; bad maps are
one line naming the file and the key (through the real CLI too)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
from dbc_util import DBC_HEAD

from hydrotwin.adapters.can.machine import UNITS, load_machine, unit_to_si
from hydrotwin.adapters.errors import UserError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "configs" / "example-j1939.toml"

DBC = DBC_HEAD + '''BO_ 2365526049 EHYD1: 8 ECU
 SG_ Pump : 0|16@1+ (0.1,0) [0|6000] "{punit}" Vector__XXX
 SG_ Cap : 16|16@1+ (0.01,0) [0|600] "bar" Vector__XXX
BO_ 2365526305 EHYD2: 8 ECU
 SG_ Pos : 0|16@1+ (0.01,0) [0|600] "mm" Vector__XXX
 SG_ Temp : 16|16@1+ (0.01,-273) [-40|200] "K" Vector__XXX
BO_ 400 SHORTID: 8 ECU
 SG_ Flow : 0|16@1+ (0.01,0) [0|600] "L/min" Vector__XXX
'''


def write(tmp_path: Path, signals: str, *, punit: str = "kPa", j1939: str = "true", dbc: str | None = None,
          extra: str = "") -> Path:
    (tmp_path / "m.dbc").write_text(dbc if dbc is not None else DBC.replace("{punit}", punit))
    cfg = tmp_path / "m.toml"
    cfg.write_text(f'[can]\ndbc = "m.dbc"\nj1939 = {j1939}\n{extra}[can.signals]\n{signals}')
    return cfg


GOOD = 'p_pump_bar = "EHYD1.Pump"\np_cyl_bar = "EHYD1.Cap"\nx_mm = "EHYD2.Pos"\n'


def test_example_loads_every_channel():
    m = load_machine(EXAMPLE)
    assert m.j1939 and len(m.signals) == 9 and m.absent == ()
    assert m.actuator_name(0x21) == "excavator-7/boom" and m.actuator_name(0x22) == "sa22"
    assert m.twin_state[0] == "TWINST"


def test_units_converted_to_si(tmp_path):
    m = load_machine(write(tmp_path, GOOD + 't_oil_c = "EHYD2.Temp"\n'))
    f = {s.channel: (s.factor, s.offset) for s in m.signals}
    assert f["p_pump_bar"] == (1e3, 0.0)          # kPa -> Pa
    assert f["p_cyl_bar"] == (1e5, 0.0)           # bar -> Pa
    assert f["x_mm"] == (1e-3, 0.0)               # mm -> m
    assert f["t_oil_c"] == (1.0, -273.15)         # K -> C
    assert m.absent == ("p_tank", "q_pump", "valve_cmd", "n_shaft", "tq_shaft")
    # psi and MPa against their definitions (1 psi = 0.45359237 kg * 9.80665 m/s2 / 0.0254**2 m2)
    assert math.isclose(unit_to_si("psi", "pressure", "x")[0], 0.45359237 * 9.80665 / 0.0254**2)
    assert unit_to_si("MPa", "pressure", "x")[0] == 1e6
    assert math.isclose(unit_to_si("l/min", "flow", "x")[0] * 60_000, 1.0)
    assert math.isclose(unit_to_si("rpm", "angular_speed", "x")[0], math.pi / 30)
    assert {"bar", "kpa", "mpa", "psi", "mm", "m", "l/min", "m3/s", "degc", "k", "rpm", "nm"} <= set(UNITS)


@pytest.mark.parametrize("case, signals, kw, expect", [
    ("unknown unit", GOOD, {"punit": "furlong"}, "can.signals.p_pump_bar: EHYD1.Pump: unknown unit 'furlong'"),
    ("incompatible unit", GOOD, {"punit": "mm"}, "can.signals.p_pump_bar: EHYD1.Pump: unit 'mm' is a length, not a pressure"),
    ("missing message", GOOD + 'q_pump_lpm = "NOPE.Flow"\n', {}, "can.signals.q_pump_lpm: message 'NOPE' is not in m.dbc"),
    ("missing signal", GOOD + 'q_pump_lpm = "EHYD2.Nope"\n', {}, "can.signals.q_pump_lpm: message EHYD2 has no signal 'Nope'"),
    ("required channel", 'p_pump_bar = "EHYD1.Pump"\nx_mm = "EHYD2.Pos"\n', {}, "can.signals.p_cyl_bar: required channel missing"),
    ("one signal, two channels", GOOD + 'p_tank_bar = "EHYD1.Cap"\n', {}, "can.signals.p_tank_bar: EHYD1.Cap is already mapped to p_cyl_bar"),
    ("channel mapped twice", GOOD + 'x_mm = "EHYD2.Pos"\n', {}, "invalid TOML (a channel mapped twice?)"),
    ("11-bit with j1939", GOOD + 'q_pump_lpm = "SHORTID.Flow"\n', {}, "can.signals.q_pump_lpm: SHORTID has an 11-bit id (0x190) but can.j1939 = true"),
    ("unknown channel", GOOD + 'bogus_bar = "EHYD1.Pump"\n', {}, "can.signals.bogus_bar: unknown channel"),
    ("DBC does not parse", GOOD, {"dbc": "BO_ this is not a dbc\n"}, "can.dbc: m.dbc does not parse"),
])
def test_bad_maps_are_one_line_naming_file_and_key(tmp_path, case, signals, kw, expect):
    cfg = write(tmp_path, signals, **kw)
    with pytest.raises(UserError) as exc:
        load_machine(cfg)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(str(cfg)) and expect in msg, (case, msg)


def test_bad_map_through_the_cli_exit_2_no_traceback(tmp_path):
    cfg = write(tmp_path, GOOD, punit="furlong")
    rec = tmp_path / "x.log"
    rec.write_text("(1.000000) can0 0CFF1021#0000000000000000\n")
    r = subprocess.run([sys.executable, "-m", "hydrotwin", "replay", str(rec), "--fast", "--config", str(cfg)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "can.signals.p_pump_bar" in lines[0] and "furlong" in lines[0]


def test_config_without_can_is_the_builtin_contract(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[twin]\nbaseline_learn_s = 20\n")
    assert load_machine(cfg) is None and load_machine(None) is None
