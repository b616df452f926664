"""Image quality numbers against the twin's ground truth.

Per image (heights or deflections in nm, square pixels of ``pixel_um``; NaN marks pixels
without data, e.g. outside the spiral disc):

* :func:`step_height` — two-level estimate for a binary grating (TGQ1): Otsu split of the
  pixel heights, a common plane + step least-squares fit to level the image, reclassify,
  repeat; the step is the difference of the class *medians* of the levelled image (robust to
  edge pixels, ringing and lift-off spikes).
* :func:`grating_period` — lattice period from the 2-D spectrum: plane-levelled, weighted
  mean removed (this removes the window's DC lobe entirely), radial Hann window over the
  valid disc, coarse FFT (2× zero-padding) to find the strongest peak in the x-like and the
  y-like sector, then a zoomed DTFT (matrix DFT, 1/16-bin grid) around each peak and a
  parabolic fit of log-power. On a 12 µm disc of 512² pixels (23.4 nm, four periods across)
  it recovers 3 µm to better than 2 nm (30 random lattice phases, 1 nm noise, tilt; also
  ≤ 2 nm at 64² pixels). It needs a few periods across the valid region: on a 6 µm disc (two
  periods, e.g. ``--quick`` runs) the finite aperture biases it by up to ~6 %.
* :func:`height_error` — rms of image − truth over pixels valid in both, raw and after
  removing the mean offset (constant-height deflection images carry an arbitrary offset:
  the preload).
* :func:`psnr_ssim` — PSNR (dB) and SSIM (scikit-image) on the valid pixels after removing
  that offset, with ``data_range`` = the truth's peak-to-valley on the valid pixels (20 nm for
  TGQ1) unless given. SSIM is the mean of skimage's SSIM map over the pixels whose whole
  7×7 window lies inside the valid region.
* :func:`level_to_truth` — the image less the plane of its error (first-order levelling, as
  AFM software levels an image): :func:`image_quality` measures the error and the similarity
  on the levelled image, and keeps the unlevelled rms beside them.
* :func:`image_quality` — all of the above in one record for ``summary.json``.

For deflection traces: :func:`ringing_spectrum` / :func:`ringing_frequency_hz` find the
dominant oscillation (e.g. lever ringing after step edges): the two-level staircase of the
steps is removed (:func:`staircase_nm`) and the residual's Welch spectrum is searched with
parabolic peak interpolation; :func:`alias_frequency_hz` says where a frequency appears in
a sampled record.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from twin.core.errors import (
    ConfigError,
    require,
    require_choice,
    require_finite_positive,
    require_image,
    require_shape,
    require_vector,
)


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------
def _image(name: str, image_nm) -> np.ndarray:
    return require_image(name, image_nm)


def _valid(img: np.ndarray, mask, min_pixels: int, what: str) -> np.ndarray:
    """Finite pixels, minus ``mask`` (True = exclude)."""
    ok = np.isfinite(img)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        require_shape("mask", m.shape, img.shape)
        ok &= ~m
    n = int(ok.sum())
    if n < min_pixels:
        raise ConfigError(f"{what} needs at least {min_pixels} valid (finite, unmasked) pixels, got {n}")
    return ok


def _otsu(v: np.ndarray, bins: int = 256) -> float:
    """Otsu threshold of the values (histogram between the 0.1 and 99.9 percentiles).

    The split is scikit-image's (``threshold_otsu`` on the histogram); the threshold returned
    is the upper edge of its last lower bin, not that bin's centre, so that every value of a
    bin falls on one side.
    """
    from skimage.filters import threshold_otsu

    lo, hi = np.percentile(v, [0.1, 99.9])
    if not hi > lo:
        return float(lo)
    hist, edges = np.histogram(np.clip(v, lo, hi), bins=bins, range=(lo, hi))
    centres = 0.5 * (edges[1:] + edges[:-1])
    split = threshold_otsu(hist=(hist, centres))  # the centre of the last bin of the lower class
    return float(edges[int(np.searchsorted(centres, split)) + 1])


def least_squares(columns, z) -> np.ndarray:
    """The coefficients ``c`` that minimise ``|sum_k c[k] columns[k] - z|`` (linear least squares),
    by the normal equations: a k x k solve instead of a factorisation of the n x k matrix, for the
    few well-scaled columns of the metrics' fits (a constant, the pixel coordinates scaled to
    [-1, 1], a 0/1 class), whose Gram matrix is well conditioned.

    Parameters
    ----------
    columns : sequence of 1-D arrays (n,)
        The regressors (a scalar broadcasts, e.g. ``1.0`` for the constant).
    z : array (n,)
        The data.
    """
    z = np.asarray(z, dtype=float)
    A = np.stack([np.broadcast_to(np.asarray(c, dtype=float), z.shape) for c in columns])
    return np.linalg.solve(A @ A.T, A @ z)


def _plane_coords(shape):
    ny, nx = shape
    yy, xx = np.mgrid[0:ny, 0:nx].astype(float)
    s = max(nx, ny) / 2.0
    return (xx - nx / 2) / s, (yy - ny / 2) / s


def plane_level(image_nm, mask=None) -> tuple[np.ndarray, tuple[float, float, float]]:
    """The image with its least-squares plane removed (first-order levelling, as Gwyddion's
    *Plane Level*), and the plane ``(mean, slope x, slope y)`` in nm and nm per half-side.

    Parameters
    ----------
    image_nm : array (ny, nx)
        Image (nm); NaN pixels are ignored in the fit and stay NaN.
    mask : bool array, optional
        True excludes a pixel from the fit (it is levelled all the same).
    """
    img = _image("plane_level", image_nm)
    ok = np.isfinite(img) if mask is None else np.isfinite(img) & ~np.asarray(mask, bool)
    if ok.sum() < 3:
        raise ValueError("plane_level: fewer than 3 valid pixels")
    x, y = _plane_coords(img.shape)
    coef = least_squares([1.0, x[ok], y[ok]], img[ok])
    return img - (coef[0] + coef[1] * x + coef[2] * y), (float(coef[0]), float(coef[1]), float(coef[2]))


# --------------------------------------------------------------------------------------------
# step height
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StepHeight:
    """Two-level estimate of a binary grating image.

    Attributes
    ----------
    step_height_nm : float
        Median of the upper class minus median of the lower class, levelled image (nm).
    step_lsq_nm : float
        The step of the plane + step least-squares fit (nm; less robust, for comparison).
    upper_nm, lower_nm : float
        Class medians of the levelled image (nm).
    upper_fraction : float
        Fraction of valid pixels in the upper class (0.25 for TGQ1: 1.5 µm squares, 3 µm period).
    separation : float
        Step divided by the pooled robust spread (1.4826 MAD) of the classes: ≫ 1 for a clear
        two-level image, ~1–2 for a featureless one.
    tilt_nm_per_um : (float, float)
        Removed plane slope in x and y (nm/µm if ``pixel_um`` given, else nm/pixel).
    """

    step_height_nm: float
    step_lsq_nm: float
    upper_nm: float
    lower_nm: float
    upper_fraction: float
    separation: float
    tilt_nm_per_um: tuple


def step_height(
    image_nm, mask=None, pixel_um: float | None = None, level: bool = True, iterations: int = 6, edge_px: int = 1
) -> StepHeight:
    """Robust two-level step height of a binary grating image (see module docstring).

    Parameters
    ----------
    image_nm : array (ny, nx)
        Heights/deflections (nm); NaN pixels are ignored.
    mask : bool array, optional
        True excludes a pixel.
    pixel_um : float, optional
        Pixel pitch (µm), only to express the removed tilt per µm.
    level : bool
        Remove a plane (fitted jointly with the step) before splitting the classes.
    iterations : int
        Maximum number of classify → level rounds (stops when the classes no longer change).
    edge_px : int
        Pixels next to the other class (within ``edge_px`` pixels, 4-connected) are left out of the medians: they sit on the tip-convolved edge slopes.
    """
    img = _image("image_nm", image_nm)
    ok = _valid(img, mask, 16, "step_height")
    z = img[ok]
    X, Y = _plane_coords(img.shape)
    x, y = X[ok], Y[ok]
    upper = z > _otsu(z)
    lev = z
    coef = np.zeros(4)
    for _ in range(max(1, int(iterations))):
        if upper.all() or not upper.any():
            break
        if level:
            coef = least_squares([1.0, x, y, upper], z)
            lev = z - coef[1] * x - coef[2] * y
        new = lev > _otsu(lev)
        if np.array_equal(new, upper):
            break
        upper = new
    if upper.all() or not upper.any():
        raise ConfigError("step_height: the image does not split into two height levels")
    hi, lo = lev[upper], lev[~upper]
    if edge_px > 0:  # medians from class cores: drop pixels within edge_px of the other class
        from scipy.ndimage import binary_erosion

        U = np.zeros(img.shape, dtype=bool)
        L = np.zeros(img.shape, dtype=bool)
        U[ok], L[ok] = upper, ~upper
        Uc = binary_erosion(U, iterations=int(edge_px), border_value=1)
        Lc = binary_erosion(L, iterations=int(edge_px), border_value=1)
        Z = np.full(img.shape, np.nan)
        Z[ok] = lev
        if Uc.sum() >= 8 and Lc.sum() >= 8:
            hi, lo = Z[Uc & ok], Z[Lc & ok]
    mu, ml = float(np.median(hi)), float(np.median(lo))
    spread = 1.4826 * np.sqrt(0.5 * (np.median(np.abs(hi - mu)) ** 2 + np.median(np.abs(lo - ml)) ** 2))
    if level:
        coef = least_squares([1.0, x, y, upper], z)
    else:
        coef = np.array([0.0, 0.0, 0.0, float(hi.mean() - lo.mean())])
    s = max(img.shape) / 2.0
    per = s * (pixel_um if pixel_um else 1.0)
    return StepHeight(
        step_height_nm=mu - ml,
        step_lsq_nm=float(coef[3]),
        upper_nm=mu,
        lower_nm=ml,
        upper_fraction=float(upper.mean()),
        separation=float((mu - ml) / spread) if spread > 0 else math.inf,
        tilt_nm_per_um=(float(coef[1] / per), float(coef[2] / per)),
    )


def step_height_nm(image_nm, mask=None, **kw) -> float:
    """Step height (nm) of a binary grating image; see :func:`step_height`.

    Parameters
    ----------
    image_nm : array (ny, nx)
        Heights/deflections (nm); NaN pixels are ignored.
    mask : bool array, optional
        True excludes a pixel.
    """
    return step_height(image_nm, mask, **kw).step_height_nm


# --------------------------------------------------------------------------------------------
# period
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GratingPeriod:
    """Lattice period from the 2-D spectrum.

    Attributes
    ----------
    period_um : float
        Mean of the x and y periods (µm).
    period_x_um, period_y_um : float
        1/|k| of the strongest peak in the x-like (|ky| ≤ |kx|) and y-like sectors (µm).
    angle_x_deg, angle_y_deg : float
        Direction of those wave vectors (0° = x axis, 90° = y axis); a skewed or rotated
        image shows here.
    """

    period_um: float
    period_x_um: float
    period_y_um: float
    angle_x_deg: float
    angle_y_deg: float


def _windowed_spectrum(img: np.ndarray, ok: np.ndarray, pad: int):
    """Plane-levelled, mean-removed, radially Hann-windowed image and its zero-padded power
    spectrum: ``(f, P, KX, KY, K, R, N)`` (K in cycles per pixel, R the valid radius in pixels)."""
    ny, nx = img.shape
    yy, xx = np.mgrid[0:ny, 0:nx].astype(float)
    x, y = _plane_coords(img.shape)
    c = least_squares([1.0, x[ok], y[ok]], img[ok])
    z = np.where(ok, img - (c[0] + c[1] * x + c[2] * y), 0.0)
    cx, cy = xx[ok].mean(), yy[ok].mean()
    rr = np.hypot(xx - cx, yy - cy)
    R = float(rr[ok].max()) + 0.5
    w = np.where(ok, np.cos(0.5 * np.pi * np.clip(rr / R, 0.0, 1.0)) ** 2, 0.0)
    if not w.sum() > 0:
        raise ConfigError("grating_period: no weight inside the valid region")
    f = (z - (w * z).sum() / w.sum()) * w
    N = int(pad) * max(nx, ny)
    P = np.abs(np.fft.rfft2(f, s=(N, N))) ** 2
    KX, KY = np.meshgrid(np.fft.rfftfreq(N), np.fft.fftfreq(N))  # cycles per pixel
    return f, P, KX, KY, np.hypot(KX, KY), R, N


def _search_band(K, R: float, px: float, period_range_um) -> np.ndarray:
    """The spectrum's bins searched for a period: 2 pixels to ~1.3x the valid diameter, or the range given."""
    if period_range_um is None:
        kmin, kmax = 1.5 / (2.0 * R), 0.5
    else:
        pmin, pmax = (float(v) for v in period_range_um)
        require(
            math.isfinite(pmin) and math.isfinite(pmax) and 0 < pmin < pmax,
            f"period_range_um must be (min, max) with 0 < min < max µm, got {period_range_um!r}",
        )
        kmin, kmax = px / pmax, min(0.5, px / pmin)
    return (K >= kmin) & (K <= kmax)


def _period_spectrum(image_nm, pixel_um, mask, period_range_um, pad, zoom, what: str):
    """The checked arguments' pixel pitch, windowed spectrum (:func:`_windowed_spectrum`) and band."""
    img = _image("image_nm", image_nm)
    px = require_finite_positive("pixel_um", pixel_um, "µm")
    require(int(pad) >= 1 and int(zoom) >= 2, f"pad must be >= 1 and zoom >= 2, got {pad}, {zoom}")
    ok = _valid(img, mask, 64, what)
    spectrum = _windowed_spectrum(img, ok, pad)
    return px, spectrum, _search_band(spectrum[4], spectrum[5], px, period_range_um)


def _refined_peak(f, P, KX, KY, sel, N: int, zoom: int) -> tuple[float, float, tuple]:
    """``(kx, ky, index)`` of the strongest bin of ``P`` in ``sel``, refined by a zoomed DTFT and
    a parabola through log-power (cycles per pixel)."""
    i = np.unravel_index(np.argmax(np.where(sel, P, -1.0)), P.shape)
    ny, nx = f.shape
    d = 1.5 / N
    fx = KX[i] + np.linspace(-d, d, 2 * int(zoom) + 1)
    fy = KY[i] + np.linspace(-d, d, 2 * int(zoom) + 1)
    Ex = np.exp(-2j * np.pi * np.outer(fx, np.arange(nx)))
    Ey = np.exp(-2j * np.pi * np.outer(fy, np.arange(ny)))
    Q = np.abs(Ey @ f @ Ex.T) ** 2
    jy, jx = np.unravel_index(np.argmax(Q), Q.shape)
    step = fx[1] - fx[0]
    kx = fx[jx] + step * _parabolic(Q[jy, jx - 1 : jx + 2]) if 0 < jx < Q.shape[1] - 1 else fx[jx]
    ky = fy[jy] + step * _parabolic(Q[jy - 1 : jy + 2, jx]) if 0 < jy < Q.shape[0] - 1 else fy[jy]
    return float(kx), float(ky), i


def grating_period(
    image_nm, pixel_um: float, mask=None, period_range_um: tuple | None = None, pad: int = 2, zoom: int = 16
) -> GratingPeriod:
    """Grating period (µm) of a 2-D lattice image from its windowed, zoomed spectrum.

    Accurate to ~0.05 % with four periods across the valid disc, ~6 % with only two (the
    window's main lobe then overlaps the neighbouring lattice peaks); see the module docstring.
    For a sample that is not a 2-D lattice, see :func:`dominant_period`.

    Parameters
    ----------
    image_nm : array (ny, nx)
        Image (nm); NaN pixels are ignored (weight 0).
    pixel_um : float
        Pixel pitch (µm).
    mask : bool array, optional
        True excludes a pixel.
    period_range_um : (float, float), optional
        Only look for periods in [min, max] µm; default: anything from 2 pixels to ~1.3× the
        valid region's diameter.
    pad : int
        Zero-padding factor of the coarse FFT (≥ 1).
    zoom : int
        Zoomed-DTFT points per coarse bin on each side of the peak (≥ 2).
    """
    px, (f, P, KX, KY, K, R, N), band = _period_spectrum(
        image_nm, pixel_um, mask, period_range_um, pad, zoom, "grating_period"
    )
    results = []
    for xlike in (True, False):
        sel = band & ((np.abs(KY) <= np.abs(KX)) if xlike else (np.abs(KX) < np.abs(KY)))
        if not sel.any():
            raise ConfigError("grating_period: period_range_um leaves no spectrum to search")
        kx, ky, _ = _refined_peak(f, P, KX, KY, sel, N, zoom)
        k = math.hypot(kx, ky)
        ang = math.degrees(math.atan2(ky, kx))
        if xlike:  # fold to (-90, 90]
            ang = ang - 180.0 if ang > 90 else ang + 180.0 if ang <= -90 else ang
        else:  # fold to (0, 180]
            ang = ang + 180.0 if ang <= 0 else ang
        results.append((px / k, ang))
    (p_x, a_x), (p_y, a_y) = results
    return GratingPeriod(0.5 * (p_x + p_y), p_x, p_y, a_x, a_y)


#: what a sample may declare of its lattice (:func:`measured_period`)
LATTICES = ("2d", "1d", None)
#: a period of a sample that declares no lattice needs this many periods across the field
MIN_PERIODS_IN_FIELD = 3
#: ... and a spectral peak this far above every lower spatial frequency (dB). Measured with three
#: periods or more in the field: at most 9.2 dB on 121 random surfaces (Gaussian-filtered noise of
#: correlation 1-10 px and blob fields, 40 seeds), at least 18.2 dB on pillar and line gratings
#: (rotated too, and pillars under roughness); 14 dB lies between (tests/imaging/test_image_metrics.py)
MIN_PEAK_CONTRAST_DB = 14.0


@dataclass(frozen=True)
class DominantPeriod:
    """The strongest periodicity of an image, in any direction, and how clearly it stands out.

    Attributes
    ----------
    period_um : float
        1/|k| of the strongest spectral peak (µm), refined as :func:`grating_period` refines.
    angle_deg : float
        Direction of its wave vector (0° = x axis), in (-90, 90].
    contrast_db : float
        The peak's power over the largest at every lower spatial frequency (|k| <= 0.6 |k_peak|)
        in the searched band (dB; inf when there is none): a period is a peak, a random
        surface's strongest bin sits on a spectrum that rises towards low frequencies.
    periods_in_field : float
        The valid region's diameter over the period.
    """

    period_um: float
    angle_deg: float
    contrast_db: float
    periods_in_field: float


def dominant_period(
    image_nm, pixel_um: float, mask=None, period_range_um: tuple | None = None, pad: int = 2, zoom: int = 16
) -> DominantPeriod:
    """The strongest periodicity of an image (a 1-D grating's period; any image's best candidate).

    Parameters
    ----------
    image_nm : array (ny, nx)
        Image (nm); NaN pixels are ignored (weight 0).
    pixel_um : float
        Pixel pitch (µm).
    mask : bool array, optional
        True excludes a pixel.
    period_range_um : (float, float), optional
        Only look for periods in [min, max] µm (default as :func:`grating_period`).
    pad : int
        Zero-padding factor of the coarse FFT (≥ 1).
    zoom : int
        Zoomed-DTFT points per coarse bin on each side of the peak (≥ 2).
    """
    px, (f, P, KX, KY, K, R, N), band = _period_spectrum(
        image_nm, pixel_um, mask, period_range_um, pad, zoom, "dominant_period"
    )
    if not band.any():
        raise ConfigError("dominant_period: period_range_um leaves no spectrum to search")
    kx, ky, i = _refined_peak(f, P, KX, KY, band, N, zoom)
    lower = band & (K <= 0.6 * K[i])
    contrast = 10.0 * math.log10(P[i] / P[lower].max()) if lower.any() and P[lower].max() > 0 else math.inf
    k = math.hypot(kx, ky)
    ang = math.degrees(math.atan2(ky, kx))
    ang = ang - 180.0 if ang > 90 else ang + 180.0 if ang <= -90 else ang
    return DominantPeriod(px / k, ang, contrast, 2.0 * R * k)


def grating_period_um(image_nm, pixel_um: float, mask=None, **kw) -> float:
    """Grating period (µm); see :func:`grating_period`.

    Parameters
    ----------
    image_nm : array (ny, nx)
        Image (nm); NaN pixels are ignored (weight 0).
    pixel_um : float
        Pixel pitch (µm).
    mask : bool array, optional
        True excludes a pixel.
    """
    return grating_period(image_nm, pixel_um, mask, **kw).period_um


def _parabolic(three) -> float:
    """Vertex offset (in steps, within ±0.5) of a parabola through log of three values."""
    a, b, c = np.log(np.maximum(np.asarray(three, dtype=float), 1e-300))
    den = a - 2 * b + c
    if not den < 0:
        return 0.0
    return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))


# --------------------------------------------------------------------------------------------
# height error, PSNR, SSIM
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class HeightError:
    """Image − truth over pixels valid in both.

    Attributes
    ----------
    rms_nm : float
        Raw rms difference (nm).
    rms_offset_removed_nm : float
        Rms after subtracting the mean difference (nm): the number to use for
        constant-height deflection images.
    offset_nm : float
        Mean of image − truth (nm), e.g. the preload.
    max_abs_offset_removed_nm : float
        Largest |difference| after offset removal (nm).
    n_pixels : int
        Pixels compared.
    """

    rms_nm: float
    rms_offset_removed_nm: float
    offset_nm: float
    max_abs_offset_removed_nm: float
    n_pixels: int


def _pair(image_nm, truth_nm, mask, min_pixels, what):
    img = _image("image_nm", image_nm)
    tru = _image("truth_nm", truth_nm)
    require_shape("truth_nm", tru.shape, img.shape)
    ok = _valid(img, mask, 1, what) & np.isfinite(tru)
    if int(ok.sum()) < min_pixels:
        raise ConfigError(
            f"{what} needs at least {min_pixels} pixels valid in both image and truth, got {int(ok.sum())}"
        )
    return img, tru, ok


def height_error(image_nm, truth_nm, mask=None) -> HeightError:
    """Rms height error (nm) of an image against its truth, raw and offset-removed.

    Parameters
    ----------
    image_nm, truth_nm : arrays (ny, nx)
        Image and truth (nm); NaN pixels in either are excluded.
    mask : bool array, optional
        True excludes a pixel.
    """
    img, tru, ok = _pair(image_nm, truth_nm, mask, 1, "height_error")
    d = img[ok] - tru[ok]
    off = float(d.mean())
    e = d - off
    return HeightError(
        rms_nm=float(np.sqrt(np.mean(d * d))),
        rms_offset_removed_nm=float(np.sqrt(np.mean(e * e))),
        offset_nm=off,
        max_abs_offset_removed_nm=float(np.max(np.abs(e))),
        n_pixels=int(ok.sum()),
    )


def level_to_truth(image_nm, truth_nm, mask=None) -> tuple[np.ndarray, tuple[float, float, float]]:
    """The image less the least-squares plane of its error against the truth.

    Plane fitting is linear, so this is the error that levelling image and truth alike leaves
    (Gwyddion's *Plane Level* on each: ``plane(image) - plane(truth) = plane(image - truth)`` on
    the same pixels), without tilting the truth: the first-order levelling of AFM software,
    which takes out a measurement's offset and tilt (drift, a sample mounted askew) and nothing
    else.

    Parameters
    ----------
    image_nm, truth_nm : arrays (ny, nx)
        Image and truth (nm); the plane is fitted over the pixels valid in both, and the whole
        image is levelled (NaN stays NaN).
    mask : bool array, optional
        True excludes a pixel from the fit.

    Returns
    -------
    levelled : numpy.ndarray
        The levelled image (nm).
    plane : tuple of float
        The removed plane ``(mean, slope x, slope y)`` of the error, nm and nm per half-side
        (:func:`plane_level`).
    """
    img, tru, ok = _pair(image_nm, truth_nm, mask, 3, "level_to_truth")
    _, plane = plane_level(np.where(ok, img - tru, np.nan))
    x, y = _plane_coords(img.shape)
    return img - (plane[0] + plane[1] * x + plane[2] * y), plane


@dataclass(frozen=True)
class Similarity:
    """PSNR and SSIM of an image against its truth.

    Attributes
    ----------
    psnr_db : float
        10 log10(data_range² / MSE) on the valid pixels (inf for a perfect image).
    ssim : float
        Mean SSIM over pixels whose whole ``win_size`` window is valid.
    data_range_nm : float
        The data range used for both (nm).
    offset_removed_nm : float
        Offset subtracted from the image first (0 if ``remove_offset`` is False).
    """

    psnr_db: float
    ssim: float
    data_range_nm: float
    offset_removed_nm: float


def psnr_ssim(
    image_nm, truth_nm, mask=None, remove_offset: bool = True, data_range_nm: float | None = None, win_size: int = 7
) -> Similarity:
    """PSNR (dB) and SSIM of an image against its truth with scikit-image (valid pixels only).

    Parameters
    ----------
    image_nm, truth_nm : arrays (ny, nx)
        Image and truth (nm); NaN pixels in either are excluded.
    mask : bool array, optional
        True excludes a pixel.
    remove_offset : bool
        Subtract the mean image − truth first (deflection images carry the preload offset).
    data_range_nm : float, optional
        Data range for PSNR/SSIM; default the truth's peak-to-valley on the valid pixels.
    win_size : int
        SSIM window (odd, ≥ 3; skimage's default 7).
    """
    from scipy.ndimage import minimum_filter
    from skimage.metrics import mean_squared_error, peak_signal_noise_ratio, structural_similarity

    img, tru, ok = _pair(image_nm, truth_nm, mask, 4, "psnr_ssim")
    require(int(win_size) >= 3 and int(win_size) % 2 == 1, f"win_size must be odd and >= 3, got {win_size}")
    win = int(win_size)
    off = float(np.mean(img[ok] - tru[ok])) if remove_offset else 0.0
    if data_range_nm is None:
        dr = float(tru[ok].max() - tru[ok].min())
        if not dr > 0:
            raise ConfigError("psnr_ssim: the truth is flat on the valid pixels; give data_range_nm")
    else:
        dr = require_finite_positive("data_range_nm", data_range_nm, "nm")
    a, t = img[ok] - off, tru[ok]
    if mean_squared_error(t, a) == 0.0:
        psnr = math.inf
    else:
        psnr = float(peak_signal_noise_ratio(t, a, data_range=dr))
    # the pixels whose whole window is valid: the erosion of ok by the window, as a separable minimum
    inner = minimum_filter(ok.view(np.uint8), size=win, mode="constant", cval=0).astype(bool)
    if not inner.any():
        raise ConfigError(f"psnr_ssim: no pixel has its whole {win}x{win} SSIM window valid")
    fill = float(t.mean())
    A = np.where(ok, img - off, fill)
    T = np.where(ok, tru, fill)
    _, smap = structural_similarity(T, A, data_range=dr, win_size=win, full=True)
    return Similarity(psnr_db=psnr, ssim=float(smap[inner].mean()), data_range_nm=dr, offset_removed_nm=off)


# --------------------------------------------------------------------------------------------
# everything for summary.json
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ImageQuality:
    """All per-image numbers (see the module docstring); :meth:`summary` gives the JSON keys.

    Attributes
    ----------
    step : StepHeight or None
        Two-level step height (:func:`step_height`); None when the image has no two levels or
        the sample does not declare two levels.
    period : GratingPeriod or DominantPeriod or None
        Lattice period (:func:`grating_period` for a 2-D lattice, :func:`dominant_period`
        otherwise); None when it cannot be measured or is not clear.
    error : HeightError or None
        Height error of the levelled image against the truth (:func:`level_to_truth`,
        :func:`height_error`); None without a truth.
    similarity : Similarity or None
        PSNR and SSIM of the levelled image against the truth (:func:`psnr_ssim`); None
        without a truth.
    unlevelled_error : HeightError or None
        The height error of the image as measured (offset removed, no plane).
    tilt_nm_per_um : tuple of float or None
        The tilt the levelling removed, x and y (nm/µm).
    step_reason, period_reason : str or None
        Why ``step`` or ``period`` is None (``null`` in summary.json), or None.
    """

    step: StepHeight | None
    period: GratingPeriod | DominantPeriod | None
    error: HeightError | None
    similarity: Similarity | None
    unlevelled_error: HeightError | None = None
    tilt_nm_per_um: tuple | None = None
    step_reason: str | None = None
    period_reason: str | None = None

    def summary(self) -> dict:
        """``{step_height_nm, period_um, height_rms_error_nm, psnr_db, ssim, ...}``.

        ``height_rms_error_nm``, ``psnr_db`` and ``ssim`` are those of the plane-levelled image
        (:func:`level_to_truth`); of the image as measured, ``height_rms_error_raw_nm`` is the
        rms error, ``height_offset_nm`` its mean and ``unlevelled_height_rms_error_nm`` the rms
        with that offset removed (but no plane).
        """
        e, s, st, p, u = self.error, self.similarity, self.step, self.period, self.unlevelled_error
        lattice = isinstance(p, GratingPeriod)
        return {
            "step_height_nm": st.step_height_nm if st else None,
            "step_height_reason": self.step_reason,
            "period_um": p.period_um if p else None,
            "period_x_um": p.period_x_um if lattice else None,
            "period_y_um": p.period_y_um if lattice else None,
            "period_reason": self.period_reason,
            "height_rms_error_nm": e.rms_offset_removed_nm if e else None,
            "height_rms_error_raw_nm": u.rms_nm if u else None,
            "height_offset_nm": u.offset_nm if u else None,
            "psnr_db": s.psnr_db if s else None,
            "ssim": s.ssim if s else None,
            "metrics_data_range_nm": s.data_range_nm if s else None,
            "unlevelled_height_rms_error_nm": u.rms_offset_removed_nm if u else None,
            "levelling_tilt_nm_per_um": list(self.tilt_nm_per_um) if self.tilt_nm_per_um else None,
        }

    def as_dict(self) -> dict:
        """All fields as nested dicts (:func:`dataclasses.asdict`); None for a missing part."""
        return asdict(self)


def measured_period(img, pixel_um: float, mask=None, lattice: str | None = "2d", **period_kw):
    """The period a sample's declaration allows, or None with the reason.

    A declared 2-D lattice (TGQ1) gets :func:`grating_period`; a declared 1-D grating the
    strongest periodicity (:func:`dominant_period`), however few periods the field holds. A
    sample that declares no lattice gets that strongest periodicity only when at least
    :data:`MIN_PERIODS_IN_FIELD` periods fit in the field and its peak stands
    :data:`MIN_PEAK_CONTRAST_DB` above every lower spatial frequency; never a confident wrong
    number.

    Parameters
    ----------
    img : array (ny, nx)
        Image (nm); NaN pixels are ignored.
    pixel_um : float
        Pixel pitch (µm).
    mask : bool array, optional
        True excludes a pixel.
    lattice : {"2d", "1d", None}
        What the sample declares.
    **period_kw
        Passed to the estimator (``period_range_um``, ``pad``, ``zoom``).

    Returns
    -------
    period : GratingPeriod or DominantPeriod or None
    reason : str or None
        Why the period is None.
    """
    require_choice("lattice", lattice, LATTICES)
    try:
        if lattice == "2d":
            return grating_period(img, pixel_um, mask, **period_kw), None
        d = dominant_period(img, pixel_um, mask, **period_kw)
    except ConfigError as exc:
        return None, str(exc)
    if lattice == "1d":
        return d, None
    if d.periods_in_field < MIN_PERIODS_IN_FIELD:
        return None, (
            f"the strongest periodicity ({d.period_um:.3g} µm) fits only {d.periods_in_field:.1f} "
            f"times in the field (at least {MIN_PERIODS_IN_FIELD}); a sample that declares its "
            f"lattice keeps its period"
        )
    if d.contrast_db < MIN_PEAK_CONTRAST_DB:
        return None, (
            f"no period stands out: the strongest spectral peak ({d.period_um:.3g} µm) is "
            f"{d.contrast_db:.1f} dB above the lower spatial frequencies (at least "
            f"{MIN_PEAK_CONTRAST_DB:g} dB)"
        )
    return d, None


def image_quality(
    image_nm, pixel_um: float, truth_nm=None, mask=None, lattice: str | None = "2d", two_level: bool = True, **period_kw
) -> ImageQuality:
    """Step height, period, and (given the truth) height error, PSNR and SSIM of one image.

    Bad arguments (shapes, pixel size) raise :class:`ConfigError`. An image that has no
    two levels or too few valid pixels (e.g. a run interrupted early) does not: what it
    cannot measure is None (``null`` in summary.json), with the reason for the step and the
    period.

    Parameters
    ----------
    image_nm : array (ny, nx)
        Heights/deflections (nm); NaN pixels are ignored.
    pixel_um : float
        Pixel pitch (µm).
    truth_nm : array (ny, nx), optional
        The tip-convolved truth (nm) on the same pixels; without it only the step height and
        the period are measured.
    mask : bool array, optional
        True excludes a pixel.
    lattice : {"2d", "1d", None}
        The sample's lattice (:func:`measured_period`); default TGQ1's, a 2-D lattice
        (:func:`twin.model.samples.declared_metrics` gives any sample's).
    two_level : bool
        Whether the sample has two levels, so that a step height applies (TGQ1's do).
    **period_kw
        Passed to the period's estimator.
    """
    img = _image("image_nm", image_nm)
    require_finite_positive("pixel_um", pixel_um, "µm")
    for name, value in (("truth_nm", truth_nm), ("mask", mask)):
        if value is not None:
            require_shape(name, np.shape(value), img.shape)
    step, step_reason = None, "the sample does not declare two levels (a step height needs them)"
    if two_level:
        try:
            step, step_reason = step_height(img, mask, pixel_um=pixel_um), None
        except ConfigError as exc:
            step_reason = str(exc)
    period, period_reason = measured_period(img, pixel_um, mask, lattice, **period_kw)
    reasons = {"step_reason": step_reason, "period_reason": period_reason}
    if truth_nm is None:
        return ImageQuality(step, period, None, None, **reasons)
    try:
        unlevelled = height_error(img, truth_nm, mask)
        levelled, plane = level_to_truth(img, truth_nm, mask)
    except ConfigError:
        return ImageQuality(step, period, None, None, **reasons)
    half_side_um = max(img.shape) / 2.0 * float(pixel_um)
    tilt = (plane[1] / half_side_um, plane[2] / half_side_um)
    error = height_error(levelled, truth_nm, mask)
    try:
        similarity = psnr_ssim(levelled, truth_nm, mask)
    except ConfigError:
        similarity = None
    return ImageQuality(step, period, error, similarity, unlevelled, tilt, **reasons)


# --------------------------------------------------------------------------------------------
# ringing in deflection traces
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RingingEstimate:
    """Dominant oscillation of a deflection trace.

    Attributes
    ----------
    frequency_hz : float
        Peak of the residual's spectrum in ``band_hz`` (apparent frequency: a component
        above fs/2 shows at its alias, see :func:`alias_frequency_hz`).
    peak_to_median_db : float
        Peak power over the median power in the band (dB): ≳ 15 dB for clear ringing, a few
        dB for noise only.
    band_hz : (float, float)
        Searched band.
    resolution_hz : float
        Welch segment resolution fs / nperseg.
    n_edges : int
        Level changes of the removed staircase (0 if the trace is not two-level).
    step_nm : float
        Distance between the two levels of the staircase (nm; 0 if none was removed).
    residual_rms_nm : float
        Rms of the trace after removing the staircase (nm).
    """

    frequency_hz: float
    peak_to_median_db: float
    band_hz: tuple
    resolution_hz: float
    n_edges: int
    step_nm: float
    residual_rms_nm: float


def staircase_nm(deflection_nm, min_separation: float = 4.0) -> tuple[np.ndarray, int, float]:
    """Two-level staircase of a trace across grating steps: ``(staircase, n_edges, step_nm)``.

    Samples are classified upper/lower by an Otsu threshold with hysteresis (a switch needs
    a crossing of the 25 % / 75 % level between the class medians, so ringing and noise near
    the threshold do not chatter); each run of one class is replaced by its median, and the
    samples on an edge itself (between the 25 % and 75 % levels) are kept as they are, so a
    sloped edge leaves no residual. A trace
    whose classes are not separated by ``min_separation`` robust spreads is treated as
    one level (its median).

    Parameters
    ----------
    deflection_nm : array (n,)
        Deflection trace (nm).
    min_separation : float
        Smallest distance between the class medians, in pooled robust spreads (1.4826 MAD),
        for the trace to count as two-level.
    """
    x = np.asarray(deflection_nm, dtype=np.float64)
    thr = _otsu(x)
    up = x > thr
    if up.all() or not up.any():
        return np.full_like(x, np.median(x)), 0, 0.0
    hi, lo = float(np.median(x[up])), float(np.median(x[~up]))
    spread = 1.4826 * np.sqrt(0.5 * (np.median(np.abs(x[up] - hi)) ** 2 + np.median(np.abs(x[~up] - lo)) ** 2))
    if not (hi - lo) > min_separation * spread:
        return np.full_like(x, np.median(x)), 0, 0.0
    a, b = lo + 0.25 * (hi - lo), lo + 0.75 * (hi - lo)
    ev = np.where(x > b, 1, np.where(x < a, 0, -1))
    idx = np.where(ev >= 0, np.arange(x.size), 0)
    np.maximum.accumulate(idx, out=idx)
    state = ev[idx] == 1
    first = int(np.argmax(ev >= 0))
    state[:first] = ev[first] == 1
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(state.astype(np.int8))) + 1, [x.size]])
    st = np.empty_like(x)
    for i0, i1 in zip(bounds[:-1], bounds[1:]):
        st[i0:i1] = np.median(x[i0:i1])
    # samples on an edge (between the 25 % and 75 % levels, next to a level change) follow
    # the trace: a sloped (tip-convolved, slow) edge must not leave a sawtooth residual
    mid = (x >= a) & (x <= b)
    edge = np.zeros(x.size, dtype=bool)
    edge[bounds[1:-1]] = True
    edge = _grow_runs(mid, edge)
    st[edge] = x[edge]
    return st, int(bounds.size - 2), hi - lo


def _grow_runs(region: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """The runs of ``region`` (1-D bool) that contain or touch a seed."""
    lab = np.cumsum(np.diff(np.concatenate([[0], region.astype(np.int8)])) == 1) * region
    s = np.flatnonzero(seeds)
    hit = np.concatenate([lab[s], lab[np.maximum(s - 1, 0)]])
    hit = np.unique(hit[hit > 0])
    return np.isin(lab, hit)


def ringing_spectrum(
    deflection_nm, fs_hz: float, band_hz: tuple | None = None, resolution_hz: float = 250.0, pad: int = 8
) -> RingingEstimate:
    """Dominant oscillation frequency of a deflection trace (e.g. lever ringing after steps).

    Parameters
    ----------
    deflection_nm : array (n,)
        Uniformly sampled deflection (nm), finite, at least 64 samples.
    fs_hz : float
        Sample rate (Hz).
    band_hz : (float, float), optional
        Search band; default (1 kHz, fs/2) (lever ringing lies far above a scan's step rate).
    resolution_hz : float
        Welch segment resolution (Hz; default 250 Hz, about the width of a Q ≈ 50 resonance
        at 13 kHz); capped by the trace length.
    pad : int
        Zero-padding factor per segment (≥ 1), for the peak interpolation.

    Notes
    -----
    The grating's steps are removed first (:func:`staircase_nm`): what is left after each
    edge is the oscillation. Analysing the whole trace instead would fail: the ringing after
    up- and down-steps has opposite signs, which suppresses the carrier and splits it into
    sidebands at f ± (step rate)/2. The spectrum is a Welch average of half-overlapping Hann
    segments; the peak is refined by a parabola through the log-power of the three bins
    around it. On synthetic traces (11–14 kHz, Q 20–80, 1–4 nm ringing on 20 nm steps at
    0.8–3 kHz, 200 kHz sampling) the error is below ~2 %.
    """
    from scipy.signal import welch

    x = require_vector("deflection_nm", deflection_nm, "nm", min_size=64)
    fs = require_finite_positive("fs_hz", fs_hz, "Hz")
    res = require_finite_positive("resolution_hz", resolution_hz, "Hz")
    require(int(pad) >= 1, f"pad must be >= 1, got {pad}")
    if band_hz is None:
        lo, hi = min(1e3, 0.25 * fs), 0.5 * fs
    else:
        try:
            lo, hi = (float(v) for v in band_hz)
        except (TypeError, ValueError):
            raise ConfigError(f"band_hz must be (lo, hi) in Hz, got {band_hz!r}") from None
    require(
        math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi <= 0.5 * fs * (1 + 1e-12),
        f"band_hz must be (lo, hi) with 0 <= lo < hi <= fs/2 = {0.5 * fs:g} Hz, got {band_hz!r}",
    )
    st, n_edges, step = staircase_nm(x)
    r = x - st
    nper = int(min(r.size, max(16, round(fs / res))))
    f, p = welch(r, fs=fs, window="hann", nperseg=nper, noverlap=nper // 2, nfft=int(pad) * nper, detrend="constant")
    sel = np.flatnonzero((f >= lo) & (f <= hi))
    if sel.size < 3:
        raise ConfigError(f"band_hz {lo:g}..{hi:g} Hz holds fewer than 3 spectrum bins at {fs / nper:g} Hz resolution")
    i = sel[int(np.argmax(p[sel]))]
    fpk = f[i] + (f[1] - f[0]) * _parabolic(p[i - 1 : i + 2]) if 0 < i < f.size - 1 else f[i]
    med = float(np.median(p[sel]))
    prom = 10 * math.log10(p[i] / med) if med > 0 else math.inf
    return RingingEstimate(
        frequency_hz=float(fpk),
        peak_to_median_db=float(prom),
        band_hz=(lo, hi),
        resolution_hz=fs / nper,
        n_edges=n_edges,
        step_nm=float(step),
        residual_rms_nm=float(np.sqrt(np.mean(r * r))),
    )


def ringing_frequency_hz(deflection_nm, fs_hz: float, **kw) -> float:
    """Dominant oscillation frequency (Hz) of a deflection trace; see :func:`ringing_spectrum`.

    Parameters
    ----------
    deflection_nm : array (n,)
        Uniformly sampled deflection (nm), finite, at least 64 samples.
    fs_hz : float
        Sample rate (Hz).
    """
    return ringing_spectrum(deflection_nm, fs_hz, **kw).frequency_hz


def alias_frequency_hz(f_hz: float, fs_hz: float) -> float:
    """Apparent frequency (0..fs/2) of a tone at ``f_hz`` sampled at ``fs_hz``.

    E.g. 13 kHz ringing in a 20 kHz record appears at 7 kHz.

    Parameters
    ----------
    f_hz : float
        Frequency of the tone (Hz).
    fs_hz : float
        Sample rate (Hz).
    """
    f = abs(float(f_hz))
    fs = require_finite_positive("fs_hz", fs_hz, "Hz")
    r = math.fmod(f, fs)
    return min(r, fs - r)


__all__ = [
    "plane_level",
    "level_to_truth",
    "StepHeight",
    "step_height",
    "step_height_nm",
    "GratingPeriod",
    "DominantPeriod",
    "dominant_period",
    "measured_period",
    "LATTICES",
    "MIN_PERIODS_IN_FIELD",
    "MIN_PEAK_CONTRAST_DB",
    "grating_period",
    "grating_period_um",
    "HeightError",
    "height_error",
    "Similarity",
    "psnr_ssim",
    "ImageQuality",
    "image_quality",
    "RingingEstimate",
    "ringing_spectrum",
    "staircase_nm",
    "ringing_frequency_hz",
    "alias_frequency_hz",
]
