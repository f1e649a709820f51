"""Zone checks of the envelope monitor over time: debounce to raise, hysteresis and clear time
to clear, a blip shorter than the debounce ignored (``twin/envelope.py``, ``EnvelopeConfig``).

Blocks 20 ms apart; a debounce of D seconds raises on the (D / 0.02)-th block in a row over the
limit, a clear time of C seconds clears on the (C / 0.02)-th block in a row back under it.
"""

from __future__ import annotations

import numpy as np
import pytest

from hydrotwin.twin.blocks import N_CH, Block
from hydrotwin.twin.envelope import FLAG_BITS, EnvelopeConfig, EnvelopeMonitor
from hydrotwin.twin.estimator import Estimate
from hydrotwin.twin.params import EfficiencyMap, Fluid

DT = 0.02


def _blk(t: float, p_pa: float) -> Block:
    m = np.array([p_pa, 18e5, 0.0, 0.2, 7.5e-4, 0.0, 45.0, 157.0, 104.0])
    return Block(t_s=t, t_mid_s=t, first_seq=0, expected=20, received=20, mean=m,
                 count=np.full(N_CH, 20), faulty=np.zeros(N_CH, bool), stuck=np.zeros(N_CH, bool))


def _est(leak40: float) -> Estimate:
    return Estimate(t_s=0.0, x_m=0.2, v_m_per_s=0.0, payload_kg=500, payload_sigma_kg=1,
                    leak_coeff=leak40, leak_coeff_40c=leak40, leak_log_sigma=0.1,
                    pump_leak_coeff_40c=3e-12, eta_v=0.93, eta_v_sigma=0.5, eta_m=0.88,
                    eta_m_sigma=0.5, eta_o=0.82, eta_o_sigma=0.5, flow_gain=1.0,
                    p_pump_pa=180e5, p_cyl_pa=18e5, t_oil_c=45.0, valve_cmd=0.0, loaded=True,
                    informative_hold=True)


def _run(profile, kind: str):
    """profile: (seconds, pump pressure Pa, leakage C_t40) segments; the events of ``kind``
    as (state, severity, t) and the flags after each block."""
    mon = EnvelopeMonitor("a", EfficiencyMap(), Fluid())
    t, k, out, flags = 0.0, 0, [], []
    for seconds, p, leak in profile:
        for _ in range(round(seconds / DT)):
            k += 1
            t = DT * k
            for e in mon.update(_blk(t, p), _est(leak), 1e-12):
                if e.kind == kind:
                    out.append((e.state, e.severity, round(e.t, 6)))
            flags.append(mon.flags)
    return out, flags


def _assert_raised_cleared(ev, flags, kind, raised_block, cleared_block):
    """One warning raised on block ``raised_block`` and cleared on ``cleared_block`` (1-based),
    its flag bit set on exactly the blocks in between."""
    assert ev == [("raised", "warning", pytest.approx(raised_block * DT)),
                  ("cleared", "warning", pytest.approx(cleared_block * DT))]
    bit = FLAG_BITS[kind]
    assert [bool(f & bit) for f in flags] == [raised_block - 1 <= i < cleared_block - 1
                                              for i in range(len(flags))]


def test_pressure_debounce_hysteresis_clear():
    c = EnvelopeConfig()
    assert (c.pressure_warn_pa, c.pressure_hysteresis_pa, c.pressure_debounce_s, c.clear_s) == (
        200e5, 5e5, 0.2, 2.0)
    ev, flags = _run([(1.0, 180e5, 1e-12),   # blocks 1-50: healthy
                      (0.1, 203e5, 1e-12),   # 51-55: a blip of 5 blocks, under the 10 of the debounce
                      (1.0, 180e5, 1e-12),   # 56-105
                      (1.0, 203e5, 1e-12),   # 106-155: raised on the 10th, block 115
                      (3.0, 197e5, 1e-12),   # 156-305: under 200 but above 195: stays raised
                      (3.0, 190e5, 1e-12)],  # 306-455: cleared on the 100th, block 405
                     "over_pressure")
    _assert_raised_cleared(ev, flags, "over_pressure", 115, 405)


def test_leakage_multiple_debounce_and_clear_fraction():
    c = EnvelopeConfig()
    assert (c.leak_warn_ratio, c.leak_clear_fraction, c.leak_debounce_s) == (5.0, 0.8, 0.5)
    ev, flags = _run([(1.0, 180e5, 1e-12),   # 1-50
                      (2.0, 180e5, 6e-12),   # 51-150: 6x, raised on the 25th, block 75
                      (3.0, 180e5, 4.5e-12),  # 151-300: 4.5x > 0.8 * 5: stays raised
                      (3.0, 180e5, 3.5e-12)],  # 301-450: cleared on the 100th, block 400
                     "leakage")
    _assert_raised_cleared(ev, flags, "leakage", 75, 400)
