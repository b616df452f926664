"""Per-window lever-pass models (twin.sim.lever.window_models): the same contacts with fewer pillars."""

from __future__ import annotations

import functools

import mujoco
import numpy as np

from twin.sim.lever.events import contact_margin_nm, reach_nm
from twin.sim.lever import lever_pass, reduced_contact_stage
from twin.core.parameters import StageConfig
from twin.model.stage import Stage
from twin.sim.lever.window_models import PARK_DEPTH_UM, WindowModels

CFG = StageConfig()
FS = CFG.physics.fs_hz


def _models(reach_um=4.0):
    st = reduced_contact_stage(CFG, reach_um)
    band = reach_nm(st) + contact_margin_nm(st.model) + 2.0 + 10.0
    return st, WindowModels(st, band)


def test_nearest_pillar_is_the_pillar_with_the_smallest_footprint_distance():
    st, wm = _models()
    assert wm.n_pillars == 9 and wm.applies  # TGQ1: half gap 750 nm >> band ~40 nm
    rng = np.random.default_rng(1)
    xy = rng.uniform(-4.0, 4.0, size=(2000, 2))  # scanner displacement: tip at -xy on the sample
    ids = wm.nearest_pillar(xy)
    half = st.pillars.side_um / 2
    tip = -xy
    c = wm.pillar_pos_um[:, :2]
    ex = np.maximum(np.abs(tip[:, None, 0] - c[None, :, 0]) - half, 0.0)
    ey = np.maximum(np.abs(tip[:, None, 1] - c[None, :, 1]) - half, 0.0)
    dist = np.hypot(ex, ey)  # (points, pillars) distance to each footprint (0 inside)
    best = dist.argmin(axis=1)
    far = dist.min(axis=1) > st.pillars.period_um / 2  # no model pillar owns that lattice cell
    assert np.all(ids[~far] == best[~far])
    assert np.all(ids[far] == -1)
    assert WindowModels.pillar_set(np.array([-1, 3, 3, 5, -1])) == (3, 5)
    assert WindowModels.pillar_set(np.array([-1, -1])) == () and WindowModels.pillar_set(np.array([2, 2])) == (2,)


def test_slot_models_put_the_pillars_in_place_and_park_the_rest():
    st, wm = _models()
    m1 = wm.model((4,))
    m2 = wm.model((4,), slots=2)
    assert m1.ngeom == st.model.ngeom - wm.n_pillars + 1 and m2.ngeom == m1.ngeom + 1
    assert m1.npair == 2 and m2.npair == 3  # substrate + slots
    slot = [i for i in range(m2.ngeom) if m2.geom(i).name.startswith("pillar_")]
    np.testing.assert_array_equal(m2.geom_pos[slot[0]], wm.pillar_pos_um[4])
    np.testing.assert_array_equal(m2.geom_pos[slot[1]], [0.0, 0.0, -PARK_DEPTH_UM])
    assert m2.opt.disableflags == st.model.opt.disableflags
    assert wm.model((4,)) is m1  # cached
    assert wm.model((2, 4)).npair == 3
    try:
        wm.model((1, 2, 3), slots=2)
    except ValueError as exc:
        assert "3 pillars do not fit in 2 slots" in str(exc)
    else:
        raise AssertionError("too many pillars for the slots must be refused")


def test_a_tight_lattice_does_not_use_window_models():
    from twin.core.config import apply_overrides

    cfg = apply_overrides(CFG, {"sample.duty": 0.99})
    st = reduced_contact_stage(cfg, 2.0)
    wm = WindowModels(st, reach_nm(st) + 12.0)
    assert not wm.applies  # 15 nm half gap < ~40 nm band: a tip could touch two pillars


def test_window_models_give_the_same_pass_bit_for_bit(monkeypatch):
    """A spiral over several pillars, fast enough to fly and ring: the per-window models and
    the shared 22-pillar model give identical samples."""
    import twin.sim.lever.passes as le  # where lever_pass looks event_lever_pass up

    n = int(0.05 * FS)
    t = np.arange(n) / FS
    r = 1.2 + 1.3 * t / t[-1]
    u = np.column_stack([r * np.cos(2 * np.pi * 90 * t), r * np.sin(2 * np.pi * 90 * t)])
    start = Stage(CFG, "scanner")._static_position(u[0])
    orig = le.event_lever_pass
    out = []
    for wm in (False, True):
        monkeypatch.setattr(le, "event_lever_pass", functools.partial(orig, window_models=wm))
        out.append(lever_pass(CFG, u, start_xy_um=start, stepping="events", threads=2))
    a, b = out
    assert len(a.events.windows) > 5 and a.deflection_nm.max() - a.deflection_nm.min() > 15.0
    assert np.array_equal(a.deflection_nm, b.deflection_nm) and np.array_equal(a.true_um, b.true_um)
    assert a.events.stepped_steps == b.events.stepped_steps


def test_mujoco_accepts_a_list_of_slot_models_in_one_rollout():
    st, wm = _models()
    from mujoco import rollout

    models = [wm.model((i,)) for i in (0, 4, 8)]
    d = mujoco.MjData(models[0])
    st.reset((1.0, 0.5))
    s0 = np.empty(mujoco.mj_stateSize(st.model, st.state_spec))
    mujoco.mj_getState(st.model, st.data, s0, st.state_spec)
    states, _ = rollout.rollout(models, d, np.tile(s0, (3, 1)), np.tile(st.data.ctrl, (3, 20, 1)))
    assert states.shape[:2] == (3, 20) and np.isfinite(states).all()
