"""Shared controller pieces: central-difference Jacobians, LQR, the gain cache, schedules."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.control import cache
from sitl.control.linear import jacobians, lqr
from sitl.control.setpoints import Schedule


def test_jacobians_match_closed_form():
    def f(x, u):   # pendulum with a torque and a drag term
        return np.array([x[1], -9.81 * math.sin(x[0]) - 0.3 * x[1] * abs(x[1]) + 2.0 * u[0]])
    x0, u0 = np.array([0.7, 1.5]), np.array([0.2])
    A, B = jacobians(f, x0, u0)
    np.testing.assert_allclose(A, [[0.0, 1.0], [-9.81 * math.cos(0.7), -0.6 * 1.5]], atol=1e-8)
    np.testing.assert_allclose(B, [[0.0], [2.0]], atol=1e-8)


def test_lqr_double_integrator_closed_form():
    # x1' = x2, x2' = u, Q = I, R = 1: K = [1, sqrt(3)], S = [[sqrt3, 1], [1, sqrt3]]
    K, S, E = lqr([[0, 1], [0, 0]], [[0], [1]], np.eye(2), [[1.0]])
    np.testing.assert_allclose(K, [[1.0, math.sqrt(3.0)]], atol=1e-10)
    np.testing.assert_allclose(S, [[math.sqrt(3.0), 1.0], [1.0, math.sqrt(3.0)]], atol=1e-10)
    assert np.all(E.real < 0)
    np.testing.assert_allclose(sorted(E.real), sorted(np.roots([1, math.sqrt(3.0), 1]).real), atol=1e-10)


def test_gain_cache_builds_once_and_rebuilds_on_change(tmp_path, monkeypatch):
    monkeypatch.setenv("VTOL_SITL_CACHE", str(tmp_path))
    calls = []

    def build():
        calls.append(1)
        return {"K": np.arange(6.0).reshape(2, 3)}
    params = (np.array([1.0, 2.0]), np.zeros((2, 2)))
    a, hit = cache.cached(params, {"q": 1}, "test", build)
    b, hit2 = cache.cached(params, {"q": 1}, "test", build)
    assert (hit, hit2) == (False, True) and len(calls) == 1
    np.testing.assert_array_equal(a["K"], b["K"])
    cache.cached((np.array([1.0, 2.0000001]), np.zeros((2, 2))), {"q": 1}, "test", build)
    cache.cached(params, {"q": 2}, "test", build)
    assert len(calls) == 3


def test_schedule_interpolates_and_holds():
    s = Schedule([[0.0, 0.0], [5.0, 30.0]])
    assert s.value(-1.0) == 0.0 and s.value(2.5) == 15.0 and s.value(99.0) == 30.0 and s.final == 30.0
    assert Schedule(100.0).value(7.0) == 100.0
    for bad in ([[1.0, 0.0], [1.0, 2.0]], [[0.0]], [[0.0, float("nan")]]):
        with pytest.raises(ValueError):
            Schedule(bad)
