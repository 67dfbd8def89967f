"""A four-waypoint VTOL mission with its transitions as mission items, then return to launch
(MAVSDK-Python 4.x): the flight every autopilot of the project is held to.

* take-off to 20 m (``set_takeoff_altitude``; in the air within 45 s, at 20 m within 30 s), then
  ``transition_to_fixedwing``: fixed-wing within 5 s;
* a mission uploaded with MissionRaw: ``DO_VTOL_TRANSITION`` (fixed-wing), four ``NAV_WAYPOINT``s
  at 30 m on a rectangle north-east of home (the legs long enough for the widest turn of the
  vehicle, from the autopilot's own ``FW_AIRSPD_TRIM`` and ``FW_R_LIM``), ``DO_VTOL_TRANSITION``
  (multicopter) last; started, finished within 600 s;
* each waypoint passed: its closest approach at most ``max(60 m, 0.6 R)`` (a turn tangent onto the
  next leg passes a right-angle corner ``R (sqrt(2) - 1) = 0.41 R`` inside it, ``R`` the turn radius
  above); the cross-track error on the legs between waypoints (their middle 60 %) is reported as a
  figure, not judged: PX4's path following (NPFG, its default period) comes back onto a leg over
  hundreds of metres after a turn at its bank limit (47-207 m on these legs, measured), the
  built-in autopilot within 15 m;
* ``return_to_launch``: disarmed within 120 s, landed within 5 m of home, touched down at 3 m/s at
  most (not PX4's: a fall near home meets "within 5 m"); at most 5 m lost in
  each transition.

The mission has no landing item (the return does the landing): on PX4, whose VTOL defaults
require one (``rc.vtol_defaults``: ``MIS_TKO_LAND_REQ 2``, "Mission rejected: Landing
waypoint/pattern required"), the script sets ``MIS_TKO_LAND_REQ 0`` for its flight; an autopilot
without that parameter is left alone.

Run: ``python vtol_waypoints_rtl.py [URL]`` against any PX4-like autopilot, or
``vtol-sitl fly --vehicle V --autopilot px4|builtin --script THIS``.
"""
import math
import sys

from sitl.missions.kit import (Monitor, check_touchdown, check_transitions, return_and_land, run, start_mission,
                               take_off, to_fixed_wing)

ALT_M = 30.0
TAKEOFF_ALT_M = 20.0
CLOSEST_M = 60.0
MISSION_S = 600.0
DO_VTOL_TRANSITION, NAV_WAYPOINT = 3000, 16


def rectangle(v, verdict) -> tuple[list[tuple[float, float]], float]:
    """The waypoints (north, east from home, m): a rectangle whose sides are at least 3 turn
    radii at the autopilot's trim airspeed and bank limit (at least 300 x 200 m)."""
    try:
        v_trim = v.param.get_param_float("FW_AIRSPD_TRIM")
        bank = math.radians(v.param.get_param_float("FW_R_LIM"))
        r = v_trim ** 2 / (9.80665 * math.tan(0.8 * bank))
    except Exception:
        r = 100.0
    verdict.figure("turn radius at trim airspeed and 80 % of FW_R_LIM", r, "m")
    a = max(300.0, 50.0 * math.ceil(4.0 * r / 50.0))
    b = max(200.0, 50.0 * math.ceil(3.0 * r / 50.0))
    return [(a, 0.0), (a, b), (0.0, b), (0.0, 0.0)], r


def mission_items(v, home, pts):
    from mavsdk.plugins.mission_raw import MissionItem
    lat0, lon0 = home.latitude_deg, home.longitude_deg
    k_lat = 1.0 / 111_132.0
    k_lon = 1.0 / (111_320.0 * math.cos(math.radians(lat0)))
    items = []

    def add(command, frame, p1=0.0, x=0, y=0, z=0.0):
        items.append(MissionItem(len(items), frame, command, 1 if not items else 0, 1, p1, 0.0, 0.0, math.nan,
                                 x, y, z, 0))
    add(DO_VTOL_TRANSITION, 2, 4.0)
    for n, e in pts:
        add(NAV_WAYPOINT, 3, 0.0, round((lat0 + n * k_lat) * 1e7), round((lon0 + e * k_lon) * 1e7), ALT_M)
    add(DO_VTOL_TRANSITION, 2, 3.0)
    return items


def leg_errors(samples, pts, start):
    """Per leg (from the previous point), the largest distance from the line over its middle 60 %."""
    out = []
    prev = start
    for p in pts:
        dn, de = p[0] - prev[0], p[1] - prev[1]
        length = math.hypot(dn, de)
        un, ue = dn / length, de / length
        worst = 0.0
        for s in samples:
            along = (s.n_m - prev[0]) * un + (s.e_m - prev[1]) * ue
            if 0.2 * length <= along <= 0.8 * length:
                cross = abs(-(s.n_m - prev[0]) * ue + (s.e_m - prev[1]) * un)
                if cross < 0.5 * length:        # on this leg, not another one passing by
                    worst = max(worst, cross)
        out.append(worst)
        prev = p
    return out


def fly(v, verdict):
    mon = Monitor(v).start()
    try:
        v.wait_ready()
        home = v.telemetry.home()
        pts, r_turn = rectangle(v, verdict)
        closest_m = round(max(CLOSEST_M, 0.6 * r_turn), 1)
        take_off(v, verdict, TAKEOFF_ALT_M)
        t0 = v.time_s()
        to_fixed_wing(v, verdict)
        first = mon.last()
        try:
            v.param.set_param_int("MIS_TKO_LAND_REQ", 0)
            verdict.event(v.time_s(), "MIS_TKO_LAND_REQ 0 (this mission lands by its return)")
        except Exception:
            pass                # no such parameter: nothing to relax
        v.mission_raw.upload_mission(mission_items(v, home, pts))
        verdict.event(v.time_s(), f"uploaded {len(pts)} waypoints: {pts}")
        t_m = v.time_s()
        start_mission(v, verdict)       # PX4 can refuse mission mode right after an upload: asked again
        dt = v.wait(lambda: v.mission_raw.is_mission_finished(), MISSION_S, "mission finished", since=t_m)
        verdict.check("mission finished", dt <= MISSION_S, dt, MISSION_S, "s")
        flown = mon.since(t_m)
        # the local origin is where the estimator started, at home: NED from home
        for k, p in enumerate(pts):
            closest = min((math.hypot(s.n_m - p[0], s.e_m - p[1]) for s in flown), default=math.inf)
            verdict.check(f"waypoint {k + 1} passed (closest approach)", closest <= closest_m, closest, closest_m, "m")
        start = (first.n_m, first.e_m) if first else (0.0, 0.0)
        for k, err in enumerate(leg_errors(flown, pts[1:], pts[0])):
            verdict.figure(f"cross-track error on leg {k + 2}", err, "m")
        verdict.figure("start of the mission (north, east)", list(start), "m")
        return_and_land(v, verdict, home)
    finally:
        mon.stop()
    check_touchdown(verdict, mon.since(t0))
    check_transitions(verdict, mon.since(t0), expect=("TRANSITION_TO_FW", "TRANSITION_TO_MC"))


if __name__ == "__main__":
    sys.exit(run("vtol_waypoints_rtl", fly))
