"""The Rerun sink: real .rrd files read back with Rerun's own reader and checked by its CLI."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ["RERUN_ANALYTICS"] = "0"

rr = pytest.importorskip("rerun")

from hydrotwin.adapters.rerun import sink as rs  # noqa: E402
from hydrotwin.adapters.rerun.sink import RerunDashboard, actuator_root, efficiency_mesh  # noqa: E402
from hydrotwin.twin import physics as ph  # noqa: E402
from hydrotwin.twin.blocks import CH, N_CH, Block  # noqa: E402
from hydrotwin.twin.envelope import FLAG_BITS, Event  # noqa: E402
from hydrotwin.twin.derived import derive  # noqa: E402
from hydrotwin.twin.estimator import IA, Estimate  # noqa: E402
from hydrotwin.twin.params import Params  # noqa: E402
from hydrotwin.twin.sample import SENSORS  # noqa: E402
from hydrotwin.twin.actuator import ActuatorTwin, Output, TwinConfig  # noqa: E402

BLOCK_FIELDS = {f.name for f in dataclasses.fields(Block)}
RERUN = Path(sys.executable).with_name("rerun")
P = Params()
NAME = "bench/arm"
ROOT = "/actuators/bench/arm"


# -- synthetic outputs ---------------------------------------------------------------------
def make_output(k: int, name: str = NAME, events=(), flags: int = 0) -> Output:
    """Block k (t = 0.02 (k + 1) s) of a lift at 180 bar / 45 C with a smooth position."""
    t = 0.02 * (k + 1)
    mean = np.full(N_CH, np.nan)
    x = 0.25 + 0.2 * math.sin(0.5 * t)
    mean[CH["x_m"]] = x
    mean[CH["p_pump_pa"]] = 180e5 + 1e5 * math.sin(t)
    mean[CH["p_cyl_pa"]] = 17.5e5 + 0.2e5 * math.cos(t)
    mean[CH["p_tank_pa"]] = 0.5e5
    mean[CH["q_pump_m3_per_s"]] = 45e-3 / 60.0
    mean[CH["valve_cmd"]] = 1.0
    mean[CH["t_oil_c"]] = 45.0 + 0.01 * k
    mean[CH["n_shaft_rad_per_s"]] = P.pump.speed_rad_per_s
    mean[CH["tq_shaft_nm"]] = 105.0 + math.sin(t)
    kw = dict(t_s=t, first_seq=20 * k, expected=20, received=20, mean=mean,
              count=np.full(N_CH, 20), faulty=np.zeros(N_CH, bool), stuck=np.zeros(N_CH, bool))
    if "t_mid_s" in BLOCK_FIELDS:
        kw["t_mid_s"] = t - 0.0095
    block = Block(**kw)
    est = Estimate(t_s=t, x_m=x + 1e-4, v_m_per_s=0.1 * math.cos(0.5 * t), payload_kg=500.0 + k * 0.01,
                   payload_sigma_kg=5.0, leak_coeff=1.1e-12, leak_coeff_40c=1.0e-12, leak_log_sigma=0.2,
                   pump_leak_coeff_40c=3.14e-12, eta_v=0.93, eta_v_sigma=0.005, eta_m=0.88,
                   eta_m_sigma=0.004, eta_o=0.93 * 0.88, eta_o_sigma=0.006, flow_gain=1.0,
                   p_pump_pa=mean[CH["p_pump_pa"]], p_cyl_pa=mean[CH["p_cyl_pa"]], t_oil_c=45.0,
                   valve_cmd=1.0, loaded=True, informative_hold=False)
    state = np.zeros(8)
    state[IA] = accel_of(t)
    return Output(name, block, est, list(events), flags, 1.0e-12, 0.82, derive(block, est, P, state))


def accel_of(t: float) -> float:
    """The filter's acceleration state of the synthetic block at t (m/s^2)."""
    return 0.8 * math.sin(0.5 * t)


def read_rrd(path) -> tuple[dict, dict]:
    """(temporal, static): entity -> {column: list} (temporal rows sorted by t, t in seconds)."""
    temporal: dict[str, dict[str, list]] = {}
    static: dict[str, dict[str, list]] = {}
    for chunk in rr.chunk.RrdReader(str(path)).stream():
        d = chunk.to_record_batch().to_pydict()
        d.pop("rerun.controls.RowId", None)
        target = static if chunk.is_static else temporal
        e = target.setdefault(chunk.entity_path, {})
        for k, v in d.items():
            e.setdefault(k, []).extend(v)
    for e in temporal.values():
        if "t" in e:
            ts = [x.total_seconds() for x in e["t"]]
            order = np.argsort(ts, kind="stable")
            for k in list(e):
                e[k] = [e[k][i] for i in order]
            e["t"] = [ts[i] for i in order]
    return temporal, static


def scalars(temporal, entity) -> tuple[np.ndarray, np.ndarray]:
    e = temporal[entity]
    return np.array(e["t"]), np.array([v[0] for v in e["Scalars:scalars"]])


def verify(path) -> subprocess.CompletedProcess:
    return subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True,
                          timeout=60, env={**os.environ, "RERUN_ANALYTICS": "0"})


def expected_slots(ts, hz):
    """First block of each 1/hz slot of data time (the sink's decimation)."""
    keep, last = [], None
    for i, t in enumerate(ts):
        s = math.floor(t * hz + 1e-9)
        if s != last:
            keep.append(i)
            last = s
    return keep


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    path = tmp_path_factory.mktemp("rr") / "synthetic.rrd"
    outs = [make_output(k) for k in range(300)]
    ev_raise = Event(2.0, NAME, "leakage", "raised", "alarm", 12.0, 10.0,
                     "leakage 12.0x baseline (C_t40 1.2e-11 m3/(s Pa))")
    ev_warn = Event(2.5, NAME, "over_temperature", "raised", "warning", 56.0, 55.0, "oil 56.0 C above 55 C")
    ev_clear = Event(4.0, NAME, "leakage", "cleared", "alarm", 7.0, 10.0, "leakage 7.0x baseline")
    outs[99].events.append(ev_raise)
    outs[99].flags = FLAG_BITS["leakage"]
    outs[124].events.append(ev_warn)
    outs[199].events.append(ev_clear)
    sink = RerunDashboard(path=path, params=P, source="synthetic-test", flush_span_s=1.0)
    for o in outs:
        sink.push(o)
    sink.close()
    temporal, static = read_rrd(path)
    return path, outs, temporal, static, sink


# -- tests ---------------------------------------------------------------------------------
def test_actuator_root_nests_and_escapes():
    assert actuator_root("bench/arm") == ROOT
    assert actuator_root("node7") == "/actuators/node7"
    assert actuator_root("my crane/arm 2").startswith("/actuators/")


def test_file_verifies_with_rerun_cli(synthetic):
    path = synthetic[0]
    r = verify(path)
    assert r.returncode == 0, r.stdout + r.stderr


def test_entities_exist(synthetic):
    _, _, temporal, static, _ = synthetic
    for sub in ("signals/position_mm/measured", "signals/position_mm/estimated",
                "signals/cap_pressure_bar/upper", "signals/pump_flow_lpm/lower",
                "signals/torque_nm/estimated", "leakage/current", "leakage/ref_40c", "leakage/baseline",
                "payload/estimated", "payload/upper", "efficiency/eta_o", "efficiency/eta_o_map",
                "efficiency/eta_v_map", "losses/bars", "events", "map/operating_point", "map/trail",
                "cylinder/piston"):
        assert f"{ROOT}/{sub}" in temporal, sub
    for sub in ("map/surface", "map/axes", "cylinder/barrel", "cylinder/piston/rod"):
        assert f"{ROOT}/{sub}" in static, sub


def test_series_values_at_decimated_times(synthetic):
    _, outs, temporal, _, _ = synthetic
    ts = [o.block.t_s for o in outs]
    keep = expected_slots(ts, 10.0)
    t, y = scalars(temporal, f"{ROOT}/signals/position_mm/measured")
    np.testing.assert_allclose(t, [ts[i] for i in keep], atol=1e-9)
    np.testing.assert_allclose(y, [outs[i].block.mean[CH["x_m"]] * 1e3 for i in keep], rtol=1e-12)
    t, y = scalars(temporal, f"{ROOT}/payload/upper")
    np.testing.assert_allclose(y, [outs[i].estimate.payload_kg + 5.0 for i in keep], rtol=1e-12)
    # Eq. (3) as the filter's measurement model has it: (m (g + a) + B v) / A_p, through
    # physics.acceleration solved for dP (m a = A dP - m g - B v)
    t, y = scalars(temporal, f"{ROOT}/signals/cap_pressure_bar/estimated")
    cyl = P.cylinder
    want = []
    for i in keep:
        e = outs[i].estimate
        a = accel_of(outs[i].block.t_s)
        # dP such that Eq. (3) gives the filter's acceleration: linear in dP, so two evaluations
        f0 = float(ph.acceleration(e.payload_kg, cyl.area_m2, 0.0, e.payload_kg * P.load.gravity_m_per_s2,
                                   cyl.damping_n_s_per_m, e.v_m_per_s))
        want.append((a - f0) * e.payload_kg / cyl.area_m2 / 1e5)
    np.testing.assert_allclose(y, want, rtol=1e-9)
    # the one Eq. (3): the sink shows exactly what the filter compares the reading with
    from hydrotwin.twin.estimator import h_cap_pressure
    i = keep[5]
    st = np.zeros(8)
    st[[0, 1, 2, 3]] = (outs[i].estimate.x_m, outs[i].estimate.v_m_per_s, accel_of(outs[i].block.t_s),
                        outs[i].estimate.payload_kg)
    h, _ = h_cap_pressure(st, cyl.area_m2, P.load.gravity_m_per_s2, cyl.damping_n_s_per_m)
    assert y[5] == pytest.approx(h / 1e5, rel=1e-12)
    # map values against the physics at the block's pressure and temperature
    t, y = scalars(temporal, f"{ROOT}/efficiency/eta_v_map")
    b = [outs[i].block for i in keep]
    want = ph.efficiency_map(np.array([x.mean[CH["p_pump_pa"]] for x in b]),
                             np.array([x.mean[CH["t_oil_c"]] for x in b]), P.efficiency, P.fluid)[0]
    np.testing.assert_allclose(y, want, rtol=1e-6)
    # C_t in mL/min per bar
    t, y = scalars(temporal, f"{ROOT}/leakage/ref_40c")
    np.testing.assert_allclose(y, 1.0e-12 * 1e6 * 60 * 1e5, rtol=1e-12)


def test_no_wall_clock_timelines(synthetic):
    _, _, temporal, _, _ = synthetic
    for e in temporal.values():
        assert "log_time" not in e and "log_tick" not in e


def test_events_as_text_log_with_levels(synthetic):
    _, _, temporal, _, _ = synthetic
    e = temporal[f"{ROOT}/events"]
    rows = list(zip(e["t"], [v[0] for v in e["TextLog:level"]], [v[0] for v in e["TextLog:text"]]))
    assert (2.0, "ERROR") in [(t, lv) for t, lv, _ in rows]
    assert any(lv == "ERROR" and "leakage raised" in tx and "12.0x baseline" in tx for _, lv, tx in rows)
    assert any(lv == "WARN" and "over_temperature raised" in tx for _, lv, tx in rows)
    assert any(t == 4.0 and lv == "INFO" and "leakage cleared" in tx for t, lv, tx in rows)


def test_mesh_is_the_efficiency_map(synthetic):
    _, _, _, static, _ = synthetic
    m = static[f"{ROOT}/map/surface"]
    verts = np.array(m["Mesh3D:vertex_positions"][0])
    tris = np.array(m["Mesh3D:triangle_indices"][0])
    n_p, n_t = rs.MAP_GRID
    assert verts.shape == (n_p * n_t, 3)
    assert tris.shape == (2 * (n_p - 1) * (n_t - 1), 3)
    assert tris.max() == n_p * n_t - 1
    # corner vertices: eta_o from the physics at 100 bar / 25 C and 220 bar / 70 C
    for p_bar, t_c, i in ((100, 25, 0), (220, 70, n_p * n_t - 1)):
        eta = float(ph.efficiency_map(p_bar * 1e5, t_c, P.efficiency, P.fluid)[2])
        np.testing.assert_allclose(verts[i], rs.map_xyz(p_bar, t_c, eta), rtol=1e-6, atol=1e-7)
    assert len(efficiency_mesh(P)[0]) == n_p * n_t


def test_operating_point_and_piston(synthetic):
    _, outs, temporal, _, _ = synthetic
    ts = [o.block.t_s for o in outs]
    keep = expected_slots(ts, 5.0)
    e = temporal[f"{ROOT}/cylinder/piston"]
    z = [v[0][2] for v in e["Transform3D:translation"]]
    np.testing.assert_allclose(z, [outs[i].estimate.x_m for i in keep], rtol=1e-6)
    e = temporal[f"{ROOT}/map/operating_point"]
    pos = np.array([v[0] for v in e["Points3D:positions"]])
    o = outs[keep[3]]
    want = rs.map_xyz(o.estimate.p_pump_pa / 1e5, o.estimate.t_oil_c, o.estimate.eta_o)
    np.testing.assert_allclose(pos[3], want, rtol=1e-6)
    # load box red while the leakage flag is set
    e = temporal[f"{ROOT}/cylinder/piston/load"]
    cols = {t: c[0] for t, c in zip(e["t"], e["Boxes3D:colors"])}
    t_flag = outs[99].block.t_s
    assert cols[t_flag] != cols[ts[keep[0]]]


def test_loss_bars_follow_table_iii(synthetic):
    _, outs, temporal, _, _ = synthetic
    e = temporal[f"{ROOT}/losses/bars"]
    ts = [o.block.t_s for o in outs]
    by_t = dict(zip(ts, outs))
    assert len(e["t"]) == len(expected_slots(ts, 1.0))
    t0 = e["t"][2]
    o = by_t[t0]
    est = o.estimate
    q_th = P.pump.displacement_m3_per_rev / (2 * math.pi) * o.block.mean[CH["n_shaft_rad_per_s"]]
    p_in = q_th * est.p_pump_pa / est.eta_m
    f, lk = ph.loss_split(p_in, est.eta_v, est.eta_m)
    q = o.block.mean[CH["q_pump_m3_per_s"]]
    p_a = o.block.mean[CH["p_cyl_pa"]]
    q_in = max(P.cylinder.area_m2 * est.v_m_per_s, 0.0)  # lifting: the piston's flow enters the cap
    thr = q_in * (est.p_pump_pa - p_a)
    to_cyl = q_in * p_a
    relief = (q - q_in) * est.p_pump_pa  # the rest of the pump's delivery goes over the relief
    tensor = e["BarChart:values"][2][0]
    assert tensor["shape"] == [5]
    bars = tensor["buffer"]
    np.testing.assert_allclose(bars, np.array([f, lk, thr, relief, to_cyl]) / 1e3, rtol=1e-9)
    # the split closes: friction + leakage + what the pump delivers at p_s = the shaft input
    # (the synthetic block's flow is the estimate's, 45 L/min vs g_q eta_v D n: within 0.1 %)
    assert f + lk + q * est.p_pump_pa == pytest.approx(p_in, rel=2e-3)
    for name, want in (("friction", f), ("leakage", lk), ("throttling", thr), ("relief", relief),
                       ("to_cylinder", to_cyl)):
        t, y = scalars(temporal, f"{ROOT}/losses/kw/{name}")
        np.testing.assert_allclose(y[list(t).index(t0)], want / 1e3, rtol=1e-9)


def test_blueprint_and_ids(synthetic, tmp_path):
    path, _, _, _, sink = synthetic
    reader = rr.chunk.RrdReader(str(path))
    recs = reader.recordings()
    assert len(recs) == 1 and recs[0].application_id == "hydrotwin"
    assert recs[0].recording_id == sink.recording_id
    assert reader.blueprints(), "no blueprint in the file"
    bp_entities = {c.entity_path for c in reader.stream(store=reader.blueprints()[-1])}
    assert any("view" in e for e in bp_entities)
    # same input -> same recording id; different input -> different
    a = RerunDashboard(path=tmp_path / "a.rrd", source="synthetic-test")
    b = RerunDashboard(path=tmp_path / "b.rrd", source="other")
    a.close()
    b.close()
    assert a.recording_id == sink.recording_id != b.recording_id


def test_full_rate_keeps_every_block(tmp_path):
    outs = [make_output(k) for k in range(60)]
    path = tmp_path / "full.rrd"
    with RerunDashboard(path=path, full_rate=True) as sink:
        sink.push_many(outs)
    t, y = scalars(read_rrd(path)[0], f"{ROOT}/signals/torque_nm/measured")
    np.testing.assert_allclose(t, [o.block.t_s for o in outs], atol=1e-9)
    np.testing.assert_allclose(y, [o.block.mean[CH["tq_shaft_nm"]] for o in outs])


def test_same_input_same_data(tmp_path):
    outs = [make_output(k) for k in range(120)]
    dumps = []
    for i in range(2):
        p = tmp_path / f"d{i}.rrd"
        with RerunDashboard(path=p, source="same") as s:
            s.push_many(outs)
        temporal, static = read_rrd(p)
        dumps.append({e: {k: [str(x) for x in v] for k, v in d.items()} for e, d in temporal.items()})
    assert dumps[0] == dumps[1]


def test_close_is_idempotent_and_drops_late_pushes(tmp_path):
    path = tmp_path / "c.rrd"
    s = RerunDashboard(path=path)
    s.push(make_output(0))
    s.close()
    s.close()
    s.push(make_output(1))
    assert s.dropped_after_close == 1
    assert verify(path).returncode == 0


def test_close_from_sigterm_handler(tmp_path):
    path = tmp_path / "sig.rrd"
    s = RerunDashboard(path=path, flush_span_s=1e9, flush_wall_s=1e9)
    old = signal.signal(signal.SIGTERM, lambda *_: s.close())
    try:
        for k in range(100):
            s.push(make_output(k))
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)
    finally:
        signal.signal(signal.SIGTERM, old)
    assert s.closed
    s.close()
    assert verify(path).returncode == 0
    t, _ = scalars(read_rrd(path)[0], f"{ROOT}/payload/estimated")
    assert len(t) == len(expected_slots([0.02 * (k + 1) for k in range(100)], 10.0))


def test_outputs_without_estimate_and_several_actuators(tmp_path):
    path = tmp_path / "multi.rrd"
    outs = []
    for k in range(50):
        a = make_output(k, "crane/boom")
        a.estimate = None
        outs += [a, make_output(k, "node3")]
    with RerunDashboard(path=path) as s:
        s.push_many(outs)
    temporal, _ = read_rrd(path)
    assert "/actuators/crane/boom/signals/position_mm/measured" in temporal
    assert "/actuators/crane/boom/payload/estimated" not in temporal
    assert "/actuators/node3/payload/estimated" in temporal
    assert verify(path).returncode == 0


def test_real_twin_outputs(tmp_path):
    """A tiny twin fed synthetic sample arrays: a loaded hold, the pump idling."""
    n = 3000
    t = 1e-3 * np.arange(1, n + 1)
    rng = np.random.default_rng(3)
    v = np.zeros((n, N_CH))
    area = P.cylinder.area_m2
    v[:, CH["p_cyl_pa"]] = P.load.mass_kg * P.load.gravity_m_per_s2 / area + rng.normal(0, 0.3e5, n)
    v[:, CH["p_pump_pa"]] = 3e5 + rng.normal(0, 0.3e5, n)
    v[:, CH["p_tank_pa"]] = 0.5e5 + rng.normal(0, 0.02e5, n)
    v[:, CH["x_m"]] = 0.2 + rng.normal(0, 0.05e-3, n)
    v[:, CH["q_pump_m3_per_s"]] = P.pump.theoretical_flow_m3_per_s * (1 + rng.normal(0, 0.01, n))
    v[:, CH["valve_cmd"]] = 0.0 + rng.normal(0, 1e-4, n)
    v[:, CH["t_oil_c"]] = 40.0 + rng.normal(0, 0.05, n)
    v[:, CH["n_shaft_rad_per_s"]] = P.pump.speed_rad_per_s + rng.normal(0, 0.1, n)
    v[:, CH["tq_shaft_nm"]] = 2.0 + rng.normal(0, 0.2, n)
    twin = ActuatorTwin(NAME, P, TwinConfig())
    outs = twin.feed_arrays(np.arange(n) % 256, t, v) + twin.flush()
    assert len(outs) >= 140
    path = tmp_path / "twin.rrd"
    with RerunDashboard(path=path, params=P) as s:
        s.push_many(outs)
    temporal, _ = read_rrd(path)
    keep = expected_slots([o.block.t_s for o in outs], 10.0)
    with_est = [outs[i] for i in keep if outs[i].estimate is not None]
    tt, y = scalars(temporal, f"{ROOT}/payload/estimated")
    np.testing.assert_allclose(tt, [o.block.t_s for o in with_est], atol=1e-9)
    np.testing.assert_allclose(y, [o.estimate.payload_kg for o in with_est], rtol=1e-12)
    assert verify(path).returncode == 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def loopback_server(saved: Path):
    """``rerun --serve-grpc --bind 127.0.0.1`` saving what it receives to ``saved``: its URL."""
    port = _free_port()
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    import rerun_cli  # the binary, not bin/rerun's wrapper: stopping that would orphan the server

    srv = subprocess.Popen([str(Path(rerun_cli.__file__).with_name("rerun")), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port),
                            "--save", str(saved)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           env=env)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            with socket.socket() as c:
                if c.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.1)
        else:
            pytest.fail("rerun server did not listen")
        listening = subprocess.run(["ss", "-ltnH", f"sport = :{port}"], capture_output=True,
                                   text=True).stdout if shutil.which("ss") else ""
        for line in listening.splitlines():  # local address column: loopback only
            assert line.split()[3].startswith("127.0.0.1:"), line
        yield f"rerun+http://127.0.0.1:{port}/proxy"
    finally:
        srv.send_signal(signal.SIGINT)
        try:
            srv.wait(timeout=10)
        except subprocess.TimeoutExpired:
            srv.kill()
            srv.wait()


def read_saved(saved: Path, done) -> tuple[dict, rr.chunk.RrdReader]:
    """What the server has written once ``done(temporal)`` holds (it writes as it receives)."""
    temporal: dict = {}
    for _ in range(100):
        time.sleep(0.1)
        try:
            temporal, _ = read_rrd(saved)
        except Exception:  # noqa: BLE001 - partially written
            continue
        if done(temporal):
            break
    return temporal, rr.chunk.RrdReader(str(saved))


def blueprint_text(reader, store) -> str:
    """Every value of one blueprint store's chunks, as text (its tabs' names and origins)."""
    return " ".join(str(c.to_record_batch().to_pylist()) for c in reader.stream(store=store))


@pytest.mark.skipif(not RERUN.exists(), reason="rerun CLI not installed")
def test_grpc_stream_to_loopback_server(tmp_path):
    """``url=`` mode against ``rerun --serve-grpc --bind 127.0.0.1`` that saves what it receives."""
    saved = tmp_path / "server.rrd"
    with loopback_server(saved) as url:
        outs = [make_output(k) for k in range(100)]
        outs[10].events.append(Event(0.22, NAME, "efficiency", "raised", "alarm", 0.7, 0.82, "eta_o low"))
        with RerunDashboard(url=url, source="grpc-test") as s:
            s.push_many(outs)
        temporal, _ = read_saved(saved, lambda tp: f"{ROOT}/payload/estimated" in tp
                                 and f"{ROOT}/events" in tp)
        t, y = scalars(temporal, f"{ROOT}/payload/estimated")
        keep = expected_slots([o.block.t_s for o in outs], 10.0)
        np.testing.assert_allclose(y, [outs[i].estimate.payload_kg for i in keep])
        assert temporal[f"{ROOT}/events"]["TextLog:level"][0][0] == "ERROR"


@pytest.mark.skipif(not RERUN.exists(), reason="rerun CLI not installed")
def test_a_viewer_gets_few_blueprints_as_a_fleet_joins(tmp_path):
    """Actuators joining a viewer one block after another share blueprints: one at a flush,
    at most every 20 times the last one's cost (one sent at each new actuator, each with every
    tab so far, took 27 s of CPU as 100 joined). The last has every actuator's tab, and every
    actuator's data arrives, paced flushes and all."""
    saved = tmp_path / "server.rrd"
    n = 40
    names = [f"site/a{i:02d}" for i in range(n)]
    with loopback_server(saved) as url:
        with RerunDashboard(url=url, source="fleet-test") as s:
            for k in range(2 * n):  # actuator i joins at block i; 1.6 s of data
                o = make_output(k)
                s.push_many(Output(a, o.block, o.estimate, [], 0, 1e-12, 0.82, o.derived)
                            for a in names[:k + 1])
        rows = [len(expected_slots([0.02 * (k + 1) for k in range(i, 2 * n)], 10.0)) for i in range(n)]
        last = f"/actuators/{names[-1]}/payload/estimated"
        temporal, reader = read_saved(saved, lambda tp: last in tp and len(tp[last]["t"]) == rows[-1])
    stores = reader.blueprints()
    assert 1 <= len(stores) <= 4, len(stores)
    # (the reader lists the stores in no particular order: the last sent has every tab)
    texts = [blueprint_text(reader, st) for st in stores]
    assert any(all(f"/actuators/{a}/" in text for a in names) for text in texts)
    for a, want in zip(names, rows):  # 10 Hz series from its first block (t = 0.02 (i + 1) s)
        t, _ = scalars(temporal, f"/actuators/{a}/payload/estimated")
        assert len(t) == want, a


def test_a_live_sink_paces_its_flushes_by_their_cost(tmp_path):
    """Live (``flush_wall_s`` finite), a flush waits until the last one took at most
    ``flush_share`` of the time since it: asked to flush at every output (``flush_wall_s=0``),
    500 outputs, one every 2 ms, go out in far fewer chunks, none lost; unpaced, one each."""
    class Timed(RerunDashboard):
        def _flush_slice(self) -> None:
            if self._round_cost == 0.0:  # a round's first slice
                starts.append(time.monotonic())
            super()._flush_slice()
            if not self._round:
                ends.append((time.monotonic(), self._round_cost))

    starts: list[float] = []
    ends: list[tuple[float, float]] = []
    path = tmp_path / "paced.rrd"
    s = Timed(path=path, flush_wall_s=0.0, full_rate=True)
    assert s.flush_share == rs.FLUSH_SHARE == 0.2
    for k in range(500):  # an output every 2 ms: 1 s
        s.push(make_output(k))
        time.sleep(0.002)
    s.close()
    chunks = _chunks_of(path, f"{ROOT}/payload/estimated")
    assert 3 <= len(ends) and chunks <= len(ends) + 1 < 250
    t, y = scalars(read_rrd(path)[0], f"{ROOT}/payload/estimated")
    np.testing.assert_allclose(y, [make_output(k).estimate.payload_kg for k in range(500)])
    for (end, cost), start in zip(ends, starts[1:]):  # the next round waited 5x this one's cost
        assert start - end >= cost / 0.2 - 1e-6
    # a replay's file sink is never paced: its flushes are by data time alone
    assert RerunDashboard(path=tmp_path / "r.rrd", flush_wall_s=math.inf).flush_share is None


def test_a_paced_flush_is_spread_over_the_calls_after(tmp_path):
    """A paced flush of many actuators goes a slice (``FLUSH_SLICE_S``) of actuators a
    ``push_many`` call, the rest in the calls after: 100 actuators' flush at once held a worker
    0.5-0.9 s, its states and the twin with it. Every row still lands."""
    n = 40
    names = [f"a{i:02d}" for i in range(n)]
    path = tmp_path / "sliced.rrd"
    s = RerunDashboard(path=path, flush_wall_s=0.0)
    rounds = []  # the actuators left in the round after each call
    for k in range(50):
        o = make_output(k)
        s.push_many(Output(a, o.block, o.estimate, [], 0, 1e-12, 0.82, o.derived) for a in names)
        rounds.append(len(s._round))
    s.close()
    assert 0 < rounds[0] < n  # the first call began a round and sent a slice of it
    assert 0 in rounds  # the calls after finished it
    temporal, _ = read_rrd(path)
    want = len(expected_slots([0.02 * (k + 1) for k in range(50)], 10.0))
    for a in names:
        t, _ = scalars(temporal, f"/actuators/{a}/payload/estimated")
        assert len(t) == want, a


def test_close_does_not_hang_without_server():
    port = _free_port()  # nothing listens here
    s = RerunDashboard(url=f"rerun+http://127.0.0.1:{port}/proxy", flush_timeout_s=1.0)
    s.push_many(make_output(k) for k in range(30))
    s.close()  # bounded by flush_timeout_s; must return
    assert s.closed


def test_needs_exactly_one_destination(tmp_path):
    with pytest.raises(ValueError):
        RerunDashboard()
    with pytest.raises(ValueError):
        RerunDashboard(path=tmp_path / "x.rrd", url="rerun+http://127.0.0.1:1/proxy")
    assert SENSORS  # the channel order the synthetic blocks use


def _chunks_of(path, entity: str) -> int:
    return sum(1 for c in rr.chunk.RrdReader(str(path)).stream()
               if str(c.entity_path) == entity and not c.is_static)


@pytest.mark.parametrize(("span_s", "wall_s", "rows", "chunks"),
                         [(1.0, 1e9, 10**9, 4), (1e9, 1e9, 10**9, 1), (1e9, 0.0, 10**9, 200),
                          (1e9, 1e9, 50, 4)])
def test_flush_by_data_span_wall_time_or_rows(tmp_path, span_s, wall_s, rows, chunks):
    """Series go out when the buffer spans flush_span_s of data (4 s of data at 1 s: 4 chunks a
    series, which bounds what Rerun's file sink keeps per chunk for its footer), or when
    flush_wall_s has passed (0: every output), or when it holds flush_rows rows (200 at 50: 4
    chunks; what a replay of many actuators buffers is bounded), or at close."""
    path = tmp_path / "f.rrd"
    s = RerunDashboard(path=path, flush_span_s=span_s, flush_wall_s=wall_s, flush_rows=rows,
                       full_rate=True, flush_share=None)
    for k in range(200):  # t = 0.02 .. 4.0 s
        s.push(make_output(k))
    s.close()
    assert _chunks_of(path, f"{ROOT}/payload/estimated") == chunks
    t, _ = scalars(read_rrd(path)[0], f"{ROOT}/payload/estimated")
    assert len(t) == 200


def test_a_replays_file_is_flushed_by_data_time_alone(tmp_path):
    """A replay's .rrd has no wall-clock flush: its data comes faster than real time, so with N
    actuators interleaved a flush every 5 s of wall time cut each actuator's series into chunks
    of 1/N of what one actuator's replay sends (3x the chunks for a 10-actuator log). A live
    file sink keeps it (a kill loses at most 5 s), and so does a viewer (data within 0.5 s)."""
    from argparse import Namespace

    from hydrotwin.adapters.cli.twin_options import build_file_sinks
    from hydrotwin.twin.actuator import Twin

    twin = Twin(P)
    made = {}
    for name, replay in (("replay", True), ("live", False)):
        args = Namespace(events=None, rrd=str(tmp_path / f"{name}.rrd"), viewer=None)
        (sink,) = build_file_sinks(args, twin, source=name, replay=replay)
        made[name] = sink.inner.flush_wall_s
        sink.close()
    assert made == {"replay": math.inf, "live": 5.0}
    path = tmp_path / "f.rrd"
    s = RerunDashboard(path=path, flush_span_s=1e9, flush_wall_s=math.inf, full_rate=True)
    for k in range(200):
        s.push(make_output(k))
        s._wall0 -= 10.0  # as if each output came 10 s of wall time after the last
    s.close()
    assert _chunks_of(path, f"{ROOT}/payload/estimated") == 1


def test_file_rotates_into_segments_of_one_recording(tmp_path):
    """A long-running file sink starts <stem>.001.rrd, ... every rotate_chunks chunks (Rerun
    keeps each chunk's metadata until the footer is written): each segment is a valid file with
    the footer, the static scene and the blueprint, all of one recording id, and together they
    hold exactly the data of one unrotated file."""
    whole = tmp_path / "whole.rrd"
    path = tmp_path / "run.rrd"
    kw = dict(params=P, source="rotation-test", flush_span_s=1.0, full_rate=True, flush_share=None)
    one = RerunDashboard(path=whole, rotate_chunks=None, **kw)
    rot = RerunDashboard(path=path, rotate_chunks=100, **kw)
    for k in range(600):  # 12 s of data
        o = make_output(k)
        one.push(o)
        rot.push(o)
    one.close()
    rot.close()
    segs = [path] + [tmp_path / f"run.{n:03d}.rrd" for n in range(1, len(rot.segments))]
    assert rot.segments == [str(p) for p in segs] and len(segs) >= 3
    want = read_rrd(whole)[0]
    got: dict[str, dict[str, list]] = {}
    for p in segs:
        assert verify(p).returncode == 0, p
        reader = rr.chunk.RrdReader(str(p))
        (rec,) = reader.recordings()
        assert rec.recording_id == rot.recording_id == one.recording_id
        assert reader.blueprints(), p
        temporal, static = read_rrd(p)
        assert f"{ROOT}/map/surface" in static and f"{ROOT}/payload/estimated" in static, p
        for entity, cols in temporal.items():
            for c, v in cols.items():
                got.setdefault(entity, {}).setdefault(c, []).extend(v)
    assert set(got) == set(want)
    for entity in want:
        t_w, y_w = scalars(want, entity) if "Scalars:scalars" in want[entity] else (want[entity]["t"], None)
        t_g = got[entity]["t"]
        assert t_g == sorted(t_g) and np.allclose(t_g, t_w), entity
        if y_w is not None:
            assert np.array_equal(scalars(got, entity)[1], y_w), entity


def test_envelope_band_departures_and_alarm_markers(tmp_path):
    """The efficiency envelope as a band (map +- eff_tol), departure markers while the efficiency
    flag is set, and a marker per event under ``alarms/<kind>`` at the event's time."""
    outs = [make_output(k) for k in range(150)]
    for o in outs[50:100]:
        o.flags = FLAG_BITS["efficiency"]
    outs[50].events.append(Event(outs[50].block.t_s, NAME, "efficiency", "raised", "alarm", 0.78,
                                 0.82, "eta_o 78 % vs map 82 %"))
    outs[100].events.append(Event(outs[100].block.t_s, NAME, "efficiency", "cleared", "alarm", 0.81,
                                  0.82, "back in the band"))
    path = tmp_path / "band.rrd"
    with RerunDashboard(path=path, params=P, full_rate=True, eff_tol=0.03) as sink:
        sink.push_many(outs)
    temporal, static = read_rrd(path)
    t, hi = scalars(temporal, f"{ROOT}/efficiency/band_upper")
    _, lo = scalars(temporal, f"{ROOT}/efficiency/band_lower")
    np.testing.assert_allclose(hi, 0.82 + 0.03, rtol=1e-12)
    np.testing.assert_allclose(lo, 0.82 - 0.03, rtol=1e-12)
    t, dep = scalars(temporal, f"{ROOT}/efficiency/departure")
    np.testing.assert_allclose(t, [o.block.t_s for o in outs[50:100]], atol=1e-9)
    np.testing.assert_allclose(dep, [o.estimate.eta_o for o in outs[50:100]], rtol=1e-12)
    assert "SeriesPoints:markers" in static[f"{ROOT}/efficiency/departure"]
    t, lv = scalars(temporal, f"{ROOT}/alarms/efficiency")
    np.testing.assert_allclose(t, [outs[50].block.t_s, outs[100].block.t_s], atol=1e-9)
    assert list(lv) == [2.0, 0.0]
    _, active = scalars(temporal, f"{ROOT}/alarms/active")
    assert max(active) == 1.0 and active[0] == 0.0


def test_time_axis_is_seconds_since_start(tmp_path):
    """A CAN recording's clock is the epoch: the timeline starts at the whole second before the
    first block, and events share that origin."""
    t0 = 1_797_363_819.0
    outs = []
    for k in range(100):
        o = make_output(k)
        o.block.t_s += t0
        outs.append(o)
    outs[60].events.append(Event(t0 + 1.5, NAME, "leakage", "raised", "alarm", 12.0, 10.0, "leak"))
    path = tmp_path / "epoch.rrd"
    with RerunDashboard(path=path, params=P, full_rate=True) as sink:
        sink.push_many(outs)
    assert sink.t_origin == t0
    temporal, _ = read_rrd(path)
    t, _ = scalars(temporal, f"{ROOT}/signals/position_mm/measured")
    assert t[0] == pytest.approx(0.02, abs=1e-6) and t[-1] == pytest.approx(2.0, abs=1e-6)
    assert temporal[f"{ROOT}/events"]["t"] == [pytest.approx(1.5, abs=1e-6)]
