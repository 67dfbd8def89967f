"""What the project's MAVSDK flight scripts share (MAVSDK-Python 4.x, its synchronous API).

A script connects to whatever autopilot is at the URL it is given (``python SCRIPT.py URL``,
default ``udpin://0.0.0.0:14540``; ``$VTOL_SITL_SYSTEM_ID``, which ``vtol-sitl fly`` sets, picks one
system where several autopilots share the port), flies, and reports a verdict; it knows nothing about the
simulator, so it runs unchanged against PX4 (``vtol-sitl fly --autopilot px4``), against PX4
launched by hand, or against any autopilot that speaks MAVLink like PX4. ArduPilot
(``--autopilot ardupilot``, read from its HEARTBEAT) takes the same scripts where the kit says a
thing its way: telemetry rates asked with MAVLink's own command (:meth:`Vehicle._set_rates`), the
transition to fixed-wing as a switch to CRUISE, bounded by its Q_TRANS_FAIL (:func:`to_fixed_wing`),
a plan behind a home item (:mod:`sitl.missions.fly_plan`).

* :class:`Vehicle`: the connection and plugins, the autopilot's clock (``time_s``, from its
  telemetry timestamps: in lockstep that is the simulated time, so timeouts and "within 5 s"
  criteria are in simulated seconds at any speed factor), bounded waits;
* :class:`Monitor`: a background sampler of the telemetry (position NED, altitude, VTOL state,
  armed, landed state, airspeed) that the criteria are computed from;
* :class:`Verdict`: named criteria with their figure, limit and unit, written as JSON to
  ``$VTOL_SITL_VERDICT`` (when set: ``vtol-sitl fly`` reads it into ``summary.json``) and printed;
  the script's exit code is 0 only when every criterion holds.

Every wait is bounded twice: in autopilot time (the criterion) and in wall time (so a frozen
autopilot cannot hang a script: ``3 x`` the autopilot-time bound + 60 s).
"""
from __future__ import annotations

import json
import math
import os
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable

DEFAULT_URL = "udpin://0.0.0.0:14540"


class FlightError(Exception):
    """The flight cannot go on (a command refused, a wait timed out): the script fails with it."""


TELEMETRY_RATE_HZ = 20.0
MAV_CMD_SET_MESSAGE_INTERVAL = 511
# ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, VFR_HUD, EXTENDED_SYS_STATE:
# what MAVSDK's attitude, position, velocity, fixed-wing metrics and VTOL state are made of
ARDUPILOT_RATE_IDS = (30, 31, 32, 33, 74, 245)
ARDUPILOT_VTOL_IDS = (245,)


def url_from_argv(argv: list[str] | None = None) -> str:
    argv = sys.argv[1:] if argv is None else argv
    return argv[0] if argv else os.environ.get("VTOL_SITL_MAVLINK_URL", DEFAULT_URL)


@dataclass
class Sample:
    t_s: float              # autopilot time, s
    n_m: float
    e_m: float
    d_m: float              # NED from the local origin (PX4's: where the estimator started)
    rel_alt_m: float        # height above home (Vehicle.height_m)
    vtol: str
    armed: bool
    landed: str
    airspeed_m_s: float
    lat_deg: float
    lon_deg: float
    vd_m_s: float = 0.0     # descent rate (NED down velocity), m/s


class Monitor:
    """Samples the telemetry every ``period_s`` of wall time in a thread; ``samples`` grows."""

    def __init__(self, vehicle: "Vehicle", period_s: float = 0.02):
        self.v, self.period_s = vehicle, period_s
        self.samples: list[Sample] = []
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="telemetry-monitor", daemon=True)

    def start(self) -> "Monitor":
        self.thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)

    def _run(self) -> None:
        tel = self.v.telemetry
        last_t = -1.0
        while not self._stop.wait(self.period_s):
            try:
                t = self.v.time_s()
                if t <= last_t:
                    continue
                last_t = t
                pvn = tel.position_velocity_ned()
                pv = pvn.position
                pos = tel.position()
                fw = tel.fixedwing_metrics()
                s = Sample(t, pv.north_m, pv.east_m, pv.down_m, self.v.height_m(pos), tel.vtol_state().name,
                           bool(tel.armed()), tel.landed_state().name, fw.airspeed_m_s, pos.latitude_deg,
                           pos.longitude_deg, pvn.velocity.down_m_s)
            except Exception:       # a telemetry getter failing once (connection hiccup): next sample
                continue
            with self.lock:
                self.samples.append(s)

    def since(self, t0_s: float, t1_s: float = math.inf) -> list[Sample]:
        with self.lock:
            return [s for s in self.samples if t0_s <= s.t_s <= t1_s]

    def last(self) -> Sample | None:
        with self.lock:
            return self.samples[-1] if self.samples else None


class Vehicle:
    """A connected autopilot and the plugins the scripts use."""

    def __init__(self, url: str, connect_timeout_s: float = 60.0):
        from mavsdk import ComponentType, Configuration, Mavsdk
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.failure import Failure
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.mission_raw import MissionRaw
        from mavsdk.plugins.param import Param
        from mavsdk.plugins.telemetry import Telemetry

        self.mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        result = self.mavsdk.add_any_connection(url)
        if getattr(result, "name", "SUCCESS") != "SUCCESS":
            raise FlightError(f"cannot open the MAVLink connection {url}: {result}")
        want = os.environ.get("VTOL_SITL_SYSTEM_ID")
        if want is None:
            self.system = self.mavsdk.first_autopilot(timeout_s=connect_timeout_s)
        else:
            self.system = self._system(int(want), connect_timeout_s)
        if self.system is None:
            which = f"autopilot with system id {want}" if want else "autopilot"
            raise FlightError(f"no {which} on {url} within {connect_timeout_s:g} s")
        self.url = url
        self.home_amsl_m: float | None = None     # set by wait_ready
        self.action = Action(self.system)
        self.telemetry = Telemetry(self.system)
        self.mission_raw = MissionRaw(self.system)
        self.param = Param(self.system)
        self.failure = Failure(self.system)
        self.direct = MavlinkDirect(self.system)
        self.system_id = self.system.get_system_id()
        self.autopilot = self._autopilot_kind()
        self._set_rates(TELEMETRY_RATE_HZ)
        # the autopilot's clock as its attitude messages arrive (read in callbacks too)
        self._t_us = 0

        def on_attitude(q, _ud):
            self._t_us = max(self._t_us, q.timestamp_us)
        self._att_handle = self.telemetry.subscribe_attitude_quaternion(on_attitude)
        # VTOL state changes stamped on arrival with the autopilot's clock: a poll in wall time
        # would add its period times the speed factor (0.3 s at 14x) to every "within 5 s"
        self.vtol_changes: list[tuple[float, str]] = []
        self._vtol_lock = threading.Lock()

        def on_vtol(state, _ud):
            name = state.name
            with self._vtol_lock:
                if not self.vtol_changes or self.vtol_changes[-1][1] != name:
                    self.vtol_changes.append((self.time_s(), name))
        self._vtol_handle = self.telemetry.subscribe_vtol_state(on_vtol)
        # every wait counts in the autopilot's clock: have it running before the script starts
        deadline = time.monotonic() + connect_timeout_s
        while self._t_us == 0:
            if time.monotonic() > deadline:
                raise FlightError(f"no attitude message (the autopilot's clock) within {connect_timeout_s:g} s")
            time.sleep(0.01)

    def _set_rates(self, rate_hz: float, only_vtol: bool = False) -> None:
        """Telemetry at ``rate_hz``: MAVSDK's ``set_rate_*`` for PX4; for ArduPilot MAV_CMD_SET_MESSAGE_
        INTERVAL sent here with its unused parameters 0. MAVSDK leaves them NaN, MAVLink's "unset",
        and ArduPlane 4.6.2 tests param3 with is_zero(): it denies the request, and its SITL, which
        traps floating-point exceptions, aborts on the comparison ("Floating point exception", seen
        in about 1 flight of 10 until SIM_FLOAT_EXCEPT 0)."""
        if self.autopilot == "ardupilot":
            ids = ARDUPILOT_VTOL_IDS if only_vtol else ARDUPILOT_RATE_IDS
            for msg_id in ids:
                self.command_int(MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, 1e6 / rate_hz, 0.0, 0.0), tries=2)
            return
        names = ("set_rate_vtol_state",) if only_vtol else (
            "set_rate_position_velocity_ned", "set_rate_position", "set_rate_attitude_quaternion",
            "set_rate_fixedwing_metrics", "set_rate_vtol_state")
        for name in names:
            try:
                getattr(self.telemetry, name)(rate_hz)
            except Exception:
                pass        # a rate the autopilot does not take: its own default stays

    def _autopilot_kind(self, timeout_s: float = 5.0) -> str:
        """"ardupilot" or "px4" (or "other") from the HEARTBEAT's ``autopilot`` (MAV_AUTOPILOT_ARDUPILOTMEGA 3,
        MAV_AUTOPILOT_PX4 12): where a script must say a thing differently to ArduPilot."""
        got: list[int] = []
        done = threading.Event()

        def on_hb(msg, _ud):
            try:
                hb = json.loads(msg.fields_json)
            except ValueError:
                return
            if msg.system_id == self.system_id and int(hb.get("type", 6)) != 6:     # not a ground station
                got.append(int(hb.get("autopilot", 0)))
                done.set()
        handle = self.direct.subscribe_message("HEARTBEAT", on_hb)
        try:
            done.wait(timeout_s)
        finally:
            self.direct.unsubscribe_message(handle)
        return {3: "ardupilot", 12: "px4"}.get(got[0] if got else -1, "other")

    def fast_vtol_state(self) -> None:
        """EXTENDED_SYS_STATE at 20 Hz, asked again: MAVSDK's Action plugin asks for it at 1 Hz when
        it is enabled (``action_impl.cpp``, fire-and-forget), which can land after the request of
        ``__init__`` (seen: 0.44 s after it) and then delays every VTOL state by up to 1 s."""
        self._set_rates(TELEMETRY_RATE_HZ, only_vtol=True)

    def vtol_state_reached(self, name: str, since_s: float) -> float | None:
        """The autopilot time the VTOL state first became ``name`` after ``since_s`` (None: not yet)."""
        with self._vtol_lock:
            return next((t for t, n in self.vtol_changes if n == name and t >= since_s), None)

    def _system(self, system_id: int, timeout_s: float):
        """The autopilot with this MAVLink system id (several PX4 instances can share a port)."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            for sysm in self.mavsdk.get_systems():
                if sysm.get_system_id() == system_id and sysm.has_autopilot():
                    return sysm
            time.sleep(0.1)
        return None

    def time_s(self) -> float:
        """The autopilot's clock, s (its attitude timestamps: boot time; simulated time in lockstep)."""
        return (self._t_us or self.telemetry.attitude_quaternion().timestamp_us) * 1e-6

    def wait(self, cond: Callable[[], bool], timeout_s: float, what: str, since: float | None = None,
             poll_s: float = 0.02) -> float:
        """Wait until ``cond()``; return the autopilot time it took from ``since`` (an autopilot
        time, default: now). FlightError after ``timeout_s`` of autopilot time from ``since`` (or
        ``3 timeout_s + 60`` s of wall time).  A command blocks until its acknowledgement (MAVSDK
        retries in wall time): take ``since`` before it to count that time, after it not to."""
        w0 = time.monotonic()
        t0 = self.time_s() if since is None else since
        while True:
            if cond():
                return self.time_s() - t0
            if self.time_s() - t0 > timeout_s:
                raise FlightError(f"{what}: not within {timeout_s:g} s")
            if time.monotonic() - w0 > 3.0 * timeout_s + 60.0:
                raise FlightError(f"{what}: not within {3.0 * timeout_s + 60.0:g} s of wall time (the autopilot's "
                                  "clock is not advancing)")
            time.sleep(poll_s)

    def sleep(self, duration_s: float) -> None:
        """Let ``duration_s`` of autopilot time pass."""
        t_end = self.time_s() + duration_s
        self.wait(lambda: self.time_s() >= t_end, duration_s + 1.0, f"sleeping {duration_s:g} s")

    def command_int(self, command: int, params: tuple[float, ...], x: int = 0, y: int = 0, z: float = 0.0,
                    frame: int = 6, tries: int = 4, ack_wait_s: float = 1.0) -> int:
        """A COMMAND_INT to the autopilot, for commands MAVSDK's plugins do not have; returns its
        COMMAND_ACK's MAV_RESULT (0 accepted) or -1 when none came.  ``frame`` 6: global, relative
        altitude; 0: global, AMSL.  Sent as a message and the ack watched for (MAVSDK's own command
        sender does not take acks of commands it did not send through a plugin)."""
        import threading

        from mavsdk.plugins.mavlink_direct import MavlinkMessage
        params = tuple(0.0 if math.isnan(p) else float(p) for p in params)    # JSON has no NaN
        fields = {"target_system": self.system_id, "target_component": 1, "frame": frame, "command": command,
                  "current": 0, "autocontinue": 0, "param1": params[0], "param2": params[1], "param3": params[2],
                  "param4": params[3], "x": int(x), "y": int(y), "z": float(z)}
        got = threading.Event()
        result = [-1]

        def on_ack(msg, _ud):
            try:
                ack = json.loads(msg.fields_json)
            except ValueError:
                return
            if int(ack.get("command", -1)) == command and int(ack.get("result", 5)) != 5:   # 5: in progress
                result[0] = int(ack.get("result", -1))
                got.set()
        handle = self.direct.subscribe_message("COMMAND_ACK", on_ack)
        try:
            for _ in range(tries):
                self.direct.send_message(MavlinkMessage("COMMAND_INT", 0, 0, self.system_id, 1, json.dumps(fields)))
                if got.wait(ack_wait_s):
                    break
        finally:
            self.direct.unsubscribe_message(handle)
        return result[0]

    def wait_ready(self, timeout_s: float = 120.0) -> float:
        """Health all ok (estimates good, armable) and home set; keeps home's AMSL altitude, which
        :meth:`height_m` measures from."""
        dt = self.wait(lambda: self.telemetry.health_all_ok(), timeout_s, "health_all_ok")
        self.home_amsl_m = self.telemetry.home().absolute_altitude_m
        self.fast_vtol_state()
        return dt

    def height_m(self, pos=None) -> float:
        """Height above home as it was when the vehicle got ready (AMSL difference). PX4's
        ``relative_altitude_m`` follows its home, which PX4 may move during a take-off (seen: 1.4 m
        up, when its land detector flickered)."""
        pos = pos or self.telemetry.position()
        if self.home_amsl_m is None:
            return pos.relative_altitude_m
        return pos.absolute_altitude_m - self.home_amsl_m

    def close(self) -> None:
        try:
            self.mavsdk.destroy()
        except Exception:
            pass


@dataclass
class Criterion:
    name: str
    ok: bool
    value: float | str | None = None
    limit: float | str | None = None
    unit: str | None = None
    detail: str | None = None


@dataclass
class Verdict:
    """The criteria of one flight; :meth:`finish` writes them and gives the exit code."""
    mission: str
    criteria: list[Criterion] = field(default_factory=list)
    figures: dict = field(default_factory=dict)
    events: list = field(default_factory=list)
    message: str | None = None

    def check(self, name: str, ok: bool, value=None, limit=None, unit: str | None = None,
              detail: str | None = None) -> bool:
        c = Criterion(name, bool(ok), _clean(value), _clean(limit), unit, detail)
        self.criteria.append(c)
        mark = "ok " if c.ok else "NOT"
        fig = f"{value:.2f}" if isinstance(value, float) else value
        print(f"[{mark}] {name}: {fig}" + (f" {unit}" if unit else "") + (f" (limit {limit})" if limit is not None
                                                                           else "")
              + (f" - {detail}" if detail else ""), flush=True)
        return c.ok

    def figure(self, name: str, value, unit: str | None = None) -> None:
        self.figures[name] = {"value": _clean(value), "unit": unit}

    def event(self, t_s: float, what: str) -> None:
        self.events.append({"t_s": t_s, "event": what})
        print(f"  t = {t_s:7.2f} s  {what}", flush=True)

    @property
    def ok(self) -> bool:
        return self.message is None and all(c.ok for c in self.criteria)

    def finish(self) -> int:
        doc = {"mission": self.mission, "ok": self.ok, "message": self.message,
               "criteria": [c.__dict__ for c in self.criteria], "figures": self.figures, "events": self.events}
        path = os.environ.get("VTOL_SITL_VERDICT")
        if path:
            with open(path, "w") as f:
                json.dump(doc, f, indent=2)
        print(f"{self.mission}: {'passed' if self.ok else 'FAILED'}" + (f" ({self.message})" if self.message else ""),
              flush=True)
        return 0 if self.ok else 1


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else str(v)
    return v


def run(mission: str, body: Callable[[Vehicle, Verdict], None], argv: list[str] | None = None) -> int:
    """Connect, run ``body(vehicle, verdict)``, and turn any failure into the verdict's message:
    the exit code of a script (``sys.exit(run(...))``)."""
    verdict = Verdict(mission)
    vehicle = None
    try:
        vehicle = Vehicle(url_from_argv(argv))
        body(vehicle, verdict)
    except FlightError as e:
        verdict.message = str(e)
    except KeyboardInterrupt:
        verdict.message = "interrupted"
    except Exception as e:          # a MAVSDK error (command refused, ...): one line, not a traceback
        verdict.message = f"{type(e).__name__}: {e}"
    finally:
        if vehicle is not None:
            vehicle.close()
    return verdict.finish()


# --- criteria shared by the VTOL scripts -------------------------------------------------------------
def horizontal_distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Flat-earth distance between two nearby points (WGS-84 radii at ``lat1``), m."""
    a, e2 = 6378137.0, 6.69437999014e-3
    s = math.sin(math.radians(lat1))
    d = 1.0 - e2 * s * s
    rm, rn = a * (1.0 - e2) / d ** 1.5, a / math.sqrt(d)
    dn = math.radians(lat2 - lat1) * rm
    de = math.radians(lon2 - lon1) * rn * math.cos(math.radians(lat1))
    return math.hypot(dn, de)


def altitude_lost_m(samples: list[Sample]) -> float:
    """Altitude lost over a stretch of flight: the start's height minus the lowest one (>= 0)."""
    if not samples:
        return math.nan
    return max(samples[0].rel_alt_m - min(s.rel_alt_m for s in samples), 0.0)


TOUCHDOWN_HEIGHT_M = 5.0
TOUCHDOWN_MAX_M_S = 3.0


def check_touchdown(verdict: Verdict, samples: list[Sample]) -> None:
    """The landing was a landing, not a fall: the descent rate at most 3 m/s over the last 5 m above
    home before it stopped (the autopilots' landing descents are 0.5-1.5 m/s; a vehicle that falls
    from 10 m hits at 10+ m/s). PX4's test cases ask "landed within 5 m" only, which a crash near
    home also meets (seen: an ArduPilot tailsitter that flipped at 10 m and hit at 11 m/s)."""
    last = [s for s in samples if s.rel_alt_m < TOUCHDOWN_HEIGHT_M]
    above = [s.t_s for s in samples if s.rel_alt_m >= TOUCHDOWN_HEIGHT_M]
    if above:
        last = [s for s in last if s.t_s > above[-1]]
    name = f"touched down at {TOUCHDOWN_MAX_M_S:g} m/s at most"
    if not last:
        verdict.check(name, False, detail="no samples below 5 m after the flight")
        return
    vd = max(s.vd_m_s for s in last)
    verdict.check(name, vd <= TOUCHDOWN_MAX_M_S, vd, TOUCHDOWN_MAX_M_S, "m/s")


TRANSITION_LOSS_M = 5.0
AFTER_TRANSITION_S = 5.0


def transition_losses(samples: list[Sample]) -> list[tuple[str, float, float]]:
    """(kind, start time s, altitude lost m) for every transition in the samples: from the first
    sample in ``TRANSITION_TO_FW`` / ``TRANSITION_TO_MC`` until 5 s after the last one, or until the
    autopilot reports a landing (landed state ``LANDING``: a descent it was asked for, as in PX4's
    RTL landing right after its back transition) if that comes first after the transition."""
    out = []
    i = 0
    while i < len(samples):
        s = samples[i]
        if s.vtol in ("TRANSITION_TO_FW", "TRANSITION_TO_MC"):
            j = i
            while j < len(samples) and samples[j].vtol == s.vtol:
                j += 1
            t_end = samples[j - 1].t_s + AFTER_TRANSITION_S
            window = samples[i:j]
            for x in samples[j:]:
                if x.t_s > t_end or x.landed == "LANDING":
                    break
                window.append(x)
            out.append((s.vtol, s.t_s, altitude_lost_m(window)))
            i = j
        else:
            i += 1
    return out


def check_transitions(verdict: Verdict, samples: list[Sample], expect: tuple[str, ...] = ()) -> None:
    """Altitude lost in each transition at most 5 m; ``expect``: kinds that must have been seen."""
    seen = transition_losses(samples)
    for kind in expect:
        if not any(k == kind for k, _, _ in seen):
            verdict.check(f"a {_TRANSITION_NAME[kind]} transition", False, detail="none seen")
    if "TRANSITION_TO_FW" in expect:        # begun is not done: the VTOL state FW must follow
        fw = any(s.vtol == "FW" for s in samples)
        verdict.check("fixed-wing flight reached", fw, detail=None if fw else "the VTOL state never became FW")
    for kind, t, loss in seen:
        ok = math.isfinite(loss) and loss <= TRANSITION_LOSS_M
        verdict.check(f"altitude lost in the {_TRANSITION_NAME[kind]} transition at t = {t:.0f} s", ok, loss,
                      TRANSITION_LOSS_M, "m")


_TRANSITION_NAME = {"TRANSITION_TO_FW": "front", "TRANSITION_TO_MC": "back"}


# --- the phases PX4's VTOL test cases share ----------------------------------------------------------
def take_off(v: Vehicle, verdict: Verdict, alt_m: float) -> None:
    """Arm and take off to ``alt_m``: in the air within 45 s, at ``alt_m`` (+-1 m) within 30 s
    (PX4's ``test/mavsdk_tests`` bounds), then 2 s to settle."""
    v.action.set_takeoff_altitude(alt_m)
    v.action.arm()
    verdict.event(v.time_s(), "armed")
    v.action.takeoff()
    t_air = v.wait(lambda: v.telemetry.in_air(), 45.0, "in the air after take-off")
    verdict.check("in the air", True, t_air, 45.0, "s")
    t_alt = v.wait(lambda: abs(v.height_m() - alt_m) < 1.0, 30.0,
                   f"at {alt_m:g} m")
    verdict.check("at take-off altitude", True, t_alt, 30.0, "s")
    v.wait(lambda: v.telemetry.flight_mode().name != "TAKEOFF", 30.0, "take-off finished")
    v.sleep(2.0)


def to_fixed_wing(v: Vehicle, verdict: Verdict, within_s: float = 5.0) -> float:
    """``transition_to_fixedwing``, then fixed-wing within ``within_s``, counted as PX4's test
    counts it: from the command's acknowledgement (``wait_until_fixedwing`` after the action
    returned); the time from before the command, which adds the acknowledgement's round trip (in
    lockstep: its wall time times the speed factor), is kept as a figure. Returns the autopilot
    time fixed-wing was reached.

    ArduPilot: CRUISE mode instead (:func:`ardupilot_fixed_wing_mode`), and the bound is its own,
    Q_TRANS_FAIL, read from it (:func:`ardupilot_transition_limit_s`); PX4's 5 s is PX4's test's."""
    if v.autopilot == "ardupilot":
        within_s = ardupilot_transition_limit_s(v, within_s)
    v.fast_vtol_state()
    t_cmd = v.time_s()
    verdict.event(t_cmd, "transition to fixed-wing")
    if v.autopilot == "ardupilot":
        ardupilot_fixed_wing_mode(v)
    else:
        v.action.transition_to_fixedwing()
    t_ack = v.time_s()
    v.wait(lambda: v.vtol_state_reached("FW", t_ack) is not None, 30.0, "fixed-wing", since=t_ack)
    dt_fw = v.vtol_state_reached("FW", t_ack) - t_ack
    verdict.check(f"fixed-wing within {within_s:g} s", dt_fw <= within_s, dt_fw, within_s, "s")
    verdict.figure("command to fixed-wing (with the acknowledgement)", t_ack + dt_fw - t_cmd, "s")
    return t_ack + dt_fw


ARDUPLANE_CRUISE = 7                # ArduPlane's mode number (ArduPlane/mode.h, Mode::Number::CRUISE)
MAV_CMD_DO_SET_MODE = 176
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1


def ardupilot_fixed_wing_mode(v: Vehicle) -> None:
    """ArduPilot's way to a fixed-wing flight from a VTOL hover: a fixed-wing mode, here CRUISE
    (heading and altitude held, at AIRSPEED_CRUISE); ArduPlane's QuadPlane then transitions. Its
    MAV_CMD_DO_VTOL_TRANSITION (MAVSDK's ``transition_to_fixedwing``) is taken in AUTO only ("VTOL
    transition only in AUTO", QuadPlane::handle_do_vtol_transition), where it selects how the mission's
    next items are flown."""
    result = v.command_int(MAV_CMD_DO_SET_MODE, (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUPLANE_CRUISE, 0.0, 0.0))
    if result != 0:
        raise FlightError("ArduPilot did not take CRUISE mode for the transition to fixed-wing "
                          + ("(no acknowledgement)" if result < 0 else f"(MAV_RESULT {result})"))


def ardupilot_transition_limit_s(v: Vehicle, default_s: float) -> float:
    """ArduPilot's bound on a forward transition, s: its Q_TRANS_FAIL (after it the transition is
    abandoned, "Transition failed, exceeded time limit"); ``default_s`` when that is 0 (off)."""
    try:
        limit = float(v.param.get_param_int("Q_TRANS_FAIL"))     # an AP_Int16 (s)
    except Exception as e:          # a MAVSDK ParamError: not there, or no answer
        raise FlightError(f"ArduPilot's Q_TRANS_FAIL: not read ({e})") from None
    return limit if limit > 0.0 else default_s


def return_and_land(v: Vehicle, verdict: Verdict, home, within_s: float = 120.0,
                    radius_m: float = 5.0) -> None:
    """``return_to_launch``: disarmed within ``within_s``, landed within ``radius_m`` of home."""
    t_rtl = v.time_s()
    verdict.event(t_rtl, "return to launch")
    v.action.return_to_launch()
    dt = v.wait(lambda: not v.telemetry.armed(), within_s + 200.0, "disarmed after RTL", since=t_rtl)
    verdict.check(f"disarmed within {within_s:g} s of RTL", dt <= within_s, dt, within_s, "s")
    v.sleep(1.0)
    pos = v.telemetry.position()
    err = horizontal_distance_m(home.latitude_deg, home.longitude_deg, pos.latitude_deg, pos.longitude_deg)
    verdict.check(f"landed within {radius_m:g} m of home", err <= radius_m, err, radius_m, "m")


MODE_TRIES = 3
MODE_WAIT_S = 2.0
DISARMED_GRACE_S = 3.0


def start_mission(v: Vehicle, verdict: Verdict) -> None:
    """Start the uploaded mission and see PX4 fly it: right after an upload PX4 can refuse mission
    mode ("Switching to Mission is currently not available", while its navigator checks the new
    mission) and still acknowledge the command; ask again, re-arming if its preflight timeout
    disarmed it meanwhile."""
    for attempt in range(MODE_TRIES):
        v.mission_raw.start_mission()
        try:
            v.wait(lambda: v.telemetry.flight_mode().name == "MISSION", MODE_WAIT_S, "mission mode")
            return
        except FlightError:
            if attempt == MODE_TRIES - 1:
                raise FlightError(f"mission mode: not entered after {MODE_TRIES} requests "
                                  f"(flight mode {v.telemetry.flight_mode().name})") from None
            verdict.event(v.time_s(), f"not in mission mode ({v.telemetry.flight_mode().name}): asking again")
            if not v.telemetry.armed():
                v.action.arm()


@contextmanager
def vtol_case(v: Vehicle, verdict: Verdict, takeoff_alt_m: float):
    """The frame of PX4's VTOL test cases: take off to ``takeoff_alt_m`` and transition to
    fixed-wing (:func:`take_off`, :func:`to_fixed_wing`); the ``with`` body flies the case with
    ``(monitor, home)``; then return and land (:func:`return_and_land`) and judge every transition
    (:func:`check_transitions`: one each way at least).  A failure in the body skips the return."""
    mon = Monitor(v).start()
    try:
        v.wait_ready()
        home = v.telemetry.home()
        take_off(v, verdict, takeoff_alt_m)
        t0 = v.time_s()
        to_fixed_wing(v, verdict)
        yield mon, home
        return_and_land(v, verdict, home)
    finally:
        mon.stop()
    check_touchdown(verdict, mon.since(t0))
    check_transitions(verdict, mon.since(t0), expect=("TRANSITION_TO_FW", "TRANSITION_TO_MC"))
