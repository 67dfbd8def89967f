"""The MAVSDK missions' own arithmetic, which every verdict rests on: plan files, transition losses,
distances, and the figure-eight geometry of PX4's test (no autopilot needed)."""
from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

from sitl.missions import plan as qplan
from sitl.missions.kit import Sample, altitude_lost_m, horizontal_distance_m, transition_losses
from vehicle_models.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]


def _load_script(name: str):
    spec = importlib.util.spec_from_file_location(name, REPO / "missions" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _sample(t: float, alt: float, vtol: str, landed: str = "IN_AIR") -> Sample:
    return Sample(t, 0.0, 0.0, -alt, alt, vtol, True, landed, 0.0, 47.0, 8.0)


# --- plans -----------------------------------------------------------------------------------------
def test_the_shipped_vtol_plan_is_a_vtol_mission_that_ends_landed():
    p = qplan.load_plan(REPO / "missions" / "vtol_mission.plan")
    cmds = [i.command for i in p.items]
    assert cmds[0] == qplan.NAV_VTOL_TAKEOFF
    assert p.last_land() is not None and p.last_land().command == qplan.NAV_VTOL_LAND
    wps = [i for i in p.items if i.command == qplan.NAV_WAYPOINT]
    assert len(wps) >= 2 and all(i.has_position for i in wps)
    # a fixed-wing leg needs room: every waypoint well beyond a tailsitter's turn radius of home
    for w in wps:
        assert horizontal_distance_m(p.home[0], p.home[1], w.lat_deg, w.lon_deg) > 100.0


def test_a_written_plan_reads_back_item_for_item(tmp_path):
    items = [qplan.PlanItem(0, qplan.NAV_VTOL_TAKEOFF, 3, (0.0, 0.0, 0.0, math.nan, 47.39, 8.54, 20.0)),
             qplan.PlanItem(1, qplan.NAV_WAYPOINT, 3, (0.0, 0.0, 0.0, math.nan, 47.40, 8.55, 30.0)),
             qplan.PlanItem(2, qplan.DO_VTOL_TRANSITION, 2, (3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
             qplan.PlanItem(3, qplan.NAV_VTOL_LAND, 3, (0.0, 0.0, 0.0, math.nan, 47.39, 8.54, 0.0))]
    f = tmp_path / "m.plan"
    f.write_text(json.dumps(qplan.plan_document(items, (47.39, 8.54, 488.0))))
    back = qplan.load_plan(f)
    assert [(i.command, i.frame) for i in back.items] == [(i.command, i.frame) for i in items]
    for a, b in zip(back.items, items):
        assert all((math.isnan(x) and math.isnan(y)) or x == y for x, y in zip(a.params, b.params))
    assert back.home == (47.39, 8.54, 488.0) and back.last_land().seq == 3


@pytest.mark.parametrize("edit, where", [
    (lambda d: d.update(fileType="Mission"), "fileType"),
    (lambda d: d["mission"].update(items={}), "mission.items"),
    (lambda d: d["mission"]["items"][1].update(params=[0, 0, 0]), "mission.items[1].params"),
    (lambda d: d["mission"]["items"][2].update(command="16"), "mission.items[2]"),
    (lambda d: d["mission"]["items"][0].update(type="ComplexItem", complexItemType="survey"), "mission.items[0]"),
    (lambda d: d["mission"]["items"][1]["params"].__setitem__(4, 123.0), "mission.items[1].params"),
    (lambda d: d["mission"].update(plannedHomePosition=[47.0]), "mission.plannedHomePosition"),
])
def test_a_bad_plan_is_one_message_naming_the_item(tmp_path, edit, where):
    doc = json.loads((REPO / "missions" / "vtol_mission.plan").read_text())
    edit(doc)
    f = tmp_path / "bad.plan"
    f.write_text(json.dumps(doc))
    with pytest.raises(ConfigError) as e:
        qplan.load_plan(f)
    assert where in str(e.value) and "bad.plan" in str(e.value)


def test_a_plan_that_is_not_json_names_the_file(tmp_path):
    f = tmp_path / "x.plan"
    f.write_text("{ not json")
    with pytest.raises(ConfigError, match="x.plan"):
        qplan.load_plan(f)


# --- criteria --------------------------------------------------------------------------------------
def test_transition_loss_counts_from_the_start_until_5_s_after_the_end():
    # hover at 20 m; front transition 10-13 s dips to 17 m at 14 s (inside the 5 s after);
    # a dip to 10 m at 20 s is 7 s after the end and not the transition's; back transition 30-34 s
    # starting at 25 m, lowest 23.5 m
    alt = {10: 20.0, 11: 19.5, 12: 19.0, 13: 18.5, 14: 17.0, 15: 18.0, 20: 10.0, 30: 25.0, 32: 24.0,
           34: 23.5, 36: 24.0, 45: 5.0}
    mode = {t: "TRANSITION_TO_FW" if 10 <= t <= 13 else "TRANSITION_TO_MC" if 30 <= t <= 34 else
            ("FW" if t < 30 else "MC") for t in alt}
    got = transition_losses([_sample(t, alt[t], mode[t]) for t in sorted(alt)])
    assert [(k, t) for k, t, _ in got] == [("TRANSITION_TO_FW", 10), ("TRANSITION_TO_MC", 30)]
    assert got[0][2] == pytest.approx(3.0) and got[1][2] == pytest.approx(1.5)
    assert altitude_lost_m([_sample(0, 5.0, "MC"), _sample(1, 9.0, "MC")]) == 0.0     # a climb loses nothing


def test_a_landing_right_after_the_back_transition_is_not_transition_loss():
    # back transition 0-4 s dips 1 m; the autopilot starts its landing (LANDING) at 5 s and descends
    # 1.5 m/s: that descent is asked for. A dip inside the transition counts even while LANDING.
    smp = [_sample(t, 20.0 - (1.0 if t == 2 else 0.0), "TRANSITION_TO_MC") for t in range(5)]
    smp += [_sample(5 + k, 20.0 - 1.5 * k, "MC", "LANDING") for k in range(6)]
    assert transition_losses(smp)[0][2] == pytest.approx(1.0)
    smp[2] = _sample(2, 13.0, "TRANSITION_TO_MC", "LANDING")
    assert transition_losses(smp)[0][2] == pytest.approx(7.0)
    # without the landing report the same descent is loss
    plain = [_sample(x.t_s, x.rel_alt_m, x.vtol) for x in smp]
    plain[2] = _sample(2, 19.0, "TRANSITION_TO_MC")
    assert transition_losses(plain)[0][2] == pytest.approx(20.0 - 14.0)      # until 5 s after (t = 9 s)


def test_horizontal_distance_matches_the_ellipsoid_over_short_baselines():
    # WGS-84 at 45 deg N: a degree of latitude is 111 132.95 m, a degree of longitude 78 846.8 m
    assert horizontal_distance_m(45.0, 8.0, 45.1, 8.0) == pytest.approx(11113.3, abs=0.2)
    assert horizontal_distance_m(45.0, 8.0, 45.0, 8.1) == pytest.approx(7884.7, abs=0.2)
    d = horizontal_distance_m(45.0, 8.0, 45.1, 8.1)
    assert d == pytest.approx(math.hypot(11113.3, 7884.7), abs=1.0)


def test_figure_eight_points_lie_on_the_figure_and_its_distance_is_euclidean():
    fe = _load_script("vtol_figure_eight")
    for major, orient in ((150.0, 0.0), (-150.0, math.radians(30.0))):
        pts, order = fe.points_of_interest(major, 50.0, orient)
        assert order[0] == order[4] == order[-1] == 0 and sorted(set(order)) == list(range(7))
        for n, e in pts:
            assert fe.distance_to_figure_m(n, e, major, 50.0, orient) == pytest.approx(0.0, abs=1e-9)
        # the far point (at +|major| for either sign) pushed 7 m outward is 7 m off the figure
        c, s = math.cos(orient), math.sin(orient)
        n, e = pts[2]
        assert fe.distance_to_figure_m(n + 7 * c, e + 7 * s, major, 50.0, orient) == \
            pytest.approx(7.0, abs=1e-9)
    # a lobe's centre is a radius (50 m) from its circle and farther from the tangents
    assert fe.distance_to_figure_m(fe.CENTRE_NORTH_M + 100.0, 0.0, 150.0, 50.0, 0.0) == pytest.approx(50.0)
    # clockwise and counter-clockwise visit the lobe points in opposite order
    _, cw = fe.points_of_interest(150.0, 50.0, 0.0)
    _, ccw = fe.points_of_interest(-150.0, 50.0, 0.0)
    assert cw[1:4] == ccw[1:4][::-1]


class _Params:
    def __init__(self, values):
        self.values = values

    def get_param_float(self, name):
        if name not in self.values:
            raise RuntimeError(f"no {name}")
        return self.values[name]


class _FakeVehicle:
    def __init__(self, values):
        self.param = _Params(values)

    def time_s(self):
        return 0.0


class _FakeVerdict:
    def __init__(self):
        self.events, self.figures = [], {}

    def event(self, t, what):
        self.events.append(what)

    def figure(self, name, value, unit=None):
        self.figures[name] = value


def test_figure_eight_is_px4s_unless_the_autopilots_limits_cannot_turn_on_it():
    fe = _load_script("vtol_figure_eight")
    # a 16 m/s wing with 80 % of 35 deg of bank turns on 16^2 / (g tan 28 deg) = 49 m: PX4's 150 x 50
    vd = _FakeVerdict()
    assert fe.figure_size(_FakeVehicle({"FW_AIRSPD_TRIM": 16.0, "FW_R_LIM": 35.0}), vd) == (150.0, 50.0)
    assert not vd.events
    # 26 m/s and 30 deg: a 50 m circle would need 54 deg; scaled, and said so
    vd = _FakeVerdict()
    major, minor = fe.figure_size(_FakeVehicle({"FW_AIRSPD_TRIM": 26.0, "FW_R_LIM": 30.0}), vd)
    assert major == 3 * minor and vd.events
    bank = math.degrees(math.atan(26.0 ** 2 / (9.80665 * minor)))
    assert bank <= 0.8 * 30.0                                                      # flyable within 80 % of the limit
    assert minor - 10.0 < 26.0 ** 2 / (9.80665 * math.tan(math.radians(24.0)))      # and no bigger than needed
    # an autopilot that does not answer: PX4's figure
    assert fe.figure_size(_FakeVehicle({}), _FakeVerdict()) == (150.0, 50.0)


class _FakePx4:
    """The parts of the kit's Vehicle that fly_plan's start and finish checks use, on a clock that
    advances 0.1 s a poll: PX4 refuses mission mode for the first ``refusals`` requests (as it does
    right after an upload) and disarms when ``disarm_at`` is reached."""

    def __init__(self, refusals: int, disarm_at: float = 1e9, finished_at: float = 1e9):
        from types import SimpleNamespace
        self.t, self.requests, self.arms = 0.0, 0, 0
        self.refusals, self.disarm_at, self.finished_at = refusals, disarm_at, finished_at
        self.autopilot = "px4"
        self.mode = "HOLD"
        self.mission_raw = SimpleNamespace(start_mission=self._start, is_mission_finished=lambda: self.t >= finished_at)
        self.telemetry = SimpleNamespace(flight_mode=lambda: SimpleNamespace(name=self.mode),
                                         armed=lambda: self.t < self.disarm_at)
        self.action = SimpleNamespace(arm=self._arm)

    def _start(self):
        self.requests += 1
        if self.requests > self.refusals:
            self.mode = "MISSION"

    def _arm(self):
        self.arms += 1

    def time_s(self):
        self.t += 0.1
        return self.t

    def wait(self, cond, timeout_s, what, since=None, poll_s=0.0):
        from sitl.missions.kit import Vehicle
        return Vehicle.wait(self, cond, timeout_s, what, since, poll_s)


class _Events:
    def __init__(self):
        self.events = []

    def event(self, t, text):
        self.events.append(text)


def test_a_refused_mission_start_is_asked_again_and_a_lasting_refusal_fails():
    from sitl.missions import fly_plan
    from sitl.missions.kit import FlightError
    v, ev = _FakePx4(refusals=1), _Events()
    fly_plan.start_mission(v, ev)
    assert v.requests == 2 and v.mode == "MISSION" and any("asking again" in e for e in ev.events)
    v = _FakePx4(refusals=10)
    with pytest.raises(FlightError, match="not entered after 3 requests.*HOLD"):
        fly_plan.start_mission(v, _Events())
    assert v.requests == fly_plan.MODE_TRIES


def test_a_vehicle_disarmed_before_the_mission_s_end_fails_at_once_not_after_the_timeout():
    from sitl.missions import fly_plan
    from sitl.missions.kit import FlightError
    v = _FakePx4(refusals=0, disarm_at=5.0)
    with pytest.raises(FlightError, match="disarmed at t = 5"):
        v.wait(fly_plan._finished_while_armed(v), 600.0, "mission finished", poll_s=0.0)
    assert v.t < 5.0 + fly_plan.DISARMED_GRACE_S + 1.0
    # a landing that disarms as the mission finishes is a finished mission
    v = _FakePx4(refusals=0, disarm_at=20.0, finished_at=20.5)
    assert v.wait(fly_plan._finished_while_armed(v), 600.0, "mission finished", poll_s=0.0) > 20.0


def test_a_fall_near_home_is_not_a_landing():
    """check_touchdown: a descent at 0.5 m/s through the last 5 m passes; a vehicle that flips at 10 m
    and hits at 11 m/s fails (both end within 5 m of home, which PX4's criterion alone accepts)."""
    from sitl.missions.kit import Verdict, check_touchdown
    gentle = [Sample(t, 0.0, 0.0, 0.0, max(20.0 - 0.5 * t, 0.0), "MC", True, "IN_AIR", 0.0, 47.0, 8.0,
                     0.5 if 20.0 - 0.5 * t > 0 else 0.0) for t in range(0, 50)]
    fall = [Sample(0.1 * k, 0.0, 0.0, 0.0, max(12.0 - 0.55 * k, 0.0), "MC", True, "IN_AIR", 0.0, 47.0, 8.0,
                   min(1.0 + 1.0 * k, 11.0) if 12.0 - 0.55 * k > 0 else 0.0) for k in range(40)]
    for samples, ok in ((gentle, True), (fall, False)):
        v = Verdict("t")
        check_touchdown(v, samples)
        assert [c.ok for c in v.criteria] == [ok], v.criteria
    v = Verdict("t")
    check_touchdown(v, [Sample(0.0, 0.0, 0.0, 0.0, 30.0, "FW", True, "IN_AIR", 20.0, 47.0, 8.0)])
    assert [c.ok for c in v.criteria] == [False]        # it never came down
