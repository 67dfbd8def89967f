"""The built-in autopilot's MAVLink endpoint: what PX4 SITL is to a ground station, so that MAVSDK and
QGroundControl fly it unchanged (MAVLink 2, pymavlink's ``common`` dialect; optional signing).

Links as PX4 SITL's (``px4-rc.mavlink``): the API link, a UDP socket on 127.0.0.1 (ephemeral port)
sending to 14540+N (MAVSDK) and any ``--mavlink udp://HOST:PORT``; the GCS link, a socket bound
to 18570+N sending to 14550 (QGroundControl; from the API socket if 18570+N is taken).  Whoever
sends a valid message to either is answered too (the peers, below).  System id 1+N, component 1
(MAVSDK's discovery needs component 1; its checks are listed in ``docs/autopilot.md``).

One concern per class, as MAVSDK's server plugins:

* :class:`TelemetryServer`: HEARTBEAT (autopilot PX4, the VTOL's MAV_TYPE, PX4's custom modes),
  SYS_STATUS (sensor health, pre-arm bit), ATTITUDE(_QUATERNION), GLOBAL_POSITION_INT,
  LOCAL_POSITION_NED, VFR_HUD, ALTITUDE, GPS_RAW_INT, EXTENDED_SYS_STATE, HOME_POSITION,
  BATTERY_STATUS, MISSION_CURRENT, STATUSTEXT (chunked past 50 characters), on simulated time;
  on request AUTOPILOT_VERSION, PROTOCOL_VERSION, HIL_STATE_QUATERNION (ground truth);
* :class:`CommandServer`: COMMAND_LONG / COMMAND_INT and SET_MODE: arm/disarm, take-off, land,
  modes, transitions, reposition (and QGC's Pause / Change Altitude), orbit, speed, home, stream
  rates, message requests, INJECT_FAILURE; unknown commands are acked UNSUPPORTED, refused ones
  DENIED / TEMPORARILY_REJECTED with a STATUSTEXT saying why;
* :class:`MissionServer`: upload (MISSION_REQUEST_INT driven, each item checked as it comes, per-item
  timeout, an item it cannot fly rejects the upload, named), download, clear, set current;
  MISSION_ITEM_REACHED;
* :class:`ParamServer`: PARAM_REQUEST_LIST / _READ / PARAM_SET (PX4's byte-wise encoding of ints,
  ``_HASH_CHECK``).

Threads, and one owner for each piece of state they share (so that no table is changed while
another thread iterates it):

* the **receive thread** owns the protocol state of the peers: the mission upload in progress,
  the parameter protocol, the peer table's entries (written through :class:`Link`'s lock);
* the **simulation thread** owns everything the flight reads: the guidance, the telemetry stream
  table (intervals, next send times, one-shot requests), the mission being flown and its progress,
  the failure flags and the fault schedule.  It also sends the telemetry, on simulated time, so
  that what a ground station sees is in step with the simulation at any speed factor;
* the receive thread changes simulation-owned state only by **posting** a closure to
  :attr:`Endpoint.inbox` (a bounded queue), which the simulation thread drains at its next
  guidance step (every 40 ms of simulated time): every command (COMMAND_LONG/_INT, SET_MODE, a
  stream rate, a message request) is executed there and acknowledged from there;
* shared under a lock: :class:`Link` (the sockets' sends, the peer table, the counters), the
  mission list handed from an upload to the flight (:class:`MissionServer`), the parameters
  (:class:`~.params.ParamTable`), the bounded records in :class:`Records`.

Peers: whoever sends a valid (and, with signing, signed) message is answered and gets the
telemetry until it has been silent for ``peer_timeout_s`` (5 s, wall time; a ground station's
heartbeat is 1 Hz); at most :data:`MAX_PEERS`, the longest silent dropped first.  Every record
kept per peer or per request is bounded (``Records``, the inbox, the upload's item count).

SI units and NED stop here: degE7, mm, cm/s, cdeg and PX4's mode numbers are this module's.
"""
from __future__ import annotations

import math
import os
import queue
import select
import socket
import struct
import threading
import time
import zlib
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from vehicle_models.frames import quat_to_euler  # noqa: E402

from ..sensors import flat_earth_geodetic  # noqa: E402
from .guidance import FW, MC, TO_FW, TO_MC, NavState  # noqa: E402
from .mission import Item, MissionRunner, check_item_result  # noqa: E402
from .params import INT32, ParamTable  # noqa: E402

API_BASE_PORT = 14540
MAV_CMD_DO_FIGURE_EIGHT = 35    # MAVLink development.xml (PX4 takes it): not in pymavlink's common
GCS_PORT = 14550
GCS_LOCAL_BASE_PORT = 18570     # PX4 SITL's GCS link listens on 18570 + N and sends to 14550 (px4-rc.mavlink)
COMP_ID = 1
INT32_MAX = 2**31 - 1           # COMMAND_INT x / y "not set" (MAVLink)
MAX_PEERS = 16                  # ground stations, APIs and scripts at once; more: the longest silent goes
INBOX_MAX = 512                 # commands waiting for the simulation step
MAX_MISSION_ITEMS = 1000        # an upload of more: MISSION_ACK NO_SPACE
ALT_LIMIT_M = 10000.0           # a commanded altitude further from home's than this is refused
STATUSTEXT_CHUNKS_MAX = 20      # MAVLink 2 chunks of 50 characters: 1000 characters at most

# PX4's custom mode (main << 16 | sub << 24), as MAVSDK decodes it (core/px4_custom_mode.hpp)
PX4_MAIN_AUTO = 4
PX4_SUB = {"READY": 1, "TAKEOFF": 2, "HOLD": 3, "MISSION": 4, "RTL": 5, "LAND": 6}
MODE_OF_SUB = {v: k for k, v in PX4_SUB.items()}
MODE_OF_SUB.update({9: "LAND", 10: "TAKEOFF"})      # AUTO.PRECLAND, AUTO.VTOL_TAKEOFF: flown as LAND, TAKEOFF
PX4_MAIN_NAMES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
                  8: "RATTITUDE", 9: "SIMPLE", 10: "TERMINATION"}
VTOL_STATE = {TO_FW: 1, TO_MC: 2, MC: 3, FW: 4}
LANDED_STATE = {"ON_GROUND": 1, "IN_AIR": 2, "TAKEOFF": 3, "LANDING": 4}

SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE | mavlink.MAV_SYS_STATUS_SENSOR_GPS
           | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
PREARM = mavlink.MAV_SYS_STATUS_PREARM_CHECK
# what the endpoint handles, no more (MISSION_ITEM float items and SET_POSITION_TARGET_* it does not)
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)

class MAVLink_protocol_version_message(mavlink.MAVLink_message):
    """PROTOCOL_VERSION (#300, MAVLink's minimal.xml; QGC requests it at connect), which pymavlink's
    generated ``common`` lacks: its wire layout and CRC extra (217) from the XML definition.
    Registered in the dialect's ``mavlink_map`` so that a pymavlink peer decodes it too."""

    id = 300
    msgname = "PROTOCOL_VERSION"
    fieldnames = ["version", "min_version", "max_version", "spec_version_hash", "library_version_hash"]
    ordered_fieldnames = fieldnames
    fieldtypes = ["uint16_t", "uint16_t", "uint16_t", "uint8_t", "uint8_t"]
    fielddisplays_by_name: dict = {}
    fieldenums_by_name: dict = {}
    fieldunits_by_name: dict = {}
    native_format = bytearray(b"<HHHBB")
    orders = [0, 1, 2, 3, 4]
    lengths = [1, 1, 1, 8, 8]
    array_lengths = [0, 0, 0, 8, 8]
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")
    instance_field = None
    instance_offset = -1

    def __init__(self, version: int, min_version: int, max_version: int, spec_version_hash, library_version_hash):
        mavlink.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field, self._instance_offset = None, -1
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash, self.library_version_hash = list(spec_version_hash), list(library_version_hash)

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        return self._pack(mav, self.crc_extra, self.unpacker.pack(self.version, self.min_version, self.max_version,
                                                                  *self.spec_version_hash, *self.library_version_hash),
                          force_mavlink1=force_mavlink1)


mavlink.mavlink_map.setdefault(MAVLink_protocol_version_message.id, MAVLink_protocol_version_message)
MAVLINK_MSG_ID_PROTOCOL_VERSION = MAVLink_protocol_version_message.id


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


def _field(v: float, scale: float, lo: int, hi: int) -> int:
    """``v * scale`` rounded into a MAVLink integer field's range ``[lo, hi]`` (NaN: 0): the
    physics may report what the field cannot hold (a tilt-wing's pack at 350 A in an upset, past
    SYS_STATUS's int16 centiamperes), and a value outside it must not stop the simulation."""
    x = v * scale
    return 0 if not math.isfinite(x) else max(lo, min(hi, int(round(x))))


I16, U16 = (-32768, 32767), (0, 65535)


class Records:
    """Counters and the last few records (errors, stream-rate requests), bounded whatever the
    traffic: the counts grow, the lists keep their last ``keep`` entries.  Thread-safe."""

    def __init__(self, keep: int = 50):
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.last: dict[str, deque] = {}
        self.keep = keep

    def add(self, key: str, n: int = 1) -> None:
        with self._lock:
            self.counts[key] = self.counts.get(key, 0) + n

    def note(self, key: str, entry) -> None:
        """Count ``key`` and keep ``entry`` among its last ``keep``."""
        with self._lock:
            self.counts[key] = self.counts.get(key, 0) + 1
            self.last.setdefault(key, deque(maxlen=self.keep)).append(entry)

    def get(self, key: str) -> int:
        with self._lock:
            return self.counts.get(key, 0)

    def entries(self, key: str) -> list:
        with self._lock:
            return list(self.last.get(key, ()))


class Link:
    """The UDP sockets, the MAVLink 2 codec and the peers (module docstring; sends and the peer
    table under one lock).

    ``sock``: the API link's socket (ephemeral port) sending to the API target(s) and ``extra``;
    ``gcs_sock``: bound to PX4's GCS port 18570+N when given, sending to the GCS target (14550),
    else the GCS target is sent to from ``sock``.  A peer is answered through the socket it spoke to.
    """

    def __init__(self, system_id: int, targets: list[tuple[str, int]], bind_host: str = "127.0.0.1",
                 signing_key: bytes | None = None, gcs_target: tuple[str, int] | None = None,
                 gcs_bind: tuple[str, int] | None = None, peer_timeout_s: float = 5.0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((bind_host, 0))
        self.port = self.sock.getsockname()[1]
        self.gcs_sock: socket.socket | None = None
        self.gcs_port: int | None = None
        self.gcs_error: str | None = None
        if gcs_bind is not None:
            gs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                gs.bind(gcs_bind)
                self.gcs_sock, self.gcs_port = gs, gs.getsockname()[1]
            except OSError as e:            # another vehicle (or PX4) has it: the API link still works
                gs.close()
                self.gcs_error = f"GCS port {gcs_bind[0]}:{gcs_bind[1]}: {e.strerror}"
        # two codecs, one per owner: ``mav`` packs (sequence numbers, outgoing signatures) under the
        # lock, ``rx_mav`` parses in the receive thread (its buffer, the incoming signatures'
        # timestamps): pymavlink's checking of a signature moves the timestamp it signs with
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=COMP_ID)
        self.rx_mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=COMP_ID)
        self.rx_mav.robust_parsing = True
        if signing_key is not None:
            for m in (self.mav, self.rx_mav):
                m.signing.secret_key = signing_key
                m.signing.link_id = 0
                m.signing.timestamp = int((time.time() - 1420070400) * 1e5)
            self.mav.signing.sign_outgoing = True
        self.targets: list[tuple[tuple[str, int], socket.socket]] = [(t, self.sock) for t in targets]
        if gcs_target is not None:
            self.targets.append((gcs_target, self.gcs_sock or self.sock))
        self._target_addrs = {t for t, _ in self.targets}
        self.peer_timeout_s = peer_timeout_s
        self.peers: dict[tuple[str, int], tuple[socket.socket, float]] = {}     # addr -> (socket, last heard)
        self.lock = threading.Lock()
        self.sent = 0
        self.received = 0
        self.bad = 0
        self.peers_dropped = 0
        self.send_errors = 0
        self.last_send_error: str | None = None

    @property
    def sockets(self) -> list[socket.socket]:
        return [self.sock] + ([self.gcs_sock] if self.gcs_sock is not None else [])

    def heard(self, addr: tuple[str, int], sock: socket.socket) -> None:
        """A valid message from ``addr``: it is a peer (again) from now."""
        now = time.monotonic()
        with self.lock:
            self.peers[addr] = (sock, now)
            if len(self.peers) > MAX_PEERS:
                oldest = min(self.peers, key=lambda a: self.peers[a][1])
                del self.peers[oldest]
                self.peers_dropped += 1

    def expire(self) -> None:
        """Forget the peers silent for longer than ``peer_timeout_s``."""
        t0 = time.monotonic() - self.peer_timeout_s
        with self.lock:
            for a in [a for a, (_, t) in self.peers.items() if t < t0]:
                del self.peers[a]

    def live_peers(self) -> list[tuple[str, int]]:
        t0 = time.monotonic() - self.peer_timeout_s
        with self.lock:
            return sorted(a for a, (_, t) in self.peers.items() if t >= t0)

    def send(self, msg, to: tuple[str, int] | None = None) -> None:
        """``msg`` to ``to``, or to every target and every live peer (packed, sequence number and
        signature, and the destinations taken under the lock; the datagrams sent outside it)."""
        with self.lock:
            buf = msg.pack(self.mav)
            if to is not None:
                dests = [(to, self.peers.get(to, (self.sock, 0.0))[0])]
            else:
                t0 = time.monotonic() - self.peer_timeout_s
                dests = self.targets + [(a, s) for a, (s, t) in self.peers.items()
                                        if t >= t0 and a not in self._target_addrs]
            self.sent += 1
        for d, sock in dests:
            try:
                sock.sendto(buf, d)
            except OSError as e:    # nobody listening on that port (ICMP unreachable), or closed: counted
                self.send_errors += 1
                self.last_send_error = f"{d[0]}:{d[1]}: {e.strerror or e}"

    def close(self) -> None:
        for sock in self.sockets:
            try:
                sock.close()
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
    """Streams on simulated time (``DEFAULT_RATES_HZ``, changed by SET_MESSAGE_INTERVAL).  The stream
    table belongs to the simulation thread (module docstring): ``set_interval``, ``once`` and
    ``tick`` run there only."""

    def __init__(self, ep: "Endpoint"):
        self.ep = ep
        self.interval_s = {k: 1.0 / v for k, v in DEFAULT_RATES_HZ.items()}
        self.next_t = {k: 0.0 for k in DEFAULT_RATES_HZ}
        self.once: set[int] = set()         # REQUEST_MESSAGE: sent at the next tick
        self.builders = self._builders()    # message id -> the method that makes it (never changed)
        self._text_lock = threading.Lock()
        self._text_id = 0                   # STATUSTEXT id of the last chunked text
        self._v_prev: tuple[float, float, float, float] | None = None      # t, vn, ve, vd: ground truth's acceleration
        self._acc_ned = (0.0, 0.0, 0.0)

    def min_interval_s(self) -> float:
        """The shortest interval a stream can have: telemetry goes out once per guidance step."""
        return self.ep.tick_s

    def set_interval(self, msg_id: int, interval_us: float) -> tuple[int, str | None]:
        """SET_MESSAGE_INTERVAL (simulation thread): -1 off, 0 the default, > 0 that interval if it is
        not shorter than one guidance step (faster is DENIED, said so: a rate it would not keep is
        not ACCEPTED).  Returns (MAV_RESULT, why)."""
        if msg_id not in self.builders:
            return mavlink.MAV_RESULT_UNSUPPORTED, None
        self.ep.records.note("message_interval_requests", (round(self.ep.t, 3), msg_id, interval_us))
        if interval_us == -1:
            self.interval_s.pop(msg_id, None)
        elif interval_us == 0:
            rate = DEFAULT_RATES_HZ.get(msg_id)
            if rate:
                self.interval_s[msg_id] = 1.0 / rate
            else:
                self.interval_s.pop(msg_id, None)
        elif interval_us > 0:
            lo = self.min_interval_s()
            if interval_us * 1e-6 < lo - 1e-9:
                return mavlink.MAV_RESULT_DENIED, (f"Message {msg_id}: {1e6 / interval_us:g} Hz is faster than "
                                                   f"the {1.0 / lo:g} Hz telemetry")
            self.interval_s[msg_id] = interval_us * 1e-6
        else:
            return mavlink.MAV_RESULT_DENIED, f"Message {msg_id}: interval {interval_us:g} us (-1, 0 or > 0)"
        self.next_t.setdefault(msg_id, 0.0)
        return mavlink.MAV_RESULT_ACCEPTED, None

    def interval_us(self, msg_id: int) -> int:
        """GET_MESSAGE_INTERVAL's answer: the interval, -1 not streamed, 0 not available (MAVLink)."""
        if msg_id not in self.builders:
            return 0
        dt = self.interval_s.get(msg_id)
        return -1 if dt is None else int(round(dt * 1e6))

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
            MAVLINK_MSG_ID_PROTOCOL_VERSION: self.protocol_version,
            mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: self.hil_state_quaternion,
        }

    def tick(self, t: float) -> None:
        b = self.builders
        self._acceleration(t)
        once, self.once = self.once, set()
        for mid in once:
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
        return mavlink.MAVLink_sys_status_message(SENSORS, SENSORS, health, 250, _field(v, 1000.0, 0, 65534),
                                                  _field(a, 100.0, *I16), rem, 0, 0, 0, 0, 0, 0)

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

    def _down(self) -> float:
        """Down from home's ground, as PX4's estimate: 0 on the ground where the vehicle rests (its
        body origin may stand above the ground: a tailsitter's on its tail)."""
        return float(self.ep.x[2]) + self.ep.src.guidance.h_rest

    def _geo(self):
        x = self.ep.x
        return self.ep.geo.to_geo(float(x[0]), float(x[1]), self._down())

    def global_position(self):
        x, st = self.ep.x, self.ep.st
        lat, lon, alt = self._geo()
        hdg = int(round(math.degrees(st.yaw) * 100.0)) % 36000
        return mavlink.MAVLink_global_position_int_message(
            self._ms(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
            int(round(-self._down() * 1000.0)), *(_field(float(c), 100.0, *I16) for c in x[3:6]), hdg)

    def local_position(self):
        x = self.ep.x
        return mavlink.MAVLink_local_position_ned_message(self._ms(), float(x[0]), float(x[1]), self._down(),
                                                          float(x[3]), float(x[4]), float(x[5]))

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
        h = -self._down()
        return mavlink.MAVLink_altitude_message(self._ms() * 1000, alt, alt, h, h, alt, -1.0)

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
        cells = [_field(v / n, 1000.0, 0, 65534)] * n + [65535] * (10 - n)     # 65535: no cell
        return mavlink.MAVLink_battery_status_message(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                                      32767, cells[:10], _field(a, 100.0, *I16), int(round(used)),
                                                      int(self.ep.energy_hJ()), rem)

    def home_position(self):
        hn, he = self.ep.src.guidance.home_ne
        lat, lon, alt = self.ep.geo.to_geo(hn, he, 0.0)
        return mavlink.MAVLink_home_position_message(int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                     int(round(alt * 1000)), hn, he, 0.0,
                                                     [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self._ms() * 1000)

    def mission_current(self):
        ms = self.ep.missions
        seq, total, state = ms.progress()
        return mavlink.MAVLink_mission_current_message(seq, total, state, 0)

    def autopilot_version(self):
        return mavlink.MAVLink_autopilot_version_message(CAPABILITIES, (1 << 24) | (15 << 16) | (0 << 8) | 255,
                                                         0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                                         1000 + self.ep.instance, [0] * 18)

    def protocol_version(self):
        """PROTOCOL_VERSION (QGC asks at connect): MAVLink 2 (200), 1 and 2 accepted."""
        return MAVLink_protocol_version_message(200, 100, 200, [0] * 8, [0] * 8)

    def _acceleration(self, t: float) -> None:
        """The NED acceleration over the last guidance step (the ground truth's accelerometer)."""
        x = self.ep.x
        v = (t, float(x[3]), float(x[4]), float(x[5]))
        p = self._v_prev
        if p is not None and t > p[0]:
            dt = t - p[0]
            self._acc_ned = ((v[1] - p[1]) / dt, (v[2] - p[2]) / dt, (v[3] - p[3]) / dt)
        self._v_prev = v

    def hil_state_quaternion(self):
        """HIL_STATE_QUATERNION: the true state, as PX4 streams it from its simulator (MAVSDK's
        ground truth): attitude, rates, position (as GLOBAL_POSITION_INT's), velocity, airspeed,
        and the specific force in body axes in mG."""
        x, st = self.ep.x, self.ep.st
        lat, lon, alt = self._geo()
        w, qx, qy, qz = (float(v) for v in x[6:10])
        an, ae, ad = self._acc_ned
        fn, fe, fd = an, ae, ad - 9.80665               # specific force, NED
        # body = R^T f, R the body-to-NED rotation of q
        bx = (1 - 2 * (qy * qy + qz * qz)) * fn + 2 * (qx * qy + w * qz) * fe + 2 * (qx * qz - w * qy) * fd
        by = 2 * (qx * qy - w * qz) * fn + (1 - 2 * (qx * qx + qz * qz)) * fe + 2 * (qy * qz + w * qx) * fd
        bz = 2 * (qx * qz + w * qy) * fn + 2 * (qy * qz - w * qx) * fe + (1 - 2 * (qx * qx + qy * qy)) * fd
        mg = [_field(f, 1000.0 / 9.80665, *I16) for f in (bx, by, bz)]
        air = _field(st.airspeed, 100.0, *U16)          # NaN (a failed sensor): 0
        return mavlink.MAVLink_hil_state_quaternion_message(
            self._ms() * 1000, [w, qx, qy, qz], float(x[10]), float(x[11]), float(x[12]),
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
            *(_field(float(v), 100.0, *I16) for v in x[3:6]), air, air, *mg)

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT; a text longer than 50 characters in MAVLink 2 chunks (one ``id``, ``chunk_seq``
        0, 1, ...; the last chunk shorter than 50, an empty one if need be, ends it).  Any thread."""
        data = text.encode()[:50 * STATUSTEXT_CHUNKS_MAX - 1]
        if len(data) <= 50:
            self.ep.link.send(mavlink.MAVLink_statustext_message(severity, data))
            return
        with self._text_lock:
            self._text_id = self._text_id % 65535 + 1
            tid = self._text_id
        for k in range(len(data) // 50 + 1):
            self.ep.link.send(mavlink.MAVLink_statustext_message(severity, data[50 * k:50 * k + 50], tid, k))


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


class Refused(Exception):
    """A command refused for a value it carries (DENIED, the message said in a STATUSTEXT)."""


class CommandServer:
    """COMMAND_LONG / COMMAND_INT and SET_MODE (module docstring): the receive thread checks the
    target and posts a known command to the simulation thread, which executes and acknowledges it;
    an unknown one is acked UNSUPPORTED at once."""

    KNOWN = {mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL,
             mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
             mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION, mavlink.MAV_CMD_INJECT_FAILURE,
             mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_VTOL_TAKEOFF,
             mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_NAV_VTOL_LAND, mavlink.MAV_CMD_DO_SET_MODE,
             mavlink.MAV_CMD_DO_VTOL_TRANSITION, mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_DO_CHANGE_SPEED,
             mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_CMD_MISSION_START, mavlink.MAV_CMD_DO_SET_MISSION_CURRENT,
             mavlink.MAV_CMD_DO_ORBIT, mavlink.MAV_CMD_DO_SET_HOME, MAV_CMD_DO_FIGURE_EIGHT}

    def __init__(self, ep: "Endpoint"):
        self.ep = ep

    def ack(self, c: _Cmd, result: int, why: str | None = None) -> None:
        if why:
            self.ep.telemetry.statustext(mavlink.MAV_SEVERITY_CRITICAL if result != 0 else mavlink.MAV_SEVERITY_INFO,
                                         why)
        if result in (mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED):
            self.ep.records.add("denied")
        self.ep.link.send(mavlink.MAVLink_command_ack_message(c.command, result, 0, 0, c.src[0], c.src[1]))

    def receive(self, msg, addr) -> None:
        """Receive thread: COMMAND_LONG, COMMAND_INT, SET_MODE (as PX4: a DO_SET_MODE, acked so)."""
        t = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if t == "SET_MODE":
            if msg.target_system != self.ep.system_id:
                return
            c = _Cmd(mavlink.MAV_CMD_DO_SET_MODE, (float(msg.base_mode), float((msg.custom_mode >> 16) & 0xFF),
                                                    float((msg.custom_mode >> 24) & 0xFF), 0.0, 0.0, 0.0, 0.0),
                     None, 0.0, 0.0, 0.0, src)
        else:
            if msg.target_system not in (0, self.ep.system_id) or msg.target_component not in (0, COMP_ID):
                return
            p = (msg.param1, msg.param2, msg.param3, msg.param4)
            if t == "COMMAND_LONG":
                c = _Cmd(msg.command, p + (msg.param5, msg.param6, msg.param7), None, msg.param5, msg.param6,
                         msg.param7, src)
            else:
                c = _Cmd(msg.command, p, msg.frame, msg.x, msg.y, msg.z, src)
        self.ep.records.add("commands")
        if c.command not in self.KNOWN:
            self.ep.records.add("unsupported")
            self.ack(c, mavlink.MAV_RESULT_UNSUPPORTED, f"Command {c.command} not supported")
        elif not self.ep.post(lambda src_, st, c=c: self.run(src_, st, c)):
            self.ack(c, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)       # the inbox is full: try again

    def run(self, src, st: NavState, c: _Cmd) -> None:
        """Simulation thread: execute ``c`` and acknowledge it (a refusal with a STATUSTEXT saying why)."""
        try:
            out = self.execute(src, st, c)
        except Refused as e:
            out = str(e)
        except Exception as e:             # a command must never stop the simulation
            self.ep.records.note("handler_errors", f"command {c.command}: {type(e).__name__}: {e}")
            out = f"Command {c.command} failed: {type(e).__name__}: {e}"
        if out == "#":                  # acknowledged by the command itself
            return
        if isinstance(out, tuple):
            self.ack(c, *out)
        elif out is None:
            self.ack(c, mavlink.MAV_RESULT_ACCEPTED)
        elif out.startswith("!"):
            self.ack(c, mavlink.MAV_RESULT_UNSUPPORTED, out[1:])
        else:
            result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED if "not ready" in out else mavlink.MAV_RESULT_DENIED
            self.ack(c, result, out)

    def execute(self, src, st: NavState, c: _Cmd) -> str | tuple | None:
        """None: accepted; a message: refused (``!``: unsupported); a tuple: (MAV_RESULT, message)."""
        g = src.guidance
        tel = self.ep.telemetry
        p = c.params
        cmd = c.command
        if cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            return tel.set_interval(int(_finite(p[0], -1)), _finite(p[1], -2.0))
        if cmd == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(_finite(p[0], -1))
            self.ack(c, mavlink.MAV_RESULT_ACCEPTED)     # then the answer, as PX4
            self.ep.link.send(mavlink.MAVLink_message_interval_message(max(0, min(65535, mid)), tel.interval_us(mid)))
            return "#"
        if cmd in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                   mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION):
            mid = {mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                   mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION: MAVLINK_MSG_ID_PROTOCOL_VERSION}.get(
                cmd, int(_finite(p[0], -1)))
            if mid not in tel.builders:
                return mavlink.MAV_RESULT_UNSUPPORTED, None
            tel.once.add(mid)                   # sent at this step's tick, after the ack
            return None
        if cmd == mavlink.MAV_CMD_INJECT_FAILURE:
            return self.inject_failure(c)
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
            if p[0] not in (3.0, 4.0):
                return f"Transition denied: state {p[0]} is neither 3 (MC) nor 4 (FW)"
            return g.transition(st, FW if p[0] == 4.0 else MC)
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            return g.change_speed(int(_finite(p[0], 1)), _finite(p[1], -1.0))
        if cmd == mavlink.MAV_CMD_DO_REPOSITION:
            return self.reposition(g, st, c)
        if cmd == mavlink.MAV_CMD_DO_ORBIT:
            return self.orbit(g, st, c)
        if cmd == mavlink.MAV_CMD_DO_SET_HOME:
            return self.set_home(g, st, c)
        if cmd == MAV_CMD_DO_FIGURE_EIGHT:
            n, e, h = self._position(g, c)
            if n is None:
                return "Figure-eight denied: no centre"
            return g.figure_eight(st, n, e, h, p[0], p[1], p[3])
        return f"!Command {cmd} not supported"

    def inject_failure(self, c: _Cmd) -> str | tuple | None:
        if int(self.ep.params["SYS_FAILURE_EN"]) != 1:
            return "Failure injection disabled (SYS_FAILURE_EN 0)"
        unit, ftype = int(_finite(c.params[0], -1)), int(_finite(c.params[1], -1))
        if unit == mavlink.FAILURE_UNIT_SENSOR_AIRSPEED and ftype in (mavlink.FAILURE_TYPE_OK, mavlink.FAILURE_TYPE_OFF,
                                                                      mavlink.FAILURE_TYPE_WRONG,
                                                                      mavlink.FAILURE_TYPE_STUCK):
            self.ep.failures["airspeed"] = ftype != mavlink.FAILURE_TYPE_OK
            return (mavlink.MAV_RESULT_ACCEPTED,
                    "Airspeed sensor failure: invalid" if ftype else "Airspeed sensor restored")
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
                return (mavlink.MAV_RESULT_ACCEPTED, f"{'Motor' if motor else 'Servo'} failure: "
                        f"{'all' if inst == 0 else acts[inst - 1]} {kinds[ftype]}")
        return f"!Failure unit {unit} type {ftype} not supported"

    def set_mode(self, g, st: NavState, p) -> str | None:
        """DO_SET_MODE (and SET_MODE): PX4's custom modes, main mode param2, sub mode param3; the
        AUTO modes are flown (PRECLAND as LAND, VTOL_TAKEOFF as TAKEOFF), the manual and offboard
        ones are refused, named."""
        main, sub = int(_finite(p[1], -1)), int(_finite(p[2], -1))
        if not int(_finite(p[0])) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return f"Mode change denied: base mode {int(_finite(p[0]))} without a custom (PX4) mode"
        if main != PX4_MAIN_AUTO:
            return (f"Mode change denied: {PX4_MAIN_NAMES.get(main, f'main mode {main}')} is not flown by the "
                    f"built-in autopilot (AUTO modes only)")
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
        return g.takeoff(st)

    def _position(self, g, c: _Cmd) -> tuple[float | None, float | None, float | None]:
        """A command's position: (north, east) m from home and height (the guidance's) to go to;
        None where not set (MAVLink: NaN, INT32_MAX in COMMAND_INT; lat = lon = 0 too).  A value
        set but impossible (inf, a latitude beyond 90 deg, an altitude beyond ``ALT_LIMIT_M`` of
        home) raises :class:`Refused`: it is not taken as "not set", nor flown to."""
        if c.frame is None:
            lat, lon, alt, frame = c.x, c.y, c.z, mavlink.MAV_FRAME_GLOBAL
        else:
            unset = c.x == INT32_MAX or c.y == INT32_MAX
            lat, lon, alt, frame = (math.nan if unset else c.x * 1e-7), (math.nan if unset else c.y * 1e-7), c.z, c.frame
        if math.isnan(alt):
            h = None
        elif frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            h = g.h_rest + alt
        else:
            h = alt - self.ep.geo.alt0_m + g.h_rest     # AMSL: home's ground is alt0 (telemetry's too)
        if h is not None and not abs(h - g.h_rest) <= ALT_LIMIT_M:
            raise Refused(f"Command {c.command} denied: altitude {alt:g} m is not within {ALT_LIMIT_M:g} m of home")
        if math.isnan(lat) or math.isnan(lon) or (lat == 0 and lon == 0):
            return None, None, h
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise Refused(f"Command {c.command} denied: position {lat:g}, {lon:g} deg out of range")
        n, e = self.ep.geo.to_ned(lat, lon)
        return n, e, h

    def reposition(self, g, st: NavState, c: _Cmd) -> str | None:
        """DO_REPOSITION as PX4: a position and/or an altitude; neither (QGC's Pause): hold here;
        an altitude only (QGC's Change Altitude): here, at that altitude."""
        n, e, h = self._position(g, c)
        if n is None:
            if h is None:
                if not g.armed or g.landed == "ON_GROUND":
                    return "Reposition denied: not flying"
                return g.set_mode_hold(st)
            return g.change_altitude(st, h)
        speed = c.params[0] if math.isfinite(c.params[0]) and c.params[0] > 0 else None
        return g.reposition(st, n, e, h, speed)

    def orbit(self, g, st: NavState, c: _Cmd) -> str | None:
        """DO_ORBIT (MAVSDK ``do_orbit``): radius p1 (NaN: ``NAV_LOITER_RAD`` wing-borne, 10 m in
        hover), speed p2 (NaN: 2 m/s), yaw behaviour p3 (the vehicle's own), p4 the angle in rad (0 or
        NaN: for ever), the centre (unset: here), the altitude (NaN: this one)."""
        p = c.params
        n, e, h = self._position(g, c)
        for k in (0, 1, 3):
            if math.isinf(p[k]):
                raise Refused(f"Orbit denied: param{k + 1} is infinite (NaN: the default)")
        fw = g.vtol in (FW, TO_FW)
        radius = p[0] if math.isfinite(p[0]) and p[0] != 0 else (g.params["NAV_LOITER_RAD"] if fw else 10.0)
        speed = p[1] if math.isfinite(p[1]) and p[1] > 0 else 2.0
        angle = p[3] if math.isfinite(p[3]) and p[3] > 0 else None
        if n is None:
            n, e = st.n, st.e
        return g.orbit(st, n, e, st.h if h is None else h, radius, speed, angle)

    def set_home(self, g, st: NavState, c: _Cmd) -> str | None:
        """DO_SET_HOME: p1 = 1 here, else the given position: the point a return flies to and
        HOME_POSITION reports (horizontally; relative altitudes stay those of the ground it rests on)."""
        if c.params[0] == 1.0:
            g.home_ne = (st.n, st.e)
        else:
            n, e, _ = self._position(g, c)
            if n is None:
                return "Set home denied: no position"
            g.home_ne = (n, e)
        self.ep.telemetry.once.add(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        return None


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
        self.current_seq = 0                # the runner's current item, published for downloads (under the lock)
        self.reached_sent = 0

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
            if msg.count > MAX_MISSION_ITEMS:           # PX4: more than its storage holds
                self.upload = None
                self.ep.telemetry.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Mission of {msg.count} items: "
                                             f"at most {MAX_MISSION_ITEMS}")
                self._ack(src, mavlink.MAV_MISSION_NO_SPACE)
                return
            self.upload = {"count": msg.count, "items": {}, "next": 0, "src": src,
                           "t": time.monotonic(), "tries": 0}
            self._request(0)
        elif t == "MISSION_ITEM_INT" and self.upload is not None:
            up = self.upload
            if msg.seq != up["next"]:
                self._request(up["next"])           # out of order or repeated: ask again for the one needed
                return
            it = Item(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                      msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z, mtype)
            why = check_item_result(it)
            if why is not None:             # refused at once, named (PX4 too): the old mission stays
                self.upload = None
                self._reject(up["src"], *why)
                return
            up["items"][msg.seq] = it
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
            self.ep.records.add("downloads")
            with self.lock:
                n = len(self.items)
            self.ep.link.send(mavlink.MAVLink_mission_count_message(src[0], src[1], n, 0))
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            with self.lock:
                items, current = self.items, self.current_seq
            if not 0 <= msg.seq < len(items):
                self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)
                return
            it = items[msg.seq]
            cur = 1 if it.seq == current else 0
            self.ep.link.send(mavlink.MAVLink_mission_item_int_message(
                src[0], src[1], it.seq, it.frame, it.command, cur, it.autocontinue, it.param1, it.param2,
                it.param3, it.param4, it.x, it.y, it.z, 0))
        elif t == "MISSION_ACK":
            pass                                    # the end of a download
        elif t == "MISSION_CLEAR_ALL":
            if mtype not in (0, mavlink.MAV_MISSION_TYPE_ALL):     # no fence or rally points are kept
                self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mtype)
                return
            self.upload = None
            self._install([], src, mtype)
        elif t == "MISSION_SET_CURRENT":
            why = self.set_current(msg.seq)
            if why is not None:
                self.ep.telemetry.statustext(mavlink.MAV_SEVERITY_WARNING, why)
            self.ep.post(lambda src_, st: self.ep.telemetry.once.add(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT))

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

    def _reject(self, src, result: int, why: str) -> None:
        self.ep.records.add("rejected")
        self.ep.telemetry.statustext(mavlink.MAV_SEVERITY_CRITICAL, why)
        self._ack(src, result)

    def _install(self, items: list[Item], src, mission_type: int = 0) -> None:
        for it in items:
            why = check_item_result(it)
            if why is not None:
                self._reject(src, *why)
                return
        runner = MissionRunner(items, self.ep.geo.to_ned, self.ep.geo.alt0_m) if items else None
        with self.lock:
            self.items = items
            self.pending = runner if runner is not None else None
        self.ep.records.add("uploads")
        self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mission_type)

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
        if r.current != self.current_seq:
            with self.lock:
                self.current_seq = r.current
        while self.reached_sent < len(r.reached):
            self.ep.link.send(mavlink.MAVLink_mission_item_reached_message(r.reached[self.reached_sent]))
            self.reached_sent += 1
            self.ep.telemetry.once.add(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT)


# --- parameters ------------------------------------------------------------------------------------------
class ParamServer:
    """PARAM_REQUEST_LIST / _READ, PARAM_SET: REAL32 as floats, INT32 byte-wise in the float (PX4).
    Requests to component 0 (all) or 1 only; ``_HASH_CHECK`` read as PX4 answers it."""

    HASH_PARAM = "_HASH_CHECK"

    def __init__(self, ep: "Endpoint"):
        self.ep = ep
        self.counts = {"reads": 0, "sets": 0, "lists": 0, "refused": 0}     # the receive thread's own

    def _value(self, name: str):
        params: ParamTable = self.ep.params
        v = params[name]
        kind = params.kind(name)
        if kind == INT32:
            wire = struct.unpack("<f", struct.pack("<i", int(v)))[0]
        else:
            wire = v
        return mavlink.MAVLink_param_value_message(name.encode(), wire, kind, len(params), params.index(name))

    def _hash(self):
        """PARAM_VALUE ``_HASH_CHECK``: UINT32 in the float's bytes, index -1 (PX4's mavlink_parameters:
        65535 in the uint16 field)."""
        params: ParamTable = self.ep.params
        wire = struct.unpack("<f", struct.pack("<I", params.hash_check()))[0]
        return mavlink.MAVLink_param_value_message(self.HASH_PARAM.encode(), wire, mavlink.MAV_PARAM_TYPE_UINT32,
                                                   len(params), 65535)

    def _error(self, msg, name: str, code: int) -> None:
        self.counts["refused"] += 1
        self.ep.link.send(mavlink.MAVLink_param_error_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                               name.encode(), -1, code))

    @staticmethod
    def _name(msg) -> str:
        pid = msg.param_id
        return (pid if isinstance(pid, str) else pid.decode(errors="replace")).rstrip("\x00")

    def receive(self, msg, addr) -> None:
        t = msg.get_type()
        if msg.target_system not in (0, self.ep.system_id) or msg.target_component not in (0, COMP_ID):
            return                  # another component's parameters (a camera, a gimbal): not ours to answer
        params: ParamTable = self.ep.params
        if t == "PARAM_REQUEST_LIST":
            self.counts["lists"] += 1
            for k, name in enumerate(params.names):
                self.ep.link.send(self._value(name))
                if k % 20 == 19:
                    time.sleep(0.002)         # a burst a GCS's socket buffer takes
        elif t == "PARAM_REQUEST_READ":
            self.counts["reads"] += 1
            name = self._name(msg)
            if msg.param_index >= 0:
                if msg.param_index < len(params):
                    self.ep.link.send(self._value(params.names[msg.param_index]))
                return
            if name == self.HASH_PARAM:
                self.ep.link.send(self._hash())
            elif params.get(name) is not None:
                self.ep.link.send(self._value(name))
            else:
                self._error(msg, name, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
        elif t == "PARAM_SET":
            self.counts["sets"] += 1
            name = self._name(msg)
            if params.get(name) is None:        # PARAM_ERROR: MAVSDK fails the set at once (no 3 s of retries)
                self.ep.telemetry.statustext(mavlink.MAV_SEVERITY_WARNING, f"Parameter {name} unknown")
                self._error(msg, name, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
                return
            if params.kind(name) == INT32:
                value = float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
            else:
                value = msg.param_value
            # PX4 sets a value outside the documented range (its ranges are the ground station's
            # metadata) and answers with it; a value that is not a number it cannot store is refused
            why = params.set(name, value, enforce_range=False)
            if why is not None:
                self.ep.telemetry.statustext(mavlink.MAV_SEVERITY_WARNING, why)
                self._error(msg, name, mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE)
                return
            params.user_set.add(name)
            if not params.in_range(name, params[name]):
                self.ep.telemetry.statustext(mavlink.MAV_SEVERITY_WARNING, params.range_text(name, params[name]))
            self.ep.link.send(self._value(name))      # the value now set


# --- the endpoint ----------------------------------------------------------------------------------------
@dataclass
class EndpointConfig:
    instance: int = 0
    home: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    extra: list[tuple[str, int]] = field(default_factory=list)
    bind_host: str = "127.0.0.1"
    api_port: int | None = None             # default 14540 + instance
    gcs_port: int | None = GCS_PORT         # where the GCS link sends (QGC listens on 14550)
    gcs_local_port: int | None = -1         # the GCS link's own port; -1: PX4's 18570 + instance; None: none
    signing_key: bytes | None = None
    peer_timeout_s: float = 5.0             # a peer silent this long (wall time) gets no more telemetry


class Endpoint:
    """The vehicle on MAVLink (module docstring). ``start`` opens the sockets and the receive thread."""

    def __init__(self, cfg: EndpointConfig, params: ParamTable):
        self.cfg = cfg
        self.params = params
        self.instance = cfg.instance
        self.system_id = cfg.instance + 1
        self.geo = Geo(*cfg.home)
        self.failures: dict[str, bool] = {}
        self.records = Records()
        self.inbox: queue.Queue[Callable] = queue.Queue(maxsize=INBOX_MAX)
        self.telemetry = TelemetryServer(self)
        self.commands = CommandServer(self)
        self.missions = MissionServer(self)
        self.param_server = ParamServer(self)
        self.link: Link | None = None
        self.src = None
        self.x = None
        self.st: NavState | None = None
        self.t = 0.0
        self.tick_s = 0.04                  # the guidance step: the telemetry's shortest interval
        self._stop = threading.Event()
        self.thread: threading.Thread | None = None
        self.events_sent = 0
        self._handlers = self._handler_table()

    def targets(self) -> list[tuple[str, int]]:
        return self._api_targets() + ([("127.0.0.1", self.cfg.gcs_port)] if self.cfg.gcs_port else [])

    def _api_targets(self) -> list[tuple[str, int]]:
        return [("127.0.0.1", self.cfg.api_port or API_BASE_PORT + self.instance)] + list(self.cfg.extra)

    def gcs_bind(self) -> tuple[str, int] | None:
        port = self.cfg.gcs_local_port
        if port is None:
            return None
        return self.cfg.bind_host, GCS_LOCAL_BASE_PORT + self.instance if port == -1 else port

    def start(self, src, x) -> None:
        self.src, self.x = src, x
        self.st = src.nav
        guidance = getattr(src, "guidance", None)
        if guidance is not None:
            self.tick_s = guidance.period_s
        self.link = Link(self.system_id, self._api_targets(), self.cfg.bind_host, self.cfg.signing_key,
                         ("127.0.0.1", self.cfg.gcs_port) if self.cfg.gcs_port else None, self.gcs_bind(),
                         self.cfg.peer_timeout_s)
        self.thread = threading.Thread(target=self._receive, name="mavlink-endpoint", daemon=True)
        self.thread.start()

    def post(self, fn: Callable) -> bool:
        """Receive thread: run ``fn(src, st)`` in the simulation thread at its next guidance step;
        False when the inbox is full (the request is refused, not queued without bound)."""
        try:
            self.inbox.put_nowait(fn)
            return True
        except queue.Full:
            self.records.add("inbox_full")
            return False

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

    def _handler_table(self) -> dict:
        handlers = {"COMMAND_LONG": self.commands.receive, "COMMAND_INT": self.commands.receive,
                    "SET_MODE": self.commands.receive}
        for t in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
                  "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT"):
            handlers[t] = self.missions.receive
        for t in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            handlers[t] = self.param_server.receive
        return handlers

    def _receive(self) -> None:
        link = self.link
        socks = link.sockets
        last_expiry = time.monotonic()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select(socks, [], [], 0.05)
            except (OSError, ValueError):
                return              # closed
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                self.datagram(data, addr, sock)
            self.missions.poll()
            if time.monotonic() - last_expiry > 0.5:
                link.expire()
                last_expiry = time.monotonic()

    def datagram(self, data: bytes, addr: tuple[str, int], sock: socket.socket | None = None) -> None:
        """Receive thread: one datagram from ``addr`` (a whole number of MAVLink frames): parsed,
        its sender a peer if any message in it is valid (and signed, with signing), each message
        answered.  Never raises."""
        link = self.link
        mav = link.rx_mav
        if len(mav.buf) > mav.buf_index:    # a datagram is whole: what a truncated one left is dropped
            link.bad += 1
        mav.buf, mav.buf_index = bytearray(), 0
        mav.expected_length, mav.have_prefix_error = mavlink.HEADER_LEN_V1 + 2, False
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:           # a malformed packet: counted, never fatal
            link.bad += 1
            return
        good = [m for m in msgs if m.get_type() != "BAD_DATA"]
        link.bad += len(msgs) - len(good)
        if not good:
            return                  # nothing valid (or nothing signed): not a peer, not answered
        link.heard(addr, sock or link.sock)
        for m in good:
            link.received += 1
            h = self._handlers.get(m.get_type())
            if h is None:
                if m.get_type() == "PING" and m.target_system == 0:
                    link.send(mavlink.MAVLink_ping_message(m.time_usec, m.seq, m.get_srcSystem(),
                                                           m.get_srcComponent()), to=addr)
                continue
            try:
                h(m, addr)
            except Exception as e:      # a handler's bug must not stop the endpoint: counted, the last kept
                link.bad += 1
                self.records.note("handler_errors", f"{m.get_type()}: {type(e).__name__}: {e}")

    # --- simulation thread ---
    def apply_commands(self, src, st: NavState) -> None:
        """The inbox, drained (what was posted before this step; a closure's error is kept, never raised)."""
        self.st = st
        self.t = st.t
        self.missions.apply(src.guidance, st)
        for _ in range(self.inbox.qsize()):
            try:
                fn = self.inbox.get_nowait()
            except queue.Empty:
                break
            try:
                fn(src, st)
            except Exception as e:
                self.records.note("handler_errors", f"posted: {type(e).__name__}: {e}")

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
        r = self.records
        out = {"system_id": self.system_id, "port": link.port if link else None,
               "gcs_port": link.gcs_port if link else None,
               "gcs_port_error": link.gcs_error if link else None,
               "targets": [f"{h}:{p}" for h, p in self.targets()],
               "sent": link.sent if link else 0, "received": link.received if link else 0,
               "bad_packets": link.bad if link else 0, "peers": len(link.live_peers()) if link else 0,
               "peers_dropped": link.peers_dropped if link else 0,
               "send_errors": link.send_errors if link else 0, "last_send_error": link.last_send_error if link else None,
               "handler_errors": r.entries("handler_errors")[-10:], "handler_error_count": r.get("handler_errors"),
               "message_interval_requests": r.entries("message_interval_requests"),
               "message_interval_request_count": r.get("message_interval_requests"),
               "inbox_full": r.get("inbox_full")}
        for k in ("commands", "unsupported", "denied", "uploads", "rejected", "downloads"):
            out[k] = r.get(k)
        out.update({f"param_{k}": v for k, v in self.param_server.counts.items()})
        return out
