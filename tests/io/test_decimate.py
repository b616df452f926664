"""The recording's envelope decimation keeps every bucket's extremes: peaks survive, detail between them goes."""

from __future__ import annotations

import numpy as np

from twin.io.rerun.decimate import envelope_indices


def test_the_envelope_keeps_each_buckets_lowest_and_highest_sample_and_the_ends():
    t = np.arange(100_000) * 1e-6  # 0.1 s at 1 MHz
    rng = np.random.default_rng(3)
    v = rng.normal(size=t.size)
    v[31_337] = 50.0  # a one-sample spike (a landing)
    v[77_001] = -40.0
    keep = envelope_indices(t, v, rate_hz=1000.0)  # 100 buckets of 1000 samples
    assert keep is not None and np.all(np.diff(keep) > 0)
    assert {0, t.size - 1, 31_337, 77_001} <= set(keep.tolist())
    assert len(keep) <= 2 * 100 + 2
    for b in range(100):  # every bucket's own extremes, by an independent loop
        seg = slice(b * 1000, (b + 1) * 1000)
        lo, hi = b * 1000 + int(np.argmin(v[seg])), b * 1000 + int(np.argmax(v[seg]))
        assert lo in keep and hi in keep


def test_columns_keep_their_own_extremes_and_short_series_are_left_whole():
    t = np.arange(4000) * 1e-4
    v = np.column_stack([np.sin(2 * np.pi * 3 * t), np.cos(2 * np.pi * 3 * t)])
    keep = envelope_indices(t, v, rate_hz=10.0)
    assert keep is not None
    assert int(np.argmax(v[:, 0])) in keep and int(np.argmin(v[:, 1])) in keep
    assert envelope_indices(t, v, rate_hz=0.0) is None  # 0: every sample
    assert envelope_indices(t[:100], v[:100], rate_hz=2000.0) is None  # as many buckets as samples


def _by_sorting(t, v, rate_hz):
    """The envelope by sorting each column within its buckets (independent of the module's O(n) pass):
    a bucket's first row by value is its lowest, its last its highest (stable: the first of equal
    lows, the last of equal highs; NaN sorts last)."""
    bucket = np.floor(t * rate_hz).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, bucket[1:] != bucket[:-1]])
    ends = np.r_[starts[1:], len(t)] - 1
    keep = {0, len(t) - 1}
    for c in range(v.shape[1]):
        order = np.lexsort((v[:, c], bucket))
        keep |= set(order[starts].tolist()) | set(order[ends].tolist())
    return np.array(sorted(keep))


def test_the_envelope_is_that_of_sorting_each_bucket_ties_and_nans_included():
    rng = np.random.default_rng(11)
    t = np.sort(rng.uniform(0, 0.05, 60_000))  # uneven sampling: buckets of different sizes
    v = np.round(rng.normal(size=(t.size, 3)), 1)  # many ties
    v[rng.integers(0, t.size, 300), 1] = np.nan
    v[1000:1400, 2] = np.nan  # a whole bucket of NaN, and buckets with some
    for rate in (2000.0, 500.0):
        np.testing.assert_array_equal(envelope_indices(t, v, rate), _by_sorting(t, v, rate))
