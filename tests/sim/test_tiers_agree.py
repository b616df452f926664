"""The fast tier (scanner loop, then lever pass) reproduces the full tier.

Full: scanner, lever and contact stepped together at 1 µs with the controller in the loop.
Fast: the closed loop on the RK4 scanner model at 20 kHz, then the recorded voltages
replayed through the full MJCF (lever + contact) in C. The tube does not feel nN tip
forces, so the two must give the same image; the issue's bound is 0.5 nm rms.
"""

from __future__ import annotations

import numpy as np
import pytest

from controllers.loops import LoopConfig
from twin.imaging import ImagingConfig, form_images, run_scan
from twin.core.parameters import StageConfig


@pytest.fixture(scope="module")
def tier_runs():
    cfg = StageConfig()
    out = {}
    for tier, slices in (("fast", 1), ("full", 0), ("fast-sliced", 4)):
        s = ImagingConfig(curves=64, freq_hz=30.0, radius_um=3.0, tier=tier.split("-")[0], slices=slices, threads=2)
        traj, run, acq, info = run_scan(cfg, LoopConfig(), s, show_progress=False)
        images, _, truth = form_images(acq, traj, cfg)
        out[tier] = (images["planned"], acq, truth)
    return out


def _rms(a, b):
    d = a - b
    ok = np.isfinite(d)
    return float(np.sqrt(np.mean(d[ok] ** 2)))


def test_fast_and_full_images_agree_at_30hz(tier_runs):
    fast, full = tier_runs["fast"], tier_runs["full"]
    assert _rms(fast[0], full[0]) < 0.5
    # and the scanner moved the same way in both (sub-nm): ZOH-blended implicitfast vs RK4
    assert np.max(np.abs(fast[1].true_um - full[1].true_um)) * 1e3 < 0.1


def test_time_sliced_lever_pass_matches_serial(tier_runs):
    """4 slices with 5 ms warm-up vs one serial pass: the slice-boundary error on the image."""
    assert _rms(tier_runs["fast-sliced"][0], tier_runs["fast"][0]) < 0.5


def test_images_show_the_grating(tier_runs):
    from twin.imaging.metrics import step_height_nm

    img, _, truth = tier_runs["full"]
    assert abs(step_height_nm(img) - 20.0) < 1.0
