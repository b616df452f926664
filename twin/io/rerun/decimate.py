"""Envelope decimation of long scalar series for the recording: the viewer's plots keep their shape.

A 1 µs lever pass or a 20 kHz controller record has far more samples than a plot has pixels. The
recording keeps, in every time bucket of ``1 / rate_hz``, the samples where each column is lowest
and highest (and the series' first and last sample). Each kept row is a real sample at its own
time, so peaks, steps and ringing envelopes are drawn as they were; what goes is the detail
between them, which a screen cannot show at that zoom. This is the min/max (envelope)
decimation that oscilloscopes use for their display ("peak detect" acquisition).
"""

from __future__ import annotations

import numpy as np

#: default buckets per simulated second of a recorded scalar series (``--record-rate``; 0: every
#: sample): 2 kHz resolves the scan's own motion (67 buckets per cycle at 30 Hz) and keeps a
#: default imaging run's recording near 10 MB
RECORD_RATE_HZ = 2000.0


def envelope_indices(t_s: np.ndarray, values: np.ndarray, rate_hz: float) -> np.ndarray | None:
    """The rows to keep: per bucket of ``1 / rate_hz`` s, each column's lowest and highest sample.

    Parameters
    ----------
    t_s : array (n,)
        Non-decreasing sample times (s).
    values : array (n,) or (n, k)
        The series (any unit); NaN rows sort as highest.
    rate_hz : float
        Buckets per second; 0 or less keeps every row.

    Returns
    -------
    ndarray of int or None
        Sorted row indices, or None when decimation would keep half of the rows or more (rate 0,
        or fewer than four samples per bucket and column).
    """
    n = len(t_s)
    if rate_hz <= 0 or n < 4:
        return None
    bucket = np.floor(np.asarray(t_s, dtype=np.float64) * rate_hz).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, bucket[1:] != bucket[:-1]])
    v = np.asarray(values, dtype=np.float64).reshape(n, -1)
    if 4 * v.shape[1] * len(starts) >= n:  # it would keep half of the rows or more: keep them all
        return None
    keep = np.zeros(n, dtype=bool)
    keep[[0, n - 1]] = True
    for c in range(v.shape[1]):
        low, high = _bucket_extremes(v[:, c], starts)
        keep[low] = True
        keep[high] = True
    return np.flatnonzero(keep)


def _bucket_extremes(x: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per bucket (the runs that begin at ``starts``): the row of its lowest value (the first of
    equal ones) and of its highest (the last of equal ones; a NaN counts as highest), in O(n)."""
    n = len(x)
    counts = np.diff(np.r_[starts, n])
    nan = np.isnan(x)
    low_v = np.repeat(np.fmin.reduceat(x, starts), counts)  # NaN only where a bucket is all NaN
    high_v = np.repeat(np.maximum.reduceat(x, starts), counts)  # NaN where a bucket has one
    rows = np.arange(n)
    is_low = (x == low_v) | (nan & np.isnan(low_v))
    is_high = (x == high_v) | (nan & np.isnan(high_v))
    return (
        np.minimum.reduceat(np.where(is_low, rows, n), starts),
        np.maximum.reduceat(np.where(is_high, rows, -1), starts),
    )
