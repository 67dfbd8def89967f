"""The Python face of a vehicle: actuators, parameters, and its compiled physics.

A vehicle module provides three jitted functions of the same shape (python-control style):

* ``derivatives_into(t, x, u, params, dx)``: pure right-hand side ``dx = f(t, x, u)``;
* ``step_n(x, u, params, dt, n, t0)``: ``n`` RK4 steps in place;
* ``outputs(t, x, u, params)``: the ``OUT_*`` quantities of :mod:`vehicle_models.state`.

``u`` is the vector of normalised actuator commands in the order of ``Vehicle.actuators``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from . import state as S
from .contact import static_sink_m
from .frames import rot_b2n


@dataclass(frozen=True)
class Environment:
    """Gravity, air and wind; SI units, NED."""
    gravity_m_s2: float = 9.80665
    air_density_kg_m3: float | None = None   # None: ISA at the vehicle's altitude
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    home_alt_msl_m: float = 0.0

    def pack(self) -> np.ndarray:
        env = np.zeros(S.ENV_N)
        env[S.ENV_G] = self.gravity_m_s2
        env[S.ENV_RHO] = -1.0 if self.air_density_kg_m3 is None else self.air_density_kg_m3
        env[S.ENV_WIND:S.ENV_WIND + 3] = self.wind_ned_m_s
        env[S.ENV_ALT0] = self.home_alt_msl_m
        return env


class Vehicle:
    """Base class; a subclass sets the jitted functions and builds ``params`` from its file."""

    name: str = ""
    derivatives_into: Callable
    step_n_impl: Callable
    outputs_impl: Callable

    def __init__(self, path: Path, actuators: Sequence[S.Actuator], params: tuple,
                 mass_kg: float, contact_points_B: np.ndarray, contact_k_N_m: float):
        self.path = Path(path)
        self.actuators = tuple(actuators)
        self.params = params
        self.mass_kg = mass_kg
        self.contact_points_B = contact_points_B
        self.contact_k_N_m = contact_k_N_m
        self.n_states = S.n_states(len(self.actuators))
        self.set_environment(Environment())

    # --- environment -----------------------------------------------------------------------
    def set_environment(self, env: Environment) -> None:
        self.params[0][:S.ENV_N] = env.pack()

    @property
    def gravity_m_s2(self) -> float:
        return float(self.params[0][S.ENV_G])

    # --- actuators -------------------------------------------------------------------------
    @property
    def actuator_names(self) -> list[str]:
        return [a.name for a in self.actuators]

    def command_vector(self, commands: dict[str, float]) -> np.ndarray:
        """Normalised commands in actuator order; unnamed actuators get 0 (or cmd_min if > 0)."""
        u = np.array([max(a.cmd_min, 0.0) for a in self.actuators])
        index = {a.name: i for i, a in enumerate(self.actuators)}
        for k, v in commands.items():
            u[index[k]] = v
        return u

    def steady_actuator_states(self, u: np.ndarray) -> np.ndarray:
        """Physical actuator states that commands ``u`` settle to."""
        return np.array([a.scale * min(max(c, a.cmd_min), a.cmd_max)
                         for a, c in zip(self.actuators, u)])

    # --- physics ---------------------------------------------------------------------------
    def derivatives(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Pure ``dx/dt`` (a new array)."""
        dx = np.empty(self.n_states)
        type(self).derivatives_into(t, np.ascontiguousarray(x, dtype=float),
                                    np.ascontiguousarray(u, dtype=float), self.params, dx)
        return dx

    def step(self, x: np.ndarray, u: np.ndarray, dt: float, n: int = 1, t0: float = 0.0) -> None:
        """Advance ``x`` in place by ``n`` RK4 steps of ``dt`` seconds with commands held."""
        type(self).step_n_impl(x, u, self.params, dt, n, t0)

    def outputs(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return type(self).outputs_impl(t, x, u, self.params)

    # --- initial states --------------------------------------------------------------------
    def initial_state(self, position_N=(0.0, 0.0, 0.0), q_NB=(1.0, 0.0, 0.0, 0.0),
                      velocity_N=(0.0, 0.0, 0.0), rates_B=(0.0, 0.0, 0.0),
                      actuator_states: np.ndarray | None = None,
                      on_ground: bool = False) -> np.ndarray:
        x = np.zeros(self.n_states)
        x[S.POS] = position_N
        x[S.VEL] = velocity_N
        x[S.QUAT] = q_NB
        x[S.RATE] = rates_B
        if actuator_states is not None:
            x[S.I_ACT0:] = actuator_states
        if on_ground:
            self.place_on_ground(x)
        return x

    def place_on_ground(self, x: np.ndarray) -> None:
        """Set ``down`` so the vehicle rests at its static sink on the flat ground, at rest."""
        q = x[S.QUAT]
        downs = np.array([rot_b2n(*q, *p)[2] for p in self.contact_points_B])
        lowest = downs.max()
        n_touch = int(np.sum(downs > lowest - 1e-9))
        sink = static_sink_m(self.mass_kg, self.gravity_m_s2, self.contact_k_N_m, n_touch)
        x[2] = -lowest + sink
        x[S.VEL] = 0.0
        x[S.RATE] = 0.0

    def state_names(self) -> list[str]:
        return (["north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s",
                 "qw", "qx", "qy", "qz", "p_rad_s", "q_rad_s", "r_rad_s", "energy_mAh"]
                + [a.column for a in self.actuators])

