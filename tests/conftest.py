"""Shared fixtures: stages and measured FRFs are expensive, so build them once per session."""

from __future__ import annotations

import pytest

from twin.parameters import StageConfig


@pytest.fixture(scope="session")
def scanner_stage():
    from twin.stage import Stage

    return Stage(StageConfig(), tier="scanner")


@pytest.fixture(scope="session")
def scanner_frf(scanner_stage):
    """Open-loop FRF of the scanner tier, 0.5 Hz lines over 10 Hz-2 kHz."""
    from twin.frf import measure_stage_frf

    return measure_stage_frf(scanner_stage, 10.0, 2000.0, period_s=2.0, settle_s=1.0)
