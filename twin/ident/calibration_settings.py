"""The calibration's settings: the ``calib.`` section and the top level a scenario reads.

:class:`CalibrationConfig` (``--set calib.<name>=value``) holds the thresholds of the record
checks (:mod:`twin.ident.record_checks`), the refinement's switch and the verification band
(:mod:`twin.ident.refinement`, :mod:`twin.ident.verification`) and what makes a record
quasi-static; :class:`CalibrationSection` puts it beside the FRF estimate's and the fit's
``ident.`` section (:class:`twin.ident.experiment.IdentConfig`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from twin.core.config import param
from twin.core.errors import require, require_choice, require_finite_positive
from twin.ident.experiment import IdentConfig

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
class CalibrationSection:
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

    def validate(self) -> "CalibrationSection":
        """Check both sections; returns ``self``."""
        self.ident.validate()
        self.calib.validate()
        return self
