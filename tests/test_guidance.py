"""The built-in guidance's laws one step at a time, against a stand-in airframe (no physics): the
wind triangle of a crab into a crosswind, PX4's landing descent rates either side of
MPC_LAND_ALT2, the back transition started V^2 / (2 VT_B_DEC_MSS) before its point (and on the
first pass where the heading loop settles off its command: the approach's course loop), the
direction of a loiter (MAVLink: radius > 0 clockwise) and the path following's vector fields,
which turn towards the path from either side; and the mission items' parameters as MAVLink
defines them (NAV_WAYPOINT: param1 hold time, param2 acceptance radius)."""
from __future__ import annotations

import math

import pytest

from sitl.autopilot.guidance import FW, IN_AIR, MC, TO_MC, Airframe, Guidance, Land, Loiter, NavState, \
    BackTransitionAt, wrap
from sitl.autopilot.params import ParamTable


class _Ctrl:
    hover_target = None
    hover_speed_m_s = 0.0


class _Air(Airframe):
    """An airframe with no rate limits, hover speed 5 m/s, wing-borne between 12 and 30 m/s."""
    kind = "stand-in"

    def _bind(self):
        pass

    def mc_speed_max(self):
        return 5.0

    def fw_speed_range(self):
        return 12.0, 30.0

    def wingborne(self, st):
        return True

    def hovering(self, st):
        return False


def _guidance(vtol: str = FW, **params) -> Guidance:
    p = ParamTable()
    for k, v in params.items():
        assert p.set(k, v) is None
    g = Guidance(_Air(_Ctrl(), p), p)
    g.vtol, g.armed, g.landed, g.motors_on = vtol, True, IN_AIR, True
    return g


def _st(n=0.0, e=0.0, h=30.0, vn=0.0, ve=0.0, vd=0.0, yaw=0.0, airspeed=15.0, wind=(0.0, 0.0), t=0.0):
    return NavState(t, n, e, h, vn, ve, vd, yaw, airspeed, wind[0], wind[1])


@pytest.mark.parametrize("wind_from_deg", range(0, 360, 45))
@pytest.mark.parametrize("course_deg", [0.0, 70.0, -135.0])
def test_the_crab_into_a_crosswind_makes_the_ground_track_the_course(wind_from_deg, course_deg):
    """Wind triangle: the air velocity V_a (cos psi, sin psi) plus the wind is the ground velocity,
    which must lie along the commanded course (no cross-track drift), forwards."""
    g = _guidance()
    w = 6.0
    wn, we = -w * math.cos(math.radians(wind_from_deg)), -w * math.sin(math.radians(wind_from_deg))
    chi = math.radians(course_deg)
    g.cruise(_st(wind=(wn, we)), chi, 30.0)
    psi, va = g.air.heading.v, g.air.speed.v
    assert va == pytest.approx(g.params["FW_AIRSPD_TRIM"])
    gn, ge = va * math.cos(psi) + wn, va * math.sin(psi) + we
    assert -math.sin(chi) * gn + math.cos(chi) * ge == pytest.approx(0.0, abs=1e-9)     # no drift across
    assert math.cos(chi) * gn + math.sin(chi) * ge > 0.0


def test_the_landing_descends_at_mpc_z_vel_max_dn_then_below_mpc_land_alt2_at_mpc_land_speed():
    """PX4's land: the descent rate is MPC_Z_VEL_MAX_DN down to MPC_LAND_ALT2 above the ground,
    MPC_LAND_SPEED below it, MPC_LAND_CRWL below MPC_LAND_ALT3; touchdown once at rest on the
    ground for Land.T_CONTACT_S."""
    g = _guidance(MC, MPC_Z_VEL_MAX_DN=2.0, MPC_LAND_SPEED=0.7, MPC_LAND_ALT2=5.0)
    g.h_rest = 3.0                      # the resting height (home's ground is not at 0)
    land = Land(0.0, 0.0)
    st = _st(h=23.0, airspeed=0.0)
    land.start(g, st)
    rates = []                          # (height above the ground, descent rate of the setpoint)
    for k in range(2000):
        h_before = land.h_sp
        st = _st(h=max(land.h_sp, g.h_rest), vd=0.0, airspeed=0.0, t=k * g.period_s)
        if land.step(g, st):
            break
        rates.append((h_before - g.h_rest, (h_before - land.h_sp) / g.period_s))
        assert g.air.alt.v == pytest.approx(land.h_sp)          # the setpoint the controller gets
    else:
        raise AssertionError("no touchdown")
    assert g.landed == "ON_GROUND"
    high = [r for h, r in rates if 5.0 + 0.1 < h]
    low = [r for h, r in rates if 1.0 + 0.1 < h < 5.0 - 0.1]
    crawl = [r for h, r in rates if 0.1 < h < 1.0 - 0.1]
    assert len(high) > 100 and len(low) > 100 and len(crawl) > 50
    assert high == pytest.approx([2.0] * len(high)) and low == pytest.approx([0.7] * len(low))
    assert crawl == pytest.approx([0.3] * len(crawl))


@pytest.mark.parametrize("decel", [1.0, 2.0, 4.0])
def test_the_back_transition_starts_its_stopping_distance_before_the_point(decel):
    """Flying at V straight at the point, the back transition begins V^2 / (2 VT_B_DEC_MSS) before
    it (the distance a constant deceleration stops in), within the distance of one step."""
    g = _guidance(VT_B_DEC_MSS=decel)
    v = 18.0
    task = BackTransitionAt(600.0, 0.0, 30.0)
    for k in range(2000):
        n = k * v * g.period_s
        task.step(g, _st(n=n, vn=v, airspeed=v, t=k * g.period_s))
        if task.trans is not None:
            break
    assert g.vtol == TO_MC
    d = 600.0 - n
    assert v * v / (2.0 * decel) - v * g.period_s <= d <= v * v / (2.0 * decel)


def _approach(task, g, offset_rad: float, v: float = 30.0, tau_s: float = 2.0, t_max: float = 120.0):
    """Fly ``task`` with a point-mass airframe whose heading follows its command through a first-order
    lag ``tau_s`` and settles ``offset_rad`` off it (a heading loop with a steady error), at ``v`` m/s,
    from 1500 m south and 400 m east of the point. Returns (time the back transition began or None,
    the course error from the bearing then, rad, the distance flown)."""
    n, e, psi, flown = -1500.0, 400.0, 0.0, 0.0
    dt = g.period_s
    for k in range(int(t_max / dt)):
        st = _st(n=n, e=e, vn=v * math.cos(psi), ve=v * math.sin(psi), yaw=psi, airspeed=v, t=k * dt)
        task.step(g, st)
        if task.trans is not None:
            return k * dt, wrap(psi - math.atan2(task.e - e, task.n - n)), flown
        psi += dt / tau_s * wrap(g.air.heading.v + offset_rad - psi)
        n, e, flown = n + v * math.cos(psi) * dt, e + v * math.sin(psi) * dt, flown + v * dt
    return None, math.nan, flown


@pytest.mark.parametrize("offset_deg", [-35.0, 20.0, 35.0])
def test_the_approach_corrects_a_heading_loops_steady_error_and_transitions_on_its_first_pass(offset_deg):
    """A heading loop that settles 20-35 deg off its command (the built-in tilt-wing's was 13-16 deg
    off in 5 m/s of wind, and homed 21-30 deg off the bearing): the approach's course loop brings
    the course onto the bearing, so the back transition begins on the first pass, within 30 deg,
    after about the straight-line distance. Without the loop (HOMING_KI 0) a 35 deg error is never
    aligned: it flies out and back for the whole two minutes."""
    g = _guidance(VT_B_DEC_MSS=2.0)
    t, err, flown = _approach(BackTransitionAt(0.0, 0.0, 30.0), g, math.radians(offset_deg))
    assert t is not None and abs(err) < math.radians(30.0)
    assert flown < 1.2 * math.hypot(1500.0, 400.0)
    if abs(offset_deg) > 30.0:
        bare = BackTransitionAt(0.0, 0.0, 30.0)
        bare.HOMING_KI = 0.0
        assert _approach(bare, _guidance(VT_B_DEC_MSS=2.0), math.radians(offset_deg))[0] is None


@pytest.mark.parametrize("radius, clockwise", [(80.0, True), (-80.0, False)])
def test_a_loiter_circles_clockwise_for_a_positive_radius(radius, clockwise):
    """MAVLink NAV_LOITER_*: a radius > 0 loiters clockwise (seen from above), < 0 counter-clockwise.
    On the circle the course is the tangent, 90 deg right of the bearing from the centre when
    clockwise; outside it the course turns in towards the centre, inside out of it."""
    g = _guidance()
    r = abs(radius)
    for phi_deg in (0.0, 100.0, -120.0):
        phi = math.radians(phi_deg)
        for d, sign in ((r, 0), (2.0 * r, -1), (0.5 * r, 1)):
            lo = Loiter(0.0, 0.0, 30.0, radius_m=radius)
            lo.step(g, _st(n=d * math.cos(phi), e=d * math.sin(phi)))
            chi = g.air.heading.v                # no wind: heading = course
            off = math.degrees(wrap(chi - phi))  # course from the outward radial
            tangent = 90.0 if clockwise else -90.0
            if sign == 0:
                assert off == pytest.approx(tangent, abs=1e-6)
            else:                                # towards the centre outside, outwards inside
                assert math.cos(math.radians(off)) * sign > 0.1 and off * tangent > 0.0


@pytest.mark.parametrize("side_m", [-40.0, -5.0, 5.0, 40.0])
def test_the_line_follower_turns_towards_the_line_from_either_side(side_m):
    """Beard & McLain's line field: off the line the course turns towards it (at most 60 deg off
    the line's direction), by the same angle either side; on it, the line's direction."""
    g = _guidance()
    chi_q = math.radians(30.0)
    on, oe = 10.0, -20.0
    # a point side_m to the right (> 0) of the line, 50 m along it
    n = on + 50.0 * math.cos(chi_q) - side_m * math.sin(chi_q)
    e = oe + 50.0 * math.sin(chi_q) + side_m * math.cos(chi_q)
    g.follow_line(_st(n=n, e=e), on, oe, chi_q, 30.0)
    off = math.degrees(wrap(g.air.heading.v - chi_q))
    assert 0.0 < -off * math.copysign(1.0, side_m) < 60.0           # right of the line: turn left
    g.follow_line(_st(n=n + 2 * side_m * math.sin(chi_q), e=e - 2 * side_m * math.cos(chi_q)), on, oe, chi_q, 30.0)
    assert math.degrees(wrap(g.air.heading.v - chi_q)) == pytest.approx(-off, abs=1e-9)   # mirror image
    g.follow_line(_st(n=on + 50.0 * math.cos(chi_q), e=oe + 50.0 * math.sin(chi_q)), on, oe, chi_q, 30.0)
    assert g.air.heading.v == pytest.approx(chi_q, abs=1e-12)


def test_a_turn_is_anticipated_by_r_tan_half_the_turn():
    """A waypoint with a turn of angle T onto the next leg is accepted R tan(T / 2) before it
    (where a circle of the turn radius R tangent to both legs leaves the first), plus the distance
    flown in the heading's lag; 0 without a next leg."""
    from sitl.autopilot.guidance import Goto
    g = _guidance()
    r = g.turn_radius_flown()
    v = g.cruise_speed()
    lag = v * g.air.HEADING_LAG_S
    task = Goto(0.0, 0.0, 30.0)
    assert g.turn_anticipation(None, 0.0, None, task) == 0.0
    for turn_deg in (30.0, 60.0, 90.0):
        t = math.radians(turn_deg)
        nxt = (100.0 * math.cos(t), 100.0 * math.sin(t))
        got = g.turn_anticipation(None, 0.0, nxt, task)
        assert got == pytest.approx(r * math.tan(t / 2.0) + lag * t / math.pi, rel=1e-12)


# --- mission items as MAVLink defines their parameters ---------------------------------------------
def _queued(items, vtol=MC):
    """The guidance tasks a mission runner queues for the first of ``items``: (seq, command, north m,
    east m, height m, param1..param4) in the global frame with relative altitude (3)."""
    from sitl.autopilot.endpoint import Geo
    from sitl.autopilot.mission import Item, MissionRunner
    geo = Geo(47.397742, 8.545594, 0.0)

    def item(seq, command, n, e, alt, p1=0.0, p2=0.0, p3=0.0, p4=0.0):
        lat, lon, _ = geo.to_geo(n, e, 0.0)
        return Item(seq, 3, command, 0, 1, p1, p2, p3, p4, round(lat * 1e7), round(lon * 1e7), alt)
    g = _guidance(vtol)
    g.mission, g.mode = MissionRunner([item(*it) for it in items], geo.to_ned, 0.0), "MISSION"
    g.mission.next_tasks(g, _st(h=30.0, airspeed=0.0))
    return g.tasks


@pytest.mark.parametrize("hold_s, radius_m", [(0.0, 3.0), (5.0, 3.0), (5.0, 25.0)])
def test_a_waypoints_acceptance_radius_is_its_param2_not_its_hold_time(hold_s, radius_m):
    """MAV_CMD_NAV_WAYPOINT: param1 the hold time (s), param2 the acceptance radius (m): a hovering
    vehicle at rest is at the waypoint inside param2, not outside it, whatever param1."""
    goto = _queued([(0, 16, 0.0, 0.0, 30.0, hold_s, radius_m)])[0]
    g = _guidance(MC)
    for d, inside in ((0.9 * radius_m, True), (1.1 * radius_m, False)):
        assert goto.step(g, _st(n=-d, h=30.0, airspeed=0.0)) is inside, (d, radius_m)


@pytest.mark.parametrize("vtol", [MC, FW])
def test_a_waypoints_hold_time_is_kept_in_hover_and_ignored_wing_borne(vtol):
    """NAV_WAYPOINT param1: the time to stay at the waypoint in hover, ignored by fixed wing (MAVLink's
    common.xml; PX4): after arriving the hovering vehicle is not done until param1 s have passed."""
    tasks = _queued([(0, 16, 0.0, 0.0, 30.0, 5.0, 3.0)], vtol=vtol)
    assert len(tasks) == 2
    hold, g = tasks[1], _guidance(vtol)
    at = dict(n=0.0, h=30.0, airspeed=0.0 if vtol == MC else 20.0)
    if vtol == FW:
        assert hold.step(g, _st(t=0.0, **at))
        return
    assert not hold.step(g, _st(t=10.0, **at))           # arrives
    assert not hold.step(g, _st(t=14.9, **at))
    assert hold.step(g, _st(t=15.0, **at))
    assert len(_queued([(0, 16, 0.0, 0.0, 30.0, 0.0, 3.0)])) == 1      # no hold: no task
    assert len(_queued([(0, 16, 0.0, 0.0, 30.0, math.nan, 3.0)])) == 1


def test_a_waypoint_without_param2_is_accepted_within_nav_acc_rad():
    goto = _queued([(0, 16, 0.0, 0.0, 30.0, 5.0, 0.0)])[0]
    g = _guidance(MC)
    r = g.params["NAV_ACC_RAD"]
    assert goto.step(g, _st(n=-0.9 * r, airspeed=0.0)) and not goto.step(g, _st(n=-1.1 * r, airspeed=0.0))


@pytest.mark.parametrize("command, p1, p2, p3", [(19, 20.0, 0.0, 60.0), (18, 2.0, 0.0, -60.0), (17, 0.0, 0.0, 60.0),
                                                 (31, 1.0, 60.0, 0.0)])
def test_a_loiters_radius_and_direction_are_its_items(command, p1, p2, p3):
    """NAV_LOITER_TIME (19: param1 time, param3 radius), _TURNS (18: param1 turns, param3 radius),
    _UNLIM (17: param3 radius), _TO_ALT (31: param2 radius); radius > 0 clockwise."""
    goto, lo = _queued([(0, command, 100.0, 50.0, 40.0, p1, p2, p3)], vtol=FW)
    assert lo.radius_m == (p2 if command == 31 else p3)
    assert (lo.n, lo.e, lo.alt_m) == pytest.approx((100.0, 50.0, 40.0), abs=0.01)
    assert lo.time_s == (p1 if command == 19 else 0.0 if command == 31 else None)
    assert lo.turns == (p1 if command == 18 else None)


def test_a_turn_before_a_transition_suspends_the_weathervane_and_a_hover_restores_it():
    """NAV_VTOL_TAKEOFF's turn to the first leg is an explicit heading: the tailsitter's weathervane
    (which holds its face to the wind in hover) yields to it, or the turn waits for ever (a plan in
    5 m/s from 45 deg: "mission finished: not within 600 s"); the next hover gives it back."""
    from sitl.autopilot.mission import _Turn
    g = _guidance(MC)
    g.air.ctrl.weathervane_suspended = False
    turn = _Turn(0.5)
    assert not turn.step(g, _st(yaw=0.0, airspeed=0.0))
    assert g.air.ctrl.weathervane_suspended and g.air.heading.v != 0.0
    g.hover_to(_st(airspeed=0.0), 0.0, 0.0, 30.0)
    assert not g.air.ctrl.weathervane_suspended
