"""Strip ("segment") aerodynamics valid over 360 deg of angle of attack.

Each lifting surface is cut into segments (strips).  A segment sees the air-relative velocity of
its quarter-chord point, ``v = v_rel_B + w_B x r + v_slip e_prop``, and produces lift and drag in
the plane spanned by its chord axis ``e_c`` (pointing to the leading edge) and its normal ``e_n``
(pointing to the lower surface); the spanwise component is ignored (strip theory).

Coefficients (per segment):

* attached flow, ``CL_a = CLalpha sin(a_e) cos(a_e)``, ``CD_a = CD0 + k CL_a^2`` with
  ``a_e = a + tau delta`` (plain-flap effectiveness ``tau`` from thin-airfoil theory) and
  ``k = 1/(pi e AR)``;
* separated flow (flat plate), ``CL_s = CD90 sin(a) cos(a)``, ``CD_s = CD0 + CD90 sin^2(a)``
  (Hoerner; Khan & Nahon 2016, as PX4 SIH ``aero.hpp``), and the flap as a flat plate of its own:
  its chord fraction ``E`` inclined at ``a + delta`` adds the normal force
  ``dCN = CD90 E (sin(a + delta) - sin a)`` at the flap's mid-chord, ``(1 - E/2) c`` from the
  leading edge.  Shifting the whole plate's angle by ``tau delta`` instead (PX4 SIH) makes a flap
  powerless near 45 deg (``d(sin a cos a)/da = cos 2a = 0``) and puts its force at the plate's centre
  of pressure, a fraction of the flap's moment arm; wind-tunnel sections with flaps keep their
  control power through stall to 90 deg (Ostowari & Naik, NREL/TP-257-2559, 1985: NACA 44xx with
  flaps, ``dCN`` 0.1-0.3 at 40-90 deg);
* blend ``s = S(1/2 + (sin|a_w| - sin a_stall)/(4 w cos a_stall))`` with the C2 "smootherstep"
  ``S(t) = t^3 (6t^2 - 15t + 10)`` on [0, 1] (0 below, 1 above: fully attached flow for
  ``|a_w| < a_stall - 2w``, a flat plate above ``a_stall + 2w``, like ``(1 + tanh)/2`` of width
  ``w`` but without a transcendental call per strip), on the angle to the nearest chord direction
  ``a_w`` (flow from the leading *or* the trailing edge), so reversed flow is handled too;
* centre of pressure ``x_cp/c = 1/2 - cos(a)/4`` from the leading edge: 1/4 chord in attached
  flow, mid-chord at 90 deg, 3/4 chord (the aerodynamic quarter chord of the reversed section)
  at 180 deg; flap hinge moment ``dCm = Cm_delta delta (1 - s)`` about the quarter chord; the
  separated flap increment ``s dCN`` at the flap's mid-chord.

Everything is periodic in ``a`` and continuous, so a tailsitter in hover (segments in the
slipstream at small angle, outboard strips at 90 deg) and in cruise use one model.
"""
from __future__ import annotations

import math

import numpy as np

from .jit import jit_inline

# Columns of a segment table row (float64[n_seg, SEG_NCOL]).
SEG_R = 0          # 0..2  quarter-chord point in body FRD, m (from the CG)
SEG_EC = 3         # 3..5  unit chord axis, towards the leading edge
SEG_EN = 6         # 6..8  unit normal, towards the lower (pressure) side
SEG_CHORD = 9      # chord, m
SEG_AREA = 10      # area, m^2
SEG_CLA = 11       # lift-curve slope, 1/rad
SEG_CD0 = 12       # zero-lift drag coefficient
SEG_CD90 = 13      # normal-force coefficient at 90 deg
SEG_SSTALL = 14    # sine of the stall angle
SEG_WSTALL = 15    # stall blend width in sin(a): cos(a_stall) * width in rad
SEG_KIND = 16      # induced-drag factor 1/(pi e AR)
SEG_TAU = 17       # flap lift effectiveness d(a_e)/d(delta)
SEG_CMD = 18       # flap pitching-moment slope dCm/d(delta), 1/rad
SEG_FLAP = 19      # index of the flap actuator driving this segment, -1 for none
SEG_PROP = 20      # index of the propeller whose slipstream covers it, -1 for none
SEG_FLAPC = 21     # flap chord fraction E (0: no flap)
SEG_NCOL = 22


@jit_inline
def smootherstep(t: float) -> float:
    """``t^3 (6 t^2 - 15 t + 10)`` clamped to [0, 1]: C2, 0 at t <= 0, 1 at t >= 1."""
    if t <= 0.0:
        return 0.0
    if t >= 1.0:
        return 1.0
    return t * t * t * (t * (6.0 * t - 15.0) + 10.0)


@jit_inline
def section_coefficients(sin_a: float, cos_a: float, sin_d: float, cos_d: float,
                         seg: np.ndarray, k: int) -> tuple[float, float, float, float]:
    """``(CL, CD, x_cp/c, 1 - s)`` of segment ``seg[k]`` at angle of attack ``a`` and effective
    flap angle ``tau*delta``, both given as (sin, cos); ``1 - s`` is the attached-flow weight.
    The separated part is the unflapped plate (its flap increment: :func:`segment_wrench`)."""
    # a_e = a + tau*delta by angle addition (no atan2 on the hot path)
    se = sin_a * cos_d + cos_a * sin_d
    ce = cos_a * cos_d - sin_a * sin_d
    sc = se * ce
    # the angle to the nearest chord direction a_w has sin(a_w) = |sin a|; blending on the sine
    # (slope-matched at the stall angle) avoids an atan2 per segment
    s = smootherstep(0.5 + 0.25 * (abs(sin_a) - seg[k, SEG_SSTALL]) / seg[k, SEG_WSTALL])
    cl_a = seg[k, SEG_CLA] * sc
    cd_a = seg[k, SEG_CD0] + seg[k, SEG_KIND] * cl_a * cl_a
    cl_s = seg[k, SEG_CD90] * sin_a * cos_a
    cd_s = seg[k, SEG_CD0] + seg[k, SEG_CD90] * sin_a * sin_a
    cl = (1.0 - s) * cl_a + s * cl_s
    cd = (1.0 - s) * cd_a + s * cd_s
    return cl, cd, 0.5 - 0.25 * cos_a, (1.0 - s)


@jit_inline
def segment_wrench(seg: np.ndarray, k: int, vx: float, vy: float, vz: float, wx: float, wy: float, wz: float,
                   rho: float, flap_rad: float, sin_d: float, cos_d: float, sin_f: float, cos_f: float,
                   slip_m_s: float, ex: float, ey: float, ez: float
                   ) -> tuple[float, float, float, float, float, float]:
    """Force (N) and moment about the CG (N m), body FRD, of segment ``seg[k]``.

    ``v*`` is the CG's velocity relative to the air and ``w*`` the body rates (body frame);
    ``slip_m_s`` is the slipstream speed added along the propeller axis ``e*`` (the air moves
    aft, so the segment sees it as extra forward speed).  ``sin_d, cos_d`` are those of the
    effective flap angle ``tau * flap_rad`` and ``sin_f, cos_f`` those of ``flap_rad`` itself,
    computed once per flap by the caller.
    """
    rx, ry, rz = seg[k, SEG_R], seg[k, SEG_R + 1], seg[k, SEG_R + 2]
    ux = vx + wy * rz - wz * ry + slip_m_s * ex
    uy = vy + wz * rx - wx * rz + slip_m_s * ey
    uz = vz + wx * ry - wy * rx + slip_m_s * ez
    cx, cy, cz = seg[k, SEG_EC], seg[k, SEG_EC + 1], seg[k, SEG_EC + 2]
    nx, ny, nz = seg[k, SEG_EN], seg[k, SEG_EN + 1], seg[k, SEG_EN + 2]
    vc = ux * cx + uy * cy + uz * cz
    vn = ux * nx + uy * ny + uz * nz
    v2 = vc * vc + vn * vn
    if v2 < 1e-12:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    vmag = math.sqrt(v2)
    sin_a, cos_a = vn / vmag, vc / vmag
    cl, cd, xcp, attached = section_coefficients(sin_a, cos_a, sin_d, cos_d, seg, k)
    qs = 0.5 * rho * v2 * seg[k, SEG_AREA]
    # lift along (sin a, -cos a), drag along -(cos a, sin a) in the (e_c, e_n) plane
    fc = qs * (cl * sin_a - cd * cos_a)
    fn = qs * (-cl * cos_a - cd * sin_a)
    fx, fy, fz = fc * cx + fn * nx, fc * cy + fn * ny, fc * cz + fn * nz
    # point of action: centre of pressure, measured aft of the quarter chord along -e_c
    shift = (0.25 - xcp) * seg[k, SEG_CHORD]
    px, py, pz = rx + shift * cx, ry + shift * cy, rz + shift * cz
    # flap hinge moment about the span axis e_s = e_n x e_c (positive raises the leading edge)
    m_f = qs * seg[k, SEG_CHORD] * seg[k, SEG_CMD] * flap_rad * attached
    sx, sy, sz = ny * cz - nz * cy, nz * cx - nx * cz, nx * cy - ny * cx
    mx = py * fz - pz * fy + m_f * sx
    my = pz * fx - px * fz + m_f * sy
    mz = px * fy - py * fx + m_f * sz
    e = seg[k, SEG_FLAPC]
    if e > 0.0 and attached < 1.0:
        # separated flow: the flap as a flat plate at a + delta, normal force along -e_n at its mid-chord
        dfn = -qs * (1.0 - attached) * seg[k, SEG_CD90] * e * ((sin_a * cos_f + cos_a * sin_f) - sin_a)
        arm = (0.25 - (1.0 - 0.5 * e)) * seg[k, SEG_CHORD]
        qx_, qy_, qz_ = rx + arm * cx, ry + arm * cy, rz + arm * cz
        gx, gy, gz = dfn * nx, dfn * ny, dfn * nz
        fx += gx
        fy += gy
        fz += gz
        mx += qy_ * gz - qz_ * gy
        my += qz_ * gx - qx_ * gz
        mz += qx_ * gy - qy_ * gx
    return fx, fy, fz, mx, my, mz


@jit_inline
def segment_stall_margin(seg: np.ndarray, k: int, vx: float, vy: float, vz: float, wx: float, wy: float,
                         wz: float, slip_m_s: float, ex: float, ey: float, ez: float) -> float:
    """``a_stall - a_w`` of segment ``seg[k]``, rad: its stall angle less its angle of attack to the
    nearest chord direction (the angle :func:`section_coefficients` blends on; negative: separated).
    The same kinematics as :func:`segment_wrench`; zero relative flow counts as attached."""
    rx, ry, rz = seg[k, SEG_R], seg[k, SEG_R + 1], seg[k, SEG_R + 2]
    ux = vx + wy * rz - wz * ry + slip_m_s * ex
    uy = vy + wz * rx - wx * rz + slip_m_s * ey
    uz = vz + wx * ry - wy * rx + slip_m_s * ez
    vc = ux * seg[k, SEG_EC] + uy * seg[k, SEG_EC + 1] + uz * seg[k, SEG_EC + 2]
    vn = ux * seg[k, SEG_EN] + uy * seg[k, SEG_EN + 1] + uz * seg[k, SEG_EN + 2]
    a_stall = math.asin(seg[k, SEG_SSTALL])
    if vc * vc + vn * vn < 1e-12:
        return a_stall
    return a_stall - math.atan2(abs(vn), abs(vc))


def flap_theory(chord_ratio: float, cl_alpha_per_rad: float) -> tuple[float, float]:
    """Thin-airfoil plain flap (Abbott & von Doenhoff, sec. 8.6; Glauert 1927).

    ``cos(theta_f) = 2E - 1``, lift effectiveness ``tau = 1 - (theta_f - sin theta_f)/pi`` and
    quarter-chord moment slope ``dCm/d delta = -sin(theta_f)(1 - cos theta_f)/2`` (2-D), scaled
    here by ``CLalpha/(2 pi)`` for a finite wing.  Returns ``(tau, Cm_delta per rad)``.
    """
    th = math.acos(2.0 * chord_ratio - 1.0)
    tau = 1.0 - (th - math.sin(th)) / math.pi
    cm = -0.5 * math.sin(th) * (1.0 - math.cos(th)) * cl_alpha_per_rad / (2.0 * math.pi)
    return tau, cm
