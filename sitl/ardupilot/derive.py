"""The figures the tilt-wing's ArduPilot set-up rests on, from the vehicle's own physics.

``python -m sitl.ardupilot.derive`` prints them; ``scripts/vtolsitl_tiltwing_front.lua`` and
``params/vtolsitl_tiltwing.parm`` quote them and ``tests/test_ardupilot_outputs.py`` holds the
script's constants to them. In fixed-wing flight ArduPlane runs only the rotors in its tilt mask
(the wing's) on its throttle; the front rotors, which this vehicle cannot fly without, are the
script's. So:

* **pitch moments** at the 26 m/s level trim (the wing fully forward, 12 deg; the canard at 0): the
  pitch acceleration per unit of the front rotors' output, of the wing rotors' (ArduPilot's
  fixed-wing throttle) and of the elevator, rad/s^2. Their ratio is the script's SLOPE: how much
  front-rotor output cancels the wing rotors' nose-down moment as TECS moves the throttle;
* **pitch stiffness** at 24 m/s: the pitch acceleration by angle of attack with the wing at
  Q_TILT_MAX, half way and fully forward (the hand-over moves it through all three);
* **the angle-of-attack limiter**: from the fully-forward row, the slope of the pitch acceleration
  below and above the script's ALPHA0_DEG (rad/s^2 per deg), against what the script's KA takes back
  through the front rotors, and the pitch damping KQ gives (rad/s^2 per rad/s);
* **level trims** from 22 to 30 m/s with the front rotors on the script's law ``FRONT0 + SLOPE
  (wing - WING0)``: pitch, the wing rotors' output, the front rotors' and the elevator (its
  physical travel, -1..1), solved as ``dv_N/dt = 0``, ``dq/dt = 0``, with the stall margins there
  (``state.OUT_STALL_MARGIN``: the angle of attack a gust or a pull-up may still add before the wing
  or the canard stalls), against which the parameter file's airspeeds are set; and, for comparison,
  the trims without the front rotors (none: the residual stays large).

Everything goes through the vehicle's ``derivatives``, the outputs as commands in the vehicle's
own units (rotor speed fraction, tilt command, surface travel).
"""
from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vehicle_models import load_vehicle
from vehicle_models import state as S

from .params import SCRIPTS_DIR

ALTITUDE_M = 50.0
LUA = SCRIPTS_DIR / "vtolsitl_tiltwing_front.lua"
# the wing and canard fully forward (ArduPilot's tilt 1 through the vehicle file's [ardupilot] rows)
WING_FW_CMD, CANARD_FW_CMD = 12.0 / 90.0, 0.0
TRIM_SPEED_M_S = 26.0
SPEEDS_M_S = (22.0, 24.0, 26.0, 28.0, 30.0)
# the wing (and canard) at Q_TILT_MAX 80 (ArduPilot's tilt 0.889 through the vehicle file), half way, fully forward
TILT_STATES_DEG = ((20.7, 10.0), (16.3, 5.0), (12.0, 0.0))
ALPHAS_DEG = (-2, 0, 2, 4, 6, 8)


@dataclass
class Trim:
    airspeed_m_s: float
    pitch_deg: float
    wing_output: float
    front_output: float
    elevator: float
    residual: float         # max |dv/dt| (m/s^2) or |dq/dt| (rad/s^2) left
    stall_margin_wing_deg: float = math.nan
    stall_margin_fore_deg: float = math.nan


def lua_constants(path: Path = LUA) -> dict[str, float]:
    """The numeric ``local NAME = value`` lines of the script."""
    return {m[1]: float(m[2]) for m in re.finditer(r"^local (\w+) = (-?[0-9.]+)", path.read_text(), re.M)}


class TiltwingFixedWing:
    """The tilt-wing in level fixed-wing flight, its outputs as ArduPilot and the script drive them."""

    def __init__(self, vehicle=None):
        self.v = vehicle or load_vehicle("tiltwing")

    def accel(self, airspeed_m_s: float, pitch_rad: float, wing: float, front: float, elevator: float,
              wing_cmd: float = WING_FW_CMD, canard_cmd: float = CANARD_FW_CMD):
        """(dv_N/dt m/s^2, dq/dt rad/s^2) in level flight at this pitch (= the angle of attack), the
        actuators settled; the wing and canard fully forward unless given (tilt commands, 1 = 90 deg)."""
        x, u = self._level(airspeed_m_s, pitch_rad, wing, front, elevator, wing_cmd, canard_cmd)
        d = self.v.derivatives(0.0, x, u)
        return d[S.VEL], float(d[S.RATE][1])

    def _level(self, airspeed_m_s, pitch_rad, wing, front, elevator, wing_cmd, canard_cmd):
        """(state, commands) of level flight at this pitch, the actuators settled."""
        u = self.v.command_vector({"motor_1": wing, "motor_2": wing, "motor_3": front, "motor_4": front,
                                   "wing_tilt": wing_cmd, "canard_tilt": canard_cmd, "elevator": elevator})
        q = (math.cos(0.5 * pitch_rad), 0.0, math.sin(0.5 * pitch_rad), 0.0)
        x = self.v.initial_state((0.0, 0.0, -ALTITUDE_M), q, (airspeed_m_s, 0.0, 0.0), (0.0, 0.0, 0.0),
                                 self.v.steady_actuator_states(u))
        return x, u

    def trim(self, airspeed_m_s: float, front_of_wing) -> Trim:
        """Level trim with the front rotors at ``front_of_wing(wing output)``: the solution at the
        lowest pitch (the front side of the lift curve) among several starts."""
        from scipy.optimize import least_squares

        def resid(y):
            th, w, e = y
            a, qd = self.accel(airspeed_m_s, th, w, front_of_wing(w), e)
            return np.array([a[0], a[2], qd])
        sols = [least_squares(resid, np.array(z0), bounds=([-0.4, 0.0, -1.0], [0.5, 1.0, 1.0]),
                              xtol=1e-12, ftol=1e-12, gtol=1e-12)
                for z0 in ((0.0, 0.6, 0.3), (-0.05, 0.6, 0.4), (0.05, 0.55, 0.2), (0.1, 0.7, 0.0))]
        ok = [s for s in sols if np.abs(s.fun).max() < 1e-6]
        best = min(ok, key=lambda s: s.x[0]) if ok else min(sols, key=lambda s: s.cost)
        th, w, e = best.x
        margins = self.stall_margins_deg(airspeed_m_s, th, w, front_of_wing(w), e)
        return Trim(airspeed_m_s, math.degrees(th), w, front_of_wing(w), e, float(np.abs(best.fun).max()), *margins)

    def stall_margins_deg(self, airspeed_m_s: float, pitch_rad: float, wing: float, front: float,
                          elevator: float) -> tuple[float, float]:
        """The wing's and the canard's stall margins (deg) in that level flight, the wing fully forward."""
        x, u = self._level(airspeed_m_s, pitch_rad, wing, front, elevator, WING_FW_CMD, CANARD_FW_CMD)
        out = self.v.outputs(0.0, x, u)
        return math.degrees(out[S.OUT_STALL_MARGIN]), math.degrees(out[S.OUT_STALL_MARGIN + 1])

    def pitch_moments(self, t: Trim, step: float = 0.02) -> dict[str, float]:
        """dq/dt per unit of each output about the trim ``t`` (central differences), rad/s^2."""
        th = math.radians(t.pitch_deg)
        base = {"wing": t.wing_output, "front": t.front_output, "elevator": t.elevator}
        out = {}
        for name in base:
            hi, lo = dict(base), dict(base)
            hi[name] += step
            lo[name] -= step
            out[name] = (self.accel(t.airspeed_m_s, th, **hi)[1] - self.accel(t.airspeed_m_s, th, **lo)[1]) / (2 * step)
        return out


def alpha_slopes(fw: TiltwingFixedWing, t: Trim, alpha0_deg: float, span_deg: float = 4.0) -> tuple[float, float]:
    """The pitch acceleration's slope with the angle of attack, rad/s^2 per deg, the wing fully
    forward and the outputs of ``t``: over the ``span_deg`` below ``alpha0_deg`` and above it."""
    def qd(a_deg):
        return fw.accel(t.airspeed_m_s, math.radians(a_deg), t.wing_output, t.front_output, t.elevator)[1]
    q0 = qd(alpha0_deg)
    return (q0 - qd(alpha0_deg - span_deg)) / span_deg, (qd(alpha0_deg + span_deg) - q0) / span_deg


def report() -> str:
    c = lua_constants()
    fw = TiltwingFixedWing()
    law = lambda w: c["FRONT0"] + c["SLOPE"] * (w - c["WING0"])       # noqa: E731
    lines = ["tilt-wing, ArduPilot fixed-wing flight (wing 12 deg, canard 0; the front rotors the script's)"]
    t26 = fw.trim(TRIM_SPEED_M_S, law)
    m = fw.pitch_moments(t26)
    lines.append(f"pitch moments at the {TRIM_SPEED_M_S:g} m/s trim, rad/s^2 per unit of output: front rotors "
                 f"{m['front']:+.1f}, wing rotors {m['wing']:+.1f}, elevator {m['elevator']:+.1f}; "
                 f"-wing/front = {-m['wing'] / m['front']:.2f} (the script's SLOPE {c['SLOPE']:g})")
    lines.append(f"level trims, front = {c['FRONT0']:g} + {c['SLOPE']:g} (wing - {c['WING0']:g}):")
    for v in SPEEDS_M_S:
        t = fw.trim(v, law)
        lines.append(f"  {v:4.1f} m/s: pitch {t.pitch_deg:+5.1f} deg, wing rotors {t.wing_output:.3f}, front rotors "
                     f"{t.front_output:.3f}, elevator {t.elevator:+.2f}, stall margin wing "
                     f"{t.stall_margin_wing_deg:.1f} deg, canard {t.stall_margin_fore_deg:.1f} deg, "
                     + ("solved" if t.residual < 1e-9 else f"residual {t.residual:.1e}"))
    t24 = fw.trim(24.0, law)
    lines.append("pitch acceleration at 24 m/s, rad/s^2, by body angle of attack, the outputs of the 24 m/s trim "
                 "(positive: nose up; rising with the angle: pitch-unstable):")
    for wing_deg, canard_deg in TILT_STATES_DEG:
        qd = [fw.accel(24.0, math.radians(a), t24.wing_output, t24.front_output, t24.elevator,
                       wing_cmd=wing_deg / 90.0, canard_cmd=canard_deg / 90.0)[1] for a in ALPHAS_DEG]
        lines.append(f"  wing {wing_deg:4.1f} deg, canard {canard_deg:4.1f} deg: "
                     + ", ".join(f"{a:+d} deg {q:+5.1f}" for a, q in zip(ALPHAS_DEG, qd)))
    below, above = alpha_slopes(fw, t24, c["ALPHA0_DEG"])
    lines.append(f"angle-of-attack limiter, wing fully forward at 24 m/s: the pitch acceleration's slope {below:+.2f} "
                 f"rad/s^2 per deg over the 4 deg below ALPHA0_DEG {c['ALPHA0_DEG']:g} and {above:+.2f} above it; "
                 f"KA {c['KA']:g} takes back {c['KA'] * m['front']:.2f}; KQ {c['KQ']:g} damps "
                 f"{c['KQ'] * m['front']:.1f} rad/s^2 per rad/s")
    lines.append("level trims with the front rotors stopped (ArduPilot's own fixed-wing flight):")
    for v in SPEEDS_M_S:
        t = fw.trim(v, lambda w: 0.0)
        lines.append(f"  {v:4.1f} m/s: {'none, residual %.1f' % t.residual if t.residual > 1e-3 else 'pitch %+.1f' % t.pitch_deg}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    print(report())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
