"""Built-in tilt-wing controller: trim corridor, gain-scheduled LQR and the paper's reference scheduler.

Daud Filho & Belo (2023) ("the paper"), sections 4-6, made into an :class:`sitl.controllers.ActuatorSource`.
See ``docs/tiltwing_transition.md`` for the design, the weights and the comparison with the paper's Table 2.

Trim corridor (paper section 4): level flight at 100 m, heading north, speeds 0..20 m/s by 0.1 and 21..30 by 1.
Lateral states, rates, rudder, ailerons zero; flap and elevator 0 (not used for trim); rotor pairs symmetric
(rotor 1 = rotor 2, rotor 3 = rotor 4: with the quad-X spins the lateral equations then vanish identically).
Unknowns: pitch theta, wing tilt, canard tilt, wing-rotor speed, front-rotor speed; 3 longitudinal equations
(u_dot, w_dot, q_dot).  Two extra conditions per stage:

* hover (U = 0): theta = 0, canard 90 deg (the paper's hover), wing 90 deg -> square in (omega_w, omega_f);
* region 1 (0 < U < ``U_raise``): theta = 0 (main-body angle of attack 0, the paper's first region) and
  canard 5 deg -> square in (wing tilt, omega_w, omega_f), solved by ``scipy.optimize.root`` (hybrid Powell);
* region 2 (U >= ``U_raise`` = 16.7 m/s, where the paper's wing reaches its maximum lift and the canard is
  raised): minimum electrical power over (theta <= 0, canard >= 5 deg) subject to the three equations (SLSQP),
  then polished by the square root solve in (wing tilt, omega_w, omega_f) with theta and canard held, so
  eq. (43) ends below 1e-20 (a point counts as trimmed below the paper's 1e-10).  Two continuation branches: upwards from U_raise (raised canard) and downwards
  from the 30 m/s optimum (wing-borne, taken down to ``wingborne_from_m_s`` = 22 m/s, before its fold
  where the wing reaches its maximum lift); each speed
  takes the lower-power valid one.

Every point starts from the previous one (continuation).  The paper's Nelder-Mead on eq. (43) is measured
against the root solve in :func:`solver_comparison`.

Linearisation: central differences of ``vehicle.derivatives`` in reduced coordinates
``z = (u, v, w, p, q, r, phi, theta, psi, h, actuator states)`` (body-axis velocities from v_N through the
quaternion, ZYX Euler angles), actuator states included (the rotor lag 0.098 s and tilt lag 0.52 s are
inside the bandwidth the attitude loop needs, so they are designed for, not neglected).  Rotors and ailerons
in symmetric/antisymmetric pairs; the symmetric ones go to the longitudinal model, the antisymmetric ones to
the lateral model (an exact decoupling at a symmetric trim point).
"""
from __future__ import annotations

import bisect
import math
import time

import numpy as np

from vehicle_models import state as S
from vehicle_models.frames import euler_to_quat, quat_to_dcm, quat_to_euler, rot_n2b

from .. import status
from . import cache
from .linear import lqr
from .setpoints import Schedule

# --------------------------------------------------------------------------------------------------------------
# settings (all of them enter the cache key)

SETTINGS = {
    "version": 5,
    "altitude_m": 100.0,
    "U_raise_m_s": 16.7,            # region 2 from here (paper: wing at max lift, canard raised)
    "canard_start_deg": 5.0,        # canard at the start of the transition (paper)
    "theta_max_deg": 0.0,           # region 2: main-body alpha <= 0 (paper: negative body alpha)
    "theta_min_deg": -15.0,
    "front_rotor_min_frac": 0.2,    # trims keep the front rotors >= 20 % of max speed (authority both ways)
    # a point trims when eq. (43) is below the paper's requirement; the polish reaches ~1e-27, but
    # a threshold at the round-off floor (it was 1e-20) let one machine's last bits decide whether
    # the wing-borne branch reaches 22 m/s (591 W raised-canard trim instead of 327 W wing-borne)
    "trim_cost_max": 1e-10,
    # the wing-borne branch is taken from this speed up: below it the continuation runs into the
    # branch's fold (the wing at its maximum lift), where whether the local solver still converges
    # is decided by round-off (1e-12 of one drag area moved the branch end from 22 to 18.6 m/s)
    "wingborne_from_m_s": 22.0,
    "cruise_starts": [[0.0, 5.0, 12.0, 0.7, 0.35], [0.0, 12.0, 15.0, 0.9, 0.5], [-4.0, 20.0, 8.0, 0.9, 0.5]],
    "stage2_from_m_s": 2.0,         # Table 3: surfaces active from 2.0 m/s
    # Bryson's rule: maximum acceptable deviations
    "max_long": {"u": 1.0, "w": 0.5, "q": 0.2, "theta": 0.02, "h": 0.5},
    "max_lat": {"v": 0.5, "p": 0.2, "r": 0.2, "phi": 0.05, "psi": 0.1},
    "max_act_state": 1.0,           # actuator states (rad, or rad/s / 1000): nearly free
    "max_cmd": {"motor": 0.15, "surface": 0.5, "canard": 0.111},
    # region 1 crosses the stall break of the wing's slipstream strips (4.4-6.6 m/s; no level trim
    # keeps them attached past ~4.4 m/s, whatever theta and the canard): the plant's tangents change
    # sign within a gust's speed, so a point's gains must hold every model within robust_window_m_s
    # of its speed (region 1 only).  A point's own LQR is kept where the closed loop of every such
    # model has its poles left of robust_abscissa_max (1/s); elsewhere the LQR design (over the
    # weight scalings, the input sets and the window's models) with the least worst-case abscissa
    # (docs/controller.md, cause 3; the first one that only met the bound was too sluggish for the
    # scheduler's settling gates in turbulence)
    "robust_window_m_s": 1.0,
    "robust_abscissa_max": -0.3,
    "robust_scales_qr": [[1.0, 1.0], [10.0, 1.0], [1.0, 0.1], [10.0, 0.1]],
    "robust_inputs_long": [["Uc", "Uf", "Ue", "Uw_s", "Uf_s"], ["Uc", "Ue", "Uw_s", "Uf_s"],
                           ["Uc", "Uw_s", "Uf_s"], ["Ue", "Uw_s", "Uf_s"]],
    "robust_inputs_lat": [["Ur", "Ua_d", "Uw_d", "Uf_d"], ["Ur", "Uw_d", "Uf_d"], ["Ur", "Ua_d", "Uf_d"],
                          ["Ur", "Uf_d"]],
    "robust_model_stride": 2,
    # the channels so designed: the lateral one (the falls were yaw departures); the longitudinal
    # robust designs (the least worst-case abscissa, -0.56/s at 3.9 m/s) pitched the vehicle +-40 deg
    # at 3.9 m/s in light turbulence (a limit cycle with the rotors saturated) where its own LQR flew
    "robust_channels": ["lat"],
}

KIND = "tiltwing_lqr"


def corridor_speeds() -> np.ndarray:
    """0..20 m/s by 0.1 m/s, then 21..30 m/s by 1 m/s (paper section 4): 211 points."""
    return np.round(np.concatenate([np.arange(0.0, 20.0 + 1e-9, 0.1), np.arange(21.0, 30.0 + 1e-9, 1.0)]), 6)


# indices into the reduced state z and the transformed inputs
Z_NAMES = ["u", "v", "w", "p", "q", "r", "phi", "theta", "psi", "h",
           "dw", "dc", "df", "de", "dr", "da_s", "da_d", "ow_s", "ow_d", "of_s", "of_d"]
V_NAMES = ["Uw", "Uc", "Uf", "Ue", "Ur", "Ua_s", "Ua_d", "Uw_s", "Uw_d", "Uf_s", "Uf_d"]
ZI = {n: i for i, n in enumerate(Z_NAMES)}
VI = {n: i for i, n in enumerate(V_NAMES)}
LONG_Z = [ZI[n] for n in ("u", "w", "q", "theta", "h", "dw", "dc", "df", "de", "ow_s", "of_s")]
LAT_Z = [ZI[n] for n in ("v", "p", "r", "phi", "psi", "dr", "da_d", "ow_d", "of_d")]
LONG_V2 = [VI[n] for n in ("Uc", "Uf", "Ue", "Uw_s", "Uf_s")]
LAT_V2 = [VI[n] for n in ("Ur", "Ua_d", "Uw_d", "Uf_d")]
LONG_V1 = [VI[n] for n in ("Uw_s", "Uf_s")]
LAT_V1 = [VI[n] for n in ("Uw_d", "Uf_d")]

# input transform: actuator commands u (vehicle order) = T_U @ v
T_U = np.zeros((11, 11))
T_U[0, 0] = T_U[1, 1] = T_U[2, 2] = T_U[3, 3] = T_U[4, 4] = 1.0
T_U[5, 5], T_U[5, 6] = 1.0, 1.0      # aileron_left = a_s + a_d
T_U[6, 5], T_U[6, 6] = 1.0, -1.0     # aileron_right = a_s - a_d
T_U[7, 7], T_U[7, 8] = 1.0, 1.0      # motor_1 (wing right) = w_s + w_d
T_U[8, 7], T_U[8, 8] = 1.0, -1.0     # motor_2 (wing left)
T_U[9, 9], T_U[9, 10] = 1.0, 1.0     # motor_3 (front right)
T_U[10, 9], T_U[10, 10] = 1.0, -1.0  # motor_4 (front left)


# --------------------------------------------------------------------------------------------------------------
# trim

class _TrimModel:
    """Fast residuals of level flight (preallocated arrays, the jitted right-hand side called directly)."""

    def __init__(self, vehicle, altitude_m: float):
        self.v = vehicle
        self.f = type(vehicle).derivatives_into
        self.params = vehicle.params
        self.k = np.array([a.scale for a in vehicle.actuators])
        self.x = np.zeros(vehicle.n_states)
        self.x[2] = -altitude_m
        self.u = np.zeros(len(vehicle.actuators))
        self.dx = np.empty(vehicle.n_states)
        self.nfev = 0

    def set(self, U, th, dw, dc, ww, wf):
        x, u, k = self.x, self.u, self.k
        x[3] = U
        x[6], x[8] = math.cos(0.5 * th), math.sin(0.5 * th)
        x[7] = x[9] = 0.0
        a0 = S.I_ACT0
        x[a0], x[a0 + 1] = dw, dc
        x[a0 + 7] = x[a0 + 8] = ww
        x[a0 + 9] = x[a0 + 10] = wf
        u[0], u[1] = dw / k[0], dc / k[1]
        u[7] = u[8] = ww / k[7]
        u[9] = u[10] = wf / k[9]
        return x, u

    def acc(self, U, th, dw, dc, ww, wf) -> np.ndarray:
        """(u_dot, v_dot, w_dot, p_dot, q_dot, r_dot): body-axis accelerations (w = 0) of eq. (43)."""
        x, u = self.set(U, th, dw, dc, ww, wf)
        self.f(0.0, x, u, self.params, self.dx)
        self.nfev += 1
        d = self.dx
        c, s = math.cos(th), math.sin(th)
        return np.array([c * d[3] - s * d[5], d[4], s * d[3] + c * d[5], d[10], d[11], d[12]])

    def cost(self, *a) -> float:
        r = self.acc(*a)
        return float(r @ r)

    def power(self, *a) -> float:
        x, u = self.set(*a)
        return float(self.v.outputs(0.0, x, u)[S.OUT_POWER])


def _square_solve(tm: _TrimModel, U, th, dc, z0):
    """(wing tilt, omega_w, omega_f) for given theta and canard: scipy root (hybrid Powell)."""
    from scipy.optimize import root
    sc = np.array([1.0, 1000.0, 1000.0])

    def f(y):
        r = tm.acc(U, th, y[0], dc, y[1] * 1000.0, y[2] * 1000.0)
        return np.array([r[0], r[2], r[4]])
    s = root(f, np.asarray(z0) / sc, method="hybr", options={"xtol": 1e-14})
    return s.x * sc


def _region2(tm: _TrimModel, U, z0, st, kmax):
    """Minimum power over (theta, canard) with the three longitudinal equations as constraints (SLSQP)."""
    from scipy.optimize import minimize
    D = math.radians

    def unpack(z):
        return U, z[0], z[1], z[2], z[3] * 1000.0, z[4] * 1000.0

    def g(z):
        r = tm.acc(*unpack(z))
        return np.array([r[0], r[2], r[4]])

    p0 = tm.power(*unpack(z0))

    def P(z):
        return tm.power(*unpack(z)) / p0
    bounds = [(D(st["theta_min_deg"]), D(st["theta_max_deg"])), (0.0, 0.5 * math.pi),
              (D(st["canard_start_deg"]), D(60.0)), (0.05, kmax / 1000.0),
              (st["front_rotor_min_frac"] * kmax / 1000.0, kmax / 1000.0)]
    s = minimize(P, z0, method="SLSQP", constraints=[{"type": "eq", "fun": g}], bounds=bounds,
                 options={"ftol": 1e-10, "maxiter": 200})
    return s.x


def _region2_point(tm, U, z, st, kmax):
    """Region-2 trim from the neighbour ``z`` (theta, dw, dc, ww, wf), or None if it does not trim."""
    zs = _region2(tm, U, np.array([z[0], z[1], z[2], z[3] / 1000.0, z[4] / 1000.0]), st, kmax)
    y = _square_solve(tm, U, zs[0], zs[2], [zs[1], zs[3] * 1000.0, zs[4] * 1000.0])
    zn = np.array([zs[0], y[0], zs[2], y[1], y[2]])
    lo = st["front_rotor_min_frac"] * kmax * 0.999
    if tm.cost(U, *zn) > st["trim_cost_max"] or not (0.0 <= zn[1] <= 0.5 * math.pi) or zn[4] < lo or zn[3] > kmax:
        return None
    return zn


def trim_corridor(vehicle, settings: dict = SETTINGS) -> dict[str, np.ndarray]:
    """The level-flight trim points (module docstring): arrays speed, theta, u (commands), x (states), j, power."""
    st = settings
    tm = _TrimModel(vehicle, st["altitude_m"])
    kmax = float(tm.k[7])
    D = math.radians
    speeds = corridor_speeds()
    n = len(speeds)
    out_th, out_u, out_x = np.zeros(n), np.zeros((n, 11)), np.zeros((n, vehicle.n_states))
    out_j, out_p = np.zeros(n), np.zeros(n)
    zs_all = np.zeros((n, 5))
    # hover
    y = _square_solve_hover(tm)
    zs_all[0] = [0.0, 0.5 * math.pi, 0.5 * math.pi, y[0], y[1]]      # theta, dw, dc, ww, wf
    z = zs_all[0]
    i2 = int(np.searchsorted(speeds, st["U_raise_m_s"] - 1e-9))
    for i in range(1, i2):                       # region 1, upwards from hover
        status.progress("tilt-wing trim corridor, level trims", i, n)
        dc = D(st["canard_start_deg"])
        y = _square_solve(tm, speeds[i], 0.0, dc, [z[1], z[3], z[4]])
        z = zs_all[i] = [0.0, y[0], dc, y[1], y[2]]
    # region 2: downwards from the top speed (its minimum-power point from a few starts), continuation
    best, zt = None, None
    for g in st["cruise_starts"]:
        zg = _region2(tm, speeds[-1], np.array([D(g[0]), D(g[1]), D(g[2]), g[3], g[4]]), st, kmax)
        yg = _square_solve(tm, speeds[-1], zg[0], zg[2], [zg[1], zg[3] * 1000.0, zg[4] * 1000.0])
        zg = np.array([zg[0], yg[0], zg[2], yg[1], yg[2]])
        pg = tm.power(speeds[-1], *zg)
        if tm.cost(speeds[-1], *zg) < st["trim_cost_max"] and (best is None or pg < best):
            best, zt = pg, zg
    down = {}
    z = zt
    i_wb = int(np.searchsorted(speeds, st["wingborne_from_m_s"] - 1e-9))
    for i in range(n - 1, max(i2, i_wb) - 1, -1):   # the wing-borne branch, downwards to its first speed
        zn = _region2_point(tm, speeds[i], z, st, kmax)
        if zn is None:
            break
        z = down[i] = zn
    z = zs_all[i2 - 1]
    for i in range(i2, n):                       # the raised-canard branch, upwards from U_raise
        zn = _region2_point(tm, speeds[i], z, st, kmax) if (i not in down or i - 1 not in down) else None
        if zn is not None:
            z = zn
        if zn is None or (i in down and tm.power(speeds[i], *down[i]) < tm.power(speeds[i], *zn)):
            z = down[i]
        zs_all[i] = z
    for i, U in enumerate(speeds):
        z = zs_all[i]
        x, u = tm.set(U, *z)
        out_th[i] = z[0]
        out_u[i] = u
        out_x[i] = x
        out_j[i] = tm.cost(U, *z)
        out_p[i] = tm.power(U, *z)
    return {"speed": speeds, "theta": out_th, "u": out_u, "x": out_x, "j": out_j, "power": out_p}


def slipstream_stall_margin(vehicle, x: np.ndarray, u: np.ndarray) -> float:
    """The least stall margin (rad) over the wing's strips in a rotor's slipstream at ``(x, u)``: the
    vehicle's own ``OUT_STALL_MARGIN`` (wing) with the other panels' stall angles out of reach."""
    from vehicle_models.tiltwing import C_ASTALL, C_GROUP, C_SLIP
    pan = vehicle.params[1].copy()
    pan[(pan[:, C_GROUP] != 1) | (pan[:, C_SLIP] < 0), C_ASTALL] = 10.0
    params = (vehicle.params[0], pan) + tuple(vehicle.params[2:])
    return float(type(vehicle).outputs_impl(0.0, x, u, params)[S.OUT_STALL_MARGIN])


def _square_solve_hover(tm):
    from scipy.optimize import root

    def f(y):
        r = tm.acc(0.0, 0.0, 0.5 * math.pi, 0.5 * math.pi, y[0] * 1000.0, y[1] * 1000.0)
        return np.array([r[2], r[4]])
    s = root(f, [0.8, 0.8], method="hybr", options={"xtol": 1e-14})
    return s.x * 1000.0


def solver_comparison(vehicle, speeds=(0.1, 5.0, 12.0, 16.6), settings: dict = SETTINGS,
                      cold: bool = False) -> list[dict]:
    """Nelder-Mead on eq. (43) (the paper's sequential simplex) vs the root solve, region-1 points.

    Both start from the same guess: the trim of the corridor point 0.1 m/s below (the continuation step),
    or with ``cold`` the hover trim (no continuation).
    """
    from scipy.optimize import minimize
    st = settings
    tm = _TrimModel(vehicle, st["altitude_m"])
    dc = math.radians(st["canard_start_deg"])
    y = _square_solve_hover(tm)
    prev = {0.0: np.array([0.5 * math.pi, y[0], y[1]])}
    rows = []
    grid = corridor_speeds()
    z = prev[0.0]
    want = set(np.round(speeds, 6))
    for U in grid[1:]:
        if U > max(speeds) + 1e-9:
            break
        if U in want:
            sc = np.array([1.0, 1000.0, 1000.0])
            tm.nfev = 0
            t0 = time.perf_counter()
            g0 = prev[0.0] if cold else z
            s = minimize(lambda q, U=U: tm.cost(U, 0.0, q[0], dc, q[1] * 1000.0, q[2] * 1000.0), g0 / sc,
                         method="Nelder-Mead",
                         options={"xatol": 1e-12, "fatol": 1e-22, "maxiter": 20000, "maxfev": 20000})
            t_nm, f_nm, n_nm = time.perf_counter() - t0, float(s.fun), tm.nfev
            tm.nfev = 0
            t0 = time.perf_counter()
            yr = _square_solve(tm, U, 0.0, dc, g0)
            t_rt, n_rt = time.perf_counter() - t0, tm.nfev
            f_rt = tm.cost(U, 0.0, yr[0], dc, yr[1], yr[2])
            rows.append({"U": float(U), "nm_time_s": t_nm, "nm_cost": f_nm, "nm_nfev": n_nm,
                         "root_time_s": t_rt, "root_cost": f_rt, "root_nfev": n_rt})
        z = _square_solve(tm, U, 0.0, dc, z)
    return rows


# --------------------------------------------------------------------------------------------------------------
# linearisation in reduced coordinates

def reduced_model(vehicle, x0: np.ndarray, u0: np.ndarray, theta0: float):
    """``(F, z0, v0)``: ``z_dot = F(z, v)`` in the reduced coordinates (module docstring) at a trim point."""
    f = type(vehicle).derivatives_into
    params = vehicle.params
    n = vehicle.n_states
    Tinv = np.linalg.inv(T_U)
    U0 = float(np.hypot(x0[3], x0[4]))
    vB0 = np.array([U0 * math.cos(theta0), 0.0, U0 * math.sin(theta0)])
    a0 = S.I_ACT0
    na = len(vehicle.actuators)
    act0 = x0[a0:a0 + na]
    z0 = np.zeros(21)
    z0[0:3] = vB0
    z0[7] = theta0
    z0[9] = -x0[2]
    z0[10:21] = Tinv @ act0          # same transform as the inputs (states in physical units)
    v0 = Tinv @ u0
    dx = np.empty(n)

    def F(z, v):
        q = euler_to_quat(z[6], z[7], z[8])
        R = quat_to_dcm(q)
        x = np.zeros(n)
        x[2] = -z[9]
        x[3:6] = R @ z[0:3]
        x[6:10] = q
        x[10:13] = z[3:6]
        x[a0:a0 + na] = T_U @ z[10:21]
        u = T_U @ v
        # the design model's tilt servos are the paper's first order: each rate state at the rate
        # the servo is heading for (its own lag, 0.05 s, is far outside the loop's bandwidth)
        x[a0 + na:a0 + na + 2] = vehicle.tilt_rate_targets(x, u)      # the feet's states after: 0 (in the air)
        f(0.0, x, u, params, dx)
        out = np.empty(21)
        w = z[3:6]
        a = R.T @ dx[3:6]
        ub, vb, wb = z[0], z[1], z[2]
        out[0] = a[0] - (w[1] * wb - w[2] * vb)
        out[1] = a[1] - (w[2] * ub - w[0] * wb)
        out[2] = a[2] - (w[0] * vb - w[1] * ub)
        out[3:6] = dx[10:13]
        phi, th = z[6], z[7]
        p, qq, r = w
        out[6] = p + math.tan(th) * (qq * math.sin(phi) + r * math.cos(phi))
        out[7] = qq * math.cos(phi) - r * math.sin(phi)
        out[8] = (qq * math.sin(phi) + r * math.cos(phi)) / math.cos(th)
        out[9] = -x[5]
        out[10:21] = Tinv @ dx[a0:a0 + na]
        return out
    return F, z0, v0


def _steps():
    hz = np.full(21, 1e-5)
    hz[ZI["h"]] = 1e-3
    for n in ("ow_s", "ow_d", "of_s", "of_d"):
        hz[ZI[n]] = 1e-2
    hv = np.full(11, 1e-6)
    return hz, hv


def _weights(names, maxdev, st):
    q = []
    for nm in names:
        m = maxdev.get(nm)
        if m is None:
            m = st["max_act_state"] * (1000.0 if nm.startswith("o") else 1.0)
        q.append(1.0 / (m * m))
    return np.diag(q)


def _rweights(vnames, st):
    r = []
    for nm in vnames:
        if nm.startswith(("Uw_", "Uf_")):
            m = st["max_cmd"]["motor"]
        elif nm == "Uc":
            m = st["max_cmd"]["canard"]
        else:
            m = st["max_cmd"]["surface"]
        r.append(1.0 / (m * m))
    return np.diag(r)


def gain_tables(vehicle, corridor: dict, settings: dict = SETTINGS) -> dict[str, np.ndarray]:
    """LQR at every trim point: K_long (n, 5, 11) and K_lat (n, 4, 9) on the transformed inputs.

    Stage 1 (U < 2.0 m/s, Table 3) uses only the rotor inputs: the surface rows of K are zero there.
    In region 1 (stage 2) a point's gains are chosen to hold the models of its neighbours too
    (:func:`_robust_gains`; ``robust_long``, ``robust_lat`` flag the points whose own LQR did not).  Also returns the
    closed-loop poles of each point's own model (complex, padded with nan) and ``worst_long``,
    ``worst_lat``: the largest real part of a closed-loop pole over the models within the window.
    """
    st = settings
    n = len(corridor["speed"])
    sp = corridor["speed"]
    Kl, Kt = np.zeros((n, 5, 11)), np.zeros((n, 4, 9))
    El = np.full((n, 11), np.nan + 0j)
    Et = np.full((n, 9), np.nan + 0j)
    ln = [Z_NAMES[i] for i in LONG_Z]
    tn = [Z_NAMES[i] for i in LAT_Z]
    Ql = _weights(ln, st["max_long"], st)
    Qt = _weights(tn, st["max_lat"], st)
    models = {"long": [], "lat": []}
    for i in range(n):
        status.progress("tilt-wing LQR gains", i + 1, n)
        A, B = _design_model(vehicle, corridor, i)
        models["long"].append((A[np.ix_(LONG_Z, LONG_Z)], B[np.ix_(LONG_Z, LONG_V2)]))
        models["lat"].append((A[np.ix_(LAT_Z, LAT_Z)], B[np.ix_(LAT_Z, LAT_V2)]))
        stage2 = sp[i] >= st["stage2_from_m_s"] - 1e-9
        vl, vt = (LONG_V2, LAT_V2) if stage2 else (LONG_V1, LAT_V1)
        Kl[i] = _lqr_rows(*models["long"][i], Ql, st, [LONG_V2.index(j) for j in vl], LONG_V2)
        Kt[i] = _lqr_rows(*models["lat"][i], Qt, st, [LAT_V2.index(j) for j in vt], LAT_V2)
    worst = {"long": np.zeros(n), "lat": np.zeros(n)}
    robust = {"long": np.zeros(n, dtype=bool), "lat": np.zeros(n, dtype=bool)}
    for name, K, Q, v2 in (("long", Kl, Ql, LONG_V2), ("lat", Kt, Qt, LAT_V2)):
        sets = [[v2.index(VI[nm]) for nm in s] for s in st["robust_inputs_" + name]]
        for i in range(n):
            nb = robust_window(sp, i, st)
            worst[name][i] = _worst_abscissa(models[name], nb, K[i])
            stage1 = sp[i] < st["stage2_from_m_s"] - 1e-9
            if name not in st["robust_channels"] or len(nb) == 1 or stage1 \
                    or worst[name][i] <= st["robust_abscissa_max"]:
                continue
            K[i], worst[name][i] = _robust_gains(models[name], i, nb, Q, st, sets, v2)
            robust[name][i] = True
    for i in range(n):
        El[i] = np.linalg.eigvals(models["long"][i][0] - models["long"][i][1] @ Kl[i])
        Et[i] = np.linalg.eigvals(models["lat"][i][0] - models["lat"][i][1] @ Kt[i])
    return {"K_long": Kl, "K_lat": Kt, "poles_long": El, "poles_lat": Et,
            "worst_long": worst["long"], "worst_lat": worst["lat"],
            "robust_long": robust["long"], "robust_lat": robust["lat"]}


def _design_model(vehicle, corridor: dict, i: int) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of the reduced model (all 21 states, all 11 transformed inputs) at corridor point ``i``."""
    from .linear import jacobians
    hz, hv = _steps()
    F, z0, v0 = reduced_model(vehicle, corridor["x"][i], corridor["u"][i], corridor["theta"][i])
    return jacobians(F, z0, v0, hz, hv)


def robust_window(speeds: np.ndarray, i: int, settings: dict = SETTINGS) -> list[int]:
    """The corridor points whose models point ``i``'s gains must hold: region 1 (below ``U_raise``)
    within ``robust_window_m_s`` of its speed; a region-2 point: itself."""
    st = settings
    u_r = st["U_raise_m_s"] - 1e-9
    if speeds[i] >= u_r:
        return [i]
    w = st["robust_window_m_s"] + 1e-9
    return [j for j in range(len(speeds)) if speeds[j] < u_r and abs(speeds[j] - speeds[i]) <= w]


def _lqr_rows(A, B, Q, st, cols: list[int], v2: list[int], q_scale=1.0, r_scale=1.0) -> np.ndarray:
    """LQR on the inputs ``cols`` (indices into ``v2``), as a full-width gain (other rows zero)."""
    K = np.zeros((len(v2), A.shape[0]))
    k, _, _ = lqr(A, B[:, cols], Q * q_scale, _rweights([V_NAMES[v2[j]] for j in cols], st) * r_scale)
    K[cols] = k
    return K


def _worst_abscissa(models: list, nb: list[int], K: np.ndarray) -> float:
    """The largest real part of a pole of ``A_j - B_j K`` over the models ``nb``."""
    return max(float(np.max(np.linalg.eigvals(models[j][0] - models[j][1] @ K).real)) for j in nb)


def _robust_gains(models: list, i: int, nb: list[int], Q, st, sets: list[list[int]], v2: list[int]):
    """``(K, worst)``: of the LQR designs on the window's models (every ``robust_model_stride``-th,
    nearest first) with each input set and weight scaling, the one with the least worst-case
    abscissa over the models ``nb`` (the first of equals)."""
    best = (math.inf, None)
    k = st["robust_model_stride"]
    cands = sorted((j for j in nb if (j - i) % k == 0), key=lambda j: (abs(j - i), j))
    for qs, rs in st["robust_scales_qr"]:
        for cols in sets:
            for c in cands:
                try:
                    K = _lqr_rows(*models[c], Q, st, cols, v2, qs, rs)
                except (ValueError, np.linalg.LinAlgError):
                    continue
                w = _worst_abscissa(models, nb, K)
                if w < best[0]:
                    best = (w, K)
    return best[1], best[0]


def build_tables(vehicle, settings: dict = SETTINGS) -> tuple[dict, dict]:
    """``(corridor, gains)``, cached on disk by a hash of ``vehicle.params`` (wind zeroed) and the settings."""
    def build():
        t0 = time.perf_counter()
        cor = trim_corridor(vehicle, settings)
        t1 = time.perf_counter()
        g = gain_tables(vehicle, cor, settings)
        t2 = time.perf_counter()
        out = {"c_" + k: v for k, v in cor.items()}
        out.update({"g_" + k: v for k, v in g.items()})
        out["build_times_s"] = np.array([t1 - t0, t2 - t1])
        return out
    # trims are air-relative: built (and keyed) with the environment's wind set to zero, so a scenario's wind
    # neither corrupts the corridor nor forces a rebuild; the controller subtracts the wind itself
    env = vehicle.params[0]
    wind = env[S.ENV_WIND:S.ENV_WIND + 3].copy()
    env[S.ENV_WIND:S.ENV_WIND + 3] = 0.0
    try:
        arr, was = cache.cached(vehicle.params, settings, KIND, build)
    finally:
        env[S.ENV_WIND:S.ENV_WIND + 3] = wind
    cor = {k[2:]: v for k, v in arr.items() if k.startswith("c_")}
    g = {k[2:]: v for k, v in arr.items() if k.startswith("g_")}
    g["build_times_s"] = arr["build_times_s"]
    g["was_cached"] = was
    return cor, g


# --------------------------------------------------------------------------------------------------------------
# the controller

#: paper Table 1 thresholds: eps1..eps5 must be below, eps6 above
EPS_TH = (8.0, 0.1, 0.1, 6.0, 1.0, 0.5)
#: paper Table 2 (time s, horizontal distance m, energy mAh) and Fig. 7 cruise power
PAPER_TABLE2 = {"0_30": (125.0, 1530.0, 1635.0), "30_0": (125.0, 1469.0, 1644.0)}
PAPER_CRUISE_POWER_W = 263.7
SETTLE_SPEED_M_S = 1.0          # end of the transition: target index reached and eps1 below this
CANARD_AUTH_RAD = math.radians(10.0)


def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class TiltwingController:
    """Gain-scheduled LQR with the paper's reference scheduler (Fig. 9); an ``ActuatorSource``.

    Setpoints (time schedules): ``speed`` m/s (picks the target trim index), ``altitude`` m above the NED
    origin, ``heading`` in rad from north (``sitl.control.builtin`` converts the scenario's degrees).  The
    trims are flown along the heading; a heading change is a flat turn (no coordinated-turn reference).

    ``ramp_m_s2`` (None: the paper's scheduler) makes the trim index follow a speed reference ramped
    at that rate instead of stepping on the settling gates (the built-in autopilot's transitions in
    seconds, :mod:`sitl.autopilot.guidance`); ``hover_target`` (N, E m, set by a guidance layer) adds a
    velocity towards it at the hover trim.

    ``hold_ground`` (set by a guidance layer, which flies position over the ground): the hover's
    velocity reference is over the ground, ``v_hover - w`` through the air whichever trim is
    flown; the trim index follows the speed setpoint (a travel's, over the ground) plus ``vw``, the
    mean head wind along the heading setpoint (>= 0, rate limited at ``vw_rate_m_s2``): hovering
    over a point in a wind is flight through the air at that speed; and the wing tilt, which the
    paper's design schedules with the index and never feeds back, gets a PI on the speed over the
    ground along the heading (:meth:`_tilt_feedback`).  Without it, on the corridor's slipstream
    stall break (4.5-6 m/s, where the trims' wing tilt rises with speed, 65 -> 80 deg) the speed at
    a fixed tilt runs away, and the travel's forward speed overshoots its stopping law (the robust
    lateral gains hold it more weakly): the calm waypoint mission's RTL circled home at 8.7 m.
    Off (the paper's scheduler, the scenario runs), a hover holds its air-relative trim and drifts
    with the wind.  ``windy`` (``hold_ground`` in a mean wind of ``WIND_HOVER_M_S`` or more) is
    the guidance's cue to weathervane.

    The paper's gates (Table 1: eps1 velocity, eps2 rates, eps3 attitude, eps4 altitude, eps5
    acceleration against the trim's) read each signed disturbance low-passed over
    ``gate_tau_s`` (0.5 s) before the norm: the gates ask whether the closed loop has settled after
    the last switch, and a gust's zero-mean response is not a loop that has not settled.  Read
    instantaneously, light turbulence's rates and the body-axis acceleration (``omega x v`` alone
    is 1 m/s^2 at 27 m/s for 0.04 rad/s of pitch rate) held the index for tens of seconds; in calm
    air the filter moves the 0 -> 30 m/s transition from 108.3 to 109.0 s.  ``reschedule_m_s``
    (6 m/s; the calm transitions lag their index by at most 3.5 m/s): when the speed flown through
    the air (relative to the mean wind, low-passed as the gates are) is that far from the index's
    trim, the index goes to the trim nearest the speed flown (``reschedules`` in :meth:`stats`): a
    gust-made upset at the 5.5 m/s trim slowed the vehicle to 1.5 m/s, far outside the trim's
    linearisation, and it tumbled for 100 s at that index (30 -> 0 m/s, 8 m/s cross wind,
    moderate turbulence); re-scheduled, it recovers on the trim it flies at.
    """

    WIND_HOVER_M_S = 1.0
    GATE_TAU_S = 0.5
    RESCHEDULE_M_S = 6.0

    def __init__(self, vehicle, speed: Schedule, altitude: Schedule, heading: Schedule,
                 physics_rate_hz: int, control_rate_hz: int = 250, ramp_m_s2: float | None = None):
        if physics_rate_hz % control_rate_hz:
            raise ValueError("physics_rate_hz must be a multiple of control_rate_hz")
        self.vehicle = vehicle
        self.ramp = ramp_m_s2
        self.u_ref = 0.0
        # hover target (north, east) m or None: set by a guidance layer (sitl.autopilot); at the
        # hover trim a velocity towards it, k_hover (d) at most hover_speed_m_s, is the reference
        self.hover_target: tuple[float, float] | None = None
        self.hover_speed_m_s, self.hover_accel_m_s2, self.k_hover_per_s = 2.0, 1.0, 0.4
        self.ki_hover_per_s2 = 0.05
        self.hold_ground, self.windy = False, False
        self.hover_cross_max_m_s = 5.0
        self.hover_cross_min_m_s, self.k_cross_per_s = 1.0, 0.2
        self.vw, self.vw_rate_m_s2 = 0.0, 1.0
        self.k_tilt_p, self.k_tilt_i, self.tilt_i_max, self.tilt_i = 0.2, 0.1, 0.2, 0.0
        self.tilt_fb_max = 0.25
        self.gate_tau_s = self.GATE_TAU_S
        self.reschedule_m_s = self.RESCHEDULE_M_S
        self._hv = [0.0, 0.0]
        self._hi = [0.0, 0.0]
        self.log_columns: list[str] = ["eps1", "eps2", "eps3", "eps4", "eps5", "eps6", "U_index", "U_ref_m_s"]
        self.speed, self.altitude, self.heading = speed, altitude, heading
        self.period_steps = physics_rate_hz // control_rate_hz
        self.dt = 1.0 / control_rate_hz
        self.corridor, self.gains = build_tables(vehicle)
        c, g = self.corridor, self.gains
        self.speeds = c["speed"]
        self.n = len(self.speeds)
        self.speed_list = [float(a) for a in self.speeds]
        self.max_speed_m_s = float(self.speeds[-1])  # the corridor's top: faster setpoints are refused
        self._sched = [speed, altitude, heading]
        self.theta0 = c["theta"].astype(float)
        self.u0 = c["u"].astype(float)
        self.theta0_l = [float(a) for a in self.theta0]
        self.u0_l = self.u0.tolist()
        a0 = S.I_ACT0
        self.act0 = c["x"][:, a0:a0 + len(vehicle.actuators)].astype(float)
        self.act0_l = self.act0.tolist()
        self.K_long = np.ascontiguousarray(g["K_long"])
        self.K_lat = np.ascontiguousarray(g["K_lat"])
        self.lo = np.array([a.cmd_min for a in vehicle.actuators])
        self.hi = np.array([a.cmd_max for a in vehicle.actuators])
        self.kc = vehicle.actuators[1].scale
        self.canard_auth = CANARD_AUTH_RAD / self.kc
        self.lo_l, self.hi_l = self.lo.tolist(), self.hi.tolist()
        self.zl = [0.0] * 11
        self.zt = [0.0] * 9
        self.u = [0.0] * 11
        self.eps = [0.0] * 6
        self.i = 0
        self.wind = [0.0, 0.0, 0.0]
        self.t_switch = 0.0
        self.vb_prev = None
        self._gate = [0.0] * 14
        self._reset_stats()

    # --- helpers ---
    def _index_of(self, U):
        sp = self.speed_list
        k = bisect.bisect_left(sp, U)
        if k <= 0:
            return 0
        if k >= self.n:
            return self.n - 1
        return k if sp[k] - U < U - sp[k - 1] else k - 1

    def _reset_stats(self):
        self.t_first = None
        self.t_end = None
        self.start_x = None
        self.end_x = None
        self.max_alt_err = 0.0
        self.max_beta = 0.0
        self.i_start = None
        self.n_switch = 0
        self.n_reschedule = 0

    def _head_wind(self, psi: float) -> float:
        """The mean wind against heading ``psi`` (rad), m/s, within [0, the corridor's top]."""
        hw = -(self.wind[0] * math.cos(psi) + self.wind[1] * math.sin(psi))
        return min(max(hw, 0.0), self.max_speed_m_s)

    def _hover_velocity_B(self, x: list, psi_sp: float, u0: float) -> tuple[float, float, float]:
        """The velocity reference towards ``hover_target`` in body axes (m/s), beyond the trim's own:
        ``k_hover`` times the horizontal distance, at most ``hover_speed_m_s``, its change limited to
        ``hover_accel_m_s2`` (``windy``: across the heading at most ``k_cross_per_s`` times the
        distance across, within ``hover_cross_min_m_s``-``hover_cross_max_m_s``); with
        ``hold_ground`` over the ground, the wind and the trim's air-relative ``u0`` m/s along
        ``psi_sp`` taken out."""
        tn, te = self.hover_target
        dn, de = tn - x[0], te - x[1]
        # proportional on the distance, plus an integral (at most 1 m/s): the hover trim's LQR
        # follows a forward velocity weakly
        hi = self._hi
        hi[0] = min(max(hi[0] + self.ki_hover_per_s2 * dn * self.dt, -1.0), 1.0)
        hi[1] = min(max(hi[1] + self.ki_hover_per_s2 * de * self.dt, -1.0), 1.0)
        dn, de = self.k_hover_per_s * dn + hi[0], self.k_hover_per_s * de + hi[1]
        d = math.hypot(dn, de)
        s = min(self.hover_speed_m_s, d)
        wn, we = (s * dn / d, s * de / d) if d > 1e-6 else (0.0, 0.0)
        if self.windy:
            # across the nose at most k_cross times the distance across (within hover_cross_min/max):
            # at 4.5 m/s of head wind a 5 m/s sideways reference swung the hover +-15 m about a
            # point 10 m across, yawing +-38 deg; a flat 2 m/s took 40-135 s to cross 70-220 m
            c, sn = math.cos(psi_sp), math.sin(psi_sp)
            a, b = wn * c + we * sn, -wn * sn + we * c
            dc = abs(-(tn - x[0]) * sn + (te - x[1]) * c)
            lim_c = min(max(self.k_cross_per_s * dc, self.hover_cross_min_m_s), self.hover_cross_max_m_s)
            b = min(max(b, -lim_c), lim_c)
            wn, we = a * c - b * sn, a * sn + b * c
        lim = self.hover_accel_m_s2 * self.dt
        hv = self._hv
        hv[0] += min(max(wn - hv[0], -lim), lim)
        hv[1] += min(max(we - hv[1], -lim), lim)
        if self.hold_ground:
            return rot_n2b(x[6], x[7], x[8], x[9], hv[0] - self.wind[0] - u0 * math.cos(psi_sp),
                           hv[1] - self.wind[1] - u0 * math.sin(psi_sp), 0.0)
        return rot_n2b(x[6], x[7], x[8], x[9], hv[0], hv[1], 0.0)

    def reset(self, t_us: int, x: np.ndarray) -> np.ndarray:
        self._hv = [0.0, 0.0]
        self._hi = [0.0, 0.0]
        self.wind = [float(w) for w in self.vehicle.mean_wind_N]
        self.windy = self.hold_ground and math.hypot(self.wind[0], self.wind[1]) >= self.WIND_HOVER_M_S
        self.vw = self._head_wind(self._sched[2].value(t_us * 1e-6)) if self.hold_ground else 0.0
        self.tilt_i = 0.0
        if self.hold_ground and math.hypot(x[3], x[4]) < 1.0:
            self.i = self._index_of(self.vw)    # at rest over the ground (a take-off): the hover's trim
        else:
            self.i = self._index_of(math.hypot(x[3] - self.wind[0], x[4] - self.wind[1]))
        self.u_ref = self.speed_list[self.i]
        self.i_start = self.i
        self.t_switch = t_us * 1e-6
        self.vb_prev = None
        self._gate = [0.0] * 14
        self._reset_stats()
        self.i_start = self.i
        return self.update(t_us, x)

    def update(self, t_us: int, x: np.ndarray) -> np.ndarray:
        t = t_us * 1e-6
        i = self.i
        phi, th, psi = quat_to_euler(x[S.QUAT])
        x = x.tolist()
        # air-relative body velocity v_B = R^T (v_N - wind)
        ub, vb, wb = rot_n2b(x[6], x[7], x[8], x[9],
                             x[3] - self.wind[0], x[4] - self.wind[1], x[5] - self.wind[2])
        p, q, r = x[10], x[11], x[12]
        h = -x[2]
        hsp = self._sched[1].value(t)
        psp = self._sched[2].value(t)
        U0 = self.speed_list[i]
        th0 = self.theta0_l[i]
        du = ub - U0 * math.cos(th0)
        dv = vb
        dw = wb - U0 * math.sin(th0)
        spd = self._sched[0].value(t)
        if self.hold_ground:
            lim = self.vw_rate_m_s2 * self.dt
            self.vw += min(max(self._head_wind(psp) - self.vw, -lim), lim)
            hover = self.hover_target is not None and spd == 0.0
        else:
            hover = self.hover_target is not None and i == 0
        if hover:
            cu, cv, cw = self._hover_velocity_B(x, psp, U0)
            du, dv, dw = du - cu, dv - cv, dw - cw
        else:
            self._hv[0] = self._hv[1] = 0.0
            self._hi[0] = self._hi[1] = 0.0
        dth = th - th0
        dpsi = _wrap(psi - psp)
        dh = h - hsp
        a = self.act0_l[i]
        a0 = S.I_ACT0
        x7, x8, x9, x10 = x[a0 + 7], x[a0 + 8], x[a0 + 9], x[a0 + 10]
        zl = [du, dw, q, dth, dh, x[a0] - a[0], x[a0 + 1] - a[1], x[a0 + 2] - a[2], x[a0 + 3] - a[3],
              0.5 * (x7 + x8) - a[7], 0.5 * (x9 + x10) - a[9]]
        zt = [dv, p, r, phi, dpsi, x[a0 + 4], 0.5 * (x[a0 + 5] - x[a0 + 6]), 0.5 * (x7 - x8), 0.5 * (x9 - x10)]
        self.zl, self.zt = zl, zt
        vl = (self.K_long[i] @ zl).tolist()           # Uc, Uf, Ue, Uw_s, Uf_s
        vt = (self.K_lat[i] @ zt).tolist()            # Ur, Ua_d, Uw_d, Uf_d
        u0 = self.u0_l[i]
        cref = u0[1]
        c = cref - vl[0]
        da = self.canard_auth
        c = cref - da if c < cref - da else (min(c, cref + da))
        ul = [u0[0], c, u0[2] - vl[1], u0[3] - vl[2], u0[4] - vt[0], u0[5] - vt[1], u0[6] + vt[1],
              u0[7] - vl[3] - vt[2], u0[8] - vl[3] + vt[2], u0[9] - vl[4] - vt[3], u0[10] - vl[4] + vt[3]]
        if self.hold_ground and self.hover_target is not None:
            ul[0] += self._tilt_feedback(x, psp, spd)
        else:
            self.tilt_i = 0.0
        lo, hi = self.lo_l, self.hi_l
        for k in range(11):
            uk = ul[k]
            if uk < lo[k]:
                ul[k] = lo[k]
            elif uk > hi[k]:
                ul[k] = hi[k]
        u = np.array(ul)
        # --- reference scheduler (Fig. 9) ---
        # the gates read each signed disturbance low-passed over gate_tau_s (class docstring),
        # started at the first step's values
        g = self._gate
        if self.vb_prev is not None:
            ax = (ub - self.vb_prev[0]) / self.dt
            ay = (vb - self.vb_prev[1]) / self.dt
            az = (wb - self.vb_prev[2]) / self.dt
            a = self.dt / (self.dt + self.gate_tau_s)
        else:
            ax = ay = az = 0.0
            a = 1.0
        self.vb_prev = (ub, vb, wb)
        for k, v in enumerate((du, dv, dw, p, q, r, phi, dth, dpsi, dh, ax, ay, az, math.hypot(ub, wb))):
            g[k] += (v - g[k]) * a
        e1 = math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
        e2 = math.sqrt(g[3] * g[3] + g[4] * g[4] + g[5] * g[5])
        e3 = math.sqrt(g[6] * g[6] + g[7] * g[7] + g[8] * g[8])
        e4 = abs(g[9])
        e5 = math.sqrt(g[10] * g[10] + g[11] * g[11] + g[12] * g[12])
        e6 = t - self.t_switch
        ep = self.eps
        ep[0], ep[1], ep[2], ep[3], ep[4], ep[5] = e1, e2, e3, e4, e5, e6
        if self.hold_ground:
            spd = self._wind_speed_target(spd)
        it = self._index_of(spd)
        if self.ramp is not None:
            # the guidance's scheduler: the trim index follows a speed reference ramped at
            # ramp_m_s2 towards the setpoint (no settling gates: a transition in seconds)
            tgt = self.speed_list[it]
            step = self.ramp * self.dt
            self.u_ref = min(self.u_ref + step, tgt) if tgt > self.u_ref else max(self.u_ref - step, tgt)
            it = self._index_of(self.u_ref)
            if it != i:
                if self.t_first is None:
                    self.t_first = t
                    self.start_x = (x[0], x[1], x[S.I_ENERGY])
                    self.t_end = None
                self.i = it
                self.t_switch = t
                self.n_switch += 1
            elif self.t_first is not None and self.t_end is None and self.u_ref == tgt and e1 < SETTLE_SPEED_M_S:
                self.t_end = t
                self.end_x = (x[0], x[1], x[S.I_ENERGY])
        elif self.reschedule_m_s and e6 > 0.5 and abs(g[13] - self.speed_list[i]) > self.reschedule_m_s:
            self.i = self._index_of(g[13])
            self.t_switch = t
            self.n_switch += 1
            self.n_reschedule += 1
        elif it != i and e1 < 8.0 and e2 < 0.1 and e3 < 0.1 and e4 < 6.0 and e5 < 1.0 and e6 > 0.5:
            if self.t_first is None:
                self.t_first = t
                self.start_x = (x[0], x[1], x[S.I_ENERGY])
                self.t_end = None
            self.i = i + (1 if it > i else -1)
            self.t_switch = t
            self.n_switch += 1
        elif self.t_first is not None and self.t_end is None and it == i and e1 < SETTLE_SPEED_M_S \
                and e2 < 0.1 and e3 < 0.1:
            self.t_end = t
            self.end_x = (x[0], x[1], x[S.I_ENERGY])
        # --- statistics ---
        self.max_alt_err = max(self.max_alt_err, abs(dh))
        vt2 = ub * ub + vb * vb + wb * wb
        if vt2 > 9.0:
            beta = abs(math.asin(vb / math.sqrt(vt2)))
            self.max_beta = max(self.max_beta, beta)
        return u

    def _wind_speed_target(self, spd: float) -> float:
        """The airspeed (m/s) the trim index follows (class docstring): hovering or travelling to
        the hover target, the speed over the ground ``spd`` plus the head wind (the rest is the wing
        tilt's, :meth:`_tilt_feedback`); any other flight no slower than the head wind (a back
        transition ends in the hover)."""
        return spd + self.vw if self.hover_target is not None else max(spd, self.vw)

    def _tilt_feedback(self, x: list, psp: float, spd: float) -> float:
        """The wing tilt's command beyond the trim's (1 = 90 deg) hovering or travelling to the
        hover target: PI on the speed over the ground along the heading against ``spd`` plus the
        hover's reference (too fast: the wing up, its thrust's forward part down); the integral
        holds while the command is past the servo's range in its direction (no wind-up).  The
        feedback is at most ``tilt_fb_max`` (0.25: 22.5 deg) from the trim's tilt: unbounded, a
        travel's 4 m/s asked along a heading that the weathervane was sweeping at 30 deg/s took
        the wing from 80 to 0 deg at 5 m/s of airspeed, a state no trim is near, and the vehicle
        pitched up 45 deg and rolled 53 (campaign plan_south, 5 m/s light, run 3)."""
        c, s = math.cos(psp), math.sin(psp)
        e = (x[3] - self._hv[0]) * c + (x[4] - self._hv[1]) * s - spd
        m = self.tilt_i_max
        ti = min(max(self.tilt_i + self.k_tilt_i * e * self.dt, -m), m)
        fb = self.k_tilt_p * e + ti
        cmd = self.u0_l[self.i][0] + fb
        f = self.tilt_fb_max
        if (not self.lo_l[0] < cmd < self.hi_l[0] or abs(fb) > f) and abs(ti) > abs(self.tilt_i):
            ti = self.tilt_i
        self.tilt_i = ti
        return min(max(self.k_tilt_p * e + ti, -f), f)

    def hover_floor_m_s(self) -> float:
        """The trim speed (m/s) a back transition ends at: the corridor's point nearest the head
        wind with ``hold_ground``, else 0."""
        return self.speed_list[self._index_of(self.vw)] if self.hold_ground else 0.0

    def log_values(self) -> list[float]:
        return self.eps + [float(self.i), float(self.speeds[self.i])]

    def close(self) -> None:
        pass

    def stats(self) -> dict:
        out = {"U_index": self.i, "U_ref_m_s": float(self.speeds[self.i]), "index_switches": self.n_switch,
               "max_altitude_error_m": self.max_alt_err, "max_sideslip_deg": math.degrees(self.max_beta),
               "reschedules": self.n_reschedule,
               "transition_complete": self.t_end is not None,
               "transition_time_s": None, "horizontal_distance_m": None, "energy_mAh": None}
        if self.t_end is not None:
            (n0, e0, q0), (n1, e1, q1) = self.start_x, self.end_x
            out["transition_time_s"] = self.t_end - self.t_first
            out["horizontal_distance_m"] = math.hypot(n1 - n0, e1 - e0)
            out["energy_mAh"] = (q1 - q0) / (3.6 * self.vehicle.nominal_voltage_V)    # eq. (40), as Table 2 counts it
        up = self.i_start is not None and self.speeds[self.i] >= self.speeds[self.i_start]
        ref = PAPER_TABLE2["0_30" if up else "30_0"]
        out["paper_transition_time_s"], out["paper_horizontal_distance_m"], out["paper_energy_mAh"] = ref
        out["paper_max_altitude_error_m"] = 1.0
        out["cruise_power_W"] = float(self.corridor["power"][-1])
        out["paper_cruise_power_W"] = PAPER_CRUISE_POWER_W
        return out
