"""MAVLink 2 at the simulator boundary: the one module that knows PX4's units and wire formats.

Everything inside vtol-sitl is SI and NED/FRD; here it becomes what PX4's ``simulator_mavlink``
reads (``SimulatorMavlink.cpp``): gauss, hPa, degC, degE7, mm, cm/s, cdeg, mG, UNIX µs.

The hot path (one HIL_SENSOR out, one HIL_ACTUATOR_CONTROLS in per lockstep exchange) packs
and parses frames by hand with precompiled ``struct`` formats: pymavlink's generic
``pack``/``parse_buffer`` cost 18 µs and 32 µs per message here (no ``fastcrc``), which alone
would cap the bridge below 20x real time.  The checksum is MAVLink's CRC-16/MCRF4XX (X.25),
computed by the C ``binascii.crc_hqx`` (CRC-CCITT, the same polynomial unreflected) on
bit-reversed bytes.  Wire layouts and ``CRC_EXTRA`` come from pymavlink's ``common`` dialect at
import; ``tests/test_bridge.py`` checks pymavlink decodes every frame this module writes.
"""
from __future__ import annotations

import binascii
import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as _dialect

MAGIC_V2 = 0xFD
MAGIC_V1 = 0xFE
_INCOMPAT_SIGNED = 0x01
_SIGNATURE_LEN = 13

MSG_HEARTBEAT = 0
MSG_COMMAND_LONG = 76
MSG_COMMAND_ACK = 77
MSG_HIL_ACTUATOR_CONTROLS = 93
MSG_HIL_SENSOR = 107
MSG_HIL_GPS = 113
MSG_HIL_STATE_QUATERNION = 115

MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_UNSUPPORTED = 3
MAV_MODE_FLAG_SAFETY_ARMED = 128

# HIL_SENSOR fields_updated groups, each read all-or-nothing by PX4
FIELDS_ACCEL = 0x7
FIELDS_GYRO = 0x38
FIELDS_MAG = 0x1C0
FIELDS_BARO = 0x1A00          # abs_pressure, pressure_alt, temperature (bits 9, 11, 12)
FIELDS_DIFF_PRESSURE = 0x400

G0_M_S2 = 9.80665             # for HIL_STATE_QUATERNION's mG
GAUSS_PER_TESLA = 1e4
HPA_PER_PA = 1e-2
KELVIN_0C = 273.15

CRC_EXTRA: dict[int, int] = {i: c.crc_extra for i, c in _dialect.mavlink_map.items()}

_HIL_SENSOR = struct.Struct("<Q13fIB")
_HIL_GPS = struct.Struct("<Q3i3H3hHBBBH")
_HIL_STATE_Q = struct.Struct("<Q7f3i3h2H3h")
_HEARTBEAT = struct.Struct("<IBBBBB")
_COMMAND_ACK = struct.Struct("<HBBiBB")
_ACTUATOR_CONTROLS = struct.Struct("<QQ16fB")
_COMMAND_LONG = struct.Struct("<7fHBBB")
_HEADER_V2 = struct.Struct("<BBBBBBBHB")   # magic len incompat compat seq sys comp msgid(lo16) msgid(hi8)

_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


_REV8_EXTRA = [bytes((_REV8[i],)) for i in range(256)]


def x25_crc(data: bytes, crc_extra: int) -> int:
    """MAVLink's checksum: CRC-16/MCRF4XX (reflected 0x1021, init 0xFFFF) of ``data`` + CRC_EXTRA."""
    c = binascii.crc_hqx(_REV8_EXTRA[crc_extra], binascii.crc_hqx(data.translate(_REV8), 0xFFFF))
    return (_REV8[c & 0xFF] << 8) | _REV8[c >> 8]


def _sat(v: float, lo: int, hi: int) -> int:
    """Round to an integer field, saturating instead of overflowing the wire type."""
    if math.isnan(v):
        return 0
    return lo if v <= lo else (hi if v >= hi else round(v))


class Encoder:
    """Builds MAVLink 2 frames from SI values; one sequence counter per link."""

    def __init__(self, system_id: int = 1, component_id: int = 51):
        self.system_id, self.component_id = system_id, component_id
        self.seq = 0

    def frame(self, msg_id: int, payload: bytes) -> bytes:
        """A complete unsigned MAVLink 2 frame (payload trailing zeros truncated, as the spec asks)."""
        payload = payload.rstrip(b"\0") or b"\0"
        hdr = _HEADER_V2.pack(MAGIC_V2, len(payload), 0, 0, self.seq, self.system_id, self.component_id,
                              msg_id & 0xFFFF, msg_id >> 16)
        self.seq = (self.seq + 1) & 0xFF
        frame = hdr + payload
        return frame + x25_crc(frame[1:], CRC_EXTRA[msg_id]).to_bytes(2, "little")

    def hil_sensor(self, time_us: int, accel_m_s2, gyro_rad_s, mag_T, abs_pressure_pa: float,
                   diff_pressure_pa: float, temperature_K: float, fields: int, sensor_id: int = 0) -> bytes:
        """HIL_SENSOR: accel = specific force FRD m/s², gyro FRD rad/s, mag FRD tesla, pressures Pa."""
        return self.frame(MSG_HIL_SENSOR, _HIL_SENSOR.pack(
            time_us, accel_m_s2[0], accel_m_s2[1], accel_m_s2[2], gyro_rad_s[0], gyro_rad_s[1], gyro_rad_s[2],
            mag_T[0] * GAUSS_PER_TESLA, mag_T[1] * GAUSS_PER_TESLA, mag_T[2] * GAUSS_PER_TESLA,
            abs_pressure_pa * HPA_PER_PA, diff_pressure_pa * HPA_PER_PA, 0.0, temperature_K - KELVIN_0C,
            fields, sensor_id))

    def hil_gps(self, time_unix_us: int, lat_deg: float, lon_deg: float, alt_msl_m: float, eph_m: float,
                epv_m: float, vel_ned_m_s, satellites: int, fix_type: int = 3, gps_id: int = 0) -> bytes:
        """HIL_GPS from degrees, metres and m/s (course over ground derived from the velocity)."""
        vn, ve, vd = vel_ned_m_s
        ground = math.hypot(vn, ve)
        cog = 65535 if ground < 0.01 else _sat(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0, 0, 35999)
        return self.frame(MSG_HIL_GPS, _HIL_GPS.pack(
            time_unix_us, _sat(lat_deg * 1e7, -900000000, 900000000), _sat(lon_deg * 1e7, -1800000000, 1800000000),
            _sat(alt_msl_m * 1e3, -2**31, 2**31 - 1), _sat(eph_m * 100.0, 0, 65534), _sat(epv_m * 100.0, 0, 65534),
            _sat(ground * 100.0, 0, 65534), _sat(vn * 100.0, -32768, 32767), _sat(ve * 100.0, -32768, 32767),
            _sat(vd * 100.0, -32768, 32767), cog, fix_type, satellites, gps_id, 0))

    def hil_state_quaternion(self, time_us: int, q_wxyz, rates_rad_s, lat_deg: float, lon_deg: float,
                             alt_msl_m: float, vel_ned_m_s, ias_m_s: float, tas_m_s: float, sf_m_s2) -> bytes:
        """HIL_STATE_QUATERNION (ground truth): q FRD->NED, specific force in mG."""
        mg = 1000.0 / G0_M_S2
        return self.frame(MSG_HIL_STATE_QUATERNION, _HIL_STATE_Q.pack(
            time_us, q_wxyz[0], q_wxyz[1], q_wxyz[2], q_wxyz[3], rates_rad_s[0], rates_rad_s[1], rates_rad_s[2],
            _sat(lat_deg * 1e7, -900000000, 900000000), _sat(lon_deg * 1e7, -1800000000, 1800000000),
            _sat(alt_msl_m * 1e3, -2**31, 2**31 - 1),
            *(_sat(v * 100.0, -32768, 32767) for v in vel_ned_m_s),
            _sat(ias_m_s * 100.0, 0, 65535), _sat(tas_m_s * 100.0, 0, 65535),
            *(_sat(a * mg, -32768, 32767) for a in sf_m_s2)))

    def heartbeat(self) -> bytes:
        """HEARTBEAT of a simulator: MAV_TYPE_GENERIC, MAV_AUTOPILOT_INVALID, MAV_STATE_ACTIVE."""
        return self.frame(MSG_HEARTBEAT, _HEARTBEAT.pack(0, 0, 8, 0, 4, 3))

    def command_ack(self, command: int, result: int, target_system: int, target_component: int) -> bytes:
        return self.frame(MSG_COMMAND_ACK, _COMMAND_ACK.pack(command, result, 0, 0, target_system, target_component))

    def hil_actuator_controls(self, time_us: int, controls, mode: int, flags: int = 1) -> bytes:
        """What PX4 sends (for stand-in autopilots in tests and benchmarks)."""
        return self.frame(MSG_HIL_ACTUATOR_CONTROLS, _ACTUATOR_CONTROLS.pack(time_us, flags, *controls, mode))


@dataclass
class Frame:
    """One checked frame: ids, message id and its payload zero-padded to the full wire length."""
    msg_id: int
    system_id: int
    component_id: int
    payload: bytes


_FULL_LEN = {i: c.unpacker.size for i, c in _dialect.mavlink_map.items()}


class Parser:
    """Incremental MAVLink 1/2 frame parser that survives any byte stream.

    Bytes before a start marker are skipped (``garbage_bytes``); a frame whose checksum fails
    is dropped and the search resumes one byte after its marker (``bad_crc``), so a corrupt
    length never swallows the good frames behind it; a message id outside the ``common``
    dialect cannot be checked and is dropped the same way (``unknown``).
    """

    def __init__(self) -> None:
        self.buf = bytearray()
        self.garbage_bytes = 0
        self.bad_crc = 0
        self.unknown = 0
        self.frames = 0

    def reset(self) -> None:
        self.buf.clear()

    def feed(self, data: bytes) -> list[Frame]:
        buf = self.buf
        buf += data
        out: list[Frame] = []
        i, n = 0, len(buf)
        while i < n:
            b = buf[i]
            if b != MAGIC_V2 and b != MAGIC_V1:
                j2, j1 = buf.find(MAGIC_V2, i), buf.find(MAGIC_V1, i)
                j = min(j for j in (j2, j1, n) if j >= 0)
                self.garbage_bytes += j - i
                i = j
                continue
            if n - i < 2:
                break
            plen = buf[i + 1]
            if b == MAGIC_V2:
                if n - i < 10:
                    break
                signed = buf[i + 2] & _INCOMPAT_SIGNED
                total = 12 + plen + (_SIGNATURE_LEN if signed else 0)
                if n - i < total:
                    break
                msg_id = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
                sys_id, comp_id, hdr = buf[i + 5], buf[i + 6], 10
            else:
                total = 8 + plen
                if n - i < total:
                    break
                msg_id, sys_id, comp_id, hdr = buf[i + 5], buf[i + 3], buf[i + 4], 6
            extra = CRC_EXTRA.get(msg_id)
            if extra is None:       # cannot be checked: resync as after a bad checksum
                self.unknown += 1
                i += 1
                continue
            end = i + hdr + plen
            if x25_crc(buf[i + 1:end], extra) != buf[end] | (buf[end + 1] << 8):
                self.bad_crc += 1
                i += 1
                continue
            payload = bytes(buf[i + hdr:end])
            full = _FULL_LEN[msg_id]
            if len(payload) < full:
                payload += bytes(full - len(payload))
            out.append(Frame(msg_id, sys_id, comp_id, payload[:full]))
            self.frames += 1
            i += total
        del buf[:i]
        return out


def decode_actuator_controls(payload: bytes) -> tuple[int, tuple[float, ...], int, int]:
    """HIL_ACTUATOR_CONTROLS -> (time_usec, controls[16], mode, flags)."""
    v = _ACTUATOR_CONTROLS.unpack(payload)
    return v[0], v[2:18], v[18], v[1]


def decode_command_long(payload: bytes) -> tuple[int, tuple[float, ...], int, int]:
    """COMMAND_LONG -> (command, params[7], target_system, target_component)."""
    v = _COMMAND_LONG.unpack(payload)
    return v[7], v[0:7], v[8], v[9]
