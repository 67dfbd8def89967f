"""``vtol-sitl`` command line.  Exit codes: 0 ok, 1 run failed, 2 bad input, 130 interrupted."""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

from vehicle_models.errors import ConfigError

from . import status
from .transport import TransportError


EXIT_CODES = """exit codes:
  0    the run completed (and every criterion it has holds)
  1    the run failed (a state became non-finite, the autopilot stopped answering, a criterion)
  2    bad input (a malformed file, an unknown key, a bad option): one message naming it
  130  interrupted (Ctrl-C); whatever had started wrote its log and summary"""

EXAMPLES = {
    None: """examples:
  vtol-sitl run missions/tiltwing_transition_0_30.toml       built-in controller, 0 -> 30 m/s
  vtol-sitl fly --vehicle tailsitter --autopilot px4 \
      --script missions/vtol_takeoff_transition_rtl.py       PX4 flies PX4's VTOL test case
  vtol-sitl plot out/tiltwing_transition_0_30                figures of a run""",
    "run": """examples:
  vtol-sitl run missions/tiltwing_transition_0_30.toml --out out/up
  vtol-sitl run missions/tailsitter_hover.toml --seed 3 --duration 5 --set initial.position_ned_m=[0,0,-50]""",
    "bridge": """examples:
  vtol-sitl bridge --vehicle tailsitter            then start PX4 with PX4_SIMULATOR=none (docs/px4.md)
  vtol-sitl bridge --vehicle tiltwing --udp 127.0.0.1:14560 --max-speed""",
    "fly": """examples:
  vtol-sitl fly --vehicle tiltwing --autopilot px4 --mission missions/vtol_mission.plan --max-speed
  vtol-sitl fly --vehicle tailsitter --autopilot px4     # fly it from QGroundControl; Ctrl-C ends
  vtol-sitl fly --vehicle tiltwing --autopilot builtin --script missions/vtol_waypoints_rtl.py --max-speed""",
    "test": """examples:
  vtol-sitl test missions/suite.toml --junit out/junit.xml
  vtol-sitl test missions/suite.toml -j 2 --case 'tiltwing*' --repeat 5 --out out/flakes""",
    "sweep": """examples:
  vtol-sitl sweep missions/sweep_tiltwing_transition.toml --workers 2
  vtol-sitl sweep missions/sweep_tiltwing_transition.toml --dask tcp://scheduler:8786 --resume""",
}


def _sub(sub, name: str, help: str) -> argparse.ArgumentParser:
    return sub.add_parser(name, help=help, description=help, epilog=EXAMPLES[name] + "\n\n" + EXIT_CODES,
                          formatter_class=argparse.RawDescriptionHelpFormatter)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("vtol-sitl")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="vtol-sitl", description="VTOL SITL: simulated tailsitter and tilt-wing for "
                                "autopilot-in-the-loop testing (PX4), a built-in reference controller, CI runs",
                                epilog=EXAMPLES[None] + "\n\n" + EXIT_CODES,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"vtol-sitl {_version()}")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = _sub(sub, "run", "run a scenario headless (log.csv, summary.json)")
    r.add_argument("scenario", help="scenario TOML file")
    r.add_argument("--out", help="output directory (default: out/<scenario name>)")
    r.add_argument("--seed", type=int, help="seed of the run's random numbers (overrides the file's)")
    r.add_argument("--duration", type=float, help="simulated seconds (overrides the file's duration_s)")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="set a scenario key (dotted, TOML value), e.g. controller.speed_m_s=20; may be repeated")
    r.add_argument("--quiet", action="store_true", help="print nothing but errors")
    b = _sub(sub, "bridge", "fly a vehicle from PX4 SITL (simulator_mavlink, lockstep)")
    b.add_argument("--vehicle", default="tailsitter", help="tailsitter, tiltwing or a vehicle TOML file")
    b.add_argument("--instance", type=int, default=0, help="PX4 instance (px4 -i N): TCP port 4560 + N")
    b.add_argument("--port", type=int, help="TCP port to listen on instead of 4560 + N (0: any free port)")
    b.add_argument("--udp", metavar="HOST:PORT", help="UDP to PX4's 'simulator_mavlink start -u PORT' instead of TCP")
    pace = b.add_mutually_exclusive_group()
    pace.add_argument("--speed-factor", type=float, help="simulated s per wall s (default $PX4_SIM_SPEED_FACTOR or 1)")
    pace.add_argument("--max-speed", action="store_true", help="no wall-clock pacing: as fast as PX4 answers")
    b.add_argument("--reply-timeout", type=float, help="wall s to wait for each HIL_ACTUATOR_CONTROLS (default 1)")
    b.add_argument("--max-timeouts", type=int, help="consecutive reply timeouts before the run fails (default 5)")
    b.add_argument("--boot-timeout", type=float,
                   help="wall s PX4 may take to send its first HIL_ACTUATOR_CONTROLS (default 60)")
    b.add_argument("--connect-timeout", type=float, help="wall s to wait for PX4 to connect over TCP (default 60)")
    b.add_argument("--duration", type=float, default=86400.0, help="simulated seconds (default 86400; Ctrl-C stops)")
    b.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    b.add_argument("--out", help="output directory (default: out/bridge-<vehicle>)")
    b.add_argument("--quiet", action="store_true", help="print nothing but errors")
    f = _sub(sub, "fly", "fly a vehicle with an autopilot (PX4 SITL or the built-in one), optionally a .plan or "
                         "MAVSDK script")
    f.add_argument("--vehicle", default="tailsitter", help="tailsitter, tiltwing or a vehicle TOML file")
    f.add_argument("--autopilot", default="px4", help="px4 (a PX4 SITL build, see --px4-build), builtin (the "
                                                      "reference controller behind a PX4-like MAVLink endpoint) or "
                                                      "ardupilot (ArduPlane SITL, see --ardupilot)")
    f.add_argument("--px4-build", metavar="DIR",
                   help="PX4 SITL build folder with bin/px4 and etc/ (default $PX4_BUILD_DIR)")
    f.add_argument("--ardupilot", metavar="PATH",
                   help="ArduPlane SITL binary, e.g. build/sitl/bin/arduplane (default $ARDUPILOT_ARDUPLANE)")
    f.add_argument("--instance", type=int, default=0,
                   help="autopilot instance N: simulator port 4560+N, MAVSDK 14540+N, QGC 18570+N (default 0)")
    fpace = f.add_mutually_exclusive_group()
    fpace.add_argument("--speed-factor", type=float, help="simulated s per wall s (default 1)")
    fpace.add_argument("--max-speed", action="store_true", help="as fast as the autopilot runs")
    f.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="autopilot parameter at boot (after the airframe's), may be repeated")
    f.add_argument("--transport", default="tcp", help="tcp (PX4's default) or udp (simulator_mavlink -u)")
    f.add_argument("--duration", type=float, help="simulated seconds to fly (default: until the mission or "
                                                  "script ends, or Ctrl-C)")
    fm = f.add_mutually_exclusive_group()
    fm.add_argument("--mission", metavar="FILE.plan", help="a QGroundControl plan: uploaded, flown to its end")
    fm.add_argument("--script", metavar="FILE.py", help="a MAVSDK-Python script, run as: python FILE.py URL")
    f.add_argument("--mavlink", action="append", default=[], metavar="udp://HOST:PORT",
                   help="builtin: one more MAVLink output (besides 14540+N and 14550), may be repeated")
    f.add_argument("--mavlink-key", metavar="HEX",
                   help="builtin: sign MAVLink 2 with this 32-byte key (64 hex digits) and accept only signed packets")
    f.add_argument("--ready-timeout", type=float, default=120.0,
                   help="wall s for the autopilot to be ready to arm (default 120)")
    f.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="set a scenario key under environment, faults or assert (TOML value), e.g. "
                        "'faults=[{t_s=30, unit=\"sensor_gps\", type=\"off\"}]'; may be repeated")
    f.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    f.add_argument("--out", help="output directory (default: out/fly-<vehicle>)")
    f.add_argument("--quiet", action="store_true", help="print nothing but errors")
    f.add_argument("--verbose", action="store_true", help="also print the autopilot's console")
    t = _sub(sub, "test", "run a suite of cases (scenarios, missions) in parallel: JUnit XML, report, exit 1 on a failure")
    t.add_argument("suite", help="a suite TOML ([[case]] tables; docs/ci.md)")
    t.add_argument("-j", "--jobs", type=int, default=None, help="cases at a time (default: the cores)")
    t.add_argument("--junit", help="write the JUnit XML here too (default OUT/junit.xml)")
    t.add_argument("--repeat", type=int, help="repeats of every case (default: each case's own)")
    t.add_argument("--case", help="only the cases whose name matches this glob")
    t.add_argument("--out", help="output directory (default out/test-<suite>)")
    t.add_argument("--quiet", action="store_true", help="no progress lines")
    w = _sub(sub, "sweep", "a Monte Carlo or grid sweep of a scenario: a results table, statistics and plots")
    w.add_argument("sweep", help="a sweep TOML ([sweep], [[param]]; docs/ci.md)")
    wg = w.add_mutually_exclusive_group()
    wg.add_argument("--workers", type=int, help="local processes (default: the cores)")
    wg.add_argument("--dask", metavar="ADDRESS", help="a Dask scheduler, e.g. tcp://HOST:8786 (pip install -e \".[dask]\")")
    w.add_argument("--out", help="output directory (default out/sweep-<name>)")
    w.add_argument("--resume", action="store_true", help="keep the samples already run with the same inputs")
    w.add_argument("--quiet", action="store_true", help="no progress lines")
    pl = sub.add_parser("plot", help="write PNG figures of a run directory (needs matplotlib)")
    pl.add_argument("run_dir", help="a directory written by vtol-sitl run")
    return p


def _transition_report(s: dict) -> None:
    """The built-in controller's figures, beside the paper's Table 2 where it has them."""
    if "transition_time_s" not in s:
        return
    comp = s.get("paper_comparison")
    if comp:
        print("  transition      ours        paper (Table 2)   difference")
        for key, label, unit in (("transition_time_s", "time", "s"), ("horizontal_distance_m", "distance", "m"),
                                 ("transition_energy_mAh", "energy", "mAh")):
            c = comp[key]
            if c["ours"] is None or c["paper"] is None:
                print(f"  {label:<10} {'not completed' if c['ours'] is None else 'no paper figure':>13}")
                continue
            print(f"  {label:<10} {c['ours']:10.1f} {unit:<4} {c['paper']:8.0f} {unit:<4}"
                  f"      {100 * c['relative_difference']:+6.1f} %")
    elif s.get("transition_time_s") is not None:
        print(f"  transition time {s['transition_time_s']:.1f} s, horizontal distance "
              f"{s['horizontal_distance_m']:.0f} m")
    limits = s.get("limits", {})
    for key, label in (("max_altitude_error_m", "max altitude error, m"),
                       ("altitude_lost_m", "altitude lost, m"), ("max_sideslip_deg", "max sideslip, deg")):
        if s.get(key) is not None:
            lim = limits.get(key)
            note = f"(limit {lim:g})" if lim is not None else "(no limit in [criteria]: not judged)"
            print(f"  {label}: {s[key]:.2f} {note}")
    for f in s.get("criteria_failed", []):
        print(f"  criterion not met: {f}")


def _warn(message: str) -> None:
    status.done()
    print(f"vtol-sitl: warning: {message}", file=sys.stderr, flush=True)


def _report(res, out: Path, quiet: bool) -> int:
    s = res.summary
    status.done()
    if res.exit_code == 130:
        print(f"vtol-sitl: {res.message}; log {out / 'log.csv'} and summary {out / 'summary.json'} written",
              file=sys.stderr)
        return 130
    if res.exit_code != 0:
        print(f"vtol-sitl: run failed: {res.message}", file=sys.stderr)
    if not quiet:
        f = s["final"]
        print(f"{s['vehicle']}: {s['simulated_s']:.3f} s simulated in {s['wall_time_s']:.2f} s "
              f"({s['real_time_factor'] or 0:.0f}x real time), {s['steps']} steps")
        if f:
            print(f"  final NED [{f['north_m']:.3f}, {f['east_m']:.3f}, {f['down_m']:.3f}] m, "
                  f"pitch {f['pitch_deg']:.1f} deg, airspeed {f['airspeed_m_s']:.2f} m/s, "
                  f"battery {f['charge_used_mAh']:.0f} mAh used, {f['battery_V']:.2f} V")
        _transition_report(s)
        print(f"  {'ok' if s['ok'] else 'FAILED'}: log {out / 'log.csv'}, summary {out / 'summary.json'}")
    return res.exit_code


def _cmd_run(args: argparse.Namespace) -> int:
    from .runner import run_scenario
    from .scenario import load_scenario, parse_override

    overrides = dict(parse_override(t) for t in args.set)
    if args.seed is not None:
        overrides["seed"] = args.seed
    if args.duration is not None:
        overrides["duration_s"] = args.duration
    sc = load_scenario(args.scenario, overrides)
    out = Path(args.out) if args.out else Path("out") / Path(args.scenario).stem
    interactive = status.interactive(args.quiet)
    status.enable(interactive)
    if sc.controller_kind == "external" and not args.quiet:
        cfg = sc.external
        where = f"sending to UDP {cfg.host}:{cfg.port}" if cfg.transport == "udp" else \
            f"waiting for PX4 on TCP 127.0.0.1:{cfg.port} (instance {cfg.instance})"
        print(f"vtol-sitl run: {where}; Ctrl-C stops", file=sys.stderr, flush=True)
    try:
        res = run_scenario(sc, out, progress=interactive, warn=None if args.quiet else _warn)
    except ConfigError as e:       # checked against the vehicle: name the option if it came from one
        if e.key in overrides:
            raise ConfigError(f"vtol-sitl run --set {e.key}", "", e.expected) from None
        raise
    return _report(res, out, args.quiet)


def bridge_scenario(args: argparse.Namespace) -> dict:
    """The scenario table ``vtol-sitl bridge`` runs: the vehicle at rest on the ground at home."""
    from vehicle_models import BUILTIN, vehicle_kind

    from .transport import parse_host_port

    vehicle = args.vehicle
    kind = vehicle_kind(vehicle, "vtol-sitl bridge --vehicle")
    if vehicle not in BUILTIN:
        vehicle = str(Path(vehicle).resolve())
    ctrl: dict = {"kind": "external", "instance": args.instance}
    if args.udp and args.port is not None:
        raise ConfigError("vtol-sitl bridge", "--port", "either --port (TCP) or --udp HOST:PORT, not both")
    if args.udp:
        try:
            host, port = parse_host_port(args.udp)
        except ValueError as e:
            raise ConfigError("vtol-sitl bridge", "--udp", str(e)) from None
        ctrl.update(transport="udp", host=host, port=port)
    elif args.port is not None:
        ctrl["port"] = args.port
    if args.speed_factor is not None:
        ctrl["speed_factor"] = args.speed_factor
    if args.max_speed:
        ctrl["max_speed"] = True
    if args.reply_timeout is not None:
        ctrl["reply_timeout_s"] = args.reply_timeout
    if args.max_timeouts is not None:
        ctrl["max_timeouts"] = args.max_timeouts
    if args.boot_timeout is not None:
        ctrl["boot_timeout_s"] = args.boot_timeout
    if args.connect_timeout is not None:
        ctrl["connect_timeout_s"] = args.connect_timeout
    return {
        "vehicle": vehicle, "duration_s": args.duration, "seed": args.seed,
        # a tailsitter stands on its tail (pitch 90 deg); other vehicles stand level
        "initial": {"on_ground": True, "position_ned_m": [0.0, 0.0, 0.0],
                    "euler_deg": [0.0, 90.0 if kind == "tailsitter" else 0.0, 0.0]},
        "controller": ctrl,
    }


# scenario keys behind the options of `vtol-sitl bridge`, for its error messages
_BRIDGE_FLAGS = {"controller.port": "--port", "controller.instance": "--instance", "controller.host": "--udp",
                 "controller.speed_factor": "--speed-factor", "controller.max_speed": "--max-speed",
                 "controller.reply_timeout_s": "--reply-timeout", "controller.max_timeouts": "--max-timeouts",
                 "controller.boot_timeout_s": "--boot-timeout", "controller.connect_timeout_s": "--connect-timeout",
                 "duration_s": "--duration", "seed": "--seed", "vehicle": "--vehicle"}


def _cmd_bridge(args: argparse.Namespace) -> int:
    from .runner import build, run_scenario
    from .scenario import parse_scenario

    if args.instance < 0:
        raise ConfigError("vtol-sitl bridge", "--instance", f"an integer >= 0, got {args.instance}")
    for name, v in (("--duration", args.duration), ("--speed-factor", args.speed_factor),
                    ("--reply-timeout", args.reply_timeout), ("--boot-timeout", args.boot_timeout),
                    ("--connect-timeout", args.connect_timeout)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ConfigError("vtol-sitl bridge", name, f"a number > 0, got {v}")
    try:
        sc = parse_scenario(bridge_scenario(args), Path("vtol-sitl bridge"))
    except ConfigError as e:    # name the option the user gave, not the scenario key behind it
        flag = _BRIDGE_FLAGS.get(e.key)
        if flag is None or e.file != "vtol-sitl bridge":
            raise
        raise ConfigError(e.file, flag, e.expected) from None
    name = Path(args.vehicle).stem
    out = Path(args.out) if args.out else Path("out") / f"bridge-{name}"
    built = build(sc)       # compiles and binds: a port in use is reported here, before anything else
    cfg = sc.external
    where = (f"sending to UDP {built[2].where()}" if cfg.transport == "udp"
             else f"listening on TCP {built[2].where()}")
    if not args.quiet:
        pace = "max speed" if cfg.max_speed else f"speed factor {cfg.speed_factor:g}"
        print(f"vtol-sitl bridge: {name}, {where}, {pace}; Ctrl-C stops", file=sys.stderr, flush=True)
    elif cfg.transport == "tcp" and cfg.port == 0:      # the one thing needed to connect
        print(f"vtol-sitl bridge: {where}", file=sys.stderr, flush=True)
    res = run_scenario(sc, out, progress=False, built=built, warn=None if args.quiet else _warn)
    return _report(res, out, args.quiet)


def _cmd_fly(args: argparse.Namespace) -> int:
    from .fly import FlyOptions, fly, parse_param
    from .scenario import parse_override

    for name, v in (("--duration", args.duration), ("--speed-factor", args.speed_factor),
                    ("--ready-timeout", args.ready_timeout)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise ConfigError("vtol-sitl fly", name, f"a number > 0, got {v}")
    name = Path(args.vehicle).stem
    opts = FlyOptions(
        vehicle=args.vehicle, autopilot=args.autopilot, px4_build=args.px4_build, ardupilot=args.ardupilot,
        instance=args.instance,
        speed_factor=args.speed_factor, max_speed=args.max_speed,
        params=dict(parse_param(p) for p in args.param),
        out=Path(args.out) if args.out else Path("out") / f"fly-{name}", duration_s=args.duration,
        mission=Path(args.mission) if args.mission else None, script=Path(args.script) if args.script else None,
        transport=args.transport, seed=args.seed, ready_timeout_s=args.ready_timeout, quiet=args.quiet,
        verbose=args.verbose, mavlink=list(args.mavlink), mavlink_key=args.mavlink_key,
        sets=dict(parse_override(t, "vtol-sitl fly") for t in args.set))
    return fly(opts)


def _cmd_test(args: argparse.Namespace) -> int:
    from .ci.suite import flakes, load_suite, run_suite, write_reports

    suite = load_suite(args.suite)
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    if jobs < 1:
        raise ConfigError("vtol-sitl test", "-j", f"an integer >= 1, got {jobs}")
    if args.repeat is not None and args.repeat < 1:
        raise ConfigError("vtol-sitl test", "--repeat", f"an integer >= 1, got {args.repeat}")
    out = Path(args.out) if args.out else Path("out") / f"test-{Path(args.suite).stem}"
    show = not args.quiet and status.interactive()

    def progress(o, n, total, wall):
        if args.quiet:
            return
        eta = wall / n * (total - n)
        line = (f"[{n}/{total}] {o.case.name}" + (f" r{o.rep}" if o.case.repeat > 1 else "")
                + f": {o.status} ({o.wall_s:.0f} s)" + (f" - {o.message[:100]}" if o.status != "passed" else "")
                + (f"; ETA {eta:.0f} s" if n < total else ""))
        if show or o.status != "passed":
            print(line, file=sys.stderr, flush=True)
    try:
        results = run_suite(suite, out, jobs, args.repeat, args.case, progress)
    except KeyboardInterrupt:
        print("vtol-sitl: interrupted: the running cases were stopped (their logs and summaries written)",
              file=sys.stderr)
        return 130
    write_reports(suite, results, out, Path(args.junit) if args.junit else None)
    bad = [o for o in results if o.status not in ("passed", "skipped")]
    fl = flakes(results)
    print(f"{suite.name}: {len(results) - len(bad)} of {len(results)} passed"
          + (f" ({sum(o.status == 'skipped' for o in results)} skipped)" if any(o.status == 'skipped' for o in results) else "")
          + (f", flaky: {', '.join(fl)}" if fl else "") + f"; report {out / 'report.md'}, JUnit "
          + str(Path(args.junit) if args.junit else out / "junit.xml"))
    for o in bad:
        print(f"  FAILED {o.case.name}" + (f" r{o.rep}" if o.case.repeat > 1 else "") + f" ({o.status}): "
              + ("; ".join(o.failed) or o.message)[:300])
    return 1 if bad else 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from .ci.sweep import load_sweep, run_sweep, write_results

    sw = load_sweep(args.sweep)
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise ConfigError("vtol-sitl sweep", "--workers", f"an integer >= 1, got {workers}")
    out = Path(args.out) if args.out else Path("out") / f"sweep-{sw.name}"
    show = not args.quiet and status.interactive()

    def progress(row, n, total, wall):
        if show or not row.get("ok"):
            eta = wall / max(n, 1) * (total - n)
            print(f"[{n}/{total}] sample {row['index']}: {'ok' if row.get('ok') else 'FAILED ' + row['message'][:80]}"
                  + (f"; ETA {eta:.0f} s" if n < total else ""), file=sys.stderr, flush=True)
    t0 = time.monotonic()
    try:
        rows = run_sweep(sw, out, workers, args.dask, args.resume, progress)
    except KeyboardInterrupt:
        print(f"vtol-sitl: interrupted: the samples done are in {out / 'samples'} (--resume goes on from them)",
              file=sys.stderr)
        return 130
    write_results(sw, rows, out)
    ok = sum(1 for r in rows if r.get("ok"))
    print(f"{sw.name}: {ok} of {len(rows)} samples passed in {time.monotonic() - t0:.0f} s; {out / 'results.csv'}, "
          f"{out / 'summary.md'}")
    return 0 if ok == len(rows) else 1


class _DeferInterrupt:
    """Ctrl-C while the big libraries load is held until they have: an interrupt in the middle of
    an import (numpy's C modules) surfaces as an ImportError with a 50-line traceback otherwise."""

    def __init__(self):
        import signal
        import threading
        self.hit = False
        self.previous = None
        # an ignored SIGINT (a background job of a script) stays ignored, here as afterwards
        if threading.current_thread() is threading.main_thread() and \
                signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
            self.previous = signal.signal(signal.SIGINT, self._note)

    def _note(self, signum, frame):
        self.hit = True

    def restore(self) -> None:
        import signal
        if self.previous is not None:
            signal.signal(signal.SIGINT, self.previous)


def _preload(cmd: str) -> None:
    if cmd in ("run", "bridge", "fly"):
        import numpy  # noqa: F401
        import scipy.optimize  # noqa: F401

        import vehicle_models.jit  # noqa: F401  (numba, and where its cache is)

        from . import runner, scenario  # noqa: F401


def main(argv: list[str] | None = None) -> int:
    shield = _DeferInterrupt()
    try:
        args = _parser().parse_args(argv)
        _preload(args.cmd)
    finally:
        shield.restore()
    if shield.hit:
        print("vtol-sitl: interrupted (before anything started: nothing written)", file=sys.stderr)
        return 130
    try:
        if args.cmd == "run":
            return _cmd_run(args)
        if args.cmd == "bridge":
            return _cmd_bridge(args)
        if args.cmd == "fly":
            return _cmd_fly(args)
        if args.cmd == "test":
            return _cmd_test(args)
        if args.cmd == "sweep":
            return _cmd_sweep(args)
        if args.cmd == "plot":
            from .plot import plot_run
            for path in plot_run(args.run_dir):
                print(path)
            return 0
    except BrokenPipeError:
        # stdout closed early (e.g. `| head`): the run itself finished and wrote its files
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except ConfigError as e:
        print(f"vtol-sitl: error: {e}", file=sys.stderr)
        return 2
    except TransportError as e:
        print(f"vtol-sitl: error: {e.strerror}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"vtol-sitl: error: {e.filename or ''}: {e.strerror}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        status.done()
        print("vtol-sitl: interrupted (before the run started: nothing written)", file=sys.stderr)
        return 130
    return 2


if __name__ == "__main__":
    sys.exit(main())
