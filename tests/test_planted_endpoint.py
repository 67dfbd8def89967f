"""The built-in endpoint's telemetry against MAVLink's message definitions (common.xml), read by a
pymavlink ground station: the battery's charge left (not used) in SYS_STATUS and BATTERY_STATUS,
their units (mV, cA, mAh, hJ) agreeing with each other and with the pack, and the kinematics
(position, NED velocity, climb rate, heading, course over ground) of a state set by hand, each in
its message's frame, sign and unit.

The vehicle is not stepped: the state is set, and the autopilot's update (which runs the endpoint
on simulated time) is called with it, so every figure has a closed form."""
from __future__ import annotations

import math
import os
import socket

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sitl.autopilot.endpoint import Endpoint, EndpointConfig  # noqa: E402
from sitl.autopilot.params import ParamTable, vehicle_overrides  # noqa: E402
from sitl.autopilot.source import BuiltinAutopilot  # noqa: E402
from vehicle_models import load_vehicle  # noqa: E402
from vehicle_models import state as S  # noqa: E402
from vehicle_models.frames import euler_to_quat  # noqa: E402

HOME = (47.397742, 8.545594, 488.0)


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle("tiltwing")


def _telemetry(v, x, seconds: float = 2.1) -> dict[str, list]:
    """Every message the endpoint streams over ``seconds`` of simulated time with the vehicle held
    at state ``x`` (a ground station on loopback that says hello first), by type."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    params = ParamTable(vehicle_overrides(v, 0))
    ep = Endpoint(EndpointConfig(home=HOME, api_port=sock.getsockname()[1], gcs_port=None), params)
    ap = BuiltinAutopilot(v, 1000, params, endpoint=ep, speed_factor=None, ready_after_s=0.5)
    gcs = mavlink.MAVLink(None, 245, 190)
    gcs.robust_parsing = True
    got: dict[str, list] = {}
    try:
        ap.reset(0, x)
        hello = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
        k, steps = 0, round(seconds / ap.dt_s)
        while k < steps:
            if k % 100 == 0:
                sock.sendto(hello.pack(gcs), ("127.0.0.1", ep.link.port))
            k += 1
            ap.update(round(k * ap.dt_s * 1e6), x)
        while True:
            try:
                data = sock.recv(65535)
            except socket.timeout:
                break
            for m in gcs.parse_buffer(data) or []:
                got.setdefault(m.get_type(), []).append(m)
    finally:
        ap.close()
        sock.close()
    return got


def _level(v, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), yaw_deg=0.0, used_mAh=0.0):
    x = v.initial_state(pos, euler_to_quat(0.0, 0.0, math.radians(yaw_deg)), velocity_N=vel)
    x[S.I_CHARGE] = used_mAh
    return x


@pytest.mark.parametrize("used_fraction", [0.0, 0.25, 0.8])
def test_battery_remaining_is_the_charge_left_in_both_messages(vehicle, used_fraction):
    """SYS_STATUS.battery_remaining and BATTERY_STATUS.battery_remaining: the percentage of the
    charge *left*, 100 (1 - used / capacity); BATTERY_STATUS.current_consumed: the charge used,
    mAh; energy_consumed, hJ."""
    cap = vehicle.capacity_mAh
    x = _level(vehicle, used_mAh=used_fraction * cap)
    x[S.I_ENERGY] = 12345.0                                     # J
    got = _telemetry(vehicle, x)
    left = 100.0 * (1.0 - used_fraction)
    assert got["SYS_STATUS"] and got["BATTERY_STATUS"]
    for m in got["SYS_STATUS"] + got["BATTERY_STATUS"]:
        assert abs(m.battery_remaining - left) <= 1.0, (m.get_type(), m.battery_remaining, left)
    for m in got["BATTERY_STATUS"]:
        assert m.current_consumed == pytest.approx(used_fraction * cap, abs=1.0)
        assert m.energy_consumed == pytest.approx(123.45, abs=1.0)


@pytest.mark.parametrize("cells", [4, 6])
def test_battery_volts_and_amps_agree_across_messages_and_with_the_pack(tmp_path, cells):
    """SYS_STATUS.voltage_battery (mV) is the pack's terminal voltage and the sum of BATTERY_STATUS's
    cell voltages (mV, one per cell of the vehicle's pack, UINT16_MAX past the last): the stock
    4S pack and the same vehicle with a 6S one (a 6S pack read as 4 cells of 5.7 V before)."""
    from vehicle_models.tiltwing import DEFAULT_FILE
    text = DEFAULT_FILE.read_text()
    assert text.count("cells_nd = { value = 4") == 1
    (tmp_path / "v.toml").write_text(text.replace("cells_nd = { value = 4", f"cells_nd = {{ value = {cells}"))
    v = load_vehicle(tmp_path / "v.toml")
    x = _level(v, used_mAh=0.5 * v.capacity_mAh)
    out = v.outputs(0.0, x, v.command_vector({}))
    got = _telemetry(v, x, seconds=1.1)
    sys_status, batt = got["SYS_STATUS"][-1], got["BATTERY_STATUS"][-1]
    assert sys_status.voltage_battery == pytest.approx(1000.0 * out[S.OUT_BATT_V], abs=cells + 1.0)
    mv = list(batt.voltages)
    assert mv[cells:] == [65535] * (10 - cells) and all(3000 < c < 4200 for c in mv[:cells])   # LiPo cells, half full
    assert sum(mv[:cells]) == pytest.approx(sys_status.voltage_battery, abs=cells)


def test_position_velocity_heading_and_climb_in_each_messages_frame_and_unit(vehicle):
    """A vehicle 30 m up, 100 m north and 50 m west of home, flying (3, 4, -2) m/s NED (climbing
    2 m/s) with its nose at 30 deg: GLOBAL_POSITION_INT (mm, cm/s NED, cdeg), LOCAL_POSITION_NED
    (m, m/s), VFR_HUD (climb positive up, heading deg), GPS_RAW_INT (vel cm/s, cog cdeg of the
    ground track, atan2(4, 3) = 53.13 deg), ALTITUDE (relative m), ATTITUDE (yaw rad)."""
    x = _level(vehicle, (100.0, -50.0, -30.0), (3.0, 4.0, -2.0), yaw_deg=30.0)
    got = _telemetry(vehicle, x)
    # heights as PX4's estimate has them: from where the vehicle rests on the ground (its body origin
    # stands above the ground there), not from the simulation's NED origin
    standing = x.copy()
    vehicle.place_on_ground(standing)
    h = 30.0 + float(standing[2])
    g = got["GLOBAL_POSITION_INT"][-1]
    assert g.relative_alt == pytest.approx(1000 * h, abs=2)
    assert g.alt == pytest.approx(1000 * (HOME[2] + h), abs=2)
    assert (g.vx, g.vy, g.vz) == (300, 400, -200)
    assert g.hdg == pytest.approx(3000, abs=2)
    assert (g.lat - HOME[0] * 1e7) * 1e-7 * 111_200 == pytest.approx(100.0, rel=0.01)          # north
    assert (g.lon - HOME[1] * 1e7) * 1e-7 * 111_200 * math.cos(math.radians(HOME[0])) == pytest.approx(-50.0, rel=0.01)
    lp = got["LOCAL_POSITION_NED"][-1]
    assert (lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz) == pytest.approx((100.0, -50.0, -h, 3.0, 4.0, -2.0), abs=1e-5)
    hud = got["VFR_HUD"][-1]
    assert hud.climb == pytest.approx(2.0, abs=1e-5) and hud.groundspeed == pytest.approx(5.0, abs=1e-5)
    assert hud.heading == 30 and hud.alt == pytest.approx(HOME[2] + h, abs=0.01)
    assert hud.airspeed == pytest.approx(math.sqrt(3 ** 2 + 4 ** 2 + 2 ** 2), abs=1e-4)          # still air
    gps = got["GPS_RAW_INT"][-1]
    assert gps.vel == 500 and gps.cog == pytest.approx(round(100 * math.degrees(math.atan2(4.0, 3.0))), abs=1)
    assert gps.fix_type >= 3 and gps.alt == pytest.approx(1000 * (HOME[2] + h), abs=2)
    alt = got["ALTITUDE"][-1]
    assert alt.altitude_relative == pytest.approx(h, abs=1e-4)
    assert alt.altitude_amsl == pytest.approx(HOME[2] + h, abs=0.01)
    att = got["ATTITUDE"][-1]
    assert (att.roll, att.pitch, att.yaw) == pytest.approx((0.0, 0.0, math.radians(30.0)), abs=1e-5)


def test_a_heading_west_is_in_0_to_360_degrees(vehicle):
    """GLOBAL_POSITION_INT.hdg is 0..35999 cdeg and VFR_HUD.heading 0..360 deg: a nose at -90 deg
    (west) reads 27000 and 270, a track to the south-west 225 deg."""
    x = _level(vehicle, (0.0, 0.0, -10.0), (-3.0, -3.0, 0.0), yaw_deg=-90.0)
    got = _telemetry(vehicle, x, seconds=1.1)
    assert got["GLOBAL_POSITION_INT"][-1].hdg == pytest.approx(27000, abs=2)
    assert got["VFR_HUD"][-1].heading == 270
    assert got["GPS_RAW_INT"][-1].cog == pytest.approx(22500, abs=1)
