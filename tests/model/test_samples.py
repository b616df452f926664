"""The sample registry (twin.model.samples): the TGQ1 sample, configuration and
what a sample without box pillars gets from the lever pass."""

from __future__ import annotations

import dataclasses
import importlib.metadata
from dataclasses import dataclass

import mujoco
import numpy as np
import pytest

from twin.core.config import apply_overrides, param
from twin.core.errors import ConfigError, require_finite_positive
from twin.core.parameters import StageConfig, TGQ1Config
from twin.model import samples
from twin.model.grating import TGQ1Grating
from twin.model.stage import Stage


@dataclass
class FlatConfig:
    """A bare floor with one raised square (no lattice)."""

    side_um: float = param(2.0, "µm", "test", "choice")
    height_nm: float = param(15.0, "nm", "test", "choice")
    extent_um: float = param(10.5, "µm", "test", "choice")

    def validate(self):
        require_finite_positive("sample.side_um", self.side_um, "µm")
        require_finite_positive("sample.height_nm", self.height_nm, "nm")


class OneBlock:
    """One square block at the origin: a sample without ``pillars``."""

    name = "one-block"
    Config = FlatConfig

    def __init__(self, config):
        self.config = config

    @property
    def extent_um(self):
        return self.config.extent_um

    def add_to_spec(self, body, default_class):
        c = self.config
        g = body.add_geom(default=default_class)
        g.name, g.type = "block", mujoco.mjtGeom.mjGEOM_BOX
        g.size = [c.side_um / 2, c.side_um / 2, c.height_nm * 1e-3 / 2]
        g.pos = [0.0, 0.0, c.height_nm * 1e-3 / 2]
        return [g.name]

    def tip_height_nm(self, x_um, y_um, tip_radius_nm):
        h = self.config
        inside = (np.abs(np.asarray(x_um)) <= h.side_um / 2) & (np.abs(np.asarray(y_um)) <= h.side_um / 2)
        return np.where(inside, h.height_nm, 0.0)


@pytest.fixture()
def one_block():
    samples.register_sample("one-block", OneBlock, FlatConfig, replace=True)
    yield
    samples.unregister_sample("one-block")


def test_tgq1_is_the_default_sample_and_registered_like_any_other():
    cfg = StageConfig()
    assert isinstance(cfg.sample, TGQ1Config)
    assert samples.sample_name(cfg) == "tgq1" and "tgq1" in samples.sample_names()
    s = samples.build_sample(cfg)
    assert isinstance(s, TGQ1Grating) and isinstance(s, samples.Sample)
    # the paper's grating: 20 nm steps on a 3 µm period, 1.5 µm squares (paper Sec. VI-B)
    assert s.pillars.period_um == 3.0 and s.pillars.side_um == 1.5 and s.pillars.height_nm == 20.0
    assert samples.height_under_tip_nm(s, 0.0, 0.0) == 20.0  # a pillar at the origin
    assert samples.height_under_tip_nm(s, 1.5, 0.0) == 0.0  # the floor half a period away
    with pytest.raises(ConfigError, match="cannot be unregistered"):
        samples.unregister_sample("tgq1")


def test_the_stage_builds_the_samples_geometry_from_the_sample():
    # box pillars at 90 deg; square frustums (one shared convex mesh) below
    for angle in (90.0, 70.0):
        st = Stage(apply_overrides(StageConfig(), {"sample.wall_angle_deg": angle}), scene="lever")
        assert st.sample_geoms and all(n.startswith("pillar_") for n in st.sample_geoms)
        ids = [st.model.geom(n).id for n in st.sample_geoms]
        m = st.model
        if angle == 90.0:  # each pillar a box of the sample_surface class, 20 nm high
            assert np.all(m.geom_type[ids] == mujoco.mjtGeom.mjGEOM_BOX) and m.nmesh == 0
            assert np.allclose(m.geom_size[ids, 2], 0.010)
        else:  # the mesh's vertices, in the world: footprint at z = 0, top at 20 nm, the sides MuJoCo keeps
            assert np.all(m.geom_type[ids] == mujoco.mjtGeom.mjGEOM_MESH) and m.nmesh == 1
            d = mujoco.MjData(m)
            mujoco.mj_forward(m, d)
            g = ids[0]
            v = m.mesh_vert[m.mesh_vertadr[0] : m.mesh_vertadr[0] + m.mesh_vertnum[0]]
            world = v @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
            local = world - world.mean(axis=0) * np.array([1, 1, 0])
            assert np.allclose(np.sort(np.unique(np.round(local[:, 2], 9))), [0.0, 0.020], atol=1e-9)
            bottom, top = np.abs(local[local[:, 2] < 0.01, :2]), np.abs(local[local[:, 2] > 0.01, :2])
            assert np.allclose(bottom, st.pillars.base_side_um / 2) and np.allclose(top, st.pillars.top_side_um / 2)
            assert st.pillars.top_side_um < 1.5 < st.pillars.base_side_um
        assert np.allclose(np.sort(np.unique(np.round(m.geom_pos[ids, 0], 9))), st.pillars.centres_um()[:7, 0])


def test_sample_parameters_come_from_set_sample(one_block):
    cfg = apply_overrides(StageConfig(), {"sample.period_um": 2.5})
    assert samples.build_sample(cfg).pillars.period_um == 2.5
    with pytest.raises(ConfigError, match="renamed to 'sample'"):
        apply_overrides(StageConfig(), {"grating.period_um": 2.5})
    other = samples.with_sample(StageConfig(), "one-block", {"height_nm": 12.0})
    assert isinstance(other.sample, FlatConfig) and other.sample.height_nm == 12.0
    assert samples.sample_name(other) == "one-block"
    with pytest.raises(ConfigError, match="sample.height_nm"):
        samples.with_sample(StageConfig(), "one-block", {"height_nm": -1.0})
    with pytest.raises(ConfigError, match="no parameter|unknown configuration parameter 'sample.period_um'"):
        samples.with_sample(StageConfig(), "one-block", {"period_um": 3.0})
    with pytest.raises(ConfigError, match="unknown sample 'nope'; registered: .*tgq1"):
        samples.with_sample(StageConfig(), "nope")


def test_bad_registrations_are_refused():
    with pytest.raises(ConfigError, match="lower-case identifier"):
        samples.register_sample("Bad Name", OneBlock, FlatConfig)
    with pytest.raises(ConfigError, match="must be a dataclass"):
        samples.register_sample("x", OneBlock, dict)

    @dataclass
    class NoDefault:
        a: float

        def validate(self):
            pass

    with pytest.raises(ConfigError, match="needs a default"):
        samples.register_sample("x", OneBlock, NoDefault)
    with pytest.raises(ConfigError, match="already the configuration of 'tgq1'"):
        samples.register_sample("x", OneBlock, TGQ1Config)
    with pytest.raises(ConfigError, match="already registered"):
        samples.register_sample("tgq1", OneBlock, FlatConfig)


def test_a_factory_that_returns_no_sample_is_refused():
    @dataclasses.dataclass
    class C:
        def validate(self):
            pass

    samples.register_sample("not-a-sample", lambda c: object(), C)
    try:
        with pytest.raises(ConfigError, match="lacks name, extent_um, add_to_spec, tip_height_nm"):
            samples.build_sample(samples.with_sample(StageConfig(), "not-a-sample"))
    finally:
        samples.unregister_sample("not-a-sample")


def test_samples_of_installed_packages_come_from_entry_points(tmp_path, monkeypatch):
    (tmp_path / "my_samples.py").write_text(
        "from twin.model.grating import TGQ1Grating\n"
        "from twin.core.parameters import TGQ1Config\n"
        "from dataclasses import dataclass\n"
        "@dataclass\n"
        "class Fine(TGQ1Config):\n"
        "    pass\n"
        "class FineGrating(TGQ1Grating):\n"
        "    name = 'fine'\n"
        "    Config = Fine\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    ep = importlib.metadata.EntryPoint("fine", "my_samples:FineGrating", samples.ENTRY_POINT_GROUP)
    real = importlib.metadata.entry_points
    monkeypatch.setattr(
        importlib.metadata,
        "entry_points",
        lambda **kw: [ep] if kw.get("group") == samples.ENTRY_POINT_GROUP else real(**kw),
    )
    monkeypatch.setattr(samples.SAMPLES, "entry_points_loaded", False)
    try:
        assert "fine" in samples.sample_names()
        cfg = samples.with_sample(StageConfig(), "fine", {"period_um": 2.0})
        assert samples.build_sample(cfg).pillars.period_um == 2.0
    finally:
        samples.unregister_sample("fine")


def test_a_sample_without_pillars_gets_the_surface_s_events_and_a_short_scan_is_stepped_densely(one_block):
    from twin.sim.lever.passes import lever_pass

    cfg = samples.with_sample(StageConfig(), "one-block")
    st = Stage(cfg, scene="lever")
    assert st.pillars is None and st.sample_geoms == ["block"]
    u = np.tile(st.static_voltage((-0.9, 0.0)), (40, 1))  # scanner held: the tip over the block's edge region
    ev = lever_pass(cfg, u, start_xy_um=(-0.9, 0.0), stepping="events")
    # held still, the surface under the tip never moves: no event window, the table after the landing
    assert ev.stepping == "events" and ev.quasi_static.event_windows == 0
    assert ev.deflection_nm[-1] == pytest.approx(cfg.lever.preload_nm + 15.0, abs=0.5)
    lp = lever_pass(cfg, u, start_xy_um=(-0.9, 0.0), stepping="auto")
    assert lp.stepping == "dense" and lp.complete and "short scan" in lp.auto.reason  # cheaper than a check
    # the tip rests on the block (15 nm) plus the preload: a dense MuJoCo contact pass
    assert lp.deflection_nm[-1] == pytest.approx(cfg.lever.preload_nm + 15.0, abs=0.5)
