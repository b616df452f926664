"""The scanner closed loop solved through MuJoCo's tick map (twin.sim.loop_solve) vs the tick loop.

The linear solve's own checks run on the linear tube (their bounds are rounding's); the drive
chain's fixed point has its own section and bounds below."""

from __future__ import annotations

import copy
import warnings

import mujoco
import numpy as np
import pytest

from controllers.discrete import DiscreteController
from controllers.loops import LoopConfig
from twin.sim import loop_solve
from twin.core.config import apply_overrides
from twin.core.errors import ConfigError, SimulationError
from twin.imaging import scan_commands
from twin.core.parameters import StageConfig
from twin.sim.runner import Runner
from twin.scan.patterns import cav_spiral
from twin.model.stage import Stage

from conftest import linear_tube

FS = 20_000.0
#: linear vs tick loop, max |position difference|: measured 1.6e-11 .. 2.4e-11 nm on the
#: 90 Hz spiral (rounding of two different summation orders); bound 400x above
TOL_NM = 1e-8
#: voltages recomputed in float64 from the two sensor records: measured ~1e-13 V
TOL_V = 1e-10


@pytest.fixture(scope="module")
def spiral():
    return cav_spiral(6.0, 24, 565.5, FS)  # 90 Hz CAV to r = 6 µm, as tests/test_runner.py


def _both(cfg, loop, ref, cmd=None, start=None):
    stage = Stage(cfg)
    runner = Runner(stage, DiscreteController(loop, FS), show_progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a linear scanner model must not fall back
        lin = runner.run(ref, cmd, start_xy_um=start, method="auto")
    tick = runner.run(ref, cmd, start_xy_um=start, method="tick")
    return lin, tick


def _u64(loop, cmd, sensor, start, stage):
    ctrl = DiscreteController(loop, FS)
    ctrl.reset_steady(start, u_hold_v=stage.static_voltage(start))
    return ctrl.simulate(cmd, sensor)


def _assert_same(lin, tick, loop, cmd, start, cfg):
    assert lin.method == "linear" and tick.method == "tick"
    assert lin.complete and tick.complete and len(lin) == len(tick)
    d_true = np.abs(lin.true_um - tick.true_um).max() * 1e3
    d_sens = np.abs(lin.sensor_um - tick.sensor_um).max() * 1e3
    stage = Stage(cfg)
    d_u = np.abs(_u64(loop, cmd, lin.sensor_um, start, stage) - _u64(loop, cmd, tick.sensor_um, start, stage)).max()
    print(
        f"\nlinear vs tick: true {d_true:.3g} nm, sensor {d_sens:.3g} nm, voltage {d_u:.3g} V; "
        f"residuals {lin.residual_v:.3g} V, replay {lin.replay_diff_nm:.3g} nm"
    )
    assert d_true < TOL_NM and d_sens < TOL_NM
    assert d_u < TOL_V
    # the float32 records: equal to one float32 step of the largest voltage
    ulp = float(np.spacing(np.float32(np.abs(tick.u_v).max())))
    np.testing.assert_allclose(lin.u_v, tick.u_v, rtol=0, atol=ulp)
    assert lin.residual_v < TOL_V and lin.replay_diff_nm < TOL_NM and lin.replay_fraction == 1.0
    assert np.abs(tick.true_um).max() > 0.9 * np.abs(cmd).max() * 0.5  # it moved


def test_linear_equals_tick_loop_on_90hz_spiral(spiral):
    cfg, loop = linear_tube(), LoopConfig()
    ref = spiral.xy_um
    lin, tick = _both(cfg, loop, ref)
    _assert_same(lin, tick, loop, ref, ref[0], cfg)


def test_linear_equals_tick_loop_with_shaped_command(spiral):
    cfg, loop = linear_tube(), LoopConfig()
    ref = spiral.xy_um
    cmd, info = scan_commands(spiral, cfg, loop, "phase+amplitude")
    assert np.abs(cmd - ref).max() > 0.1  # shaping changed the command
    lin, tick = _both(cfg, loop, ref, cmd, start=ref[0])
    _assert_same(lin, tick, loop, cmd, ref[0], cfg)


def test_linear_equals_tick_loop_with_sensor_noise(spiral):
    cfg = apply_overrides(linear_tube(), {"sensor.noise_nm_rms": 0.5})
    loop = LoopConfig()
    ref = spiral.xy_um[:1500]
    lin, tick = _both(cfg, loop, ref)
    _assert_same(lin, tick, loop, ref, ref[0], cfg)
    # the noise is really on (sensor - true: the 0.5 nm rms plus the chain's lag)
    noise = (
        lin.sensor_um
        - Stage(apply_overrides(cfg, {"sensor.noise_nm_rms": 0.0})).sensors.block(lin.true_um, initial_um=ref[0])
    ) * 1e3
    assert 0.4 < noise.std() < 0.6


def test_open_loop_mode(spiral):
    cfg, loop = linear_tube(), LoopConfig(mode="open")
    ref = 0.5 * spiral.xy_um[:2000]
    lin, tick = _both(cfg, loop, ref, start=[0.0, 0.0])
    _assert_same(lin, tick, loop, ref, np.zeros(2), cfg)
    np.testing.assert_allclose(lin.u_v, ref * loop.x.feedforward_v_per_um, rtol=1e-6)


def test_substeps_are_respected(spiral):
    cfg = apply_overrides(linear_tube(), {"physics.scanner_substeps": 3})
    loop = LoopConfig()
    ref = spiral.xy_um[:800]
    lin, tick = _both(cfg, loop, ref)
    _assert_same(lin, tick, loop, ref, ref[0], cfg)
    # the map is of the whole tick (3 RK4 steps), not of one step
    one = Stage(linear_tube())
    assert np.abs(loop_solve.scanner_tick_map(Stage(cfg)).A - loop_solve.scanner_tick_map(one).A).max() > 1e-9


def test_sampled_verification(spiral):
    cfg, loop = linear_tube(), LoopConfig()
    ref = np.tile(spiral.xy_um, (3, 1))[:6000]
    r = Runner(Stage(cfg), DiscreteController(loop, FS), show_progress=False, verify="sample")
    s = r.run(ref)
    f = Runner(Stage(cfg), DiscreteController(loop, FS), show_progress=False).run(ref)
    n_rep = loop_solve.SAMPLE_SEGMENTS * loop_solve.SAMPLE_TICKS
    assert s.method == "linear" and s.replay_fraction == pytest.approx(min(1.0, n_rep / (len(ref) - 1)))
    assert s.replay_diff_nm < TOL_NM and s.residual_v < TOL_V
    assert np.abs(s.true_um - f.true_um).max() * 1e3 < TOL_NM


def _limited_joint(stage):
    j = stage.spec.joint("scan_x")
    j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    j.range = [-8.0, 8.0]  # a stop at 8 µm: nonlinear, but not reached by a small scan


def _clamped_voltage(stage):
    a = stage.spec.actuator("u_y")
    a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    a.ctrlrange = [-30.0, 30.0]


@pytest.mark.parametrize("edit", [_limited_joint, _clamped_voltage], ids=["joint limit", "clamped voltage"])
def test_nonlinear_model_is_detected_and_falls_back(edit, spiral):
    stage = Stage(linear_tube())
    edit(stage)
    stage.model = stage.spec.compile()
    stage.data = mujoco.MjData(stage.model)
    stage._ids()
    tm = loop_solve.scanner_tick_map(stage)
    assert not tm.linear and "not linear" in tm.reason and tm.nonlinearity > 1e-3
    ref = 0.5 * spiral.xy_um[:400]
    runner = Runner(stage, DiscreteController(fs_hz=FS), show_progress=False)
    with pytest.warns(RuntimeWarning, match="not applicable"):
        res = runner.run(ref)
    assert res.method == "tick" and "not linear" in res.method_note and res.complete
    with pytest.raises(ConfigError, match="does not apply"):
        runner.run(ref, method="linear")


def test_the_lever_scene_is_never_linear():
    stage = Stage(linear_tube(), scene="lever")
    tm = loop_solve.scanner_tick_map(stage)
    assert not tm.linear and "lever scene" in tm.reason
    ref = np.zeros((20, 2))
    runner = Runner(stage, DiscreteController(fs_hz=FS), show_progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # expected, no warning
        assert runner.run(ref).method == "tick"
    with pytest.raises(ConfigError, match="does not apply"):
        runner.run(ref, method="linear")


def _unstable_loop():
    loop = LoopConfig()
    loop.x.integrator.ki_per_s = 6000.0  # ~4x past the stability limit (as tests/test_runner.py)
    return loop


def test_unstable_loop_is_refused_before_the_run():
    stage = Stage(linear_tube())
    ref = np.zeros((200, 2))
    with pytest.raises(ConfigError, match="unstable"):
        Runner(stage, DiscreteController(_unstable_loop(), FS), show_progress=False).run(ref, method="linear")
    # the solver's own check, on the MuJoCo tick map
    with pytest.raises(ConfigError, match="MuJoCo tick map.*inside the stability margins"):
        loop_solve.solve_closed_loop(stage, DiscreteController(_unstable_loop(), FS), ref, [0.0, 0.0])


def test_diverging_run_stops_with_partial_result_at_the_tick_loops_tick():
    cfg = linear_tube()
    ref = np.zeros((20_000, 2))
    ref[:, 0] = 1.0
    parts = {}
    for method in ("linear", "tick"):
        runner = Runner(Stage(cfg), DiscreteController(_unstable_loop(), FS), show_progress=False)
        with pytest.raises(SimulationError, match="diverged") as info:
            # a 1 µm step from rest at 0: started at rest at 1 µm the unstable loop would grow
            # from rounding noise alone, and the two methods' rounding differs
            runner.run(ref, start_xy_um=[0.0, 0.0], force=True, method=method)
        parts[method] = p = info.value.partial
        assert p is not None and not p.complete and p.method == method and "diverged" in p.message
        assert 1 < len(p) < len(ref) and np.isnan(p.u_v[-1]).all() and np.isfinite(p.u_v[:-1]).all()
    lin, tick = parts["linear"], parts["tick"]
    assert len(lin) == len(tick)
    peak = np.abs(tick.true_um).max()
    assert peak > 10 * cfg.scanner.range_um
    assert np.abs(lin.true_um - tick.true_um).max() < 1e-9 * peak


def test_replay_check_catches_a_wrong_map(spiral):
    stage = Stage(linear_tube())
    tm = loop_solve.scanner_tick_map(stage)
    A = tm.A.copy()
    A[2, 0] *= 1 + 1e-7  # a 1e-7 relative error in one spring term of the map
    bad = loop_solve.TickMap(A, tm.B.copy(), True)
    ref = spiral.xy_um[:1500]
    with pytest.raises(loop_solve.VerificationError, match="disagrees") as info:
        loop_solve.solve_closed_loop(stage, DiscreteController(fs_hz=FS), ref, ref[0], tick_map=bad)
    k = info.value.first_bad_tick
    assert 0 < k < len(ref) and info.value.partial.replay_diff_nm > 1e-3 * loop_solve.REPLAY_TOL_NM * 6
    # through the runner: "linear" raises with the part before the first bad tick, "auto" falls back
    runner = Runner(stage, DiscreteController(fs_hz=FS), show_progress=False)
    runner._tick_map = bad
    with pytest.raises(SimulationError, match="disagrees") as info:
        runner.run(ref, method="linear")
    assert not info.value.partial.complete and len(info.value.partial) == k
    with pytest.warns(RuntimeWarning, match="rejected"):
        res = runner.run(ref)
    assert res.method == "tick" and res.complete and "disagrees" in res.method_note
    good = Runner(Stage(linear_tube()), DiscreteController(fs_hz=FS), show_progress=False).run(ref)
    assert np.abs(res.true_um - good.true_um).max() * 1e3 < TOL_NM


def test_scanner_tier_contact_off_changes_nothing(spiral):
    stage = Stage(linear_tube())
    assert stage.model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    u = Runner(stage, DiscreteController(fs_hz=FS), show_progress=False).run(spiral.xy_um[:2000]).u_v
    on = copy.copy(stage)
    on.model = stage.spec.compile()
    on.model.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    on.data = mujoco.MjData(on.model)
    a = stage.simulate_open_loop(u, start_xy_um=spiral.xy_um[0]).true_um
    b = on.simulate_open_loop(u, start_xy_um=spiral.xy_um[0]).true_um
    assert np.array_equal(a, b)


# -- the drive chain (hysteresis, creep): a nonlinear input, solved as a fixed point ------------
#: linear solve vs tick loop with the drive chain: the fixed point stops when its deviation changes
#: by < 1e-8 V per V of peak voltage (DRIVE_TOL_V; 6e-8 V here: 7e-5 nm at 1.15 µm/V); bound above that
DRIVE_TOL_NM = 1e-4

CHAIN = {"scanner.hysteresis": True, "scanner.creep": True, "scanner.drive": "voltage"}


@pytest.mark.parametrize("mode", ["closed", "open"])
def test_linear_equals_tick_loop_with_the_drive_chain(spiral, mode):
    cfg, loop = apply_overrides(StageConfig(), CHAIN), LoopConfig(mode=mode)
    ref = spiral.xy_um[:3000] if mode == "closed" else 0.5 * spiral.xy_um[:3000]
    lin, tick = _both(cfg, loop, ref, start=ref[0] if mode == "closed" else [0.0, 0.0])
    assert lin.method == "linear" and tick.method == "tick" and lin.drive_iterations >= 2
    d_true = np.abs(lin.true_um - tick.true_um).max() * 1e3
    d_drive = np.abs(np.asarray(lin.drive_v) - np.asarray(tick.drive_v)).max()
    assert d_true < DRIVE_TOL_NM, d_true
    assert d_drive < 1e-6, d_drive
    assert lin.replay_diff_nm < DRIVE_TOL_NM and lin.residual_v < 6e-8
    # the chain is really on: the actuator's drive departs from the controller's voltage
    assert np.abs(np.asarray(tick.drive_v) - tick.u_v).max() > 1e-3


def test_the_drive_chain_off_is_bit_identical(spiral):
    off = {"scanner.hysteresis": False, "scanner.creep": False}
    ref = spiral.xy_um[:2000]
    a = Runner(Stage(linear_tube()), DiscreteController(LoopConfig(), FS), show_progress=False).run(ref)
    b = Runner(
        Stage(apply_overrides(StageConfig(), {**CHAIN, **off})),
        DiscreteController(LoopConfig(), FS),
        show_progress=False,
    ).run(ref)
    assert np.array_equal(a.true_um, b.true_um) and np.array_equal(a.u_v, b.u_v)
    assert b.drive_v is b.u_v and b.drive_iterations == 0
