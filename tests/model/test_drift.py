"""Thermal drift (twin.model.drift): the tube's own drift is seen by the sensors and taken out by the
closed loop; the sample's is not seen and shifts the image in both loops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.discrete import DiscreteController
from controllers.loops import LoopConfig
from twin.core.config import apply_overrides
from twin.core.parameters import StageConfig
from twin.model.drift import Drift
from twin.model.stage import Stage
from twin.sim.runner import Runner

FS = 20_000.0
RATE = 600.0  # nm/min: 10 nm/s, so that 0.5 s moves 5 nm
HOLD_S = 0.5


def _hold(cfg, mode: str):
    loop = LoopConfig()
    loop.mode = mode
    ref = np.zeros((int(HOLD_S * FS), 2))
    return Runner(Stage(cfg), DiscreteController(loop, FS), show_progress=False).run(ref, start_xy_um=np.zeros(2))


def test_the_steady_part_has_the_rate_and_direction_and_the_walk_is_seeded():
    d = Drift(RATE, 30.0, 0.0, 1.0, 0.5, seed=0)
    got = d.total_nm([60.0])[0]
    assert got[:2] == pytest.approx([RATE * math.cos(math.radians(30)), RATE * math.sin(math.radians(30))])
    assert got[2] == pytest.approx(RATE)
    a, b = Drift(RATE, 0.0, 0.3, 1.0, 0.5, 3), Drift(RATE, 0.0, 0.3, 1.0, 0.5, 3)
    t = np.linspace(0, 3000, 7)
    np.testing.assert_array_equal(a.total_nm(t), b.total_nm(t[::-1])[::-1])  # same walk, whatever the order
    walk = a.total_nm(t)[:, 1]  # y: the steady drift is along x
    assert np.std(np.diff(walk)) > 0 and not np.allclose(walk, Drift(RATE, 0.0, 0.3, 1.0, 0.5, 4).total_nm(t)[:, 1])


def test_the_tubes_drift_is_seen_and_the_closed_loop_takes_it_out():
    cfg = apply_overrides(
        StageConfig(),
        {"scanner.drift_nm_per_min": RATE, "scanner.drift_walk_fraction": 0.0, "scanner.drift_sensed_fraction": 1.0},
    )
    expected_nm = RATE / 60 * HOLD_S * math.cos(math.radians(cfg.scanner.drift_angle_deg))
    open_ = _hold(cfg, "open")
    closed = _hold(cfg, "closed")
    assert open_.true_um[-1, 0] * 1e3 == pytest.approx(expected_nm, rel=0.02)  # the tube moves by the drift
    assert abs(open_.sensor_um[-1, 0] - open_.true_um[-1, 0]) * 1e3 < 0.05  # and its sensors see it
    assert abs(closed.true_um[-1, 0]) * 1e3 < 0.05 * expected_nm  # the integrator holds the tube still


def test_the_samples_drift_shifts_the_mapped_positions_and_the_mount_the_deflection():
    from twin.imaging.stages import acquisition_from_run

    cfg = apply_overrides(
        StageConfig(),
        {"scanner.drift_nm_per_min": RATE, "scanner.drift_walk_fraction": 0.0, "scanner.drift_sensed_fraction": 0.0},
    )
    run = _hold(apply_overrides(cfg, {"scanner.drift_nm_per_min": 0.0}), "closed")

    class SetPoints:  # held at the origin
        t_s = run.t_s
        x_um = np.zeros(len(run.t_s))
        y_um = np.zeros(len(run.t_s))

    t = run.t_s[::100]
    acq = acquisition_from_run(run, SetPoints, cfg, t, np.zeros((len(t), 2)), np.zeros(len(t)), FS / 100)
    shift = Drift.from_config(cfg).unsensed_nm(t)
    np.testing.assert_allclose(acq.planned_um * 1e3, shift[:, :2], atol=1e-9)
    np.testing.assert_allclose(acq.deflection_nm, shift[:, 2], atol=1e-9)
    assert acq.planned_um[-1, 0] * 1e3 > 4.0
    # constant force: the z loop follows the mount, so the height read from z carries its drift
    # and the deflection (the loop's error) does not
    z_nm = np.linspace(0.0, -5.0, len(t))
    cf = acquisition_from_run(
        run, SetPoints, cfg, t, np.zeros((len(t), 2)), np.zeros(len(t)), FS / 100, z_nm=z_nm, setpoint_nm=0.0
    )
    np.testing.assert_allclose(cf.height_nm, -z_nm + shift[:, 2], atol=1e-9)
    np.testing.assert_allclose(cf.deflection_nm, 0.0, atol=1e-9)
    assert abs(shift[-1, 2]) > 4.0
