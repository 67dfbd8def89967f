"""µs per physics step of the tilt-wing at 1 kHz (RK4, ``vehicle.step(x, u, 1e-3, n)``), beside JSBSim's F450.

Run: ``python bench/bench_tiltwing.py``.  The tilt-wing flies a transition-like state (wing at 45 deg,
12 m/s, all rotors and surfaces active, so every code path runs); the best of several repeats is reported.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from jsbsim_ref import jsbsim_f450_step_us

from vehicle_models import state as S
from vehicle_models.tiltwing import Tiltwing


def tiltwing_step_us(n_steps: int = 200_000, repeats: int = 5) -> float:
    v = Tiltwing()
    u = v.command_vector({"wing_tilt": 0.5, "canard_tilt": 0.1, "flap": 0.1, "elevator": 0.05,
                          "aileron_left": 0.02, "aileron_right": -0.02, "rudder": 0.01,
                          "motor_1": 0.6, "motor_2": 0.6, "motor_3": 0.5, "motor_4": 0.5})
    x0 = v.initial_state(position_N=(0.0, 0.0, -100.0), velocity_N=(12.0, 0.0, 0.0))
    x0[S.I_ACT0:] = v.steady_actuator_states(u)
    x = x0.copy()
    v.step(x, u, 1e-3, 10)          # compile / load the cache
    best = float("inf")
    for _ in range(repeats):
        x = x0.copy()
        t0 = time.perf_counter()
        v.step(x, u, 1e-3, n_steps)
        best = min(best, time.perf_counter() - t0)
        if not np.all(np.isfinite(x)):
            raise RuntimeError("tilt-wing state went non-finite during the benchmark")
    return best / n_steps * 1e6


def main() -> None:
    us = tiltwing_step_us()
    print(f"tiltwing (multi-body, 9 bodies, 9 aero strips, 4 APC rotors): {us:.2f} us/step at 1000 Hz (RK4)")
    ref = jsbsim_f450_step_us()
    if ref is None:
        print("JSBSim F450: jsbsim not installed")
    else:
        print(f"JSBSim {ref['jsbsim_version']} F450: {ref['us_per_step']:.2f} us/step at {ref['rate_hz']:g} Hz")
        print(f"ratio tiltwing / F450: {us / ref['us_per_step']:.2f}")


if __name__ == "__main__":
    main()
