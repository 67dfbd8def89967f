"""Fixed-step classical Runge-Kutta (RK4) pieces shared by every vehicle's ``step_n``, and the
actuator saturation of their right-hand sides.

Numba cannot cache a function that takes another jitted function as an argument, so each vehicle
module writes its own four-stage loop around its own ``derivatives_into`` with these helpers.
The quaternion is renormalised after every step (the RK4 error drifts its norm by O(dt^5)).
"""
from __future__ import annotations

import math

import numpy as np
from .jit import jit

from .state import I_Q0


@jit
def stage(x: np.ndarray, k: np.ndarray, h: float, out: np.ndarray) -> None:
    """``out = x + h k``."""
    for i in range(x.size):
        out[i] = x[i] + h * k[i]


@jit
def finish(x: np.ndarray, k1: np.ndarray, k2: np.ndarray, k3: np.ndarray, k4: np.ndarray,
           dt: float) -> None:
    """``x += dt/6 (k1 + 2 k2 + 2 k3 + k4)``, then renormalise the quaternion."""
    h = dt / 6.0
    for i in range(x.size):
        x[i] += h * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i])
    n = math.sqrt(x[I_Q0] ** 2 + x[I_Q0 + 1] ** 2 + x[I_Q0 + 2] ** 2 + x[I_Q0 + 3] ** 2)
    for i in range(I_Q0, I_Q0 + 4):
        x[i] /= n


@jit
def clip(v: float, lo: float, hi: float) -> float:
    """``v`` limited to ``[lo, hi]`` (actuator saturation; a NaN stays NaN and is caught)."""
    return lo if v < lo else (hi if v > hi else v)
