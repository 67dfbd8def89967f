"""Rotation conventions of vehicle_models.frames against independent forms.

Independent references (none of them shares code with frames.py):

* scipy.spatial.transform.Rotation (quaternion scalar LAST, [x, y, z, w]);
* Stengel's 6-DOF slides (shared/seeds/rigid_body_6dof_equations_slides.md): the Euler ZYX
  matrix H_I^B = H_2^B(phi) H_1^2(theta) H_I^1(psi) from three elementary rotations, its
  closed form, the quaternion form of H_I^B (scalar last, q4) and Euler's (Rodrigues') formula
  H_I^B = cos(O) I + (1 - cos O) a a^T - sin(O) [a]x; R_NB = (H_I^B)^T;
* the DCM kinematics dR_NB/dt = R_NB [w_B]x for the quaternion derivative.

The tailsitter seed (shared/seeds/tailsitter_hover_equations_of_motion.md) eq. (3) has element
(1,3) of T_E->B wrong (2(q1q3 + q0q2) must be 2(q1q3 - q0q2)) and so the x-component of its
gravity term in eqs. (4)/(5): demonstrated below.
"""
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vehicle_models import frames

N_RANDOM = 2000
SEED = 20240611


def _rng(k=0):
    return np.random.default_rng(SEED + k)


def random_quats(n=N_RANDOM, k=0):
    q = _rng(k).normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1)[:, None]
    return q


def random_eulers(n=N_RANDOM, k=1):
    """(roll, pitch, yaw) rad; pitch strictly inside (-90, 90) deg."""
    g = _rng(k)
    return np.column_stack((g.uniform(-math.pi, math.pi, n),
                            g.uniform(-0.5 * math.pi + 1e-3, 0.5 * math.pi - 1e-3, n),
                            g.uniform(-math.pi, math.pi, n)))


# attitudes at the Euler singularity, the tailsitter's hover: pitch exactly +-90 deg
ANGLES = [-math.pi, -2.5, -math.pi / 2, -0.3, 0.0, 0.7, math.pi / 2, 2.9, math.pi]
SINGULAR = [(r, s * 0.5 * math.pi, y) for s in (1.0, -1.0) for r in ANGLES for y in ANGLES]


# --- independent forms ---------------------------------------------------------------------
def H1_psi(psi):
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def H12_theta(th):
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def H2B_phi(ph):
    c, s = math.cos(ph), math.sin(ph)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def H_IB_euler(roll, pitch, yaw):
    """Stengel slide 46: H_I^B = H_2^B(phi) H_1^2(theta) H_I^1(psi) (NED -> body)."""
    return H2B_phi(roll) @ H12_theta(pitch) @ H1_psi(yaw)


def H_IB_closed(roll, pitch, yaw):
    """Stengel slide 46, the closed-form table."""
    cf, sf = math.cos(roll), math.sin(roll)
    ct, st = math.cos(pitch), math.sin(pitch)
    cp, sp = math.cos(yaw), math.sin(yaw)
    return np.array([
        [ct * cp, ct * sp, -st],
        [-cf * sp + sf * st * cp, cf * cp + sf * st * sp, sf * ct],
        [sf * sp + cf * st * cp, -sf * cp + cf * st * sp, cf * ct],
    ])


def H_IB_quat_stengel(q):
    """Stengel slide 56, quaternion scalar LAST: (q1, q2, q3) = vector part, q4 = scalar."""
    q4, q1, q2, q3 = q
    return np.array([
        [q1 * q1 - q2 * q2 - q3 * q3 + q4 * q4, 2 * (q1 * q2 + q3 * q4), 2 * (q1 * q3 - q2 * q4)],
        [2 * (q1 * q2 - q3 * q4), -q1 * q1 + q2 * q2 - q3 * q3 + q4 * q4, 2 * (q2 * q3 + q1 * q4)],
        [2 * (q1 * q3 + q2 * q4), 2 * (q2 * q3 - q1 * q4), -q1 * q1 - q2 * q2 + q3 * q3 + q4 * q4],
    ])


def skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def axis_angle(q):
    """Rotation angle and unit axis of q (computed with atan2, not from the DCM)."""
    v = np.asarray(q[1:], dtype=float)
    s = np.linalg.norm(v)
    return 2.0 * math.atan2(s, q[0]), v / s


def H_IB_rodrigues(angle, a):
    """Stengel slide 54 (Euler's formula): H_I^B = cos O I + (1 - cos O) a a^T - sin O [a]x."""
    return math.cos(angle) * np.eye(3) + (1.0 - math.cos(angle)) * np.outer(a, a) - math.sin(angle) * skew(a)


def scipy_R(q):
    return Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()   # scalar last!


def seed_T_EB(q):
    """The tailsitter seed's eq. (3), literally (q0 scalar)."""
    q0, q1, q2, q3 = q
    return np.array([
        [q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3, 2 * (q1 * q2 + q0 * q3), 2 * (q1 * q3 + q0 * q2)],
        [2 * (q1 * q2 - q0 * q3), q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3, 2 * (q2 * q3 + q0 * q1)],
        [2 * (q1 * q3 + q0 * q2), 2 * (q2 * q3 - q0 * q1), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3],
    ])


def corrected_T_EB(q):
    """Eq. (3) with element (1,3) corrected to 2(q1q3 - q0q2)."""
    T = seed_T_EB(q)
    q0, q1, q2, q3 = q
    T[0, 2] = 2 * (q1 * q3 - q0 * q2)
    return T


def seed_gravity_B(q, g):
    """The seed's eq. (4)/(5) gravity term g [2(q1q3 + q0q2), 2(q2q3 + q0q1), q0^2-q1^2-q2^2+q3^2]."""
    q0, q1, q2, q3 = q
    return g * np.array([2 * (q1 * q3 + q0 * q2), 2 * (q2 * q3 + q0 * q1), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3])


def dcm(q):
    return frames.quat_to_dcm(np.ascontiguousarray(q, dtype=float))


def same_rotation_quat(q1, q2):
    return min(np.max(np.abs(q1 - q2)), np.max(np.abs(q1 + q2)))


# --- rotation matrix -----------------------------------------------------------------------
def test_dcm_against_scipy_rodrigues_stengel_random():
    worst = dict(scipy=0.0, rodrigues=0.0, stengel_q=0.0, orth=0.0, b2n=0.0, n2b=0.0)
    vecs = _rng(7).normal(size=(N_RANDOM, 3))
    for q, v in zip(random_quats(), vecs):
        R = dcm(q)
        worst["scipy"] = max(worst["scipy"], np.max(np.abs(R - scipy_R(q))))
        ang, a = axis_angle(q)
        worst["rodrigues"] = max(worst["rodrigues"], np.max(np.abs(R - H_IB_rodrigues(ang, a).T)))
        worst["stengel_q"] = max(worst["stengel_q"], np.max(np.abs(R - H_IB_quat_stengel(q).T)))
        worst["orth"] = max(worst["orth"], np.max(np.abs(R @ R.T - np.eye(3))), abs(np.linalg.det(R) - 1.0))
        worst["b2n"] = max(worst["b2n"], np.max(np.abs(np.array(frames.rot_b2n(*q, *v)) - R @ v)))
        worst["n2b"] = max(worst["n2b"], np.max(np.abs(np.array(frames.rot_n2b(*q, *v)) - R.T @ v)))
    assert max(worst.values()) < 1e-13, worst


def test_dcm_against_stengel_euler_random():
    worst_el, worst_closed, worst_scipy = 0.0, 0.0, 0.0
    for roll, pitch, yaw in random_eulers():
        q = frames.euler_to_quat(roll, pitch, yaw)
        assert abs(np.linalg.norm(q) - 1.0) < 1e-15
        R = dcm(q)
        worst_el = max(worst_el, np.max(np.abs(R - H_IB_euler(roll, pitch, yaw).T)))
        worst_closed = max(worst_closed, np.max(np.abs(R - H_IB_closed(roll, pitch, yaw).T)))
        ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()   # intrinsic z-y'-x''
        worst_scipy = max(worst_scipy, same_rotation_quat(q, np.array([ref[3], *ref[:3]])))
    assert worst_el < 1e-14 and worst_closed < 1e-14 and worst_scipy < 1e-14, (worst_el, worst_closed, worst_scipy)


@pytest.mark.parametrize("roll,pitch,yaw", SINGULAR)
def test_dcm_at_pitch_90(roll, pitch, yaw):
    q = frames.euler_to_quat(roll, pitch, yaw)
    R = dcm(q)
    np.testing.assert_allclose(R, H_IB_euler(roll, pitch, yaw).T, rtol=0, atol=1e-15)
    np.testing.assert_allclose(R, scipy_R(q), rtol=0, atol=1e-15)
    ang, a = axis_angle(q)
    np.testing.assert_allclose(R, H_IB_rodrigues(ang, a).T, rtol=0, atol=1e-14)
    v = np.array([0.3, -1.7, 2.2])
    np.testing.assert_allclose(frames.rot_b2n(*q, *v), R @ v, rtol=0, atol=1e-14)
    np.testing.assert_allclose(frames.rot_n2b(*q, *v), R.T @ v, rtol=0, atol=1e-14)
    # nose (body x) straight up for +90, straight down for -90; gravity along -x_B / +x_B
    np.testing.assert_allclose(R[:, 0], [0.0, 0.0, -math.copysign(1.0, pitch)], atol=1e-15)
    np.testing.assert_allclose(frames.rot_n2b(*q, 0.0, 0.0, 9.80665),
                               [-math.copysign(9.80665, pitch), 0.0, 0.0], atol=1e-14)


# --- Euler angles --------------------------------------------------------------------------
def test_euler_round_trip_away_from_90():
    worst = 0.0
    for e in random_eulers(k=3):
        q = frames.euler_to_quat(*e)
        back = np.array(frames.quat_to_euler(q))
        d = np.abs(back - e)
        d[[0, 2]] = np.minimum(d[[0, 2]], 2 * math.pi - d[[0, 2]])   # +-pi wrap of roll, yaw
        worst = max(worst, float(np.max(d)))
    # pitch within 1e-3 rad of +-90: asin and atan2 lose ~ eps/cos(pitch) there
    assert worst < 1e-11, worst


@pytest.mark.parametrize("roll,pitch,yaw", SINGULAR)
def test_quat_to_euler_at_pitch_90(roll, pitch, yaw):
    q = frames.euler_to_quat(roll, pitch, yaw)
    r2, p2, y2 = frames.quat_to_euler(q)
    assert p2 == pitch                       # exactly +-pi/2
    assert math.isfinite(r2) and math.isfinite(y2)
    assert -math.pi <= y2 <= math.pi
    q2 = frames.euler_to_quat(r2, p2, y2)
    np.testing.assert_allclose(dcm(q2), dcm(q), rtol=0, atol=1e-14)


def test_quat_to_euler_near_90_reconstructs_rotation():
    """Just off +-90 deg the returned angles still reconstruct the rotation (to ~1e-6 rad: the
    gimbal-lock branch is taken for |sin(pitch)| > 1 - 1e-12, i.e. within 1.4e-6 rad of 90)."""
    worst = 0.0
    g = _rng(11)
    for k in range(500):
        off = 10.0 ** g.uniform(-9, -2)
        pitch = math.copysign(0.5 * math.pi - off, g.uniform(-1, 1))
        q = frames.euler_to_quat(g.uniform(-math.pi, math.pi), pitch, g.uniform(-math.pi, math.pi))
        R2 = dcm(frames.euler_to_quat(*frames.quat_to_euler(q)))
        worst = max(worst, float(np.max(np.abs(R2 - dcm(q)))))
    assert worst < 2e-6, worst


def test_euler_to_quat_eq10_matches_scipy_at_90():
    for roll, pitch, yaw in SINGULAR:
        q = frames.euler_to_quat(roll, pitch, yaw)
        ref = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
        assert same_rotation_quat(q, np.array([ref[3], *ref[:3]])) < 1e-15


# --- quaternion kinematics -----------------------------------------------------------------
def test_quat_derivative_against_dcm_kinematics():
    """d/dt R(q(t)) along dq/dt must equal R [w]x. R(q) is quadratic in q, so the central
    difference along the direction dq/dt is exact up to rounding (no truncation error)."""
    worst, worst_tangent, worst_exp = 0.0, 0.0, 0.0
    rates = _rng(5).normal(scale=3.0, size=(N_RANDOM, 3))
    h = 1e-3
    for q, w in zip(random_quats(k=4), rates):
        qd = np.array(frames.quat_derivative(*q, *w))
        num = (dcm(q + h * qd) - dcm(q - h * qd)) / (2 * h)
        worst = max(worst, float(np.max(np.abs(num - dcm(q) @ skew(w)))))
        worst_tangent = max(worst_tangent, abs(float(q @ qd)))
        # against the exact rotation increment q(t+t') = q (x) exp(w t'/2), derivative at t' = 0
        e = 1e-6
        n = np.linalg.norm(w)
        dq = np.array([math.cos(0.5 * n * e), *(math.sin(0.5 * n * e) * w / n)])
        dq_m = np.array([dq[0], *(-dq[1:])])
        fd = (frames.quat_mul(q, dq) - frames.quat_mul(q, dq_m)) / (2 * e)
        worst_exp = max(worst_exp, float(np.max(np.abs(fd - qd))))
    assert worst < 1e-11 and worst_tangent < 1e-14 and worst_exp < 1e-8, (worst, worst_tangent, worst_exp)


def test_quat_derivative_matches_seed_eq9_and_stengel():
    for q, w in zip(random_quats(200, k=8), _rng(9).normal(size=(200, 3))):
        p, qq, r = w
        omega = np.array([[0, -p, -qq, -r], [p, 0, r, -qq], [qq, -r, 0, p], [r, qq, -p, 0]])
        seed = 0.5 * omega @ q                                    # seed eq. (9), scalar first
        q_last = np.array([q[1], q[2], q[3], q[0]])               # Stengel slide 59, scalar last
        st = 0.5 * np.array([[0, r, -qq, p], [-r, 0, p, qq], [qq, -p, 0, r], [-p, -qq, -r, 0]]) @ q_last
        got = np.array(frames.quat_derivative(*q, *w))
        np.testing.assert_allclose(got, seed, rtol=0, atol=1e-15)
        np.testing.assert_allclose(got, [st[3], st[0], st[1], st[2]], rtol=0, atol=1e-15)


# --- the seed's sign error -----------------------------------------------------------------
def test_seed_eq3_element_13_sign_error():
    q90 = frames.euler_to_quat(0.0, 0.5 * math.pi, 0.0)
    T = seed_T_EB(q90)
    Tc = corrected_T_EB(q90)
    R_BN = dcm(q90).T
    # at pitch 90 the literal matrix is a reflection [[0,0,1],[0,1,0],[1,0,0]] (det -1): not a
    # rotation, and it disagrees with the correct one; the corrected one agrees
    assert abs(np.linalg.det(T) + 1.0) < 1e-15
    assert np.max(np.abs(T - R_BN)) > 1.9
    np.testing.assert_allclose(Tc, R_BN, rtol=0, atol=1e-15)
    # and the gravity term: the seed puts gravity along +x_B (towards the raised nose)
    g = 9.80665
    np.testing.assert_allclose(seed_gravity_B(q90, g), [g, 0.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(frames.rot_n2b(*q90, 0.0, 0.0, g), [-g, 0.0, 0.0], atol=1e-14)
    np.testing.assert_allclose(Tc @ [0.0, 0.0, g], [-g, 0.0, 0.0], atol=1e-14)
    # at general attitudes the literal matrix is not even orthonormal; the corrected one is R^T
    worst_seed_orth, worst_corr = 0.0, 0.0
    for q in random_quats(1000, k=12):
        T = seed_T_EB(q)
        worst_seed_orth = max(worst_seed_orth, float(np.max(np.abs(T @ T.T - np.eye(3)))))
        worst_corr = max(worst_corr, float(np.max(np.abs(corrected_T_EB(q) - dcm(q).T))))
        np.testing.assert_allclose(corrected_T_EB(q) @ [0, 0, g], frames.rot_n2b(*q, 0, 0, g), atol=1e-13)
    assert worst_seed_orth > 0.5
    assert worst_corr < 1e-15
    # the only wrong element: the rest of eq. (3) is R^T
    for q in random_quats(100, k=13):
        D = seed_T_EB(q) - dcm(q).T
        D[0, 2] = 0.0
        assert np.max(np.abs(D)) < 1e-15
