"""Built-in tailsitter controller: trim corridor, quaternion-error LQR, gain schedule.

Trim corridor
-------------
Points every ``dv`` m/s from hover (0 m/s) to ``v_max`` (default 20 m/s), heading north, wings
level, 100 m.  Unknowns at each point: pitch ``theta``, one symmetric motor command ``u_m``
(both motors) and one symmetric elevon command ``u_e`` (both elevons); the state has the
actuators at their steady state for these commands.  Equations: translational and angular
accelerations zero, ``r = [dv_N/dt, dw_B/dt] = 0`` (6 residuals, 3 of them identically zero by
symmetry), solved by ``scipy.optimize.least_squares`` by continuation in speed (the solution at
``V - dv`` starts ``V``) from hover (pitch 90 deg).

Level flight is then 3 equations in 3 unknowns, so the points are isolated, not a family (at
13 m/s there are two, the attached-flow one at 9.1 deg is taken: the wing-borne branch is
continued downwards from 20 m/s starting at 0.1 rad, and ends at the wing's 14 deg stall angle).
Between hover and the wing-borne branch the only level equilibria hold the wing stalled (angle
of attack 20-65 deg at 4-13 m/s, the elevons, still effective in separated flow
(:mod:`vehicle_models.aero`), balancing the stalled wing's nose-down moment), slow and
drag-heavy, and the branch they form ends in a jump to the attached-flow one.  The corridor does
not use them: the hover branch stops at ``v_lo_max`` (3 m/s), and between ``v_lo`` (3 m/s) and
``v_hi`` (13 m/s, first wing-borne grid point) the corridor has two
branches of *transit points*, exact solutions (residual < 1e-10) of straight flight with a set
path acceleration ``a`` and flight-path angle ``gamma`` (``dv_N/dt = a (cos gamma, 0, -sin
gamma)``, ``dw_B/dt = 0``):

* branch 0, front transition (``kind`` 1): level (``gamma = 0``), accelerating at ``a_front``
  = 6 m/s^2 (no solution below ~5.5 m/s^2 at 5-9 m/s): the extra condition is the acceleration;
* branch 1, back transition (``kind`` 2), from ``v_back`` = 17 m/s down to 1 m/s: level
  (``gamma = 0``), decelerating at ``a_back`` = -1.5 m/s^2: attached flow down to 15 m/s, then
  the wing stalled (angle of attack 17-73 deg at 14-4 m/s, the elevons at -0.3..-0.76 holding it,
  the thrust carrying what the wing no longer lifts): the extra condition is the deceleration.
  (A decelerating climb on a flight-path schedule, ``gamma_full_deg`` > 0, is still supported:
  it trades the kinetic energy for height, 39 m of zoom climb at 60 deg, and frees the height
  during the transit; the level one keeps it within 3 m.)

Outside the band both branches hold the same level equilibria.
Linearisation and LQR
---------------------
Error state (16), heading-aligned frame H (x along the reference heading, z down)::

    e[0:3]   R_H^T (p - p_ref)          position error, m
    e[3:6]   R_H^T (v - v_ref)          velocity error, m/s
    e[6:9]   2 vec(q_ref^-1 (x) q)      attitude error, small-angle rotation vector in body axes, rad
    e[9:12]  w_B                        body rates, rad/s (the reference is a steady point)
    e[12:16] x_act/scale - u_trim       actuator states in command units (motor lag 0.098 s,
                                        servo lag 0.05 s: included as states because the motor lag
                                        is slow next to the hover attitude loop; they are in x)

Inputs: the 4 normalised command deviations ``du = u - u_trim``.  ``A, B`` by central
differences of ``vehicle.derivatives`` through the map ``e -> x`` (``q = q_ref (x) [sqrt(1 -
|e/2|^2), e/2]``).  Weights by Bryson's rule, ``Q = diag(1/e_max^2)``, ``R = diag(1/du_max^2)``
(``WEIGHTS`` below states the maxima).  Gains from the continuous ARE (:func:`..linear.lqr`),
``u = u_trim - K e``; gains and trims are interpolated linearly in the reference speed on the
active branch.  Cached with :func:`..cache.cached` (key: vehicle parameters + settings).
Wind: the trims are air-relative (built with the wind set to zero); a moving reference moves with
the air (``p_ref += (V_ref e_heading + wind) dt``), a hover reference holds its place over the
ground. Integral action on the height error (``ki_z``, always but in a climbing back transit)
and on the horizontal position errors in hover (``ki_xy``), clamped to ``i_max_m``: they take up
what the trims do not know (the lean and the extra thrust in a steady wind, a mass error).
"""
from __future__ import annotations

import math
import time

import numpy as np

from vehicle_models import state as S
from vehicle_models.frames import euler_to_quat, quat_mul, quat_to_euler, rot_n2b

from .. import status
from . import cache
from .linear import jacobians, lqr
from .setpoints import Schedule

NE = 16
NU = 4
TABLE_VERSION = 3     # 2: level decelerating back transition; 3: the hover-in-wind table

#: Bryson maxima: error state (see module doc) and inputs
WEIGHTS = {
    "pos_m": [4.0, 2.0, 1.0],            # along-track, cross-track, down
    "vel_m_s": [1.0, 1.0, 0.5],
    "att_rad": [0.3, 0.3, 0.5],          # body x (roll in cruise / yaw in hover), y (pitch), z
    "rate_rad_s": [2.0, 2.0, 2.0],
    "act_nd": [1.0, 1.0, 1.0, 1.0],      # actuator states: weak (they are only there for the lag)
    "du_nd": [0.25, 0.25, 0.5, 0.5],     # motors, elevons
}

#: Bryson maxima of the hover (the hover-in-wind table, :func:`hover_wind_points`): the position
#: and velocity held tighter than in the corridor (1 m, 0.7 m/s): the corridor's (4 m along the
#: track, 1 m/s) left a hover in 5 m/s of wind and light turbulence +-2-3 m off its point
HOVER_WEIGHTS = dict(WEIGHTS, pos_m=[1.0, 1.0, 1.0], vel_m_s=[0.7, 0.7, 0.5])

DEFAULTS = {"v_max_m_s": 20.0, "dv_m_s": 1.0, "altitude_m": 100.0, "a_front_m_s2": 6.0,
            "a_back_m_s2": -1.5, "v_back_m_s": 17.0, "v_full_climb_m_s": 7.0, "gamma_full_deg": 0.0,
            "a_back_low_m_s2": -1.5, "v_wind_max_m_s": 12.0,
            "weights": WEIGHTS, "hover_weights": HOVER_WEIGHTS, "version": TABLE_VERSION}


# --------------------------------------------------------------------------------------------
# trim corridor
# --------------------------------------------------------------------------------------------
def _trim_state(vehicle, speed: float, theta: float, u: np.ndarray, altitude_m: float,
                gamma: float = 0.0) -> np.ndarray:
    v = (speed * math.cos(gamma), 0.0, -speed * math.sin(gamma))
    return vehicle.initial_state((0.0, 0.0, -altitude_m), euler_to_quat(0.0, theta, 0.0),
                                 v, (0.0, 0.0, 0.0), vehicle.steady_actuator_states(u))


def solve_point(vehicle, speed: float, z0, altitude_m: float = 100.0, accel: float = 0.0,
                gamma: float = 0.0, pitch_max: float = 1.75):
    """``(theta, u_m, u_e)`` for straight wings-level flight at ``speed`` on flight-path angle
    ``gamma`` (climb positive) with path acceleration ``accel`` (m/s^2 along the velocity).

    Returns ``(z, residual)``, ``residual = |[dv_N/dt - accel e_v, dw_B/dt]|_2`` (m/s^2, rad/s^2).
    """
    from scipy.optimize import least_squares

    c, s = math.cos(gamma), math.sin(gamma)

    def res(z):
        u = np.array([z[1], z[1], z[2], z[2]])
        d = vehicle.derivatives(0.0, _trim_state(vehicle, speed, z[0], u, altitude_m, gamma), u)
        return np.r_[d[3] - accel * c, d[4], d[5] + accel * s, d[10:13]]

    lo, hi = [-0.3, 0.0, -1.0], [pitch_max, 1.0, 1.0]
    sol = least_squares(res, np.clip(z0, lo, hi), bounds=(lo, hi), method="trf",
                        xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=400)
    return sol.x, float(np.linalg.norm(sol.fun))


def _best(vehicle, V, starts, altitude_m, accel=0.0, gamma=0.0, pitch_max=1.75):
    best = None
    for z0 in starts:
        zs, r = solve_point(vehicle, V, np.asarray(z0, dtype=float), altitude_m, accel, gamma, pitch_max)
        if best is None or r < best[1]:
            best = (zs, r)
        if r < 1e-12:
            break
    return best


def gamma_back(V: float, v_back: float, v_full: float, gamma_full: float) -> float:
    """Back-transition flight-path schedule: ``gamma_full smoothstep((v_back - V)/(v_back - v_full))``."""
    s = min(max((v_back - V) / (v_back - v_full), 0.0), 1.0)
    return gamma_full * s * s * (3.0 - 2.0 * s)


def trim_corridor(vehicle, v_max: float = 20.0, dv: float = 1.0, altitude_m: float = 100.0,
                  a_front: float = 6.0, a_back: float = -1.5, v_back: float = 17.0,
                  v_full: float = 7.0, gamma_full: float = math.radians(60.0),
                  a_back_low: float = -1.5, tol: float = 1e-10, v_lo_max: float = 3.0) -> dict[str, np.ndarray]:
    """Two corridors on one speed grid (see the module doc), as arrays indexed ``[branch, i]``
    with branch 0 = up (front transition) and 1 = down (back transition):

    ``speed (n)``, ``pitch, gamma, accel, residual, kind (2 x n)``, ``u (2 x n x 4)``.
    ``kind``: 0 level equilibrium, 1 accelerating level transit point, 2 decelerating climb.
    """
    speeds = np.round(np.arange(0.0, v_max + 0.5 * dv, dv), 9)
    n = len(speeds)
    pitch, gam, acc, resid = (np.zeros((2, n)) for _ in range(4))
    kind = np.zeros((2, n), dtype=int)
    u = np.zeros((2, n, 4))

    def put(b, i, z, r, k, a=0.0, g=0.0):
        pitch[b, i], resid[b, i], kind[b, i], acc[b, i], gam[b, i] = z[0], r, k, a, g
        u[b, i] = (z[1], z[1], z[2], z[2])

    # hover branch, upwards from hover while level equilibria exist, up to v_lo_max: the level
    # equilibria beyond it, where they exist, hold the wing stalled (angle of attack 20-65 deg,
    # the elevons balancing its nose-down moment) and end in a jump to the attached-flow branch;
    # the corridor accelerates through that band instead
    z = np.array([0.5 * math.pi, 0.5, 0.0])
    i_lo = 0
    for i, V in enumerate(speeds):
        if V > v_lo_max:
            break
        zs, r = _best(vehicle, V, [z], altitude_m)
        if r > tol:
            break
        put(0, i, zs, r, 0)
        put(1, i, zs, r, 0)
        z, i_lo = zs, i
    # wing-borne branch, downwards from v_max (attached flow, small angle of attack); it ends at
    # the wing's stall angle: below it the elevons can also hold the stalled wing level (a
    # deep-stall equilibrium, high drag), which is no cruise point
    from vehicle_models import aero
    a_stall = math.asin(float(np.min(vehicle.params[1][:, aero.SEG_SSTALL])))
    z = np.array([0.1, 0.9, 0.0])
    i_hi = n - 1
    for i in range(n - 1, i_lo, -1):
        zs, r = _best(vehicle, speeds[i], [z], altitude_m)
        if r > tol or zs[0] > a_stall:
            break
        put(0, i, zs, r, 0)
        put(1, i, zs, r, 0)
        z, i_hi = zs, i
    # front transit: accelerating level flight, continued upwards from the hover branch
    z = np.r_[pitch[0, i_lo], u[0, i_lo, 0], u[0, i_lo, 2]]
    for i in range(i_lo + 1, i_hi):
        zs, r = _best(vehicle, speeds[i], [z, [z[0] - 0.2, z[1] + 0.05, z[2]], [0.5, 0.55, -0.2],
                                            [0.4, 0.55, -0.15], [0.7, 0.55, -0.3]], altitude_m, a_front)
        put(0, i, zs, r, 1, a_front)
        z = zs
    # back transit: decelerating climb on the flight-path schedule gamma_back(V), continued
    # downwards from the wing-borne point at v_back; where that schedule has no solution the
    # climb angle is raised in 1 deg steps (never needed with the defaults)
    i_back = int(np.searchsorted(speeds, v_back - 1e-9))
    z = np.r_[pitch[1, i_back], u[1, i_back, 0], u[1, i_back, 2]]
    for i in range(i_back, 0, -1):
        g = gamma_back(speeds[i], v_back, v_full, gamma_full)
        a_i = a_back if speeds[i] >= v_full else a_back_low
        while True:
            zs, r = _best(vehicle, speeds[i], [z, [g + 0.1, 0.5, -0.2], [g + 0.2, 0.45, -0.25],
                                                [g + 0.05, 0.5, -0.15]], altitude_m, a_i, g)
            if r < tol or g >= math.radians(85.0):
                break
            g += math.radians(1.0)
        put(1, i, zs, r, 2, a_i, g)
        z = zs
    return {"speed": speeds, "pitch": pitch, "gamma": gam, "accel": acc, "residual": resid,
            "kind": kind, "u": u, "i_lo": np.array(i_lo), "i_hi": np.array(i_hi),
            "i_back": np.array(i_back)}


def hover_wind_points(vehicle, v_max: float = 12.0, dv: float = 1.0, altitude_m: float = 100.0,
                      tol: float = 1e-10) -> dict[str, np.ndarray]:
    """The hover-in-wind trims: hovering over a point in a steady wind whose head-wind component
    (along the heading) is ``V`` m/s is level unaccelerated flight at airspeed ``V`` (the trims are
    air-relative; ``V < 0``: a tail wind, flown backwards), so these are the level equilibria
    continued both ways from hover (0 m/s, pitch 90 deg) to ``+-v_max`` in steps of ``dv``: up to
    3 m/s they are the hover branch's points, above it the stalled-wing equilibria that the
    corridor's transitions do not use (pitch 59 deg and the elevons at -0.53 at 5 m/s, 41 deg and
    -0.62 at 8 m/s; backwards 121 and 139 deg, +0.53 and +0.62).  ``speed (m)`` from ``-v_max`` up,
    ``pitch (m)``, ``u (m x 4)``, ``residual (m)``.  Raises if a point has no equilibrium within
    ``tol`` (the table is interpolated over its whole range)."""
    out = {}
    for sgn in (1.0, -1.0):
        z = np.array([0.5 * math.pi, 0.5, 0.0])
        for V in np.round(np.arange(0.0, v_max + 0.5 * dv, dv), 9):
            zs, r = _best(vehicle, sgn * float(V), [z], altitude_m, pitch_max=math.pi - 0.3)
            if r > tol:
                raise RuntimeError(f"no hover-in-wind trim at {sgn * V:g} m/s (residual {r:.1e})")
            out[sgn * float(V)] = (zs, r)
            z = zs
    speeds = sorted(out)
    return {"speed": np.array(speeds), "pitch": np.array([out[V][0][0] for V in speeds]),
            "u": np.array([(out[V][0][1], out[V][0][1], out[V][0][2], out[V][0][2]) for V in speeds]),
            "residual": np.array([out[V][1] for V in speeds])}


# --------------------------------------------------------------------------------------------
# linearisation and LQR
# --------------------------------------------------------------------------------------------
def _scales(vehicle) -> np.ndarray:
    return np.array([a.scale for a in vehicle.actuators])


def error_model(vehicle, speed: float, theta: float, u0: np.ndarray, altitude_m: float = 100.0,
                gamma: float = 0.0):
    """``A (16x16), B (16x4)`` of the error dynamics (module doc) about a corridor point."""
    scale = _scales(vehicle)
    act = slice(S.I_ACT0, S.I_ACT0 + len(scale))   # the actuators; the feet's states (in the air: relaxed, 0) follow
    x0 = _trim_state(vehicle, speed, theta, u0, altitude_m, gamma)
    q_ref = x0[S.QUAT].copy()
    q_inv = q_ref * np.array([1.0, -1.0, -1.0, -1.0])
    v_ref = x0[S.VEL].copy()

    def f(e, du):
        x = x0.copy()
        x[S.POS] += e[0:3]
        x[S.VEL] = v_ref + e[3:6]
        h = 0.5 * e[6:9]
        x[S.QUAT] = quat_mul(q_ref, np.array([math.sqrt(max(1.0 - h @ h, 0.0)), h[0], h[1], h[2]]))
        x[S.RATE] = e[9:12]
        x[act] = scale * (u0 + e[12:16])
        d = vehicle.derivatives(0.0, x, u0 + du)
        qd = quat_mul(q_inv, d[S.QUAT])
        return np.r_[d[S.POS] - v_ref, d[S.VEL], 2.0 * qd[1:4], d[S.RATE], d[act] / scale]

    return jacobians(f, np.zeros(NE), np.zeros(NU), dx=1e-6, du=1e-6)


def bryson(weights: dict = WEIGHTS) -> tuple[np.ndarray, np.ndarray]:
    """``Q = diag(1/e_max^2)``, ``R = diag(1/du_max^2)`` from :data:`WEIGHTS`."""
    emax = np.r_[weights["pos_m"], weights["vel_m_s"], weights["att_rad"], weights["rate_rad_s"],
                 weights["act_nd"]]
    return np.diag(1.0 / emax ** 2), np.diag(1.0 / np.asarray(weights["du_nd"], dtype=float) ** 2)


def build_tables(vehicle, settings: dict | None = None) -> dict[str, np.ndarray]:
    """Corridor (:func:`trim_corridor`) + gains ``K (2 x n x 4 x 16)`` and closed-loop ``poles``."""
    s = dict(DEFAULTS, **(settings or {}))
    cor = trim_corridor(vehicle, s["v_max_m_s"], s["dv_m_s"], s["altitude_m"],
                        s["a_front_m_s2"], s["a_back_m_s2"], s["v_back_m_s"],
                        s["v_full_climb_m_s"], math.radians(s["gamma_full_deg"]),
                        s["a_back_low_m_s2"])
    Q, R = bryson(s["weights"])
    n = len(cor["speed"])
    K = np.zeros((2, n, NU, NE))
    poles = np.zeros((2, n, NE), dtype=complex)
    for b in range(2):
        for i in range(n):
            status.progress("tailsitter LQR gains", b * n + i + 1, 2 * n)
            if b == 1 and cor["kind"][1, i] == 0:     # shared equilibrium point
                K[1, i], poles[1, i] = K[0, i], poles[0, i]
                continue
            A, B = error_model(vehicle, cor["speed"][i], cor["pitch"][b, i], cor["u"][b, i],
                               s["altitude_m"], cor["gamma"][b, i])
            K[b, i], _, poles[b, i] = lqr(A, B, Q, R)
    hw = hover_wind_points(vehicle, s["v_wind_max_m_s"], s["dv_m_s"], s["altitude_m"])
    m = len(hw["speed"])
    Q, R = bryson(s["hover_weights"])
    Kw = np.zeros((m, NU, NE))
    poles_w = np.zeros((m, NE), dtype=complex)
    for i in range(m):
        A, B = error_model(vehicle, hw["speed"][i], hw["pitch"][i], hw["u"][i], s["altitude_m"])
        Kw[i], _, poles_w[i] = lqr(A, B, Q, R)
    return dict(cor, K=K, poles=poles, wind_speed=hw["speed"], wind_pitch=hw["pitch"], wind_u=hw["u"],
                wind_residual=hw["residual"], wind_K=Kw, wind_poles=poles_w)


def gain_tables(vehicle, settings: dict | None = None) -> tuple[dict[str, np.ndarray], bool]:
    """:func:`build_tables` through the disk cache; returns ``(tables, was_cached)``.

    Trims are air-relative: built (and keyed) with the environment's wind set to zero, so a
    scenario's wind neither corrupts the corridor (in a 3.6 m/s wind the hover trim came out
    level) nor forces a rebuild; the controller takes the wind out itself."""
    s = dict(DEFAULTS, **(settings or {}))
    env = vehicle.params[0]
    wind = env[S.ENV_WIND:S.ENV_WIND + 3].copy()
    env[S.ENV_WIND:S.ENV_WIND + 3] = 0.0
    try:
        return cache.cached(vehicle.params, s, "tailsitter-lqr", lambda: build_tables(vehicle, s))
    finally:
        env[S.ENV_WIND:S.ENV_WIND + 3] = wind


# --------------------------------------------------------------------------------------------
# the controller
# --------------------------------------------------------------------------------------------
class TailsitterController:
    """Gain-scheduled LQR flying the tailsitter on the trim corridor (``ActuatorSource``).

    Setpoints: ``speed`` (m/s, along the heading), ``altitude`` (m, up from the NED origin) and
    ``heading`` (rad from north, as :func:`.builtin.make_builtin` passes it), each a
    :class:`~.setpoints.Schedule` of time in seconds (or a :class:`~.setpoints.Live` value a
    guidance layer sets); in hover, ``hover_target`` (N, E m) moves the position reference there.

    Reference (advanced every update by ``dt = period_steps / physics_rate_hz``):

    * speed ``V_ref`` moves towards the scheduled speed at ``accel_m_s2`` / ``decel_m_s2`` where
      the corridor holds equilibria; a scheduled speed inside the transit band (``v_lo < V <
      v_hi``) is replaced by ``v_hi`` from ``switch_m_s`` (default mid-band, 8 m/s) up, by
      ``v_lo`` below.  Front transition (mode 1): from ``v_lo`` to ``v_hi`` at ``a_front`` on
      branch 0.  Back transition (a target <= ``v_lo`` while faster than ``v_lo``): level to
      ``v_back`` first (mode 3), then branch 1 (mode 2) down to hover at the points' path
      acceleration, never more than ``back_lead_m_s`` below the airspeed (so the reference
      waits for a vehicle that decelerates late), yet at least at 30 % of that acceleration; then hover at 0 m/s;
    * heading rate-limited to ``heading_rate_deg_s``; hovering in a wind over 1 m/s (``weathervane``)
      the heading turns the wing's face to the wind, nose or tail, whichever is nearer; attitude ``q_ref = q_z(psi) (x)
      q_y(theta(V_ref)) (x) q_x(phi)`` with the coordinated-turn bank ``phi = atan(V psi_dot/g)``
      (wing-borne only, at most ``bank_max_deg``, 60 deg/s) and that turn's body rates as the
      rate reference; velocity ``V_ref (cos gamma, 0, -sin gamma)`` in the heading frame plus
      the vertical reference rate; position integrated from it;
    * altitude: the reference returns to the scheduled altitude at most ``climb_rate_m_s``; during
      a climbing back transition (``gamma_full_deg`` > 0) the along-track position and the
      height are free instead (the reference follows the vehicle);
    * horizontal position errors are held to ``leash_m`` by dragging the reference (no wind-up
      of the along-track error when the vehicle lags).

    ``u = clip(u_trim - K e)`` with ``K`` and ``u_trim`` interpolated linearly in ``V_ref`` on the
    active branch.  ``update`` uses plain floats and small preallocated numpy arrays (no scipy).
    """

    log_columns = ["ref_speed_m_s", "ref_pitch_deg", "ref_gamma_deg", "ref_heading_deg",
                   "ref_altitude_m", "altitude_error_m", "att_error_deg", "speed_m_s",
                   "pitch_deg", "sideslip_deg", "corridor_branch", "in_transit"]

    def __init__(self, vehicle, speed: Schedule, altitude: Schedule, heading: Schedule,
                 physics_rate_hz: int, control_rate_hz: int = 250, settings: dict | None = None,
                 accel_m_s2: float = 1.5, decel_m_s2: float = 1.0, climb_rate_m_s: float = 2.0,
                 heading_rate_deg_s: float = 15.0, leash_m: float = 6.0, switch_m_s: float | None = None,
                 back_lead_m_s: float = 1.5, bank_max_deg: float = 35.0, ki_z_per_s: float = 0.3,
                 ki_xy_per_s: float = 0.15, i_max_m: float = 4.0, weathervane: bool = True,
                 vw_rate_m_s2: float = 1.0):
        if physics_rate_hz % control_rate_hz:
            raise ValueError("physics_rate_hz must be a multiple of control_rate_hz")
        tables, self.cache_hit = gain_tables(vehicle, settings)
        self.tables = tables
        self.period_steps = int(physics_rate_hz // control_rate_hz)
        self.dt = self.period_steps / float(physics_rate_hz)
        self.speed_s, self.alt_s, self.head_s = speed, altitude, heading
        sp = tables["speed"]
        self.dv = float(sp[1] - sp[0])
        self.n = len(sp)
        self.v_max = float(sp[-1])
        self.max_speed_m_s = self.v_max          # the corridor's top: faster setpoints are refused
        self.v_lo = float(sp[int(tables["i_lo"])])
        self.v_hi = float(sp[int(tables["i_hi"])])
        self.v_back = float(sp[int(tables["i_back"])])
        self.pitch = [list(map(float, tables["pitch"][b])) for b in range(2)]
        self.gamma = [list(map(float, tables["gamma"][b])) for b in range(2)]
        self.back_climbs = bool(np.any(np.abs(tables["gamma"][1]) > 1e-9))
        self.i_pos = [0.0, 0.0, 0.0]          # position error integrals (heading frame), m s x ki
        self.ki_z, self.ki_xy, self.i_max = ki_z_per_s, ki_xy_per_s, i_max_m
        self.weathervane = weathervane
        self.weathervane_suspended = False      # a guidance's explicit heading (a turn before a transition)
        self.a_transit = (float(tables["accel"][0, int(tables["i_lo"]) + 1]),
                          float(tables["accel"][1, int(tables["i_lo"]) + 1]))
        # back-transit path acceleration per interval [V_i, V_i+1): that of the point above
        acc1 = [float(a) for a in tables["accel"][1]]
        self.a_back = [min(acc1[min(k + 1, self.n - 1)], -0.5) for k in range(self.n)]
        self.U = np.ascontiguousarray(tables["u"])            # 2 x n x 4
        self.K = np.ascontiguousarray(tables["K"])            # 2 x n x 4 x 16
        # hover in a steady wind: the level equilibrium at the head wind's speed (hover_wind_points)
        self.Uw = np.ascontiguousarray(tables["wind_u"])      # m x 4
        self.Kw = np.ascontiguousarray(tables["wind_K"])      # m x 4 x 16
        self.pitch_w = list(map(float, tables["wind_pitch"]))
        self.vw_max = float(tables["wind_speed"][-1])     # the table runs from -vw_max to vw_max
        self.vw = 0.0                   # the head wind the hover trim is scheduled on, m/s
        self.th_ref = 0.5 * math.pi     # the reference pitch now (rad)
        self.vw_rate = vw_rate_m_s2
        self.scale = [float(a.scale) for a in vehicle.actuators]
        self.u_lo = [float(a.cmd_min) for a in vehicle.actuators]
        self.u_hi = [float(a.cmd_max) for a in vehicle.actuators]
        self.wind = vehicle.mean_wind_N         # the steady wind only, following set_environment
        self.acc, self.dec = accel_m_s2, decel_m_s2
        self.climb_rate = climb_rate_m_s
        self.head_rate = math.radians(heading_rate_deg_s)
        self.leash = leash_m
        self.switch = 0.5 * (self.v_lo + self.v_hi) if switch_m_s is None else float(switch_m_s)
        self.back_lead = back_lead_m_s
        self.back_wait = 0.3            # the least share of a_back the reference keeps while it waits
        self.g = vehicle.gravity_m_s2
        self.bank_max = math.radians(bank_max_deg)
        self.bank_rate = math.radians(60.0)
        self.v_air = 0.0
        # hover target (north, east) m or None: set by a guidance layer (sitl.autopilot); in hover
        # the reference moves to it at most hover_speed_m_s, accelerating at hover_accel_m_s2
        self.hover_target: tuple[float, float] | None = None
        self.hover_speed_m_s, self.hover_accel_m_s2 = 2.0, 1.0
        self._hv = [0.0, 0.0]
        self._was_hover = False
        self.e = np.zeros(NE)
        self._Ki = np.zeros((NU, NE))
        self._ui = np.zeros(NU)
        self.u = np.zeros(NU)
        self._log = [0.0] * len(self.log_columns)
        self._reset_stats()

    # --- bookkeeping ----------------------------------------------------------------------
    def _reset_stats(self):
        self.max_alt_err = 0.0
        self.alt_lost = 0.0
        self.max_beta = 0.0
        self.max_att_err = 0.0
        self.n_updates = 0
        self.t_cpu = 0.0
        self.v_ref_max = 0.0
        self.t_front0 = self.t_front1 = self.t_back0 = self.t_back1 = None
        self.n_saturated = 0

    def stats(self) -> dict:
        def dt(a, b):
            return None if a is None or b is None else round(b - a, 3)
        return {
            "controller": "tailsitter-lqr",
            "max_altitude_error_m": round(float(self.max_alt_err), 3),
            "altitude_lost_m": round(float(self.alt_lost), 3),
            "front_transition_time_s": dt(self.t_front0, self.t_front1),
            "back_transition_time_s": dt(self.t_back0, self.t_back1),
            "transition_time_s": dt(self.t_front0, self.t_front1),
            "max_sideslip_deg": round(float(self.max_beta), 3),
            "max_attitude_error_deg": round(math.degrees(self.max_att_err), 3),
            "saturated_updates": self.n_saturated,
            "updates": self.n_updates,
            "update_us_mean": round(1e6 * self.t_cpu / max(self.n_updates, 1), 2),
            "gain_cache_hit": bool(self.cache_hit),
            "corridor_transit_band_m_s": [self.v_lo, self.v_hi],
        }

    def log_values(self) -> list[float]:
        return list(self._log)

    def close(self) -> None:
        pass

    # --- reference ------------------------------------------------------------------------
    def _target_speed(self, t: float) -> float:
        """Scheduled speed; a command inside the transit band (no level flight there) is replaced
        by an edge: ``v_hi`` from ``switch_m_s`` up, ``v_lo`` below it (one threshold, no memory)."""
        v = min(max(self.speed_s.value(t), 0.0), self.v_max)
        if self.v_lo < v < self.v_hi:
            v = self.v_hi if v >= self.switch else self.v_lo
        return v

    def _ramping_to_hover(self, t: float) -> bool:
        """The scheduled speed ramps down to the hover side of the transit band (its segment ends
        at or below ``v_lo``): the back transition starts now.  Without this look-ahead a ramp
        (18 -> 0 m/s in 15 s) first pulled the reference down to ``v_hi``, the wing-borne
        branch's stall edge, while the schedule crossed the band's upper half, and then back up
        to ``v_back`` for the transit: in moderate turbulence the wing stalled at 12 m/s (stall
        margin -7.7 deg, 2.3 m lost) and the transit began 2 m/s behind its reference (5.9 m
        lost, tests/test_turbulence.py).  A live setpoint (a guidance layer) has no segments."""
        end = self.speed_s.segment_end(t)
        return end <= self.v_lo < self.speed_s.value(t)

    def _advance_speed(self, t: float, dt: float) -> None:
        vt = self._target_speed(t)
        v = self.v_ref
        if self.mode == 1:                                   # front transit, at a_front
            v = min(v + self.a_transit[0] * dt, self.v_hi)
            if v >= self.v_hi:
                self.mode = 0
        elif self.mode == 2:     # back transit: at a_back, never more than back_lead below airspeed
            a = self.a_back[int(v / self.dv)] if v < self.v_max else self.a_back[-1]
            # waiting for a vehicle that decelerates late, but never stopping: gusts hold the
            # airspeed up, and a reference that waited for it would wait for ever (seen: 55 s in
            # light turbulence, the vehicle sinking on the transit branch)
            v = max(v + a * dt, min(self.v_air - self.back_lead, v + self.back_wait * a * dt))
            v = min(v, self.v_back)
            if v <= 0.0:
                v = 0.0
                self.mode = 0
        elif self.mode == 3:     # back transition requested: first to v_back (level)
            if v < self.v_back:
                v = min(v + self.acc * dt, self.v_back)
            else:
                v = max(v - self.dec * dt, self.v_back)
            if v == self.v_back:
                self.mode = 2
        elif vt > v:
            if v == 0.0 and self.vw > 0.0 and vt > 0.0:
                # leaving a hover in a head wind: the vehicle already flies through the air at vw,
                # on the hover branch's trim for it (up to v_lo they are the same points)
                v = min(self.vw, self.v_lo, vt)
            v = min(v + self.acc * dt, vt)
            if v >= self.v_lo and vt > self.v_lo and v < self.v_hi:
                v = self.v_lo
                self.mode = 1
        elif vt < v:
            if (vt <= self.v_lo or self._ramping_to_hover(t)) and v > self.v_lo:
                self.mode = 3 if v != self.v_back else 2
            else:
                v = max(v - self.dec * dt, vt)
        self.v_ref = v
        self.branch = 1 if self.mode == 2 else 0

    def _hover_velocity(self, dt: float) -> tuple[float, float]:
        """The hover reference's velocity towards ``hover_target`` (m/s, N and E): at most
        ``hover_speed_m_s``, slowing as ``sqrt(2 a d)`` so that it stops there, its change limited
        to ``hover_accel_m_s2``."""
        tn, te = self.hover_target
        dn, de = tn - self.pn, te - self.pe
        d = math.hypot(dn, de)
        a = self.hover_accel_m_s2
        if d > 1e-6:
            s = min(self.hover_speed_m_s, math.sqrt(2.0 * 0.5 * a * d), d / dt)
            wn, we = s * dn / d, s * de / d
        else:
            wn = we = 0.0
        lim = a * dt
        hv = self._hv
        hv[0] += min(max(wn - hv[0], -lim), lim)
        hv[1] += min(max(we - hv[1], -lim), lim)
        return hv[0], hv[1]

    def reset(self, t_us: int, x: np.ndarray) -> np.ndarray:
        t = t_us * 1e-6
        self._reset_stats()
        self._hv = [0.0, 0.0]
        self.t_prev = t
        self.psi = self.head_s.value(t)
        c, s = math.cos(self.psi), math.sin(self.psi)
        v_along = c * x[3] + s * x[4]
        v = min(max(v_along, 0.0), self.v_max)
        if v <= self.v_lo:
            # slow: a hover (over this point; its trim takes the wind up). A tailsitter that a
            # wind pushes over the ground before its take-off (8 m/s: 2.3 m/s of sliding) began
            # on the hover branch at that ground speed, its reference moving with the air, and
            # was tipped over as it lifted off
            v = 0.0
        if self.v_lo < v < self.v_hi:
            v = self.v_hi if v > 0.5 * (self.v_lo + self.v_hi) else self.v_lo
        self.v_ref = v
        self.branch = 0
        self.mode = 0
        self.pn, self.pe, self.pd = float(x[0]), float(x[1]), float(x[2])
        self.hovering = self.v_ref == 0.0
        self.vw = 0.0
        self._was_hover = False
        self._first = True
        self._key = None
        self.psi_rate = 0.0
        self.phi = 0.0
        return self.update(t_us, x)

    # --- control law ----------------------------------------------------------------------
    def update(self, t_us: int, x: np.ndarray) -> np.ndarray:
        t0c = time.perf_counter()
        xa = x
        x = xa.tolist()          # plain floats from here on
        t = t_us * 1e-6
        dt = t - self.t_prev if not self._first else 0.0
        self._first = False
        self.t_prev = t
        # speed and heading references
        v_prev = self.v_ref
        if dt > 0.0:
            self._advance_speed(t, dt)
            psi_t = self.head_s.value(t)
            wn0, we0 = self.wind[0], self.wind[1]
            if (self.weathervane and not self.weathervane_suspended and self.mode == 0 and self.v_ref == 0.0
                    and wn0 * wn0 + we0 * we0 > 1.0):
                # hovering in a wind: turn the wing's face to it (nose or tail heading along the
                # wind, whichever is nearer), as PX4's weathervane does; in a quartering wind the
                # hover otherwise rocks in pitch (+-3 m).  The hover is then the level equilibrium
                # at the head (or tail) wind's airspeed (hover_wind_points), leaning into it
                psi_w = math.atan2(we0, wn0)
                a = (psi_w - self.psi + math.pi) % (2.0 * math.pi) - math.pi
                psi_t = psi_w if abs(a) <= 0.5 * math.pi else psi_w + math.pi
            dpsi = psi_t - self.psi
            dpsi = (dpsi + math.pi) % (2.0 * math.pi) - math.pi
            lim = self.head_rate * dt
            dpsi = min(max(dpsi, -lim), lim)
            self.psi += dpsi
            self.psi_rate = dpsi / dt
        vn, ve, vd = x[3], x[4], x[5]
        wn, we, wd = self.wind.tolist()
        an, ae, ad = vn - wn, ve - we, vd - wd
        vt = math.sqrt(an * an + ae * ae + ad * ad)
        self.v_air = vt
        V = self.v_ref
        b = self.branch
        sidx = V / self.dv
        i = int(sidx)
        if i > self.n - 2:
            i = self.n - 2
        f = sidx - i
        th = self.pitch[b][i] + f * (self.pitch[b][i + 1] - self.pitch[b][i])
        ga = self.gamma[b][i] + f * (self.gamma[b][i + 1] - self.gamma[b][i])
        # hovering (V_ref = 0, no transit) in a steady wind: the trim and gains of the level
        # equilibrium at the head wind's speed (the vehicle holds its place over the ground, so
        # it flies through the air at that speed), scheduled on the mean wind along the heading,
        # rate limited (vw_rate) so that the attitude reference leans into the wind smoothly
        if V == 0.0 and self.mode == 0:
            hw = -(self.wind[0] * math.cos(self.psi) + self.wind[1] * math.sin(self.psi))
            hw = min(max(hw, -self.vw_max), self.vw_max)
            lim = self.vw_rate * dt
            self.vw += min(max(hw - self.vw, -lim), lim)
        else:
            self.vw = 0.0
        if V == 0.0 and self.mode == 0:
            sidx = (self.vw + self.vw_max) / self.dv
            i = min(int(sidx), len(self.pitch_w) - 2)
            f = sidx - i
            th = self.pitch_w[i] + f * (self.pitch_w[i + 1] - self.pitch_w[i])
            ga = 0.0
            key = (2, i, f)
            Kb, Ub = self.Kw, self.Uw
        else:
            key = (b, i, f)
            Kb, Ub = self.K[b], self.U[b]
        if key != self._key:          # gains/trim change only while the reference speed moves
            self._key = key
            np.subtract(Kb[i + 1], Kb[i], out=self._Ki)
            self._Ki *= f
            self._Ki += Kb[i]
            np.subtract(Ub[i + 1], Ub[i], out=self._ui)
            self._ui *= f
            self._ui += Ub[i]
            self._uil = self._ui.tolist()
        self.th_ref = th
        # reference velocity (heading frame) and position
        cps, sps = math.cos(self.psi), math.sin(self.psi)
        d_target = -self.alt_s.value(t)
        in_transit = self.mode in (1, 2)
        free = self.mode == 2 and self.back_climbs   # a climbing back transit: speed and height are the vehicle's
        if free:
            vd_ref = -V * math.sin(ga)
        else:
            vd_ref = min(max(0.5 * (d_target - self.pd), -self.climb_rate), self.climb_rate)
        vh_ref = V * math.cos(ga)
        # the reference flies through the air: trims are air-relative, so a moving reference moves
        # with the wind as well (a hover reference, V = 0, holds its place over the ground)
        moving = V > 0.0
        vref_n = cps * vh_ref + (wn if moving else 0.0)
        vref_e = sps * vh_ref + (we if moving else 0.0)
        hover = not moving and not in_transit
        if hover and dt > 0.0:
            if not self._was_hover:
                # the hover begins (a back transition's end, a take-off): its reference starts at
                # the vehicle's ground velocity and brakes at hover_accel_m_s2, as a multicopter's
                # does; held over the ground at once, a tailsitter drifting with 8 m/s of cross
                # wind at the end of its transit met an 8 m/s velocity error on the hover's gains
                # and tumbled (94 deg of roll, 96 m lost)
                self._hv[0], self._hv[1] = vn, ve
            if self.hover_target is not None:
                vref_n, vref_e = self._hover_velocity(dt)
            else:
                lim = self.hover_accel_m_s2 * dt
                hv = self._hv
                sp = math.hypot(hv[0], hv[1])
                k = max(sp - lim, 0.0) / sp if sp > 0.0 else 0.0
                hv[0] *= k
                hv[1] *= k
                vref_n, vref_e = hv[0], hv[1]
        else:
            self._hv[0] = self._hv[1] = 0.0
        if dt > 0.0:
            self._was_hover = hover
        self.pn += vref_n * dt
        self.pe += vref_e * dt
        self.pd += vd_ref * dt
        # errors in the heading frame
        if free:
            ex = cps * (x[0] - self.pn) + sps * (x[1] - self.pe)
            self.pn += cps * ex
            self.pe += sps * ex
            self.pd = x[2]
        dn, de, dd = x[0] - self.pn, x[1] - self.pe, x[2] - self.pd
        ex = cps * dn + sps * de
        ey = -sps * dn + cps * de
        L = self.leash
        if ex > L or ex < -L:
            ex2 = L if ex > 0 else -L
            self.pn += cps * (ex - ex2)
            self.pe += sps * (ex - ex2)
            ex = ex2
        if ey > L or ey < -L:
            ey2 = L if ey > 0 else -L
            self.pn -= sps * (ey - ey2)
            self.pe += cps * (ey - ey2)
            ey = ey2
        ez = min(max(dd, -L), L)
        # integral action on height always and on the ground position in hover: the trims know
        # no wind, so in a steady wind the vehicle leans and thrusts more than its trim says
        if free:
            self.i_pos[2] = 0.0
        else:
            self.i_pos[2] = min(max(self.i_pos[2] + self.ki_z * ez * dt, -self.i_max), self.i_max)
        if moving or in_transit:
            self.i_pos[0] = self.i_pos[1] = 0.0
        else:
            for k, ek in ((0, ex), (1, ey)):
                self.i_pos[k] = min(max(self.i_pos[k] + self.ki_xy * ek * dt, -self.i_max), self.i_max)
        ui = self._uil
        sc = self.scale
        dvn, dve = vn - vref_n, ve - vref_e
        e = [ex + self.i_pos[0], ey + self.i_pos[1], ez + self.i_pos[2],
             cps * dvn + sps * dve, -sps * dvn + cps * dve, vd - vd_ref]
        # attitude error 2 vec(q_ref^-1 (x) q), q_ref = q_z(psi) (x) q_y(theta)
        # coordinated-turn feed-forward in wing-borne flight: bank atan(V psi_dot / g), rate
        # limited, and the body rates of that turn as the rate reference
        r_psi = self.psi_rate
        phi_t = 0.0
        if self.mode == 0 and V >= self.v_hi:
            phi_t = math.atan(V * r_psi / self.g)
            phi_t = min(max(phi_t, -self.bank_max), self.bank_max)
        lim = self.bank_rate * dt
        self.phi += min(max(phi_t - self.phi, -lim), lim)
        phi = self.phi
        cr, sr = math.cos(0.5 * phi), math.sin(0.5 * phi)
        ch, sh = math.cos(0.5 * th), math.sin(0.5 * th)
        cy, sy = math.cos(0.5 * self.psi), math.sin(0.5 * self.psi)
        rw = cr * ch * cy + sr * sh * sy
        rx = sr * ch * cy - cr * sh * sy
        ry = cr * sh * cy + sr * ch * sy
        rz = cr * ch * sy - sr * sh * cy
        sth, cth = math.sin(th), math.cos(th)
        w_ref = (-sth * r_psi, math.sin(phi) * cth * r_psi, math.cos(phi) * cth * r_psi)
        qw, qx, qy, qz = x[6], x[7], x[8], x[9]
        # conjugate(r) (x) q
        dw = rw * qw + rx * qx + ry * qy + rz * qz
        dx_ = rw * qx - rx * qw - ry * qz + rz * qy
        dy_ = rw * qy + rx * qz - ry * qw - rz * qx
        dz_ = rw * qz - rx * qy + ry * qx - rz * qw
        sgn = 2.0 if dw >= 0.0 else -2.0
        ea = (sgn * dx_, sgn * dy_, sgn * dz_)
        e += ea
        e += (x[10] - w_ref[0], x[11] - w_ref[1], x[12] - w_ref[2])
        a0 = S.I_ACT0
        e += [x[a0] / sc[0] - ui[0], x[a0 + 1] / sc[1] - ui[1], x[a0 + 2] / sc[2] - ui[2], x[a0 + 3] / sc[3] - ui[3]]
        self.e[:] = e
        du = self._Ki.dot(self.e).tolist()
        sat = False
        uo = self.u
        for k in range(4):
            c = ui[k] - du[k]
            if c < self.u_lo[k]:
                c, sat = self.u_lo[k], True
            elif c > self.u_hi[k]:
                c, sat = self.u_hi[k], True
            uo[k] = c
        if sat:
            self.n_saturated += 1
        # figures
        h = -x[2]
        h_sp = -d_target
        aerr = h - h_sp
        if abs(aerr) > self.max_alt_err:
            self.max_alt_err = abs(aerr)
        if -aerr > self.alt_lost:
            self.alt_lost = -aerr
        att = math.sqrt(ea[0] * ea[0] + ea[1] * ea[1] + ea[2] * ea[2])
        if att > self.max_att_err:
            self.max_att_err = att
        pitch = math.degrees(quat_to_euler(xa[S.QUAT])[1])
        beta = 0.0
        if vt > 5.0:
            vy_b = rot_n2b(qw, qx, qy, qz, an, ae, ad)[1]
            beta = math.degrees(math.asin(max(-1.0, min(1.0, vy_b / vt))))
            if abs(beta) > self.max_beta:
                self.max_beta = abs(beta)
        gs = math.sqrt(vn * vn + ve * ve)
        if V > self.v_ref_max:
            self.v_ref_max = V
        if self.t_front0 is None and V > 0.0 and v_prev == 0.0:
            self.t_front0 = t
        if self.t_front0 is not None and self.t_front1 is None and vt >= self.v_hi and pitch < 30.0:
            self.t_front1 = t
        if self.t_front1 is not None and self.t_back0 is None and self.mode in (2, 3):
            self.t_back0 = t
        if self.t_back0 is not None and self.t_back1 is None and gs < 0.5 and pitch > 80.0:
            self.t_back1 = t
        lg = self._log
        lg[0], lg[1], lg[2], lg[3] = V, math.degrees(th), math.degrees(ga), math.degrees(self.psi)
        lg[4], lg[5], lg[6], lg[7] = -self.pd, aerr, math.degrees(att), vt
        lg[8], lg[9], lg[10], lg[11] = pitch, beta, float(b), 1.0 if in_transit else 0.0
        self.n_updates += 1
        self.t_cpu += time.perf_counter() - t0c
        return self.u
