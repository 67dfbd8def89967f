"""MAVProxy, unmodified, flies a VTOL mission against the built-in autopilot: upload, arm, Mission,
a pause (Hold) and a resume, to the landing.

    python bench/mavproxy_mission.py [--vehicle tailsitter] [--mavproxy PATH]

MAVProxy (``pip install MAVProxy``; not a dependency of vtol-sitl) listens on 14550 as a ground
station does; the built-in endpoint's GCS link sends there (docs/autopilot.md).  MAVProxy reads its
commands from a terminal, so it runs on a pseudo-terminal, given them at fixed wall times (the
flight runs at real time).  Modes are changed as QGroundControl changes them, by SET_MODE (#11),
sent with MAVProxy's ``message`` module (not among its default modules: ``module load message``):
``message SET_MODE 1 1 <custom_mode>``, base mode 1 (CUSTOM_MODE_ENABLED) and PX4's custom mode
``main << 16 | sub << 24`` (``px4_custom_mode.h``: main 4 AUTO, sub 4 Mission / 3 Loiter).
``--by command`` sends PX4's DO_SET_MODE instead (``long DO_SET_MODE 1 4 <sub>``).  MAVProxy's
``mode NAME`` has no PX4 table for VTOL types and ``mode N`` sends N as the base mode, which the
endpoint denies with the reason, as PX4 does.  It prints MAVProxy's lines of interest and the
landing point's distance from the landing item (home) from the flight's log.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import pty
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HOME = (47.397742, 8.545594)
# take-off, two legs 200 m out, a VTOL landing at home (QGC WPL 110, frame 3: relative altitude)
MISSION = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t{lat:.6f}\t{lon:.6f}\t0\t1
1\t0\t3\t84\t0\t0\t0\t0\t{lat:.6f}\t{lon:.6f}\t20\t1
2\t0\t3\t16\t0\t0\t0\t0\t{lat2:.6f}\t{lon:.6f}\t20\t1
3\t0\t3\t16\t0\t0\t0\t0\t{lat2:.6f}\t{lon2:.6f}\t20\t1
4\t0\t3\t85\t0\t0\t0\t0\t{lat:.6f}\t{lon:.6f}\t0\t1
"""
PX4_MAIN_AUTO, PX4_SUB_LOITER, PX4_SUB_MISSION = 4, 3, 4      # px4_custom_mode.h


def px4_custom_mode(main: int, sub: int) -> int:
    """SET_MODE's custom_mode for PX4: main mode in byte 2, sub mode in byte 3."""
    return main << 16 | sub << 24


def script(by: str) -> list[tuple[float, str]]:
    """(wall seconds after MAVProxy starts, command): upload, arm, Mission, a pause (Loiter), the
    resume; the mode changes by SET_MODE (``by="message"``) or by DO_SET_MODE (``by="command"``)."""
    def mode(sub: int) -> str:
        if by == "message":
            return f"message SET_MODE 1 1 {px4_custom_mode(PX4_MAIN_AUTO, sub)}"
        return f"long DO_SET_MODE 1 {PX4_MAIN_AUTO} {sub}"
    return [(8, "module load message"), (10, "wp load {mission}"), (16, "arm throttle"),
            (17, mode(PX4_SUB_MISSION)), (57, mode(PX4_SUB_LOITER)), (72, mode(PX4_SUB_MISSION))]


KEEP = ("MISSION_ACK", "COMMAND_ACK", "AP:", "ARMED", "waypoint", "Mode ", "Unknown command", "Loaded module")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicle", default="tailsitter", choices=("tailsitter", "tiltwing"))
    ap.add_argument("--mavproxy", default=shutil.which("mavproxy.py"), help="mavproxy.py (default: on PATH)")
    ap.add_argument("--by", default="message", choices=("message", "command"),
                    help="mode changes by SET_MODE (as QGroundControl) or by PX4's DO_SET_MODE")
    ap.add_argument("--duration", type=float, default=230.0, help="simulated (= wall) seconds to fly")
    args = ap.parse_args(argv)
    if not args.mavproxy:
        print("no mavproxy.py: pip install MAVProxy (in a venv of its own), or --mavproxy PATH", file=sys.stderr)
        return 2
    work = Path(tempfile.mkdtemp(prefix="vtolsitl-mavproxy-"))
    dlat = 200.0 / 111_320.0
    dlon = 200.0 / (111_320.0 * math.cos(math.radians(HOME[0])))
    mission = work / "mission.txt"
    mission.write_text(MISSION.format(lat=HOME[0], lon=HOME[1], lat2=HOME[0] + dlat, lon2=HOME[1] + dlon))
    out = work / "flight"
    fly = subprocess.Popen([sys.executable, "-m", "sitl.cli", "fly", "--vehicle", args.vehicle, "--autopilot",
                            "builtin", "--duration", str(args.duration), "--out", str(out), "--quiet"],
                           start_new_session=True)
    master, slave = pty.openpty()
    mp = None
    try:
        time.sleep(5.0)
        mp = subprocess.Popen([args.mavproxy, "--master=udpin:127.0.0.1:14550", "--nowait"], stdin=slave,
                              stdout=slave, stderr=slave, cwd=work, start_new_session=True)
        t0, todo, buf = time.monotonic(), script(args.by), b""
        while fly.poll() is None and time.monotonic() - t0 < args.duration + 60.0:
            if todo and time.monotonic() - t0 >= todo[0][0]:
                os.write(master, (todo.pop(0)[1].format(mission=mission) + "\n").encode())
            if select.select([master], [], [], 0.2)[0]:
                buf += os.read(master, 65536)
                *lines, buf = buf.split(b"\n")
                for line in lines:
                    text = line.decode(errors="replace").strip()
                    if any(k in text for k in KEEP):
                        print(f"  {time.monotonic() - t0:6.1f} s  {text}")
    finally:
        for p in (mp, fly):
            if p is not None and p.poll() is None:
                os.killpg(p.pid, signal.SIGINT)
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
        os.close(master)
        os.close(slave)
    with open(out / "log.csv") as f:
        rows = list(csv.DictReader(f))
    last = rows[-1]
    d = math.hypot(float(last["north_m"]), float(last["east_m"]))
    print(f"flight ended at t = {float(last['t_s']):.1f} s, {-float(last['down_m']):.2f} m up, "
          f"{d:.2f} m from the landing item (home); logs in {work}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
