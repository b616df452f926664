"""Lever pass (fast tier, second pass) against the full tier stepped tick by tick."""

from __future__ import annotations

import numpy as np
import pytest

from twin.core.errors import ConfigError
from twin.sim.lever import lever_pass
from twin.core.parameters import StageConfig
from twin.model.stage import Stage

from conftest import linear_tube

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)


def _spiral_drive(fs, duration_s, f_hz, r_um):
    n = int(duration_s * fs)
    t = np.arange(n) / fs
    r = r_um * t / duration_s
    return np.column_stack([r * np.cos(2 * np.pi * f_hz * t), r * np.sin(2 * np.pi * f_hz * t)])


def test_replay_equals_ticking_the_full_stage():
    cfg = linear_tube()  # the replay is handed the drive after the chain; ticking applies the chain
    u = _spiral_drive(cfg.physics.fs_hz, 0.02, 90.0, 2.0)
    st = Stage(cfg, scene="lever")
    st.set_acquisition(100_000)
    st.reset((0.0, 0.0))
    for k in range(len(u) - 1):
        st.tick(*u[k])
    t, xy, defl = st.acquired()
    lp = lever_pass(cfg, u, sample_hz=100_000)
    assert len(lp.t_s) == len(t) == (len(u) - 1) * 5 + 1
    np.testing.assert_allclose(lp.t_s, t, atol=1e-12)
    # rollout is bit-identical to a Python loop of mj_step
    assert np.max(np.abs(lp.true_um - xy)) < 1e-9
    assert np.max(np.abs(lp.deflection_nm - defl)) < 1e-6


def test_lever_pass_images_the_step_under_a_moving_tip():
    """Crossing pillars along a circle: deflection shows the 20 nm steps."""
    cfg = StageConfig()
    fs = cfg.physics.fs_hz
    n = int(0.04 * fs)
    t = np.arange(n) / fs
    # scanner drive: 3 µm circle at 25 Hz -> the tip crosses the pillars centred at (±3, 0), (0, ±3) µm
    u = np.column_stack([3.0 * np.cos(2 * np.pi * 25 * t), 3.0 * np.sin(2 * np.pi * 25 * t)])
    lp = lever_pass(cfg, u, start_xy_um=Stage(cfg, "scanner")._static_position(u[0]))
    d = lp.deflection_nm[len(lp.t_s) // 2 :]
    lo, hi = np.percentile(d, [10, 90])
    assert abs((hi - lo) - 20.0) < 1.0, (lo, hi)


def test_bad_sample_rate_and_input():
    cfg = StageConfig()
    u = np.zeros((10, 2))
    with pytest.raises(ConfigError, match="sample_hz"):
        lever_pass(cfg, u, sample_hz=30_001)
    with pytest.raises(ConfigError, match="u_v"):
        lever_pass(cfg, np.zeros((10, 3)))


def test_reduced_contact_model_is_bit_identical_to_the_stock_stage():
    """Pruned pillars + explicit contact pairs (default contact="reduced") change no number."""
    cfg = StageConfig()
    fs = cfg.physics.fs_hz
    n = int(0.05 * fs)
    t = np.arange(n) / fs
    r = 3.0 * (0.3 + 0.7 * t / t[-1])  # 0.9 -> 3 µm: crosses pillar edges
    u = np.column_stack([r * np.cos(2 * np.pi * 90 * t), r * np.sin(2 * np.pi * 90 * t)])
    start = Stage(cfg, "scanner")._static_position(u[0])
    stock = lever_pass(cfg, u, start_xy_um=start, contact="stock")
    reduced = lever_pass(cfg, u, start_xy_um=start)
    assert np.array_equal(stock.deflection_nm, reduced.deflection_nm)
    assert np.array_equal(stock.true_um, reduced.true_um)


def test_replay_scanner_states_equal_the_serial_replay():
    from twin.sim.lever import replay_scanner_states

    cfg = StageConfig()
    fs = cfg.physics.fs_hz
    u = _spiral_drive(fs, 0.03, 90.0, 2.0)
    lp = lever_pass(cfg, u, contact="stock")  # sample_hz = fs: one sample per tick
    xy, _ = replay_scanner_states(Stage(cfg, scene="lever"), u, (0.0, 0.0), (0.0, 0.0))
    assert np.max(np.abs(xy - lp.true_um)) * 1e3 < 0.01  # nm: the linear step map is exact to rounding


def test_slices_start_from_the_serial_replay_state():
    """Slice boundaries leave no lateral offset (the tube's ~60 ms ringing would carry one)."""
    cfg = StageConfig()
    fs = cfg.physics.fs_hz
    u = _spiral_drive(fs, 0.1, 30.0, 3.0)
    serial = lever_pass(cfg, u)
    sliced = lever_pass(cfg, u, slices=4, threads=2)
    assert np.max(np.abs(sliced.true_um - serial.true_um)) * 1e3 < 0.01


def test_explicit_pairs_give_the_contacts_mujoco_gives_the_geom_pair():
    """The reduced model's tip-surface pairs (MJCF default class) carry the same contact
    parameters as the stock model's broad-phase contacts, as MuJoCo itself computes them."""
    import mujoco

    from twin.sim.lever import reduced_contact_stage

    cfg = StageConfig()
    stock = Stage(cfg, scene="lever")
    reduced = reduced_contact_stage(cfg, reach_um=4.0)
    assert reduced.model.npair > 0
    assert np.allclose(reduced.model.pair_solref[:, 0], cfg.physics.contact_timeconst_us * 1e-3)
    # the tip on a pillar top and on the floor, resting (reset puts it on the surface)
    centres = stock.pillars.centres_um()
    c = centres[np.argmin(np.hypot(centres[:, 0], centres[:, 1]))]
    period = cfg.sample.period_um
    for xy in (-c, -(c + period / 2)):
        contacts = []
        for st in (stock, reduced):
            st.reset(xy)
            st.data.qpos[st.lever_qadr] -= 1e-3  # 1 nm into the surface: a contact exists
            mujoco.mj_forward(st.model, st.data)
            assert st.data.ncon >= 1
            contacts.append(
                [
                    (
                        int(k.dim),
                        k.solref.tolist(),
                        k.solimp.tolist(),
                        k.friction.tolist(),
                        float(k.includemargin),
                        round(float(k.dist), 15),
                    )
                    for k in st.data.contact
                ]
            )
        assert contacts[0] == contacts[1]
