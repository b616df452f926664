"""The refinement: the twin's parameters fitted to the checked records.

The paper's experiment (Sec. IV) run on a lab record instead of the twin: the H1 estimate
with Welch averaging and coherence (:func:`twin.ident.record_checks.record_frf`), a
second-order subspace fit refined by nonlinear least squares (:func:`twin.ident.fit.fit_model`),
and then one more step that the paper did not need: the fit is mapped onto the twin's own
physical parameters and refined in them, by least squares of the twin's sampled axis chain
(:meth:`twin.model.lti.AxisPlant.discrete`: mode, ZOH, sensor pole, IO delay) against the
record's FRF over the coherent band (:func:`refine_physical`).

What is identified, per excited axis (``scanner.<axis>.*``, :func:`calibrate_axes`):

==================  ============================================================================
``f_n_hz``, ``zeta``  the mode's poles
``gain_um_per_v``   the static gain, median Re H over ``fit_lo_hz`` .. 2 ``fit_lo_hz``
``io_delay_us``     the delay behind the non-minimum-phase zeros (``-b1 / b0`` of the fit) less
                    the ZOH half sample and the sensor pole
``coupling_db``     the median of |H_cross| / |H_direct| over ``fit_lo_hz`` .. ``coupling_hi_hz``;
                    the twin's coupling is one symmetric ratio, so both directions (when both are
                    measured) are averaged in dB, and each is reported (:func:`calibrate_coupling`)
``noise_nm_rms``    ``sensor.noise_nm_rms``: the sensors' spectrum that the drives do not
                    explain, ``S_yy (1 - coherence)``, read as white noise (:func:`calibrate_noise`)
==================  ============================================================================

``physics.fs_hz`` becomes the record's sample rate: the sampled chain (ZOH, delay) is the
record's. The sensor's bandwidth is **not** identifiable from a record sampled at 20 kHz:
below fs/4 a first-order pole of 10 kHz and a pure delay of the same 15.9 µs differ in phase
by less than 0.15° (at 2 kHz: atan(0.2) against 0.2 rad), far below the estimate's scatter.
It is kept from the base configuration, and the delay it does not explain is the IO delay.

The quasi-static records give the drive chain's hysteresis and creep instead
(:func:`identify_quasi_static`, :mod:`twin.ident.quasi_static`). Each step returns what it
found, the ``scanner.*`` / ``sensor.*`` values and their provenance; :class:`Calibration`
holds them all (:func:`twin.ident.calibrate.calibrate` puts them together).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from twin.core.errors import ConfigError
from twin.ident.calibration_settings import CalibrationConfig, CalibrationSection
from twin.ident.compare import cross_coupling_db
from twin.ident.experiment import AXES, IdentConfig, low_frequency_gain
from twin.ident.fit import IdentifiedModel, fit_model
from twin.ident.frf import FRFData
from twin.ident.record_checks import coherent_mask, excited_axes, fit_band, welch_layout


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
    frf: FRFData, mask: np.ndarray, start: dict, fs_hz: float, base_config, fix_gain: bool = True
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
    frf : FRFData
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

    f, H = frf.f_hz[mask], frf.H[mask, 0, 0]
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
    record, axis: str, frf: FRFData, inputs: tuple[str, ...], settings: CalibrationSection, base_config
) -> AxisCalibration:
    """Fit and map one axis of a checked record (:func:`twin.ident.record_checks.check_record`,
    :func:`twin.ident.record_checks.record_frf`, :func:`twin.ident.record_checks.check_frf`).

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
    settings : CalibrationSection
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


def fit_description(settings: CalibrationSection) -> str:
    """How the axes are calibrated, in words: the estimate, the fit and the refinement (for the provenance).

    Parameters
    ----------
    settings : CalibrationSection
        The estimate's resolution, the fit's order, the refinements enabled.
    """
    ident = settings.ident
    return (
        f"H1 (Welch, {ident.resolution_hz:g} Hz), order-{ident.order} subspace fit"
        + (" + NLS" if ident.refine else "")
        + (" + least squares of the twin's chain" if settings.calib.refine_physical else "")
    )


def calibrate_axes(records, owner: dict, inputs: dict, frfs: dict, settings: CalibrationSection, base_config):
    """Calibrate every excited axis from its record (:func:`calibrate_axis`).

    Parameters
    ----------
    records : list of twin.io.records.IdentRecord
        The checked dynamic records.
    owner : dict of str to str
        The record (source) of each axis (:func:`twin.ident.record_checks.check_records`).
    inputs : dict of str to tuple of str
        The excited axes of each record, by source.
    frfs : dict of str to FRFData
        The FRF of each record, by source (:func:`twin.ident.record_checks.checked_frfs`).
    settings : CalibrationSection
        Estimate, fit and mapping settings.
    base_config : StageConfig
        The configuration the calibration starts from (sensor bandwidth).

    Returns
    -------
    axes : dict of str to AxisCalibration
    overrides, provenance : dict
        The ``scanner.<axis>.*`` values found, and where each came from.
    """
    how = fit_description(settings)
    rec_of = {rec.source: rec for rec in records}
    axes, overrides, prov = {}, {}, {}
    for ax, src in owner.items():
        cal = calibrate_axis(rec_of[src], ax, frfs[src], inputs[src], settings, base_config)
        axes[ax] = cal
        for name, v in cal.parameters().items():
            overrides[f"scanner.{ax}.{name}"] = v
            prov[f"scanner.{ax}.{name}"] = f"calibrated from {src} ({how})"
    return axes, overrides, prov


def calibrate_coupling(records, owner: dict, inputs: dict, frfs: dict, ident: IdentConfig):
    """The x<->y coupling of each measured direction, and the twin's one symmetric ratio: their mean.

    Parameters
    ----------
    records : list of twin.io.records.IdentRecord
        The checked dynamic records.
    owner : dict of str to str
        The record (source) of each axis.
    inputs : dict of str to tuple of str
        The excited axes of each record, by source.
    frfs : dict of str to FRFData
        The FRF of each record, by source.
    ident : IdentConfig
        ``fit_lo_hz`` and ``coupling_hi_hz``: the band of the median.

    Returns
    -------
    coupling : dict of str to float
        By direction (``"y_from_x"``, ``"x_from_y"``), dB.
    overrides, provenance : dict
        ``scanner.coupling_db`` (the mean in dB, at most 0), and where it came from.
    """
    coupling = {}
    for rec in records:
        for ax in inputs[rec.source]:
            other = AXES[1 - AXES.index(ax)]
            j, i, o = inputs[rec.source].index(ax), AXES.index(ax), AXES.index(other)
            coupling[f"{other}_from_{ax}"] = cross_coupling_db(
                frfs[rec.source], o, j, (ident.fit_lo_hz, ident.coupling_hi_hz), direct=i
            )
    overrides, prov = {}, {}
    if coupling:
        overrides["scanner.coupling_db"] = float(min(0.0, np.mean(list(coupling.values()))))
        prov["scanner.coupling_db"] = (
            f"calibrated from {', '.join(dict.fromkeys(owner.values()))} (median "
            f"|cross|/|direct| over "
            f"{ident.fit_lo_hz:g}-{ident.coupling_hi_hz:g} Hz, "
            + ", ".join(f"{k} {v:.1f} dB" for k, v in coupling.items())
            + "; the twin's coupling is one symmetric ratio: their mean)"
        )
    return coupling, overrides, prov


@dataclass
class Calibration:
    """Result of :func:`twin.ident.calibrate.calibrate`: the calibrated configuration and how each
    value was found.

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
    settings : CalibrationSection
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
    settings: CalibrationSection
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
        Their FRFs (:func:`twin.ident.record_checks.record_frf`), by source.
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


def calibrate_noise(records, frfs: dict, ident: IdentConfig):
    """The sensors' white noise (:func:`sensor_noise_nm_rms`) as the twin's ``sensor.noise_nm_rms``.

    Parameters
    ----------
    records : list of twin.io.records.IdentRecord
        The dynamic records.
    frfs : dict of str to FRFData
        Their FRFs, by source.
    ident : IdentConfig
        ``resolution_hz``, ``overlap`` and ``settle_s`` of the estimate.

    Returns
    -------
    noise_nm_rms : float
    overrides, provenance : dict
        ``sensor.noise_nm_rms``, and where it came from.
    """
    noise = sensor_noise_nm_rms(records, frfs, ident)
    prov = (
        f"calibrated from {', '.join(r.source for r in records)} (the sensors' "
        f"spectrum that the drives do not explain, S_yy (1 - coherence), as white noise)"
    )
    return noise, {"sensor.noise_nm_rms": noise}, {"sensor.noise_nm_rms": prov}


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
        The quasi-static records (checked by :func:`twin.ident.record_checks.check_quasi_static`).
    config : StageConfig
        The configuration with the linear parameters calibrated (the full range in volts, ``t0``).
    cal : CalibrationConfig
        ``creep_hold_min_s``.
    not_identified : dict
        What :func:`twin.ident.record_checks.check_quasi_static` found cannot be identified.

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
