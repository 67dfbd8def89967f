"""Two-motor flying-wing tailsitter (inputs motor_left, motor_right, elevon_left, elevon_right).

Rigid body with constant inertia ``J`` (``Ixz`` allowed) and two counter-rotating rotors whose
angular momentum is carried explicitly:

* ``dp_N/dt = v_N``; ``dv_N/dt = R(q) F_B / m + [0, 0, g]``            (Newton, NED)
* ``dq/dt = 1/2 q (x) [0, w_B]``                                       (seed eq. 9)
* ``J dw_B/dt = M_B - w_B x (J w_B + h_B) - dh_B/dt``, ``h_B = sum s_i I_r Omega_i e_x``
  (Euler's equation of airframe + spinning rotors; seed eq. 6 without rotors)
* ``dOmega_i/dt = (Omega_max min(u_i, V/V_nom) - Omega_i)/tau_m``; ``ddelta_j/dt = (delta_max u_j - delta_j)/tau_s``
* ``P_elec = sum(Q_i Omega_i)/eta + P_0`` from the pack (:mod:`.battery`: terminal voltage ``V``
  under that load, ``dQ/dt = I / 3.6`` mAh/s, ``dE/dt = P_elec`` J/s).

``F_B`` and ``M_B`` hold everything but gravity: strip aerodynamics (:mod:`.aero`) with the
propeller slipstream over the inboard strips, propeller thrust and torque from the APC table
with the axial inflow of each rotor (:mod:`.propeller`), body drag, rate damping and ground
contact (:mod:`.contact`).  The specific force an accelerometer measures is ``F_B/m``.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from .jit import jit, jit_inline

from . import aero, battery, contact, integrator, propeller
from . import state as S
from .atmosphere import RHO0_KG_M3, isa
from .frames import quat_derivative, rot_b2n, rot_n2b
from .errors import ConfigError
from .params import ParamReader
from .vehicle import Vehicle, read_ardupilot_map, read_contact, read_control_map

DEFAULT_FILE = Path(__file__).with_name("tailsitter.toml")

# vehicle scalars, after the environment slots
P_MASS = S.ENV_N
P_J = P_MASS + 1            # 9, row-major
P_JINV = P_J + 9            # 9
P_PROP_D = P_JINV + 9
P_ROTOR_I = P_PROP_D + 1
P_KSLIP = P_ROTOR_I + 1
P_BATT_V = P_KSLIP + 1
P_ETA = P_BATT_V + 1
P_P0 = P_ETA + 1
P_CDA = P_P0 + 1            # 3
P_KW = P_CDA + 3            # 3
P_CK = P_KW + 3
P_CC = P_CK + 1
P_MU = P_CC + 1
P_CT = P_MU + 1
P_TAU_M = P_CT + 1
P_TAU_S = P_TAU_M + 1
P_OMEGA_MAX = P_TAU_S + 1
P_DELTA_MAX = P_OMEGA_MAX + 1
P_PROP_R = P_DELTA_MAX + 1  # 2 x 3 rotor hub positions
P_SPIN = P_PROP_R + 6       # 2 spin directions (+1: rotation vector along +x_B)
P_TAU_EL = P_SPIN + 2       # 2 elevon lift effectiveness (shared by that elevon's strips)
P_REACH = P_TAU_EL + 2      # largest distance of a contact point from the CG, m
P_CAP = P_REACH + 1         # battery capacity, mAh
P_CELLS = P_CAP + 1         # cells in series
P_RINT = P_CELLS + 1        # pack internal resistance, ohm
P_SIGMA0 = P_RINT + 1       # feet: bristle stiffness, N/m
P_SIGMA1 = P_SIGMA0 + 1     # feet: bristle damping, N s/m
P_TAU_B = P_SIGMA1 + 1      # feet: bristle relaxation time constant, s
P_N = P_TAU_B + 1

# actuator order: motor_left, motor_right, elevon_left, elevon_right
N_ACT = 4
I_FOOT0 = S.I_ACT0 + N_ACT  # the feet's bristle deflections (north, east per foot) follow the actuators


@jit_inline
def _wrench(x, u, params, dx):
    """Forces/moments (body) without gravity; also writes the actuator and charge derivatives.

    Returns ``(F_B[3], M_B[3], h_x, rho, P_elec, V_batt, I_batt, v_rel_B[3])`` where ``h_x`` is the rotors' net
    angular momentum along ``x_B`` (kg m^2/s), ``M_B`` already includes the reaction ``-dh/dt``
    and ``v_rel_B`` is the CG's velocity relative to the air.
    """
    p, seg, table, pts = params
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    # the body's rates relative to the air (angular turbulence): everything below is aerodynamic
    w0 = x[S.I_W0] - p[S.ENV_GUST_W]
    w1 = x[S.I_W0 + 1] - p[S.ENV_GUST_W + 1]
    w2 = x[S.I_W0 + 2] - p[S.ENV_GUST_W + 2]
    rho = p[S.ENV_RHO]
    if rho < 0.0:
        rho = isa(p[S.ENV_ALT0] - x[2])[2]
    vx, vy, vz = rot_n2b(qw, qx, qy, qz, x[3] - p[S.ENV_WIND], x[4] - p[S.ENV_WIND + 1], x[5] - p[S.ENV_WIND + 2])

    # servos: first-order lags to saturated commands (the motors below, once the pack's voltage is known)
    a0 = S.I_ACT0
    tau_s, d_max = p[P_TAU_S], p[P_DELTA_MAX]
    for i in range(2):
        dx[a0 + 2 + i] = (d_max * integrator.clip(u[2 + i], -1.0, 1.0) - x[a0 + 2 + i]) / tau_s

    fx = fy = fz = mx = my = mz = 0.0
    diam = p[P_PROP_D]
    disk = 0.25 * math.pi * diam * diam
    slip0 = 0.0
    slip1 = 0.0
    h_x = 0.0
    shaft_w = 0.0
    for i in range(2):
        om = x[a0 + i]
        ry, rz = p[P_PROP_R + 3 * i + 1], p[P_PROP_R + 3 * i + 2]  # hub x: no moment arm for thrust along x
        v_ax = vx + w1 * rz - w2 * ry  # inflow along +x_B at the hub
        thrust, torque, power = propeller.prop_thrust_torque(om, v_ax, rho, diam, table)
        s = p[P_SPIN + i]
        fx += thrust
        my += rz * thrust
        mz -= ry * thrust
        mx -= s * torque          # aerodynamic drag torque on the rotor reaches the airframe
        h_x += s * p[P_ROTOR_I] * om
        shaft_w += max(power, 0.0)
        # slipstream far-wake speed increment, actuator-disk momentum theory
        slip = 0.0
        if thrust > 0.0 and rho > 0.0:
            v0 = max(v_ax, 0.0)
            vi = -0.5 * v0 + math.sqrt(0.25 * v0 * v0 + thrust / (2.0 * rho * disk))
            slip = 2.0 * vi * p[P_KSLIP]
        if i == 0:
            slip0 = slip
        else:
            slip1 = slip
    p_elec = shaft_w / p[P_ETA] + p[P_P0]
    v_batt, i_batt = battery.pack_operating_point(x[S.I_CHARGE], p[P_CAP], p[P_CELLS], p[P_RINT], p_elec)
    dx[S.I_CHARGE] = i_batt / 3.6
    dx[S.I_ENERGY] = p_elec
    om_cap = battery.available_speed_fraction(v_batt, p[P_BATT_V])
    hdot_x = 0.0
    for i in range(2):
        dx[a0 + i] = (p[P_OMEGA_MAX] * min(integrator.clip(u[i], 0.0, 1.0), om_cap) - x[a0 + i]) / p[P_TAU_M]
        hdot_x += p[P_SPIN + i] * p[P_ROTOR_I] * dx[a0 + i]
    mx -= hdot_x

    # all strips of one elevon share its effectiveness tau: sin/cos of tau*delta once per elevon
    d_l, d_r = x[a0 + 2], x[a0 + 3]
    sdl, cdl = math.sin(p[P_TAU_EL] * d_l), math.cos(p[P_TAU_EL] * d_l)
    sdr, cdr = math.sin(p[P_TAU_EL + 1] * d_r), math.cos(p[P_TAU_EL + 1] * d_r)
    sfl, cfl, sfr, cfr = math.sin(d_l), math.cos(d_l), math.sin(d_r), math.cos(d_r)
    for k in range(seg.shape[0]):
        flap = seg[k, aero.SEG_FLAP]
        if flap < 0:
            fl, sd, cd, sf, cf = 0.0, 0.0, 1.0, 0.0, 1.0
        elif flap == 0:
            fl, sd, cd, sf, cf = d_l, sdl, cdl, sfl, cfl
        else:
            fl, sd, cd, sf, cf = d_r, sdr, cdr, sfr, cfr
        pr = seg[k, aero.SEG_PROP]
        sl = 0.0 if pr < 0 else (slip0 if pr == 0 else slip1)
        f = aero.segment_wrench(seg, k, vx, vy, vz, w0, w1, w2, rho, fl, sd, cd, sf, cf, sl, 1.0, 0.0, 0.0)
        fx += f[0]
        fy += f[1]
        fz += f[2]
        mx += f[3]
        my += f[4]
        mz += f[5]

    vmag = math.sqrt(vx * vx + vy * vy + vz * vz)
    hq = 0.5 * rho * vmag
    fx -= hq * p[P_CDA] * vx
    fy -= hq * p[P_CDA + 1] * vy
    fz -= hq * p[P_CDA + 2] * vz
    kd = rho / RHO0_KG_M3  # the damping is aerodynamic: it scales with density
    mx -= kd * p[P_KW] * w0
    my -= kd * p[P_KW + 1] * w1
    mz -= kd * p[P_KW + 2] * w2

    c = contact.contact_wrench(x, pts, p[P_REACH], p[P_CK], p[P_CC], p[P_MU], p[P_CT],
                               p[P_SIGMA0], p[P_SIGMA1], p[P_TAU_B], I_FOOT0, dx)
    fx += c[0]
    fy += c[1]
    fz += c[2]
    mx += c[3]
    my += c[4]
    mz += c[5]
    return fx, fy, fz, mx, my, mz, h_x, rho, p_elec, v_batt, i_batt, vx, vy, vz, slip0, slip1


@jit_inline
def derivatives_into(t, x, u, params, dx):
    """``dx = f(t, x, u)`` for the tailsitter (time-invariant; ``t`` kept for the interface)."""
    p = params[0]
    fx, fy, fz, mx, my, mz, h_x, _, _, _, _, _, _, _, _, _ = _wrench(x, u, params, dx)
    qw, qx, qy, qz = x[6], x[7], x[8], x[9]
    m = p[P_MASS]
    dx[0], dx[1], dx[2] = x[3], x[4], x[5]
    ax, ay, az = rot_b2n(qw, qx, qy, qz, fx / m, fy / m, fz / m)
    dx[3], dx[4], dx[5] = ax, ay, az + p[S.ENV_G]
    w0, w1, w2 = x[S.I_W0], x[S.I_W0 + 1], x[S.I_W0 + 2]
    dx[6], dx[7], dx[8], dx[9] = quat_derivative(qw, qx, qy, qz, w0, w1, w2)
    # total angular momentum of airframe (J w) and rotors (h along x)
    J = P_J
    Lx = p[J] * w0 + p[J + 1] * w1 + p[J + 2] * w2 + h_x
    Ly = p[J + 3] * w0 + p[J + 4] * w1 + p[J + 5] * w2
    Lz = p[J + 6] * w0 + p[J + 7] * w1 + p[J + 8] * w2
    rx = mx - (w1 * Lz - w2 * Ly)
    ry = my - (w2 * Lx - w0 * Lz)
    rz = mz - (w0 * Ly - w1 * Lx)
    Ji = P_JINV
    dx[10] = p[Ji] * rx + p[Ji + 1] * ry + p[Ji + 2] * rz
    dx[11] = p[Ji + 3] * rx + p[Ji + 4] * ry + p[Ji + 5] * rz
    dx[12] = p[Ji + 6] * rx + p[Ji + 7] * ry + p[Ji + 8] * rz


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
def outputs(t, x, u, params):
    """The ``state.OUT_*`` quantities at ``(t, x, u)``."""
    p = params[0]
    out = np.zeros(S.OUT_N)
    scratch = np.empty(x.size)
    fx, fy, fz, _, _, _, _, rho, p_elec, v_batt, i_batt, vx, vy, vz, slip0, slip1 = _wrench(x, u, params, scratch)
    m = p[P_MASS]
    out[S.OUT_SF_B], out[S.OUT_SF_B + 1], out[S.OUT_SF_B + 2] = fx / m, fy / m, fz / m
    vt = math.sqrt(vx * vx + vy * vy + vz * vz)
    out[S.OUT_AIRSPEED] = vt
    out[S.OUT_ALPHA] = math.atan2(vz, vx)
    out[S.OUT_BETA] = math.asin(vy / vt) if vt > 1e-9 else 0.0
    out[S.OUT_POWER] = p_elec
    out[S.OUT_CG_N], out[S.OUT_CG_N + 1], out[S.OUT_CG_N + 2] = x[0], x[1], x[2]
    out[S.OUT_RHO] = rho
    out[S.OUT_BATT_V], out[S.OUT_BATT_A] = v_batt, i_batt
    # one lifting surface, the wing: it is also the "fore" surface of the slot pair
    seg = params[1]
    w0, w1, w2 = x[S.I_W0] - p[S.ENV_GUST_W], x[S.I_W0 + 1] - p[S.ENV_GUST_W + 1], x[S.I_W0 + 2] - p[S.ENV_GUST_W + 2]
    margin = math.pi
    for k in range(seg.shape[0]):
        pr = seg[k, aero.SEG_PROP]
        sl = 0.0 if pr < 0 else (slip0 if pr == 0 else slip1)
        margin = min(margin, aero.segment_stall_margin(seg, k, vx, vy, vz, w0, w1, w2, sl, 1.0, 0.0, 0.0))
    out[S.OUT_STALL_MARGIN] = out[S.OUT_STALL_MARGIN + 1] = margin
    return out


def _unit(v) -> list[float]:
    n = math.sqrt(sum(c * c for c in v))
    return [c / n for c in v]


class Tailsitter(Vehicle):
    """The built-in ``tailsitter``: parameters from ``tailsitter.toml`` (or another file)."""

    name = "tailsitter"
    hover_trim_commands = ("motor_left", "motor_right")
    derivatives_into = derivatives_into
    step_n_impl = step_n
    outputs_impl = outputs

    @property
    def wingspan_m(self) -> float:
        """Tip to tip of the strips: ``2 max(|y| + |e_s . y_B| span / 2)`` (span = area / chord along
        the span axis ``e_s = e_n x e_c``: a fin's height does not count), m."""
        seg = self.params[1]
        ec, en = seg[:, aero.SEG_EC:aero.SEG_EC + 3], seg[:, aero.SEG_EN:aero.SEG_EN + 3]
        es_y = np.abs(np.cross(en, ec)[:, 1])
        half = np.abs(seg[:, aero.SEG_R + 1]) + 0.5 * es_y * seg[:, aero.SEG_AREA] / seg[:, aero.SEG_CHORD]
        return float(2.0 * half.max())

    def __init__(self, path: str | Path = DEFAULT_FILE):
        r = ParamReader(path)
        self.description = r.str("description") if "description" in r.values else ""
        if r.str("name") != "tailsitter":
            raise ConfigError(path, "name", "'tailsitter' (this file is for another vehicle)")
        m = r.float("mass.mass_kg", 1e-3)
        ixx, iyy, izz = (r.float(f"mass.{k}_kg_m2", 1e-9) for k in ("ixx", "iyy", "izz"))
        ixz = r.float("mass.ixz_kg_m2")
        J = np.array([[ixx, 0.0, -ixz], [0.0, iyy, 0.0], [-ixz, 0.0, izz]])
        if np.any(np.linalg.eigvalsh(J) <= 0):
            raise ConfigError(path, "mass.ixz_kg_m2", "an inertia tensor that is positive definite")
        p = np.zeros(P_N)
        p[P_MASS] = m
        p[P_J:P_J + 9] = J.ravel()
        p[P_JINV:P_JINV + 9] = np.linalg.inv(J).ravel()
        p[P_PROP_D] = r.float("propulsion.prop_diameter_m", 0.01)
        p[P_ROTOR_I] = r.float("propulsion.rotor_inertia_kg_m2", 0.0)
        p[P_KSLIP] = r.float("propulsion.slipstream_factor_nd", 0.0, 1.0)
        p[P_OMEGA_MAX] = r.float("propulsion.max_rotor_speed_rad_s", 1.0)
        p[P_TAU_M] = r.float("propulsion.motor_time_constant_s", 1e-4)
        p[P_ETA] = r.float("propulsion.motor_esc_efficiency_nd", 0.05, 1.0)
        for i, side in enumerate(("left", "right")):
            p[P_PROP_R + 3 * i:P_PROP_R + 3 * i + 3] = r.vec(f"propulsion.hub_{side}_frd_m", 3)
            p[P_SPIN + i] = r.float(f"propulsion.spin_{side}_nd", -1.0, 1.0)
        p[P_BATT_V] = r.float("battery.voltage_V", 0.1)
        capacity = r.float("battery.capacity_mAh", 1.0)
        p[P_CAP] = capacity
        p[P_CELLS] = r.float("battery.cells_nd", 1.0)
        p[P_RINT] = r.float("battery.internal_resistance_ohm", 0.0)
        p[P_P0] = r.float("battery.avionics_power_W", 0.0)
        p[P_DELTA_MAX] = r.float("elevons.max_deflection_rad", 0.0, 1.2)
        p[P_TAU_S] = r.float("elevons.servo_time_constant_s", 1e-4)
        p[P_CDA:P_CDA + 3] = r.vec("body.drag_area_frd_m2", 3)
        p[P_KW:P_KW + 3] = r.vec("body.rate_damping_frd_Nm_s", 3)
        cp = read_contact(r)
        p[P_CK], p[P_CC], p[P_MU], p[P_CT] = cp.k_N_m, cp.c_N_s_m, cp.mu, cp.ct_N_s_m
        p[P_SIGMA0], p[P_SIGMA1], p[P_TAU_B] = cp.sigma0_N_m, cp.sigma1_N_s_m, cp.tau_s
        p[P_REACH] = cp.reach_m
        seg = np.array([self._segment(r, i) for i in range(r.count("segment"))])
        for j in range(2):
            taus = {row[aero.SEG_TAU] for row in seg if row[aero.SEG_FLAP] == j}
            if len(taus) > 1:
                raise ConfigError(path, "segment[*].flap_chord_ratio_nd",
                                  "one flap chord ratio and aspect ratio for all strips of an elevon")
            p[P_TAU_EL + j] = taus.pop() if taus else 0.0
        self.capacity_mAh = capacity
        self.nominal_voltage_V = p[P_BATT_V]
        act = (
            S.Actuator("motor_left", "rad/s", 0.0, 1.0, p[P_OMEGA_MAX], p[P_TAU_M]),
            S.Actuator("motor_right", "rad/s", 0.0, 1.0, p[P_OMEGA_MAX], p[P_TAU_M]),
            S.Actuator("elevon_left", "rad", -1.0, 1.0, p[P_DELTA_MAX], p[P_TAU_S]),
            S.Actuator("elevon_right", "rad", -1.0, 1.0, p[P_DELTA_MAX], p[P_TAU_S]),
        )
        self.control_map = read_control_map(r, act)
        self.ardupilot_map = read_ardupilot_map(r, act)
        r.check_all_used()
        params = (p, seg, propeller.load_apc_table(), cp.points)
        super().__init__(path, act, params, m, cp, i_foot0=I_FOOT0)

    @staticmethod
    def _segment(r: ParamReader, i: int) -> list[float]:
        k = f"segment[{i}]."
        row = [0.0] * aero.SEG_NCOL
        row[aero.SEG_R:aero.SEG_R + 3] = r.vec(k + "quarter_chord_frd_m", 3)
        ec = _unit(r.vec(k + "chord_axis_frd_nd", 3))
        en = _unit(r.vec(k + "normal_axis_frd_nd", 3))
        if abs(sum(a * b for a, b in zip(ec, en))) > 1e-9:
            raise ConfigError(r.path, k + "normal_axis_frd_nd", "a normal perpendicular to the chord axis")
        row[aero.SEG_EC:aero.SEG_EC + 3] = ec
        row[aero.SEG_EN:aero.SEG_EN + 3] = en
        chord = r.float(k + "chord_m", 1e-4)
        span = r.float(k + "span_m", 1e-4)
        ar = r.float(k + "aspect_ratio_nd", 0.1)
        cla = 2.0 * math.pi * ar / (2.0 + math.sqrt(ar * ar + 4.0))  # Helmbold (DATCOM 4.1.3.2)
        row[aero.SEG_CHORD] = chord
        row[aero.SEG_AREA] = chord * span
        row[aero.SEG_CLA] = cla
        row[aero.SEG_CD0] = r.float(k + "cd0_nd", 0.0)
        row[aero.SEG_CD90] = 1.98 * (1.0 - 0.41 * (1.0 - math.exp(-17.0 / ar)))  # Lindenburg / SIH kn
        a_stall = r.float(k + "stall_angle_rad", 0.05, 1.5)
        row[aero.SEG_SSTALL] = math.sin(a_stall)
        row[aero.SEG_WSTALL] = math.cos(a_stall) * r.float(k + "stall_width_rad", 1e-3, 0.5)
        row[aero.SEG_KIND] = 1.0 / (math.pi * r.float(k + "oswald_nd", 0.3, 1.0) * ar)
        fc = r.float(k + "flap_chord_ratio_nd", 0.0, 0.9)
        flap = r.str(k + "flap")
        if flap not in ("none", "elevon_left", "elevon_right"):
            raise ConfigError(r.path, k + "flap", "'none', 'elevon_left' or 'elevon_right'")
        tau, cmd = aero.flap_theory(fc, cla) if fc > 0 else (0.0, 0.0)
        row[aero.SEG_TAU] = tau
        row[aero.SEG_CMD] = cmd
        row[aero.SEG_FLAPC] = fc
        row[aero.SEG_FLAP] = {"none": -1, "elevon_left": 0, "elevon_right": 1}[flap]
        slip = r.str(k + "slipstream")
        if slip not in ("none", "motor_left", "motor_right"):
            raise ConfigError(r.path, k + "slipstream", "'none', 'motor_left' or 'motor_right'")
        row[aero.SEG_PROP] = {"none": -1, "motor_left": 0, "motor_right": 1}[slip]
        return row
