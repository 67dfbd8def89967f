"""QGroundControl's PX4 plugin against the built-in autopilot: a pymavlink client sending what QGC
sends at connect (``InitialConnectStateMachine``: AUTOPILOT_VERSION and PROTOCOL_VERSION by
REQUEST_MESSAGE, component information, standard modes, the parameters, the mission, fence and
rally lists) and for each button (``PX4FirmwarePlugin``, ``Vehicle``, ``MissionManager``): the
answers the table in docs/autopilot.md lists.  Then it flies a mission as a QGC user does: upload,
Start Mission (SET_MODE Mission, then arm), Pause (DO_REPOSITION with NaNs), resume (SET_MODE
Mission), Change Altitude, Return (SET_MODE), landed and disarmed at home.
"""
from __future__ import annotations

import math
import os

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from sitl.autopilot.endpoint import Geo  # noqa: E402
from test_autopilot import HOLD_MODE, Gcs  # noqa: E402

NAN = math.nan
HOME_AMSL = 488.0
GEO = Geo(47.397742, 8.545594, HOME_AMSL)
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
MISSION_MODE, RTL_MODE = (4 << 16) | (4 << 24), (4 << 16) | (5 << 24)
MSG_COMPONENT_INFORMATION, MSG_COMPONENT_METADATA, MSG_AVAILABLE_MODES = 395, 397, 435


class Qgc(Gcs):
    """The ground station as QGC: system 255, component 190 (MAV_COMP_ID_MISSIONPLANNER)."""

    def __init__(self):
        super().__init__()
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.mav.robust_parsing = True

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def request_message(self, mid: int):
        return self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, float(mid))

    def set_mode(self, custom: int) -> None:
        """Vehicle::setFlightMode: SET_MODE with the PX4 custom mode; PX4 acks it as DO_SET_MODE."""
        for _ in range(5):
            self.send(mavlink.MAVLink_set_mode_message(1, CUSTOM, custom))
            try:
                self.expect("HEARTBEAT", lambda m: m.custom_mode == custom, timeout_s=1.5)
                return
            except AssertionError:
                continue
        raise AssertionError(f"mode {custom:#x} not reached: {self.ap.guidance.events[-3:]}")

    def download(self, mission_type: int) -> int:
        """MissionManager::loadFromVehicle: the count, each item, then MISSION_ACK."""
        self.send(mavlink.MAVLink_mission_request_list_message(1, 1, mission_type))
        n = self.expect("MISSION_COUNT", lambda m: m.mission_type == mission_type).count
        for seq in range(n):
            self.send(mavlink.MAVLink_mission_request_int_message(1, 1, seq, mission_type))
            assert self.expect("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s).seq == seq
        self.send(mavlink.MAVLink_mission_ack_message(1, 1, mavlink.MAV_MISSION_ACCEPTED, mission_type))
        return n

    def upload(self, items: list) -> int:
        """MissionManager::writeMissionItems: MISSION_COUNT, each MISSION_REQUEST_INT answered."""
        self.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
        while True:
            m = self.expect(("MISSION_REQUEST_INT", "MISSION_ACK"))
            if m.get_type() == "MISSION_ACK":
                return m.type
            self.send(items[m.seq])

    def until(self, cond, t_sim_s: float) -> None:
        t_end = self.t_sim + t_sim_s
        while not cond():
            assert self.t_sim < t_end, f"not within {t_sim_s} s: {self.ap.guidance.events[-4:]}"
            self.inbox.clear()
            self.wait_sim(self.t_sim + 0.2)


@pytest.fixture
def qgc():
    q = Qgc()
    yield q
    q.close()


def _wp(seq: int, command: int, n: float, e: float, alt: float, frame: int = 3):
    lat, lon, _ = GEO.to_geo(n, e, 0.0)
    return mavlink.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, 0.0, 0.0, 0.0, NAN,
                                                    round(lat * 1e7), round(lon * 1e7), alt, 0)


def test_qgc_connect_sequence_is_answered_as_px4_answers_it(qgc):
    qgc.heartbeat()
    assert qgc.expect("HEARTBEAT").autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert qgc.request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == mavlink.MAV_RESULT_ACCEPTED
    av = qgc.expect("AUTOPILOT_VERSION")
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and (av.flight_sw_version >> 24) == 1
    assert qgc.request_message(300).result == mavlink.MAV_RESULT_ACCEPTED        # PROTOCOL_VERSION
    assert qgc.expect("PROTOCOL_VERSION").max_version == 200
    for mid in (MSG_COMPONENT_METADATA, MSG_COMPONENT_INFORMATION, MSG_AVAILABLE_MODES):
        assert qgc.request_message(mid).result == mavlink.MAV_RESULT_UNSUPPORTED   # QGC falls back, at once
    qgc.send(mavlink.MAVLink_param_request_list_message(1, mavlink.MAV_COMP_ID_ALL))
    seen = set()
    while len(seen) < len(qgc.params):
        seen.add(qgc.expect("PARAM_VALUE").param_index)
    qgc.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", 3))              # a missing one, by index
    assert qgc.expect("PARAM_VALUE").param_index == 3
    for mission_type in (0, 1, 2):                                                   # mission, fence, rally
        assert qgc.download(mission_type) == 0
    assert qgc.request_message(mavlink.MAVLINK_MSG_ID_HOME_POSITION).result == mavlink.MAV_RESULT_ACCEPTED
    assert qgc.expect("HOME_POSITION").latitude == 473977420


@pytest.mark.parametrize("cmd, params, result", [
    (mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, (1.0,), mavlink.MAV_RESULT_UNSUPPORTED),       # Reboot
    (mavlink.MAV_CMD_DO_SET_ROI_LOCATION, (0, 0, 0, 0, 47.4, 8.5, 500.0), mavlink.MAV_RESULT_UNSUPPORTED),
    (mavlink.MAV_CMD_AIRFRAME_CONFIGURATION, (-1.0, 0.0), mavlink.MAV_RESULT_UNSUPPORTED),     # landing gear
    (mavlink.MAV_CMD_DO_GO_AROUND, (30.0,), mavlink.MAV_RESULT_UNSUPPORTED),                   # abort landing
    (mavlink.MAV_CMD_DO_VTOL_TRANSITION, (4.0, 0.0), mavlink.MAV_RESULT_DENIED),               # on the ground
    (mavlink.MAV_CMD_DO_CHANGE_SPEED, (1.0, 4.0, -1.0), mavlink.MAV_RESULT_ACCEPTED),          # ground speed
    (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 21196.0), mavlink.MAV_RESULT_ACCEPTED),       # emergency stop (disarmed)
])
def test_qgc_buttons_on_the_ground_get_px4s_answers(qgc, cmd, params, result):
    assert qgc.command(cmd, *params).result == result


def test_qgc_flies_a_mission_with_mode_changes_by_set_mode_pause_and_resume(qgc):
    qgc.heartbeat()
    items = [_wp(0, mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 10.0), _wp(1, mavlink.MAV_CMD_NAV_WAYPOINT, 50.0, 0.0, 10.0),
             _wp(2, mavlink.MAV_CMD_NAV_WAYPOINT, 50.0, 40.0, 10.0), _wp(3, mavlink.MAV_CMD_NAV_WAYPOINT, 0.0, 40.0, 10.0)]
    assert qgc.upload(items) == mavlink.MAV_MISSION_ACCEPTED
    assert qgc.download(0) == 4
    qgc.wait_sim(0.6)
    g = qgc.ap.guidance
    # Start Mission (PX4FirmwarePlugin::startMission): the mode first, then arming
    qgc.set_mode(MISSION_MODE)
    assert qgc.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == mavlink.MAV_RESULT_ACCEPTED
    qgc.until(lambda: g.mission is not None and g.mission.current == 2 and qgc.x[0] < 45.0, 120.0)
    # Pause: hold where it is, on the leg to the third waypoint
    ack = qgc.command(mavlink.MAV_CMD_DO_REPOSITION, -1.0, mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0,
                      NAN, NAN, NAN, NAN)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert qgc.expect("HEARTBEAT", lambda m: m.custom_mode == HOLD_MODE)
    qgc.wait_sim(qgc.t_sim + 15.0)
    e_paused = float(qgc.x[1])
    qgc.wait_sim(qgc.t_sim + 5.0)
    assert abs(qgc.x[1] - e_paused) < 1.0 and e_paused < 38.0 and g.mission.current == 2    # held, short of it
    # Change Altitude (guidedModeChangeAltitude): NaN position, the new altitude AMSL
    ack = qgc.command(mavlink.MAV_CMD_DO_REPOSITION, -1.0, 1.0, 0.0, NAN, NAN, NAN, HOME_AMSL + 15.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    qgc.until(lambda: abs(-qgc.x[2] - g.h_rest - 15.0) < 0.5, 40.0)
    # resume: SET_MODE Mission again; it goes on with item 2, then 3
    qgc.set_mode(MISSION_MODE)
    qgc.until(lambda: g.mission.finished, 120.0)
    assert g.mission.reached == [0, 1, 2, 3]
    # Return: SET_MODE AUTO.RTL; lands at home and disarms
    qgc.set_mode(RTL_MODE)
    qgc.until(lambda: not g.armed, 200.0)
    assert math.hypot(qgc.x[0], qgc.x[1]) < 2.0 and g.landed == "ON_GROUND"


def test_qgc_takeoff_button_takes_off_once_it_arms_as_px4_does(qgc):
    """guidedModeTakeoff: NAV_TAKEOFF while disarmed, then arming when it is accepted."""
    qgc.wait_sim(0.6)
    ack = qgc.command(mavlink.MAV_CMD_NAV_TAKEOFF, -1.0, 0, 0, NAN, NAN, NAN, HOME_AMSL + 6.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert qgc.expect("HEARTBEAT", lambda m: m.custom_mode == (4 << 16) | (2 << 24))     # AUTO.TAKEOFF
    assert qgc.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0).result == mavlink.MAV_RESULT_ACCEPTED
    g = qgc.ap.guidance
    qgc.until(lambda: g.mode == "HOLD" and g.landed == "IN_AIR", 40.0)
    assert abs(-qgc.x[2] - g.h_rest - 6.0) < 1.0
