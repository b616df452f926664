"""twin.model.lti.feedback_loop, the one loop closure, against python-control's interconnect."""

from __future__ import annotations

import numpy as np
import pytest
import control

from controllers.discrete import DiscreteController
from controllers.loops import LoopConfig
from twin.core.parameters import StageConfig
from twin.model.lti import StagePlant, feedback_loop


def _interconnect(P, K, ny, noise, reference, plant_input):
    nu = P.ninputs
    nz = P.noutputs - ny

    def sig(p, n):
        return [f"{p}[{i}]" for i in range(n)]

    Pn = control.ss(P.A, P.B, P.C, P.D, dt=P.dt, inputs=sig("up", nu), outputs=sig("y", ny) + sig("z", nz))
    Kn = control.ss(K.A, K.B, K.C, K.D, dt=K.dt, inputs=sig("r", ny) + sig("m", ny), outputs=sig("u", nu))
    parts = [
        Pn,
        Kn,
        control.summing_junction(["y", "n"] if noise else ["y"], "m", dimension=ny),
        control.summing_junction(["u", "d"] if plant_input else ["u"], "up", dimension=nu),
    ]
    ins = (sig("r", ny) if reference else []) + (sig("n", ny) if noise else []) + (sig("d", nu) if plant_input else [])
    return control.interconnect(
        parts, inplist=ins, outlist=sig("m", ny) + sig("z", nz) + sig("up", nu), check_unused=False
    )


@pytest.mark.parametrize(
    "noise, reference, plant_input",
    [(False, True, False), (True, True, False), (False, False, True), (True, True, True)],
)
def test_feedback_loop_is_python_controls_interconnection(noise, reference, plant_input):
    cfg = StageConfig()
    fs = cfg.physics.fs_hz
    P = StagePlant.from_stage_config(cfg).discrete(fs)  # u -> [y_x, y_y, p_x, p_y]
    K = DiscreteController(LoopConfig(), fs).ss()
    ours = feedback_loop(P, K, 2, sensor_noise=noise, reference=reference, plant_input=plant_input)
    theirs = _interconnect(P, K, 2, noise, reference, plant_input)
    for M in "ABCD":
        a, b = np.asarray(getattr(ours, M)), np.asarray(getattr(theirs, M))
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(1.0, np.abs(b).max()))
    assert ours.dt == P.dt
    # closing the loop on the stage: stable, and the integrators track a step (T(1) = I)
    if reference and not plant_input:
        assert np.max(np.abs(np.linalg.eigvals(ours.A))) < 1
        np.testing.assert_allclose(np.asarray(control.dcgain(ours))[:2, :2], np.eye(2), atol=1e-9)


def test_a_mismatched_controller_is_refused():
    cfg = StageConfig()
    P = StagePlant.from_stage_config(cfg).discrete(cfg.physics.fs_hz)
    with pytest.raises(Exception, match="must map 4 inputs"):
        feedback_loop(P, control.ss([], [], [], np.zeros((2, 2)), dt=P.dt), 2)
