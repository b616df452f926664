"""A run's figures drawn in a second process while the run writes its files.

Drawing a figure is Python code (matplotlib's tick and text layout) that holds the interpreter's
lock all along, so a thread cannot overlap it with the exports and the recording; a second
process can. On Linux the run forks one when its images and metrics are ready: the child shares
them as they are (copy-on-write, nothing is serialised), draws each figure, saves it atomically
(:func:`twin.io.atomic.atomic_save_figure`) and reports each finished file on a pipe, then ends
without running the parent's exit handlers (the recording stream's among them: a child never
touches the recording). Where ``fork`` is not available, or the child fails or is killed, the
parent draws what is missing itself: the figures are the same either way.
"""

from __future__ import annotations

import contextvars
import os
import signal
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Callable


@dataclass(frozen=True)
class FigureJob:
    """One figure of a run.

    Parameters
    ----------
    name : str
        Its file in the run folder, e.g. ``"image.png"``.
    make : callable
        ``make()`` draws it and returns the :class:`matplotlib.figure.Figure`.
    tight : bool
        Crop it to the drawn content (:func:`twin.io.atomic.atomic_save_figure`).
    """

    name: str
    make: Callable
    tight: bool = True


def can_fork() -> bool:
    """Whether figures can be drawn in a forked process here (Linux: a fork keeps the parent's
    libraries usable in the child; macOS's system frameworks do not promise that)."""
    return hasattr(os, "fork") and sys.platform.startswith("linux")


def save(job: FigureJob, path: Path) -> None:
    """Draw a figure and save it (PNG, atomically), then close it.

    Parameters
    ----------
    job : FigureJob
        The figure.
    path : pathlib.Path
        Its file.
    """
    import matplotlib.pyplot as plt

    from twin.io.atomic import atomic_save_figure

    fig = job.make()
    try:
        atomic_save_figure(fig, path, tight=job.tight)
    finally:
        plt.close(fig)


class FigureProcess:
    """The figures of a run drawn by a forked child (all but the last ``in_parent``) while the
    parent goes on: :meth:`start` forks it, :meth:`wait` collects the figures. Used as a context
    manager, a block that fails stops the child (:meth:`stop`).

    Parameters
    ----------
    jobs : list of FigureJob
        The figures, drawn in this order.
    folder : path-like
        The run folder they are saved into.
    fork : bool
        Draw them in a child process where :func:`can_fork`; ``False``: the parent draws them all
        in :meth:`wait`, with no second process.
    in_parent : int
        The last ``in_parent`` figures are drawn by the parent in :meth:`wait`, after its own
        work, to balance the two processes (a small figure, when the child's share would
        outlast the parent's work).
    """

    def __init__(self, jobs: list[FigureJob], folder, fork: bool = True, in_parent: int = 0):
        self.jobs = list(jobs)
        self.folder = Path(folder)
        self.fork = bool(fork) and can_fork()
        self.in_parent = min(max(0, int(in_parent)), len(self.jobs))
        self.pid: int | None = None
        self._pipe = None
        self.child_error: str | None = None

    def start(self) -> "FigureProcess":
        """Fork the child that draws the figures (nothing happens without ``fork``)."""
        in_child = self.jobs[: len(self.jobs) - self.in_parent]
        if not self.fork or not in_child:
            return self
        for stream in (sys.stdout, sys.stderr):  # nothing buffered is written twice
            stream.flush()
        read_fd, write_fd = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: draw, report, end
            os.close(read_fd)
            _child(in_child, self.folder, write_fd)
        os.close(write_fd)
        self.pid, self._pipe = pid, os.fdopen(read_fd, "r", encoding="utf-8")
        return self

    def wait(self, step: Callable[[str], None] | None = None) -> list[str]:
        """Draw the parent's share of the figures, then wait for each of the child's in turn (the
        parent draws those the child did not).

        Parameters
        ----------
        step : callable, optional
            ``step(name)`` as the figure ``name`` is started or waited for (a phase's step).

        Returns
        -------
        list of str
            The figures' names, all saved, in the order of the jobs.
        """
        n_child = len(self.jobs) - self.in_parent
        for job in self.jobs[n_child:]:
            if step is not None:
                step(job.name)
            save(job, self.folder / job.name)
        for job in self.jobs[:n_child]:
            if step is not None:
                step(job.name)
            if self._pipe is not None:
                line = self._pipe.readline()  # the child's report of this figure, or its end
                if line.rstrip("\n") == job.name:
                    continue
                if line.startswith("!"):
                    self.child_error = line[1:].strip()
                self._reap()
            save(job, self.folder / job.name)  # no child, or it stopped: drawn here
        self._reap()
        return [job.name for job in self.jobs]

    def stop(self) -> None:
        """End the child, if still running, without waiting for its figures (the run failed): a
        figure it was saving is discarded, none is left half-written."""
        if self.pid is not None:
            try:
                os.kill(self.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        self._reap()

    def _reap(self) -> None:
        if self._pipe is not None:
            self._pipe.close()
            self._pipe = None
        if self.pid is not None:
            os.waitpid(self.pid, 0)
            self.pid = None

    def __enter__(self) -> "FigureProcess":
        """The block in which the child may run (:meth:`start` it there): a block that fails stops it,
        one that ends without :meth:`wait` waits for the child to end."""
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is not None:
            self.stop()
        else:
            self._reap()
        return False


def _child(jobs: list[FigureJob], folder: Path, write_fd: int) -> None:
    """The forked child's whole life: each figure saved and reported (``name``), or the error
    (``!message``); then ``os._exit``, so that none of the parent's exit handlers, buffers or
    threads' state is touched."""
    code = 1
    try:
        signal.signal(signal.SIGTERM, _exit_on_signal)  # a stopped child discards its temporary file
        signal.signal(signal.SIGINT, _exit_on_signal)
        for job in jobs:
            # a fresh context: the parent's pending background writes (its threads are not in
            # the child) are not this process's; each file is synced and renamed here
            contextvars.Context().run(save, job, folder / job.name)
            os.write(write_fd, f"{job.name}\n".encode())
        code = 0
    except BaseException as exc:  # noqa: BLE001  (reported to the parent, which draws the rest)
        message = " ".join("".join(traceback.format_exception_only(type(exc), exc)).split())
        try:
            os.write(write_fd, f"!{message}\n".encode())
        except OSError:
            pass
    finally:
        os._exit(code)


def _exit_on_signal(signum, frame):
    raise SystemExit(128 + signum)
