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


class WallSchedule:
    """Wall-clock deadlines every ``period_s`` (pacing outside the physics; the simulation clock
    never reads it).

    ``next()`` advances the deadline by one period and returns it; ``late()`` is called when a
    deadline has passed: a lag under one period (a late wake-up) is made up by the next ones, so
    the pace holds on average; a longer one (the peer is slower than the pace) restarts the
    schedule from now, with no catch-up burst.  ``clock`` (seconds, monotonic) and ``sleep`` are
    injectable, so the rule is tested without a wall clock.
    """

    def __init__(self, clock=None, sleep=None):
        import time
        self.clock = clock or time.perf_counter
        self.sleep_fn = sleep or time.sleep
        self.deadline = 0.0

    def restart(self) -> float:
        self.deadline = self.clock()
        return self.deadline

    def next(self, period_s: float) -> float:
        self.deadline += period_s
        return self.deadline

    def remaining(self) -> float:
        return self.deadline - self.clock()

    def late(self, period_s: float) -> None:
        now = self.clock()
        if now - self.deadline > period_s:
            self.deadline = now

    def wait(self, period_s: float) -> None:
        """Advance one period and sleep until it (or apply :meth:`late`)."""
        self.next(period_s)
        left = self.remaining()
        if left > 0.0:
            self.sleep_fn(left)
        else:
            self.late(period_s)
