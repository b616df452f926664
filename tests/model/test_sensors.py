"""Sensor chain: streaming and block forms agree; bandwidth and delay are what is configured."""

from __future__ import annotations

import numpy as np

from twin.core.parameters import StageConfig
from twin.model.sensors import SensorChain


def test_streaming_equals_block():
    c = SensorChain(StageConfig())
    p = np.cumsum(np.random.default_rng(0).normal(0, 0.01, (400, 2)), axis=0)
    blk = c.block(p, initial_um=p[0])
    out = [c.reset(p[0])] + [c.update(p[k]) for k in range(1, len(p))]
    np.testing.assert_allclose(np.array(out), blk, atol=1e-12)


def test_delay_and_bandwidth_from_a_slow_ramp():
    """A ramp is delayed by io delay + 1/(2 pi bandwidth) (first-order lag), per axis."""
    cfg = StageConfig()
    c = SensorChain(cfg)
    fs = cfg.physics.fs_hz
    t = np.arange(4000) / fs
    ramp = np.column_stack([t, t]) * 1e3  # 1 µm/ms
    y = c.block(ramp, initial_um=ramp[0])
    lag_s = (ramp[-1] - y[-1]) / 1e3
    expected = np.array([cfg.scanner.x.io_delay_us, cfg.scanner.y.io_delay_us]) * 1e-6 + 1 / (
        2 * np.pi * cfg.sensor.bandwidth_hz
    )
    np.testing.assert_allclose(lag_s, expected, rtol=1e-3)


def test_noise_is_seeded_and_sized():
    cfg = StageConfig()
    cfg.sensor.noise_nm_rms = 2.0
    a = SensorChain(cfg).block(np.zeros((20000, 2)))
    b = SensorChain(cfg).block(np.zeros((20000, 2)))
    np.testing.assert_array_equal(a, b)
    assert abs(a.std() * 1e3 / 2.0 - 1) < 0.03


def test_deflection_noise_is_applied_and_seeded():
    from twin.model.sensors import deflection_reading_nm

    cfg = StageConfig()
    d = np.full(50_000, 20.0)
    assert np.array_equal(deflection_reading_nm(d, cfg), d)  # default: ideal
    cfg.sensor.deflection_noise_nm_rms = 0.5
    a, b = deflection_reading_nm(d, cfg), deflection_reading_nm(d, cfg)
    np.testing.assert_array_equal(a, b)
    assert abs(np.std(a - d) / 0.5 - 1) < 0.02
