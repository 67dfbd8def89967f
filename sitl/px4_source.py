"""Lockstep actuator source for an external autopilot speaking PX4's simulator MAVLink protocol.

Behaviour follows PX4's ``SimulatorMavlink.cpp`` and Gazebo-classic's ``mavlink_interface.cpp``:

* **Freewheel** until the first HIL_ACTUATOR_CONTROLS: every exchange sends HIL_SENSOR without
  waiting (PX4 is still booting and will not answer), paced at wall-clock rate x speed factor.
* **Lockstep** after it: every exchange sends one HIL_SENSOR (``id`` 0, ``time_usec`` = the
  simulation clock) and waits for one HIL_ACTUATOR_CONTROLS, at most ``reply_timeout_s`` wall;
  on a timeout the last commands are kept (Gazebo's "poll timeout"); after ``max_timeouts`` in a
  row the run stops with :class:`SourceError`.
* PX4's SET_MESSAGE_INTERVAL for HIL_STATE_QUATERNION is acknowledged and honoured; a HEARTBEAT
  goes out every simulated second.
* A TCP peer that disconnects may reconnect within ``reply_timeout_s x max_timeouts``; the
  bridge then freewheels again until actuator messages resume.

Wall-clock pacing lives here, never in the physics; nothing wall-clock reaches the log.
"""
from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable

import numpy as np

from vehicle_models import ConfigError, Vehicle
from vehicle_models import state as S
from vehicle_models.atmosphere import RHO0_KG_M3

from . import mavlink_io as mav
from .clock import US_PER_S
from .controllers import SourceError
from .scenario import ExternalConfig, Scenario
from .sensors import (
    GPS_EPH_M,
    GPS_EPV_M,
    GPS_SATELLITES,
    Airspeed,
    Barometer,
    Gps,
    Home,
    Imu,
    Magnetometer,
    NormalStream,
    wmm_field_ned_T,
)
from .transport import TcpServer, UdpPeer

# sensor rates (Gazebo-classic's; the airspeed at 50 Hz, above PX4's 10 Hz minimum)
MAG_PERIOD_US = 10_000
BARO_PERIOD_US = 20_000
DIFF_PERIOD_US = 20_000
GPS_PERIOD_US = 100_000
HEARTBEAT_PERIOD_US = 1_000_000
DEFAULT_HIL_STATE_INTERVAL_US = 5_000      # what PX4 asks for; used for "default rate" (0)
# deterministic UNIX time for HIL_GPS: 2026-01-01T00:00:00Z plus the simulated time
GPS_EPOCH_UNIX_US = 1_767_225_600 * US_PER_S
GPS_EPOCH_DECIMAL_YEAR = 2026.0
STALE_WINDOW_US = 1_000_000                 # a reply stamped this far back at most is "stale"
_WARN_FIRST = 5                             # warnings of one kind printed before going quiet


def _stderr(msg: str) -> None:
    print(f"vtol-sitl: warning: {msg}", file=sys.stderr, flush=True)


class _Every:
    """A simulated-time schedule: ``due(t)`` is True once per ``period_us`` (no drift)."""

    def __init__(self, period_us: int, first_us: int | None = None):
        self.period = period_us
        self.next = period_us if first_us is None else first_us

    def due(self, t_us: int) -> bool:
        if t_us < self.next:
            return False
        self.next += self.period
        if self.next <= t_us:       # a late call never bursts to catch up
            self.next = t_us + self.period
        return True


class Px4LockstepSource:
    """:class:`~sitl.controllers.ActuatorSource` driven by PX4 (or anything speaking its protocol)."""

    def __init__(self, vehicle: Vehicle, sc: Scenario, rng: np.random.Generator,
                 warn: Callable[[str], None] = _stderr):
        cfg: ExternalConfig = sc.external
        if vehicle.control_map is None:
            raise ConfigError(vehicle.path, "px4", "a [px4] output table (this vehicle has no autopilot mapping)")
        self.cfg, self.vehicle, self.warn_fn = cfg, vehicle, warn
        self.period_steps = sc.physics_rate_hz // cfg.exchange_rate_hz
        self.exchange_us = US_PER_S // cfg.exchange_rate_hz
        self.wall_period_s = 0.0 if cfg.max_speed else self.exchange_us / US_PER_S / cfg.speed_factor
        self.home = Home(sc.home_lat_deg, sc.home_lon_deg, sc.home_alt_msl_m)
        stream = NormalStream(rng)

        def on(sensor: str) -> NormalStream | None:
            return stream if sensor in cfg.noise else None

        dt = self.exchange_us / US_PER_S
        self.imu = Imu(dt, on("imu"))
        self.mag = Magnetometer(wmm_field_ned_T(sc.home_lat_deg, sc.home_lon_deg, sc.home_alt_msl_m,
                                                GPS_EPOCH_DECIMAL_YEAR), MAG_PERIOD_US / US_PER_S, on("mag"))
        self.baro = Barometer(BARO_PERIOD_US / US_PER_S, on("baro"))
        self.airspeed = Airspeed(DIFF_PERIOD_US / US_PER_S, on("airspeed"))
        self.gps = Gps(self.home, GPS_PERIOD_US / US_PER_S, cfg.gps_delay_s, dt, on("gps"))
        self.channels = [(c.index, c.actuator, c.scale, c.offset, vehicle.actuators[c.actuator].cmd_min,
                          vehicle.actuators[c.actuator].cmd_max) for c in vehicle.control_map.channels]
        self.u_idle = vehicle.command_vector({})
        self.u = self.u_idle.copy()
        self.transport = (TcpServer(cfg.host, cfg.port) if cfg.transport == "tcp"
                          else UdpPeer(cfg.host, cfg.port))
        self.enc = mav.Encoder()
        self.parser = mav.Parser()
        self.lockstep = False
        self.wall_next = 0.0
        self.consecutive_timeouts = 0
        self.exchanges = 0
        self.hil_state_interval_us = 0
        self.hil_state_next_us = 0
        self._reset_schedules()
        self.last_mag = [0.0, 0.0, 0.0]
        self.last_baro = (0.0, 0.0)
        self.last_diff = 0.0
        self.counts = dict.fromkeys(("actuator_msgs", "lockstep_exchanges", "freewheel_exchanges",
                                     "lockstep_starts", "reply_timeouts", "bad_controls", "commands",
                                     "unhandled_msgs", "heartbeats_received", "stale_replies"), 0)
        self.lockstep_start_exchange: int | None = None
        self.lockstep_wall = [0.0, 0.0]     # perf_counter at the first lockstep exchange and the last
        self.warnings: dict[str, int] = {}

    # --- ActuatorSource --------------------------------------------------------------------
    def reset(self, t_us: int, x: np.ndarray) -> np.ndarray:
        """Wait for the autopilot to connect (TCP), then start freewheeling."""
        if not self.transport.wait_connected(self.cfg.connect_timeout_s):
            raise SourceError(f"no autopilot connected to TCP {self._where()} within "
                              f"{self.cfg.connect_timeout_s:g} s (start PX4 with simulator_mavlink)")
        self.wall_next = time.perf_counter()
        return self.u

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
            self.lockstep_wall[1] = time.perf_counter()
        else:
            self.counts["freewheel_exchanges"] += 1
            self._freewheel(t_us)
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
                "lockstep_wall_s": self.lockstep_wall[1] - self.lockstep_wall[0]}

    # --- sensors ---------------------------------------------------------------------------
    def _reset_schedules(self) -> None:
        self.mag_due, self.baro_due = _Every(MAG_PERIOD_US), _Every(BARO_PERIOD_US)
        self.diff_due, self.gps_due = _Every(DIFF_PERIOD_US), _Every(GPS_PERIOD_US)
        self.hb_due = _Every(HEARTBEAT_PERIOD_US, first_us=0)

    def _sensor_frames(self, t_us: int, x: np.ndarray) -> bytes:
        """HIL_SENSOR (+ HIL_GPS, HIL_STATE_QUATERNION, HEARTBEAT when due) for the state at ``t_us``."""
        out = self.vehicle.outputs(t_us / US_PER_S, x, self.u).tolist()
        xs = x.tolist()
        q = xs[6:10]
        pos, vel = xs[0:3], xs[3:6]
        sf = out[S.OUT_SF_B:S.OUT_SF_B + 3]
        accel, gyro = self.imu.sample(sf, xs[10:13])
        fields = mav.FIELDS_ACCEL | mav.FIELDS_GYRO
        if self.mag_due.due(t_us):
            self.last_mag = self.mag.sample(q)
            fields |= mav.FIELDS_MAG
        if self.baro_due.due(t_us):
            self.last_baro = self.baro.sample(self.home.alt_msl_m - pos[2])
            fields |= mav.FIELDS_BARO
        tas, rho = out[S.OUT_AIRSPEED], out[S.OUT_RHO]
        if self.diff_due.due(t_us):
            u_pitot = tas * math.cos(out[S.OUT_ALPHA]) * math.cos(out[S.OUT_BETA])  # body x, air-relative
            self.last_diff = self.airspeed.sample(u_pitot, rho)
            fields |= mav.FIELDS_DIFF_PRESSURE
        frames = [self.enc.hil_sensor(t_us, accel, gyro, self.last_mag, self.last_baro[0], self.last_diff,
                                      self.last_baro[1], fields)]
        self.gps.record(t_us, pos, vel)
        if self.gps_due.due(t_us):
            fix = self.gps.sample()
            if fix is not None:
                frames.append(self.enc.hil_gps(GPS_EPOCH_UNIX_US + fix.t_us, fix.lat_deg, fix.lon_deg, fix.alt_msl_m,
                                               GPS_EPH_M, GPS_EPV_M, fix.vel_ned_m_s, GPS_SATELLITES))
        if self.hil_state_interval_us and t_us >= self.hil_state_next_us:
            self.hil_state_next_us = max(self.hil_state_next_us + self.hil_state_interval_us, t_us)
            lat, lon, alt = self.home.geodetic(*pos)
            ias = tas * math.sqrt(rho / RHO0_KG_M3)
            frames.append(self.enc.hil_state_quaternion(t_us, q, xs[10:13], lat, lon, alt, vel, ias, tas, sf))
        if self.hb_due.due(t_us):
            frames.append(self.enc.heartbeat())
        return b"".join(frames)

    # --- receiving -------------------------------------------------------------------------
    def _pump(self, timeout_s: float, t_us: int) -> bool:
        """Read what arrives within ``timeout_s`` and act on it; True if the reply to ``t_us`` came.

        PX4 stamps HIL_ACTUATOR_CONTROLS with its clock, which lockstep sets from the last
        HIL_SENSOR: a reply stamped with the time of one of our earlier exchanges answers that
        exchange (late after a timeout, or queued while freewheeling). Its commands are applied,
        but it is not taken as this exchange's reply, so lockstep never slips behind. Any other
        stamp (0, or an autopilot's own clock) counts as the reply.
        """
        data = self.transport.recv(timeout_s)
        if not data:
            return False
        got = False
        for f in self.parser.feed(data):
            if f.msg_id == mav.MSG_HIL_ACTUATOR_CONTROLS:
                t_reply = self._apply_controls(f.payload)
                if t_reply > 0 and 0 < t_us - t_reply <= STALE_WINDOW_US and t_reply % self.exchange_us == 0:
                    self.counts["stale_replies"] += 1
                else:
                    got = True
            elif f.msg_id == mav.MSG_COMMAND_LONG:
                self._command(f)
            elif f.msg_id == mav.MSG_HEARTBEAT:
                self.counts["heartbeats_received"] += 1
            else:
                self.counts["unhandled_msgs"] += 1
        return got

    def _apply_controls(self, payload: bytes) -> int:
        """Commands from one HIL_ACTUATOR_CONTROLS; returns its time_usec."""
        self.counts["actuator_msgs"] += 1
        t_reply, controls, mode, _ = mav.decode_actuator_controls(payload)
        if not math.isfinite(sum(controls)):
            self.counts["bad_controls"] += 1
            self._warn("bad_controls", "HIL_ACTUATOR_CONTROLS with NaN/inf controls ignored (last commands kept)")
        elif not mode & mav.MAV_MODE_FLAG_SAFETY_ARMED:
            self.u[:] = self.u_idle
        else:
            u = self.u
            for ci, ai, scale, offset, lo, hi in self.channels:
                u[ai] = min(max(offset + scale * controls[ci], lo), hi)
        return t_reply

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
        self.counts["reply_timeouts"] += 1
        self.consecutive_timeouts += 1
        n = self.consecutive_timeouts
        where = f"exchange {self.exchanges} (t = {t_us / US_PER_S:.3f} s, HIL_SENSOR time_usec {t_us})"
        if n >= self.cfg.max_timeouts:
            raise SourceError(f"no HIL_ACTUATOR_CONTROLS from the autopilot after {n} consecutive waits of "
                              f"{self.cfg.reply_timeout_s:g} s; last waited at {where}")
        self._warn("timeout", f"no HIL_ACTUATOR_CONTROLS within {self.cfg.reply_timeout_s:g} s at {where}; "
                              f"keeping the last commands ({n}/{self.cfg.max_timeouts})")

    def _freewheel(self, t_us: int) -> None:
        """Read what is there until this exchange's wall deadline; an actuator message starts lockstep."""
        self.wall_next += self.wall_period_s
        while True:
            remaining = self.wall_next - time.perf_counter()
            if self._pump(max(remaining, 0.0), 0):
                self.lockstep = True
                self.consecutive_timeouts = 0
                self.counts["lockstep_starts"] += 1
                if self.lockstep_start_exchange is None:
                    self.lockstep_start_exchange = self.exchanges
                    self.lockstep_wall = [time.perf_counter()] * 2
                return
            if remaining <= 0.0 or not self.transport.connected:
                self.wall_next = max(self.wall_next, time.perf_counter())
                return

    def _pace(self) -> None:
        if self.wall_period_s == 0.0:
            return
        self.wall_next += self.wall_period_s
        now = time.perf_counter()
        if self.wall_next > now:
            time.sleep(self.wall_next - now)
        else:
            self.wall_next = now    # behind (the autopilot is slower): no catch-up burst

    def _reconnect(self, t_us: int) -> None:
        budget = self.cfg.reply_timeout_s * self.cfg.max_timeouts
        self._warn("disconnect", f"autopilot disconnected at t = {t_us / US_PER_S:.3f} s; waiting up to "
                                 f"{budget:g} s for a new connection on TCP {self._where()}")
        if not self.transport.wait_connected(budget):
            raise SourceError(f"autopilot disconnected and did not reconnect within {budget:g} s while "
                              f"waiting for HIL_ACTUATOR_CONTROLS at exchange {self.exchanges + 1} "
                              f"(t = {t_us / US_PER_S:.3f} s)")
        self.parser.reset()
        self.lockstep = False
        self.consecutive_timeouts = 0
        self.hil_state_interval_us = 0
        self.wall_next = time.perf_counter()

    def _warn(self, kind: str, msg: str) -> None:
        n = self.warnings.get(kind, 0) + 1
        self.warnings[kind] = n
        if n <= _WARN_FIRST:
            self.warn_fn(msg + (" (further warnings of this kind are counted, not printed)" if n == _WARN_FIRST else ""))

    def _where(self) -> str:
        host, port = self.transport.address if self.transport.kind == "tcp" else self.transport.remote
        return f"{host}:{port}"
