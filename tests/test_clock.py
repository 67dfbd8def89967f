"""The simulated clock and the wall-clock pacing rule, on an injected clock (no wall time)."""
import pytest

from sitl.clock import SimClock, WallSchedule


class FakeTime:
    def __init__(self):
        self.t = 100.0
        self.slept = []

    def clock(self):
        return self.t

    def sleep(self, s):
        self.slept.append(s)
        self.t += s


def _paced():
    ft = FakeTime()
    w = WallSchedule(ft.clock, ft.sleep)
    return ft, w, w.restart()


def test_sim_clock_is_exact_integer_microseconds():
    c = SimClock(1000)
    c.advance(3_600_000)                  # an hour of 1 ms steps: no drift
    assert c.t_us == 3_600_000_000 and c.t_s == 3600.0
    with pytest.raises(ValueError):
        SimClock(7)                        # 142857.14 µs is not whole


def test_pace_holds_on_average_when_wake_ups_are_late():
    ft, w, start = _paced()
    for k in range(100):
        w.wait(0.002)
        if k % 10 == 3:
            ft.t += 0.0015                 # a late wake-up, under one period
    # the lag is made up: 100 periods end within one lag of 100 x 2 ms
    assert ft.t - start == pytest.approx(0.2, abs=0.0016)
    assert w.deadline - start == pytest.approx(0.2)


def test_a_peer_slower_than_the_pace_restarts_the_schedule_without_a_burst():
    ft, w, _ = _paced()
    w.wait(0.002)
    ft.t += 0.050                          # the peer took 50 ms: 25 periods behind
    n_sleep = len(ft.slept)
    w.wait(0.002)                          # late: restarted from now, not 24 deadlines already past
    assert w.deadline == pytest.approx(ft.t)
    t0 = ft.t
    for _ in range(10):
        w.wait(0.002)
    assert len(ft.slept) == n_sleep + 10 and ft.t - t0 == pytest.approx(0.020)   # full periods again


def test_the_pace_never_runs_ahead():
    ft, w, start = _paced()
    for _ in range(50):
        w.wait(0.004)
    assert ft.t - start == pytest.approx(0.2) and min(ft.slept) > 0.0
