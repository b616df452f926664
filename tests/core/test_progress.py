"""Progress through a run's phases: fixed totals, fraction-driven bars, plain lines without a terminal."""

from __future__ import annotations

import io

import pytest

from twin.core.progress import FractionProgress, LogBar, Phase, progress


class FakeBar:
    def __init__(self, total):
        self.total, self.n, self.desc = total, 0, ""
        self.totals = [total]

    def update(self, k):
        assert k == int(k) and k > 0
        self.n += k

    def reset(self, total=None):  # tqdm.reset
        self.n = 0
        if total is not None:
            self.total = total
        self.totals.append(self.total)

    def set_description(self, desc):
        self.desc = desc

    def refresh(self):  # tqdm.refresh
        pass


def test_a_fraction_moves_the_bar_in_whole_units_never_back_never_past_its_total():
    bar = FakeBar(1000)
    p = FractionProgress(bar)
    p.fraction(25, 100)
    assert bar.n == 250
    p.fraction(30, 150)  # an extended window: more work known, the fraction done falls; the bar holds
    assert bar.n == 250
    p.fraction(149, 150)
    assert bar.n == 993
    p.fraction(500, 150)  # beyond the whole (rounding of the work's own count): capped
    assert bar.n == bar.total == 1000
    p.fraction(1, 0)  # nothing known: ignored
    assert bar.n == 1000 and bar.totals == [1000]


def test_restart_empties_the_bar_with_the_same_total_and_a_new_label():
    """A pass that gives up (event windows that would step more than the dense pass) restarts the bar."""
    bar = FakeBar(21)
    p = FractionProgress(bar)
    p.fraction(8, 10)
    assert bar.n == 16
    p.restart("lever pass (dense)")
    assert (bar.n, bar.total, bar.desc) == (0, 21, "lever pass (dense)")
    p.fraction(10, 10)
    assert bar.n == 21 and set(bar.totals) == {21}


def test_without_a_terminal_a_bar_writes_plain_lines_with_percent_and_eta():
    out = io.StringIO()
    bar = LogBar(200, "lever + contact pass", "tick", every_s=0.0, file=out)
    bar.update(50)
    bar.update(50)
    bar.close()
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert lines[0] == "lever + contact pass: started (200 tick)"
    assert lines[1].startswith("lever + contact pass: 25 % (50/200 tick), ETA ")
    assert lines[2].startswith("lever + contact pass: 50 % (100/200 tick), ETA ")
    assert lines[-1].startswith("lever + contact pass: done in ") and lines[-1].endswith(" s")


def test_a_phase_steps_its_items_completes_at_its_end_and_reports_its_wall_time(monkeypatch):
    out = io.StringIO()
    monkeypatch.setattr("twin.core.progress.sys.stderr", out)
    walls = []
    with Phase("exports", total=3, unit="file", on_end=walls.append) as ph:
        ph.step("image.gsf")
        ph.step("image.gwy")  # the first is done
        assert ph.bar.n == 1
    assert ph.bar.n == 3 and len(walls) == 1 and walls[0] >= 0
    lines = out.getvalue().splitlines()
    assert lines[0] == "exports: started (3 file)" and lines[-1].startswith("exports: done in ")


def test_a_silent_bar_has_the_same_interface():
    bar = progress(10, "x", "tick", enabled=False)
    with bar:
        bar.update(4)
        bar.reset(total=10)
        bar.set_description("y")
    assert bar.n == 0 and bar.total == 10


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_a_non_finite_fraction_is_ignored(bad):
    bar = FakeBar(10)
    FractionProgress(bar).fraction(bad, 10)
    assert bar.n == 0


def test_loading_a_dependency_is_a_phase_once_and_its_first_use_inside_it(monkeypatch, tmp_path):
    """load(): a module not imported yet is imported in a labelled phase, with its first use (``then``)
    inside; one imported already shows nothing and is not used again."""
    import sys

    from twin.core.progress import load

    (tmp_path / "afm_twin_heavy_dependency.py").write_text("USED = []\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "afm_twin_heavy_dependency", raising=False)
    out = io.StringIO()
    monkeypatch.setattr("twin.core.progress.sys.stderr", out)
    walls = []
    mod = load("afm_twin_heavy_dependency", "heavy-dependency", on_end=walls.append, then=lambda m: m.USED.append(1))
    assert mod.USED == [1] and len(walls) == 1
    lines = out.getvalue().splitlines()
    assert lines[0] == "loading heavy-dependency: started" and lines[-1].startswith(
        "loading heavy-dependency: done in "
    )
    again = load("afm_twin_heavy_dependency", "heavy-dependency", on_end=walls.append, then=lambda m: m.USED.append(2))
    assert again is mod and mod.USED == [1] and len(walls) == 1 and out.getvalue().splitlines() == lines


def test_the_quick_exit_freezes_the_collector_once_at_the_end(tmp_path):
    """twin.core.collector: nothing changes until the exit; there its hook (registered twice, harmless)
    runs before the hooks registered earlier and leaves the collector's objects frozen."""
    import subprocess
    import sys

    code = (
        "import atexit, gc\n"
        "atexit.register(lambda: print('frozen', gc.get_freeze_count() > 0))\n"  # runs last: after the hook
        "from twin.core import collector\n"
        "collector.register_quick_exit(); collector.register_quick_exit()\n"
        "print('collector running', gc.get_freeze_count() == 0)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["collector", "running", "True", "frozen", "True"]
