"""Quasi-static lever pass (twin.sim.lever.quasistatic) against the dense and event-driven passes."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from twin.core.config import apply_overrides
from twin.core.errors import ConfigError
from twin.imaging import ImagingConfig
from twin.sim.lever.events import FLOOR, TOP, contact_margin_nm, reach_nm, rest_states
from twin.sim.lever import lever_pass, reduced_contact_stage
from twin.sim.lever.quasistatic import equilibrium_table, verification_windows
from twin.core.parameters import StageConfig
from twin.model.stage import Stage

CFG = StageConfig()


@pytest.mark.parametrize("angle", [90.0, 70.0])
def test_equilibrium_table_ends_are_the_stepped_rest_states_and_it_follows_the_edge(angle):
    # without adhesion: the law below has the preload alone sinking the tip (adhesion: test_contact_passes.py)
    st = reduced_contact_stage(
        apply_overrides(CFG, {"sample.wall_angle_deg": angle, "contact.surface_energy_j_per_m2": 0.0}), 4.0
    )
    d_nm, q_nm = equilibrium_table(st)
    rest, drift = rest_states(st)
    # static solve (mj_forward, qacc = 0) and 2 ms of stepping agree on both faces
    assert abs(q_nm[0] - rest[TOP][0] * 1e3) < 1e-8 and abs(q_nm[-1] - rest[FLOOR][0] * 1e3) < 1e-8
    assert np.all(np.diff(d_nm) > 0) and np.all(np.diff(q_nm) <= 1e-9)  # higher towards the top
    # on the edge: the sphere on a line at height h, q_rigid = preload + h - R + R n_z, with MuJoCo's
    # linear soft contact sinking the tip along the tilted normal (n_z = sqrt(R^2 - d^2) / R) by
    # a depth proportional to the force: q = q_rigid / (1 + c / n_z^2), c from the floor
    # (q_floor = preload / (1 + c); the stepped step height is 19.94 nm, not 20). A 70 deg wall moves
    # that edge in by its run w and hides its face: the 30 nm sphere touches the face only above
    # R (1 - cos 70 deg) = 19.7 nm (its top 0.3 nm); lower, it already rests on the floor
    R, h, P = CFG.tip.radius_nm, CFG.sample.height_nm, CFG.lever.preload_nm
    w = st.pillars.wall_run_um * 1e3
    c = P / q_nm[-1] - 1.0
    assert 1e-3 < c < 1e-2
    for d in (1.0, 5.0, 10.0, 20.0, 25.0, 27.0):  # (near the reach the floor touches as well)
        nz = math.sqrt(R * R - d * d) / R
        assert abs(np.interp(d - w, d_nm, q_nm) - (P + h - R + R * nz) / (1 + c / nz**2)) < 0.01, d
    reach = reach_nm(st) + contact_margin_nm(st.model)
    assert np.interp(reach + 0.5, d_nm, q_nm) == pytest.approx(q_nm[-1], abs=1e-9)
    with pytest.raises(ConfigError, match="points"):
        equilibrium_table(st, points=3)


def test_verification_windows_take_the_landing_a_stride_and_the_fastest():
    wins = [[i * 100, i * 100 + 50] for i in range(50)]
    speed = np.zeros(50)
    speed[[7, 33]] = [5.0, 9.0]
    assert verification_windows(wins, speed, every=20, fastest=2) == [0, 7, 20, 33, 40]
    assert verification_windows(wins, speed, every=100, fastest=0) == [0]


def test_slow_scan_quasi_static_equals_the_dense_pass(spiral_drive):
    """~120 µm/s over the pillars (the paper's 5 Hz scan at r = 4 µm): the table is accepted and
    matches every 1 µs step of MuJoCo to far below the issue's 0.05 nm rms bar."""
    u = spiral_drive(0.25, 15.0, 0.8, 2.8)
    start = Stage(CFG, "scanner")._static_position(u[0])
    dense = lever_pass(CFG, u, start_xy_um=start, slices=4, threads=2)
    qs = lever_pass(CFG, u, start_xy_um=start, stepping="quasi-static", threads=2)
    ev = lever_pass(CFG, u, start_xy_um=start, stepping="events", threads=2)
    assert qs.stepping == "quasi-static" and qs.quasi_static.accepted
    chk = qs.quasi_static
    # (the windows end where their lever is linear again, twin.sim.lever.linear_lever: ~50 samples checked)
    assert chk.windows_total >= len(ev.events.windows) > chk.windows_checked >= 1 and chk.samples_checked > 40
    assert qs.events.stepped_steps < 0.8 * ev.events.stepped_steps  # most windows come from the table
    assert dense.deflection_nm.max() - dense.deflection_nm.min() > 15.0  # it crosses pillars
    d = np.abs(qs.deflection_nm - dense.deflection_nm)
    assert np.sqrt(np.mean(d**2)) < 0.01 and d.max() < 0.5
    np.testing.assert_allclose(qs.true_um, dense.true_um, atol=1e-5)  # µm: same replay (contact push < 0.01 nm)
    # the check's own estimate: below its bars, and of the order of the measured deviation (it steps the
    # fastest windows, whose samples are then exact, so its max may exceed the output's: 0.050 against
    # 0.013 nm with the default adhesion, measured)
    assert chk.max_nm < 0.1 and chk.rms_scan_nm < 0.01


def test_fast_scan_is_refused_and_falls_back_to_events(spiral_drive):
    """At 3.4 mm/s the tip flies after up-steps: the check sees it and steps every window."""
    u = spiral_drive(0.03, 180.0, 3.0, 3.0)  # a circle: r = 3 µm
    start = Stage(CFG, "scanner")._static_position(u[0])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        qs = lever_pass(CFG, u, start_xy_um=start, stepping="quasi-static", threads=2)
    assert any("quasi-statically" in str(w.message) for w in caught if issubclass(w.category, RuntimeWarning))
    ev = lever_pass(CFG, u, start_xy_um=start, stepping="events", threads=2)
    assert qs.stepping == "events" and not qs.quasi_static.accepted and qs.quasi_static.max_nm > 1.0
    assert np.array_equal(qs.deflection_nm, ev.deflection_nm) and np.array_equal(qs.true_um, ev.true_um)


def test_quasi_static_options_are_checked_before_running(spiral_drive):
    u = spiral_drive(0.01, 10.0, 1.0, 1.1)
    for kw, frag in (
        ({"quasi_static_rms_nm": 0.0}, "quasi_static_rms_nm"),
        ({"quasi_static_max_nm": float("nan")}, "quasi_static_max_nm"),
    ):
        with pytest.raises(ConfigError, match=frag):
            lever_pass(CFG, u, stepping="quasi-static", **kw)
    with pytest.raises(ConfigError, match="stepping must be one of auto, dense, events, quasi-static"):
        lever_pass(CFG, u, stepping="static")
    with pytest.raises(ConfigError, match="imaging.quasi_static_max_nm"):
        ImagingConfig(lever_stepping="quasi-static", quasi_static_max_nm=-1.0).validate()
    ImagingConfig(lever_stepping="quasi-static").validate()


def test_acquisition_faster_than_the_controller_reads_the_table_inside_ticks(spiral_drive):
    """At 100 kHz four of every five samples fall inside a tick: positions from the exact in-tick
    step maps, deflections from the table, as in the event-driven pass."""
    u = spiral_drive(0.06, 15.0, 1.6, 2.4)
    start = Stage(CFG, "scanner")._static_position(u[0])
    ev = lever_pass(CFG, u, start_xy_um=start, stepping="events", sample_hz=100_000.0, threads=2)
    qs = lever_pass(CFG, u, start_xy_um=start, stepping="quasi-static", sample_hz=100_000.0, threads=2)
    assert qs.stepping == "quasi-static" and len(qs.t_s) == len(ev.t_s) == 5 * (len(u) - 1) + 1
    np.testing.assert_array_equal(qs.t_s, ev.t_s)
    np.testing.assert_allclose(qs.true_um, ev.true_um, atol=1e-5)
    d = np.abs(qs.deflection_nm - ev.deflection_nm)
    assert ev.deflection_nm.max() - ev.deflection_nm.min() > 15.0 and np.sqrt(np.mean(d**2)) < 0.01 and d.max() < 0.5


def test_no_equilibrium_falls_back_to_events(monkeypatch, spiral_drive):
    """A table that cannot be built (no sign change of the lever's acceleration) warns and
    steps every window instead."""
    import twin.sim.lever.quasistatic as lq

    def no_table(stage, points=300):
        raise lq.NoEquilibrium("no static lever equilibrium (test)", 0.0)

    monkeypatch.setattr(lq, "equilibrium_table", no_table)
    u = spiral_drive(0.02, 15.0, 1.6, 1.8)
    start = Stage(CFG, "scanner")._static_position(u[0])
    with pytest.warns(RuntimeWarning, match="no static lever equilibrium"):
        qs = lever_pass(CFG, u, start_xy_um=start, stepping="quasi-static")
    ev = lever_pass(CFG, u, start_xy_um=start, stepping="events")
    assert qs.stepping == "events" and qs.quasi_static is None
    assert np.array_equal(qs.deflection_nm, ev.deflection_nm)
