"""Frequency responses of the twin measured by simulation (periodic multisine).

This is the measurement behind the twin-vs-identified-model tests and ``scenarios/frf.py``:
a periodic multisine with lines on exact FFT bins drives one axis in open loop; after the
lightly damped modes have settled, one whole period of input and sensor output gives the
FRF at the excited lines without leakage. The signal and the estimator are those of
:mod:`twin.ident` (which also has noise-based H1 estimation and model fitting); this module
adds the stage experiment, the modal fit and the integrator gain margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from twin.core.lazy import lazy_import
from twin.core.errors import ConfigError

optimize = lazy_import("scipy.optimize")  # imported at first use (twin.core.lazy)


@dataclass
class StageFRF:
    """Measured 2x2 FRF of a stage: ``H[:, i, j]`` = sensor i per volt on input j.

    Attributes
    ----------
    f_hz : np.ndarray
        (nf,) frequencies of the excited lines (Hz).
    H : np.ndarray
        (nf, 2, 2) complex response (µm/V); axes in the order x, y.
    fs_hz : float
        Sample rate of the measurement (the stage's controller rate, Hz).
    meta : dict
        How it was measured: ``period_s`` (multisine period, s) and ``settle_s`` (s).
    """

    f_hz: np.ndarray
    H: np.ndarray
    fs_hz: float
    meta: dict = field(default_factory=dict)

    def direct(self, axis: str) -> np.ndarray:
        """Direct response (nf,) of ``axis`` to its own input (µm/V).

        Parameters
        ----------
        axis : str
            ``"x"`` or ``"y"``.
        """
        i = "xy".index(axis)
        return self.H[:, i, i]

    def cross(self, to_axis: str) -> np.ndarray:
        """Response of ``to_axis`` to the *other* axis' input.

        Parameters
        ----------
        to_axis : str
            The responding (sensor) axis, ``"x"`` or ``"y"``.

        Returns
        -------
        np.ndarray
            (nf,) complex cross response (µm/V).
        """
        i = "xy".index(to_axis)
        return self.H[:, i, 1 - i]


def measure_stage_frf(
    stage,
    f_lo_hz: float = 10.0,
    f_hi_hz: float = 2000.0,
    period_s: float = 1.0,
    settle_s: float = 1.0,
    amplitude_vpk: float = 0.2,
    progress=None,
) -> StageFRF:
    """Measure the open-loop 2x2 FRF of a :class:`~twin.model.stage.Stage` with multisines.

    Each axis is excited in turn (the other held at 0 V) by the Schroeder multisine of
    :func:`twin.ident.excitation.multisine`; the periods within ``settle_s`` are dropped
    (the lightly damped modes need ~10 / (zeta wn) ~ 0.6 s to reach steady state) and the
    last period gives the FRF on its lines (:func:`twin.ident.frf.estimate_frf_periodic`).

    Parameters
    ----------
    stage : twin.model.stage.Stage
        The stage to measure (run open loop at its ``fs_hz``, from rest at the centre).
    f_lo_hz, f_hi_hz : float
        Excited band (Hz), below Nyquist.
    period_s : float
        Multisine period (s); the line spacing is 1 / ``period_s`` (Hz).
    settle_s : float
        Transient dropped before the measured period (s), rounded up to whole periods.
    amplitude_vpk : float
        Peak amplitude of the excitation (V).
    progress : optional
        Progress bar with ``update(n_ticks)`` (e.g. tqdm), passed to
        :meth:`~twin.model.stage.Stage.simulate_open_loop` for both axes; None for none.
    """
    from twin.ident.excitation import multisine
    from twin.ident.frf import estimate_frf_periodic

    fs = stage.fs_hz
    settle_periods = int(math.ceil(settle_s / period_s))
    ex = multisine(fs, period_s, (f_lo_hz, f_hi_hz), amplitude_vpk=amplitude_vpk, n_periods=settle_periods + 1)
    H = None
    for j in range(2):
        u = np.zeros((len(ex.u_v), 2))
        u[:, j] = ex.u_v
        res = stage.simulate_open_loop(u, start_xy_um=(0.0, 0.0), progress=progress)
        d = estimate_frf_periodic(
            ex.u_v, res.sensor_um, fs, ex.period_samples, skip_periods=settle_periods, lines=ex.lines
        )
        if H is None:
            f_hz = d.f_hz
            H = np.empty((len(f_hz), 2, 2), dtype=complex)
        H[:, :, j] = d.H[:, :, 0]
    return StageFRF(f_hz=f_hz, H=H, fs_hz=fs, meta={"period_s": ex.period_samples / fs, "settle_s": settle_s})


@dataclass
class ModalFit:
    """Second-order mode with a pure delay fitted to an FRF near its resonance.

    Attributes
    ----------
    f_n_hz : float
        Natural frequency f_n (Hz).
    zeta : float
        Damping ratio (dimensionless, >= 0).
    gain : float
        Static gain g of the mode (unit of the FRF, e.g. µm/V).
    delay_s : float
        Pure delay tau (s).
    rms_error : float
        Rms of the relative complex residuals (real and imaginary parts; dimensionless).
    """

    f_n_hz: float
    zeta: float
    gain: float
    delay_s: float
    rms_error: float


def fit_mode(f_hz: np.ndarray, H: np.ndarray, f_guess_hz: float, band: float = 0.05) -> ModalFit:
    """Fit ``g wn^2/(s^2 + 2 zeta wn s + wn^2) exp(-s tau)`` to ``H`` within ±band of ``f_guess_hz``.

    A least-squares fit of the complex FRF (relative error), started from the peak inside that band.

    Parameters
    ----------
    f_hz : np.ndarray
        (nf,) frequencies (Hz).
    H : np.ndarray
        (nf,) complex response at ``f_hz`` (e.g. µm/V).
    f_guess_hz : float
        Approximate resonance frequency (Hz); the fit band is centred on it.
    band : float
        Relative half-width of the fit band (0.05 = ±5 % of ``f_guess_hz``); it needs at least
        5 lines.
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

    Parameters
    ----------
    f_hz : np.ndarray
        (nf,) frequencies (Hz), increasing, > 0.
    H : np.ndarray
        (nf,) complex plant response at ``f_hz`` (µm/V); the integrator gain is 1 V/(µm·s).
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
