"""MAVLink 2 at the simulator boundary: the one module that knows PX4's units and wire formats.

Everything inside vtol-sitl is SI and NED/FRD; here it becomes what PX4's ``simulator_mavlink``
reads (``SimulatorMavlink.cpp``): gauss, hPa, degC, degE7, mm, cm/s, cdeg, mG, UNIX µs.

The hot path is compiled (numba): per lockstep exchange, :func:`hil_sensor_into` and
:func:`hil_state_quaternion_into` pack the frames into a byte array, and
:func:`actuator_controls_datagram` checks and decodes a read that holds exactly one
HIL_ACTUATOR_CONTROLS; the bridge's kernels inline them.  pymavlink's generic
``pack``/``parse_buffer`` cost 18 µs and 32 µs per message here (no ``fastcrc``); ``struct``
with a C CRC and :class:`Parser` still about 9 µs for the sensor frame and the reply (pack
3.3, parse 4.8, decode 0.8), which with the Python sensor models held the bridge near 30x real
time.  Everything else (HIL_GPS at 10 Hz, heartbeats, commands, and any read that is not one
clean actuator frame) goes through ``struct`` and :class:`Parser`.  For both, the checksum is
MAVLink's CRC-16/MCRF4XX (X.25), compiled, byte by byte as MAVLink's ``checksum.h`` does it.  Wire layouts and
``CRC_EXTRA`` come from pymavlink's ``common`` dialect at import; ``tests/test_bridge.py``
checks that pymavlink decodes every frame this module writes, that the checksum equals
pymavlink's own, and that the compiled reader and :class:`Parser` act the same.
"""
from __future__ import annotations

import math
import struct
import sys
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as _dialect

from vehicle_models.jit import jit, jit_inline

if sys.byteorder != "little":     # the compiled packers write native-endian views; MAVLink is little-endian
    raise ImportError("vtol-sitl's MAVLink packers need a little-endian host (x86-64, arm64)")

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
HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP = 1     # PX4 built with its lockstep scheduler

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


# --- compiled hot path -----------------------------------------------------------------------
_CRC_EXTRA_HIL_SENSOR = CRC_EXTRA[MSG_HIL_SENSOR]
_CRC_EXTRA_ACTUATOR_CONTROLS = CRC_EXTRA[MSG_HIL_ACTUATOR_CONTROLS]
_CRC_EXTRA_HIL_STATE_Q = CRC_EXTRA[MSG_HIL_STATE_QUATERNION]
_HIL_SENSOR_LEN = _HIL_SENSOR.size                      # 65
_HIL_STATE_Q_LEN = _HIL_STATE_Q.size                    # 64
_ACTUATOR_CONTROLS_LEN = _ACTUATOR_CONTROLS.size        # 81
# The compiled kernels build and read payloads in an 8-byte-aligned scratch area at the end of
# the buffer they are given, so that it is one array argument, not two.
FRAME_BYTES = 12 + 255 + _SIGNATURE_LEN                 # the longest MAVLink 2 frame
TX_SCRATCH = 288                                        # >= FRAME_BYTES, a multiple of 8
TX_BYTES = TX_SCRATCH + 96                              # send buffer: frame, then scratch
RX_SCRATCH = 1 << 16                                    # one read: up to 64 KiB
RX_BYTES = RX_SCRATCH + 96                              # receive buffer: the read, then scratch


@jit_inline
def crc_x25(data: np.ndarray, start: int, end: int, crc_extra: int) -> int:
    """MAVLink's checksum of ``data[start:end]`` + CRC_EXTRA (``crc_accumulate`` of checksum.h)."""
    crc = 0xFFFF
    for i in range(start, end + 1):
        b = data[i] if i < end else crc_extra
        tmp = (b ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


@jit
def crc_x25_array(data: np.ndarray, crc_extra: int) -> int:
    """:func:`crc_x25` of all of ``data`` (Python entry point)."""
    return crc_x25(data, 0, data.size, crc_extra)


def x25_crc(data: bytes, crc_extra: int) -> int:
    """MAVLink's checksum of ``data`` + CRC_EXTRA, for the Python paths: :func:`crc_x25`."""
    return crc_x25_array(np.frombuffer(bytes(data), np.uint8), crc_extra)


@jit_inline
def frame_into(out: np.ndarray, o: int, payload: np.ndarray, plen: int, msg_id: int, crc_extra: int,
               seq: int, system_id: int, component_id: int) -> int:
    """An unsigned MAVLink 2 frame of ``payload[:plen]`` (trailing zeros truncated) into
    ``out[o:]``; returns its length."""
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    out[o] = MAGIC_V2
    out[o + 1] = plen
    out[o + 2] = 0
    out[o + 3] = 0
    out[o + 4] = seq & 0xFF
    out[o + 5] = system_id
    out[o + 6] = component_id
    out[o + 7] = msg_id & 0xFF
    out[o + 8] = (msg_id >> 8) & 0xFF
    out[o + 9] = msg_id >> 16
    for i in range(plen):
        out[o + 10 + i] = payload[i]
    crc = crc_x25(out, o + 1, o + 10 + plen, crc_extra)
    out[o + 10 + plen] = crc & 0xFF
    out[o + 11 + plen] = crc >> 8
    return 12 + plen


@jit_inline
def sat_int(v: float, lo: int, hi: int) -> int:
    """Round to an integer field, saturating instead of overflowing the wire type (NaN: 0)."""
    if math.isnan(v):
        return 0
    return lo if v <= lo else (hi if v >= hi else round(v))


@jit_inline
def hil_sensor_into(out: np.ndarray, seq: int, system_id: int, component_id: int,
                    time_us: int, ax: float, ay: float, az: float, gx: float, gy: float, gz: float,
                    mx_T: float, my_T: float, mz_T: float, abs_pressure_pa: float, diff_pressure_pa: float,
                    pressure_alt_m: float, temperature_K: float, fields: int, sensor_id: int) -> int:
    """HIL_SENSOR frame into ``out`` (a ``TX_BYTES`` buffer; length returned): accel = specific
    force FRD m/s², gyro FRD rad/s, mag FRD tesla -> gauss, pressures Pa -> hPa, temperature
    K -> degC, pressure altitude m."""
    scratch = out[TX_SCRATCH:]
    scratch[0:8].view(np.uint64)[0] = time_us
    f = scratch[8:60].view(np.float32)
    f[0], f[1], f[2], f[3], f[4], f[5] = ax, ay, az, gx, gy, gz
    f[6], f[7], f[8] = mx_T * GAUSS_PER_TESLA, my_T * GAUSS_PER_TESLA, mz_T * GAUSS_PER_TESLA
    f[9], f[10], f[11] = abs_pressure_pa * HPA_PER_PA, diff_pressure_pa * HPA_PER_PA, pressure_alt_m
    f[12] = temperature_K - KELVIN_0C
    scratch[60:64].view(np.uint32)[0] = fields
    scratch[64] = sensor_id
    return frame_into(out, 0, scratch, _HIL_SENSOR_LEN, MSG_HIL_SENSOR, _CRC_EXTRA_HIL_SENSOR, seq,
                      system_id, component_id)


@jit
def _hil_sensor_frame(out, seq, system_id, component_id, time_us, ax, ay, az, gx, gy, gz,
                      mx_T, my_T, mz_T, abs_pressure_pa, diff_pressure_pa, pressure_alt_m, temperature_K, fields,
                      sensor_id):
    return hil_sensor_into(out, seq, system_id, component_id, time_us, ax, ay, az, gx, gy, gz,
                           mx_T, my_T, mz_T, abs_pressure_pa, diff_pressure_pa, pressure_alt_m, temperature_K, fields,
                           sensor_id)


@jit_inline
def hil_state_quaternion_into(out: np.ndarray, o: int, seq: int, system_id: int, component_id: int,
                              time_us: int, qw: float, qx: float, qy: float, qz: float,
                              p: float, q: float, r: float, lat_deg: float, lon_deg: float, alt_msl_m: float,
                              vn: float, ve: float, vd: float, ias_m_s: float, tas_m_s: float,
                              ax: float, ay: float, az: float) -> int:
    """HIL_STATE_QUATERNION (ground truth) frame into ``out[o:]`` (a ``TX_BYTES`` buffer; length
    returned): q FRD->NED, rates rad/s, degE7, mm, velocity and airspeeds cm/s, specific force mG."""
    scratch = out[TX_SCRATCH:]
    scratch[0:8].view(np.uint64)[0] = time_us
    f = scratch[8:36].view(np.float32)
    f[0], f[1], f[2], f[3], f[4], f[5], f[6] = qw, qx, qy, qz, p, q, r
    i = scratch[36:48].view(np.int32)
    i[0] = sat_int(lat_deg * 1e7, -900000000, 900000000)
    i[1] = sat_int(lon_deg * 1e7, -1800000000, 1800000000)
    i[2] = sat_int(alt_msl_m * 1e3, -2147483648, 2147483647)
    h = scratch[48:54].view(np.int16)
    h[0], h[1], h[2] = sat_int(vn * 100.0, -32768, 32767), sat_int(ve * 100.0, -32768, 32767), \
        sat_int(vd * 100.0, -32768, 32767)
    w = scratch[54:58].view(np.uint16)
    w[0], w[1] = sat_int(ias_m_s * 100.0, 0, 65535), sat_int(tas_m_s * 100.0, 0, 65535)
    mg = 1000.0 / G0_M_S2
    a = scratch[58:64].view(np.int16)
    a[0], a[1], a[2] = sat_int(ax * mg, -32768, 32767), sat_int(ay * mg, -32768, 32767), \
        sat_int(az * mg, -32768, 32767)
    return frame_into(out, o, scratch, _HIL_STATE_Q_LEN, MSG_HIL_STATE_QUATERNION, _CRC_EXTRA_HIL_STATE_Q, seq,
                      system_id, component_id)


@jit
def _hil_state_quaternion_frame(out, seq, system_id, component_id, time_us, qw, qx, qy, qz, p, q, r,
                                lat_deg, lon_deg, alt_msl_m, vn, ve, vd, ias_m_s, tas_m_s, ax, ay, az):
    return hil_state_quaternion_into(out, 0, seq, system_id, component_id, time_us, qw, qx, qy, qz, p, q, r,
                                     lat_deg, lon_deg, alt_msl_m, vn, ve, vd, ias_m_s, tas_m_s, ax, ay, az)


@jit_inline
def actuator_controls_datagram(data: np.ndarray, n: int, controls: np.ndarray) -> tuple[bool, int, int, int]:
    """If ``data[:n]`` (a ``RX_BYTES`` buffer) is exactly one MAVLink 2 HIL_ACTUATOR_CONTROLS
    frame with a good checksum: (True, time_usec, mode, flags), ``controls[0:16]`` filled.
    Otherwise (False, 0, 0, 0) and nothing read: the caller hands the bytes to :class:`Parser`."""
    scratch = data[RX_SCRATCH:]
    if n < 12 or data[0] != MAGIC_V2 or data[7] != MSG_HIL_ACTUATOR_CONTROLS or data[8] != 0 or data[9] != 0:
        return False, 0, 0, 0
    plen = data[1]
    if plen > _ACTUATOR_CONTROLS_LEN or n != 12 + plen + (_SIGNATURE_LEN if data[2] & _INCOMPAT_SIGNED else 0):
        return False, 0, 0, 0
    if crc_x25(data, 1, 10 + plen, _CRC_EXTRA_ACTUATOR_CONTROLS) != data[10 + plen] | (data[11 + plen] << 8):
        return False, 0, 0, 0
    for i in range(_ACTUATOR_CONTROLS_LEN):
        scratch[i] = data[10 + i] if i < plen else 0
    f = scratch[16:80].view(np.float32)
    for i in range(16):
        controls[i] = f[i]
    # int64 (PX4's µs fit) so that both returns have one type, not a float64 unification
    return True, scratch[0:8].view(np.int64)[0], np.int64(scratch[80]), scratch[8:16].view(np.int64)[0]


class Encoder:
    """Builds MAVLink 2 frames from SI values; one sequence counter per link."""

    def __init__(self, system_id: int = 1, component_id: int = 51):
        self.system_id, self.component_id = system_id, component_id
        self.seq = 0
        self.buf = np.zeros(TX_BYTES, np.uint8)         # output of the compiled packers

    def frame(self, msg_id: int, payload: bytes) -> bytes:
        """A complete unsigned MAVLink 2 frame (payload trailing zeros truncated, as the spec asks)."""
        payload = payload.rstrip(b"\0") or b"\0"
        hdr = _HEADER_V2.pack(MAGIC_V2, len(payload), 0, 0, self.seq, self.system_id, self.component_id,
                              msg_id & 0xFFFF, msg_id >> 16)
        self.seq = (self.seq + 1) & 0xFF
        frame = hdr + payload
        return frame + x25_crc(frame[1:], CRC_EXTRA[msg_id]).to_bytes(2, "little")

    def hil_sensor(self, time_us: int, accel_m_s2, gyro_rad_s, mag_T, abs_pressure_pa: float,
                   diff_pressure_pa: float, temperature_K: float, fields: int, sensor_id: int = 0,
                   pressure_alt_m: float = 0.0) -> bytes:
        """HIL_SENSOR: accel = specific force FRD m/s², gyro FRD rad/s, mag FRD tesla, pressures Pa
        (the compiled :func:`hil_sensor_into`, which the bridge's kernel inlines)."""
        n = _hil_sensor_frame(self.buf, self.seq, self.system_id, self.component_id, time_us,
                              *accel_m_s2, *gyro_rad_s, *mag_T, abs_pressure_pa, diff_pressure_pa,
                              pressure_alt_m, temperature_K, fields, sensor_id)
        self.seq = (self.seq + 1) & 0xFF
        return self.buf[:n].tobytes()

    def hil_gps(self, time_unix_us: int, lat_deg: float, lon_deg: float, alt_msl_m: float, eph_m: float,
                epv_m: float, vel_ned_m_s, satellites: int, fix_type: int = 3, gps_id: int = 0) -> bytes:
        """HIL_GPS from degrees, metres and m/s (course over ground derived from the velocity)."""
        vn, ve, vd = vel_ned_m_s
        ground = math.hypot(vn, ve)
        cog = 65535 if ground < 0.01 else sat_int(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0, 0, 35999)
        return self.frame(MSG_HIL_GPS, _HIL_GPS.pack(
            time_unix_us, sat_int(lat_deg * 1e7, -900000000, 900000000), sat_int(lon_deg * 1e7, -1800000000, 1800000000),
            sat_int(alt_msl_m * 1e3, -2**31, 2**31 - 1), sat_int(eph_m * 100.0, 0, 65534), sat_int(epv_m * 100.0, 0, 65534),
            sat_int(ground * 100.0, 0, 65534), sat_int(vn * 100.0, -32768, 32767), sat_int(ve * 100.0, -32768, 32767),
            sat_int(vd * 100.0, -32768, 32767), cog, fix_type, satellites, gps_id, 0))

    def hil_state_quaternion(self, time_us: int, q_wxyz, rates_rad_s, lat_deg: float, lon_deg: float,
                             alt_msl_m: float, vel_ned_m_s, ias_m_s: float, tas_m_s: float, sf_m_s2) -> bytes:
        """HIL_STATE_QUATERNION (ground truth): q FRD->NED, specific force in mG (the compiled
        :func:`hil_state_quaternion_into`)."""
        n = _hil_state_quaternion_frame(self.buf, self.seq, self.system_id, self.component_id, time_us, *q_wxyz,
                                        *rates_rad_s, lat_deg, lon_deg, alt_msl_m, *vel_ned_m_s, ias_m_s, tas_m_s,
                                        *sf_m_s2)
        self.seq = (self.seq + 1) & 0xFF
        return self.buf[:n].tobytes()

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

    def feed(self, data: bytes, whole: bool = False) -> list[Frame]:
        """The frames that ``data`` completes. ``whole``: ``data`` is a datagram, which holds whole
        frames only: what is left of it unparsed is a broken frame and goes (``garbage_bytes``),
        so it cannot take the start of the next datagram as its rest and lose a good frame."""
        out = self._feed(data)
        if whole and self.buf:
            self.garbage_bytes += len(self.buf)
            self.buf.clear()
        return out

    def _feed(self, data: bytes) -> list[Frame]:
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
