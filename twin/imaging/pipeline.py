"""One AFM imaging run: scan plan -> closed loop -> lever + contact -> images -> metrics.

Data flow (one way)::

    ImagingSettings + StageConfig + LoopConfig      (scenario configuration)
      -> plan_trajectory()                         twin.scan.patterns: CAV / CLV / raster set-points
      -> scan_commands()                           controllers.closed_loop + shaping / inversion
      -> run_scan()                                tier "full": MuJoCo stage + lever + contact
                                                   stepped together with the controller;
                                                   tier "fast": scanner closed loop, then the
                                                   lever pass (twin.sim.lever.passes): contact stepped
                                                   near edges (lever_events, default), every
                                                   step (dense) or the checked static
                                                   equilibrium (lever_quasistatic)
      -> form_images()                             twin.imaging.mapping nearest-sample map from the
                                                   planned and from the measured positions
      -> image_quality_summary()                   twin.imaging.metrics vs the tip-convolved truth

The image is the cantilever deflection (nm) in constant-height contact mode, sampled by
the acquisition at ``sample_hz`` (default the controller rate). The sample moves under a
fixed tip, so a pixel at scanner position (x, y) shows the sample point (-x, -y); the truth
image is computed the same way (:meth:`twin.model.grating.Grating.height_under_tip_nm`).
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass

import numpy as np

from twin.core.config import param, section
from twin.core.errors import ConfigError, SimulationError, require
from twin.core.parameters import StageConfig
from twin.scan.registry import get_pattern, pattern_names
from twin.sim.lever.events import SETTLE_NM

TIER_NAMES = ("fast", "full")
SHAPINGS = ("auto", "none", "phase", "phase+amplitude", "inversion")
LEVER_STEPPINGS = ("events", "dense", "quasi-static")


@dataclass
class ImagingSettings:
    """What to scan and how (the imaging scenario's own parameters, ``--set imaging.*``)."""

    mode: str = param("cav", "-", "scan pattern: a registered name; cav | clv | raster built in (paper Sec. II), more "
                      "through twin.scan.register_pattern and --plugin", "choice")
    freq_hz: float = param(30.0, "Hz", "CAV / raster scan frequency; paper Fig. 15: 5-180 Hz", "sure")
    v_mm_s: float = param(0.57, "mm/s", "CLV linear speed; paper Fig. 15 (g)-(i): 0.19 / 0.57 / 1.13", "sure")
    curves: int = param(512, "1", "number of curves N = image lines (paper: 512)", "sure")
    radius_um: float = param(
        6.0, "µm", "scan radius; paper Table I: 6 µm (its imaging radius '.5 µm' is 3.5 or 6.5: guess)", "likely")
    tier: str = param("fast", "-", "fast = scanner loop then lever pass; full = all stepped together", "choice")
    closed_loop: bool = param(True, "-", "PPF + integral loop (paper Fig. 10); False = feed-forward (Fig. 17)",
                              "sure")
    shaping: str = param(
        "auto", "-", "auto = the pattern's own choice in closed loop (phase+amplitude for CAV, inversion for CLV, "
        "none for raster and new patterns unless registered otherwise), none in open loop", "choice")
    sample_hz: float = param(0.0, "Hz", "acquisition rate; 0 = the controller rate (paper ~20 kHz)", "choice")
    threads: int = param(2, "1", "threads for the lever pass (fast tier)", "choice")
    loop_verify: str = param(
        "sample", "-", "fast tier: the scanner loop is solved through MuJoCo's verified-linear tick map "
        "(twin.sim.loop_solve); sample = replay ~2 % of the ticks through MuJoCo as a check, full = replay all", "choice")
    lever_stepping: str = param(
        "events", "-", "lever pass: events = contact stepped at 1 µs only near pillar edges, rest states on the "
        "flat faces (twin.sim.lever.events); dense = every 1 µs step, sliced; quasi-static = MuJoCo's static contact "
        "equilibrium at every sample, checked on ~5 % of the edge windows stepped at 1 µs, falling back to events "
        "when the lever does not follow (twin.sim.lever.quasistatic)", "choice")
    settle_nm: float = param(SETTLE_NM, "nm", "events: a window ends when the lever is this close to rest "
                             "(twin.sim.lever.events.SETTLE_NM)", "choice")
    quasi_static_rms_nm: float = param(
        0.05, "nm", "quasi-static: largest scan rms deviation from the stepped windows accepted (issue 8's bar for "
        "an image equal to the serial run)", "choice")
    quasi_static_max_nm: float = param(
        1.0, "nm", "quasi-static: largest single-sample deviation accepted (5 % of the 20 nm step)", "choice")
    slices: int = param(0, "1", "dense lever-pass time slices; 0 = 2 per thread for runs > 0.5 s", "choice")
    overlap_ms: float = param(5.0, "ms", "warm-up per slice, > 4 lever ring-down times (1.2 ms)", "choice")
    frames: int = param(24, "1", "progressive image frames in the recording", "choice")
    pattern_params: dict = param(
        {}, "-", "the pattern's own parameters (--set pattern.NAME=value or a [pattern] TOML table); a pattern that "
        "takes freq_hz or v_mm_s gets imaging.freq_hz / imaging.v_mm_s unless given here", "choice")

    def pattern_kwargs(self) -> dict:
        """Keyword parameters for the pattern factory: ``freq_hz`` / ``v_mm_s`` where it takes
        them, then :attr:`pattern_params`."""
        pat = get_pattern(self.mode)
        kw = {k: getattr(self, k) for k in ("freq_hz", "v_mm_s") if k in pat.params}
        kw.update(self.pattern_params)
        return kw

    def validate(self) -> "ImagingSettings":
        require(isinstance(self.mode, str) and self.mode in pattern_names(),
                f"imaging.mode must be a registered scan pattern ({', '.join(pattern_names())}), got {self.mode!r}")
        require(isinstance(self.pattern_params, dict), "imaging.pattern_params must be a table of name = value")
        get_pattern(self.mode).check_params(self.pattern_kwargs())
        require(self.tier in TIER_NAMES, f"imaging.tier must be one of {', '.join(TIER_NAMES)}, got {self.tier!r}")
        require(self.shaping in SHAPINGS, f"imaging.shaping must be one of {', '.join(SHAPINGS)}, got {self.shaping!r}")
        for name in ("freq_hz", "v_mm_s", "radius_um"):
            v = getattr(self, name)
            require(isinstance(v, (int, float)) and math.isfinite(v) and v > 0,
                    f"imaging.{name} must be finite and > 0, got {v!r}")
        require(isinstance(self.curves, int) and self.curves >= 2, f"imaging.curves must be an integer >= 2, got "
                f"{self.curves!r}")
        require(math.isfinite(self.sample_hz) and self.sample_hz >= 0, f"imaging.sample_hz must be >= 0 Hz, got "
                f"{self.sample_hz}")
        require(isinstance(self.threads, int) and 1 <= self.threads <= 64, "imaging.threads must be in [1, 64]")
        require(isinstance(self.slices, int) and self.slices >= 0, "imaging.slices must be an integer >= 0")
        require(self.loop_verify in ("sample", "full"), f"imaging.loop_verify must be sample or full, got "
                f"{self.loop_verify!r}")
        require(self.lever_stepping in LEVER_STEPPINGS, f"imaging.lever_stepping must be one of "
                f"{', '.join(LEVER_STEPPINGS)}, got {self.lever_stepping!r}")
        require(isinstance(self.settle_nm, (int, float)) and math.isfinite(self.settle_nm) and 0 < self.settle_nm <= 1,
                f"imaging.settle_nm must be in (0, 1] nm, got {self.settle_nm!r}")
        for name in ("quasi_static_rms_nm", "quasi_static_max_nm"):
            v = getattr(self, name)
            require(isinstance(v, (int, float)) and math.isfinite(v) and 0 < v <= 100,
                    f"imaging.{name} must be in (0, 100] nm, got {v!r}")
        require(math.isfinite(self.overlap_ms) and self.overlap_ms >= 0, "imaging.overlap_ms must be >= 0 ms")
        require(isinstance(self.frames, int) and 1 <= self.frames <= 500, "imaging.frames must be in [1, 500]")
        if not self.closed_loop:
            require(self.shaping in ("auto", "none"),
                    f"imaging.shaping={self.shaping!r} needs the closed loop (open loop runs unshaped)")
        return self

    @property
    def resolved_shaping(self) -> str:
        """The shaping the run uses with the built-in controller (:meth:`shaping_for`)."""
        return self.shaping_for(None)

    def shaping_for(self, controller) -> str:
        """The shaping the run uses: ``shaping``, or for ``"auto"`` the pattern's own choice in
        closed loop and none in open loop, or with a controller that is not linear (a Python
        object of the controller door: its loop is unknown, so nothing can be shaped with it).

        Parameters
        ----------
        controller : object or None
            The run's controller (None: the built-in one).
        """
        if self.shaping != "auto":
            return self.shaping
        if not self.closed_loop or (controller is not None and not callable(getattr(controller, "ss", None))):
            return "none"
        return get_pattern(self.mode).auto_shaping


@dataclass
class ImagingSection:
    """Wrapper so scenario overrides read ``imaging.<name>`` (see :meth:`twin.app.scenario.Run.config_for`)."""

    imaging: ImagingSettings = section(ImagingSettings)

    def validate(self) -> "ImagingSection":
        self.imaging.validate()
        return self


#: packages of the ``imaging`` extra (``pip install ".[imaging]"``): import name -> package name
IMAGING_EXTRAS = {"skimage": "scikit-image", "gwyfile": "gwyfile"}


def check_imaging_extras(modules=tuple(IMAGING_EXTRAS)) -> None:
    """Raise :class:`ConfigError` before any simulation when a package of the ``imaging`` extra
    is missing: scikit-image (PSNR / SSIM) or gwyfile (the ``.gwy`` export)."""
    import importlib.util

    missing = [IMAGING_EXTRAS[m] for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise ConfigError(f"{' and '.join(missing)} not installed (image metrics and Gwyddion export): "
                          f"pip install \".[imaging]\"")


def check_against_stage(settings: ImagingSettings, cfg: StageConfig) -> None:
    """Errors that need both configurations (raised before any simulation)."""
    r_lim = cfg.grating.extent_um - cfg.lever.tip_radius_nm * 1e-3
    half = settings.radius_um if settings.mode != "raster" else settings.radius_um * 1.0
    require(half <= r_lim, f"imaging.radius_um = {settings.radius_um:g} µm is larger than the grating "
            f"(grating.extent_um = {cfg.grating.extent_um:g} µm minus the tip radius): must be <= {r_lim:.3f} µm")
    require(settings.radius_um <= cfg.scanner.range_um / 2, f"imaging.radius_um must be <= half the scanner range "
            f"({cfg.scanner.range_um / 2:g} µm)")
    acquisition_steps(cfg.physics.fs_hz, settings.sample_hz or cfg.physics.fs_hz, cfg.physics.contact_dt_us)


def acquisition_steps(fs_hz: float, sample_hz: float, contact_dt_us: float) -> tuple[int, int]:
    """(physics steps per tick, physics steps per acquisition sample) of the contact model."""
    ns = int(round(1e6 / (fs_hz * contact_dt_us)))
    every = 1e6 / (sample_hz * contact_dt_us)
    require(math.isfinite(every) and abs(every - round(every)) < 1e-6 and round(every) >= 1,
            f"--sample-hz / imaging.sample_hz = {sample_hz:g} Hz must divide the contact physics rate "
            f"{1e6 / contact_dt_us:g} Hz exactly (e.g. {fs_hz / 2:g}, {fs_hz:g}, {2 * fs_hz:g}, {5 * fs_hz:g})")
    return ns, int(round(every))


def plan_trajectory(settings: ImagingSettings, fs_hz: float):
    """The set-points at the controller rate: the registered pattern ``settings.mode``
    (:mod:`twin.scan.registry`) with :meth:`ImagingSettings.pattern_kwargs`."""
    s = settings
    return get_pattern(s.mode).make(radius_um=s.radius_um, curves=s.curves, fs_hz=fs_hz, **s.pattern_kwargs())


def scan_commands(traj, cfg: StageConfig, loop, shaping: str, controller=None):
    """Commands for the loop so its sensor output follows ``traj`` (µm, (n, 2)), and info.

    Uses the 2x2 closed-loop model of the configured stage, coupling included
    (:class:`controllers.closed_loop.ClosedLoopModel`, as ``scenarios/tracking.py`` does):
    ``phase`` / ``phase+amplitude`` shape the CAV spiral with its response at the scan
    frequency (paper eqs. 9-10, plus the |T| correction); ``inversion`` inverts it (paper
    Sec. II-C, stable for mixed zeros). Commands are clipped to half the scanner range.
    """
    from controllers.closed_loop import ClosedLoopModel
    from controllers.shaping import shape_cav

    from twin.model.lti import StagePlant

    xy = np.column_stack([traj.x_um, traj.y_um])
    if shaping == "none":
        return xy, {"shaping": "none"}
    limit = cfg.scanner.range_um / 2
    if controller is not None and not callable(getattr(controller, "ss", None)):
        raise ConfigError(f"imaging.shaping = {shaping!r} needs a linear controller (the built-in one or a "
                          f"StateSpace); a Python-object controller runs unshaped (imaging.shaping = \"none\")")
    model = ClosedLoopModel(StagePlant.from_stage_config(cfg), loop, cfg.physics.fs_hz, controller=controller)
    if shaping in ("phase", "phase+amplitude"):
        require(traj.mode == "cav", f"shaping {shaping!r} needs a CAV spiral (one scan frequency)")
        tx, ty = model.cav_equivalents(traj.omega_rad_s, mimo=True)
        sh = shape_cav(traj, tx, ty, method=shaping)
        return np.clip(sh.xy_um, -limit, limit), {"shaping": shaping, **{k: v for k, v in sh.info.items()
                                                                          if np.isscalar(v)}}
    if shaping == "inversion":
        inv = model.invert(traj.x_um, traj.y_um, limit, mimo=True)
        return inv.cmd_um, {"shaping": "inversion", "clipped_samples": inv.clipped,
                            "coupling_iterations": inv.iterations}
    raise ConfigError(f"unknown shaping {shaping!r}")


def velocity_um_s(xy_um: np.ndarray, fs_hz: float) -> np.ndarray:
    """4th-order central differences of tick positions (error (wT)^4/30 of the velocity)."""
    v = np.gradient(xy_um, 1.0 / fs_hz, axis=0)
    if len(xy_um) >= 5:
        x = xy_um
        v[2:-2] = (-x[4:] + 8 * x[3:-1] - 8 * x[1:-3] + x[:-4]) * (fs_hz / 12.0)
    return v


@dataclass
class Acquisition:
    """Image data at the acquisition rate.

    ``planned_um`` interpolates the set-points, ``measured_um`` the sensor readings shifted
    by the known io delay (what the instrument knows), ``true_um`` is the scanner's true
    position; ``deflection_nm`` is the lever signal.
    """

    t_s: np.ndarray
    deflection_nm: np.ndarray
    planned_um: np.ndarray
    measured_um: np.ndarray
    true_um: np.ndarray
    sample_hz: float


def _interp(t_new, t, y):
    """``y`` (rows at times ``t``) at times ``t_new``: a cubic spline, or the rows themselves when
    ``t_new`` are the knots (acquisition at the controller rate)."""
    from scipy.interpolate import make_interp_spline

    t_new = np.asarray(t_new, dtype=float)
    if len(t_new) == len(t) and len(t) > 1 and np.allclose(t_new, t, rtol=0, atol=1e-9 * (t[1] - t[0])):
        return np.array(y, dtype=float)
    if len(t) < 4:
        return np.column_stack([np.interp(t_new, t, y[:, i]) for i in range(y.shape[1])])
    spl = make_interp_spline(t, y, k=3, axis=0)
    return spl(np.clip(t_new, t[0], t[-1]))


def acquisition_from_run(run, traj, cfg: StageConfig, t_s, true_um, deflection_nm, sample_hz) -> Acquisition:
    """Positions at the acquisition times from the controller-rate records."""
    n = len(run.t_s)
    tk = run.t_s[:n]
    planned = _interp(t_s, traj.t_s[:n], np.column_stack([traj.x_um[:n], traj.y_um[:n]]))
    delay = np.array([cfg.scanner.x.io_delay_us, cfg.scanner.y.io_delay_us]) * 1e-6
    sens = np.asarray(run.sensor_um, dtype=np.float64)
    measured = np.column_stack([np.interp(t_s + delay[i], tk, sens[:, i]) for i in range(2)])
    from twin.model.sensors import deflection_reading_nm

    return Acquisition(t_s=t_s, deflection_nm=deflection_reading_nm(deflection_nm, cfg), planned_um=planned,
                       measured_um=measured, true_um=np.asarray(true_um, dtype=np.float64), sample_hz=sample_hz)


def run_scan(cfg: StageConfig, loop, settings: ImagingSettings, show_progress: bool = True, on_image=None,
             image_every_s: float = 1.0, client=None, controller=None):
    """Run the scan on the chosen tier; returns (traj, RunResult, Acquisition, info).

    ``controller`` is a controller of the controller door (:mod:`controllers.custom`: a
    discrete python-control ``StateSpace``, an object with ``reset``/``step``, or one of
    them already wrapped) instead of the built-in PPF + integral loop of ``loop``. A linear
    one keeps the fast loop solve and the shaping; a Python object runs tick by tick and
    unshaped (``info["loop"]["note"]`` says so).

    ``on_image(t_s, image_nm)`` is called while the lever pass runs (fast tier), at most
    every ``image_every_s`` of wall time, with the image drawn so far (NaN = not yet
    scanned) by the index matrix precomputed from the planned positions (paper Sec. II-F);
    ``t_s`` is the latest simulated time reached. With a Dask ``client`` the fast tier's
    lever-pass slices run as Dask tasks (:func:`twin.sim.lever.distributed.lever_pass_distributed`, the same
    result as the threaded slices) instead of threads; no live image then.

    Raises :class:`SimulationError` whose ``partial`` is ``(traj, run, acquisition)``.
    """
    from controllers.custom import as_controller
    from controllers.discrete import DiscreteController

    from twin.sim.lever.passes import lever_pass
    from twin.core.progress import UnitProgress, progress
    from twin.sim.runner import Runner
    from twin.model.stage import Stage

    settings.validate()
    check_against_stage(settings, cfg)
    fs = cfg.physics.fs_hz
    sample_hz = settings.sample_hz or fs
    traj = plan_trajectory(settings, fs)
    loop = copy.deepcopy(loop)  # the caller's configuration stays as it was
    loop.mode = "closed" if settings.closed_loop else "open"
    if controller is None:
        controller = DiscreteController(loop, fs)
        custom = None
    else:
        require(settings.closed_loop, "a controller of your own (--controller) runs the closed loop: drop "
                "--open-loop (imaging.closed_loop = false)")
        controller = custom = as_controller(controller, fs)
        require(abs(controller.fs_hz - fs) <= 1e-9 * fs, f"the controller runs at {controller.fs_hz:g} Hz, the stage "
                f"at physics.fs_hz = {fs:g} Hz: they must be equal")
    shaping = settings.shaping_for(custom)
    cmd, shape_info = scan_commands(traj, cfg, loop, shaping, controller=custom)
    ref = np.column_stack([traj.x_um, traj.y_um])
    info = {"shaping": shape_info, "sample_hz": sample_hz, "n_ticks": len(traj.t_s),
            "controller": controller.describe()}
    t0 = time.perf_counter()
    if settings.tier == "full":
        stage = Stage(cfg, tier="full")
        stage.set_acquisition(sample_hz)
        runner = Runner(stage, controller, show_progress=show_progress)
        try:
            run = runner.run(ref, cmd, start_xy_um=ref[0])
        except SimulationError as exc:
            t_a, xy_a, d_a = stage.acquired()
            run = exc.partial
            acq = acquisition_from_run(run, traj, cfg, t_a, xy_a, d_a, sample_hz) if run is not None else None
            raise SimulationError(str(exc), exc.time_s, partial=(traj, run, acq)) from None
        t_a, xy_a, d_a = stage.acquired()
        info["scanner_wall_s"] = time.perf_counter() - t0
    else:
        stage = Stage(cfg, tier="scanner")
        runner = Runner(stage, controller, show_progress=show_progress, verify=settings.loop_verify,
                        threads=settings.threads)
        try:
            run = runner.run(ref, cmd, start_xy_um=ref[0])
        except SimulationError as exc:
            raise SimulationError(str(exc), exc.time_s, partial=(traj, exc.partial, None)) from None
        info["scanner_wall_s"] = time.perf_counter() - t0
        t1 = time.perf_counter()
        n = len(run.t_s)
        duration = n / fs
        slices = settings.slices or (2 * settings.threads if duration > 0.5 else 1)
        slices = max(1, min(slices, (n - 1) // 2))
        true = np.asarray(run.true_um, dtype=np.float64)
        u = np.asarray(run.u_v, dtype=np.float64)
        overlap_ticks = int(round(settings.overlap_ms * 1e-3 * fs)) if slices > 1 else 0
        work_ticks = (math.ceil((n - 1) / slices) + overlap_ticks) * slices
        bar = progress(work_ticks, "lever + contact pass", unit="tick", enabled=show_progress)
        live = (_LiveImage(traj, n, fs, sample_hz, on_image, image_every_s, cfg.physics.contact_dt_us)
                if on_image is not None else None)
        if settings.lever_stepping != "dense":
            slices = 1
        try:
            if client is not None and settings.lever_stepping != "quasi-static":  # ~1 s: no need to distribute
                from twin.sim.lever.distributed import lever_pass_distributed

                lp = lever_pass_distributed(client, cfg, u, start_xy_um=true[0], sample_hz=sample_hz,
                                            scanner_xy_um=true, scanner_vel_um_s=velocity_um_s(true, fs),
                                            slices=settings.slices or None, overlap_s=settings.overlap_ms * 1e-3,
                                            stepping=settings.lever_stepping, settle_nm=settings.settle_nm)
                slices = lp.slices
            else:
                with bar:
                    lp = lever_pass(cfg, u, start_xy_um=true[0], sample_hz=sample_hz, scanner_xy_um=true,
                                    scanner_vel_um_s=velocity_um_s(true, fs), slices=slices,
                                    threads=settings.threads, overlap_s=settings.overlap_ms * 1e-3,
                                    progress=UnitProgress(bar, cfg.physics.contact_substeps), on_block=live,
                                    stepping=settings.lever_stepping, settle_nm=settings.settle_nm,
                                    quasi_static_rms_nm=settings.quasi_static_rms_nm,
                                    quasi_static_max_nm=settings.quasi_static_max_nm)
                if live is not None:
                    live.flush()
        except SimulationError as exc:
            raise SimulationError(f"lever + contact pass: {exc}", exc.time_s,
                                  partial=(traj, run, _partial_acquisition(run, traj, cfg, exc.partial,
                                                                           sample_hz))) from None
        t_a, xy_a, d_a = lp.t_s, lp.true_um, lp.deflection_nm
        info["lever_wall_s"] = time.perf_counter() - t1
        info["slices"] = slices
        info["lever_stepping"] = settings.lever_stepping
        info["lever_stepping_used"] = lp.stepping  # quasi-static falls back to events when its check fails
        if lp.quasi_static is not None:
            info["quasi_static"] = lp.quasi_static.summary()
        if lp.events is not None:
            ev = lp.events
            info["lever_events"] = {"windows": len(ev.windows), "stepped_fraction": ev.stepped_fraction,
                                    "extensions": ev.extensions, "merges": ev.merges,
                                    "settle_residual_nm": ev.settle_residual_nm, "rest_nm": list(ev.rest_nm)}
    info["loop"] = {"method": run.method, "residual_v": run.residual_v, "replay_diff_nm": run.replay_diff_nm,
                    "replay_fraction": run.replay_fraction, "note": run.method_note}  # twin.sim.runner: tick | linear
    acq = acquisition_from_run(run, traj, cfg, t_a, xy_a, d_a, sample_hz)
    info["wall_s"] = time.perf_counter() - t0
    return traj, run, acq, info


def _partial_acquisition(run, traj, cfg: StageConfig, lp, sample_hz: float):
    """The acquisition of a lever pass that stopped, when what it computed is a prefix of the scan.

    A serial dense pass that stops leaves its first samples; sliced or event-driven passes
    leave pieces scattered over the scan, which are not kept (None).
    """
    if lp is None or len(getattr(lp, "t_s", ())) < 2:
        return None
    t = np.asarray(lp.t_s)
    if not np.allclose(t, np.arange(len(t)) / sample_hz, rtol=0, atol=0.25 / sample_hz):
        return None
    return acquisition_from_run(run, traj, cfg, t, lp.true_um, lp.deflection_nm, sample_hz)


class _LiveImage:
    """Collects lever-pass samples and hands out the image drawn so far (see run_scan)."""

    def __init__(self, traj, n_ticks, fs_hz, sample_hz, on_image, every_s, contact_dt_us):
        from twin.imaging.mapping import raster_map

        ns, every = acquisition_steps(fs_hz, sample_hz, contact_dt_us)
        m = (n_ticks - 1) * ns // every + 1  # as many samples as lever_pass returns
        self.t_s = np.arange(m) / sample_hz
        xy = _interp(self.t_s, traj.t_s[:n_ticks], np.column_stack([traj.x_um[:n_ticks], traj.y_um[:n_ticks]]))
        self.rmap = raster_map(xy[:, 0], xy[:, 1], traj.radius_um, traj.pitch_um)
        self.stream = self.rmap.stream()  # only the pixels whose sample arrives are written
        self.on_image = on_image
        self.every_s = every_s
        self.last = time.perf_counter()
        self.t_max = 0.0

    def __call__(self, idx, defl_nm):
        idx = np.asarray(idx, dtype=np.int64)
        ok = idx < self.stream.n_samples
        self.stream.update(idx[ok], np.asarray(defl_nm)[ok])
        if ok.any():
            self.t_max = max(self.t_max, float(self.t_s[idx[ok]].max()))
        if time.perf_counter() - self.last >= self.every_s:
            self.flush()

    def flush(self):
        self.last = time.perf_counter()
        self.on_image(self.t_max, self.stream.image.copy())


def form_images(acq: Acquisition, traj, cfg: StageConfig, linear: bool = False):
    """Images (nm) by nearest-sample mapping from the planned and the measured positions.

    Returns ``(images, rmaps, truth_nm)``; ``images`` has ``planned``, ``measured`` and, with
    ``linear``, ``linear`` (scipy linear interpolation of the samples at the pixel centres).
    """
    from twin.model.grating import Grating
    from twin.imaging.mapping import raster_map

    r, p = traj.radius_um, traj.pitch_um
    rmaps = {
        "planned": raster_map(acq.planned_um[:, 0], acq.planned_um[:, 1], r, p),
        "measured": raster_map(acq.measured_um[:, 0], acq.measured_um[:, 1], r, p),
    }
    images = {k: m.apply(acq.deflection_nm) for k, m in rmaps.items()}
    rm = rmaps["planned"]
    X, Y = np.meshgrid(rm.x_um, rm.y_um)
    truth = Grating(cfg.grating).height_under_tip_nm(X, Y, cfg.lever.tip_radius_nm)
    truth = np.where(rm.index >= 0, truth, np.nan)
    if linear:
        from scipy.interpolate import LinearNDInterpolator

        ok = rm.index >= 0
        f = LinearNDInterpolator(acq.planned_um, acq.deflection_nm)
        lin = np.full(rm.index.shape, np.nan)
        lin[ok] = f(X[ok], Y[ok])
        images["linear"] = lin
    return images, rmaps, truth


def image_quality_summary(images: dict, truth: np.ndarray, pitch_um: float) -> dict:
    """Step height, period, rms error vs truth, PSNR/SSIM per image (twin.imaging.metrics)."""
    from twin.imaging.metrics import image_quality

    out = {}
    for name, img in images.items():
        try:
            q = image_quality(img, pitch_um, truth_nm=truth)
            out[name] = q.summary()
        except ConfigError as exc:  # e.g. an image that does not split into two levels
            out[name] = {"error": str(exc)}
    return out
