"""Tilt-wing multi-body model: checks against the paper's tables and against independent mechanics.

The reference quantities here (mass properties, body kinematics, momenta, rigid-body and gyroscopic
closed forms) are built from the paper's Tables 4-5 and eq. (7) in this file, not from the vehicle's
arrays.  Conventions (stated in tiltwing.toml): Table 4 is x aft / y right / z down from the nose, so
FRD about the main-body CG is (0.448 - x, y, z - 0.0163); Table 5 products of inertia are int(xy dm).
"""
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from vehicle_models import Environment
from vehicle_models import state as S
from vehicle_models.frames import euler_to_quat, quat_to_dcm, quat_to_euler
from vehicle_models.propeller import load_apc_table, prop_thrust_torque
from vehicle_models.tiltwing import DEFAULT_FILE, Tiltwing

G = 9.80665
# paper Table 4: name, m, x, y, z (from the nose, tilt 0) and Table 5: Ixx Iyy Izz Ixy Ixz Iyz
TABLE4 = [
    ("B", 4.24, 0.448, 0.0, 0.0163), ("RW", 0.507, 0.719, 0.211, 0.0), ("LW", 0.507, 0.719, -0.211, 0.0),
    ("RC", 0.185, 0.361, 0.146, 0.0), ("LC", 0.185, 0.361, -0.146, 0.0),
    ("R1", 0.203, 0.577, 0.278, 0.0), ("R2", 0.203, 0.577, -0.278, 0.0),
    ("R3", 0.203, 0.172, 0.280, -0.098), ("R4", 0.203, 0.172, -0.280, -0.098)]
ROT5 = (4.71e-5, 4.71e-5, 3.43e-5, 0, 0, 0)
TABLE5 = {"B": (0.022, 0.3964, 0.3946, 0, -0.0162, 0), "RW": (0.0034, 6.25e-4, 0.0040, 1.22e-4, 0, 0),
          "LW": (0.0034, 6.25e-4, 0.0040, -1.22e-4, 0, 0), "RC": (3.93e-4, 2.46e-4, 6.30e-4, -4.76e-5, 0, 0),
          "LC": (3.93e-4, 2.46e-4, 6.30e-4, 4.76e-5, 0, 0), "R1": ROT5, "R2": ROT5, "R3": ROT5, "R4": ROT5}
PW_NOSE, PC_NOSE = (0.691, 0.0, 0.0), (0.335, 0.0, 0.0)
WING, CANARD = {"RW", "LW", "R1", "R2"}, {"RC", "LC"}
K_TILT, TAU_TILT, K_MOTOR, I_SPIN = 1.5708, 0.520, 1451.0, 4.71e-5      # Tables 7-8, Table 5 rotor Ixx
SPIN = {"R1": -1.0, "R2": 1.0, "R3": 1.0, "R4": -1.0}                  # tiltwing.toml (quad-X pattern)
I_W, I_C, I_M1 = S.I_ACT0, S.I_ACT0 + 1, S.I_ACT0 + 7                                         # state indices
I_RW = S.I_ACT0 + 11                                          # wing, canard tilt rates after the 11 actuators


def frd(p):
    return np.array([0.448 - p[0], p[1], p[2] - 0.0163])


def ry(d):   # paper eq. (7)
    c, s = math.cos(d), math.sin(d)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def tensor(c):
    ixx, iyy, izz, ixy, ixz, iyz = c
    return np.array([[ixx, -ixy, -ixz], [-ixy, iyy, -iyz], [-ixz, -iyz, izz]])


def bodies(dw, dc, dw_dot=0.0, dc_dot=0.0):
    """Per body: m, r_B, rdot_B, R_B<-part, relative angular velocity (B)."""
    out = []
    for name, m, *pos in TABLE4:
        r0 = frd(pos)
        if name in WING or name in CANARD:
            piv = frd(PW_NOSE if name in WING else PC_NOSE)
            d, dd = (dw, dw_dot) if name in WING else (dc, dc_dot)
            rho = ry(d) @ (r0 - piv)
            wrel = np.array([0.0, dd, 0.0])
            out.append((name, m, piv + rho, np.cross(wrel, rho), ry(d), wrel))
        elif name in ("R3", "R4"):
            out.append((name, m, r0, np.zeros(3), ry(math.pi / 2), np.zeros(3)))
        else:
            out.append((name, m, r0, np.zeros(3), np.eye(3), np.zeros(3)))
    return out


def spin_axis(name, dw):
    return ry(dw if name in ("R1", "R2") else math.pi / 2) @ np.array([1.0, 0, 0])


def composite(dw, dc):
    bs = bodies(dw, dc)
    M = sum(b[1] for b in bs)
    c = sum(b[1] * b[2] for b in bs) / M
    J = np.zeros((3, 3))
    for name, m, r, _, R, _ in bs:
        d = r - c
        J += R @ tensor(TABLE5[name]) @ R.T + m * (d @ d * np.eye(3) - np.outer(d, d))
    return M, c, J


def momentum_N(x):
    """Total linear momentum and angular momentum about the NED origin, NED, from the state alone."""
    dw, dc = x[I_W], x[I_C]
    dwd, dcd = x[I_RW], x[I_RW + 1]                  # the tilt servos' rates are states
    Rnb = quat_to_dcm(x[6:10])
    w = x[10:13]
    P = np.zeros(3)
    H = np.zeros(3)
    for name, m, r, rdot, R, wrel in bodies(dw, dc, dwd, dcd):
        v = x[3:6] + Rnb @ (np.cross(w, r) + rdot)
        p = x[0:3] + Rnb @ r
        P += m * v
        Hb = R @ tensor(TABLE5[name]) @ R.T @ (w + wrel)
        if name in SPIN:
            Hb = Hb + I_SPIN * SPIN[name] * x[I_M1 + int(name[1]) - 1] * spin_axis(name, dw)
        H += m * np.cross(p, v) + Rnb @ Hb
    return P, H


U_MOM = [0.2, -0.5]    # commands of the momentum test (canard -0.5 saturates at -10 deg)


@pytest.fixture(scope="module")
def tw():
    return Tiltwing()


def test_mass_and_cg_match_table4(tw):
    M, c0, _ = composite(0.0, 0.0)
    assert tw.mass_kg == pytest.approx(6.44, abs=0.005)       # paper: 6.44 kg (Table 4 sums to 6.436)
    assert M == pytest.approx(tw.mass_kg, abs=1e-12)
    # the CG at tilt 0 from Table 4 directly, nose-referenced: 0.4764 m aft of the nose
    xs = sum(m * x for _, m, x, _, _ in TABLE4) / M
    assert 0.448 - xs == pytest.approx(c0[0], abs=1e-12)
    x = tw.initial_state()
    for dw, dc in ((0.0, 0.0), (math.pi / 2, math.pi / 2), (0.7, -0.1)):
        x[I_W], x[I_C] = dw, dc
        np.testing.assert_allclose(tw.composite_cg_B(x), composite(dw, dc)[1], atol=1e-12)
    # OUT_CG_N: composite CG in NED for a rotated, displaced vehicle
    x = tw.initial_state(position_N=(3.0, -2.0, -40.0), q_NB=euler_to_quat(0.3, -0.4, 1.2))
    x[I_W], x[I_C] = 1.2, 0.4
    cg = tw.outputs(0.0, x, tw.command_vector({}))[S.OUT_CG_N:S.OUT_CG_N + 3]
    np.testing.assert_allclose(cg, x[0:3] + quat_to_dcm(x[6:10]) @ composite(1.2, 0.4)[1], atol=1e-12)


def test_frozen_tilts_equal_rigid_body(tw):
    tw.set_environment(Environment(air_density_kg_m3=0.0, gravity_m_s2=G))
    try:
        dw, dc = 0.6, 0.3
        om = np.array([900.0, 700.0, 1100.0, 500.0])
        u = tw.command_vector({"wing_tilt": dw / K_TILT, "canard_tilt": dc / K_TILT,
                               **{f"motor_{j + 1}": om[j] / K_MOTOR for j in range(4)}})
        x = tw.initial_state(position_N=(0, 0, -100.0), q_NB=euler_to_quat(0.2, 0.5, -0.7),
                             velocity_N=(4.0, -1.0, 0.5), rates_B=(0.4, -0.7, 0.9))
        x[S.I_ACT0:] = tw.steady_actuator_states(u)
        dx = tw.derivatives(0.0, x, u)
        assert abs(dx[I_W]) < 1e-12 and abs(dx[I_C]) < 1e-12
        _, c, J = composite(x[I_W], x[I_C])
        h = sum(I_SPIN * SPIN[n] * x[I_M1 + j] * spin_axis(n, x[I_W]) for j, n in enumerate(("R1", "R2", "R3", "R4")))
        w = x[10:13]
        wdot = np.linalg.solve(J, -np.cross(w, J @ w + h))      # rigid body (gyrostat), no external moment
        Rnb = quat_to_dcm(x[6:10])
        g_B = Rnb.T @ np.array([0, 0, G])
        a_O = g_B - np.cross(wdot, c) - np.cross(w, np.cross(w, c))   # O = CG - c
        np.testing.assert_allclose(dx[10:13], wdot, atol=1e-9)
        np.testing.assert_allclose(Rnb.T @ dx[3:6], a_O, atol=1e-9)
        assert np.abs(wdot).max() > 0.1       # the check is not trivially zero
    finally:
        tw.set_environment(Environment())


def test_tilting_conserves_momentum_and_stops(tw):
    tw.set_environment(Environment(air_density_kg_m3=0.0, gravity_m_s2=0.0))
    try:
        u = tw.command_vector({"wing_tilt": U_MOM[0], "canard_tilt": U_MOM[1]})
        # moving system: momenta constant while wing and canard swing from hover towards cruise
        x = tw.initial_state(position_N=(1.0, 2.0, -100.0), q_NB=euler_to_quat(0.1, 0.2, 0.3),
                             velocity_N=(1.0, 0.5, -0.2), rates_B=(0.2, -0.1, 0.3))
        x[I_W], x[I_C] = math.pi / 2, math.pi / 2
        P0, H0 = momentum_N(x)
        for _ in range(5):
            tw.step(x, u, 1e-3, 300)
            P, H = momentum_N(x)
            np.testing.assert_allclose(P, P0, atol=1e-9)
            np.testing.assert_allclose(H, H0, atol=1e-9)
        assert abs(x[I_W] - math.pi / 2) > 0.5          # the wing really moved
    finally:
        tw.set_environment(Environment())


@pytest.mark.parametrize("u_wing, u_canard", [(1.0, 1.0), (0.2, -0.5)])
def test_a_tilt_step_from_rest_keeps_the_cg_and_ends_at_rest(tw, u_wing, u_canard):
    """Nothing external acts (vacuum, no gravity, motors off): whatever the wing and canard do, the
    composite CG stays where it was and the vehicle is at rest again once they stop.  A tilt rate
    that jumps with the command (first-order servo) fails this: the step creates momentum."""
    tw.set_environment(Environment(air_density_kg_m3=0.0, gravity_m_s2=0.0))
    try:
        u = tw.command_vector({"wing_tilt": u_wing, "canard_tilt": u_canard})
        x = tw.initial_state(position_N=(0.0, 0.0, -100.0))
        cg0 = tw.outputs(0.0, x, u)[S.OUT_CG_N:S.OUT_CG_N + 3]
        cg_dev = 0.0
        for _ in range(100):                                 # 10 s, 19 servo time constants
            tw.step(x, u, 1e-3, 100)
            cg_dev = max(cg_dev, float(np.linalg.norm(tw.outputs(0.0, x, u)[S.OUT_CG_N:S.OUT_CG_N + 3] - cg0)))
        assert abs(x[I_W] - tw.steady_actuator_states(u)[0]) < 1e-4     # the tilts did move and settle
        assert cg_dev < 0.5e-3
        assert np.abs(x[S.RATE]).max() < 1e-6 and np.abs(x[I_RW:I_RW + 2]).max() < 1e-6
        # the main body counter-rotated while the parts swung, and it stays where that left it
        pitch_end = quat_to_euler(x[S.QUAT])[1]
        tw.step(x, u, 1e-3, 1000)
        assert abs(quat_to_euler(x[S.QUAT])[1] - pitch_end) < 1e-6
        assert abs(pitch_end) > 1e-3
    finally:
        tw.set_environment(Environment())


def test_tilting_spinning_rotor_gives_gyroscopic_moment(tw):
    tw.set_environment(Environment(air_density_kg_m3=0.0, gravity_m_s2=0.0))
    try:
        dw, omega = 1.0, 1000.0
        x = tw.initial_state(position_N=(0, 0, -100.0))
        x[I_W], x[I_C] = dw, 0.0
        u_spin = tw.command_vector({"wing_tilt": 0.0, "motor_1": omega / K_MOTOR})
        x[I_M1] = omega
        dw_dot = (0.0 - dw) / TAU_TILT                    # the servo at the rate it is heading for
        x[I_RW] = dw_dot
        x_still = x.copy()
        x_still[I_M1] = 0.0
        d_spin = tw.derivatives(0.0, x, u_spin)
        d_still = tw.derivatives(0.0, x_still, tw.command_vector({"wing_tilt": 0.0}))
        assert abs(d_spin[I_M1]) < 1e-9                   # constant rotor speed
        assert d_spin[I_W] == dw_dot and abs(d_spin[I_RW]) < 1e-12
        # gyroscopic couple on the airframe: -d/dt(h) = -(dw_dot e_y) x (I_r lambda Omega a)
        a = spin_axis("R1", dw)
        moment = -np.cross([0.0, dw_dot, 0.0], I_SPIN * SPIN["R1"] * omega * a)
        assert np.linalg.norm(moment) == pytest.approx(I_SPIN * omega * abs(dw_dot), rel=1e-12)
        _, _, J = composite(dw, 0.0)
        np.testing.assert_allclose(J @ (d_spin[10:13] - d_still[10:13]), moment, rtol=1e-9, atol=1e-12)
    finally:
        tw.set_environment(Environment())


def _trim_thrusts(dw):
    """Hover: thrusts per rotor (wing pair, front pair) with sum = weight and zero pitch moment about the CG."""
    M, c, _ = composite(dw, dw)
    bs = {b[0]: b for b in bodies(dw, dw)}
    xw, xf = bs["R1"][2][0], bs["R3"][2][0]
    aw, af = spin_axis("R1", dw), spin_axis("R3", dw)
    # rows: weight balance (down component), pitch moment about the composite CG of thrust T a at the hubs
    A = np.array([[-2.0 * aw[2], -2.0 * af[2]],
                  [2.0 * np.cross(bs["R1"][2] - c, aw)[1], 2.0 * np.cross(bs["R3"][2] - c, af)[1]]])
    return np.linalg.solve(A, [M * G, 0.0]), c, xw, xf


def test_hover_trim_balances_weight_and_pitch(tw, tmp_path):
    text = Path(DEFAULT_FILE).read_text()
    key = 'slipstream_factor_nd = { value = 0.85'
    assert key in text
    f = tmp_path / "tiltwing_noslip.toml"
    f.write_text(text.replace(key, 'slipstream_factor_nd = { value = 0.0'))
    v = Tiltwing(f)
    rho = 1.225
    v.set_environment(Environment(air_density_kg_m3=rho))
    dh = K_TILT                                          # U = 1: 1.5708 rad (90.0002 deg)
    (t_w, t_f), c, xw, xf = _trim_thrusts(dh)
    table = load_apc_table()
    om = [brentq(lambda o, t=t: prop_thrust_torque(o, 0.0, rho, 0.3048, table)[0] - t, 100.0, 1451.0)
          for t in (t_w, t_w, t_f, t_f)]
    u = v.command_vector({"wing_tilt": 1.0, "canard_tilt": 1.0,
                          **{f"motor_{j + 1}": om[j] / K_MOTOR for j in range(4)}})
    x = v.initial_state(position_N=(0, 0, -50.0))
    x[S.I_ACT0:] = v.steady_actuator_states(u)
    dx = v.derivatives(0.0, x, u)
    assert np.abs(dx[3:6]).max() < 1e-4                 # a_x: thrust 2e-4 deg off vertical (U = 1)
    assert np.abs(dx[5]) < 1e-9 and np.abs(dx[10:13]).max() < 1e-9
    # unequal thrusts: the paper's "CG midway, four equal thrusts" does not hold with its Table 4
    mid = 0.5 * (xw + xf)
    print(f"\nhover: CG x_FRD {c[0]:+.4f} m, rotor midpoint {mid:+.4f} m (CG {mid - c[0]:.4f} m aft);"
          f" T_wing {t_w:.3f} N, T_front {t_f:.3f} N each; rpm {om[0] * 30 / math.pi:.0f} / {om[2] * 30 / math.pi:.0f}")
    assert c[0] < mid - 0.03 and t_w > 1.2 * t_f


def test_hover_trim_with_slipstream_download(tw):
    """Full model (wing in its rotors' wash): the download of the edge-on wing is small, thrust >= weight."""
    from scipy.optimize import fsolve
    tw.set_environment(Environment(air_density_kg_m3=1.225))
    try:
        def res(z):
            u = tw.command_vector({"wing_tilt": 1.0, "canard_tilt": 1.0, "motor_1": z[0], "motor_2": z[0],
                                   "motor_3": z[1], "motor_4": z[1]})
            x = tw.initial_state(position_N=(0, 0, -50.0))
            x[S.I_ACT0:] = tw.steady_actuator_states(u)
            d = tw.derivatives(0.0, x, u)
            return [d[5], d[11]]
        z = fsolve(res, [0.6, 0.5], xtol=1e-12)
        assert np.abs(res(z)).max() < 1e-9
        table = load_apc_table()
        t = [prop_thrust_torque(K_MOTOR * zi, 0.0, 1.225, 0.3048, table)[0] for zi in z]
        w = composite(K_TILT, K_TILT)[0] * G
        print(f"\nhover trim, full model: T_wing {t[0]:.3f} N, T_front {t[1]:.3f} N; "
              f"sum {2 * sum(t):.3f} N vs weight {w:.3f} N")
        assert w < 2 * sum(t) < 1.01 * w
    finally:
        tw.set_environment(Environment())


def test_free_fall(tw):
    tw.set_environment(Environment(air_density_kg_m3=0.0))
    try:
        u = tw.command_vector({"wing_tilt": 1.0, "canard_tilt": 1.0})
        x = tw.initial_state(position_N=(0, 0, -200.0), q_NB=euler_to_quat(0.1, 0.2, 0.3))
        x[S.I_ACT0:] = tw.steady_actuator_states(u)
        q0 = x[6:10].copy()
        tw.step(x, u, 1e-3, 2000)
        assert x[2] == pytest.approx(-200.0 + 0.5 * G * 4.0, abs=1e-9)
        assert x[5] == pytest.approx(2.0 * G, abs=1e-9)
        assert np.abs(x[10:13]).max() < 1e-12 and np.abs(x[6:10] - q0).max() < 1e-12
    finally:
        tw.set_environment(Environment())


def test_deterministic(tw):
    u = tw.command_vector({"wing_tilt": 0.3, "canard_tilt": 0.2, "elevator": 0.3, "aileron_left": 0.5,
                           "rudder": -0.4, "motor_1": 0.8, "motor_2": 0.7, "motor_3": 0.6, "motor_4": 0.65})
    runs = []
    for _ in range(2):
        x = tw.initial_state(position_N=(0, 0, -30.0), velocity_N=(12.0, 1.0, 0.0), rates_B=(0.1, 0.2, -0.1))
        x[I_W], x[I_C] = 1.2, 0.9
        tw.step(x, u, 1e-3, 3000)
        assert np.all(np.isfinite(x))
        runs.append(x.tobytes())
    assert runs[0] == runs[1]


def _aero(tw, V=20.0, alpha_deg=0.0, beta_deg=0.0, rates=(0.0, 0.0, 0.0), **cmds):
    """Body force/moment about O (gravity off, cruise tilts 0) from the angular and linear accelerations."""
    tw.set_environment(Environment(air_density_kg_m3=1.225, gravity_m_s2=0.0))
    a, b = math.radians(alpha_deg), math.radians(beta_deg)
    v = V * np.array([math.cos(a) * math.cos(b), math.sin(b), math.sin(a) * math.cos(b)])
    u = tw.command_vector(cmds)
    x = tw.initial_state(position_N=(0, 0, -100.0), velocity_N=tuple(v), rates_B=rates)
    x[S.I_ACT0:] = tw.steady_actuator_states(u)
    dx = tw.derivatives(0.0, x, u)
    tw.set_environment(Environment())
    M, c, J = composite(0.0, 0.0)
    w = np.array(rates)
    wdot = dx[10:13]
    a_O = dx[3:6]                                   # q = identity: body = NED
    a_cg = a_O + np.cross(wdot, c) + np.cross(w, np.cross(w, c))
    F = M * a_cg
    T_cg = J @ wdot + np.cross(w, J @ w)             # rotors stopped: no spin momentum
    return F, T_cg + np.cross(c, F)                  # moment about O


def test_aero_signs_stability_and_damping(tw):
    F0, M0 = _aero(tw)
    Fa, Ma = _aero(tw, alpha_deg=3.0)
    assert Fa[2] < F0[2] - 5.0                        # lift grows with alpha (Fz more negative)
    assert Ma[1] < M0[1]                              # statically stable in pitch (canard configuration)
    Fb, Mb = _aero(tw, beta_deg=5.0)
    assert Fb[1] < 0 and Mb[2] > 0                    # side force against beta, weathercock stability
    for i in range(3):
        r = [0.0, 0.0, 0.0]
        r[i] = 0.5
        assert _aero(tw, rates=tuple(r))[1][i] < M0[i]   # roll, pitch, yaw damping
    assert _aero(tw, aileron_left=0.5)[1][0] > 0 > _aero(tw, aileron_right=0.5)[1][0]
    assert _aero(tw, elevator=0.5)[1][1] > M0[1]      # canard trailing edge down: nose up
    assert _aero(tw, flap=0.5)[0][2] < F0[2]          # flap down: more lift
    assert _aero(tw, rudder=0.5)[1][2] < 0            # trailing edge left: nose left


def test_energy_eq40(tw):
    tw.set_environment(Environment(air_density_kg_m3=1.225))
    try:
        om = np.array([1000.0, 900.0, 800.0, 700.0])
        u = tw.command_vector({f"motor_{j + 1}": om[j] / K_MOTOR for j in range(4)})
        x = tw.initial_state(position_N=(0, 0, -100.0))
        x[S.I_ACT0:] = tw.steady_actuator_states(u)
        table = load_apc_table()
        P = sum(prop_thrust_torque(o, 0.0, 1.225, 0.3048, table)[2] for o in om)
        dx = tw.derivatives(0.0, x, u)
        assert dx[S.I_ENERGY] == pytest.approx(P, rel=1e-12)               # eq. (40)'s integrand, J/s
        v = tw.outputs(0.0, x, u)[S.OUT_BATT_V]
        assert dx[S.I_CHARGE] == pytest.approx(P / (3.6 * v), rel=1e-12)   # mAh/s at the pack's voltage
        assert tw.capacity_mAh == 10400.0
    finally:
        tw.set_environment(Environment())


def test_imu_specific_force_at_rest_and_while_tilting(tw):
    """The accelerometer sits on the main body: at rest on the ground it reads -g along z (level);
    in free fall it reads 0; with gravity and air off, tilting the wing moves the main body
    (the composite CG stays put), and the reading is that body's acceleration, not zero."""
    tw.set_environment(Environment())
    u = tw.command_vector({"wing_tilt": 1.0, "canard_tilt": 1.0})
    x = tw.initial_state(q_NB=(1.0, 0.0, 0.0, 0.0), actuator_states=tw.steady_actuator_states(u), on_ground=True)
    dx = tw.derivatives(0.0, x, u)
    assert np.abs(dx[S.VEL]).max() < 1e-6 and np.abs(dx[S.RATE]).max() < 1e-6    # settled
    R = quat_to_dcm(x[S.QUAT])
    assert R[2, 2] > math.cos(math.radians(0.5))            # (the feet settle it almost level)
    np.testing.assert_allclose(tw.outputs(0.0, x, u)[S.OUT_SF_B:S.OUT_SF_B + 3], R.T @ [0.0, 0.0, -G], atol=1e-6)
    tw.set_environment(Environment(air_density_kg_m3=0.0))
    x = tw.initial_state(position_N=(0.0, 0.0, -500.0), actuator_states=tw.steady_actuator_states(u))
    np.testing.assert_allclose(tw.outputs(0.0, x, u)[S.OUT_SF_B:S.OUT_SF_B + 3], 0.0, atol=1e-9)
    tw.set_environment(Environment(air_density_kg_m3=0.0, gravity_m_s2=0.0))
    u0 = tw.command_vector({"wing_tilt": 0.0, "canard_tilt": 1.0})     # wing moving down from 90 deg
    sf = tw.outputs(0.0, x, u0)[S.OUT_SF_B:S.OUT_SF_B + 3]
    dx = tw.derivatives(0.0, x, u0)
    a_B = quat_to_dcm(x[S.QUAT]).T @ dx[S.VEL]
    assert np.linalg.norm(sf) > 1e-3
    np.testing.assert_allclose(sf, a_B, atol=1e-12)
    tw.set_environment(Environment())
