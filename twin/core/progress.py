"""Progress bars that appear only for work longer than a couple of seconds."""

from __future__ import annotations

import sys

from tqdm.auto import tqdm


def progress(total: float, desc: str, unit: str = "", enabled: bool = True, delay_s: float = 2.0):
    """A tqdm bar on stderr, shown only after ``delay_s`` seconds of work.

    Parameters
    ----------
    total : float
        Amount of work (e.g. simulated seconds or samples).
    desc : str
        Label shown in front of the bar.
    unit : str
        What the bar counts (e.g. ``"tick"``).
    delay_s : float
        The bar appears only after this much wall time (s).
    enabled : bool
        ``False`` gives a silent bar (same API).
    """
    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        disable=not enabled,
        delay=delay_s,
        file=sys.stderr,
        leave=False,
        dynamic_ncols=True,
    )


class UnitProgress:
    """A bar that counts whole units (e.g. controller ticks) while the work reports sub-units
    (e.g. 1 µs physics steps, ``per_unit`` of them per tick).

    The bar moves only by completed units and never passes its total: work that turns out
    longer than planned (an event window extended until the lever rests) raises the total.

    Parameters
    ----------
    bar : tqdm
        The bar (:func:`progress`), its total in units.
    per_unit : int
        Sub-units per unit.
    """

    def __init__(self, bar, per_unit: int):
        if not (isinstance(per_unit, int) and per_unit >= 1):
            raise ValueError(f"per_unit must be an integer >= 1, got {per_unit!r}")
        self.bar = bar
        self.per_unit = per_unit
        self.sub = 0
        self.shown = 0

    def update(self, n_sub: int) -> None:
        """``n_sub`` more sub-units done: the bar moves by the whole units completed (its total grows if passed).

        Parameters
        ----------
        n_sub : int
            Number of sub-units (e.g. physics steps) completed since the last call.
        """
        self.sub += int(n_sub)
        whole = self.sub // self.per_unit
        if self.bar.total is not None and whole > self.bar.total:
            self.bar.total = whole
        if whole > self.shown:
            self.bar.update(whole - self.shown)
            self.shown = whole

    def restart(self, n_sub: int) -> None:
        """The work starts over, ``n_sub`` sub-units in all (a pass that gave up for another): the bar
        is emptied and gets the new total in whole units.

        Parameters
        ----------
        n_sub : int
            Total number of sub-units of the new work.
        """
        self.sub = self.shown = 0
        self.bar.reset(total=-(-int(n_sub) // self.per_unit))

    def set_total(self, n_sub: int) -> None:
        """The work is ``n_sub`` sub-units in all (known only once planned): the total in whole units.

        The total is rounded up to whole units and never set below the units already shown.

        Parameters
        ----------
        n_sub : int
            Total number of sub-units of the work.
        """
        self.bar.total = max(-(-int(n_sub) // self.per_unit), self.shown)
        self.bar.refresh()
