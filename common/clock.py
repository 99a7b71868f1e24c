"""Pacing of the sim's real-time clock on absolute deadlines.

Deadline k is ``t0 + k · period / speed`` on the monotonic clock, so a late
step does not push every later step back (no drift), and lateness is measured
against where the step should have been. A step that starts more than one
period late is an overrun: counted, never silently absorbed.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from .stats import LatencySketch


class RealTimePacer:
    """Waits for successive absolute deadlines; ``now``/``sleep`` are injectable for tests."""

    def __init__(
        self,
        period_s: float,
        speed: float = 1.0,
        now: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if period_s <= 0 or speed <= 0:
            raise ValueError("period and speed must be positive")
        self.wall_period_s = period_s / speed
        self._now = now
        self._sleep = sleep
        self._t0 = now()
        self.tick = 0
        self.overruns = 0
        self.lateness = LatencySketch()  # fixed memory, however long the run

    def wait_next(self) -> float:
        """Sleep until the next deadline; return how late (s) we woke relative to it."""
        self.tick += 1
        deadline = self._t0 + self.tick * self.wall_period_s
        remaining = deadline - self._now()
        if remaining > 0:
            self._sleep(remaining)
        lateness = max(0.0, self._now() - deadline)
        if lateness > self.wall_period_s:
            self.overruns += 1
        self.lateness.add(lateness)
        return lateness
