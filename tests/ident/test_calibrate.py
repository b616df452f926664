"""Calibration from lab records (twin/ident/calibrate.py and the modules it composes): records made
by the twin with another stage and sensor noise are calibrated back, the calibrated twin replays
them, bad records are refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.core.config import apply_overrides, load_toml
from twin.core.errors import ConfigError
from twin.core.parameters import StageConfig
from twin.ident.calibrate import calibrate, rk4_substeps
from twin.ident.calibrated_toml import calibration_toml
from twin.ident.calibration_settings import CalibrationSection
from twin.ident.experiment import twin_record
from twin.ident.record_checks import check_record, flat_top_fraction
from twin.ident.verification import verify
from twin.io.records import IdentRecord
from twin.model.stage import Stage

#: a "lab stage" unlike the paper's: every scanner value changed, 1 nm of sensor noise
LAB = {
    "scanner.x.f_n_hz": 612.0,
    "scanner.x.zeta": 0.006,
    "scanner.x.gain_um_per_v": 1.13,
    "scanner.x.io_delay_us": 61.0,
    "scanner.y.f_n_hz": 545.0,
    "scanner.y.zeta": 0.011,
    "scanner.y.gain_um_per_v": 0.91,
    "scanner.y.io_delay_us": 30.0,
    "scanner.coupling_db": -36.0,
    "sensor.noise_nm_rms": 1.0,
    "sensor.seed": 7,
}


def settings(resolution_hz=0.5):
    s = CalibrationSection()
    s.ident.resolution_hz = resolution_hz
    return s


@pytest.fixture(scope="module")
def lab():
    return apply_overrides(StageConfig(), LAB)


@pytest.fixture(scope="module")
def single_axis(lab):
    """One record per axis (one drive at a time), 9 s each at 20 kHz."""
    st = Stage(lab, scene="scanner")
    recs = [twin_record(st, ("x",), 9.0, seed=3, source="x.csv"), twin_record(st, ("y",), 9.0, seed=4, source="y.csv")]
    cal = calibrate(recs, settings=settings())
    return recs, cal, verify(cal)


def test_recovers_the_lab_stage(lab, single_axis):
    _, cal, _ = single_axis
    for ax in ("x", "y"):
        true, got = getattr(lab.scanner, ax), cal.axes[ax]
        assert abs(got.f_n_hz / true.f_n_hz - 1) < 0.002, (ax, got.f_n_hz)
        assert abs(got.zeta / true.zeta - 1) < 0.05, (ax, got.zeta)
        assert abs(got.gain_um_per_v / true.gain_um_per_v - 1) < 0.01, (ax, got.gain_um_per_v)
        assert abs(got.io_delay_us - true.io_delay_us) < 3.0, (ax, got.io_delay_us)
    # both directions measured, one record each; the twin's symmetric coupling is their mean
    assert set(cal.coupling_db) == {"y_from_x", "x_from_y"}
    assert all(abs(v + 36.0) < 1.0 for v in cal.coupling_db.values())
    assert abs(cal.config.scanner.coupling_db + 36.0) < 1.0
    assert 0.8 < cal.noise_nm_rms < 1.25
    assert cal.config.physics.fs_hz == 20_000.0


def test_calibrated_twin_replays_the_record(single_axis):
    _, cal, checks = single_axis
    for ax, v in checks.items():
        assert v.check_hi_hz == pytest.approx(1.5 * cal.axes[ax].f_n_hz)
        assert v.max_mag_db_to_check < 1.0 and v.max_phase_deg_to_check < 5.0, (ax, v.to_summary())
        assert np.sum(v.coherent & (v.f_hz <= v.check_hi_hz)) > 1000


def test_uncalibrated_twin_does_not_replay_it(single_axis):
    """The check can fail: the paper's stage against the lab's record misses by far more."""
    _, cal, _ = single_axis
    import dataclasses

    wrong = dataclasses.replace(
        cal, config=apply_overrides(cal.config, {"scanner.x.f_n_hz": 570.0, "scanner.y.f_n_hz": 578.0})
    )
    checks = verify(wrong)
    assert all(v.max_mag_db_to_check > 10 for v in checks.values())


def test_toml_is_a_config_with_provenance(single_axis, tmp_path):
    _, cal, _ = single_axis
    text = calibration_toml(cal)
    p = tmp_path / "calibrated.toml"
    p.write_text(text)
    ov = load_toml(p)
    cfg = apply_overrides(StageConfig(), ov)
    for name, value in cal.values.items():
        obj = cfg
        for part in name.split("."):
            obj = getattr(obj, part)
        assert obj == value, name
        line = next(
            ln for ln in text.splitlines() if ln.startswith(name.rpartition(".")[2] + " = ") and str(value)[:6] in ln
        )
        assert "calibrated from" in line or "chosen for" in line, line
    assert "calibrated from x.csv" in text and "calibrated from y.csv" in text


def test_both_drives_at_once(lab):
    st = Stage(lab, scene="scanner")
    rec = twin_record(st, ("x", "y"), 9.0, seed=5, source="both.csv")
    assert check_record(rec, settings()) == ("x", "y")
    cal = calibrate([rec], settings=settings())
    assert set(cal.axes) == {"x", "y"} and set(cal.coupling_db) == {"y_from_x", "x_from_y"}
    for ax in ("x", "y"):
        true, got = getattr(lab.scanner, ax), cal.axes[ax]
        assert abs(got.f_n_hz / true.f_n_hz - 1) < 0.002 and abs(got.zeta / true.zeta - 1) < 0.05
        assert abs(got.gain_um_per_v / true.gain_um_per_v - 1) < 0.01


def test_one_axis_only_keeps_the_other(lab):
    st = Stage(lab, scene="scanner")
    rec = twin_record(st, ("y",), 6.0, seed=1, source="y-only.csv")
    cal = calibrate([rec], settings=settings())
    assert set(cal.axes) == {"y"}
    assert cal.config.scanner.x == StageConfig().scanner.x  # not calibrated: the base values
    assert "scanner.x.f_n_hz" not in cal.provenance and list(cal.coupling_db) == ["x_from_y"]


def test_rk4_substeps():
    assert rk4_substeps(570.0, 0.0045, 20_000.0) == 1  # the paper's stage: w h = 0.18 rad
    assert rk4_substeps(640.0, 0.008, 5_000.0) == 3  # w h = 0.80 rad: 0.0023 of numerical damping in one step
    theta = 2 * math.pi * 640 / 5000 / 3
    assert theta**5 / 144 < 0.01 * 0.008 and theta**4 / 120 < 1e-4


# -- bad records: refused before any fitting ------------------------------------------------------
def _synthetic(n=60_000, fs=20_000.0, seed=0, f_n=570.0, zeta=0.01, noise_um=0.0, both=False):
    """A record of a second-order mode (no MuJoCo): scipy's lfilter of the ZOH-discretised mode."""
    from scipy import signal

    rng = np.random.default_rng(seed)
    u = np.zeros((n, 2))
    u[:, 0] = 0.2 * rng.standard_normal(n)
    if both:
        u[:, 1] = 0.2 * rng.standard_normal(n)
    w = 2 * np.pi * f_n
    b, a, _ = signal.cont2discrete(([w * w], [1, 2 * zeta * w, w * w]), 1 / fs, "zoh")
    y = np.column_stack([signal.lfilter(np.squeeze(b), a, u[:, j]) for j in range(2)])
    y = y + 0.03 * y[:, ::-1]  # -30 dB of coupling each way
    y += noise_um * rng.standard_normal(y.shape)
    return IdentRecord("synthetic.csv", np.arange(n) / fs, u, y)


def test_synthetic_record_is_accepted():
    """The bad-record tests below change one thing of this record."""
    cal = calibrate([_synthetic()], settings=settings(2.0), estimate_noise=False)
    assert abs(cal.axes["x"].f_n_hz / 570.0 - 1) < 0.002


def test_too_short_is_refused():
    with pytest.raises(ConfigError, match="too short.*Welch segments.*need"):
        calibrate([_synthetic(n=30_000)], settings=settings(0.5))


def test_saturation_is_refused():
    r = _synthetic()
    top = 0.7 * np.max(np.abs(r.sensor_um[:, 0]))
    clipped = IdentRecord(
        r.source, r.t_s, r.drive_v, np.column_stack([np.clip(r.sensor_um[:, 0], -top, top), r.sensor_um[:, 1]])
    )
    assert flat_top_fraction(clipped.sensor_um[:, 0], 3) > 1e-3 and flat_top_fraction(r.sensor_um[:, 0], 3) == 0
    with pytest.raises(ConfigError, match="sensor_x_um is saturated"):
        calibrate([clipped], settings=settings(2.0))


def test_low_coherence_is_refused():
    with pytest.raises(ConfigError, match="coherence too low for x"):
        calibrate([_synthetic(noise_um=2.0)], settings=settings(2.0))


def test_sample_rate_too_low_is_refused():
    with pytest.raises(ConfigError, match="sample rate 5000 Hz is too low.*fs/4"):
        calibrate([_synthetic(n=40_000, fs=5000.0, f_n=1500.0)], settings=settings(1.0))


def test_correlated_drives_are_refused():
    r = _synthetic(both=True)
    u = r.drive_v.copy()
    u[:, 1] = 0.5 * u[:, 0] + 0.5 * u[:, 1]
    with pytest.raises(ConfigError, match="correlated"):
        check_record(IdentRecord(r.source, r.t_s, u, r.sensor_um), settings(2.0))


def test_nothing_excited_is_refused():
    r = _synthetic()
    with pytest.raises(ConfigError, match="nothing was excited"):
        check_record(IdentRecord(r.source, r.t_s, np.zeros_like(r.drive_v), r.sensor_um), settings(2.0))


def test_an_axis_in_two_records_is_refused():
    with pytest.raises(ConfigError, match="axis x is excited in two records"):
        calibrate([_synthetic(), _synthetic(seed=1)], settings=settings(2.0))
