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
        with FigureProcess(
            _jobs(**{"a.png": lambda: _figure(1), "b.png": lambda: _figure(2)}), folder, fork=fork
        ) as figures:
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

    with FigureProcess(
        _jobs(**{"a.png": make("a", 1), "b.png": make("b", 2), "c.png": make("c", 3)}), tmp_path, in_parent=1
    ) as figures:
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
