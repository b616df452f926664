"""The hysteresis compensation of an open-loop drive (controllers.compensation): the tube's chain of
the compensated drive is the linear tube's drive; what the amplifier cannot give is refused."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.compensation import amplifier_limit_v, compensate_hysteresis
from controllers.loops import LoopConfig
from twin.core.config import apply_overrides
from twin.core.errors import ConfigError
from twin.core.parameters import StageConfig
from twin.model.drive import DriveChain

from conftest import linear_tube

pytestmark = pytest.mark.smoke

#: hysteresis alone: what the compensation removes (creep is not compensated)
VOLTAGE = {"scanner.hysteresis": True, "scanner.creep": False, "scanner.drive": "voltage"}


def _spiral(n=6000, r_um=6.0):
    t = np.arange(n) / 20_000.0
    r = r_um * t / t[-1]
    return np.column_stack([r * np.cos(2 * np.pi * 30 * t), r * np.sin(2 * np.pi * 30 * t)])


@pytest.mark.parametrize("u0", [(0.0, 0.0), (2.0, -1.0)])
def test_the_compensated_drive_strains_as_the_linear_tube(u0):
    cfg, loop = apply_overrides(StageConfig(), VOLTAGE), LoopConfig()
    cmd = _spiral() + np.asarray(u0)
    comp, info = compensate_hysteresis(cmd, cfg, loop, np.asarray(u0))
    ff = np.array([loop.x.feedforward_v_per_um, loop.y.feedforward_v_per_um])
    chain = DriveChain.from_config(cfg, cfg.physics.fs_hz)
    v = chain.apply(comp * ff, np.asarray(u0))
    np.testing.assert_allclose(v, cmd * ff, atol=1e-9)
    assert np.max(np.abs(comp - cmd)) > 1e-3  # it did pre-distort
    assert info["limit_v"] == amplifier_limit_v(cfg) == 50.0


def test_beyond_the_amplifiers_limit_is_refused_with_the_limit_named():
    cfg = apply_overrides(StageConfig(), VOLTAGE)
    with pytest.raises(ConfigError, match=r"beyond the amplifier's limit ±50 V"):
        compensate_hysteresis(_spiral(r_um=70.0), cfg, LoopConfig(), np.zeros(2))  # 53 V needed


def test_without_hysteresis_there_is_nothing_to_compensate():
    with pytest.raises(ConfigError, match="scanner.hysteresis=on"):
        compensate_hysteresis(_spiral(), linear_tube(), LoopConfig(), np.zeros(2))


def test_the_closed_loop_is_refused_a_feed_forward_before_anything_runs():
    from controllers.loops import ControllerSection
    from twin.imaging import ImagingConfig
    from twin.imaging.stages import plan_scan

    with pytest.raises(ConfigError, match="feed-forward for the open loop"):
        plan_scan(
            apply_overrides(StageConfig(), VOLTAGE),
            ControllerSection().controller,
            ImagingConfig(curves=8, compensation="hysteresis"),
        )
