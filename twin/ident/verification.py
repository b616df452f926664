"""The verification: the calibrated twin replayed against the records.

The same experiment on the calibrated twin: each record's own drive samples are played into
the calibrated MuJoCo stage, open loop from rest, and its sensor readings are compared with
the record's: the FRF estimated exactly as the record's over the coherent band
(:func:`verify`), and the hysteresis loops of the quasi-static records (:func:`verify_loops`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.ident.compare import deviation
from twin.ident.experiment import AXES, low_frequency_gain
from twin.ident.record_checks import coherent_mask, fit_band, record_frf
from twin.ident.refinement import Calibration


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


def _calibrated_stage(calibration: Calibration, scene: str, seed: int):
    """The MuJoCo stage of the calibrated configuration, its sensor noise seeded with ``seed``."""
    from twin.core.config import apply_overrides
    from twin.model.stage import Stage

    return Stage(apply_overrides(calibration.config, {"sensor.seed": int(seed)}), scene=scene)


def verify(calibration: Calibration, scene: str = "scanner", seed: int = 0, progress_factory=None) -> dict:
    """Play each record's drives into the calibrated MuJoCo twin and compare the FRFs.

    The twin (:class:`twin.model.stage.Stage` of the calibrated configuration, sensor noise
    included) runs open loop from rest with the record's own drive samples; its sensor readings
    give an FRF estimated exactly as the record's (:func:`twin.ident.record_checks.record_frf`).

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
    from twin.io.records import IdentRecord

    stage = _calibrated_stage(calibration, scene, seed)
    ident, cal = calibration.settings.ident, calibration.settings.calib
    out = {}
    for rec in calibration.records:
        axes = calibration.inputs[rec.source]
        twin_rec = IdentRecord(
            f"twin of {rec.source}", rec.t_s, rec.drive_v, _replay(stage, rec, progress_factory, start_xy_um=(0.0, 0.0))
        )
        tf = record_frf(twin_rec, axes, ident)
        rf = calibration.frfs[rec.source]
        band = fit_band(ident, rec.fs_hz)
        for ax in axes:
            j, i = axes.index(ax), AXES.index(ax)
            d, t = rf.channel(i, j), tf.channel(i, j)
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
    from twin.ident.quasi_static import record_loop_width_percent

    if not calibration.quasi_static:
        return {}
    stage = _calibrated_stage(calibration, scene, seed)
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
