"""What the project's MAVSDK flight scripts share (MAVSDK-Python 4.x, its synchronous API).

A script connects to whatever autopilot is at the URL it is given (``python SCRIPT.py URL``,
default ``udpin://0.0.0.0:14540``), flies, and reports a verdict; it knows nothing about the
simulator, so it runs unchanged against PX4 (``vtol-sitl fly --autopilot px4``), against PX4
launched by hand, or against any autopilot that speaks MAVLink like PX4.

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
from dataclasses import dataclass, field
from typing import Callable

DEFAULT_URL = "udpin://0.0.0.0:14540"


class FlightError(Exception):
    """The flight cannot go on (a command refused, a wait timed out): the script fails with it."""


def url_from_argv(argv: list[str] | None = None) -> str:
    argv = sys.argv[1:] if argv is None else argv
    return argv[0] if argv else os.environ.get("VTOL_SITL_MAVLINK_URL", DEFAULT_URL)


@dataclass
class Sample:
    t_s: float              # autopilot time, s
    n_m: float
    e_m: float
    d_m: float              # NED from the local origin (PX4's: where the estimator started)
    rel_alt_m: float        # altitude above home
    vtol: str
    armed: bool
    landed: str
    airspeed_m_s: float
    lat_deg: float
    lon_deg: float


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
                pv = tel.position_velocity_ned().position
                pos = tel.position()
                fw = tel.fixedwing_metrics()
                s = Sample(t, pv.north_m, pv.east_m, pv.down_m, pos.relative_altitude_m, tel.vtol_state().name,
                           bool(tel.armed()), tel.landed_state().name, fw.airspeed_m_s, pos.latitude_deg,
                           pos.longitude_deg)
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
        self.system = self.mavsdk.first_autopilot(timeout_s=connect_timeout_s)
        if self.system is None:
            raise FlightError(f"no autopilot on {url} within {connect_timeout_s:g} s")
        self.url = url
        self.action = Action(self.system)
        self.telemetry = Telemetry(self.system)
        self.mission_raw = MissionRaw(self.system)
        self.param = Param(self.system)
        self.failure = Failure(self.system)
        self.direct = MavlinkDirect(self.system)
        self.system_id = self.system.get_system_id()
        for rate_set in ("set_rate_position_velocity_ned", "set_rate_position", "set_rate_attitude_quaternion",
                         "set_rate_fixedwing_metrics", "set_rate_vtol_state"):
            try:
                getattr(self.telemetry, rate_set)(20.0)
            except Exception:
                pass        # a rate the autopilot does not take: its own default stays

    def time_s(self) -> float:
        """The autopilot's clock, s (its attitude timestamps: boot time; simulated time in lockstep)."""
        return self.telemetry.attitude_quaternion().timestamp_us * 1e-6

    def wait(self, cond: Callable[[], bool], timeout_s: float, what: str, since: float | None = None,
             poll_s: float = 0.02) -> float:
        """Wait until ``cond()``; return the autopilot time it took from ``since`` (an autopilot
        time, default: now). FlightError after ``timeout_s`` of autopilot time from ``since`` (or
        ``3 timeout_s + 60`` s of wall time).  A command that blocks until its acknowledgement
        (MAVSDK retries in wall time) must not hide the time it took: take ``since`` before it."""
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
                    frame: int = 6) -> int:
        """A COMMAND_INT to the autopilot; returns MAV_RESULT (0 accepted).  ``frame`` 6: global, relative alt."""
        from mavsdk.plugins.mavlink_direct import MavlinkMessage
        fields = {"target_system": self.system_id, "target_component": 1, "frame": frame, "command": command,
                  "current": 0, "autocontinue": 0, "param1": params[0], "param2": params[1], "param3": params[2],
                  "param4": params[3], "x": int(x), "y": int(y), "z": float(z)}
        ack = self.direct.send_command(MavlinkMessage("COMMAND_INT", 0, 0, self.system_id, 1, json.dumps(fields)))
        try:
            return int(json.loads(ack.fields_json).get("result", -1))
        except ValueError:
            return -1

    def wait_ready(self, timeout_s: float = 120.0) -> float:
        """Health all ok (estimates good, armable) and home set."""
        return self.wait(lambda: self.telemetry.health_all_ok(), timeout_s, "health_all_ok")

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
