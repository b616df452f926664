"""twin.app.second_process: work done in a spawned child gives what it gives here; where the child
cannot do it (it died, the work cannot be pickled), it is done here; and the imaging run gives the
same outputs with it as without."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from PIL import Image

from twin.app.second_process import SecondProcess


def _square(x):  # module level: the child imports it by name
    return x * x


def _fails(x):
    raise ValueError(f"the work's own error {x}")


def _die_in_the_child():
    import multiprocessing

    if multiprocessing.parent_process() is not None:
        os._exit(7)  # the child dies without an answer
    return "done here"


@pytest.fixture
def child():
    sp = SecondProcess()
    if not sp.start(modules=()):
        pytest.skip("one CPU: no second process")
    yield sp
    sp.close()


def test_work_in_the_child_and_its_own_errors(child):
    job = child.submit(_square, 7)
    assert job.result() == 49 and job.in_child
    bad = child.submit(_fails, 3)
    with pytest.raises(ValueError, match="the work's own error 3"):
        bad.result()


def test_work_the_child_cannot_take_is_done_here(child):
    job = child.submit(lambda: "here")  # a lambda does not pickle
    assert job.result() == "here" and not job.in_child


def test_a_dead_child_leaves_its_work_to_this_process(child):
    dead = child.submit(_die_in_the_child)
    later = child.submit(_square, 3)
    assert dead.result() == "done here" and not dead.in_child
    assert later.result() == 9 and not later.in_child  # the pool is broken: done here
    assert child.submit(_square, 4).result() == 16


def test_no_more_jobs_lets_the_child_finish_its_own():
    sp = SecondProcess()
    if not sp.start(modules=()):
        pytest.skip("one CPU: no second process")
    jobs = [sp.submit(_square, k) for k in range(5)]
    sp.no_more_jobs()
    assert [j.result() for j in jobs] == [0, 1, 4, 9, 16] and all(j.in_child for j in jobs)
    assert not sp.running and sp.submit(_square, 5).result() == 25  # later work: here
    sp.close()


def test_without_a_start_everything_is_done_here():
    sp = SecondProcess()
    job = sp.submit(_square, 6)
    assert not sp.running and job.result() == 36 and not job.in_child


def test_the_imaging_run_gives_the_same_outputs_with_a_second_process(tmp_path, monkeypatch):
    """Quick scan, once with the second process (its tick threshold lowered to 0) and once without:
    the same summary metrics and pixel-identical figures."""
    from scenarios import imaging

    outs = {}
    for label, ticks in (("one", 10**12), ("two", 0)):
        monkeypatch.setattr(imaging, "SECOND_PROCESS_MIN_TICKS", ticks)
        out = tmp_path / label
        assert imaging.main(["--quick", "--out", str(out), "--no-progress", "--no-record", "--export", "none"]) == 0
        outs[label] = out
    one, two = (json.loads((outs[k] / "summary.json").read_text()) for k in ("one", "two"))
    assert one["quality"] == two["quality"] and one["height_rms_error_nm"] == two["height_rms_error_nm"]
    assert "figures (second process)" in two["wall_s_phases"] and "figures (second process)" not in one["wall_s_phases"]
    assert one["figures"] == two["figures"] == ["image.png", "image_planned.png"]
    for name in one["figures"]:
        a, b = (np.asarray(Image.open(outs[k] / name)) for k in ("one", "two"))
        assert a.shape == b.shape and np.array_equal(a, b), name
