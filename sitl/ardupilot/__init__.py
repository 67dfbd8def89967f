"""ArduPilot: everything that knows ArduPilot's SITL.

* :mod:`.json_link`: ArduPilot's JSON physics backend (``--model JSON``, its
  ``libraries/SITL/SIM_JSON.cpp``): the servo packet it sends (PWM), the one-line JSON state
  reply it parses, the PWM -> normalised command map, and :class:`~.json_link.JsonBridge`, the
  lockstep actuator source over UDP 9002 + 10 x instance;
* :mod:`.params`: ArduPilot parameter files and the vehicle's servo outputs they configure
  (``params/``: one file per vehicle and a common one, every value with its reason);
* :mod:`.launcher`: an ArduPlane SITL process for one flight (its directory, start, readiness,
  crash backtraces, stop);
* :mod:`.launch`: ``vtol-sitl fly --autopilot ardupilot``;
* ``scripts/``: Lua scripts a vehicle file names (the tilt-wing's front rotors in fixed-wing
  flight), and :mod:`.derive`: the physical figures that script rests on.

SI units and NED/FRD stop at this package's boundary; PWM microseconds and ArduPilot's wire
formats live only here.
"""
