"""Identification of the MuJoCo twin, as the paper identified its scanner.

All numbers are measured by simulating the stage and identifying it from its sensor
record; they are compared against the twin's configuration (twin.core.parameters), the paper's
reference models (twin.model.reference) and the foundation tolerances (twin.ident.compare).
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from twin.core.config import apply_overrides
from twin.ident import fit_model
from twin.ident.experiment import IdentConfig, estimate_axis_frf, excite_axis, expected_delay_us, identify_stage
from twin.core.parameters import StageConfig
from twin.model.stage import Stage

# 0.5 Hz = 2 zeta f_n / 10 for x; 4 Welch averages: 3 s of simulated data per axis
FAST = IdentConfig(resolution_hz=0.5, n_averages=4, settle_s=0.5)


@pytest.fixture(scope="module")
def twin():
    """The default twin (ideal sensors), identified with the paper's noise experiment."""
    cfg = StageConfig()
    return cfg, identify_stage(Stage(cfg, scene="scanner"), FAST, seed=1)


@pytest.fixture(scope="module")
def noisy_twin():
    """The default twin with 2 nm rms white noise on each position sensor."""
    cfg = apply_overrides(StageConfig(), {"sensor.noise_nm_rms": 2.0, "sensor.seed": 5})
    return cfg, identify_stage(Stage(cfg, scene="scanner"), FAST, seed=1)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_identified_mode_matches_the_configured_twin(twin, axis):
    cfg, ident = twin
    conf = getattr(cfg.scanner, axis)
    fit = ident.fits[axis]
    assert fit.order == 2 and fit.method == "subspace+nls"
    assert abs(fit.f_n_hz[0] / conf.f_n_hz - 1) < 0.005
    assert abs(fit.zeta[0] / conf.zeta - 1) < 0.15
    # the coherence is high across the whole band where the fit is judged (with ideal
    # sensors it is limited only by window leakage at the resonance)
    j = "xy".index(axis)
    band = ident.frf.channel(j, j).band((FAST.fit_lo_hz, FAST.fit_hi_hz))
    assert band.f_hz.size > 3000
    assert np.min(band.coherence) > 0.9


@pytest.mark.parametrize("axis", ["x", "y"])
def test_identified_model_matches_the_paper_model_within_foundation_tolerances(twin, axis):
    _, ident = twin
    c = ident.comparisons[axis]
    dev = c.deviation
    assert dev.band_hz == (10.0, 2000.0)
    assert dev.max_mag_dev_db < 1.0 and dev.max_phase_dev_deg < 10.0  # 10 Hz - 2 kHz
    assert dev.max_mag_dev_res_db < 3.0 and dev.max_phase_dev_res_deg < 20.0  # within ±5 % of f_n
    assert abs(c.dc_gain_db) < 0.1


@pytest.mark.parametrize("axis", ["x", "y"])
def test_non_minimum_phase_zeros_encode_the_sensor_and_sampling_delay(twin, axis):
    """As in the paper: a 2nd-order fit of the sampled twin has a complex RHP zero pair, and
    -b1/b0 is the delay of ZOH (T/2) + 10 kHz sensor pole + io delay (x 139 µs, y 83 µs)."""
    cfg, ident = twin
    fit = ident.fits[axis]
    assert fit.nmp.sum() == 2
    z = fit.nmp_zeros_rad_s
    assert np.all(z.real > 0) and np.all(np.abs(z.imag) > 0)
    b2, b1, b0 = fit.num
    assert b1 < 0 < b2
    tau_us = -b1 / b0 * 1e6
    assert tau_us == pytest.approx(expected_delay_us(cfg, axis), rel=0.10)


def test_cross_coupling_level(twin):
    cfg, ident = twin
    for v in ident.cross_coupling_db.values():
        assert v == pytest.approx(cfg.scanner.coupling_db, abs=2.0)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_identification_with_sensor_noise(noisy_twin, axis):
    """2 nm rms sensor noise: the fit still meets the tolerances, and the coherence drops
    as the noise predicts: 1 - gamma^2 = S_n / (S_s + S_n) with S_s = |H|^2 S_uu and the
    one-sided white-noise density S_n = 2 sigma^2 / fs; with K Welch segments the estimate
    of 1 - gamma^2 is low by the factor (K - 1) / K (one degree of freedom goes into H)."""
    import scipy.signal

    cfg, ident = noisy_twin
    conf = getattr(cfg.scanner, axis)
    fit = ident.fits[axis]
    assert abs(fit.f_n_hz[0] / conf.f_n_hz - 1) < 0.005
    assert abs(fit.zeta[0] / conf.zeta - 1) < 0.15
    assert ident.comparisons[axis].deviation.within(1.0, 10.0, 3.0, 20.0)
    j = "xy".index(axis)
    d = ident.frf.channel(j, j)
    rec = ident.records[axis]
    nper = int(round(cfg.physics.fs_hz / FAST.resolution_hz))
    f, Suu = scipy.signal.welch(rec.u_v[rec.skip :, j], cfg.physics.fs_hz, nperseg=nper)
    sel = (d.f_hz >= 1000.0) & (d.f_hz <= 2000.0)
    Ss = np.abs(d.H[sel, 0, 0]) ** 2 * np.interp(d.f_hz[sel], f, Suu)
    Sn = 2 * (cfg.sensor.noise_nm_rms * 1e-3) ** 2 / cfg.physics.fs_hz
    K = d.n_averages
    predicted = np.mean(Sn / (Ss + Sn)) * (K - 1) / K
    measured = np.mean(1 - d.coherence[sel, 0, 0])
    assert predicted > 0.005  # the noise is visible here (ideal sensors: ~0.0005 from leakage)
    assert measured == pytest.approx(predicted, rel=0.1)
    assert np.mean(d.band((FAST.fit_lo_hz, FAST.fit_hi_hz)).coherence > 0.9) > 0.99


def _x_fit(cfg, icfg, seed=0):
    stage = Stage(cfg, scene="scanner")
    rec = excite_axis(stage, "x", icfg, seed=seed)
    frf = estimate_axis_frf(rec, icfg).channel(0, 0)
    return fit_model(frf, 2, band_hz=(icfg.fit_lo_hz, icfg.fit_hi_hz))


def test_nmp_zero_delay_follows_the_configured_io_delay():
    """Removing the 98 µs io delay of x moves -b1/b0 by that amount: the NMP zeros are the
    sampled chain's delay (what is left is ZOH 25 µs + sensor pole 16 µs), not the mode."""
    quick = IdentConfig().quick()
    base = StageConfig()
    no_delay = apply_overrides(base, {"scanner.x.io_delay_us": 0.0})
    fits = {name: _x_fit(c, quick) for name, c in (("base", base), ("no_delay", no_delay))}
    tau = {k: -f.num[1] / f.num[2] * 1e6 for k, f in fits.items()}
    assert tau["no_delay"] == pytest.approx(expected_delay_us(no_delay, "x"), rel=0.15)
    assert tau["base"] - tau["no_delay"] == pytest.approx(base.scanner.x.io_delay_us, rel=0.10)
    # the mode itself does not move
    assert fits["no_delay"].f_n_hz[0] == pytest.approx(fits["base"].f_n_hz[0], rel=1e-4)


def test_multisine_identification_is_leakage_free_at_coarse_resolution():
    """A Schroeder multisine with lines on bins gives ζ of x within 3 % at 1 Hz resolution,
    where the Hann-windowed noise estimate at 2 Hz is > 5 % too damped (leakage)."""
    base = StageConfig()
    ms = dataclasses.replace(IdentConfig(), excitation="multisine", resolution_hz=1.0, n_averages=2, settle_s=0.5)
    fit = _x_fit(base, ms)
    assert abs(fit.zeta[0] / base.scanner.x.zeta - 1) < 0.03
    noise = dataclasses.replace(IdentConfig(), resolution_hz=2.0, n_averages=4, settle_s=0.5)
    assert _x_fit(base, noise).zeta[0] / base.scanner.x.zeta - 1 > 0.05


def test_identify_scenario_quick(tmp_path):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scenarios"))
    import identify

    out = tmp_path / "run"
    assert identify.main(["--quick", "--out", str(out), "--no-progress", "--record-s", "0.5"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is True
    for ax, f_n in (("x", 570.0), ("y", 578.0)):
        a = s[ax]
        for key in ("f_n_hz", "zeta", "num", "den", "nmp_zeros", "max_mag_dev_db", "max_phase_dev_deg"):
            assert key in a
        assert a["f_n_hz"] == pytest.approx(f_n, rel=0.005)
        assert len(a["num"]) == 3 and len(a["den"]) == 3 and len(a["nmp_zeros"]) == 2
        assert a["within_foundation_tolerances"] is True
    assert s["cross_coupling_db"] == pytest.approx(-30.0, abs=2.0)
    assert (out / "bode.png").stat().st_size > 10_000 and (out / "cross_coupling.png").exists()
    from twin.io.rerun.readback import read_recording
    from twin.io.rerun.repair import verify

    ok, msg = verify(out / "recording.rrd")
    assert ok, msg
    data = read_recording(out / "recording.rrd")
    assert "scanner/voltage/x" in data and "scanner/sensor/y" in data
    assert not math.isnan(s["x"]["coherence_min"])


def test_identify_scenario_bad_input(tmp_path, capsys):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scenarios"))
    import identify

    for bad, what in (
        (["--set", "ident.order=0"], "ident.order"),
        (["--set", "ident.band_hi_hz=20000"], "Nyquist"),
        (["--set", "ident.fit_hi_hz=8000"], "fitted band"),
    ):
        with pytest.raises(SystemExit) as e:
            identify.main(["--quick", "--out", str(tmp_path / "bad"), "--no-record", *bad])
        assert e.value.code == 2
        assert what in capsys.readouterr().err
