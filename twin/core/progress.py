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
