"""Calibration on records made outside the twin: a ZOH-discretised second-order mode, a one-pole
discrete sensor filter, an integer-sample delay and band-limited noise drives, written here with
scipy only (none of the twin's chain). The static gain, f_n and zeta come back, and the verification
reports the static gain's error on its own."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from twin.ident.calibrate import calibrate
from twin.ident.calibration_settings import CalibrationSection
from twin.ident.verification import verify
from twin.io.records import IdentRecord

#: the stage of the records: not the paper's, not the twin's structure
STAGE = {
    "f_n_hz": (600.0, 615.0),
    "zeta": (0.006, 0.010),
    "gain": (1.15, 0.95),
    "delay_samples": (2, 1),
    "sensor_hz": 8000.0,
}


def independent_record(fs_hz: float, duration_s: float = 8.0, seed: int = 1, noise_nm: float = 1.0) -> IdentRecord:
    rng = np.random.default_rng(seed)
    n = int(duration_s * fs_hz)
    b, a = signal.butter(4, [1.0, min(2000.0, 0.45 * fs_hz)], btype="band", fs=fs_hz)
    u = np.column_stack([signal.lfilter(b, a, rng.normal(size=n)) for _ in range(2)])
    u *= 0.5 / np.max(np.abs(u), axis=0)  # 0.5 Vpk, as the paper's identification
    y = np.empty_like(u)
    for i in range(2):
        wn = 2 * np.pi * STAGE["f_n_hz"][i]
        num, den, _ = signal.cont2discrete(
            ([STAGE["gain"][i] * wn**2], [1, 2 * STAGE["zeta"][i] * wn, wn**2]), 1 / fs_hz, method="zoh"
        )
        x = signal.lfilter(np.ravel(num), den, u[:, i])
        p = np.exp(-2 * np.pi * STAGE["sensor_hz"] / fs_hz)
        x = signal.lfilter([1 - p], [1, -p], x)  # one-pole discrete sensor filter, DC gain 1
        k = STAGE["delay_samples"][i]
        y[:, i] = np.r_[np.zeros(k), x[: n - k]] + rng.normal(0, noise_nm * 1e-3, n)
    return IdentRecord(f"independent {fs_hz:g} Hz", np.arange(n) / fs_hz, u, y)


@pytest.mark.parametrize("fs_hz", [20_000.0, 10_000.0])
def test_independent_records_calibrate_back(fs_hz):
    s = CalibrationSection()
    s.ident.resolution_hz = 1.0
    cal = calibrate([independent_record(fs_hz)], settings=s, estimate_noise=False)
    for i, ax in enumerate("xy"):
        a = cal.axes[ax]
        assert a.gain_um_per_v == pytest.approx(STAGE["gain"][i], rel=0.01), (ax, a.gain_um_per_v)
        assert a.zeta == pytest.approx(STAGE["zeta"][i], rel=0.05), (ax, a.zeta)
        assert a.f_n_hz == pytest.approx(STAGE["f_n_hz"][i], rel=0.002), (ax, a.f_n_hz)
    checks = verify(cal)
    for ax in "xy":
        assert abs(checks[ax].low_frequency_gain_error_percent) < 1.0, checks[ax].to_summary()
