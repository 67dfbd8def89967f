"""The Python face of a vehicle: actuators, parameters, and its compiled physics.

A vehicle module provides three jitted functions of the same shape (python-control style):

* ``derivatives_into(t, x, u, params, dx)``: pure right-hand side ``dx = f(t, x, u)``;
* ``step_n(x, u, params, dt, n, t0)``: ``n`` RK4 steps in place;
* ``outputs(t, x, u, params)``: the ``OUT_*`` quantities of :mod:`vehicle_models.state`.

``u`` is the vector of normalised actuator commands in the order of ``Vehicle.actuators``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from . import state as S
from .contact import PT_FOOT, PT_NCOL, static_sink_m
from .errors import ConfigError
from .frames import euler_to_quat, rot_b2n
from .params import ParamReader

N_CONTROLS = 16  # HIL_ACTUATOR_CONTROLS.controls[]


@dataclass(frozen=True)
class Environment:
    """Gravity, air and wind; SI units, NED."""
    gravity_m_s2: float = 9.80665
    air_density_kg_m3: float | None = None   # None: ISA at the vehicle's altitude
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    home_alt_msl_m: float = 0.0

    def pack(self) -> np.ndarray:
        env = np.zeros(S.ENV_N)
        env[S.ENV_G] = self.gravity_m_s2
        env[S.ENV_RHO] = -1.0 if self.air_density_kg_m3 is None else self.air_density_kg_m3
        env[S.ENV_WIND:S.ENV_WIND + 3] = self.wind_ned_m_s
        env[S.ENV_ALT0] = self.home_alt_msl_m
        return env


@dataclass(frozen=True)
class ControlChannel:
    """One autopilot output driving one actuator: ``command = offset + scale * controls[index]``."""
    index: int          # position in HIL_ACTUATOR_CONTROLS.controls (PX4 output PWM_MAIN_FUNC<index+1>)
    actuator: int       # position in Vehicle.actuators
    scale: float        # +-1 for a straight or reversed output; e.g. -0.5 for PX4's -1..1 tilt servo on our 0..1 tilt
    offset: float = 0.0


@dataclass(frozen=True)
class ControlMap:
    """Autopilot outputs -> normalised actuator commands (the vehicle file's ``[px4]`` table), and
    the autopilot's body frame."""
    airframe: str       # the PX4 airframe whose outputs this follows
    channels: tuple[ControlChannel, ...]
    #: q_BA: the autopilot's body frame A as a rotation of the vehicle's FRD frame B (v_B = R(q_BA) v_A);
    #: identity unless the autopilot flies the vehicle in another frame (a PX4 tailsitter: its hover frame)
    board_q_BA: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


def _board_q(r: ParamReader, prefix: str) -> tuple[float, float, float, float]:
    """``[prefix] body_frame_euler_deg`` (roll, pitch, yaw, ZYX) as q_BA; identity when absent."""
    if f"{prefix}.body_frame_euler_deg" not in r.values:
        return (1.0, 0.0, 0.0, 0.0)
    roll, pitch, yaw = r.vec(f"{prefix}.body_frame_euler_deg", 3)
    if not all(-180.0 <= a <= 180.0 for a in (roll, pitch, yaw)):
        raise ConfigError(r.path, f"{prefix}.body_frame_euler_deg", "three angles in -180..180 deg")
    return tuple(float(c) for c in euler_to_quat(math.radians(roll), math.radians(pitch), math.radians(yaw)))


def _actuator_once(r: ParamReader, k: str, names: list[str], used: set[str]) -> str:
    """Row ``k``'s ``actuator``: one of ``names`` not mapped before (added to ``used``)."""
    name = r.str(k + "actuator")
    if name not in names or name in used:
        raise ConfigError(r.path, k + "actuator", f"an actuator of this vehicle not mapped twice ({', '.join(names)}), got {name!r}")
    used.add(name)
    return name


def _whole_once(r: ParamReader, key: str, lo: int, hi: int, used: set[int]) -> int:
    """``key``: a whole number in lo..hi not used by an earlier row (added to ``used``)."""
    v = r.float(key, lo, hi)
    if v != int(v) or int(v) in used:
        raise ConfigError(r.path, key, f"a whole number in {lo}..{hi} used once, got {v:g}")
    used.add(int(v))
    return int(v)


def _scale_offset(r: ParamReader, k: str) -> tuple[float, float]:
    """Row ``k``'s ``scale_nd`` (non-zero, |scale| <= 10) and ``offset_nd`` (default 0)."""
    scale = r.float(k + "scale_nd", -10.0, 10.0)
    if scale == 0.0:
        raise ConfigError(r.path, k + "scale_nd", "a non-zero scale")
    return scale, r.float(k + "offset_nd", -10.0, 10.0) if (k + "offset_nd") in r.values else 0.0


def read_control_map(r: ParamReader, actuators: Sequence[S.Actuator], prefix: str = "px4") -> ControlMap | None:
    """Read ``[prefix]`` (``airframe``) and its ``[[prefix.output]]`` rows, or None if absent.

    Each row: ``actuator = "<name>"``, ``control_index_nd`` (0..15), ``scale_nd`` (non-zero,
    |scale| <= 10) and optionally ``offset_nd``: ``command = offset + scale * control``.
    Every actuator may appear once; unmapped actuators stay at zero command.  Optional
    ``body_frame_euler_deg`` (roll, pitch, yaw, ZYX): the autopilot's body axes as the vehicle's
    rotated by these angles (a PX4 tailsitter's hover frame is the wing's pitched by -90 deg).
    """
    n = r.count(f"{prefix}.output")
    if n == 0:
        return None
    names = [a.name for a in actuators]
    airframe = r.str(f"{prefix}.airframe")
    board = _board_q(r, prefix)
    channels, used_idx, used_act = [], set(), set()
    for i in range(n):
        k = f"{prefix}.output[{i}]."
        name = _actuator_once(r, k, names, used_act)
        idx = _whole_once(r, k + "control_index_nd", 0, N_CONTROLS - 1, used_idx)
        scale, offset = _scale_offset(r, k)
        channels.append(ControlChannel(idx, names.index(name), scale, offset))
    return ControlMap(airframe, tuple(channels), board)


@dataclass(frozen=True)
class ServoOutput:
    """One ArduPilot servo output driving one actuator (the vehicle file's ``[[ardupilot.output]]``)."""
    servo: int          # SERVOn, 1..32: the position n-1 in the JSON backend's pwm[]
    function: int       # the SERVOn_FUNCTION the parameter file gives it (checked against the file)
    actuator: int       # position in Vehicle.actuators
    kind: str           # "range" (0..1 over SERVOn_MIN..MAX: motors, throttle, tilt) or "angle" (-1..1 about TRIM)
    scale: float        # command = offset + scale * normalised output
    offset: float = 0.0


@dataclass(frozen=True)
class ArdupilotMap:
    """ArduPilot's outputs -> actuator commands, and its parameter file (``[ardupilot]``)."""
    params: str                         # the parameter file's name in sitl/ardupilot/params/
    outputs: tuple[ServoOutput, ...]
    board_q_BA: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    scripts: tuple[str, ...] = ()       # Lua scripts' names in sitl/ardupilot/scripts/ (run with SCR_ENABLE 1)


def read_ardupilot_map(r: ParamReader, actuators: Sequence[S.Actuator]) -> ArdupilotMap | None:
    """Read ``[ardupilot]`` (``params``, optionally ``script``: a Lua file in sitl/ardupilot/scripts/) and its ``[[ardupilot.output]]`` rows,
    or None if absent.

    Each row: ``actuator``, ``servo_nd`` (1..32), ``function_nd`` (ArduPilot's SERVOn_FUNCTION),
    ``kind`` ("range" or "angle", how ArduPilot's SRV_Channel turns that function into PWM),
    ``scale_nd`` (non-zero) and optionally ``offset_nd``.  Every actuator and servo appears once."""
    n = r.count("ardupilot.output")
    if n == 0:
        return None
    names = [a.name for a in actuators]
    board = _board_q(r, "ardupilot")
    outs, used_servo, used_act = [], set(), set()
    for i in range(n):
        k = f"ardupilot.output[{i}]."
        name = _actuator_once(r, k, names, used_act)
        servo = _whole_once(r, k + "servo_nd", 1, 32, used_servo)
        function = r.float(k + "function_nd", 1, 200)
        kind = r.str(k + "kind")
        if kind not in ("range", "angle"):
            raise ConfigError(r.path, k + "kind", f"'range' or 'angle', got {kind!r}")
        scale, offset = _scale_offset(r, k)
        outs.append(ServoOutput(servo, int(function), names.index(name), kind, scale, offset))
    scripts = ()
    if "ardupilot.script" in r.values:
        name = r.str("ardupilot.script")
        if not name.endswith(".lua") or "/" in name:
            raise ConfigError(r.path, "ardupilot.script", f"a Lua file's name (NAME.lua), got {name!r}")
        scripts = (name,)
    return ArdupilotMap(r.str("ardupilot.params"), tuple(outs), board, scripts)


@dataclass(frozen=True)
class ContactParams:
    """The vehicle file's ``[contact]`` table and its ``[[contact.point]]`` rows (:mod:`.contact`)."""
    k_N_m: float             # normal spring per point
    c_N_s_m: float           # normal damper per point
    mu: float                # friction coefficient
    ct_N_s_m: float          # regularisation of the airframe points' Coulomb friction
    sigma0_N_m: float        # feet: bristle stiffness
    sigma1_N_s_m: float      # feet: bristle damping
    tau_s: float             # feet: bristle relaxation (overstress, off the ground)
    points: np.ndarray       # rows r_B (3), foot index (-1: airframe point): contact.PT_*
    reach_m: float           # largest distance of a point from the CG


def read_contact(r: ParamReader) -> ContactParams:
    """``[contact]``: ``stiffness_N_m``, ``damping_N_s_m``, ``friction_coefficient_nd``,
    ``tangential_damping_N_s_m`` and, for the feet, ``bristle_stiffness_N_m``,
    ``bristle_damping_N_s_m`` and ``bristle_time_constant_s`` (at least 1 ms: RK4 stability, see
    :mod:`.contact`); each ``[[contact.point]]``: ``frd_m`` and optionally ``foot = true`` (a point
    the vehicle stands on: it sticks; the others slide with regularised friction)."""
    k = r.float("contact.stiffness_N_m", 1.0)
    c = r.float("contact.damping_N_s_m", 0.0)
    mu = r.float("contact.friction_coefficient_nd", 0.0)
    ct = r.float("contact.tangential_damping_N_s_m", 0.0)
    n = r.count("contact.point")
    pts = np.zeros((n, PT_NCOL))
    feet = 0
    for i in range(n):
        pts[i, :3] = r.vec(f"contact.point[{i}].frd_m", 3)
        pts[i, PT_FOOT] = -1.0
        if r.flag(f"contact.point[{i}].foot"):
            pts[i, PT_FOOT] = feet
            feet += 1
    if feet:
        s0 = r.float("contact.bristle_stiffness_N_m", 1.0)
        s1 = r.float("contact.bristle_damping_N_s_m", 0.0)
        tau = r.float("contact.bristle_time_constant_s", 1e-3, 1.0)
    else:       # no feet: the bristle keys are not needed (check_all_used reports them if given)
        s0, s1, tau = 1.0, 0.0, 1.0
    reach = float(np.max(np.linalg.norm(pts[:, :3], axis=1))) if n else 0.0
    return ContactParams(k, c, mu, ct, s0, s1, tau, pts, reach)


class Vehicle:
    """Base class; a subclass sets the jitted functions and builds ``params`` from its file."""

    name: str = ""
    #: how an external autopilot's outputs drive the actuators (None: no autopilot mapping)
    control_map: ControlMap | None = None
    #: the same for ArduPilot's JSON backend (None: no ArduPilot mapping)
    ardupilot_map: ArdupilotMap | None = None
    derivatives_into: Callable
    step_n_impl: Callable
    outputs_impl: Callable

    def __init__(self, path: Path, actuators: Sequence[S.Actuator], params: tuple,
                 mass_kg: float, contact: ContactParams, rate_states: Sequence[str] = (),
                 i_foot0: int | None = None):
        """``rate_states``: actuators whose rate is a state too (servos that move mass, with a finite
        acceleration), in the order their rates follow the actuator states, rad/s.  The feet's
        bristle deflections (north, east, m) follow them, from ``i_foot0`` (the index the vehicle's
        compiled code uses, checked here)."""
        self.path = Path(path)
        self.actuators = tuple(actuators)
        self.rate_states = tuple(rate_states)
        self.params = params
        self.mass_kg = mass_kg
        self.contact_points_B = np.ascontiguousarray(contact.points[:, :3])
        self.contact_k_N_m = contact.k_N_m
        #: indices (rows of contact_points_B) of the feet, in the order of their bristle states
        self.feet = tuple(int(i) for i in np.flatnonzero(contact.points[:, PT_FOOT] >= 0))
        self.i_foot0 = S.n_states(len(self.actuators)) + len(self.rate_states)
        if i_foot0 is not None and i_foot0 != self.i_foot0:
            raise ValueError(f"{type(self).__name__}: foot states at {self.i_foot0}, compiled for {i_foot0}")
        self.n_states = self.i_foot0 + 2 * len(self.feet)
        self.set_environment(Environment())

    # --- environment -----------------------------------------------------------------------
    def set_environment(self, env: Environment) -> None:
        self.params[0][:S.ENV_N] = env.pack()
        self.mean_wind_N[:] = env.wind_ned_m_s

    @property
    def mean_wind_N(self) -> np.ndarray:
        """The steady wind (NED, m/s) of the last :meth:`set_environment`: what a controller may
        know of the air.  The physics' own wind slot also carries the disturbances a run adds
        between steps (``sitl.disturbances``); this array does not, and follows set_environment
        in place (a controller may hold it)."""
        w = self.__dict__.get("_mean_wind_N")
        if w is None:
            w = self._mean_wind_N = self.params[0][S.ENV_WIND:S.ENV_WIND + 3].copy()
        return w

    @property
    def gravity_m_s2(self) -> float:
        return float(self.params[0][S.ENV_G])

    # --- actuators -------------------------------------------------------------------------
    @property
    def actuator_names(self) -> list[str]:
        return [a.name for a in self.actuators]

    def command_vector(self, commands: dict[str, float]) -> np.ndarray:
        """Normalised commands in actuator order; unnamed actuators get 0 (or cmd_min if > 0)."""
        u = np.array([max(a.cmd_min, 0.0) for a in self.actuators])
        index = {a.name: i for i, a in enumerate(self.actuators)}
        for k, v in commands.items():
            u[index[k]] = v
        return u

    def steady_actuator_states(self, u: np.ndarray) -> np.ndarray:
        """Physical actuator states that commands ``u`` settle to, then the servo rates (0), then the
        feet's bristle deflections (0, relaxed): the state vector from ``state.I_ACT0`` on."""
        return np.array([a.scale * min(max(c, a.cmd_min), a.cmd_max)
                         for a, c in zip(self.actuators, u)]
                        + [0.0] * (len(self.rate_states) + 2 * len(self.feet)))

    @property
    def foot_states(self) -> slice:
        """The feet's bristle deflections in ``x``: foot ``j`` north at ``2 j``, east at ``2 j + 1``, m."""
        return slice(self.i_foot0, self.n_states)

    def rate_columns(self) -> list[str]:
        """Log column names of the servo rate states."""
        return [f"rate_{name}_rad_s" for name in self.rate_states]

    def foot_columns(self) -> list[str]:
        """Log column names of the feet's bristle deflections (after the rate states)."""
        return [f"foot{j}_stick_{axis}_m" for j in range(len(self.feet)) for axis in ("n", "e")]

    # --- physics ---------------------------------------------------------------------------
    def _check_state(self, x: np.ndarray) -> None:
        # the jitted functions index the foot states without bounds checks: a state of another
        # layout (an older file's, another vehicle's) would be read and written past its end
        if np.shape(x) != (self.n_states,):
            raise ValueError(f"{self.name}: a state of {self.n_states} values, got shape {np.shape(x)}")

    def derivatives(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Pure ``dx/dt`` (a new array)."""
        self._check_state(x)
        dx = np.empty(self.n_states)
        type(self).derivatives_into(t, np.ascontiguousarray(x, dtype=float),
                                    np.ascontiguousarray(u, dtype=float), self.params, dx)
        return dx

    def step(self, x: np.ndarray, u: np.ndarray, dt: float, n: int = 1, t0: float = 0.0) -> None:
        """Advance ``x`` in place by ``n`` RK4 steps of ``dt`` seconds with commands held."""
        self._check_state(x)
        type(self).step_n_impl(x, u, self.params, dt, n, t0)

    def outputs(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        self._check_state(x)
        return type(self).outputs_impl(t, x, u, self.params)

    # --- initial states --------------------------------------------------------------------
    def initial_state(self, position_N=(0.0, 0.0, 0.0), q_NB=(1.0, 0.0, 0.0, 0.0),
                      velocity_N=(0.0, 0.0, 0.0), rates_B=(0.0, 0.0, 0.0),
                      actuator_states: np.ndarray | None = None,
                      on_ground: bool = False) -> np.ndarray:
        x = np.zeros(self.n_states)
        x[S.POS] = position_N
        x[S.VEL] = velocity_N
        x[S.QUAT] = q_NB
        x[S.RATE] = rates_B
        if actuator_states is not None:     # the feet's deflections may be left out (relaxed)
            x[S.I_ACT0:S.I_ACT0 + len(actuator_states)] = actuator_states
        if on_ground:
            self.place_on_ground(x)
        return x

    def place_on_ground(self, x: np.ndarray) -> None:
        """Put the vehicle at rest on the flat ground, in static equilibrium on its contact points.

        First guess: the lowest points share the weight equally (sink ``m g / (n k)``).  Then the
        height and a small tilt about North and East are solved so that the vertical acceleration
        and the angular accelerations about the horizontal axes vanish (``least_squares`` on the
        vehicle's own derivatives, actuators held at their states), so a vehicle whose CG is not
        centred over its feet starts settled instead of rocking.
        """
        from scipy.optimize import least_squares

        from .frames import quat_mul, quat_to_dcm

        q0 = np.array(x[S.QUAT])
        downs = np.array([rot_b2n(*q0, *p)[2] for p in self.contact_points_B])
        lowest = downs.max()
        n_touch = int(np.sum(downs > lowest - 1e-9))
        x[2] = -lowest + static_sink_m(self.mass_kg, self.gravity_m_s2, self.contact_k_N_m, n_touch)
        x[S.VEL] = 0.0
        x[S.RATE] = 0.0
        x[self.foot_states] = 0.0           # relaxed bristles: the feet stand where they touched
        u = np.array([s / a.scale if a.scale else 0.0 for s, a in zip(x[S.I_ACT0:], self.actuators)])
        d0 = float(x[2])

        def trial(z: np.ndarray) -> np.ndarray:
            xt = x.copy()
            xt[2] = d0 + z[0]
            h = 0.5 * np.array([0.0, z[1], z[2], 0.0])     # small rotation about N and E
            h[0] = np.sqrt(1.0 - h[1] ** 2 - h[2] ** 2)
            xt[S.QUAT] = quat_mul(h, q0)
            return xt

        def residual(z: np.ndarray) -> np.ndarray:
            xt = trial(z)
            dx = self.derivatives(0.0, xt, u)
            wdot_N = quat_to_dcm(xt[S.QUAT]) @ dx[S.RATE]
            return np.array([dx[5], wdot_N[0] * 0.1, wdot_N[1] * 0.1])

        sol = least_squares(residual, np.zeros(3), xtol=1e-15, ftol=1e-15, gtol=1e-15,
                            bounds=([-0.05, -0.2, -0.2], [0.05, 0.2, 0.2]))
        x[:] = trial(sol.x)

    def state_names(self) -> list[str]:
        return (["north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s",
                 "qw", "qx", "qy", "qz", "p_rad_s", "q_rad_s", "r_rad_s", "charge_used_mAh", "energy_J"]
                + [a.column for a in self.actuators] + self.rate_columns() + self.foot_columns())

