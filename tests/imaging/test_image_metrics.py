"""Image metrics recover known numbers from synthetic images built from the grating truth
(twin.model.grating), with noise, an offset (the preload), a tilt and NaN outside the disc."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.core.errors import ConfigError
from twin.model.grating import TGQ1Grating
from twin.imaging.metrics import (
    alias_frequency_hz,
    grating_period,
    height_error,
    image_quality,
    psnr_ssim,
    ringing_frequency_hz,
    ringing_spectrum,
    staircase_nm,
    step_height,
)
from twin.core.parameters import TGQ1Config

TIP_R_NM = 20.0


def disc_images(
    n=512,
    radius_um=6.0,
    period_um=3.0,
    height_nm=20.0,
    ox=0.0,
    oy=0.0,
    noise_nm=0.5,
    offset_nm=0.0,
    tilt=(0.0, 0.0),
    seed=0,
):
    """(image, truth, pixel_um): tip-convolved truth on an n x n grid over the disc, NaN outside."""
    px = 2 * radius_um / n
    c = -radius_um + (np.arange(n) + 0.5) * px
    X, Y = np.meshgrid(c, c)
    g = TGQ1Grating(TGQ1Config(period_um=period_um, height_nm=height_nm, offset_x_um=ox, offset_y_um=oy))
    truth = g.tip_height_nm(X, Y, TIP_R_NM)
    rng = np.random.default_rng(seed)
    img = truth + offset_nm + tilt[0] * X + tilt[1] * Y + rng.normal(0.0, noise_nm, truth.shape)
    out = np.hypot(X, Y) > radius_um
    img[out] = np.nan
    truth = np.where(out, np.nan, truth)
    return img, truth, px


# ------------------------------------------------------------------------------------------
# period
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("ox, oy", [(0.0, 0.0), (0.37, -1.1), (1.42, 0.81)])
def test_period_on_12um_disc_512px(ox, oy):
    """The acceptance geometry: 12 µm disc, 512² pixels of 23.4 nm, only four periods across.

    Requirement 3.00 ± 0.03 µm; measured error < 2 nm, so assert 0.01 µm (a 5x margin)."""
    img, _, px = disc_images(ox=ox, oy=oy, noise_nm=0.5, offset_nm=40.0, tilt=(0.4, -0.25), seed=1)
    assert px == pytest.approx(0.0234375)
    p = grating_period(img, px)
    assert abs(p.period_x_um - 3.0) < 0.01 and abs(p.period_y_um - 3.0) < 0.01, p
    assert abs(p.period_um - 3.0) < 0.01
    assert abs(p.angle_x_deg) < 1.0 and abs(p.angle_y_deg - 90.0) < 1.0


@pytest.mark.parametrize("period_um, n, radius_um", [(2.5, 256, 6.0), (4.0, 256, 6.0), (1.0, 200, 5.0)])
def test_period_other_gratings(period_um, n, radius_um):
    img, _, px = disc_images(n=n, radius_um=radius_um, period_um=period_um, ox=0.6, oy=-0.2, noise_nm=1.0)
    p = grating_period(img, px)
    assert p.period_um == pytest.approx(period_um, rel=0.005)


def test_period_range_selects_the_searched_band():
    img, _, px = disc_images(n=256, noise_nm=0.5, ox=0.3)
    # the (2, 0) harmonic is absent for duty 0.5; (3, 0) sits at 1 µm: force the search there
    p = grating_period(img, px, period_range_um=(0.8, 1.2))
    assert p.period_um == pytest.approx(1.0, rel=0.01)


# ------------------------------------------------------------------------------------------
# step height
# ------------------------------------------------------------------------------------------
def test_step_height_recovers_20nm_with_tilt_offset_noise():
    img, _, px = disc_images(noise_nm=1.0, offset_nm=55.0, tilt=(0.5, -0.3), ox=0.4, oy=0.9, seed=2)
    s = step_height(img, pixel_um=px)
    assert s.step_height_nm == pytest.approx(20.0, abs=0.2)
    assert s.step_lsq_nm == pytest.approx(20.0, abs=0.5)
    assert s.tilt_nm_per_um[0] == pytest.approx(0.5, abs=0.02) and s.tilt_nm_per_um[1] == pytest.approx(-0.3, abs=0.02)
    # 1.5 µm squares on a 3 µm lattice cover a quarter of the area (disc-edge effects: ±3 %)
    assert s.upper_fraction == pytest.approx(0.25, abs=0.03)
    assert s.separation > 10


@settings(max_examples=12, deadline=None)
@given(
    height=st.floats(8.0, 60.0),
    ox=st.floats(-1.5, 1.5),
    oy=st.floats(-1.5, 1.5),
    offset=st.floats(-100.0, 100.0),
    tx=st.floats(-1.0, 1.0),
    ty=st.floats(-1.0, 1.0),
    seed=st.integers(0, 1000),
)
def test_step_height_property(height, ox, oy, offset, tx, ty, seed):
    img, _, px = disc_images(
        n=160, height_nm=height, ox=ox, oy=oy, noise_nm=0.5, offset_nm=offset, tilt=(tx, ty), seed=seed
    )
    assert step_height(img, pixel_um=px).step_height_nm == pytest.approx(height, abs=0.25)


def test_step_height_ignores_spikes():
    img, _, px = disc_images(n=200, noise_nm=0.5, seed=3)
    rng = np.random.default_rng(4)
    ok = np.flatnonzero(np.isfinite(img))
    spikes = rng.choice(ok, size=ok.size // 50, replace=False)  # 2 % lift-off-like outliers
    img.flat[spikes] += rng.choice([-60.0, 80.0], size=spikes.size)
    assert step_height(img, pixel_um=px).step_height_nm == pytest.approx(20.0, abs=0.3)


# ------------------------------------------------------------------------------------------
# height error, PSNR, SSIM
# ------------------------------------------------------------------------------------------
def test_height_error_raw_and_offset_removed():
    img, truth, _ = disc_images(n=256, noise_nm=0.8, offset_nm=12.0, seed=5)
    e = height_error(img, truth)
    assert e.n_pixels == int(np.isfinite(img).sum())
    assert e.offset_nm == pytest.approx(12.0, abs=0.02)
    assert e.rms_offset_removed_nm == pytest.approx(0.8, rel=0.02)
    assert e.rms_nm == pytest.approx(math.hypot(12.0, 0.8), rel=0.01)
    zero = height_error(truth + 3.0, truth)
    assert zero.rms_offset_removed_nm < 1e-9 and zero.rms_nm == pytest.approx(3.0)


def test_psnr_matches_closed_form_and_ssim_limits():
    img, truth, _ = disc_images(n=256, noise_nm=1.0, offset_nm=30.0, seed=6)
    s = psnr_ssim(img, truth)
    assert s.data_range_nm == pytest.approx(20.0)  # the truth's peak-to-valley
    assert s.offset_removed_nm == pytest.approx(30.0, abs=0.02)
    assert s.psnr_db == pytest.approx(20 * math.log10(20.0 / 1.0), abs=0.1)  # 26.0 dB
    assert 0.0 < s.ssim < 0.9
    perfect = psnr_ssim(truth + 30.0, truth)
    assert perfect.psnr_db == math.inf and perfect.ssim == pytest.approx(1.0, abs=1e-9)
    less_noise = psnr_ssim(disc_images(n=256, noise_nm=0.2, seed=6)[0], truth)
    assert less_noise.ssim > s.ssim and less_noise.psnr_db == pytest.approx(20 * math.log10(100.0), abs=0.1)
    raw = psnr_ssim(img, truth, remove_offset=False, data_range_nm=40.0)
    assert raw.data_range_nm == 40.0 and raw.psnr_db < 10.0  # the 30 nm offset dominates


def test_metrics_use_only_valid_pixels():
    img, truth, _ = disc_images(n=128, noise_nm=0.5, seed=7)
    mask = ~np.isfinite(img)
    garbage = np.where(mask, 1e6, img)  # values outside the disc must not matter when masked
    a, b = psnr_ssim(img, truth), psnr_ssim(garbage, truth, mask=mask)
    assert a.psnr_db == pytest.approx(b.psnr_db) and a.ssim == pytest.approx(b.ssim)
    assert height_error(garbage, truth, mask=mask) == height_error(img, truth)


def test_image_quality_summary_keys():
    img, truth, px = disc_images(n=256, noise_nm=0.5, offset_nm=10.0, seed=8)
    q = image_quality(img, px, truth)
    s = q.summary()
    for k in ("step_height_nm", "period_um", "height_rms_error_nm", "psnr_db", "ssim"):
        assert k in s and math.isfinite(s[k])
    assert s["height_rms_error_nm"] == pytest.approx(0.5, rel=0.05)
    assert s["height_offset_nm"] == pytest.approx(10.0, abs=0.05)
    assert image_quality(img, px).summary()["psnr_db"] is None


def test_image_quality_of_an_unmeasurable_image_gives_none():
    """An interrupted run's nearly empty image: no exception, null metrics."""
    img = np.full((64, 64), np.nan)
    img[:2, :3] = 1.0
    s = image_quality(img, 0.1).summary()
    assert s["step_height_nm"] is None and s["period_um"] is None
    t = image_quality(img, 0.1, truth_nm=np.zeros((64, 64))).summary()
    assert t["height_rms_error_nm"] == pytest.approx(0.0) and t["ssim"] is None  # 6 pixels: no 7x7 window
    with pytest.raises(ConfigError, match="truth_nm"):
        image_quality(img, 0.1, truth_nm=np.ones((3, 3)))
    with pytest.raises(ConfigError, match="pixel_um"):
        image_quality(img, -1.0)


# ------------------------------------------------------------------------------------------
# ringing
# ------------------------------------------------------------------------------------------
def deflection_trace(
    fs_hz, t_s=0.2, edge_hz=2000.0, ring_hz=12.8e3, q=40.0, ring_nm=3.0, step_nm=20.0, noise_nm=0.3, ramp=0, seed=0
):
    """Steps at jittered times (alternately up and down), each exciting a damped oscillation
    of ``ring_nm`` per 20 nm step; the responses superpose (a linear lever)."""
    rng = np.random.default_rng(seed)
    n = int(fs_hz * t_s)
    te = np.cumsum(rng.uniform(0.7, 1.3, int(t_s * edge_hz) + 2) / edge_hz)
    k = np.ceil(te[te < t_s] * fs_hz).astype(int)
    u = np.zeros(n)
    for i, kk in enumerate(k):
        u[kk:] = step_nm if i % 2 == 0 else 0.0
    if ramp:
        u = np.convolve(u, np.ones(ramp) / ramp, mode="same")
    du = np.diff(u, prepend=u[0])
    tau = q / (math.pi * ring_hz)
    t = np.arange(int(8 * tau * fs_hz)) / fs_hz
    h = np.exp(-t / tau) * np.sin(2 * math.pi * ring_hz * math.sqrt(1 - 1 / (4 * q * q)) * t)
    return u + np.convolve(du * ring_nm / step_nm, h)[:n] + rng.normal(0.0, noise_nm, n)


@pytest.mark.parametrize(
    "ring_hz, edge_hz, q, seed", [(12.8e3, 2000.0, 40.0, 0), (11.2e3, 900.0, 25.0, 1), (13.9e3, 2900.0, 80.0, 2)]
)
def test_ringing_frequency_after_steps(ring_hz, edge_hz, q, seed):
    x = deflection_trace(200e3, ring_hz=ring_hz, edge_hz=edge_hz, q=q, seed=seed)
    r = ringing_spectrum(x, 200e3)
    assert r.frequency_hz == pytest.approx(ring_hz, rel=0.02)  # acceptance needs 10 %
    assert r.peak_to_median_db > 20.0
    assert r.step_nm == pytest.approx(20.0, abs=1.0) and r.n_edges > 100
    assert ringing_frequency_hz(x, 200e3) == r.frequency_hz


@pytest.mark.parametrize("ramp", [0, 6])
def test_no_ringing_is_below_noise(ramp):
    """Steps and noise only (sharp or sloped edges): no peak stands out of the band."""
    r = ringing_spectrum(deflection_trace(200e3, ring_nm=0.0, ramp=ramp), 200e3)
    assert r.peak_to_median_db < 6.0
    with_ring = ringing_spectrum(deflection_trace(200e3, ring_nm=3.0, ramp=ramp), 200e3)
    assert with_ring.peak_to_median_db > r.peak_to_median_db + 15.0


def test_ringing_aliases_in_a_20khz_record():
    assert alias_frequency_hz(13e3, 20e3) == pytest.approx(7e3)
    x = deflection_trace(20e3, t_s=1.0, edge_hz=1500.0, ring_hz=13e3)
    r = ringing_spectrum(x, 20e3)
    assert r.frequency_hz == pytest.approx(alias_frequency_hz(13e3, 20e3), rel=0.02)


def test_plain_tone_without_steps():
    fs = 100e3
    t = np.arange(20000) / fs
    x = 2.0 * np.sin(2 * math.pi * 12345.0 * t) + np.random.default_rng(0).normal(0, 0.2, t.size)
    r = ringing_spectrum(x, fs)
    assert r.n_edges == 0 and r.frequency_hz == pytest.approx(12345.0, rel=0.002)


def test_alias_frequency_values():
    assert alias_frequency_hz(5e3, 20e3) == pytest.approx(5e3)
    assert alias_frequency_hz(25e3, 20e3) == pytest.approx(5e3)
    assert alias_frequency_hz(19e3, 20e3) == pytest.approx(1e3)
    assert alias_frequency_hz(10e3, 20e3) == pytest.approx(10e3)


def test_staircase_levels():
    x = np.r_[np.zeros(50), np.full(50, 20.0), np.zeros(50)] + np.random.default_rng(1).normal(0, 0.3, 150)
    s, n_edges, step = staircase_nm(x)
    assert n_edges == 2 and step == pytest.approx(20.0, abs=0.3)
    assert np.std(x - s) == pytest.approx(0.3, rel=0.25)
    flat, n0, step0 = staircase_nm(np.random.default_rng(2).normal(0, 1, 500))
    assert n0 == 0 and step0 == 0.0


# ------------------------------------------------------------------------------------------
# bad input
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: step_height(np.zeros((0, 3))), "non-empty 2-D"),
        (lambda: step_height(np.ones(10)), "non-empty 2-D"),
        (lambda: step_height(np.full((8, 8), np.nan)), "valid"),
        (lambda: step_height(np.ones((8, 8))), "two height levels"),
        (lambda: step_height(np.ones((8, 8)), mask=np.zeros((2, 2), bool)), "mask"),
        (lambda: grating_period(np.random.rand(32, 32), 0.0), "pixel_um"),
        (lambda: grating_period(np.random.rand(32, 32), float("nan")), "pixel_um"),
        (lambda: grating_period(np.random.rand(32, 32), 0.1, period_range_um=(2.0, 1.0)), "period_range_um"),
        (lambda: grating_period(np.random.rand(32, 32), 0.1, pad=0), "pad"),
        (lambda: height_error(np.ones((4, 4)), np.ones((4, 5))), "truth_nm"),
        (lambda: height_error(np.ones((4, 4)), np.full((4, 4), np.nan)), "valid in both"),
        (lambda: psnr_ssim(np.random.rand(16, 16), np.ones((16, 16))), "flat"),
        (lambda: psnr_ssim(np.random.rand(16, 16), np.random.rand(16, 16), win_size=4), "win_size"),
        (lambda: psnr_ssim(np.random.rand(5, 5), np.random.rand(5, 5)), "SSIM window"),
        (lambda: ringing_spectrum(np.ones(10), 1e4), "at least 64"),
        (lambda: ringing_spectrum(np.r_[np.ones(100), np.nan], 1e4), "non-finite"),
        (lambda: ringing_spectrum(np.random.rand(1000), 0.0), "fs_hz"),
        (lambda: ringing_spectrum(np.random.rand(1000), 1e4, band_hz=(100.0, 6e3)), "band_hz"),
        (lambda: ringing_spectrum(np.random.rand(1000), 1e4, band_hz=(3e3, 1e3)), "band_hz"),
        (lambda: ringing_spectrum(np.random.rand(1000), 1e4, resolution_hz=-1.0), "resolution_hz"),
        (lambda: alias_frequency_hz(1e3, 0.0), "fs_hz"),
    ],
)
def test_bad_input_raises_config_error(call, match):
    with pytest.raises(ConfigError, match=match):
        call()


def test_metrics_are_those_of_the_plane_levelled_image():
    """A tilt (drift, a sample mounted askew) is what first-order levelling takes out: the levelled
    metrics do not see it, the unlevelled rms does, and the tilt is reported."""
    from twin.imaging.metrics import level_to_truth

    img, truth, px = disc_images(n=256, noise_nm=0.5, seed=9)
    ny, nx = img.shape
    yy, xx = np.mgrid[0:ny, 0:nx] * px
    tilted = img + 0.8 * xx - 0.3 * yy + 4.0  # nm/µm over a ~12 µm field, and an offset
    flat, tilt = image_quality(img, px, truth), image_quality(tilted, px, truth)
    assert tilt.error.rms_offset_removed_nm == pytest.approx(flat.error.rms_offset_removed_nm, rel=0.01)
    assert tilt.similarity.ssim == pytest.approx(flat.similarity.ssim, abs=0.01)
    assert tilt.unlevelled_error.rms_offset_removed_nm > 5 * flat.error.rms_offset_removed_nm
    assert tilt.tilt_nm_per_um == pytest.approx((0.8, -0.3), abs=0.01)
    s = tilt.summary()
    assert s["height_offset_nm"] == pytest.approx(
        4.0
        + 0.8 * np.nanmean(np.where(np.isfinite(img), xx, np.nan))
        - 0.3 * np.nanmean(np.where(np.isfinite(img), yy, np.nan)),
        abs=0.1,
    )
    levelled, plane = level_to_truth(tilted, truth)
    assert np.isnan(levelled).sum() == np.isnan(tilted).sum()
    d = (levelled - img)[np.isfinite(img)]  # what is left of the tilt: the plane of the noise alone
    assert np.max(np.abs(d)) < 0.05


# ------------------------------------------------------------------------------------------
# the period a sample's declaration allows: lattices keep theirs, other surfaces only a clear one
# ------------------------------------------------------------------------------------------
def _disc_of(surface_nm, n=256, radius_um=6.0, noise_nm=0.3, seed=4):
    """(image, pixel_um) of a surface function f(X, Y) µm -> nm on a disc, NaN outside, with noise."""
    px = 2 * radius_um / n
    c = -radius_um + (np.arange(n) + 0.5) * px
    X, Y = np.meshgrid(c, c)
    img = surface_nm(X, Y) + np.random.default_rng(seed).normal(0.0, noise_nm, X.shape)
    img[np.hypot(X, Y) > radius_um] = np.nan
    return img, px


def _random_surfaces():
    """Surfaces with no period, made here with scipy.ndimage and numpy (none of them a lattice)."""
    from scipy import ndimage

    rng = np.random.default_rng(11)
    n = 256
    rough = ndimage.gaussian_filter(rng.normal(size=(n, n)), 3) * 50.0
    blobs = np.zeros((n, n))
    ii, jj = np.mgrid[0:n, 0:n]
    for cx, cy in rng.uniform(0, n, (60, 2)):
        blobs += 2.0 * np.exp(-((jj - cx) ** 2 + (ii - cy) ** 2) / 8.0)
    strands = np.zeros((n, n))
    for x0, y0, a in zip(*rng.uniform(0, 1, (3, 15))):
        t = np.linspace(-60, 60, 400)
        xs = (x0 * n + t * np.cos(np.pi * a) + 5 * np.sin(t / 10)).astype(int)
        ys = (y0 * n + t * np.sin(np.pi * a)).astype(int)
        keep = (xs >= 0) & (xs < n) & (ys >= 0) & (ys < n)
        strands[ys[keep], xs[keep]] = 2.0
    strands = ndimage.gaussian_filter(strands, 1.0)
    return {"rough": rough, "blobs": blobs, "strands": strands}


@pytest.mark.parametrize("name", ["rough", "blobs", "strands"])
def test_a_surface_without_a_lattice_gets_no_period(name):
    from twin.imaging.metrics import MIN_PEAK_CONTRAST_DB, dominant_period, measured_period

    img = _random_surfaces()[name]
    n = img.shape[0]
    px = 12.0 / n
    yy, xx = np.mgrid[0:n, 0:n]
    img = np.where(np.hypot(xx - n / 2, yy - n / 2) < n / 2 - 1, img, np.nan)
    d = dominant_period(img, px)
    period, reason = measured_period(img, px, lattice=None)
    assert period is None, (d, reason)
    if d.periods_in_field >= 3:
        assert d.contrast_db < MIN_PEAK_CONTRAST_DB - 3, d
        assert "no period stands out" in reason
    s = image_quality(img, px, lattice=None, two_level=False).summary()
    assert s["period_um"] is None and s["period_reason"] == reason
    assert s["step_height_nm"] is None and "two levels" in s["step_height_reason"]


def test_a_line_grating_reports_its_own_period():
    """The user's 2.5 µm, 45 nm lines as any surface: the period within 2 %; too few periods in the
    field: null with the reason; declared a 1-D grating, its period however few periods."""
    from twin.imaging.metrics import MIN_PEAK_CONTRAST_DB, dominant_period, measured_period

    lines = lambda X, Y: 45.0 * (np.mod(X, 2.5) < 1.25)  # noqa: E731
    img, px = _disc_of(lines)
    d = dominant_period(img, px)
    assert d.contrast_db > MIN_PEAK_CONTRAST_DB + 3 and d.periods_in_field > 4  # measured 20 dB
    period, reason = measured_period(img, px, lattice=None)
    assert reason is None and period.period_um == pytest.approx(2.5, rel=0.02)
    assert abs(abs(d.angle_deg)) < 1.0  # the wave vector along x: the lines run along y
    assert image_quality(img, px, lattice=None).summary()["period_um"] == pytest.approx(2.5, rel=0.02)
    small, spx = _disc_of(lines, radius_um=3.0)  # 2.4 periods across
    period, reason = measured_period(small, spx, lattice=None)
    assert period is None and "fits only 2.4 times" in reason
    period, reason = measured_period(small, spx, lattice="1d")
    assert reason is None and period.period_um == pytest.approx(2.5, rel=0.03)
    # the 2-D estimator on lines: the confidently wrong number that a declaration now prevents
    assert abs(grating_period(img, px).period_um / 2.5 - 1) > 0.1


def test_tgq1_keeps_its_lattice_period_and_its_peak_is_clear():
    from twin.imaging.metrics import MIN_PEAK_CONTRAST_DB, dominant_period

    img, _, px = disc_images(n=256, noise_nm=0.5, seed=12)
    assert dominant_period(img, px).contrast_db > MIN_PEAK_CONTRAST_DB + 3  # measured 26 dB
    q = image_quality(img, px).summary()  # the default: TGQ1's declaration
    assert q["period_um"] == pytest.approx(3.0, abs=0.01) and q["period_x_um"] is not None
    assert q["period_reason"] is None and q["step_height_reason"] is None


def test_declared_metrics_of_the_samples():
    from twin.core.parameters import StageConfig
    from twin.model.samples import build_sample, declared_metrics

    assert declared_metrics(build_sample(StageConfig())) == ("2d", True)  # TGQ1: pillars

    class Any:
        name = "any"

    class Lines:
        name = "lines"
        lattice, two_level = "1d", True

    assert declared_metrics(Any()) == (None, False) and declared_metrics(Lines()) == ("1d", True)
    Lines.lattice = "3d"
    with pytest.raises(ConfigError, match="lattice must be"):
        declared_metrics(Lines())


def test_random_surfaces_of_many_seeds_and_scales_get_no_period():
    """Gaussian-filtered noise of correlation 1-10 px and blob fields, six seeds each: never a
    period; where three periods fit, the strongest bin stands well below the threshold above the
    lower frequencies (6.6 dB at most on these seeds, 9.2 dB on 40)."""
    from scipy import ndimage

    from twin.imaging.metrics import dominant_period, measured_period

    n = 256
    ii, jj = np.mgrid[0:n, 0:n]
    disc = np.hypot(ii - n / 2, jj - n / 2) < n / 2 - 1
    worst = -np.inf
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        surfaces = [ndimage.gaussian_filter(rng.normal(size=(n, n)), s) * 50 for s in (1, 3, 10)]
        blobs = np.zeros((n, n))
        for cx, cy in rng.uniform(0, n, (60, 2)):
            blobs += 2.0 * np.exp(-((jj - cx) ** 2 + (ii - cy) ** 2) / 8.0)
        for img in surfaces + [blobs + rng.normal(0, 0.3, (n, n))]:
            img = np.where(disc, img, np.nan)
            assert measured_period(img, 12.0 / n, lattice=None)[0] is None
            d = dominant_period(img, 12.0 / n)
            if d.periods_in_field >= 3:
                worst = max(worst, d.contrast_db)
    from twin.imaging.metrics import MIN_PEAK_CONTRAST_DB

    assert worst < MIN_PEAK_CONTRAST_DB - 3, worst


def test_least_squares_by_normal_equations_equals_lstsq():
    """The metrics' fits (a constant, the scaled pixel coordinates, a 0/1 class) by their normal
    equations give numpy's SVD least squares to 1e-12, on a tilted two-level image with noise."""
    from twin.imaging.metrics import least_squares

    rng = np.random.default_rng(7)
    x, y = rng.uniform(-1, 1, 200_000), rng.uniform(-1, 1, 200_000)
    upper = (np.floor(3 * x) + np.floor(3 * y)) % 2 == 0
    z = 4.0 + 0.7 * x - 1.3 * y + 20.0 * upper + rng.normal(0, 0.5, x.size)
    A = np.column_stack([np.ones_like(x), x, y, upper.astype(float)])
    ref = np.linalg.lstsq(A, z, rcond=None)[0]
    got = least_squares([1.0, x, y, upper], z)
    assert np.allclose(got, ref, rtol=1e-12, atol=1e-12)
    assert abs(got[3] - 20.0) < 0.01
