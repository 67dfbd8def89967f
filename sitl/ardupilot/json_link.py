"""Lockstep actuator source for ArduPilot's JSON SITL backend (``--model JSON:<address>``).

Wire formats and rules follow ArduPilot's ``libraries/SITL/SIM_JSON.h`` and ``SIM_JSON.cpp`` as
built in ArduPlane 4.6.2 (``../shared/ardupilot/README.md`` records what that build does):

* **Servo packet** (ArduPilot -> us, UDP from an ephemeral port to 9002 + 10 x instance), packed
  little-endian: ``uint16 magic, uint16 frame_rate, uint32 frame_count, uint16 pwm[N]``:
  magic 18458 with 16 channels (40 bytes), magic 29569 with 32 (72 bytes, ``SERVO_32_ENABLE``).
  PWM in microseconds, 0 = no output on that channel.  ``frame_rate`` is ArduPilot's ``rate_hz``:
  its compiled-in 1200 Hz in the very first packet, then ``1/dt`` of our timestamps pulled within
  1 Hz towards its ``SIM_RATE_HZ`` (``JSON::update``: ``adjust_frame_time(constrain_float(
  sitl->loop_rate_hz, rate_hz-1, rate_hz+1))``).  ``frame_count`` goes up by one per accepted
  reply (``frame_counter++`` at the end of ``recv_fdm``).
* **State reply** (us -> the packet's sender): one JSON object between newlines.  ArduPilot turns
  every ``\\n`` into a NUL and parses the text between the last two NULs, so a reply needs a
  leading newline too.  Its parser is ``strstr`` + ``sscanf``: for each key of its table it finds
  the section (``"imu"``), then the first occurrence of the key after it, skips ``key":`` and
  reads ``[%f, %f, %f]`` (so no space may follow the colon), or ``atof`` for a number.  Hence
  :func:`encode_reply` writes compact text, ``velocity`` before ``velocity_wind`` (the key
  ``velocity`` would otherwise be found inside ``velocity_wind``), never NaN or inf.
  Required: ``timestamp``, ``imu.gyro``, ``imu.accel_body``, ``velocity`` and one of
  ``attitude``/``quaternion``; ``position`` is optional but without it ArduPilot's GPS stays home.
* **Time**: ArduPilot's clock advances by the difference of successive timestamps (a step counted
  only when 0 < dt < 0.1 s); a timestamp going back prints "Detected physics reset".  Without a
  reply for about 1 s ArduPilot sends the same frame (same ``frame_count``) again; a reply it
  cannot parse makes it send the same frame again at once.

Per :meth:`JsonBridge.update` (every ``period_steps`` physics steps): the state reply for ``t_us``
goes to the address the last packet came from, then the bridge waits for a packet with a *new*
``frame_count``, whose PWM become the commands for the next period.  A repeated frame is answered
again with the same reply and not stepped; a ``frame_count`` going back is a restarted ArduPilot
(counted, lockstep goes on); bad datagrams are counted and ignored.  No packet within
``reply_timeout_s`` resends the reply; ``max_timeouts`` of those in a row fail the run with
:class:`~sitl.controllers.SourceError`.

Wall-clock pacing lives only in :class:`JsonBridge` (an optional speed factor; by default as
fast as ArduPilot runs, since ArduPilot paces itself with ``--speedup``); nothing wall-clock
reaches the physics or the log.
"""
from __future__ import annotations

import math
import select
import socket
import struct
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from vehicle_models import state as S
from vehicle_models.atmosphere import RHO0_KG_M3
from vehicle_models.frames import quat_mul_s, rot_n2b

from ..clock import US_PER_S, WallSchedule
from ..controllers import SourceError, SourceFinished
from ..transport import SPIN_S, TransportError

# --- SIM_JSON.h ------------------------------------------------------------------------------
SERVO_MAGIC_16 = 18458                      # struct servo_packet_16: magic = 18458
SERVO_MAGIC_32 = 29569                      # struct servo_packet_32: magic = 29569
SERVO_PACKET_16 = struct.Struct("<HHI16H")  # magic, frame_rate, frame_count, pwm[16]: 40 bytes
SERVO_PACKET_32 = struct.Struct("<HHI32H")  # magic, frame_rate, frame_count, pwm[32]: 72 bytes
_SERVO_LAYOUT = {SERVO_PACKET_16.size: (SERVO_MAGIC_16, SERVO_PACKET_16),
                 SERVO_PACKET_32.size: (SERVO_MAGIC_32, SERVO_PACKET_32)}
JSON_BASE_PORT = 9002                       # SIM_JSON.h control_port; SITL adds 10 x instance (-I N)
INSTANCE_PORT_STRIDE = 10
BOOT_FRAME_RATE_HZ = 1200                   # ArduPilot's rate_hz before it has seen a timestamp
TIMESTAMP_STEP_MAX_S = 0.1                  # recv_fdm: a timestamp step counts only when 0 < dt < 0.1 s
RX_BYTES = 2048                             # one datagram; anything longer than 72 bytes is bad anyway
_WARN_FIRST = 5                             # warnings of one kind printed before going quiet


def json_port(instance: int) -> int:
    """The UDP port ArduPilot ``-I instance`` sends its servo packets to (9002 + 10 x instance)."""
    if instance < 0:
        raise ValueError(f"an instance >= 0, got {instance}")
    return JSON_BASE_PORT + INSTANCE_PORT_STRIDE * instance


def _stderr(msg: str) -> None:
    print(f"vtol-sitl: warning: {msg}", file=sys.stderr, flush=True)


# --- servo packets ---------------------------------------------------------------------------
class BadServoPacket(ValueError):
    """A datagram that is not one of ArduPilot's servo packets; the message says why."""


def decode_servo_packet(data: bytes | bytearray | memoryview) -> tuple[int, int, tuple[int, ...]]:
    """One servo datagram -> ``(frame_rate_hz, frame_count, pwm_us)`` (16 or 32 PWM values, µs,
    0 = no output).  Raises :class:`BadServoPacket` for a wrong length, an unknown or mismatched
    magic, or a zero frame rate."""
    n = len(data)
    layout = _SERVO_LAYOUT.get(n)
    if layout is None:
        raise BadServoPacket(f"{n} bytes, not a servo packet ({SERVO_PACKET_16.size} bytes with 16 channels "
                             f"or {SERVO_PACKET_32.size} with 32)")
    magic_expected, packet = layout
    values = packet.unpack(data)
    magic, frame_rate_hz, frame_count = values[0], values[1], values[2]
    if magic != magic_expected:
        known = {SERVO_MAGIC_16: "16", SERVO_MAGIC_32: "32"}.get(magic)
        what = f"the {known}-channel magic" if known else "an unknown magic"
        raise BadServoPacket(f"magic {magic} ({what}) in a {n}-byte packet, which needs {magic_expected}")
    if frame_rate_hz == 0:
        raise BadServoPacket(f"frame_rate 0 in frame {frame_count}")
    return frame_rate_hz, frame_count, values[3:]


def encode_servo_packet(frame_rate_hz: int, frame_count: int, pwm_us: Sequence[int]) -> bytes:
    """A servo packet as ArduPilot's ``JSON::output_servos`` sends it (16 or 32 channels): for
    tests and stand-in peers."""
    if len(pwm_us) == 16:
        return SERVO_PACKET_16.pack(SERVO_MAGIC_16, frame_rate_hz, frame_count, *pwm_us)
    if len(pwm_us) == 32:
        return SERVO_PACKET_32.pack(SERVO_MAGIC_32, frame_rate_hz, frame_count, *pwm_us)
    raise ValueError(f"16 or 32 PWM values, got {len(pwm_us)}")


# --- the state reply -------------------------------------------------------------------------
class NonFiniteState(ValueError):
    """A reply field is NaN or inf: ArduPilot's atof/sscanf would take it, so it is never sent."""


_F = "%.9g"      # float32 fields (Vector3f, float): 9 significant digits round-trip a float
_D = "%.12g"     # double fields (position, Vector3d): 1 µm at 1000 km
#: the reply's value names in order (before the optional ones), for error messages
REPLY_FIELDS = ("imu.gyro[0]", "imu.gyro[1]", "imu.gyro[2]",
                "imu.accel_body[0]", "imu.accel_body[1]", "imu.accel_body[2]",
                "position[0]", "position[1]", "position[2]",
                "velocity[0]", "velocity[1]", "velocity[2]",
                "quaternion[0]", "quaternion[1]", "quaternion[2]", "quaternion[3]")


@lru_cache(maxsize=None)
def reply_template(airspeed: bool = False, wind: bool = False,
                   rangefinder: bool = False) -> tuple[str, tuple[str, ...]]:
    """The ``%`` template of one reply and the names of its values after the timestamp's two
    integers (seconds, microseconds).  Key order matters to ArduPilot's ``strstr`` parser only in
    that ``velocity`` comes before ``velocity_wind``."""
    v3f, v3d = ",".join((_F,) * 3), ",".join((_D,) * 3)
    text = ('\n{"timestamp":%d.%06d,"imu":{"gyro":[' + v3f + '],"accel_body":[' + v3f + ']},'
            '"position":[' + v3d + '],"velocity":[' + v3f + '],"quaternion":[' + ",".join((_F,) * 4) + ']')
    names = REPLY_FIELDS
    if airspeed:
        text += ',"airspeed":' + _F
        names += ("airspeed",)
    if wind:
        text += ',"velocity_wind":[' + v3f + ']'
        names += ("velocity_wind[0]", "velocity_wind[1]", "velocity_wind[2]")
    if rangefinder:
        text += ',"rng_1":' + _F
        names += ("rng_1",)
    return text + "}\n", names


def _non_finite(names: tuple[str, ...], values: tuple[float, ...], t_us: int) -> NonFiniteState:
    bad = [f"{k} = {v!r}" for k, v in zip(names, values) if not math.isfinite(v)]
    return NonFiniteState(f"non-finite state at t = {t_us / US_PER_S:.6f} s, not sent to ArduPilot: "
                          + ", ".join(bad))


def format_reply(t_us: int, values: tuple[float, ...], template: tuple[str, tuple[str, ...]]) -> bytes:
    """``template`` (from :func:`reply_template`) filled with the timestamp ``t_us`` (µs, written
    exactly as seconds with six decimals) and ``values``; :class:`NonFiniteState` if any is NaN/inf."""
    # NaN and inf survive a sum; a finite sum that overflowed only costs the exact check
    if not math.isfinite(sum(values)) and not all(math.isfinite(v) for v in values):
        raise _non_finite(template[1], values, t_us)
    s, us = divmod(t_us, US_PER_S)
    return (template[0] % (s, us, *values)).encode("ascii")


def encode_reply(t_us: int, gyro_B: Sequence[float], accel_B: Sequence[float], position_N: Sequence[float],
                 velocity_N: Sequence[float], q_NB: Sequence[float], airspeed_m_s: float | None = None,
                 velocity_wind_N: Sequence[float] | None = None, rng_1_m: float | None = None) -> bytes:
    """One reply for SIM_JSON.cpp: ``timestamp`` (s, from ``t_us`` µs >= 0), ``imu.gyro`` (body
    rates, rad/s), ``imu.accel_body`` (specific force, body, m/s^2: [0, 0, -9.81] at rest level),
    ``position`` (NED from home, m), ``velocity`` (NED, m/s), ``quaternion`` ([w, x, y, z], body
    FRD -> NED, ArduPilot's ``Quaternion::rotation_matrix`` body-to-earth DCM) and, if given,
    ``airspeed`` (m/s, what ArduPilot's pitot reads), ``velocity_wind`` (NED, m/s), ``rng_1`` (m)."""
    if t_us < 0:
        raise ValueError(f"a timestamp >= 0 µs, got {t_us}")
    values = (*gyro_B, *accel_B, *position_N, *velocity_N, *q_NB)
    if len(values) != 16:
        raise ValueError(f"3 + 3 + 3 + 3 + 4 state values, got {len(values)}")
    if airspeed_m_s is not None:
        values += (airspeed_m_s,)
    if velocity_wind_N is not None:
        values += tuple(velocity_wind_N)
    if rng_1_m is not None:
        values += (rng_1_m,)
    template = reply_template(airspeed_m_s is not None, velocity_wind_N is not None, rng_1_m is not None)
    return format_reply(t_us, tuple(float(v) for v in values), template)


# --- PWM -> commands -------------------------------------------------------------------------
@dataclass(frozen=True)
class PwmChannel:
    """One ArduPilot output driving one actuator.

    ``index``: position in the servo packet's ``pwm[]`` (ArduPilot's ``SERVO<index+1>``);
    ``actuator``: position in ``Vehicle.actuators``.  The PWM is first normalised the way
    ArduPilot's ``SRV_Channel`` produced it from its ``SERVOn_MIN/MAX/TRIM``: a ``"motor"``
    (range output: throttle, motors, tilt) as 0..1 over ``pwm_min_us..pwm_max_us``; a ``"servo"``
    (angle output: elevons, ailerons) as -1..1 around ``pwm_trim_us``, each side over its own span
    (``SRV_Channel::pwm_from_angle``).  Then ``command = offset + scale x normalised``, clipped to
    the actuator's command range.  ``SERVOn_REVERSED`` is ArduPilot's side (its PWM arrives
    reversed already); a surface whose positive direction differs from ours takes ``scale -1``.
    PWM 0 (ArduPilot outputs nothing on that channel) gives the actuator's idle command.
    """
    index: int
    actuator: int
    kind: str = "servo"
    pwm_min_us: float = 1000.0
    pwm_max_us: float = 2000.0
    pwm_trim_us: float = 1500.0
    scale: float = 1.0
    offset: float = 0.0

    def __post_init__(self):
        if not 0 <= self.index < 32:
            raise ValueError(f"PWM channel index in 0..31 (SERVO1..SERVO32), got {self.index}")
        if self.kind not in ("motor", "servo"):
            raise ValueError(f"kind 'motor' or 'servo', got {self.kind!r}")
        if not self.pwm_min_us < self.pwm_max_us:
            raise ValueError(f"pwm_min_us < pwm_max_us, got {self.pwm_min_us:g}, {self.pwm_max_us:g}")
        if self.kind == "servo" and not self.pwm_min_us < self.pwm_trim_us < self.pwm_max_us:
            raise ValueError(f"a servo's trim strictly between its min and max, got {self.pwm_min_us:g} < "
                             f"{self.pwm_trim_us:g} < {self.pwm_max_us:g}")
        if self.scale == 0.0 or not math.isfinite(self.scale) or not math.isfinite(self.offset):
            raise ValueError(f"a finite non-zero scale and a finite offset, got {self.scale!r}, {self.offset!r}")


def channel_rows(channels: Sequence[PwmChannel], cmd_min: Sequence[float], cmd_max: Sequence[float],
                 u_idle: Sequence[float]) -> tuple[tuple, ...]:
    """The flat rows :func:`pwm_to_commands` reads, one per channel: (index, actuator, is_motor,
    pwm_min, pwm_max, pwm_trim, scale, offset, cmd_min, cmd_max, idle).  Each actuator once."""
    used: set[int] = set()
    rows = []
    for c in channels:
        if not 0 <= c.actuator < len(u_idle) or c.actuator in used:
            raise ValueError(f"channel {c.index}: an actuator index in 0..{len(u_idle) - 1} mapped once, "
                             f"got {c.actuator}")
        used.add(c.actuator)
        a = c.actuator
        rows.append((c.index, a, c.kind == "motor", float(c.pwm_min_us), float(c.pwm_max_us), float(c.pwm_trim_us),
                     float(c.scale), float(c.offset), float(cmd_min[a]), float(cmd_max[a]), float(u_idle[a])))
    return tuple(rows)


def pwm_to_commands(pwm_us: Sequence[int], rows: tuple[tuple, ...], u: np.ndarray) -> None:
    """Write the commands of ``pwm_us`` (µs) into ``u`` for each row of :func:`channel_rows`
    (actuators without a row keep their value)."""
    n = len(pwm_us)
    for index, a, motor, lo, hi, trim, scale, offset, cmin, cmax, idle in rows:
        p = pwm_us[index] if index < n else 0
        if p == 0:
            u[a] = idle
            continue
        if motor:
            v = (p - lo) / (hi - lo)
            v = 0.0 if v < 0.0 else 1.0 if v > 1.0 else v
        else:
            v = (p - trim) / (hi - trim) if p >= trim else (p - trim) / (trim - lo)
            v = -1.0 if v < -1.0 else 1.0 if v > 1.0 else v
        v = offset + scale * v
        u[a] = cmin if v < cmin else cmax if v > cmax else v


# --- the lockstep source ---------------------------------------------------------------------
_IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)


class JsonBridge:
    """:class:`~sitl.controllers.ActuatorSource` driven by ArduPilot's JSON backend (module docstring).

    ``vehicle``: the physics (``outputs``, ``actuators``, ``command_vector``, ``mean_wind_N``);
    ``channels``: its PWM map; ``physics_rate_hz`` / ``period_steps``: the runner's step rate
    and how many steps one ArduPilot frame lasts (the frame rate is their ratio: set ArduPilot's
    ``SIM_RATE_HZ`` or ``--rate`` to it; QuadPlane's pre-arm checks want >= 1.8 x
    ``SCHED_LOOP_RATE``, 540 Hz at its 300 Hz).  ``port`` None: 9002 + 10 x ``instance``
    (0: an ephemeral port, see :attr:`address`).  ``speed_factor`` None: no pacing.

    ``airspeed``: send the pitot's reading (equivalent airspeed of the forward air velocity,
    ``SIM_Aircraft::update_eas_airspeed``'s ``airspeed_pitot``; without it ArduPilot derives one
    from ``velocity`` with no wind).  ``wind``: send the steady wind as ``velocity_wind``.
    ``rangefinder_max_m``: send ``rng_1``, the distance to flat ground (z = 0) along
    ``rangefinder_axis_A`` (unit vector in ArduPilot's body frame; down by default, (-1, 0, 0)
    for a tailsitter's tail-facing ``RNGFND1_ORIENT 12``), ``rangefinder_max_m`` when out of range.
    ``board_q_BA``: ArduPilot's body frame A in the vehicle's FRD frame B (identity: ArduPilot
    flies a tailsitter in its fixed-wing frame, nose up = pitch +90 deg).

    ``require_frame_rate``: fail when ArduPilot's frame rate (after its first packet) is not
    the configured one within ``frame_rate_tolerance_hz`` for ``FRAME_RATE_PATIENCE`` frames.
    """

    #: set by whoever is shutting ArduPilot down: its silence then ends the run as a completed one
    stopping: bool = False
    #: None, or a callable returning None while ArduPilot's process lives and a description of
    #: its exit once it has gone (a launcher's; checked whenever a wait for a packet times out)
    peer_exit: Callable[[], str | None] | None = None
    FRAME_RATE_PATIENCE = 3     # consecutive frames at a wrong rate before failing

    def __init__(self, vehicle, channels: Sequence[PwmChannel], physics_rate_hz: int, period_steps: int = 1, *,
                 host: str = "127.0.0.1", port: int | None = None, instance: int = 0,
                 speed_factor: float | None = None, connect_timeout_s: float = 60.0,
                 reply_timeout_s: float = 1.0, max_timeouts: int = 5, max_repeats: int = 100,
                 require_frame_rate: bool = True, frame_rate_tolerance_hz: float = 0.0,
                 airspeed: bool = True, wind: bool = False, rangefinder_max_m: float | None = None,
                 rangefinder_axis_A: tuple[float, float, float] = (0.0, 0.0, 1.0),
                 board_q_BA: tuple[float, float, float, float] | None = None,
                 warn: Callable[[str], None] = _stderr):
        if physics_rate_hz <= 0 or period_steps <= 0:
            raise ValueError(f"a positive physics rate and period, got {physics_rate_hz} Hz, {period_steps} steps")
        if speed_factor is not None and not speed_factor > 0.0:
            raise ValueError(f"a speed factor > 0 (or None: no pacing), got {speed_factor!r}")
        if reply_timeout_s <= 0.0 or connect_timeout_s <= 0.0 or max_timeouts < 1 or max_repeats < 1:
            raise ValueError("positive timeouts and counts")
        self.vehicle, self.warn_fn = vehicle, warn
        self.period_steps = period_steps
        self.exchange_rate_hz = physics_rate_hz / period_steps
        self.exchange_s = 1.0 / self.exchange_rate_hz
        self.wall_period_s = 0.0 if speed_factor is None else self.exchange_s / speed_factor
        self.connect_timeout_s, self.reply_timeout_s = connect_timeout_s, reply_timeout_s
        self.max_timeouts, self.max_repeats = max_timeouts, max_repeats
        self.require_frame_rate, self.frame_rate_tolerance_hz = require_frame_rate, frame_rate_tolerance_hz
        self.u_idle = np.asarray(vehicle.command_vector({}), dtype=float).copy()
        self.u = self.u_idle.copy()
        acts = vehicle.actuators
        self.rows = channel_rows(channels, [a.cmd_min for a in acts], [a.cmd_max for a in acts], self.u_idle)
        self.send_airspeed = airspeed
        self.rng_max_m = None if rangefinder_max_m is None else float(rangefinder_max_m)
        ax = np.asarray(rangefinder_axis_A, dtype=float)
        if self.rng_max_m is not None and not (self.rng_max_m > 0.0 and abs(np.linalg.norm(ax) - 1.0) < 1e-6):
            raise ValueError("a positive rangefinder_max_m and a unit rangefinder_axis_A")
        self.rng_axis_A = tuple(float(c) for c in ax)
        self.board_q_BA = None if board_q_BA is None or tuple(board_q_BA) == _IDENTITY_Q else tuple(board_q_BA)
        self.template = reply_template(airspeed, wind, self.rng_max_m is not None)
        self.wind_N = vehicle.mean_wind_N if wind else None        # Vehicle's live steady wind (a property)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        port = json_port(instance) if port is None else port
        try:
            self.sock.bind((host, port))
        except OSError as e:
            self.sock.close()
            raise TransportError(e.errno, f"cannot bind UDP {host}:{port} for ArduPilot's servo packets: "
                                          f"{e.strerror or e}") from None
        self.sock.setblocking(False)
        self.address: tuple[str, int] = self.sock.getsockname()
        self.rx = bytearray(RX_BYTES)
        self.rx_view = memoryview(self.rx)
        self.peer: tuple[str, int] | None = None
        self.frame_count: int | None = None         # of the frame whose commands are in force
        self.frame_rate_hz: int | None = None       # as ArduPilot's last packet reported it
        self.boot_frame_rate_hz: int | None = None  # its first packet's (its compiled-in default)
        self.channels_in_packet: int | None = None
        self.last_reply = b""
        self.frames_since_start = 0                 # new frames since the first packet or a restart
        self.rate_mismatches = 0
        self.consecutive_timeouts = 0
        self.consecutive_repeats = 0
        self.counts = dict.fromkeys(("frames", "repeats", "restarts", "frame_gaps", "reply_timeouts",
                                     "bad_packets", "peer_changes", "replies", "frame_rate_mismatches"), 0)
        self.wall = WallSchedule()
        self.lockstep_wall_s = 0.0
        self.lockstep_intervals = 0
        self._lockstep_last: float | None = None
        self.connect_wait_s = 0.0
        self.warnings: dict[str, int] = {}

    # --- ActuatorSource --------------------------------------------------------------------
    def reset(self, t_us: int, x: np.ndarray) -> np.ndarray:
        """Wait (at most ``connect_timeout_s``) for ArduPilot's first servo packet: its commands
        hold until the first update, which answers it with the state then."""
        t0 = time.perf_counter()
        deadline = t0 + self.connect_timeout_s
        while True:
            got = self._receive(min(0.25, deadline - time.perf_counter()))
            if got is not None:
                frame_rate_hz, frame_count, pwm, sender = got
                self.peer = sender
                self.boot_frame_rate_hz = frame_rate_hz
                self._accept(frame_rate_hz, frame_count, pwm)
                break
            if time.perf_counter() >= deadline:
                self._check_peer("waiting for its first servo packet")
                raise SourceError(f"no servo packet from ArduPilot on UDP {self.where()} within "
                                  f"{self.connect_timeout_s:g} s (start it with --model JSON:<this host> and "
                                  f"-I N for port {JSON_BASE_PORT} + {INSTANCE_PORT_STRIDE} N, and with --serial0 "
                                  "tcp:0 so that it does not wait for a ground station)")
            self._check_peer("waiting for its first servo packet")
        self.connect_wait_s += time.perf_counter() - t0
        self.wall.restart()
        return self.u

    def update(self, t_us: int, x: np.ndarray) -> np.ndarray:
        """Answer the frame in force with the state at ``t_us``; wait for ArduPilot's next frame."""
        self.last_reply = self._reply(t_us, x)
        self._send(self.last_reply)
        self._await_frame(t_us)
        if self.wall_period_s:
            self.wall.wait(self.wall_period_s)
        now = time.perf_counter()
        if self._lockstep_last is not None:
            self.lockstep_wall_s += now - self._lockstep_last
            self.lockstep_intervals += 1
        self._lockstep_last = now
        return self.u

    def close(self) -> None:
        self.sock.close()

    def stats(self) -> dict:
        sim_s = self.lockstep_intervals * self.exchange_s
        return {"transport": "udp", "address": self.where(),
                "peer": None if self.peer is None else f"{self.peer[0]}:{self.peer[1]}", **self.counts,
                "exchange_rate_hz": self.exchange_rate_hz, "frame_rate_hz": self.frame_rate_hz,
                "boot_frame_rate_hz": self.boot_frame_rate_hz, "channels_in_packet": self.channels_in_packet,
                "last_frame_count": self.frame_count, "warnings": dict(self.warnings),
                "lockstep_wall_s": self.lockstep_wall_s, "lockstep_simulated_s": sim_s,
                "lockstep_real_time_factor": sim_s / self.lockstep_wall_s if self.lockstep_wall_s > 0 else None,
                "connect_wait_s": self.connect_wait_s}

    def where(self) -> str:
        """``host:port`` this bridge receives ArduPilot's servo packets on."""
        return f"{self.address[0]}:{self.address[1]}"

    # --- the reply -------------------------------------------------------------------------
    def _reply(self, t_us: int, x: np.ndarray) -> bytes:
        """The state reply for ``x`` at ``t_us`` (in ArduPilot's body frame when ``board_q_BA``)."""
        o = self.vehicle.outputs(t_us / US_PER_S, x, self.u).tolist()
        xs = x.tolist()
        w, q = S.I_W0, S.I_Q0
        sf = S.OUT_SF_B
        if self.board_q_BA is None:
            values = (xs[w], xs[w + 1], xs[w + 2], o[sf], o[sf + 1], o[sf + 2],
                      xs[0], xs[1], xs[2], xs[3], xs[4], xs[5], xs[q], xs[q + 1], xs[q + 2], xs[q + 3])
            qa = (xs[q], xs[q + 1], xs[q + 2], xs[q + 3])
        else:
            bw, bx, by, bz = self.board_q_BA
            qa = tuple(quat_mul_s(xs[q], xs[q + 1], xs[q + 2], xs[q + 3], bw, bx, by, bz))
            values = (*rot_n2b(bw, bx, by, bz, xs[w], xs[w + 1], xs[w + 2]),
                      *rot_n2b(bw, bx, by, bz, o[sf], o[sf + 1], o[sf + 2]),
                      xs[0], xs[1], xs[2], xs[3], xs[4], xs[5], *qa)
        if self.send_airspeed:
            # body-axis forward air velocity V cos(alpha) cos(beta), as equivalent airspeed
            fwd = o[S.OUT_AIRSPEED] * math.cos(o[S.OUT_ALPHA]) * math.cos(o[S.OUT_BETA])
            values += (max(fwd, 0.0) * math.sqrt(max(o[S.OUT_RHO], 0.0) / RHO0_KG_M3),)
        if self.wind_N is not None:
            values += (float(self.wind_N[0]), float(self.wind_N[1]), float(self.wind_N[2]))
        if self.rng_max_m is not None:
            values += (self._range_m(xs[2], qa),)
        try:
            return format_reply(t_us, values, self.template)
        except NonFiniteState as e:
            raise SourceError(str(e)) from None

    def _range_m(self, down_m: float, q_NA: tuple[float, float, float, float]) -> float:
        """Distance to the ground plane z = 0 along the rangefinder's axis; its maximum when the
        axis points less than 60 deg from straight down, or beyond it."""
        ax, ay, az = self.rng_axis_A
        w, a, b, c = q_NA
        # down (N-frame z) component of R(q_NA) axis
        d = 2.0 * (a * c - w * b) * ax + 2.0 * (b * c + w * a) * ay + (1.0 - 2.0 * (a * a + b * b)) * az
        height = -down_m
        if d < 0.5 or height < 0.0:
            return self.rng_max_m
        return min(height / d, self.rng_max_m)

    # --- receiving -------------------------------------------------------------------------
    def _send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.peer)
            self.counts["replies"] += 1
        except (BlockingIOError, ConnectionRefusedError):
            pass    # buffer full, or ArduPilot's port gone (ICMP): a lost datagram; ArduPilot resends

    def _receive(self, timeout_s: float) -> tuple[int, int, tuple[int, ...], tuple[str, int]] | None:
        """One valid servo packet within ``timeout_s``: (frame_rate, frame_count, pwm, sender); a
        bad datagram is counted, warned of and skipped.  None when nothing valid came in time."""
        deadline = time.perf_counter() + max(timeout_s, 0.0)
        spin_end = time.perf_counter() + min(SPIN_S, max(timeout_s, 0.0))
        while True:
            try:
                n, sender = self.sock.recvfrom_into(self.rx_view)
            except (BlockingIOError, ConnectionRefusedError):
                now = time.perf_counter()
                if now < spin_end:
                    continue
                left = deadline - now
                if left <= 0.0 or not select.select([self.sock], [], [], left)[0]:
                    return None
                continue
            try:
                frame_rate_hz, frame_count, pwm = decode_servo_packet(self.rx_view[:n])
            except BadServoPacket as e:
                self.counts["bad_packets"] += 1
                self._warn("bad_packet", f"ignored a datagram from {sender[0]}:{sender[1]}: {e}")
                continue
            return frame_rate_hz, frame_count, pwm, sender

    def _await_frame(self, t_us: int) -> None:
        """Wait for a frame with a new ``frame_count`` and apply it (module docstring)."""
        while True:
            got = self._receive(self.reply_timeout_s)
            if got is None:
                self._timeout(t_us)
                self._send(self.last_reply)     # ArduPilot may have lost it; it only resends after ~1 s
                continue
            self.consecutive_timeouts = 0
            frame_rate_hz, frame_count, pwm, sender = got
            if sender != self.peer:
                self.counts["peer_changes"] += 1
                self.peer = sender
            if frame_count == self.frame_count:
                self.counts["repeats"] += 1
                self.consecutive_repeats += 1
                if self.consecutive_repeats >= self.max_repeats:
                    raise SourceError(
                        f"ArduPilot sent frame {frame_count} {self.consecutive_repeats + 1} times at t = "
                        f"{t_us / US_PER_S:.6f} s: it does not accept the replies (its console says why, "
                        f"e.g. 'Failed to parse Vector3f' or 'Did not contain all mandatory fields')")
                self._send(self.last_reply)
                continue
            if self.frame_count is not None and frame_count < self.frame_count:
                self.counts["restarts"] += 1
                self.frames_since_start = 0
                self._warn("restart", f"ArduPilot's frame_count went back from {self.frame_count} to {frame_count} "
                                      f"at t = {t_us / US_PER_S:.6f} s: a restarted ArduPilot (lockstep goes on)")
            elif self.frame_count is not None and frame_count > self.frame_count + 1:
                self.counts["frame_gaps"] += 1
                self._warn("frame_gap", f"ArduPilot's frame_count jumped from {self.frame_count} to {frame_count}: "
                                        "another physics may be answering it too")
            self._accept(frame_rate_hz, frame_count, pwm)
            return

    def _accept(self, frame_rate_hz: int, frame_count: int, pwm: tuple[int, ...]) -> None:
        """A new frame: its commands, its counters and the frame rate check."""
        self.consecutive_repeats = 0
        self.frame_count = frame_count
        self.frame_rate_hz = frame_rate_hz
        self.channels_in_packet = len(pwm)
        self.counts["frames"] += 1
        pwm_to_commands(pwm, self.rows, self.u)
        # ArduPilot's first packet carries its compiled-in rate; from the second on, its rate_hz
        # follows our timestamps, pulled within 1 Hz towards its SIM_RATE_HZ
        if self.frames_since_start >= 1 and abs(frame_rate_hz - self.exchange_rate_hz) > self.frame_rate_tolerance_hz:
            self.counts["frame_rate_mismatches"] += 1
            self.rate_mismatches += 1
            msg = (f"ArduPilot runs its physics frames at {frame_rate_hz} Hz but this run exchanges at "
                   f"{self.exchange_rate_hz:g} Hz (physics_rate_hz / period_steps): set ArduPilot's SIM_RATE_HZ "
                   f"{self.exchange_rate_hz:g} (or --rate {self.exchange_rate_hz:g})")
            if self.require_frame_rate and self.rate_mismatches >= self.FRAME_RATE_PATIENCE:
                raise SourceError(msg)
            if not self.require_frame_rate:
                self._warn("frame_rate", msg)
        else:
            self.rate_mismatches = 0
        self.frames_since_start += 1

    def _timeout(self, t_us: int) -> None:
        where = f"frame {self.frame_count} (t = {t_us / US_PER_S:.6f} s)"
        if self.stopping:
            raise SourceFinished(f"ArduPilot stopped sending servo packets while being shut down, after {where}")
        self.counts["reply_timeouts"] += 1
        self.consecutive_timeouts += 1
        n = self.consecutive_timeouts
        self._check_peer(f"waiting for the frame after {where}")
        if n >= self.max_timeouts:
            raise SourceError(f"no servo packet from ArduPilot ({self.peer[0]}:{self.peer[1]} -> UDP {self.where()}) "
                              f"after {n} consecutive waits of {self.reply_timeout_s:g} s for the frame after {where}")
        self._warn("timeout", f"no servo packet from ArduPilot within {self.reply_timeout_s:g} s after {where}; "
                              f"reply sent again ({n}/{self.max_timeouts})")

    def _check_peer(self, doing: str) -> None:
        """Fail at once if ArduPilot's process has exited (rather than wait out a timeout)."""
        gone = self.peer_exit() if self.peer_exit is not None else None
        if gone is None:
            return
        if self.stopping and self.frame_count is not None:
            raise SourceFinished(f"ArduPilot was shut down ({gone})")
        raise SourceError(f"{gone}, {doing}")

    def _warn(self, kind: str, msg: str) -> None:
        n = self.warnings.get(kind, 0) + 1
        self.warnings[kind] = n
        if n <= _WARN_FIRST:
            quiet = " (further warnings of this kind are counted, not printed)" if n == _WARN_FIRST else ""
            self.warn_fn(msg + quiet)
