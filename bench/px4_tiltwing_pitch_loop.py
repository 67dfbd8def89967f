"""PX4's fixed-wing pitch loops on the tilt-wing's physics against a throttle ramp across TECS's band.

The tilt-wing's front rotors follow PX4's one fixed-wing throttle and pitch the nose up (the
airframe header), so TECS's throttle is a pitch disturbance the pitch loops must reject.  This
script flies the vehicle's own physics (longitudinal, from a level trim of ``sitl.px4.derive``) with
PX4's loop structure (fw_att_control / fw_rate_control): rate setpoint ``(theta_sp - theta) /
FW_P_TC``; elevator torque ``(FW_PR_P e + FW_PR_FF q_sp) s^2 + I``, ``I += FW_PR_I e s^2 dt``
(``|I| <= FW_PR_IMAX`` 0.4), ``s = FW_AIRSPD_TRIM / V`` (FW_ARSP_SCALE_EN), the elevator at
CA_SV_CS2_TRIM plus the torque; the throttle ramps from FW_THR_MIN to FW_THR_MAX at
FW_THR_SLEW_MAX.  It prints the nose's rise and the least stall margin, for the airframe's gains
and for any given with ``--gains P I FF TC`` (the earlier 0.27 0.3 0.2 0.5 by default beside them).

    python bench/px4_tiltwing_pitch_loop.py

No sensor filtering or delay is modelled (the servo lag is, in the vehicle): a bound on how well
the loop can reject the throttle, not a prediction of a flight.
"""
from __future__ import annotations

import argparse
import math

import numpy as np

from sitl.px4.derive import Airframe
from vehicle_models import state as S
from vehicle_models.frames import quat_to_dcm

STEP_S = 0.004         # PX4's loop rate in the lockstep (250 Hz), physics 1 kHz inside it


def ramp_response(af: Airframe, V: float, kp: float, ki: float, ff: float, tc: float,
                  T: float = 8.0) -> tuple[float, float, float]:
    """(pitch rise deg, least wing stall margin deg, margin at the start deg) after the ramp."""
    p = af.params
    t0 = af.fw_trim(V)
    th = math.radians(t0.pitch_deg)
    thr0, thr1 = p["FW_THR_MIN"], p["FW_THR_MAX"]
    slew = p.get("FW_THR_SLEW_MAX", 0.0) or 1e9
    el_trim = p.get("CA_SV_CS2_TRIM", 0.0)
    v_trim = p["FW_AIRSPD_TRIM"]
    pitch_servo = next(iter(af.pitch_servos))
    c = af.outputs_for(t0.motor_output, 1.0, {pitch_servo: t0.pitch_servo_output})
    x = af.state((math.cos(th / 2), 0.0, math.sin(th / 2), 0.0), (V, 0.0, 0.0), c)
    integ = t0.pitch_servo_output - el_trim          # the integrator holds the trim
    thr_trim = t0.px4_throttle
    pitch0, rise, least, start = None, 0.0, math.inf, None
    for k in range(int(T / STEP_S)):
        t = k * STEP_S
        # from the trim's throttle down to the band's floor, then up across it at the slew rate
        thr = max(thr0, thr_trim - slew * t) if t < 0.5 else min(thr1, thr0 + slew * (t - 0.5))
        R = quat_to_dcm(x[S.QUAT])
        pitch = math.asin(-R[2, 0])
        V_air = math.hypot(x[3], x[5])
        s = v_trim / max(V_air, p.get("FW_AIRSPD_STALL", 10.0))
        q_sp = (th - pitch) / tc
        e = q_sp - x[11]
        integ = min(max(integ + ki * e * STEP_S * s * s, -0.4), 0.4)
        el = min(max(el_trim + (kp * e + ff * q_sp) * s * s + integ, -1.0), 1.0)
        # PX4's throttle is the thrust model of the output (THR_MDL_FAC 1: thr = u^2)
        c = af.outputs_for(math.sqrt(thr), 1.0, {pitch_servo: el})
        u = af.commands(c)
        af.v.step(x, u, 0.001, 4, t)
        m = math.degrees(af.v.outputs(t, x, u)[S.OUT_STALL_MARGIN])
        if pitch0 is None:
            pitch0, start = pitch, m
        rise = max(rise, math.degrees(pitch - pitch0))
        least = min(least, m)
    return rise, least, start


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains", nargs=4, type=float, metavar=("P", "I", "FF", "TC"), default=(0.27, 0.3, 0.2, 0.5),
                    help="gains to compare with the airframe's (default: the airframe's before 2026-12-22)")
    args = ap.parse_args(argv)
    af = Airframe("tiltwing")
    p = af.params
    own = (p["FW_PR_P"], p["FW_PR_I"], p["FW_PR_FF"], p["FW_P_TC"])
    print(f"throttle ramp {p['FW_THR_MIN']:.2f} -> {p['FW_THR_MAX']:.2f} at {p.get('FW_THR_SLEW_MAX', 0):.2f}/s")
    print("| gains FW_PR_P / FW_PR_I / FW_PR_FF / FW_P_TC | airspeed, m/s | nose rise, deg | stall margin at trim / least, deg |")
    print("|---|---|---|---|")
    for label, g in (("airframe", own), ("given", tuple(args.gains))):
        for V in (p["FW_AIRSPD_MIN"], p["FW_AIRSPD_TRIM"]):
            rise, least, start = ramp_response(af, V, *g)
            print(f"| {label} {' / '.join(f'{v:g}' for v in g)} | {V:g} | {rise:.1f} | {start:.1f} / {least:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
