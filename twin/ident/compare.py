"""Comparing identified models with reference models (or with FRF data).

The deviations are computed on a frequency grid that is logarithmic over the band plus a
fine linear grid (0.02 % steps) around the resonance, because a mode with ζ = 0.0045 turns
its phase by 180° within a few Hz and a log grid alone would step over the peak.

The foundation tolerances of the twin are judged in two parts, so both are
reported: outside ``±resonance_window`` (default 5 %) of the resonance, and inside it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from twin.core.errors import ConfigError, require
from twin.ident.frf import FRFData


def _siso_response(model, f_hz: np.ndarray) -> np.ndarray:
    """Complex response of a SISO python-control model or IdentifiedModel at ``f_hz``."""
    sys = getattr(model, "model", model)
    require(
        getattr(sys, "ninputs", 1) == 1 and getattr(sys, "noutputs", 1) == 1,
        f"comparison needs SISO models, got {getattr(sys, 'noutputs', '?')}x{getattr(sys, 'ninputs', '?')}",
    )
    return np.asarray(sys.frequency_response(2 * np.pi * f_hz).complex).reshape(-1)


def _poles_zeros(model):
    sys = getattr(model, "model", model)
    return np.asarray(sys.poles()), np.asarray(sys.zeros())


def modes(poles_rad_s) -> list[tuple[float, float]]:
    """``(f_n_hz, zeta)`` of every complex pole pair (upper half-plane member), sorted.

    Parameters
    ----------
    poles_rad_s : array_like
        Continuous-time poles (rad/s, complex); real poles are ignored.

    Returns
    -------
    list of (float, float)
        Natural frequency f_n (Hz) and damping ratio zeta of each pair, by increasing f_n.
    """
    p = np.asarray(poles_rad_s, dtype=complex)
    p = p[p.imag > 1e-9 * np.maximum(np.abs(p), 1.0)]
    out = [(float(abs(x) / (2 * np.pi)), float(-x.real / abs(x))) for x in p]
    return sorted(out)


def comparison_grid(band_hz, resonance_hz=None, resonance_window: float = 0.05, n_log: int = 1500) -> np.ndarray:
    """Log grid over ``band_hz`` plus a fine linear grid over ``resonance ± window``.

    Parameters
    ----------
    band_hz : (float, float)
        Band ``(f_lo, f_hi)`` (Hz), ``0 < f_lo < f_hi``.
    resonance_hz : float, optional
        Resonance frequency (Hz) around which steps of 0.02 % of it are added (none if None).
    resonance_window : float
        Relative half-width of the resonance window (0.05 = ±5 % of ``resonance_hz``).
    n_log : int
        Number of log-spaced points over the band.

    Returns
    -------
    np.ndarray
        Sorted frequencies (Hz).
    """
    lo, hi = (float(v) for v in band_hz)
    require(0 < lo < hi, f"band_hz must satisfy 0 < f_lo < f_hi (Hz), got {band_hz!r}")
    f = np.geomspace(lo, hi, n_log)
    if resonance_hz is not None:
        r = float(resonance_hz)
        a, b = max(lo, r * (1 - resonance_window)), min(hi, r * (1 + resonance_window))
        if a < b:
            f = np.union1d(f, np.linspace(a, b, int(np.ceil((b - a) / (2e-4 * r))) + 1))
    return f


@dataclass
class Deviation:
    """Magnitude and phase deviation of response A from response B over a band.

    Attributes
    ----------
    max_mag_dev_db, max_phase_dev_deg : float
        Outside the resonance window (the whole band if no resonance was given).
    max_mag_dev_res_db, max_phase_dev_res_deg : float
        Inside ``resonance ± window`` (NaN if no resonance was given).
    f_max_mag_hz, f_max_phase_hz : float
        Where the outside-window maxima occur.
    band_hz : (float, float)
        Band over which the deviations were taken (Hz).
    resonance_hz : float or None
        Centre of the resonance window (Hz).
    resonance_window : float
        Relative half-width of the resonance window.
    """

    max_mag_dev_db: float
    max_phase_dev_deg: float
    max_mag_dev_res_db: float
    max_phase_dev_res_deg: float
    f_max_mag_hz: float
    f_max_phase_hz: float
    band_hz: tuple[float, float]
    resonance_hz: float | None
    resonance_window: float

    def within(
        self, mag_db: float, phase_deg: float, mag_res_db: float | None = None, phase_res_deg: float | None = None
    ) -> bool:
        """True when every deviation is inside the given tolerances.

        Parameters
        ----------
        mag_db : float
            Largest allowed magnitude deviation outside the resonance window (dB).
        phase_deg : float
            Largest allowed phase deviation outside the resonance window (deg).
        mag_res_db : float, optional
            Largest allowed magnitude deviation inside the window (dB; default ``mag_db``); ignored
            without a resonance.
        phase_res_deg : float, optional
            Largest allowed phase deviation inside the window (deg; default ``phase_deg``); ignored
            without a resonance.
        """
        ok = self.max_mag_dev_db <= mag_db and self.max_phase_dev_deg <= phase_deg
        if self.resonance_hz is not None:
            ok &= self.max_mag_dev_res_db <= (mag_db if mag_res_db is None else mag_res_db)
            ok &= self.max_phase_dev_res_deg <= (phase_deg if phase_res_deg is None else phase_res_deg)
        return bool(ok)

    def to_dict(self) -> dict:
        """All fields as a plain dict (numpy floats as ``float``), for ``summary.json``."""
        return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in self.__dict__.items()}


def deviation(f_hz, H_a, H_b, band_hz=None, resonance_hz=None, resonance_window: float = 0.05) -> Deviation:
    """Deviation of complex responses ``H_a`` vs ``H_b`` sampled at ``f_hz``.

    Magnitude deviation ``|20 log10 |H_a / H_b||`` (dB), phase deviation
    ``|angle(H_a / H_b)|`` wrapped to [0, 180] (deg).

    Parameters
    ----------
    f_hz : array_like
        Frequencies (Hz) of the samples.
    H_a, H_b : array_like
        Complex responses at ``f_hz`` (same length and unit); samples where either is zero or
        not finite are skipped.
    band_hz : (float, float), optional
        Band (Hz) to compare over (default: the whole of ``f_hz``).
    resonance_hz : float, optional
        Resonance frequency (Hz); the window around it is reported separately (none if None).
    resonance_window : float
        Relative half-width of the resonance window (0.05 = ±5 % of ``resonance_hz``).
    """
    f = np.asarray(f_hz, dtype=float)
    Ha = np.asarray(H_a, dtype=complex).reshape(-1)
    Hb = np.asarray(H_b, dtype=complex).reshape(-1)
    require(f.shape == Ha.shape == Hb.shape, "f_hz, H_a and H_b must have the same length")
    band = (float(f.min()), float(f.max())) if band_hz is None else tuple(float(v) for v in band_hz)
    inb = (f >= band[0]) & (f <= band[1]) & np.isfinite(Ha) & np.isfinite(Hb) & (np.abs(Hb) > 0) & (np.abs(Ha) > 0)
    require(np.any(inb), f"no frequency of the data lies in band_hz {band!r}")
    ratio = Ha[inb] / Hb[inb]
    mag = np.abs(20 * np.log10(np.abs(ratio)))
    ph = np.abs(np.degrees(np.angle(ratio)))
    fb = f[inb]
    if resonance_hz is not None:
        res = np.abs(fb - resonance_hz) <= resonance_window * resonance_hz
    else:
        res = np.zeros(fb.shape, dtype=bool)
    out = ~res
    nan = float("nan")

    def mx(a, sel):
        return float(np.max(a[sel])) if np.any(sel) else nan

    return Deviation(
        max_mag_dev_db=mx(mag, out),
        max_phase_dev_deg=mx(ph, out),
        max_mag_dev_res_db=mx(mag, res) if resonance_hz is not None else nan,
        max_phase_dev_res_deg=mx(ph, res) if resonance_hz is not None else nan,
        f_max_mag_hz=float(fb[out][np.argmax(mag[out])]) if np.any(out) else nan,
        f_max_phase_hz=float(fb[out][np.argmax(ph[out])]) if np.any(out) else nan,
        band_hz=band,
        resonance_hz=None if resonance_hz is None else float(resonance_hz),
        resonance_window=float(resonance_window),
    )


@dataclass
class ModelComparison:
    """Identified vs reference model: response deviation and pole/zero locations.

    Attributes
    ----------
    deviation : Deviation
        Response deviation of the model from the reference (resonance window at ``ref_f_n_hz``).
    f_n_hz, zeta : float
        Natural frequency (Hz) and damping ratio of the model's mode closest to ``ref_f_n_hz``.
    ref_f_n_hz, ref_zeta : float
        Natural frequency (Hz) and damping ratio of the reference's lowest mode.
    poles_rad_s, ref_poles_rad_s : np.ndarray
        Poles of the model and of the reference (rad/s, complex).
    zeros_rad_s, ref_zeros_rad_s : np.ndarray
        Zeros of the model and of the reference (rad/s, complex).
    dc_gain_db, ref_dc_gain_db : float
        Low-frequency gain (|H| at 1 µHz, dB) of the model and of the reference.
    extra : dict
        Further results a caller attaches (empty by default; not in :meth:`to_dict`).
    """

    deviation: Deviation
    f_n_hz: float
    zeta: float
    ref_f_n_hz: float
    ref_zeta: float
    poles_rad_s: np.ndarray
    ref_poles_rad_s: np.ndarray
    zeros_rad_s: np.ndarray
    ref_zeros_rad_s: np.ndarray
    dc_gain_db: float
    ref_dc_gain_db: float
    extra: dict = field(default_factory=dict)

    @property
    def f_n_rel_err(self) -> float:
        """Relative error of the natural frequency, ``f_n_hz / ref_f_n_hz - 1``."""
        return self.f_n_hz / self.ref_f_n_hz - 1.0

    @property
    def zeta_rel_err(self) -> float:
        """Relative error of the damping ratio, ``zeta / ref_zeta - 1``."""
        return self.zeta / self.ref_zeta - 1.0

    def to_dict(self) -> dict:
        """The deviation's fields, the modes, their relative errors, the poles and zeros (as
        ``[real, imag]`` pairs, rad/s) and the DC gains (dB) as a plain dict; ``extra`` is left out."""

        def cplx(a):
            return [[float(v.real), float(v.imag)] for v in np.asarray(a, dtype=complex)]

        d = self.deviation.to_dict()
        d.update(
            f_n_hz=self.f_n_hz,
            zeta=self.zeta,
            ref_f_n_hz=self.ref_f_n_hz,
            ref_zeta=self.ref_zeta,
            f_n_rel_err=self.f_n_rel_err,
            zeta_rel_err=self.zeta_rel_err,
            poles_rad_s=cplx(self.poles_rad_s),
            ref_poles_rad_s=cplx(self.ref_poles_rad_s),
            zeros_rad_s=cplx(self.zeros_rad_s),
            ref_zeros_rad_s=cplx(self.ref_zeros_rad_s),
            dc_gain_db=self.dc_gain_db,
            ref_dc_gain_db=self.ref_dc_gain_db,
        )
        return d


def compare_models(
    model, reference, band_hz=(10.0, 2000.0), resonance_window: float = 0.05, n_log: int = 1500
) -> ModelComparison:
    """Compare an identified SISO model with a reference SISO model.

    Parameters
    ----------
    model : IdentifiedModel or control LTI
        The model under test.
    reference : control LTI
        E.g. :func:`twin.model.reference.reference_model`.
    band_hz : (float, float)
        Band of the response comparison (Hz).
    resonance_window : float
        Relative half-width of the resonance window (0.05 = ±5 % of the reference f_n).
    n_log : int
        Number of log-spaced points of the comparison grid (:func:`comparison_grid`).

    Returns
    -------
    ModelComparison
        Deviations of ``model`` relative to ``reference`` and both pole/zero sets.
    """
    pr, zr = _poles_zeros(reference)
    p, z = _poles_zeros(model)
    mr = modes(pr)
    mm = modes(p)
    if not mr or not mm:
        raise ConfigError("compare_models needs a lightly damped (complex) pole pair in both models")
    f_res = mr[0][0]
    f = comparison_grid(band_hz, f_res, resonance_window, n_log)
    dev = deviation(f, _siso_response(model, f), _siso_response(reference, f), band_hz, f_res, resonance_window)
    # the mode of `model` closest to the reference's first mode
    fm, zm = min(mm, key=lambda t: abs(t[0] - f_res))
    dc = float(np.abs(_siso_response(model, np.array([1e-6]))[0]))
    dcr = float(np.abs(_siso_response(reference, np.array([1e-6]))[0]))
    return ModelComparison(dev, fm, zm, mr[0][0], mr[0][1], p, pr, z, zr, 20 * np.log10(dc), 20 * np.log10(dcr))


def compare_frf(frf: FRFData, model, band_hz=None, resonance_hz=None, resonance_window: float = 0.05) -> Deviation:
    """Deviation of measured SISO data ``frf`` from ``model`` on the data's own frequencies.

    Parameters
    ----------
    frf : FRFData
        Measured 1x1 FRF (use ``frf.channel(i, j)`` for one channel of a MIMO one).
    model : IdentifiedModel or control LTI
        SISO model to compare with (``H_b`` of :func:`deviation`).
    band_hz : (float, float), optional
        Band (Hz) to compare over (default: all of ``frf.f_hz``).
    resonance_hz : float, optional
        Resonance frequency (Hz); the window around it is reported separately (none if None).
    resonance_window : float
        Relative half-width of the resonance window (0.05 = ±5 % of ``resonance_hz``).
    """
    require(frf.shape == (1, 1), f"compare_frf needs a 1x1 FRF (use frf.channel(i, j)), got {frf.shape}")
    return deviation(frf.f_hz, frf.siso(), _siso_response(model, frf.f_hz), band_hz, resonance_hz, resonance_window)


def cross_coupling_db(
    frf: FRFData, out: int, inp: int, band_hz=(10.0, 100.0), relative: bool = True, direct: int | None = None
) -> float:
    """Median cross-coupling level of output ``out`` per input ``inp`` over ``band_hz`` (dB).

    With ``relative=True`` the level is ``|H[out, inp]| / |H[direct, inp]|`` (the cross
    response relative to the direct response to the same input, e.g. y/x motion for an x
    drive; ``direct`` defaults to ``inp``); otherwise ``|H[out, inp]|`` in dB re one output
    unit per input unit.

    Parameters
    ----------
    frf : FRFData
        Measured FRF, p outputs x m inputs.
    out : int
        Index of the cross (coupled) output.
    inp : int
        Index of the driven input.
    band_hz : (float, float)
        Band (Hz) over which the median is taken.
    relative : bool
        Relative to the direct response (see above), else absolute.
    direct : int, optional
        Index of the direct output for ``relative=True`` (default ``inp``); must differ from ``out``.
    """
    p, m = frf.shape
    d = inp if direct is None else direct
    require(
        0 <= out < p and 0 <= inp < m,
        f"cross_coupling_db needs out in [0, {p - 1}] and inp in [0, {m - 1}], got ({out}, {inp})",
    )
    lo, hi = band_hz
    sel = (frf.f_hz >= lo) & (frf.f_hz <= hi) & np.isfinite(frf.H[:, out, inp])
    require(np.any(sel), f"no frequency of the data lies in band_hz {band_hz!r}")
    c = np.abs(frf.H[sel, out, inp])
    if relative:
        require(
            0 <= d < p and d != out,
            f"relative cross-coupling needs a direct output channel different from out={out}, got direct={d}",
        )
        c = c / np.abs(frf.H[sel, d, inp])
    return float(np.median(20 * np.log10(c)))
