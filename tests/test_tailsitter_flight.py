"""The tailsitter flies like the aircraft it claims to be: level-flight trims and a stall speed."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from vehicle_models.frames import euler_to_quat
from vehicle_models.tailsitter import Tailsitter


def level_trim(v: Tailsitter, speed_m_s: float):
    """Pitch, symmetric throttle and elevon holding wings-level flight at ``speed_m_s`` (100 m)."""
    def residual(z):
        th, thr, el = z
        u = np.array([thr, thr, el, el])
        x = v.initial_state((0.0, 0.0, -100.0), euler_to_quat(0.0, th, 0.0), (speed_m_s, 0.0, 0.0),
                            (0.0, 0.0, 0.0), v.steady_actuator_states(u))
        d = v.derivatives(0.0, x, u)
        return np.r_[d[3:6], d[10:13]]
    s = least_squares(residual, [0.1, 0.9, 0.0], bounds=([-0.5, 0.0, -1.0], [1.2, 1.0, 1.0]),
                      xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return s.x, float(np.linalg.norm(s.fun))


@pytest.fixture(scope="module")
def vehicle():
    return Tailsitter()


@pytest.mark.parametrize("speed", [13.0, 16.0, 20.0])
def test_level_flight_trim_exists_12_to_20(vehicle, speed):
    (pitch, thr, elev), res = level_trim(vehicle, speed)
    assert res < 1e-8
    assert 0.05 < thr < 0.95 and -0.9 < elev < 0.0        # reflex (trailing edge up) to trim
    alpha = pitch                                         # level flight: alpha = pitch
    assert 0.0 < alpha < math.radians(14.0)               # below the wing's stall angle
    # lift ~ weight, so the wing loading fixes alpha: faster means a smaller angle
    if speed > 13.0:
        (p_slow, _, _), _ = level_trim(vehicle, speed - 3.0)
        assert pitch < p_slow


def test_no_level_flight_below_stall_speed(vehicle):
    _, res = level_trim(vehicle, 9.0)
    assert res > 0.1                                      # the wing cannot carry the weight at 9 m/s
