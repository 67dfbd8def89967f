"""VTOL take-off, transition to fixed-wing, return to launch, landing (MAVSDK-Python 4.x).

PX4's own VTOL test cases (``test/mavsdk_tests``: "Takeoff and transition and RTL",
``test_vtol_rtl``) with their pass criteria:

* take-off to 20 m (``set_takeoff_altitude``), in the air within 45 s, at 20 m (+-1 m) within 30 s;
* fixed-wing within 5 s of ``transition_to_fixedwing`` (``wait_until_fixedwing(5)``), then 20 s of
  fixed-wing flight;
* ``return_to_launch``: disarmed within 120 s, landed within 5 m of home, touched down at 3 m/s at
  most (not PX4's: a fall near home meets "within 5 m");
* altitude lost in each transition at most 5 m (the front one: from the command until 5 s after
  fixed-wing; the back one: from the start of the transition to multicopter until 5 s after it).

Run: ``python vtol_takeoff_transition_rtl.py [URL]`` (default ``udpin://0.0.0.0:14540``) against any
PX4-like autopilot, or ``vtol-sitl fly --vehicle V --autopilot px4|builtin|ardupilot --script THIS``
(ArduPilot: the kit's branch, sitl/missions/kit.py: the transition by CRUISE mode, within its own
Q_TRANS_FAIL). Times are the autopilot's (simulated seconds in lockstep).
"""
import sys

from sitl.missions.kit import run, vtol_case

TAKEOFF_ALT_M = 20.0
FW_FLIGHT_S = 20.0


def fly(v, verdict):
    with vtol_case(v, verdict, TAKEOFF_ALT_M) as (mon, _home):
        v.sleep(FW_FLIGHT_S)
        s = mon.last()
        verdict.figure("fixed-wing airspeed", s.airspeed_m_s if s else None, "m/s")


if __name__ == "__main__":
    sys.exit(run("vtol_takeoff_transition_rtl", fly))
