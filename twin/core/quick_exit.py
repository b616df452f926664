"""A process's exit without the garbage collector's last walk over every object.

At its exit the interpreter collects the objects still alive before it frees the modules; for a
process that has imported the twin's dependencies (SciPy, matplotlib, MuJoCo, python-control,
Rerun) that walk is most of the exit. :func:`register` freezes the collector's objects
(:func:`gc.freeze`) in an :mod:`atexit` hook, after every output is written and closed; Python
does not promise to finalise the objects still alive at exit in any case. Measured on this
project's 2-core machine: 0.34 s from a process's last line to its end with the last collection,
0.06 s without it.
"""

from __future__ import annotations

_REGISTERED: list[bool] = []  # once per process


def skip_the_last_collection() -> None:
    """The :mod:`atexit` hook: freeze the collector's objects."""
    import gc

    gc.freeze()


def register() -> None:
    """Register :func:`skip_the_last_collection` at exit (once per process; later calls do nothing)."""
    if not _REGISTERED:
        import atexit

        atexit.register(skip_the_last_collection)
        _REGISTERED.append(True)
