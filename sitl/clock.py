"""The simulation clock: integer microseconds, the one owner of simulated time.

Integer time keeps long runs exact (``n * dt`` never drifts, and matches PX4's ``time_usec``);
seconds are derived only where physics needs them.
"""
from __future__ import annotations

US_PER_S = 1_000_000


class SimClock:
    """A monotonic simulated clock advancing in whole steps of ``dt_us``."""

    def __init__(self, rate_hz: int):
        if rate_hz <= 0 or US_PER_S % rate_hz:
            raise ValueError(f"rate {rate_hz} Hz does not give a whole number of microseconds per step")
        self.dt_us = US_PER_S // rate_hz
        self.step_index = 0

    @property
    def t_us(self) -> int:
        return self.step_index * self.dt_us

    @property
    def t_s(self) -> float:
        return self.t_us / US_PER_S

    @property
    def dt_s(self) -> float:
        return self.dt_us / US_PER_S

    def advance(self, n: int = 1) -> None:
        self.step_index += n
