"""Hysteresis and creep identified from quasi-static records made outside the twin.

The records: a Bouc-Wen hysteresis (Ismail, Ikhouane & Rodellar, Arch. Comput. Methods Eng. 16,
2009: ``dh = alpha du - beta |du| h - gamma du |h|``, integrated sample by sample in the drive),
the logarithmic creep law applied by convolving the drive's increments with its step response
``1 + g log10(max(t, t0) / t0)`` (scipy.signal.fftconvolve), then the noise record's stage
(test_calibrate_independent): a ZOH-discretised second-order mode resting at the first sample,
a one-pole discrete sensor filter, an integer-sample delay, and white sensor noise. None of it is the twin's Prandtl-Ishlinskii
operator or its bank of first-order creep elements. The calibrated twin (MuJoCo, the record's
drives through its drive chain) must make the record's loop within 10 %, and the creep
coefficient must come back within 10 %.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from test_calibrate_independent import STAGE, independent_record
from twin.core.errors import ConfigError
from twin.ident.calibrate import calibrate
from twin.ident.calibration_settings import CalibrationSection
from twin.ident.verification import verify_loops
from twin.ident.quasi_static import drive_reversals, last_cycle, record_loop_width_percent
from twin.io.records import IdentRecord
from twin.model.piezo import PrandtlIshlinskii, loop_width_percent

FS_HZ = 20_000.0
CREEP_GAMMA = 0.012
CREEP_T0_S = 0.1


def bouc_wen(u: np.ndarray, alpha: float, beta: float, gamma: float) -> np.ndarray:
    h = np.empty_like(u)
    hk = 0.0
    du = np.diff(u, prepend=u[0])
    for k in range(u.size):
        d = du[k]
        hk += alpha * d - beta * abs(d) * hk - gamma * d * abs(hk)
        h[k] = hk
    return h


def log_creep(x: np.ndarray, fs_hz: float, g: float, t0_s: float) -> np.ndarray:
    t = np.arange(x.size) / fs_hz
    step = 1 + g * np.log10(np.maximum(t, t0_s) / t0_s)
    return signal.fftconvolve(np.diff(x, prepend=x[0]), step)[: x.size] + x[0]


def triangle_then_hold(
    amplitude_v: float, cycles: int = 3, hold_s: float = 5.0, fs_hz: float = FS_HZ, hold: bool = True
) -> np.ndarray:
    t = np.arange(int(cycles * fs_hz)) / fs_hz
    tri = amplitude_v * signal.sawtooth(2 * np.pi * t, 0.5)
    if not hold:
        return tri
    return np.r_[tri, np.linspace(tri[-1], amplitude_v, int(0.1 * fs_hz)), np.full(int(hold_s * fs_hz), amplitude_v)]


def quasi_static_record(amplitude_v: float, bw: tuple, hold: bool = True, seed: int = 3) -> IdentRecord:
    u = triangle_then_hold(amplitude_v, hold=hold)
    drives = np.column_stack([u, -u])
    y = np.empty_like(drives)
    rng = np.random.default_rng(seed)
    for i in range(2):
        x = log_creep(drives[:, i] - bouc_wen(drives[:, i], *bw), FS_HZ, CREEP_GAMMA, CREEP_T0_S)
        wn = 2 * np.pi * STAGE["f_n_hz"][i]
        num, den, _ = signal.cont2discrete(
            ([STAGE["gain"][i] * wn**2], [1, 2 * STAGE["zeta"][i] * wn, wn**2]), 1 / FS_HZ, method="zoh"
        )
        b = np.ravel(num)
        x = signal.lfilter(b, den, x, zi=signal.lfilter_zi(b, den) * x[0])[0]
        p = np.exp(-2 * np.pi * STAGE["sensor_hz"] / FS_HZ)  # the noise record's sensor filter and delay
        x = signal.lfilter([1 - p], [1, -p], x, zi=[p * x[0]])[0]
        k = STAGE["delay_samples"][i]
        y[:, i] = np.r_[np.full(k, x[0]), x[: x.size - k]] + rng.normal(0, 1e-3, x.size)
    return IdentRecord(f"bouc-wen {amplitude_v:g} V", np.arange(u.size) / FS_HZ, drives, y)


def _settings(**calib) -> CalibrationSection:
    s = CalibrationSection()
    s.ident.resolution_hz = 1.0
    for k, v in calib.items():
        setattr(s.calib, k, v)
    return s


@pytest.fixture(scope="module")
def noise_record():
    return independent_record(FS_HZ)


# a voltage-driven tube at 40 % of its range, and a charge-driven one at the paper's 12 %
@pytest.mark.parametrize("amplitude_v, bw", [(18.0, (0.1, 0.02, 0.005)), (5.0, (0.02, 0.01, 0.002))])
def test_loops_and_creep_of_an_independent_record_come_back(noise_record, amplitude_v, bw):
    qs = quasi_static_record(amplitude_v, bw)
    cal = calibrate([noise_record, qs], settings=_settings(), estimate_noise=False)
    assert cal.not_identified == {}
    assert [r.source for r in cal.quasi_static_records] == [qs.source]
    loops = verify_loops(cal)
    for ax in "xy":
        v = loops[ax]
        assert v.record_loop_width_percent > 0.3, v.to_summary()  # a loop worth identifying
        assert v.twin_loop_width_percent == pytest.approx(v.record_loop_width_percent, rel=0.10), v.to_summary()
        assert cal.quasi_static[ax].fit.creep_gamma_per_decade == pytest.approx(CREEP_GAMMA, rel=0.10)
    values = cal.values
    assert values["scanner.hysteresis"] is True and values["scanner.creep"] is True
    assert values["scanner.creep_gamma_per_decade"] == pytest.approx(CREEP_GAMMA, rel=0.10)
    assert "calibrated from" in cal.provenance["scanner.creep_gamma_per_decade"]


def test_without_a_quasi_static_record_hysteresis_is_not_identified(noise_record):
    cal = calibrate([noise_record], settings=_settings(), estimate_noise=False)
    assert set(cal.not_identified) == {"hysteresis", "creep"}
    assert "scanner.hysteresis" not in cal.values and verify_loops(cal) == {}
    with pytest.raises(ConfigError, match=r"calib\.quasi_static = required.*hysteresis cannot be identified"):
        calibrate([noise_record], settings=_settings(quasi_static="required"), estimate_noise=False)


def test_a_triangle_alone_identifies_the_loop_but_not_the_creep(noise_record):
    qs = quasi_static_record(18.0, (0.1, 0.02, 0.005), hold=False)
    cal = calibrate([noise_record, qs], settings=_settings(), estimate_noise=False)
    assert list(cal.not_identified) == ["creep"] and "held" in cal.not_identified["creep"]
    assert cal.values["scanner.hysteresis"] is True and "scanner.creep" not in cal.values
    with pytest.raises(ConfigError, match=r"creep cannot be identified.*calib\.creep_hold_min_s"):
        calibrate([noise_record, qs], settings=_settings(quasi_static="required"), estimate_noise=False)


def test_quasi_static_records_alone_are_refused_and_off_ignores_them(noise_record):
    qs = quasi_static_record(5.0, (0.02, 0.01, 0.002), hold=False)
    with pytest.raises(ConfigError, match="needs a dynamic record"):
        calibrate([qs], settings=_settings(), estimate_noise=False)
    cal = calibrate([noise_record, qs], settings=_settings(quasi_static="off"), estimate_noise=False)
    assert cal.quasi_static == {} and set(cal.not_identified) == {"hysteresis", "creep"}


def test_a_misspelt_mode_is_refused_with_the_closest():
    with pytest.raises(ConfigError, match=r"calib\.quasi_static must be one of.*did you mean 'required'"):
        _settings(quasi_static="requird").validate()


def test_reversals_of_a_noisy_triangle():
    rng = np.random.default_rng(0)
    u = triangle_then_hold(10.0, cycles=3, hold=False, fs_hz=1000.0) + rng.normal(0, 0.05, 3000)
    idx, kind = drive_reversals(u)
    # sawtooth(width 0.5) from -A: maxima at 0.5, 1.5, 2.5 s, minima at 1, 2 s
    assert kind.tolist() == [1, -1, 1, -1, 1]
    assert np.all(np.abs(idx - np.array([500, 1000, 1500, 2000, 2500])) <= 15), idx
    cycle = last_cycle(u)
    assert cycle.start == idx[-3] and cycle.stop == idx[-1] + 1
    assert last_cycle(np.linspace(0, 1, 100)) is None


def test_binned_loop_width_is_the_exact_one_on_a_clean_loop():
    op = PrandtlIshlinskii.from_loop_width(12.0, 100.0, n=20)
    u = triangle_then_hold(50.0, cycles=2, hold=False, fs_hz=4000.0)
    y = op.apply(u)[0]
    exact = loop_width_percent(u[-4000:], y[-4000:])
    assert record_loop_width_percent(u, y) == pytest.approx(exact, rel=0.02)


def test_slow_records_and_noise_records_fall_on_either_side_of_the_threshold(noise_record):
    from twin.ident.calibration_settings import CalibrationConfig
    from twin.ident.record_checks import is_quasi_static_record

    cal = CalibrationConfig()
    step = np.r_[np.zeros(int(FS_HZ)), np.full(int(20 * FS_HZ), 5.0)]
    for u in (triangle_then_hold(5.0, hold=False), triangle_then_hold(5.0), step):
        rec = IdentRecord(
            "slow", np.arange(u.size) / FS_HZ, np.column_stack([u, np.zeros_like(u)]), np.zeros((u.size, 2))
        )
        assert is_quasi_static_record(rec, cal)
    assert not is_quasi_static_record(noise_record, cal)
