"""Frame conversions: the one module that owns them.

Conventions (used everywhere in vtol-sitl):

* Earth frame ``N``: local North-East-Down, flat, non-rotating (inertial for our purposes).
* Body frame ``B``: Forward-Right-Down (FRD) of the airframe.
* Attitude quaternion ``q_NB = [w, x, y, z]`` (scalar first, Hamilton product, unit norm)
  rotates body vectors into the Earth frame: ``v_N = R(q) v_B``.
* Euler angles are ZYX (yaw psi, then pitch theta, then roll phi), degrees only at the
  user boundary; they are singular at pitch +-90 deg and are never used as state.

Sources: Stevens, Lewis & Johnson, *Aircraft Control and Simulation* (3rd ed.), eqs. 1.8-16
and 1.8-18; Stengel's 6-DOF slides (``shared/seeds``), checked in ``tests/test_frames.py``.
The tailsitter seed's eq. (3) has the sign of element (1,3) wrong (``+q0 q2`` must be
``-q0 q2``), and so its gravity term in eq. (4): the tests demonstrate both.
"""
from __future__ import annotations

import math

import numpy as np
from .jit import jit


@jit
def rot_b2n(w: float, a: float, b: float, c: float, x: float, y: float, z: float
            ) -> tuple[float, float, float]:
    """Rotate a body (FRD) vector into NED: ``v_N = R(q_NB) v_B``, ``q_NB = [w, a, b, c]``.

    Scalars, not array views, so the hot path makes no reference-counted temporaries.
    """
    return (
        (1.0 - 2.0 * (b * b + c * c)) * x + 2.0 * (a * b - w * c) * y + 2.0 * (a * c + w * b) * z,
        2.0 * (a * b + w * c) * x + (1.0 - 2.0 * (a * a + c * c)) * y + 2.0 * (b * c - w * a) * z,
        2.0 * (a * c - w * b) * x + 2.0 * (b * c + w * a) * y + (1.0 - 2.0 * (a * a + b * b)) * z,
    )


@jit
def rot_n2b(w: float, a: float, b: float, c: float, x: float, y: float, z: float
            ) -> tuple[float, float, float]:
    """Rotate a NED vector into the body (FRD) frame: ``v_B = R(q_NB)^T v_N``."""
    return (
        (1.0 - 2.0 * (b * b + c * c)) * x + 2.0 * (a * b + w * c) * y + 2.0 * (a * c - w * b) * z,
        2.0 * (a * b - w * c) * x + (1.0 - 2.0 * (a * a + c * c)) * y + 2.0 * (b * c + w * a) * z,
        2.0 * (a * c + w * b) * x + 2.0 * (b * c - w * a) * y + (1.0 - 2.0 * (a * a + b * b)) * z,
    )


@jit
def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """Direction cosine matrix ``R_NB`` (3x3, body to NED) of a unit quaternion ``[w,x,y,z]``."""
    w, a, b, c = q[0], q[1], q[2], q[3]
    R = np.empty((3, 3))
    R[0, 0] = 1.0 - 2.0 * (b * b + c * c)
    R[0, 1] = 2.0 * (a * b - w * c)
    R[0, 2] = 2.0 * (a * c + w * b)
    R[1, 0] = 2.0 * (a * b + w * c)
    R[1, 1] = 1.0 - 2.0 * (a * a + c * c)
    R[1, 2] = 2.0 * (b * c - w * a)
    R[2, 0] = 2.0 * (a * c - w * b)
    R[2, 1] = 2.0 * (b * c + w * a)
    R[2, 2] = 1.0 - 2.0 * (a * a + b * b)
    return R


@jit
def quat_derivative(w: float, a: float, b: float, c: float, p: float, qr: float, r: float
                    ) -> tuple[float, float, float, float]:
    """Quaternion kinematics ``dq/dt = 1/2 q (x) [0, w_B]`` for body rates ``w_B = [p, q, r]`` rad/s.

    Identical to the tailsitter seed's eq. (9) (checked there, it is correct).
    """
    return (
        0.5 * (-a * p - b * qr - c * r),
        0.5 * (w * p + b * r - c * qr),
        0.5 * (w * qr - a * r + c * p),
        0.5 * (w * r + a * qr - b * p),
    )


@jit
def quat_mul_s(aw: float, ax: float, ay: float, az: float, bw: float, bx: float, by: float, bz: float
               ) -> tuple[float, float, float, float]:
    """Hamilton product ``a (x) b`` of scalar-first quaternions given as scalars (hot paths)."""
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


@jit
def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a (x) b`` (scalar first): rotation ``b`` followed by ``a`` when used as q_NB."""
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = quat_mul_s(a[0], a[1], a[2], a[3], b[0], b[1], b[2], b[3])
    return out


def euler_to_quat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """ZYX Euler angles (rad) to ``q_NB`` (scalar first); the seed's eq. (10), which is correct."""
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


@jit
def quat_to_euler(q: np.ndarray) -> tuple[float, float, float]:
    """ZYX Euler angles (roll, pitch, yaw) in rad from ``q_NB``.

    Pitch from ``atan2(-R20, hypot(R00, R10))`` (accurate near +-90 deg, unlike ``asin``); within
    1e-9 of +-90 deg roll and yaw are not separable and the whole heading goes to yaw.
    """
    w, a, b, c = q[0], q[1], q[2], q[3]
    s = 2.0 * (w * b - a * c)
    r00 = 1.0 - 2.0 * (b * b + c * c)
    r10 = 2.0 * (a * b + w * c)
    cp = math.sqrt(r00 * r00 + r10 * r10)   # |cos(pitch)|, well conditioned near +-90 deg
    if cp < 1e-9:
        pitch = math.copysign(0.5 * math.pi, s)
        # Gimbal lock: yaw absorbs the rotation about the vertical, roll = 0.
        yaw = -2.0 * math.copysign(1.0, s) * math.atan2(a, w)
        yaw = math.atan2(math.sin(yaw), math.cos(yaw))
        return 0.0, pitch, yaw
    pitch = math.atan2(s, cp)
    roll = math.atan2(2.0 * (w * a + b * c), 1.0 - 2.0 * (a * a + b * b))
    yaw = math.atan2(r10, r00)
    return roll, pitch, yaw


def normalize_quat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with non-negative scalar part (the same rotation as ``q``)."""
    q = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(q))
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError("quaternion has zero or non-finite norm")
    q = q / n
    return -q if q[0] < 0 else q
