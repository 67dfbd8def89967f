"""``[controller] kind = "builtin"``: the reference controller of each built-in vehicle."""
from __future__ import annotations

import math

from vehicle_models import Vehicle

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
