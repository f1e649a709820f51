"""The estimator's white-jerk process noise is the textbook one (filterpy as the reference).

The estimator keeps its own three lines for it: importing ``filterpy.common`` pulls in
``filterpy.kalman`` and scipy (1.6-2.5 s on this machine) for a 3x3 matrix.
"""

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise

from hydrotwin.twin.estimator import Estimator, EstimatorConfig
from hydrotwin.twin.params import Params


@pytest.mark.parametrize("dt", [0.02, 0.013, 1.0])
def test_white_jerk_q_equals_filterpy(dt):
    cfg = EstimatorConfig()
    est = Estimator(Params(), cfg)
    est._predict(dt)
    np.testing.assert_array_equal(est._q[:3, :3], Q_continuous_white_noise(3, dt, cfg.jerk_psd))
    assert not est._q[:3, 3:].any() and not est._q[3:, :3].any()  # kinematics apart from the rest
