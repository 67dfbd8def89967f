"""Actuator sources: whatever produces the vehicle's normalised commands.

The built-in controllers and (later) the MAVLink transports implement the same interface, so the
runner does not know who is flying.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np


class SourceError(Exception):
    """The actuator source cannot go on (e.g. the autopilot stopped answering): exit code 1."""


class SourceFinished(Exception):
    """The actuator source has ended the run as it should (e.g. the autopilot was shut down):
    the run is complete, exit code 0, and the message says why it ended."""


class ActuatorSource(Protocol):
    """Produces normalised actuator commands (vehicle actuator order).

    The runner calls ``reset`` once, then ``update`` every ``period_steps`` physics steps with
    the simulation time and state, ``finish(t_us)`` (if the source has it) when the run has
    completed, and ``close`` at the end whatever happened.  ``update`` and ``finish`` may raise
    :class:`SourceError` to fail the run (the log and summary are still written); ``update`` may
    raise :class:`SourceFinished` to end it early as a completed run.
    """

    #: update period in physics steps, or None for commands that never change
    period_steps: int | None

    def reset(self, t_us: int, x: np.ndarray) -> np.ndarray:
        """Commands at the start of the run."""

    def update(self, t_us: int, x: np.ndarray) -> np.ndarray:
        """Commands from now until the next update."""

    def close(self) -> None:
        """Release what the source holds (sockets, threads)."""

    def stats(self) -> dict:
        """Figures for the summary (counters, warnings)."""


class OpenLoop:
    """Fixed commands for the whole run."""

    period_steps = None

    def __init__(self, u: np.ndarray):
        self.u = np.asarray(u, dtype=float).copy()

    def reset(self, t_us: int, x: np.ndarray) -> np.ndarray:
        return self.u

    def update(self, t_us: int, x: np.ndarray) -> np.ndarray:
        return self.u

    def close(self) -> None:
        pass

    def stats(self) -> dict:
        return {}
