"""The built-in autopilot: its guidance flown offline (take-off, transitions, return, landing), and
its MAVLink endpoint against pymavlink as a stand-in ground station, judged by what MAVSDK and PX4
do (MAVSDK's own source: its discovery, command, mission and parameter rules; PX4's custom mode
numbers and byte-wise parameter encoding).

The protocol tests step the vehicle in a thread (no pacing) and talk to the endpoint over
loopback from an ephemeral port; every wait is bounded.
"""
from __future__ import annotations

import math
import os
import socket
import struct
import threading
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sitl.autopilot.endpoint import Endpoint, EndpointConfig, Geo  # noqa: E402
from sitl.autopilot.params import INT32, ParamTable, vehicle_overrides  # noqa: E402
from sitl.autopilot.source import BuiltinAutopilot, heading_of  # noqa: E402
from vehicle_models import load_vehicle  # noqa: E402
from vehicle_models.frames import euler_to_quat  # noqa: E402

HOLD_MODE = (4 << 16) | (3 << 24)       # PX4 AUTO.LOITER as MAVSDK decodes it (px4_custom_mode.hpp)


def _ground_state(v):
    pitch = math.radians(90.0) if v.name == "tailsitter" else 0.0
    return v.initial_state((0.0, 0.0, 0.0), euler_to_quat(0.0, pitch, 0.0), on_ground=True)


# --- guidance, offline ------------------------------------------------------------------------------------
def _fly_offline(kind: str, takeoff_alt: float, t_fw: float, t_rtl: float, t_end: float = 260.0):
    v = load_vehicle(kind)
    x = _ground_state(v)
    params = ParamTable(vehicle_overrides(v, 0))
    params.set("MIS_TAKEOFF_ALT", takeoff_alt)
    ap = BuiltinAutopilot(v, 1000, params, speed_factor=None)
    u = ap.reset(0, x)
    g = ap.guidance
    k, n = 0, ap.period_steps
    trace, done = [], set()
    while k * 1e-3 < t_end:
        v.step(x, u, 1e-3, n, k * 1e-3)
        k += n
        t = k * 1e-3
        st = ap.nav
        for at, what in ((3.0, "arm"), (3.5, "takeoff"), (t_fw, "fw"), (t_rtl, "rtl")):
            if t >= at and what not in done:
                done.add(what)
                r = {"arm": g.arm, "takeoff": g.takeoff, "fw": lambda s: g.transition(s, "FW"), "rtl": g.rtl}[what](st)
                assert r is None, (what, r)
        u = ap.update(k * 1000, x)
        assert np.isfinite(x).all()
        trace.append((t, float(x[0]), float(x[1]), float(-x[2]), g.vtol, g.armed, g.landed))
        if "rtl" in done and not g.armed:
            break
    return ap, trace


@pytest.mark.parametrize("kind", ["tailsitter", "tiltwing"])
def test_take_off_transition_return_and_land_offline(kind):
    ap, tr = _fly_offline(kind, 20.0, 30.0, 55.0)
    g = ap.guidance
    assert not g.armed and g.landed == "ON_GROUND", g.events[-3:]
    t_end, n_end, e_end = tr[-1][0], tr[-1][1], tr[-1][2]
    assert math.hypot(n_end, e_end) < 1.5                       # back over home
    assert t_end - 55.0 < 120.0                                 # PX4's test: disarmed within 120 s of RTL
    fw = next(t for t, *_, vtol, a, l in tr if vtol == "FW")
    assert fw - 30.0 <= 5.0                                     # fixed-wing within 5 s
    # the take-off hold: at 20 m +- 1 over its point before the transition
    hold = [r for r in tr if 25.0 <= r[0] <= 29.9]
    assert all(abs(r[3] - (20.0 + g.h_rest)) < 1.0 and math.hypot(r[1], r[2]) < 1.0 for r in hold)
    # transitions: at most 5 m below the height they started at (PX4's criterion)
    for state in ("TRANSITION_TO_FW", "TRANSITION_TO_MC"):
        rows = [r for r in tr if r[4] == state]
        assert rows, state
        t0, t1 = rows[0][0], rows[-1][0] + 5.0
        h0 = rows[0][3]
        assert min(r[3] for r in tr if t0 <= r[0] <= t1) > h0 - 5.0, state


def test_heading_is_the_yaw_level_and_the_belly_direction_in_a_tailsitter_hover():
    # (at a hover pitch a roll about the vertical body x axis is a turn of the belly: not tested)
    for roll, pitch, yaw in ((0, 0, 30), (35, 5, -60), (0, 90, 30), (0, 88, 150), (0, 70, -100), (20, 30, 179)):
        q = euler_to_quat(*(math.radians(a) for a in (roll, pitch, yaw)))
        assert math.degrees(heading_of(q)) == pytest.approx(yaw, abs=0.6), (roll, pitch, yaw)


def test_geodesy_round_trip_and_scale():
    g = Geo(47.397742, 8.545594, 488.0)
    lat, lon, alt = g.to_geo(1000.0, -500.0, -20.0)
    n, e = g.to_ned(lat, lon)
    assert (n, e, alt) == pytest.approx((1000.0, -500.0, 508.0), abs=1e-6)
    assert (lat - 47.397742) * 111_200 == pytest.approx(1000.0, rel=3e-3)   # ~111.2 km per degree here


def test_parameters_refuse_unknown_out_of_range_and_non_finite():
    p = ParamTable()
    assert p.set("NO_SUCH", 1.0).startswith("no parameter")
    assert "outside" in p.set("NAV_ACC_RAD", 1e6)
    assert "finite" in p.set("MIS_TAKEOFF_ALT", math.nan)
    assert p.set("SYS_FAILURE_EN", 0.6) is None and p["SYS_FAILURE_EN"] == 1.0     # an INT32 is rounded
    assert p.names == sorted(p.names) and len(set(p.names)) == len(p)


# --- the endpoint against a pymavlink ground station ------------------------------------------------------
def endpoint_config(**kw) -> EndpointConfig:
    """An EndpointConfig of the fields this endpoint has (loopback, ephemeral ports: no fixed GCS
    port unless asked); a field an older endpoint lacks is left out, so that the defect tests run
    against it too (each was checked to fail there)."""
    return EndpointConfig(**{k: v for k, v in kw.items() if k in EndpointConfig.__dataclass_fields__})


class Gcs:
    """A pymavlink ground station on an ephemeral loopback port, with the autopilot stepping in a
    thread; ``expect`` waits (bounded) for a message."""

    def __init__(self, kind: str = "tailsitter", ready_after_s: float = 0.5, key: bytes | None = None,
                 gcs_key: bytes | None = None, **cfg):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)   # 10x real time: ~1,500 datagrams/s
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.v = load_vehicle(kind)
        self.x = _ground_state(self.v)
        self.params = ParamTable(vehicle_overrides(self.v, 0))
        self.ep = Endpoint(endpoint_config(**dict(dict(api_port=self.sock.getsockname()[1], gcs_port=None,
                                                       gcs_local_port=None, signing_key=key), **cfg)),
                           self.params)
        self.ap = BuiltinAutopilot(self.v, 1000, self.params, endpoint=self.ep, speed_factor=None,
                                   ready_after_s=ready_after_s)
        self.mav = mavlink.MAVLink(None, 245, 190)
        self.mav.robust_parsing = True
        self.raw_in: list[bytes] = []
        if gcs_key is not None:
            self.mav.signing.secret_key = gcs_key
            self.mav.signing.link_id = 1
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            self.mav.signing.sign_outgoing = True
        self.u = self.ap.reset(0, self.x)
        self.addr = ("127.0.0.1", self.ep.link.port)
        self._stop = threading.Event()
        self.t_sim = 0.0
        self.thread = threading.Thread(target=self._sim, daemon=True)
        self.thread.start()
        self.inbox: list = []

    def _sim(self):
        k = 0
        while not self._stop.is_set():
            self.v.step(self.x, self.u, 1e-3, 4, k * 1e-3)
            k += 4
            self.t_sim = k * 1e-3
            self.u = self.ap.update(k * 1000, self.x)
            time.sleep(0.0002)          # ~10x real time: the endpoint's acks stay within MAVSDK's 0.5 s

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)

    def raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.addr)

    def expect(self, mtype: str | tuple[str, ...], cond=lambda m: True, timeout_s: float = 5.0):
        """The first message of type ``mtype`` (or one of them) for which ``cond`` holds: from the
        inbox, else as they arrive (each new one looked at once: at 10x real time the telemetry is
        ~1,500 datagrams/s, which a rescan of the inbox per datagram would fall behind and let the
        socket drop); the others are kept in the inbox (its last 3,000)."""
        types = mtype if isinstance(mtype, tuple) else (mtype,)
        for i, m in enumerate(self.inbox):
            if m.get_type() in types and cond(m):
                del self.inbox[i]
                return m
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            try:
                data, _ = self.sock.recvfrom(65535)
            except socket.timeout:
                continue
            self.raw_in.append(data[:3])
            try:
                msgs = [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
            except mavlink.MAVError:
                continue
            for k, m in enumerate(msgs):
                if m.get_type() in types and cond(m):
                    self.inbox.extend(msgs[k + 1:])
                    return m
                self.inbox.append(m)
            if len(self.inbox) > 3000:          # the telemetry of the last ~2 s is enough to look back on
                del self.inbox[:-3000]
        raise AssertionError(f"no {mtype} within {timeout_s} s (t_sim {self.t_sim:.2f} s; got {[m.get_type() for m in self.inbox][-12:]}, {len(self.raw_in)} datagrams)")

    def command(self, cmd: int, *p, timeout_s: float = 5.0):
        """COMMAND_LONG, sent again (confirmation 1, 2, ...) while no ack comes within 1 s, as
        MAVSDK's command sender does: on a loaded machine a datagram can be lost on loopback."""
        p = tuple(p) + (0.0,) * (7 - len(p))
        for confirmation in range(round(timeout_s)):
            self.send(mavlink.MAVLink_command_long_message(1, 1, cmd, confirmation, *p))
            try:
                return self.expect("COMMAND_ACK", lambda m: m.command == cmd, 1.0)
            except AssertionError:
                continue
        raise AssertionError(f"no COMMAND_ACK within {timeout_s} s (t_sim {self.t_sim:.2f} s)")

    def command_int(self, cmd: int, frame: int, p1: float, p2: float, p3: float, p4: float, x: int, y: int,
                    z: float, timeout_s: float = 5.0):
        """COMMAND_INT, sent again while no ack comes within 1 s (as ``command``)."""
        for _ in range(round(timeout_s)):
            self.send(mavlink.MAVLink_command_int_message(1, 1, frame, cmd, 0, 0, p1, p2, p3, p4, x, y, z))
            try:
                return self.expect("COMMAND_ACK", lambda m: m.command == cmd, 1.0)
            except AssertionError:
                continue
        raise AssertionError(f"no COMMAND_ACK within {timeout_s} s (t_sim {self.t_sim:.2f} s)")

    def wait_sim(self, t_s: float, timeout_s: float = 30.0) -> None:
        t_end = time.monotonic() + timeout_s
        while self.t_sim < t_s:
            assert time.monotonic() < t_end, "the simulation is not advancing"
            time.sleep(0.01)

    def close(self):
        self._stop.set()
        self.thread.join(timeout=5.0)
        self.ap.close()
        self.sock.close()


@pytest.fixture
def gcs():
    g = Gcs()
    yield g
    g.close()


def test_heartbeat_is_px4s_from_component_1_with_a_vtol_type_and_px4_modes(gcs):
    hb = gcs.expect("HEARTBEAT")
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)      # MAVSDK: an autopilot is component 1
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.type in (19, 20, 21, 22, 23, 24, 25)                     # MAV_TYPE_VTOL_*
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.custom_mode == HOLD_MODE


def test_health_bits_and_vtol_state_as_mavsdk_reads_them(gcs):
    ss = gcs.expect("SYS_STATUS", lambda m: m.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK)
    need = 1 | 2 | 4 | 32                           # gyro, accel, mag, GPS: MAVSDK's health_all_ok
    assert ss.onboard_control_sensors_present & need == need
    assert ss.onboard_control_sensors_health & need == need
    ext = gcs.expect("EXTENDED_SYS_STATE")
    assert (ext.vtol_state, ext.landed_state) == (3, 1)              # MC, on the ground
    att = gcs.expect("ATTITUDE_QUATERNION")
    assert att.time_boot_ms <= gcs.t_sim * 1000 + 1 and att.time_boot_ms > 0      # the simulated clock
    home = gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    assert home.result == mavlink.MAV_RESULT_ACCEPTED
    hp = gcs.expect("HOME_POSITION")
    assert (hp.latitude, hp.longitude) == (473977420, 85455940)
    av = gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert av.result == 0
    assert gcs.expect("AUTOPILOT_VERSION").capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT


def test_arming_is_refused_until_ready_then_accepted_and_a_transition_on_the_ground_is_denied():
    g = Gcs(ready_after_s=3.0)
    try:
        ack = g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
        assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        assert "Arming denied" in g.expect("STATUSTEXT", lambda m: "Arming" in m.text).text
        ss = g.expect("SYS_STATUS")
        assert not ss.onboard_control_sensors_health & (mavlink.MAV_SYS_STATUS_PREARM_CHECK | 32)
        g.wait_sim(3.2)
        assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == mavlink.MAV_RESULT_ACCEPTED
        assert g.expect("HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        ack = g.command(mavlink.MAV_CMD_DO_VTOL_TRANSITION, 4.0)
        assert ack.result == mavlink.MAV_RESULT_DENIED
        assert "landed" in g.expect("STATUSTEXT", lambda m: "Transition" in m.text).text
        assert g.command(31999).result == mavlink.MAV_RESULT_UNSUPPORTED
    finally:
        g.close()


def _item(seq, command=16, frame=3, lat=473977420, lon=85455940, z=30.0, p1=0.0):
    return mavlink.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, p1, 0.0, 0.0, 0.0, lat, lon, z, 0)


def _download(g) -> list:
    g.send(mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    n = g.expect("MISSION_COUNT").count
    out = []
    for s in range(n):
        g.send(mavlink.MAVLink_mission_request_int_message(1, 1, s, 0))
        out.append(g.expect("MISSION_ITEM_INT", lambda m, s=s: m.seq == s))
    g.send(mavlink.MAVLink_mission_ack_message(1, 1, 0, 0))
    return out


def test_mission_upload_with_out_of_order_and_repeated_items_round_trips(gcs):
    sent = [_item(0, 84, z=20.0), _item(1, lat=473987420), _item(2, 3000, frame=2, lat=0, lon=0, z=0.0, p1=3.0)]
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 3, 0))
    assert gcs.expect("MISSION_REQUEST_INT").seq == 0
    gcs.send(sent[0])
    assert gcs.expect("MISSION_REQUEST_INT").seq == 1
    gcs.send(sent[2])                                    # out of order: asked again for 1
    assert gcs.expect("MISSION_REQUEST_INT").seq == 1
    gcs.send(sent[0])                                    # a repeat: asked again for 1
    assert gcs.expect("MISSION_REQUEST_INT").seq == 1
    gcs.send(sent[1])
    assert gcs.expect("MISSION_REQUEST_INT").seq == 2
    gcs.send(sent[2])
    assert gcs.expect("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    got = _download(gcs)
    assert [(m.seq, m.command, m.frame, m.x, m.y, m.z, m.param1) for m in got] == \
        [(m.seq, m.command, m.frame, m.x, m.y, m.z, m.param1) for m in sent]
    gcs.send(mavlink.MAVLink_mission_set_current_message(1, 1, 1))
    assert gcs.expect("MISSION_CURRENT", lambda m: m.seq == 1)
    gcs.send(mavlink.MAVLink_mission_clear_all_message(1, 1, 0))
    assert gcs.expect("MISSION_ACK").type == mavlink.MAV_MISSION_ACCEPTED
    assert _download(gcs) == []


def test_an_item_it_cannot_fly_rejects_the_upload_named_and_keeps_the_old_mission(gcs):
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 1, 0))
    gcs.expect("MISSION_REQUEST_INT")
    gcs.send(_item(0))
    assert gcs.expect("MISSION_ACK").type == 0
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 2, 0))
    gcs.expect("MISSION_REQUEST_INT")
    gcs.send(_item(0))
    gcs.expect("MISSION_REQUEST_INT")
    gcs.send(_item(1, command=80))                      # MAV_CMD_NAV_ROI: not a built-in item
    assert gcs.expect("MISSION_ACK").type == mavlink.MAV_MISSION_UNSUPPORTED
    txt = gcs.expect("STATUSTEXT", lambda m: "mission item" in m.text).text
    assert "mission item 1" in txt and "80" in txt
    assert len(_download(gcs)) == 1


def test_an_upload_that_stops_midway_times_out_and_keeps_the_old_mission(gcs):
    gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 3, 0))
    gcs.expect("MISSION_REQUEST_INT")
    gcs.send(_item(0))
    assert gcs.expect("MISSION_REQUEST_INT").seq == 1
    ack = gcs.expect("MISSION_ACK", timeout_s=10.0)         # nothing more sent: re-requests, then given up
    assert ack.type == mavlink.MAV_MISSION_OPERATION_CANCELLED
    assert "timed out at item 1" in gcs.expect("STATUSTEXT", lambda m: "timed out" in m.text).text
    assert _download(gcs) == []


def test_parameter_list_is_complete_and_ints_are_bytewise_as_px4(gcs):
    gcs.send(mavlink.MAVLink_param_request_list_message(1, 1))
    seen = {}
    while len(seen) < len(gcs.params):
        m = gcs.expect("PARAM_VALUE")
        seen[m.param_index] = m
        assert m.param_count == len(gcs.params)
    assert sorted(seen) == list(range(len(gcs.params)))
    fe = next(m for m in seen.values() if m.param_id == "SYS_FAILURE_EN")
    assert fe.param_type == INT32
    assert struct.unpack("<i", struct.pack("<f", fe.param_value))[0] == 1
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 15.5, 9))
    assert gcs.expect("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT").param_value == 15.5
    assert gcs.params["MIS_TAKEOFF_ALT"] == 15.5
    # out of the documented range: set and echoed, as PX4 does (MAVSDK waits for the value it set),
    # with a warning; not a number: PARAM_ERROR at once (no retries)
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"NAV_ACC_RAD", 1000.0, 9))
    echo = gcs.expect("PARAM_VALUE", lambda m: m.param_id == "NAV_ACC_RAD")
    assert echo.param_value == gcs.params["NAV_ACC_RAD"] == 1000.0
    assert "outside" in gcs.expect("STATUSTEXT", lambda m: "NAV_ACC_RAD" in m.text).text
    gcs.send(mavlink.MAVLink_param_set_message(1, 1, b"NAV_ACC_RAD", math.nan, 9))
    err = gcs.expect("PARAM_ERROR", lambda m: m.param_id == "NAV_ACC_RAD")
    assert err.error == mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE and gcs.params["NAV_ACC_RAD"] == 1000.0
    gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
    assert gcs.expect("PARAM_ERROR").error == mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST


def test_garbage_and_a_truncated_packet_are_counted_and_ignored(gcs):
    gcs.raw(b"\xfd\x09\x00\x00\x00garbage")
    gcs.raw(os.urandom(300))
    good = mavlink.MAVLink_param_request_read_message(1, 1, b"RTL_RETURN_ALT", -1).pack(gcs.mav)
    gcs.raw(good[:-3])
    gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"RTL_RETURN_ALT", -1))
    assert gcs.expect("PARAM_VALUE", lambda m: m.param_id == "RTL_RETURN_ALT")
    assert gcs.expect("HEARTBEAT")
    assert gcs.ep.link.bad >= 1


def test_failure_injection_follows_sys_failure_en(gcs):
    assert math.isfinite(gcs.expect("VFR_HUD").airspeed)
    gcs.params.set("SYS_FAILURE_EN", 0)
    ack = gcs.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SENSOR_AIRSPEED, mavlink.FAILURE_TYPE_WRONG)
    assert ack.result == mavlink.MAV_RESULT_DENIED                 # PX4's mavlink_receiver with SYS_FAILURE_EN 0
    gcs.params.set("SYS_FAILURE_EN", 1)
    ack = gcs.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SENSOR_AIRSPEED, mavlink.FAILURE_TYPE_WRONG)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.expect("VFR_HUD", lambda m: math.isnan(m.airspeed))         # PX4: an invalid airspeed is NaN
    gcs.inbox.clear()
    assert gcs.expect("HEARTBEAT")
    assert all(math.isnan(gcs.expect("VFR_HUD").airspeed) for _ in range(3))


def _figure_script():
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "missions" / "vtol_figure_eight.py"
    spec = importlib.util.spec_from_file_location("vtol_figure_eight", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("major,orient_deg", [(150.0, 0.0), (-150.0, 30.0), (750.0, 0.0)])
def test_figure_eight_path_is_px4s_figure_flown_in_its_tests_order(major, orient_deg):
    """The path lies on the figure of PX4's test (its distance function) and passes its points of
    interest in the order that test requires, both directions."""
    from sitl.autopilot.guidance import figure_eight_path
    f8 = _figure_script()
    minor = abs(major) / 3.0
    orient = math.radians(orient_deg)
    pts = figure_eight_path(f8.CENTRE_NORTH_M, 0.0, major, minor, orient)
    assert max(f8.distance_to_figure_m(n, e, major, minor, orient) for n, e in pts) < 1e-6
    assert max(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(pts, pts[1:] + pts[:1])) < 2.5
    poi, order = f8.points_of_interest(major, minor, orient)
    seen = []
    for n, e in pts + pts[:1]:
        k = next((i for i, p in enumerate(poi) if abs(n - p[0]) < 3.0 and abs(e - p[1]) < 3.0), None)
        if k is not None and (not seen or seen[-1] != k):
            seen.append(k)
    assert seen == order


def test_the_figure_scripts_check_does_not_step_over_a_box_between_samples():
    f8 = _figure_script()
    pts = f8._between((0.0, 0.0), (15.0, 0.0))
    assert pts[-1] == (15.0, 0.0) and all(b[0] - a[0] <= 2.0 + 1e-9 for a, b in zip([(0.0, 0.0)] + pts, pts))
    assert f8._between(None, (3.0, 4.0)) == [(3.0, 4.0)]


def test_signed_link_answers_signed_packets_only():
    key = bytes(range(32))
    g = Gcs(key=key, gcs_key=key)
    try:
        g.send(mavlink.MAVLink_param_request_read_message(1, 1, b"RTL_RETURN_ALT", -1))
        assert g.expect("PARAM_VALUE", lambda m: m.param_id == "RTL_RETURN_ALT")
        assert all(h[0] == 0xFD and h[2] & mavlink.MAVLINK_IFLAG_SIGNED for h in g.raw_in)   # every reply signed
    finally:
        g.close()
    g = Gcs(key=key)                                    # a ground station without the key
    try:
        g.send(mavlink.MAVLink_param_request_read_message(1, 1, b"RTL_RETURN_ALT", -1))
        with pytest.raises(AssertionError):
            g.expect("PARAM_VALUE", timeout_s=1.5)
        assert g.ep.link.received == 0
    finally:
        g.close()


def _offline(kind: str = "tailsitter"):
    v = load_vehicle(kind)
    x = _ground_state(v)
    params = ParamTable(vehicle_overrides(v, 0))
    ap = BuiltinAutopilot(v, 1000, params, speed_factor=None)
    u = ap.reset(0, x)
    state = {"k": 0, "u": u}

    def run_until(cond, t_max):
        while state["k"] * 1e-3 < t_max:
            v.step(x, state["u"], 1e-3, ap.period_steps, state["k"] * 1e-3)
            state["k"] += ap.period_steps
            state["u"] = ap.update(state["k"] * 1000, x)
            if cond():
                return state["k"] * 1e-3
        raise AssertionError(f"not within {t_max} s: {ap.guidance.events[-3:]}")
    return ap, x, run_until


def test_reposition_in_hover_goes_there_and_holds():
    ap, x, run_until = _offline()
    g = ap.guidance
    run_until(lambda: g.ready, 5.0)
    assert g.arm(ap.nav) is None and g.takeoff(ap.nav, 10.0) is None
    run_until(lambda: g.mode == "HOLD" and g.landed == "IN_AIR", 40.0)
    assert g.reposition(ap.nav, 30.0, -20.0, g.h_rest + 15.0, None) is None
    run_until(lambda: math.hypot(x[0] - 30.0, x[1] + 20.0) < 1.0 and abs(-x[2] - g.h_rest - 15.0) < 0.5, 90.0)
    assert g.vtol == "MC" and g.mode == "HOLD"


def test_a_mission_with_a_timed_loiter_and_a_vtol_landing_ends_landed_on_its_point():
    from sitl.autopilot.mission import Item, MissionRunner
    ap, x, run_until = _offline()
    g = ap.guidance
    geo = Geo(47.397742, 8.545594, 0.0)

    def at(n, e):
        lat, lon, _ = geo.to_geo(n, e, 0.0)
        return round(lat * 1e7), round(lon * 1e7)
    items = [Item(0, 3, 84, 1, 1, 0, 0, 0, 0, *at(0, 0), 20.0),                 # VTOL take-off, then fixed-wing
             Item(1, 3, 16, 0, 1, 0, 0, 0, 0, *at(300, 0), 30.0),
             Item(2, 3, 19, 0, 1, 20.0, 0, 80.0, 0, *at(300, 300), 30.0),       # loiter 20 s, 80 m
             Item(3, 3, 85, 0, 1, 0, 0, 0, 0, *at(-50, 100), 0.0)]              # VTOL landing there
    g.mission = MissionRunner(items, geo.to_ned, 0.0)
    run_until(lambda: g.ready, 5.0)
    assert g.arm(ap.nav) is None and g.start_mission(ap.nav) is None
    t_loiter = run_until(lambda: g.mission.current == 2 and g.vtol == "FW", 200.0)
    t_left = run_until(lambda: g.mission.current == 3, 400.0)
    assert t_left - t_loiter >= 20.0                    # at least the loiter's time
    run_until(lambda: not g.armed, 600.0)
    assert g.mission.finished and g.mission.reached == [0, 1, 2, 3]
    assert math.hypot(x[0] + 50.0, x[1] - 100.0) < 2.0 and g.landed == "ON_GROUND"


def test_a_motor_failure_from_the_ground_station_reaches_the_fault_schedule(gcs):
    from sitl.disturbances.faults import FaultSchedule
    sched = FaultSchedule((), gcs.v)
    gcs.ap.fault_schedule = sched
    ack = gcs.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_OFF, 2)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    u = sched.apply(1.0, np.ones(len(gcs.v.actuators)))
    names = [a.name for a in gcs.v.actuators]
    assert u[names.index("motor_right")] == 0.0 and u[names.index("motor_left")] == 1.0    # the 2nd motor
    assert sched.applied == [{"t_s": 1.0, "fault": "motor motor_right off"}]
    ack = gcs.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_TYPE_GARBAGE, 1)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
