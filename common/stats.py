"""Percentiles of timing and error samples, and the motion-quality conditions, reported the same way everywhere."""

from __future__ import annotations

import math

import numpy as np

from .messages import ErrorPercentiles, LatencyPercentiles


def error_percentiles(samples_m: list[float]) -> ErrorPercentiles | None:
    """p50/p95/max of errors in metres, to 0.1 mm (None when there are none)."""
    if not samples_m:
        return None
    arr = np.asarray(samples_m)
    p50, p95 = np.percentile(arr, [50, 95])
    return ErrorPercentiles(p50=round(float(p50), 4), p95=round(float(p95), 4), max=round(float(arr.max()), 4))


def percentiles_us(samples_s: list[float]) -> LatencyPercentiles | None:
    """p50/p99/max of samples given in seconds, in microseconds (None when there are none)."""
    if not samples_s:
        return None
    arr = np.asarray(samples_s) * 1e6
    p50, p99 = np.percentile(arr, [50, 99])
    return LatencyPercentiles(p50=round(float(p50), 1), p99=round(float(p99), 1), max=round(float(arr.max()), 1))


class LatencySketch:
    """Timing samples in fixed memory, for runs of any length: counts in bins 1 % apart from 1 µs to 100 s
    (about 1,850; below 1 µs is the first, beyond 100 s the last) and the exact largest sample. Its
    p50 and p99 are the middle of the bin the rank falls in: within 0.5 % of the samples' own."""

    LOW_S = 1e-6
    RATIO = 1.01
    BINS = math.ceil(math.log(1e8) / math.log(RATIO)) + 2

    def __init__(self) -> None:
        self._counts = [0] * self.BINS
        self._n = 0
        self._max = 0.0

    def __len__(self) -> int:
        return self._n

    def add(self, seconds: float) -> None:
        k = 0 if seconds <= self.LOW_S else min(self.BINS - 1, int(math.log(seconds / self.LOW_S) / _LOG_RATIO) + 1)
        self._counts[k] += 1
        self._n += 1
        self._max = max(self._max, seconds)

    def merge(self, other: LatencySketch) -> None:
        """Take ``other``'s samples too (a fleet's summary: every robot's)."""
        self._counts = [a + b for a, b in zip(self._counts, other._counts, strict=True)]
        self._n += other._n
        self._max = max(self._max, other._max)

    def clear(self) -> None:
        self.__init__()  # type: ignore[misc]

    def percentiles_us(self) -> LatencyPercentiles | None:
        """p50/p99/max in microseconds, as :func:`percentiles_us` reports them (None when empty)."""
        if not self._n:
            return None
        cumulative = np.cumsum(self._counts)
        p50, p99 = (min(self._value(int(np.searchsorted(cumulative, q * self._n))), self._max) for q in (0.5, 0.99))
        return LatencyPercentiles(p50=round(p50 * 1e6, 1), p99=round(p99 * 1e6, 1), max=round(self._max * 1e6, 1))

    def _value(self, k: int) -> float:
        """Bin k's middle (geometric), s."""
        return self.LOW_S if k == 0 else self.LOW_S * self.RATIO ** (k - 0.5)


_LOG_RATIO = math.log(LatencySketch.RATIO)


#: A stop to turn on the spot (issue 13's stop_turn_events): slower than this, turning faster than this,
#: farther than this from the goal (the final alignment at the goal is not one).
STOP_TURN_SPEED_MPS = 0.05
STOP_TURN_OMEGA_RAD_S = 1.0
STOP_TURN_AWAY_M = 0.3


def stop_turning(v_mps: float, omega_rad_s: float, goal_distance_m: float) -> bool:
    """|v| < 0.05 m/s with |ω| > 1 rad/s while more than 0.3 m from the goal."""
    return (
        abs(v_mps) < STOP_TURN_SPEED_MPS
        and abs(omega_rad_s) > STOP_TURN_OMEGA_RAD_S
        and goal_distance_m > STOP_TURN_AWAY_M
    )
