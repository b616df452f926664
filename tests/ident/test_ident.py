"""System identification numerics on synthetic data with known answers (twin.ident)."""

from __future__ import annotations

import math
from dataclasses import replace

import control
import numpy as np
import pytest
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.core.errors import ConfigError
from twin.ident import (
    compare_models,
    cross_coupling_db,
    estimate_frf,
    estimate_frf_periodic,
    fit_model,
    frf_of_model,
    multisine,
    random_noise,
)
from twin.model.reference import reference_axis, reference_model

FS = 20_000.0


def mode_tf(f_n_hz: float, zeta: float) -> control.TransferFunction:
    wn = 2 * np.pi * f_n_hz
    return control.tf([wn**2], [1.0, 2 * zeta * wn, wn**2])


def zoh_filter(G, fs=FS):
    """lfilter coefficients (in z^-1, numerator padded to the denominator length) of the ZOH model."""
    Gd = control.c2d(G, 1 / fs, "zoh")
    b = np.atleast_1d(np.squeeze(Gd.num[0][0]))
    a = np.atleast_1d(np.squeeze(Gd.den[0][0]))
    return np.concatenate([np.zeros(a.size - b.size), b]), a, Gd


def noisy_frf(G, f, rel_noise, seed):
    frf = frf_of_model(G, f)
    rng = np.random.default_rng(seed)
    e = rel_noise * (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size)) / math.sqrt(2)
    return replace(frf, H=frf.H * (1 + e)[:, None, None])


# -- acceptance: known 2nd-order model with 2 % noise -------------------------------------
@pytest.mark.parametrize("axis", ["x", "y"])
@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("weighting, zeros_rtol", [("none", 0.05), ("relative", 0.01)])
def test_fit_recovers_second_order_model_from_frf_with_2pct_noise(axis, seed, weighting, zeros_rtol):
    ref = reference_axis(axis)
    G = ref.tf()
    frf = noisy_frf(G, np.arange(10.0, 2000.0, 0.5), 0.02, seed)
    fit = fit_model(frf, order=2, weighting=weighting)
    assert abs(fit.f_n_hz[0] / ref.f_n_hz - 1) < 5e-4
    assert abs(fit.zeta[0] / ref.zeta - 1) < 0.02
    # the reference numerator has a complex NMP pair: the fit must find it. The zeros lie
    # at |z| = 1.6 kHz (x), 3.0 kHz (y); 1/|G| weights (maximum likelihood for this
    # multiplicative noise) pin them better than the unweighted default.
    assert fit.nmp.sum() == 2
    np.testing.assert_allclose(np.sort_complex(fit.zeros_rad_s), np.sort_complex(ref.zeros_rad_s()), rtol=zeros_rtol)
    assert fit.fit_error == pytest.approx(0.02, rel=0.15)  # the residual is the noise, nothing more


def test_fit_from_time_data_noise_excitation_with_2pct_output_noise():
    """Band-limited noise through a sampled 570 Hz / 0.0045 mode, 2 % output noise, H1 + fit."""
    f_n, zeta = 570.0, 0.0045
    b, a, _ = zoh_filter(mode_tf(f_n, zeta))
    settle = int(0.5 * FS)
    ex = random_noise(FS, 18.0 + settle / FS, band_hz=(1.0, 5000.0), amplitude_vpk=0.5, seed=3)
    y = scipy.signal.lfilter(b, a, ex.u_v)
    y = y + 0.02 * np.std(y) * np.random.default_rng(4).standard_normal(y.size)
    frf = estimate_frf(ex.u_v[settle:], y[settle:], FS, resolution_hz=0.25, band_hz=(10.0, 2000.0))
    assert frf.n_averages >= 8
    fit = fit_model(frf, order=2)
    assert abs(fit.f_n_hz[0] / f_n - 1) < 5e-4
    assert abs(fit.zeta[0] / zeta - 1) < 0.02
    # near the resonance the output is large and the coherence must be high
    near = np.abs(frf.f_hz - f_n) < 20
    assert np.min(frf.coherence[near, 0, 0]) > 0.95


@settings(max_examples=15, deadline=None)
@given(f_n=st.floats(80.0, 3000.0), zeta=st.floats(0.002, 0.2), b1_tau_us=st.floats(0.0, 200.0))
def test_noise_free_fit_is_exact_for_any_second_order_model(f_n, zeta, b1_tau_us):
    wn = 2 * np.pi * f_n
    tau = b1_tau_us * 1e-6
    G = control.tf([wn**2 * tau**2 / 2, -(wn**2) * tau, wn**2], [1.0, 2 * zeta * wn, wn**2])
    frf = frf_of_model(G, np.geomspace(f_n / 20, min(f_n * 5, 9000.0), 800))
    fit = fit_model(frf, order=2)
    assert fit.f_n_hz[0] == pytest.approx(f_n, rel=1e-6)
    assert fit.zeta[0] == pytest.approx(zeta, rel=1e-5)
    assert fit.fit_error < 1e-6


def test_dc_gain_constraint():
    """Fixing G(0) (the paper's b0 = a0) holds exactly, with and without refinement, and
    does not disturb the mode; a wrong constraint costs fit quality, not the constraint."""
    ref = reference_axis("x")
    frf = noisy_frf(ref.tf(), np.arange(10.0, 2000.0, 0.5), 0.02, 0)
    for refine in (False, True):
        fit = fit_model(frf, order=2, dc_gain=1.0, refine=refine)
        assert fit.num[-1] / fit.den[-1] == pytest.approx(1.0, abs=1e-12)
        assert abs(fit.f_n_hz[0] / ref.f_n_hz - 1) < 5e-4 and abs(fit.zeta[0] / ref.zeta - 1) < 0.02
    off = fit_model(frf, order=2, dc_gain=1.1)
    assert off.num[-1] / off.den[-1] == pytest.approx(1.1, abs=1e-12)
    assert off.fit_error > 2 * fit.fit_error
    with pytest.raises(ConfigError, match="feedthrough"):
        fit_model(frf, order=2, dc_gain=1.0, feedthrough=False)


def test_fit_higher_order_and_mimo():
    w1, w2 = 2 * np.pi * 570.0, 2 * np.pi * 1500.0
    G = control.tf([1e3, w1**2], [1, 2 * 0.005 * w1, w1**2]) * control.tf([w2**2], [1, 2 * 0.02 * w2, w2**2])
    fit = fit_model(frf_of_model(G, np.arange(10.0, 3000.0, 1.0)), order=4)
    np.testing.assert_allclose(fit.f_n_hz, [570.0, 1500.0], rtol=1e-6)
    np.testing.assert_allclose(fit.zeta, [0.005, 0.02], rtol=1e-5)
    # the singular values show the order: 4 significant, then numerical zero
    sv = np.array(fit.info["singular_values"])
    assert sv[3] > 1e6 * sv[4]
    # 2x2 plant with two modes and -30 dB coupling
    wx, wy = 2 * np.pi * 570.0, 2 * np.pi * 578.0
    dx, dy = [1, 2 * 0.0045 * wx, wx**2], [1, 2 * 0.0085 * wy, wy**2]
    den = np.polymul(dx, dy)
    c = 10 ** (-30 / 20)
    num = [
        [np.polymul([wx**2], dy), c * np.polymul([wy**2], dx)],
        [c * np.polymul([wx**2], dy), np.polymul([wy**2], dx)],
    ]
    Gm = control.tf(num, [[den, den], [den, den]])
    frf = frf_of_model(Gm, np.arange(10.0, 2000.0, 0.5))
    fit = fit_model(frf, order=4)
    np.testing.assert_allclose(fit.f_n_hz, [570.0, 578.0], rtol=1e-7)
    np.testing.assert_allclose(fit.zeta, [0.0045, 0.0085], rtol=1e-5)
    assert fit.model.noutputs == 2 and fit.model.ninputs == 2
    assert cross_coupling_db(frf, 1, 0) == pytest.approx(-30.0, abs=0.3)


# -- estimators ---------------------------------------------------------------------------
def test_periodic_estimator_is_exact_and_leakage_free_where_welch_is_biased():
    """Lines on bins: the periodic estimate is exact even at 2 Hz resolution, where a
    Hann-windowed Welch estimate of the same mode adds >5 % damping (leakage)."""
    f_n, zeta = 570.0, 0.0045
    b, a, Gd = zoh_filter(mode_tf(f_n, zeta))
    ex = multisine(FS, period_s=0.5, band_hz=(10.0, 2000.0), amplitude_vpk=0.5, n_periods=4)
    assert ex.line_freqs_hz[1] - ex.line_freqs_hz[0] == pytest.approx(2.0)
    y = scipy.signal.lfilter(b, a, ex.u_v)
    frf = estimate_frf_periodic(ex.u_v, y, FS, ex.period_samples, skip_periods=2)
    true = np.asarray(Gd.frequency_response(2 * np.pi * frf.f_hz).complex).reshape(-1)
    # residual transient after 2 periods (16 time constants 1/(zeta wn)) is ~1e-7
    np.testing.assert_allclose(frf.siso(), true, rtol=1e-5)
    fit_p = fit_model(frf, order=2)
    assert abs(fit_p.zeta[0] / zeta - 1) < 0.005
    # with output noise, the period-to-period scatter gives the standard error per line
    yn = y + 1e-3 * np.random.default_rng(2).standard_normal(y.size)
    frf_n = estimate_frf_periodic(ex.u_v, yn, FS, ex.period_samples, skip_periods=2)
    err = frf_n.siso() - true
    assert np.std(err.real) == pytest.approx(np.sqrt(np.mean(frf_n.H_std**2)), rel=0.1)

    noise = random_noise(FS, 21.0, band_hz=(1.0, 5000.0), seed=1)
    yn = scipy.signal.lfilter(b, a, noise.u_v)
    s = int(0.5 * FS)
    frf_w = estimate_frf(noise.u_v[s:], yn[s:], FS, resolution_hz=2.0, band_hz=(10.0, 2000.0))
    fit_w = fit_model(frf_w, order=2)
    assert fit_w.zeta[0] / zeta - 1 > 0.05  # leakage makes the mode look more damped
    # and a fine resolution (2 zeta f_n / 10) removes most of that bias
    frf_f = estimate_frf(noise.u_v[s:], yn[s:], FS, resolution_hz=0.5, band_hz=(10.0, 2000.0))
    assert abs(fit_model(frf_f, order=2).zeta[0] / zeta - 1) < 0.02


def test_coherence_equals_snr_and_h1_is_unbiased_by_output_noise():
    """y = g u + n with white u, n: gamma^2 = g^2 su^2 / (g^2 su^2 + sn^2), H1 = g."""
    rng = np.random.default_rng(0)
    n = 2**18
    g, su, sn = 2.0, 1.0, 1.0
    u = su * rng.standard_normal(n)
    y = g * u + sn * rng.standard_normal(n)
    frf = estimate_frf(u, y, FS, nperseg=2048)
    assert frf.n_averages > 200
    expect = g**2 * su**2 / (g**2 * su**2 + sn**2)  # 0.8
    assert np.median(frf.coherence[:, 0, 0]) == pytest.approx(expect, abs=0.01)
    assert np.median(frf.H[:, 0, 0].real) == pytest.approx(g, rel=0.01)
    # the std from the coherence describes the real scatter of the estimate
    scatter = np.std(frf.H[:, 0, 0].real)
    assert scatter == pytest.approx(np.median(frf.H_std[:, 0, 0]), rel=0.1)
    # input-measurement noise biases H1 low by su^2 / (su^2 + sm^2) (classical H1 property)
    um = u + 1.0 * rng.standard_normal(n)
    frf_m = estimate_frf(um, g * u, FS, nperseg=2048)
    assert np.median(frf_m.H[:, 0, 0].real) == pytest.approx(g * 0.5, rel=0.02)


def test_mimo_h1_with_independent_inputs():
    rng = np.random.default_rng(1)
    n = 2**17
    u = rng.standard_normal((n, 2))
    h = {(0, 0): [1.0, 0.5], (0, 1): [0.0, 0.03], (1, 0): [0.03, 0.01], (1, 1): [0.8, -0.2, 0.1]}
    y = np.zeros((n, 2))
    for (i, j), taps in h.items():
        y[:, i] += scipy.signal.lfilter(taps, [1.0], u[:, j])
    frf = estimate_frf(u, y, FS, nperseg=1024, band_hz=(100.0, 9000.0))
    assert frf.H.shape[1:] == (2, 2)
    w = 2 * np.pi * frf.f_hz / FS
    for (i, j), taps in h.items():
        true = np.polyval(np.array(taps)[::-1], np.exp(-1j * w))
        np.testing.assert_allclose(frf.H[:, i, j], true, atol=2e-3)
    assert np.min(frf.multiple_coherence) > 0.999  # noise-free: both inputs explain everything
    # ordinary coherence of a weak cross channel is small: the other input dominates y
    assert np.median(frf.coherence[:, 0, 1]) < 0.01


def test_excitations():
    ex = random_noise(FS, 2.0, band_hz=(100.0, 3000.0), amplitude_vpk=0.5, seed=7)
    assert ex.u_v.shape == (40_000,)
    assert np.max(np.abs(ex.u_v)) == pytest.approx(0.5)
    U = np.abs(np.fft.rfft(ex.u_v))
    f = np.fft.rfftfreq(ex.u_v.size, 1 / FS)
    inside = (f >= 100) & (f <= 3000)
    assert np.max(U[~inside]) < 1e-9 * np.max(U[inside])
    assert np.array_equal(ex.u_v, random_noise(FS, 2.0, (100.0, 3000.0), 0.5, seed=7).u_v)
    assert not np.array_equal(ex.u_v, random_noise(FS, 2.0, (100.0, 3000.0), 0.5, seed=8).u_v)

    ms = multisine(FS, period_s=0.25, band_hz=(10.0, 2000.0), amplitude_vpk=0.5, n_periods=3)
    N = ms.period_samples
    assert N == 5000 and np.allclose(ms.u_v[:N], ms.u_v[2 * N :])
    U = np.abs(np.fft.rfft(ms.u_v[:N]))
    assert np.allclose(U[ms.lines], U[ms.lines[0]])  # flat amplitude on every line
    off = np.setdiff1d(np.arange(U.size), ms.lines)
    assert np.max(U[off]) < 1e-9 * U[ms.lines[0]]  # nothing between the lines
    assert ms.line_freqs_hz[0] == pytest.approx(12.0) and ms.line_freqs_hz[-1] == pytest.approx(2000.0)
    crest = np.max(np.abs(ms.u_v)) / np.sqrt(np.mean(ms.u_v**2))
    crest_random = [
        (lambda v: np.max(np.abs(v)) / np.sqrt(np.mean(v**2)))(
            multisine(FS, 0.25, (10.0, 2000.0), 0.5, phases="random", seed=s).u_v
        )
        for s in range(3)
    ]
    assert crest < 2.0 < min(crest_random)  # Schroeder phases: low crest factor


# -- comparison -----------------------------------------------------------------------------
def test_compare_models_against_known_deviations():
    G = reference_model("x")
    same = compare_models(G, G)
    assert same.deviation.max_mag_dev_db < 1e-9 and same.deviation.max_phase_dev_deg < 1e-9
    gain = compare_models(G * 10 ** (1 / 20), G)
    assert gain.deviation.max_mag_dev_db == pytest.approx(1.0, abs=1e-9)
    assert gain.deviation.max_mag_dev_res_db == pytest.approx(1.0, abs=1e-9)
    a = 2 * np.pi * 5000.0
    allpass = control.tf([-1 / a, 1], [1 / a, 1])
    ap = compare_models(G * allpass, G, band_hz=(10.0, 2000.0))
    assert ap.deviation.max_mag_dev_db < 1e-9
    assert ap.deviation.max_phase_dev_deg == pytest.approx(np.degrees(2 * np.arctan(2000 / 5000)), rel=1e-6)
    shifted = compare_models(reference_axis("x").tf() * 1.0, G)
    assert shifted.f_n_rel_err == pytest.approx(0.0, abs=1e-12)
    assert shifted.ref_f_n_hz == pytest.approx(570.0) and shifted.ref_zeta == pytest.approx(0.0045)


# -- bad input ----------------------------------------------------------------------------
def test_bad_input_gets_clear_errors():
    u = np.zeros(1000)
    with pytest.raises(ConfigError, match=r"same number of samples.*u: 1000, y: 999"):
        estimate_frf(u, np.zeros(999), FS)
    for fs in (0.0, -1.0, float("nan")):
        with pytest.raises(ConfigError, match="fs_hz"):
            estimate_frf(u, u, fs)
    with pytest.raises(ConfigError, match=r"band_hz upper edge 12000 Hz is above the Nyquist.*10000"):
        estimate_frf(u, u, FS, band_hz=(10.0, 12_000.0))
    with pytest.raises(ConfigError, match=r"band_hz.*Nyquist"):
        random_noise(FS, 1.0, band_hz=(10.0, 12_000.0))
    with pytest.raises(ConfigError, match=r"too few samples.*resolution_hz = 1 Hz.*allowed resolution_hz >= 30"):
        estimate_frf(u, u, FS, resolution_hz=1.0)
    with pytest.raises(ConfigError, match="too few samples"):
        estimate_frf_periodic(u, u, FS, period_samples=600, skip_periods=1)
    frf = frf_of_model(mode_tf(570.0, 0.0045), np.arange(10.0, 2000.0, 1.0))
    for order in (0, -1, 1.5, True):
        with pytest.raises(ConfigError, match=r"order must be an integer >= 1"):
            fit_model(frf, order=order)
    with pytest.raises(ConfigError, match="band_hz"):
        fit_model(frf, order=2, band_hz=(10.0, 5000.0))
    with pytest.raises(ConfigError, match="too few frequencies"):
        fit_model(frf.band((500.0, 503.0)), order=2)
    with pytest.raises(ConfigError, match="amplitude_vpk"):
        random_noise(FS, 1.0, amplitude_vpk=0.0)
    with pytest.raises(ConfigError, match="linearly dependent"):
        w = np.random.default_rng(0).standard_normal(20_000)
        estimate_frf(np.column_stack([w, 2 * w]), w, FS, nperseg=1000, band_hz=(10.0, 5000.0))
