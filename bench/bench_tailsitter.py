"""Benchmark: tailsitter physics step (open loop, 1 kHz) beside JSBSim's F450, same run.

    python bench/bench_tailsitter.py            # needs the 'bench' extra for the JSBSim figure

Prints µs per physics step, steps/s and real-time factor, the ratio to JSBSim's F450 step, and
the process-start-to-first-step time of a fresh interpreter (numba caches warm).
"""
from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from jsbsim_ref import jsbsim_f450_step_us  # noqa: E402
from vehicle_models.frames import euler_to_quat  # noqa: E402
from vehicle_models.tailsitter import Tailsitter  # noqa: E402

FIRST_STEP = """
import time, sys
t0 = time.perf_counter()
import numpy as np
from vehicle_models.tailsitter import Tailsitter
v = Tailsitter()
x = v.initial_state((0, 0, -100), (0.7071067811865476, 0, 0.7071067811865476, 0))
v.step(x, np.array([0.6, 0.6, 0.0, 0.0]), 1e-3, 1)
print(time.perf_counter() - t0)
"""


def tailsitter_step_us(n_steps: int = 200_000, repeats: int = 5) -> float:
    """Best-of-``repeats`` µs per RK4 step, hover-like flight with all aero active, 1 kHz."""
    v = Tailsitter()
    u = np.array([0.62, 0.6, 0.1, -0.1])
    best = math.inf
    for _ in range(repeats):
        x = v.initial_state((0.0, 0.0, -500.0), euler_to_quat(0.0, math.radians(80.0), 0.0),
                            (2.0, 0.0, 0.0), (0.0, 0.0, 0.0), v.steady_actuator_states(u))
        v.step(x, u, 1e-3, 10)
        t = time.perf_counter()
        v.step(x, u, 1e-3, n_steps)
        best = min(best, (time.perf_counter() - t) / n_steps * 1e6)
        assert np.isfinite(x).all()
    return best


def main() -> None:
    first = float(subprocess.run([sys.executable, "-c", FIRST_STEP], capture_output=True,
                                 text=True, check=True).stdout)          # also warms the cache
    first = min(first, float(subprocess.run([sys.executable, "-c", FIRST_STEP], capture_output=True,
                                            text=True, check=True).stdout))
    us = tailsitter_step_us()
    ref = jsbsim_f450_step_us(n_steps=20_000, rate_hz=1000.0)
    print("tailsitter, open loop, RK4 at 1000 Hz (numba):")
    print(f"  {us:8.3f} us/step   {1e6 / us:12,.0f} steps/s   real-time factor {1e3 / us:8.1f}x")
    print(f"  process start -> first step (warm cache): {first:.2f} s")
    if ref is None:
        print("  JSBSim F450: jsbsim not installed (pip install -e '.[bench]')")
        return
    f = ref["us_per_step"]
    print(f"JSBSim {ref['jsbsim_version']} F450 at {ref['rate_hz']:.0f} Hz: {f:8.3f} us/step "
          f"(real-time factor {1e3 / f:.1f}x)")
    print(f"  tailsitter / F450 step cost = {us / f:.3f} (target <= 0.2)")


if __name__ == "__main__":
    main()
