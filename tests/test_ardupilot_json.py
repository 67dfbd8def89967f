"""ArduPilot's JSON SITL backend (sitl/ardupilot/json_link.py) against ArduPilot's own conventions.

References (ArduPilot 4.6.2, ``libraries/SITL``): ``SIM_JSON.h`` (the servo packet structs
``servo_packet_16``/``servo_packet_32`` and the parser's ``keytable``), ``SIM_JSON.cpp``
(``output_servos``, ``parse_sensors``, ``recv_fdm``), and ``../shared/ardupilot/README.md``,
which records what the shipped 4.6.2 build does.  The 4.6.2 key table below is the one whose key
strings and ``sscanf`` formats (``[%f, %f, %f]``, ``[%lf, %lf, %lf]``, ``[%f, %f, %f, %f]``) are
in that binary.

The fake ArduPilot is a UDP socket in the test's own thread: UDP keeps datagrams queued, so a
packet sent *before* ``update`` is what that update reads, and every test is single-threaded,
on loopback, on ephemeral ports, with bounded timeouts.  The last test runs the real ArduPlane.
"""
from __future__ import annotations

import math
import os
import re
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sitl.ardupilot.json_link import (
    SERVO_MAGIC_16,
    SERVO_MAGIC_32,
    SERVO_PACKET_16,
    SERVO_PACKET_32,
    BadServoPacket,
    JsonBridge,
    NonFiniteState,
    PwmChannel,
    channel_rows,
    decode_servo_packet,
    encode_reply,
    encode_servo_packet,
    json_port,
    pwm_to_commands,
)
from sitl.controllers import SourceError
from vehicle_models import state as S
from vehicle_models.atmosphere import RHO0_KG_M3

G = 9.80665
DEADLINE_S = 10.0      # no fake-peer wait is longer than this


# --- a strict mirror of ArduPilot 4.6.2's parser ---------------------------------------------
# keytable of SIM_JSON.h (4.6.2): (section, key, type, required)
KEYTABLE = (
    ("", "timestamp", "double", True),
    ("imu", "gyro", "vector3f", True),
    ("imu", "accel_body", "vector3f", True),
    ("", "position", "vector3d", False),
    ("", "attitude", "vector3f", False),
    ("", "quaternion", "quaternion", False),
    ("", "velocity", "vector3f", True),
    *(("", f"rng_{i}", "float", False) for i in range(1, 7)),
    ("", "velocity_wind", "vector3f", False),
    ("windvane", "direction", "float", False),
    ("windvane", "speed", "float", False),
    ("", "airspeed", "float", False),
    ("", "no_time_sync", "boolean", False),
)
# what C's strtod (behind sscanf's %f and atof) takes as a number, decimal only
_C_FLOAT = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"
_C_SPECIAL = r"[+-]?(?:nan|inf(?:inity)?)"
_NUMBER = re.compile(rf"\s*({_C_FLOAT}|{_C_SPECIAL})", re.IGNORECASE)


class ParseError(ValueError):
    pass


def _sscanf_vector(text: str, n: int) -> list[float]:
    """sscanf(p, "[%f, %f, %f]") (n = 3) or its 4-float form: '[' must be the very next character
    (an ordinary format character skips no white space), each %f skips white space, each ','
    must follow its number at once, the ' ' after it skips any white space."""
    if not text.startswith("["):
        raise ParseError("sscanf: '[' expected")
    i, out = 1, []
    for k in range(n):
        m = _NUMBER.match(text, i)
        if m is None:
            raise ParseError(f"sscanf: number {k} expected at {text[i:i + 12]!r}")
        out.append(float(m.group(1)))
        i = m.end()
        if k < n - 1:
            if text[i:i + 1] != ",":
                raise ParseError(f"sscanf: ',' expected after number {k}")
            i += 1
    return out


def _atof(text: str) -> float:
    """atof, but strict: C's atof silently gives 0 for what is not a number."""
    m = _NUMBER.match(text)
    if m is None:
        raise ParseError(f"atof: no number at {text[:12]!r}")
    return float(m.group(1))


def parse_sensors(line: str) -> dict[str, object]:
    """SIM_JSON.cpp parse_sensors, strict: for each key, strstr(json, section), skip the section
    and one character, strstr(p, key), skip the key and 2 characters (ArduPilot assumes `":`;
    checked here), then the typed read.  A required key not found is an error, as ArduPilot's
    "Failed to find key"; a value it could not read is an error too ("Failed to parse ..."), and
    so is one it would misread (a key found inside a longer key)."""
    got: dict[str, object] = {}
    for section, key, kind, required in KEYTABLE:
        p = line.find(section)
        if p < 0:
            if required:
                raise ParseError(f"Failed to find {section}")
            continue
        p += len(section) + 1
        p = line.find(key, p)
        if p < 0:
            if required:
                raise ParseError(f"Failed to find key {section}/{key}")
            continue
        if line[p - 1] != '"' or line[p + len(key):p + len(key) + 2] != '":':
            raise ParseError(f"key {section}/{key} found inside another key or without '\":' after it")
        p += len(key) + 2
        value = line[p:]
        name = f"{section}/{key}" if section else key
        if kind in ("vector3f", "vector3d"):
            try:
                got[name] = _sscanf_vector(value, 3)
            except ParseError as e:
                raise ParseError(f"Failed to parse Vector3f for {section}/{key}: {e}") from None
        elif kind == "quaternion":
            try:
                got[name] = _sscanf_vector(value, 4)
            except ParseError as e:
                raise ParseError(f"Failed to parse Vector4f for {section}/{key}: {e}") from None
        else:
            got[name] = _atof(value)
    if "attitude" not in got and "quaternion" not in got:
        raise ParseError("Did not receive attitude or quaternion")
    return got


class ArduPilotReader:
    """recv_fdm's framing: every '\\n' becomes NUL, and the text between the last two NULs of the
    accumulated buffer is parsed (nothing is parsed until there are two)."""

    def __init__(self):
        self.buf = b""

    def feed(self, datagram: bytes) -> dict[str, object] | None:
        self.buf += datagram.replace(b"\n", b"\0")
        p2 = self.buf.rfind(b"\0")
        if p2 <= 0:
            return None
        p1 = self.buf.rfind(b"\0", 0, p2)
        if p1 < 0:
            return None
        line = self.buf[p1 + 1:p2].decode("ascii")
        self.buf = self.buf[p2:]
        return parse_sensors(line)


def test_mirror_parser_rejects_what_ardupilot_rejects():
    """The mirror reproduces the README's observations of the real 4.6.2 binary: Python's default
    separators fail at imu/gyro; without a leading newline the first reply is not parsed."""
    d = {"timestamp": 0.1, "imu": {"gyro": [0, 0, 0], "accel_body": [0, 0, -G]}, "velocity": [0, 0, 0],
         "quaternion": [1, 0, 0, 0]}
    import json
    with pytest.raises(ParseError, match="Vector3f for imu/gyro"):
        ArduPilotReader().feed(("\n" + json.dumps(d) + "\n").encode())
    compact = json.dumps(d, separators=(",", ":"))
    assert ArduPilotReader().feed((compact + "\n").encode()) is None
    assert ArduPilotReader().feed(("\n" + compact + "\n").encode())["timestamp"] == 0.1
    # strstr finds `velocity` inside a `velocity_wind` written before it
    bad = compact.replace('"velocity":', '"velocity_wind":[1,2,3],"velocity":')
    with pytest.raises(ParseError, match="inside another key"):
        parse_sensors(bad)
    no_att = compact.replace(',"quaternion":[1,0,0,0]', "")
    with pytest.raises(ParseError, match="attitude or quaternion"):
        parse_sensors(no_att)


# --- servo packets ---------------------------------------------------------------------------
def _c_layout(magic: int, frame_rate: int, frame_count: int, pwm: list[int]) -> bytes:
    """SIM_JSON.h's struct written out by hand: uint16 magic, uint16 frame_rate, uint32
    frame_count, uint16 pwm[N], naturally aligned (no padding: 2 + 2 + 4 then 2-byte words),
    little-endian as on x86-64 and ARM."""
    return (magic.to_bytes(2, "little") + frame_rate.to_bytes(2, "little") + frame_count.to_bytes(4, "little")
            + b"".join(p.to_bytes(2, "little") for p in pwm))


def test_servo_packet_layouts_match_sim_json_h():
    assert (SERVO_MAGIC_16, SERVO_MAGIC_32) == (18458, 29569)
    assert (SERVO_PACKET_16.size, SERVO_PACKET_32.size) == (40, 72)
    for n, magic in ((16, 18458), (32, 29569)):
        pwm = [1000 + 37 * i for i in range(n)]
        raw = _c_layout(magic, 1200, 0x01020304, pwm)
        assert encode_servo_packet(1200, 0x01020304, pwm) == raw
        assert decode_servo_packet(raw) == (1200, 0x01020304, tuple(pwm))
        assert decode_servo_packet(memoryview(bytearray(raw))) == (1200, 0x01020304, tuple(pwm))


@pytest.mark.parametrize("raw, reason", [
    (b"", "0 bytes"),
    (_c_layout(18458, 1200, 1, [1500] * 16)[:39], "39 bytes"),
    (_c_layout(18458, 1200, 1, [1500] * 16) + b"\0", "41 bytes"),
    (_c_layout(29569, 1200, 1, [1500] * 16), "32-channel magic"),
    (_c_layout(18458, 1200, 1, [1500] * 32), "16-channel magic"),
    (_c_layout(12345, 1200, 1, [1500] * 16), "unknown magic"),
    (_c_layout(18458, 0, 7, [1500] * 16), "frame_rate 0 in frame 7"),
])
def test_bad_servo_packets_say_why(raw, reason):
    with pytest.raises(BadServoPacket, match=reason):
        decode_servo_packet(raw)


# --- the reply -------------------------------------------------------------------------------
def test_reply_parses_strictly_and_exactly():
    gyro, accel = (0.01, -0.02, 0.5), (0.1, -0.2, -G)
    pos, vel, q = (12.345678901, -3.5, -100.25), (1.5, -2.5, 0.125), (0.9238795325, 0.0, 0.0, 0.3826834324)
    raw = encode_reply(1_234_567, gyro, accel, pos, vel, q, airspeed_m_s=14.5, velocity_wind_N=(3.0, -1.0, 0.0),
                       rng_1_m=2.5)
    assert raw.startswith(b'\n{"timestamp":1.234567,"imu":{"gyro":[') and raw.endswith(b"}\n")
    assert b" " not in raw and raw.count(b"\n") == 2
    got = ArduPilotReader().feed(raw)
    assert got["timestamp"] == 1.234567                        # six decimals, exact
    assert got["imu/gyro"] == pytest.approx(gyro, abs=1e-9)
    assert got["imu/accel_body"] == pytest.approx(accel, abs=1e-9)
    assert got["position"] == pytest.approx(pos, abs=1e-9)
    assert got["velocity"] == pytest.approx(vel, abs=1e-9)
    assert got["quaternion"] == pytest.approx(q, abs=1e-9)
    assert got["velocity_wind"] == [3.0, -1.0, 0.0]
    assert (got["airspeed"], got["rng_1"]) == (14.5, 2.5)
    assert "attitude" not in got                               # the quaternion is the attitude
    import json
    json.loads(raw)                                            # and it is JSON


def test_reply_timestamps_are_exact_microseconds():
    r = ArduPilotReader()
    for t_us in (0, 1, 833, 999_999, 1_000_000, 86_400_000_001):
        got = r.feed(encode_reply(t_us, (0,) * 3, (0, 0, -G), (0,) * 3, (0,) * 3, (1, 0, 0, 0)))
        assert round(got["timestamp"] * 1e6) == t_us


def test_non_finite_state_is_never_sent():
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(NonFiniteState, match=r"velocity\[1\]"):
            encode_reply(10, (0,) * 3, (0, 0, -G), (0,) * 3, (0, bad, 0), (1, 0, 0, 0))
        with pytest.raises(NonFiniteState, match="airspeed"):
            encode_reply(10, (0,) * 3, (0, 0, -G), (0,) * 3, (0,) * 3, (1, 0, 0, 0), airspeed_m_s=bad)
    # huge but finite values are sent (their sum overflowing is not a NaN)
    raw = encode_reply(10, (1e308,) * 3, (0, 0, -G), (0,) * 3, (0,) * 3, (1, 0, 0, 0))
    assert ArduPilotReader().feed(raw)["imu/gyro"] == [1e308] * 3


@pytest.fixture(scope="module")
def tiltwing():
    from vehicle_models.tiltwing import Tiltwing
    v = Tiltwing()
    v.outputs(0.0, v.initial_state(on_ground=True), v.command_vector({}))     # compile or load
    return v


def test_reply_of_the_vehicle_at_rest_level_reads_minus_g(tiltwing):
    """The bridge's reply for the tilt-wing resting level on its gear: accel_body is the specific
    force, [0, 0, -9.81] (README; SIM_JSON.cpp copies it into the IMU's accel_body)."""
    x = tiltwing.initial_state(on_ground=True)
    b = JsonBridge(tiltwing, [], 1000, port=0, rangefinder_max_m=40.0)
    try:
        got = ArduPilotReader().feed(b._reply(2_000_000, x))
    finally:
        b.close()
    assert got["timestamp"] == 2.0
    assert got["imu/accel_body"] == pytest.approx([0.0, 0.0, -G], abs=0.05)
    assert got["imu/gyro"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert got["quaternion"] == pytest.approx([1.0, 0.0, 0.0, 0.0], abs=1e-3)
    assert got["position"][2] == pytest.approx(x[2]) and got["position"][2] < 0.0   # CG above the ground
    assert got["airspeed"] == 0.0
    assert got["rng_1"] == pytest.approx(-x[2], rel=1e-3)      # straight down to z = 0
    assert all(math.isfinite(v) for k, val in got.items() for v in (val if isinstance(val, list) else [val]))


def test_wind_is_the_vehicles_steady_wind_after_velocity(tiltwing):
    """``wind=True`` sends ``velocity_wind``: the vehicle's steady wind (``Vehicle.mean_wind_N``, as
    set by its environment), placed after ``velocity`` so that ArduPilot's strstr finds each."""
    from vehicle_models.vehicle import Environment
    tiltwing.set_environment(Environment(wind_ned_m_s=(3.0, -1.5, 0.0)))
    try:
        b = JsonBridge(tiltwing, [], 1000, port=0, wind=True)
        try:
            raw = b._reply(1_000_000, tiltwing.initial_state(on_ground=True))
        finally:
            b.close()
    finally:
        tiltwing.set_environment(Environment())
    got = ArduPilotReader().feed(raw)
    assert got["velocity_wind"] == pytest.approx([3.0, -1.5, 0.0])
    assert got["velocity"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert raw.index(b'"velocity":') < raw.index(b'"velocity_wind":')


# --- PWM -> commands -------------------------------------------------------------------------
def test_pwm_mapping_follows_srv_channel_ranges():
    """Motor: 0..1 over min..max (SRV_Channel range outputs); servo: -1..1 around trim, each side
    over its own span (SRV_Channel::pwm_from_angle); then scale/offset, clipped; PWM 0 = idle."""
    chans = [PwmChannel(0, 0, "motor"), PwmChannel(1, 1, "servo", 1100, 1900, 1400),
             PwmChannel(20, 2, "motor", scale=-1.0, offset=1.0), PwmChannel(3, 3, "servo", scale=-0.5)]
    rows = channel_rows(chans, [0.0, -1.0, 0.0, -1.0], [1.0, 1.0, 1.0, 1.0], [0.0, 0.25, 0.5, 0.0])
    u = np.full(4, 9.0)

    def cmd(p0, p1, p20, p3):
        pwm = [1500] * 32
        pwm[0], pwm[1], pwm[20], pwm[3] = p0, p1, p20, p3
        pwm_to_commands(pwm, rows, u)
        return u.tolist()

    assert cmd(1000, 1400, 1000, 1500) == [0.0, 0.0, 1.0, 0.0]
    assert cmd(1500, 1650, 1500, 2000) == [0.5, 0.5, 0.5, -0.5]
    assert cmd(2000, 1900, 2000, 1000) == [1.0, 1.0, 0.0, 0.5]
    assert cmd(1150, 1200, 1250, 1250) == pytest.approx([0.15, -2.0 / 3.0, 0.75, 0.25])
    assert cmd(900, 1000, 2100, 2200) == [0.0, -1.0, 0.0, -0.5]          # clipped beyond the range
    assert cmd(0, 0, 0, 0) == [0.0, 0.25, 0.5, 0.0]                      # no output: idle
    pwm_to_commands([1750] * 16, rows, u)                                 # channel 20 absent: idle
    assert u.tolist() == [0.75, 0.7, 0.5, -0.25]


def test_bad_channel_rows_are_refused():
    with pytest.raises(ValueError, match="kind"):
        PwmChannel(0, 0, "rotor")
    with pytest.raises(ValueError, match="trim"):
        PwmChannel(0, 0, "servo", 1000, 2000, 2000)
    with pytest.raises(ValueError, match="0..31"):
        PwmChannel(32, 0)
    with pytest.raises(ValueError, match="mapped once"):
        channel_rows([PwmChannel(0, 1), PwmChannel(1, 1)], [-1] * 2, [1] * 2, [0] * 2)


def test_ports_follow_sitl_instances():
    assert (json_port(0), json_port(5)) == (9002, 9052)


# --- lockstep against a fake ArduPilot -------------------------------------------------------
class Act:
    def __init__(self, name, lo, hi):
        self.name, self.cmd_min, self.cmd_max = name, lo, hi


class StubVehicle:
    """At rest, level: specific force [0, 0, -g], still air at sea level."""
    actuators = (Act("motor_left", 0.0, 1.0), Act("motor_right", 0.0, 1.0),
                 Act("elevon_left", -1.0, 1.0), Act("elevon_right", -1.0, 1.0))

    def command_vector(self, commands):
        return np.zeros(len(self.actuators))

    mean_wind_N = np.zeros(3)      # Vehicle.mean_wind_N: the steady wind, an array

    def outputs(self, t, x, u):
        o = np.zeros(S.OUT_N)
        o[S.OUT_SF_B + 2] = -G
        o[S.OUT_RHO] = 1.225
        return o


CHANNELS = [PwmChannel(2, 0, "motor"), PwmChannel(3, 1, "motor"), PwmChannel(0, 2), PwmChannel(1, 3)]


def rest_state() -> np.ndarray:
    x = np.zeros(S.n_states(4))
    x[S.I_Q0] = 1.0
    return x


class FakeArduPilot:
    """ArduPilot's side of the link: sends servo packets, reads replies (parsed strictly)."""

    def __init__(self, bridge: JsonBridge):
        self.bridge = bridge
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(DEADLINE_S)
        self.reader = ArduPilotReader()

    def send(self, frame_count: int, pwm1: int = 1500, frame_rate: int = 1000, n: int = 16) -> None:
        pwm = [1500] * n
        pwm[2] = pwm[3] = pwm1
        self.sock.sendto(encode_servo_packet(frame_rate, frame_count, pwm), self.bridge.address)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.bridge.address)

    def reply(self) -> dict[str, object]:
        data = self.sock.recv(65536)
        got = self.reader.feed(data)
        assert got is not None
        return got

    def pending(self) -> int:
        n = 0
        self.sock.settimeout(0.05)
        try:
            while True:
                self.reader.feed(self.sock.recv(65536))
                n += 1
        except socket.timeout:
            return n
        finally:
            self.sock.settimeout(DEADLINE_S)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def link():
    made = []

    def make(**kw):
        warnings = []
        kw.setdefault("reply_timeout_s", 0.2)
        kw.setdefault("max_timeouts", 3)
        kw.setdefault("connect_timeout_s", 2.0)
        b = JsonBridge(StubVehicle(), CHANNELS, 1000, 1, port=0, warn=warnings.append, **kw)
        b.warnings_printed = warnings
        peer = FakeArduPilot(b)
        made.append((b, peer))
        return b, peer

    yield make
    for b, peer in made:
        peer.close()
        b.close()


def test_lockstep_steps_once_per_new_frame(link):
    b, ap = link()
    x = rest_state()
    ap.send(0, pwm1=1000, frame_rate=1200)      # ArduPilot's first packet carries its boot 1200 Hz
    assert b.reset(0, x).tolist() == [0.0, 0.0, 0.0, 0.0]
    assert ap.pending() == 0                    # reset answers nothing: the first update does
    for k in range(1, 6):
        ap.send(k, pwm1=1000 + 100 * k)
        u = b.update(k * 1000, x)
        assert u[0] == pytest.approx(0.1 * k)
        got = ap.reply()
        assert got["timestamp"] == pytest.approx(k * 1e-3, abs=1e-12)
        assert got["imu/accel_body"] == [0.0, 0.0, -G]
    st = b.stats()
    assert (st["frames"], st["repeats"], st["restarts"], st["bad_packets"], st["reply_timeouts"]) == (6, 0, 0, 0, 0)
    assert (st["frame_rate_hz"], st["boot_frame_rate_hz"], st["channels_in_packet"]) == (1000, 1200, 16)
    assert st["lockstep_real_time_factor"] > 0.0


def test_repeated_frame_is_answered_again_not_stepped(link):
    """SIM_JSON.cpp resends the same frame_count when no reply came for ~1 s (or it could not
    parse one): the bridge answers again with the same reply and waits on."""
    b, ap = link()
    x = rest_state()
    ap.send(0)
    b.reset(0, x)
    ap.send(1, pwm1=1200)
    b.update(1000, x)
    first = ap.reply()
    ap.send(1, pwm1=1900)                       # the same frame again (its PWM must not be applied)
    ap.send(2, pwm1=1700)
    u = b.update(2000, x)
    assert u[0] == pytest.approx(0.7)
    r1, r2 = ap.reply(), ap.reply()
    assert r1 == r2 and r1["timestamp"] == 0.002 and first["timestamp"] == 0.001
    assert b.stats()["repeats"] == 1 and b.stats()["frames"] == 3
    # a repeat alone does not end an update: only a new frame (or failure) does
    ap.send(2, pwm1=1900)
    t0 = time.perf_counter()
    with pytest.raises(SourceError, match="no servo packet"):
        b.update(3000, x)
    assert time.perf_counter() - t0 < 3.0
    assert b.u[0] == pytest.approx(0.7) and b.stats()["repeats"] == 2


def test_endless_repeats_fail_clearly(link):
    """ArduPilot resends a frame at once when it cannot parse the reply: that must not spin forever."""
    b, ap = link(max_repeats=20)
    x = rest_state()
    ap.send(0)
    b.reset(0, x)
    for _ in range(25):
        ap.send(0)
    with pytest.raises(SourceError, match="does not accept the replies"):
        b.update(1000, x)


def test_backwards_frame_count_is_a_restart(link):
    b, ap = link()
    x = rest_state()
    ap.send(0)
    b.reset(0, x)
    for k in (1, 2, 3):
        ap.send(k)
        b.update(k * 1000, x)
        ap.reply()
    restarted = FakeArduPilot(b)                # a new ArduPilot process: new port, frame_count 0
    try:
        restarted.send(0, pwm1=2000, frame_rate=1200)
        u = b.update(4000, x)
        assert u[0] == 1.0
        assert b.stats()["restarts"] == 1 and b.stats()["peer_changes"] == 1
        restarted.send(1)
        b.update(5000, x)
        assert restarted.reply()["timestamp"] == 0.005        # replies follow the new sender
    finally:
        restarted.close()
    assert any("restarted ArduPilot" in w for w in b.warnings_printed)


def test_silent_peer_fails_within_bounded_time(link):
    b, ap = link(reply_timeout_s=0.2, max_timeouts=3)
    x = rest_state()
    ap.send(0)
    b.reset(0, x)
    t0 = time.perf_counter()
    with pytest.raises(SourceError, match=r"after 3 consecutive waits of 0.2 s for the frame after frame 0"):
        b.update(1000, x)
    assert 0.5 < time.perf_counter() - t0 < 2.0
    assert ap.pending() == 3                    # the reply, and again after each of the first two waits
    assert b.stats()["reply_timeouts"] == 3


def test_no_ardupilot_at_all_fails_within_connect_timeout(link):
    b, _ = link(connect_timeout_s=0.4)
    t0 = time.perf_counter()
    with pytest.raises(SourceError, match="no servo packet from ArduPilot on UDP 127.0.0.1:.* within 0.4 s"):
        b.reset(0, rest_state())
    assert time.perf_counter() - t0 < 2.0


def test_exited_ardupilot_fails_at_once(link):
    b, ap = link(reply_timeout_s=0.2, max_timeouts=50)
    ap.send(0)
    b.reset(0, rest_state())
    b.peer_exit = lambda: "arduplane exited with code -9"
    t0 = time.perf_counter()
    with pytest.raises(SourceError, match="arduplane exited with code -9"):
        b.update(1000, rest_state())
    assert time.perf_counter() - t0 < 1.0


def test_bad_packets_are_counted_and_ignored(link):
    b, ap = link()
    x = rest_state()
    ap.send(0)
    b.reset(0, x)
    ap.send_raw(b"hello")
    ap.send_raw(_c_layout(12345, 1000, 1, [1500] * 16))
    ap.send_raw(_c_layout(18458, 0, 1, [1500] * 16))
    ap.send_raw(b"\0" * 2000)
    ap.send(1, pwm1=1600, n=32)
    u = b.update(1000, x)
    assert u[0] == pytest.approx(0.6)
    st = b.stats()
    assert st["bad_packets"] == 4 and st["frames"] == 2 and st["channels_in_packet"] == 32
    assert len(b.warnings_printed) == 4 and "unknown magic" in b.warnings_printed[1]


def test_frame_rate_must_be_the_configured_one(link):
    """From its second packet on, ArduPilot's frame_rate is its rate_hz: 1/dt of our timestamps
    pulled within 1 Hz towards its SIM_RATE_HZ; so 1001 at a 1000 Hz exchange means ArduPilot
    runs at another SIM_RATE_HZ (1200 by default)."""
    b, ap = link()
    x = rest_state()
    ap.send(0, frame_rate=1200)
    b.reset(0, x)
    with pytest.raises(SourceError, match="frames at 1001 Hz but this run exchanges at 1000 Hz .*: "
                                          "set ArduPilot.s SIM_RATE_HZ 1000"):
        for k in range(1, 10):
            ap.send(k, frame_rate=1001)
            b.update(k * 1000, x)
    assert k == 3 and b.stats()["frame_rate_mismatches"] == 3
    b2, ap2 = link(require_frame_rate=False)
    ap2.send(0, frame_rate=1200)
    b2.reset(0, x)
    for k in range(1, 4):
        ap2.send(k, frame_rate=1001)
        b2.update(k * 1000, x)
    assert b2.stats()["frame_rate_hz"] == 1001 and "SIM_RATE_HZ" in b2.warnings_printed[0]


def test_a_frame_at_the_right_rate_ends_a_mismatch_streak(link):
    """FRAME_RATE_PATIENCE counts *consecutive* frames at a wrong rate: two wrong, one right, over
    and over never fails (a jittery rate_hz is not a wrong SIM_RATE_HZ); three in a row do."""
    b, ap = link()
    x = rest_state()
    ap.send(0, frame_rate=1200)
    b.reset(0, x)
    k = 0
    for rate in [1001, 999, 1000] * 4:
        k += 1
        ap.send(k, frame_rate=rate)
        b.update(k * 1000, x)
    assert b.stats()["frame_rate_mismatches"] == 8
    with pytest.raises(SourceError, match="SIM_RATE_HZ"):
        for rate in (1001, 1001, 1001):
            k += 1
            ap.send(k, frame_rate=rate)
            b.update(k * 1000, x)


def test_a_restarted_ardupilots_boot_rate_is_no_mismatch(link):
    """A restarted ArduPilot's first packet carries its compiled-in rate again (1200 Hz), as the
    first one did: not a frame-rate mismatch, nor the start of a streak."""
    b, ap = link()
    x = rest_state()
    ap.send(0, frame_rate=1200)
    b.reset(0, x)
    for k in (1, 2):
        ap.send(k, frame_rate=1001)             # a streak of two
        b.update(k * 1000, x)
    restarted = FakeArduPilot(b)
    try:
        restarted.send(0, frame_rate=1200)
        b.update(3000, x)
        assert b.stats()["restarts"] == 1 and b.stats()["frame_rate_mismatches"] == 2
        for k in (1, 2):
            restarted.send(k, frame_rate=1001)  # a new streak: two, not four
            b.update((3 + k) * 1000, x)
        assert b.stats()["frame_rate_mismatches"] == 4
    finally:
        restarted.close()


class _Flying(StubVehicle):
    """A stand-in whose outputs are an airspeed, angles of attack and sideslip and a density."""

    def __init__(self, airspeed, alpha, beta, rho):
        self.o = (airspeed, alpha, beta, rho)

    def outputs(self, t, x, u):
        o = super().outputs(t, x, u)
        o[S.OUT_AIRSPEED], o[S.OUT_ALPHA], o[S.OUT_BETA], o[S.OUT_RHO] = self.o
        return o


@pytest.mark.parametrize("airspeed, alpha_deg, beta_deg, rho", [
    (20.0, 0.0, 0.0, RHO0_KG_M3), (20.0, 0.0, 0.0, RHO0_KG_M3 / 4.0), (20.0, 0.0, 0.0, 0.9093),
    (25.0, 60.0, 0.0, 1.0), (25.0, 10.0, -20.0, 1.1), (15.0, 180.0, 0.0, RHO0_KG_M3), (15.0, 0.0, 120.0, 1.0)])
def test_the_pitot_reads_the_equivalent_airspeed_of_the_forward_air_velocity(airspeed, alpha_deg, beta_deg, rho):
    """A pitot tube along the body x axis measures the dynamic pressure of the air along it,
    1/2 rho (V cos alpha cos beta)^2, and reports the equivalent airspeed: the speed that gives that
    dynamic pressure at sea-level density, 1/2 rho0 EAS^2 (so EAS = TAS sqrt(rho / rho0): at a
    quarter of rho0, half the true airspeed); air from behind reads 0."""
    b = JsonBridge(_Flying(airspeed, math.radians(alpha_deg), math.radians(beta_deg), rho), [], 1000, port=0)
    try:
        eas = ArduPilotReader().feed(b._reply(1_000, rest_state()))["airspeed"]
    finally:
        b.close()
    fwd = airspeed * math.cos(math.radians(alpha_deg)) * math.cos(math.radians(beta_deg))
    assert eas >= 0.0
    assert 0.5 * RHO0_KG_M3 * eas ** 2 == pytest.approx(0.5 * rho * max(fwd, 0.0) ** 2, rel=1e-5, abs=1e-9)


def test_the_rangefinder_reads_the_slant_range_to_the_ground():
    """The distance along the rangefinder's axis to flat ground: h / cos(tilt) for a tilt under
    60 deg, its maximum beyond (or out of range)."""
    from vehicle_models.frames import euler_to_quat
    b = JsonBridge(StubVehicle(), [], 1000, port=0, rangefinder_max_m=40.0)
    try:
        for roll_deg, pitch_deg, h, expect in ((0.0, 0.0, 10.0, 10.0), (30.0, 0.0, 10.0, 10.0 / math.cos(math.radians(30))),
                                               (0.0, -45.0, 12.0, 12.0 * math.sqrt(2.0)), (0.0, 70.0, 10.0, 40.0),
                                               (20.0, 0.0, 39.0, 40.0)):
            x = rest_state()
            x[S.I_Q0:S.I_Q0 + 4] = euler_to_quat(math.radians(roll_deg), math.radians(pitch_deg), 0.3)
            x[2] = -h
            got = ArduPilotReader().feed(b._reply(1_000, x))["rng_1"]
            assert got == pytest.approx(expect, rel=1e-6), (roll_deg, pitch_deg, h)
    finally:
        b.close()


def test_non_finite_state_fails_the_run(link):
    b, ap = link()
    x = rest_state()
    ap.send(0)
    b.reset(0, x)
    x[S.I_V0] = math.nan
    with pytest.raises(SourceError, match=r"non-finite state at t = 0.001000 s.*velocity\[0\] = nan"):
        b.update(1000, x)
    assert ap.pending() == 0


# --- the real ArduPlane ----------------------------------------------------------------------
ARDUPLANE = Path(os.environ.get("ARDUPILOT_ARDUPLANE", Path(__file__).resolve().parents[2]
                                / "shared" / "ardupilot" / "arduplane"))
PARAMS = ARDUPLANE.parent / "params" / "quadplane.parm"


def _free_instance() -> int:
    """An SITL instance whose UDP 9002+10N and TCP 5760/5762/5763+10N are all free here."""
    for n in range(11, 40):
        socks = []
        try:
            for kind, port in ((socket.SOCK_DGRAM, json_port(n)), (socket.SOCK_STREAM, 5760 + 10 * n),
                               (socket.SOCK_STREAM, 5762 + 10 * n), (socket.SOCK_STREAM, 5763 + 10 * n)):
                s = socket.socket(socket.AF_INET, kind)
                socks.append(s)
                s.bind(("127.0.0.1", port))
            return n
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    pytest.skip("no free SITL instance ports in 11..39")


@pytest.mark.skipif(not ARDUPLANE.is_file() or not os.access(ARDUPLANE, os.X_OK),
                    reason=f"no ArduPlane SITL binary at {ARDUPLANE} (set ARDUPILOT_ARDUPLANE)")
def test_real_arduplane_runs_in_lockstep_with_the_bridge(tmp_path):
    """ArduPlane 4.6.2 with QuadPlane defaults against the bridge and a vehicle at rest level for
    20 simulated seconds at a 1000 Hz frame rate (--rate 1000: its SIM_RATE_HZ) and --speedup 100:
    its clock advances with ours (SYSTEM_TIME), it reads level (ATTITUDE), and it arms (its
    pre-arm checks pass on the replies).  Bounded in wall time; ArduPlane is always killed."""
    from pymavlink import mavutil
    t_wall0 = time.perf_counter()
    sim_s, rate_hz = 35.0, 1000
    n = _free_instance()
    b = JsonBridge(StubVehicle(), CHANNELS, rate_hz, 1, instance=n, connect_timeout_s=20.0, reply_timeout_s=2.0)
    log = open(tmp_path / "arduplane.log", "wb")
    proc = subprocess.Popen([str(ARDUPLANE), "--model", "JSON:127.0.0.1", "--speedup", "100", f"-I{n}", "-w",
                             "--rate", str(rate_hz), "--defaults", str(PARAMS), "--serial0", "tcp:0"],
                            cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    b.peer_exit = lambda: None if proc.poll() is None else f"arduplane exited with {proc.returncode}"
    times, attitude, acks, texts = [], [], [], []
    stop = threading.Event()

    def ground_station():
        m = None
        for _ in range(100):
            if stop.is_set():
                return
            try:
                m = mavutil.mavlink_connection(f"tcp:127.0.0.1:{5760 + 10 * n}", source_system=255, retries=0)
                break
            except OSError:
                time.sleep(0.1)
        if m is None:
            return
        try:
            m.wait_heartbeat(timeout=10)
            m.mav.request_data_stream_send(m.target_system, m.target_component,
                                           mavutil.mavlink.MAV_DATA_STREAM_ALL, 10, 1)
            next_arm_ms = 20_000
            while not stop.is_set():
                msg = m.recv_match(type=["SYSTEM_TIME", "ATTITUDE", "COMMAND_ACK", "STATUSTEXT"],
                                   blocking=True, timeout=0.2)
                if msg is None:
                    continue
                kind = msg.get_type()
                if kind == "SYSTEM_TIME":
                    times.append(msg.time_boot_ms)
                    if msg.time_boot_ms >= next_arm_ms and not any(a == 0 for a in acks):
                        next_arm_ms = msg.time_boot_ms + 2000
                        m.mav.command_long_send(m.target_system, m.target_component,
                                                mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                elif kind == "ATTITUDE":
                    attitude.append((msg.time_boot_ms, msg.roll, msg.pitch))
                elif kind == "COMMAND_ACK" and msg.command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                    acks.append(msg.result)
                elif kind == "STATUSTEXT":
                    texts.append(msg.text)
        finally:
            m.close()

    gcs = threading.Thread(target=ground_station, daemon=True)
    try:
        x = rest_state()
        b.reset(0, x)
        gcs.start()
        steps = int(sim_s * rate_hz)
        for k in range(1, steps + 1):
            b.update(k * 1000, x)
            if time.perf_counter() - t_wall0 > 50.0:
                pytest.fail(f"lockstep too slow: {k} frames in 50 s")
        stats = b.stats()
    finally:
        stop.set()
        if gcs.is_alive():
            gcs.join(5.0)
        proc.kill()
        proc.wait(10)
        log.close()
        b.close()
    console = (tmp_path / "arduplane.log").read_text(errors="replace")
    assert stats["frames"] == steps + 1 and stats["restarts"] == 0 and stats["bad_packets"] == 0, console[-2000:]
    assert stats["frame_rate_hz"] == rate_hz and stats["boot_frame_rate_hz"] == 1200
    assert "JSON received" in console and "Failed to parse" not in console
    assert len(times) >= 10, (texts, console[-2000:])
    assert all(b2 > a for a, b2 in zip(times, times[1:]))            # ArduPilot's clock only advances
    assert times[-1] - times[0] >= 10_000                            # by at least 10 of our 35 s
    assert times[-1] <= sim_s * 1000 + 50                             # and never past our clock
    late = [a for a in attitude if a[0] > 10_000]
    assert late and max(max(abs(r), abs(p)) for _, r, p in late) < math.radians(3.0)
    assert 0 in acks, (acks, [t for t in texts if "Arm" in t])       # MAV_RESULT_ACCEPTED: armed
    assert time.perf_counter() - t_wall0 < 60.0


def test_working_directory_gets_the_flight_the_scripts_and_a_stack_dumper(tmp_path, monkeypatch):
    """What ArduPlane finds in its directory: SYSID_THISMAV and the --param overrides; the vehicle's
    Lua scripts alone in scripts/ (one left by an earlier flight is gone); dumpstack.sh, which its
    SITL runs on a crash, a gdb backtrace when gdb is on the PATH and absent otherwise."""
    from sitl.ardupilot import launcher
    lua = tmp_path / "a.lua"
    lua.write_text("return\n")
    work = tmp_path / "work"
    (work / "scripts").mkdir(parents=True)
    (work / "scripts" / "old.lua").write_text("stale\n")
    p = launcher.ArduPilotProcess(Path("/nonexistent/arduplane"), work, 3, 1.0, (47.0, 8.0, 488.0), [],
                                  {"Q_TRANS_FAIL": "15"}, 1000, scripts=[lua])
    monkeypatch.setattr(launcher.shutil, "which", lambda name: "/usr/bin/gdb")
    p.prepare()
    flight = (work / "vtolsitl_flight.parm").read_text().splitlines()
    assert flight[0].split()[:2] == ["SYSID_THISMAV", "4"] and flight[1].split()[:2] == ["Q_TRANS_FAIL", "15"]
    assert sorted(x.name for x in (work / "scripts").iterdir()) == ["a.lua"]
    assert 'gdb -p "$1"' in (work / "dumpstack.sh").read_text()
    monkeypatch.setattr(launcher.shutil, "which", lambda name: None)
    p.scripts = []
    p.prepare()
    assert not (work / "dumpstack.sh").exists() and not (work / "scripts").exists()
    (work / "dumpstack.sh_arduplane.123.out").write_text("#0 ...\n")
    assert p.stacks() == [work / "dumpstack.sh_arduplane.123.out"]
    p.prepare()                                  # the next flight in this directory: not its crash
    assert p.stacks() == []


def test_a_crash_is_named_and_its_backtrace_kept_out_of_the_tail():
    """ArduPilot's SITL crash handler prints "ERROR: ...", then the backtrace dumpstack.sh makes,
    between its begin and end lines: the error is kept for the exit message, the backtrace is not
    in the console's last lines (it is in its own file)."""
    from sitl.ardupilot.launcher import ArduPilotConsole
    c = ArduPilotConsole()
    for line in ["Loaded defaults from a.parm", "ERROR: Floating point exception - aborting",
                 "Running: sh dumpstack.sh 1 >dumpstack.sh_arduplane.1.out 2>&1",
                 "--------------- begin dumpstack.sh output ----------------", "#0  0x00007f in wait4 ()",
                 "#1  0x0000 in ?? ()", "-------------- end dumpstack.sh output ----------------",
                 "Running: sh dumpcore.sh 1"]:
        c.feed(line + "\n")
    assert c.crash == "ERROR: Floating point exception - aborting"
    assert not any(t.startswith("#") for t in c.tail) and c.tail[-1] == "Running: sh dumpcore.sh 1"
