"""Lockstep actuator source for an external autopilot speaking PX4's simulator MAVLink protocol.

Behaviour follows PX4's ``SimulatorMavlink.cpp`` and Gazebo-classic's ``mavlink_interface.cpp``:

* **Freewheel** until the first HIL_ACTUATOR_CONTROLS: every exchange sends HIL_SENSOR without
  waiting (PX4 is still booting and will not answer), paced at wall-clock rate x speed factor
  (real time under ``max_speed``); after ``boot_timeout_s`` of it the run fails, and a run that
  ends before lockstep ever began fails too (nothing flew the vehicle).
* **Lockstep** after it: every exchange sends one HIL_SENSOR (``id`` 0, ``time_usec`` = the
  simulation clock) and waits for one HIL_ACTUATOR_CONTROLS, at most ``reply_timeout_s`` wall;
  on a timeout the last commands are kept (Gazebo's "poll timeout"); after ``max_timeouts`` in a
  row the run stops with :class:`SourceError`.
* PX4's SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION is acknowledged and honoured; a HEARTBEAT
  goes out every simulated second.
* A TCP peer that disconnects may reconnect within ``reply_timeout_s x max_timeouts``; the
  bridge then freewheels again until actuator messages resume.

Per exchange, two compiled kernels do the work between the socket calls: :func:`_exchange_frames`
(sensor suite, noise, HIL_SENSOR and HIL_STATE_QUATERNION into one buffer) and
:func:`controls_datagram_kernel` (a read of exactly one HIL_ACTUATOR_CONTROLS: checked, decoded and
mapped to the vehicle's commands); anything else is parsed in Python (``mavlink_io.Parser``).

Wall-clock pacing lives here, never in the physics; nothing wall-clock reaches the log.
"""
from __future__ import annotations

import math
import sys
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from vehicle_models import ConfigError, Vehicle
from vehicle_models import state as S
from vehicle_models.atmosphere import RHO0_KG_M3
from vehicle_models.frames import quat_mul_s, rot_n2b
from vehicle_models.jit import jit, jit_inline

from . import mavlink_io as mav
from ..clock import US_PER_S, WallSchedule
from ..controllers import SourceError, SourceFinished
from ..disturbances.sensor_faults import DEVIATES as FAULT_DEVIATES
from ..disturbances.sensor_faults import (
    G_ACCEL,
    G_AIRSPEED,
    G_BARO,
    G_GYRO,
    G_MAG,
    T_SENT,
    SensorFaults,
    apply_sensor_faults,
)
from ..disturbances.sensor_faults import table as fault_table
from ..scenario import ExternalConfig, Scenario
from ..sensors import (
    GPS_EPH_M,
    GPS_EPV_M,
    GPS_SATELLITES,
    M_ACCEL,
    M_DIFF_PRESSURE,
    M_GYRO,
    M_MAG,
    M_N,
    M_PRESSURE,
    M_PRESSURE_ALT,
    M_TEMPERATURE,
    SAMPLED_BARO,
    SAMPLED_DIFF,
    SAMPLED_MAG,
    SU_BOARD_Q,
    SU_HOME_ALT,
    SU_MEAS,
    SUITE_DEVIATES,
    Gps,
    Home,
    NormalStream,
    SensorSuite,
    due,
    flat_earth_geodetic,
    sample_suite,
    wmm_field_ned_T,
)
from ..transport import TcpServer, UdpPeer

# sensor rates (Gazebo-classic's; the airspeed at 50 Hz, above PX4's 10 Hz minimum)
MAG_PERIOD_US = 10_000
BARO_PERIOD_US = 20_000
DIFF_PERIOD_US = 20_000
GPS_PERIOD_US = 100_000
HEARTBEAT_PERIOD_US = 1_000_000
SPARSE_WINDOW_EXCHANGES = 250             # 1 s at PX4's 250 Hz: max_timeouts within it fail the run
DEFAULT_HIL_STATE_INTERVAL_US = 5_000      # what PX4 asks for; used for "default rate" (0)
# deterministic UNIX time for HIL_GPS: 2026-01-01T00:00:00Z plus the simulated time
GPS_EPOCH_UNIX_US = 1_767_225_600 * US_PER_S
GPS_EPOCH_DECIMAL_YEAR = 2026.0
STALE_WINDOW_US = 1_000_000                 # a reply stamped this far back at most is "stale"
_WARN_FIRST = 5                             # warnings of one kind printed before going quiet


def _stderr(msg: str) -> None:
    print(f"vtol-sitl: warning: {msg}", file=sys.stderr, flush=True)


# --- the compiled per-exchange work --------------------------------------------------------------
CONTROLS_APPLIED, CONTROLS_DISARMED, CONTROLS_NOT_FINITE = 0, 1, 2
NOT_ONE_ACTUATOR_FRAME = -1


@jit
def _exchange_frames(t_us, x, out, suite, faults, z, iz, buf, seq, system_id, component_id, home_lat_deg,
                     home_lon_deg, ground_truth):
    """Sample the sensor suite at ``t_us``, apply the sensor faults (``faults``, a
    :mod:`~sitl.disturbances.sensor_faults` table) and pack what is sent as HIL_SENSOR (PX4's
    field groups, each all-or-nothing; a sensor that is off has its group cleared) into ``buf``,
    then, if ``ground_truth``, HIL_STATE_QUATERNION (the truth) behind it: (bytes written, next
    deviate index)."""
    iz, sampled = sample_suite(t_us, x, out, suite, z, iz)
    iz, off = apply_sensor_faults(faults, suite[SU_MEAS:SU_MEAS + M_N], z, iz)
    fields = 0
    if not off & (1 << G_ACCEL):
        fields |= mav.FIELDS_ACCEL
    if not off & (1 << G_GYRO):
        fields |= mav.FIELDS_GYRO
    if sampled & SAMPLED_MAG and not off & (1 << G_MAG):
        fields |= mav.FIELDS_MAG
    if sampled & SAMPLED_BARO and not off & (1 << G_BARO):
        fields |= mav.FIELDS_BARO
    if sampled & SAMPLED_DIFF and not off & (1 << G_AIRSPEED):
        fields |= mav.FIELDS_DIFF_PRESSURE
    m = faults[T_SENT:T_SENT + M_N]
    n = mav.hil_sensor_into(buf, seq, system_id, component_id, t_us,
                            m[M_ACCEL], m[M_ACCEL + 1], m[M_ACCEL + 2], m[M_GYRO], m[M_GYRO + 1], m[M_GYRO + 2],
                            m[M_MAG], m[M_MAG + 1], m[M_MAG + 2], m[M_PRESSURE], m[M_DIFF_PRESSURE],
                            m[M_PRESSURE_ALT], m[M_TEMPERATURE], fields, 0)
    if ground_truth:
        lat, lon, alt = flat_earth_geodetic(home_lat_deg, home_lon_deg, suite[SU_HOME_ALT], x[0], x[1], x[2])
        tas = out[S.OUT_AIRSPEED]
        ias = tas * math.sqrt(out[S.OUT_RHO] / RHO0_KG_M3)
        q0, w0, sf, b = S.I_Q0, S.I_W0, S.OUT_SF_B, SU_BOARD_Q
        bw, bx, by, bz = suite[b], suite[b + 1], suite[b + 2], suite[b + 3]
        # ground truth in the autopilot's body frame A, as its sensors: q_NA = q_NB (x) q_BA
        qw, qx, qy, qz = quat_mul_s(x[q0], x[q0 + 1], x[q0 + 2], x[q0 + 3], bw, bx, by, bz)
        p, q, r = rot_n2b(bw, bx, by, bz, x[w0], x[w0 + 1], x[w0 + 2])
        ax, ay, az = rot_n2b(bw, bx, by, bz, out[sf], out[sf + 1], out[sf + 2])
        n += mav.hil_state_quaternion_into(buf, n, seq + 1, system_id, component_id, t_us,
                                           qw, qx, qy, qz, p, q, r,
                                           lat, lon, alt, x[S.I_V0], x[S.I_V0 + 1], x[S.I_V0 + 2], ias, tas,
                                           ax, ay, az)
    return n, iz


# the output map's one flat array: controls[16], then the idle commands, then rows of
# (control index, actuator index, scale, offset, min, max)
MAP_CONTROLS, MAP_IDLE = 0, 16


def output_map(u_idle: np.ndarray, rows: list[tuple[int, int, float, float, float, float]]) -> np.ndarray:
    """The flat array :func:`map_controls` reads (layout above)."""
    return np.concatenate((np.zeros(16), u_idle, np.asarray(rows, dtype=float).ravel()))


@jit_inline
def map_controls(mode: int, u: np.ndarray, omap: np.ndarray) -> int:
    """Vehicle commands from PX4's controls (``omap[0:16]``): ``u[a] = clip(offset + scale c[i],
    min, max)`` for each row ``(i, a, scale, offset, min, max)`` while armed, the idle commands
    while not; a message with a NaN or inf anywhere is ignored.  Returns a ``CONTROLS_*`` code."""
    controls = omap[MAP_CONTROLS:MAP_CONTROLS + 16]
    nu = u.size
    chan = omap[MAP_IDLE + nu:].reshape((-1, 6))
    total = 0.0
    for i in range(16):
        total += controls[i]
    if not math.isfinite(total):
        return CONTROLS_NOT_FINITE
    if not mode & mav.MAV_MODE_FLAG_SAFETY_ARMED:
        u[:] = omap[MAP_IDLE:MAP_IDLE + nu]
        return CONTROLS_DISARMED
    for k in range(chan.shape[0]):
        v = chan[k, 3] + chan[k, 2] * controls[int(chan[k, 0])]
        u[int(chan[k, 1])] = min(max(v, chan[k, 4]), chan[k, 5])
    return CONTROLS_APPLIED


@jit
def map_controls_kernel(mode, u, omap):
    return map_controls(mode, u, omap)


@jit
def controls_datagram_kernel(rx, n, u, omap):
    """A read ``rx[:n]`` holding exactly one HIL_ACTUATOR_CONTROLS: applied, (``CONTROLS_*``,
    time_usec, flags); anything else: (``NOT_ONE_ACTUATOR_FRAME``, 0, 0), nothing applied."""
    ok, t_reply, mode, flags = mav.actuator_controls_datagram(rx, n, omap[MAP_CONTROLS:MAP_CONTROLS + 16])
    if not ok:
        return NOT_ONE_ACTUATOR_FRAME, 0, 0
    return map_controls(mode, u, omap), t_reply, flags


def warm_up_kernels(vehicle: Vehicle) -> None:
    """Load (or, on a fresh machine, compile: about 12 s) the per-exchange kernels with the
    argument types a run gives them, before any autopilot waits on them."""
    x = vehicle.initial_state((0.0, 0.0, -10.0))
    u = vehicle.command_vector({})
    out = vehicle.outputs(0.0, x, u)
    suite = SensorSuite((2e-5, 0.0, 4e-5), 0.0, 0.004, MAG_PERIOD_US, BARO_PERIOD_US, DIFF_PERIOD_US, None)
    z = np.zeros(SUITE_DEVIATES + FAULT_DEVIATES)
    buf = np.zeros(mav.TX_BYTES, np.uint8)
    for ground_truth in (False, True):
        _exchange_frames(0, x, out, suite.data, fault_table(1), z, 0, buf, 0, 1, 1, 0.0, 0.0, ground_truth)
    rx = np.zeros(mav.RX_BYTES, np.uint8)
    reply = mav.Encoder().hil_actuator_controls(0, [0.0] * 16, 0)
    rx[:len(reply)] = np.frombuffer(reply, np.uint8)
    omap = output_map(u, [(0, 0, 1.0, 0.0, 0.0, 1.0)])
    controls_datagram_kernel(rx, len(reply), u, omap)
    map_controls_kernel(0, u, omap)
    enc = mav.Encoder()
    enc.hil_sensor(0, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, 0.0, 0.0, 0.0, 0)
    enc.hil_gps(0, 0.0, 0.0, 0.0, 1.0, 1.0, (0.0,) * 3, 10)
    gps = Gps(Home(0.0, 0.0, 0.0), 0.1, 0.0, 0.1, NormalStream(np.random.default_rng(0)))
    gps.record(0, [0.0] * 6)
    gps.sample()            # the GPS noise (apply_noise) and flat_earth_geodetic
    _Every(GPS_PERIOD_US).due(0)
    mav.Parser().feed(reply)     # the checksum on the Python path


class _Every:
    """A simulated-time schedule: ``due(t)`` is True once per ``period_us``, by the sensors'
    own rule (:func:`sensors.due`: no drift, no catch-up burst after a late call)."""

    def __init__(self, period_us: int, first_us: int | None = None):
        self.sched = np.array([[period_us, period_us if first_us is None else first_us]], dtype=float)

    def due(self, t_us: int) -> bool:
        return due(self.sched, 0, t_us)


class Px4LockstepSource:
    """:class:`~sitl.controllers.ActuatorSource` driven by PX4 (or anything speaking its protocol)."""

    #: set by whoever is shutting the autopilot down: its disconnect (or, over UDP, its silence)
    #: then ends the run as a completed one instead of being waited for or failed
    stopping: bool = False
    #: None, or a callable returning None while the autopilot process lives and a description of
    #: its exit once it has gone (a launcher's; checked whenever a wait for the autopilot times out)
    peer_exit: Callable[[], str | None] | None = None

    def __init__(self, vehicle: Vehicle, sc: Scenario, rng: np.random.Generator,
                 warn: Callable[[str], None] = _stderr):
        cfg: ExternalConfig = sc.external
        if vehicle.control_map is None:
            raise ConfigError(vehicle.path, "px4", "a [px4] output table (this vehicle has no autopilot mapping)")
        self.cfg, self.vehicle, self.warn_fn = cfg, vehicle, warn
        self.period_steps = sc.physics_rate_hz // cfg.exchange_rate_hz
        self.exchange_us = US_PER_S // cfg.exchange_rate_hz
        self.wall_period_s = 0.0 if cfg.max_speed else self.exchange_us / US_PER_S / cfg.speed_factor
        # freewheel (PX4 booting) is paced even at max speed: real time, so PX4 boots on a sane clock
        self.freewheel_period_s = self.exchange_us / US_PER_S / (1.0 if cfg.max_speed else cfg.speed_factor)
        self.freewheel_since = 0.0          # perf_counter when the current freewheel began
        self.home = Home(sc.home_lat_deg, sc.home_lon_deg, sc.home_alt_msl_m)
        self.stream = NormalStream(rng)
        dt = self.exchange_us / US_PER_S
        field = wmm_field_ned_T(sc.home_lat_deg, sc.home_lon_deg, sc.home_alt_msl_m, GPS_EPOCH_DECIMAL_YEAR)
        self.suite = SensorSuite(field, sc.home_alt_msl_m, dt, MAG_PERIOD_US, BARO_PERIOD_US, DIFF_PERIOD_US,
                                 self.stream, tuple(cfg.noise), vehicle.control_map.board_q_BA)
        self.sensor_faults = SensorFaults(sc.faults, dt)
        self.gps = Gps(self.home, GPS_PERIOD_US / US_PER_S, cfg.gps_delay_s, dt,
                       self.stream if "gps" in cfg.noise else None, self.sensor_faults.gps.max_delay_s)
        u_idle = vehicle.command_vector({})
        self.u = u_idle.copy()
        self.omap = output_map(u_idle, [(c.index, c.actuator, c.scale, c.offset,
                                              vehicle.actuators[c.actuator].cmd_min,
                                              vehicle.actuators[c.actuator].cmd_max)
                                             for c in vehicle.control_map.channels])
        self.rx = np.zeros(mav.RX_BYTES, np.uint8)
        self.rx_view = memoryview(self.rx)[:mav.RX_SCRATCH]
        self.enc = mav.Encoder()
        self.parser = mav.Parser()
        warm_up_kernels(vehicle)    # before the socket opens: a fresh machine compiles for seconds
        self.transport = (TcpServer(cfg.host, cfg.port) if cfg.transport == "tcp"
                          else UdpPeer(cfg.host, cfg.port))
        self.lockstep = False
        self.wall = WallSchedule()
        self.consecutive_timeouts = 0
        # the exchanges of the last max_timeouts timeouts: as many within SPARSE_WINDOW_EXCHANGES fail
        # the run too (an autopilot that answers now and then would otherwise crawl for ever)
        self.recent_timeouts: deque = deque(maxlen=cfg.max_timeouts)
        self.exchanges = 0
        self.hil_state_interval_us = 0
        self.hil_state_next_us = 0
        self._reset_schedules()
        self.counts = dict.fromkeys(("actuator_msgs", "lockstep_exchanges", "freewheel_exchanges",
                                     "lockstep_starts", "reply_timeouts", "bad_controls", "commands",
                                     "unhandled_msgs", "heartbeats_received", "stale_replies"), 0)
        self.lockstep_start_exchange: int | None = None
        # wall time of lockstep only: the sum of the intervals between consecutive lockstep
        # exchanges (connection waits, PX4's boot and reconnections are counted apart)
        self.lockstep_wall_s = 0.0
        self.lockstep_intervals = 0
        self._lockstep_last: float | None = None
        self.connect_wait_s = 0.0
        self.freewheel_wall_s = 0.0
        self.warnings: dict[str, int] = {}

    # --- ActuatorSource --------------------------------------------------------------------
    def reset(self, t_us: int, x: np.ndarray) -> np.ndarray:
        """Wait for the autopilot to connect (TCP), then start freewheeling."""
        t0 = time.perf_counter()
        deadline = t0 + self.cfg.connect_timeout_s
        while not self.transport.wait_connected(min(0.25, max(deadline - time.perf_counter(), 0.0))):
            self._check_peer("waiting for it to connect")
            if time.perf_counter() >= deadline:
                raise SourceError(f"no autopilot connected to TCP {self._where()} within "
                                  f"{self.cfg.connect_timeout_s:g} s (start PX4 with simulator_mavlink)")
        self.freewheel_since = self.wall.restart()
        self.connect_wait_s += self.freewheel_since - t0
        return self.u

    def _check_peer(self, doing: str) -> None:
        """Fail at once if the autopilot's process has exited (rather than wait out a timeout)."""
        gone = self.peer_exit() if self.peer_exit is not None else None
        if gone is None:
            return
        if self.stopping and self.counts["lockstep_starts"]:
            raise SourceFinished(f"the autopilot was shut down ({gone})")
        raise SourceError(f"{gone}, {doing}")

    def update(self, t_us: int, x: np.ndarray) -> np.ndarray:
        """Send this exchange's sensors; in lockstep, wait for the reply (see module docstring)."""
        if not self.transport.connected:
            self._reconnect(t_us)
        self.exchanges += 1
        self.transport.send(self._sensor_frames(t_us, x))
        if self.lockstep:
            self.counts["lockstep_exchanges"] += 1
            self._await_reply(t_us)
            self._pace()
            now = time.perf_counter()
            if self._lockstep_last is not None:
                self.lockstep_wall_s += now - self._lockstep_last
                self.lockstep_intervals += 1
            self._lockstep_last = now
        else:
            self.counts["freewheel_exchanges"] += 1
            t0 = time.perf_counter()
            self._freewheel(t_us)
            self.freewheel_wall_s += time.perf_counter() - t0
        return self.u

    def close(self) -> None:
        self.transport.close()

    def stats(self) -> dict:
        p = self.parser
        return {"transport": self.transport.kind, "address": self._where(), **self.counts,
                "exchanges": self.exchanges, "lockstep_start_exchange": self.lockstep_start_exchange,
                "garbage_bytes": p.garbage_bytes, "bad_crc": p.bad_crc, "unknown_msgs": p.unknown,
                "frames_received": p.frames, "connections": self.transport.connections,
                "disconnects": self.transport.disconnects,
                "hil_state_interval_us": self.hil_state_interval_us, "warnings": dict(self.warnings),
                "lockstep_wall_s": self.lockstep_wall_s,
                "lockstep_simulated_s": self.lockstep_intervals * self.exchange_us / US_PER_S,
                "lockstep_real_time_factor": (self.lockstep_intervals * self.exchange_us / US_PER_S
                                              / self.lockstep_wall_s if self.lockstep_wall_s > 0 else None),
                "connect_wait_s": self.connect_wait_s, "freewheel_wall_s": self.freewheel_wall_s}

    # --- sensors ---------------------------------------------------------------------------
    def _reset_schedules(self) -> None:
        self.suite.reset_schedules()
        self.gps_due = _Every(GPS_PERIOD_US)
        self.hb_due = _Every(HEARTBEAT_PERIOD_US, first_us=0)

    def _sensor_frames(self, t_us: int, x: np.ndarray) -> bytes:
        """HIL_SENSOR (+ HIL_GPS, HIL_STATE_QUATERNION, HEARTBEAT when due) for the state at ``t_us``."""
        out = self.vehicle.outputs(t_us / US_PER_S, x, self.u)
        st, enc, sf = self.stream, self.enc, self.sensor_faults
        if sf.faults or sf.gps.faults:
            sf.update(t_us / US_PER_S)
        st.ensure(SUITE_DEVIATES + FAULT_DEVIATES)
        state = self.hil_state_interval_us and t_us >= self.hil_state_next_us
        if state:
            self.hil_state_next_us = max(self.hil_state_next_us + self.hil_state_interval_us, t_us)
        n, st.i = _exchange_frames(t_us, x, out, self.suite.data, sf.table, st.z, st.i, enc.buf, enc.seq,
                                   enc.system_id, enc.component_id, self.home.lat_deg, self.home.lon_deg, bool(state))
        enc.seq = (enc.seq + (2 if state else 1)) & 0xFF
        frames = enc.buf[:n].tobytes()
        self.gps.record(t_us, x[0:6].tolist())
        gps = self.gps_due.due(t_us)
        heartbeat = self.hb_due.due(t_us)
        if not (gps or heartbeat):
            return frames
        if gps:
            fix = self.gps.sample(sf.gps.extra_delay_s)
            if sf.gps.faults:
                fix = sf.gps.fix(fix, st)
            if fix is not None:
                frames += enc.hil_gps(GPS_EPOCH_UNIX_US + fix.t_us, fix.lat_deg, fix.lon_deg, fix.alt_msl_m,
                                      GPS_EPH_M, GPS_EPV_M, fix.vel_ned_m_s, GPS_SATELLITES)
        if heartbeat:
            frames += enc.heartbeat()
        return frames

    # --- receiving -------------------------------------------------------------------------
    def _pump(self, timeout_s: float, t_us: int) -> bool:
        """Read what arrives within ``timeout_s`` and act on it; True if the reply to ``t_us`` came.

        PX4 stamps HIL_ACTUATOR_CONTROLS with its clock, which lockstep sets from the last
        HIL_SENSOR: a reply stamped with the time of one of our earlier exchanges answers that
        exchange (late after a timeout, or queued while freewheeling). Its commands are applied,
        but it is not taken as this exchange's reply, so lockstep never slips behind. Any other
        stamp (0, or an autopilot's own clock) counts as the reply.
        """
        n = self.transport.recv_into(self.rx_view, timeout_s)
        if n <= 0:
            return False
        if not self.parser.buf:     # the usual read in lockstep: one HIL_ACTUATOR_CONTROLS, compiled
            status, t_reply, flags = controls_datagram_kernel(self.rx, n, self.u, self.omap)
            if status != NOT_ONE_ACTUATOR_FRAME:
                self.parser.frames += 1
                return self._controls_received(status, t_reply, flags, t_us)
        got = False
        p = self.parser
        before = (p.garbage_bytes, p.bad_crc, p.unknown)
        frames = p.feed(self.rx_view[:n], whole=self.transport.datagrams)
        if (p.garbage_bytes, p.bad_crc, p.unknown) != before:
            self._warn_bad_bytes(before)
        for f in frames:
            if f.msg_id == mav.MSG_HIL_ACTUATOR_CONTROLS:
                t_reply, controls, mode, flags = mav.decode_actuator_controls(f.payload)
                self.omap[MAP_CONTROLS:MAP_CONTROLS + 16] = controls
                status = map_controls_kernel(mode, self.u, self.omap)
                got = self._controls_received(status, t_reply, flags, t_us) or got
            elif f.msg_id == mav.MSG_COMMAND_LONG:
                self._command(f)
            elif f.msg_id == mav.MSG_HEARTBEAT:
                self.counts["heartbeats_received"] += 1
            else:
                self.counts["unhandled_msgs"] += 1
        return got

    def _warn_bad_bytes(self, before: tuple[int, int, int]) -> None:
        p = self.parser
        for kind, now, was, what in (("garbage", p.garbage_bytes, before[0], "bytes outside any MAVLink frame"),
                                     ("bad_crc", p.bad_crc, before[1], "frames with a bad checksum"),
                                     ("unknown_msgs", p.unknown, before[2],
                                      "frames with a message id outside MAVLink's common dialect")):
            if now > was:
                self._warn(kind, f"{now - was} {what} from the autopilot ignored ({now} so far)")

    def _controls_received(self, status: int, t_reply: int, flags: int, t_us: int) -> bool:
        """Count an applied (or refused) HIL_ACTUATOR_CONTROLS stamped ``t_reply``; True if it
        answers the exchange at ``t_us`` (see :meth:`_pump`)."""
        self.counts["actuator_msgs"] += 1
        if not flags & mav.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP and "no_lockstep" not in self.warnings:
            self._warn("no_lockstep", "the autopilot reports no lockstep (HIL_ACTUATOR_CONTROLS flags bit 0 "
                                      "clear: PX4 built without its lockstep scheduler); it runs on its own "
                                      "clock, so runs are neither paced by the simulator nor reproducible")
        if status == CONTROLS_NOT_FINITE:
            self.counts["bad_controls"] += 1
            self._warn("bad_controls", "HIL_ACTUATOR_CONTROLS with NaN/inf controls ignored (last commands kept)")
        if t_reply > 0 and 0 < t_us - t_reply <= STALE_WINDOW_US and t_reply % self.exchange_us == 0:
            self.counts["stale_replies"] += 1
            return False
        return True

    def _command(self, f: mav.Frame) -> None:
        self.counts["commands"] += 1
        command, params, _, _ = mav.decode_command_long(f.payload)
        result = mav.MAV_RESULT_UNSUPPORTED
        if command == mav.MAV_CMD_SET_MESSAGE_INTERVAL and int(params[0]) == mav.MSG_HIL_STATE_QUATERNION:
            interval = params[1]
            self.hil_state_interval_us = (0 if interval < 0 else
                                          DEFAULT_HIL_STATE_INTERVAL_US if interval == 0 else int(interval))
            self.hil_state_next_us = 0
            result = mav.MAV_RESULT_ACCEPTED
        self.transport.send(self.enc.command_ack(command, result, f.system_id, f.component_id))

    # --- lockstep, freewheel, pacing ---------------------------------------------------------
    def _await_reply(self, t_us: int) -> None:
        deadline = time.perf_counter() + self.cfg.reply_timeout_s
        while self.transport.connected:
            if self._pump(deadline - time.perf_counter(), t_us):
                self.consecutive_timeouts = 0
                return
            if time.perf_counter() >= deadline:
                break
        if not self.transport.connected:
            return          # the next update reconnects
        where = f"exchange {self.exchanges} (t = {t_us / US_PER_S:.3f} s, HIL_SENSOR time_usec {t_us})"
        if self.stopping:   # a PX4 shutting down stops answering: that is its end, not a timeout
            raise SourceFinished(f"the autopilot stopped answering while being shut down, at {where}")
        self.counts["reply_timeouts"] += 1
        self.consecutive_timeouts += 1
        n = self.consecutive_timeouts
        recent = self.recent_timeouts
        recent.append(self.exchanges)
        self._check_peer(f"waiting for HIL_ACTUATOR_CONTROLS at {where}")
        crawling = len(recent) == recent.maxlen and recent[-1] - recent[0] < SPARSE_WINDOW_EXCHANGES
        if n >= self.cfg.max_timeouts or crawling:
            imu_off = self.sensor_faults.imu_off()
            hint = (f"; the {imu_off} is off by a [[faults]] entry: PX4 steps its estimator and controllers "
                    f"on the IMU's samples, so with its one simulated IMU off it stops answering" if imu_off else "")
            what = (f"after {n} consecutive waits of {self.cfg.reply_timeout_s:g} s" if not crawling else
                    f"in time at {len(recent)} of the last {recent[-1] - recent[0] + 1} exchanges (waits of "
                    f"{self.cfg.reply_timeout_s:g} s: it answers only now and then)")
            raise SourceError(f"no HIL_ACTUATOR_CONTROLS from the autopilot {what}; last waited at {where}{hint}")
        self._warn("timeout", f"no HIL_ACTUATOR_CONTROLS within {self.cfg.reply_timeout_s:g} s at {where}; "
                              f"keeping the last commands ({n}/{self.cfg.max_timeouts})")

    def _freewheel(self, t_us: int) -> None:
        """Read what is there until this exchange's wall deadline; an actuator message starts
        lockstep.  Fails after ``boot_timeout_s`` of freewheel without one."""
        self.wall.next(self.freewheel_period_s)
        while True:
            now = time.perf_counter()
            remaining = self.wall.remaining()
            if self._pump(max(remaining, 0.0), 0):
                self.lockstep = True
                self.consecutive_timeouts = 0
                self.counts["lockstep_starts"] += 1
                if self.lockstep_start_exchange is None:
                    self.lockstep_start_exchange = self.exchanges
                return
            if now - self.freewheel_since > self.cfg.boot_timeout_s:
                self._check_peer("booting")
                raise SourceError(f"no HIL_ACTUATOR_CONTROLS from the autopilot within {self.cfg.boot_timeout_s:g} s "
                                  f"of sending sensors ({self._freewheel_count()}); is PX4 running with a "
                                  "simulator airframe whose outputs (PWM_MAIN_FUNC*) are configured?")
            if remaining <= 0.0 or not self.transport.connected:
                self.wall.late(self.freewheel_period_s)
                return

    def _freewheel_count(self) -> str:
        return f"{self.counts['freewheel_exchanges']} HIL_SENSOR sent at {self.transport.kind.upper()} {self._where()}"

    def finish(self, t_us: int) -> None:
        """At the end of a completed run: a run the autopilot never flew is a failed run."""
        if not self.counts["lockstep_starts"]:
            raise SourceError(f"the run ended before the autopilot sent any HIL_ACTUATOR_CONTROLS "
                              f"({self._freewheel_count()}): nothing flew the vehicle")

    def _pace(self) -> None:
        """Lockstep at a speed factor: each exchange's wall deadline (:class:`~sitl.clock.WallSchedule`)."""
        if self.wall_period_s == 0.0:
            return
        self.wall.wait(self.wall_period_s)

    def _reconnect(self, t_us: int) -> None:
        """The autopilot closed the connection: wait for it to come back (a restarted PX4).

        Being shut down (``stopping``), or not coming back after having flown, ends the run as a
        completed one (stopping PX4 is how a run ends); a connection lost before lockstep ever
        began fails it."""
        self._lockstep_last = None
        at = f"at t = {t_us / US_PER_S:.3f} s"
        if self.stopping:
            raise SourceFinished(f"the autopilot was shut down and closed its connection {at}")
        self._check_peer(f"having disconnected {at}")
        budget = self.cfg.reply_timeout_s * self.cfg.max_timeouts
        self._warn("disconnect", f"autopilot disconnected {at}; waiting up to "
                                 f"{budget:g} s for a new connection on TCP {self._where()}")
        t0 = time.perf_counter()
        while not self.transport.wait_connected(min(0.25, max(t0 + budget - time.perf_counter(), 0.0))):
            if self.stopping:
                raise SourceFinished(f"the autopilot was shut down and closed its connection {at}")
            self._check_peer(f"having disconnected {at}")
            if time.perf_counter() - t0 >= budget:
                if self.counts["lockstep_starts"]:
                    raise SourceFinished(f"the autopilot closed its connection {at} and did not reconnect "
                                         f"within {budget:g} s: run ended")
                raise SourceError(f"autopilot disconnected and did not reconnect within {budget:g} s while "
                                  f"waiting for HIL_ACTUATOR_CONTROLS at exchange {self.exchanges + 1} "
                                  f"(t = {t_us / US_PER_S:.3f} s)")
        self.connect_wait_s += time.perf_counter() - t0
        self.parser.reset()
        self.lockstep = False
        self.consecutive_timeouts = 0
        self.hil_state_interval_us = 0
        self.freewheel_since = self.wall.restart()

    def _warn(self, kind: str, msg: str) -> None:
        n = self.warnings.get(kind, 0) + 1
        self.warnings[kind] = n
        if n <= _WARN_FIRST:
            self.warn_fn(msg + (" (further warnings of this kind are counted, not printed)" if n == _WARN_FIRST else ""))

    def where(self) -> str:
        """``host:port`` of the transport: where it listens (TCP) or sends (UDP)."""
        return self._where()

    def _where(self) -> str:
        host, port = self.transport.address if self.transport.kind == "tcp" else self.transport.remote
        return f"{host}:{port}"
