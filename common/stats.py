"""Percentiles of timing and error samples, and the motion-quality conditions, reported the same way everywhere."""

from __future__ import annotations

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
