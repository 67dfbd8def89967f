"""The built-in autopilot as the runner's actuator source: the vehicle's controller under the guidance
state machine, with the MAVLink endpoint's commands applied and its telemetry sent in step with the
simulation.

Every control update (``control_rate_hz``) the controller runs while the motors are on (armed and
flying), else the idle commands (motors stopped, servos at the hover trim); every
``guidance_period_s`` the endpoint's queued commands are applied and the guidance steps; the
endpoint's telemetry goes out on simulated time.  Pacing: ``speed_factor`` simulated seconds per
wall second (:class:`sitl.clock.WallSchedule`, outside the physics), or none (``max_speed``).
"""
from __future__ import annotations

import math

import numpy as np

from vehicle_models import state as S
from vehicle_models.frames import quat_to_euler

from ..clock import WallSchedule
from ..controllers import SourceError
from .guidance import Guidance, NavState, make_airframe
from .params import ParamTable

VTOL_CODE = {"MC": 3, "FW": 4, "TRANSITION_TO_FW": 1, "TRANSITION_TO_MC": 2}
MODE_CODE = {"HOLD": 0, "TAKEOFF": 1, "MISSION": 2, "RTL": 3, "LAND": 4}


def heading_of(q) -> float:
    """Heading (rad) of a vehicle at any pitch, from level flight to a tailsitter's hover: the
    Euler (ZYX) yaw while the nose is within 60 deg of the horizon; above that (yaw is singular at
    90 deg) the horizontal direction of the belly ``z_B``, which for ``q = q_z(psi) q_y(theta)`` is
    ``psi`` at every pitch between 0 and 180 deg (not used in level flight, where a bank tilts it)."""
    w, x, y, z = q
    s_pitch = -2.0 * (x * z - w * y)                 # sin(theta) = -R[2, 0]
    if abs(s_pitch) < 0.866:
        return quat_to_euler(q)[2]
    zn, ze = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x)
    return math.atan2(ze, zn) if s_pitch > 0.0 else math.atan2(-ze, -zn)


class BuiltinAutopilot:
    """``ActuatorSource``: controller + guidance + endpoint (module docstring)."""

    def __init__(self, vehicle, physics_rate_hz: int, params: ParamTable, endpoint=None,
                 control_rate_hz: int = 250, guidance_period_s: float = 0.04, speed_factor: float | None = 1.0,
                 pace=None, ready_after_s: float = 2.0):
        from ..control.builtin import make_builtin
        self.vehicle = vehicle
        self.kind = vehicle.name
        self.ctrl = make_builtin(vehicle, 0.0, 0.0, 0.0, physics_rate_hz, control_rate_hz)
        self.period_steps = self.ctrl.period_steps
        self.dt_s = self.period_steps / physics_rate_hz
        self.params = params
        self.air = make_airframe(self.kind, self.ctrl, params)
        if "VT_B_DEC_MSS" not in params.user_set:
            params.set("VT_B_DEC_MSS", self.air.BACK_DECEL_M_S2)
        self.guidance = Guidance(self.air, params, period_s=guidance_period_s)
        self.every = max(1, round(guidance_period_s / self.dt_s))
        self.endpoint = endpoint
        self.speed_factor = speed_factor
        self.pace = pace if pace is not None else (WallSchedule() if speed_factor else None)
        self.ready_after_s = ready_after_s
        self.motors = [i for i, a in enumerate(vehicle.actuators) if a.unit == "rad/s"]
        self.wind = vehicle.mean_wind_N         # the steady wind: gusts are not known to an autopilot
        self.log_columns = list(self.ctrl.log_columns) + ["ap_mode", "ap_vtol_state", "ap_armed"]
        self.n_updates = 0
        self.nav: NavState | None = None
        self.u_idle = self._idle_commands()
        self.u = self.u_idle.copy()
        self.on_ready = None            # called once the autopilot is ready to arm
        self.open_ended = endpoint is not None      # flown from outside: as long as it is flown
        self.accepts_faults = True                  # the runner gives it its fault schedule
        self.fault_schedule = None

    def _idle_commands(self) -> np.ndarray:
        """Motors stopped, servos at the hover trim (the tilt-wing's wing and canard up)."""
        if self.kind == "tiltwing":
            u = np.array(self.ctrl.u0_l[0], dtype=float)
        else:
            u = np.array(self.ctrl.U[0][0], dtype=float)
        u[self.motors] = 0.0
        return u

    def nav_state(self, t_s: float, x: np.ndarray) -> NavState:
        wn, we, wd = (float(w) for w in self.wind)
        an, ae, ad = x[3] - wn, x[4] - we, x[5] - wd
        return NavState(t_s, float(x[0]), float(x[1]), float(-x[2]), float(x[3]), float(x[4]), float(x[5]),
                        heading_of(x[S.QUAT]), math.sqrt(an * an + ae * ae + ad * ad), wn, we,
                        self.air.thrust_tilt(x[S.QUAT]))

    # --- ActuatorSource ------------------------------------------------------------------------------
    def reset(self, t_us: int, x: np.ndarray) -> np.ndarray:
        self.guidance.home_ne = (float(x[0]), float(x[1]))
        # heights from where the body origin rests on the ground in the start's attitude (a tailsitter's
        # on its tail), as PX4's estimate has them, whether the flight starts there or in the air
        standing = np.array(x, dtype=float)
        self.vehicle.place_on_ground(standing)
        self.guidance.h_rest = float(-standing[2])
        self.nav = self.nav_state(t_us * 1e-6, x)
        self.guidance._x = x
        if self.pace is not None:
            self.pace.restart()
        if self.endpoint is not None:
            self.endpoint.start(self, x)
        return self.u

    def update(self, t_us: int, x: np.ndarray) -> np.ndarray:
        t = t_us * 1e-6
        g = self.guidance
        if self.n_updates % self.every == 0:
            if not np.isfinite(x).all():
                raise SourceError("the vehicle's state is not finite")
            self.nav = st = self.nav_state(t, x)
            g._x = x
            if not g.ready and t >= self.ready_after_s:
                g.ready = True
                g.event(t, "Ready for takeoff!")
                if self.on_ready is not None:
                    self.on_ready()
            if self.endpoint is not None:
                self.endpoint.apply_commands(self, st)
            g.step(st)
            if self.endpoint is not None:
                self.endpoint.tick(self, t, x, st)
        self.n_updates += 1
        if g.motors_on:
            self.u = self.ctrl.update(t_us, x)
        else:
            self.u = self.u_idle
        if self.pace is not None:
            self.pace.wait(self.dt_s / self.speed_factor)
        return self.u

    def log_values(self) -> list[float]:
        g = self.guidance
        return list(self.ctrl.log_values()) + [float(MODE_CODE.get(g.mode, -1)), float(VTOL_CODE[g.vtol]),
                                               1.0 if g.armed else 0.0]

    def close(self) -> None:
        if self.endpoint is not None:
            self.endpoint.close()

    def stats(self) -> dict:
        g = self.guidance
        out = {"autopilot": "builtin", "mode": g.mode, "vtol_state": g.vtol, "landed_state": g.landed,
               "armed": g.armed, "events": [[round(e.t_s, 3), e.text] for e in g.events[-200:]]}
        if self.endpoint is not None:
            out["mavlink"] = self.endpoint.stats()
        return out
