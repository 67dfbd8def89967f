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
