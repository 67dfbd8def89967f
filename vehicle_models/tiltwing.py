"""Tilt-wing/canard VTOL of Daud Filho & Belo (2023) ("the paper"): a multi-body model.

Bodies: main body B (4.24 kg), left/right wing and left/right canard, rotors 1-2 on the wing (tilting with it)
and rotors 3-4 fixed at the front, pointing up (paper Table 4).  The two wing halves and rotors 1-2 rotate
together about the pivot P_w by the wing tilt ``delta_w``; the two canard halves about P_c by ``delta_c``;
each pair is therefore treated as one rigid group (``wing``, ``canard``) with its composite mass, CG offset from
the pivot and inertia, computed once from Tables 4-5.  Rotors 3-4 (their non-spinning inertia) are lumped with
the main body.  Each rotor's spin adds ``h_j = I_s lambda_j Omega_j a_j`` along its axis ``a_j``.

State (framework layout): reference point O = main-body CG; ``v_N`` its velocity; ``q_NB``, ``w_B`` the main
body's attitude and rates; actuators (physical units) in the order of the inputs: wing_tilt, canard_tilt (rad),
flap, elevator, rudder, aileron_left, aileron_right (rad), motor_1..4 (rad/s).

Tilt rotation (paper eq. 7, checked): ``R(delta) = [[c,0,s],[0,1,0],[-s,0,c]]`` maps the part frame into FRD;
``R e_x = (cos d, 0, -sin d)``: tilt 90 deg turns the rotor axis to -z_FRD = up (hover).  Correct as printed.

Equations (derived here; they replace the paper's eqs. 9-10 and 21-27, see the notes at the end).  With
``a_B`` the inertial acceleration of O in body axes, group g at ``r_g = P_g + R s_g``,
``rdot_g = ddelta e_y x R s_g``, ``rddot_g = dddelta e_y x R s_g + ddelta^2 e_y x (e_y x R s_g)``, first moment
``S = sum m r``, inertia about O ``J_O = I_fix,O + sum_g (R I_g R^T + m_g (|r_g|^2 1 - r_g r_g^T))``:

    M a_B - S x w_dot            = F - [w x (w x S) + 2 w x Sdot + Sddot]                          (linear)
    S x a_B + J_O w_dot          = T_O - w x (I_fix,O w)
                                   - sum_g { m_g r_g x [w x (w x r_g) + 2 w x rdot_g + rddot_g]
                                             + I_g^B dddelta e_y + w_g x (I_g^B w_g) - I_g^B (ddelta e_y x w) }
                                   - sum_j { I_s lambda_j Omega_dot_j a_j + w_j x h_j }           (angular, about O)

with ``w_g = w + ddelta e_y``, ``w_j`` the angular velocity of rotor j's carrier (w_wing or w).  Gravity is left
out of both rows: it adds ``M g_B`` to the linear and ``S x g_B`` to the angular right-hand side, which the Schur
step below cancels exactly, so it only adds ``[0, 0, g]`` to ``dv_N/dt``.  The 6x6 system is solved each call by block elimination:
``(J_O + [S x]^2/M) w_dot = rhs_2 - S x rhs_1 / M`` (``J_O + [S x]^2 / M`` is the composite inertia about the
composite CG, a symmetric 3x3 solved by cofactors) and ``a_B = (rhs_1 + S x w_dot)/M``.  The tilt servos move
the wing and canard with a finite acceleration: their rate ``ddelta`` is a state that follows the paper's
first-order rate ``(k U - delta)/tau`` (eqs. 32-33), limited to ``ddelta_max``, with the servo's own lag
``tau_a``: ``dddelta = (clip((k U - delta)/tau, +-ddelta_max) - ddelta)/tau_a`` (``tau_a <= tau/4``: no
overshoot).  Every internal motion therefore starts and stops smoothly and goes through the momentum solve.

Propellers: APC 12x5 (:mod:`.propeller`) with the inflow along each rotor's own axis at its hub
(``v_rel + w x r + rdot``); thrust ``T a_j`` at the hub, reaction torque ``-lambda_j Q_j a_j``.  Aerodynamics:
strips (panels) of the wing, canard and fin with NACA 0012 full-range section data (Sheldahl & Klimas), finite
span, interference factors K_WB, K_CB, control surfaces, wing slipstream and canard downwash (see ``_panel``),
body drag and rate damping, ground contact (:mod:`.contact`).  Energy: ``dE/dt = P`` J/s and the pack's
charge ``dQ/dt = I / 3.6`` mAh/s at its terminal voltage under the load (:mod:`.battery`); the paper's
eq. (40) charge ``E / (3.6 V_nom)`` is what its Table 2 reports.

Why the tilt rate is a state: with the paper's first-order servo the tilt rate ``(k U - delta)/tau`` jumps
when the command changes, an impulsive servo torque the main body's velocity (a state) cannot follow, so every
command step created momentum (a step from rest drifted the composite CG at 4 mm/s and left the vehicle
pitching).  The control surfaces carry no mass in the model and stay first-order.

Notes on the paper (checked while deriving the above):

* eqs. (9)-(10) and (21)-(27) are not explicit: ``f`` of eq. (10) contains ``w_dot`` and eq. (21) contains
  ``v_dot``; they are one coupled 6x6 system (solved here by block elimination).
* eq. (11) with eq. (15): the parallel-axis part ``m_i R~`` of eq. (15) and ``r x (m v)`` of eq. (11) both
  contain ``m r x (w x r)``, i.e. the transfer inertia is counted twice unless eq. (15)'s ``I_Bi`` is read as
  the rotated own-CG tensor only (as done here).
* eq. (29): ``+ lambda_j Q_j`` along the axis: the aerodynamic torque reaches the airframe opposing the spin,
  ``- lambda_j Q_j a_j`` with ``lambda_j`` the sign of the spin vector along the thrust axis.
* eqs. (34)-(39) are written in wind axes with the body alpha, beta: undefined in hover (V_T = 0) and the scalar
  ``(V_T + Delta V_T)^2`` assumes the slipstream parallel to the flight path, which it is not once the wing tilts;
  here the slipstream is added as a vector along each rotor axis and every strip has its own angle of attack.
  The nomenclature defines Delta V_T as the canard wake's increment, the text uses it for the propeller wash.
  Eq. (36) applies K_CB also to the body's lift C_LB S_B.
* eq. (40): ``int P dt`` is energy (J), not mAh; ``P / (3.6 V)`` integrates to mAh ("mmAh" in the text).
* Table 5 rotors: Ixx = Iyy != Izz while eq. (19) spins them about x, so the tensor is not symmetric about the
  spin axis; taken as the (non-spinning) carrier tensor, spin momentum ``Ixx Omega`` (a gyrostat).
  Table 4 sums to 6.436 kg (6.44 in the text).  Table 7's 13860 rpm = 1451.4 rad/s vs Table 8's k = 1451.
* Section 2 says the CG is midway between the rotors in hover so all four thrusts are equal; with Tables 4
  and the pivots the hover CG is 0.478 m behind the nose, the rotor midpoint 0.4315 m: the wing rotors carry
  18.6 N each, the front rotors 13.0 N (tests/test_tiltwing.py).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import battery, contact, integrator, propeller
from . import state as S
from .aero import flap_theory
from .atmosphere import isa
from .errors import ConfigError
from .frames import quat_derivative, rot_b2n, rot_n2b
from .jit import jit, jit_inline
from .params import ParamReader
from .vehicle import Vehicle, read_ardupilot_map, read_contact, read_control_map

DEFAULT_FILE = Path(__file__).with_name("tiltwing.toml")
NACA_FILE = Path(__file__).with_name("data") / "naca0012_sheldahl_re0.36e6.csv"

PARTS = ("main_body", "right_wing", "left_wing", "right_canard", "left_canard",
         "rotor_1", "rotor_2", "rotor_3", "rotor_4")

# scalar parameter slots after the environment
_n = S.ENV_N


def _slots(*spec):
    global _n
    out = []
    for size in spec:
        out.append(_n)
        _n += size
    return out


(P_M, P_IFIX, P_SFIX,                       # total mass; fixed group's inertia about O (6); first moment (3)
 P_MW, P_PW, P_SW, P_IW,                    # wing group: mass, pivot (3), CG from pivot in group frame (3), I (6)
 P_MC, P_PC, P_SC, P_IC,                    # canard group
 P_R12, P_R34, P_SPIN, P_IS, P_D,           # rotor 1-2 hubs from P_w (group frame, 6), rotor 3-4 hubs (6), spins (4)
 P_TW, P_KW, P_WMIN, P_WMAX, P_TC, P_KC, P_CMIN, P_CMAX, P_TS, P_KS, P_TM, P_KM,
 P_V, P_ETA, P_P0, P_KSLIP, P_CDA, P_KDAMP,
 P_CK, P_CC, P_MU, P_CT, P_REACH,
 P_SIGMA0, P_SIGMA1, P_TAU_B,               # feet: bristle stiffness (N/m), damping (N s/m), relaxation (s)
 P_CAP, P_CELLS, P_RINT,                    # battery capacity (mAh), cells in series, resistance (ohm)
 P_RMW, P_AW, P_RMC, P_AC) = _slots(        # tilt servos: rate limit (rad/s) and acceleration lag (s), wing, canard
    1, 6, 3, 1, 3, 3, 6, 1, 3, 3, 6, 6, 6, 4, 1, 1,
    1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1,
    1, 1, 1, 1, 3, 3,
    1, 1, 1, 1, 1,
    1, 1, 1,
    1, 1, 1,
    1, 1, 1, 1)
P_N = _n

# panel table columns
C_R = 0        # 0..2 quarter chord: from the group's pivot in the group frame (wing/canard), from O in B (fin)
C_GROUP = 3    # 0 fin (fixed, normal +y), 1 wing, 2 canard
C_AREA = 4
C_CHORD = 5
C_KAP1 = 6     # 1 - kappa, kappa = finite-span / section lift slope
C_FL = 7       # post-stall normal-force factor of the finite surface
C_KINT1 = 8    # interference factor K - 1
C_CTRL = 9     # actuator index of its control surface, -1 none
C_CSIGN = 10   # +1: positive deflection moves the trailing edge towards e_n (adds lift); -1 the opposite
C_TAU = 11     # flap lift effectiveness
C_CMD = 12     # flap quarter-chord moment slope, 1/rad
C_SLIP = 13    # 0 rotor 1, 1 rotor 2, -1 none
C_CD0 = 14     # section drag at zero lift
C_DW = 15      # canard: area share; wing: downwash speed per (CL_c V) from the canard's horseshoe vortex
C_ASTALL = 16  # stall in the angle a_e (flap included, induced angle not): a_e - a_i(a_e) = the section's stall
C_N = 17

# actuator order (the paper's control vector, eq. 42, reordered as the issue names them)
A_WING, A_CANARD, A_FLAP, A_ELEV, A_RUD, A_AIL_L, A_AIL_R, A_M1 = 0, 1, 2, 3, 4, 5, 6, 7
N_ACT = 11
N_RATE = 2                       # tilt rates of the wing and canard servos, after the actuators
I_RW = S.I_ACT0 + N_ACT
I_FOOT0 = S.I_ACT0 + N_ACT + N_RATE   # the feet's bristle deflections (north, east per foot) follow


@jit_inline
def _cross(ax, ay, az, bx, by, bz):
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@jit_inline
def _symv(a00, a11, a22, a01, a02, a12, x, y, z):
    return (a00 * x + a01 * y + a02 * z, a01 * x + a11 * y + a12 * z, a02 * x + a12 * y + a22 * z)


@jit_inline
def _rot_y_sym(c, s, a00, a11, a22, a01, a02, a12):
    """``R A R^T`` for symmetric A (components 00 11 22 01 02 12) and R = R_y of paper eq. (7)."""
    return (c * c * a00 + 2.0 * c * s * a02 + s * s * a22,
            a11,
            s * s * a00 - 2.0 * c * s * a02 + c * c * a22,
            c * a01 + s * a12,
            c * s * (a22 - a00) + (c * c - s * s) * a02,
            c * a12 - s * a01)


@jit_inline
def _naca(tab, a_rad):
    """Section (cl, cd) at angle ``a_rad`` (any value, wrapped), linear on the 1-deg grid -180..180."""
    d = a_rad * (180.0 / math.pi) + 180.0
    d -= 360.0 * math.floor(d / 360.0)
    i = int(d)
    if i > 359:
        i = 359
    elif i < 0:
        i = 0
    f = d - i
    return (tab[0, i] + f * (tab[0, i + 1] - tab[0, i]), tab[1, i] + f * (tab[1, i + 1] - tab[1, i]))


@jit_inline
def _group(p, pm, pp, ps, pi, c, s, dd, ddd):
    """Kinematics of a tilting group: (r, rdot, rddot, I^B) as 12 scalars."""
    m = p[pm]
    sx = c * p[ps] + s * p[ps + 2]
    sy = p[ps + 1]
    sz = -s * p[ps] + c * p[ps + 2]
    rx, ry, rz = p[pp] + sx, p[pp + 1] + sy, p[pp + 2] + sz
    vx, vz = dd * sz, -dd * sx
    ax, az = ddd * sz - dd * dd * sx, -ddd * sx - dd * dd * sz
    i00, i11, i22, i01, i02, i12 = _rot_y_sym(c, s, p[pi], p[pi + 1], p[pi + 2], p[pi + 3], p[pi + 4], p[pi + 5])
    return m, rx, ry, rz, vx, vz, ax, az, i00, i11, i22, i01, i02, i12


@jit_inline
def _group_rhs(m, rx, ry, rz, vx, vz, ax, az, i00, i11, i22, i01, i02, i12, dd, ddd, w0, w1, w2):
    """The group's inertial terms of the angular row (to subtract), about O."""
    # w x (w x r) + 2 w x rdot + rddot
    c1x, c1y, c1z = _cross(w0, w1, w2, rx, ry, rz)
    t0, t1, t2 = _cross(w0, w1, w2, c1x, c1y, c1z)
    c2x, c2y, c2z = _cross(w0, w1, w2, vx, 0.0, vz)
    t0 += 2.0 * c2x + ax
    t1 += 2.0 * c2y
    t2 += 2.0 * c2z + az
    o0, o1, o2 = _cross(rx, ry, rz, t0, t1, t2)
    o0 *= m
    o1 *= m
    o2 *= m
    # I dddelta e_y + w_g x (I w_g) - I (ddelta e_y x w)
    g0, g1, g2 = w0, w1 + dd, w2
    h0, h1, h2 = _symv(i00, i11, i22, i01, i02, i12, g0, g1, g2)
    k0, k1, k2 = _cross(g0, g1, g2, h0, h1, h2)
    e0, e1, e2 = _symv(i00, i11, i22, i01, i02, i12, -dd * w2, ddd, dd * w0)
    # I (ddd e_y) - I (dd (w2, 0, -w0)) = I (-dd w2, ddd, dd w0)
    return o0 + k0 + e0, o1 + k1 + e1, o2 + k2 + e2


@jit_inline
def _panel_force(pan, k, naca, rho, ux, uy, uz, ecx, ecy, ecz, enx, eny, enz, delta):
    """Force (body), the centre-of-pressure shift along e_c, flap moment about e_n x e_c, CL V, unit lift, and
    and the angle ``a_e = a + tau delta`` (rad; the section's data are read at ``a_e - a_i``).

    Section model: geometric angle ``a = atan2(u.e_n, u.e_c)``; with the flap ``a_e = a + tau delta``;
    induced angle ``a_i = (1 - kappa) sin a_e cos a_e``; section data at ``a_e - a_i``;
    ``CL = cl (cos^2 a + f sin^2 a)(1 + (K-1) cos^2 a)``, ``CD = cd0 + (cd - cd0)(cos^2 a + f sin^2 a) + CL a_i``.
    """
    vc = ux * ecx + uy * ecy + uz * ecz
    vn = ux * enx + uy * eny + uz * enz
    v2 = vc * vc + vn * vn
    if v2 < 1e-12:
        return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    vm = math.sqrt(v2)
    sa, ca = vn / vm, vc / vm
    ae = math.atan2(sa, ca) + pan[k, C_TAU] * delta
    ai = 0.5 * pan[k, C_KAP1] * math.sin(2.0 * ae)
    cl2, cd2 = _naca(naca, ae - ai)
    c2 = ca * ca
    gf = c2 + pan[k, C_FL] * sa * sa
    cl = cl2 * gf * (1.0 + pan[k, C_KINT1] * c2)
    cd0 = pan[k, C_CD0]
    cd = cd0 + (cd2 - cd0) * gf + cl * ai
    qs = 0.5 * rho * v2 * pan[k, C_AREA]
    fc = qs * (cl * sa - cd * ca)
    fn = qs * (-cl * ca - cd * sa)
    fx = fc * ecx + fn * enx
    fy = fc * ecy + fn * eny
    fz = fc * ecz + fn * enz
    shift = (0.25 * ca - 0.25) * pan[k, C_CHORD]      # (1/4 - x_cp/c) c, x_cp/c = 1/2 - cos(a)/4
    m_f = qs * pan[k, C_CHORD] * pan[k, C_CMD] * delta * c2
    # unit lift direction (sin a, -cos a) in (e_c, e_n)
    lx, ly, lz = sa * ecx - ca * enx, sa * ecy - ca * eny, sa * ecz - ca * enz
    return fx, fy, fz, shift, m_f, cl * vm, lx, ly, lz, 1.0, ae


@jit
def _wrench(x, u, params, dx):
    """External forces/moments about O (body, no gravity) and the actuator/charge derivatives.

    Returns F(3), T_O(3), rho, P_elec, V_batt, I_batt, v_rel_B(3), and the stall margins of the wing and of
    the canard (``state.OUT_STALL_MARGIN``, rad).
    """
    p, pan, naca, apc, pts = params
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    # the body's rates relative to the air (angular turbulence): the rates below are aerodynamic only
    w0 = x[10] - p[S.ENV_GUST_W]
    w1 = x[11] - p[S.ENV_GUST_W + 1]
    w2 = x[12] - p[S.ENV_GUST_W + 2]
    rho = p[S.ENV_RHO]
    if rho < 0.0:
        rho = isa(p[S.ENV_ALT0] - x[2])[2]
    vx, vy, vz = rot_n2b(qw, qx, qy, qz, x[3] - p[S.ENV_WIND], x[4] - p[S.ENV_WIND + 1], x[5] - p[S.ENV_WIND + 2])
    a0 = S.I_ACT0
    dw = x[a0]
    dc = x[a0 + 1]
    cw, sw = math.cos(dw), math.sin(dw)
    cc, sc = math.cos(dc), math.sin(dc)
    ddw = dx[a0]
    ddc = dx[a0 + 1]

    fx = fy = fz = mx = my = mz = 0.0
    # --- rotors ---
    diam = p[P_D]
    disk = 0.25 * math.pi * diam * diam
    slip0 = slip1 = 0.0
    shaft = 0.0
    for j in range(4):
        om = x[a0 + A_M1 + j]
        if j < 2:
            qx0, qy0, qz0 = p[P_R12 + 3 * j], p[P_R12 + 3 * j + 1], p[P_R12 + 3 * j + 2]
            ox, oz = cw * qx0 + sw * qz0, -sw * qx0 + cw * qz0
            rx, ry, rz = p[P_PW] + ox, p[P_PW + 1] + qy0, p[P_PW + 2] + oz
            rvx, rvz = ddw * oz, -ddw * ox
            ax_, ay_, az_ = cw, 0.0, -sw
        else:
            rx, ry, rz = p[P_R34 + 3 * (j - 2)], p[P_R34 + 3 * (j - 2) + 1], p[P_R34 + 3 * (j - 2) + 2]
            rvx = rvz = 0.0
            ax_, ay_, az_ = 0.0, 0.0, -1.0
        cx_, cy_, cz_ = _cross(w0, w1, w2, rx, ry, rz)
        v_ax = (vx + cx_ + rvx) * ax_ + (vy + cy_) * ay_ + (vz + cz_ + rvz) * az_
        thrust, torque, power = propeller.prop_thrust_torque(om, v_ax, rho, diam, apc)
        lam = p[P_SPIN + j]
        tx, ty, tz = thrust * ax_, thrust * ay_, thrust * az_
        fx += tx
        fy += ty
        fz += tz
        m0, m1, m2 = _cross(rx, ry, rz, tx, ty, tz)
        mx += m0 - lam * torque * ax_
        my += m1 - lam * torque * ay_
        mz += m2 - lam * torque * az_
        shaft += max(power, 0.0)
        if j < 2 and thrust > 0.0 and rho > 0.0:
            v0 = max(v_ax, 0.0)
            vi = -0.5 * v0 + math.sqrt(0.25 * v0 * v0 + thrust / (2.0 * rho * disk))
            if j == 0:
                slip0 = 2.0 * vi * p[P_KSLIP]
            else:
                slip1 = 2.0 * vi * p[P_KSLIP]

    # --- aerodynamic panels (canard first: its downwash acts on the wing) ---
    dwx = dwy = dwz = 0.0
    margin_w = margin_c = math.pi
    if rho > 0.0:
        for k in range(pan.shape[0]):
            g = int(pan[k, C_GROUP])
            r0, r1, r2 = pan[k, C_R], pan[k, C_R + 1], pan[k, C_R + 2]
            if g == 0:
                rx, ry, rz = r0, r1, r2
                rvx = rvz = 0.0
                ecx, ecy, ecz = 1.0, 0.0, 0.0
                enx, eny, enz = 0.0, 1.0, 0.0
            else:
                if g == 1:
                    c, s, dd, pp = cw, sw, ddw, P_PW
                else:
                    c, s, dd, pp = cc, sc, ddc, P_PC
                ox, oz = c * r0 + s * r2, -s * r0 + c * r2
                rx, ry, rz = p[pp] + ox, p[pp + 1] + r1, p[pp + 2] + oz
                rvx, rvz = dd * oz, -dd * ox
                ecx, ecy, ecz = c, 0.0, -s
                enx, eny, enz = s, 0.0, c
            cx_, cy_, cz_ = _cross(w0, w1, w2, rx, ry, rz)
            ux = vx + cx_ + rvx
            uy = vy + cy_
            uz = vz + cz_ + rvz
            if g == 1:
                kd = pan[k, C_DW]
                ux += kd * dwx
                uy += kd * dwy
                uz += kd * dwz
                sj = pan[k, C_SLIP]
                if sj >= 0.0:
                    sl = slip0 if sj < 0.5 else slip1
                    ux += sl * ecx
                    uz += sl * ecz
            ci = int(pan[k, C_CTRL])
            delta = 0.0
            if ci >= 0:
                delta = pan[k, C_CSIGN] * x[a0 + ci]
            pfx, pfy, pfz, shift, m_f, clv, lx, ly, lz, ok, a_e = _panel_force(
                pan, k, naca, rho, ux, uy, uz, ecx, ecy, ecz, enx, eny, enz, delta)
            if ok == 0.0:
                continue
            if g > 0:
                a_w = abs(a_e)
                margin = pan[k, C_ASTALL] - min(a_w, math.pi - a_w)
                if g == 1:
                    margin_w = min(margin_w, margin)
                else:
                    margin_c = min(margin_c, margin)
            fx += pfx
            fy += pfy
            fz += pfz
            px, py, pz = rx + shift * ecx, ry + shift * ecy, rz + shift * ecz
            m0, m1, m2 = _cross(px, py, pz, pfx, pfy, pfz)
            sx_, sy_, sz_ = _cross(enx, eny, enz, ecx, ecy, ecz)
            mx += m0 + m_f * sx_
            my += m1 + m_f * sy_
            mz += m2 + m_f * sz_
            if g == 2:
                wgt = pan[k, C_DW] * clv
                dwx += wgt * lx
                dwy += wgt * ly
                dwz += wgt * lz

    # --- body drag and damping ---
    vmag = math.sqrt(vx * vx + vy * vy + vz * vz)
    hq = 0.5 * rho * vmag
    fx -= hq * p[P_CDA] * vx
    fy -= hq * p[P_CDA + 1] * vy
    fz -= hq * p[P_CDA + 2] * vz
    rr0 = rho * (1.0 / 1.225)          # damping given at sea-level density, scaled with rho
    mx -= rr0 * p[P_KDAMP] * w0
    my -= rr0 * p[P_KDAMP + 1] * w1
    mz -= rr0 * p[P_KDAMP + 2] * w2

    c6 = contact.contact_wrench(x, pts, p[P_REACH], p[P_CK], p[P_CC], p[P_MU], p[P_CT],
                                p[P_SIGMA0], p[P_SIGMA1], p[P_TAU_B], I_FOOT0, dx)
    fx += c6[0]
    fy += c6[1]
    fz += c6[2]
    mx += c6[3]
    my += c6[4]
    mz += c6[5]
    p_elec = shaft / p[P_ETA] + p[P_P0]
    v_batt, i_batt = battery.pack_operating_point(x[S.I_CHARGE], p[P_CAP], p[P_CELLS], p[P_RINT], p_elec)
    dx[S.I_CHARGE] = i_batt / 3.6
    dx[S.I_ENERGY] = p_elec
    # motors: the ESCs reach the commanded speed while the pack has the headroom
    om_cap = battery.available_speed_fraction(v_batt, p[P_V])
    for j in range(4):
        m = a0 + A_M1 + j
        dx[m] = (p[P_KM] * min(integrator.clip(u[A_M1 + j], 0.0, 1.0), om_cap) - x[m]) / p[P_TM]
    return fx, fy, fz, mx, my, mz, rho, p_elec, v_batt, i_batt, vx, vy, vz, margin_w, margin_c


@jit_inline
def _tilt_rate_targets(x, u, p):
    """The tilt rates (rad/s) the wing and canard servos head for: eq. (32)'s first-order
    ``(k U - delta) / tau`` of the saturated command, within the rate limits."""
    a0 = S.I_ACT0
    cmd_w = integrator.clip(p[P_KW] * integrator.clip(u[A_WING], 0.0, 1.0), p[P_WMIN], p[P_WMAX])
    cmd_c = integrator.clip(p[P_KC] * integrator.clip(u[A_CANARD], -1.0, 1.0), p[P_CMIN], p[P_CMAX])
    return (integrator.clip((cmd_w - x[a0]) / p[P_TW], -p[P_RMW], p[P_RMW]),
            integrator.clip((cmd_c - x[a0 + 1]) / p[P_TC], -p[P_RMC], p[P_RMC]))


@jit_inline
def _actuators(x, u, p, dx):
    """Actuators into dx: the tilt servos (rate states, module docstring) and the first-order
    surfaces (eq. 33); returns the tilt accelerations.  The motors' rows need the pack's voltage
    and are written by ``_wrench``."""
    a0 = S.I_ACT0
    rate_w, rate_c = _tilt_rate_targets(x, u, p)
    dddw = (rate_w - x[I_RW]) / p[P_AW]
    dddc = (rate_c - x[I_RW + 1]) / p[P_AC]
    dx[a0] = x[I_RW]
    dx[a0 + 1] = x[I_RW + 1]
    dx[I_RW] = dddw
    dx[I_RW + 1] = dddc
    for i in range(A_FLAP, A_M1):
        dx[a0 + i] = (p[P_KS] * integrator.clip(u[i], -1.0, 1.0) - x[a0 + i]) / p[P_TS]
    return dddw, dddc


@jit_inline
def _add_parallel_axis(j00, j11, j22, j01, j02, j12, i00, i11, i22, i01, i02, i12, m, rx, ry, rz):
    """``J + I + m (|r|^2 1 - r r^T)``: a body's own inertia (about its CG, in body axes) moved to
    the reference point by the parallel-axis theorem and added; symmetric, 6 components."""
    rr = rx * rx + ry * ry + rz * rz
    return (j00 + i00 + m * (rr - rx * rx), j11 + i11 + m * (rr - ry * ry), j22 + i22 + m * (rr - rz * rz),
            j01 + i01 - m * rx * ry, j02 + i02 - m * rx * rz, j12 + i12 - m * ry * rz)


@jit_inline
def derivatives_into(t, x, u, params, dx):
    """``dx = f(t, x, u)`` of the multi-body tilt-wing (time-invariant)."""
    p = params[0]
    dddw, dddc = _actuators(x, u, p, dx)
    fx, fy, fz, mx, my, mz, _, _, _, _, _, _, _, _, _ = _wrench(x, u, params, dx)
    a0 = S.I_ACT0
    w0, w1, w2 = x[10], x[11], x[12]
    ddw, ddc = dx[a0], dx[a0 + 1]
    cw, sw = math.cos(x[a0]), math.sin(x[a0])
    cc, sc = math.cos(x[a0 + 1]), math.sin(x[a0 + 1])
    M = p[P_M]
    (mw, rwx, rwy, rwz, vwx, vwz, awx, awz,
     w00, w11, w22, w01, w02, w12) = _group(p, P_MW, P_PW, P_SW, P_IW, cw, sw, ddw, dddw)
    (mc, rcx, rcy, rcz, vcx, vcz, acx, acz,
     c00, c11, c22, c01, c02, c12) = _group(p, P_MC, P_PC, P_SC, P_IC, cc, sc, ddc, dddc)
    # first moment and its derivatives
    sx = p[P_SFIX] + mw * rwx + mc * rcx
    sy = p[P_SFIX + 1] + mw * rwy + mc * rcy
    sz = p[P_SFIX + 2] + mw * rwz + mc * rcz
    sdx, sdz = mw * vwx + mc * vcx, mw * vwz + mc * vcz
    sax, saz = mw * awx + mc * acx, mw * awz + mc * acz
    # inertia about O
    f = P_IFIX
    j00, j11, j22 = p[f], p[f + 1], p[f + 2]
    j01, j02, j12 = p[f + 3], p[f + 4], p[f + 5]
    # fixed part's gyroscopic term before adding the groups
    hf0, hf1, hf2 = _symv(j00, j11, j22, j01, j02, j12, w0, w1, w2)
    g0, g1, g2 = _cross(w0, w1, w2, hf0, hf1, hf2)
    j00, j11, j22, j01, j02, j12 = _add_parallel_axis(j00, j11, j22, j01, j02, j12, w00, w11, w22,
                                                      w01, w02, w12, mw, rwx, rwy, rwz)
    j00, j11, j22, j01, j02, j12 = _add_parallel_axis(j00, j11, j22, j01, j02, j12, c00, c11, c22,
                                                      c01, c02, c12, mc, rcx, rcy, rcz)
    # linear row rhs
    c1x, c1y, c1z = _cross(w0, w1, w2, sx, sy, sz)
    t0, t1, t2 = _cross(w0, w1, w2, c1x, c1y, c1z)
    c2x, c2y, c2z = _cross(w0, w1, w2, sdx, 0.0, sdz)
    b10 = fx - (t0 + 2.0 * c2x + sax)
    b11 = fy - (t1 + 2.0 * c2y)
    b12 = fz - (t2 + 2.0 * c2z + saz)
    # angular row rhs
    e0, e1, e2 = _group_rhs(mw, rwx, rwy, rwz, vwx, vwz, awx, awz, w00, w11, w22, w01, w02, w12,
                            ddw, dddw, w0, w1, w2)
    k0, k1, k2 = _group_rhs(mc, rcx, rcy, rcz, vcx, vcz, acx, acz, c00, c11, c22, c01, c02, c12,
                            ddc, dddc, w0, w1, w2)
    b20 = mx - g0 - e0 - k0
    b21 = my - g1 - e1 - k1
    b22 = mz - g2 - e2 - k2
    # rotor spin: I_s lambda Omega_dot a + w_carrier x h
    i_s = p[P_IS]
    om = a0 + A_M1
    hw = i_s * (p[P_SPIN] * x[om] + p[P_SPIN + 1] * x[om + 1])
    hdw = i_s * (p[P_SPIN] * dx[om] + p[P_SPIN + 1] * dx[om + 1])
    hfr = i_s * (p[P_SPIN + 2] * x[om + 2] + p[P_SPIN + 3] * x[om + 3])
    hdf = i_s * (p[P_SPIN + 2] * dx[om + 2] + p[P_SPIN + 3] * dx[om + 3])
    q0, q1, q2 = _cross(w0, w1 + ddw, w2, hw * cw, 0.0, -hw * sw)
    b20 -= hdw * cw + q0
    b21 -= q1
    b22 -= -hdw * sw + q2
    q0, q1, q2 = _cross(w0, w1, w2, 0.0, 0.0, -hfr)
    b20 -= q0
    b21 -= q1
    b22 -= -hdf + q2
    # Schur complement: composite inertia about the composite CG
    iM = 1.0 / M
    ss = sx * sx + sy * sy + sz * sz
    a00 = j00 + (sx * sx - ss) * iM
    a11 = j11 + (sy * sy - ss) * iM
    a22 = j22 + (sz * sz - ss) * iM
    a01 = j01 + sx * sy * iM
    a02 = j02 + sx * sz * iM
    a12 = j12 + sy * sz * iM
    s0, s1, s2 = _cross(sx, sy, sz, b10, b11, b12)
    r0 = b20 - s0 * iM
    r1 = b21 - s1 * iM
    r2 = b22 - s2 * iM
    # symmetric 3x3 solve by cofactors
    k00 = a11 * a22 - a12 * a12
    k01 = a02 * a12 - a01 * a22
    k02 = a01 * a12 - a02 * a11
    k11 = a00 * a22 - a02 * a02
    k12 = a01 * a02 - a00 * a12
    k22 = a00 * a11 - a01 * a01
    idet = 1.0 / (a00 * k00 + a01 * k01 + a02 * k02)
    wd0 = (k00 * r0 + k01 * r1 + k02 * r2) * idet
    wd1 = (k01 * r0 + k11 * r1 + k12 * r2) * idet
    wd2 = (k02 * r0 + k12 * r1 + k22 * r2) * idet
    s0, s1, s2 = _cross(sx, sy, sz, wd0, wd1, wd2)
    ab0 = (b10 + s0) * iM
    ab1 = (b11 + s1) * iM
    ab2 = (b12 + s2) * iM
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    dx[0], dx[1], dx[2] = x[3], x[4], x[5]
    an0, an1, an2 = rot_b2n(qw, qx, qy, qz, ab0, ab1, ab2)
    dx[3], dx[4], dx[5] = an0, an1, an2 + p[S.ENV_G]
    dx[6], dx[7], dx[8], dx[9] = quat_derivative(qw, qx, qy, qz, w0, w1, w2)
    dx[10], dx[11], dx[12] = wd0, wd1, wd2


@jit
def step_n(x, u, params, dt, n, t0):
    """``n`` RK4 steps of ``dt`` s in place, commands ``u`` held (zero-order hold)."""
    nx = x.size
    k1, k2, k3, k4, xt = np.empty(nx), np.empty(nx), np.empty(nx), np.empty(nx), np.empty(nx)
    for s in range(n):
        t = t0 + s * dt
        derivatives_into(t, x, u, params, k1)
        integrator.stage(x, k1, 0.5 * dt, xt)
        derivatives_into(t + 0.5 * dt, xt, u, params, k2)
        integrator.stage(x, k2, 0.5 * dt, xt)
        derivatives_into(t + 0.5 * dt, xt, u, params, k3)
        integrator.stage(x, k3, dt, xt)
        derivatives_into(t + dt, xt, u, params, k4)
        integrator.finish(x, k1, k2, k3, k4, dt)


@jit
def composite_cg_B(x, params):
    """Composite CG of the nine bodies, body FRD from the main-body CG, m."""
    p = params[0]
    a0 = S.I_ACT0
    cw, sw = math.cos(x[a0]), math.sin(x[a0])
    cc, sc = math.cos(x[a0 + 1]), math.sin(x[a0 + 1])
    sx, sy, sz = p[P_SFIX], p[P_SFIX + 1], p[P_SFIX + 2]
    mw, mc = p[P_MW], p[P_MC]
    sx += mw * (p[P_PW] + cw * p[P_SW] + sw * p[P_SW + 2]) + mc * (p[P_PC] + cc * p[P_SC] + sc * p[P_SC + 2])
    sy += mw * (p[P_PW + 1] + p[P_SW + 1]) + mc * (p[P_PC + 1] + p[P_SC + 1])
    sz += (mw * (p[P_PW + 2] - sw * p[P_SW] + cw * p[P_SW + 2])
           + mc * (p[P_PC + 2] - sc * p[P_SC] + cc * p[P_SC + 2]))
    m = p[P_M]
    return sx / m, sy / m, sz / m


@jit
def outputs(t, x, u, params):
    """The ``state.OUT_*`` quantities at ``(t, x, u)``."""
    p = params[0]
    out = np.zeros(S.OUT_N)
    scratch = np.empty(x.size)
    _actuators(x, u, p, scratch)
    _, _, _, _, _, _, rho, p_elec, v_batt, i_batt, vx, vy, vz, m_w, m_c = _wrench(x, u, params, scratch)
    # specific force where the IMU sits, the main-body CG (not the composite CG, which moves
    # with the wing): inertial acceleration of O minus gravity, in body axes
    derivatives_into(t, x, u, params, scratch)
    sf = rot_n2b(x[6], x[7], x[8], x[9], scratch[3], scratch[4], scratch[5] - p[S.ENV_G])
    out[S.OUT_SF_B], out[S.OUT_SF_B + 1], out[S.OUT_SF_B + 2] = sf[0], sf[1], sf[2]
    vt = math.sqrt(vx * vx + vy * vy + vz * vz)
    out[S.OUT_AIRSPEED] = vt
    out[S.OUT_ALPHA] = math.atan2(vz, vx)
    out[S.OUT_BETA] = math.asin(vy / vt) if vt > 1e-9 else 0.0
    out[S.OUT_POWER] = p_elec
    out[S.OUT_BATT_V], out[S.OUT_BATT_A] = v_batt, i_batt
    cx, cy, cz = composite_cg_B(x, params)
    nx_, ny_, nz_ = rot_b2n(x[6], x[7], x[8], x[9], cx, cy, cz)
    out[S.OUT_CG_N], out[S.OUT_CG_N + 1], out[S.OUT_CG_N + 2] = x[0] + nx_, x[1] + ny_, x[2] + nz_
    out[S.OUT_RHO] = rho
    out[S.OUT_STALL_MARGIN], out[S.OUT_STALL_MARGIN + 1] = m_w, m_c
    return out


# ------------------------------------------------------------------------------------------------------------
# parameter file -> arrays

def inertia_tensor(c6) -> np.ndarray:
    """Tensor from Table 5 components [Ixx, Iyy, Izz, Ixy, Ixz, Iyz] (products int(xy dm): off-diagonal -Ixy)."""
    ixx, iyy, izz, ixy, ixz, iyz = c6
    return np.array([[ixx, -ixy, -ixz], [-ixy, iyy, -iyz], [-ixz, -iyz, izz]])


def rot_y(delta: float) -> np.ndarray:
    """Paper eq. (7): part frame -> FRD, tilt angle ``delta`` (90 deg: part x axis up)."""
    c, s = math.cos(delta), math.sin(delta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _sym6(J: np.ndarray) -> list[float]:
    return [J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2]]


def load_naca_table(path: Path = NACA_FILE) -> np.ndarray:
    """(2, 361) cl, cd on the 1-deg grid -180..180 from the packaged Sheldahl table."""
    lines = [ln for ln in Path(path).read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    rows = [ln.split(",")[:3] for ln in lines[1:]]
    data = np.array([[float(a), float(b), float(c)] for a, b, c in rows])
    grid = np.arange(-180.0, 181.0, 1.0)
    return np.vstack([np.interp(grid, data[:, 0], data[:, 1]), np.interp(grid, data[:, 0], data[:, 2])])


def stall_angle_rad(naca: np.ndarray) -> float:
    """The section's stall: the first positive angle on the 1-deg grid after which cl falls (the
    attached-flow maximum; Sheldahl 0.36e6: 10 deg, cl 0.98), rad."""
    cl = naca[0, 180:]
    i = 0
    while i + 1 < len(cl) and cl[i + 1] >= cl[i]:
        i += 1
    return math.radians(float(i))


def stall_angle_of_attack_rad(a_stall_section_rad: float, kappa1: float) -> float:
    """The strip's angle ``a_e`` at which its section stalls: ``a_e - a_i(a_e) = a_stall`` with the
    lifting-line induced angle ``a_i = (1 - kappa)/2 sin(2 a_e)`` of :func:`_panel_force` (bisection;
    ``a_e - a_i`` rises monotonically below 45 deg for ``1 - kappa < 1``), rad."""
    lo, hi = a_stall_section_rad, 0.25 * math.pi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if mid - 0.5 * kappa1 * math.sin(2.0 * mid) < a_stall_section_rad:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _helmbold(ar: float) -> float:
    return 2.0 * math.pi * ar / (2.0 + math.sqrt(ar * ar + 4.0))


def _lindenburg(ar: float) -> float:
    return 1.0 - 0.41 * (1.0 - math.exp(-17.0 / ar))


def canard_downwash(y0: float, y1: float, semi_span: float, gap: float, area: float, core: float = 0.05) -> float:
    """Downwash speed per (CL_c V) averaged over the wing strip y0..y1: horseshoe vortex of the canard.

    Elliptic loading: trailing vortices at +-s, s = (pi/4) b_c/2 (Anderson, Fundamentals of Aerodynamics, 5.3),
    circulation from Kutta-Joukowski ``L = rho V Gamma 2s`` so ``Gamma = CL V S_c / (4 s)``; at a point ``gap``
    behind the bound vortex and lateral ``y``: ``w = Gamma/(4 pi) [sum_trailing (1/d)(1 + gap/sqrt(gap^2 + d^2))
    + (1/gap) sum (d'/sqrt(gap^2 + d'^2))]`` (Biot-Savart, semi-infinite and bound segments), with a vortex core
    ``1/d -> d/(d^2 + core^2)``.  Downwash inside the canard span, upwash outside.
    """
    s = 0.25 * math.pi * semi_span
    ys = np.linspace(y0, y1, 41)
    w = np.zeros_like(ys)
    for side in (1.0, -1.0):
        d = side * s - ys                       # from the point to the vortex, signed (right vortex: s - y)
        r = np.sqrt(gap * gap + d * d)
        w += side * d / (d * d + core * core) * (1.0 + gap / r) + side * d / (gap * r)
    return float(np.mean(w) * area / (4.0 * s) / (4.0 * math.pi))


class Tiltwing(Vehicle):
    """The built-in ``tiltwing``: parameters from ``tiltwing.toml`` (or another file)."""

    name = "tiltwing"
    hover_trim_commands = ("motor_1", "motor_2", "motor_3", "motor_4")
    derivatives_into = derivatives_into
    step_n_impl = step_n
    outputs_impl = outputs

    @property
    def wingspan_m(self) -> float:
        """Tip to tip of the panels: ``2 max(|y| + span / 2)`` (span = area / chord), m."""
        pan = self.params[1]
        half = np.abs(pan[:, C_R + 1]) + 0.5 * pan[:, C_AREA] / pan[:, C_CHORD]
        return float(2.0 * half.max())

    def __init__(self, path: str | Path = DEFAULT_FILE):
        r = ParamReader(path)
        self.description = r.str("description") if "description" in r.values else ""
        if r.str("name") != "tiltwing":
            raise ConfigError(path, "name", "'tiltwing' (this file is for another vehicle)")
        parts = {}
        for name in PARTS:
            m = r.float(f"mass.{name}.mass_kg", 1e-6)
            pos = np.array(r.vec(f"mass.{name}.position_from_nose_m", 3))
            J = inertia_tensor(r.vec(f"mass.{name}.inertia_kg_m2", 6))
            if np.any(np.linalg.eigvalsh(J) <= 0):
                raise ConfigError(path, f"mass.{name}.inertia_kg_m2", "a positive definite inertia tensor")
            parts[name] = (m, pos, J)
        ref = parts["main_body"][1]

        def frd(pos_nose):   # nose-referenced (x aft, y right, z down) -> FRD from the main-body CG
            return np.array([ref[0] - pos_nose[0], pos_nose[1], pos_nose[2] - ref[2]])

        piv_w = frd(r.vec("geometry.wing_pivot_from_nose_m", 3))
        piv_c = frd(r.vec("geometry.canard_pivot_from_nose_m", 3))
        self.pivot_wing_B, self.pivot_canard_B = piv_w, piv_c
        R90 = rot_y(0.5 * math.pi)
        p = np.zeros(P_N)
        M = sum(v[0] for v in parts.values())
        p[P_M] = M
        # fixed group: main body + the non-spinning inertia of rotors 3-4 (own frame x = spin axis = up)
        Jf = parts["main_body"][2].copy()
        Sf = np.zeros(3)
        rot34 = []
        for name in ("rotor_3", "rotor_4"):
            m, pos, J = parts[name]
            rj = frd(pos)
            rot34.append(rj)
            Jf += R90 @ J @ R90.T + m * (rj @ rj * np.eye(3) - np.outer(rj, rj))
            Sf += m * rj
        p[P_IFIX:P_IFIX + 6] = _sym6(Jf)
        p[P_SFIX:P_SFIX + 3] = Sf

        def group(names, pivot):
            # positions at tilt 0 are the group-frame positions (R(0) = 1); inertia about the group CG
            mg = sum(parts[n][0] for n in names)
            rel = {n: frd(parts[n][1]) - pivot for n in names}
            sg = sum(parts[n][0] * rel[n] for n in names) / mg
            Jg = np.zeros((3, 3))
            for n in names:
                m, _, J = parts[n]
                d = rel[n] - sg
                Jg += J + m * (d @ d * np.eye(3) - np.outer(d, d))
            return mg, sg, Jg, rel

        mw, sw_, Jw, relw = group(("right_wing", "left_wing", "rotor_1", "rotor_2"), piv_w)
        mc, sc_, Jc, _ = group(("right_canard", "left_canard"), piv_c)
        p[P_MW], p[P_PW:P_PW + 3], p[P_SW:P_SW + 3], p[P_IW:P_IW + 6] = mw, piv_w, sw_, _sym6(Jw)
        p[P_MC], p[P_PC:P_PC + 3], p[P_SC:P_SC + 3], p[P_IC:P_IC + 6] = mc, piv_c, sc_, _sym6(Jc)
        p[P_R12:P_R12 + 3] = relw["rotor_1"]
        p[P_R12 + 3:P_R12 + 6] = relw["rotor_2"]
        p[P_R34:P_R34 + 3] = rot34[0]
        p[P_R34 + 3:P_R34 + 6] = rot34[1]
        for j in range(4):
            p[P_SPIN + j] = r.float(f"propulsion.spin_{j + 1}_nd", -1.0, 1.0)
        p[P_IS] = r.float("propulsion.spin_inertia_kg_m2", 0.0)
        p[P_D] = r.float("propulsion.prop_diameter_m", 0.01)
        p[P_KM] = r.float("propulsion.max_rotor_speed_rad_s", 1.0)
        p[P_TM] = r.float("propulsion.motor_time_constant_s", 1e-4)
        p[P_ETA] = r.float("propulsion.motor_esc_efficiency_nd", 0.05, 1.0)
        p[P_KSLIP] = r.float("propulsion.slipstream_factor_nd", 0.0, 1.0)
        p[P_V] = r.float("battery.voltage_V", 0.1)
        self.capacity_mAh = p[P_CAP] = r.float("battery.capacity_mAh", 1.0)
        p[P_CELLS] = r.float("battery.cells_nd", 1.0)
        p[P_RINT] = r.float("battery.internal_resistance_ohm", 0.0)
        self.nominal_voltage_V = p[P_V]
        p[P_P0] = r.float("battery.avionics_power_W", 0.0)
        a = "actuators."
        p[P_TW] = r.float(a + "wing_tilt_time_constant_s", 1e-4)
        p[P_KW] = r.float(a + "wing_tilt_gain_rad", 0.0)
        p[P_WMIN] = r.float(a + "wing_tilt_min_rad", -math.pi, math.pi)
        p[P_WMAX] = r.float(a + "wing_tilt_max_rad", p[P_WMIN], math.pi)
        p[P_TC] = r.float(a + "canard_tilt_time_constant_s", 1e-4)
        for rate, lag, tau, part in ((P_RMW, P_AW, P_TW, "wing"), (P_RMC, P_AC, P_TC, "canard")):
            p[rate] = r.float(a + f"{part}_tilt_rate_limit_rad_s", 1e-3)
            # tau_a <= tau / 4 keeps the servo's two poles real: no overshoot past a tilt stop
            p[lag] = r.float(a + f"{part}_tilt_acceleration_time_constant_s", 1e-4, 0.25 * p[tau])
        p[P_KC] = r.float(a + "canard_tilt_gain_rad", 0.0)
        p[P_CMIN] = r.float(a + "canard_tilt_min_rad", -math.pi, math.pi)
        p[P_CMAX] = r.float(a + "canard_tilt_max_rad", p[P_CMIN], math.pi)
        p[P_TS] = r.float(a + "surface_time_constant_s", 1e-4)
        p[P_KS] = r.float(a + "surface_gain_rad", 0.0, 1.2)
        p[P_CDA:P_CDA + 3] = r.vec("aero.body_drag_area_frd_m2", 3)
        p[P_KDAMP:P_KDAMP + 3] = r.vec("aero.body_rate_damping_frd_Nm_s", 3)
        cp = read_contact(r)
        p[P_CK], p[P_CC], p[P_MU], p[P_CT] = cp.k_N_m, cp.c_N_s_m, cp.mu, cp.ct_N_s_m
        p[P_SIGMA0], p[P_SIGMA1], p[P_TAU_B] = cp.sigma0_N_m, cp.sigma1_N_s_m, cp.tau_s
        p[P_REACH] = cp.reach_m
        naca = load_naca_table()
        pan = self._panels(r, naca, piv_w, piv_c, frd)
        act = (
            S.Actuator("wing_tilt", "rad", 0.0, 1.0, p[P_KW], p[P_TW]),
            S.Actuator("canard_tilt", "rad", -1.0, 1.0, p[P_KC], p[P_TC]),
            S.Actuator("flap", "rad", -1.0, 1.0, p[P_KS], p[P_TS]),
            S.Actuator("elevator", "rad", -1.0, 1.0, p[P_KS], p[P_TS]),
            S.Actuator("rudder", "rad", -1.0, 1.0, p[P_KS], p[P_TS]),
            S.Actuator("aileron_left", "rad", -1.0, 1.0, p[P_KS], p[P_TS]),
            S.Actuator("aileron_right", "rad", -1.0, 1.0, p[P_KS], p[P_TS]),
        ) + tuple(S.Actuator(f"motor_{j}", "rad/s", 0.0, 1.0, p[P_KM], p[P_TM]) for j in range(1, 5))
        self.control_map = read_control_map(r, act)
        self.ardupilot_map = read_ardupilot_map(r, act)
        r.check_all_used()
        params = (p, pan, naca, propeller.load_apc_table(), cp.points)
        super().__init__(path, act, params, M, cp, rate_states=("wing_tilt", "canard_tilt"), i_foot0=I_FOOT0)

    def tilt_rate_targets(self, x: np.ndarray, u: np.ndarray) -> tuple[float, float]:
        """The tilt rates (rad/s) the wing and canard servos are heading for at ``(x, u)``: the
        paper's first-order ``(k U - delta) / tau`` within the rate limits."""
        return _tilt_rate_targets(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(u, dtype=float),
                                  self.params[0])

    @staticmethod
    def _panels(r, naca, piv_w, piv_c, frd) -> np.ndarray:
        a_2d = r.float("aero.section_lift_slope_per_rad", 1.0)
        ars = {"wing": r.float("aero.wing_aspect_ratio_nd", 0.1), "canard": r.float("aero.canard_aspect_ratio_nd", 0.1),
               "fin": r.float("aero.fin_aspect_ratio_nd", 0.1)}
        kint = {"wing": r.float("aero.wing_body_interference_nd", 0.5, 3.0),
                "canard": r.float("aero.canard_body_interference_nd", 0.5, 3.0), "fin": 1.0}
        fc = r.float("aero.flap_chord_ratio_nd", 0.01, 0.9)
        k_eps = r.float("aero.downwash_factor_nd", 0.0, 2.0)
        cd0 = float(np.interp(0.0, np.arange(-180.0, 181.0), naca[1]))
        a_stall = stall_angle_rad(naca)
        ctrl = {"none": -1, "flap": A_FLAP, "elevator": A_ELEV, "rudder": A_RUD,
                "aileron_left": A_AIL_L, "aileron_right": A_AIL_R}
        rows = []
        for i in range(r.count("panel")):
            k = f"panel[{i}]."
            g = r.str(k + "group")
            if g not in ("wing", "canard", "fin"):
                raise ConfigError(r.path, k + "group", "'wing', 'canard' or 'fin'")
            surf = r.str(k + "surface")
            if surf not in ctrl:
                raise ConfigError(r.path, k + "surface", "one of " + ", ".join(ctrl))
            slip = r.str(k + "slipstream")
            if slip not in ("none", "rotor_1", "rotor_2") or (slip != "none" and g != "wing"):
                raise ConfigError(r.path, k + "slipstream", "'none', or 'rotor_1'/'rotor_2' on a wing panel")
            pos = frd(r.vec(k + "quarter_chord_from_nose_m", 3))
            if g == "wing":
                pos = pos - piv_w
            elif g == "canard":
                pos = pos - piv_c
            span = r.float(k + "span_m", 1e-4)
            chord = r.float(k + "chord_m", 1e-4)
            ar = ars[g]
            a3 = _helmbold(ar)
            tau, cmd = flap_theory(fc, a3) if surf != "none" else (0.0, 0.0)
            stall_a_e = stall_angle_of_attack_rad(a_stall, 1.0 - a3 / a_2d)
            row = [0.0] * C_N
            row[C_R:C_R + 3] = list(pos)
            row[C_GROUP] = {"fin": 0, "wing": 1, "canard": 2}[g]
            row[C_AREA] = span * chord
            row[C_CHORD] = chord
            row[C_KAP1] = 1.0 - a3 / a_2d
            row[C_FL] = _lindenburg(ar)
            row[C_KINT1] = kint[g] - 1.0
            row[C_CTRL] = ctrl[surf]
            # rudder: positive = trailing edge left (-y), i.e. away from the fin's normal +y
            row[C_CSIGN] = -1.0 if surf == "rudder" else 1.0
            row[C_TAU] = tau
            row[C_CMD] = cmd
            row[C_SLIP] = {"none": -1, "rotor_1": 0, "rotor_2": 1}[slip]
            row[C_CD0] = cd0
            row[C_ASTALL] = stall_a_e
            rows.append(row)
        pan = np.array(rows)
        can = pan[:, C_GROUP] == 2
        if np.any(can):
            s_c = pan[can, C_AREA].sum()
            pan[can, C_DW] = pan[can, C_AREA] / s_c
            semi = float(np.max(np.abs(pan[can, C_R + 1]) + 0.5 * pan[can, C_AREA] / pan[can, C_CHORD]))
            gap = float(np.linalg.norm(piv_w - piv_c))
            for i in np.flatnonzero(pan[:, C_GROUP] == 1):
                half = 0.5 * pan[i, C_AREA] / pan[i, C_CHORD]
                pan[i, C_DW] = k_eps * canard_downwash(pan[i, C_R + 1] - half, pan[i, C_R + 1] + half,
                                                       semi, gap, s_c)
        order = np.argsort(-(pan[:, C_GROUP] == 2).astype(float), kind="stable")   # canard first
        return np.ascontiguousarray(pan[order])

    # --- helpers for tests and tools (not on the hot path) ---
    def composite_cg_B(self, x: np.ndarray) -> np.ndarray:
        return np.array(composite_cg_B(np.ascontiguousarray(x, dtype=float), self.params))
