"""The stall margin the vehicles report (``state.OUT_STALL_MARGIN``, the log's ``stall_margin_*_deg``)
against closed forms: with the rotors stopped, no rotation and the surfaces at zero every strip of a
surface meets the air at the body's angle of attack plus its incidence, so the margin is the stall
angle less that angle, one for one, whatever the speed; and the tilt-wing's stall angle of attack
solves the lifting-line relation its strips read the section data with."""
from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle_models import load_vehicle
from vehicle_models import state as S
from vehicle_models.aero import SEG_SSTALL
from vehicle_models.tiltwing import C_ASTALL, C_GROUP, C_KAP1, load_naca_table, stall_angle_rad


def _margins_deg(v, alpha_deg: float, speed_m_s: float, actuators: dict[str, float]) -> tuple[float, float]:
    a = math.radians(alpha_deg)
    u = v.command_vector({})
    x_act = v.steady_actuator_states(u)
    for name, val in actuators.items():
        x_act[v.actuator_names.index(name)] = val
    # level attitude, the air from below the nose at alpha: v_N = V (cos a, 0, sin a)
    x = v.initial_state((0.0, 0.0, -200.0), (1.0, 0.0, 0.0, 0.0),
                        (speed_m_s * math.cos(a), 0.0, speed_m_s * math.sin(a)), (0.0, 0.0, 0.0), x_act)
    out = v.outputs(0.0, x, u)
    return math.degrees(out[S.OUT_STALL_MARGIN]), math.degrees(out[S.OUT_STALL_MARGIN + 1])


@pytest.mark.parametrize("alpha_deg", [-6.0, 0.0, 5.0, 12.0, 20.0, 150.0])
def test_tailsitter_margin_is_its_stall_angle_less_the_angle_of_attack(alpha_deg):
    v = load_vehicle("tailsitter")
    seg = v.params[1]
    a_stall = math.degrees(math.asin(seg[0, SEG_SSTALL]))    # 14 deg in the vehicle file
    assert a_stall == pytest.approx(14.0, abs=0.01)
    a_w = min(abs(alpha_deg), 180.0 - abs(alpha_deg))        # the nearest chord direction (reversed flow)
    for speed in (8.0, 20.0):
        wing, fore = _margins_deg(v, alpha_deg, speed, {})
        assert wing == pytest.approx(a_stall - a_w, abs=1e-6)
        assert fore == wing                                  # no fore surface: the wing again


def test_tiltwing_stall_angle_solves_the_lifting_line_relation():
    v = load_vehicle("tiltwing")
    pan = v.params[1]
    a_s = stall_angle_rad(load_naca_table())
    assert math.degrees(a_s) == pytest.approx(10.0)          # Sheldahl 0.36e6: cl 0.98 at 10 deg, then falls
    for k in range(pan.shape[0]):
        if pan[k, C_GROUP] > 0:
            a = pan[k, C_ASTALL]
            assert a - 0.5 * pan[k, C_KAP1] * math.sin(2.0 * a) == pytest.approx(a_s, abs=1e-9)
            assert a > a_s                                   # a finite surface stalls later than its section


@pytest.mark.parametrize("alpha_deg", [-4.0, 0.0, 3.0, 8.0])
def test_tiltwing_canard_margin_falls_one_for_one_with_the_angle_of_attack(alpha_deg):
    """Wing and canard at their fixed-wing incidence 0 (tilts 0), rotors stopped: the canard (ahead,
    no downwash on it) meets the air at alpha, so its margin is its stall angle of attack less
    |alpha|."""
    v = load_vehicle("tiltwing")
    pan = v.params[1]
    a_c = math.degrees(pan[pan[:, C_GROUP] == 2, C_ASTALL].min())
    wing, canard = _margins_deg(v, alpha_deg, 25.0, {"wing_tilt": 0.0, "canard_tilt": 0.0})
    assert canard == pytest.approx(a_c - abs(alpha_deg), abs=1e-6)
    # at a positive angle the wing's incidence adds to it one for one (the canard's down- and upwash
    # on the wing do not change: the canard is as it was); at a negative one it first takes it away
    wing_8, _ = _margins_deg(v, alpha_deg, 25.0, {"wing_tilt": math.radians(8.0), "canard_tilt": 0.0})
    if alpha_deg >= 3.0:
        assert wing_8 == pytest.approx(wing - 8.0, abs=0.5)
    elif alpha_deg < 0.0:
        assert wing_8 < wing - 8.0 + 2.0 * abs(alpha_deg) + 0.5
