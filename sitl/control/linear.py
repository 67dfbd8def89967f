"""Linearisation by central differences and LQR (python-control conventions).

``A, B = jacobians(f, x0, u0)`` with ``f(x, u) -> xdot`` a pure function (no side effects), and
``K, S, E = lqr(A, B, Q, R)``: gain ``u = -K x``, Riccati solution ``S`` of
``A^T S + S A - S B R^-1 B^T S + Q = 0`` (scipy's ``solve_continuous_are``), closed-loop poles
``E = eig(A - B K)``.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.linalg import solve_continuous_are


def jacobians(f: Callable[[np.ndarray, np.ndarray], np.ndarray], x0: np.ndarray, u0: np.ndarray,
              dx: np.ndarray | float = 1e-6, du: np.ndarray | float = 1e-6
              ) -> tuple[np.ndarray, np.ndarray]:
    """``A = df/dx``, ``B = df/du`` at ``(x0, u0)`` by central differences, step per component.

    Error O(h^2); ``dx``/``du`` are absolute steps (scalars or per-component arrays).
    """
    x0 = np.asarray(x0, dtype=float)
    u0 = np.asarray(u0, dtype=float)
    hx = np.broadcast_to(np.asarray(dx, dtype=float), x0.shape)
    hu = np.broadcast_to(np.asarray(du, dtype=float), u0.shape)
    f0 = np.asarray(f(x0, u0), dtype=float)
    A = np.empty((f0.size, x0.size))
    B = np.empty((f0.size, u0.size))
    for j in range(x0.size):
        e = np.zeros_like(x0)
        e[j] = hx[j]
        A[:, j] = (np.asarray(f(x0 + e, u0)) - np.asarray(f(x0 - e, u0))) / (2.0 * hx[j])
    for j in range(u0.size):
        e = np.zeros_like(u0)
        e[j] = hu[j]
        B[:, j] = (np.asarray(f(x0, u0 + e)) - np.asarray(f(x0, u0 - e))) / (2.0 * hu[j])
    return A, B


def lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous-time LQR: ``K = R^-1 B^T S``; returns ``(K, S, E)`` with ``E`` the closed-loop poles."""
    A, B, Q, R = (np.atleast_2d(np.asarray(m, dtype=float)) for m in (A, B, Q, R))
    S = solve_continuous_are(A, B, Q, R)
    K = np.linalg.solve(R, B.T @ S)
    E = np.linalg.eigvals(A - B @ K)
    return K, S, E
