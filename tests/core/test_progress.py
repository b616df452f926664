"""Progress bars count whole units and never pass their total."""

from __future__ import annotations

import pytest

from twin.core.progress import UnitProgress


class FakeBar:
    def __init__(self, total):
        self.total, self.n, self.refreshed = total, 0, 0

    def update(self, k):
        assert k == int(k) and k > 0
        self.n += k

    def refresh(self):
        self.refreshed += 1

    def reset(self, total=None):  # tqdm.reset
        self.n, self.total = 0, total


def test_whole_units_and_a_total_that_grows_instead_of_overflowing():
    bar = FakeBar(10)
    p = UnitProgress(bar, per_unit=50)
    p.set_total(199)  # 3.98 ticks of planned work -> 4 whole ticks
    assert bar.total == 4
    for _ in range(7):
        p.update(30)  # 210 steps: 4 whole ticks
        assert bar.n <= bar.total and isinstance(bar.n, int)
    assert bar.n == 4
    p.update(400)  # the work ran longer than planned (extended windows)
    assert bar.n == bar.total == 12
    with pytest.raises(ValueError):
        UnitProgress(bar, per_unit=0)


def test_restart_empties_the_bar_for_the_work_that_replaces_it():
    """A pass that gives up (event windows that would step more than the dense pass) restarts the bar for the other."""
    bar = FakeBar(10)
    p = UnitProgress(bar, per_unit=50)
    p.set_total(500)
    p.update(420)
    assert bar.n == 8
    p.restart(1050)  # the dense pass: 1050 steps = 21 whole ticks, from zero
    assert (bar.n, bar.total) == (0, 21)
    p.update(1050)
    assert bar.n == bar.total == 21
