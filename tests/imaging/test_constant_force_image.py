"""The constant-force slow-scan image against the grating: step, period, error image.

The paper-size scan (CAV 5 Hz, 512 curves, r = 6 µm, 51.1 s simulated) is ``slow`` (~40 s);
the default suite runs the same checks on a 24-curve, 3 µm scan at 5 Hz.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers.loops import LoopConfig
from twin.core.parameters import StageConfig
from twin.imaging import ImagingConfig, form_images, image_quality_summary, run_scan


def _image(curves, radius_um, feedback):
    cfg = StageConfig()
    s = ImagingConfig(curves=curves, radius_um=radius_um, freq_hz=5.0, feedback=feedback)
    traj, _, acq, info = run_scan(cfg, LoopConfig(), s, show_progress=False)
    signal = "height" if feedback == "constant-force" else "deflection"
    images, _, truth = form_images(acq, traj, cfg, signal=signal)
    q = image_quality_summary(images, truth, traj.pixel_pitch_um)["planned"]
    err = None
    if feedback == "constant-force":
        err = form_images(acq, traj, cfg, signal="error")[0]["planned"]
    return q, err, info


def _check(curves, radius_um, period_tol_um):
    q, err, info = _image(curves, radius_um, "constant-force")
    ch, _, _ = _image(curves, radius_um, "constant-height")
    assert info["feedback"] == "constant-force" and info["lever_stepping_used"] == "constant-force events"
    assert q["step_height_nm"] == pytest.approx(20.0, abs=1.0)
    assert q["period_um"] == pytest.approx(3.0, abs=period_tol_um)
    e_rms = float(np.sqrt(np.nanmean(err**2)))
    assert e_rms <= ch["step_height_nm"] / 10  # 10x below the constant-height image's step signal
    return q, e_rms, ch


def test_constant_force_slow_scan_small():
    _check(24, 3.0, 0.1)  # a 3 µm disc holds two periods: the period is measured to ~3 %


@pytest.mark.slow
def test_constant_force_paper_size_image():
    q, e_rms, ch = _check(512, 6.0, 0.03)
    assert q["height_rms_error_nm"] < ch["height_rms_error_nm"] + 1.0
