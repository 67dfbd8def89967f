"""A fixed-wing figure-eight, both directions (MAVSDK-Python 4.x): PX4's ``test_vtol_figure_eight``.

One flight: take-off to 20 m (in the air within 45 s, at 20 m within 30 s), fixed-wing within 5 s
of ``transition_to_fixedwing`` (altitude lost at most 5 m), then per direction (clockwise: major
axis +150 m, orientation 0; counter-clockwise: -150 m, 30 deg; PX4's test flies each from a new
take-off):

* ``MAV_CMD_DO_FIGURE_EIGHT`` (COMMAND_INT, PX4's own command): centre 200 m north of home, major
  radius 150 m, minor radius 50 m, 20 m above home;
* PX4's check: the seven points of interest (centre, the lobes' near, far and side points) passed
  in order, each within a 10 m box, within 120 s (scaled with a scaled figure); and the track: once the vehicle is on the figure,
  within 10 m of it for 120 s (the distance to its two circles and two crossing tangents);
then return to launch: disarmed within 120 s, landed within 5 m of home.

The figure is PX4's 150 x 50 m when the autopilot's own limits can turn on a 50 m circle at its
trim airspeed (FW_AIRSPD_TRIM, 80 % of FW_R_LIM, read from the autopilot); otherwise it is scaled
up, same shape, to the smallest those limits fly (:func:`figure_size`; the verdict says so). A
vehicle that flies wing-borne only from 22 m/s cannot turn on 50 m: that needs 45 deg of bank at
22 m/s, and more lift than its wing has.

Run: ``python vtol_figure_eight.py [URL] [--direction cw|ccw|both]`` against any PX4-like
autopilot, or ``vtol-sitl fly --vehicle V --autopilot px4 --script THIS``.
"""
import math
import sys

from sitl.missions.kit import run, vtol_case

MAV_CMD_DO_FIGURE_EIGHT = 35
CENTRE_NORTH_M = 200.0
MAJOR_M, MINOR_M = 150.0, 50.0
ALT_M = 20.0
CORRIDOR_M = 10.0
TRACK_S = 120.0


def points_of_interest(major_m: float, minor_m: float, orientation_rad: float):
    """PX4's test: centre, then one lobe's three points, then the other's; the order of a pass."""
    c, s = math.cos(orientation_rad), math.sin(orientation_rad)
    a = abs(major_m)

    def p(along, across):
        return (CENTRE_NORTH_M + c * along - s * across, s * along + c * across)
    pts = [p(0.0, 0.0), p(a - minor_m, -minor_m), p(a, 0.0), p(a - minor_m, minor_m),
           p(-a + minor_m, -minor_m), p(-a, 0.0), p(-a + minor_m, minor_m)]
    order = [0, 1, 2, 3, 0, 4, 5, 6, 0] if major_m > 0 else [0, 3, 2, 1, 0, 6, 5, 4, 0]
    return pts, order


def distance_to_figure_m(n: float, e: float, major_m: float, minor_m: float, orientation_rad: float) -> float:
    """Distance from (n, e) to the figure-eight: two circles of radius ``minor`` centred
    ``major - minor`` either side of the centre, joined by the two tangents through the centre."""
    c, s = math.cos(orientation_rad), math.sin(orientation_rad)
    dn, de = n - CENTRE_NORTH_M, e
    x, y = c * dn + s * de, -s * dn + c * de            # along and across the major axis
    d, r = abs(major_m) - minor_m, minor_m
    best = min(abs(math.hypot(x - d, y) - r), abs(math.hypot(x + d, y) - r))
    phi = math.asin(min(r / d, 1.0))
    half = d * math.cos(phi)                             # centre to tangent point
    for sgn in (1.0, -1.0):
        ux, uy = math.cos(phi), sgn * math.sin(phi)
        t = max(-half, min(half, x * ux + y * uy))
        best = min(best, math.hypot(x - t * ux, y - t * uy))
    return best


def figure_size(v, verdict) -> tuple[float, float]:
    """PX4's 150 x 50 m, unless the autopilot's own limits cannot turn on a 50 m circle: then the
    smallest figure they allow, the same shape: the minor radius is the turn radius at the trim
    airspeed and 80 % of the bank limit, ``V^2 / (g tan(0.8 FW_R_LIM))``, rounded up to 10 m."""
    try:
        v_trim = v.param.get_param_float("FW_AIRSPD_TRIM")
        bank = math.radians(v.param.get_param_float("FW_R_LIM"))
    except Exception:
        return MAJOR_M, MINOR_M
    r_turn = v_trim ** 2 / (9.80665 * math.tan(0.8 * bank))
    verdict.figure("turn radius at trim airspeed and 80 % of FW_R_LIM", r_turn, "m")
    if r_turn <= MINOR_M:
        return MAJOR_M, MINOR_M
    minor = 10.0 * math.ceil(r_turn / 10.0)
    verdict.event(v.time_s(), f"figure scaled to {3 * minor:.0f} x {minor:.0f} m (a {MINOR_M:.0f} m circle needs more "
                  f"bank than FW_R_LIM {math.degrees(bank):.0f} deg at {v_trim:.0f} m/s)")
    return 3.0 * minor, minor


def _between(a, b, step_m: float = 2.0):
    """Points from just after ``a`` to ``b`` (N, E m), at most ``step_m`` apart (``b`` alone without ``a``)."""
    if a is None:
        return [b]
    k = max(1, math.ceil(math.hypot(b[0] - a[0], b[1] - a[1]) / step_m))
    return [(a[0] + (b[0] - a[0]) * j / k, a[1] + (b[1] - a[1]) * j / k) for j in range(1, k + 1)]


def fly_figure(v, verdict, mon, home, major_m: float, minor_m: float, orientation_deg: float) -> None:
    """Command one figure-eight and judge it (module docstring)."""
    tag = "clockwise" if major_m > 0 else "counter-clockwise"
    orient = math.radians(orientation_deg)
    lat = home.latitude_deg + math.degrees(CENTRE_NORTH_M / 6371000.0)
    # PX4 takes this command in MAV_FRAME_GLOBAL_INT (5), altitude AMSL
    result = v.command_int(MAV_CMD_DO_FIGURE_EIGHT, (major_m, minor_m, 0.0, orient),
                           x=round(lat * 1e7), y=round(home.longitude_deg * 1e7),
                           z=home.absolute_altitude_m + ALT_M, frame=5)
    verdict.check(f"{tag}: DO_FIGURE_EIGHT accepted", result == 0, result, 0)
    t_fig = v.time_s()
    pts, order = points_of_interest(major_m, minor_m, orient)
    index, out_of_order, t_on, seen_t = 0, [], None, t_fig
    last = mon.last()
    prev = [(last.n_m, last.e_m) if last else None]
    track_max = 0.0

    def done() -> bool:
        nonlocal index, t_on, track_max, seen_t
        for smp in mon.since(seen_t + 1e-9):
            seen_t = smp.t_s
            # PX4's order check, until the pass is complete, on the track between two samples at most
            # 2 m apart: samples come every 20 ms of wall time, 0.6 s of autopilot time at 30x, which
            # can step over a 20 m box
            for n_m, e_m in _between(prev[0], (smp.n_m, smp.e_m)) if index + 1 < len(order) else ():
                close = next((k for k, p in enumerate(pts) if abs(n_m - p[0]) < CORRIDOR_M
                              and abs(e_m - p[1]) < CORRIDOR_M), None)
                if close is not None and close != order[index]:
                    if close == order[index + 1]:
                        index += 1
                    elif index > 0:
                        out_of_order.append(close)
                if index + 1 == len(order):
                    break
            prev[0] = (smp.n_m, smp.e_m)
            if index >= 1 and t_on is None:
                t_on = smp.t_s
            if t_on is not None and smp.t_s <= t_on + TRACK_S:
                track_max = max(track_max, distance_to_figure_m(smp.n_m, smp.e_m, major_m, minor_m, orient))
        return (index + 1 == len(order) or bool(out_of_order)) and t_on is not None and \
            v.time_s() >= t_on + TRACK_S
    # PX4's 120 s for the pass, scaled with the figure (a scaled-up figure is flown at the same speed)
    pass_s = 120.0 * max(1.0, abs(minor_m) / MINOR_M)
    v.wait(done, TRACK_S + pass_s, f"{tag}: figure-eight passed and tracked", since=t_fig)
    verdict.check(f"{tag}: points of interest passed in order", not out_of_order and index + 1 == len(order),
                  index + 1, len(order), detail=f"out of order: {out_of_order[:3]}" if out_of_order else None)
    verdict.check(f"{tag}: within 10 m of the figure for 120 s", track_max <= CORRIDOR_M, track_max,
                  CORRIDOR_M, "m")


def fly(v, verdict, directions):
    major, minor = figure_size(v, verdict)
    with vtol_case(v, verdict, ALT_M) as (mon, home):
        v.sleep(1.0)
        for d in directions:      # PX4's test: clockwise major +, orientation 0; counter-clockwise -, 30 deg
            fly_figure(v, verdict, mon, home, major if d == "cw" else -major, minor, 0.0 if d == "cw" else 30.0)


def main(argv=None):
    argv = list(sys.argv[1:] if argv is None else argv)
    direction = "both"
    if "--direction" in argv:
        i = argv.index("--direction")
        direction = argv[i + 1]
        del argv[i:i + 2]
    directions = {"cw": ["cw"], "ccw": ["ccw"], "both": ["cw", "ccw"]}[direction]
    return run(f"vtol_figure_eight ({direction})", lambda v, verdict: fly(v, verdict, directions), argv)


if __name__ == "__main__":
    sys.exit(main())
