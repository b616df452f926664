"""Excitation signals for system identification: band-limited random noise and multisines.

Both generators are seeded and return an :class:`Excitation` whose ``u_v`` is one column of
input voltage per controller tick (``fs_hz``). Amplitudes are *peak* volts (the paper drove
each axis with band-limited random noise of about 0.5 Vpk, Sec. IV).

* :func:`random_noise` — Gaussian white noise whose spectrum is cut to ``band_hz`` with an
  ideal (FFT brick-wall) filter, then scaled so ``max |u| = amplitude_vpk``. Use it with the
  Welch H1 estimator (:func:`twin.ident.frf.estimate_frf`).
* :func:`multisine` — a periodic sum of sines with every line on an FFT bin of the period
  (``f_k = k fs / N``) and Schroeder phases (low crest factor). Repeated over whole periods
  it is leakage-free: use :func:`twin.ident.frf.estimate_frf_periodic` after dropping the
  transient periods. This is the way to get an unbiased damping ratio of a lightly damped
  mode (half-power bandwidth 2 ζ f_n of only ~5 Hz at 570 Hz, ζ = 0.0045).

>>> ex = multisine(20_000.0, period_s=0.1, band_hz=(10.0, 1000.0), amplitude_vpk=0.5, n_periods=2)
>>> ex.u_v.shape, ex.period_samples, round(float(abs(ex.u_v).max()), 6)
((4000,), 2000, 0.5)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.core.errors import ConfigError, require, require_choice, require_finite_positive


@dataclass(frozen=True)
class Excitation:
    """An excitation record.

    Attributes
    ----------
    u_v : ndarray, shape (n,)
        Input voltage per sample (V).
    fs_hz : float
        Sample rate (Hz).
    band_hz : tuple of float
        Excited band (Hz).
    kind : str
        ``"noise"`` or ``"multisine"``.
    period_samples : int or None
        Samples per period for a periodic signal (multisine), else None.
    lines : ndarray of int or None
        FFT bin indices (of one period) that carry power (multisine), else None.
    seed : int
        Seed of the generator.
    """

    u_v: np.ndarray
    fs_hz: float
    band_hz: tuple[float, float]
    kind: str
    period_samples: int | None = None
    lines: np.ndarray | None = None
    seed: int = 0

    @property
    def t_s(self) -> np.ndarray:
        """Sample times (s)."""
        return np.arange(self.u_v.shape[0]) / self.fs_hz

    @property
    def line_freqs_hz(self) -> np.ndarray | None:
        """Frequencies of the excited lines (Hz), multisine only."""
        if self.lines is None or self.period_samples is None:
            return None
        return self.lines * self.fs_hz / self.period_samples


def check_band(band_hz, fs_hz: float, name: str = "band_hz") -> tuple[float, float]:
    """Validate a frequency band ``(f_lo, f_hi)`` with ``0 <= f_lo < f_hi <= fs/2``.

    Parameters
    ----------
    band_hz : (float, float)
        The band ``(f_lo, f_hi)`` (Hz).
    fs_hz : float
        Sample rate (Hz); the band must end at or below its Nyquist frequency ``fs_hz / 2``.
    name : str
        How error messages name the band (e.g. the configuration key).

    Returns
    -------
    (float, float)
        ``(f_lo, f_hi)`` as floats (Hz).

    Raises
    ------
    ConfigError
        Naming ``name`` and the allowed range.
    """
    nyq = fs_hz / 2.0
    try:
        lo, hi = (float(v) for v in band_hz)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a pair (f_lo, f_hi) in Hz, got {band_hz!r}") from None
    require(
        math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi,
        f"{name} must satisfy 0 <= f_lo < f_hi (Hz), got {band_hz!r}",
    )
    require(
        hi <= nyq,
        f"{name} upper edge {hi:g} Hz is above the Nyquist frequency fs/2 = {nyq:g} Hz; "
        f"allowed 0 <= f_lo < f_hi <= {nyq:g} Hz",
    )
    return lo, hi


def _check_common(fs_hz, amplitude_vpk, n_samples: int | None = None):
    fs = require_finite_positive("fs_hz", fs_hz, "Hz")
    amp = require_finite_positive("amplitude_vpk", amplitude_vpk, "V")
    if n_samples is not None:
        require(
            isinstance(n_samples, (int, np.integer)) and n_samples >= 2,
            f"n_samples must be an integer >= 2, got {n_samples!r}",
        )
    return fs, amp


def random_noise(
    fs_hz: float,
    duration_s: float,
    band_hz: tuple[float, float] = (1.0, 5000.0),
    amplitude_vpk: float = 0.5,
    seed: int = 0,
) -> Excitation:
    """Band-limited Gaussian random noise, scaled to a peak amplitude.

    Parameters
    ----------
    fs_hz : float
        Sample rate (Hz), > 0.
    duration_s : float
        Record length (s); ``n = round(duration_s * fs_hz)`` samples, at least 2.
    band_hz : (float, float)
        Pass band (Hz), ``0 <= f_lo < f_hi <= fs/2``. The filter is an ideal brick wall
        applied to the FFT of the whole record, so the spectrum is flat inside the band.
    amplitude_vpk : float
        Peak amplitude ``max |u|`` (V), > 0. The paper used ~0.5 Vpk.
    seed : int
        Seed of :func:`numpy.random.default_rng`.

    Returns
    -------
    Excitation
        ``kind = "noise"``.
    """
    fs, amp = _check_common(fs_hz, amplitude_vpk)
    dur = require_finite_positive("duration_s", duration_s, "s")
    n = int(round(dur * fs))
    require(n >= 2, f"duration_s * fs_hz must give at least 2 samples, got {n}")
    lo, hi = check_band(band_hz, fs)
    rng = np.random.default_rng(seed)
    w = rng.standard_normal(n)
    W = np.fft.rfft(w)
    f = np.fft.rfftfreq(n, 1.0 / fs)
    W[(f < lo) | (f > hi)] = 0.0
    require(
        np.any(W != 0),
        f"band_hz {band_hz!r} contains no FFT bin of a {n}-sample record "
        f"(bin spacing {fs / n:g} Hz); widen the band or lengthen duration_s",
    )
    u = np.fft.irfft(W, n)
    u *= amp / np.max(np.abs(u))
    return Excitation(u, fs, (lo, hi), "noise", seed=seed)


def schroeder_phases(n_lines: int) -> np.ndarray:
    """Schroeder phases ``phi_k = -pi k (k - 1) / K`` (k = 1..K) for a flat-spectrum multisine.

    M. R. Schroeder, "Synthesis of low-peak-factor signals and binary sequences with low
    autocorrelation", IEEE Trans. Inf. Theory 16(1):85-89, 1970.

    Parameters
    ----------
    n_lines : int
        Number K of lines (of equal amplitude).

    Returns
    -------
    np.ndarray
        (K,) phases (rad).
    """
    k = np.arange(1, n_lines + 1)
    return -np.pi * k * (k - 1) / n_lines


def multisine(
    fs_hz: float,
    period_s: float,
    band_hz: tuple[float, float] = (1.0, 5000.0),
    amplitude_vpk: float = 0.5,
    n_periods: int = 2,
    line_step: int = 1,
    phases: str = "schroeder",
    seed: int = 0,
) -> Excitation:
    """Periodic multisine with lines on FFT bins of one period.

    Parameters
    ----------
    fs_hz : float
        Sample rate (Hz), > 0.
    period_s : float
        Period (s); ``N = round(period_s * fs_hz)`` samples, the frequency resolution is
        ``fs / N`` (Hz).
    band_hz : (float, float)
        Excited band (Hz); every ``line_step``-th bin ``k`` with ``f_lo <= k fs/N <= f_hi``
        (``k >= 1``, below Nyquist) carries a line of equal amplitude.
    amplitude_vpk : float
        Peak amplitude of the whole signal (V), > 0.
    n_periods : int
        Number of periods in the record (>= 1). Drop the first one(s) as transient.
    line_step : int
        Excite every ``line_step``-th bin (>= 1); the others stay empty (they show the noise
        and nonlinear distortion level).
    phases : {"schroeder", "random"}
        Schroeder phases (deterministic, low crest factor) or uniform random phases (seeded).
    seed : int
        Seed for ``phases="random"``.

    Returns
    -------
    Excitation
        ``kind = "multisine"``, with ``period_samples`` and ``lines``.
    """
    fs, amp = _check_common(fs_hz, amplitude_vpk)
    per = require_finite_positive("period_s", period_s, "s")
    N = int(round(per * fs))
    require(N >= 4, f"period_s * fs_hz must give at least 4 samples per period, got {N}")
    require(
        isinstance(n_periods, (int, np.integer)) and n_periods >= 1,
        f"n_periods must be an integer >= 1, got {n_periods!r}",
    )
    require(
        isinstance(line_step, (int, np.integer)) and line_step >= 1,
        f"line_step must be an integer >= 1, got {line_step!r}",
    )
    lo, hi = check_band(band_hz, fs)
    df = fs / N
    k_lo = max(1, int(math.ceil(lo / df - 1e-9)))
    k_hi = min(int(math.floor(hi / df + 1e-9)), (N - 1) // 2)
    lines = np.arange(k_lo, k_hi + 1, line_step)
    require(
        lines.size >= 1,
        f"band_hz {band_hz!r} contains no line of a period of {N} samples "
        f"(resolution {df:g} Hz); widen the band or lengthen period_s",
    )
    require_choice("phases", phases, ("schroeder", "random"))
    if phases == "schroeder":
        phi = schroeder_phases(lines.size)
    else:  # "random"
        phi = np.random.default_rng(seed).uniform(0.0, 2 * np.pi, lines.size)
    U = np.zeros(N // 2 + 1, dtype=complex)
    U[lines] = np.exp(1j * phi)
    one = np.fft.irfft(U, N)
    one *= amp / np.max(np.abs(one))
    u = np.tile(one, int(n_periods))
    return Excitation(u, fs, (lo, hi), "multisine", period_samples=N, lines=lines, seed=seed)
