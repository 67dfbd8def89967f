"""VTOL take-off, transition to fixed-wing, return to launch, landing (MAVSDK-Python 4.x).

PX4's own VTOL test cases (``test/mavsdk_tests``: "Takeoff and transition and RTL",
``test_vtol_rtl``) with their pass criteria:

* take-off to 20 m (``set_takeoff_altitude``), in the air within 45 s, at 20 m (+-1 m) within 30 s;
* fixed-wing within 5 s of ``transition_to_fixedwing`` (``wait_until_fixedwing(5)``), then 20 s of
  fixed-wing flight;
* ``return_to_launch``: disarmed within 120 s, landed within 5 m of home;
* altitude lost in each transition at most 5 m (the front one: from the command until 5 s after
  fixed-wing; the back one: from the start of the transition to multicopter until 5 s after it).

Run: ``python vtol_takeoff_transition_rtl.py [URL]`` (default ``udpin://0.0.0.0:14540``) against any
PX4-like autopilot, or ``vtol-sitl fly --vehicle V --autopilot px4 --script THIS``.  Times are the
autopilot's (simulated seconds in lockstep).
"""
import sys

from sitl.missions.kit import Monitor, altitude_lost_m, horizontal_distance_m, run

TAKEOFF_ALT_M = 20.0
FW_WITHIN_S = 5.0
FW_FLIGHT_S = 20.0
DISARMED_WITHIN_S = 120.0
HOME_RADIUS_M = 5.0
TRANSITION_LOSS_M = 5.0


def fly(v, verdict):
    mon = Monitor(v).start()
    v.wait_ready()
    home = v.telemetry.home()
    v.action.set_takeoff_altitude(TAKEOFF_ALT_M)
    v.action.arm()
    verdict.event(v.time_s(), "armed")
    v.action.takeoff()
    t_air = v.wait(lambda: v.telemetry.in_air(), 45.0, "in the air after take-off")
    verdict.check("in the air", True, t_air, 45.0, "s")
    t_alt = v.wait(lambda: abs(v.telemetry.position().relative_altitude_m - TAKEOFF_ALT_M) < 1.0, 30.0,
                   f"at {TAKEOFF_ALT_M:g} m")
    verdict.check("at take-off altitude", True, t_alt, 30.0, "s")
    v.sleep(2.0)

    t_cmd = v.time_s()
    verdict.event(t_cmd, "transition to fixed-wing")
    v.action.transition_to_fixedwing()
    dt_fw = v.wait(lambda: v.telemetry.vtol_state().name == "FW", 30.0, "fixed-wing", since=t_cmd)
    verdict.check("fixed-wing within 5 s", dt_fw <= FW_WITHIN_S, dt_fw, FW_WITHIN_S, "s")
    t_fw = t_cmd + dt_fw
    v.sleep(FW_FLIGHT_S)
    loss = altitude_lost_m(mon.since(t_cmd, t_fw + 5.0))
    verdict.check("altitude lost in the front transition", loss <= TRANSITION_LOSS_M, loss, TRANSITION_LOSS_M, "m")
    s = mon.last()
    verdict.figure("fixed-wing airspeed", s.airspeed_m_s if s else None, "m/s")

    t_rtl = v.time_s()
    verdict.event(t_rtl, "return to launch")
    v.action.return_to_launch()
    dt_disarm = v.wait(lambda: not v.telemetry.armed(), DISARMED_WITHIN_S + 200.0, "disarmed after RTL",
                       since=t_rtl)
    verdict.check("disarmed within 120 s of RTL", dt_disarm <= DISARMED_WITHIN_S, dt_disarm, DISARMED_WITHIN_S, "s")
    v.sleep(1.0)
    mon.stop()
    back = [s for s in mon.since(t_rtl) if s.vtol == "TRANSITION_TO_MC"]
    if back:
        loss = altitude_lost_m(mon.since(back[0].t_s, back[-1].t_s + 5.0))
        verdict.check("altitude lost in the back transition", loss <= TRANSITION_LOSS_M, loss,
                      TRANSITION_LOSS_M, "m")
    else:
        verdict.check("altitude lost in the back transition", False, detail="no transition to multicopter seen")
    pos = v.telemetry.position()
    err = horizontal_distance_m(home.latitude_deg, home.longitude_deg, pos.latitude_deg, pos.longitude_deg)
    verdict.check("landed within 5 m of home", err <= HOME_RADIUS_M, err, HOME_RADIUS_M, "m")


if __name__ == "__main__":
    sys.exit(run("vtol_takeoff_transition_rtl", fly))
