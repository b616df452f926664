"""MuJoCo co-simulation vs the LTI closed loop, exact discretisation, divergence handling."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from controllers.discrete import DiscreteController
from controllers.loops import LoopConfig
from twin.core.errors import ConfigError, SimulationError
from twin.model.lti import AxisPlant, StagePlant, closed_loop, simulate, simulate_closed_loop
from twin.core.parameters import StageConfig
from twin.sim.runner import Runner
from twin.scan.patterns import cav_spiral
from twin.model.sensors import SensorChain
from twin.model.stage import Stage

from conftest import linear_tube

FS = 20_000.0
RADIUS_UM = 6.0


@pytest.fixture(scope="module")
def spiral_90hz():
    # 90 Hz CAV spiral to the paper's 6 µm radius, fewer curves than Table I to stay fast
    return cav_spiral(RADIUS_UM, 24, 565.5, FS)


@pytest.fixture(scope="module")
def mujoco_vs_lti(spiral_90hz):
    cfg = linear_tube()  # the LTI reference has no drive chain
    ref = spiral_90hz.xy_um
    res = Runner(Stage(cfg, scene="scanner"), DiscreteController(fs_hz=cfg.physics.fs_hz), show_progress=False).run(ref)
    lti = simulate_closed_loop(StagePlant.from_stage_config(cfg), DiscreteController(fs_hz=cfg.physics.fs_hz), ref)
    return res, lti


def test_mujoco_closed_loop_agrees_with_lti(mujoco_vs_lti, spiral_90hz):
    res, lti = mujoco_vs_lti
    assert res.complete and len(res) == len(spiral_90hz)
    d_true = np.hypot(*(res.true_um - lti.true_um).T).max()
    d_sensor = np.hypot(*(res.sensor_um - lti.sensor_um).T).max()
    d_u = np.abs(res.u_v - lti.u_v).max()
    print(
        f"\nMuJoCo vs LTI on a 90 Hz spiral (r = 6 µm): max |true diff| = {d_true * 1e3:.4f} nm "
        f"({d_true / RADIUS_UM * 100:.2e} % of the radius), sensor {d_sensor * 1e3:.4f} nm, voltage {d_u:.2e} V"
    )
    assert d_true < 1e-4 * RADIUS_UM  # "well under 1 %": under 0.01 % (0.6 nm)
    assert d_sensor < 1e-4 * RADIUS_UM
    # and the loop does track (sanity: the comparison is not between two idle runs)
    assert np.abs(res.true_um).max() > 0.9 * RADIUS_UM


def test_recorded_arrays(mujoco_vs_lti):
    res, _ = mujoco_vs_lti
    assert res.t_s.dtype == np.float64 and res.sensor_um.dtype == np.float64 and res.true_um.dtype == np.float64
    assert res.u_v.dtype == np.float32 and res.ref_um.dtype == np.float32 and res.cmd_um.dtype == np.float32
    assert np.all(np.isnan(res.deflection_nm))  # scanner tier has no lever
    assert np.allclose(res.t_s, np.arange(len(res)) / FS)
    assert np.array_equal(res.cmd_um, res.ref_um)
    assert np.all(np.isfinite(res.u_v)) and np.all(np.isfinite(res.sensor_um))


def test_twin_chain_is_the_stage_sensor_chain():
    cfg = StageConfig()
    p = AxisPlant.from_stage_config(cfg, "x")
    P = p.discrete(FS, "twin")
    rng = np.random.default_rng(0)
    u = rng.normal(size=(600, 1))
    Y, _ = simulate(control.ss(P.A, P.B, np.vstack([P.C, np.eye(P.nstates)[:1]]), np.zeros((2, 1)), dt=P.dt), u)
    ref = SensorChain(cfg).block(np.column_stack([Y[:, 1], np.zeros(len(u))]), initial_um=[0.0, 0.0])[:, 0]
    np.testing.assert_allclose(Y[:, 0], ref, atol=1e-13)


def test_exact_chain_samples_the_delayed_continuous_step_response():
    p = AxisPlant(570.0, 0.0045, 1.0, 10_000.0, 98e-6)
    P = p.discrete(FS, "exact")
    n = 400
    Y, _ = simulate(P, np.ones((n, 1)))
    # continuous mode + sensor pole, step applied at t = delay: sample at t_k - delay
    Gc = p.continuous_tf()
    t = np.arange(n) / FS - p.delay_s
    tt = np.clip(t, 0, None)
    yc = control.step_response(Gc, T=np.linspace(0, tt.max(), 40001)).outputs
    grid = np.linspace(0, tt.max(), 40001)
    want = np.where(t > 0, np.interp(tt, grid, np.squeeze(yc)), 0.0)
    np.testing.assert_allclose(Y[:, 0], want, atol=2e-4)  # interpolation of the fine continuous grid
    assert np.all(Y[t <= 0, 0] == 0)


def test_lifted_simulation_equals_recursion():
    cfg = StageConfig()
    cl = closed_loop(StagePlant.from_stage_config(cfg), DiscreteController(fs_hz=FS))
    A, B, C, D = (np.asarray(M) for M in (cl.A, cl.B, cl.C, cl.D))
    rng = np.random.default_rng(1)
    u = rng.normal(size=(1234, 2))
    x0 = rng.normal(size=A.shape[0])
    Y, xend = simulate(cl, u, x0, block=100)
    x = x0.copy()
    for k in range(len(u)):
        np.testing.assert_allclose(Y[k], C @ x + D @ u[k], atol=1e-9)
        x = A @ x + B @ u[k]
    np.testing.assert_allclose(xend, x, atol=1e-9)


def test_nested_lifting_of_many_blocks_equals_recursion():
    """Over 1024 blocks the block starts are lifted too (twin.model.lti._NESTED_BLOCKS); a length that
    leaves partial blocks at both levels."""
    import twin.model.lti as lti

    cfg = StageConfig()
    cl = closed_loop(StagePlant.from_stage_config(cfg), DiscreteController(fs_hz=FS))
    A, B, C, D = (np.asarray(M) for M in (cl.A, cl.B, cl.C, cl.D))
    rng = np.random.default_rng(2)
    n = 4 * lti._NESTED_BLOCKS * 3 + 37
    u = rng.normal(size=(n, 2))
    x0 = rng.normal(size=A.shape[0])
    Y, xend = simulate(cl, u, x0, block=4)
    assert -(-n // 4) > lti._NESTED_BLOCKS
    Yr = np.empty_like(Y)
    x = x0.copy()
    for k in range(n):
        Yr[k] = C @ x + D @ u[k]
        x = A @ x + B @ u[k]
    np.testing.assert_allclose(Y, Yr, atol=1e-9 * max(1.0, np.abs(Yr).max()))
    np.testing.assert_allclose(xend, x, atol=1e-9 * max(1.0, np.abs(x).max()))


def test_open_loop_mode_matches_stage_open_loop():
    cfg = linear_tube()  # u = r / G(0) exactly
    t = np.arange(2000) / FS
    ref = np.column_stack([2.0 * np.sin(2 * np.pi * 90 * t), 1.0 * np.cos(2 * np.pi * 90 * t)])
    loop = LoopConfig(mode="open")
    res = Runner(Stage(cfg), DiscreteController(loop, FS), show_progress=False).run(ref, start_xy_um=[0.0, 0.0])
    np.testing.assert_allclose(res.u_v, ref, rtol=1e-6)  # u = r / G(0), G(0) = 1 µm/V
    ol = Stage(cfg).simulate_open_loop(ref * loop.x.feedforward_v_per_um, start_xy_um=[0.0, 0.0])
    np.testing.assert_allclose(res.true_um, ol.true_um, atol=1e-9)
    np.testing.assert_allclose(res.sensor_um, ol.sensor_um, atol=1e-9)


def test_start_away_from_centre_has_no_transient():
    cfg = StageConfig()
    ref = np.tile([6.0, -1.0], (400, 1))
    res = Runner(Stage(cfg), DiscreteController(fs_hz=FS), show_progress=False).run(ref)
    assert np.abs(res.true_um - ref).max() < 1e-9
    lti = simulate_closed_loop(StagePlant.from_stage_config(cfg), DiscreteController(fs_hz=FS), ref)
    assert np.abs(lti.true_um - ref).max() < 1e-9


def test_unstable_loop_is_refused_then_diverges_with_partial_result():
    cfg = StageConfig()
    loop = LoopConfig()
    loop.x.integrator.ki_per_s = 6000.0  # ~4x past the damped loop's stability limit
    ref = np.zeros((20_000, 2))
    ref[:, 0] = 1.0
    runner = Runner(Stage(cfg), DiscreteController(loop, FS), show_progress=False)
    with pytest.raises(ConfigError, match="unstable") as refused:
        runner.run(ref)
    # what a CLI user reads names what they can change, not an API-only switch
    assert "force" not in str(refused.value) and "controller." in str(refused.value)
    with pytest.raises(SimulationError) as info:
        runner.run(ref, force=True)
    part = info.value.partial
    assert part is not None and not part.complete and "diverged" in part.message
    assert 1 < len(part) < len(ref)
    assert np.isfinite(part.sensor_um[:-1]).all()
    assert math.isfinite(info.value.time_s) and info.value.time_s < len(ref) / FS


def test_rate_mismatch_and_bad_input():
    cfg = StageConfig()
    with pytest.raises(ConfigError, match="rate"):
        Runner(Stage(cfg), DiscreteController(fs_hz=10_000.0))
    r = Runner(Stage(cfg), DiscreteController(fs_hz=FS), show_progress=False)
    with pytest.raises(ConfigError):
        r.run(np.zeros((10, 3)))
    with pytest.raises(ConfigError):
        r.run(np.full((10, 2), np.nan))


def test_full_tier_records_the_deflection():
    cfg = StageConfig()
    ref = np.zeros((300, 2))
    ref[:, 0] = np.linspace(0.0, 0.3, 300)  # stays on the pillar at the origin
    res = Runner(Stage(cfg, scene="lever"), DiscreteController(fs_hz=FS), show_progress=False).run(ref)
    assert res.complete and np.all(np.isfinite(res.deflection_nm))
    # resting on the pillar top: preload + step height
    assert res.deflection_nm[-1] == pytest.approx(cfg.lever.preload_nm + cfg.sample.height_nm, abs=1.0)
