"""Progress through a run's phases: one labelled bar (or log line) at a time, on stderr.

On a terminal each phase is a tqdm bar, shown from the phase's start and cleared when it ends,
so the run's one-line summary prints on a clean line. Without a terminal (a pipe, a file, a
CI log) each phase writes plain lines instead of carriage-return updates: one when it starts,
one every :data:`LOG_EVERY_S` with its percentage and ETA, and one when it ends::

    lever + contact pass: started (170335 tick)
    lever + contact pass: 48 % (81763/170335 tick), ETA 1.1 s
    lever + contact pass: done in 2.1 s

A bar's total is fixed when it starts. Work whose size is not known in advance (an event
window extended until the lever rests) reports the fraction of it done
(:class:`FractionProgress`), which the bar shows in the unit of the whole (the scan's ticks),
never beyond its total.
"""

from __future__ import annotations

import importlib
import math
import sys
import time

from twin.core import collector

#: seconds between the plain progress lines written without a terminal
LOG_EVERY_S = 5.0


def stderr_is_terminal() -> bool:
    """Whether stderr is a terminal (bars) rather than a pipe or a file (plain lines)."""
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError):  # replaced or closed stream
        return False


def write_line(text: str, file=None) -> None:
    """A line of output (e.g. a scenario's table row) above the progress bars: on a terminal the bars
    are cleared, the line written and the bars drawn again (``tqdm.write``), so the two never mix.

    Parameters
    ----------
    text : str
        The line (no newline).
    file : file-like, optional
        Where it goes (default stdout).
    """
    out = sys.stdout if file is None else file
    if stderr_is_terminal():
        from tqdm import tqdm

        tqdm.write(text, file=out)
    else:
        print(text, file=out, flush=True)


class LogBar:
    """The plain-line form of a progress bar (no terminal): the subset of tqdm's interface the
    twin uses (``update``, ``total``, ``n``, ``reset``, ``refresh``, ``set_description``, ``close``,
    context manager).

    Parameters
    ----------
    total : float or None
        Amount of work, in ``unit``.
    desc : str
        The phase's label.
    unit : str
        What the bar counts.
    every_s : float
        Seconds between the progress lines (s).
    file : file-like
        Where the lines go (default stderr).
    """

    def __init__(self, total, desc: str, unit: str = "", every_s: float = LOG_EVERY_S, file=None):
        self.total, self.desc, self.unit, self.every_s = total, desc, unit, float(every_s)
        self.file = sys.stderr if file is None else file
        self.n = 0
        self.postfix = ""
        self.t0 = self.t_last = time.perf_counter()
        self.closed = False
        what = f" ({_count(total)} {unit})".rstrip() if total else ""
        self._line(f"started{what}")

    def _line(self, text: str) -> None:
        print(f"{self.desc}: {text}", file=self.file, flush=True)

    def update(self, n: float = 1) -> None:
        """More units done; a line when :attr:`every_s` has passed since the last one.

        Parameters
        ----------
        n : float
            Units done since the last call.
        """
        self.n += n
        now = time.perf_counter()
        if now - self.t_last >= self.every_s:
            self.t_last = now
            self._line(self.status(now))

    def status(self, now: float | None = None) -> str:
        """``"48 % (81763/170335 tick), ETA 1.1 s"`` (or the count alone without a total).

        Parameters
        ----------
        now : float, optional
            ``time.perf_counter()`` of the line (default now).
        """
        now = time.perf_counter() if now is None else now
        note = f" [{self.postfix}]" if self.postfix else ""
        if not self.total:
            return f"{_count(self.n)} {self.unit}".rstrip() + note
        frac = min(1.0, self.n / self.total)
        elapsed = now - self.t0
        eta = f", ETA {elapsed * (1 - frac) / frac:.1f} s" if frac > 0 else ""
        return f"{100 * frac:.0f} % ({_count(self.n)}/{_count(self.total)} {self.unit}){eta}{note}"

    def reset(self, total=None) -> None:
        """Start the count again (tqdm's ``reset``).

        Parameters
        ----------
        total : float, optional
            A new total (default: the same).
        """
        self.n = 0
        if total is not None:
            self.total = total
        self._line(f"restarted ({_count(self.total)} {self.unit})" if self.total else "restarted")

    def set_description(self, desc: str) -> None:
        """A new label (tqdm's ``set_description``).

        Parameters
        ----------
        desc : str
            The label.
        """
        self.desc = desc

    def set_postfix_str(self, text: str) -> None:
        """A note after the count (tqdm's ``set_postfix_str``), shown in the next progress line.

        Parameters
        ----------
        text : str
            The note (e.g. the run in progress).
        """
        self.postfix = text

    def write(self, text: str, file=None, end: str = "\n", nolock: bool = False) -> None:
        """A line of its own (tqdm's ``write``).

        Parameters
        ----------
        text : str
            The line.
        file : file-like, optional
            Where it goes (default the bar's stream).
        end : str
            Written after it.
        nolock : bool
            Unused (tqdm's signature).
        """
        print(text, file=file or getattr(self, "file", None) or sys.stderr, end=end, flush=True)

    def refresh(self) -> None:
        """Nothing to redraw (tqdm's ``refresh``)."""

    def close(self) -> None:
        """The phase's last line: ``done in 2.1 s``."""
        if not self.closed:
            self.closed = True
            self._line(f"done in {time.perf_counter() - self.t0:.1f} s")

    def stop(self) -> None:
        """The phase's last line when it failed or was interrupted: ``stopped after 2.1 s``."""
        if not self.closed:
            self.closed = True
            self._line(f"stopped after {time.perf_counter() - self.t0:.1f} s")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop() if exc[0] is not None else self.close()
        return False


class _SilentBar(LogBar):
    """A bar that shows nothing (``--no-progress``): the same interface."""

    def __init__(self, total, desc: str = "", unit: str = ""):
        self.total, self.desc, self.unit, self.n, self.closed, self.postfix = total, desc, unit, 0, False, ""

    def update(self, n: float = 1) -> None:
        self.n += n

    def reset(self, total=None) -> None:
        self.n = 0
        if total is not None:
            self.total = total

    def close(self) -> None:
        self.closed = True

    stop = close


def _count(x) -> str:
    return f"{x:g}" if isinstance(x, float) and not float(x).is_integer() else f"{int(x)}"


def progress(total: float | None, desc: str, unit: str = "", enabled: bool = True, bar_format: str | None = None):
    """A progress bar on stderr for one phase of a run: tqdm on a terminal, plain lines otherwise.

    Parameters
    ----------
    total : float or None
        Amount of work (e.g. ticks or files); fixed for the bar's life.
    desc : str
        The phase's label, shown in front of the bar.
    unit : str
        What the bar counts (e.g. ``"tick"``, the unit of ``summary.json``).
    enabled : bool
        ``False`` gives a silent bar (same interface).
    bar_format : str, optional
        tqdm's ``bar_format`` on a terminal (e.g. ``"{desc} ({elapsed})"`` for a phase without a count).
    """
    if not enabled:
        return _SilentBar(total, desc, unit)
    if not stderr_is_terminal():
        return LogBar(total, desc, unit)
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        file=sys.stderr,
        leave=False,
        dynamic_ncols=True,
        mininterval=0.2,
        bar_format=bar_format,
    )


def close_bar(bar, failed: bool = False) -> None:
    """Close a bar of :func:`progress`; one whose work failed or was stopped says so in a plain-text
    log (``stopped after ...``, :meth:`LogBar.stop`) rather than ``done``.

    Parameters
    ----------
    bar : tqdm or LogBar
        The bar.
    failed : bool
        Its work did not finish.
    """
    stop = getattr(bar, "stop", None) if failed else None
    (stop or bar.close)()


class Phase:
    """One labelled phase without a count of its own (mapping, figures, exports): a bar of
    ``total`` items shown at the phase's start and completed and cleared at its end.

    Use as a context manager; ``step(label)`` marks the start of the next item (e.g. the next file).

    Parameters
    ----------
    desc : str
        The phase's label.
    total : int
        Items in the phase (e.g. files to write); at least 1.
    unit : str
        What an item is.
    enabled : bool
        ``False``: silent.
    on_end : callable, optional
        ``on_end(wall_s)`` with the phase's wall time (s) when it ends.
    """

    def __init__(self, desc: str, total: int = 1, unit: str = "step", enabled: bool = True, on_end=None):
        self.desc, self.total, self.unit, self.enabled = desc, max(1, int(total)), unit, enabled
        self.on_end = on_end
        self.bar = None
        self.started = 0
        self.t0 = 0.0

    def __enter__(self) -> "Phase":
        self.t0 = time.perf_counter()
        single = self.total == 1 and self.unit == "step"  # no count to show: the label and the time
        self.bar = progress(
            None if single else self.total,
            self.desc,
            self.unit,
            enabled=self.enabled,
            bar_format="{desc} ({elapsed})" if single else None,
        )
        return self

    def step(self, label: str | None = None) -> None:
        """The next item starts (the one before is done).

        Parameters
        ----------
        label : str, optional
            The item's name (e.g. its file), joined to the phase's label while it runs.
        """
        if self.started and self.bar.total and self.bar.n < self.total:
            self.bar.update(1)
        self.started += 1
        if label is not None:
            self.bar.set_description(f"{self.desc}: {label}")

    def __exit__(self, *exc) -> bool:
        self.close(failed=exc[0] is not None)
        return False

    def close(self, failed: bool = False) -> None:
        """End the phase: its bar completed (unless it failed), its own label back, the bar closed,
        ``on_end`` told the wall time.

        Parameters
        ----------
        failed : bool
            The run stopped in it (:func:`close_bar`).
        """
        if not failed and self.bar.total and self.bar.n < self.total:
            self.bar.update(self.total - self.bar.n)
            self.bar.refresh()
        if self.started:  # a step's label joined the phase's: its own label for the last line
            self.bar.set_description(self.desc)
        close_bar(self.bar, failed)
        if self.on_end is not None:
            self.on_end(time.perf_counter() - self.t0)


def load(module: str, label: str | None = None, enabled: bool = True, on_end=None, then=None):
    """Import a heavy dependency where the run first needs it, as a labelled phase of its own
    (``loading <label>``); nothing is shown when it is imported already. Its objects are then kept
    out of the garbage collector's walks (:func:`twin.core.collector.after_imports`).

    Parameters
    ----------
    module : str
        The module to import, e.g. ``"control"``.
    label : str, optional
        Its name in the phase's label (default ``module``), e.g. the distribution ``python-control``.
    enabled : bool
        ``False``: silent.
    on_end : callable, optional
        ``on_end(wall_s)`` when the phase ends (not called when the module was imported already).
    then : callable, optional
        ``then(module)``, inside the phase: a first use through the library's public API that makes
        it import what it loads lazily (e.g. Rerun's first archetype).

    Returns
    -------
    module
        The imported module.
    """
    if module in sys.modules:
        return sys.modules[module]
    with Phase(f"loading {label or module}", enabled=enabled, on_end=on_end):
        mod = importlib.import_module(module)
        if then is not None:
            then(mod)
        collector.after_imports()  # its objects out of the collector's walks
    return mod


class FractionProgress:
    """A bar of fixed total (whole units, e.g. the scan's ticks) for work that reports the
    fraction of it done: the bar shows ``floor(fraction * total)`` units, never goes back and
    never passes its total.

    Work whose size grows while it runs (an event window extended until the lever rests) reports
    ``done / (done + remaining)``, so the bar slows instead of its total changing. Work that is
    replaced (a pass that gives up for dense stepping) starts the bar again with :meth:`restart`,
    the same total.

    Parameters
    ----------
    bar : tqdm-like
        The bar (:func:`progress`), its total in units.
    """

    def __init__(self, bar):
        self.bar = bar
        self.shown = 0
        self.total = int(bar.total)

    def fraction(self, done: float, of: float) -> None:
        """``done`` of ``of`` (any unit, e.g. physics steps) is done: the bar moves to that fraction.

        Parameters
        ----------
        done, of : float
            Work done and the whole work, as known now (``of`` > 0).
        """
        if not (of > 0 and math.isfinite(done) and math.isfinite(of)):
            return
        target = min(self.total, int(self.total * min(1.0, max(0.0, done / of))))
        if target > self.shown:
            self.bar.update(target - self.shown)
            self.shown = target
            if target == self.total:  # the finished bar shown, not its last throttled redraw
                self.bar.refresh()

    def restart(self, desc: str | None = None) -> None:
        """The work starts over (a pass that gave up for another): the bar is emptied, same total.

        Parameters
        ----------
        desc : str, optional
            A new label (e.g. the pass that took over).
        """
        self.shown = 0
        if desc is not None:  # first: a plain progress line of the restart names the new work
            self.bar.set_description(desc)
        self.bar.reset(total=self.total)
