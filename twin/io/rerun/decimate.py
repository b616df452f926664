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
    ends = np.r_[starts[1:], n] - 1
    keep = [np.array([0, n - 1])]
    for c in range(v.shape[1]):
        order = np.lexsort((v[:, c], bucket))  # by bucket, then by value: a bucket's first = its min
        keep += [order[starts], order[ends]]
    return np.unique(np.concatenate(keep))
