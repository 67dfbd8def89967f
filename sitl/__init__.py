"""vtol-sitl: headless runs, the PX4 lockstep bridge and launcher, the built-in controller and the
MAVSDK mission tooling, on top of ``vehicle_models``."""
