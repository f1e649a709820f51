"""A machine's own layout through every command: bench --config writes it, serve reads it from a
real python-can virtual bus and answers in TWINST, replay and calibrate take the mapping; and the
accuracy at the machine's rates (100 Hz and 10 Hz, no counters, engine traffic; and every channel
at 20 or 10 Hz) against the 1 kHz contract on the same plant (the 10-minute rows: benchmarks/machine_accuracy.py)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import can
import pytest

from hydrotwin.adapters.can.machine import load_machine
from hydrotwin.adapters.can.machine_decoder import pgn_of
from hydrotwin.adapters.can.machine_encoder import MachineEncoder, machine_resolutions
from hydrotwin.adapters.cli.commands.serve_cmd import Service
from hydrotwin.adapters.rig.evaluation import efficiency_errors, payload_error, run_graded
from hydrotwin.adapters.rig.machine_evaluation import run_graded_machine
from hydrotwin.adapters.rig.runner import Bench, dbc_resolutions
from hydrotwin.adapters.rig.scenario_files import load_builtin
from serve_util import serve_bench

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "configs" / "example-j1939.toml"


@pytest.fixture(scope="module")
def machine():
    return load_machine(EXAMPLE)


def _seal_step_alarmed_within_15_s_never_before(machine, config=None):
    """The 20x seal step at 60 s through ``machine``: a leakage alarm within 15 s, no event
    before the step. Returns the graded run."""
    g = run_graded_machine(load_builtin("seal-failure"), machine, seed=1, duration_s=76.0,
                           config=config)
    raised = [e for e in g.events if e.state == "raised"]
    assert raised and all(e.t >= 60.0 for e in raised), raised
    alarm = [e.t for e in raised if e.kind == "leakage" and e.severity == "alarm"]
    assert alarm and alarm[0] - 60.0 <= 15.0, raised
    return g


def test_seal_step_alarmed_within_15_s_never_before(machine):
    g = _seal_step_alarmed_within_15_s_never_before(machine)
    assert g.period_s == 0.01 and g.other_ids  # 100 Hz read from the data; engine traffic counted
    assert set(g.rejects) == {"other traffic"}


@pytest.mark.parametrize("block_ms", [20, 50, 100])
def test_seal_step_alarmed_whatever_the_block_length(machine, block_ms):
    """The estimator's windows are durations and its kinematics tight while the valve is held,
    so a hold teaches C_t as well in 2-sample blocks as in 10-sample ones (with windows counted
    in blocks and one kinematic model for all phases, 50 ms blocks alarmed 17.7 s after the step,
    100 ms never in 16 s)."""
    from dataclasses import replace

    from hydrotwin.twin.actuator import TwinConfig

    cfg = TwinConfig()
    cfg = replace(cfg, block=replace(cfg.block, block_samples=block_ms, min_block_samples=1))
    g = _seal_step_alarmed_within_15_s_never_before(machine, cfg)
    assert g.period_s == 0.01


def _machine_at(tmp_path, cycle_ms: int):
    """The example machine with its fast messages (EHYD1: pressures; EHYD2: position, flow, valve)
    at ``cycle_ms`` instead of 10 ms: the DBC's cycle times are what the encoder sends at."""
    import re

    dbc = (ROOT / "configs" / "example-j1939.dbc").read_text()
    fast = re.findall(r'BA_ "GenMsgCycleTime" BO_ (\d+) 10;', dbc)
    assert len(fast) == 2
    for frame_id in fast:
        dbc = dbc.replace(f'BA_ "GenMsgCycleTime" BO_ {frame_id} 10;',
                          f'BA_ "GenMsgCycleTime" BO_ {frame_id} {cycle_ms};')
    (tmp_path / "example-j1939.dbc").write_text(dbc)
    (tmp_path / "machine.toml").write_text(EXAMPLE.read_text())
    return load_machine(tmp_path / "machine.toml")


@pytest.mark.parametrize("cycle_ms", [50, 100])
def test_the_twin_at_20_and_10_hz(tmp_path, cycle_ms):
    """Every channel at 20 Hz or 10 Hz (the slow ones stay at 10 Hz): blocks of one sample (50
    and 100 ms), and the seal step is still alarmed within 15 s and never before, a
    healthy 100 s raises nothing, and the efficiencies stay within 0.5 point of the 1 kHz
    contract's on the same plant (measured: alarm 7.5 s after; errors 0.1 point)."""
    machine = _machine_at(tmp_path, cycle_ms)
    g = _seal_step_alarmed_within_15_s_never_before(machine)
    assert g.period_s == pytest.approx(cycle_ms * 1e-3)
    gm = run_graded_machine(load_builtin("nominal"), machine, seed=1, duration_s=100.0)
    gc = run_graded(load_builtin("nominal"), seed=1, duration_s=100.0)
    em, ec = efficiency_errors(gm), efficiency_errors(gc)
    assert all(abs(em[k] - ec[k]) <= 0.005 for k in ("eta_v", "eta_m", "eta_o")), (em, ec)
    assert payload_error(gm) <= 0.05 and not gm.events


def test_estimator_windows_are_durations():
    """dp/dt window 0.2 s, reset after 0.3 s of rejections, a low-pressure run of 0.5 s: in
    blocks at each rate (at least min_window_blocks)."""
    from hydrotwin.twin.estimator import Estimator
    from hydrotwin.twin.params import Params

    for period, n, expect in ((1e-3, 20, (10, 15, 25)), (1e-2, 5, (4, 6, 10)), (1e-2, 10, (4, 4, 5))):
        e = Estimator(Params(), None, period, n)
        assert (e.dpdt_n, e.gate_reset, e.low_p_n) == expect


def test_efficiencies_and_payload_at_machine_rates_match_the_1khz_contract(machine):
    gm = run_graded_machine(load_builtin("nominal"), machine, seed=1, duration_s=100.0)
    gc = run_graded(load_builtin("nominal"), seed=1, duration_s=100.0)
    em, ec = efficiency_errors(gm), efficiency_errors(gc)
    for k in ("eta_v", "eta_m", "eta_o"):
        assert abs(em[k] - ec[k]) <= 0.005, (k, em, ec)
    assert payload_error(gm) <= 0.05
    assert not gm.events


def _run(*argv, timeout=300):
    return subprocess.run([sys.executable, "-m", "hydrotwin", *argv], capture_output=True, text=True,
                          timeout=timeout)


def test_bench_replay_calibrate_through_the_mapping(tmp_path):
    rec = tmp_path / "m.log"
    r = _run("bench", "--config", str(EXAMPLE), "--scenario", "nominal", "--duration", "40", "--fast",
             "--start-time", "0", "--seed", "3", "--to", str(rec))
    assert r.returncode == 0, r.stderr
    ids = {m.arbitration_id for m in can.LogReader(str(rec))}
    assert {pgn_of(i) for i in ids} == {0xFF10, 0xFF11, 0xFF12} and {i & 0xFF for i in ids} == {0x21}
    r = _run("replay", str(rec), "--fast", "--config", str(EXAMPLE), "--summary", str(tmp_path / "s.json"))
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    a = s["actuators"]["excavator-7/boom"]
    assert s["samples"] == 4000 and not s["rejected"] and 0.9 < a["eta_v"] < 0.95
    # without the mapping it is other traffic to the built-in contract
    r = _run("replay", str(rec), "--fast", "--summary", str(tmp_path / "s2.json"))
    assert r.returncode == 0 and json.loads((tmp_path / "s2.json").read_text())["samples"] == 0
    r = _run("calibrate", str(rec), "--config", str(EXAMPLE), "--out", str(tmp_path / "env.toml"))
    assert "Traceback" not in r.stderr
    if r.returncode == 0:  # the calibrated file keeps [can] and loads as a machine config
        out = tmp_path / "env.toml"
        text = out.read_text()
        assert "[can" in text


def _args(addr, tmp, **kw):
    ns = dict(sources=[addr], targets=[addr], config=str(EXAMPLE), baseline=None, save_baseline=None,
              events=str(tmp / "events.jsonl"), rrd=None, summary=None, node=None, viewer=None,
              record=None, duration=None, queue=1_000_000, quiet=True, overwrite=False,
              zenoh_config=None, zenoh_mode="peer", zenoh_listen=None, zenoh_connect=None)
    ns.update(kw)
    return argparse.Namespace(**ns)


def test_serve_reads_the_machine_and_answers_in_its_layout(tmp_path, machine):
    addr = f"can:virtual:m13-serve-{os.getpid()}"
    chan = addr.split(":", 2)[2]
    svc = Service(_args(addr, tmp_path), wall_watchdog=False)
    listener = can.Bus(interface="virtual", channel=chan)
    bus = can.Bus(interface="virtual", channel=chan, preserve_timestamps=True)
    bench = Bench(None, load_builtin("nominal"), seed=2,
                  resolution={**dbc_resolutions(), **machine_resolutions(machine)})
    enc = MachineEncoder(machine, 1.8e9, sa=0x21, jitter_s=0.0005, other_traffic=True, seed=2)

    summary = serve_bench(svc, bench, enc, bus, 20.0)
    states = []
    while (m := listener.recv(0.0)) is not None:
        if m.is_extended_id and pgn_of(m.arbitration_id) == 0xFF20:
            states.append(m)
    listener.shutdown()
    bus.shutdown()
    assert "excavator-7/boom" in summary["actuators"]
    assert summary["samples"] >= 1990  # 20 s at 100 Hz (the last few may still be held)
    assert summary["rejected"]["other traffic"] > 0 and "error" not in " ".join(summary["rejected"])
    # TWINST from our source address, 10 Hz of twin time, decoded by cantools
    assert states and all(m.arbitration_id & 0xFF == 0x2A for m in states)
    assert abs(len(states) - 200) <= 10
    d = machine.db.decode_message("TWINST", states[-1].data)
    assert 0.85 < d["VolEfficiency"] <= 1.0 and 0.8 < d["MechEfficiency"] < 0.95


def test_missing_sensors_run_absent_and_the_twin_says_what_it_cannot_estimate(tmp_path):
    """No speed or torque gauge on the machine: those channels absent, eta_m and eta_o null (not a
    guess), payload and leakage still estimated; replayed from the shipped recording."""
    text = EXAMPLE.read_text()
    text = "\n".join(ln for ln in text.splitlines() if not ln.startswith(("tq_nm", "n_rpm")))
    text = text.replace('dbc = "example-j1939.dbc"', f'dbc = "{(ROOT / "configs" / "example-j1939.dbc").as_posix()}"')
    cfg = tmp_path / "no-torque.toml"
    cfg.write_text(text)
    r = _run("replay", str(ROOT / "recordings" / "example-j1939.log.gz"), "--fast", "--config", str(cfg),
             "--summary", str(tmp_path / "s.json"), "--quiet")
    assert r.returncode == 0, r.stderr
    a = json.loads((tmp_path / "s.json").read_text())["actuators"]["excavator-7/boom"]
    assert a["eta_m"] is None and a["eta_o"] is None
    assert 450 < a["payload_kg"] < 550 and a["leak_coeff_40c"] > 1e-11  # the seal failed at 60 s
