"""Tilt-wing 0->30 m/s transition with the built-in controller: wall time of the whole 125 s run, gain build time.

Run: ``python bench/bench_transition.py``.  Prints (1) the time to build the trim corridor and the LQR gain
tables from nothing (a fresh cache directory; target < 60 s), (2) the wall time of the 125 s simulated
0->30 m/s run at 1 kHz physics / 250 Hz control with a warm gain cache (target >= 60x real time), the
physics alone for the same number of steps, and (3) the run's figures beside the paper's Table 2.
"""
from __future__ import annotations

import os
import tempfile
import time

import numpy as np

from sitl.control import tiltwing_ctrl as tc
from sitl.control.setpoints import Schedule
from vehicle_models.tiltwing import Tiltwing

SIM_S = 125.0
PHYSICS_HZ = 1000


def run(v, cor, t_sim=SIM_S):
    ctrl = tc.TiltwingController(v, Schedule(30.0), Schedule(100.0), Schedule(0.0), PHYSICS_HZ)
    x = cor["x"][0].copy()
    dt, n = 1.0 / PHYSICS_HZ, ctrl.period_steps
    steps = round(t_sim * PHYSICS_HZ)
    t0 = time.perf_counter()
    u = ctrl.reset(0, x)
    for k in range(0, steps, n):
        v.step(x, u, dt, n, k * dt)
        u = ctrl.update((k + n) * 1000, x)
    wall = time.perf_counter() - t0
    return wall, ctrl.stats(), x


def physics_only(v, cor, t_sim=SIM_S):
    x = cor["x"][0].copy()
    u = cor["u"][0].copy()
    t0 = time.perf_counter()
    for _ in range(round(t_sim * PHYSICS_HZ) // 4):
        v.step(x, u, 1e-3, 4)
    return time.perf_counter() - t0


def main() -> None:
    v = Tiltwing()
    v.step(v.initial_state(), np.zeros(11), 1e-3, 1)        # load the compiled physics
    with tempfile.TemporaryDirectory() as d:
        old = os.environ.get("VTOL_SITL_CACHE")
        os.environ["VTOL_SITL_CACHE"] = d
        t0 = time.perf_counter()
        cor, g = tc.build_tables(v)
        cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        cor, _g2 = tc.build_tables(v)
        warm = time.perf_counter() - t0
        if old is None:
            del os.environ["VTOL_SITL_CACHE"]
        else:
            os.environ["VTOL_SITL_CACHE"] = old
    tt, tl = g["build_times_s"]
    print(f"gain tables from nothing: {cold:.1f} s (trim corridor {tt:.1f} s, linearisation + LQR {tl:.1f} s, "
          f"211 points); warm cache load {warm * 1e3:.1f} ms; target < 60 s")
    run(v, cor, 2.0)                                           # warm up
    walls = []
    for _ in range(3):
        wall, st, _ = run(v, cor)
        walls.append(wall)
    wall = min(walls)
    phys = physics_only(v, cor)
    print(f"0->30 m/s, {SIM_S:.0f} s simulated at {PHYSICS_HZ} Hz physics / 250 Hz control: {wall:.2f} s wall "
          f"= {SIM_S / wall:.0f}x real time (target >= 60x); physics alone {phys:.2f} s, controller "
          f"{(wall - phys) / (SIM_S * 250) * 1e6:.1f} us/update")
    print(f"transition: {st['transition_time_s']} s (paper {st['paper_transition_time_s']:.0f}), "
          f"{st['horizontal_distance_m']} m (paper {st['paper_horizontal_distance_m']:.0f}), "
          f"{st['energy_mAh']} mAh (paper {st['paper_energy_mAh']:.0f}), max |altitude error| "
          f"{st['max_altitude_error_m']:.2f} m, cruise power {st['cruise_power_W']:.1f} W (paper 263.7)")


if __name__ == "__main__":
    main()
