"""The record checks: what a lab record must be before anything is fitted to it.

Records are refused before any fitting when they are too short for the resolution
(:func:`check_record`), saturated (flat tops at a column's extreme), have correlated drives,
a resonance above fs/4 (the twin's own rule, ``PhysicsConfig.validate``) or too little
coherence over the fitted band (:func:`check_frf`). The records are sorted first into
dynamic and quasi-static ones (:func:`split_quasi_static`), and what the quasi-static ones
cannot identify is found before any fitting too (:func:`check_quasi_static`).

The record's FRF (:func:`record_frf`: H1 / Welch, the transient dropped), the fitted band
(:func:`fit_band`) and its coherent bins (:func:`coherent_mask`) are defined here, once, for
the checks, the refinement (:mod:`twin.ident.refinement`) and the verification
(:mod:`twin.ident.verification`) alike.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from twin.core.errors import ConfigError, require
from twin.ident.calibration_settings import CalibrationConfig, CalibrationSection
from twin.ident.experiment import AXES, IdentConfig, record_length
from twin.ident.frf import FRFData, estimate_frf, welch_segments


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


def check_record(record, settings: CalibrationSection) -> tuple[str, ...]:
    """Refuse a record that cannot be calibrated from, before any estimate; return its excited axes.

    Parameters
    ----------
    record : twin.io.records.IdentRecord
        The record (already checked for finite, uniform, plausible data by
        :func:`twin.io.records.read_record`).
    settings : CalibrationSection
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


def coherent_mask(frf: FRFData, band_hz, cfg: CalibrationConfig) -> np.ndarray:
    """Bins of the SISO FRF ``frf`` inside ``band_hz`` with coherence >= ``coherence_min``.

    Parameters
    ----------
    frf : FRFData
        A SISO FRF.
    band_hz : (float, float)
        The band (Hz).
    cfg : CalibrationConfig
        ``coherence_min``.
    """
    sel = (frf.f_hz >= band_hz[0]) & (frf.f_hz <= band_hz[1])
    return sel & (frf.coherence[:, 0, 0] >= cfg.coherence_min)


def check_frf(record, axis: str, frf: FRFData, settings: CalibrationSection) -> None:
    """Refuse a direct-channel FRF that cannot be fitted: resonance above fs/4 or too little coherence.

    Parameters
    ----------
    record : twin.io.records.IdentRecord
        The record (for the messages and its sample rate).
    axis : str
        The axis of the direct channel ``frf``.
    frf : FRFData
        The SISO FRF of the axis' sensor per its drive.
    settings : CalibrationSection
        The thresholds and the fitted band.
    """
    fs = record.fs_hz
    ident, cal = settings.ident, settings.calib
    # where the response is measured: runs of >= 5 coherent bins (with n averages, a bin of pure noise
    # reaches coherence c with probability (1 - c)^(n - 1): 1 % for 0.9 at 3 averages; five in a row, 1e-10)
    coh = (frf.coherence[:, 0, 0] >= cal.coherence_min).astype(float)
    run5 = np.convolve(coh, np.ones(5), mode="same") >= 5
    measured = np.convolve(run5.astype(float), np.ones(5), mode="same") > 0
    above = (frf.f_hz >= ident.fit_lo_hz) & measured & (coh > 0)
    if not np.any(above):
        raise ConfigError(
            f"record {record.source}: coherence too low for {axis}: no bin above "
            f"{ident.fit_lo_hz:g} Hz has coherence >= calib.coherence_min = {cal.coherence_min:g}"
        )
    f_peak = float(frf.f_hz[above][np.argmax(np.abs(frf.H[above, 0, 0]))])
    if f_peak > 0.25 * fs:
        raise ConfigError(
            f"record {record.source}: sample rate {fs:g} Hz is too low for the {axis} resonance: the response "
            f"peaks at {f_peak:.0f} Hz, above fs/4 = {0.25 * fs:.0f} Hz (the twin needs fs >= 4 f_n, "
            f"physics.fs_hz); record at >= {4 * f_peak:.0f} Hz"
        )
    band = fit_band(ident, fs)
    sel = (frf.f_hz >= band[0]) & (frf.f_hz <= band[1])
    ok = coherent_mask(frf, band, cal)
    frac = float(np.sum(ok) / max(1, np.sum(sel)))
    if frac < cal.coherent_fraction_min:
        raise ConfigError(
            f"record {record.source}: coherence too low for {axis}: {100 * frac:.0f} % of the bins in "
            f"{band[0]:g}-{band[1]:g} Hz have coherence >= calib.coherence_min = {cal.coherence_min:g} "
            f"(at least calib.coherent_fraction_min = {100 * cal.coherent_fraction_min:g} % needed); "
            f"raise the drive, lengthen the record or reduce the noise"
        )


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


def split_quasi_static(records, cal: CalibrationConfig) -> tuple[list, list]:
    """The dynamic and the quasi-static records (:func:`is_quasi_static_record`), of one sample rate.

    Parameters
    ----------
    records : list of twin.io.records.IdentRecord
        The records, as given.
    cal : CalibrationConfig
        What makes a record quasi-static.

    Returns
    -------
    dynamic, quasi_static : list of twin.io.records.IdentRecord
        Each in the order given.

    Raises
    ------
    ConfigError
        No record, records of different sample rates, or no dynamic record.
    """
    records = list(records)
    require(len(records) >= 1, "calibrate needs at least one record")
    fs_all = {round(r.fs_hz, 6) for r in records}
    if len(fs_all) > 1:
        raise ConfigError(
            "the records differ in sample rate ("
            + ", ".join(f"{r.source}: {r.fs_hz:g} Hz" for r in records)
            + "); the twin has one"
        )
    quasi = [r for r in records if is_quasi_static_record(r, cal)]
    dynamic = [r for r in records if not any(r is q for q in quasi)]
    require(
        len(dynamic) >= 1,
        "calibrate needs a dynamic record (the identification's band-limited noise drive) "
        "for the linear parameters; the records given are all quasi-static ("
        + ", ".join(r.source for r in quasi)
        + ")",
    )
    return dynamic, quasi


def check_records(records, settings: CalibrationSection) -> tuple[dict, dict]:
    """Check every dynamic record (:func:`check_record`) and that each axis is excited in one only.

    Parameters
    ----------
    records : list of twin.io.records.IdentRecord
        The dynamic records.
    settings : CalibrationSection
        The thresholds.

    Returns
    -------
    inputs : dict of str to tuple of str
        The excited axes of each record, by source.
    owner : dict of str to str
        The record (source) each excited axis is calibrated from, by axis.

    Raises
    ------
    ConfigError
        A record is refused, or an axis is excited in two records.
    """
    inputs, owner = {}, {}
    for rec in records:
        inputs[rec.source] = check_record(rec, settings)
        for ax in inputs[rec.source]:
            if ax in owner:
                raise ConfigError(f"axis {ax} is excited in two records ({owner[ax]} and {rec.source}); give one")
            owner[ax] = rec.source
    return inputs, owner


def checked_frfs(records, inputs: dict, settings: CalibrationSection) -> dict:
    """The FRF of each record (:func:`record_frf`), with each excited axis' direct channel checked
    (:func:`check_frf`).

    Parameters
    ----------
    records : list of twin.io.records.IdentRecord
        The checked dynamic records (:func:`check_records`).
    inputs : dict of str to tuple of str
        The excited axes of each record, by source.
    settings : CalibrationSection
        The estimate's settings and the thresholds.

    Returns
    -------
    dict of str to FRFData
        By source.

    Raises
    ------
    ConfigError
        A direct channel cannot be fitted (:func:`check_frf`).
    """
    ident = settings.ident
    frfs = {rec.source: record_frf(rec, inputs[rec.source], ident) for rec in records}
    for rec in records:
        for ax in inputs[rec.source]:
            j, i = inputs[rec.source].index(ax), AXES.index(ax)
            check_frf(rec, ax, frfs[rec.source].channel(i, j), settings)
    return frfs
