"""The built-in autopilot's MAVLink endpoint: what PX4 SITL is to a ground station, so that MAVSDK and
QGroundControl fly it unchanged (MAVLink 2, pymavlink's ``common`` dialect; optional signing).

Links as PX4 SITL's (``px4-rc.mavlink``): one UDP socket on 127.0.0.1 (ephemeral port) sending to
UDP 14540+N (the API/MAVSDK link) and 14550 (the GCS link) plus any ``--mavlink udp://HOST:PORT``;
whoever sends to it is answered too.  System id 1+N, component 1 (MAVSDK's discovery needs
component 1; its checks are listed in ``docs/autopilot.md``).

One concern per class, as MAVSDK's server plugins:

* :class:`TelemetryServer`: HEARTBEAT (autopilot PX4, the VTOL's MAV_TYPE, PX4's custom modes),
  SYS_STATUS (sensor health, pre-arm bit), ATTITUDE(_QUATERNION), GLOBAL_POSITION_INT,
  LOCAL_POSITION_NED, VFR_HUD, ALTITUDE, GPS_RAW_INT, EXTENDED_SYS_STATE, HOME_POSITION,
  BATTERY_STATUS, MISSION_CURRENT, STATUSTEXT, on simulated time; SET_MESSAGE_INTERVAL and
  REQUEST_MESSAGE (AUTOPILOT_VERSION, HOME_POSITION, ...);
* :class:`CommandServer`: COMMAND_LONG / COMMAND_INT: arm/disarm, take-off, land, DO_SET_MODE,
  DO_VTOL_TRANSITION, DO_REPOSITION, DO_CHANGE_SPEED, INJECT_FAILURE; unknown commands are acked
  UNSUPPORTED, refused ones DENIED / TEMPORARILY_REJECTED with a STATUSTEXT saying why;
* :class:`MissionServer`: upload (MISSION_REQUEST_INT driven, per-item timeout, an item it cannot fly
  rejects the upload, named), download, clear, set current; MISSION_ITEM_REACHED;
* :class:`ParamServer`: PARAM_REQUEST_LIST / _READ / PARAM_SET (PX4's byte-wise encoding of ints).

Threads: a receiver thread parses and answers the parameter and mission protocols at once; commands
that change the flight are queued and applied by the simulation thread at its next guidance step
(every 40 ms of simulated time), which also sends the telemetry: what a ground station sees is in
step with the simulation at any speed factor.  SI units and NED stop here: degE7, mm, cm/s, cdeg
and PX4's mode numbers are this module's.
"""
from __future__ import annotations

import math
import os
import queue
import socket
import struct
import threading
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from vehicle_models.frames import quat_to_euler  # noqa: E402

from ..sensors import flat_earth_geodetic  # noqa: E402
from .guidance import FW, MC, TO_FW, TO_MC, NavState  # noqa: E402
from .mission import Item, MissionRunner, check_item  # noqa: E402
from .params import INT32, ParamTable  # noqa: E402

API_BASE_PORT = 14540
MAV_CMD_DO_FIGURE_EIGHT = 35    # MAVLink development.xml (PX4 takes it): not in pymavlink's common
GCS_PORT = 14550
COMP_ID = 1

# PX4's custom mode (main << 16 | sub << 24), as MAVSDK decodes it (core/px4_custom_mode.hpp)
PX4_MAIN_AUTO = 4
PX4_SUB = {"READY": 1, "TAKEOFF": 2, "HOLD": 3, "MISSION": 4, "RTL": 5, "LAND": 6}
MODE_OF_SUB = {v: k for k, v in PX4_SUB.items()}
VTOL_STATE = {TO_FW: 1, TO_MC: 2, MC: 3, FW: 4}
LANDED_STATE = {"ON_GROUND": 1, "IN_AIR": 2, "TAKEOFF": 3, "LANDING": 4}

SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_GPS
           | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)

class Geo:
    """NED about home <-> geodetic, on the PX4 bridge's tangent plane
    (:func:`sitl.sensors.flat_earth_geodetic`, its GPS); the inverse from that function's own
    (linear) scale factors."""

    def __init__(self, lat0_deg: float, lon0_deg: float, alt0_m: float):
        self.lat0_deg, self.lon0_deg, self.alt0_m = lat0_deg, lon0_deg, alt0_m
        lat, lon, _ = flat_earth_geodetic(lat0_deg, lon0_deg, alt0_m, 1000.0, 1000.0, 0.0)
        self._m_per_rad = (1000.0 / math.radians(lat - lat0_deg), 1000.0 / math.radians(lon - lon0_deg))

    def to_geo(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        return flat_earth_geodetic(self.lat0_deg, self.lon0_deg, self.alt0_m, n, e, d)

    def to_ned(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        kn, ke = self._m_per_rad
        return math.radians(lat_deg - self.lat0_deg) * kn, math.radians(lon_deg - self.lon0_deg) * ke


def parse_mavlink_url(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` or ``udpout://HOST:PORT`` (where this endpoint sends) -> (host, port)."""
    for prefix in ("udpout://", "udp://"):
        if url.startswith(prefix):
            host, sep, port = url[len(prefix):].rpartition(":")
            if sep and port.isdigit() and 0 < int(port) < 65536:
                return host or "127.0.0.1", int(port)
    raise ValueError(f"udp://HOST:PORT, got {url!r}")


def _finite(v: float, default: float = 0.0) -> float:
    return v if math.isfinite(v) else default


class Link:
    """The UDP socket, the MAVLink 2 codec and the peers (thread-safe sends)."""

    def __init__(self, system_id: int, targets: list[tuple[str, int]], bind_host: str = "127.0.0.1",
                 signing_key: bytes | None = None):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((bind_host, 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=COMP_ID)
        self.mav.robust_parsing = True
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.link_id = 0
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            self.mav.signing.sign_outgoing = True
        self.targets = list(targets)
        self.peers: set[tuple[str, int]] = set()
        self.lock = threading.Lock()
        self.sent = 0
        self.received = 0
        self.bad = 0

    def send(self, msg, to: tuple[str, int] | None = None) -> None:
        with self.lock:
            buf = msg.pack(self.mav)
            dests = [to] if to is not None else list(dict.fromkeys(self.targets + sorted(self.peers)))
            for d in dests:
                try:
                    self.sock.sendto(buf, d)
                except OSError:
                    pass            # nobody listening on that port (ICMP unreachable): fine
            self.sent += 1

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


# --- telemetry -------------------------------------------------------------------------------------------
DEFAULT_RATES_HZ = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0, mavlink.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0, mavlink.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 25.0, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 25.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 25.0, mavlink.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    mavlink.MAVLINK_MSG_ID_ALTITUDE: 5.0, mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0, mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: 2.0,
}


class TelemetryServer:
    """Streams on simulated time (``DEFAULT_RATES_HZ``, changed by SET_MESSAGE_INTERVAL)."""

    def __init__(self, ep: "Endpoint"):
        self.ep = ep
        self.interval_s = {k: 1.0 / v for k, v in DEFAULT_RATES_HZ.items()}
        self.next_t = {k: 0.0 for k in DEFAULT_RATES_HZ}
        self.once: set[int] = set()         # REQUEST_MESSAGE: sent at the next tick
        self.builders = self._builders()    # message id -> the method that makes it
        self.requests: list[tuple[float, int, float]] = []     # SET_MESSAGE_INTERVAL: (t s, id, us)

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        if msg_id not in self.builders:
            return False
        self.requests.append((round(self.ep.t, 3), msg_id, interval_us))
        if interval_us == -1:
            self.interval_s.pop(msg_id, None)
        elif interval_us == 0:
            rate = DEFAULT_RATES_HZ.get(msg_id)
            if rate:
                self.interval_s[msg_id] = 1.0 / rate
            else:
                self.interval_s.pop(msg_id, None)
        else:
            self.interval_s[msg_id] = max(interval_us * 1e-6, 0.004)
        self.next_t.setdefault(msg_id, 0.0)
        return True

    def _builders(self) -> dict:
        return {
            mavlink.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat, mavlink.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self.extended_sys_state,
            mavlink.MAVLINK_MSG_ID_ATTITUDE: self.attitude,
            mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self.attitude_quaternion,
            mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.global_position,
            mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self.local_position,
            mavlink.MAVLINK_MSG_ID_VFR_HUD: self.vfr_hud, mavlink.MAVLINK_MSG_ID_ALTITUDE: self.altitude,
            mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: self.gps_raw, mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: self.battery,
            mavlink.MAVLINK_MSG_ID_HOME_POSITION: self.home_position,
            mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: self.mission_current,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self.autopilot_version,
        }

    def tick(self, t: float) -> None:
        b = self.builders
        for mid in list(self.once):
            self.once.discard(mid)
            self.ep.link.send(b[mid]())
        for mid, dt in self.interval_s.items():
            if t >= self.next_t.get(mid, 0.0):
                nt = self.next_t.get(mid, 0.0) + dt
                self.next_t[mid] = nt if nt > t else t + dt
                self.ep.link.send(b[mid]())

    # --- the messages ---
    def _ms(self) -> int:
        return int(round(self.ep.t * 1000.0))

    def heartbeat(self):
        g = self.ep.src.guidance
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_AUTO_ENABLED \
            | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if g.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        custom = (PX4_MAIN_AUTO << 16) | (PX4_SUB[g.mode] << 24)
        status = mavlink.MAV_STATE_ACTIVE if g.armed else (mavlink.MAV_STATE_STANDBY if g.ready
                                                           else mavlink.MAV_STATE_BOOT)
        return mavlink.MAVLink_heartbeat_message(int(self.ep.params["MAV_TYPE"]), mavlink.MAV_AUTOPILOT_PX4, base,
                                                 custom, status, 3)

    def sys_status(self):
        g = self.ep.src.guidance
        health = SENSORS | (PREARM if g.ready else 0)
        if not g.ready:
            health &= ~(mavlink.MAV_SYS_STATUS_SENSOR_GPS)      # estimates not valid yet
        if self.ep.failures.get("airspeed"):
            health &= ~mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE
        v, a, used, rem = self.ep.battery_now()
        return mavlink.MAVLink_sys_status_message(SENSORS, SENSORS, health, 250, int(v * 1000), int(a * 100),
                                                  rem, 0, 0, 0, 0, 0, 0)

    def extended_sys_state(self):
        g = self.ep.src.guidance
        return mavlink.MAVLink_extended_sys_state_message(VTOL_STATE[g.vtol], LANDED_STATE[g.landed])

    def attitude(self):
        x = self.ep.x
        r, p, y = quat_to_euler(x[6:10])
        return mavlink.MAVLink_attitude_message(self._ms(), r, p, y, float(x[10]), float(x[11]), float(x[12]))

    def attitude_quaternion(self):
        x = self.ep.x
        return mavlink.MAVLink_attitude_quaternion_message(self._ms(), float(x[6]), float(x[7]), float(x[8]),
                                                           float(x[9]), float(x[10]), float(x[11]), float(x[12]),
                                                           [0.0, 0.0, 0.0, 0.0])

    def _geo(self):
        x = self.ep.x
        return self.ep.geo.to_geo(float(x[0]), float(x[1]), float(x[2]))

    def global_position(self):
        x, st = self.ep.x, self.ep.st
        lat, lon, alt = self._geo()
        hdg = int(round(math.degrees(st.yaw) * 100.0)) % 36000
        return mavlink.MAVLink_global_position_int_message(
            self._ms(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
            int(round(-x[2] * 1000.0)), int(round(x[3] * 100)), int(round(x[4] * 100)), int(round(x[5] * 100)), hdg)

    def local_position(self):
        x = self.ep.x
        return mavlink.MAVLink_local_position_ned_message(self._ms(), *(float(v) for v in x[0:6]))

    def vfr_hud(self):
        st, x = self.ep.st, self.ep.x
        air = math.nan if self.ep.failures.get("airspeed") else st.airspeed
        _, _, alt = self._geo()
        thr = 0
        u = self.ep.src.u
        m = self.ep.src.motors
        if m:
            thr = int(round(100.0 * sum(float(u[i]) for i in m) / len(m)))
        return mavlink.MAVLink_vfr_hud_message(air, st.ground_speed, int(round(math.degrees(st.yaw))) % 360, thr,
                                               alt, float(-x[5]))

    def altitude(self):
        x = self.ep.x
        _, _, alt = self._geo()
        return mavlink.MAVLink_altitude_message(self._ms() * 1000, alt, alt, float(-x[2]), float(-x[2]), alt, -1.0)

    def gps_raw(self):
        x, st = self.ep.x, self.ep.st
        lat, lon, alt = self._geo()
        fix = 3 if self.ep.src.guidance.ready else 0
        cog = int(round(math.degrees(math.atan2(x[4], x[3])) * 100)) % 36000 if st.ground_speed > 0.5 else 65535
        return mavlink.MAVLink_gps_raw_int_message(self._ms() * 1000, fix, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                   int(round(alt * 1000)), 80, 120, int(round(st.ground_speed * 100)),
                                                   cog, 12)

    def battery(self):
        v, a, used, rem = self.ep.battery_now()
        n = max(1, int(self.ep.params["BAT1_N_CELLS"]))
        cells = [int(round(1000.0 * v / n))] * n + [65535] * (10 - n)
        return mavlink.MAVLink_battery_status_message(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                                      32767, cells[:10], int(round(a * 100)), int(round(used)),
                                                      int(self.ep.energy_hJ()), rem)

    def home_position(self):
        g = self.ep.geo
        return mavlink.MAVLink_home_position_message(int(round(g.lat0_deg * 1e7)), int(round(g.lon0_deg * 1e7)),
                                                     int(round(g.alt0_m * 1000)), 0.0, 0.0, 0.0,
                                                     [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._ms() * 1000)

    def mission_current(self):
        ms = self.ep.missions
        seq, total, state = ms.progress()
        return mavlink.MAVLink_mission_current_message(seq, total, state, 0)

    def autopilot_version(self):
        return mavlink.MAVLink_autopilot_version_message(CAPABILITIES, (1 << 24) | (15 << 16) | (0 << 8) | 255,
                                                         0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                                         1000 + self.ep.instance, [0] * 18)

    def statustext(self, severity: int, text: str) -> None:
        self.ep.link.send(mavlink.MAVLink_statustext_message(severity, text[:50].encode()))


# --- commands --------------------------------------------------------------------------------------------
@dataclass
class _Cmd:
    command: int
    params: tuple
    frame: int | None        # None: COMMAND_LONG
    x: float
    y: float
    z: float
    src: tuple[int, int]


class CommandServer:
    """COMMAND_LONG / COMMAND_INT (module docstring)."""

    IMMEDIATE = {mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_REQUEST_MESSAGE,
                 mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mavlink.MAV_CMD_INJECT_FAILURE}
    FLIGHT = {mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_VTOL_TAKEOFF,
              mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_VTOL_LAND, mavlink.MAV_CMD_DO_SET_MODE,
              mavlink.MAV_CMD_DO_VTOL_TRANSITION, mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_DO_CHANGE_SPEED,
              mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_MISSION_START, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT,
              MAV_CMD_DO_FIGURE_EIGHT}

    def __init__(self, ep: "Endpoint"):
        self.ep = ep
        self.queue: queue.Queue[_Cmd] = queue.Queue()
        self.counts = {"commands": 0, "unsupported": 0, "denied": 0}

    def ack(self, c: _Cmd, result: int, why: str | None = None) -> None:
        if why:
            self.ep.telemetry.statustext(mavlink.MAV_SEVERITY_CRITICAL if result != 0 else mavlink.MAV_SEVERITY_INFO,
                                         why)
        if result in (mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED):
            self.counts["denied"] += 1
        self.ep.link.send(mavlink.MAVLink_command_ack_message(c.command, result, 0, 0, c.src[0], c.src[1]))

    def receive(self, msg, addr) -> None:
        """In the receiver thread."""
        t = msg.get_type()
        if msg.target_system not in (0, self.ep.system_id) or msg.target_component not in (0, COMP_ID):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4)
        if t == "COMMAND_LONG":
            c = _Cmd(msg.command, p + (msg.param5, msg.param6, msg.param7), None, msg.param5, msg.param6,
                     msg.param7, (msg.get_srcSystem(), msg.get_srcComponent()))
        else:
            c = _Cmd(msg.command, p, msg.frame, msg.x, msg.y, msg.z, (msg.get_srcSystem(), msg.get_srcComponent()))
        self.counts["commands"] += 1
        if c.command in self.IMMEDIATE:
            self.immediate(c)
        elif c.command in self.FLIGHT:
            self.queue.put(c)
        else:
            self.counts["unsupported"] += 1
            self.ack(c, mavlink.MAV_RESULT_UNSUPPORTED, f"Command {c.command} not supported")

    def immediate(self, c: _Cmd) -> None:
        tel = self.ep.telemetry
        if c.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = tel.set_interval(int(_finite(c.params[0])), _finite(c.params[1]))
            self.ack(c, mavlink.MAV_RESULT_ACCEPTED if ok else mavlink.MAV_RESULT_UNSUPPORTED)
        elif c.command in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES):
            mid = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION if c.command != mavlink.MAV_CMD_REQUEST_MESSAGE \
                else int(_finite(c.params[0], -1))
            if mid in tel.builders:
                self.ack(c, mavlink.MAV_RESULT_ACCEPTED)
                tel.once.add(mid)
            else:
                self.ack(c, mavlink.MAV_RESULT_UNSUPPORTED)
        elif c.command == mavlink.MAV_CMD_INJECT_FAILURE:
            self.inject_failure(c)

    def inject_failure(self, c: _Cmd) -> None:
        if int(self.ep.params["SYS_FAILURE_EN"]) != 1:
            self.ack(c, mavlink.MAV_RESULT_DENIED, "Failure injection disabled (SYS_FAILURE_EN 0)")
            return
        unit, ftype = int(_finite(c.params[0], -1)), int(_finite(c.params[1], -1))
        if unit == mavlink.FAILURE_UNIT_SENSOR_AIRSPEED and ftype in (mavlink.FAILURE_TYPE_OK, mavlink.FAILURE_TYPE_OFF,
                                                                      mavlink.FAILURE_TYPE_WRONG,
                                                                      mavlink.FAILURE_TYPE_STUCK):
            self.ep.failures["airspeed"] = ftype != mavlink.FAILURE_TYPE_OK
            self.ack(c, mavlink.MAV_RESULT_ACCEPTED,
                     "Airspeed sensor failure: invalid" if ftype else "Airspeed sensor restored")
            return
        sched = getattr(self.ep.src, "fault_schedule", None)
        if unit in (mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_UNIT_SYSTEM_SERVO) and sched is not None:
            motor = unit == mavlink.FAILURE_UNIT_SYSTEM_MOTOR
            kinds = {mavlink.FAILURE_TYPE_OK: "ok", mavlink.FAILURE_TYPE_OFF: "off"} if motor else \
                {mavlink.FAILURE_TYPE_OK: "ok", mavlink.FAILURE_TYPE_STUCK: "stuck"}
            acts = [a.name for a in self.ep.src.vehicle.actuators if (a.unit == "rad/s") == motor]
            inst = int(_finite(c.params[2], 0))
            if ftype in kinds and 0 <= inst <= len(acts):
                from ..disturbances.faults import Fault
                # PX4's convention: instance 0 is every motor (servo), k the k-th
                for name in (acts if inst == 0 else [acts[inst - 1]]):
                    sched.inject(Fault(self.ep.t, "motor" if motor else "servo", kinds[ftype], name))
                self.ack(c, mavlink.MAV_RESULT_ACCEPTED, f"{'Motor' if motor else 'Servo'} failure: "
                         f"{'all' if inst == 0 else acts[inst - 1]} {kinds[ftype]}")
                return
        self.ack(c, mavlink.MAV_RESULT_UNSUPPORTED, f"Failure unit {unit} type {ftype} not supported")

    def apply(self, src, st: NavState) -> None:
        """In the simulation thread: the queued flight commands."""
        while True:
            try:
                c = self.queue.get_nowait()
            except queue.Empty:
                return
            try:
                why = self.flight(src, st, c)
            except Exception as e:             # a command must never stop the simulation
                why = f"{type(e).__name__}: {e}"
            if why is None:
                self.ack(c, mavlink.MAV_RESULT_ACCEPTED)
            elif why.startswith("!"):
                self.ack(c, mavlink.MAV_RESULT_UNSUPPORTED, why[1:])
            else:
                result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED if "not ready" in why else mavlink.MAV_RESULT_DENIED
                self.ack(c, result, why)

    def flight(self, src, st: NavState, c: _Cmd) -> str | None:
        g = src.guidance
        p = c.params
        cmd = c.command
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                return g.arm(st)
            if p[0] == 0.0:
                return g.disarm(st.t, "by external command", force=p[1] == 21196.0)
            return "Arm/disarm: param1 must be 0 or 1"
        if cmd in (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_VTOL_TAKEOFF):
            alt = None
            if c.frame is None and math.isfinite(p[6]) and p[6] > 0:
                alt = p[6] - self.ep.geo.alt0_m          # COMMAND_LONG takeoff: param7 is AMSL
            return g.takeoff(st, alt)
        if cmd in (mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_VTOL_LAND):
            return g.land(st)
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return g.rtl(st)
        if cmd == mavlink.MAV_CMD_DO_SET_MODE:
            return self.set_mode(g, st, p)
        if cmd == mavlink.MAV_CMD_MISSION_START:
            return g.start_mission(st)
        if cmd == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:
            return self.ep.missions.set_current(int(_finite(p[0], -1)))
        if cmd == mavlink.MAV_CMD_DO_VTOL_TRANSITION:
            to = int(_finite(p[0], -1))
            if to not in (3, 4):
                return f"Transition denied: state {p[0]} is neither 3 (MC) nor 4 (FW)"
            return g.transition(st, FW if to == 4 else MC)
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            return g.change_speed(int(_finite(p[0], 1)), _finite(p[1], -1.0))
        if cmd == mavlink.MAV_CMD_DO_REPOSITION:
            return self.reposition(g, st, c)
        if cmd == MAV_CMD_DO_FIGURE_EIGHT:
            n, e, h = self._position(g, c)
            if n is None:
                return "Figure-eight denied: no centre"
            return g.figure_eight(st, n, e, h, p[0], p[1], p[3])
        return f"!Command {cmd} not supported"

    def set_mode(self, g, st: NavState, p) -> str | None:
        main, sub = int(_finite(p[1], -1)), int(_finite(p[2], -1))
        if not int(_finite(p[0])) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or main != PX4_MAIN_AUTO:
            return f"Mode change denied: only PX4's AUTO modes (main mode 4), got {main}/{sub}"
        mode = MODE_OF_SUB.get(sub)
        if mode is None or mode == "READY":
            return f"Mode change denied: AUTO sub mode {sub} not supported"
        if mode == "HOLD":
            return g.set_mode_hold(st)
        if mode == "MISSION":
            return g.start_mission(st)
        if mode == "RTL":
            return g.rtl(st)
        if mode == "LAND":
            return g.land(st)
        if mode == "TAKEOFF":
            return g.takeoff(st)
        return None

    def _position(self, g, c: _Cmd) -> tuple[float | None, float | None, float | None]:
        """A command's position: (north, east) m from home and height above home (None: keep)."""
        if c.frame is None:
            lat, lon, alt, frame = c.x, c.y, c.z, mavlink.MAV_FRAME_GLOBAL
        else:
            lat, lon, alt, frame = c.x * 1e-7, c.y * 1e-7, c.z, c.frame
        if not (math.isfinite(lat) and math.isfinite(lon)) or (lat == 0 and lon == 0):
            return None, None, None
        n, e = self.ep.geo.to_ned(lat, lon)
        if not math.isfinite(alt):
            h = None
        elif frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            h = g.h_rest + alt
        else:
            h = alt - self.ep.geo.alt0_m
        return n, e, h

    def reposition(self, g, st: NavState, c: _Cmd) -> str | None:
        n, e, h = self._position(g, c)
        if n is None:
            return "Reposition denied: no position"
        speed = c.params[0] if math.isfinite(c.params[0]) and c.params[0] > 0 else None
        return g.reposition(st, n, e, h, speed)


# --- missions --------------------------------------------------------------------------------------------
class MissionServer:
    """The mission protocol (receiver thread) and the mission the guidance flies (handed over to the
    simulation thread under a lock)."""

    ITEM_TIMEOUT_S = 2.5        # wall time without the next item: the upload is abandoned
    RETRIES = 5

    def __init__(self, ep: "Endpoint"):
        self.ep = ep
        self.lock = threading.Lock()
        self.items: list[Item] = []
        self.runner: MissionRunner | None = None
        self.pending: MissionRunner | None | bool = False      # False: nothing to hand over
        self.upload: dict | None = None
        self.pending_current: int | None = None
        self.reached_sent = 0
        self.counts = {"uploads": 0, "rejected": 0, "downloads": 0}

    def progress(self) -> tuple[int, int, int]:
        r = self.runner
        if r is None or not r.items:
            return 0, 0, mavlink.MISSION_STATE_NO_MISSION
        g = self.ep.src.guidance
        if r.finished:
            state = mavlink.MISSION_STATE_COMPLETE
        elif g.mode == "MISSION":
            state = mavlink.MISSION_STATE_ACTIVE
        elif r.current > 0:
            state = mavlink.MISSION_STATE_PAUSED
        else:
            state = mavlink.MISSION_STATE_NOT_STARTED
        return min(r.current, len(r.items) - 1), len(r.items), state

    def _ack(self, src, result: int, mission_type: int = 0) -> None:
        self.ep.link.send(mavlink.MAVLink_mission_ack_message(src[0], src[1], result, mission_type))

    def receive(self, msg, addr) -> None:
        t = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if getattr(msg, "target_system", 0) not in (0, self.ep.system_id):
            return
        mtype = getattr(msg, "mission_type", 0)
        if t == "MISSION_COUNT":
            if mtype != 0:
                self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mtype)
                return
            if msg.count == 0:
                self._install([], src)
                return
            self.upload = {"count": msg.count, "items": {}, "next": 0, "src": src,
                           "t": time.monotonic(), "tries": 0}
            self._request(0)
        elif t == "MISSION_ITEM_INT" and self.upload is not None:
            up = self.upload
            if msg.seq != up["next"]:
                self._request(up["next"])           # out of order or repeated: ask again for the one needed
                return
            up["items"][msg.seq] = Item(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                                        msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z, mtype)
            up["next"] += 1
            up["t"], up["tries"] = time.monotonic(), 0
            if up["next"] == up["count"]:
                self.upload = None
                self._install([up["items"][i] for i in range(up["count"])], up["src"])
            else:
                self._request(up["next"])
        elif t == "MISSION_ITEM":
            self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED, mtype)     # MAVLink 2: the INT items only
        elif t == "MISSION_REQUEST_LIST":
            if mtype != 0:
                self.ep.link.send(mavlink.MAVLink_mission_count_message(src[0], src[1], 0, mtype))
                return
            self.counts["downloads"] += 1
            with self.lock:
                n = len(self.items)
            self.ep.link.send(mavlink.MAVLink_mission_count_message(src[0], src[1], n, 0))
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            with self.lock:
                items = list(self.items)
            if not 0 <= msg.seq < len(items):
                self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)
                return
            it = items[msg.seq]
            cur = 1 if self.runner is not None and it.seq == self.runner.current else 0
            self.ep.link.send(mavlink.MAVLink_mission_item_int_message(
                src[0], src[1], it.seq, it.frame, it.command, cur, it.autocontinue, it.param1, it.param2,
                it.param3, it.param4, it.x, it.y, it.z, 0))
        elif t == "MISSION_ACK":
            pass                                    # the end of a download
        elif t == "MISSION_CLEAR_ALL":
            if mtype != 0:
                self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mtype)
                return
            self._install([], src)
        elif t == "MISSION_SET_CURRENT":
            why = self.set_current(msg.seq)
            if why is not None:
                self.ep.telemetry.statustext(mavlink.MAV_SEVERITY_WARNING, why)
            self.ep.telemetry.once.add(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT)

    def _request(self, seq: int) -> None:
        up = self.upload
        self.ep.link.send(mavlink.MAVLink_mission_request_int_message(up["src"][0], up["src"][1], seq, 0))

    def poll(self) -> None:
        """Receiver thread, between packets: re-request a missing item, abandon a stalled upload."""
        up = self.upload
        if up is None:
            return
        if time.monotonic() - up["t"] > self.ITEM_TIMEOUT_S / self.RETRIES:
            up["tries"] += 1
            up["t"] = time.monotonic()
            if up["tries"] > self.RETRIES:
                self.upload = None
                self._ack(up["src"], mavlink.MAV_MISSION_OPERATION_CANCELLED)
                self.ep.telemetry.statustext(mavlink.MAV_SEVERITY_WARNING,
                                             f"Mission upload timed out at item {up['next']} of {up['count']}")
                return
            self._request(up["next"])

    def _install(self, items: list[Item], src) -> None:
        for it in items:
            why = check_item(it)
            if why is not None:
                self.counts["rejected"] += 1
                self.ep.telemetry.statustext(mavlink.MAV_SEVERITY_CRITICAL, why)
                self._ack(src, mavlink.MAV_MISSION_UNSUPPORTED)
                return
        runner = MissionRunner(items, self.ep.geo.to_ned, self.ep.geo.alt0_m) if items else None
        with self.lock:
            self.items = items
            self.pending = runner if runner is not None else None
        self.counts["uploads"] += 1
        self._ack(src, mavlink.MAV_MISSION_ACCEPTED)

    def set_current(self, seq: int) -> str | None:
        with self.lock:
            n = len(self.items)
            if not 0 <= seq < n:
                return f"Mission item {seq} does not exist ({n} items)"
            self.pending_current = seq
        return None

    def apply(self, g, st: NavState) -> None:
        """Simulation thread: a new mission (a mission being flown is left for HOLD) or a new
        current item."""
        with self.lock:
            pending, self.pending = self.pending, False
            cur = self.pending_current
            self.pending_current = None
        if pending is not False:
            self.runner = pending
            self.reached_sent = 0
            g.mission = pending
            if g.mode == "MISSION":
                g.set_mode_hold(st)
        if cur is not None and self.runner is not None:
            self.runner.set_current(cur)
            if g.mode == "MISSION":
                g.tasks.clear()
            self.ep.telemetry.once.add(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT)

    def report(self) -> None:
        """Simulation thread: MISSION_ITEM_REACHED for items newly reached."""
        r = self.runner
        if r is None:
            return
        while self.reached_sent < len(r.reached):
            self.ep.link.send(mavlink.MAVLink_mission_item_reached_message(r.reached[self.reached_sent]))
            self.reached_sent += 1
            self.ep.telemetry.once.add(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT)


# --- parameters ------------------------------------------------------------------------------------------
class ParamServer:
    """PARAM_REQUEST_LIST / _READ, PARAM_SET: REAL32 as floats, INT32 byte-wise in the float (PX4)."""

    def __init__(self, ep: "Endpoint"):
        self.ep = ep
        self.counts = {"reads": 0, "sets": 0, "lists": 0, "refused": 0}

    def _value(self, name: str):
        params: ParamTable = self.ep.params
        v = params[name]
        kind = params.kind(name)
        if kind == INT32:
            wire = struct.unpack("<f", struct.pack("<i", int(v)))[0]
        else:
            wire = v
        return mavlink.MAVLink_param_value_message(name.encode(), wire, kind, len(params), params.index(name))

    def receive(self, msg, addr) -> None:
        t = msg.get_type()
        if msg.target_system not in (0, self.ep.system_id):
            return
        params: ParamTable = self.ep.params
        if t == "PARAM_REQUEST_LIST":
            self.counts["lists"] += 1
            for k, name in enumerate(params.names):
                self.ep.link.send(self._value(name))
                if k % 20 == 19:
                    time.sleep(0.002)         # a burst a GCS's socket buffer takes
        elif t == "PARAM_REQUEST_READ":
            self.counts["reads"] += 1
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\x00")
            if msg.param_index >= 0:
                if msg.param_index < len(params):
                    self.ep.link.send(self._value(params.names[msg.param_index]))
                return
            if params.get(name) is not None:
                self.ep.link.send(self._value(name))
            else:
                self.counts["refused"] += 1
                self.ep.link.send(mavlink.MAVLink_param_error_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                                       name.encode(), -1,
                                                                       mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST))
        elif t == "PARAM_SET":
            self.counts["sets"] += 1
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\x00")
            if params.get(name) is None:        # PARAM_ERROR: MAVSDK fails the set at once (no 3 s of retries)
                self.counts["refused"] += 1
                self.ep.telemetry.statustext(mavlink.MAV_SEVERITY_WARNING, f"Parameter {name} unknown")
                self.ep.link.send(mavlink.MAVLink_param_error_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                                       name.encode(), -1,
                                                                       mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST))
                return
            if params.kind(name) == INT32:
                value = float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
            else:
                value = msg.param_value
            why = params.set(name, value)
            if why is not None:
                self.counts["refused"] += 1
                self.ep.telemetry.statustext(mavlink.MAV_SEVERITY_WARNING, why)
            else:
                params.user_set.add(name)
            self.ep.link.send(self._value(name))      # the stored value (unchanged when refused)


# --- the endpoint ----------------------------------------------------------------------------------------
@dataclass
class EndpointConfig:
    instance: int = 0
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    extra: list[tuple[str, int]] = field(default_factory=list)
    bind_host: str = "127.0.0.1"
    api_port: int | None = None             # default 14540 + instance
    gcs_port: int | None = GCS_PORT
    signing_key: bytes | None = None


class Endpoint:
    """The vehicle on MAVLink (module docstring). ``start`` opens the socket and the receiver thread."""

    def __init__(self, cfg: EndpointConfig, params: ParamTable):
        self.cfg = cfg
        self.params = params
        self.instance = cfg.instance
        self.system_id = cfg.instance + 1
        self.geo = Geo(*cfg.home)
        self.failures: dict[str, bool] = {}
        self.telemetry = TelemetryServer(self)
        self.commands = CommandServer(self)
        self.missions = MissionServer(self)
        self.param_server = ParamServer(self)
        self.link: Link | None = None
        self.src = None
        self.x = None
        self.st: NavState | None = None
        self.t = 0.0
        self._stop = threading.Event()
        self.thread: threading.Thread | None = None
        self.events_sent = 0
        self.errors: list[str] = []

    def targets(self) -> list[tuple[str, int]]:
        out = [("127.0.0.1", self.cfg.api_port or API_BASE_PORT + self.instance)]
        if self.cfg.gcs_port:
            out.append(("127.0.0.1", self.cfg.gcs_port))
        return out + list(self.cfg.extra)

    def start(self, src, x) -> None:
        self.src, self.x = src, x
        self.st = src.nav
        self.link = Link(self.system_id, self.targets(), self.cfg.bind_host, self.cfg.signing_key)
        self.thread = threading.Thread(target=self._receive, name="mavlink-endpoint", daemon=True)
        self.thread.start()

    def battery_now(self) -> tuple[float, float, float, int]:
        """Volts, amperes, mAh used, percent remaining."""
        from vehicle_models import state as S
        v = self.src.vehicle
        out = v.outputs(self.t, self.x, self.src.u)
        used = float(self.x[S.I_CHARGE])
        rem = int(max(0.0, min(100.0, 100.0 * (1.0 - used / v.capacity_mAh))))
        return float(out[S.OUT_BATT_V]), float(out[S.OUT_BATT_A]), used, rem

    def energy_hJ(self) -> float:
        from vehicle_models import state as S
        return float(self.x[S.I_ENERGY]) / 100.0

    def _receive(self) -> None:
        link = self.link
        handlers = {"COMMAND_LONG": self.commands.receive, "COMMAND_INT": self.commands.receive}
        for t in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
                  "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT"):
            handlers[t] = self.missions.receive
        for t in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            handlers[t] = self.param_server.receive
        while not self._stop.is_set():
            try:
                data, addr = link.sock.recvfrom(65535)
            except socket.timeout:
                self.missions.poll()
                continue
            except OSError:
                return
            link.peers.add(addr)
            mav = link.mav
            if len(mav.buf) > mav.buf_index:    # a datagram is whole: what a truncated one left is dropped
                link.bad += 1
            mav.buf, mav.buf_index = bytearray(), 0
            mav.expected_length, mav.have_prefix_error = mavlink.HEADER_LEN_V1 + 2, False
            try:
                msgs = mav.parse_buffer(data) or []
            except Exception:           # a malformed packet: counted, never fatal
                link.bad += 1
                continue
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    link.bad += 1
                    continue
                link.received += 1
                h = handlers.get(m.get_type())
                if h is None:
                    if m.get_type() == "PING" and m.target_system == 0:
                        link.send(mavlink.MAVLink_ping_message(m.time_usec, m.seq, m.get_srcSystem(),
                                                               m.get_srcComponent()), to=addr)
                    continue
                try:
                    h(m, addr)
                except Exception as e:      # a handler's bug must not stop the endpoint: kept for stats
                    link.bad += 1
                    self.errors.append(f"{m.get_type()}: {type(e).__name__}: {e}")
            self.missions.poll()

    # --- simulation thread ---
    def apply_commands(self, src, st: NavState) -> None:
        self.st = st
        self.t = st.t
        self.missions.apply(src.guidance, st)
        self.commands.apply(src, st)

    def tick(self, src, t: float, x, st: NavState) -> None:
        self.t, self.x, self.st = t, x, st
        g = src.guidance
        while self.events_sent < len(g.events):
            e = g.events[self.events_sent]
            self.telemetry.statustext(e.severity, e.text)
            self.events_sent += 1
        self.missions.report()
        self.telemetry.tick(t)

    def close(self) -> None:
        self._stop.set()
        if self.thread is not None:
            self.thread.join(timeout=2.0)
        if self.link is not None:
            self.link.close()

    def stats(self) -> dict:
        link = self.link
        return {"system_id": self.system_id, "port": link.port if link else None,
                "targets": [f"{h}:{p}" for h, p in self.targets()],
                "sent": link.sent if link else 0, "received": link.received if link else 0,
                "bad_packets": link.bad if link else 0, "handler_errors": self.errors[:10],
                "message_interval_requests": self.telemetry.requests[:50], **self.commands.counts, **self.missions.counts,
                **{f"param_{k}": v for k, v in self.param_server.counts.items()}}
