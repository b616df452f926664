"""The garbage collector and a run's long-lived objects: the imported libraries' objects kept out of
its walks, and a process's exit without its last walk.

A run imports large libraries (SciPy, matplotlib, MuJoCo, python-control, Rerun): hundreds of
thousands of objects that live as long as the process. The collector's full collections walk all
of them, during the run and once more at the interpreter's exit, where that walk is most of the
time from a process's last line to its end. Both use :func:`gc.freeze`, the standard library's
mechanism for objects that outlive every collection:

* :func:`after_imports`, once a heavy library is imported: the objects alive then are moved out of
  the collector's walks (any garbage among them is never collected: import-time leftovers);
* :func:`register_quick_exit`: the same in an :mod:`atexit` hook, after every output is written
  and closed (Python does not promise to finalise the objects still alive at exit in any case).
"""

from __future__ import annotations

import gc

_REGISTERED: list[bool] = []  # the exit hook, once per process
_FROZEN_ONCE: list[bool] = []  # after the first run's own imports, once per process


def after_imports(once: bool = False) -> None:
    """Move the objects alive now (the imported libraries') out of the collector's walks.

    Parameters
    ----------
    once : bool
        Only the first time it is called so in this process (e.g. at every run's start: a process
        that runs many, a test suite, freezes its imports, not every run's leftovers).
    """
    if once:
        if _FROZEN_ONCE:
            return
        _FROZEN_ONCE.append(True)
    gc.freeze()


def skip_the_last_collection() -> None:
    """The :mod:`atexit` hook of :func:`register_quick_exit`: freeze the collector's objects."""
    gc.freeze()


def register_quick_exit() -> None:
    """Register :func:`skip_the_last_collection` at exit (once per process; later calls do nothing)."""
    if not _REGISTERED:
        import atexit

        atexit.register(skip_the_last_collection)
        _REGISTERED.append(True)
