"""The latency sketch: percentiles within half a bin of the samples' own, in memory that does not grow."""

import numpy as np

from apfnav.common.stats import LatencySketch, percentiles_us


def test_the_sketch_s_percentiles_are_within_half_a_percent_of_the_samples_own():
    rng = np.random.default_rng(3)
    samples = np.concatenate([rng.lognormal(np.log(8e-4), 0.4, 30_000), rng.uniform(5e-3, 2e-2, 300)])
    sketch = LatencySketch()
    for value in samples:
        sketch.add(float(value))
    got, want = sketch.percentiles_us(), percentiles_us(list(samples))
    assert len(sketch) == len(samples) and got.max == want.max
    assert abs(got.p50 - want.p50) <= 0.006 * want.p50 and abs(got.p99 - want.p99) <= 0.006 * want.p99


def test_the_sketch_holds_the_same_counters_however_many_samples_and_merges_exactly():
    first, second, both = LatencySketch(), LatencySketch(), LatencySketch()
    size = len(first._counts)
    for k in range(50_000):
        value = 1e-4 * (1 + k % 97)
        (first if k % 3 else second).add(value)
        both.add(value)
    assert len(first._counts) == size
    first.merge(second)
    assert first.percentiles_us() == both.percentiles_us() and len(first) == 50_000


def test_the_sketch_keeps_samples_beyond_its_bins_and_says_nothing_when_empty():
    sketch = LatencySketch()
    assert sketch.percentiles_us() is None
    sketch.add(0.0)
    sketch.add(500.0)  # beyond 100 s: the last bin, and the exact max
    assert sketch.percentiles_us().max == 500e6
    sketch.clear()
    assert len(sketch) == 0 and sketch.percentiles_us() is None
