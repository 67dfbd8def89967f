"""The flat float64 state vector, its named slices, and the common parameter/output slots.

State ``x`` (all vehicles)::

    x[0:3]    p_N      position of the reference point (the CG for rigid vehicles), NED, m
    x[3:6]    v_N      velocity of that point, NED, m/s
    x[6:10]   q_NB     attitude quaternion [w, x, y, z], FRD body -> NED
    x[10:13]  w_B      body rates [p, q, r], rad/s
    x[13]     charge   battery charge used, mAh (current through the pack, :mod:`.battery`)
    x[14]     energy   electrical energy drawn, J
    x[15:]    actuator states in physical units (rotor speed rad/s, deflection or tilt rad), then
              the servo rates of ``Vehicle.rate_states`` (rad/s), then the feet's bristle
              deflections, north and east per foot (m, :mod:`.contact`): ``Vehicle.foot_states``.
              Code that means the actuators takes ``x[I_ACT0:I_ACT0 + len(actuators)]``.

Parameters are a tuple ``(scalars, ...)`` of float64 arrays; ``scalars[0:ENV_N]`` is the
environment, the same for every vehicle, the rest is the vehicle's own.
"""
from __future__ import annotations

from dataclasses import dataclass

POS = slice(0, 3)
VEL = slice(3, 6)
QUAT = slice(6, 10)
RATE = slice(10, 13)
I_P0 = 0
I_V0 = 3
I_Q0 = 6
I_W0 = 10
I_CHARGE = 13
I_ENERGY = 14
I_ACT0 = 15

# environment slots of params[0]
ENV_G = 0          # gravity, m/s^2 (down)
ENV_RHO = 1        # air density override, kg/m^3; negative: ISA at the vehicle's altitude
ENV_WIND = 2       # 2..4 wind velocity, NED, m/s
ENV_GUST_W = 5     # 5..7 angular velocity of the air (angular turbulence), body FRD, rad/s: the
                   # aerodynamics see the body rates relative to it, w_B - w_gust_B
ENV_ALT0 = 8       # altitude MSL of the NED origin (home), m
ENV_N = 9

# outputs(t, x, u, params) slots
OUT_SF_B = 0       # 0..2 specific force at the reference point (the IMU), body FRD, m/s^2:
                   #      its inertial acceleration minus gravity (rigid body: F_B / m)
OUT_AIRSPEED = 3   # true airspeed of the CG, m/s
OUT_ALPHA = 4      # angle of attack atan2(w, u) of the air-relative velocity, rad
OUT_BETA = 5       # sideslip asin(v/V), rad
OUT_POWER = 6      # electrical power drawn from the battery, W
OUT_CG_N = 7       # 7..9 composite CG, NED, m
OUT_RHO = 10       # air density used, kg/m^3
OUT_BATT_V = 11    # battery terminal voltage under the load, V
OUT_BATT_A = 12    # battery current, A
OUT_STALL_MARGIN = 13  # 13..14 stall margin of the main wing, then of the fore surface (a canard; the
                       # wing again where there is none), rad: the least, over the surface's strips, of
                       # a_stall - |a|, a the strip's angle of attack to its nearest chord direction (flap
                       # included where the model has one) and a_stall the a at which it stalls: how
                       # much more angle of attack (a gust, a pull-up) the surface takes; negative: stalled
OUT_N = 15


@dataclass(frozen=True)
class Actuator:
    """One actuator: command range (normalised) and its physical state.

    ``state = scale * command`` at steady state (first-order lag ``tau_s``).
    """
    name: str
    unit: str            # unit of the physical state, e.g. "rad/s", "rad"
    cmd_min: float
    cmd_max: float
    scale: float         # physical units per unit command
    tau_s: float

    @property
    def column(self) -> str:
        return f"act_{self.name}"


def n_states(n_actuators: int) -> int:
    return I_ACT0 + n_actuators
