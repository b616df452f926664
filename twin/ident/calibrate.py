"""Calibrate the twin to a user's stage from identification records.

The paper's experiment (Sec. IV) run on a lab record instead of the twin: the H1 estimate
with Welch averaging and coherence (:func:`twin.ident.frf.estimate_frf`), a second-order
subspace fit refined by nonlinear least squares (:func:`twin.ident.fit.fit_model`), and
then one more step that the paper did not need: the fit is mapped onto the twin's own
physical parameters and refined in them, by least squares of the twin's sampled axis chain
(:meth:`twin.model.lti.AxisPlant.discrete`: mode, ZOH, sensor pole, IO delay) against the
record's FRF over the coherent band.

What is identified, per excited axis (``scanner.<axis>.*``):

==================  ============================================================================
``f_n_hz``, ``zeta``  the mode's poles
``gain_um_per_v``   the static gain, median Re H over ``fit_lo_hz`` .. 2 ``fit_lo_hz``
``io_delay_us``     the delay behind the non-minimum-phase zeros (``-b1 / b0`` of the fit) less
                    the ZOH half sample and the sensor pole
``coupling_db``     the median of |H_cross| / |H_direct| over ``fit_lo_hz`` .. ``coupling_hi_hz``;
                    the twin's coupling is one symmetric ratio, so both directions (when both are
                    measured) are averaged in dB, and each is reported
``noise_nm_rms``    ``sensor.noise_nm_rms``: the sensors' spectrum that the drives do not
                    explain, ``S_yy (1 - coherence)``, read as white noise
==================  ============================================================================

``physics.fs_hz`` becomes the record's sample rate: the sampled chain (ZOH, delay) is the
record's. The sensor's bandwidth is **not** identifiable from a record sampled at 20 kHz:
below fs/4 a first-order pole of 10 kHz and a pure delay of the same 15.9 µs differ in phase
by less than 0.15° (at 2 kHz: atan(0.2) against 0.2 rad), far below the estimate's scatter.
It is kept from the base configuration, and the delay it does not explain is the IO delay.

Records are refused before any fitting (:func:`check_record`, :func:`check_frf`) when they are
too short for the resolution, saturated (flat tops at a column's extreme), have correlated
drives, a resonance above fs/4 (the twin's own rule, ``PhysicsConfig.validate``) or too
little coherence over the fitted band.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from twin.core.config import param
from twin.core.errors import ConfigError, require, require_choice, require_finite_positive
from twin.ident.compare import cross_coupling_db, deviation
from twin.ident.experiment import AXES, IdentConfig, low_frequency_gain, record_length
from twin.ident.fit import IdentifiedModel, fit_model
from twin.ident.frf import FRFData, estimate_frf, welch_segments


#: what :attr:`CalibrationConfig.quasi_static` accepts
QUASI_STATIC_MODES = ("auto", "required", "off")


@dataclass
class CalibrationConfig:
    """Settings of the calibration (``--set calib.<name>=value``); the FRF estimate and the fit
    take theirs from :class:`twin.ident.experiment.IdentConfig` (``ident.*``).

    Attributes
    ----------
    min_averages : int
        Fewest Welch segments the record must hold at ``ident.resolution_hz``.
    coherence_min : float
        Coherence a bin needs to count as coherent (the band that is fitted and checked).
    coherent_fraction_min : float
        Fraction of the fitted band's bins that must be coherent.
    excited_fraction : float
        A drive counts as excited when its rms is at least this fraction of the largest drive's.
    correlation_max : float
        Largest |correlation coefficient| of two drives excited at once (H1 needs them uncorrelated).
    saturation_fraction : float
        Largest fraction of a column's samples that may sit at its extreme in flat runs.
    saturation_run : int
        Shortest run of equal extreme samples that counts as a flat top (clipping).
    check_hi_factor : float
        Upper edge of the verification band as a multiple of the identified f_n.
    refine_physical : bool
        Refine f_n, zeta, gain and IO delay by least squares of the twin's sampled chain.
    quasi_static : {"auto", "required", "off"}
        Hysteresis and creep from quasi-static records (:mod:`twin.ident.quasi_static`).
    quasi_static_hz : float
        Upper edge of the quasi-static band (Hz).
    quasi_static_power_fraction : float
        Fraction of a drive's power below ``quasi_static_hz`` that makes its record quasi-static.
    creep_hold_min_s : float
        Shortest held step that identifies creep (s).
    """

    min_averages: int = param(
        3,
        "1",
        "fewest Welch segments for a coherence estimate worth the name (the identify scenario's --quick uses 3)",
        "choice",
    )
    coherence_min: float = param(
        0.9,
        "1",
        "coherence line of the identify scenario's Bode figure: above it the "
        "H1 estimate's random error is < 8 % at 3 averages (Bendat & Piersol, "
        "eps = sqrt(1-g2)/(|g| sqrt(2 n_d)))",
        "choice",
    )
    coherent_fraction_min: float = param(0.5, "1", "at least half the fitted band must be coherent", "choice")
    excited_fraction: float = param(0.01, "1", "a drive 40 dB below the other counts as held", "choice")
    correlation_max: float = param(0.1, "1", "H1 with two inputs needs them uncorrelated (estimate_frf)", "choice")
    saturation_fraction: float = param(
        1e-3, "1", "Gaussian noise clipped at 3.3 sigma puts 0.1 % of samples at its rails", "choice"
    )
    saturation_run: int = param(3, "1", "three equal extreme samples in a row: a flat top, not a peak", "choice")
    check_hi_factor: float = param(
        1.5,
        "1",
        "the calibrated twin's FRF is checked up to 1.5 f_n: through the "
        "resonance, where a wrong f_n or zeta shows most",
        "choice",
    )
    refine_physical: bool = param(True, "1", "refine in the twin's own parameters after the subspace fit", "choice")
    quasi_static: str = param(
        "auto",
        "-",
        "auto: hysteresis and creep are identified from the quasi-static records "
        "given and reported as not identified without one; required: refused "
        "without them; off: not identified",
        "choice",
    )
    quasi_static_hz: float = param(
        10.0,
        "Hz",
        "a drive below 10 Hz is quasi-static for a ~570 Hz tube: the mode's "
        "gain departs from its static value by (f / f_n)^2 = 0.03 %",
        "choice",
    )
    quasi_static_power_fraction: float = param(
        0.9,
        "1",
        "between the two kinds of record: below 10 Hz a 1 Hz triangle keeps 99.98 % of its power, with "
        "a 5 s hold 99.3 %, a bare step held 20 s 98.9 %; band-limited identification noise (1 Hz - "
        "2 kHz) 3.4 % (measured, tests/ident/test_quasi_static.py)",
        "choice",
    )
    creep_hold_min_s: float = param(
        1.0, "s", "creep is identified from a step held at least one decade beyond the law's t0 (0.1 s)", "choice"
    )

    def validate(self) -> "CalibrationConfig":
        """Check the ranges; returns ``self`` (raises :class:`ConfigError`)."""
        require(
            isinstance(self.min_averages, int) and self.min_averages >= 2,
            f"calib.min_averages must be an integer >= 2, got {self.min_averages!r}",
        )
        for name in (
            "coherence_min",
            "coherent_fraction_min",
            "excited_fraction",
            "correlation_max",
            "saturation_fraction",
        ):
            v = getattr(self, name)
            require(isinstance(v, (int, float)) and 0 < v < 1, f"calib.{name} must be in (0, 1), got {v!r}")
        require(
            isinstance(self.saturation_run, int) and self.saturation_run >= 2,
            f"calib.saturation_run must be an integer >= 2, got {self.saturation_run!r}",
        )
        require_finite_positive("calib.check_hi_factor", self.check_hi_factor)
        require(self.check_hi_factor > 1, f"calib.check_hi_factor must be > 1, got {self.check_hi_factor}")
        require_choice("calib.quasi_static", self.quasi_static, QUASI_STATIC_MODES)
        require_finite_positive("calib.quasi_static_hz", self.quasi_static_hz, "Hz")
        require(
            0 < self.quasi_static_power_fraction < 1,
            f"calib.quasi_static_power_fraction must be in (0, 1), got {self.quasi_static_power_fraction!r}",
        )
        require_finite_positive("calib.creep_hold_min_s", self.creep_hold_min_s, "s")
        return self


@dataclass
class CalibrationSettings:
    """Top level for :meth:`twin.app.scenario.Run.config_for`: the ``ident.`` and ``calib.`` sections.

    Attributes
    ----------
    ident : IdentConfig
        FRF estimate and fit (resolution, overlap, settle time, fitted band, order).
    calib : CalibrationConfig
        The record checks and the mapping.
    """

    ident: IdentConfig = field(default_factory=IdentConfig, metadata={"section": True})
    calib: CalibrationConfig = field(default_factory=CalibrationConfig, metadata={"section": True})

    def validate(self) -> "CalibrationSettings":
        """Check both sections; returns ``self``."""
        self.ident.validate()
        self.calib.validate()
        return self


# -- record checks (before any fitting) ----------------------------------------------------------
def excited_axes(record, cfg: CalibrationConfig) -> tuple[str, ...]:
    """The axes whose drive is excited in ``record`` (rms >= ``excited_fraction`` of the largest).

    Parameters
    ----------
    record : twin.io.records.IdentRecord
        The record.
    cfg : CalibrationConfig
        The threshold.
    """
    rms = np.sqrt(np.mean((record.drive_v - record.drive_v.mean(axis=0)) ** 2, axis=0))
    if not np.max(rms) > 0:
        raise ConfigError(f"record {record.source}: neither drive_x_v nor drive_y_v varies: nothing was excited")
    return tuple(ax for ax, r in zip(AXES, rms) if r >= cfg.excited_fraction * np.max(rms))


def flat_top_fraction(v: np.ndarray, run: int) -> float:
    """Fraction of the samples of ``v`` that sit at its maximum or minimum in runs of >= ``run``.

    Parameters
    ----------
    v : np.ndarray
        (n,) samples.
    run : int
        Shortest run of consecutive extreme samples counted.
    """
    span = float(np.max(v) - np.min(v))
    if span == 0:
        return 0.0
    total = 0
    for at in (np.max(v), np.min(v)):
        hit = np.abs(v - at) <= 1e-9 * span
        edges = np.diff(np.r_[0, hit.astype(np.int8), 0])
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        lengths = ends - starts
        total += int(np.sum(lengths[lengths >= run]))
    return total / v.size


def welch_layout(n_samples: int, fs_hz: float, ident: IdentConfig) -> tuple[int, int, int]:
    """(settle samples, samples per segment, segments) of a record at ``ident.resolution_hz``.

    Parameters
    ----------
    n_samples : int
        Length of the record.
    fs_hz : float
        Its sample rate (Hz).
    ident : IdentConfig
        ``resolution_hz``, ``overlap`` and ``settle_s``.
    """
    skip = int(round(ident.settle_s * fs_hz))
    nperseg = int(math.ceil(fs_hz / ident.resolution_hz - 1e-9))
    return skip, nperseg, welch_segments(n_samples - skip, nperseg, ident.overlap)


def check_record(record, settings: CalibrationSettings) -> tuple[str, ...]:
    """Refuse a record that cannot be calibrated from, before any estimate; return its excited axes.

    Parameters
    ----------
    record : twin.io.records.IdentRecord
        The record (already checked for finite, uniform, plausible data by
        :func:`twin.io.records.read_record`).
    settings : CalibrationSettings
        The thresholds.

    Raises
    ------
    ConfigError
        Naming the record and the problem: too short, saturated, correlated drives.
    """
    ident, cal = settings.ident, settings.calib
    src = record.source
    fs = record.fs_hz
    skip, _, segs = welch_layout(record.n_samples, fs, ident)
    if segs < cal.min_averages:
        need = record_length(dataclasses.replace(ident, excitation="noise", n_averages=cal.min_averages), fs)[0] / fs
        raise ConfigError(
            f"record {src}: too short: {record.duration_s:.3g} s holds {segs} Welch segments at "
            f"ident.resolution_hz = {ident.resolution_hz:g} Hz after ident.settle_s = {ident.settle_s:g} s; "
            f"calib.min_averages = {cal.min_averages} need {need:.3g} s (or a coarser ident.resolution_hz)"
        )
    names = ("drive_x_v", "drive_y_v", "sensor_x_um", "sensor_y_um")
    cols = np.hstack([record.drive_v, record.sensor_um])
    axes = excited_axes(record, cal)
    for k, name in enumerate(names):
        if name.startswith("drive") and AXES[k] not in axes:
            continue  # a held drive is flat by design
        frac = flat_top_fraction(cols[skip:, k], cal.saturation_run)
        if frac > cal.saturation_fraction:
            raise ConfigError(
                f"record {src}: {name} is saturated: {100 * frac:.2g} % of its samples sit flat at its extreme "
                f"values (at most calib.saturation_fraction = {100 * cal.saturation_fraction:g} %); "
                f"lower the drive amplitude or widen the sensor's range"
            )
    if len(axes) == 2:
        r = float(np.corrcoef(record.drive_v[skip:, 0], record.drive_v[skip:, 1])[0, 1])
        if abs(r) > cal.correlation_max:
            raise ConfigError(
                f"record {src}: both drives are excited but correlated (r = {r:.2f}, at most "
                f"calib.correlation_max = {cal.correlation_max:g}); H1 cannot tell their effects apart: "
                f"use independent signals or one drive at a time"
            )
    return axes


def record_frf(record, axes: tuple[str, ...], ident: IdentConfig) -> FRFData:
    """H1 / Welch FRF (nf, 2, len(axes)) of both sensors per excited drive, transient dropped.

    Parameters
    ----------
    record : twin.io.records.IdentRecord
        The record.
    axes : tuple of str
        The excited axes (inputs), in order.
    ident : IdentConfig
        ``resolution_hz``, ``overlap``, ``settle_s``.
    """
    fs = record.fs_hz
    skip, _, _ = welch_layout(record.n_samples, fs, ident)
    cols = [AXES.index(a) for a in axes]
    return estimate_frf(
        record.drive_v[skip:, cols],
        record.sensor_um[skip:],
        fs,
        resolution_hz=ident.resolution_hz,
        overlap=ident.overlap,
        band_hz=(min(ident.fit_lo_hz, 1.0), 0.5 * fs * (1 - 1e-9)),
    )


def fit_band(ident: IdentConfig, fs_hz: float) -> tuple[float, float]:
    """The fitted band (Hz): ``ident.fit_lo_hz`` .. ``ident.fit_hi_hz``, cut at 0.4 ``fs_hz``.

    Parameters
    ----------
    ident : IdentConfig
        The fitted band's edges (Hz).
    fs_hz : float
        The record's sample rate (Hz).
    """
    return ident.fit_lo_hz, min(ident.fit_hi_hz, 0.4 * fs_hz)


def coherent_mask(d: FRFData, band_hz, cfg: CalibrationConfig) -> np.ndarray:
    """Bins of the SISO FRF ``d`` inside ``band_hz`` with coherence >= ``coherence_min``.

    Parameters
    ----------
    d : FRFData
        A SISO FRF.
    band_hz : (float, float)
        The band (Hz).
    cfg : CalibrationConfig
        ``coherence_min``.
    """
    sel = (d.f_hz >= band_hz[0]) & (d.f_hz <= band_hz[1])
    return sel & (d.coherence[:, 0, 0] >= cfg.coherence_min)


def check_frf(record, axis: str, d: FRFData, settings: CalibrationSettings) -> None:
    """Refuse a direct-channel FRF that cannot be fitted: resonance above fs/4 or too little coherence.

    Parameters
    ----------
    record : twin.io.records.IdentRecord
        The record (for the messages and its sample rate).
    axis : str
        The axis of the direct channel ``d``.
    d : FRFData
        The SISO FRF of the axis' sensor per its drive.
    settings : CalibrationSettings
        The thresholds and the fitted band.
    """
    fs = record.fs_hz
    ident, cal = settings.ident, settings.calib
    # where the response is measured: runs of >= 5 coherent bins (with n averages, a bin of pure noise
    # reaches coherence c with probability (1 - c)^(n - 1): 1 % for 0.9 at 3 averages; five in a row, 1e-10)
    coh = (d.coherence[:, 0, 0] >= cal.coherence_min).astype(float)
    run5 = np.convolve(coh, np.ones(5), mode="same") >= 5
    measured = np.convolve(run5.astype(float), np.ones(5), mode="same") > 0
    above = (d.f_hz >= ident.fit_lo_hz) & measured & (coh > 0)
    if not np.any(above):
        raise ConfigError(
            f"record {record.source}: coherence too low for {axis}: no bin above "
            f"{ident.fit_lo_hz:g} Hz has coherence >= calib.coherence_min = {cal.coherence_min:g}"
        )
    f_peak = float(d.f_hz[above][np.argmax(np.abs(d.H[above, 0, 0]))])
    if f_peak > 0.25 * fs:
        raise ConfigError(
            f"record {record.source}: sample rate {fs:g} Hz is too low for the {axis} resonance: the response "
            f"peaks at {f_peak:.0f} Hz, above fs/4 = {0.25 * fs:.0f} Hz (the twin needs fs >= 4 f_n, "
            f"physics.fs_hz); record at >= {4 * f_peak:.0f} Hz"
        )
    band = fit_band(ident, fs)
    sel = (d.f_hz >= band[0]) & (d.f_hz <= band[1])
    ok = coherent_mask(d, band, cal)
    frac = float(np.sum(ok) / max(1, np.sum(sel)))
    if frac < cal.coherent_fraction_min:
        raise ConfigError(
            f"record {record.source}: coherence too low for {axis}: {100 * frac:.0f} % of the bins in "
            f"{band[0]:g}-{band[1]:g} Hz have coherence >= calib.coherence_min = {cal.coherence_min:g} "
            f"(at least calib.coherent_fraction_min = {100 * cal.coherent_fraction_min:g} % needed); "
            f"raise the drive, lengthen the record or reduce the noise"
        )


# -- the mapping onto the twin's parameters -------------------------------------------------------
@dataclass
class AxisCalibration:
    """What one axis' record gave.

    Attributes
    ----------
    axis : str
        ``"x"`` or ``"y"``.
    source : str
        The record it comes from.
    frf : FRFData
        SISO FRF of the axis' sensor per its drive (µm/V).
    fit : IdentifiedModel
        The subspace + NLS second-order fit.
    f_n_hz, zeta, gain_um_per_v, io_delay_us : float
        The twin's parameters (after the physical refinement when enabled).
    subspace : dict
        The same four values as mapped from the subspace fit, before the physical refinement.
    delay_us : float
        The delay ``-b1/b0`` of the fit (µs), ZOH and sensor pole included.
    coherent_fraction : float
        Fraction of the fitted band's bins that are coherent.
    """

    axis: str
    source: str
    frf: FRFData
    fit: IdentifiedModel
    f_n_hz: float
    zeta: float
    gain_um_per_v: float
    io_delay_us: float
    subspace: dict
    delay_us: float
    coherent_fraction: float

    def parameters(self) -> dict:
        """``{name: value}`` of the twin's ``scanner.<axis>`` parameters."""
        return {
            "f_n_hz": self.f_n_hz,
            "zeta": self.zeta,
            "gain_um_per_v": self.gain_um_per_v,
            "io_delay_us": self.io_delay_us,
        }


def plant_of(f_n_hz, zeta, gain_um_per_v, io_delay_us, base_config):
    """The twin's axis plant with these parameters and the base configuration's sensor bandwidth.

    Parameters
    ----------
    f_n_hz, zeta, gain_um_per_v, io_delay_us : float
        The mode (Hz, 1), the static gain (µm/V) and the IO delay (µs; negative is taken as 0).
    base_config : StageConfig
        Gives ``sensor.bandwidth_hz``.
    """
    from twin.model.lti import AxisPlant

    return AxisPlant(
        float(f_n_hz),
        float(zeta),
        float(gain_um_per_v),
        base_config.sensor.bandwidth_hz,
        max(0.0, float(io_delay_us)) * 1e-6,
    )


def twin_chain_frf(plant, fs_hz: float, f_hz: np.ndarray) -> np.ndarray:
    """FRF (nf,) of the twin's sampled chain of ``plant`` at ``fs_hz`` (µm/V).

    Parameters
    ----------
    plant : twin.model.lti.AxisPlant
        The axis.
    fs_hz : float
        Controller rate (Hz).
    f_hz : np.ndarray
        Frequencies (Hz).
    """
    from twin.model.lti import freqresp

    return np.asarray(freqresp(plant.discrete(fs_hz, "twin"), f_hz)).reshape(-1)


def refine_physical(
    d: FRFData, mask: np.ndarray, start: dict, fs_hz: float, base_config, fix_gain: bool = True
) -> dict:
    """Least squares of the twin's sampled chain against the record's FRF over ``mask``.

    Residuals are the complex errors relative to the data, ``(G(θ) - H) / |H|`` (dB and phase
    alike at every bin); the parameters are f_n (Hz), ln ζ, the IO delay (µs) and, unless
    ``fix_gain``, the gain (µm/V), started at the subspace mapping.

    With ``fix_gain`` (the default, ``ident.fix_dc_gain``) the static gain stays the record's
    own low-frequency estimate. Freed, it absorbs what the twin's chain does not share with the
    stage above the resonance (where most of the linearly spaced bins lie): on records made
    outside the twin (a discrete one-pole sensor filter, an integer-sample delay) it came out
    2 % high at 20 kHz and 6 % high at 10 kHz, with ζ 2-7 % high, while the check stayed within
    0.25-0.5 dB.

    Parameters
    ----------
    d : FRFData
        SISO FRF of the record.
    mask : np.ndarray
        Bins to fit (the coherent band).
    start : dict
        ``f_n_hz``, ``zeta``, ``gain_um_per_v``, ``io_delay_us`` to start from.
    fs_hz : float
        Sample rate of the record (Hz).
    base_config : StageConfig
        Gives the sensor bandwidth.
    fix_gain : bool
        Keep ``start["gain_um_per_v"]`` (the low-frequency estimate) instead of refining it.

    Returns
    -------
    dict
        The refined values (the gain as given with ``fix_gain``), with ``cost`` and ``nfev``.
    """
    from scipy.optimize import least_squares

    f, H = d.f_hz[mask], d.H[mask, 0, 0]
    gain0 = start["gain_um_per_v"]

    def full(theta):  # (f_n, ln zeta, gain, delay) from the free parameters
        return (theta[0], theta[1], gain0, theta[2]) if fix_gain else tuple(theta)

    def resid(theta):
        fn, lz, g, dl = full(theta)
        G = twin_chain_frf(plant_of(fn, math.exp(lz), g, dl, base_config), fs_hz, f)
        e = (G - H) / np.abs(H)
        return np.r_[e.real, e.imag]

    x0 = np.array([start["f_n_hz"], math.log(start["zeta"]), gain0, max(0.0, start["io_delay_us"])])
    lo = np.array([0.5 * x0[0], math.log(1e-5), -np.inf, 0.0])
    hi = np.array([2.0 * x0[0], math.log(0.99), np.inf, 10_000.0])
    scale = np.array([x0[0] * 1e-3, 0.05, abs(x0[2]) * 1e-2, 5.0])
    keep = [0, 1, 3] if fix_gain else [0, 1, 2, 3]
    x0 = np.clip(x0, lo + 1e-9, hi - 1e-9)
    sol = least_squares(resid, x0[keep], bounds=(lo[keep], hi[keep]), x_scale=scale[keep], max_nfev=400)
    fn, lz, g, dl = full(sol.x)
    return {
        "f_n_hz": float(fn),
        "zeta": float(math.exp(lz)),
        "gain_um_per_v": float(g),
        "io_delay_us": float(dl),
        "cost": float(sol.cost),
        "nfev": int(sol.nfev),
    }


def calibrate_axis(
    record, axis: str, frf: FRFData, inputs: tuple[str, ...], settings: CalibrationSettings, base_config
) -> AxisCalibration:
    """Fit and map one axis of a checked record (:func:`check_record`, :func:`record_frf`, :func:`check_frf`).

    Parameters
    ----------
    record : twin.io.records.IdentRecord
        The record.
    axis : str
        The axis to calibrate (its drive must be among ``inputs``).
    frf : FRFData
        The record's FRF, both sensors per each of ``inputs``.
    inputs : tuple of str
        The excited axes, the columns of ``frf``.
    settings : CalibrationSettings
        Estimate, fit and mapping settings.
    base_config : StageConfig
        The configuration the calibration starts from (sensor bandwidth).
    """
    fs = record.fs_hz
    ident, cal = settings.ident, settings.calib
    j, i = inputs.index(axis), AXES.index(axis)
    d = frf.channel(i, j)
    band = fit_band(ident, fs)
    dc = low_frequency_gain(d, ident.fit_lo_hz)
    fit = fit_model(
        d,
        ident.order,
        band_hz=band,
        refine=ident.refine,
        weighting=ident.weighting,
        dc_gain=dc if ident.fix_dc_gain else None,
    )
    if fit.f_n_hz.size == 0:
        raise ConfigError(f"record {record.source}: the {axis} fit found no resonance in {band[0]:g}-{band[1]:g} Hz")
    k = int(np.argmax(np.abs(fit.frequency_response(fit.f_n_hz)[:, 0, 0])))  # the dominant mode
    delay_us = fit.numerator_delay_s * 1e6
    chain_us = plant_of(fit.f_n_hz[k], fit.zeta[k], dc, 0.0, base_config).effective_delay_s(fs) * 1e6  # ZOH + sensor
    sub = {
        "f_n_hz": float(fit.f_n_hz[k]),
        "zeta": float(fit.zeta[k]),
        "gain_um_per_v": float(dc),
        "io_delay_us": float(delay_us - chain_us) if math.isfinite(delay_us) else 0.0,
    }
    mask = coherent_mask(d, band, cal)
    chosen = dict(sub)
    if cal.refine_physical:
        chosen = refine_physical(d, mask, sub, fs, base_config, fix_gain=ident.fix_dc_gain)
    sel = (d.f_hz >= band[0]) & (d.f_hz <= band[1])
    return AxisCalibration(
        axis,
        record.source,
        d,
        fit,
        chosen["f_n_hz"],
        chosen["zeta"],
        chosen["gain_um_per_v"],
        max(0.0, chosen["io_delay_us"]),
        sub,
        delay_us,
        float(np.sum(mask) / np.sum(sel)),
    )


@dataclass
class Calibration:
    """Result of :func:`calibrate`: the calibrated configuration and how each value was found.

    Attributes
    ----------
    config : StageConfig
        The base configuration with the calibrated values.
    axes : dict of str to AxisCalibration
        The calibrated axes.
    coupling_db : dict of str to float
        Measured cross-coupling per direction (``"y_from_x"``, ``"x_from_y"``), dB.
    noise_nm_rms : float or None
        The sensor noise estimate (nm rms), None when not estimated.
    provenance : dict of str to str
        ``{"scanner.x.f_n_hz": "calibrated from FILE (...)", ...}`` for every calibrated value.
    records : list
        The dynamic records used for the linear parameters.
    inputs : dict of str to tuple
        The excited axes of each record (by source).
    frfs : dict of str to FRFData
        The full FRF of each record (by source).
    settings : CalibrationSettings
        The settings used.
    quasi_static_records : list
        The quasi-static records (hysteresis and creep).
    quasi_static : dict of str to twin.ident.quasi_static.QuasiStaticAxis
        The drive chain fitted per axis of those records.
    not_identified : dict of str to str
        ``{"hysteresis" | "creep": why}`` for what the records could not identify.
    """

    config: object
    axes: dict
    coupling_db: dict
    noise_nm_rms: float | None
    provenance: dict
    records: list
    inputs: dict
    frfs: dict
    settings: CalibrationSettings
    quasi_static_records: list = field(default_factory=list)
    quasi_static: dict = field(default_factory=dict)
    not_identified: dict = field(default_factory=dict)

    @property
    def values(self) -> dict:
        """``{dotted name: value}`` of every calibrated parameter."""
        out = {}
        for name in self.provenance:
            obj = self.config
            for p in name.split("."):
                obj = getattr(obj, p)
            out[name] = obj
        return out


def sensor_noise_nm_rms(records, frfs, ident: IdentConfig) -> float:
    """White sensor noise (nm rms) that the records' sensors carry, from their coherence.

    The part of a sensor's spectrum that its drives do not explain is ``S_yy (1 - g2)``, with
    ``g2`` the multiple coherence of that sensor with the excited drives. For white noise it is
    flat: its median over the record's bins, times ``fs / 2``, is the noise variance, once
    scaled for the estimate's bias: ``n / (n - q)`` for the coherence of q drives at n averages
    (Bendat & Piersol, *Random Data*, Sec. 9.3) and the median of a chi-square of 2 n degrees of
    freedom, ``(1 - 1/(9 n))^3`` of its mean. Unlike a residual against a model, this does not count the
    model's own error as noise.

    Parameters
    ----------
    records : list of twin.io.records.IdentRecord
        The records.
    frfs : dict of str to FRFData
        Their FRFs (:func:`record_frf`), by source.
    ident : IdentConfig
        ``resolution_hz``, ``overlap`` and ``settle_s`` of the estimate.
    """
    from scipy import signal

    var = []
    for rec in records:
        fs = rec.fs_hz
        skip, nperseg, _ = welch_layout(rec.n_samples, fs, ident)
        frf = frfs[rec.source]
        f, Syy = signal.welch(
            rec.sensor_um[skip:],
            fs,
            window="hann",
            nperseg=nperseg,
            noverlap=int(math.floor(ident.overlap * nperseg)),
            axis=0,
            detrend="constant",
        )
        n, q = frf.n_averages, frf.H.shape[2]
        if n <= q:
            continue
        # E[1 - g2] = (1 - g2_true) (n - q) / n for q inputs, n averages; a chi-square median of 2 n degrees
        # of freedom lies at (1 - 1 / (9 n))^3 of its mean (Wilson-Hilferty)
        scale = n / (n - q) / (1 - 1 / (9 * n)) ** 3
        for i in range(2):
            S = np.interp(frf.f_hz, f, Syy[:, i])
            var.append(float(np.median(S * (1 - frf.multiple_coherence[:, i]))) * scale * fs / 2)
    if not var:
        return 0.0
    return 1e3 * math.sqrt(float(np.mean(var)))


def rk4_substeps(f_n_hz: float, zeta: float, fs_hz: float) -> int:
    """RK4 steps per controller tick that keep the scanner scene's mode true to ``f_n_hz`` and ``zeta``.

    One classical RK4 step of length h on a lightly damped mode multiplies its amplitude by
    ``|R(i w h)| = 1 - (w h)^6 / 144`` and its phase falls behind by ``(w h)^5 / 120``: a numerical
    damping ratio ``(w h)^5 / 144`` and a relative frequency error ``-(w h)^4 / 120``. The
    substeps are the fewest that keep the first below 1 % of ``zeta`` and the second below 1e-4.
    At the paper's 570 Hz and 20 kHz (w h = 0.18 rad) one step is enough (0.03 % of zeta);
    a 640 Hz mode recorded at 5 kHz (w h = 0.80 rad) needs 3, or the twin adds 0.0023 to zeta.

    Parameters
    ----------
    f_n_hz, zeta : float
        The mode (Hz, damping ratio).
    fs_hz : float
        The controller rate (Hz).
    """
    theta = 2 * math.pi * f_n_hz / fs_hz
    theta_max = min((120 * 1e-4) ** 0.25, (144 * 0.01 * zeta) ** 0.2)
    return max(1, int(math.ceil(theta / theta_max - 1e-9)))


def is_quasi_static_record(record, cal: CalibrationConfig) -> bool:
    """Whether every excited drive of ``record`` is quasi-static (:func:`twin.ident.quasi_static.is_quasi_static`).

    Parameters
    ----------
    record : twin.io.records.IdentRecord
        The record.
    cal : CalibrationConfig
        ``quasi_static_hz``, ``quasi_static_power_fraction`` and ``excited_fraction``.
    """
    from twin.ident.quasi_static import is_quasi_static

    return all(
        is_quasi_static(
            record.drive_v[:, AXES.index(ax)], record.fs_hz, cal.quasi_static_hz, cal.quasi_static_power_fraction
        )
        for ax in excited_axes(record, cal)
    )


def check_quasi_static(records, cal: CalibrationConfig) -> dict:
    """Refuse what cannot be identified as asked, before any fitting; return ``{quantity: reason}``
    of what will not be identified (``"hysteresis"``, ``"creep"``).

    Parameters
    ----------
    records : list of twin.io.records.IdentRecord
        The quasi-static records.
    cal : CalibrationConfig
        ``quasi_static``, ``creep_hold_min_s`` and the saturation checks.

    Raises
    ------
    ConfigError
        ``calib.quasi_static = "required"`` and a quantity cannot be identified, or a sensor of a
        quasi-static record is saturated.
    """
    from twin.ident.quasi_static import longest_hold, loop_part

    if cal.quasi_static == "off":
        return {q: "calib.quasi_static = off" for q in ("hysteresis", "creep")}
    missing = {}
    if not records:
        missing = {
            q: f"no quasi-static record (drives with >= {100 * cal.quasi_static_power_fraction:g} % of "
            f"their power below calib.quasi_static_hz = {cal.quasi_static_hz:g} Hz, e.g. a 1 Hz "
            f"triangle and a held step)"
            for q in ("hysteresis", "creep")
        }
    cycles, holds = [], []
    for rec in records:
        for k, name in enumerate(("sensor_x_um", "sensor_y_um")):
            frac = flat_top_fraction(rec.sensor_um[:, k], cal.saturation_run)
            if frac > cal.saturation_fraction:
                raise ConfigError(
                    f"record {rec.source}: {name} is saturated: {100 * frac:.2g} % of its samples "
                    f"sit flat at its extreme values (at most calib.saturation_fraction = "
                    f"{100 * cal.saturation_fraction:g} %)"
                )
        for ax in excited_axes(rec, cal):
            u = rec.drive_v[:, AXES.index(ax)]
            hold = longest_hold(u)
            cycles.append(loop_part(u, hold) is not None)
            holds.append(hold is not None and (hold.stop - hold.start) / rec.fs_hz >= cal.creep_hold_min_s)
    if records and not any(cycles):
        missing["hysteresis"] = (
            "no full drive cycle (from a reversal back to one of the same kind) in the quasi-static records"
        )
    if records and not any(holds):
        missing["creep"] = (
            f"no drive step held for calib.creep_hold_min_s = {cal.creep_hold_min_s:g} s or longer "
            f"in the quasi-static records"
        )
    if missing and cal.quasi_static == "required":
        raise ConfigError(
            "calib.quasi_static = required, but "
            + "; ".join(f"{q} cannot be identified: {why}" for q, why in missing.items())
            + " (calib.quasi_static = auto calibrates the linear parameters and reports them as not identified)"
        )
    return missing


def low_frequency_lag_s(config, axis: str) -> float:
    """The axis' lag well below its resonance (s): ZOH half sample, sensor pole and IO delay
    (:meth:`twin.model.lti.AxisPlant.effective_delay_s`) and the mode's ``2 zeta / omega_n``.

    Parameters
    ----------
    config : StageConfig
        The (calibrated) configuration.
    axis : str
        ``"x"`` or ``"y"``.
    """
    from twin.model.lti import AxisPlant

    plant = AxisPlant.from_stage_config(config, axis)
    a = getattr(config.scanner, axis)
    return plant.effective_delay_s(config.physics.fs_hz) + 2 * a.zeta / (2 * math.pi * a.f_n_hz)


def identify_quasi_static(records, config, cal: CalibrationConfig, not_identified: dict):
    """Fit the drive chain to every excited axis of the quasi-static records.

    Parameters
    ----------
    records : list of twin.io.records.IdentRecord
        The quasi-static records (checked by :func:`check_quasi_static`).
    config : StageConfig
        The configuration with the linear parameters calibrated (the full range in volts, ``t0``).
    cal : CalibrationConfig
        ``creep_hold_min_s``.
    not_identified : dict
        What :func:`check_quasi_static` found cannot be identified.

    Returns
    -------
    axes : dict of str to twin.ident.quasi_static.QuasiStaticAxis
    overrides, provenance : dict
        The ``scanner.*`` values found, and where each came from.
    """
    from twin.ident.quasi_static import identify_axis, width_to_parameters

    axes, overrides, prov = {}, {}, {}
    if cal.quasi_static == "off":
        return axes, overrides, prov
    sc = config.scanner
    full_range_v = sc.range_um / abs(sc.x.gain_um_per_v)  # the twin's operator, the same on x and y
    for rec in records:
        for ax in excited_axes(rec, cal):
            if ax in axes:
                raise ConfigError(
                    f"axis {ax} is excited in two quasi-static records ({axes[ax].source} and {rec.source}); give one"
                )
            axes[ax] = identify_axis(
                rec, ax, full_range_v, sc.creep_t0_s, cal.creep_hold_min_s, low_frequency_lag_s(config, ax)
            )
    sources = ", ".join(dict.fromkeys(a.source for a in axes.values()))
    widths = {ax: a.fit.loop_width_percent for ax, a in axes.items() if a.fit.loop_width_percent is not None}
    if widths and "hysteresis" not in not_identified:
        width = float(np.mean(list(widths.values())))
        overrides["scanner.drive"] = sc.drive
        prov["scanner.drive"] = (
            f"the drive {sources} was recorded with (the base configuration's: --set "
            f"scanner.drive=charge|voltage); the loop width below is this drive's"
        )
        how = (
            f"calibrated from {sources} (the twin's Prandtl-Ishlinskii loop matched to the record's last "
            f"full cycle, "
            + ", ".join(f"{ax} {w:.3g} %" for ax, w in widths.items())
            + " at full range; the twin has one operator for x and y: their mean)"
        )
        for name, v in width_to_parameters(width, sc).items():
            overrides[name] = v
            prov[name] = how
    gammas = {ax: a.fit.creep_gamma_per_decade for ax, a in axes.items() if a.fit.creep_gamma_per_decade is not None}
    if gammas and "creep" not in not_identified:
        overrides["scanner.creep"] = True
        overrides["scanner.creep_gamma_per_decade"] = float(np.mean(list(gammas.values())))
        how = (
            f"calibrated from {sources} (the twin's creep bank fitted to the held step, t0 = "
            f"{sc.creep_t0_s:g} s kept, "
            + ", ".join(f"{ax} {g:.4g}" for ax, g in gammas.items())
            + " per decade; one coefficient for x and y: their mean)"
        )
        prov["scanner.creep"] = prov["scanner.creep_gamma_per_decade"] = how
    return axes, overrides, prov


def calibrate(
    records, base_config=None, settings: CalibrationSettings | None = None, estimate_noise: bool = True
) -> Calibration:
    """Calibrate the twin's stage configuration from one or more identification records.

    Parameters
    ----------
    records : list of twin.io.records.IdentRecord
        The records: one drive at a time (one record per axis, or one axis only) or both drives
        excited at once with uncorrelated signals. An axis may be excited in one record only.
        Quasi-static records (:func:`is_quasi_static_record`) among them give the hysteresis and
        the creep (:mod:`twin.ident.quasi_static`), the others the linear parameters.
    base_config : StageConfig, optional
        The configuration to start from (default ``StageConfig()``); what the records do not
        identify (the other axis, the sensor bandwidth, the lever, the sample) stays as it is.
    settings : CalibrationSettings, optional
        Estimate, fit, check and mapping settings.
    estimate_noise : bool
        Also set ``sensor.noise_nm_rms`` from the coherence (:func:`sensor_noise_nm_rms`).

    Returns
    -------
    Calibration

    Raises
    ------
    ConfigError
        A record is refused (see :func:`check_record`, :func:`check_frf`,
        :func:`check_quasi_static`), the records disagree in sample rate, none is dynamic, or an
        axis is excited in two records.
    """
    from twin.core.config import apply_overrides
    from twin.core.parameters import StageConfig

    base_config = StageConfig() if base_config is None else base_config
    settings = (settings or CalibrationSettings()).validate()
    records = list(records)
    require(len(records) >= 1, "calibrate needs at least one record")
    fs_all = {round(r.fs_hz, 6) for r in records}
    if len(fs_all) > 1:
        raise ConfigError(
            "the records differ in sample rate ("
            + ", ".join(f"{r.source}: {r.fs_hz:g} Hz" for r in records)
            + "); the twin has one"
        )
    quasi = [r for r in records if is_quasi_static_record(r, settings.calib)]
    records = [r for r in records if not any(r is q for q in quasi)]
    require(
        len(records) >= 1,
        "calibrate needs a dynamic record (the identification's band-limited noise drive) "
        "for the linear parameters; the records given are all quasi-static ("
        + ", ".join(r.source for r in quasi)
        + ")",
    )
    not_identified = check_quasi_static(quasi, settings.calib)
    inputs, owner = {}, {}
    for rec in records:  # every check before any fitting
        inputs[rec.source] = check_record(rec, settings)
        for ax in inputs[rec.source]:
            if ax in owner:
                raise ConfigError(f"axis {ax} is excited in two records ({owner[ax]} and {rec.source}); give one")
            owner[ax] = rec.source
    fs = float(f"{records[0].fs_hz:.9g}")  # a CSV's printed times leave ~1e-12 of jitter in the rate
    ident = settings.ident
    frfs = {rec.source: record_frf(rec, inputs[rec.source], ident) for rec in records}
    for rec in records:
        for ax in inputs[rec.source]:
            j, i = inputs[rec.source].index(ax), AXES.index(ax)
            check_frf(rec, ax, frfs[rec.source].channel(i, j), settings)
    how = (
        f"H1 (Welch, {ident.resolution_hz:g} Hz), order-{ident.order} subspace fit"
        + (" + NLS" if ident.refine else "")
        + (" + least squares of the twin's chain" if settings.calib.refine_physical else "")
    )
    axes, overrides, prov = {}, {"physics.fs_hz": fs}, {}
    rec_of = {rec.source: rec for rec in records}
    prov["physics.fs_hz"] = f"calibrated from {records[0].source} (its sample rate)"
    for ax, src in owner.items():
        cal = calibrate_axis(rec_of[src], ax, frfs[src], inputs[src], settings, base_config)
        axes[ax] = cal
        for name, v in cal.parameters().items():
            overrides[f"scanner.{ax}.{name}"] = v
            prov[f"scanner.{ax}.{name}"] = f"calibrated from {src} ({how})"
    coupling = {}
    for rec in records:
        for ax in inputs[rec.source]:
            other = AXES[1 - AXES.index(ax)]
            j, i, o = inputs[rec.source].index(ax), AXES.index(ax), AXES.index(other)
            coupling[f"{other}_from_{ax}"] = cross_coupling_db(
                frfs[rec.source], o, j, (ident.fit_lo_hz, ident.coupling_hi_hz), direct=i
            )
    if coupling:
        overrides["scanner.coupling_db"] = float(min(0.0, np.mean(list(coupling.values()))))
        prov["scanner.coupling_db"] = (
            f"calibrated from {', '.join(dict.fromkeys(owner.values()))} (median "
            f"|cross|/|direct| over "
            f"{ident.fit_lo_hz:g}-{ident.coupling_hi_hz:g} Hz, "
            + ", ".join(f"{k} {v:.1f} dB" for k, v in coupling.items())
            + "; the twin's coupling is one symmetric ratio: their mean)"
        )
    if axes:
        overrides["physics.scanner_substeps"] = max(
            [base_config.physics.scanner_substeps] + [rk4_substeps(a.f_n_hz, a.zeta, fs) for a in axes.values()]
        )
        prov["physics.scanner_substeps"] = (
            "chosen for the calibrated modes: RK4's numerical damping "
            "(w h)^5/144 < 1 % of zeta and its frequency error (w h)^4/120 < 1e-4 "
            "(twin.ident.calibrate.rk4_substeps)"
        )
    try:
        config = apply_overrides(base_config, {**overrides, "sensor.noise_nm_rms": 0.0})
    except ConfigError as exc:
        raise ConfigError(f"the calibrated values are outside the twin's ranges: {exc}") from None
    qs_axes, qs_overrides, qs_prov = identify_quasi_static(quasi, config, settings.calib, not_identified)
    if qs_overrides:
        try:
            config = apply_overrides(config, qs_overrides)
        except ConfigError as exc:
            raise ConfigError(f"the identified hysteresis or creep is outside the twin's ranges: {exc}") from None
        prov.update(qs_prov)
    noise = None
    if estimate_noise:
        noise = sensor_noise_nm_rms(records, frfs, ident)
        config = apply_overrides(config, {"sensor.noise_nm_rms": noise})
        prov["sensor.noise_nm_rms"] = (
            f"calibrated from {', '.join(r.source for r in records)} (the sensors' "
            f"spectrum that the drives do not explain, S_yy (1 - coherence), as white noise)"
        )
    return Calibration(
        config,
        axes,
        coupling,
        noise,
        prov,
        records,
        inputs,
        frfs,
        settings,
        quasi_static_records=quasi,
        quasi_static=qs_axes,
        not_identified=not_identified,
    )


# -- verification: the same experiment on the calibrated twin -------------------------------------
@dataclass
class AxisVerification:
    """The calibrated twin's FRF against the record's, for one axis.

    Attributes
    ----------
    axis : str
        The axis.
    f_hz : np.ndarray
        Frequencies of both FRFs (Hz).
    record_H, twin_H : np.ndarray
        The record's and the twin's FRF (µm/V).
    coherent : np.ndarray
        Mask of the coherent bins of the fitted band.
    max_mag_db, max_phase_deg : float
        Largest |difference| over the coherent bins (dB, degrees).
    max_mag_db_to_check, max_phase_deg_to_check : float
        The same over the coherent bins up to ``check_hi_factor`` f_n.
    check_hi_hz : float
        That upper edge (Hz).
    low_frequency_gain_error_percent : float
        The twin's static gain against the record's, each the median Re H over ``fit_lo_hz`` ..
        2 ``fit_lo_hz`` (%): the gain on its own, which a band-wide dB bound can hide.
    """

    axis: str
    f_hz: np.ndarray
    record_H: np.ndarray
    twin_H: np.ndarray
    coherent: np.ndarray
    max_mag_db: float
    max_phase_deg: float
    max_mag_db_to_check: float
    max_phase_deg_to_check: float
    check_hi_hz: float
    low_frequency_gain_error_percent: float = float("nan")

    def to_summary(self) -> dict:
        """The summary.json block."""
        return {
            "max_mag_db": self.max_mag_db,
            "max_phase_deg": self.max_phase_deg,
            "max_mag_db_to_check": self.max_mag_db_to_check,
            "max_phase_deg_to_check": self.max_phase_deg_to_check,
            "check_hi_hz": self.check_hi_hz,
            "low_frequency_gain_error_percent": self.low_frequency_gain_error_percent,
            "coherent_bins": int(np.sum(self.coherent)),
        }


def _max_dev(f_hz, Ha, Hb, sel) -> tuple[float, float]:
    """Largest magnitude (dB) and phase (deg) deviation over the bins ``sel`` (:func:`twin.ident.compare.deviation`)."""
    if not np.any(sel):
        return float("nan"), float("nan")
    dev = deviation(f_hz[sel], Ha[sel], Hb[sel])
    return dev.max_mag_dev_db, dev.max_phase_dev_deg


def _replay(stage, rec, progress_factory, start_xy_um=None) -> np.ndarray:
    """The stage's sensor readings (n, 2) when the record's drives are played into it open loop."""
    from contextlib import nullcontext

    bar = progress_factory(rec.n_samples, f"twin replaying {rec.source}") if progress_factory else nullcontext(None)
    with bar as b:
        res = stage.simulate_open_loop(rec.drive_v, start_xy_um=start_xy_um, progress=b)
    return np.asarray(res.sensor_um)


def verify(calibration: Calibration, scene: str = "scanner", seed: int = 0, progress_factory=None) -> dict:
    """Play each record's drives into the calibrated MuJoCo twin and compare the FRFs.

    The twin (:class:`twin.model.stage.Stage` of the calibrated configuration, sensor noise
    included) runs open loop from rest with the record's own drive samples; its sensor readings
    give an FRF estimated exactly as the record's (:func:`record_frf`).

    Parameters
    ----------
    calibration : Calibration
        The calibration.
    scene : {"scanner", "lever"}
        The stage's MJCF scene (:class:`twin.model.stage.Stage`).
    seed : int
        Seed of the twin's sensor noise.
    progress_factory : callable, optional
        ``progress_factory(total_ticks, desc)`` returning a context-manager progress bar.

    Returns
    -------
    dict of str to AxisVerification
    """
    from twin.core.config import apply_overrides
    from twin.io.records import IdentRecord
    from twin.model.stage import Stage

    cfg = apply_overrides(calibration.config, {"sensor.seed": int(seed)})
    stage = Stage(cfg, scene=scene)
    ident, cal = calibration.settings.ident, calibration.settings.calib
    out = {}
    for rec in calibration.records:
        axes = calibration.inputs[rec.source]
        twin_rec = IdentRecord(
            f"twin of {rec.source}", rec.t_s, rec.drive_v, _replay(stage, rec, progress_factory, start_xy_um=(0.0, 0.0))
        )
        tf = record_frf(twin_rec, axes, ident)
        rf = calibration.frfs[rec.source]
        for ax in axes:
            j, i = axes.index(ax), AXES.index(ax)
            d, t = rf.channel(i, j), tf.channel(i, j)
            band = fit_band(ident, rec.fs_hz)
            mask = coherent_mask(d, band, cal)
            hi = cal.check_hi_factor * calibration.axes[ax].f_n_hz
            m, p = _max_dev(d.f_hz, t.H[:, 0, 0], d.H[:, 0, 0], mask)
            m2, p2 = _max_dev(d.f_hz, t.H[:, 0, 0], d.H[:, 0, 0], mask & (d.f_hz <= hi))
            g_rec, g_twin = low_frequency_gain(d, ident.fit_lo_hz), low_frequency_gain(t, ident.fit_lo_hz)
            out[ax] = AxisVerification(
                ax, d.f_hz, d.H[:, 0, 0], t.H[:, 0, 0], mask, m, p, m2, p2, hi, 100.0 * (g_twin / g_rec - 1.0)
            )
    return out


@dataclass
class LoopVerification:
    """The calibrated twin's hysteresis loop against a quasi-static record's, for one axis.

    Attributes
    ----------
    axis : str
        The axis.
    source : str
        The record.
    drive_v, record_um, twin_um : numpy.ndarray
        The drive and both positions over the part the loop is measured on (V, µm).
    record_loop_width_percent, twin_loop_width_percent : float or None
        The loop widths of the last full cycle (% of its travel; None without one).
    """

    axis: str
    source: str
    drive_v: np.ndarray
    record_um: np.ndarray
    twin_um: np.ndarray
    record_loop_width_percent: float | None
    twin_loop_width_percent: float | None

    def to_summary(self) -> dict:
        """The ``hysteresis_loop_width_percent`` entry: ``{"record": ..., "twin": ...}``."""
        return {"record": self.record_loop_width_percent, "twin": self.twin_loop_width_percent}


def verify_loops(calibration: Calibration, scene: str = "scanner", seed: int = 0, progress_factory=None) -> dict:
    """Play each quasi-static record's drives into the calibrated MuJoCo twin and compare the loops.

    The twin runs open loop from rest with the record's drive samples, through its drive chain
    (hysteresis, creep); the loop widths of the record's sensor and of the twin's sensor are
    measured the same way (:func:`twin.ident.quasi_static.record_loop_width_percent`).

    Parameters
    ----------
    calibration : Calibration
        The calibration.
    scene : {"scanner", "lever"}
        The stage's MJCF scene (:class:`twin.model.stage.Stage`).
    seed : int
        Seed of the twin's sensor noise.
    progress_factory : callable, optional
        ``progress_factory(total_ticks, desc)`` returning a context-manager progress bar.

    Returns
    -------
    dict of str to LoopVerification
        By axis, for the axes with a loop.
    """
    from twin.core.config import apply_overrides
    from twin.ident.quasi_static import record_loop_width_percent
    from twin.model.stage import Stage

    if not calibration.quasi_static:
        return {}
    stage = Stage(apply_overrides(calibration.config, {"sensor.seed": int(seed)}), scene=scene)
    out = {}
    for rec in calibration.quasi_static_records:
        axes = [a for a in calibration.quasi_static.values() if a.source == rec.source and a.loops_in is not None]
        if not axes:
            continue
        sensor = _replay(stage, rec, progress_factory)  # from rest where the record's first drive holds it
        for a in axes:
            j, part = AXES.index(a.axis), a.loops_in
            u, y_rec, y_twin = rec.drive_v[part, j], rec.sensor_um[part, j], sensor[part, j]
            out[a.axis] = LoopVerification(
                a.axis, rec.source, u, y_rec, y_twin, a.record_loop_width_percent, record_loop_width_percent(u, y_twin)
            )
    return out


# -- output: a TOML file that --config accepts ------------------------------------------------------
def calibration_toml(calibration: Calibration) -> str:
    """The calibrated values as TOML for ``--config``, each with its unit and provenance as a comment.

    Parameters
    ----------
    calibration : Calibration
        The calibration.
    """
    import json

    from twin.core.config import describe

    units = {r["name"]: r["unit"] for r in describe(calibration.config)}
    values = calibration.values
    sections: dict[str, list[str]] = {}
    for name, v in values.items():
        sec, _, leaf = name.rpartition(".")
        val = (
            ("true" if v else "false")
            if isinstance(v, bool)
            else repr(float(v))
            if isinstance(v, float)
            else str(v)
            if isinstance(v, int)
            else json.dumps(str(v))
        )
        sections.setdefault(sec, []).append(f"{leaf} = {val}  # {units.get(name, '')}; {calibration.provenance[name]}")
    lines = [
        "# afm-twin stage calibrated from " + ", ".join(r.source for r in calibration.records),
        "# use with: python scenarios/<scenario>.py --config THIS_FILE",
        "",
    ]
    for sec in sorted(sections):
        lines.append(f"[{sec}]")
        lines.extend(sections[sec])
        lines.append("")
    return "\n".join(lines)


# -- records made by the twin (examples, tests) ------------------------------------------------------
def twin_record(
    stage,
    axes=("x", "y"),
    duration_s: float = 5.0,
    ident: IdentConfig | None = None,
    seed: int = 0,
    source: str = "twin",
):
    """An identification record made by the twin: the paper's band-limited noise on ``axes``.

    Each excited drive gets its own noise (seed ``seed + 101 j`` for axis j, so two drives are
    uncorrelated); the other is held at 0 V. The stage starts at rest at the centre.

    Parameters
    ----------
    stage : twin.model.stage.Stage
        The stage (its configuration, sensor noise included, is the "lab stage").
    axes : tuple of str
        The excited axes.
    duration_s : float
        Length of the record (s).
    ident : IdentConfig, optional
        Band and amplitude of the noise (``band_lo_hz``, ``band_hi_hz``, ``amplitude_vpk``).
    seed : int
        Seed of the excitation.
    source : str
        The name the record carries.

    Returns
    -------
    twin.io.records.IdentRecord
    """
    from twin.ident.excitation import random_noise
    from twin.io.records import IdentRecord

    ident = ident or IdentConfig()
    fs = stage.fs_hz
    require(len(axes) >= 1 and all(a in AXES for a in axes), f"axes must be a subset of {AXES}, got {axes!r}")
    band = (ident.band_lo_hz, min(ident.band_hi_hz, 0.5 * fs))
    n = int(round(require_finite_positive("duration_s", duration_s, "s") * fs))
    u = np.zeros((n, 2))
    for ax in axes:
        j = AXES.index(ax)
        u[:, j] = random_noise(fs, n / fs, band, ident.amplitude_vpk, seed=seed + 101 * j).u_v
    res = stage.simulate_open_loop(u, start_xy_um=(0.0, 0.0))
    return IdentRecord(source, np.arange(n) / fs, u, np.asarray(res.sensor_um))
