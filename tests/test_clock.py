"""The real-time pacer keeps absolute deadlines and counts overruns."""

import pytest

from apfnav.common.clock import RealTimePacer


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def time(self):
        return self.now

    def sleep(self, seconds):
        self.now += seconds


def test_deadlines_are_absolute_so_a_late_step_does_not_shift_the_next():
    clock = FakeClock()
    pacer = RealTimePacer(0.02, speed=1.0, now=clock.time, sleep=clock.sleep)
    clock.now += 0.03  # step 1 took 30 ms: 10 ms late, less than a period, so no overrun
    assert pacer.wait_next() == pytest.approx(0.01)
    assert pacer.wait_next() == 0.0
    assert clock.now == pytest.approx(100.04)  # deadline 2, not 100.03 + 0.02
    assert pacer.overruns == 0
    clock.now += 0.05
    pacer.wait_next()
    assert pacer.overruns == 1


def test_speed_scales_the_wall_period():
    clock = FakeClock()
    pacer = RealTimePacer(0.02, speed=5.0, now=clock.time, sleep=clock.sleep)
    for _ in range(10):
        pacer.wait_next()
    assert clock.now == pytest.approx(100.04)


def test_nonpositive_period_or_speed_is_refused():
    with pytest.raises(ValueError):
        RealTimePacer(0.02, speed=0.0)
