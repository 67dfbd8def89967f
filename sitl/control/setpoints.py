"""Setpoint schedules: a constant, or time/value pairs interpolated linearly and held at the ends."""
from __future__ import annotations

import bisect

import numpy as np


class Schedule:
    """``value(t_s)``: piecewise-linear through ``[[t0, v0], [t1, v1], ...]`` (times increasing).

    Evaluated on plain floats with ``bisect`` (about 0.5 µs a call against ~6 µs for
    ``np.interp`` on a scalar), since controllers call it every update.
    """

    def __init__(self, points: list[tuple[float, float]] | float):
        if isinstance(points, (int, float)):
            points = [(0.0, float(points))]
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
            raise ValueError("a number or a list of [time_s, value] pairs")
        if not np.all(np.isfinite(pts)):
            raise ValueError("finite numbers only")
        if np.any(np.diff(pts[:, 0]) <= 0.0):
            raise ValueError("times strictly increasing")
        self.t, self.v = pts[:, 0], pts[:, 1]
        self._t, self._v = self.t.tolist(), self.v.tolist()

    def value(self, t_s: float) -> float:
        ts, vs = self._t, self._v
        if t_s <= ts[0]:
            return vs[0]
        if t_s >= ts[-1]:
            return vs[-1]
        k = bisect.bisect_right(ts, t_s)
        return vs[k - 1] + (vs[k] - vs[k - 1]) * (t_s - ts[k - 1]) / (ts[k] - ts[k - 1])

    def segment_end(self, t_s: float) -> float:
        """The value the schedule is moving to at ``t_s``: the end of the segment ``t_s`` is in
        (the value itself before the first and after the last time)."""
        ts = self._t
        if t_s < ts[0] or t_s >= ts[-1]:
            return self.value(t_s)
        return self._v[bisect.bisect_right(ts, t_s)]

    @property
    def final(self) -> float:
        return self._v[-1]


class Live:
    """A setpoint that another object sets as it goes (the guidance layer of
    :mod:`sitl.autopilot`): ``value(t_s)`` is the last value ``set``, whatever ``t_s``."""

    def __init__(self, v: float = 0.0):
        self.v = float(v)

    def set(self, v: float) -> None:
        self.v = float(v)

    def value(self, t_s: float) -> float:
        return self.v

    def segment_end(self, t_s: float) -> float:
        return self.v

    @property
    def final(self) -> float:
        return self.v
