"""The figures drawn by a forked process while the run writes its files: the same files as drawn in the
process itself, and nothing lost or half-written when the child fails, is killed or is stopped."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from twin.io.figure_process import FigureJob, FigureProcess, can_fork

pytestmark = pytest.mark.skipif(not can_fork(), reason="figures are forked on Linux only")


def _figure(seed: int):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(3, 2))
    ax.imshow(np.random.default_rng(seed).normal(size=(40, 50)), origin="lower")
    ax.set_title(f"figure {seed}")
    return fig


def _jobs(**makes):
    return [FigureJob(name, make) for name, make in makes.items()]


def test_the_child_draws_the_same_files_as_the_parent(tmp_path):
    forked, here = tmp_path / "forked", tmp_path / "here"
    for folder, fork in ((forked, True), (here, False)):
        folder.mkdir()
        with FigureProcess(_jobs(**{"a.png": lambda: _figure(1), "b.png": lambda: _figure(2)}), folder,
                           fork=fork) as figures:
            figures.start()
            assert (figures.pid is not None) == fork  # a child only where asked
            names = figures.wait()
        assert names == ["a.png", "b.png"] and figures.child_error is None
    for name in ("a.png", "b.png"):
        assert (forked / name).read_bytes() == (here / name).read_bytes()
    assert sorted(p.name for p in forked.iterdir()) == ["a.png", "b.png"]  # no temporary file left


def test_the_last_figures_can_be_the_parents(tmp_path):
    drawn_here = []

    def make(name, seed):
        def draw():
            drawn_here.append(name)  # seen by this process only when it draws
            return _figure(seed)
        return draw

    with FigureProcess(_jobs(**{"a.png": make("a", 1), "b.png": make("b", 2), "c.png": make("c", 3)}), tmp_path,
                       in_parent=1) as figures:
        assert figures.start().wait() == ["a.png", "b.png", "c.png"]
    assert drawn_here == ["c"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png", "c.png"]


def test_a_child_that_fails_or_dies_leaves_the_figures_to_the_parent(tmp_path):
    parent = os.getpid()

    def fails_in_the_child():
        if os.getpid() != parent:
            raise RuntimeError("no display here")
        return _figure(3)

    def dies_in_the_child():
        if os.getpid() != parent:
            os.kill(os.getpid(), signal.SIGKILL)
        return _figure(4)

    with FigureProcess(_jobs(**{"c.png": fails_in_the_child}), tmp_path) as figures:
        assert figures.start().wait() == ["c.png"]
    assert "RuntimeError: no display here" in figures.child_error
    with FigureProcess(_jobs(**{"d.png": dies_in_the_child, "e.png": lambda: _figure(5)}), tmp_path) as figures:
        assert figures.start().wait() == ["d.png", "e.png"]
    assert all((tmp_path / n).stat().st_size > 0 for n in ("c.png", "d.png", "e.png"))


def test_a_figure_that_fails_everywhere_raises_in_the_parent(tmp_path):
    def broken():
        raise ValueError("a bug in the figure")

    with pytest.raises(ValueError, match="a bug in the figure"):
        with FigureProcess(_jobs(**{"f.png": broken}), tmp_path) as figures:
            figures.start().wait()
    assert list(tmp_path.iterdir()) == []


def test_a_failed_run_stops_the_child_and_leaves_no_half_written_file(tmp_path):
    def slow():
        time.sleep(30)  # still drawing when the run fails
        return _figure(6)

    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        with FigureProcess(_jobs(**{"g.png": slow}), tmp_path) as figures:
            pid = figures.start().pid
            raise KeyboardInterrupt
    assert time.perf_counter() - t0 < 10  # stopped, not waited for
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # reaped
    assert list(tmp_path.iterdir()) == []


def test_the_childs_first_value_reaches_the_parent(tmp_path):
    """``first`` runs in the child before its figures and its value (JSON data, NaN included)
    reaches the parent exactly; a ``first`` that fails in the child is computed by the parent."""
    parent = os.getpid()
    computed_in = []

    def metrics():
        computed_in.append(os.getpid())  # seen here only when the parent computes it
        return {"rms_nm": 1 / 3, "tilt": (np.float64(0.1), -2e-300), "none": None, "nan": float("nan")}

    with FigureProcess(_jobs(**{"a.png": lambda: _figure(1)}), tmp_path, first=metrics) as figures:
        got = figures.start().first_result()
        assert figures.wait() == ["a.png"]
    assert computed_in == []  # the child's
    assert got["rms_nm"] == 1 / 3 and got["tilt"] == [0.1, -2e-300] and got["none"] is None
    assert np.isnan(got["nan"])

    def fails_in_the_child():
        if os.getpid() != parent:
            raise RuntimeError("child only")
        return {"ok": True}

    with FigureProcess(_jobs(**{"b.png": lambda: _figure(2)}), tmp_path, first=fails_in_the_child) as figures:
        assert figures.start().first_result() == {"ok": True}
        assert figures.wait() == ["b.png"]
    assert "child only" in figures.child_error
    with FigureProcess(_jobs(**{"c.png": lambda: _figure(3)}), tmp_path, fork=False, first=metrics) as figures:
        assert figures.start().first_result()["rms_nm"] == 1 / 3 and computed_in == [parent]
