"""The quasi-static lever pass on any sample (twin.sim.lever.surface): its table against MuJoCo's
faces, its prediction against a signal made here, and its image against every step stepped, on a
sample made by independent code."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from twin.core.config import apply_overrides
from twin.core.errors import ConfigError
from twin.core.parameters import StageConfig
from twin.model.samples import with_sample
from twin.sim.lever.passes import lever_pass
from twin.sim.lever.replay import reduced_contact_stage
from twin.sim.lever.surface import surface_motion, surface_table

PIXEL_UM = 0.00085  # 0.85 nm


def _chains(n=160, seed=3):
    """Worm-like chains 2 nm high on a flat floor (random walks blurred: not the twin's code)."""
    rng = np.random.default_rng(seed)
    img = np.zeros((n, n))
    for _ in range(5):
        p, a = rng.uniform(0, n, 2), rng.uniform(0, 2 * math.pi)
        for _ in range(400):
            a += rng.normal(0, 0.08)
            p = p + 0.5 * np.array([math.cos(a), math.sin(a)])
            img[int(p[1]) % n, int(p[0]) % n] = 1.0
    img = gaussian_filter(img, 1.2)
    return 2.0 * img / img.max()


@pytest.fixture(scope="module")
def chain_cfg(tmp_path_factory):
    path = tmp_path_factory.mktemp("chains") / "chains.npy"
    np.save(path, _chains())
    return with_sample(StageConfig(), "heightmap", {"path": str(path), "size_um": 160 * PIXEL_UM})


def test_table_is_the_rest_on_the_grating_s_faces():
    """The table's flat face (the substrate, raised) against MuJoCo's rests on TGQ1's floor and top,
    which the pillar passes' own equilibrium table gives (a sample's faces, one contact each)."""
    from twin.sim.lever.quasistatic import equilibrium_table

    stage = reduced_contact_stage(StageConfig(), None)
    h, q = surface_table(stage, [0.0, 10.0, 20.0])
    d, q_pillars = equilibrium_table(stage, points=20)
    assert q[0] == pytest.approx(q_pillars[-1], abs=1e-6)  # the floor (beyond the reach)
    assert q[2] == pytest.approx(q_pillars[0], abs=1e-6)  # a top (inside the footprint)
    assert 0.99 < (q[2] - q[0]) / 20.0 < 1.0  # the lever follows the face, less the contact's compliance
    assert q[1] == pytest.approx(0.5 * (q[0] + q[2]), abs=1e-3)  # nearly linear


def test_predicted_lag_and_lift_off_of_a_sine():
    """h = A sin(w t): the lag |h''| / w0^2 peaks at A (w / w0)^2; the tip would leave the surface
    where h'' < -w0^2 p, i.e. once A w^2 > w0^2 p."""
    stage = reduced_contact_stage(StageConfig(), None)
    w0 = 2 * math.pi * stage.config.lever.f0_hz
    fs, f, A = 1e6, 2000.0, 5.0
    t = np.arange(20_000) / fs
    lag, peak, lift = surface_motion(stage, A * np.sin(2 * math.pi * f * t), fs)
    w = 2 * math.pi * f
    assert peak == pytest.approx(A * (w / w0) ** 2, rel=1e-3)
    assert lift == pytest.approx(A * w * w / (w0 * w0 * stage.config.lever.preload_nm), rel=1e-3)


@pytest.fixture(scope="module")
def chain_passes(chain_cfg, spiral_drive):
    u = spiral_drive(0.15, 10.0, 0.005, 0.03)
    auto = lever_pass(chain_cfg, u, u[0], stepping="auto")
    dense = lever_pass(chain_cfg, u, u[0], stepping="dense")
    one = lever_pass(chain_cfg, u, u[0], stepping="dense", contact="one")
    return auto, dense, one


def test_auto_takes_the_checked_quasi_static_pass_on_a_smooth_sample(chain_passes):
    auto, _, _ = chain_passes
    assert auto.stepping == "quasi-static" and auto.auto.stepping == "quasi-static"
    qs = auto.quasi_static
    assert qs.accepted and qs.windows_checked > 0 and qs.predicted_max_nm < 0.05
    assert qs.rms_scan_nm < qs.rms_tol_nm and qs.max_nm < qs.max_tol_nm


def test_the_quasi_static_image_is_the_dense_one_less_mujocos_contact_sharing(chain_passes):
    """Every step stepped (the probe on the dilated map) reads the chains high by MuJoCo's load
    sharing over prisms, which the pass's check measured on its own windows: the two images differ
    by that (floor: not at all), within one contact's indentation (0.415 nm)."""
    auto, dense, _ = chain_passes
    diff = (dense.deflection_nm - auto.deflection_nm)[200:]  # after the landing
    share = auto.quasi_static.contact_sharing_nm
    assert 0 < share < 0.415
    assert abs(float(np.mean(diff)) - share) < 0.1
    assert np.max(np.abs(diff)) < 0.415


def test_the_quasi_static_image_is_every_step_stepped_on_one_contact(chain_passes):
    """MuJoCo stepping every µs with the tip on one face, the tangent plane of the tip-convolved
    surface (contact='one'), against the quasi-static pass: what the pass leaves out is the
    lever's dynamics and the surface's tilt, within the pass's own rms tolerance (0.05 nm); the
    height field's prisms read high against it by the load they share."""
    auto, dense, one = chain_passes
    assert one.stepping == "dense" and one.complete
    diff = (one.deflection_nm - auto.deflection_nm)[200:]  # after the landing
    assert np.sqrt(np.mean(diff**2)) < 0.02 and np.max(np.abs(diff)) < 0.1
    prisms = (dense.deflection_nm - one.deflection_nm)[200:]
    assert float(np.mean(prisms)) == pytest.approx(auto.quasi_static.contact_sharing_nm, abs=0.1)


def test_one_contact_rests_where_the_table_does_on_a_flat_face(spiral_drive, tmp_path):
    """On a flat map the face is the floor itself: every step stepped on it reads the table's rest."""
    from twin.sim.lever.surface import surface_table

    np.save(tmp_path / "flat.npy", np.zeros((60, 60)))
    cfg = with_sample(StageConfig(), "heightmap", {"path": str(tmp_path / "flat.npy"), "size_um": 0.5})
    u = spiral_drive(0.02, 10.0, 0.005, 0.01)
    one = lever_pass(cfg, u, u[0], stepping="dense", contact="one")
    _, q = surface_table(reduced_contact_stage(cfg, None), [0.0, 1.0])
    rest = one.deflection_nm[len(one.deflection_nm) // 2 :]
    assert np.max(np.abs(rest - q[0])) < 2e-3


def test_one_contact_is_refused_where_it_does_not_step(chain_cfg, spiral_drive):
    u = spiral_drive(0.01, 10.0, 0.005, 0.01)
    with pytest.raises(ConfigError, match="contact='one' steps every µs"):
        lever_pass(chain_cfg, u, u[0], stepping="quasi-static", contact="one")
    with pytest.raises(ConfigError, match="contact must be one of"):
        lever_pass(chain_cfg, u, u[0], contact="single")


def test_steppings_that_do_not_apply_are_refused(chain_cfg, spiral_drive):
    u = spiral_drive(0.01, 10.0, 0.005, 0.01)
    second = apply_overrides(chain_cfg, {"lever.second_mode": True})
    with pytest.raises(ConfigError, match="quasi-static lever pass does not apply here: lever.second_mode"):
        lever_pass(second, u, u[0], stepping="quasi-static")
    with pytest.raises(ConfigError, match="events lever pass does not apply here: lever.second_mode"):
        lever_pass(second, u, u[0], stepping="events")
    res = lever_pass(second, u, u[0], stepping="auto")  # auto steps every µs instead, and says why
    assert res.stepping == "dense" and "second_mode" in res.auto.reason


def test_auto_steps_a_short_scan_densely(chain_cfg, spiral_drive):
    """A scan shorter than twice what the check costs is cheaper stepped than checked."""
    from twin.sim.lever.surface import surface_cost_steps

    u = spiral_drive(0.02, 10.0, 0.005, 0.01)
    res = lever_pass(chain_cfg, u, u[0], stepping="auto")
    stage = reduced_contact_stage(chain_cfg, None)
    assert (len(u) - 1) * stage.substeps < 2 * surface_cost_steps(stage)
    assert res.stepping == "dense" and "short scan" in res.auto.reason


def test_a_dense_pass_on_such_a_sample_predicts_its_wall_time_and_warns_when_long(chain_cfg, spiral_drive, monkeypatch):
    import twin.sim.lever.passes as passes

    u = spiral_drive(0.02, 10.0, 0.005, 0.01)
    res = lever_pass(chain_cfg, u, u[0], stepping="dense")
    assert res.predicted_wall_s is not None and res.predicted_wall_s > 0
    monkeypatch.setattr(passes, "DENSE_WARN_S", 0.0)
    with pytest.warns(RuntimeWarning, match="predicted .* min. Cut it with fewer curves"):
        lever_pass(chain_cfg, u, u[0], stepping="dense")
    box = lever_pass(StageConfig(), u, u[0], stepping="dense")
    assert box.predicted_wall_s is None  # the pillars' dense pass is not predicted


def test_event_windows_cover_each_run_of_lagging_samples():
    from twin.sim.lever.surface import LANDING_STEPS
    from twin.sim.lever.surface_events import EVENT_LAG_NM, EVENT_LEAD_STEPS, EVENT_TAIL_STEPS, event_windows

    every, n = 50, 400
    lag = np.zeros(n)
    lag[100:110] = 2 * EVENT_LAG_NM  # one run
    lag[200] = lag[205] = 2 * EVENT_LAG_NM  # two samples close enough to merge
    lag[10] = 2 * EVENT_LAG_NM  # in the landing: stepped there already
    w = event_windows(lag, every, n * every)
    assert w[0] == (100 * every - EVENT_LEAD_STEPS, 109 * every + EVENT_TAIL_STEPS)
    assert w[1] == (200 * every - EVENT_LEAD_STEPS, 205 * every + EVENT_TAIL_STEPS)
    assert len(w) == 2 and all(a % every == 0 and a >= LANDING_STEPS for a, _ in w)
    assert event_windows(np.zeros(n), every, n * every) == []


@pytest.fixture(scope="module")
def sharp_cfg(tmp_path_factory):
    """Sparse 10 nm squares on 2 nm pixels (plain numpy): edges the lever lags at 400 Hz."""
    y, x = np.mgrid[0:600, 0:600]
    path = tmp_path_factory.mktemp("sharp") / "squares.npy"
    np.save(path, 10.0 * ((np.sin(x / 25.0) * np.sin(y / 25.0)) > 0.9))
    return with_sample(StageConfig(), "heightmap", {"path": str(path), "size_um": 1.2})


def test_event_windows_step_the_lever_where_it_lags_on_one_contact(sharp_cfg, spiral_drive):
    """The surface's event pass against every step stepped on one contact: the windows are that
    pass where the lever lags, so the two agree to round-off there and to the quasi-static pass's
    own error elsewhere; the quasi-static pass alone misses the lever's dynamics at the edges."""
    u = spiral_drive(0.1, 400.0, 0.1, 0.25)
    ev = lever_pass(sharp_cfg, u, u[0], stepping="events")
    qs = lever_pass(sharp_cfg, u, u[0], stepping="quasi-static")
    one = lever_pass(sharp_cfg, u, u[0], stepping="dense", contact="one")
    chk = ev.quasi_static
    assert ev.stepping == "events" and chk.accepted and chk.event_windows > 0
    assert 0 < chk.event_steps < (len(u) - 1) * reduced_contact_stage(sharp_cfg, None).substeps  # not every step
    d_ev = (ev.deflection_nm - one.deflection_nm)[200:]
    d_qs = (qs.deflection_nm - one.deflection_nm)[200:]
    assert np.sqrt(np.mean(d_ev**2)) < 0.005 and np.max(np.abs(d_ev)) < 0.02
    assert np.max(np.abs(d_qs)) > 0.2  # the dynamics the windows step
    assert chk.seam_max_nm < 0.01


def test_auto_on_a_surface_chooses_by_the_predicted_lag_and_the_windows_cost():
    from twin.sim.lever.events import SETTLE_NM
    from twin.sim.lever.passes import WindowTolerances, surface_choice
    from twin.sim.lever.surface import SurfacePlan

    tol = WindowTolerances(SETTLE_NM, 2.0, 0.05, 1.0)

    def plan(lag, lift=0.0):
        return SurfacePlan(np.zeros((3, 2)), np.zeros(3), np.full(3, lag), lag, lift)

    assert surface_choice(plan(0.3), tol, 1000, 50_000, 1_000_000).stepping == "quasi-static"
    assert surface_choice(plan(2.0), tol, 1000, 50_000, 1_000_000).stepping == "events"
    assert surface_choice(plan(2.0), tol, 1000, 600_000, 1_000_000).stepping == "dense"
    lift = surface_choice(plan(0.1, lift=3.0), tol, 1000, 50_000, 1_000_000)
    assert lift.stepping == "events" and "leave the surface" in lift.reason


def test_the_surface_pass_names_itself_and_its_steps_before_it_steps(chain_cfg, spiral_drive):
    class Labels:
        def __init__(self):
            self.labels = []

        def restart(self, desc=None):
            self.labels.append(desc)

        def fraction(self, done, of):
            pass

    seen = Labels()
    u = spiral_drive(0.15, 10.0, 0.005, 0.03)
    res = lever_pass(chain_cfg, u, u[0], stepping="auto", progress=seen)
    assert res.stepping == "quasi-static"
    assert seen.labels and seen.labels[0].startswith("lever + contact pass (quasi-static on the surface: ~")
    steps = (len(u) - 1) * reduced_contact_stage(chain_cfg, None).substeps
    assert f"of the scan's {steps:,} steps" in seen.labels[0]


def test_a_window_that_reaches_the_next_steps_on_through_it(sharp_cfg, spiral_drive, monkeypatch):
    """Two windows that meet are one stepped window: the second does not restart from the table."""
    import twin.sim.lever.surface_events as events

    u = spiral_drive(0.02, 400.0, 0.1, 0.12)

    def run(windows):
        monkeypatch.setattr(events, "event_windows", lambda *a: windows)
        return lever_pass(sharp_cfg, u, u[0], stepping="events")

    two, one = run([(3000, 4000), (3500, 5000)]), run([(3000, 5000)])
    np.testing.assert_array_equal(two.deflection_nm, one.deflection_nm)
    assert two.quasi_static.event_steps == one.quasi_static.event_steps >= 2000
    assert two.quasi_static.event_windows == 2
