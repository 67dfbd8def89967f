"""The one numba decorator of the physics code.

``error_model="numpy"``: a float division by zero gives inf/nan (caught by the run's finite-state
check) instead of a Python exception, which removes a branch from every division.

No fast-math: with LLVM's ``reassoc``/``contract``/``afn`` the tilt-wing's derivatives differed in
the last bits between a freshly compiled process and one that loaded numba's on-disk cache
(7e-14 m/s^2), enough for the trim-corridor solver to pick another branch, so a run on a fresh
machine did not reproduce a run on a warm one.  Strict IEEE costs 13 % (tailsitter 2.3 -> 2.6 µs
per step, tilt-wing 6.3 -> 7.1 µs) and makes results independent of the cache state.
"""
from __future__ import annotations

from numba import njit

FASTMATH = False   # see the module docstring


def jit(fn):
    """``numba.njit`` with the project's settings and an on-disk cache."""
    return njit(cache=True, error_model="numpy", fastmath=FASTMATH)(fn)


def jit_inline(fn):
    """As :func:`jit`, inlined into jitted callers at numba-IR level.

    For helpers that take arrays and run several times per right-hand side: an out-of-line call
    reference-counts every array argument (atomic operations), which measured ~150 ns per call
    of the tailsitter's force function, more than its arithmetic.
    """
    return njit(cache=True, error_model="numpy", fastmath=FASTMATH, inline="always")(fn)
