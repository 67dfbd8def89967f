"""Setpoint schedules: a constant, or time/value pairs interpolated linearly and held at the ends."""
from __future__ import annotations

import numpy as np


class Schedule:
    """``value(t_s)``: piecewise-linear through ``[[t0, v0], [t1, v1], ...]`` (times increasing)."""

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

    def value(self, t_s: float) -> float:
        return float(np.interp(t_s, self.t, self.v))

    @property
    def final(self) -> float:
        return float(self.v[-1])
