"""The built-in autopilot: the reference controllers flown by a guidance layer behind a PX4-like
MAVLink endpoint, so that MAVSDK scripts and QGroundControl fly it as they fly PX4.

* :mod:`.guidance`: modes, VTOL and landed states, the tasks (take-off, hold, waypoints, loiter,
  transitions, return, landing) as a small state machine over the controllers' setpoints;
* :mod:`.mission`: the mission items it flies and the runner that flies them;
* :mod:`.params`: its parameters (PX4's names and units);
* :mod:`.endpoint`: the MAVLink vehicle (telemetry, commands, missions, parameters);
* :mod:`.source`: all of it as the runner's actuator source;
* :mod:`.launch`: ``vtol-sitl fly --autopilot builtin``.
* :mod:`.fuzz`: seeded hostile MAVLink traffic, for the endpoint's fuzz test and ``bench/bench_fuzz.py``.
"""
