"""Ground contact: unilateral spring-damper points; feet stick (a bristle model), the rest slides.

Each contact point ``r_B`` (body FRD, from the CG) that is below the flat ground ``down = 0``
(NED) by ``d > 0`` gets a normal force ``N = max(0, k d + c d_dot)`` (never pulling, so the
contact only stores energy in the spring and dissipates it in the damper: no energy gain).
``k`` and ``c`` per point are chosen by the vehicle file from a natural frequency and a damping
ratio; the resting sink is ``m g / (n k)``, a model of the gear's compliance (about a millimetre),
reached without oscillation and with zero velocity.

Tangential force, airframe points (nose, tips, discs: they only touch in a fall, sliding):
regularised Coulomb friction ``F_t = -min(c_t |v_t|, mu N) v_t/|v_t|``.  Under a steady force
below ``mu N`` that law creeps at ``F / (n c_t)``, so it is not used for the feet.

Tangential force, feet (``foot = true`` in the vehicle file): a bristle with a 2-D deflection
state ``z`` (NED north/east, m) per foot, the elasto-plastic friction model of Dupont, Hayward,
Armstrong & Altpeter (IEEE TAC 47(5), 2002) in the family of the LuGre model (Canudas de Wit,
Olsson, Astrom & Lischinsky, IEEE TAC 40(3), 1995), with a bounded plastic rate.  With the foot's
velocity ``v_t`` over the ground and the Coulomb deflection ``z_c = mu N / sigma0``:

* stuck, ``|z| <= z_c`` (elastic presliding): ``dz/dt = v_t``,
  ``F_t = -sat(sigma0 z + sigma1 v_t, mu N)`` (a spring-damper, its magnitude limited to ``mu N``);
* slipping, ``|z| > z_c``: ``dz/dt = v_t - (|z| - z_c)/tau z/|z|`` (the overstress relaxes with
  ``tau``: a viscoplastic regularisation of the elasto-plastic model's ``dz/dt = 0`` on the
  boundary), ``F_t = -mu N z/|z|``: exactly the Coulomb force while sliding, along the bristle,
  which follows ``v_t`` with the lag ``tau`` (``|z| = z_c + |v_t| tau`` in steady sliding);
* off the ground (``N = 0``): ``dz/dt = -z/tau``, no force: the bristle is relaxed at the next
  touch-down.

A foot under a steady force ``F < mu N`` comes to rest with ``sigma0 z = F`` (shared by the feet):
displaced by ``F / (n sigma0)``, a fraction of a millimetre, and no creep.

Why not LuGre's ``dz/dt = v_t - sigma0 |v_t| z/(mu N)`` itself: its rate ``sigma0 |v_t|/(mu N)`` is
4000 1/s for the tailsitter sliding at 1 m/s (beyond RK4's stability limit ``|lambda| dt <= 2.78``
at 1000 Hz) and unbounded as ``N -> 0``; bounding that rate makes the bristle lag a changing
sliding speed and the friction err by about ``a tau / |v_t|`` (tens of percent near a stop), and its
``sigma1 dz/dt`` term is not zero while the sliding speed changes.  Here the sliding force is
``mu N`` whatever the rate bound.

**RK4 stability.**  Every rate in these equations is bounded independently of ``N`` and ``v_t``:
the stuck foot is a linear spring-damper ``(sigma0, sigma1)`` (chosen in the vehicle file with
the vertical spring's compliance and damping ratio, so its modes are those of the vertical
contact), the slipping foot's only rate is ``1/tau`` and the force's sensitivity to ``z`` there is
``mu N / |z| < sigma0``; light contact (``N -> 0``) shrinks ``z_c`` and these bounds do not
grow.  ``tau`` (``contact.bristle_time_constant_s``) must keep ``dt / tau <= 2.78``: 2 ms holds down to
180 Hz physics rates (every shipped scenario runs at 1000 Hz; the vehicle file checks ``tau`` is at
least 1 ms).  tests/test_contact.py checks the eigenvalues of the linearised vehicles on their feet,
stuck, sliding and barely touching, against that limit at 1000 Hz.

The derivatives are pure: the bristle's rates are written into ``dx`` (state indices
``i_z0 + 2 j``, ``+1`` for foot ``j``), nothing else is.
"""
from __future__ import annotations

import math

import numpy as np
from .jit import jit_inline

from .frames import rot_b2n, rot_n2b

#: columns of the contact point table: r_B (3), then the foot's index (-1: an airframe point)
PT_FOOT = 3
PT_NCOL = 4


@jit_inline
def _relax(x, dx, j, i_z0, tau_s):
    """Foot ``j`` off the ground: its bristle relaxes to zero with ``tau``."""
    i = i_z0 + 2 * j
    dx[i] = -x[i] / tau_s
    dx[i + 1] = -x[i + 1] / tau_s


@jit_inline
def _bristle(x, dx, j, i_z0, n, mu, pvx, pvy, sigma0, sigma1, tau_s):
    """Foot ``j`` on the ground with normal force ``n`` > 0 and velocity ``(pvx, pvy)`` (NED):
    writes ``dz/dt`` into ``dx``, returns the friction force (north, east), N."""
    i = i_z0 + 2 * j
    zn, ze = x[i], x[i + 1]
    fmax = mu * n
    zc = fmax / sigma0
    zm = math.sqrt(zn * zn + ze * ze)
    if zm <= zc:                                    # stuck: elastic presliding
        dx[i] = pvx
        dx[i + 1] = pvy
        fx = -(sigma0 * zn + sigma1 * pvx)
        fy = -(sigma0 * ze + sigma1 * pvy)
        f = math.sqrt(fx * fx + fy * fy)
        if f > fmax:
            fx *= fmax / f
            fy *= fmax / f
        return fx, fy
    r = (zm - zc) / (tau_s * zm)                    # slipping: the overstress relaxes with tau
    dx[i] = pvx - r * zn
    dx[i + 1] = pvy - r * ze
    return -fmax * zn / zm, -fmax * ze / zm


@jit_inline
def contact_wrench(x: np.ndarray, points_B: np.ndarray, reach_m: float, k_N_m: float,
                   c_N_s_m: float, mu: float, ct_N_s_m: float, sigma0_N_m: float,
                   sigma1_N_s_m: float, tau_s: float, i_z0: int, dx: np.ndarray
                   ) -> tuple[float, float, float, float, float, float]:
    """Sum of contact forces (N) and moments about the CG (N m), body FRD, for state ``x``; the
    feet's bristle rates into ``dx[i_z0:]`` (module docstring).

    ``points_B``: rows ``r_B (3), foot index`` (``PT_FOOT``, -1 for an airframe point).
    ``reach_m`` bounds the distance of every point from the CG: above that height nothing can
    touch and only the feet's relaxation is computed.
    """
    fx = fy = fz = mx = my = mz = 0.0
    down_m = x[2]
    if down_m + reach_m <= 0.0:
        for i in range(points_B.shape[0]):
            j = int(points_B[i, PT_FOOT])
            if j >= 0:
                _relax(x, dx, j, i_z0, tau_s)
        return fx, fy, fz, mx, my, mz
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    for i in range(points_B.shape[0]):
        rx, ry, rz = points_B[i, 0], points_B[i, 1], points_B[i, 2]
        j = int(points_B[i, PT_FOOT])
        _, _, dz = rot_b2n(qw, qx, qy, qz, rx, ry, rz)
        depth = down_m + dz
        if depth <= 0.0:
            if j >= 0:
                _relax(x, dx, j, i_z0, tau_s)
            continue
        # velocity of the contact point in NED: v_N + R (w x r)
        pvx, pvy, pvz = rot_b2n(qw, qx, qy, qz, wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx)
        pvx += x[3]
        pvy += x[4]
        pvz += x[5]
        n = k_N_m * depth + c_N_s_m * pvz
        if n <= 0.0:
            if j >= 0:
                _relax(x, dx, j, i_z0, tau_s)
            continue
        ftx = fty = 0.0
        if j >= 0:
            if mu > 0.0:
                ftx, fty = _bristle(x, dx, j, i_z0, n, mu, pvx, pvy, sigma0_N_m, sigma1_N_s_m, tau_s)
            else:                                   # frictionless ground: nothing to deflect
                _relax(x, dx, j, i_z0, tau_s)
        else:
            vt = math.sqrt(pvx * pvx + pvy * pvy)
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
