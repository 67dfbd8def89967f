"""The built-in autopilot's MAVLink endpoint under what real ground stations and hostile peers send
(issue 27): stream-rate changes racing the simulation, NaN mission items, QGroundControl's SET_MODE,
Pause and Change Altitude, MAVLink's "not set" values, the protocol gaps, silent and unsigned
peers, bounded records, ground truth.  Judged by MAVLink's and PX4's documented behaviour.

A pymavlink ground station on an ephemeral loopback port (``Gcs`` of ``test_autopilot``), the
vehicle stepped in a thread at ~10x real time; every wait is bounded and waits for a message or
for simulated time, not for a fixed sleep.
"""
from __future__ import annotations

import math
import os
import socket
import struct
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sitl.autopilot.endpoint import Endpoint, Geo  # noqa: E402
from sitl.autopilot.params import ParamTable, vehicle_overrides  # noqa: E402
from sitl.autopilot.source import BuiltinAutopilot  # noqa: E402
from ports import free_instance  # noqa: E402
from test_autopilot import HOLD_MODE, Gcs, _download, _ground_state, _item, endpoint_config  # noqa: E402
from vehicle_models import load_vehicle  # noqa: E402

NAN = math.nan
INT32_MAX = 2**31 - 1
RTL_MODE = (4 << 16) | (5 << 24)
POSCTL_MODE = 3 << 16
HOME = (47.397742, 8.545594, 488.0)
GEO = Geo(*HOME)


@pytest.fixture
def gcs():
    g = Gcs()
    yield g
    g.close()


@pytest.fixture
def flying():
    """A ground station and the vehicle holding 10 m above home."""
    g = Gcs()
    try:
        _airborne(g)
        yield g
    finally:
        g.close()


def _latlon(n: float, e: float) -> tuple[int, int]:
    lat, lon, _ = GEO.to_geo(n, e, 0.0)
    return round(lat * 1e7), round(lon * 1e7)


def _airborne(g: Gcs, alt_m: float = 10.0) -> None:
    """Armed, taken off to ``alt_m`` above home and holding there (HOLD)."""
    g.wait_sim(0.6)
    assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == mavlink.MAV_RESULT_ACCEPTED
    ack = g.command(mavlink.MAV_CMD_NAV_TAKEOFF, -1.0, 0, 0, NAN, NAN, NAN, HOME[2] + alt_m)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    _until(g, lambda: g.ap.guidance.mode == "HOLD" and g.ap.guidance.landed == "IN_AIR"
           and abs(_h(g) - alt_m) < 1.0, 60.0)         # the climb ends within NAV_MC_ALT_RAD


def _h(g: Gcs) -> float:
    return float(-g.x[2]) - g.ap.guidance.h_rest


def _until(g: Gcs, cond, t_sim_max: float, wall_s: float = 60.0) -> None:
    """Until ``cond()`` holds (within ``t_sim_max`` more simulated seconds, ``wall_s`` wall)."""
    t_end, t_wall = g.t_sim + t_sim_max, time.monotonic() + wall_s
    while not cond():
        assert g.t_sim < t_end and time.monotonic() < t_wall, \
            f"not within {t_sim_max} s: {g.ap.guidance.events[-3:]}, t_sim {g.t_sim:.1f}"
        g.inbox.clear()
        g.wait_sim(g.t_sim + 0.2)


def _mission_ack(g: Gcs, items: list, timeout_s: float = 5.0):
    """Upload ``items`` as MAVSDK and QGC do (MISSION_COUNT, each MISSION_REQUEST_INT answered with
    its item); returns the MISSION_ACK that ends it."""
    g.inbox.clear()
    g.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
    for _ in range(len(items) + 1):
        m = g.expect(("MISSION_REQUEST_INT", "MISSION_ACK"), timeout_s=timeout_s)
        if m.get_type() == "MISSION_ACK":
            return m
        g.send(items[m.seq])
    raise AssertionError("the upload did not end")


# --- 1. the race: stream rates changed from the receive thread while the simulation ticks -------------
def test_stream_rate_toggles_from_another_thread_never_break_the_simulation_step():
    """MAVSDK's set_rate_*(0) sends -1 and a later set_rate the default: the stream table changed
    while the simulation thread iterated it (``dictionary changed size during iteration``)."""
    v = load_vehicle("tailsitter")
    x = _ground_state(v)
    params = ParamTable(vehicle_overrides(v, 0))
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    ep = Endpoint(endpoint_config(api_port=peer.getsockname()[1], gcs_port=None, gcs_local_port=None), params)
    ap = BuiltinAutopilot(v, 1000, params, endpoint=ep, speed_factor=None, ready_after_s=0.5)
    u = ap.reset(0, x)
    mav = mavlink.MAVLink(None, 245, 190)
    stop, sent, now_ms = threading.Event(), [0], [0]

    def toggle():
        """Nine changes (off, default, 5 Hz of three streams) per guidance step, for 330 steps."""
        ids = (mavlink.MAVLINK_MSG_ID_ATTITUDE, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
               mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        while not stop.is_set() and sent[0] < 3000:
            for mid in ids:
                for us in (-1.0, 0.0, 200000.0):
                    peer.sendto(mavlink.MAVLink_command_long_message(
                        1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, us, 0, 0, 0, 0, 0).pack(mav),
                        ("127.0.0.1", ep.link.port))
                    sent[0] += 1
            k0 = now_ms[0]
            while now_ms[0] < k0 + 40 and not stop.is_set():
                time.sleep(0)                   # the next batch in the next guidance step
    th = threading.Thread(target=toggle, daemon=True)
    th.start()
    try:
        k, t_wall = 0, time.monotonic() + 90.0
        while th.is_alive() and time.monotonic() < t_wall:
            v.step(x, u, 1e-3, 4, k * 1e-3)
            k += 4
            now_ms[0] = k
            u = ap.update(k * 1000, x)          # raised (old code) when the table changed under the tick
        assert sent[0] >= 3000 and ep.link.received > 1000
        assert k * 1e-3 > 12.0                  # 300 telemetry ticks at least, each racing the toggles
    finally:
        stop.set()
        th.join(timeout=5.0)
        ap.close()
        peer.close()


# --- 2. mission items checked for finite values at upload ---------------------------------------------
@pytest.mark.parametrize("item, result", [
    (_item(0, command=178, frame=2, p1=NAN), mavlink.MAV_MISSION_INVALID_PARAM1),      # DO_CHANGE_SPEED type
    (_item(0, command=3000, frame=2, p1=NAN), mavlink.MAV_MISSION_INVALID_PARAM1),     # DO_VTOL_TRANSITION state
    (_item(0, command=19, p1=math.inf), mavlink.MAV_MISSION_INVALID_PARAM1),           # LOITER_TIME seconds
    (_item(0, z=NAN), mavlink.MAV_MISSION_INVALID_PARAM7),                             # a waypoint's altitude
    (_item(0, lat=91 * 10**7), mavlink.MAV_MISSION_INVALID_PARAM5_X),
])
def test_a_non_finite_mission_item_is_refused_at_upload_with_its_parameter_named(gcs, item, result):
    ack = _mission_ack(gcs, [_item(0), _seq(item, 1)])
    assert ack.type == result
    assert _download(gcs) == []                                 # nothing was installed


def _seq(m, seq):
    m.seq = seq
    return m


def test_nan_where_mavlink_means_unchanged_or_default_is_accepted_and_flown_as_such():
    g = Gcs()
    try:
        wp = mavlink.MAVLink_mission_item_int_message(1, 1, 1, 3, 16, 0, 1, NAN, NAN, NAN, NAN, *_latlon(25, 0),
                                                      8.0, 0)           # hold, radii, yaw unset (MAVSDK: NaN)
        slow = mavlink.MAVLink_mission_item_int_message(1, 1, 2, 2, 178, 0, 1, 1.0, 2.0, -1.0, NAN, 0, 0, NAN, 0)
        default = mavlink.MAVLink_mission_item_int_message(1, 1, 3, 2, 178, 0, 1, 1.0, -2.0, NAN, NAN, 0, 0, NAN, 0)
        hold = mavlink.MAVLink_mission_item_int_message(1, 1, 4, 3, 17, 0, 1, 0, 0, NAN, NAN, *_latlon(25, 0), 8.0, 0)
        ack = _mission_ack(g, [_item(0, command=22, z=8.0), wp, slow, default, hold])
        assert ack.type == mavlink.MAV_MISSION_ACCEPTED
        g.wait_sim(0.6)
        assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == mavlink.MAV_RESULT_ACCEPTED
        assert g.command(mavlink.MAV_CMD_MISSION_START, 0, 0).result == mavlink.MAV_RESULT_ACCEPTED
        gd = g.ap.guidance
        _until(g, lambda: gd.mission is not None and 3 in gd.mission.reached, 120.0)
        assert gd.mc_speed is None                  # speed -2: back to the default (MAVLink), not 0.5 m/s
        assert math.hypot(g.x[0] - 25.0, g.x[1]) < 12.0     # the waypoint flown with its default radius
    finally:
        g.close()


def test_a_long_refusal_reaches_the_ground_station_in_statustext_chunks(gcs):
    ack = _mission_ack(gcs, [_item(0, command=3000, frame=2, p1=7.0)])
    assert ack.type == mavlink.MAV_MISSION_INVALID_PARAM1
    chunks = []
    while not chunks or len(chunks[-1].text) == 50:
        chunks.append(gcs.expect("STATUSTEXT", lambda m: m.id != 0))
    assert len({c.id for c in chunks}) == 1 and [c.chunk_seq for c in chunks] == list(range(len(chunks)))
    text = "".join(c.text for c in chunks)
    assert len(text) > 50 and text.endswith("neither 3 (MC) nor 4 (FW)")


# --- 4. QGroundControl's mode changes, Pause and Change Altitude ---------------------------------------
def test_set_mode_as_qgc_sends_it_changes_modes_and_refuses_the_manual_ones_named(flying):
    g = flying
    armed = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    g.send(mavlink.MAVLink_set_mode_message(1, armed | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, RTL_MODE))
    assert g.expect("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE).result == 0
    assert g.expect("HEARTBEAT", lambda m: m.custom_mode == RTL_MODE)
    g.send(mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, HOLD_MODE))
    assert g.expect("HEARTBEAT", lambda m: m.custom_mode == HOLD_MODE)
    g.inbox.clear()
    g.send(mavlink.MAVLink_set_mode_message(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, POSCTL_MODE))
    ack = g.expect("COMMAND_ACK", lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert "POSCTL" in g.expect("STATUSTEXT", lambda m: "Mode change" in m.text).text
    g.send(mavlink.MAVLink_set_mode_message(2, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, RTL_MODE))  # not us
    g.wait_sim(g.t_sim + 1.0)
    assert g.ap.guidance.mode == "HOLD"


def test_qgc_pause_holds_and_change_altitude_keeps_the_position(flying):
    g = flying
    lat, lon = _latlon(60.0, 0.0)
    ack = g.command_int(mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                        -1.0, 1.0, 0.0, NAN, lat, lon, 10.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    _until(g, lambda: g.x[0] > 8.0, 40.0)
    # QGC's Pause (PX4FirmwarePlugin::pauseVehicle): DO_REPOSITION, p4..p7 NaN
    ack = g.command(mavlink.MAV_CMD_DO_REPOSITION, -1.0, 1.0, 0.0, NAN, NAN, NAN, NAN)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    n_pause = float(g.x[0])
    g.wait_sim(g.t_sim + 20.0)
    assert g.x[0] < n_pause + 15.0 and math.hypot(g.x[3], g.x[4]) < 0.5      # stopped, short of 60 m
    assert g.ap.guidance.mode == "HOLD"
    # QGC's Change Altitude: NaN lat/lon, the new altitude AMSL in p7
    n0, e0 = float(g.x[0]), float(g.x[1])
    ack = g.command(mavlink.MAV_CMD_DO_REPOSITION, -1.0, 1.0, 0.0, NAN, NAN, NAN, HOME[2] + 18.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    _until(g, lambda: abs(_h(g) - 18.0) < 0.5, 40.0)
    # COMMAND_INT with x = y = INT32_MAX: MAVLink's "not set", not 214.7 deg
    ack = g.command_int(mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL_INT,
                        -1.0, 1.0, 0.0, NAN, INT32_MAX, INT32_MAX, HOME[2] + 12.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    _until(g, lambda: abs(_h(g) - 12.0) < 0.5, 40.0)
    assert math.hypot(g.x[0] - n0, g.x[1] - e0) < 3.0


def test_do_orbit_circles_the_centre_at_its_radius_and_do_set_home_moves_home(flying):
    g = flying
    lat, lon = _latlon(20.0, 0.0)
    # MAVSDK's do_orbit: COMMAND_INT, radius, speed, yaw behaviour, NaN orbits, the centre, AMSL
    ack = g.command_int(mavlink.MAV_CMD_DO_ORBIT, mavlink.MAV_FRAME_GLOBAL_INT, 12.0, 3.0, 0.0, NAN,
                        lat, lon, HOME[2] + 10.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    _until(g, lambda: abs(math.hypot(g.x[0] - 20.0, g.x[1]) - 12.0) < 2.0, 40.0)
    phis = []
    for _ in range(6):
        g.wait_sim(g.t_sim + 3.0)
        assert abs(math.hypot(g.x[0] - 20.0, g.x[1]) - 12.0) < 3.0
        phis.append(math.atan2(g.x[1], g.x[0] - 20.0))
    steps = [math.remainder(b - a, 2 * math.pi) for a, b in zip(phis, phis[1:])]
    assert all(s > 0.1 for s in steps)              # positive radius: clockwise seen from above (N -> E)
    lat, lon = _latlon(-40.0, 25.0)
    ack = g.command_int(mavlink.MAV_CMD_DO_SET_HOME, mavlink.MAV_FRAME_GLOBAL_INT, 0.0, NAN, NAN, NAN,
                        lat, lon, HOME[2])
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    hp = g.expect("HOME_POSITION", lambda m: abs(m.latitude - lat) < 20)
    assert abs(hp.longitude - lon) < 20
    assert g.ap.guidance.home_ne == pytest.approx((-40.0, 25.0), abs=0.05)


# --- 5. protocol gaps ------------------------------------------------------------------------------------
def test_clear_all_of_every_type_clears_the_mission_and_a_mission_too_large_is_no_space(gcs):
    assert _mission_ack(gcs, [_item(0), _item(1)]).type == mavlink.MAV_MISSION_ACCEPTED
    assert len(_download(gcs)) == 2
    gcs.send(mavlink.MAVLink_mission_clear_all_message(1, 1, mavlink.MAV_MISSION_TYPE_ALL))
    assert gcs.expect("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    assert _download(gcs) == []
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 65535, 0))
    assert gcs.expect("MISSION_ACK").type == mavlink.MAV_MISSION_NO_SPACE
    with pytest.raises(AssertionError):
        gcs.expect("MISSION_REQUEST_INT", timeout_s=1.0)        # no upload begun


def test_protocol_version_message_intervals_and_rates_answered_truthfully(gcs):
    ack = gcs.command(mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    pv = gcs.expect("PROTOCOL_VERSION")
    assert (pv.version, pv.min_version, pv.max_version) == (200, 100, 200)
    assert gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 300).result == mavlink.MAV_RESULT_ACCEPTED   # QGC's way
    assert gcs.expect("PROTOCOL_VERSION")
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE

    def interval(mid):
        assert gcs.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mid).result == mavlink.MAV_RESULT_ACCEPTED
        return gcs.expect("MESSAGE_INTERVAL", lambda m: m.message_id == mid).interval_us
    assert interval(att) == 50000                               # 20 Hz by default
    ack = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, 10000.0)       # 100 Hz: faster than it sends
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert interval(att) == 50000
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, 40000.0).result == mavlink.MAV_RESULT_ACCEPTED
    assert interval(att) == 40000
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1.0).result == mavlink.MAV_RESULT_ACCEPTED
    assert interval(att) == -1
    assert interval(9999) == 0                                  # not available
    av = gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert av.result == 0
    caps = gcs.expect("AUTOPILOT_VERSION").capabilities
    assert not caps & (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                       | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)   # not handled: not claimed


def _px4_crc32(data: bytes, crc: int) -> int:
    """PX4's crc32part: the reflected CRC-32 table step, no inversion."""
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc


def _param_read(g: Gcs, name: str, tries: int = 5):
    """PARAM_REQUEST_READ to component 1, asked again while no answer comes within 1 s (MAVSDK's)."""
    for _ in range(tries):
        g.send(mavlink.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
        try:
            return g.expect("PARAM_VALUE", lambda m: m.param_id == name, timeout_s=1.0)
        except AssertionError:
            continue
    raise AssertionError(f"no PARAM_VALUE {name}")


def test_parameters_of_another_component_are_not_ours_and_hash_check_is_px4s(gcs):
    gcs.send(mavlink.MAVLink_param_request_read_message(1, 42, b"RTL_RETURN_ALT", -1))
    gcs.send(mavlink.MAVLink_param_request_list_message(1, 42))
    _param_read(gcs, "MIS_TAKEOFF_ALT")
    # handled in order: whatever component 42's requests caused would have come first
    assert not [m for m in gcs.inbox if m.get_type() == "PARAM_VALUE" and m.param_id != "MIS_TAKEOFF_ALT"]
    assert gcs.ep.param_server.counts["lists"] == 0
    h = _param_read(gcs, "_HASH_CHECK")
    assert h.param_type == mavlink.MAV_PARAM_TYPE_UINT32 and h.param_index == 65535      # PX4's -1 as uint16
    crc = 0
    for name in sorted(gcs.params.names):
        v = gcs.params[name]
        raw = struct.pack("<i", int(v)) if gcs.params.kind(name) == 6 else struct.pack("<f", v)
        crc = _px4_crc32(raw, _px4_crc32(name.encode(), crc))
    assert struct.unpack("<I", struct.pack("<f", h.param_value))[0] == crc


def test_on_the_ground_relative_altitude_and_local_z_read_zero(gcs):
    gp = gcs.expect("GLOBAL_POSITION_INT")
    assert abs(gp.relative_alt) <= 20 and abs(gp.alt - 488000) <= 20        # mm: not the 0.22 m of the tail
    assert abs(gcs.expect("LOCAL_POSITION_NED").z) < 0.02


def _first(sock: socket.socket, mav, mtype: str, timeout_s: float = 5.0):
    """The first ``mtype`` message ``sock`` receives, and where it came from."""
    from sitl.autopilot.fuzz import receive_until
    return receive_until(sock, mav, lambda m: m.get_type() == mtype, timeout_s)


def test_the_gcs_link_serves_18570_plus_n_as_px4_sitl_does():
    n = free_instance(18570, range(9, 0, -1))
    qgc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)     # QGC's 14550, on an ephemeral port here
    qgc.bind(("127.0.0.1", 0))
    qgc.settimeout(0.2)
    g = Gcs(instance=n, gcs_port=qgc.getsockname()[1], gcs_local_port=-1)
    try:
        mav = mavlink.MAVLink(None, 255, 190)
        _, src = _first(qgc, mav, "HEARTBEAT")
        assert src == ("127.0.0.1", 18570 + n)                  # telemetry to 14550 from the GCS port
        qgc.sendto(mavlink.MAVLink_param_request_read_message(n + 1, 1, b"MAV_SYS_ID", -1).pack(mav), src)
        assert _first(qgc, mav, "PARAM_VALUE")[0].param_id == "MAV_SYS_ID"
    finally:
        g.close()
        qgc.close()


# --- 6. peers and bounded records --------------------------------------------------------------------------
def _datagrams(sock: socket.socket, window_s: float) -> int:
    sock.settimeout(0.05)
    n, t_end = 0, time.monotonic() + window_s
    while time.monotonic() < t_end:
        try:
            sock.recvfrom(65535)
            n += 1
        except socket.timeout:
            pass
    return n


def _quiet_within(sock: socket.socket, quiet_s: float, within_s: float) -> bool:
    """Whether a ``quiet_s`` stretch without datagrams comes within ``within_s``."""
    sock.settimeout(0.05)
    t_end, last = time.monotonic() + within_s, time.monotonic()
    while time.monotonic() < t_end:
        try:
            sock.recvfrom(65535)
            last = time.monotonic()
        except socket.timeout:
            if time.monotonic() - last >= quiet_s:
                return True
    return False


def test_a_silent_peer_stops_getting_telemetry():
    g = Gcs(peer_timeout_s=1.0)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    try:
        mav = mavlink.MAVLink(None, 250, 190)
        other.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav), g.addr)
        assert _datagrams(other, 0.5) > 0                       # a peer: it gets the telemetry
        assert _quiet_within(other, 1.5, 6.0)                   # silent: no more after peer_timeout_s
        assert g.ep.link.received >= 1
    finally:
        other.close()
        g.close()


def test_a_peer_rejected_by_signing_gets_nothing():
    key = bytes(range(32))
    g = Gcs(key=key)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    try:
        mav = mavlink.MAVLink(None, 250, 190)                  # no key
        for _ in range(5):
            other.sendto(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav), g.addr)
            other.sendto(mavlink.MAVLink_param_request_list_message(1, 1).pack(mav), g.addr)
        g.wait_sim(g.t_sim + 2.0)
        assert _datagrams(other, 1.0) == 0
        assert g.ep.link.received == 0 and g.ep.link.bad >= 10
    finally:
        other.close()
        g.close()


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def test_records_stay_bounded_under_100k_requests_from_many_peers(gcs):
    """100k datagrams straight into the receive path: heartbeats from 5,000 addresses (a peer record
    each) and, from one, stream-rate requests, unknown commands, parameter errors and mission
    uploads begun (a record per request in the old code); what is kept stays bounded."""
    from sitl.autopilot.endpoint import MAX_PEERS, Records
    ep = gcs.ep
    mav = mavlink.MAVLink(None, 245, 190)
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav)
    requests = [
        mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                             mavlink.MAVLINK_MSG_ID_ATTITUDE, 100000.0, 0, 0, 0, 0, 0).pack(mav),
        mavlink.MAVLink_command_long_message(1, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav),
        mavlink.MAVLink_mission_count_message(1, 1, 900, 0).pack(mav),
        mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1).pack(mav),
    ]
    gcs._stop.set()                     # the vehicle stopped: this thread alone drives the receive path
    gcs.thread.join(timeout=5.0)
    me = ("127.0.0.1", gcs.sock.getsockname()[1])
    base = None
    for k in range(100_000):
        if k % 10 == 9:
            ep.datagram(requests[k // 10 % len(requests)], me)
        else:
            ep.datagram(hb, ("127.0.0.2", 1024 + k % 5000))
        if k == 10_000:
            base = _rss_bytes()
    grown = _rss_bytes() - base
    assert grown < 4_000_000, grown                            # RSS over the last 90k datagrams (old: +8 MB/80k)
    assert len(ep.link.peers) <= MAX_PEERS and ep.link.peers_dropped > 4000
    assert ep.inbox.qsize() <= 512
    s = ep.stats()
    assert len(s["message_interval_requests"]) <= 50 and s["commands"] >= 5000 and s["unsupported"] >= 2500
    r = Records(keep=10)
    for k in range(100_000):
        r.note("handler_errors", f"error {k}")
    assert r.get("handler_errors") == 100_000 and r.entries("handler_errors")[0] == "error 99990"


# --- 7. ground truth -----------------------------------------------------------------------------------------
def test_ground_truth_is_streamed_on_request_as_px4_does_with_a_simulator(gcs):
    """MAVSDK's set_rate_ground_truth: SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION."""
    mid = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
    with pytest.raises(AssertionError):
        gcs.expect("HIL_STATE_QUATERNION", timeout_s=0.5)      # not streamed unless asked
    assert gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 100000.0).result == mavlink.MAV_RESULT_ACCEPTED
    gcs.wait_sim(gcs.t_sim + 0.5)
    gcs.inbox.clear()
    gt = gcs.expect("HIL_STATE_QUATERNION")
    gp = gcs.expect("GLOBAL_POSITION_INT")
    assert abs(gt.lat - gp.lat) < 5 and abs(gt.lon - gp.lon) < 5 and abs(gt.alt - gp.alt) < 20
    q = gt.attitude_quaternion
    assert abs(math.sqrt(sum(c * c for c in q)) - 1.0) < 1e-3
    assert list(q) == pytest.approx([float(c) for c in gcs.x[6:10]], abs=0.02)
    # at rest the accelerometer reads 1 g upwards in body axes: |f| = 1000 mG, along the body's up
    assert math.sqrt(gt.xacc ** 2 + gt.yacc ** 2 + gt.zacc ** 2) == pytest.approx(1000.0, abs=30.0)
    assert gt.xacc > 950                        # the tailsitter stands on its tail: the nose (x) is up


def test_telemetry_past_a_fields_range_is_clamped_not_a_crash():
    """A built-in tilt-wing's upset in weather drew 350 A from its pack (bench/missions_campaign.py,
    plan_south, 5 m/s light): SYS_STATUS's current is int16 centiamperes (at most 327.67 A) and the
    pack failed the flight as an internal error.  Values outside a field's range are clamped to
    it; a NaN velocity reads 0."""
    from types import SimpleNamespace

    import numpy as np

    from sitl.autopilot.endpoint import TelemetryServer
    ep = SimpleNamespace(src=SimpleNamespace(guidance=SimpleNamespace(ready=True)), failures={},
                         battery_now=lambda: (12.97, 349.5, 953.2, 90), params={"BAT1_N_CELLS": 4},
                         energy_hJ=lambda: 1.0e5)
    tm = TelemetryServer(ep)
    mav = mavlink.MAVLink(None)
    for msg, field in ((tm.sys_status(), "current_battery"), (tm.battery(), "current_battery")):
        back = mav.decode(bytearray(msg.pack(mav)))
        assert getattr(back, field) == 32767
    ep.battery_now = lambda: (12.97, -400.0, 953.2, 90)
    assert mav.decode(bytearray(tm.sys_status().pack(mav))).current_battery == -32768
    ep.battery_now = lambda: (12.97, 41.25, 953.2, 90)
    assert mav.decode(bytearray(tm.sys_status().pack(mav))).current_battery == 4125     # in range: as before
    ep.x = np.array([0.0, 0.0, -10.0, 400.0, math.nan, -2.5] + [1.0, 0.0, 0.0, 0.0] + [0.0] * 3)
    ep.st = SimpleNamespace(yaw=0.0)
    tm._geo = lambda: (47.0, 8.0, 500.0)
    tm._down = lambda: -10.0
    tm._ms = lambda: 1000
    gp = mav.decode(bytearray(tm.global_position().pack(mav)))
    assert (gp.vx, gp.vy, gp.vz) == (32767, 0, -250)
