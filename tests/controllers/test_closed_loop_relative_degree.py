"""The closed loop's relative degree comes from its state space, not from ss2tf's rounding.

``control.tf`` of the 15-state x loop leaves a residue of ~1e-14 where the first numerator
coefficient is exactly zero (how large depends on the BLAS kernel); read as a coefficient it makes
the model a sample faster than it is and the CLV inverse's static gain 8e-4 off (2 nm of E_rms on
the paper's CLV spirals). The relative degree is taken from the Markov parameters instead.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from controllers.closed_loop import ClosedLoopModel, inversion_polynomials, markov_relative_degree
from controllers.loops import LoopConfig
from twin.core.parameters import StageConfig
from twin.model.lti import StagePlant


def delayed_mode(delay: int, dt: float = 5e-5) -> control.StateSpace:
    """A lightly damped 570 Hz mode (ZOH) behind a shift register of ``delay`` samples: relative
    degree ``delay + 1``, built by hand, not from the twin."""
    w, z = 2 * np.pi * 570.0, 0.0045
    mode = control.c2d(control.ss([[0, 1], [-w * w, -2 * z * w]], [[0], [w * w]], [[1, 0]], [[0]]), dt)
    shift = control.ss(np.eye(delay, k=-1), np.eye(delay)[:, :1], np.eye(delay)[-1:], [[0]], dt)
    return control.series(shift, mode)


@pytest.mark.parametrize("delay", [1, 2, 3])
def test_markov_relative_degree_of_a_hand_built_delay(delay):
    assert markov_relative_degree(delayed_mode(delay)) == delay + 1


def test_the_inversion_polynomials_keep_a_hand_built_models_delay_and_gain():
    T = delayed_mode(2)
    (b, a), _ = inversion_polynomials(T)
    assert np.flatnonzero(b)[0] == 3
    assert b.sum() / a.sum() == pytest.approx(float(control.dcgain(T)), rel=1e-9)


def test_the_twins_x_loop_has_the_relative_degree_of_its_delay():
    """x: 98 µs of io delay + the sensor and ZOH lags = 2 samples at 20 kHz; its inverse keeps the gain."""
    cfg = StageConfig()
    model = ClosedLoopModel(StagePlant.from_stage_config(cfg), LoopConfig(), cfg.physics.fs_hz)
    T = model.diagonal("x")
    assert markov_relative_degree(T) == 2
    (b, a), _ = inversion_polynomials(T)
    assert np.flatnonzero(b)[0] == 2
    assert abs(b.sum() / a.sum() - float(control.dcgain(T))) < 1e-4
