"""Event-driven lever pass (twin.sim.lever.events) against the dense 1 µs pass."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from twin.core.config import apply_overrides
from twin.core.errors import ConfigError
from twin.model.grating import TGQ1Grating
from twin.sim.lever.events import FLOOR, TOP, active_ticks, plan_windows, rest_states
from twin.sim.lever import lever_pass, reduced_contact_stage
from twin.core.parameters import StageConfig
from twin.model.stage import Stage

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)

CFG = StageConfig()


def _pair(u, **kw):
    start = Stage(CFG, "scanner")._static_position(u[0])
    dense = lever_pass(CFG, u, start_xy_um=start)
    events = lever_pass(CFG, u, start_xy_um=start, stepping="events", **kw)
    return dense, events


@pytest.mark.parametrize("angle", [90.0, 70.0])
def test_footprint_distance_of_known_points(angle):
    g = TGQ1Grating(dataclasses.replace(CFG.sample, wall_angle_deg=angle)).pillars
    half = g.base_side_um / 2  # 0.75 µm for boxes; + half the wall's run (20 nm / tan 70 deg = 7.28 nm) at 70 deg
    assert half == pytest.approx(0.75 + (0.0 if angle == 90 else 0.020 / math.tan(math.radians(70)) / 2), abs=1e-12)
    p = CFG.sample.period_um
    d = g.footprint_distance_um(
        np.array([0.0, half - 0.05, half + 0.05, p / 2, half + 0.05, 3.0]),
        np.array([0.0, 0.0, 0.0, p / 2, half + 0.05, 0.1]),
    )
    np.testing.assert_allclose(
        d,
        [-half, -0.05, 0.05, math.hypot(p / 2 - half, p / 2 - half), math.hypot(0.05, 0.05), -(half - 0.1)],
        atol=1e-12,
    )
    # beyond the patterned extent there is no pillar: the floor, no edge
    assert np.isinf(g.footprint_distance_um(np.array([CFG.sample.extent_um + 1.0]), np.array([0.0])))[0]


def test_rest_states_are_the_preload_and_the_step():
    st = reduced_contact_stage(CFG, 1.0)
    rest, drift = rest_states(st)
    floor_nm, top_nm = rest[FLOOR][0] * 1e3, rest[TOP][0] * 1e3
    # resting deflection = preload (20 nm) minus the contact penetration: < 0.1 nm at 4 nN, ~0.4 nm with the
    # default ambient-air adhesion's 27 nN on top (MuJoCo's soft law is nearly linear)
    pen = CFG.lever.preload_nm - floor_nm
    assert 0 < pen < 0.1 * (1 + st.pull_off_dmt_nN / 4.0)
    assert abs((top_nm - floor_nm) - CFG.sample.height_nm) < 0.1
    assert drift < 1e-6 and abs(rest[FLOOR][1]) < 1e-9 and abs(rest[TOP][1]) < 1e-9


@pytest.mark.parametrize("angle", [90.0, 70.0])
def test_a_parked_tip_needs_only_the_landing_window(angle):
    st = reduced_contact_stage(apply_overrides(CFG, {"sample.wall_angle_deg": angle}), 1.0)
    xy = np.zeros((400, 2))  # tip over the centre of the central pillar, 0.75 µm from any edge
    active, level = active_ticks(st, xy, 5.0)
    assert not active.any() and np.all(level == TOP)
    assert plan_windows(active, 1, 2, 4) == [[0, 3]]
    # reach sqrt(30^2 - 10^2) = 28.3 nm + 5 nm margin outside the footprint; inside, the wall's run
    # (0, or 7.28 nm at 70 deg) + 5 nm
    run_um = st.pillars.wall_run_um
    for d_um, expect in ((0.033, True), (0.034, False), (-0.004 - run_um, True), (-0.006 - run_um, False)):
        xy_edge = -np.array([[st.pillars.base_side_um / 2 + d_um, 0.0]] * 2)  # parked (no motion within the tick)
        assert active_ticks(st, xy_edge, 5.0)[0].tolist() == [expect] * 2, d_um


@pytest.mark.parametrize("f_hz", [30.0, 90.0])
def test_events_equal_the_dense_pass(f_hz, spiral_drive):
    """Windows + rest states reproduce every sample of the dense 1 µs pass."""
    u = spiral_drive(0.1, f_hz, 0.9, 3.0)
    dense, ev = _pair(u, threads=2)
    plan = ev.events
    d = np.abs(ev.deflection_nm - dense.deflection_nm)
    print(
        f"\n{f_hz:g} Hz: {len(plan.windows)} windows, {plan.stepped_fraction * 100:.1f} % of the steps stepped, "
        f"max |deflection diff| {d.max():.2g} nm, rms {np.sqrt(np.mean(d**2)):.2g} nm"
    )
    assert len(ev.t_s) == len(dense.t_s) and np.array_equal(ev.t_s, dense.t_s)
    assert plan.stepped_fraction < 0.3
    assert d.max() < 0.005 and np.sqrt(np.mean(d**2)) < 1e-4
    # the scanner: tip forces (~nN) move the 1 g tube by < 1e-3 nm in the dense pass
    assert np.max(np.abs(ev.true_um - dense.true_um)) * 1e3 < 0.005
    # and the deflection does show the grating (not a flat trace)
    assert np.ptp(ev.deflection_nm) > 19.0


def test_threads_and_batching_do_not_change_the_result(monkeypatch, spiral_drive):
    """Every window is stepped alone: 1 or 3 threads, any batch size, the same samples bit for bit."""
    import functools

    import twin.sim.lever.passes as le  # where lever_pass looks event_lever_pass up

    u = spiral_drive(0.05, 90.0, 1.2, 2.5)
    start = Stage(CFG, "scanner")._static_position(u[0])
    out, orig = [], le.event_lever_pass
    for threads, batch in ((1, 4), (3, 1), (2, 7)):
        monkeypatch.setattr(le, "event_lever_pass", functools.partial(orig, batch=batch))
        out.append(lever_pass(CFG, u, start_xy_um=start, stepping="events", threads=threads))
    assert len(out[0].events.windows) > 5
    assert out[1].events.padded_steps == out[1].events.stepped_steps < out[2].events.padded_steps  # batch applied
    for r in out[1:]:
        assert np.array_equal(r.t_s, out[0].t_s) and np.array_equal(r.true_um, out[0].true_um)
        assert np.array_equal(r.deflection_nm, out[0].deflection_nm)
        assert r.events.stepped_steps == out[0].events.stepped_steps and r.events.windows == out[0].events.windows


def test_fast_crossings_with_lift_off_extend_windows(spiral_drive):
    """At 3.4 mm/s the tip flies after up-steps; windows run until the lever rests again."""
    u = spiral_drive(0.03, 180.0, 3.0, 3.0)  # a circle: r = 3 µm
    dense, ev = _pair(u, threads=1, settle_nm=1e-4)
    assert dense.deflection_nm.max() > CFG.lever.preload_nm + CFG.sample.height_nm + 20  # it flies
    d = np.abs(ev.deflection_nm - dense.deflection_nm)
    # impacts on the sidewall amplify the < 1e-3 nm lateral difference; the trace agrees to 0.1 nm
    assert d.max() < 0.1 and np.sqrt(np.mean(d**2)) < 0.01
    # a window is extended until the lever is at rest (forced with a tight settle tolerance)
    start = Stage(CFG, "scanner")._static_position(u[0])
    tight = lever_pass(CFG, u, start_xy_um=start, stepping="events", settle_nm=1e-9)
    assert tight.events.extensions > 0
    assert np.max(np.abs(tight.deflection_nm - dense.deflection_nm)) < 0.1


def test_event_options_are_checked_before_running():
    u = np.zeros((10, 2))
    with pytest.raises(ConfigError, match="stepping"):
        lever_pass(CFG, u, stepping="sparse")
    with pytest.raises(ConfigError, match="settle_nm"):
        lever_pass(CFG, u, stepping="events", settle_nm=0.0)
    with pytest.raises(ConfigError, match="event_margin_nm"):
        lever_pass(CFG, u, stepping="events", event_margin_nm=-1.0)


def test_plan_windows_matches_a_plain_loop():
    """The vectorised window plan equals the obvious sequential merge (random masks)."""

    def plain(active, pre, post, gap, limit):
        act = np.asarray(active, bool).copy()
        act[0] = True
        out = []
        for k in np.flatnonzero(act):
            a, b = max(0, int(k) - pre), min(limit, int(k) + 1 + post)
            if out and a <= out[-1][1] + gap:
                out[-1][1] = max(out[-1][1], b)
            else:
                out.append([a, b])
        return [w for w in out if w[1] > w[0]] or [[0, min(1, limit)]]

    rng = np.random.default_rng(7)
    for _ in range(300):
        n = int(rng.integers(2, 60))
        act = rng.random(n) < rng.random()
        pre, post, gap = (int(v) for v in rng.integers(0, 3, 3))
        limit = n if rng.random() < 0.5 else n - 1
        assert plan_windows(act, pre, post, gap, limit) == plain(act, pre, post, gap, limit)
