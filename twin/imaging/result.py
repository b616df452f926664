"""What one imaging run returns: :class:`ScanResult`, the scan with its images, metrics and files.

The images, the truth and the metrics are made when first asked for, once
(:func:`twin.imaging.pipeline.form_images`, :func:`twin.imaging.pipeline.image_quality_summary`);
the files are those of the imaging scenario (:mod:`twin.imaging.outputs`). A ``ScanResult`` still
unpacks as the 4-tuple ``(traj, run, acq, info)`` that :func:`twin.imaging.pipeline.run_scan`
returns, as python-control's response objects unpack as their arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass
class ScanResult:
    """One imaging run.

    Attributes
    ----------
    traj : twin.scan.Trajectory
        The planned scan (set-points, pixel grid).
    run : twin.sim.runner.RunResult
        The scanner loop's record (commands, voltages, sensor and true positions).
    acq : twin.imaging.stages.Acquisition
        The acquired samples (deflection or height, planned and measured positions).
    info : dict
        What ran (methods, wall times, the lever pass's choice, ...).
    config : twin.core.parameters.StageConfig
        The stage it ran on.
    loop : controllers.loops.LoopConfig
        The x/y loop's settings.
    settings : twin.imaging.settings.ImagingConfig
        The scan's settings.
    partial : bool
        The run stopped before the end (a diverged run's outputs so far).
    with_linear : bool
        Also make the planned positions' Delaunay-linear image (``images["linear"]``).
    _cache : dict
        What was made from the run when first asked for (the images, the metrics); not compared.
    """

    traj: object
    run: object
    acq: object
    info: dict
    config: object
    loop: object
    settings: object
    partial: bool = False
    with_linear: bool = False
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # -- the 4-tuple of run_scan ---------------------------------------------------------
    def __iter__(self):
        return iter((self.traj, self.run, self.acq, self.info))

    def __len__(self) -> int:
        return 4

    def __getitem__(self, k):
        return (self.traj, self.run, self.acq, self.info)[k]

    # -- images and metrics ----------------------------------------------------------------
    @property
    def signal(self) -> str:
        """What the images show: ``"deflection"`` (constant height) or ``"height"`` (constant force)."""
        return "height" if self.settings.feedback == "constant-force" else "deflection"

    def _formed(self):
        if "formed" not in self._cache:
            from twin.imaging.pipeline import form_images, signal_image

            images, rmaps, truth = form_images(
                self.acq,
                self.traj,
                self.config,
                linear=self.with_linear and not self.partial,
                reconstruction=self.settings.reconstruction,
                signal=self.signal,
            )
            error = (
                signal_image(self.acq, self.traj, rmaps["planned"], "error", self.settings.reconstruction)
                if self.signal == "height"
                else None
            )
            self._cache["formed"] = images, rmaps, truth, error
        return self._cache["formed"]

    @property
    def images(self) -> dict:
        """The images (nm) by name: ``planned`` and ``measured`` (positions; and ``linear`` with
        :attr:`with_linear`), each ``(ny, nx)``, row 0 at the lowest y; NaN outside the scanned region."""
        return self._formed()[0]

    @property
    def maps(self) -> dict:
        """The nearest-sample pixel maps (:class:`twin.imaging.mapping.RasterMap`) by image name."""
        return self._formed()[1]

    @property
    def truth_nm(self) -> np.ndarray:
        """The sample as the tip feels it (its tip-convolved heights, nm) on the images' pixels."""
        return self._formed()[2]

    @property
    def error_image_nm(self) -> np.ndarray | None:
        """Constant force: the error image (deflection - set-point, nm); None at constant height."""
        return self._formed()[3]

    @property
    def extent_um(self) -> tuple[float, float, float, float]:
        """The images' ``(left, right, bottom, top)`` pixel edges (µm), for ``imshow(origin="lower")``."""
        return self.maps["planned"].extent_um

    def quality(self) -> dict:
        """Each image's metrics against the truth (step height nm, period µm, rms error nm, PSNR dB,
        SSIM, ...; :func:`twin.imaging.pipeline.image_quality_summary`), by image name.

        Returns
        -------
        dict
            ``{"planned": {...}, "measured": {...}}``; empty for a partial run.
        """
        if "quality" not in self._cache:
            from twin.imaging.pipeline import image_quality_summary

            self._cache["quality"] = (
                {}
                if self.partial
                else image_quality_summary(self.images, self.truth_nm, self.traj.pixel_pitch_um, self.config)
            )
        return self._cache["quality"]

    # -- figures and files -------------------------------------------------------------
    def plot(self):
        """The run's figure: the images from the planned and the measured positions, the truth and
        the error (and the error image in constant-force mode), with scale bars.

        Returns
        -------
        matplotlib.figure.Figure
        """
        from twin.imaging.outputs import figure_jobs

        return figure_jobs(self)[0].make()

    def save(self, folder, formats=("gwyddion", "nexus")) -> list[Path]:
        """Write the imaging scenario's files into ``folder``: the figures (``image.png``,
        ``image_planned.png``), the Gwyddion files (``image.gsf``, ``image.gwy``, ``samples.gxyzf``),
        the NeXus file (``image.nxs``) and ``quality.json`` (the metrics), each atomically.

        Parameters
        ----------
        folder : path-like
            The folder (made if missing).
        formats : sequence of str
            The export formats (:data:`twin.imaging.outputs.EXPORT_FILES`); ``()`` for the
            figures and the metrics only.

        Returns
        -------
        list of pathlib.Path
            The files written.
        """
        from twin.imaging.outputs import EXPORT_FILES, figure_jobs, write_exports
        from twin.io.atomic import atomic_write_json, synced_in_background
        from twin.io.figure_process import save

        known = [fmt for fmt, _ in EXPORT_FILES]
        for fmt in formats:
            if fmt not in known:
                from twin.core.errors import ConfigError, suggestion

                raise ConfigError(f"unknown export format {fmt!r}{suggestion(fmt, known)}; known: {', '.join(known)}")
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        written = []
        with synced_in_background():
            written += write_exports(self, folder, formats)
            for job in figure_jobs(self):
                save(job, folder / job.name)
                written.append(folder / job.name)
            written.append(atomic_write_json(folder / "quality.json", self.quality()))
        return written

    def record(self, path, record_rate_hz: float | None = None) -> Path:
        """Write the run as a Rerun recording (``.rrd``): the scanner's signals, the deflection, the
        images and the truth (:func:`twin.imaging.outputs.record_scan`); view it with ``rerun PATH``.

        Parameters
        ----------
        path : path-like
            The ``.rrd`` file.
        record_rate_hz : float, optional
            Min/max buckets per simulated second of each scalar series (default the scenarios'
            :data:`twin.io.rerun.decimate.RECORD_RATE_HZ`; 0 keeps every sample).

        Returns
        -------
        pathlib.Path
        """
        from twin.core.config import to_dict
        from twin.imaging.outputs import record_scan
        from twin.io.rerun.decimate import RECORD_RATE_HZ
        from twin.io.rerun.recorder import Recorder

        path = Path(path)
        rec = Recorder(
            "afm-twin-imaging", path=path, record_rate_hz=RECORD_RATE_HZ if record_rate_hz is None else record_rate_hz
        )
        try:
            rec.log_config(
                {"stage": to_dict(self.config), "controller": to_dict(self.loop), "imaging": to_dict(self.settings)}
            )
            record_scan(self, rec, live_drawn=False)
        finally:
            rec.close()
        return path

    def __repr__(self) -> str:
        s = self.settings
        return (
            f"ScanResult({s.mode}, {s.curves} curves, r = {s.radius_um:g} µm, {self.traj.t_total_s:.3g} s "
            f"simulated{', partial' if self.partial else ''})"
        )
