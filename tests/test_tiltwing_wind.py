"""The built-in tilt-wing hovering over a point in a steady wind (issue 22, item 2): with
``hold_ground`` (the built-in autopilot's guidance) the hover is flight through the air at the head
wind's speed, on the corridor's trim for it, with a velocity reference over the ground.

Before, the hover regulated its air-relative velocity to the hover trim's (zero), so it drifted with
the wind: 150 m in 60 s in a 3 m/s head wind, 600 m in 8 m/s (docs/controller.md, "The built-in
tilt-wing's hover in wind")."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sitl.autopilot.guidance import NavState, TiltwingAirframe
from sitl.autopilot.params import ParamTable
from sitl.control import tiltwing_ctrl as tc
from sitl.control.setpoints import Schedule
from vehicle_models import Environment
from vehicle_models import state as S
from vehicle_models.frames import euler_to_quat
from vehicle_models.tiltwing import Tiltwing

PHYS_HZ = 1000


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("VTOL_SITL_CACHE", str(tmp_path_factory.mktemp("gain_cache")))
    tc.build_tables(Tiltwing())
    yield
    mp.undo()


def _hover(speed: float, frm_deg: float, target: tuple[float, float], t_s: float, hold: bool = True,
           **attrs):
    """Hover at 100 m from rest at the origin, nose into a steady wind of ``speed`` m/s from ``frm_deg``,
    to ``target`` (N, E m); returns the positions (N, E, h) at the control rate and the commands."""
    v = Tiltwing()
    a = math.radians(frm_deg)
    v.set_environment(Environment(wind_ned_m_s=(-speed * math.cos(a), -speed * math.sin(a), 0.0)))
    cor, _ = tc.build_tables(v)
    ctrl = tc.TiltwingController(v, Schedule(0.0), Schedule(100.0), Schedule(a), PHYS_HZ, ramp_m_s2=6.0)
    ctrl.hold_ground = hold
    ctrl.hover_speed_m_s = 5.0          # the guidance's (mc_speed_max: MPC_XY_CRUISE, at most 5 m/s)
    for name, value in attrs.items():
        setattr(ctrl, name, value)
    x = cor["x"][0].copy()
    x[S.QUAT] = euler_to_quat(0.0, float(cor["theta"][0]), a)
    x[3:6] = 0.0
    ctrl.hover_target = target
    n = ctrl.period_steps
    u = ctrl.reset(0, x)
    track, cmds, k = [], [], 0
    while k < t_s * PHYS_HZ:
        v.step(x, u, 1.0 / PHYS_HZ, n, k / PHYS_HZ)
        k += n
        u = ctrl.update(round(k * 1e6 / PHYS_HZ), x)
        assert np.all(np.isfinite(x))
        track.append((x[0], x[1], -x[2]))
        cmds.append(u.copy())
    return np.array(track), np.array(cmds), ctrl


@pytest.mark.parametrize("speed", [3.0, 4.5, 8.0])
@pytest.mark.parametrize("target", [(-10.0, 0.0), (10.0, 0.0), (0.0, 10.0)], ids=["downwind", "upwind", "across"])
def test_the_hover_holds_a_point_over_the_ground_in_a_steady_wind(cache, speed, target):
    """Nose into a 3, 4.5 (the slipstream stall break's edge) or 8 m/s wind from the north, the hover
    goes 10 m downwind, upwind or across and holds there within 1 m for the last 20 s of 60, at the
    head wind's trim (its index's speed the wind's), and within 1 m of its height."""
    track, _, ctrl = _hover(speed, 0.0, target, 60.0)
    last = track[-len(track) // 3:]
    d = np.hypot(last[:, 0] - target[0], last[:, 1] - target[1])
    assert d.max() < 1.0, d.max()
    assert np.abs(track[:, 2] - 100.0).max() < 1.0
    assert ctrl.speed_list[ctrl.i] == pytest.approx(speed, abs=0.05) and ctrl.vw == pytest.approx(speed)


def test_without_hold_ground_the_hover_drifts_with_the_wind(cache):
    """The air-relative hover (the scenario runs; the guidance's before) in a 3 m/s head wind: carried
    downwind, more than 50 m in 30 s: the test above is not met by the plant alone."""
    track, _, _ = _hover(3.0, 0.0, (0.0, 0.0), 30.0, hold=False)
    assert track[-1, 0] < -50.0


def test_the_hover_in_wind_is_the_same_from_any_direction(cache):
    """The wind's direction does not matter nose into it: from 0 and from 135 deg, the same track in
    the wind's axes (the vehicle and its hover are symmetric under a rotation about the vertical)."""
    a, _, _ = _hover(3.0, 0.0, (0.0, 0.0), 20.0)
    b, _, _ = _hover(3.0, 135.0, (0.0, 0.0), 20.0)
    c, s = math.cos(math.radians(135.0)), math.sin(math.radians(135.0))
    along_b = b[:, 0] * c + b[:, 1] * s
    across_b = -b[:, 0] * s + b[:, 1] * c
    np.testing.assert_allclose(along_b, a[:, 0], atol=0.05)
    np.testing.assert_allclose(across_b, a[:, 1], atol=0.05)
    np.testing.assert_allclose(b[:, 2], a[:, 2], atol=0.05)


def test_in_the_stall_break_band_the_wing_tilt_feedback_holds_the_hover(cache):
    """In 5 m/s the head wind's trim is on the slipstream stall break (4.5-6 m/s: the trim's wing
    tilt rises with speed, 65 -> 80 deg): at that fixed tilt the speed over the ground runs away
    (more than 20 m off in 40 s); the wing tilt's PI on it holds the point within 1 m."""
    track, _, _ = _hover(5.0, 0.0, (0.0, 0.0), 40.0)
    assert np.hypot(track[-400:, 0], track[-400:, 1]).max() < 1.0
    track, _, _ = _hover(5.0, 0.0, (0.0, 0.0), 40.0, k_tilt_p=0.0, k_tilt_i=0.0)
    assert np.hypot(track[:, 0], track[:, 1]).max() > 20.0


def test_the_guidance_weathervanes_the_tilt_wing_in_a_wind(cache):
    """The guidance turns the hover's nose into the wind (where it comes from) once the controller is
    in a wind (at 30 deg/s), and travels by heading only in still air; a back transition ends at the
    head wind's trim and at the wind's airspeed, not at airspeed 0."""
    v = Tiltwing()
    v.set_environment(Environment(wind_ned_m_s=(3.0, -4.0, 0.0)))
    ctrl = tc.TiltwingController(v, Schedule(0.0), Schedule(100.0), Schedule(0.0), PHYS_HZ)
    air = TiltwingAirframe(ctrl, ParamTable())
    assert ctrl.hold_ground
    x = tc.build_tables(v)[0]["x"][0].copy()
    x[3:6] = 0.0
    ctrl.reset(0, x)
    st = NavState(0.0, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0, 0.0, 5.0, 3.0, -4.0, 0.0)
    assert ctrl.windy and not air.travel_by_heading()
    assert air.hover_heading(st) == pytest.approx(math.atan2(4.0, -3.0))
    assert air.heading_rate_max(False, 5.0) == pytest.approx(math.radians(30.0))
    ctrl.vw = 4.0
    assert ctrl.hover_floor_m_s() == pytest.approx(4.0)
    assert air.hovering(st) and not air.hovering(dataclasses.replace(st, airspeed=9.0))
    v.set_environment(Environment(wind_ned_m_s=(0.0, 0.0, 0.0)))
    ctrl.reset(0, x)
    assert not ctrl.windy and air.travel_by_heading() and air.hover_heading(st) is None
    assert ctrl.hover_floor_m_s() == 0.0 and air.heading_rate_max(False, 5.0) == pytest.approx(math.radians(10.0))


def test_the_wing_tilt_feedback_stays_within_its_authority_of_the_trim(cache):
    """The tilt PI's output is at most ``tilt_fb_max`` (0.25 of 90 deg) from the trim's tilt however
    large the speed error, and its integral does not wind up there: unbounded, a travel's 4 m/s asked
    along a heading that the weathervane swept took the wing from 80 to 0 deg at 5 m/s through the
    air and the vehicle pitched up 45 deg (campaign plan_south, run 3; docs/controller.md)."""
    v = Tiltwing()
    ctrl = tc.TiltwingController(v, Schedule(0.0), Schedule(100.0), Schedule(0.0), PHYS_HZ, ramp_m_s2=6.0)
    ctrl.hold_ground = True
    ctrl.i = int(np.argmin(np.abs(np.asarray(ctrl.speed_list) - 5.0)))
    x = [0.0] * 13
    for e, sign in ((-8.0, -1.0), (8.0, 1.0)):          # 8 m/s slower / faster over the ground than asked
        ctrl.tilt_i = 0.0
        for _ in range(2000):                           # 8 s at 250 Hz
            x[3] = e
            fb = ctrl._tilt_feedback(x, 0.0, 0.0)
        assert fb == pytest.approx(sign * ctrl.tilt_fb_max)
        assert abs(ctrl.tilt_i) <= abs(ctrl.k_tilt_i * e * ctrl.dt) + 1e-12     # held from the first step
    x[3] = 0.5
    assert ctrl._tilt_feedback(x, 0.0, 0.0) == pytest.approx(ctrl.k_tilt_p * 0.5 + ctrl.tilt_i)
