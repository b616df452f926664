"""Frequency responses of the twin measured by simulation (periodic multisine).

This is the measurement behind the twin-vs-identified-model tests and ``scenarios/frf.py``:
a periodic multisine with lines on exact FFT bins drives one axis in open loop; after the
lightly damped modes have settled, the FFT of one whole period of input and sensor output
gives the FRF at the excited lines without leakage. (Noise-based H1 estimation and model
fitting for lab-style identification live in :mod:`twin.ident`.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from .errors import ConfigError


@dataclass
class Multisine:
    """One period of a Schroeder-phased multisine on exact FFT bins.

    Attributes
    ----------
    u : (m,) one period of the signal (V)
    f_hz : (k,) excited line frequencies (Hz)
    bins : (k,) FFT bin indices of the lines
    fs_hz, period_s : sampling rate and period
    """

    u: np.ndarray
    f_hz: np.ndarray
    bins: np.ndarray
    fs_hz: float
    period_s: float


def multisine(fs_hz: float, period_s: float, f_lo_hz: float, f_hi_hz: float, rms_v: float = 0.1) -> Multisine:
    """Schroeder-phased multisine exciting every bin in [f_lo_hz, f_hi_hz].

    The frequency resolution is 1 / period_s (Hz); ``rms_v`` is the rms of the signal.
    """
    m = int(round(fs_hz * period_s))
    if m < 8:
        raise ConfigError(f"period_s * fs_hz must give >= 8 samples, got {m}")
    df = fs_hz / m
    if not (0 < f_lo_hz < f_hi_hz < fs_hz / 2):
        raise ConfigError(f"need 0 < f_lo_hz < f_hi_hz < fs/2 = {fs_hz / 2:g} Hz, got {f_lo_hz}, {f_hi_hz}")
    bins = np.arange(int(math.ceil(f_lo_hz / df)), int(math.floor(f_hi_hz / df)) + 1)
    k = len(bins)
    if k < 1:
        raise ConfigError("no FFT bin inside the requested band; increase period_s")
    phases = -np.pi * np.arange(k) * (np.arange(k) + 1) / k  # Schroeder
    spec = np.zeros(m // 2 + 1, dtype=complex)
    spec[bins] = np.exp(1j * phases)
    u = np.fft.irfft(spec, n=m)
    u *= rms_v / np.sqrt(np.mean(u**2))
    return Multisine(u=u, f_hz=bins * df, bins=bins, fs_hz=fs_hz, period_s=m / fs_hz)


def periodic_frf(u: np.ndarray, y: np.ndarray, ms: Multisine) -> np.ndarray:
    """FRF Y/U at the multisine lines from the last whole period of ``u`` and ``y``.

    ``u`` (n,), ``y`` (n,) or (n, p) in steady state at the end. Returns (k,) or (k, p).
    """
    m = len(ms.u)
    U = np.fft.rfft(np.asarray(u)[-m:])[ms.bins]
    Y = np.fft.rfft(np.asarray(y)[-m:], axis=0)[ms.bins]
    return Y / (U if Y.ndim == 1 else U[:, None])


@dataclass
class StageFRF:
    """Measured 2x2 FRF of a stage: ``H[:, i, j]`` = sensor i per volt on input j."""

    f_hz: np.ndarray
    H: np.ndarray
    fs_hz: float
    meta: dict = field(default_factory=dict)

    def direct(self, axis: str) -> np.ndarray:
        i = "xy".index(axis)
        return self.H[:, i, i]

    def cross(self, to_axis: str) -> np.ndarray:
        """Response of ``to_axis`` to the *other* axis' input."""
        i = "xy".index(to_axis)
        return self.H[:, i, 1 - i]


def measure_stage_frf(stage, f_lo_hz: float = 10.0, f_hi_hz: float = 2000.0, period_s: float = 1.0,
                      settle_s: float = 1.0, rms_v: float = 0.1, progress=None) -> StageFRF:
    """Measure the open-loop 2x2 FRF of a :class:`~twin.stage.Stage` with multisines.

    Each axis is excited in turn (the other held at 0 V); ``settle_s`` must be long enough
    for the lightly damped modes to reach steady state (time constant 1/(zeta wn) ~ 60 ms).
    """
    fs = stage.fs_hz
    ms = multisine(fs, period_s, f_lo_hz, f_hi_hz, rms_v)
    reps = int(math.ceil(settle_s / ms.period_s)) + 1
    u1 = np.tile(ms.u, reps)
    H = np.empty((len(ms.f_hz), 2, 2), dtype=complex)
    for j in range(2):
        u = np.zeros((len(u1), 2))
        u[:, j] = u1
        res = stage.simulate_open_loop(u, start_xy_um=(0.0, 0.0), progress=progress)
        H[:, :, j] = periodic_frf(u[:, j], res.sensor_um, ms)
    return StageFRF(f_hz=ms.f_hz, H=H, fs_hz=fs, meta={"period_s": ms.period_s, "settle_s": settle_s})


@dataclass
class ModalFit:
    """Second-order mode with a pure delay fitted to an FRF near its resonance."""

    f_n_hz: float
    zeta: float
    gain: float
    delay_s: float
    rms_error: float


def fit_mode(f_hz: np.ndarray, H: np.ndarray, f_guess_hz: float, band: float = 0.05) -> ModalFit:
    """Fit ``g wn^2/(s^2 + 2 zeta wn s + wn^2) exp(-s tau)`` to ``H`` within ±band of the peak.

    A least-squares fit of the complex FRF (relative error), started from the peak.
    """
    sel = np.abs(f_hz - f_guess_hz) <= band * f_guess_hz
    if sel.sum() < 5:
        raise ConfigError("fewer than 5 FRF lines inside the fit band; use a longer period")
    f = f_hz[sel]
    h = H[sel]
    f0 = float(f[np.argmax(np.abs(h))])
    s = 2j * np.pi * f

    def model(p):
        fn, zeta, g, tau = p
        wn = 2 * np.pi * fn
        return g * wn**2 / (s**2 + 2 * zeta * wn * s + wn**2) * np.exp(-s * tau)

    def resid(p):
        r = (model(p) - h) / np.abs(h)
        return np.concatenate([r.real, r.imag])

    peak = float(np.max(np.abs(h)))
    p0 = [f0, 1 / (2 * peak), 1.0, 1e-4]
    sol = optimize.least_squares(resid, p0, x_scale=[f0 * 1e-3, 1e-3, 0.1, 1e-5], method="lm")
    fn, zeta, g, tau = sol.x
    return ModalFit(float(fn), float(abs(zeta)), float(g), float(tau), float(np.sqrt(np.mean(sol.fun**2))))


def integrator_gain_margin_db(f_hz: np.ndarray, H: np.ndarray) -> tuple[float, float]:
    """Gain margin (dB) and phase-crossover frequency (Hz) of ``H(jw)/(jw)`` from data.

    The loop of a unity-gain integrator around the plant; the crossover is where the
    unwrapped loop phase first falls through -180°, located by linear interpolation.
    """
    L = H / (2j * np.pi * f_hz)
    ph = np.unwrap(np.angle(L))
    idx = np.nonzero((ph[:-1] > -np.pi) & (ph[1:] <= -np.pi))[0]
    if len(idx) == 0:
        raise ConfigError("the loop phase never reaches -180 degrees in the measured band")
    i = int(idx[0])
    w = (-np.pi - ph[i]) / (ph[i + 1] - ph[i])
    logmag = (1 - w) * np.log(np.abs(L[i])) + w * np.log(np.abs(L[i + 1]))
    fc = (1 - w) * f_hz[i] + w * f_hz[i + 1]
    return float(-20 * logmag / np.log(10)), float(fc)
