"""Blocks, envelope monitor, service pipeline and the twin's config: the core's own rules."""

import warnings
from collections import Counter

import numpy as np
import pytest

from hydrotwin.twin.blocks import CH, N_CH, BlockBuilder, nanmedian_axis1
from hydrotwin.twin.config import config_from_toml
from hydrotwin.twin.envelope import FLAG_BITS, Debounced, EnvelopeMonitor
from hydrotwin.twin.estimator import Estimate
from hydrotwin.twin.params import ConfigError, EfficiencyMap, Fluid, Params
from hydrotwin.twin.physics import efficiency_map
from hydrotwin.twin.actuator import ActuatorTwin, SeqUnwrapper, Twin, TwinConfig


def samples(n, rng=None, start=0):
    rng = rng or np.random.default_rng(0)
    seq = np.arange(start, start + n)
    t = seq * 1e-3
    v = np.tile([179e5, 18e5, 1e5, 0.2, 7.5e-4, 1.0, 45.0, 157.0, 104.0], (n, 1))
    v = v * (1 + 1e-3 * rng.standard_normal((n, N_CH)))
    return seq, t, v


# ------------------------------------------------------------------------------------ blocks

def test_blocks_do_not_depend_on_chunking():
    seq, t, v = samples(5000)
    a = BlockBuilder().feed(seq, t, v)
    b = BlockBuilder()
    out = []
    for i in range(0, 5000, 37):
        out += b.feed(seq[i:i + 37], t[i:i + 37], v[i:i + 37])
    assert len(a) == len(out) == 250
    for x, y in zip(a, out):
        assert np.array_equal(x.mean, y.mean) and x.t_s == y.t_s


@pytest.mark.parametrize("seed", range(5))
def test_nanmedian_is_numpys_to_the_last_bit(seed):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((40, 20, N_CH)) * 10.0 ** rng.integers(-6, 8, size=(1, 1, N_CH))
    a[rng.random(a.shape) < rng.random()] = np.nan  # any share missing, some columns empty
    a[3, :, 2] = np.nan
    a[4, :7, 5] = np.nan  # 13 left: odd; 12 and even in others
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns
        want = np.nanmedian(a, axis=1)
    got = nanmedian_axis1(a)
    assert np.array_equal(got, want, equal_nan=True)


def test_robust_mean_drops_spikes_and_counts_them():
    seq, t, v = samples(40)
    v[5, CH["p_pump_pa"]] += 50e5
    blocks = BlockBuilder().feed(seq, t, v)
    b0 = blocks[0]
    assert b0.spikes == 1 and b0.count[CH["p_pump_pa"]] == 19
    assert b0.mean[CH["p_pump_pa"]] == pytest.approx(179e5, rel=1e-3)


def test_stuck_sensor_flagged_after_its_time_and_exempt_at_range_floor():
    seq, t, v = samples(200)
    v[50:, CH["x_m"]] = v[49, CH["x_m"]]  # x freezes at t = 50 ms
    v[:, CH["p_tank_pa"]] = 0.0  # a gauge at 0 repeats legitimately
    blocks = BlockBuilder().feed(seq, t, v)
    stuck_x = [b.t_s for b in blocks if b.stuck[CH["x_m"]]]
    assert stuck_x and 0.049 + 0.03 <= stuck_x[0] <= 0.049 + 0.03 + 0.02
    assert not any(b.faulty[CH["p_tank_pa"]] for b in blocks)


def test_lost_samples_leave_gaps_not_shifts_and_nan_is_missing_not_faulty():
    seq, t, v = samples(100)
    keep = np.ones(100, bool)
    keep[25:35] = False
    v[60:70, CH["q_pump_m3_per_s"]] = np.nan  # a lost half frame: missing, not a fault
    blocks = BlockBuilder().feed(seq[keep], t[keep], v[keep])
    assert [b.first_seq for b in blocks] == [0, 20, 40, 60, 80]  # 80: its last slot came
    assert blocks[1].received == 10 and blocks[1].expected == 20
    assert blocks[3].count[CH["q_pump_m3_per_s"]] == 10 and not blocks[3].faulty.any()


def test_sender_fault_bits_make_a_channel_faulty():
    seq, t, v = samples(40)
    f = np.zeros((40, N_CH), bool)
    f[3:8, CH["p_cyl_pa"]] = True
    v[3:8, CH["p_cyl_pa"]] = np.nan
    b0 = BlockBuilder().feed(seq, t, v, f)[0]
    assert b0.faulty[CH["p_cyl_pa"]] and b0.count[CH["p_cyl_pa"]] == 15


# ---------------------------------------------------------------------------------- envelope

def test_debounced_raise_and_clear_with_pauses():
    d = Debounced(5.0, 2.0)
    assert [d.update(0, True, 1.0) for _ in range(4)] == [None] * 4
    assert d.update(0, None, 1.0) is None  # no verdict: the timer pauses, it does not reset
    assert d.update(0, True, 1.0) == "raised"
    assert d.update(0, False, 1.0) is None and d.update(0, False, 1.0) == "cleared"


def _est(eta_o, leak40=1e-12, p=180e5, t=50.0):
    eta_v = eta_o / 0.88
    return Estimate(t_s=0.0, x_m=0.2, v_m_per_s=0.0, payload_kg=500, payload_sigma_kg=1,
                    leak_coeff=leak40, leak_coeff_40c=leak40, leak_log_sigma=0.1,
                    pump_leak_coeff_40c=3e-12, eta_v=eta_v, eta_v_sigma=0.001, eta_m=0.88,
                    eta_m_sigma=0.001, eta_o=eta_o, eta_o_sigma=0.001, flow_gain=1.0,
                    p_pump_pa=p, p_cyl_pa=18e5, t_oil_c=t, valve_cmd=0.0, loaded=True,
                    informative_hold=True)


def _blk(t, p=180e5, temp=50.0):
    from hydrotwin.twin.blocks import Block
    m = np.array([p, 18e5, 0.0, 0.2, 7.5e-4, 0.0, temp, 157.0, 104.0])
    return Block(t_s=t, t_mid_s=t, first_seq=0, expected=20, received=20, mean=m,
                 count=np.full(N_CH, 20), faulty=np.zeros(N_CH, bool), stuck=np.zeros(N_CH, bool))


def run_monitor(eta_offset, seconds=20.0, p=180e5, temp=50.0, leak40=1e-12, base=1e-12):
    mon = EnvelopeMonitor("a", EfficiencyMap(), Fluid())
    expected = float(efficiency_map(p, temp, EfficiencyMap(), Fluid())[2])
    events = []
    for k in range(int(seconds / 0.02)):
        t = 0.02 * (k + 1)
        events += mon.update(_blk(t, p, temp), _est(expected + eta_offset, leak40, p, temp), base)
    return mon, events


def test_efficiency_departure_needs_3_points_for_5_s_loaded():
    _, ev = run_monitor(-0.029)
    assert not [e for e in ev if e.kind == "efficiency"]
    mon, ev = run_monitor(-0.031)
    (e,) = [e for e in ev if e.kind == "efficiency"]
    assert e.state == "raised" and e.t == pytest.approx(5.0, abs=0.03)
    assert mon.flags & FLAG_BITS["efficiency"]
    # unloaded (pump unloaded at 20 bar): no verdict at all
    _, ev = run_monitor(-0.1, p=20e5)
    assert not [e for e in ev if e.kind == "efficiency"]
    # outside the map's trusted temperature range: no verdict
    _, ev = run_monitor(-0.1, temp=25.0)
    assert not [e for e in ev if e.kind == "efficiency"]


def test_zones_and_leakage_multiples():
    _, ev = run_monitor(0.0, seconds=3.0, temp=66.0, p=212e5)
    kinds = {(e.kind, e.severity) for e in ev if e.state == "raised"}
    assert {("over_temperature", "warning"), ("over_temperature", "alarm"),
            ("over_pressure", "warning"), ("over_pressure", "alarm")} <= kinds
    _, ev = run_monitor(0.0, seconds=3.0, leak40=6e-12)
    assert {(e.kind, e.severity) for e in ev if e.state == "raised"} == {("leakage", "warning")}
    _, ev = run_monitor(0.0, seconds=3.0, leak40=11e-12)
    assert {(e.kind, e.severity) for e in ev if e.state == "raised"} == {
        ("leakage", "warning"), ("leakage", "alarm")}


def test_event_lines_have_the_documented_keys():
    _, ev = run_monitor(0.0, seconds=3.0, temp=66.0)
    d = ev[0].as_dict()
    assert list(d)[:8] == ["t", "actuator", "kind", "state", "severity", "value", "expected", "message"]


# ----------------------------------------------------------------------------------- service

def test_seq_unwrapper_survives_one_corrupt_counter_and_sizes_outages_by_time():
    u = SeqUnwrapper(256)
    out = [u.push(s, i * 1e-3) for i, s in enumerate([0, 1, 2, 99, 3, 4, 4])]
    assert out == [0, 1, 2, "seq_jump", 3, 4, "seq_repeat"]
    # an outage of 2000 samples: the 8-bit counter says 208, the clock says 2000
    u = SeqUnwrapper(256)
    for i in range(3):
        u.push(i, i * 1e-3)
    assert u.push((2 + 2001) % 256, 2.003) == "seq_jump"
    assert u.push((2 + 2002) % 256, 2.004) == 2004


@pytest.mark.parametrize("seed", range(4))
def test_seq_unwrapper_arrays_match_one_at_a_time(seed):
    # push_many's vectorised path (steps 1..max_skip) and its loop (repeats, jumps) against push
    rng = np.random.default_rng(seed)
    steps = rng.choice([1, 1, 1, 1, 2, 5, 0, 77, 200], size=3000, p=[.5, .2, .1, .09, .04, .03, .02, .01, .01])
    seq = np.cumsum(steps) % 256
    t = np.cumsum(np.maximum(steps, 1)) * 1e-3
    one, many = SeqUnwrapper(256), SeqUnwrapper(256)
    want = [one.push(int(s), float(x)) for s, x in zip(seq, t)]
    want = [-1 if isinstance(w, str) else w for w in want]
    got, rejects, i = [], Counter(), 0
    while i < len(seq):
        n = int(rng.integers(1, 60))
        got += many.push_many(seq[i:i + n], t[i:i + n], rejects).tolist()
        i += n
    assert got == want and sum(rejects.values()) == want.count(-1) > 0


def test_many_actuators_each_with_its_own_filter_and_stale_from_gaps():
    twin = Twin(Params())
    seq, t, v = samples(3000)
    twin.feed_arrays("m/a", seq % 256, t, v)
    twin.feed_arrays("m/b", seq % 256, t + 0.0005, v * 1.01)
    assert set(twin.actuators) == {"m/a", "m/b"}
    assert twin.actuators["m/a"].estimator is not twin.actuators["m/b"].estimator
    # a 2 s silence inside the data is a stale raise and clear
    a = ActuatorTwin("x", Params(), TwinConfig(clock="sender"))
    s1, t1, v1 = samples(1000)
    s2, t2, v2 = samples(1000, start=3000)
    outs = a.feed_arrays(s1 % 256, t1, v1) + a.feed_arrays(s2 % 256, t2, v2)
    stale = [e for o in outs for e in o.events if e.kind == "stale"]
    assert [e.state for e in stale] == ["raised", "cleared"]
    assert stale[0].t == pytest.approx(1.0 + 0.5, abs=0.01)


def test_summary_is_strict_json_with_the_documented_fields():
    import json
    twin = Twin(Params())
    seq, t, v = samples(2000)
    twin.feed_arrays("m/a", seq % 256, t, v)
    s = twin.summary()["m/a"]
    json.dumps(s, allow_nan=False)
    for k in ("leak_coeff", "leak_coeff_40c", "payload_kg", "eta_v", "eta_m", "eta_o", "alarms"):
        assert k in s


# ------------------------------------------------------------------------------------ config

def test_twin_config_sections_with_units():
    p, c = config_from_toml("""
[envelope]
eff_tol = 0.02
pressure_alarm_bar = 220
map_t_range_c = [25, 75]
[blocks]
block_samples = 10
[twin]
baseline_learn_s = 60
[cylinder]
bore_mm = 63
""", "t.toml")
    assert c.envelope.eff_tol == 0.02 and c.envelope.pressure_alarm_pa == 220e5
    assert c.envelope.map_t_range_c == (25.0, 75.0) and c.block.block_samples == 10
    assert c.baseline_learn_s == 60 and p.cylinder.bore_m == pytest.approx(0.063)


@pytest.mark.parametrize("text,needle", [
    ("[envelope]\nfoo = 1", "envelope.foo: unknown key"),
    ("[envelope]\ntemp_warn = 50", "envelope.temp_warn: missing unit"),
    ("[envelope]\ntemp_warn_bar = 50", "unit 'bar' is a pressure"),
    ("[blocks]\nblock_samples = 2.5", "expected a positive whole number"),
    ("[envelope]\nleak_alarm_ratio = 2", "alarm limit is below its warning limit"),
    ("[envelope]\nmap_t_range_c = [1]", "expected a list of 2 numbers"),
    ("[envelope]\neff_tol = nan", "value must be finite"),
    ("[twin]\nclock = 'wall'", "must be one of"),
    ("[estimator]\ncircuit = 'boat'", "must be one of"),
    # keys that end like a unit but are none (q_eta_m is eta_m's random walk: no metre), a
    # base of two fields (low_p_pa, low_p_s), the names before the compound units
    ("[estimator]\nq_eta_mm = 1e-6", "estimator.q_eta_mm: unknown key"),
    ("[estimator]\nlow_p_kg = 1", "unit 'kg' is a mass, expected a pressure (e.g. low_p_pa) or a time"),
    ("[estimator]\nlow_p = 20", "estimator.low_p: missing unit"),
    ("[estimator]\nmin_lift_speed_m_s = 0.02", "estimator.min_lift_speed_m_s: unknown key"),
    ("[estimator]\nflow_gain_track_per_sqrt_ms = 0.01", "unknown key"),
])
def test_twin_config_errors_name_file_and_key(text, needle):
    with pytest.raises(ConfigError) as exc:
        config_from_toml(text, "bad.toml")
    msg = str(exc.value)
    assert msg.startswith("bad.toml: ") and needle in msg and "\n" not in msg
    assert "\n" not in str(exc.value)


