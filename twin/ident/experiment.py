"""The identification experiment on the twin: excite each axis open loop, estimate, fit.

What the paper did (Sec. IV), on the simulated stage: each axis in turn is driven with
band-limited random noise (~0.5 Vpk) while the other input is held at 0 V, the sensor
outputs (what the controller reads: sensor bandwidth, noise, io delay) are recorded, the
2x2 FRF is estimated (H1 / Welch, or exactly from a multisine), and a second-order model
is fitted per axis by frequency-domain subspace identification (:mod:`twin.ident.fit`).

Record length. The modes are lightly damped (x 570 Hz ζ 0.0045: half-power bandwidth
2 ζ f_n = 5.1 Hz, decay time 1/(ζ ω_n) = 62 ms). The default resolution 0.25 Hz is a
twentieth of that bandwidth (Hann leakage adds < 1 % damping, measured), with 8 averages
at 50 % overlap: 18 s of data per axis after a 0.5 s settle (8 decay times).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from twin.core.config import param
from twin.core.errors import require, require_finite_positive
from twin.ident.compare import ModelComparison, compare_models, cross_coupling_db
from twin.ident.excitation import Excitation, check_band, multisine, random_noise
from twin.ident.fit import IdentifiedModel, fit_model
from twin.ident.frf import FRFData, estimate_frf, estimate_frf_periodic

AXES = ("x", "y")


@dataclass
class IdentConfig:
    """Settings of the identification experiment (``--set ident.<name>=value``).

    Attributes
    ----------
    excitation : {"noise", "multisine"}
        Band-limited random noise (H1 / Welch estimate) or a multisine (exact periodic estimate).
    amplitude_vpk : float
        Peak amplitude of the excitation (V).
    band_lo_hz, band_hi_hz : float
        Edges of the excitation band (Hz); it must contain the fitted band and end below Nyquist.
    resolution_hz : float
        Frequency resolution of the FRF (Hz): the Welch segment length (noise) or the multisine
        line spacing, 1 / period.
    n_averages : int
        Welch segments (noise, >= 2) or steady-state periods (multisine, >= 1).
    overlap : float
        Fractional overlap of the Welch segments, in [0, 1) (noise only).
    settle_s : float
        Start of the record dropped as transient (s; a multisine rounds it up to whole periods).
    fit_lo_hz, fit_hi_hz : float
        Band (Hz) over which the model is fitted and compared with the reference.
    order : int
        Number of states of the fitted model per axis (>= 1).
    refine : bool
        Refine the subspace fit by nonlinear least squares (:func:`twin.ident.fit.fit_model`).
    weighting : {"none", "relative", "std"}
        Residual weights of the fit (:func:`twin.ident.fit.fit_model`).
    fix_dc_gain : bool
        Fix the model's G(0) to the gain measured over ``fit_lo_hz`` .. 2 ``fit_lo_hz``
        (:func:`low_frequency_gain`).
    resonance_window : float
        Relative half-width of the resonance window of the comparison (0.05 = ±5 % of f_n).
    coupling_hi_hz : float
        Upper edge (Hz) of the band ``fit_lo_hz`` .. ``coupling_hi_hz`` over which the cross-coupling
        is judged.
    """

    excitation: str = param(
        "noise", "1", "paper Sec. IV: band-limited random noise; 'multisine' is leakage-free", "choice"
    )
    amplitude_vpk: float = param(0.5, "V", "paper Sec. IV: ~0.5 Vpk band-limited noise into each axis", "sure")
    band_lo_hz: float = param(1.0, "Hz", "lower edge of the excitation band (below the fitted band)", "choice")
    band_hi_hz: float = param(
        5000.0,
        "Hz",
        "upper edge of the excitation band (covers the 2 kHz fit band, towards the 10 kHz sensor pole)",
        "choice",
    )
    resolution_hz: float = param(
        0.25, "Hz", "<= 2 zeta f_n / 20 for x (5.1 Hz half-power bandwidth): Hann leakage adds < 1 % damping", "choice"
    )
    n_averages: int = param(8, "1", "Welch segments (noise) or steady-state periods (multisine)", "choice")
    overlap: float = param(0.5, "1", "Welch segment overlap (Hann)", "choice")
    settle_s: float = param(0.5, "s", "dropped start of the record: 8 decay times 1/(zeta wn) of x", "choice")
    fit_lo_hz: float = param(
        10.0,
        "Hz",
        "lower edge of the fitted/compared band: 1.7 decades below the 570 Hz "
        "mode, where its response is flat (the DC gain)",
        "choice",
    )
    fit_hi_hz: float = param(
        2000.0,
        "Hz",
        "upper edge of the fitted/compared band: 3.5x the 578 Hz mode, below the 20 kHz controller's Nyquist band",
        "choice",
    )
    order: int = param(2, "1", "paper Sec. IV: second-order model per axis", "sure")
    refine: bool = param(True, "1", "refine the subspace fit by nonlinear least squares", "choice")
    weighting: str = param("none", "1", "NLS residual weights: none | relative | std (see twin.ident.fit)", "choice")
    fix_dc_gain: bool = param(
        True,
        "1",
        "paper Sec. IV: models normalised to DC gain 0 dB (b0 = a0); here G(0) is "
        "fixed to the gain measured over fit_lo_hz..2 fit_lo_hz (unconstrained, "
        "the x fit's DC gain wandered by ~0.1 dB)",
        "choice",
    )
    resonance_window: float = param(0.05, "1", "±5 % of f_n: the foundation's looser resonance tolerances", "choice")
    coupling_hi_hz: float = param(100.0, "Hz", "cross-coupling judged 10 Hz..this (foundation: below 100 Hz)", "choice")

    def validate(self, fs_hz: float | None = None) -> "IdentConfig":
        """Check the settings and their consistency (the fitted band inside the excitation band, …);
        returns ``self`` (raises :class:`ConfigError`).

        Parameters
        ----------
        fs_hz : float, optional
            Sample rate of the experiment (Hz); when given, the excitation band must also end at or
            below its Nyquist frequency ``fs_hz / 2``.
        """
        require(
            self.excitation in ("noise", "multisine"),
            f"ident.excitation must be 'noise' or 'multisine', got {self.excitation!r}",
        )
        for name in (
            "amplitude_vpk",
            "resolution_hz",
            "band_hi_hz",
            "fit_hi_hz",
            "fit_lo_hz",
            "coupling_hi_hz",
            "resonance_window",
        ):
            require_finite_positive(f"ident.{name}", getattr(self, name))
        require(
            math.isfinite(self.settle_s) and self.settle_s >= 0, f"ident.settle_s must be >= 0 s, got {self.settle_s}"
        )
        require(0 <= self.overlap < 1, f"ident.overlap must be in [0, 1), got {self.overlap}")
        lo_avg = 2 if self.excitation == "noise" else 1
        require(
            isinstance(self.n_averages, int) and self.n_averages >= lo_avg,
            f"ident.n_averages must be an integer >= {lo_avg} for {self.excitation} excitation, got {self.n_averages!r}",
        )
        require(
            not isinstance(self.order, bool) and isinstance(self.order, int) and self.order >= 1,
            f"ident.order must be an integer >= 1 (number of states), got {self.order!r}",
        )
        require(
            self.weighting in ("none", "relative", "std"),
            f"ident.weighting must be 'none', 'relative' or 'std', got {self.weighting!r}",
        )
        require(
            self.band_lo_hz >= 0 and self.band_lo_hz < self.band_hi_hz,
            f"ident.band_lo_hz must be in [0, band_hi_hz), got {self.band_lo_hz}",
        )
        require(
            self.band_lo_hz <= self.fit_lo_hz < self.fit_hi_hz <= self.band_hi_hz,
            f"the fitted band ident.fit_lo_hz..fit_hi_hz ({self.fit_lo_hz:g}..{self.fit_hi_hz:g} Hz) must lie "
            f"inside the excitation band ident.band_lo_hz..band_hi_hz ({self.band_lo_hz:g}..{self.band_hi_hz:g} Hz)",
        )
        require(
            self.resolution_hz < self.fit_hi_hz - self.fit_lo_hz,
            f"ident.resolution_hz must be well below the fitted band width, got {self.resolution_hz}",
        )
        if fs_hz is not None:
            check_band((self.band_lo_hz, self.band_hi_hz), fs_hz, "ident.band_lo_hz..band_hi_hz")
        return self

    def quick(self) -> "IdentConfig":
        """A version for ``--quick`` (4.4 s of simulated data per axis): 0.5 Hz resolution,
        3 averages. (1 Hz with 4 averages is as long but scatters more: the unweighted fit
        leans on the few, leakage-smeared bins at the resonance; x's DC gain then wandered by
        0.2 dB and ζ by up to 8 % over seeds.)"""
        import dataclasses

        return dataclasses.replace(
            self,
            resolution_hz=max(self.resolution_hz, 0.5),
            n_averages=min(self.n_averages, 3),
            settle_s=min(self.settle_s, 0.4),
        )


@dataclass
class IdentScenarioConfig:
    """Top level for :meth:`twin.app.scenario.Run.config_for` (the ``ident.`` section).

    Attributes
    ----------
    ident : IdentConfig
        The experiment's settings.
    """

    ident: IdentConfig = field(default_factory=IdentConfig, metadata={"section": True})

    def validate(self):
        """Check the ``ident`` settings (without a sample rate); returns ``self``."""
        self.ident.validate()
        return self


def expected_delay_us(stage_config, axis: str) -> float:
    """Delay the twin's sampled chain adds to an axis (µs): ZOH ``T/2`` + sensor pole
    ``1 / (2π f_sensor)`` + ``io_delay_us``. A second-order fit encodes it as
    ``-b1 / b0`` of its non-minimum-phase numerator.

    Parameters
    ----------
    stage_config : twin.core.parameters.StageConfig
        The stage (its ``physics.fs_hz``, ``sensor.bandwidth_hz`` and ``scanner.<axis>.io_delay_us``).
    axis : str
        ``"x"`` or ``"y"``.
    """
    fs = stage_config.physics.fs_hz
    return (
        0.5e6 / fs
        + 1e6 / (2 * math.pi * stage_config.sensor.bandwidth_hz)
        + getattr(stage_config.scanner, axis).io_delay_us
    )


@dataclass
class AxisRecord:
    """One open-loop experiment: input on one axis, both sensors recorded.

    Attributes
    ----------
    axis : str
        The excited axis, ``"x"`` or ``"y"``.
    excitation : Excitation
        The signal applied to it.
    u_v : np.ndarray
        (n, 2) voltages applied (V); the other axis' column is 0.
    sensor_um : np.ndarray
        (n, 2) sensor readings (µm), what the controller would read.
    true_um : np.ndarray
        (n, 2) true positions (µm).
    t_s : np.ndarray
        (n,) sample times (s).
    skip : int
        Samples at the start dropped as transient.
    sim_wall_s : float
        Wall-clock time the simulation took (s).
    """

    axis: str
    excitation: Excitation
    u_v: np.ndarray  # (n, 2)
    sensor_um: np.ndarray  # (n, 2)
    true_um: np.ndarray  # (n, 2)
    t_s: np.ndarray
    skip: int  # samples dropped as transient
    sim_wall_s: float = 0.0


def record_length(cfg: IdentConfig, fs_hz: float) -> tuple[int, int]:
    """(total samples, settle samples) of one axis experiment.

    Parameters
    ----------
    cfg : IdentConfig
        The experiment's settings (excitation, resolution, averages, overlap, settle time).
    fs_hz : float
        Sample rate (Hz).
    """
    if cfg.excitation == "noise":
        nperseg = int(math.ceil(fs_hz / cfg.resolution_hz - 1e-9))
        step = nperseg - int(math.floor(cfg.overlap * nperseg))
        need = nperseg + (cfg.n_averages - 1) * step
        skip = int(round(cfg.settle_s * fs_hz))
        return skip + need, skip
    N = int(round(fs_hz / cfg.resolution_hz))
    k = int(math.ceil(cfg.settle_s * fs_hz / N - 1e-9))
    return (k + cfg.n_averages) * N, k * N


def excite_axis(stage, axis: str, cfg: IdentConfig, seed: int = 0, progress=None) -> AxisRecord:
    """Drive ``axis`` of ``stage`` open loop with the configured excitation, the other at 0 V.

    Parameters
    ----------
    stage : twin.model.stage.Stage
        The stage, run open loop at its ``fs_hz`` from rest at the centre.
    axis : str
        ``"x"`` or ``"y"``.
    cfg : IdentConfig
        The experiment's settings (validated here against ``stage.fs_hz``).
    seed : int
        Seed of the excitation (axis y uses ``seed + 101``).
    progress : optional
        Progress bar with ``update(n_ticks)``, passed to
        :meth:`~twin.model.stage.Stage.simulate_open_loop`; None for none.
    """
    import time

    require(axis in AXES, f"axis must be 'x' or 'y', got {axis!r}")
    fs = stage.fs_hz
    cfg.validate(fs)
    n, skip = record_length(cfg, fs)
    j = AXES.index(axis)
    band = (cfg.band_lo_hz, cfg.band_hi_hz)
    if cfg.excitation == "noise":
        ex = random_noise(fs, n / fs, band, cfg.amplitude_vpk, seed=seed + 101 * j)
    else:
        N = int(round(fs / cfg.resolution_hz))
        ex = multisine(fs, N / fs, band, cfg.amplitude_vpk, n_periods=n // N, seed=seed + 101 * j)
    u = np.zeros((ex.u_v.size, 2))
    u[:, j] = ex.u_v
    t0 = time.perf_counter()
    res = stage.simulate_open_loop(u, start_xy_um=(0.0, 0.0), progress=progress)
    return AxisRecord(axis, ex, u, res.sensor_um, res.true_um, res.t_s, skip, time.perf_counter() - t0)


def estimate_axis_frf(rec: AxisRecord, cfg: IdentConfig) -> FRFData:
    """FRF (nf, 2, 1): both sensors per volt on the excited input, transient dropped.

    Parameters
    ----------
    rec : AxisRecord
        The experiment (:func:`excite_axis`).
    cfg : IdentConfig
        The settings it was run with (estimator, resolution, overlap, excitation band).
    """
    j = AXES.index(rec.axis)
    u = rec.u_v[rec.skip :, j]
    y = rec.sensor_um[rec.skip :]
    fs = rec.excitation.fs_hz
    band = (cfg.band_lo_hz, cfg.band_hi_hz)
    if cfg.excitation == "noise":
        return estimate_frf(u, y, fs, resolution_hz=cfg.resolution_hz, overlap=cfg.overlap, band_hz=band)
    return estimate_frf_periodic(u, y, fs, rec.excitation.period_samples, skip_periods=0, band_hz=band)


def low_frequency_gain(frf: FRFData, f_lo_hz: float) -> float:
    """Static gain estimate: median of Re H over ``f_lo_hz .. 2 f_lo_hz`` (SISO FRF).

    Below a 570 Hz mode the response at 20 Hz exceeds the static gain by (20/570)^2 =
    0.12 % (0.01 dB), which is the bias of this estimate.

    Parameters
    ----------
    frf : FRFData
        A 1x1 (SISO) FRF; only ``H[:, 0, 0]`` is used.
    f_lo_hz : float
        Lower edge (Hz) of the band ``f_lo_hz`` .. 2 ``f_lo_hz``.

    Returns
    -------
    float
        The static gain (unit of the FRF, e.g. µm/V).
    """
    sel = (frf.f_hz >= f_lo_hz) & (frf.f_hz <= 2 * f_lo_hz)
    require(np.any(sel), f"no data between {f_lo_hz:g} and {2 * f_lo_hz:g} Hz to estimate the DC gain")
    return float(np.median(frf.H[sel, 0, 0].real))


@dataclass
class StageIdentification:
    """Result of :func:`identify_stage`.

    Attributes
    ----------
    frf : FRFData
        (nf, 2, 2) FRF: ``H[:, i, j]`` = sensor i (µm) per volt on input j.
    fits : dict of str to IdentifiedModel
        Fitted model of each axis' direct channel (``"x"``, ``"y"``).
    comparisons : dict of str to ModelComparison
        Each fit compared with its reference model.
    cross_coupling_db : dict of str to float
        Median cross-coupling (dB, relative to the direct response): ``"y_from_x"``, ``"x_from_y"``.
    records : dict of str to AxisRecord
        The experiment of each axis.
    config : IdentConfig
        The settings used.
    references : dict
        The reference model (python-control LTI) of each axis.
    """

    frf: FRFData  # (nf, 2, 2): H[:, i, j] = sensor i per volt on input j
    fits: dict[str, IdentifiedModel]
    comparisons: dict[str, ModelComparison]
    cross_coupling_db: dict[str, float]
    records: dict[str, AxisRecord]
    config: IdentConfig
    references: dict = field(default_factory=dict)

    def axis_summary(self, axis: str, stage_config=None) -> dict:
        """The summary.json block of one axis.

        Parameters
        ----------
        axis : str
            ``"x"`` or ``"y"``.
        stage_config : twin.core.parameters.StageConfig, optional
            The identified stage; when given, the block also holds its configured f_n (Hz) and zeta,
            the errors of the fit against them (%) and :func:`expected_delay_us` (µs).

        Returns
        -------
        dict
            The fitted mode, polynomials, zeros (rad/s), the delay ``-b1 / b0`` (µs), the deviations
            from the reference (dB, deg), the DC gains (dB), fit errors, the lowest coherence in the
            fitted band and the simulation's wall time (s).
        """
        fit = self.fits[axis]
        cmp = self.comparisons[axis]
        j = AXES.index(axis)
        d = self.frf.channel(j, j).band((self.config.fit_lo_hz, self.config.fit_hi_hz))
        num = fit.num
        out = {
            "f_n_hz": float(fit.f_n_hz[0]),
            "zeta": float(fit.zeta[0]),
            "num": num,
            "den": fit.den,
            "zeros_rad_s": [[float(z.real), float(z.imag)] for z in fit.zeros_rad_s],
            "nmp_zeros": [[float(z.real), float(z.imag)] for z in fit.nmp_zeros_rad_s],
            "delay_us": fit.numerator_delay_s * 1e6,
            "max_mag_dev_db": cmp.deviation.max_mag_dev_db,
            "max_phase_dev_deg": cmp.deviation.max_phase_dev_deg,
            "max_mag_dev_res_db": cmp.deviation.max_mag_dev_res_db,
            "max_phase_dev_res_deg": cmp.deviation.max_phase_dev_res_deg,
            "dc_gain_db": cmp.dc_gain_db,
            "dc_gain_measured_db": float(20 * np.log10(abs(fit.info.get("dc_gain_measured", float("nan"))))),
            "dc_gain_fixed": bool(self.config.fix_dc_gain),
            "fit_error": fit.fit_error,
            "fit_max_mag_err_db": fit.max_mag_err_db,
            "fit_max_phase_err_deg": fit.max_phase_err_deg,
            "method": fit.method,
            "coherence_min": float(np.min(d.coherence)),
            "ref_f_n_hz": cmp.ref_f_n_hz,
            "ref_zeta": cmp.ref_zeta,
            "ref_num": [float(c) for c in np.atleast_1d(np.squeeze(self.references[axis].num[0][0]))],
            "ref_zeros_rad_s": [[float(z.real), float(z.imag)] for z in cmp.ref_zeros_rad_s],
            "sim_wall_s": self.records[axis].sim_wall_s,
        }
        if stage_config is not None:
            a = getattr(stage_config.scanner, axis)
            out.update(
                configured_f_n_hz=a.f_n_hz,
                configured_zeta=a.zeta,
                f_n_error_pct=100 * (out["f_n_hz"] / a.f_n_hz - 1),
                zeta_error_pct=100 * (out["zeta"] / a.zeta - 1),
                expected_delay_us=expected_delay_us(stage_config, axis),
            )
        return out


def _fit_axis(frf, j: int, ax: str, cfg, band, references, fits, cmps, refs, dc) -> None:
    """Fit axis ``ax``'s direct FRF (channel ``j``) and compare it with its reference, into the dicts given."""
    from twin.model.reference import reference_model

    d = frf.channel(j, j)
    dc[ax] = low_frequency_gain(d, cfg.fit_lo_hz)
    fits[ax] = fit_model(
        d,
        cfg.order,
        band_hz=band,
        refine=cfg.refine,
        weighting=cfg.weighting,
        dc_gain=dc[ax] if cfg.fix_dc_gain else None,
    )
    fits[ax].info["dc_gain_measured"] = dc[ax]
    ref = refs[ax] = (references or {}).get(ax) or reference_model(ax)
    cmps[ax] = compare_models(fits[ax], ref, band_hz=band, resonance_window=cfg.resonance_window)


def identify_stage(
    stage, cfg: IdentConfig | None = None, seed: int = 0, progress_factory=None, references: dict | None = None
) -> StageIdentification:
    """Run the experiment on both axes of ``stage``, estimate the 2x2 FRF, fit, compare.

    Parameters
    ----------
    stage : twin.model.stage.Stage
        The stage, run open loop at its ``fs_hz``.
    cfg : IdentConfig
        The experiment's settings (default :class:`IdentConfig`).
    seed : int
        Seed of the excitation (axis y uses ``seed + 101``).
    progress_factory : callable, optional
        ``progress_factory(total, desc, unit="tick")`` returning a context-manager progress bar
        (the excitation of each axis in ticks, then the fits in axes).
    references : dict, optional
        ``{"x": LTI, "y": LTI}`` to compare with; default the paper's models
        (:func:`twin.model.reference.reference_model`).
    """
    from contextlib import nullcontext

    cfg = (cfg or IdentConfig()).validate(stage.fs_hz)
    records, frfs = {}, []
    for ax in AXES:
        n, _ = record_length(cfg, stage.fs_hz)
        bar = progress_factory(n, f"identifying {ax}") if progress_factory else nullcontext(None)
        with bar as b:
            records[ax] = excite_axis(stage, ax, cfg, seed=seed, progress=b)
        frfs.append(estimate_axis_frf(records[ax], cfg))
    frf = FRFData.stack_inputs(frfs)
    fits, cmps, refs = {}, {}, {}
    band = (cfg.fit_lo_hz, cfg.fit_hi_hz)
    dc = {}
    fitting = progress_factory(len(AXES), "fitting the models", "axis") if progress_factory else nullcontext(None)
    with fitting as b:
        for j, ax in enumerate(AXES):
            _fit_axis(frf, j, ax, cfg, band, references, fits, cmps, refs, dc)
            if b is not None:
                b.update(1)
    cband = (cfg.fit_lo_hz, cfg.coupling_hi_hz)
    cross = {"y_from_x": cross_coupling_db(frf, 1, 0, cband), "x_from_y": cross_coupling_db(frf, 0, 1, cband)}
    return StageIdentification(frf, fits, cmps, cross, records, cfg, refs)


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
