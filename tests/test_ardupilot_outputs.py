"""The vehicles' ArduPilot outputs against ArduPilot's own conventions, through the physics:
the parameter files set the functions the vehicle files expect (checked at start, a mismatch named),
the quad-X motor order and spin directions are AP_MotorsMatrix's, and each control output moves the
vehicle the way ArduPilot means it (SRV_Channel: positive elevator = pitch up, aileron = roll right,
rudder = yaw right; ArduPlane servos.cpp channel_function_mixer: elevon left = elevator - aileron,
right = elevator + aileron; tiltrotor.cpp: tilt 0 = vertical, 1 = fully forward)."""
from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from sitl.ardupilot.json_link import channel_rows, pwm_to_commands
from sitl.ardupilot.params import load_for, pwm_channels, read_parm
from vehicle_models import ConfigError, load_vehicle
from vehicle_models import state as S

ROOT = Path(__file__).resolve().parents[1]


def _commands(v, pwm: dict[int, int]) -> np.ndarray:
    """Our commands for a servo packet with ``pwm`` (SERVOn -> us) and every other channel at its
    neutral (servos 1500 us, motors and tilt at the values given or 0 = no output)."""
    _, params = load_for(v)
    ch = pwm_channels(v, params)
    rows = channel_rows(ch, [a.cmd_min for a in v.actuators], [a.cmd_max for a in v.actuators],
                        v.command_vector({}))
    packet = [0] * 16
    for c in ch:
        packet[c.index] = 1500 if c.kind == "servo" else 0
    for n, us in pwm.items():
        packet[n - 1] = us
    u = v.command_vector({}).copy()
    pwm_to_commands(packet, rows, u)
    return u


def _rate_accel(v, u: np.ndarray, speed_m_s: float, pitch_deg: float = 0.0) -> np.ndarray:
    """Body angular acceleration (rad/s^2) in level flight at ``speed_m_s`` and ``pitch_deg``, the
    surfaces settled."""
    from vehicle_models.frames import euler_to_quat
    x = v.initial_state((0.0, 0.0, -100.0), euler_to_quat(0.0, math.radians(pitch_deg), 0.0),
                        velocity_N=(speed_m_s, 0.0, 0.0))
    x[S.I_ACT0:S.I_ACT0 + len(v.actuators)] = v.steady_actuator_states(u)[:len(v.actuators)]
    return v.derivatives(0.0, x, u)[S.I_W0:S.I_W0 + 3]


@pytest.mark.parametrize("name", ["tailsitter", "tiltwing"])
def test_parameter_files_give_the_functions_the_vehicle_expects(name):
    v = load_vehicle(name)
    files, params = load_for(v)
    assert [f.name for f in files] == ["vtolsitl_common.parm", f"vtolsitl_{name}.parm"]
    ch = pwm_channels(v, params)
    assert len(ch) == len(v.ardupilot_map.outputs) and len({c.index for c in ch}) == len(ch)
    assert params["Q_ENABLE"] == 1 and params["SIM_RATE_HZ"] == 1000
    for f in files:             # every line a value and its reason
        for line in f.read_text().splitlines():
            if line.strip() and not line.startswith("#"):
                assert "#" in line and line.split("#", 1)[1].strip(), (f.name, line)


def test_a_renumbered_output_is_named(tmp_path):
    v = load_vehicle("tailsitter")
    _, params = load_for(v)
    params["SERVO2_FUNCTION"] = 19.0
    with pytest.raises(ConfigError) as e:
        pwm_channels(v, params)
    assert "elevon_right" in str(e.value) and "SERVO2_FUNCTION 78" in str(e.value) and "got 19" in str(e.value)
    bad = tmp_path / "x.parm"
    bad.write_text("Q_ENABLE one\n")
    with pytest.raises(ConfigError, match="line 1"):
        read_parm(bad)


def test_tiltwing_motors_are_ardupilots_quad_x():
    """AP_MotorsMatrix QUAD X: motor 1 front right CCW, 2 rear left CCW, 3 front left CW, 4 rear
    right CW (seen from above; CCW = spin vector up = our spin_nd +1 for an upward rotor)."""
    raw = tomllib.loads((ROOT / "vehicle_models" / "tiltwing.toml").read_text())
    v = load_vehicle("tiltwing")
    by_function = {o.function: v.actuators[o.actuator].name for o in v.ardupilot_map.outputs}
    x_cg = sum(p["mass_kg"]["value"] * p["position_from_nose_m"]["value"][0] for p in raw["mass"].values()) / \
        sum(p["mass_kg"]["value"] for p in raw["mass"].values())
    expect = {33: ("front", "right", +1), 34: ("rear", "left", +1), 35: ("front", "left", -1), 36: ("rear", "right", -1)}
    for fn, (fore, side, spin) in expect.items():
        j = int(by_function[fn].split("_")[1])
        pos = raw["mass"][f"rotor_{j}"]["position_from_nose_m"]["value"]
        assert ("front" if pos[0] < x_cg else "rear") == fore, fn
        assert ("right" if pos[1] > 0 else "left") == side, fn
        assert raw["propulsion"][f"spin_{j}_nd"]["value"] == spin, fn
    _, params = load_for(v)
    mask = int(params["Q_TILT_MASK"])
    assert mask == 0b1010                   # motors 2 and 4, on the wing, tilt; the canard's do not


def test_full_and_no_throttle_are_the_motors_ends():
    v = load_vehicle("tiltwing")
    names = v.actuator_names
    u = _commands(v, {1: 2000, 2: 2000, 3: 1000, 4: 1500})
    assert u[names.index("motor_3")] == pytest.approx(1.0)
    assert u[names.index("motor_2")] == pytest.approx(1.0)
    assert u[names.index("motor_4")] == pytest.approx(0.0)
    assert u[names.index("motor_1")] == pytest.approx(0.5)


def test_tilt_zero_is_vertical_and_one_is_forward():
    v = load_vehicle("tiltwing")
    names = v.actuator_names
    k = v.actuators[names.index("wing_tilt")].scale
    up = _commands(v, {5: 1000, 6: 1000})
    fwd = _commands(v, {5: 2000, 6: 2000})
    assert math.degrees(up[names.index("wing_tilt")] * k) == pytest.approx(90.0, abs=0.01)
    assert math.degrees(fwd[names.index("wing_tilt")] * k) == pytest.approx(12.0, abs=0.01)
    assert fwd[names.index("canard_tilt")] == pytest.approx(0.0) and up[names.index("canard_tilt")] == pytest.approx(1.0)


@pytest.mark.parametrize("name, pwm, axis, dominant", [
    # elevator up (pitch up): both elevons above trim = trailing edges up
    ("tailsitter", {1: 1600, 2: 1600}, 1, True),
    # aileron right (roll right): left = elevator - aileron below trim, right above
    ("tailsitter", {1: 1400, 2: 1600}, 0, True),
    ("tiltwing", {9: 1600}, 1, True),                 # elevator (canard): pitch up
    ("tiltwing", {7: 1600, 8: 1600}, 0, True),        # aileron (function 4 on both): roll right
    ("tiltwing", {10: 1600}, 2, False),               # rudder: yaw right (the fin above the CG rolls it too)
])
def test_each_control_moves_the_vehicle_as_ardupilot_means(name, pwm, axis, dominant):
    """In level fixed-wing flight near trim (tailsitter 16 m/s, level; tilt-wing 26 m/s, the wing
    fully forward, pitch -2.9 deg as its trim: its wing sits 12 deg above the body and stalls a few
    degrees above that)."""
    v = load_vehicle(name)
    speed, pitch = (16.0, 0.0) if name == "tailsitter" else (26.0, -2.9)
    base = {5: 2000, 6: 2000} if name == "tiltwing" else {}
    neutral = _rate_accel(v, _commands(v, base), speed, pitch)
    moved = _rate_accel(v, _commands(v, {**base, **pwm}), speed, pitch)
    d = moved - neutral
    assert d[axis] > 1.0, d                           # rad/s^2: the intended axis, the positive way
    if dominant:
        assert abs(d[axis]) > 2.0 * max(abs(d[i]) for i in range(3) if i != axis), d


# --- the tilt-wing's front rotors in fixed-wing flight: the Lua script's law against the physics ------
def test_tiltwing_has_no_level_trim_without_its_front_rotors():
    """Why the script exists: with the front rotors stopped (ArduPilot's own fixed-wing flight for
    motors outside Q_TILT_MASK) no level trim exists from 22 to 30 m/s: the wing runs out of lift."""
    from sitl.ardupilot.derive import SPEEDS_M_S, TiltwingFixedWing
    fw = TiltwingFixedWing()
    for v in SPEEDS_M_S:
        assert fw.trim(v, lambda w: 0.0).residual > 0.5, v


def test_front_rotor_law_trims_the_fixed_wing_envelope():
    """The script's constants: at its 26 m/s trim the wing rotors fly at WING0 and the front rotors at
    FRONT0; SLOPE is the wing rotors' pitch moment over the front rotors' there (so a throttle change
    leaves the pitch balance alone); with the law, level trims exist from 22 to 30 m/s with the
    elevator well inside its travel."""
    from sitl.ardupilot.derive import SPEEDS_M_S, TRIM_SPEED_M_S, TiltwingFixedWing, lua_constants
    c = lua_constants()
    fw = TiltwingFixedWing()
    law = lambda w: c["FRONT0"] + c["SLOPE"] * (w - c["WING0"])       # noqa: E731
    t = fw.trim(TRIM_SPEED_M_S, law)
    assert t.residual < 1e-6 and abs(t.wing_output - c["WING0"]) < 0.01
    m = fw.pitch_moments(t)
    assert m["front"] > 0 > m["wing"] and m["elevator"] > 0               # front rotors nose up, wing rotors down
    assert -m["wing"] / m["front"] == pytest.approx(c["SLOPE"], rel=0.05)
    assert c["MIX"] * m["front"] < m["elevator"]                          # the mix adds to the elevator, less than it
    for v in SPEEDS_M_S:
        tv = fw.trim(v, law)
        assert tv.residual < 1e-6 and abs(tv.elevator) < 0.6 and -10.0 < tv.pitch_deg < 10.0, (v, tv)


def test_angle_of_attack_limiter_starts_where_the_wing_turns_pitch_unstable():
    """The script's ALPHA0_DEG and KA against the physics at 24 m/s, the wing fully forward: below
    ALPHA0_DEG the pitch acceleration hardly changes with the angle of attack (no need to act), above
    it it rises steeply (the wing stalls before the canard); KA's front-rotor moment takes back half
    to all of that rise (flown: none let the nose go after the hand-over, more cycled with the
    rotors' lag), and the limiter never acts at the level trims (their angle of attack is below
    ALPHA0_DEG)."""
    from sitl.ardupilot.derive import SPEEDS_M_S, TRIM_SPEED_M_S, TiltwingFixedWing, alpha_slopes, lua_constants
    c = lua_constants()
    fw = TiltwingFixedWing()
    law = lambda w: c["FRONT0"] + c["SLOPE"] * (w - c["WING0"])       # noqa: E731
    below, above = alpha_slopes(fw, fw.trim(24.0, law), c["ALPHA0_DEG"])
    assert abs(below) < 0.5 and above > 1.5, (below, above)
    front = fw.pitch_moments(fw.trim(TRIM_SPEED_M_S, law))["front"]
    assert 0.5 * above <= c["KA"] * front <= above, (c["KA"] * front, above)
    for v in SPEEDS_M_S:
        assert fw.trim(v, law).pitch_deg < c["ALPHA0_DEG"], v                # level: pitch = angle of attack


def test_tiltwing_airspeeds_keep_a_stall_margin_that_light_turbulence_does_not_use_up():
    """The parameter file's airspeeds against the wing's stall, as the PX4 airframe's
    (tests/test_px4_airframes.py), in level flight with the script's front rotors: at AIRSPEED_MIN,
    where ArduPilot's transition ends (it cannot end higher: at Q_TILT_MAX and THR_MAX the transition
    tops out at 22-24 m/s in 5 m/s of wind), some margin, as at PX4's VT_ARSP_TRANS; at
    AIRSPEED_CRUISE more than light turbulence's 3-sigma vertical gust (the wing stalls before the
    canard and pitches the nose up; cruising at 26 m/s, 4.2 deg, every flight in 5 m/s of wind and
    light turbulence stalled); the margin growing with the speed; a trim with the elevator inside its
    travel and the wing rotors inside THR_MAX up to AIRSPEED_MAX; TRIM_THROTTLE the cruise's."""
    from sitl.ardupilot.derive import TiltwingFixedWing, lua_constants
    from sitl.disturbances.turbulence import vertical_gust_angle_deg as gust_deg
    _, p = load_for(load_vehicle("tiltwing"))
    c = lua_constants()
    fw = TiltwingFixedWing()
    law = lambda w: c["FRONT0"] + c["SLOPE"] * (w - c["WING0"])       # noqa: E731
    lo, cruise, hi = p["AIRSPEED_MIN"], p["AIRSPEED_CRUISE"], p["AIRSPEED_MAX"]
    trims = {V: fw.trim(V, law) for V in (lo, cruise, hi)}
    margin = {V: min(t.stall_margin_wing_deg, t.stall_margin_fore_deg) for V, t in trims.items()}
    assert all(t.residual < 1e-6 and abs(t.elevator) < 0.6 for t in trims.values()), trims
    assert margin[lo] > 2.0, margin
    assert margin[cruise] > gust_deg(cruise, 3.0), margin
    assert margin[lo] < margin[cruise] < margin[hi]
    assert trims[hi].wing_output < 0.01 * p["THR_MAX"]
    assert 0.01 * p["TRIM_THROTTLE"] == pytest.approx(trims[cruise].wing_output, abs=0.01)


def test_lua_script_drives_only_the_front_motors():
    """The script overrides SERVO1 and SERVO3, which the parameter file gives quad-X motors 1 and 3,
    the vehicle file's front rotors (motor_3, motor_4), and reads the wing rotors' functions."""
    import re

    from sitl.ardupilot.derive import LUA
    text = LUA.read_text()
    servos = [int(n) for n in re.search(r"FRONT_SERVOS = \{([0-9, ]+)\}", text)[1].split(",")]
    wing_funcs = [int(n) for n in re.search(r"K_WING = \{([0-9, ]+)\}", text)[1].split(",")]
    v = load_vehicle("tiltwing")
    _, params = load_for(v)
    by_servo = {o.servo: (o.function, v.actuators[o.actuator].name) for o in v.ardupilot_map.outputs}
    assert sorted(by_servo[s][1] for s in servos) == ["motor_3", "motor_4"]
    assert all(params[f"SERVO{s}_FUNCTION"] in (33, 35) for s in servos)
    assert sorted(by_servo[s][1] for s, (f, _) in by_servo.items() if f in wing_funcs) == ["motor_1", "motor_2"]
    assert params["SCR_ENABLE"] == 1 and int(params["Q_TILT_MASK"]) == 0b1010   # motors 2 and 4 tilt


def test_vehicle_script_must_exist_and_scripting_be_on(tmp_path):
    from sitl.ardupilot.params import vehicle_scripts
    src = (ROOT / "vehicle_models" / "tiltwing.toml").read_text()
    bad = tmp_path / "tiltwing.toml"
    bad.write_text(src.replace('script = "vtolsitl_tiltwing_front.lua"', 'script = "nowhere.lua"'))
    v = load_vehicle(str(bad))
    _, params = load_for(v)
    with pytest.raises(ConfigError, match="ardupilot.script.*nowhere.lua"):
        vehicle_scripts(v, params)
    v = load_vehicle("tiltwing")
    _, params = load_for(v)
    assert [p.name for p in vehicle_scripts(v, params)] == ["vtolsitl_tiltwing_front.lua"]
    with pytest.raises(ConfigError, match="SCR_ENABLE 1"):
        vehicle_scripts(v, dict(params, SCR_ENABLE=0))
    bad.write_text(src.replace('script = "vtolsitl_tiltwing_front.lua"', 'script = "../x.lua"'))
    with pytest.raises(ConfigError, match="a Lua file's name"):
        load_vehicle(str(bad))
