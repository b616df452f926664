"""The constant-force pass: the z loop and the lever stepped together; events against dense."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.z_loop import ObjectZController, ZLoopConfig, load_z_controller
from twin.core.config import apply_overrides
from twin.core.errors import ConfigError
from twin.core.parameters import StageConfig
from twin.sim.lever.constant_force import constant_force_pass


def _run(cfg, u, stepping, z=None):
    z = z or ZLoopConfig()
    ctl = load_z_controller(cfg, z, cfg.physics.fs_hz)[0]
    return constant_force_pass(cfg, u, ctl, z.setpoint_nm, u[0], (0.0, 0.0), stepping=stepping)


@pytest.fixture(scope="module")
def both(spiral_drive):
    cfg = StageConfig()
    u = spiral_drive(0.4, 30.0, 1.0, 2.6)
    return cfg, _run(cfg, u, "dense"), _run(cfg, u, "events")


def test_loop_holds_the_setpoint_and_z_follows_the_grating(both):
    cfg, dense, _ = both
    err = dense.deflection_nm - ZLoopConfig().setpoint_nm
    assert np.sqrt(np.mean(err**2)) < 2.0  # nm, on a 30 Hz spiral at r <= 2.6 µm
    height = -dense.z_nm
    assert np.ptp(height) == pytest.approx(cfg.sample.height_nm, abs=1.0)  # the loop lifts the tip over 20 nm


def test_events_equal_dense(both):
    """The linear face stretches + stepped edge windows against every tick stepped: < 0.01 nm."""
    _, dense, events = both
    assert events.stepping == "constant-force events" and dense.stepping == "constant-force dense"
    assert events.events["stepped_fraction"] < 0.5
    dz = events.z_nm - dense.z_nm
    dd = events.deflection_nm - dense.deflection_nm
    assert np.sqrt(np.mean(dz**2)) < 1e-3 and np.max(np.abs(dz)) < 0.01
    assert np.sqrt(np.mean(dd**2)) < 1e-3 and np.max(np.abs(dd)) < 0.01
    assert np.allclose(events.true_um, dense.true_um, atol=1e-6)


def test_events_equal_dense_with_deflection_noise(spiral_drive):
    cfg = apply_overrides(StageConfig(), {"sensor.deflection_noise_nm_rms": 0.2})
    u = spiral_drive(0.1, 30.0, 1.0, 1.6)
    dense, events = _run(cfg, u, "dense"), _run(cfg, u, "events")
    assert np.max(np.abs(events.z_nm - dense.z_nm)) < 0.01
    quiet = _run(StageConfig(), u, "events")
    assert np.std(events.z_nm - quiet.z_nm) > 0.01  # the noise does reach the loop


def test_events_refused_where_it_does_not_apply(spiral_drive):
    cfg = StageConfig()
    u = spiral_drive(0.01, 30.0, 1.0, 1.1)

    class Integrator:
        def reset_steady(self, u_hold_v):
            self.u = u_hold_v

        def step(self, error_nm):
            self.u -= 0.01 * error_nm
            return self.u

    ctl = ObjectZController(Integrator(), "test")
    with pytest.raises(ConfigError, match="Python object"):
        constant_force_pass(cfg, u, ctl, 20.0, u[0], stepping="events")
    with pytest.raises(ConfigError, match="acquisition rate"):
        constant_force_pass(
            cfg, u, load_z_controller(cfg, ZLoopConfig(), 2e4)[0], 20.0, u[0], sample_hz=1e5, stepping="events"
        )
    res = constant_force_pass(cfg, u, ctl, 20.0, u[0], stepping="auto")  # auto falls back to dense
    assert res.stepping == "constant-force dense"


def test_z_hysteresis_in_the_events_pass_equals_dense(spiral_drive):
    """On a 0.3 µm z range the 20 nm steps move the z hysteresis' plays (its first play opens at 5 %
    of the half range: 7.5 nm of z): the events pass cuts its linear stretches where a play would move
    and carries the plays' offset, and still equals dense; the hysteresis changes the z extension."""
    u = spiral_drive(0.4, 30.0, 1.0, 2.6)
    cfg = apply_overrides(StageConfig(), {"scanner.z.range_um": 0.3})
    dense, events = _run(cfg, u, "dense"), _run(cfg, u, "events")
    assert np.max(np.abs(events.z_nm - dense.z_nm)) < 0.01
    assert np.max(np.abs(events.deflection_nm - dense.deflection_nm)) < 0.01
    linear = _run(apply_overrides(cfg, {"scanner.hysteresis": False}), u, "dense")
    assert np.max(np.abs(dense.z_nm - linear.z_nm)) > 0.05


def test_z_hysteresis_stays_linear_on_the_grating_at_the_default_z_range(both, spiral_drive):
    """20 nm of z is 0.2 % of the 10 µm z range, inside the first play: the z loop is the linear one."""
    cfg, with_hysteresis, _ = both
    assert cfg.scanner.hysteresis
    u = spiral_drive(0.4, 30.0, 1.0, 2.6)
    linear = _run(apply_overrides(cfg, {"scanner.hysteresis": False}), u, "dense")
    np.testing.assert_allclose(with_hysteresis.z_nm, linear.z_nm, atol=1e-9)
