"""The project's VTOL missions flown by an autopilot, repeated: pass counts and figures per vehicle and case.

Every run is ``vtol-sitl fly --vehicle V --autopilot A (--script S | --mission P)`` in its own
output folder and instance, ``--parallel`` of them at a time; the figures are read from each
run's ``summary.json`` (the mission's verdict).  Prints a Markdown table (and writes it with
``--md FILE``):

    python bench/missions_campaign.py --runs 10 --max-speed --parallel 2 --out /tmp/px4-campaign
    python bench/missions_campaign.py --runs 10 --speed-factor 1 --parallel 8 --out /tmp/px4-campaign-1x
    python bench/missions_campaign.py --autopilot builtin --runs 10 --max-speed --parallel 2 --out /tmp/builtin
    python bench/missions_campaign.py --wind 5 --directions 8 --turbulence light --runs 8 --max-speed --out /tmp/wx

Weather: ``--wind M_S`` blows from ``--directions N`` directions spread over the runs (run k from
``360 (k - 1) / N`` deg, north = 0, east = 90: the air moves the other way), with ``--turbulence``
(light, moderate, severe: Dryden, MIL-F-8785C); each flight gets ``--seed k`` for its turbulence.
Besides the mission's own criteria, each flight's ``log.csv`` (truth) gives the wing-borne figures:
over the samples at or above 0.9 of the vehicle's PX4 FW_AIRSPD_MIN, the largest bank and pitch and
the least stall margin (``stall_margin_*_deg``, wing and fore surface) -- those samples that are wing-borne
flight: pitched less than 45 deg (a tailsitter hovers at 90) and, on a tilt-wing, the wing within
2 deg of its fixed-wing tilt (in the transitions the tilted wing is stalled by design).

``--autopilot px4`` (the default) needs a PX4 SITL build (``$PX4_BUILD_DIR`` or
``../shared/px4/px4_sitl_default``), ``ardupilot`` an ArduPlane SITL binary (``$ARDUPILOT_ARDUPLANE``
or ``../shared/ardupilot/arduplane``; the ``rtl`` and ``plan`` cases: the other scripts have no ArduPilot branch);
``builtin`` needs nothing.

Ctrl-C or SIGTERM stops the flights in progress the fly command's own way (each stops its autopilot
and writes its log), starts no more, and exits with 130 (0: every flight passed, 1: not).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import signal
import statistics
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = {
    "rtl": ("--script", ROOT / "missions" / "vtol_takeoff_transition_rtl.py"),
    "plan": ("--mission", ROOT / "missions" / "vtol_mission.plan"),
    "plan_south": ("--mission", ROOT / "missions" / "vtol_mission_straight_south.plan"),
    "figure8": ("--script", ROOT / "missions" / "vtol_figure_eight.py"),
    "airspeed": ("--script", ROOT / "missions" / "vtol_airspeed_failure.py"),
    "waypoints": ("--script", ROOT / "missions" / "vtol_waypoints_rtl.py"),
}
FIRST_INSTANCE = 1          # instances 1..9: PX4 gives each its own MAVSDK port (14540+N)
STOP_GRACE_S = 60.0         # s: a flight asked to stop (SIGTERM: it stops its autopilot, writes its log)
_live: set[subprocess.Popen] = set()
_live_lock = threading.Lock()
_stopping = threading.Event()


def weather_args(run: int, wind_m_s: float, directions: int, turbulence: str | None) -> list[str]:
    """``fly --set`` arguments of run ``run``'s weather: the wind from ``360 (run - 1) / directions``
    deg (NED: the air moves towards the opposite heading), the turbulence, the run's seed."""
    out: list[str] = []
    if wind_m_s:
        from_rad = math.radians(360.0 * ((run - 1) % directions) / directions)
        n, e = -wind_m_s * math.cos(from_rad), -wind_m_s * math.sin(from_rad)
        out += ["--set", f"environment.wind_ned_m_s=[{n:.4f},{e:.4f},0.0]"]
    if turbulence:
        out += ["--set", f'environment.turbulence.intensity="{turbulence}"']
    if wind_m_s or turbulence:
        out += ["--seed", str(run)]
    return out


def wing_borne_figures(log: Path, vehicle: str) -> dict[str, float]:
    """Largest |bank| and |pitch| and least stall margins (deg) over the log's wing-borne samples (the
    module docstring), from 0.9 of the vehicle's PX4 FW_AIRSPD_MIN (its airframe file)."""
    from sitl.px4.airframe import read_airframe
    from sitl.px4.launcher import airframe_file
    from vehicle_models import load_vehicle
    v = load_vehicle(vehicle)
    v_min = read_airframe(airframe_file(int(v.control_map.airframe.split("_")[0])))["FW_AIRSPD_MIN"]
    cols = ("airspeed_m_s", "roll_deg", "pitch_deg", "stall_margin_wing_deg", "stall_margin_fore_deg")
    acc = {"max bank": 0.0, "max pitch": 0.0, "min stall margin, wing": math.inf, "min stall margin, fore": math.inf}
    try:
        with open(log, newline="") as f:
            data = list(csv.reader(f))
        header, rows = data[0], data[1:]
        idx = [header.index(c) for c in cols]
        tilt = None
        if "act_wing_tilt" in header:     # its fixed-wing end: the least tilt flown at speed
            k, ka = header.index("act_wing_tilt"), header.index("airspeed_m_s")
            tilt = [float(row[k]) for row in rows]
            fast = [t for t, row in zip(tilt, rows) if float(row[ka]) >= 0.9 * v_min]
            tilt_fw = (min(fast) if fast else -math.inf) + math.radians(2.0)
        for j, row in enumerate(rows):
            a, roll, pitch, mw, mf = (float(row[i]) for i in idx)
            if a >= 0.9 * v_min and abs(pitch) < 45.0 and (tilt is None or tilt[j] <= tilt_fw):
                acc["max bank"] = max(acc["max bank"], abs(roll))
                acc["max pitch"] = max(acc["max pitch"], abs(pitch))
                acc["min stall margin, wing"] = min(acc["min stall margin, wing"], mw)
                acc["min stall margin, fore"] = min(acc["min stall margin, fore"], mf)
    except (OSError, ValueError, IndexError):
        return {}
    return {k: x for k, x in acc.items() if math.isfinite(x)}


def _fly(vehicle: str, case: str, run: int, instance: int, pace: list[str], autopilot: str, build: Path | None,
         out: Path, weather: list[str] = ()) -> dict:
    kind, path = CASES[case]
    d = out / f"{vehicle}_{case}_{run:02d}"
    cmd = [sys.executable, "-c", "import sys; from sitl.cli import main; sys.exit(main())", "fly",
           "--vehicle", vehicle, "--autopilot", autopilot, kind, str(path), "--instance", str(instance),
           "--out", str(d), "--quiet", *weather,
           *([("--ardupilot" if autopilot == "ardupilot" else "--px4-build"), str(build)] if build else []), *pace]
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    with _live_lock:
        _live.add(p)
        if _stopping.is_set():
            p.terminate()
    try:
        stdout, _ = p.communicate(timeout=3600)
    except subprocess.TimeoutExpired:
        p.kill()
        stdout, _ = p.communicate()
    finally:
        with _live_lock:
            _live.discard(p)
    wall = time.monotonic() - t0
    try:
        s = json.loads((d / "summary.json").read_text())
    except (OSError, ValueError):
        s = {"ok": False, "message": stdout[-300:]}
    return {"vehicle": vehicle, "case": case, "run": run, "exit": p.returncode, "wall_s": wall, "summary": s,
            "wing_borne": wing_borne_figures(d / "log.csv", vehicle)}


def _criteria(r: dict) -> dict[str, tuple[bool, float | None]]:
    """The mission's criteria and its figures (a figure counts as met: it is not judged)."""
    m = r["summary"].get("mission") or {}
    out = {c["name"]: (bool(c["ok"]), c.get("value")) for c in m.get("criteria", [])}
    for name, f in (m.get("figures") or {}).items():
        out.setdefault(name, (True, f.get("value") if isinstance(f, dict) else f))
    return out


def _pick(crit: dict, prefix: str) -> list[float]:
    return [v for k, (_, v) in crit.items() if k.startswith(prefix) and isinstance(v, (int, float))]


def _span(xs: list[float], fmt: str = "{:.2f}") -> str:
    if not xs:
        return "-"
    lo, hi = min(xs), max(xs)
    return fmt.format(lo) if lo == hi else f"{fmt.format(lo)}-{fmt.format(hi)}"


def table(results: list[dict], pace: str, autopilot: str = "px4", weather: str = "") -> str:
    rows = ["| vehicle | case | passed | time to fixed-wing, s | altitude lost, front, m | altitude lost, back, m "
            "| landing error, m | disarmed after RTL / end, s | cross-track on legs, m | wall time, s "
            "| max bank, deg | max pitch, deg | min stall margin wing / fore, deg "
            "| lockstep x real time | failures |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    keys = sorted({(r["vehicle"], r["case"]) for r in results}, key=lambda k: (k[0], list(CASES).index(k[1])))
    for vehicle, case in keys:
        rs = [r for r in results if (r["vehicle"], r["case"]) == (vehicle, case)]
        passed = sum(1 for r in rs if r["exit"] == 0)
        fw, front, back, land, disarm, rtf, why, xt = [], [], [], [], [], [], [], []
        wb = [r.get("wing_borne") or {} for r in rs]
        bank, pitch = [w["max bank"] for w in wb if "max bank" in w], [w["max pitch"] for w in wb if "max pitch" in w]
        m_w = [w["min stall margin, wing"] for w in wb if "min stall margin, wing" in w]
        m_f = [w["min stall margin, fore"] for w in wb if "min stall margin, fore" in w]
        for r in rs:
            c = _criteria(r)
            fw += _pick(c, "fixed-wing within")
            front += _pick(c, "altitude lost in the front")
            back += _pick(c, "altitude lost in the back")
            land += _pick(c, "landed within")
            disarm += _pick(c, "disarmed within")
            xt += _pick(c, "cross-track error")
            if r["summary"].get("real_time_factor"):
                rtf.append(r["summary"]["real_time_factor"])
            if r["exit"] != 0:
                bad = [k for k, (ok, _) in c.items() if not ok]
                why.append(f"run {r['run']}: " + (", ".join(bad) if bad else r["summary"].get("message", "?")[:80]))
        rtf_text = f"{statistics.mean(rtf):.1f}" if rtf else "-"
        rows.append(f"| {vehicle} | {case} | {passed}/{len(rs)} | {_span(fw)} | {_span(front)} | {_span(back)} | "
                    f"{_span(land)} | {_span(disarm, '{:.0f}')} | {_span(xt, '{:.1f}')} | "
                    f"{_span([r['wall_s'] for r in rs], '{:.0f}')} | {_span(bank, '{:.0f}')} | {_span(pitch, '{:.0f}')} | "
                    f"{_span(m_w, '{:.1f}')} / {_span(m_f, '{:.1f}')} | {rtf_text} | {'; '.join(why) or '-'} |")
    who = {"px4": "PX4", "ardupilot": "ArduPilot"}.get(autopilot, "Built-in autopilot")
    return f"{who} VTOL cases, {pace}{weather}, {len(results)} flights\n\n" + "\n".join(rows)


def _stop_flights() -> None:
    """Ask every flight still running to stop (SIGTERM: the fly command's own clean stop), SIGKILL
    after STOP_GRACE_S."""
    _stopping.set()
    with _live_lock:
        live = list(_live)
    for p in live:
        if p.poll() is None:
            p.terminate()
    deadline = time.monotonic() + STOP_GRACE_S
    for p in live:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--speed-factor", type=float, default=None)
    g.add_argument("--max-speed", action="store_true")
    ap.add_argument("--vehicles", default="tailsitter,tiltwing")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--autopilot", default="px4", choices=("px4", "builtin", "ardupilot"))
    ap.add_argument("--parallel", type=int, default=1)
    ap.add_argument("--first-run", type=int, default=1,
                    help="number the runs from this one (their wind direction and seed): more runs of a campaign")
    ap.add_argument("--first-instance", type=int, default=FIRST_INSTANCE,
                    help="PX4 instances from this one (two campaigns side by side: 1 and 7)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--md", type=Path, default=None, help="also write the table here")
    ap.add_argument("--wind", type=float, default=0.0, metavar="M_S", help="steady wind speed (module docstring)")
    ap.add_argument("--directions", type=int, default=8, help="wind directions spread over the runs")
    ap.add_argument("--turbulence", choices=("light", "moderate", "severe"), default=None)
    args = ap.parse_args(argv)
    if args.directions < 1:
        ap.error("--directions: at least 1")
    if args.first_run < 1:
        ap.error("--first-run: at least 1")
    if not (1 <= args.parallel and 1 <= args.first_instance and args.first_instance + args.parallel - 1 <= 9):
        ap.error("--first-instance and --parallel: instances within 1..9")
    build = None
    if args.autopilot == "px4":
        from sitl.px4.launcher import find_build
        build = find_build()
        if build is None:
            ap.error("no PX4 SITL build: set PX4_BUILD_DIR (or put one at ../shared/px4/px4_sitl_default)")
        build = build.root
    if args.autopilot == "ardupilot":
        from sitl.ardupilot.launcher import find_arduplane
        build = find_arduplane()
        if build is None:
            ap.error("no ArduPlane SITL binary: set ARDUPILOT_ARDUPLANE (or put one at ../shared/ardupilot/arduplane)")
    pace = ["--max-speed"] if args.max_speed or args.speed_factor is None else ["--speed-factor", f"{args.speed_factor:g}"]
    pace_text = "max speed" if pace == ["--max-speed"] else f"speed factor {args.speed_factor:g}"
    jobs = [(v, c, k) for k in range(args.first_run, args.first_run + args.runs) for v in args.vehicles.split(",") for c in args.cases.split(",")]
    args.out.mkdir(parents=True, exist_ok=True)
    free = list(range(args.first_instance, args.first_instance + args.parallel))
    results: list[dict] = []

    def work(job):
        inst = free.pop()
        try:
            r = _fly(*job, inst, pace, args.autopilot, build, args.out,
                     weather_args(job[2], args.wind, args.directions, args.turbulence))
        finally:
            free.append(inst)
        mark = "ok " if r["exit"] == 0 else f"FAIL ({r['exit']})"
        print(f"{r['vehicle']:10s} {r['case']:8s} run {r['run']:2d}: {mark} {r['wall_s']:.0f} s", flush=True)
        return r
    signal.signal(signal.SIGTERM, _interrupt)
    ex = ThreadPoolExecutor(args.parallel)
    try:
        results = list(ex.map(work, jobs))
    except KeyboardInterrupt:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)         # the flights are being stopped: no second interrupt
        ex.shutdown(wait=False, cancel_futures=True)
        _stop_flights()
        ex.shutdown()
        print(f"missions_campaign: interrupted; the flights in progress were stopped (their logs: {args.out})",
              file=sys.stderr)
        return 130
    ex.shutdown()
    (args.out / "results.json").write_text(json.dumps(
        [{k: r[k] for k in ("vehicle", "case", "run", "exit", "wall_s", "wing_borne")} | {"criteria": _criteria(r)}
         for r in results],
        indent=1))
    weather = ""
    if args.wind or args.turbulence:
        weather = (f", wind {args.wind:g} m/s from {args.directions} directions" if args.wind else "") + \
            (f", {args.turbulence} turbulence" if args.turbulence else "")
    if args.first_run != 1:
        weather += f", runs {args.first_run}-{args.first_run + args.runs - 1}"
    text = table(results, pace_text, args.autopilot, weather)
    print()
    print(text)
    if args.md:
        args.md.write_text(text + "\n")
    return 0 if all(r["exit"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
