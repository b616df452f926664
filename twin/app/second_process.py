"""A second process for a run's output work (figures, image metrics) beside the run's own.

Matplotlib's Agg renderer holds the GIL while it draws, and so does most of the image metrics'
work, so a thread beside the exports gains nothing (measured on the paper-size imaging job:
exports and recording 1.4 s with the figures in a thread, against 1.3 s with the three in turn).
A second process runs them on the second CPU (measured there: the two images' metrics 0.29 s
side by side against 0.35 s in turn, as they share the machine's memory bandwidth). It is
started early (:meth:`SecondProcess.start`: a ``spawn`` child that imports what it will need
while the scan runs), is handed module-level functions and their arguments (pickled: images,
metrics, file names) and returns their results.

Where a second process cannot help or cannot start (one CPU, a platform without ``spawn``, a
child that dies), the work is done in the run's own process: a job's :meth:`Job.result` is its
result either way, and an error of the work itself is raised there, as it would be inline.
"""

from __future__ import annotations

import importlib
import os
import time
from pathlib import Path

from twin.io.atomic import atomic_save_figure

#: what the child imports when it starts (while the scan runs), before its first job: a module, or
#: ``module:function`` to call (a function that imports what its module loads where first needed)
CHILD_IMPORTS = ("matplotlib.pyplot", "twin.imaging.plots", "twin.imaging.metrics:import_dependencies")


def _prepare(modules) -> None:
    """The child's start: Ctrl-C is the parent's to handle (it waits for the job being done, then
    ends the child); matplotlib on Agg; ``modules`` imported (:data:`CHILD_IMPORTS`)."""
    import signal

    from twin.core import collector

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    collector.register_quick_exit()  # its exit, too, without the collector's last walk
    import matplotlib

    matplotlib.use("Agg")
    for name in modules:
        module, _, function = name.partition(":")
        mod = importlib.import_module(module)
        if function:
            getattr(mod, function)()
    collector.after_imports()  # the libraries' objects out of the collector's walks while it works


def _ready() -> int:
    """A first job: it makes the pool start its child now (a pool starts one on demand)."""
    return os.getpid()


def draw_and_save(path: str, make, args: tuple, kwargs: dict, tight: bool) -> float:
    """Draw one figure with ``make(*args, **kwargs)``, save it as PNG at ``path`` (atomically) and
    close it; returns the wall time it took (s).

    Parameters
    ----------
    path : str
        The PNG file.
    make : callable
        A module-level function that returns a :class:`matplotlib.figure.Figure`.
    args : tuple
        Its positional arguments.
    kwargs : dict
        Its keyword arguments.
    tight : bool
        As :func:`twin.io.atomic.atomic_save_figure`.
    """
    import matplotlib.pyplot as plt

    t0 = time.perf_counter()
    fig = make(*args, **kwargs)
    try:
        atomic_save_figure(fig, Path(path), tight=tight)
    finally:
        plt.close(fig)
    return time.perf_counter() - t0


class Job:
    """A piece of work given to :meth:`SecondProcess.submit`: done in the child, or here.

    Parameters
    ----------
    fn : callable
        A module-level function.
    args : tuple
        Its positional arguments.
    kwargs : dict
        Its keyword arguments.
    future : concurrent.futures.Future, optional
        The child's job; None: done here when its result is asked for.
    """

    def __init__(self, fn, args, kwargs, future=None):
        self.fn, self.args, self.kwargs, self.future = fn, args, kwargs, future
        self.in_child = future is not None

    def result(self):
        """The work's result. A job the child could not do (it died, or it could not take the
        arguments) is done here; the work's own errors are raised as they would be here."""
        if self.future is not None:
            from concurrent.futures.process import BrokenProcessPool
            from pickle import PicklingError

            try:
                return self.future.result()
            except (BrokenProcessPool, PicklingError, TypeError, AttributeError):  # not the work's fault
                self.in_child = False
        return self.fn(*self.args, **self.kwargs)


class SecondProcess:
    """A second process for output work (see the module docstring).

    Use :meth:`start` early, :meth:`submit` (or :meth:`draw`) for each piece of work,
    :meth:`no_more_jobs` after the last, :meth:`close` at the end (also on errors: it waits for
    the job being done and ends the child).
    """

    def __init__(self):
        self._pool = None

    def start(self, modules=CHILD_IMPORTS) -> bool:
        """Start the child (if this machine has a second CPU); returns whether it runs.

        Parameters
        ----------
        modules : tuple of str
            What it imports before its first job (as :data:`CHILD_IMPORTS`).
        """
        if self._pool is not None:
            return True
        if (os.cpu_count() or 1) < 2:
            return False
        try:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=_prepare,
                                             initargs=(tuple(modules),))
            self._pool.submit(_ready)
        except (OSError, ValueError, RuntimeError):  # no spawn here, no processes allowed: work here
            self._pool = None
            return False
        return True

    @property
    def running(self) -> bool:
        """Whether work goes to the child."""
        return self._pool is not None

    def submit(self, fn, *args, **kwargs) -> Job:
        """Give ``fn(*args, **kwargs)`` to the child if it runs (else it is done here, when its
        result is asked for).

        Parameters
        ----------
        fn : callable
            A module-level function (the child imports it by name).
        *args, **kwargs
            Its arguments (picklable: arrays, numbers, strings, dicts).
        """
        future = None
        if self._pool is not None:
            try:
                future = self._pool.submit(fn, *args, **kwargs)
            except RuntimeError:  # the pool broke (its child died) or was shut down
                self._pool = None
        return Job(fn, args, kwargs, future)

    def draw(self, path, make, args=(), kwargs=None, tight: bool = False) -> Job:
        """Draw and save one figure (:func:`draw_and_save`); the job's result is the drawing's wall
        time (s).

        Parameters
        ----------
        path : path-like
            The PNG file.
        make : callable
            A module-level function returning the figure.
        args : tuple
            Its positional arguments.
        kwargs : dict, optional
            Its keyword arguments.
        tight : bool
            As :func:`twin.io.atomic.atomic_save_figure`.
        """
        return self.submit(draw_and_save, str(path), make, tuple(args), dict(kwargs or {}), tight)

    def no_more_jobs(self) -> None:
        """No more work will come: the child ends on its own once its jobs are done (their results
        stay to be asked for), while the run goes on; later work is done here."""
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=False)

    def close(self) -> None:
        """End the child now (after the job it is doing, if any; the others are dropped)."""
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
