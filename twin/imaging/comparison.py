"""One fair comparison of scan methods: the same stage, sample, frame time, resolution and metrics.

How the methods are matched (:func:`matched_scan`):

* **Area.** Every method images the *common square*: the square of side S = √2 R inscribed in
  the spirals' disc of radius R (``radius_um``, the paper's 6 µm). The raster, Lissajous and
  cycloid scans cover that square (half-side S/2); the CAV and CLV spirals and the rosette
  cover the disc around it. Images and metrics use the square's pixels only.
* **Resolution.** The square's pixel pitch is P = S / (N − 1) with N = floor(S / p) + 1
  and p = 2R / (``curves`` − 1) the spiral pitch (23.5 nm for the paper's 512 curves). Each
  pattern is made just dense enough that every pixel of its region lies within P/2 of its
  path: N lines for the raster, Lissajous and cycloid over the side S; ``curves`` curves of
  pitch p <= P for the spirals over the diameter 2R; the rosette's petals by the same rule
  (:mod:`twin.scan.rosette`). ``coverage`` then measures it on the sampled positions.
* **Frame time.** Each pattern's scan law lasts the same frame time T: CAV at
  f = (curves − 1) / (2T) revolutions per second (eq. 6), CLV at v = π R² / (p T) (eq. 15),
  the raster at N / T lines per second, the others by their own closed forms. A periodic
  pattern (Lissajous, cycloid, rosette) starts with a lead-in (``lead_in_s``, not imaged)
  from rest, so that the frame is in the steady state a video-rate scan would be in; under
  the internal model it lasts at least :data:`LEAD_IN_TIME_CONSTANTS` time constants of the
  slowest resonator pole.

Controllers: ``"ppf+i"``, this project's PPF + integral loop with the input shaping each
pattern registered (:data:`twin.scan.registry.BUILTIN`: CAV phase + amplitude, raster none,
the others the closed loop's inverse); ``"imc"``, the internal-model controller
(:mod:`controllers.internal_model`) with feedback only (no shaping), for the patterns made of
sinusoids of constant frequency (CAV, Lissajous, rosette).

:func:`run_method` runs one (method, controller, frame time) with the public pipeline
(:func:`twin.imaging.pipeline.run_scan`, :func:`form_images`, :func:`image_quality_summary`)
and returns a :class:`MethodResult`; a pattern the stage cannot sample, or an internal
model that cannot meet the margins, gives a row with ``status`` saying why.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from twin.core.config import field_default, param, section
from twin.core.errors import ConfigError, SimulationError, require, require_choice
from twin.core.parameters import StageConfig
from twin.imaging.settings import ImagingConfig, check_against_stage

METHODS = ("raster", "cav", "clv", "lissajous", "cycloid", "rosette")
CONTROLLERS = ("ppf+i", "imc")
#: the methods the internal-model controller serves (constant reference frequencies)
IMC_METHODS = ("cav", "lissajous", "rosette")
#: time constants of the internal model's slowest resonator pole that a periodic pattern's
#: lead-in lasts at least (its start transient is then exp(-5) = 0.7 % of its first error)
LEAD_IN_TIME_CONSTANTS = 5.0
#: the summary keys every row has, in order
ROW_KEYS = (
    "method",
    "controller",
    "frame_time_s",
    "e_rms_nm",
    "image_rms_error_nm",
    "ssim",
    "coverage",
    "step_height_nm",
    "period_um",
)


@dataclass
class BenchConfig:
    """What the comparison runs (``--set bench.*``).

    Attributes
    ----------
    radius_um : float
        Radius R of the spirals' disc (µm); the common square has side √2 R.
    curves : int
        Curves of the spirals over the diameter; sets the resolution (module docstring).
    cav_freqs_hz : list of float
        The frame times are those of the CAV spiral at these revolution rates (Hz).
    methods : list of str
        Methods compared (:data:`METHODS`).
    controllers : list of str
        Controllers compared (:data:`CONTROLLERS`).
    lead_in_s : float
        Lead-in of the periodic patterns before the frame (s); under the internal model at
        least :data:`LEAD_IN_TIME_CONSTANTS` / σ of its slowest resonator pole.
    reconstruction : {"nearest", "linear"}
        Image reconstruction (:data:`twin.imaging.mapping.RECONSTRUCTIONS`).
    sample_hz : float
        Acquisition rate of the image data (Hz); 0 = the controller rate (the paper's 20 kHz).
    """

    radius_um: float = param(
        field_default(ImagingConfig, "radius_um"),
        "µm",
        "imaging.radius_um's default, the paper's scan radius (Table I); common square side sqrt(2) R",
        "likely",
    )
    curves: int = param(
        field_default(ImagingConfig, "curves"),
        "1",
        "imaging.curves' default, the paper's 512 curves: spiral pitch 2R/511 = 23.5 nm sets the resolution",
        "sure",
    )
    cav_freqs_hz: list = param(
        [5.0, 30.0, 90.0, 180.0, 360.0],
        "Hz",
        "frame times of the CAV spiral at these rates: the paper's slowest and fastest "
        "(Fig. 15: 5-180 Hz) and one beyond",
        "choice",
    )
    methods: list = param(list(METHODS), "-", "methods compared", "choice")
    controllers: list = param(
        list(CONTROLLERS),
        "-",
        "ppf+i = PPF + integral with each pattern's shaping; imc = internal-model control, feedback only",
        "choice",
    )
    lead_in_s: float = param(
        0.05,
        "s",
        "lead-in of the periodic patterns (not imaged): under the internal model at "
        "least LEAD_IN_TIME_CONSTANTS time constants of its slowest resonator pole (1/sigma = "
        "1.1-37 ms measured for CAV and Lissajous)",
        "choice",
    )
    reconstruction: str = param(
        field_default(ImagingConfig, "reconstruction"),
        "-",
        "image reconstruction (imaging.reconstruction's default): nearest (paper Sec. II-F) or linear (Delaunay)",
        "choice",
    )
    sample_hz: float = param(
        field_default(ImagingConfig, "sample_hz"),
        "Hz",
        "acquisition rate "
        "(imaging.sample_hz's default); 0 = the controller rate (paper ~20 kHz). At a frame "
        "time T the samples are (path length) / (sample_hz T) apart: above the pixel pitch, "
        "pixels go without a sample of their own (coverage < 1)",
        "choice",
    )

    def validate(self) -> "BenchConfig":
        """Check the ranges (raises :class:`ConfigError`); returns ``self``."""
        from twin.imaging.mapping import RECONSTRUCTIONS

        require(
            isinstance(self.radius_um, (int, float)) and math.isfinite(self.radius_um) and self.radius_um > 0,
            f"bench.radius_um must be > 0 µm, got {self.radius_um!r}",
        )
        require(
            isinstance(self.curves, int) and 8 <= self.curves <= 4096,
            f"bench.curves must be an integer in [8, 4096], got {self.curves!r}",
        )
        require(
            isinstance(self.cav_freqs_hz, list)
            and len(self.cav_freqs_hz) >= 1
            and all(isinstance(f, (int, float)) and math.isfinite(f) and f > 0 for f in self.cav_freqs_hz),
            f"bench.cav_freqs_hz must be a list of frequencies > 0 Hz, got {self.cav_freqs_hz!r}",
        )
        bad = [m for m in self.methods if m not in METHODS]
        require(
            not bad and len(self.methods) >= 1,
            f"bench.methods must be taken from {', '.join(METHODS)}, got {self.methods!r}",
        )
        bad = [c for c in self.controllers if c not in CONTROLLERS]
        require(
            not bad and len(self.controllers) >= 1,
            f"bench.controllers must be taken from {', '.join(CONTROLLERS)}, got {self.controllers!r}",
        )
        require(
            isinstance(self.lead_in_s, (int, float)) and math.isfinite(self.lead_in_s) and 0 <= self.lead_in_s <= 5,
            f"bench.lead_in_s must be in [0, 5] s, got {self.lead_in_s!r}",
        )
        require_choice("bench.reconstruction", self.reconstruction, RECONSTRUCTIONS)
        require(
            isinstance(self.sample_hz, (int, float)) and math.isfinite(self.sample_hz) and self.sample_hz >= 0,
            f"bench.sample_hz must be >= 0 Hz (0 = the controller rate), got {self.sample_hz!r}",
        )
        return self

    @property
    def square_side_um(self) -> float:
        """Side S = √2 R of the common square (µm)."""
        return math.sqrt(2.0) * self.radius_um

    @property
    def square_lines(self) -> int:
        """Pixels N per side of the common square: floor(S / p) + 1, p the spiral pitch."""
        p = 2 * self.radius_um / (self.curves - 1)
        return int(math.floor(self.square_side_um / p * (1 + 1e-12))) + 1

    @property
    def pixel_pitch_um(self) -> float:
        """Pixel pitch P = S / (N − 1) of the common square (µm)."""
        return self.square_side_um / (self.square_lines - 1)

    def frame_times_s(self) -> list[float]:
        """The frame times T = (curves − 1) / (2 f) of the CAV spiral at :attr:`cav_freqs_hz` (s)."""
        return [(self.curves - 1) / (2.0 * f) for f in self.cav_freqs_hz]


@dataclass
class BenchSection:
    """Wrapper so scenario overrides read ``bench.<name>``.

    Attributes
    ----------
    bench : BenchConfig
        The comparison's settings.
    """

    bench: BenchConfig = section(BenchConfig)

    def validate(self) -> "BenchSection":
        """Validate the bench settings; returns ``self``."""
        self.bench.validate()
        return self


def matched_scan(method: str, bench: BenchConfig, frame_time_s: float) -> ImagingConfig:
    """The imaging settings of ``method`` matched to the common square, resolution and frame time.

    Parameters
    ----------
    method : str
        One of :data:`METHODS`.
    bench : BenchConfig
        The comparison's settings.
    frame_time_s : float
        Frame time T (s).

    Returns
    -------
    ImagingConfig
        Mode, radius, curves and the pattern's parameters (other settings at their defaults).
    """
    require_choice("method", method, METHODS)
    t = float(frame_time_s)
    half, n_sq = bench.square_side_um / 2, bench.square_lines
    r, n_sp = bench.radius_um, bench.curves
    p_sp = 2 * r / (n_sp - 1)
    if method == "raster":
        return ImagingConfig(mode="raster", radius_um=half, curves=n_sq, freq_hz=n_sq / t)
    if method == "cav":
        return ImagingConfig(mode="cav", radius_um=r, curves=n_sp, freq_hz=(n_sp - 1) / (2 * t))
    if method == "clv":
        return ImagingConfig(mode="clv", radius_um=r, curves=n_sp, v_mm_s=math.pi * r * r / (p_sp * t) * 1e-3)
    params = {"frame_time_s": t, "lead_in_s": float(bench.lead_in_s)}
    if method == "rosette":
        return ImagingConfig(mode="rosette", radius_um=r, curves=n_sp, pattern_params=params)
    return ImagingConfig(mode=method, radius_um=half, curves=n_sq, pattern_params=params)


@dataclass
class MethodResult:
    """One row of the comparison and what a figure or recording needs.

    Attributes
    ----------
    row : dict
        Plain data (``summary.json`` ``rows``): :data:`ROW_KEYS` and more.
    image_nm : ndarray or None
        The reconstructed image on the common square (planned positions; ``row`` also has the
        quality of the measured-position image, ``image_rms_error_measured_nm``, ``ssim_measured``).
    truth_nm : ndarray or None
        The tip-convolved truth on the same pixels.
    run : twin.sim.runner.RunResult or None
        The scanner loop's record.
    acquisition : twin.imaging.stages.Acquisition or None
        The lever samples.
    traj : twin.scan.Trajectory or None
        The scan.
    extent_um : tuple or None
        Image extent for ``imshow``.
    rmap : twin.imaging.mapping.RasterMap or None
        The nearest-sample map of the planned positions on the common square.
    """

    row: dict
    image_nm: np.ndarray | None = None
    truth_nm: np.ndarray | None = None
    run: object = None
    acquisition: object = None
    traj: object = None
    extent_um: tuple | None = None
    rmap: object = None


def _skip(row: dict, reason: str) -> MethodResult:
    """A row that was not run or not completed, with ``status`` saying why (the other keys None)."""
    row.update({"status": reason, "complete": False})
    for k in ROW_KEYS[3:]:
        row.setdefault(k, None)
    return MethodResult(row)


def _matched_settings(method: str, bench: BenchConfig, frame_time_s: float) -> ImagingConfig:
    """:func:`matched_scan` with the comparison's reconstruction and sample rate."""
    s = matched_scan(method, bench, frame_time_s)
    s.reconstruction = bench.reconstruction
    s.sample_hz = float(bench.sample_hz)
    return s


def _checked_plan(s: ImagingConfig, cfg: StageConfig, fs_hz: float):
    """The planned trajectory of ``s`` once the settings and the stage accept it (ConfigError otherwise)."""
    from twin.imaging.stages import plan_trajectory

    s.validate()
    check_against_stage(s, cfg)
    return plan_trajectory(s, fs_hz)


def _scan_geometry(s: ImagingConfig, traj, fs_hz: float) -> dict:
    """The row's description of the scan: size, reference frequency, lead-in, pitch, path and sample spacing."""
    k0 = traj.frame_start
    path_um = float(np.hypot(np.diff(traj.x_um[k0:]), np.diff(traj.y_um[k0:])).sum())
    sample_hz = s.sample_hz or fs_hz
    return {
        "curves": s.curves,
        "radius_um": s.radius_um,
        "scan_size_um": 2 * s.radius_um,
        "highest_reference_hz": traj.highest_reference_hz,
        "lead_in_s": traj.lead_in_s,
        "pattern_pitch_nm": traj.pitch_um * 1e3,
        "path_length_um": path_um,
        "sample_spacing_nm": path_um / (traj.t_total_s * sample_hz) * 1e3,
    }


def _internal_model_controller(cfg: StageConfig, loop, bench: BenchConfig, s, traj, imc, row: dict):
    """The internal-model controller for ``traj``'s frequencies (feedback only: ``s.shaping`` none), its
    design in ``row["imc"]``, and a periodic pattern's lead-in lengthened for its slowest pole to settle.
    ConfigError when no design meets the margins."""
    from controllers.custom import StateSpaceController
    from controllers.internal_model import design_internal_model
    from twin.model.lti import StagePlant

    fs = cfg.physics.fs_hz
    s.shaping = "none"  # feedback only
    d = design_internal_model(StagePlant.from_stage_config(cfg), loop, traj.reference_hz, fs, imc)
    row["imc"] = d.summary()
    custom = StateSpaceController(d.ss, fs, "internal-model")
    if "lead_in_s" in s.pattern_params:  # long enough for the slowest resonator pole to settle
        slowest = min(d.x.sigma_rad_s + d.y.sigma_rad_s)
        s.pattern_params["lead_in_s"] = max(float(bench.lead_in_s), LEAD_IN_TIME_CONSTANTS / slowest)
        row["lead_in_s"] = s.pattern_params["lead_in_s"]
    return custom


def _tracking_metrics(run, traj, s: ImagingConfig) -> dict:
    """Tracking errors over the frame (nm; against the sensor and the true position) and the peak drive (V)."""
    from twin.scan.tracking import tracking_error_rms_nm

    k0 = traj.frame_start
    ref = np.asarray(run.ref_um[k0:], dtype=float)
    e = tracking_error_rms_nm(ref, np.asarray(run.sensor_um[k0:], dtype=float))
    return {
        "e_rms_nm": e,  # what the loop sees (the paper's E_rms uses the sensor)
        "e_rms_percent": 100 * e * 1e-3 / (2 * s.radius_um),
        # what the image feels: the tip is where the true position is, ahead of the sensor by its delay
        "e_true_rms_nm": tracking_error_rms_nm(ref, np.asarray(run.true_um[k0:], dtype=float)),
        "peak_drive_v": float(np.abs(np.asarray(run.u_v[k0:], dtype=float)).max()),
    }


def _image_metrics(acq, traj, cfg: StageConfig, bench: BenchConfig):
    """The images on the common square and their quality: (images, raster maps, truth, row entries)."""
    from twin.imaging.pipeline import form_images, image_quality_summary

    grid = (bench.square_side_um / 2, bench.pixel_pitch_um, "square")
    images, rmaps, truth = form_images(acq, traj, cfg, reconstruction=bench.reconstruction, grid=grid)
    qs = image_quality_summary(images, truth, bench.pixel_pitch_um, cfg)
    q, qm = qs["planned"], qs["measured"]
    row = {"coverage": rmaps["planned"].coverage, "image_rms_error_nm": q.get("height_rms_error_nm")}
    for k in ("ssim", "psnr_db", "step_height_nm", "period_um", "height_offset_nm"):
        row[k] = q.get(k)
    # the image placed at the measured positions (sensor shifted by the known io delay)
    row["image_rms_error_measured_nm"] = qm.get("height_rms_error_nm")
    row["ssim_measured"] = qm.get("ssim")
    return images, rmaps, truth, row


def run_method(
    cfg: StageConfig,
    loop,
    bench: BenchConfig,
    method: str,
    controller: str,
    frame_time_s: float,
    show_progress: bool = False,
    imc=None,
) -> MethodResult:
    """Run one method with one controller at one frame time and measure it (module docstring).

    Parameters
    ----------
    cfg : StageConfig
        The stage.
    loop : LoopConfig
        The PPF + integral loop (also the one under the internal model).
    bench : BenchConfig
        The comparison's settings.
    method : str
        One of :data:`METHODS`.
    controller : str
        One of :data:`CONTROLLERS`.
    frame_time_s : float
        Frame time (s).
    show_progress : bool
        Progress bars of the run.
    imc : controllers.internal_model.InternalModelConfig, optional
        Options of the internal-model design (default its defaults).

    Returns
    -------
    MethodResult
        ``row["status"]`` is ``"ok"``, or why the run was refused or stopped.
    """
    from twin.imaging.pipeline import run_scan

    require_choice("controller", controller, CONTROLLERS)
    row = {"method": method, "controller": controller, "frame_time_s": float(frame_time_s)}
    s = _matched_settings(method, bench, frame_time_s)
    fs = cfg.physics.fs_hz
    try:
        traj = _checked_plan(s, cfg, fs)
    except ConfigError as exc:
        return _skip(row, f"refused: {exc}")
    row.update(_scan_geometry(s, traj, fs))
    custom = None
    if controller == "imc":
        if method not in IMC_METHODS:
            return _skip(
                row, f"not run: the internal model serves {', '.join(IMC_METHODS)} (constant reference frequencies)"
            )
        try:
            custom = _internal_model_controller(cfg, loop, bench, s, traj, imc, row)
        except ConfigError as exc:
            return _skip(row, f"refused: {exc}")
    t0 = time.perf_counter()
    try:
        traj, run, acq, info = run_scan(cfg, loop, s, show_progress=show_progress, controller=custom)
    except ConfigError as exc:
        return _skip(row, f"refused: {exc}")
    except SimulationError as exc:
        return _skip(row, f"stopped: {exc}")
    row["shaping"] = info["shaping"]["shaping"]
    row["wall_s"] = time.perf_counter() - t0
    row["lever_stepping_used"] = info.get("lever_stepping_used")
    row.update(_tracking_metrics(run, traj, s))
    images, rmaps, truth, quality = _image_metrics(acq, traj, cfg, bench)
    row.update(quality)
    row["status"], row["complete"] = "ok", True
    return MethodResult(row, images["planned"], truth, run, acq, traj, rmaps["planned"].extent_um, rmaps["planned"])
