"""``vtol-sitl fly``: one flight of a vehicle by an autopilot, optionally scripted.

The vehicle steps in this process (the lockstep bridge of :mod:`sitl.px4.bridge` in the main
thread); the autopilot and the flight script are child processes:

1. check the inputs (exit 2 on a bad one, before anything starts), compile the physics and bind
   the simulator socket;
2. start the autopilot (:class:`sitl.px4.launcher.Px4Process`: its own working directory
   ``OUT/px4``, the vehicle's airframe, home, speed factor, parameters);
3. a supervisor thread waits until the autopilot is ready to arm (bounded; on failure the message
   carries PX4's own preflight messages), prints the MAVLink endpoints, then runs the ``.plan``
   (:mod:`sitl.missions.fly_plan`) or the MAVSDK script (``python FILE.py URL``), or waits for
   Ctrl-C / ``--duration``;
4. when the flight is over, the autopilot is shut down while the simulator still steps it (so it
   closes its log), and the run ends when it disconnects; whatever happens, no child process is
   left behind (SIGKILL of its process group after a grace period; ``PR_SET_PDEATHSIG``).

Outputs in ``OUT``: ``log.csv`` and ``summary.json`` (with ``flight``: the autopilot, its exit,
logs, the mission verdict), ``px4/px4.log`` and the ULog under ``px4/log/``, ``script.log`` (the
script's output) and ``verdict.json`` (what the script reported, :mod:`sitl.missions.kit`).

Exit codes: 0 the flight ended as asked (mission passed, ``--duration`` reached, or Ctrl-C when
nothing else was asked); 1 it failed (the autopilot did not get ready, crashed or stopped
answering, the mission or script failed, a state became non-finite); 2 bad input; 130 Ctrl-C
during a mission or script.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from vehicle_models import BUILTIN, ConfigError

from .controllers import SourceError
from .scenario import TCP_BASE_PORT, UDP_BASE_PORT

MAVSDK_BASE_PORT = 14540        # PX4 SITL's API/offboard link sends to 14540 + instance (px4-rc.mavlink)
GCS_BASE_PORT = 18570           # PX4 SITL's GCS link listens on 18570 + instance (sends to 14550)
SHUTDOWN_GRACE_S = 15.0         # wall time PX4 has to shut down while still being stepped
# flight outputs of an earlier run in the same directory, removed first: a run owns its directory
OUTPUTS = ("script.log", "verdict.json")        # beside the run's own (runner.clear_outputs)
AUTOPILOTS = ("px4", "builtin", "ardupilot")
WHO = {"px4": "PX4", "builtin": "the built-in autopilot", "ardupilot": "ArduPilot"}
# the scenario keys a flight takes from --set: the air, faults and checks (the vehicle, its start and
# its controller are the flight's own options)
FLY_SET_KEYS = ("environment", "faults", "assert")


@dataclass
class FlyOptions:
    vehicle: str = "tailsitter"
    autopilot: str = "px4"
    px4_build: str | None = None
    ardupilot: str | None = None                          # an ArduPlane SITL binary (--autopilot ardupilot)
    instance: int = 0
    speed_factor: float | None = None
    max_speed: bool = False
    params: dict[str, str] = field(default_factory=dict)
    out: Path = Path("out/fly")
    duration_s: float | None = None
    mission: Path | None = None
    script: Path | None = None
    transport: str = "tcp"
    seed: int = 0
    ready_timeout_s: float = 120.0
    quiet: bool = False
    verbose: bool = False
    mavlink: list[str] = field(default_factory=list)     # builtin: more outputs, udp://HOST:PORT
    mavlink_key: str | None = None                        # builtin: MAVLink 2 signing key, 64 hex digits
    sets: dict = field(default_factory=dict)              # --set: scenario keys under FLY_SET_KEYS


def _say(opts: FlyOptions, msg: str) -> None:
    if not opts.quiet:
        print(f"vtol-sitl fly: {msg}", file=sys.stderr, flush=True)


def check_options(opts: FlyOptions) -> None:
    """Bad input is exit 2, with one message naming the option, before anything starts."""
    where = "vtol-sitl fly"
    if opts.autopilot not in AUTOPILOTS:
        raise ConfigError(where, "--autopilot", f"one of {', '.join(AUTOPILOTS)}, got {opts.autopilot!r}")
    if opts.instance < 0 or opts.instance > 9:
        # px4-rc.mavlink: instances above 9 all send their API link to UDP 14549, where one MAVSDK
        # connection then hears several autopilots
        raise ConfigError(where, "--instance", f"an integer in 0..9 (PX4 gives each of those its own MAVSDK port "
                          f"14540+N), got {opts.instance}")
    if opts.mission is not None and opts.script is not None:
        raise ConfigError(where, "--mission", "either --mission FILE.plan or --script FILE.py, not both")
    for flag, path, suffix in (("--mission", opts.mission, ".plan"), ("--script", opts.script, ".py")):
        if path is None:
            continue
        if not path.is_file():
            raise ConfigError(where, flag, f"an existing {suffix} file, got {str(path)!r} (no such file)")
        if path.suffix != suffix:
            raise ConfigError(where, flag, f"a {suffix} file, got {str(path)!r}")
    if opts.mission is not None:
        from .missions.plan import load_plan
        load_plan(opts.mission)         # a malformed plan is a user error now, not a failed flight later
    if opts.transport not in ("tcp", "udp"):
        raise ConfigError(where, "--transport", f"tcp or udp, got {opts.transport!r}")
    for url in opts.mavlink:
        from .autopilot.endpoint import parse_mavlink_url
        if opts.autopilot != "builtin":
            raise ConfigError(where, "--mavlink", "only with --autopilot builtin (PX4 has its own mavlink start lines)")
        try:
            parse_mavlink_url(url)
        except ValueError as e:
            raise ConfigError(where, "--mavlink", str(e)) from None
    if opts.mavlink_key is not None:
        if opts.autopilot != "builtin":
            raise ConfigError(where, "--mavlink-key", "only with --autopilot builtin (PX4 signs with its own "
                                                      "MAV_SIGN_CFG and key file)")
        try:
            key = bytes.fromhex(opts.mavlink_key)
        except ValueError:
            key = b""
        if len(key) != 32:
            raise ConfigError(where, "--mavlink-key", f"64 hex digits (a 32-byte key), got {opts.mavlink_key!r}")
    for key in opts.sets:
        if key.split(".")[0] not in FLY_SET_KEYS:
            raise ConfigError(where, "--set", f"a key under {', '.join(FLY_SET_KEYS)} (the rest of the flight's "
                              f"scenario comes from its own options), got {key!r}")
    for name in opts.params:
        if not name or not all(c.isalnum() or c == "_" for c in name) or len(name) > 16:
            raise ConfigError(where, "--param", f"NAME=VALUE with a PX4 parameter name (A-Z, 0-9, _; at most "
                                                f"16 characters), got {name!r}")


def parse_param(text: str) -> tuple[str, str]:
    name, sep, value = text.partition("=")
    if not sep or not value.strip():
        raise ConfigError("vtol-sitl fly", "--param", f"NAME=VALUE, got {text!r}")
    try:
        float(value)
    except ValueError:
        raise ConfigError("vtol-sitl fly", "--param", f"a number as the value of {name}, got {value!r}") from None
    return name.strip().upper(), value.strip()


def fly_scenario(opts: FlyOptions, vehicle_kind: str | None) -> dict:
    """The scenario table of the flight: the vehicle at rest on the ground at home, flown by the
    autopilot in lockstep (kind ``external``)."""
    ctrl: dict = {"kind": "external", "instance": opts.instance, "transport": opts.transport,
                  "boot_timeout_s": 120.0}
    ctrl["port"] = (TCP_BASE_PORT if opts.transport == "tcp" else UDP_BASE_PORT) + opts.instance
    if opts.max_speed:
        ctrl["max_speed"] = True
    else:
        ctrl["speed_factor"] = opts.speed_factor if opts.speed_factor is not None else 1.0
    vehicle = opts.vehicle if opts.vehicle in BUILTIN else str(Path(opts.vehicle).resolve())
    duration = (opts.duration_s if opts.duration_s is not None else 86400.0) + SHUTDOWN_GRACE_S * 20.0
    return {
        "vehicle": vehicle, "duration_s": duration, "seed": opts.seed,
        "initial": {"on_ground": True, "position_ned_m": [0.0, 0.0, 0.0],
                    "euler_deg": [0.0, 90.0 if vehicle_kind == "tailsitter" else 0.0, 0.0]},
        "controller": ctrl,
    }


def parse_fly_scenario(opts: FlyOptions, table: dict):
    """The flight's scenario from its table with ``--set`` applied (errors name the option)."""
    from .scenario import parse_with_overrides
    return parse_with_overrides(table, Path("vtol-sitl fly"), opts.sets, "vtol-sitl fly")


class Flight:
    """The supervisor of one flight (module docstring): its state is shared between the main
    thread (which steps the vehicle and calls :meth:`stop_check`) and the supervisor thread."""

    def __init__(self, opts: FlyOptions, px4, source, sim_time_limit_s: float | None):
        self.opts, self.px4, self.source = opts, px4, source
        self.sim_time_limit_s = sim_time_limit_s
        self.lock = threading.Lock()
        self.error: str | None = None           # a failure found by the supervisor: the run fails
        self.end_reason: str | None = None      # why the flight is over (then PX4 is shut down)
        self.interrupted = False
        self.ready_wall_s: float | None = None
        self.t_ready_s: float | None = None
        self.shutdown_at: float | None = None
        self.script: subprocess.Popen | None = None
        self.script_code: int | None = None
        self.t_sim = 0.0
        self.t0_wall = time.monotonic()
        self.thread = threading.Thread(target=self._supervise, name="fly-supervisor", daemon=True)
        self.cancelled = threading.Event()

    # --- endpoints -------------------------------------------------------------------------------
    def mavsdk_url(self) -> str:
        return f"udpin://0.0.0.0:{MAVSDK_BASE_PORT + self.opts.instance}"

    def system_id(self) -> int:
        """PX4 SITL's MAV_SYS_ID: instance + 1 (its rcS)."""
        return self.opts.instance + 1

    def endpoints(self) -> str:
        n = self.opts.instance
        if self.opts.autopilot == "builtin":
            extra = "".join(f", {u}" for u in self.opts.mavlink)
            return (f"MAVSDK {self.mavsdk_url()} (system {self.system_id()}); QGroundControl UDP 14550{extra} "
                    f"(sent from UDP {self.source.endpoint.link.port})")
        if self.opts.autopilot == "ardupilot":
            return (f"MAVSDK {self.mavsdk_url()} (system {self.system_id()}); QGroundControl UDP 14550; "
                    f"TCP 127.0.0.1:{5760 + 10 * n} (ArduPilot's SERIAL0)")
        return (f"MAVSDK {self.mavsdk_url()} (system {self.system_id()}); QGroundControl UDP {GCS_BASE_PORT + n} "
                f"(PX4 also sends to UDP 14550)")

    def _warn_unknown_params(self) -> None:
        """PX4 skips a parameter it does not have with one console line; say so for the airframe's."""
        from .px4.airframe import read_airframe
        from .px4.launcher import airframe_file
        try:
            ours = set(read_airframe(airframe_file(self.px4.autostart)))
        except Exception:
            return
        for name in self.px4.console.unknown_params:
            if name in ours:
                print(f"vtol-sitl: warning: this PX4 has no parameter {name} (set by airframe {self.px4.autostart}): "
                      "ignored", file=sys.stderr)

    # --- the supervisor thread ---------------------------------------------------------------------
    def _fail(self, msg: str) -> None:
        with self.lock:
            if self.error is None and self.end_reason is None:
                self.error = msg

    def _end(self, reason: str) -> None:
        with self.lock:
            if self.end_reason is None:
                self.end_reason = reason

    def _supervise(self) -> None:
        opts = self.opts
        deadline = time.monotonic() + opts.ready_timeout_s
        while not self.px4.console.ready.wait(0.2):
            if self.cancelled.is_set():
                return
            if not self.px4.running:
                self._fail(self.px4.describe_exit() + " before it was ready to arm")
                return
            if time.monotonic() > deadline:
                self._fail(f"{WHO[opts.autopilot]} was not ready to arm within {opts.ready_timeout_s:g} s of wall time: "
                           + self.px4.not_ready_reason())
                return
        self.ready_wall_s = time.monotonic() - self.t0_wall
        self.t_ready_s = self.t_sim
        who = WHO[opts.autopilot]
        _say(opts, f"{who} is ready to arm (t = {self.t_sim:.1f} s); {self.endpoints()}")
        if opts.autopilot == "px4":
            self._warn_unknown_params()
        cmd = self._flight_command()
        if cmd is None:
            if opts.duration_s is None:
                _say(opts, "flying until Ctrl-C")
            return
        try:
            self.script = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                           stderr=subprocess.STDOUT, start_new_session=True,
                                           env=self._script_env())
        except OSError as e:
            self._fail(f"cannot start {cmd[0]}: {e.strerror}")
            return
        with open(opts.out / "script.log", "w", buffering=1) as log:
            assert self.script.stdout is not None
            for raw in iter(self.script.stdout.readline, b""):
                line = raw.decode("utf-8", "replace")
                log.write(line)
                if not opts.quiet:
                    sys.stderr.write("  " + line)
                    sys.stderr.flush()
        self.script_code = self.script.wait()
        what = "mission" if opts.mission else "script"
        if self.script_code == 0:
            self._end(f"the {what} finished")
        else:
            self._end(f"the {what} failed (exit code {self.script_code})")

    def _flight_command(self) -> list[str] | None:
        opts = self.opts
        if opts.mission is not None:
            return [sys.executable, "-m", "sitl.missions.fly_plan", self.mavsdk_url(), str(opts.mission.resolve())]
        if opts.script is not None:
            return [sys.executable, str(opts.script.resolve()), self.mavsdk_url()]
        return None

    def _script_env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["VTOL_SITL_VERDICT"] = str((self.opts.out / "verdict.json").resolve())
        env["VTOL_SITL_MAVLINK_URL"] = self.mavsdk_url()
        env["VTOL_SITL_SYSTEM_ID"] = str(self.system_id())
        env["VTOL_SITL_AUTOPILOT"] = self.opts.autopilot
        env["VTOL_SITL_VEHICLE"] = self.opts.vehicle
        env["PYTHONUNBUFFERED"] = "1"
        root = str(Path(__file__).resolve().parents[1])    # the project, for `import sitl.missions.kit`
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        return env

    # --- called by the runner at every log row (main thread) ----------------------------------------
    def stop_check(self, t_s: float) -> str | None:
        self.t_sim = t_s
        with self.lock:
            error, reason = self.error, self.end_reason
        if error is not None:
            raise SourceError(error)
        if reason is None and self.interrupted:
            self._end("interrupted (Ctrl-C)")
        if reason is None and self.sim_time_limit_s is not None and t_s >= self.sim_time_limit_s:
            self._end(f"--duration {self.sim_time_limit_s:g} s reached")
        with self.lock:
            reason = self.end_reason
        if reason is None:
            return None
        counts = getattr(self.source, "counts", None)
        if not counts or not counts.get("lockstep_starts"):
            return reason           # PX4 has not flown, or the built-in autopilot: nothing to shut down gracefully
        if self.shutdown_at is None:            # PX4 closes its log while it is still stepped
            self.shutdown_at = time.monotonic()
            self.source.stopping = True
            self.px4.request_shutdown()
            return None
        if time.monotonic() - self.shutdown_at > SHUTDOWN_GRACE_S:
            return f"{reason}; PX4 did not shut down within {SHUTDOWN_GRACE_S:g} s and was killed"
        return None

    def peer_exit(self) -> str | None:
        """For the bridge's waits: PX4's exit, if it has gone; a Ctrl-C while PX4 boots ends the wait."""
        counts = getattr(self.source, "counts", None)
        if self.interrupted and not (counts or {}).get("lockstep_starts"):
            raise KeyboardInterrupt
        return None if self.px4.running else self.px4.describe_exit()

    # --- the end ---------------------------------------------------------------------------------
    def stop_children(self) -> None:
        self.cancelled.set()
        if self.script is not None and self.script.poll() is None:
            _kill_group(self.script, grace_s=2.0)
        self.px4.kill(grace_s=2.0 if self.shutdown_at is not None else 0.0)
        self.thread.join(timeout=5.0)


def _kill_group(proc: subprocess.Popen, grace_s: float, first: int = signal.SIGTERM) -> None:
    """``first`` (SIGTERM) to the process group of ``proc``, SIGKILL after ``grace_s``."""
    for sig, wait in ((first, grace_s), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait)
            return
        except subprocess.TimeoutExpired:
            continue


def _verdict(opts: FlyOptions, flight: Flight | None) -> dict:
    """The mission verdict for the summary: what the script reported, and its exit code."""
    if opts.mission is None and opts.script is None:
        return {"kind": "none", "ok": True}
    kind = "plan" if opts.mission else "script"
    out: dict = {"kind": kind, "file": str(opts.mission or opts.script),
                 "exit_code": flight.script_code if flight else None}
    path = opts.out / "verdict.json"
    reported = None
    if path.is_file():
        try:
            reported = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            out["error"] = f"unreadable verdict.json: {e}"
    if reported is not None:
        out.update(reported)
    ok = bool(flight and flight.script_code == 0 and (reported is None or reported.get("ok", True)))
    out["ok"] = ok
    if flight is None or flight.script_code is None:
        out["ok"] = False
        out.setdefault("message", f"the {kind} did not run to its end")
    return out


def fly(opts: FlyOptions) -> int:
    """One flight (module docstring); returns the exit code."""
    from vehicle_models import vehicle_kind

    from .px4.launcher import Px4Build, Px4Error, Px4Process
    from .runner import build, clear_outputs

    check_options(opts)
    kind = vehicle_kind(opts.vehicle, "vtol-sitl fly --vehicle")
    if opts.autopilot == "builtin":
        from .autopilot.launch import fly_builtin
        return fly_builtin(opts, kind)
    if opts.autopilot == "ardupilot":
        from .ardupilot.launch import fly_ardupilot
        return fly_ardupilot(opts, kind)
    try:
        px4_build = Px4Build.locate(opts.px4_build)
    except Px4Error as e:
        raise ConfigError("vtol-sitl fly", "--px4-build", str(e).split(": ", 1)[-1]) from None
    known = px4_build.parameter_names()
    if known is not None:
        for name in opts.params:
            if name not in known:
                raise ConfigError("vtol-sitl fly", "--param", f"a parameter of this PX4 build "
                                  f"({px4_build.etc / 'extras' / 'parameters.json.xz'}): it has no {name}")
    sc = parse_fly_scenario(opts, fly_scenario(opts, kind))
    opts.out.mkdir(parents=True, exist_ok=True)
    clear_outputs(opts.out, OUTPUTS)
    _say(opts, f"{opts.vehicle} with PX4 ({px4_build.root}); compiling the physics if needed")
    vehicle, x, source = build(sc)     # compiles, binds the simulator port: errors before PX4 starts
    cmap = vehicle.control_map
    autostart = int(cmap.airframe.split("_", 1)[0]) if cmap and cmap.airframe.split("_", 1)[0].isdigit() else None
    if autostart is None:
        source.close()
        raise ConfigError(str(vehicle.path), "px4.airframe", "the number and name of a PX4 airframe "
                          "(e.g. \"22100_vtolsitl_tailsitter\") for vtol-sitl fly")
    speed = 20.0 if opts.max_speed else sc.external.speed_factor
    params = dict(opts.params)
    # PX4's link-loss timeouts are in its (simulated) time; a ground station's heartbeat comes in wall
    # time: scale them by the speed, as PX4's rcS does when PX4_SIM_SPEED_FACTOR is set (bc-free)
    params.setdefault("COM_DL_LOSS_T", f"{max(10.0 * speed, 10.0):g}")
    params.setdefault("COM_RC_LOSS_T", f"{max(1.0 * speed, 0.5):g}")
    px4 = Px4Process(px4_build, opts.out / "px4", opts.instance, autostart, speed,
                     (sc.home_lat_deg, sc.home_lon_deg, sc.home_alt_msl_m), params,
                     udp_port=sc.external.port if opts.transport == "udp" else None,
                     echo=(lambda line: print("  px4: " + line, file=sys.stderr)) if opts.verbose else None)
    flight = Flight(opts, px4, source, opts.duration_s)
    source.peer_exit = flight.peer_exit
    pace = "max speed" if opts.max_speed else f"speed factor {sc.external.speed_factor:g}"
    _say(opts, f"simulator {'listening on TCP' if opts.transport == 'tcp' else 'sending to UDP'} "
               f"{source.where()}, {pace}; starting PX4 (airframe {cmap.airframe}) in {px4.workdir}")

    res, early = run_flight(opts, flight, sc, (vehicle, x, source), starter(px4, source, Px4Error))
    if early is not None:
        return early
    return _finish(opts, flight, px4, res)


def starter(proc, source, errors: type[Exception]):
    """``start()`` for :func:`run_flight`: start the autopilot's process; if it cannot start, close
    the simulator's port and give up with exit code 1 (one message)."""
    def start() -> int | None:
        try:
            proc.start()
        except errors as e:
            source.close()
            print(f"vtol-sitl: error: {e}", file=sys.stderr)
            return 1
        return None
    return start


def run_flight(opts: FlyOptions, flight: Flight, sc, built, start=None):
    """Step the flight to its end with Ctrl-C and SIGTERM handled (the first asks the flight to stop,
    a second stops at once), the children stopped whatever happens.  ``start()`` starts the
    autopilot and may return an exit code to give up with.  Returns ``(result, early exit code)``."""
    from .runner import run_scenario

    previous = {}

    def on_signal(signum, frame):
        if flight.interrupted:
            raise KeyboardInterrupt         # the second one: stop at once
        flight.interrupted = True
        _say(opts, "stopping (Ctrl-C again to stop at once)")

    res = None
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
        early = start() if start is not None else None
        if early is not None:
            return None, early
        flight.thread.start()
        res = run_scenario(sc, opts.out, progress=False, stop=flight.stop_check, built=built,
                           warn=lambda m: _say(opts, "warning: " + m))
    except KeyboardInterrupt:
        flight.interrupted = True
    finally:
        for sig in previous:
            signal.signal(sig, signal.SIG_IGN)      # no second interrupt while the children are stopped
        try:
            flight.stop_children()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return res, None


def _finish(opts: FlyOptions, flight: Flight, px4, res, extra: dict | None = None) -> int:
    """Add the flight's part to ``summary.json``, print the outcome, choose the exit code."""
    verdict = _verdict(opts, flight)
    summary_path = opts.out / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    asked_only = opts.mission is None and opts.script is None
    if res is None:
        code, message = 130, "interrupted before the flight began"
    else:
        code, message = res.exit_code, res.message
        if code == 0 and flight.interrupted:
            message = f"interrupted (Ctrl-C) at t = {flight.t_sim:.1f} s; {message}"
            if not asked_only:
                code = 130
        elif code == 0 and not verdict["ok"]:
            code = 1
            failed = [c["name"] + (f" ({c.get('detail')})" if c.get("detail") else "")
                      for c in verdict.get("criteria", []) if not c.get("ok")]
            message = verdict.get("message") or ("criteria not met: " + "; ".join(failed) if failed
                                                  else f"the {verdict['kind']} failed")
    block = {"autopilot": opts.autopilot, "instance": opts.instance,
             "ready_to_arm_t_s": flight.t_ready_s, "ready_to_arm_wall_s": flight.ready_wall_s,
             "params": opts.params, "mavsdk_url": flight.mavsdk_url()}
    if opts.autopilot == "px4":
        block.update({"transport": opts.transport, "px4_exit_code": px4.exit_code, "px4_workdir": str(px4.workdir),
                      "px4_log": str(px4.workdir / "px4.log"), "ulog": [str(p) for p in px4.ulogs()],
                      "unknown_parameters": list(px4.console.unknown_params)})
    block.update(extra or {})
    summary.update({"ok": code == 0, "exit_code": code, "message": message, "flight": block, "mission": verdict})
    summary_path.write_text(json.dumps(summary, indent=2, allow_nan=True) + "\n")
    if code not in (0, 130):
        print(f"vtol-sitl: flight failed: {message}", file=sys.stderr)
    if not opts.quiet:
        s = summary
        rtf = s.get("real_time_factor")
        who = WHO[opts.autopilot]
        print(f"{s.get('vehicle', opts.vehicle)} with {who}: {s.get('simulated_s', 0.0):.1f} s simulated"
              + (f", lockstep {rtf:.1f}x real time" if rtf else "") + f"; {message}")
        for c in verdict.get("criteria", []):
            mark = "ok " if c.get("ok") else "NOT"
            val = c.get("value")
            fig = f"{val:.2f}" if isinstance(val, (int, float)) else str(val)
            lim = c.get("limit")
            print(f"  {mark} {c['name']}: {fig}" + (f" (limit {lim})" if lim is not None else "")
                  + (f" {c['unit']}" if c.get("unit") else ""))
        tail = (f", PX4 console {px4.workdir / 'px4.log'}" if opts.autopilot == "px4" else
                f", ArduPilot console {px4.workdir / 'ardupilot.log'}" if opts.autopilot == "ardupilot" else "")
        print(f"  {'ok' if code == 0 else 'FAILED'}: log {opts.out / 'log.csv'}, summary {summary_path}{tail}")
    return code
