"""``[controller] kind = "builtin"``: the reference controller of each built-in vehicle."""
from __future__ import annotations

import math

import numpy as np

from vehicle_models import Vehicle
from vehicle_models import state as S
from vehicle_models.frames import euler_to_quat, quat_mul

from .setpoints import Schedule


def make_builtin(vehicle: Vehicle, speed_m_s, altitude_m, heading_deg, physics_rate_hz: int,
                 control_rate_hz: int):
    """The vehicle's built-in controller following the speed/altitude/heading schedules.

    ``speed_m_s``, ``altitude_m``, ``heading_deg``: a number or ``[[t_s, value], ...]``.
    """
    speed, alt = Schedule(speed_m_s), Schedule(altitude_m)
    hdg = Schedule(heading_deg)
    heading = Schedule([[t, math.radians(v)] for t, v in zip(hdg.t, hdg.v)])
    if vehicle.name == "tiltwing":
        from .tiltwing_ctrl import TiltwingController
        return TiltwingController(vehicle, speed, alt, heading, physics_rate_hz, control_rate_hz)
    if vehicle.name == "tailsitter":
        from .tailsitter_ctrl import TailsitterController
        return TailsitterController(vehicle, speed, alt, heading, physics_rate_hz, control_rate_hz)
    raise ValueError(f"no built-in controller for vehicle {vehicle.name!r}")


def trim_initial_state(vehicle: Vehicle, ctrl, speed_m_s: float, altitude_m: float,
                       heading_deg: float) -> np.ndarray:
    """A state on the controller's trim corridor: the steady point nearest ``speed_m_s``
    (level, unaccelerated; for the tailsitter hover or wing-borne flight), at ``altitude_m``,
    flying along ``heading_deg``, actuators at their trim.

    The trims are air-relative: in a steady wind the state moves with the air (ground velocity =
    trim velocity + wind), except the tailsitter's hover, whose reference holds its place over
    the ground.  (Started at the trim's velocity over the ground, a tilt-wing at 30 m/s in an
    8 m/s quartering head wind began at 36 m/s of airspeed and 9 deg of sideslip, off its
    corridor's end, and never slowed; hovering in a head wind it began at 8 m/s of airspeed.)"""
    psi = math.radians(heading_deg)
    yaw = np.array([math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)])
    if vehicle.name == "tiltwing":
        cor = ctrl.corridor
        i = int(np.argmin(np.abs(cor["speed"] - speed_m_s)))
        x = cor["x"][i].copy()
    elif vehicle.name == "tailsitter":
        t = ctrl.tables
        steady = [k for k in range(len(t["speed"])) if t["accel"][0, k] == 0.0 and t["gamma"][0, k] == 0.0]
        i = min(steady, key=lambda k: abs(t["speed"][k] - speed_m_s))
        x = vehicle.initial_state((0.0, 0.0, 0.0), euler_to_quat(0.0, float(t["pitch"][0, i]), 0.0),
                                  (float(t["speed"][i]), 0.0, 0.0), (0.0, 0.0, 0.0),
                                  vehicle.steady_actuator_states(t["u"][0, i]))
    else:
        raise ValueError(f"no built-in controller for vehicle {vehicle.name!r}")
    x[0:3] = (0.0, 0.0, -altitude_m)
    vx, vy = x[3], x[4]
    x[3], x[4] = math.cos(psi) * vx - math.sin(psi) * vy, math.sin(psi) * vx + math.cos(psi) * vy
    x[S.QUAT] = quat_mul(yaw, x[S.QUAT])
    if vehicle.name == "tiltwing" or x[3] * x[3] + x[4] * x[4] > 0.0:
        x[3:6] += vehicle.mean_wind_N
    return x


def corridor_table(vehicle: Vehicle, ctrl) -> tuple[list[str], list[list[float]]]:
    """The controller's steady trim points as ``(columns, rows)``, physical units (as Fig. 4)."""
    names = [a.name for a in vehicle.actuators]
    scale = np.array([a.scale for a in vehicle.actuators])
    if vehicle.name == "tiltwing":
        c = ctrl.corridor
        speed, pitch, u = c["speed"], c["theta"], c["u"]
        extra = {"power_W": c["power"], "cost_eq43": c["j"]}
    else:
        t = ctrl.tables
        speed, pitch, u = t["speed"], t["pitch"][0], t["u"][0]
        extra = {"climb_angle_deg": np.degrees(t["gamma"][0]), "accel_m_s2": t["accel"][0]}
    phys = u * scale
    cols = ["speed_m_s", "pitch_deg"]
    data = [speed, np.degrees(pitch)]
    for i, n in enumerate(names):
        unit = vehicle.actuators[i].unit
        if unit == "rad":
            cols.append(f"{n}_deg")
            data.append(np.degrees(phys[:, i]))
        else:
            cols.append(f"{n}_rpm")
            data.append(phys[:, i] * 60.0 / (2.0 * math.pi))
    for k, v in extra.items():
        cols.append(k)
        data.append(np.asarray(v, dtype=float))
    return cols, np.column_stack(data).tolist()
