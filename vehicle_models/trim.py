"""Steady-state (trim) solutions of a vehicle's equations of motion.

Generic: works for any :class:`vehicle_models.vehicle.Vehicle` through its public face
(``actuators``, ``steady_actuator_states``, ``initial_state``, ``derivatives``), so the trim sees
exactly the forces the simulation integrates (propeller inflow, slipstream drag on the strips in
the wake, rate damping, ...).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.optimize import least_squares

from . import state as S

__all__ = ["hover_trim"]


def hover_trim(vehicle, q_NB, commands_free: Sequence[str], altitude_m: float = 100.0,
               fixed: dict[str, float] | None = None
               ) -> tuple[np.ndarray, np.ndarray, float]:
    """Normalised commands that hold the vehicle still in the air at attitude ``q_NB``.

    The state is ``x(u)``: position ``[0, 0, -altitude_m]`` NED (``altitude_m`` above the NED
    origin, so the ISA density is that of ``home altitude + altitude_m`` unless the vehicle's
    :class:`~vehicle_models.vehicle.Environment` fixes it), velocity and body rates zero,
    attitude ``q_NB`` (normalised), actuator states at their steady state for the commands,
    ``vehicle.steady_actuator_states(u)``. The free commands ``u_f`` (named in
    ``commands_free``) solve, in the least-squares sense,

        r(u_f) = [ dv_N/dt ; dw_B/dt ] = [ dx[3:6] ; dx[10:13] ] = 0,

    i.e. ``R(q) F_B(x, u)/m + [0, 0, g] = 0`` and ``J^-1 (M_B - w x (J w + h)) = J^-1 M_B = 0``
    (``w = 0``), with ``dx = vehicle.derivatives(0, x(u), u)``; the other commands are those of
    ``fixed`` (default: ``vehicle.command_vector({})``, i.e. 0 or the actuator's minimum).
    Solved with :func:`scipy.optimize.least_squares` (trust-region reflective, the free commands
    bounded to their actuator ranges, 3-point finite-difference Jacobian, ``xtol = ftol = gtol =
    1e-15``) from the middle of each free command's range.

    Returns ``(u, x, residual)``: the full command vector (actuator order), the trimmed state
    and ``residual = |r(u_f)|_2`` (m/s^2 and rad/s^2 mixed). A residual that is not small means
    the free commands cannot hold that attitude (e.g. too little thrust, or a moment no free
    command can balance); the caller decides what is small enough.

    Example (the tailsitter, nose up, elevons at 0)::

        u, x, res = hover_trim(Tailsitter(), euler_to_quat(0, pi/2, 0), ["motor_left", "motor_right"])
    """
    names = vehicle.actuator_names
    index = {n: i for i, n in enumerate(names)}
    free = list(commands_free)
    fixed = dict(fixed or {})
    for n in free + list(fixed):
        if n not in index:
            raise ValueError(f"unknown actuator {n!r}; this vehicle has {', '.join(names)}")
    if not free:
        raise ValueError("hover_trim needs at least one free command")
    if len(set(free)) != len(free):
        raise ValueError(f"free commands named twice: {free}")
    both = set(free) & set(fixed)
    if both:
        raise ValueError(f"commands both free and fixed: {sorted(both)}")

    q = np.asarray(q_NB, dtype=float)
    q = q / np.linalg.norm(q)
    u0 = vehicle.command_vector(fixed)
    i_free = np.array([index[n] for n in free])
    lo = np.array([vehicle.actuators[i].cmd_min for i in i_free])
    hi = np.array([vehicle.actuators[i].cmd_max for i in i_free])

    def state_and_commands(uf: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = u0.copy()
        u[i_free] = uf
        x = vehicle.initial_state(position_N=(0.0, 0.0, -float(altitude_m)), q_NB=q,
                                  actuator_states=vehicle.steady_actuator_states(u))
        return u, x

    def residual(uf: np.ndarray) -> np.ndarray:
        u, x = state_and_commands(uf)
        dx = vehicle.derivatives(0.0, x, u)
        return np.concatenate((dx[S.VEL], dx[S.RATE]))

    sol = least_squares(residual, 0.5 * (lo + hi), bounds=(lo, hi), method="trf", jac="3-point",
                        xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
    u, x = state_and_commands(sol.x)
    return u, x, float(np.linalg.norm(residual(sol.x)))
