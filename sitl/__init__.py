"""vtol-sitl: headless runs and (later) the PX4 lockstep bridge on top of ``vehicle_models``."""
