"""Scan patterns: the paper's laws (CAV, CLV, raster), scan times, path lengths, the pattern
registry (where new patterns are added), and tracking metrics.

Public names: :class:`Trajectory`, :func:`make_trajectory` and :func:`sample_times` (what a
new pattern needs), :func:`register_pattern`, :func:`make_pattern`, :func:`pattern_names`,
:func:`get_pattern` (:mod:`twin.scan.registry`); the laws and closed forms are in
:mod:`twin.scan.patterns`.
"""

from twin.scan.patterns import Trajectory, make_trajectory, sample_times
from twin.scan.registry import (
    ENTRY_POINT_GROUP,
    Pattern,
    get_pattern,
    make_pattern,
    pattern_names,
    register_pattern,
    unregister_pattern,
)

__all__ = [
    "Trajectory",
    "make_trajectory",
    "sample_times",
    "register_pattern",
    "unregister_pattern",
    "make_pattern",
    "pattern_names",
    "get_pattern",
    "Pattern",
    "ENTRY_POINT_GROUP",
]
