"""The one numba decorator of the physics code.

``error_model="numpy"``: a float division by zero gives inf/nan (caught by the run's finite-state
check) instead of a Python exception, which removes a branch from every division.  Fast-math
flags that keep IEEE semantics for NaN and inf (``nnan``/``ninf`` are *not* enabled, so a
diverging run is still detected) and are deterministic for a given build: contraction to FMA,
reassociation, reciprocal approximation, signed-zero freedom and approximate functions.
"""
from __future__ import annotations

from numba import njit

FASTMATH = {"contract", "reassoc", "arcp", "nsz", "afn"}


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
