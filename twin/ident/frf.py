"""Frequency-response estimation from input/output time data (H1 / Welch, periodic).

Works on any arrays ``u`` (n, m) and ``y`` (n, p) sampled at ``fs_hz`` — twin runs or real
lab records. Two estimators:

* :func:`estimate_frf` — the **H1 estimator** with Welch averaging,
  ``H(f) = S_yu(f) S_uu(f)^-1`` from averaged cross/auto spectra (``scipy.signal.csd``),
  with the ordinary coherence of every channel and the multiple coherence of every output.
  Use it with random excitation. Window leakage biases a lightly damped mode towards more
  damping: choose ``resolution_hz`` well below the half-power bandwidth ``2 ζ f_n`` (a Hann
  window of resolution Δf smears the peak over ~1.5 Δf, so Δf ≤ 2 ζ f_n / 10 keeps the ζ
  bias at the percent level).
* :func:`estimate_frf_periodic` — the exact FRF of a periodic excitation (a multisine with
  lines on bins): the period-synchronous DFT of the steady-state periods, averaged over
  periods, ``H = mean(Y_p) / mean(U_p)`` on the excited lines. No leakage, no window.

Spectral conventions follow :func:`scipy.signal.csd`: ``S_ab = E[conj(A) B]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from twin.core.lazy import lazy_import
from twin.core.errors import ConfigError, require, require_finite_positive
from twin.ident.excitation import check_band

signal = lazy_import("scipy.signal")  # imported at first use (twin.core.lazy)


@dataclass(frozen=True)
class FRFData:
    """An estimated (or sampled) frequency response.

    Attributes
    ----------
    f_hz : ndarray, shape (nf,)
        Frequencies (Hz), increasing, > 0.
    H : ndarray, complex, shape (nf, p, m)
        Frequency response, output i per input j (output unit per input unit, e.g. µm/V).
        NaN where the channel was not measured.
    coherence : ndarray, shape (nf, p, m)
        Ordinary coherence of input j and output i, in [0, 1].
    multiple_coherence : ndarray, shape (nf, p)
        Multiple coherence of output i with all inputs (equals ``coherence`` for m = 1).
    H_std : ndarray, shape (nf, p, m)
        Standard deviation of the real part and of the imaginary part (each) of the estimate
        of ``H`` — equivalently of ``|H|`` and of ``|H| * phase`` (same unit as ``H``);
        NaN if unknown.
    fs_hz : float
        Sample rate of the data (Hz).
    resolution_hz : float
        Frequency resolution (bin spacing) of the estimate (Hz).
    n_averages : int
        Number of averaged segments (Welch) or periods (periodic).
    method : str
        ``"h1-welch"``, ``"periodic"`` or ``"model"``.
    """

    f_hz: np.ndarray
    H: np.ndarray
    coherence: np.ndarray
    multiple_coherence: np.ndarray
    H_std: np.ndarray
    fs_hz: float
    resolution_hz: float
    n_averages: int
    method: str

    @property
    def omega_rad_s(self) -> np.ndarray:
        """The frequencies as angular frequencies 2π f (rad/s)."""
        return 2 * np.pi * self.f_hz

    @property
    def shape(self) -> tuple[int, int]:
        """(p, m): outputs, inputs."""
        return self.H.shape[1], self.H.shape[2]

    def channel(self, i: int = 0, j: int = 0) -> "FRFData":
        """The SISO channel output ``i`` / input ``j`` (rows where it was not measured dropped).

        Parameters
        ----------
        i : int
            Output index, in [0, p).
        j : int
            Input index, in [0, m).

        Returns
        -------
        FRFData
            A 1x1 FRF; its multiple coherence is the channel's ordinary coherence.
        """
        p, m = self.shape
        require(0 <= i < p and 0 <= j < m, f"channel (i, j) must be in [0, {p - 1}] x [0, {m - 1}], got ({i}, {j})")
        ok = np.isfinite(self.H[:, i, j])
        sl = (ok, slice(i, i + 1), slice(j, j + 1))
        return replace(
            self,
            f_hz=self.f_hz[ok],
            H=self.H[sl],
            coherence=self.coherence[sl],
            multiple_coherence=self.coherence[sl][:, :, 0],
            H_std=self.H_std[sl],
        )

    def band(self, band_hz: tuple[float, float]) -> "FRFData":
        """Rows with ``f_lo <= f <= f_hi``.

        Parameters
        ----------
        band_hz : (float, float)
            Band ``(f_lo, f_hi)`` (Hz), both edges included.
        """
        lo, hi = band_hz
        ok = (self.f_hz >= lo) & (self.f_hz <= hi)
        return replace(
            self,
            f_hz=self.f_hz[ok],
            H=self.H[ok],
            coherence=self.coherence[ok],
            multiple_coherence=self.multiple_coherence[ok],
            H_std=self.H_std[ok],
        )

    @classmethod
    def stack_inputs(cls, frfs) -> "FRFData":
        """Join single-input estimates (one experiment per input, same frequencies) into
        one p x m FRF: column j comes from ``frfs[j]``.

        Parameters
        ----------
        frfs : iterable of FRFData
            One or more p x 1 FRFs on the same frequencies (Hz), in input order. The result keeps the
            first one's other fields, the smallest ``n_averages``, and as multiple coherence the
            largest ordinary coherence over the inputs.
        """
        frfs = list(frfs)
        require(
            len(frfs) >= 1 and all(f.shape[1] == 1 for f in frfs),
            "stack_inputs needs single-input FRFs (one experiment per input)",
        )
        f0 = frfs[0].f_hz
        require(
            all(f.f_hz.shape == f0.shape and np.allclose(f.f_hz, f0) for f in frfs),
            "stack_inputs needs the same frequencies in every FRF",
        )
        cat = lambda name: np.concatenate([getattr(f, name) for f in frfs], axis=2)  # noqa: E731
        return replace(
            frfs[0],
            H=cat("H"),
            coherence=cat("coherence"),
            H_std=cat("H_std"),
            multiple_coherence=np.max(cat("coherence"), axis=2),
            n_averages=min(f.n_averages for f in frfs),
        )

    def siso(self) -> np.ndarray:
        """The complex response of a 1x1 FRF as an (nf,) array."""
        require(self.shape == (1, 1), f"siso() needs a 1x1 FRF, this one is {self.shape}")
        return self.H[:, 0, 0]


def frf_of_model(sys, f_hz) -> FRFData:
    """Sample a python-control LTI model into :class:`FRFData` (exact, coherence 1).

    Parameters
    ----------
    sys : control.LTI
        The model (continuous: s in rad/s; or discrete), p outputs x m inputs.
    f_hz : array_like, shape (nf,)
        Frequencies (Hz) at which to sample it.

    Returns
    -------
    FRFData
        ``method = "model"``, ``H_std = 0``, ``fs_hz = nan``, ``n_averages = 0``; ``resolution_hz`` is
        the smallest spacing of ``f_hz``.
    """
    f = np.asarray(f_hz, dtype=float)
    resp = sys.frequency_response(2 * np.pi * f)
    H = np.asarray(resp.complex)
    if H.ndim == 1:
        H = H[None, None, :]
    H = np.moveaxis(H.reshape(sys.noutputs, sys.ninputs, f.size), -1, 0)
    one = np.ones(H.shape)
    return FRFData(
        f,
        H,
        one,
        np.ones(H.shape[:2]),
        np.zeros(H.shape),
        float("nan"),
        float(np.min(np.diff(f))) if f.size > 1 else float("nan"),
        0,
        "model",
    )


# ---------------------------------------------------------------------------------------
def _as_2d(name: str, a) -> np.ndarray:
    try:
        a = np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a numeric array of shape (n,) or (n, channels)") from None
    if a.ndim == 1:
        a = a[:, None]
    require(a.ndim == 2, f"{name} must have shape (n,) or (n, channels), got {a.shape}")
    require(a.shape[1] >= 1, f"{name} must have at least one channel, got shape {a.shape}")
    require(np.all(np.isfinite(a)), f"{name} contains NaN or inf samples")
    return a


def _check_uy(u, y, fs_hz):
    fs = require_finite_positive("fs_hz", fs_hz, "Hz")
    u = _as_2d("u", u)
    y = _as_2d("y", y)
    require(
        u.shape[0] == y.shape[0],
        f"u and y must have the same number of samples (rows); got u: {u.shape[0]}, y: {y.shape[0]}",
    )
    return u, y, fs


def welch_segments(n: int, nperseg: int, overlap: float) -> int:
    """Number of Welch segments of ``nperseg`` samples with fractional ``overlap`` in ``n``.

    Parameters
    ----------
    n : int
        Samples in the record.
    nperseg : int
        Samples per segment.
    overlap : float
        Fractional overlap of consecutive segments, in [0, 1) (``floor(overlap * nperseg)`` samples).

    Returns
    -------
    int
        Number of whole segments (0 if the record is shorter than one).
    """
    noverlap = int(math.floor(overlap * nperseg))
    step = nperseg - noverlap
    return 0 if n < nperseg else (n - nperseg) // step + 1


def estimate_frf(
    u,
    y,
    fs_hz: float,
    *,
    resolution_hz: float | None = None,
    nperseg: int | None = None,
    overlap: float = 0.5,
    window: str = "hann",
    band_hz: tuple[float, float] | None = None,
    detrend: str | bool = "constant",
    min_averages: int = 2,
) -> FRFData:
    """H1 frequency-response estimate with Welch averaging, and coherences.

    Parameters
    ----------
    u : array_like, shape (n,) or (n, m)
        Input samples (e.g. V). For m > 1 the inputs must be mutually uncorrelated at every
        frequency of ``band_hz`` (independent noise per input); otherwise estimate one input
        column at a time from separate experiments.
    y : array_like, shape (n,) or (n, p)
        Output samples (e.g. µm), same n.
    fs_hz : float
        Sample rate (Hz), > 0.
    resolution_hz : float, optional
        Bin spacing of the estimate (Hz); sets ``nperseg = ceil(fs / resolution_hz)``.
        Give this or ``nperseg``; default ``nperseg = n // 4`` rounded down to even.
    nperseg : int, optional
        Samples per Welch segment.
    overlap : float
        Fractional segment overlap in [0, 1); 0.5 for Hann.
    window : str
        Window name for :func:`scipy.signal.get_window` (``"hann"``, ``"boxcar"``, ...).
    band_hz : (float, float), optional
        Keep only ``f_lo <= f <= f_hi``; must lie below Nyquist. Default: all bins > 0.
    detrend : str or False
        Passed to :func:`scipy.signal.csd`.
    min_averages : int
        Least number of segments required (>= 1). With one segment the coherence is
        identically 1 and carries no information, hence the default 2.

    Returns
    -------
    FRFData
        ``method = "h1-welch"``; ``H_std`` from the coherence (Bendat & Piersol:
        ``|H| sqrt((1 - γ²) / (2 K γ²))`` with K segments). With few segments the
        coherence reads high: ``E[1 - γ̂²] ≈ (1 - γ²)(K - 1)/K`` (one degree of freedom of
        every segment goes into H), measured on the twin with K = 4.

    Raises
    ------
    ConfigError
        Mismatched lengths, ``fs_hz <= 0``, a band above Nyquist, a resolution the record is
        too short for, or linearly dependent inputs (MIMO).
    """
    u, y, fs = _check_uy(u, y, fs_hz)
    n = u.shape[0]
    nperseg = _welch_nperseg(n, fs, resolution_hz, nperseg, overlap, min_averages)
    band = check_band(band_hz, fs) if band_hz is not None else (0.0, fs / 2)
    f, Suu, Suy, Syy = _welch_spectra(u, y, fs, nperseg, overlap, window, detrend, band, band_hz)
    K = welch_segments(n, nperseg, overlap)
    suu_diag = np.real(np.einsum("faa->fa", Suu))  # (nf, m)
    H = _h1(f, Suu, Suy, suu_diag, dependent_inputs_refused=band_hz is not None)
    coh = _ordinary_coherence(Suy, Syy, suu_diag)
    mcoh = _multiple_coherence(coh, H, Suu, Suy, Syy)
    H_std = _h1_std(H, coh, mcoh, K)
    return FRFData(f, H, coh, mcoh, H_std, fs, fs / nperseg, K, "h1-welch")


def _welch_nperseg(n: int, fs: float, resolution_hz, nperseg, overlap, min_averages) -> int:
    """Samples per Welch segment (from ``resolution_hz``, ``nperseg`` or the default ``n // 4``),
    refused when the record of ``n`` samples holds fewer than ``min_averages`` segments."""
    require(
        isinstance(min_averages, (int, np.integer)) and min_averages >= 1,
        f"min_averages must be an integer >= 1, got {min_averages!r}",
    )
    require(isinstance(overlap, (int, float)) and 0.0 <= overlap < 1.0, f"overlap must be in [0, 1), got {overlap!r}")
    if resolution_hz is not None and nperseg is not None:
        raise ConfigError("give either resolution_hz or nperseg, not both")
    if resolution_hz is not None:
        res = require_finite_positive("resolution_hz", resolution_hz, "Hz")
        nperseg = int(math.ceil(fs / res - 1e-9))
    elif nperseg is None:
        nperseg = max(2, (n // 4) // 2 * 2)
    require(
        isinstance(nperseg, (int, np.integer)) and nperseg >= 2, f"nperseg must be an integer >= 2, got {nperseg!r}"
    )
    need = nperseg + (min_averages - 1) * (nperseg - int(math.floor(overlap * nperseg)))
    if n < need:
        best = fs * (1 + (min_averages - 1) * (1 - overlap)) / n
        what = f"resolution_hz = {fs / nperseg:g} Hz" if resolution_hz is not None else f"nperseg = {nperseg}"
        raise ConfigError(
            f"too few samples: {what} needs {nperseg} samples per segment and {need} samples for "
            f"{min_averages} averages at overlap {overlap:g}, but the record has {n}; "
            f"allowed resolution_hz >= {best:.4g} Hz for this record (or record at least {need} samples)"
        )
    return nperseg


def _welch_spectra(u, y, fs, nperseg, overlap, window, detrend, band, band_hz):
    """The averaged spectra on the bins > 0 inside ``band``: ``f`` (nf,), ``S_uu`` (nf, m, m),
    ``S_uy`` (nf, m, p) and the real ``S_yy`` (nf, p) (:func:`scipy.signal.csd`)."""
    m, p = u.shape[1], y.shape[1]
    noverlap = int(math.floor(overlap * nperseg))
    kw = dict(fs=fs, window=window, nperseg=nperseg, noverlap=noverlap, detrend=detrend)

    def csd(a, b):
        f, s = signal.csd(a, b, **kw)
        return f, s

    f, _ = csd(u[:, 0], u[:, 0])
    keep = (f > 0) & (f >= band[0]) & (f <= band[1])
    require(np.any(keep), f"band_hz {band_hz!r} contains no frequency bin at resolution {fs / nperseg:g} Hz")
    f = f[keep]
    nf = f.size
    Suu = np.empty((nf, m, m), dtype=complex)
    Suy = np.empty((nf, m, p), dtype=complex)
    Syy = np.empty((nf, p))
    for a in range(m):
        for b in range(a, m):
            s = csd(u[:, a], u[:, b])[1][keep]
            Suu[:, a, b] = s
            Suu[:, b, a] = np.conj(s)
        for i in range(p):
            Suy[:, a, i] = csd(u[:, a], y[:, i])[1][keep]
    for i in range(p):
        Syy[:, i] = np.real(csd(y[:, i], y[:, i])[1][keep])
    return f, Suu, Suy, Syy


def _h1(f, Suu, Suy, suu_diag, dependent_inputs_refused: bool) -> np.ndarray:
    """H1 = S_yu S_uu^-1 (nf, p, m) at the excited bins, NaN elsewhere. With m > 1 inputs, bins
    where they are (nearly) linearly dependent are NaN, or refused with ``dependent_inputs_refused``."""
    nf, m, p = Suy.shape
    tiny = 1e-12 * max(float(np.max(suu_diag)), np.finfo(float).tiny)
    excited = np.all(suu_diag > tiny, axis=1)  # (nf,)
    H = np.full((nf, p, m), np.nan + 0j)
    if m == 1:
        H[excited, :, 0] = Suy[excited, 0, :] / Suu[excited, 0, 0][:, None]
    else:
        if np.any(excited):
            # relative conditioning of the input spectral matrix at every excited frequency
            ev = np.linalg.eigvalsh(Suu[excited])
            rc = ev[:, 0] / ev[:, -1]
            bad = rc < 1e-8
            if np.any(bad) and dependent_inputs_refused:
                fb = f[excited][bad]
                raise ConfigError(
                    f"the inputs are (nearly) linearly dependent at {fb.size} frequencies "
                    f"({fb.min():g}..{fb.max():g} Hz): MIMO H1 needs uncorrelated excitation of every input "
                    f"over band_hz; estimate one input column at a time instead"
                )
            ok = np.zeros(nf, dtype=bool)
            ok[np.flatnonzero(excited)[~bad]] = True
            Ht = np.linalg.solve(Suu[ok], Suy[ok])  # (nf, m, p): S_uu H^T = S_uy
            H[ok] = np.swapaxes(Ht, 1, 2)
    return H


def _ordinary_coherence(Suy, Syy, suu_diag) -> np.ndarray:
    """Ordinary coherence (nf, p, m) of every channel, ``|S_uj yi|^2 / (S_ujuj S_yiyi)``."""
    denom = suu_diag[:, None, :] * Syy[:, :, None]  # (nf, p, m)
    num = np.abs(np.swapaxes(Suy, 1, 2)) ** 2  # (nf, p, m)
    coh = np.divide(num, denom, out=np.zeros_like(num), where=denom > 0)
    return np.clip(coh, 0.0, 1.0)


def _multiple_coherence(coh, H, Suu, Suy, Syy) -> np.ndarray:
    """Multiple coherence (nf, p) of every output with all inputs (the ordinary one for m = 1)."""
    nf, p, m = coh.shape
    if m == 1:
        return coh[:, :, 0].copy()
    mcoh = np.zeros((nf, p))
    rows = np.all(np.isfinite(H[:, 0, :]), axis=1)
    if np.any(rows):
        x = np.linalg.solve(Suu[rows], Suy[rows])  # (k, m, p)
        q = np.real(np.einsum("kap,kap->kp", np.conj(Suy[rows]), x))
        d = Syy[rows]
        mcoh[rows] = np.clip(np.divide(q, d, out=np.zeros_like(q), where=d > 0), 0.0, 1.0)
    return mcoh


def _h1_std(H, coh, mcoh, K: int) -> np.ndarray:
    """Standard deviation (nf, p, m) of H1 from the coherence over ``K`` segments (Bendat & Piersol)."""
    m = H.shape[2]
    g = mcoh[:, :, None] if m > 1 else coh
    ratio = np.divide(1.0 - g, g, out=np.full(g.shape, np.inf), where=g > 0)
    with np.errstate(invalid="ignore"):  # an output that never moved: H = 0, coherence 0, no spread
        H_std = np.where(np.isinf(ratio), np.inf, np.abs(H) * np.sqrt(ratio / (2.0 * K)))
    return np.broadcast_to(H_std, H.shape).copy()


def estimate_frf_periodic(
    u,
    y,
    fs_hz: float,
    period_samples: int,
    *,
    skip_periods: int = 1,
    lines=None,
    band_hz: tuple[float, float] | None = None,
) -> FRFData:
    """Exact FRF of a periodic excitation on its excited lines.

    The record is cut into whole periods of ``period_samples``; the first ``skip_periods``
    (the transient) are dropped; the DFT of every remaining period is taken and the spectra
    averaged: ``H_k = mean_p Y_p[k] / mean_p U_p[k]``. Because every line is on a bin of the
    period, there is no leakage and no window bias — the estimate of a lightly damped mode
    is unbiased once the transient has decayed (a few ``1 / (ζ ω_n)``).

    Parameters
    ----------
    u, y : array_like, shape (n,) or (n, m) / (n, p)
        Input and output records (same n).
    fs_hz : float
        Sample rate (Hz), > 0.
    period_samples : int
        Samples per period of the excitation (>= 4).
    skip_periods : int
        Leading periods to drop (>= 0). At least one period must remain.
    lines : array_like of int, optional
        FFT bins (of one period) to evaluate; default: every bin where some input has power.
        For m > 1, every line must be excited by exactly one input (e.g. one experiment per
        input, or interleaved lines); the other inputs' columns are NaN on that line.
    band_hz : (float, float), optional
        Keep only lines in this band (below Nyquist).

    Returns
    -------
    FRFData
        ``method = "periodic"``; ``coherence`` is the period-synchronous coherence
        ``|sum U_p* Y_p|^2 / (sum |U_p|^2 sum |Y_p|^2)`` (1 for a single period) and
        ``H_std`` the standard error of the mean over periods (NaN for one period).
    """
    u, y, fs = _check_uy(u, y, fs_hz)
    n, m = u.shape
    p = y.shape[1]
    require(
        isinstance(period_samples, (int, np.integer)) and period_samples >= 4,
        f"period_samples must be an integer >= 4, got {period_samples!r}",
    )
    require(
        isinstance(skip_periods, (int, np.integer)) and skip_periods >= 0,
        f"skip_periods must be an integer >= 0, got {skip_periods!r}",
    )
    N = int(period_samples)
    P = n // N - skip_periods
    require(
        P >= 1,
        f"too few samples: period_samples = {N} with skip_periods = {skip_periods} needs at least "
        f"{(skip_periods + 1) * N} samples, the record has {n}",
    )
    start = skip_periods * N
    seg_u = u[start : start + P * N].reshape(P, N, m)
    seg_y = y[start : start + P * N].reshape(P, N, p)
    U = np.fft.rfft(seg_u, axis=1)  # (P, nb, m)
    Y = np.fft.rfft(seg_y, axis=1)
    Um = U.mean(axis=0)  # (nb, m)
    Ym = Y.mean(axis=0)
    power = np.abs(Um) ** 2  # (nb, m)
    if lines is None:
        thr = 1e-10 * max(float(power.max()), np.finfo(float).tiny)
        k = np.flatnonzero(np.any(power > thr, axis=1))
        k = k[k > 0]
    else:
        k = np.asarray(lines, dtype=int)
        require(
            k.ndim == 1 and k.size >= 1 and k.min() >= 1 and k.max() < N / 2,
            f"lines must be FFT bins in [1, {N // 2 - 1 if N % 2 == 0 else N // 2}] of a {N}-sample period",
        )
    f = k * fs / N
    if band_hz is not None:
        lo, hi = check_band(band_hz, fs)
        sel = (f >= lo) & (f <= hi)
        k, f = k[sel], f[sel]
    require(k.size >= 1, "no excited line in the band")
    pw = power[k]  # (nf, m)
    dominant = pw >= 1e-6 * pw.max(axis=1, keepdims=True)
    if m > 1:
        shared = dominant.sum(axis=1) > 1
        require(
            not np.any(shared),
            f"{int(shared.sum())} lines are excited by more than one input; the periodic estimator needs "
            f"each line excited by one input only (separate experiments or interleaved lines)",
        )
    nf = k.size
    H = np.full((nf, p, m), np.nan + 0j)
    coh = np.zeros((nf, p, m))
    Hs = np.full((nf, p, m), np.nan)
    for j in range(m):
        r = np.flatnonzero(dominant[:, j])
        kk = k[r]
        H[r, :, j] = Ym[kk] / Um[kk, j][:, None]
        Uj = U[:, kk, j]  # (P, nr)
        Yk = Y[:, kk, :]  # (P, nr, p)
        sxy = np.abs(np.sum(np.conj(Uj)[:, :, None] * Yk, axis=0)) ** 2
        den = np.sum(np.abs(Uj) ** 2, axis=0)[:, None] * np.sum(np.abs(Yk) ** 2, axis=0)
        coh[r, :, j] = np.clip(np.divide(sxy, den, out=np.zeros_like(sxy), where=den > 0), 0.0, 1.0)
        if P >= 2:
            Hp = Yk / Uj[:, :, None]
            # np.std of a complex array is sqrt(E|dH|^2): divide by sqrt 2 for one component
            Hs[r, :, j] = np.std(Hp, axis=0, ddof=1) / np.sqrt(2.0 * P)
    mcoh = np.nanmax(coh, axis=2) if m > 1 else coh[:, :, 0].copy()
    return FRFData(f, H, coh, mcoh, Hs, fs, fs / N, P, "periodic")
