"""Shared fixtures: stages and measured FRFs are expensive, so build them once per session."""

from __future__ import annotations

import os

# The suite runs one worker process per CPU (addopts ``-n logical``). OpenBLAS would start a thread
# per CPU in each worker, and its idle threads spin-wait on the CPU the other worker needs: one
# BLAS thread per process (the workers and the scripts they start inherit it) takes ~15 % off the
# suite's CPU time (measured: the whole suite back to back with and without). Set before any worker
# starts, so before numpy loads in it; a value the caller set is kept.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import pytest  # noqa: E402

from twin.core.parameters import StageConfig  # noqa: E402


@pytest.fixture(scope="session")
def scanner_stage():
    from twin.model.stage import Stage

    return Stage(StageConfig(), scene="scanner")


@pytest.fixture(scope="session")
def scanner_frf(scanner_stage):
    """Open-loop FRF of the scanner tier, 0.5 Hz lines over 10 Hz-2 kHz."""
    from twin.ident.stage_frf import measure_stage_frf

    return measure_stage_frf(scanner_stage, 10.0, 2000.0, period_s=2.0, settle_s=1.0)


@pytest.fixture(scope="session")
def spiral_drive():
    """``make(duration_s, f_hz, r0_um, r1_um)``: voltages (n, 2) at the default controller rate of a
    spiral whose radius grows linearly from r0 to r1 (the lever-pass tests' drive)."""
    import numpy as np

    fs = StageConfig().physics.fs_hz

    def make(duration_s, f_hz, r0_um, r1_um):
        n = int(duration_s * fs)
        t = np.arange(n) / fs
        r = r0_um + (r1_um - r0_um) * t / t[-1]
        return np.column_stack([r * np.cos(2 * np.pi * f_hz * t), r * np.sin(2 * np.pi * f_hz * t)])

    return make


def linear_tube(**overrides) -> StageConfig:
    """The default stage with the linear tube (:data:`twin.model.drive.LINEAR_TUBE`: for checks of
    what only a linear chain has, bit-identical replays, LTI references) and ``overrides``
    (``--set`` names)."""
    from twin.core.config import apply_overrides
    from twin.model.drive import LINEAR_TUBE

    return apply_overrides(StageConfig(), {**LINEAR_TUBE, **overrides})


def run_script(script, *args, cwd=None, timeout=None):
    """Run a scenario or example script's ``main(argv)`` in this process, as ``python SCRIPT ARGS``
    would run it in a new one, and return what :func:`subprocess.run` would
    (``returncode``, ``stdout``, ``stderr``, text).

    A new interpreter spends ~3 s importing numpy, SciPy, python-control, MuJoCo, Rerun and
    matplotlib before the script's first line; a test worker has them loaded already. The script's
    module is executed afresh each call (``runpy.run_path``), its ``SystemExit`` becomes the return
    code, and the working folder is changed for the call when ``cwd`` is given. Tests that need a
    process of their own (signals, a terminal, environment variables, a plugin that registers
    into a registry, the import cost itself) start one with :mod:`subprocess` instead.

    Parameters
    ----------
    script : path-like
        The script (it defines ``main(argv)``).
    *args : str
        Its command-line arguments.
    cwd : path-like, optional
        The working folder during the call.
    timeout : float, optional
        Accepted for the signature of :func:`subprocess.run`; not enforced (pytest's own timeout
        governs a test).
    """
    import contextlib
    import io
    import runpy
    import subprocess

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = runpy.run_path(str(script), run_name="__script__")["main"](argv)
            except SystemExit as exc:
                code = exc.code
    finally:
        os.chdir(here)
    if code is None:
        code = 0
    elif not isinstance(code, int):
        print(code, file=err)
        code = 1
    return subprocess.CompletedProcess([str(script), *argv], code, out.getvalue(), err.getvalue())


def the_error_line(stderr: str) -> str:
    """The one ``error: ...`` line of a refused run's stderr.

    Tests look for their own message, not for an otherwise empty stderr: other lines (a
    warning about an untested dependency version, say) may be there too.
    """
    lines = [ln for ln in stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, f"expected one 'error:' line in stderr, got {len(lines)}:\n{stderr}"
    assert "Traceback" not in stderr, stderr
    return lines[0]


# -- hygiene: no test leaves a process behind or changes the signal handlers -------------------
_SIGNALS = ("SIGINT", "SIGTERM")


@pytest.fixture(autouse=True)
def _signal_handlers_kept():
    """A test that changes the process's SIGINT/SIGTERM handling fails, and the handlers are put
    back: a child started later inherits an ignored signal (SIG_IGN survives ``exec``), so one
    leaked ``signal.signal`` breaks the Ctrl-C tests of every later test."""
    import signal

    before = {name: signal.getsignal(getattr(signal, name)) for name in _SIGNALS}
    yield
    changed = []
    for name, handler in before.items():
        if signal.getsignal(getattr(signal, name)) is not handler:
            changed.append(f"{name}: {handler!r} -> {signal.getsignal(getattr(signal, name))!r}")
            signal.signal(getattr(signal, name), handler)
    assert not changed, "the test changed the signal handlers and did not restore them: " + "; ".join(changed)


#: helpers of this interpreter itself, which end with it: multiprocessing's resource tracker
#: (started by the first process pool, e.g. a local Dask cluster; it exits when pytest does)
_OWN_HELPERS = ("multiprocessing.resource_tracker",)


def _descendants() -> dict[int, str]:
    """``{pid: command line}`` of this process's live (not zombie) descendants, but its own helpers."""
    import psutil

    out = {}
    for p in psutil.Process().children(recursive=True):
        try:
            cmd = " ".join(p.cmdline())
            if p.status() != psutil.STATUS_ZOMBIE and not any(h in cmd for h in _OWN_HELPERS):
                out[p.pid] = cmd[:200]
        except psutil.Error:
            pass
    return out


_FIRST_SEEN: dict[int, str] = {}


@pytest.fixture(scope="session", autouse=True)
def _no_process_left_behind():
    """The suite fails if a process that a test started is still running at its end.

    pytest becomes a child subreaper (Linux ``PR_SET_CHILD_SUBREAPER``), so a grandchild whose
    parent exited (``python -m rerun`` runs the ``rerun`` binary as its child) is re-parented
    here instead of to init, and is found. Left-over processes are named with the test after
    which they first showed, then killed."""
    import ctypes
    import sys

    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)  # PR_SET_CHILD_SUBREAPER
    before = set(_descendants())
    yield
    import time

    import psutil

    deadline = time.monotonic() + 5.0  # let processes that are shutting down finish
    left = {pid: cmd for pid, cmd in _descendants().items() if pid not in before}
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        left = {pid: cmd for pid, cmd in _descendants().items() if pid not in before}
    for pid in left:
        try:
            psutil.Process(pid).kill()
        except psutil.Error:
            pass
    assert not left, "processes left behind by the tests (killed now): " + "; ".join(
        f"pid {pid} `{cmd}` (first seen after {_FIRST_SEEN.get(pid, '?')})" for pid, cmd in left.items()
    )


@pytest.fixture(autouse=True)
def _note_new_processes(request):
    """Remember after which test each still-running child process first showed (for the message of
    :func:`_no_process_left_behind`)."""
    yield
    for pid in _descendants():
        _FIRST_SEEN.setdefault(pid, request.node.nodeid)
