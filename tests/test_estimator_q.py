"""The estimator's white-jerk process noise is the textbook one (filterpy as the reference).

The estimator keeps its own three lines for it: importing ``filterpy.common`` pulls in
``filterpy.kalman`` and scipy (1.6-2.5 s on this machine) for a 3x3 matrix.
"""

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise

from hydrotwin.twin.estimator import Estimator, EstimatorConfig
from hydrotwin.twin.params import Params


@pytest.mark.parametrize("held", [False, True])
@pytest.mark.parametrize("dt", [0.02, 0.013, 1.0])
def test_white_jerk_q_equals_filterpy(dt, held):
    """Moving: ``jerk_psd``; held (valve closed and settled, off the stops): ``jerk_psd_hold``;
    each regime keeps its own cached F and Q (the second call of a regime reuses them)."""
    cfg = EstimatorConfig()
    est = Estimator(Params(), cfg)
    psd = cfg.jerk_psd_hold if held else cfg.jerk_psd
    for regime in (held, not held, held):
        est._predict(dt, regime)
    np.testing.assert_array_equal(est._q[:3, :3], Q_continuous_white_noise(3, dt, psd))
    assert not est._q[:3, 3:].any() and not est._q[3:, :3].any()  # kinematics apart from the rest
