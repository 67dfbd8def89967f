"""Fly a QGroundControl ``.plan`` with MAVSDK and judge it: ``python -m sitl.missions.fly_plan URL PLAN``.

As PX4's own ``test_vtol_mission`` does: the plan's items are imported with MAVSDK's MissionRaw
(``import_qgroundcontrol_mission``), moved so that its first item sits where the vehicle is (PX4's
``load_qgc_mission_raw_and_move_here``: the same shape at any home), uploaded, armed and started.

Criteria (autopilot time):

* PX4 in mission mode after the start (asked up to three times, :func:`start_mission`);
* the mission finished (``is_mission_finished``) within ``--timeout`` (default 600 s), failed at once
  if the vehicle disarms before it did;
* a plan that ends with a landing: disarmed within 120 s of the mission's end, landed within 5 m of
  the landing item (moved with the plan), touched down at 3 m/s at most (:func:`sitl.missions.kit.check_touchdown`);
* a transition each way, and at most 5 m lost in each (:func:`sitl.missions.kit.transition_losses`).
"""
from __future__ import annotations

import argparse
import math
import sys
from typing import Callable

from .kit import (DISARMED_GRACE_S, MODE_TRIES, FlightError, Monitor, Vehicle, Verdict, check_touchdown,  # noqa: F401
                  check_transitions, horizontal_distance_m, run, start_mission)
from .plan import FRAME_GLOBAL_RELATIVE_ALT, load_plan

LAND_RADIUS_M = 5.0
DISARMED_WITHIN_S = 120.0


def _finished_while_armed(v: Vehicle) -> Callable[[], bool]:
    """``cond`` for ``v.wait``: the mission finished; a FlightError as soon as the vehicle has been
    disarmed for DISARMED_GRACE_S without finishing (instead of waiting out the whole timeout)."""
    since: list[float] = []

    def cond() -> bool:
        if v.mission_raw.is_mission_finished():
            return True
        if v.autopilot == "ardupilot" and not v.telemetry.armed():
            # ArduPilot ends a mission whose last item lands by disarming on it, its MISSION_CURRENT
            # still on that item (MAVSDK's is_mission_finished stays False): finished if that item was last
            p = v.mission_raw.mission_progress()
            if p.total > 0 and p.current >= p.total - 1:
                return True
        if v.telemetry.armed():
            since.clear()
        elif not since:
            since.append(v.time_s())
        elif v.time_s() - since[0] > DISARMED_GRACE_S:
            raise FlightError(f"mission finished: disarmed at t = {since[0]:.1f} s before the mission's end")
        return False
    return cond


def ardupilot_items(items, pos):
    """ArduPilot keeps a mission's item 0 for home (it overwrites it on upload; MAVSDK's MissionRaw
    passes items through as they are), so a PX4 plan goes up behind a home item: a waypoint here (the
    one item MAVSDK wants marked current)."""
    from mavsdk.plugins.mission_raw import MissionItem
    home = MissionItem(0, 0, 16, 1, 1, 0.0, 0.0, 0.0, 0.0, round(pos.latitude_deg * 1e7), round(pos.longitude_deg * 1e7),
                       float(pos.absolute_altitude_m), 0)
    out = [home]
    for i, it in enumerate(items, 1):
        out.append(MissionItem(i, it.frame, it.command, 0, it.autocontinue, it.param1, it.param2, it.param3,
                               it.param4, it.x, it.y, it.z, it.mission_type))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sitl.missions.fly_plan", description=__doc__.splitlines()[0])
    ap.add_argument("url", nargs="?", default=None, help="MAVLink URL (default udpin://0.0.0.0:14540)")
    ap.add_argument("plan", help="QGroundControl .plan file")
    ap.add_argument("--timeout", type=float, default=600.0, help="autopilot seconds for the whole mission")
    args = ap.parse_args(argv)
    plan = load_plan(args.plan)
    land = plan.last_land()

    def fly(v, verdict):
        mon = Monitor(v).start()
        v.wait_ready()
        items = v.mission_raw.import_qgroundcontrol_mission(str(args.plan)).mission_items
        # health can be ok before MAVSDK has its first GLOBAL_POSITION_INT (NaN until then; seen with ArduPilot)
        v.wait(lambda: math.isfinite(v.telemetry.position().latitude_deg), 30.0, "a position")
        pos = v.telemetry.position()
        # move the plan here (PX4's test does the same); x/y are degE7 for global frames
        first = next((it for it in items if it.frame == FRAME_GLOBAL_RELATIVE_ALT and (it.x or it.y)), None)
        dx = first.x - round(pos.latitude_deg * 1e7) if first else 0
        dy = first.y - round(pos.longitude_deg * 1e7) if first else 0
        for it in items:
            if it.x or it.y:
                it.x -= dx
                it.y -= dy
        if v.autopilot == "ardupilot":
            items = ardupilot_items(items, pos)
        v.mission_raw.upload_mission(items)
        verdict.event(v.time_s(), f"uploaded {len(items)} items")
        v.action.arm()
        t0 = v.time_s()
        verdict.event(t0, "mission started")
        start_mission(v, verdict)
        dt = v.wait(_finished_while_armed(v), args.timeout, "mission finished", since=t0)
        verdict.check("mission finished", True, dt, args.timeout, "s")
        if land is not None:
            t_end = v.time_s()
            dt = v.wait(lambda: not v.telemetry.armed(), DISARMED_WITHIN_S + 100.0, "disarmed", since=t_end)
            verdict.check("disarmed within 120 s of the mission's end", dt <= DISARMED_WITHIN_S, dt,
                          DISARMED_WITHIN_S, "s")
            v.sleep(1.0)
            here = v.telemetry.position()
            lat, lon = (land.lat_deg - dx * 1e-7, land.lon_deg - dy * 1e-7)
            err = horizontal_distance_m(lat, lon, here.latitude_deg, here.longitude_deg)
            verdict.check("landed within 5 m of the landing item", err <= LAND_RADIUS_M, err, LAND_RADIUS_M, "m")
        mon.stop()
        if land is not None:
            check_touchdown(verdict, mon.since(t0))
        check_transitions(verdict, mon.since(t0), expect=("TRANSITION_TO_FW", "TRANSITION_TO_MC"))

    return run(f"plan {args.plan}", fly, [args.url] if args.url else [])


if __name__ == "__main__":
    sys.exit(main())
