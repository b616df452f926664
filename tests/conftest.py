"""Shared fixtures: stages and measured FRFs are expensive, so build them once per session."""

from __future__ import annotations

import pytest

from twin.core.parameters import StageConfig


@pytest.fixture(scope="session")
def scanner_stage():
    from twin.model.stage import Stage

    return Stage(StageConfig(), tier="scanner")


@pytest.fixture(scope="session")
def scanner_frf(scanner_stage):
    """Open-loop FRF of the scanner tier, 0.5 Hz lines over 10 Hz-2 kHz."""
    from twin.ident.stage_frf import measure_stage_frf

    return measure_stage_frf(scanner_stage, 10.0, 2000.0, period_s=2.0, settle_s=1.0)


@pytest.fixture(scope="session")
def spiral_drive():
    """``make(duration_s, f_hz, r0_um, r1_um)``: voltages (n, 2) at the default controller rate of a
    spiral whose radius grows linearly from r0 to r1 (the lever-pass tests' drive)."""
    import numpy as np

    fs = StageConfig().physics.fs_hz

    def make(duration_s, f_hz, r0_um, r1_um):
        n = int(duration_s * fs)
        t = np.arange(n) / fs
        r = r0_um + (r1_um - r0_um) * t / t[-1]
        return np.column_stack([r * np.cos(2 * np.pi * f_hz * t), r * np.sin(2 * np.pi * f_hz * t)])

    return make
