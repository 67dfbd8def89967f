"""``vtol-sitl test SUITE.toml``: a suite of cases run in parallel, each with a wall-time limit, in
its own directory, reported as JUnit XML (what GitLab, Jenkins and GitHub reporters read), a
Markdown report and ``results.json``; exit 1 when any case fails.

A suite file::

    [suite]
    name = "missions"
    timeout_s = 900                 # default wall-time limit per case
    repeat = 1                      # default repeats per case

    [[case]]
    name = "tiltwing_transition_0_30"
    scenario = "tiltwing_transition_0_30.toml"     # relative to the suite file
    timeout_s = 300
    [case.set]                                      # overrides by dotted key, as run --set
    "environment.wind_ned_m_s" = [3, 0, 0]

    [[case]]
    name = "waypoints_builtin_tiltwing"
    mission = "vtol_waypoints_rtl.py"              # a MAVSDK script or a .plan
    vehicle = "tiltwing"
    autopilot = "builtin"                          # or "px4", "ardupilot" (skipped, with the reason, without one)
    speed_factor = 0                               # 0: as fast as it goes (the default)
    [case.set]                                     # a flight's: environment.*, faults, assert (fly --set)
    "environment.wind_ned_m_s" = [0, 4, 0]
    [[case.assert]]                                # checks added to the case's own (docs/ci.md)
    kind = "max_roll_deg"
    limit = 45
    [[case.faults]]                                # faults added to the case's own
    t_s = 60
    unit = "sensor_gps"
    type = "off"

Every case and repeat is a child process (``vtol-sitl run`` or ``vtol-sitl fly``) in its own
session: at its limit it is sent SIGINT (it writes its log and summary and stops its own children),
then SIGKILL after a grace period, and reported as a timeout.  Flaky cases (some repeats pass,
some fail) are counted.  JUnit: one ``testsuite`` per case (its figures as the suite's
``properties``), one ``testcase`` per repeat, whose ``failure`` message is the criteria missed.
"""
from __future__ import annotations

import fnmatch
import json
import math
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

from vehicle_models import ConfigError
from vehicle_models.errors import read_toml

from .checks import SUMMARY_FIGURES

CASE_KEYS = {"name", "scenario", "mission", "vehicle", "autopilot", "speed_factor", "timeout_s", "repeat", "set",
             "params", "assert", "faults"}
SUITE_KEYS = {"name", "timeout_s", "repeat"}
GRACE_S = 20.0


@dataclass
class Case:
    name: str
    kind: str                       # "scenario" or "mission"
    file: Path
    vehicle: str = "tailsitter"
    autopilot: str = "builtin"
    speed_factor: float = 0.0
    timeout_s: float = 900.0
    repeat: int = 1
    overrides: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)


@dataclass
class Suite:
    name: str
    path: Path
    cases: list[Case]


def read_top(path: Path, what: str, allowed: tuple[str, ...]) -> dict:
    """A CI file's TOML, its top-level keys checked."""
    raw = read_toml(path, what)
    for k in raw:
        if k not in allowed:
            raise ConfigError(path, k, f"a known key ({', '.join(allowed)})")
    return raw


def load_suite(path: str | Path) -> Suite:
    """Read and check a suite file: one message naming the case and key for anything wrong."""
    path = Path(path)
    raw = read_top(path, "suite", ("suite", "case"))
    head = raw.get("suite", {})
    if not isinstance(head, dict):
        raise ConfigError(path, "suite", "a table")
    for k in head:
        if k not in SUITE_KEYS:
            raise ConfigError(path, f"suite.{k}", f"a known key (one of {', '.join(sorted(SUITE_KEYS))})")
    t_default = _pos(head.get("timeout_s", 900.0), path, "suite.timeout_s")
    r_default = _count(head.get("repeat", 1), path, "suite.repeat")
    cases_raw = raw.get("case", [])
    if not isinstance(cases_raw, list) or not cases_raw or not all(isinstance(c, dict) for c in cases_raw):
        raise ConfigError(path, "case", "one or more [[case]] tables")
    cases, names = [], set()
    for i, c in enumerate(cases_raw):
        where = f"case[{i}]"
        for k in c:
            if k not in CASE_KEYS:
                raise ConfigError(path, f"{where}.{k}", f"a known key (one of {', '.join(sorted(CASE_KEYS))})")
        name = c.get("name")
        if not isinstance(name, str) or not name or any(ch in name for ch in "/\\ "):
            raise ConfigError(path, f"{where}.name", f"a name without spaces or slashes, got {name!r}")
        if name in names:
            raise ConfigError(path, f"{where}.name", f"a name not used by another case, got {name!r}")
        names.add(name)
        if ("scenario" in c) == ("mission" in c):
            raise ConfigError(path, f"{where}.scenario", "either scenario = FILE.toml or mission = FILE.py|.plan")
        kind = "scenario" if "scenario" in c else "mission"
        f = (path.parent / str(c[kind])).resolve()
        if not f.is_file():
            raise ConfigError(path, f"{where}.{kind}", f"an existing file, got {str(c[kind])!r} (no {f})")
        if kind == "mission" and f.suffix not in (".py", ".plan"):
            raise ConfigError(path, f"{where}.mission", f"a MAVSDK script (.py) or a plan (.plan), got {f.name}")
        autopilot = c.get("autopilot", "builtin")
        if autopilot not in ("builtin", "px4", "ardupilot"):
            raise ConfigError(path, f"{where}.autopilot", f"builtin, px4 or ardupilot, got {autopilot!r}")
        sets = c.get("set", {})
        if not isinstance(sets, dict):
            raise ConfigError(path, f"{where}.set", "a table of dotted key = value")
        if kind == "mission":
            from ..fly import FLY_SET_KEYS
            for k in sets:
                if k.split(".")[0] not in FLY_SET_KEYS:
                    raise ConfigError(path, f"{where}.set", f"for a mission, keys under {', '.join(FLY_SET_KEYS)} "
                                      f"(its autopilot takes params), got {k!r}")
        sets = dict(sets)
        for extra in ("assert", "faults"):      # [[case.assert]], [[case.faults]]: added to the case's own
            more = c.get(extra)
            if more is None:
                continue
            if not isinstance(more, list) or not all(isinstance(t, dict) for t in more):
                raise ConfigError(path, f"{where}.{extra}", f"an array of tables ([[case.{extra}]])")
            own = read_toml(f, "scenario").get(extra, []) if kind == "scenario" else []
            sets[extra] = list(sets.get(extra, own)) + more
        params = c.get("params", {})
        if not isinstance(params, dict) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                   for v in params.values()):
            raise ConfigError(path, f"{where}.params", "a table of NAME = number")
        speed = c.get("speed_factor", 0.0)
        if isinstance(speed, bool) or not isinstance(speed, (int, float)) or not math.isfinite(speed) or speed < 0:
            raise ConfigError(path, f"{where}.speed_factor", f"a number >= 0 (0: full speed), got {speed!r}")
        cases.append(Case(name, kind, f, str(c.get("vehicle", "tailsitter")), autopilot, float(speed),
                          _pos(c.get("timeout_s", t_default), path, f"{where}.timeout_s"),
                          _count(c.get("repeat", r_default), path, f"{where}.repeat"), dict(sets), dict(params)))
    return Suite(str(head.get("name", path.stem)), path, cases)


def _pos(v, path, key) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ConfigError(path, key, f"a number > 0, got {v!r}")
    return float(v)


def _count(v, path, key) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ConfigError(path, key, f"an integer >= 1, got {v!r}")
    return v


@dataclass
class Outcome:
    case: Case
    rep: int
    status: str                     # "passed", "failed", "timeout", "skipped", "error"
    wall_s: float
    message: str
    dir: Path
    figures: dict = field(default_factory=dict)
    failed: list = field(default_factory=list)
    output: str = ""


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(e) for e in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(e)}" for k, e in v.items()) + "}"
    raise TypeError(type(v))


def command(case: Case, out: Path, instance: int) -> list[str]:
    cli = [sys.executable, "-c", "import sys; from sitl.cli import main; sys.exit(main())"]
    if case.kind == "scenario":
        cmd = cli + ["run", str(case.file), "--out", str(out), "--quiet"]
        for k, v in case.overrides.items():
            cmd += ["--set", f"{k}={_toml_value(v)}"]
        return cmd
    cmd = cli + ["fly"]
    for k, v in case.overrides.items():
        cmd += ["--set", f"{k}={_toml_value(v)}"]
    flag = "--mission" if case.file.suffix == ".plan" else "--script"
    pace = ["--max-speed"] if case.speed_factor == 0 else ["--speed-factor", f"{case.speed_factor:g}"]
    cmd += ["--vehicle", case.vehicle, "--autopilot", case.autopilot, flag, str(case.file),
            "--instance", str(instance), "--out", str(out), "--quiet", *pace]
    for k, v in case.params.items():
        cmd += ["--param", f"{k}={v:g}"]
    if case.autopilot == "px4":
        from ..px4.launcher import find_build
        b = find_build()            # the build _skip_reason found ($PX4_BUILD_DIR or the shared one)
        if b is not None:
            cmd += ["--px4-build", str(b.root)]
    if case.autopilot == "ardupilot":
        from ..ardupilot.launcher import find_arduplane
        a = find_arduplane()
        if a is not None:
            cmd += ["--ardupilot", str(a)]
    return cmd


def _skip_reason(case: Case) -> str | None:
    if case.kind == "mission" and case.autopilot == "px4":
        from ..px4.launcher import find_build
        if find_build() is None:
            return "no PX4 SITL build ($PX4_BUILD_DIR or ../shared/px4/px4_sitl_default)"
    if case.kind == "mission" and case.autopilot == "ardupilot":
        from ..ardupilot.launcher import find_arduplane
        if find_arduplane() is None:
            return "no ArduPlane SITL binary ($ARDUPILOT_ARDUPLANE or ../shared/ardupilot/arduplane)"
    return None


def _figures(summary: dict) -> tuple[dict, list]:
    """The run's figures (name -> value) and the names of what it missed."""
    figs, failed = {}, []
    for c in summary.get("checks", []):
        figs[c["name"]] = c["value"]
        if not c["ok"]:
            failed.append(f"{c['name']}: {c['value']} (limit {c['limit']})")
    for c in (summary.get("mission") or {}).get("criteria", []):
        figs[c["name"]] = c.get("value")
        if not c.get("ok"):
            failed.append(f"{c['name']}: {c.get('value')} (limit {c.get('limit')})")
    for k in summary.get("criteria_failed", []) or []:
        failed.append(k)
    for k in SUMMARY_FIGURES:
        v = (summary.get("source") or {}).get(k, summary.get(k))
        if isinstance(v, (int, float)):
            figs[k] = v
    figs["simulated_s"] = summary.get("simulated_s")
    return figs, failed


def run_one(case: Case, rep: int, out_dir: Path, instance: int, stop: threading.Event) -> Outcome:
    d = out_dir / (case.name if case.repeat == 1 else f"{case.name}_r{rep}")
    reason = _skip_reason(case)
    if reason:
        return Outcome(case, rep, "skipped", 0.0, reason, d)
    d.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with open(d / "output.txt", "w") as log:
        p = subprocess.Popen(command(case, d, instance), stdout=log, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True)
        timed_out = False
        while p.poll() is None:
            if time.monotonic() - t0 > case.timeout_s or stop.is_set():
                timed_out = not stop.is_set()
                _stop(p)
                break
            time.sleep(0.2)
    wall = time.monotonic() - t0
    out_text = (d / "output.txt").read_text(errors="replace")
    summary = {}
    try:
        summary = json.loads((d / "summary.json").read_text())
    except (OSError, ValueError):
        pass
    figs, failed = _figures(summary)
    if timed_out:
        return Outcome(case, rep, "timeout", wall, f"wall-time limit of {case.timeout_s:g} s reached (stopped)",
                       d, figs, failed, out_text)
    if stop.is_set():
        return Outcome(case, rep, "error", wall, "interrupted", d, figs, failed, out_text)
    if p.returncode == 0:
        return Outcome(case, rep, "passed", wall, summary.get("message", "ok"), d, figs, failed, out_text)
    msg = summary.get("message") or (out_text.strip().splitlines() or ["no output"])[-1]
    status = "error" if p.returncode == 2 else "failed"
    return Outcome(case, rep, status, wall, msg, d, figs, failed, out_text)


def _stop(p: subprocess.Popen) -> None:
    """SIGINT to the case's process group (it writes its log and summary), SIGKILL after GRACE_S."""
    from ..fly import _kill_group
    _kill_group(p, GRACE_S, first=signal.SIGINT)


def run_suite(suite: Suite, out_dir: Path, jobs: int, repeat: int | None = None, pattern: str | None = None,
              progress=None) -> list[Outcome]:
    """Run the suite's cases (those matching ``pattern``), ``jobs`` at a time."""
    cases = [c for c in suite.cases if pattern is None or fnmatch.fnmatch(c.name, pattern)]
    if not cases:
        raise ConfigError("vtol-sitl test", "--case", f"a pattern matching a case of {suite.path} "
                          f"({', '.join(c.name for c in suite.cases)}), got {pattern!r}")
    work = [(c, r) for c in cases for r in range(1, (repeat or c.repeat) + 1)]
    for c in cases:
        if repeat:
            c.repeat = repeat
    out_dir.mkdir(parents=True, exist_ok=True)
    free = list(range(1, 10))           # MAVSDK ports 14541.. for the flights
    lock = threading.Lock()
    stop = threading.Event()
    done: list[Outcome] = []
    t0 = time.monotonic()

    def one(job):
        with lock:
            inst = free.pop(0) if free else 9
        try:
            o = run_one(job[0], job[1], out_dir, inst, stop)
        finally:
            with lock:
                free.append(inst)
                free.sort()
        with lock:
            done.append(o)
            if progress is not None:
                progress(o, len(done), len(work), time.monotonic() - t0)
        return o

    with ThreadPoolExecutor(max(1, jobs)) as ex:
        futs = [ex.submit(one, j) for j in work]
        try:
            results = [f.result() for f in futs]
        except KeyboardInterrupt:
            stop.set()
            for f in futs:
                f.cancel()
            raise
    return results


# --- reports -----------------------------------------------------------------------------------------
def junit_xml(suite: Suite, results: list[Outcome]) -> str:
    """JUnit XML: ``testsuites`` > one ``testsuite`` per case (figures as ``properties``) > one
    ``testcase`` per repeat (``failure`` for a failed or timed-out run, ``error`` for bad input,
    ``skipped``), with the run's output as ``system-out``."""
    by_case: dict[str, list[Outcome]] = {}
    for o in results:
        by_case.setdefault(o.case.name, []).append(o)
    total = len(results)
    fails = sum(o.status in ("failed", "timeout") for o in results)
    errs = sum(o.status == "error" for o in results)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<testsuites name={quoteattr(suite.name)} tests="{total}" failures="{fails}" errors="{errs}" '
             f'time="{sum(o.wall_s for o in results):.3f}">']
    for name, outs in by_case.items():
        f = sum(o.status in ("failed", "timeout") for o in outs)
        e = sum(o.status == "error" for o in outs)
        s = sum(o.status == "skipped" for o in outs)
        lines.append(f'  <testsuite name={quoteattr(suite.name + "." + name)} tests="{len(outs)}" failures="{f}" '
                     f'errors="{e}" skipped="{s}" time="{sum(o.wall_s for o in outs):.3f}">')
        props = {}
        for o in outs:
            for k, v in o.figures.items():
                props[k if len(outs) == 1 else f"{k} [r{o.rep}]"] = v
        if props:
            lines.append("    <properties>")
            for k, v in props.items():
                lines.append(f"      <property name={quoteattr(str(k))} value={quoteattr(json.dumps(v))}/>")
            lines.append("    </properties>")
        for o in outs:
            tc = f'    <testcase classname={quoteattr(suite.name)} name={quoteattr(name + (f"[r{o.rep}]" if len(outs) > 1 else ""))} time="{o.wall_s:.3f}"'
            body = []
            if o.status in ("failed", "timeout"):
                msg = "; ".join(o.failed) if o.failed else o.message
                body.append(f"      <failure type={quoteattr(o.status)} message={quoteattr(msg)}>{escape(o.message)}</failure>")
            elif o.status == "error":
                body.append(f"      <error type=\"error\" message={quoteattr(o.message)}/>")
            elif o.status == "skipped":
                body.append(f"      <skipped message={quoteattr(o.message)}/>")
            if o.output:
                body.append(f"      <system-out>{escape(o.output[-20000:])}</system-out>")
            lines.append(tc + (">" if body else "/>"))
            if body:
                lines += body
                lines.append("    </testcase>")
        lines.append("  </testsuite>")
    lines.append("</testsuites>")
    return "\n".join(lines) + "\n"


def report_md(suite: Suite, results: list[Outcome]) -> str:
    rows = [f"# {suite.name}: {sum(o.status == 'passed' for o in results)} of {len(results)} passed", "",
            "| case | runs | passed | failed | timeout | skipped | flaky | wall s | what failed |",
            "|---|---|---|---|---|---|---|---|---|"]
    by_case: dict[str, list[Outcome]] = {}
    for o in results:
        by_case.setdefault(o.case.name, []).append(o)
    for name, outs in by_case.items():
        n = {k: sum(o.status == k for o in outs) for k in ("passed", "failed", "timeout", "skipped", "error")}
        flaky = "yes" if n["passed"] and (n["failed"] or n["timeout"]) else ""
        why = "; ".join(sorted({(o.failed[0] if o.failed else o.message)[:100] for o in outs
                                if o.status not in ("passed", "skipped")}))
        skipped = "; ".join(sorted({o.message for o in outs if o.status == "skipped"}))
        rows.append(f"| {name} | {len(outs)} | {n['passed']} | {n['failed'] + n['error']} | {n['timeout']} | "
                    f"{n['skipped']} | {flaky} | {max(o.wall_s for o in outs):.0f} | {why or skipped or '-'} |")
    return "\n".join(rows) + "\n"


def flakes(results: list[Outcome]) -> list[str]:
    by: dict[str, set] = {}
    for o in results:
        by.setdefault(o.case.name, set()).add(o.status == "passed")
    return [k for k, v in by.items() if v == {True, False}]


def write_reports(suite: Suite, results: list[Outcome], out_dir: Path, junit: Path | None) -> None:
    (out_dir / "report.md").write_text(report_md(suite, results))
    (junit or out_dir / "junit.xml").parent.mkdir(parents=True, exist_ok=True)
    (junit or out_dir / "junit.xml").write_text(junit_xml(suite, results))
    (out_dir / "results.json").write_text(json.dumps(
        [{"case": o.case.name, "repeat": o.rep, "status": o.status, "wall_s": round(o.wall_s, 3), "message": o.message,
          "failed": o.failed, "figures": o.figures, "dir": str(o.dir)} for o in results], indent=1, default=str))
