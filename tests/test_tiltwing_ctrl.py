"""Built-in tilt-wing controller: trim corridor (eq. 43), LQR poles, and the paper's two transitions (Table 2)."""
import math

import numpy as np
import pytest

from sitl.control import tiltwing_ctrl as tc
from sitl.control.setpoints import Schedule
from vehicle_models import state as S
from vehicle_models.tiltwing import Tiltwing

PHYSICS_HZ = 1000


@pytest.fixture(scope="module")
def tables(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("VTOL_SITL_CACHE", str(tmp_path_factory.mktemp("gain_cache")))
    v = Tiltwing()
    cor, gains = tc.build_tables(v)
    yield v, cor, gains
    mp.undo()


def test_corridor_grid_and_constraints(tables):
    v, cor, _ = tables
    sp = cor["speed"]
    assert len(sp) == 211 and sp[0] == 0.0 and sp[-1] == 30.0
    np.testing.assert_allclose(np.diff(sp[:201]), 0.1, atol=1e-9)
    np.testing.assert_allclose(np.diff(sp[200:]), 1.0, atol=1e-9)
    u = cor["u"]
    # flap, elevator, rudder, ailerons not used for trim; symmetric rotor pairs
    assert np.all(u[:, 2:7] == 0.0)
    np.testing.assert_array_equal(u[:, 7], u[:, 8])
    np.testing.assert_array_equal(u[:, 9], u[:, 10])
    dc = np.degrees(u[:, 1] * v.actuators[1].scale)
    assert dc[0] == pytest.approx(90.0)
    assert np.all(dc[1:] >= 5.0 - 1e-9)
    r1 = (sp > 0) & (sp < tc.SETTINGS["U_raise_m_s"] - 1e-9)
    np.testing.assert_allclose(dc[r1], 5.0)                 # 5 deg from the start of the transition
    assert np.all(cor["theta"][r1] == 0.0)                  # main-body alpha 0 in region 1
    assert np.all(cor["theta"] <= 1e-12)                    # never positive body alpha
    assert np.max(dc[sp >= tc.SETTINGS["U_raise_m_s"]]) > 10.0   # canard raised in region 2
    # level flight: velocity along north, no rates, states at the commands' steady values
    x = cor["x"]
    np.testing.assert_allclose(x[:, 3], sp)
    assert np.all(x[:, 4:6] == 0.0) and np.all(x[:, 10:13] == 0.0)
    np.testing.assert_allclose(x[:, 2], -100.0)
    for i in range(0, 211, 30):
        np.testing.assert_allclose(x[i, S.I_ACT0:], v.steady_actuator_states(u[i]), atol=1e-9)


def test_trim_residual_eq43_along_corridor(tables):
    v, cor, _ = tables
    # recompute j from the vehicle's own derivatives (not the stored value)
    for i in range(len(cor["speed"])):
        d = v.derivatives(0.0, cor["x"][i], cor["u"][i])
        j = float(d[3:6] @ d[3:6] + d[10:13] @ d[10:13])
        assert j < 1e-10, (cor["speed"][i], j)
    assert np.all(cor["j"] < 1e-10)


def test_every_closed_loop_pole_in_lhp(tables):
    _, cor, g = tables
    for name in ("poles_long", "poles_lat"):
        E = g[name]
        assert E.shape[0] == len(cor["speed"])
        assert np.all(np.isfinite(E)), name
        assert np.max(E.real) < -0.1, (name, np.max(E.real))


def test_stage1_uses_rotors_only(tables):
    _, cor, g = tables
    s1 = cor["speed"] < tc.SETTINGS["stage2_from_m_s"] - 1e-9
    # long inputs: Uc, Uf, Ue, Uw_s, Uf_s ; lat inputs: Ur, Ua_d, Uw_d, Uf_d
    assert np.all(g["K_long"][s1][:, :3] == 0.0) and np.all(g["K_lat"][s1][:, :2] == 0.0)
    assert np.all(np.abs(g["K_long"][~s1][:, :3]).sum(axis=(1, 2)) > 0.0)


def fly(v, cor, up: bool, t_max: float):
    ctrl = tc.TiltwingController(v, Schedule(30.0 if up else 0.0), Schedule(100.0), Schedule(0.0), PHYSICS_HZ)
    x = cor["x"][0 if up else -1].copy()
    dt, n = 1.0 / PHYSICS_HZ, ctrl.period_steps
    u = ctrl.reset(0, x)
    k = 0
    while k * dt < t_max:
        v.step(x, u, dt, n, k * dt)
        k += n
        u = ctrl.update(round(k * dt * 1e6), x)
        assert np.all(np.isfinite(x))
        assert len(ctrl.log_values()) == len(ctrl.log_columns)
        if ctrl.t_end is not None:
            break
    return ctrl.stats()


@pytest.mark.parametrize("up", [True, False], ids=["0_30", "30_0"])
def test_transition_against_table2(tables, up):
    v, cor, _ = tables
    st = fly(v, cor, up, 200.0)
    assert st["transition_complete"]
    assert st["max_altitude_error_m"] <= 3.0
    for key in ("transition_time_s", "horizontal_distance_m", "energy_mAh"):
        ours, paper = st[key], st["paper_" + key]
        assert abs(ours - paper) <= 0.3 * paper, (key, ours, paper)
    assert st["U_ref_m_s"] == (30.0 if up else 0.0)


def test_tables_cached_and_log_interface(tables):
    v, cor, _ = tables
    cor2, g2 = tc.build_tables(v)
    assert g2["was_cached"]
    np.testing.assert_array_equal(cor2["u"], cor["u"])
    ctrl = tc.TiltwingController(v, Schedule(0.0), Schedule(100.0), Schedule(0.0), PHYSICS_HZ)
    assert ctrl.period_steps == 4
    u = ctrl.reset(0, cor["x"][0].copy())
    assert u.shape == (11,)
    assert ctrl.log_columns == ["eps1", "eps2", "eps3", "eps4", "eps5", "eps6", "U_index", "U_ref_m_s"]
    assert len(ctrl.log_values()) == 8 and all(isinstance(a, float) for a in ctrl.log_values())


def test_hover_heading_and_altitude_setpoints(tables):
    """Heading 0 -> 30 deg and altitude 100 -> 105 m ramps in hover: tracked, no drift (the lateral loop)."""
    v, cor, _ = tables
    ctrl = tc.TiltwingController(v, Schedule(0.0), Schedule([[0.0, 100.0], [2.0, 100.0], [4.0, 105.0]]),
                                 Schedule([[0.0, 0.0], [2.0, 0.0], [12.0, math.radians(30.0)]]), PHYSICS_HZ)
    x = cor["x"][0].copy()
    u = ctrl.reset(0, x)
    for k in range(0, 20 * PHYSICS_HZ, 4):
        v.step(x, u, 1e-3, 4, k * 1e-3)
        u = ctrl.update((k + 4) * 1000, x)
    yaw = math.degrees(math.atan2(2 * (x[6] * x[9] + x[7] * x[8]), 1 - 2 * (x[8] ** 2 + x[9] ** 2)))
    assert yaw == pytest.approx(30.0, abs=0.5)
    assert -x[2] == pytest.approx(105.0, abs=0.1)
    assert math.hypot(x[3], x[4]) < 0.05 and ctrl.i == 0


@pytest.mark.parametrize("rel", [1e-12, -1e-12, 1e-9])
def test_the_corridor_does_not_hinge_on_round_off(tables, rel):
    """A change of one drag area in its last bits (what another machine's round-off does) must not
    move a branch: the same trim at every speed, to the flat power optimum's spread.  A validity
    threshold at the round-off floor, or continuing the wing-borne branch into its fold, chose the
    raised-canard trim at 22 m/s (29.8 deg wing, 591 W instead of 13.9 deg, 327 W) or moved the
    branch end from 22 to 18.6 m/s (23 deg of wing tilt, 26 % of power) on such a change."""
    from vehicle_models.tiltwing import P_CDA
    _, cor, _ = tables
    v = Tiltwing()
    v.params[0][P_CDA] *= 1.0 + rel
    c = tc.trim_corridor(v)
    wing = np.degrees(np.abs(c["x"][:, S.I_ACT0] - cor["x"][:, S.I_ACT0]))
    power = np.abs(c["power"] - cor["power"]) / cor["power"]
    assert wing.max() < 1.5 and power.max() < 0.06, (cor["speed"][wing.argmax()], wing.max(), power.max())
    i22 = int(np.flatnonzero(cor["speed"] == 22.0)[0])
    assert math.degrees(c["x"][i22, S.I_ACT0]) < 20.0          # wing-borne from 22 m/s in both


# --- region 1 across the slipstream strips' stall break (issue 22, step 2; docs/controller.md, cause 3)

def _jacobians(v, x, u, theta):
    """The design model's (A, B) at a trim, by central differences of the vehicle's derivatives."""
    from sitl.control.linear import jacobians
    F, z0, v0 = tc.reduced_model(v, x, u, theta)
    return jacobians(F, z0, v0, *tc._steps())


def _region1_models(v, cor, lo, hi):
    """Design models (A_long, B_long, A_lat, B_lat) of the corridor points in [lo, hi] m/s, by index."""
    out = {}
    for i in np.flatnonzero((cor["speed"] >= lo - 1e-9) & (cor["speed"] <= hi + 1e-9)):
        A, B = _jacobians(v, cor["x"][i], cor["u"][i], cor["theta"][i])
        out[int(i)] = (A[np.ix_(tc.LONG_Z, tc.LONG_Z)], B[np.ix_(tc.LONG_Z, tc.LONG_V2)],
                       A[np.ix_(tc.LAT_Z, tc.LAT_Z)], B[np.ix_(tc.LAT_Z, tc.LAT_V2)])
    return out


def _abscissa(A, B, K):
    return float(np.max(np.linalg.eigvals(A - B @ K).real))


def test_region1_crosses_the_slipstream_stall_break_whatever_theta(tables):
    """The physics the gains are designed for: along region 1 the wing's slipstream strips lose their
    stall margin with speed and cross the break once, at 4.4-4.6 m/s; a level trim at 5 m/s has them
    stalled whatever its pitch (-6..+10 deg: theta turns thrust and freestream together), so no
    corridor keeps them attached there and the gains must hold across the break."""
    v, cor, _ = tables
    sp = cor["speed"]
    r1 = np.flatnonzero((sp > 0) & (sp < tc.SETTINGS["U_raise_m_s"]))
    m = np.array([tc.slipstream_stall_margin(v, cor["x"][i], cor["u"][i]) for i in r1])
    sign_changes = np.flatnonzero(np.diff(np.sign(m)) != 0)
    assert len(sign_changes) == 1
    assert 4.3 <= sp[r1][sign_changes[0]] <= 4.7
    assert math.degrees(m[sp[r1] <= 3.0].min()) > 4.0
    assert math.degrees(m[(sp[r1] >= 6.0) & (sp[r1] <= 12.0)].max()) < -4.0
    tm = tc._TrimModel(v, 100.0)
    i5 = int(np.flatnonzero(sp == 5.0)[0])
    a0 = S.I_ACT0
    y = [cor["x"][i5, a0], cor["x"][i5, a0 + 7], cor["x"][i5, a0 + 9]]
    dc = math.radians(tc.SETTINGS["canard_start_deg"])
    for th in (-6.0, -3.0, 3.0, 6.0, 10.0):
        y = tc._square_solve(tm, 5.0, math.radians(th), dc, y)
        assert tm.cost(5.0, math.radians(th), y[0], dc, y[1], y[2]) < 1e-10
        x, u = tm.set(5.0, math.radians(th), y[0], dc, y[1], y[2])
        assert math.degrees(tc.slipstream_stall_margin(v, x, u)) < -0.5, th


def test_region1_gains_hold_every_model_within_a_gust_of_their_speed(tables):
    """Each region-1 point's lateral gains put every closed-loop pole of each design model within the
    robust window (1 m/s) in the left half plane: a gust that moves the airspeed by 1 m/s moves the
    plant to a neighbour's, across the stall break.  The points' own LQR did not (e.g. the 4.1 m/s
    gains on the 5.1 m/s model: +14/s), which is what the flights in turbulence showed (the yaw ran
    away at 4.6-5.9 m/s).  The longitudinal channel keeps its own LQR (``robust_channels``)."""
    v, cor, g = tables
    sp = cor["speed"]
    assert tc.SETTINGS["robust_channels"] == ["lat"]
    mods = _region1_models(v, cor, 2.5, 8.0)
    Qt = tc._weights([tc.Z_NAMES[i] for i in tc.LAT_Z], tc.SETTINGS["max_lat"], tc.SETTINGS)
    Ql = tc._weights([tc.Z_NAMES[i] for i in tc.LONG_Z], tc.SETTINGS["max_long"], tc.SETTINGS)
    own_worst = -math.inf
    for i in mods:
        if not 3.5 <= sp[i] <= 7.0:
            continue
        nb = [j for j in mods if abs(sp[j] - sp[i]) <= tc.SETTINGS["robust_window_m_s"] + 1e-9]
        for j in nb:
            assert _abscissa(mods[j][2], mods[j][3], g["K_lat"][i]) < -0.1, (sp[i], sp[j])
        Ko = tc._lqr_rows(mods[i][2], mods[i][3], Qt, tc.SETTINGS, [0, 1, 2, 3], tc.LAT_V2)
        own_worst = max(own_worst, max(_abscissa(mods[j][2], mods[j][3], Ko) for j in nb))
        Ko = tc._lqr_rows(mods[i][0], mods[i][1], Ql, tc.SETTINGS, [0, 1, 2, 3, 4], tc.LONG_V2)
        np.testing.assert_allclose(g["K_long"][i], Ko, rtol=1e-9, atol=1e-12)
    assert own_worst > 0.5            # the plain per-point LQR: some neighbour's model unstable
    band = (sp >= 3.6) & (sp <= 6.6)
    assert np.all(g["robust_lat"][band]) and not np.any(g["robust_long"])
    assert np.max(g["worst_lat"][sp < tc.SETTINGS["U_raise_m_s"]]) < -0.1


@pytest.mark.xfail(strict=True, reason="issue 22 step 2, left: at 5.65 m/s (the wing tilt's turn-round, "
                   "81 deg) the trim between the 5.6 and 5.7 m/s points has a lateral plant none of the "
                   "window's models is like: +5/s with either neighbour's gains")
def test_region1_gains_hold_the_trims_between_corridor_points(tables):
    """At the mid-points between corridor points across the break (trimmed anew, not interpolated),
    the lateral closed loop with either neighbour's gains or their mean has every pole in the left
    half plane.  It does at every mid-point from 3.55 to 6.95 m/s but 5.65 (+4.96, +5.04, +5.00/s):
    the 0.1 m/s grid does not resolve the plant there.  (The longitudinal channel, on its own LQR,
    does not either: +0.28/s at 4.45 and 4.85 m/s, +0.85/s at 5.65; docs/controller.md.)"""
    v, cor, g = tables
    sp = cor["speed"]
    tm = tc._TrimModel(v, 100.0)
    dc = math.radians(tc.SETTINGS["canard_start_deg"])
    a0 = S.I_ACT0
    for i in np.flatnonzero((sp >= 3.5) & (sp <= 6.9)):
        U = 0.5 * (sp[i] + sp[i + 1])
        y = tc._square_solve(tm, U, 0.0, dc, [cor["x"][i, a0], cor["x"][i, a0 + 7], cor["x"][i, a0 + 9]])
        assert tm.cost(U, 0.0, y[0], dc, y[1], y[2]) < 1e-10
        x, u = tm.set(U, 0.0, y[0], dc, y[1], y[2])
        A, B = _jacobians(v, x.copy(), u.copy(), 0.0)
        At, Bt = A[np.ix_(tc.LAT_Z, tc.LAT_Z)], B[np.ix_(tc.LAT_Z, tc.LAT_V2)]
        for Kt in (g["K_lat"][i], g["K_lat"][i + 1], 0.5 * (g["K_lat"][i] + g["K_lat"][i + 1])):
            assert _abscissa(At, Bt, Kt) < -0.1, U


def _scheduler(v, cor, i: int, speed_sp: float, t_s: float, perturb) -> tc.TiltwingController:
    """The paper's scheduler alone: the controller fed the trim state of corridor point ``i`` with
    ``perturb(t, x)`` applied at each control step (no physics: the state does not respond)."""
    ctrl = tc.TiltwingController(v, Schedule(speed_sp), Schedule(100.0), Schedule(0.0), PHYSICS_HZ)
    x0 = cor["x"][i].copy()
    ctrl.reset(0, x0)
    assert ctrl.i == i
    for k in range(1, round(t_s / ctrl.dt) + 1):
        x = x0.copy()
        perturb(k * ctrl.dt, x)
        ctrl.update(round(k * ctrl.dt * 1e6), x)
    return ctrl


def test_the_gates_see_through_a_zero_mean_gust_but_hold_on_a_loop_that_has_not_settled(tables):
    """Table 1's eps2 < 0.1 rad/s read from the rates low-passed over GATE_TAU_S (0.5 s): a body
    rate of 0.2 rad/s turning at 2 Hz (|omega| = 0.2 at every instant, zero mean; the filtered
    magnitude 0.2 / sqrt(1 + (4 pi 0.5)^2) = 0.031) lets the index step every eps6 = 0.5 s, as
    in still air; the same 0.2 rad/s held steady (a loop that has not settled) holds it."""
    v, cor, _ = tables
    i = int(np.argmin(np.abs(cor["speed"] - 10.0)))

    def turning(t, x):
        w = 2.0 * math.pi * 2.0 * t
        x[S.RATE] = [0.2 * math.cos(w), 0.2 * math.sin(w), 0.0]

    def steady(t, x):
        x[S.RATE] = [0.2 / math.sqrt(2.0), 0.2 / math.sqrt(2.0), 0.0]

    still = _scheduler(v, cor, i, 30.0, 5.0, lambda t, x: None)
    gust = _scheduler(v, cor, i, 30.0, 5.0, turning)
    held = _scheduler(v, cor, i, 30.0, 5.0, steady)
    assert still.n_switch >= 8                      # 5 s / eps6 0.5 s, less the filter's start
    assert gust.n_switch >= still.n_switch - 1
    assert held.n_switch == 0 and held.i == i


@pytest.mark.parametrize("lag_m_s, rescheduled", [(3.5, False), (7.0, True)])
def test_an_upset_far_from_the_trim_is_rescheduled_to_the_speed_flown(tables, lag_m_s, rescheduled):
    """RESCHEDULE_M_S (6 m/s): flying 7 m/s slower through the air than the index's 10 m/s trim
    (a gust-made upset), the index goes to the trim nearest the speed flown (low-passed as the
    gates are) once eps6 > 0.5 s; the 3.5 m/s that the calm transitions lag their index by leaves
    it alone."""
    v, cor, _ = tables
    i = int(np.argmin(np.abs(cor["speed"] - 10.0)))
    u_trim = float(cor["speed"][i])

    def slow(t, x):
        x[S.VEL] = x[S.VEL] * (u_trim - lag_m_s) / u_trim

    ctrl = _scheduler(v, cor, i, u_trim, 1.0 if rescheduled else 3.0, slow)
    if rescheduled:
        # the step from the trim's speed reaches the gate's low-pass (0.5 s) after ~0.8 s, at 3.9 m/s
        assert ctrl.stats()["reschedules"] == 1
        assert abs(float(cor["speed"][ctrl.i]) - (u_trim - lag_m_s)) <= 1.0
    else:
        assert ctrl.stats()["reschedules"] == 0 and ctrl.i == i
