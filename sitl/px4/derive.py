"""The physical figures a PX4 airframe for a vehicle rests on, from the vehicle's own physics.

``python -m sitl.px4.derive tailsitter|tiltwing`` prints them; the airframe files
(``airframes/``) quote them and ``tests/test_px4_airframes.py`` holds the airframes to them.
Everything goes through the vehicle's ``derivatives`` and its ``[px4]`` output table, so the
figures are what PX4 meets through the bridge:

* **rotors** (hover attitude, zero airspeed): the net static thrust of each motor output at
  ``1`` (PX4's ``CA_ROTORn_CT`` is a relative figure; the net includes slipstream drag on the
  airframe), the fit of PX4's thrust model ``T/T_max = (1 - f) u + f u^2`` over ``u`` = 0.1..1
  (``THR_MDL_FAC`` = f), and the hover collective thrust ``m g / sum(T_max)``
  (``MPC_THR_HOVER``, the normalised thrust PX4's position controller asks for in hover);
* **outputs**: the angular acceleration each output gives per unit, in PX4's body frame, in
  hover and in fixed-wing trim (what PX4's rate-loop gains are sized against);
* **fixed-wing level trims** at the airframe's airspeeds (``FW_AIRSPD_MIN/TRIM/MAX``, and
  ``VT_ARSP_TRANS``): pitch, the common motor output, PX4's throttle (the thrust model of that
  output) and the pitch servo output, solved as ``dv_N/dt = 0``, ``dq/dt = 0`` with the tilt
  servos at their fixed-wing end (+1) and every motor on one output (PX4's fixed-wing throttle),
  with the stall margins there (``state.OUT_STALL_MARGIN``: the angle of attack, deg, a gust or a
  pull-up may add before the wing, or the canard, stalls).
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass

import numpy as np

from vehicle_models import load_vehicle
from vehicle_models import state as S
from vehicle_models.frames import quat_to_dcm
from vehicle_models.trim import hover_trim

from .airframe import MOTOR_FUNCS, SERVO_FUNCS, read_airframe
from .launcher import airframe_file

ALTITUDE_M = 50.0           # trims well above the ground; ISA density of home + 50 m


@dataclass
class Rotor:
    index: int              # PX4 output index (PWM_MAIN_FUNC<index+1>)
    actuator: str
    thrust_max_N: float     # net static thrust at output 1
    hover_output: float     # the output that hovers (all rotors at the hover trim)


@dataclass
class Trim:
    airspeed_m_s: float
    pitch_deg: float
    motor_output: float
    px4_throttle: float
    pitch_servo_output: float
    residual: float
    stall_margin_wing_deg: float = math.nan
    stall_margin_fore_deg: float = math.nan


class Airframe:
    """A vehicle with its PX4 airframe: outputs <-> commands and the hover / fixed-wing states."""

    def __init__(self, vehicle_name: str):
        self.v = load_vehicle(vehicle_name)
        if self.v.control_map is None:
            raise SystemExit(f"{vehicle_name}: no [px4] table in its vehicle file")
        self.params = read_airframe(airframe_file(int(self.v.control_map.airframe.split("_")[0])))
        self.chan = {ch.index: ch for ch in self.v.control_map.channels}
        self.func = {i: int(self.params.get(f"PWM_MAIN_FUNC{i + 1}", 0)) for i in self.chan}
        n_cs = int(self.params.get("CA_SV_CS_COUNT", 0))
        self.motors = [i for i, f in self.func.items() if f in MOTOR_FUNCS]
        self.surfaces = [i for i, f in self.func.items() if f in SERVO_FUNCS and f - 201 < n_cs]
        self.tilts = [i for i, f in self.func.items() if f in SERVO_FUNCS and f - 201 >= n_cs]
        self.pitch_servos = {i: math.copysign(1.0, self.params[f"CA_SV_CS{self.func[i] - 201}_TRQ_P"])
                             for i in self.surfaces if self.params.get(f"CA_SV_CS{self.func[i] - 201}_TRQ_P", 0.0)}
        # PX4's body frame A as seen in the vehicle's B: v_A = C v_B; hover is A level
        q_BA = np.array(self.v.control_map.board_q_BA)
        self.C_AB = quat_to_dcm(q_BA).T
        self.q_hover = q_BA * np.array([1.0, -1.0, -1.0, -1.0])     # q_NB with q_NA = 1: conj(q_BA)
        self.f_thr = float(self.params.get("THR_MDL_FAC", 0.0))

    # --- outputs <-> commands ---------------------------------------------------------------------
    def commands(self, c: np.ndarray) -> np.ndarray:
        """Vehicle commands for PX4 outputs ``c`` (16), through the [px4] table."""
        u = self.v.command_vector({})
        for ch in self.v.control_map.channels:
            a = self.v.actuators[ch.actuator]
            u[ch.actuator] = min(max(ch.offset + ch.scale * c[ch.index], a.cmd_min), a.cmd_max)
        return u

    def outputs_for(self, motor: float, tilt: float, surfaces: dict[int, float] | None = None) -> np.ndarray:
        c = np.zeros(16)
        c[self.motors] = motor
        c[self.tilts] = tilt
        for i, val in (surfaces or {}).items():
            c[i] = val
        return c

    def state(self, q_NB, v_N, c: np.ndarray) -> np.ndarray:
        u = self.commands(c)
        return self.v.initial_state((0.0, 0.0, -ALTITUDE_M), q_NB, v_N, (0.0, 0.0, 0.0),
                                    self.v.steady_actuator_states(u))

    def accel(self, x: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dv_N/dt m/s^2, dw_B/dt rad/s^2) with the actuators settled at outputs ``c``."""
        u = self.commands(c)
        x = x.copy()
        x[S.I_ACT0:] = self.v.steady_actuator_states(u)
        d = self.v.derivatives(0.0, x, u)
        return d[S.VEL], d[S.RATE]

    def thrust_model(self, u: float) -> float:
        """PX4's normalised thrust for output ``u`` (THR_MDL_FAC)."""
        return (1.0 - self.f_thr) * u + self.f_thr * u * u

    # --- rotors and hover ---------------------------------------------------------------------------
    def rotors(self) -> tuple[list[Rotor], float, float]:
        """(rotors, THR_MDL_FAC fit, its worst error) at the hover attitude, tilts at -1 (hover)."""
        m = self.v.mass_kg
        base_c = self.outputs_for(0.0, -1.0)
        x = self.state(self.q_hover, (0.0, 0.0, 0.0), base_c)
        a0, _ = self.accel(x, base_c)
        us = np.linspace(0.1, 1.0, 19)
        out, rel = [], []
        for i in self.motors:
            def thrust(u):
                c = base_c.copy()
                c[i] = u
                return float(np.linalg.norm(self.accel(x, c)[0] - a0) * m)
            t_max = thrust(1.0)
            rel.append([thrust(u) / t_max for u in us])
            out.append(Rotor(i, self.v.actuators[self.chan[i].actuator].name, t_max, math.nan))
        T = np.mean(rel, axis=0)
        A = us ** 2 - us
        f = float(np.sum(A * (T - us)) / np.sum(A * A))
        err = float(np.abs(f * us ** 2 + (1.0 - f) * us - T).max())
        # the hover trim, through the outputs (tilts at their hover end)
        fixed = {}
        for i in self.tilts:
            ch = self.chan[i]
            fixed[self.v.actuators[ch.actuator].name] = ch.offset + ch.scale * -1.0
        u_h, _, _ = hover_trim(self.v, self.q_hover, list(self.v.hover_trim_commands), altitude_m=ALTITUDE_M,
                               fixed=fixed)
        for r in out:
            ch = self.chan[r.index]
            r.hover_output = (u_h[ch.actuator] - ch.offset) / ch.scale
        return out, f, err

    def ct(self, r: Rotor) -> float:
        """The airframe's CA_ROTORn_CT for a rotor (PX4's default 6.5)."""
        return float(self.params.get(f"CA_ROTOR{self.motors.index(r.index)}_CT", 6.5))

    def hover_thrust(self, rotors: list[Rotor]) -> float:
        """MPC_THR_HOVER: PX4's normalised collective thrust at the hover trim, sum(CT_i thr_i) /
        sum(CT_i) with thr_i the thrust model of each rotor's hover output and CT_i the airframe's."""
        return sum(self.ct(r) * self.thrust_model(r.hover_output) for r in rotors) / sum(self.ct(r) for r in rotors)

    # --- fixed wing -------------------------------------------------------------------------------
    def fw_trim(self, airspeed_m_s: float, guess=(0.05, 0.6, 0.0)) -> Trim:
        from scipy.optimize import least_squares

        def pieces(y):
            th, t, p = y
            c = self.outputs_for(t, 1.0, {i: s * p for i, s in self.pitch_servos.items()})
            q = (math.cos(0.5 * th), 0.0, math.sin(0.5 * th), 0.0)
            x = self.state(q, (airspeed_m_s, 0.0, 0.0), c)
            return c, x

        def resid(y):
            c, x = pieces(y)
            a, w = self.accel(x, c)
            return np.array([a[0], a[2], w[1]])
        # two level trims can exist near the wing's maximum lift: take the one at the lower angle
        # of attack (the front side of the lift curve, where PX4's TECS works)
        best, ok = None, []
        for z0 in (guess, (0.0, 0.5, 0.0), (0.1, 0.8, 0.2), (-0.05, 0.7, -0.2), (-0.1, 0.6, 0.4)):
            sol = least_squares(resid, np.array(z0, float), bounds=([-0.4, 0.0, -1.0], [0.5, 1.0, 1.0]),
                                xtol=1e-12, ftol=1e-12, gtol=1e-12)
            if np.abs(sol.fun).max() < 1e-6:
                ok.append(sol)
            if best is None or sol.cost < best.cost:
                best = sol
        if ok:
            best = min(ok, key=lambda sol: sol.x[0])
        th, t, p = best.x
        c, x = pieces(best.x)
        u = self.commands(c)
        x[S.I_ACT0:] = self.v.steady_actuator_states(u)
        out = self.v.outputs(0.0, x, u)
        return Trim(airspeed_m_s, math.degrees(th), t, self.thrust_model(t), p, float(np.abs(best.fun).max()),
                    math.degrees(out[S.OUT_STALL_MARGIN]), math.degrees(out[S.OUT_STALL_MARGIN + 1]))

    def effectiveness(self, x: np.ndarray, c0: np.ndarray, frame_fw: bool) -> dict[int, np.ndarray]:
        """Angular acceleration per unit of each output about ``(x, c0)``: PX4's body frame, or the
        vehicle's own (wing) frame for fixed-wing figures (PX4's fixed-wing controller's frame)."""
        _, w0 = self.accel(x, c0)
        out = {}
        for i in self.motors + self.surfaces:
            c = c0.copy()
            c[i] += 0.05
            dw = (self.accel(x, c)[1] - w0) / 0.05
            out[i] = dw if frame_fw else self.C_AB @ dw
        return out


def report(name: str) -> str:
    af = Airframe(name)
    p = af.params
    lines = [f"{name}: PX4 airframe {af.v.control_map.airframe} (mass {af.v.mass_kg:.3f} kg)", ""]
    rotors, f, err = af.rotors()
    lines.append("rotors (hover attitude, static, net of slipstream drag):")
    t_ref = max(r.thrust_max_N for r in rotors)
    ct_ref = max(af.ct(r) for r in rotors)
    for r in rotors:
        lines.append(f"  output {r.index} {r.actuator:12s} thrust at 1: {r.thrust_max_N:6.2f} N (relative "
                     f"{r.thrust_max_N / t_ref:.3f}; airframe CT {af.ct(r):g}, relative {af.ct(r) / ct_ref:.3f})   "
                     f"hover output {r.hover_output:.3f}")
    lines.append(f"  THR_MDL_FAC fit {f:.3f} (worst error {err:.3f} over 0.1..1; airframe {p.get('THR_MDL_FAC', 0):g})")
    lines.append(f"  MPC_THR_HOVER {af.hover_thrust(rotors):.3f}: PX4's collective thrust at the hover outputs "
                 f"(airframe {p.get('MPC_THR_HOVER', math.nan):g}); weight / sum of thrusts at 1: "
                 f"{af.v.mass_kg * af.v.gravity_m_s2 / sum(r.thrust_max_N for r in rotors):.3f}")
    c_h = af.outputs_for(0.0, -1.0)
    for r in rotors:
        c_h[r.index] = r.hover_output
    x_h = af.state(af.q_hover, (0.0, 0.0, 0.0), c_h)
    lines.append("")
    lines.append("hover: angular acceleration per unit output, PX4 body frame (roll, pitch, yaw), rad/s^2:")
    for i, dw in af.effectiveness(x_h, c_h, False).items():
        lines.append(f"  output {i} {af.v.actuators[af.chan[i].actuator].name:14s} {np.array2string(dw, precision=1)}")
    speeds = sorted({p[k] for k in ("VT_ARSP_TRANS", "FW_AIRSPD_MIN", "FW_AIRSPD_TRIM", "FW_AIRSPD_MAX") if k in p})
    lines.append("")
    lines.append("fixed-wing level trims (tilts at +1, every motor on one output):")
    trims = []
    guess = (0.05, 0.6, 0.0)
    for V in speeds:
        t = af.fw_trim(V, guess)
        trims.append(t)
        ok = "" if t.residual < 1e-4 else f"   NO TRIM (residual {t.residual:.2g})"
        lines.append(f"  {V:5.1f} m/s: pitch {t.pitch_deg:+5.1f} deg, motor output {t.motor_output:.3f}, PX4 throttle "
                     f"{t.px4_throttle:.3f}, pitch servo output {t.pitch_servo_output:+.3f}, stall margin wing "
                     f"{t.stall_margin_wing_deg:.1f} deg, fore {t.stall_margin_fore_deg:.1f} deg{ok}")
        if t.residual < 1e-4:
            guess = (math.radians(t.pitch_deg), t.motor_output, t.pitch_servo_output)
    trim_v = p.get("FW_AIRSPD_TRIM")
    t = next((t for t in trims if t.airspeed_m_s == trim_v and t.residual < 1e-4), None)
    if t is not None:
        c = af.outputs_for(t.motor_output, 1.0, {i: s * t.pitch_servo_output for i, s in af.pitch_servos.items()})
        th = math.radians(t.pitch_deg)
        x = af.state((math.cos(0.5 * th), 0.0, math.sin(0.5 * th), 0.0), (trim_v, 0.0, 0.0), c)
        lines.append("")
        lines.append(f"fixed-wing trim at {trim_v:g} m/s: angular acceleration per unit output, the wing's frame "
                     "(roll, pitch, yaw), rad/s^2:")
        for i, dw in af.effectiveness(x, c, True).items():
            lines.append(f"  output {i} {af.v.actuators[af.chan[i].actuator].name:14s} {np.array2string(dw, precision=1)}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.px4.derive", description=__doc__.splitlines()[0])
    ap.add_argument("vehicle", choices=("tailsitter", "tiltwing"))
    args = ap.parse_args(argv)
    print(report(args.vehicle))
    return 0


if __name__ == "__main__":
    sys.exit(main())
