"""Internal-model control: zero steady-state error at its frequency on the LTI twin, the CAV
target at 1131 rad/s with the margins, refusals, and the user-controller factory."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from controllers.custom import StateSpaceController, builtin_statespace, load_controller
from controllers.design import DesignSpec, margins
from controllers.internal_model import (
    InternalModelConfig,
    design_axis_internal_model,
    design_internal_model,
    loop_margins,
    resonator,
    rotation_form,
)
from controllers.loops import LoopConfig
from twin.core.errors import ConfigError
from twin.core.parameters import StageConfig
from twin.model.lti import StagePlant, freqresp, simulate_closed_loop
from twin.scan.patterns import cav_spiral
from twin.scan.tracking import tracking_error_rms_nm

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)

FS = 20_000.0


@pytest.fixture(scope="module")
def plant():
    return StagePlant.from_stage_config(StageConfig())


def test_zero_steady_state_error_at_its_frequency(plant):
    """A 100 Hz sine of constant amplitude: the error dies out with the resonator's decay rate;
    the PPF + integral loop keeps a steady error of |S(j 2 pi 100)| x the amplitude."""
    f, amp = 100.0, 2.0
    d = design_internal_model(plant, LoopConfig(), {"x": (f,), "y": (f,)}, FS)
    sigma = min(d.x.sigma_rad_s + d.y.sigma_rad_s)
    t = np.arange(int(FS * (12 / sigma + 0.05))) / FS
    ref = np.column_stack([amp * np.sin(2 * math.pi * f * t), amp * np.cos(2 * math.pi * f * t) - amp])
    last = t > t[-1] - 0.02  # the last two periods
    imc = simulate_closed_loop(plant, StateSpaceController(d.ss, FS), ref)
    ppf = simulate_closed_loop(plant, StateSpaceController(builtin_statespace(LoopConfig(), FS), FS), ref)
    e_imc = tracking_error_rms_nm(ref[last], imc.sensor_um[last])
    e_ppf = tracking_error_rms_nm(ref[last], ppf.sensor_um[last])
    assert e_imc < 1e-3 * amp * 1e3  # < 1e-3 of the amplitude after 12 time constants (exp(-12) = 6e-6)
    assert e_ppf > 100 * e_imc


def test_cav_target_feedback_only(plant):
    """CAV at 1131 rad/s, r = 6 µm, 512 curves, no shaping: E_rms <= 0.3 % of the diameter
    with GM >= 6 dB and PM >= 45 deg on the twin's model (issue target; LTI twin)."""
    tr = cav_spiral(6.0, 512, 1131.0, FS)
    d = design_internal_model(plant, LoopConfig(), tr.reference_hz, FS)
    for ax in (d.x, d.y):
        assert ax.gm_db >= 6.0 - 1e-9 and ax.pm_deg >= 45.0 - 1e-9 and ax.spectral_radius < 1
        assert ax.frequencies_hz == (1131.0 / (2 * math.pi),)
    r = simulate_closed_loop(plant, StateSpaceController(d.ss, FS), tr.xy_um)
    e = tracking_error_rms_nm(tr.xy_um, r.sensor_um)
    assert e <= 0.003 * 12_000.0
    # the residual is the lag of the growing amplitude: about (P f) / sigma (module docstring)
    lag = tr.pitch_um * 1e3 * tr.f_hz / min(d.x.sigma_rad_s + d.y.sigma_rad_s)
    assert 0.3 * lag < e < 3 * lag


def test_reported_margins_are_those_of_the_loop(plant):
    """Recompute the loop (I + R) T_d from the returned controller: the margins agree."""
    from controllers.design import design_grid, loop_response

    loop = LoopConfig()
    p = plant.axis("x").discrete(FS)
    ax = design_axis_internal_model(p, loop, "x", (180.0,), FS)
    f = np.unique(
        np.concatenate([design_grid(p), 180.0 + np.geomspace(1e-6, 50, 3000), 180.0 - np.geomspace(1e-6, 50, 3000)])
    )
    G = freqresp(p, f)
    Td = loop_response(G, f, loop.x.ppf, 0.0, FS).Td
    ce = freqresp(
        control.ss(ax.controller.A, ax.controller.B[:, :1], ax.controller.C, ax.controller.D[:, :1], dt=1 / FS), f
    )
    m = loop_margins(ce * Td, f, (180.0,))
    assert m["gm_db"] == pytest.approx(ax.gm_db, abs=0.05) and m["pm_deg"] == pytest.approx(ax.pm_deg, abs=0.5)
    assert m["gm_db"] >= 6.0 and m["pm_deg"] >= 45.0
    # interpolated across the resonator's pole, the plain margins would see a crossing that is not there
    assert margins(ce * Td, f)["f_gm_hz"] == pytest.approx(180.0, abs=1e-6)


def test_designs_that_miss_the_margins_are_refused(plant):
    p = plant.axis("x").discrete(FS)
    with pytest.raises(ConfigError, match=r"axis x: no internal model at 180 Hz keeps GM >= 40 dB"):
        design_axis_internal_model(p, LoopConfig(), "x", (180.0,), FS, spec=DesignSpec(gm_min_db=40.0))
    with pytest.raises(ConfigError, match="needs frequencies in"):
        design_axis_internal_model(p, LoopConfig(), "x", (12_000.0,), FS)
    with pytest.raises(ConfigError, match="imc.sigma_min_rad_s"):
        InternalModelConfig(sigma_min_rad_s=10.0, sigma_max_rad_s=5.0).validate()
    with pytest.raises(
        ConfigError, match=r"slowest pole decaying at .* resonators 0.2 Hz apart act as one double pole"
    ):
        design_axis_internal_model(p, LoopConfig(), "x", (30.0, 30.2), FS)  # a rosette's f_1, f_2 at a 5 s frame
    with pytest.raises(ConfigError, match="declares none"):
        design_internal_model(plant, LoopConfig(), None, FS)


def test_rotation_form_realises_the_resonator():
    t = 3.0 * resonator(2 * math.pi * 5.0, 1.2, FS)
    ss = rotation_form(t)
    A = np.asarray(ss.A)
    np.testing.assert_allclose(A @ A.T, np.eye(2), atol=1e-14)  # a rotation
    f = np.array([1.0, 4.9, 7.0, 300.0])
    np.testing.assert_allclose(freqresp(ss, f), freqresp(t, f), rtol=1e-8)


def test_the_factory_builds_it_for_a_trajectory():
    cfg = StageConfig()
    tr = cav_spiral(1.0, 16, 2 * math.pi * 50.0, FS)
    c = load_controller("internal-model", cfg, FS, trajectory=tr)
    assert isinstance(c, StateSpaceController) and c.name == "internal-model" and c.nstates == 2 * (1 + 2 + 2)
    with pytest.raises(ConfigError, match="needs the scan's frequencies"):
        load_controller("internal-model", cfg, FS)
    # the run's PPF + integral loop is the one kept underneath: a different K_I changes the design
    loop = LoopConfig()
    loop.x.integrator.ki_per_s = 300.0
    d = load_controller("internal-model", cfg, FS, trajectory=tr, loop=loop)
    assert not np.allclose(np.asarray(d.sys.C), np.asarray(c.sys.C))  # the gains (A holds only the poles)
