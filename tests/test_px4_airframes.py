"""The project's PX4 airframes against the vehicles, by PX4's own conventions.

* PX4 flies a tailsitter in its hover frame: the fixed-wing controller rebuilds the wing's
  attitude from it by swapping and negating columns of R (``FixedwingAttitudeControl``'s
  ``R_adapted``: x_FW = -z, z_FW = x) and its rates as ``(-w_z, w_y, w_x)``
  (``FixedwingRateControl``).  What the bridge sends, put through those rules, must be the
  vehicle's own wing-frame attitude and rates.
* Each output PX4 drives must move the vehicle the way PX4's allocation model (built from the
  airframe's CA_* parameters with PX4's formulas, :mod:`sitl.px4.airframe`) says it does.
* The airframe's physical figures (rotor geometry, KM, hover thrust) agree with the vehicle file.
"""
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl.px4 import mavlink_io as mav
from sitl.px4.airframe import effectiveness, read_airframe
from sitl.px4.launcher import AIRFRAMES_DIR, airframe_file
from vehicle_models import load_vehicle
from vehicle_models import state as S
from vehicle_models.frames import euler_to_quat, quat_to_dcm
from vehicle_models.trim import hover_trim

VEHICLES = ("tailsitter", "tiltwing")


def _airframe(vehicle):
    return read_airframe(airframe_file(int(vehicle.control_map.airframe.split("_")[0])))


def _hil_state(vehicle, x):
    """HIL_STATE_QUATERNION the bridge packs for state ``x`` (no noise), decoded by pymavlink."""
    from sitl.px4.bridge import _exchange_frames
    from sitl.sensors import SensorSuite
    suite = SensorSuite((2e-5, 0.0, 4e-5), 0.0, 0.004, 10_000, 20_000, 20_000, None, (),
                        vehicle.control_map.board_q_BA)
    out = vehicle.outputs(0.0, x, vehicle.command_vector({}))
    buf = np.zeros(mav.TX_BYTES, np.uint8)
    from sitl.disturbances.sensor_faults import table
    n, _ = _exchange_frames(4000, x, out, suite.data, table(1), np.zeros(0), 0, buf, 0, 1, 1, 47.0, 8.0, True)
    m = mavlink.MAVLink(None)
    msgs = m.parse_buffer(buf[:n].tobytes())
    state = [msg for msg in msgs if msg.get_type() == "HIL_STATE_QUATERNION"][0]
    sensor = [msg for msg in msgs if msg.get_type() == "HIL_SENSOR"][0]
    return state, sensor


def test_tailsitter_attitude_and_rates_are_in_px4s_hover_frame():
    v = load_vehicle("tailsitter")
    rng = np.random.default_rng(3)
    for _ in range(20):
        roll, pitch, yaw = rng.uniform(-math.pi, math.pi), rng.uniform(-1.4, 1.4), rng.uniform(-math.pi, math.pi)
        w_B = rng.uniform(-2.0, 2.0, 3)
        x = v.initial_state((0.0, 0.0, -20.0), euler_to_quat(roll, pitch, yaw), (3.0, 0.0, 0.0), w_B)
        st, sen = _hil_state(v, x)
        R = quat_to_dcm(np.array(st.attitude_quaternion, dtype=float))
        # FixedwingAttitudeControl, tailsitter: R_adapted columns (-R[:,2], R[:,1], R[:,0])
        R_fw = np.column_stack((-R[:, 2], R[:, 1], R[:, 0]))
        assert R_fw == pytest.approx(quat_to_dcm(x[S.QUAT]), abs=1e-6)
        # FixedwingRateControl, tailsitter: rates = (-w_z, w_y, w_x) of the sensor's (hover-frame) rates
        for rates in ((st.rollspeed, st.pitchspeed, st.yawspeed), (sen.xgyro, sen.ygyro, sen.zgyro)):
            assert (-rates[2], rates[1], rates[0]) == pytest.approx(tuple(w_B), abs=1e-5)


def test_tailsitter_standing_on_its_tail_is_level_to_px4():
    v = load_vehicle("tailsitter")
    x = v.initial_state((0.0, 0.0, 0.0), euler_to_quat(0.0, math.pi / 2, 0.3), on_ground=True)
    st, sen = _hil_state(v, x)
    R = quat_to_dcm(np.array(st.attitude_quaternion, dtype=float))
    assert R[2, 2] == pytest.approx(1.0, abs=1e-4)              # PX4 body z points down: level
    assert math.atan2(R[1, 0], R[0, 0]) == pytest.approx(0.3, abs=1e-3)   # heading: the way the belly faces
    assert (sen.xacc, sen.yacc, sen.zacc) == pytest.approx((0.0, 0.0, -9.80665), abs=0.02)


def _hover_state(v):
    if v.name == "tailsitter":
        q, fixed = euler_to_quat(0.0, math.pi / 2, 0.0), {}
    else:
        q, fixed = np.array([1.0, 0.0, 0.0, 0.0]), {"wing_tilt": 1.0, "canard_tilt": 1.0}
    u, x, res = hover_trim(v, q, list(v.hover_trim_commands), altitude_m=20.0, fixed=fixed)
    assert res < 1e-3       # the paper's tilt gain 1.5708 is not pi/2: 2e-5 m/s^2 left over
    return u, x


def _cruise_state(v):
    """Level flight near each vehicle's fixed-wing trim (not solved: the signs of small steps
    about it are what the test needs): tailsitter 18 m/s, pitch 4.7 deg; tilt-wing 25 m/s, pitch
    3.4 deg, wing at 6 deg and canard at 3 deg (the airframe's tilt ends)."""
    if v.name == "tailsitter":
        V, th, cmds = 18.0, 4.7, {"motor_left": 0.61, "motor_right": 0.61}
    else:
        V, th = 25.0, 3.4
        cmds = {"wing_tilt": 6.0 / 90.0, "canard_tilt": 3.0 / 90.0, "motor_1": 0.61, "motor_2": 0.61,
                "motor_3": 0.43, "motor_4": 0.43}
    u = v.command_vector(cmds)
    x = v.initial_state((0.0, 0.0, -50.0), euler_to_quat(0.0, math.radians(th), 0.0), (V, 0.0, 0.0),
                        (0.0, 0.0, 0.0), v.steady_actuator_states(u))
    return u, x


def _outputs_at(v, u):
    """PX4 outputs that give commands ``u`` through the vehicle's [px4] table."""
    c = np.zeros(16)
    for ch in v.control_map.channels:
        c[ch.index] = (u[ch.actuator] - ch.offset) / ch.scale
    return c


def _commands(v, c, u0):
    u = u0.copy()
    for ch in v.control_map.channels:
        a = v.actuators[ch.actuator]
        u[ch.actuator] = min(max(ch.offset + ch.scale * c[ch.index], a.cmd_min), a.cmd_max)
    return u


@pytest.mark.parametrize("name", VEHICLES)
def test_every_output_moves_the_vehicle_as_px4s_allocation_says(name):
    """A small positive step on each output, applied to the hover trim through the vehicle's [px4]
    table: the angular acceleration in PX4's body frame has the sign of every torque component
    PX4's model gives that output (where that component is at least a fifth of its largest)."""
    v = load_vehicle(name)
    params = _airframe(v)
    C = quat_to_dcm(np.array(v.control_map.board_q_BA)).T       # v_A = C v_B
    effects = effectiveness(params)
    mapped = {ch.index for ch in v.control_map.channels}
    assert {e.index for e in effects} <= mapped, "the airframe drives outputs the vehicle file does not map"
    for regime, (u0, x0) in (("hover", _hover_state(v)), ("cruise", _cruise_state(v))):
        c0 = _outputs_at(v, u0)

        def wdot_A(u):
            x = x0.copy()
            x[S.I_ACT0:] = v.steady_actuator_states(u)
            return C @ v.derivatives(0.0, x, u)[S.RATE]
        base = wdot_A(u0)
        checked = 0
        for e in effects:
            if (regime == "cruise" and e.function < 201) or not np.abs(e.torque).any():
                continue            # rotors: checked in hover (in cruise PX4 does not use their torques)
            step = 0.05
            c = c0.copy()
            c[e.index] += step
            dw = (wdot_A(_commands(v, c, u0)) - base) / step
            if regime == "hover" and e.function >= 201 and np.abs(dw).max() < 1e-3:
                continue            # a surface out of any slipstream does nothing in hover
            big = np.abs(e.torque) >= 0.2 * np.abs(e.torque).max()
            for axis in np.flatnonzero(big):
                assert np.sign(dw[axis]) == np.sign(e.torque[axis]), \
                    f"{regime}: output {e.index} (function {e.function}): axis {axis} PX4 {e.torque} physics {dw}"
            checked += 1
        assert checked >= 2


def test_tailsitter_airframe_figures_match_the_vehicle():
    v = load_vehicle("tailsitter")
    p = _airframe(v)
    C = quat_to_dcm(np.array(v.control_map.board_q_BA)).T
    pr = v.params[0]
    from vehicle_models import tailsitter as ts
    cg_hubs = {"right": pr[ts.P_PROP_R + 3:ts.P_PROP_R + 6], "left": pr[ts.P_PROP_R:ts.P_PROP_R + 3]}
    for r, side in ((0, "right"), (1, "left")):
        hub_A = C @ cg_hubs[side]
        assert [p[f"CA_ROTOR{r}_P{a}"] for a in "XYZ"] == pytest.approx(hub_A.tolist(), abs=0.01)
    u0, _ = _hover_state(v)
    # static thrust fraction at hover (THR_MDL_FAC 1: thrust = output^2)
    assert p["THR_MDL_FAC"] == 1.0
    assert p["MPC_THR_HOVER"] == pytest.approx(u0[0] ** 2, abs=0.02)
    # KM: rotor reaction torque / thrust at hover, sign by the spin (PX4: positive = counter-clockwise)
    from vehicle_models import propeller
    om = u0[0] * v.actuators[0].scale
    thrust, torque, _ = propeller.prop_thrust_torque(om, 0.0, 1.225, pr[ts.P_PROP_D], v.params[2])
    for r, spin in ((0, pr[ts.P_SPIN + 1]), (1, pr[ts.P_SPIN])):
        # spin +1: rotation vector along +x_B = -z_A (up in hover): counter-clockwise seen from above
        assert p[f"CA_ROTOR{r}_KM"] == pytest.approx(spin * torque / thrust, rel=0.3)


def test_tilt_servos_span_the_airframes_angles():
    """A PX4 tilt servo's -1..1 spans CA_SV_TLn_MINA..MAXA (0 deg = rotors up, 90 = forward): the
    vehicle file's mapping must put the wing and canard at those angles (ours: 90 deg = hover)."""
    v = load_vehicle("tiltwing")
    p = _airframe(v)
    n_cs = int(p["CA_SV_CS_COUNT"])
    chans = {ch.index: ch for ch in v.control_map.channels}
    seen = set()
    for i in range(16):
        func = int(p.get(f"PWM_MAIN_FUNC{i + 1}", 0))
        if not 201 + n_cs <= func <= 208:
            continue
        tl = func - 201 - n_cs
        ch = chans[i]
        a = v.actuators[ch.actuator]
        for out in (-1.0, 0.0, 1.0):
            px4_deg = p[f"CA_SV_TL{tl}_MINA"] + (out + 1.0) / 2.0 * (p[f"CA_SV_TL{tl}_MAXA"] - p[f"CA_SV_TL{tl}_MINA"])
            ours_deg = math.degrees(a.scale * (ch.offset + ch.scale * out))
            assert ours_deg == pytest.approx(90.0 - px4_deg, abs=0.05), (a.name, out)
        seen.add(a.name)
    assert seen == {"wing_tilt", "canard_tilt"}


# --- the airframes' figures against the vehicles' physics (sitl.px4.derive) ---------------------------
@pytest.fixture(scope="module", params=VEHICLES)
def derived(request):
    from sitl.px4.derive import Airframe
    return Airframe(request.param)


def test_airframe_thrust_model_and_hover_thrust_are_the_vehicles(derived):
    p = derived.params
    rotors, fac, worst = derived.rotors()
    # PX4's thrust model (1 - f) u + f u^2 fits the rotors' static thrust, with the airframe's f
    assert worst < 0.02 and p["THR_MDL_FAC"] == pytest.approx(fac, abs=0.1)
    # the collective thrust PX4 asks for in hover is what holds the vehicle up
    assert p["MPC_THR_HOVER"] == pytest.approx(derived.hover_thrust(rotors), abs=0.01)
    for r in rotors:
        assert 0.2 < r.hover_output < 0.8          # hover leaves control margin on every rotor


def test_airframe_airspeeds_all_have_a_level_trim_in_its_throttle_band(derived):
    """Every airspeed PX4 may fly wing-borne (the transition's, FW_AIRSPD_MIN..MAX) has a level
    trim with the fixed-wing outputs, its throttle inside FW_THR_MIN..MAX and the pitch servo
    inside its travel; FW_THR_TRIM / ASPD_MIN / ASPD_MAX are the trims' throttles."""
    p = derived.params
    lo, hi = p["FW_AIRSPD_MIN"], p["FW_AIRSPD_MAX"]
    speeds = sorted({p["VT_ARSP_TRANS"], lo, p["FW_AIRSPD_TRIM"], hi, 0.5 * (lo + hi)})
    trims = {}
    guess = (0.05, 0.6, 0.0)
    for V in speeds:
        t = derived.fw_trim(V, guess)
        assert t.residual < 1e-6, f"no level trim at {V} m/s"
        assert p.get("FW_THR_MIN", 0.0) - 0.01 <= t.px4_throttle <= p.get("FW_THR_MAX", 1.0), V
        assert abs(t.pitch_servo_output) < 0.9, V
        trims[V] = t
        guess = (math.radians(t.pitch_deg), t.motor_output, t.pitch_servo_output)
    assert p["FW_THR_TRIM"] == pytest.approx(trims[p["FW_AIRSPD_TRIM"]].px4_throttle, abs=0.02)
    assert p["FW_THR_ASPD_MIN"] == pytest.approx(trims[lo].px4_throttle, abs=0.02)
    assert p["FW_THR_ASPD_MAX"] == pytest.approx(trims[hi].px4_throttle, abs=0.02)
    # faster needs more throttle and less pitch: the trims are on the front side of the drag curve
    ts = [trims[V] for V in speeds]
    assert all(a.px4_throttle < b.px4_throttle and a.pitch_deg > b.pitch_deg for a, b in zip(ts, ts[1:]))


def test_airframe_level_trims_lie_inside_the_pitch_band_px4_flies(derived):
    """In altitude-controlled fixed-wing flight PX4 hands TECS the pitch limits less the pitch offset
    (FixedwingPositionControl: ``pitch_min_rad - radians(FW_PSP_OFF)``) and flies TECS's pitch as the
    setpoint, so the band is FW_P_LIM_MIN/MAX - FW_PSP_OFF (a tilt-wing ULog: FW_P_LIM_MIN -10 with
    FW_PSP_OFF -8 held the setpoint at -2.00 deg, above the -3.9 deg that level flight at the cruise
    needs, and the vehicle settled at 24-26 m/s, its wing 1-4 deg from the stall).  Every level trim
    from the transition's end to FW_AIRSPD_MAX must lie inside it, with a degree to spare either way
    (to speed up or descend below it, to climb above it)."""
    p = derived.params
    off = p.get("FW_PSP_OFF", 0.0)
    floor, ceiling = p.get("FW_P_LIM_MIN", -30.0) - off, p.get("FW_P_LIM_MAX", 30.0) - off
    for V in sorted({p["VT_ARSP_TRANS"], p["FW_AIRSPD_MIN"], p["FW_AIRSPD_TRIM"], p["FW_AIRSPD_MAX"]}):
        t = derived.fw_trim(V)
        assert floor + 1.0 <= t.pitch_deg <= ceiling - 1.0, (V, t.pitch_deg, floor, ceiling)


def test_airframe_airspeeds_keep_a_stall_margin_that_light_turbulence_does_not_use_up(derived):
    """In level flight at the airspeed the transition ends at (VT_ARSP_TRANS) the wing has angle of
    attack in hand before it stalls; at the cruise (FW_AIRSPD_TRIM) more than the 2-sigma vertical gust
    of light turbulence (MIL-F-8785C: sigma_w = 0.1 W20 = 0.77 m/s, a gust angle of asin(sigma_w / V)),
    and for the tilt-wing, whose wing stalls before its canard and pitches the nose up, 3 sigma at the
    cruise and 2 sigma from FW_AIRSPD_MIN; the margin grows with the airspeed; at FW_AIRSPD_STALL
    (where it trims) about none is left."""
    from sitl.disturbances.turbulence import vertical_gust_angle_deg as gust_deg
    p = derived.params
    trans, lo, trim, hi = p["VT_ARSP_TRANS"], p["FW_AIRSPD_MIN"], p["FW_AIRSPD_TRIM"], p["FW_AIRSPD_MAX"]
    margin = {V: min(t.stall_margin_wing_deg, t.stall_margin_fore_deg)
              for V in sorted({trans, lo, trim, hi}) for t in [derived.fw_trim(V)]}
    assert margin[trans] > 2.0
    assert margin[trim] > gust_deg(trim, 2.0)
    if derived.v.name == "tiltwing":
        assert margin[trim] > gust_deg(trim, 3.0)
        assert margin[lo] > gust_deg(lo, 2.0)
    speeds = sorted(margin)
    assert all(margin[a] < margin[b] for a, b in zip(speeds, speeds[1:]))
    t = derived.fw_trim(p["FW_AIRSPD_STALL"])
    if t.residual < 1e-6:
        assert -0.5 < min(t.stall_margin_wing_deg, t.stall_margin_fore_deg) < 1.5


def test_every_airframe_parameter_exists_in_the_px4_build():
    """A parameter PX4 does not have is skipped with one console line and the airframe silently
    loses it (``MPC_USE_HTE`` is not in every PX4): every one must be in the build's metadata."""
    from sitl.px4.launcher import AIRFRAMES_DIR, find_build
    build = find_build()
    known = build.parameter_names() if build is not None else None
    if known is None:
        pytest.skip("no PX4 SITL build with etc/extras/parameters.json.xz (PX4_BUILD_DIR)")
    for f in sorted(AIRFRAMES_DIR.glob("[0-9]*")):
        missing = sorted(set(read_airframe(f)) - known)
        assert not missing, f"{f.name}: {missing} not in {build.root}"
