"""Built-in tailsitter controller: trim corridor, quaternion-error LQR, closed loops."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.control import tailsitter_ctrl as tc
from sitl.control.setpoints import Schedule
from vehicle_models.frames import euler_to_quat, quat_mul
from vehicle_models.tailsitter import Tailsitter

PHYS_HZ = 1000


@pytest.fixture(scope="module")
def cache_env(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("VTOL_SITL_CACHE", str(tmp_path_factory.mktemp("gains")))
    yield
    mp.undo()


@pytest.fixture(scope="module")
def vehicle():
    return Tailsitter()


@pytest.fixture(scope="module")
def tables(vehicle, cache_env):
    t, hit = tc.gain_tables(vehicle)
    assert not hit                                   # fresh cache directory: built here
    return t


def pitch_deg(q) -> float:
    return math.degrees(math.asin(max(-1.0, min(1.0, 2.0 * (q[0] * q[2] - q[1] * q[3])))))


def fly(vehicle, speed, t_end, q0=None, rates=(0.0, 0.0, 0.0), record=False):
    """Own small closed loop: hover at 100 m with trim actuators, u = ctrl.update(t_us, x)."""
    ctrl = tc.TailsitterController(vehicle, Schedule(speed), Schedule(100.0), Schedule(0.0),
                                   PHYS_HZ, 250)
    u0 = ctrl.U[0, 0].copy()
    q0 = euler_to_quat(0.0, 0.5 * math.pi, 0.0) if q0 is None else q0
    x = vehicle.initial_state((0.0, 0.0, -100.0), q0, (0.0, 0.0, 0.0), rates,
                              vehicle.steady_actuator_states(u0))
    n, dt = ctrl.period_steps, 1.0 / PHYS_HZ
    t_us = 0
    u = ctrl.reset(t_us, x)
    rows = []
    while t_us < t_end * 1e6:
        vehicle.step(x, u, dt, n, t_us * 1e-6)
        t_us += n * 1000
        u = ctrl.update(t_us, x)
        assert np.all(np.isfinite(x))
        if record:
            rows.append([t_us * 1e-6, *x[:6], pitch_deg(x[6:10]), *ctrl.log_values()])
    return ctrl, x, np.array(rows)


def test_corridor_points_are_trims(tables):
    sp = tables["speed"]
    assert sp[0] == 0.0 and sp[-1] >= 20.0
    assert np.all(tables["residual"] < 1e-10)        # every point, both branches
    assert abs(math.degrees(tables["pitch"][0, 0]) - 90.0) < 1e-6   # hover nose-up
    k = tables["kind"]
    # level equilibria from hover to v_lo and from v_hi to cruise; transit points between
    i_lo, i_hi = int(tables["i_lo"]), int(tables["i_hi"])
    assert np.all(k[0, :i_lo + 1] == 0) and np.all(k[0, i_hi:] == 0)
    assert np.all(k[0, i_lo + 1:i_hi] == 1) and np.all(k[1, 1:int(tables["i_back"]) + 1] == 2)
    assert 12.0 <= sp[i_hi] <= 14.0                  # slowest wing-borne level trim (stall ~12.3)
    cruise = (sp >= 13.0) & (sp <= 20.0)
    assert np.all(np.diff(tables["pitch"][0, cruise]) < 0)        # faster: smaller angle
    assert np.all(tables["pitch"][0, cruise] < math.radians(14.0))  # below the stall angle
    u = tables["u"]
    assert np.all((u[..., :2] > 0.0) & (u[..., :2] < 1.0)) and np.all(np.abs(u[..., 2:]) < 1.0)


def test_no_level_equilibrium_in_the_transit_band(vehicle, tables):
    # the reason for the transit points: at 8 m/s no wings-level steady flight with attached flow
    # exists; the elevons can hold the stalled wing (a deep-stall equilibrium), above 14 deg
    for z0 in ([0.1, 0.5, -0.1], [0.2, 0.5, -0.2], [0.3, 0.5, -0.2], [0.8, 0.5, -0.5], [1.3, 0.5, -0.3]):
        z, r = tc.solve_point(vehicle, 8.0, np.array(z0))
        assert r > 0.1 or z[0] > math.radians(14.0), (z, r)


def test_all_closed_loop_poles_in_lhp(tables):
    E = tables["poles"]
    assert E.shape == (2, len(tables["speed"]), tc.NE)
    assert np.all(E.real < 0.0)
    assert E.real.max() < -0.05                       # not marginal either


def test_linear_model_matches_attitude_kinematics(vehicle, tables):
    # at hover the attitude error integrates the body rates: d(e_att)/dt = w_B
    A, B = tc.error_model(vehicle, 0.0, tables["pitch"][0, 0], tables["u"][0, 0])
    np.testing.assert_allclose(A[6:9, 9:12], np.eye(3), atol=1e-6)
    np.testing.assert_allclose(A[0:3, 3:6], np.eye(3), atol=1e-6)
    assert B[12, 0] > 0 and B[14, 2] > 0              # commands drive their actuator lags


def test_gain_tables_cached(vehicle, tables):
    t2, hit = tc.gain_tables(vehicle)
    assert hit
    np.testing.assert_array_equal(t2["K"], tables["K"])


def test_hover_holds_position_under_attitude_and_rate_perturbation(vehicle, tables):
    q0 = quat_mul(euler_to_quat(0.0, 0.5 * math.pi, 0.0), euler_to_quat(0.25, 0.2, -0.3))
    ctrl, x, _ = fly(vehicle, 0.0, 10.0, q0=q0, rates=(0.5, -0.4, 0.3))
    st = ctrl.stats()
    assert np.linalg.norm(x[0:3] - [0.0, 0.0, -100.0]) < 0.3
    assert np.linalg.norm(x[3:6]) < 0.05
    assert abs(pitch_deg(x[6:10]) - 90.0) < 1.0
    assert st["altitude_lost_m"] < 1.0


@pytest.fixture(scope="module")
def mission(vehicle, tables):
    # hover -> 18 m/s -> hover at 100 m; the back transition decelerates level (the wing stalls
    # below 14 m/s and the thrust carries the weight)
    speed = [[0, 0], [5, 0], [20, 18], [40, 18], [55, 0], [100, 0]]
    return fly(vehicle, speed, 100.0, record=True)


def test_mission_hover_forward_hover(mission):
    ctrl, x, rows = mission
    st = ctrl.stats()
    t, vn, pitch = rows[:, 0], rows[:, 4], rows[:, 7]
    cruise = (t > 30.0) & (t < 40.0)
    assert np.all(np.abs(vn[cruise] - 18.0) < 0.5) and np.all(pitch[cruise] < 10.0)
    assert st["front_transition_time_s"] is not None and st["front_transition_time_s"] < 15.0
    assert st["back_transition_time_s"] is not None and st["back_transition_time_s"] < 25.0
    assert st["altitude_lost_m"] <= 5.0
    assert st["max_altitude_error_m"] <= 5.0          # no zoom climb (a 60 deg one went 39 m up)
    assert np.linalg.norm(x[3:6]) < 0.5               # ends hovering
    assert abs(pitch_deg(x[6:10]) - 90.0) < 5.0
    assert abs(-x[2] - 100.0) < 1.0
    assert st["max_sideslip_deg"] < 2.0
    assert st["saturated_updates"] < 0.2 * st["updates"]


def test_log_columns_and_stats(mission):
    ctrl, _, _ = mission
    assert len(ctrl.log_columns) == len(ctrl.log_values())
    st = ctrl.stats()
    for k in ("max_altitude_error_m", "altitude_lost_m", "front_transition_time_s",
              "back_transition_time_s", "max_sideslip_deg", "update_us_mean"):
        assert k in st
    assert st["update_us_mean"] < 500.0


def test_cruise_turn_follows_heading(vehicle, tables):
    # heading schedule in radians (as sitl.control.builtin passes it); wings-level cruise at
    # 18 m/s, then a 90 deg turn at the 15 deg/s heading-rate limit with the bank feed-forward
    ctrl = tc.TailsitterController(vehicle, Schedule([[0, 0], [5, 0], [20, 18]]), Schedule(100.0),
                                   Schedule([[0, 0.0], [25, 0.0], [32, 0.5 * math.pi]]), PHYS_HZ)
    x = vehicle.initial_state((0.0, 0.0, -100.0), euler_to_quat(0.0, 0.5 * math.pi, 0.0),
                              actuator_states=vehicle.steady_actuator_states(ctrl.U[0, 0]))
    u, t_us = ctrl.reset(0, x), 0
    while t_us < 45e6:
        vehicle.step(x, u, 1.0 / PHYS_HZ, ctrl.period_steps, t_us * 1e-6)
        t_us += ctrl.period_steps * 1000
        u = ctrl.update(t_us, x)
    track = math.degrees(math.atan2(x[4], x[3]))
    assert abs(track - 90.0) < 2.0 and abs(math.hypot(x[3], x[4]) - 18.0) < 0.5
    st = ctrl.stats()
    assert st["max_altitude_error_m"] < 2.0 and st["max_sideslip_deg"] < 15.0


@pytest.mark.parametrize("wind_from_deg", [0, 45, 90, 135, 180, 225, 270, 315])
def test_hover_forward_hover_in_a_5_m_s_wind_from_any_direction(vehicle, tables, wind_from_deg):
    """Trims are air-relative and the hover holds its ground position with integral action: in a
    steady 5 m/s wind the air-relative manoeuvre is the calm one (Galilean), the final hover leans
    into the wind over a fixed point, and the height stays within 5 m below / 10 m above."""
    from vehicle_models import Environment
    a = math.radians(wind_from_deg)
    wind = (-5.0 * math.cos(a), -5.0 * math.sin(a), 0.0)       # blowing from wind_from_deg
    vehicle.set_environment(Environment(wind_ned_m_s=wind))
    try:
        speed = [[0, 0], [5, 0], [20, 18], [40, 18], [55, 0], [100, 0]]
        ctrl, x, rows = fly(vehicle, speed, 100.0, record=True)
    finally:
        vehicle.set_environment(Environment())
    h = -rows[:, 3]
    assert h.min() >= 95.0 and h.max() <= 110.0
    assert np.linalg.norm(x[3:6]) < 0.5                        # ground speed: holding a point
    air = np.array(x[3:6]) - np.array(wind)
    assert np.linalg.norm(air) == pytest.approx(5.0, abs=0.5)  # ... in the moving air
    assert abs(-x[2] - 100.0) < 1.0


def test_a_ramp_down_to_hover_starts_the_back_transition_at_once(vehicle, tables):
    """A schedule ramping from cruise to hover (18 -> 0 m/s in 15 s) starts the back transition
    as the ramp starts: the reference goes from 18 m/s to v_back (17) and on down the transit
    branch, never below v_back on the wing-borne branch first.  Before, it followed the ramp down
    to v_hi (the wing-borne branch's stall edge: the wing stalled there in moderate turbulence)
    and climbed back to v_back for the transit, which then began 2 m/s behind its reference."""
    ctrl = tc.TailsitterController(vehicle, Schedule([[0, 18], [40, 18], [55, 0], [100, 0]]), Schedule(100.0),
                                   Schedule(0.0), PHYS_HZ, 250)
    ctrl.v_ref, ctrl.mode, ctrl.v_air = 18.0, 0, 18.0
    dt, t, before, t_transit = 0.004, 40.0, [], None
    while t < 70.0:
        ctrl._advance_speed(t, dt)
        ctrl.v_air = ctrl.v_ref
        if ctrl.mode == 2 and t_transit is None:
            t_transit = t
        if t_transit is None:
            before.append(ctrl.v_ref)
        t += dt
    assert min(before) >= ctrl.v_back - 1e-9 and t_transit < 41.5
    assert ctrl.v_ref == 0.0 and ctrl.mode == 0
    # a cruise-speed change inside the wing-borne branch is no back transition
    ctrl2 = tc.TailsitterController(vehicle, Schedule([[0, 18], [5, 14]]), Schedule(100.0), Schedule(0.0),
                                    PHYS_HZ, 250)
    ctrl2.v_ref, ctrl2.mode, ctrl2.v_air = 18.0, 0, 18.0
    for k in range(2500):
        ctrl2._advance_speed(k * dt, dt)
    assert ctrl2.mode == 0 and ctrl2.v_ref == pytest.approx(14.0)
