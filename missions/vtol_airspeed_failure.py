"""Airspeed sensor failure in fixed-wing flight (MAVSDK-Python 4.x): PX4's
``test_vtol_loiter_airspeed_failure``.

* take-off to 10 m (PX4's test), transition to fixed-wing, 10 s of fixed-wing flight;
* MAVSDK's Failure plugin: ``inject(SENSOR_AIRSPEED, WRONG, 0)`` (needs ``SYS_FAILURE_EN 1``, which
  PX4's SITL start script sets) must succeed; PX4's simulator interface then blocks the pitot
  (differential pressure ramped to 30 % over 1 s) and its airspeed selector must declare the
  airspeed invalid: ``fixedwing_metrics().airspeed_m_s`` not finite within 10 s;
* the vehicle keeps flying without it (altitude above 5 m), returns to launch and lands: disarmed
  within 120 s, within 5 m of home.

Run: ``python vtol_airspeed_failure.py [URL]`` or ``vtol-sitl fly --vehicle V --autopilot px4 --script THIS``.
"""
import math
import sys

from sitl.missions.kit import run, vtol_case

TAKEOFF_ALT_M = 10.0


def fly(v, verdict):
    from mavsdk.plugins.failure import FailureType, FailureUnit

    with vtol_case(v, verdict, TAKEOFF_ALT_M) as (mon, _home):
        v.sleep(10.0)
        before = v.telemetry.fixedwing_metrics().airspeed_m_s
        verdict.check("airspeed valid before the failure", math.isfinite(before) and before > 5.0, before,
                      unit="m/s")
        t_fail = v.time_s()
        verdict.event(t_fail, "inject airspeed failure (WRONG)")
        try:
            v.failure.inject(FailureUnit.SENSOR_AIRSPEED, FailureType.WRONG, 0)
            injected = "SUCCESS"
        except Exception as e:          # FailureError: DISABLED (SYS_FAILURE_EN 0), UNSUPPORTED, ...
            injected = getattr(getattr(e, "result", None), "name", str(e))
        verdict.check("failure injected", injected == "SUCCESS", injected, "SUCCESS")
        dt = v.wait(lambda: not math.isfinite(v.telemetry.fixedwing_metrics().airspeed_m_s), 30.0,
                    "airspeed invalid", since=t_fail)
        verdict.check("airspeed seen as invalid within 10 s", dt <= 10.0, dt, 10.0, "s")
        v.sleep(10.0)
        low = min((s.rel_alt_m for s in mon.since(t_fail)), default=math.nan)
        verdict.check("kept flying without airspeed (lowest height)", low > 5.0, low, 5.0, "m")


if __name__ == "__main__":
    sys.exit(run("vtol_airspeed_failure", fly))
