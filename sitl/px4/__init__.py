"""PX4: everything that knows PX4.

* :mod:`.bridge`: the lockstep actuator source behind PX4's simulator MAVLink interface
  (``simulator_mavlink``): HIL_SENSOR / HIL_GPS / HIL_STATE_QUATERNION out, HIL_ACTUATOR_CONTROLS in;
* :mod:`.mavlink_io`: the one module with PX4's units and MAVLink 2 wire formats;
* :mod:`.launcher`: starting and stopping a PX4 SITL build for a run (working directory, airframe,
  home, speed factor, transport), watching its console for readiness and preflight failures;
* ``airframes/``: the project's PX4 airframe files, one per vehicle.

SI units and NED/FRD stop at this package's boundary.
"""
