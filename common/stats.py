"""Percentiles of timing samples, reported the same way everywhere."""

from __future__ import annotations

import numpy as np

from .messages import LatencyPercentiles


def percentiles_us(samples_s: list[float]) -> LatencyPercentiles | None:
    """p50/p99/max of samples given in seconds, in microseconds (None when there are none)."""
    if not samples_s:
        return None
    arr = np.asarray(samples_s) * 1e6
    p50, p99 = np.percentile(arr, [50, 99])
    return LatencyPercentiles(p50=round(float(p50), 1), p99=round(float(p99), 1), max=round(float(arr.max()), 1))
