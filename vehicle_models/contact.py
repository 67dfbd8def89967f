"""Ground contact: unilateral spring-damper points with regularised Coulomb friction.

Each contact point ``r_B`` (body FRD, from the CG) that is below the flat ground ``down = 0``
(NED) by ``d > 0`` gets a normal force ``N = max(0, k d + c d_dot)`` (never pulling, so the
contact only stores energy in the spring and dissipates it in the damper: no energy gain) and a
tangential force ``F_t = -min(c_t |v_t|, mu N) v_t/|v_t|``.  ``k`` and ``c`` per point are chosen
by the vehicle file from a natural frequency and a damping ratio; the resting sink is
``m g / (n k)``, a model of the gear's compliance (about a millimetre), reached without
oscillation and with zero velocity, so a vehicle at rest does not drift or jitter.
"""
from __future__ import annotations

import math

import numpy as np
from .jit import jit_inline

from .frames import rot_b2n, rot_n2b


@jit_inline
def contact_wrench(x: np.ndarray, points_B: np.ndarray, reach_m: float, k_N_m: float,
                   c_N_s_m: float, mu: float, ct_N_s_m: float
                   ) -> tuple[float, float, float, float, float, float]:
    """Sum of contact forces (N) and moments about the CG (N m), body FRD, for state ``x``.

    ``reach_m`` bounds the distance of every point from the CG: above that height nothing can
    touch and the loop is skipped.
    """
    fx = fy = fz = mx = my = mz = 0.0
    down_m = x[2]
    if down_m + reach_m <= 0.0:
        return fx, fy, fz, mx, my, mz
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    for i in range(points_B.shape[0]):
        rx, ry, rz = points_B[i, 0], points_B[i, 1], points_B[i, 2]
        _, _, dz = rot_b2n(qw, qx, qy, qz, rx, ry, rz)
        depth = down_m + dz
        if depth <= 0.0:
            continue
        # velocity of the contact point in NED: v_N + R (w x r)
        pvx, pvy, pvz = rot_b2n(qw, qx, qy, qz, wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx)
        pvx += x[3]
        pvy += x[4]
        pvz += x[5]
        n = k_N_m * depth + c_N_s_m * pvz
        if n <= 0.0:
            continue
        vt = math.sqrt(pvx * pvx + pvy * pvy)
        ftx = fty = 0.0
        if vt > 1e-12:
            ft = min(ct_N_s_m * vt, mu * n)
            ftx, fty = -ft * pvx / vt, -ft * pvy / vt
        bx, by, bz = rot_n2b(qw, qx, qy, qz, ftx, fty, -n)
        fx += bx
        fy += by
        fz += bz
        mx += ry * bz - rz * by
        my += rz * bx - rx * bz
        mz += rx * by - ry * bx
    return fx, fy, fz, mx, my, mz


def static_sink_m(mass_kg: float, g_m_s2: float, k_N_m: float, n_points: int) -> float:
    """Resting compression when ``n_points`` points share the weight equally, m."""
    return mass_kg * g_m_s2 / (n_points * k_N_m)
