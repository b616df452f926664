"""Image the TGQ1 grating with a simulated fast spiral (or raster, Lissajous, cycloid, rosette) scan — the main job.

Constant-height contact mode: the tube scanner (MuJoCo) traces the scan under PPF +
integral control (or open loop), the cantilever's tip rides over the 20 nm pillars
(MuJoCo contact at 1 µs), and the image is the lever deflection (nm) mapped from spiral
samples to a square grid (nearest sample, paper Sec. II-F), from the planned and from the
measured sensor positions. Reports step height, grating period, rms height error against
the tip-convolved truth, PSNR and SSIM.

Outputs in --out: image.png (planned-position image, measured-position image, truth,
error; colour bars and scale bars), image_planned.png, image.gsf and image.gwy (Gwyddion,
metres), samples.gxyzf (raw spiral samples), image.nxs (NeXus NXafm: instrument, scan pattern,
raw samples, images, truth; --export picks the formats), summary.json, recording.rrd.

Default: CAV, 30 Hz, r = 6 µm, 512 curves, fast tier (8.5 s simulated, in about its own time on 2
cores, outputs included).
The paper-size Fig. 15 (a) image (CAV 5 Hz, 51 s simulated; about 9x faster than real time on 2
cores, outputs included, with the default auto lever pass, which takes the checked quasi-static pass
here; about 6.5x with every edge stepped; benchmarks/bench_wait.py times each phase):
    python scenarios/imaging.py --freq-hz 5
    python scenarios/imaging.py --freq-hz 5 --set imaging.lever_stepping=events
Constant force (a z loop holds the deflection at z.setpoint_nm; the image is the height, the
error image beside it; controllers.z_loop, --set z.*, your own with --z-controller):
    python scenarios/imaging.py --freq-hz 5 --feedback constant-force
Other examples:
    python scenarios/imaging.py --mode clv --v-mm-s 1.13          # hole at the centre
    python scenarios/imaging.py --freq-hz 90 --open-loop           # Fig. 17 (c)
    python scenarios/imaging.py --tier full --curves 128           # everything stepped together
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run from a source checkout

import matplotlib

matplotlib.use("Agg")
import numpy as np

from controllers.loops import ControllerSettings
from controllers.z_loop import FEEDBACKS, ZLoopSection
from twin.core.config import field_default, help_text, to_dict
from twin.core.parameters import PhysicsConfig
from twin.core.errors import ConfigError, SimulationError
from twin.imaging import (SHAPINGS, ImagingSection, ImagingSettings, check_against_stage, check_imaging_extras,
                              form_images, frame_samples, image_quality_summary, plan_trajectory, run_scan,
                              signal_image)
from twin.app.scenario import Scenario
from twin.imaging.export import ExportSection, ExportSettings
from twin.app.figure_process import FigureJob, FigureProcess
from twin.io.atomic import synced_in_background


def add_arguments(p) -> None:
    g = p.add_argument_group("scan")
    from twin.scan.registry import pattern_names

    g.add_argument("--mode", default=None, metavar="NAME",
                   help=f"scan pattern: a registered name ({', '.join(pattern_names())}; others from --plugin "
                        "modules or installed packages; their own options with --set pattern.NAME=value; default "
                        f"{field_default(ImagingSettings, 'mode')})")
    f = g.add_mutually_exclusive_group()
    f.add_argument("--freq-hz", type=float, default=None, help=help_text(ImagingSettings, "freq_hz", "CAV / raster scan frequency"))
    f.add_argument("--omega-rad-s", type=float, default=None, help="CAV angular velocity (rad/s), instead of --freq-hz")
    g.add_argument("--v-mm-s", type=float, default=None, help=help_text(ImagingSettings, "v_mm_s", "CLV linear speed"))
    g.add_argument("--curves", type=int, default=None, help=help_text(ImagingSettings, "curves", "number of curves = image lines"))
    g.add_argument("--radius-um", type=float, default=None, help=help_text(ImagingSettings, "radius_um", "scan radius"))
    g.add_argument("--tier", default=None, help=help_text(ImagingSettings, "tier", "fast (scanner loop, then lever pass) or full"))
    g.add_argument("--open-loop", action="store_true", help="feed-forward only, no feedback (paper Fig. 17)")
    g.add_argument("--feedback", default=None, choices=FEEDBACKS,
                   help=help_text(ImagingSettings, "feedback", "z feedback; constant-force takes --set z.* "
                                  "(setpoint_nm, bandwidth_hz, kp_v_per_nm, notch)"))
    g.add_argument("--z-controller", metavar="MODULE:FACTORY", default=None,
                   help="constant force: your own z controller instead of the built-in PI: FACTORY(stage_config, "
                        "z_config, fs_hz) returns a discrete python-control StateSpace (input the deflection error in "
                        "nm, output the z drive in V, sign included) or an object with reset_steady(u_hold_v) and "
                        "step(error_nm) -> voltage_v (same as --set z.controller=...)")
    g.add_argument("--shaping", default=None,
                   help=help_text(ImagingSettings, "shaping", " | ".join(SHAPINGS)))
    g.add_argument("--fs-hz", type=float, default=None, help=help_text(PhysicsConfig, "fs_hz", "controller rate"))
    g.add_argument("--sample-hz", type=float, default=None,
                   help="acquisition rate of the image data (Hz, default the controller rate)")
    g.add_argument("--threads", type=int, default=None, help=help_text(ImagingSettings, "threads", "lever-pass threads"))
    g.add_argument("--linear", action="store_true", help="also reconstruct by linear interpolation (scipy)")
    g.add_argument("--reconstruction", default=None,
                   help=help_text(ImagingSettings, "reconstruction", "nearest | linear"))
    g.add_argument("--controller", metavar="MODULE:FACTORY", default=None,
                   help="internal-model (resonators at the pattern's frequencies on the PPF loop, "
                        "controllers.internal_model), or your own x/y controller instead of the built-in PPF + integral "
                        "loop: FACTORY(stage_config, fs_hz[, trajectory=]) returns a discrete python-control StateSpace (inputs r_x, r_y, y_x, y_y in µm; "
                        "outputs u_x, u_y in V; fast loop solve) or an object with reset() and "
                        "step(reference_um, sensor_um) -> voltage_v (tick by tick); MODULE may be a .py file")
    g.add_argument("--export", default=None, metavar="FORMATS",
                   help=help_text(ExportSettings, "formats", "files to write: gwyddion (image.gsf, image.gwy, "
                                  "samples.gxyzf), nexus (image.nxs, NXafm), comma separated, or none"))
    g.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run the lever pass's time slices as tasks on this Dask scheduler (fast tier), "
                        "e.g. tcp://host:8786; needs dask[distributed]")


def settings_from_args(run) -> ImagingSettings:
    a = run.args
    s = run.config_for(ImagingSection()).imaging
    if a.quick:
        s.curves, s.radius_um, s.frames = 24, 3.0, 6
    for name in ("mode", "freq_hz", "v_mm_s", "curves", "radius_um", "tier", "shaping", "threads", "reconstruction"):
        v = getattr(a, name)
        if v is not None:
            setattr(s, name, v)
    if a.omega_rad_s is not None:
        s.freq_hz = a.omega_rad_s / (2 * math.pi)
    if a.open_loop:
        s.closed_loop = False
    if a.feedback is not None:
        s.feedback = a.feedback
    if a.sample_hz is not None:
        s.sample_hz = a.sample_hz
    s.pattern_params = {**s.pattern_params, **run.section_overrides("pattern")}
    return s.validate()


def _setup(run):
    """Every check before the scan (the configuration, the scan's plan, the controller), the run's
    configuration logged and its description in the summary."""
    check_imaging_extras()
    a = run.args
    cfg = run.stage_config()
    loop = run.config_for(ControllerSettings()).controller
    run.check_overrides_used(cfg, ControllerSettings(), ImagingSection(), ExportSection(), ZLoopSection(),
                             free_sections=("pattern",))
    z = run.config_for(ZLoopSection()).z
    if a.z_controller:
        z.controller = a.z_controller
    z.validate()
    export = run.config_for(ExportSection()).export
    if a.export is not None:
        export.formats = a.export
    export.validate()
    if a.fs_hz is not None:
        from twin.core.config import apply_overrides

        cfg = apply_overrides(cfg, {"physics.fs_hz": a.fs_hz})
    s = settings_from_args(run)
    check_against_stage(s, cfg)
    traj0 = plan_trajectory(s, cfg.physics.fs_hz)  # validates the scan before anything runs
    controller = None
    if a.controller:
        from controllers.custom import load_controller

        if not s.closed_loop:
            raise ConfigError("--controller runs the closed loop: drop --open-loop")
        controller = load_controller(a.controller, cfg, cfg.physics.fs_hz, trajectory=traj0, loop=loop)
    rec = run.recorder
    force = s.feedback == "constant-force"
    if a.z_controller and not force:
        raise ConfigError("--z-controller runs the z loop: add --feedback constant-force")
    rec.log_config({"stage": to_dict(cfg), "controller": to_dict(loop), "imaging": to_dict(s),
                    **({"z": to_dict(z)} if force else {})})
    from twin.model.samples import sample_name

    run.summary.update({
        "sample": sample_name(cfg), "mode": s.mode, "curves": s.curves, "radius_um": s.radius_um, "tier": s.tier,
        "closed_loop": s.closed_loop, "feedback": s.feedback,
        "shaping": s.shaping_for(controller), "fs_hz": cfg.physics.fs_hz,
        "sample_hz": s.sample_hz or cfg.physics.fs_hz, "pitch_um": traj0.pitch_um,
        "pixel_pitch_um": traj0.pixel_pitch_um, "highest_reference_hz": traj0.highest_reference_hz,
        "t_total_s": traj0.t_total_s,
    })
    kw = s.pattern_kwargs()
    run.summary["pattern_params"] = kw
    if "v_mm_s" in kw:
        run.summary["v_mm_s"] = kw["v_mm_s"]
    if "freq_hz" in kw:
        run.summary["omega_rad_s"] = 2 * math.pi * kw["freq_hz"]
        run.summary["freq_hz"] = kw["freq_hz"]
    return cfg, loop, z, export, s, traj0, controller


def main(argv=None) -> int:
    sc = Scenario("imaging", __doc__)
    add_arguments(sc.parser)
    with sc.start(argv) as run:
        cfg, loop, z, export, s, traj0, controller = _setup(run)  # in the run's first stage, the checks
        run.end_stage()  # the scan's phases from here on (twin.imaging.pipeline)
        a, rec, force = run.args, run.recorder, s.feedback == "constant-force"
        try:
            live_path = "image/height" if force else "image/reconstructed"
            live = ((lambda t, img: rec.log_image(live_path, img, t_s=t)) if s.tier == "fast" and rec.enabled
                    else None)  # nothing to draw it in: no live image (its pixel map is not built)
            client = _dask_client(a.scheduler) if a.scheduler else None
            try:
                traj, res, acq, info = run_scan(cfg, loop, s, show_progress=run.progress_enabled, on_image=live,
                                                image_every_s=0.5 if a.quick else 2.0, client=client,
                                                controller=controller, z=z, trajectory=traj0)
            finally:
                if client is not None:
                    client.close()
        except SimulationError as exc:
            traj, res, acq = exc.partial if isinstance(exc.partial, tuple) else (traj0, None, None)
            if acq is not None and len(acq.t_s) > 1:
                _outputs(run, s, cfg, loop, export, traj, res, acq, {}, partial=True)
            raise
        _outputs(run, s, cfg, loop, export, traj, res, acq, info)
        q = run.summary
        def num(k: str, spec: str) -> str:  # None: not measurable, or not what this sample has
            return "n/a" if q.get(k) is None else format(q[k], spec)

        lever = info.get("lever_stepping_used")
        err = f", error image rms {run.summary['error_rms_nm']:.2f} nm" if force else ""
        run.finish(
            f"{s.mode} {s.tier}{f' ({lever} lever)' if lever else ''} {'closed' if s.closed_loop else 'open'} loop, "
            f"{s.feedback}, {s.curves} curves: "
            f"step {num('step_height_nm', '.2f')} nm, period {num('period_um', '.3f')} µm, "
            f"rms err {num('height_rms_error_nm', '.2f')} nm, SSIM {num('ssim', '.3f')}{err}, "
            f"{run.summary['t_total_s']:.2f} s simulated"
        )
    return 0


def _dask_client(address: str):
    """A client of a running Dask scheduler (clear error when dask or the scheduler is missing)."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise ConfigError("--scheduler needs dask[distributed]: pip install \".[sweep]\"") from None
    _check_reachable(address)
    try:
        return Client(address, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise ConfigError(f"--scheduler {address}: cannot connect ({exc})") from None


def _check_reachable(address: str, timeout_s: float = 2.0) -> None:
    """A ``tcp://host:port`` scheduler that refuses the connection is an error at once (Dask's client
    would retry for its whole 10 s timeout); other addresses are left to Dask."""
    import socket
    from urllib.parse import urlparse

    u = urlparse(address)
    try:
        port = u.port
    except ValueError:  # not a port number: Dask's own message
        return
    if u.scheme != "tcp" or u.hostname is None or port is None:
        return
    try:
        socket.create_connection((u.hostname, port), timeout=timeout_s).close()
    except OSError as exc:
        raise ConfigError(f"--scheduler {address}: cannot connect ({exc})") from None


def _outputs(run, s, cfg, loop, export, traj, res, acq, info, partial: bool = False) -> None:
    """Images, metrics, exports, figures and the recording (also for a partial scan), each a phase.

    The figures are drawn by a second process (:class:`twin.app.figure_process.FigureProcess`)
    while this one writes the files and the recording."""
    force = s.feedback == "constant-force"
    signal = "height" if force else "deflection"
    with run.phase("mapping the samples to images", key="mapping"):
        images, rmaps, truth = form_images(acq, traj, cfg, linear=run.args.linear and not partial,
                                           reconstruction=s.reconstruction, signal=signal)
        error_img = signal_image(acq, traj, rmaps["planned"], "error", s.reconstruction) if force else None
    with run.phase("image metrics", key="metrics"):
        quality = image_quality_summary(images, truth, traj.pixel_pitch_um, cfg) if not partial else {}
    _summarise(run, s, cfg, traj, res, acq, info, rmaps["planned"], quality, signal, error_img)
    files = [name for fmt, names in EXPORT_FILES if fmt in export.selected for name in names]
    if "nexus" in export.selected:
        run.load("h5py")  # the NeXus file's HDF5 (twin.io.nexus)
    jobs = _figure_jobs(images, truth, rmaps["planned"].extent_um, _title(s, cfg, traj, partial), quality, signal,
                        error_img, cfg)
    # the planned image alone is drawn here once the files are written: the two processes' shares
    # are about equal so (the child's figure takes about as long as the exports and the recording)
    with FigureProcess(jobs, run.out, fork=bool(files) or run.recorder.enabled, in_parent=1) as figures:
        figures.start()
        with synced_in_background():  # each file's wait for the disk in a thread, while the run is recorded
            if files:
                with run.phase("exports", total=len(files), unit="file") as ph:
                    _export(run, s, cfg, loop, export, traj, acq, rmaps["planned"], images, truth, error_img, signal,
                            quality, partial, ph)
            run.summary["exports"] = files
            if run.recorder.enabled:
                with run.phase("recording: logging the run", key="recording"):
                    _record(run, s, traj, res, acq, rmaps, images, truth, error_img)
        run.wait_for_figures(figures)


def _summarise(run, s, cfg, traj, res, acq, info, rm, quality, signal, error_img) -> None:
    """The scan's numbers into ``summary.json``: the planned image's main metrics at the top level,
    every image's under ``quality``, the tracking and mapping errors, the run's information."""
    from twin.scan.tracking import e_rms_nm, tracking_error_rms_nm

    n = len(res.t_s)
    k0 = min(traj.frame_start, n)  # the lead-in is not part of the frame
    sensor = np.asarray(res.sensor_um, dtype=float)
    e_rms = e_rms_nm(traj.r_um[k0:n], sensor[k0:n]) if n > k0 else float("nan")
    e_2d = tracking_error_rms_nm(traj.xy_um[k0:n], sensor[k0:n]) if n > k0 else float("nan")
    q = quality.get("planned", {})
    for k in PLANNED_AT_TOP:  # the planned image's main metrics, at the top level only
        run.summary[k] = q.get(k, None if k.endswith("_reason") else float("nan"))
    run.summary.update({
        "quality": {name: {k: v for k, v in qd.items() if name != "planned" or k not in PLANNED_AT_TOP}
                    for name, qd in quality.items()},
        "tracking_e_rms_nm": e_rms, "tracking_error_2d_rms_nm": e_2d,
        "mapping_error_rms_nm": rm.error_rms_nm, "coverage": rm.coverage, "reconstruction": s.reconstruction,
        "run_info": {k: v for k, v in info.items() if k != "wall_s"}, "samples": len(acq.t_s)})
    run.summary["image_signal"] = signal
    if signal == "height":  # constant force
        frame = frame_samples(acq, traj.lead_in_s)
        run.summary["error_rms_nm"] = float(np.sqrt(np.nanmean(error_img**2)))  # the error image's rms
        run.summary["error_samples_rms_nm"] = float(np.sqrt(np.mean(frame.error_nm**2)))
        run.summary["error_max_nm"] = float(np.max(np.abs(frame.error_nm)))
        z_lim_nm = cfg.scanner.z.range_um * 1e3 / 2
        run.summary["z_saturated_fraction"] = float(np.mean(np.abs(frame.height_nm) >= 0.999 * z_lim_nm))
        run.summary["z_loop"] = info.get("z_loop", {})
    run.summary["wall_s_simulation"] = info.get("wall_s")
    if info.get("controller"):
        run.summary["controller"] = {**info["controller"], "loop_method": info.get("loop", {}).get("method"),
                                     "note": info.get("loop", {}).get("note", "")}


def _figure_jobs(images, truth, extent, title, quality, signal, error_img, cfg) -> list[FigureJob]:
    """The run's two figures: every image with the truth and the error, and the planned image alone
    (a deflection image drawn as height above the floor)."""
    from twin.imaging.plots import imaging_figure, single_image_figure

    floor = quality.get("planned", {}).get("height_offset_nm") if signal == "deflection" else None
    truth_label = f"tip-convolved {_sample_label(cfg)}"
    return [FigureJob("image.png", lambda: imaging_figure(images, truth, extent, title, quality, signal=signal,
                                                          error_nm=error_img, truth_label=truth_label), tight=False),
            FigureJob("image_planned.png", lambda: single_image_figure(images["planned"], extent, title,
                                                                       floor_offset_nm=floor), tight=False)]


#: the planned image's metrics that summary.json holds at its top level (not again under quality.planned);
#: a reason says why its metric is null
PLANNED_AT_TOP = ("step_height_nm", "period_um", "height_rms_error_nm", "psnr_db", "ssim", "step_height_reason",
                  "period_reason")

#: the files of each export format, in the order they are written
EXPORT_FILES = (("gwyddion", ("image.gsf", "image.gwy", "samples.gxyzf")), ("nexus", ("image.nxs",)))


def _sample_label(cfg) -> str:
    """The sample as the figures name it: its file's name for a height map, else its registered name."""
    from twin.model.samples import sample_name

    name = sample_name(cfg)
    return Path(cfg.sample.path).name if name == "heightmap" else name.upper()


def _title(s, cfg, traj, partial: bool) -> str:
    """The figures' title: the sample, the pattern and its speed, the region, tier and loop."""
    kw = s.pattern_kwargs()
    speed = (f" {kw['freq_hz']:.4g} Hz" if "freq_hz" in kw else f" {kw['v_mm_s']:.3g} mm/s" if "v_mm_s" in kw else "")
    sample = _sample_label(cfg)
    region = (f"{s.curves} lines over a {2 * s.radius_um:g} µm square" if traj.region == "square"
              else f"{s.curves} curves, r = {s.radius_um:g} µm")
    force = s.feedback == "constant-force"
    return (f"{sample}, {s.mode.upper()}{speed}, {region}, {s.tier} tier, "
            f"{'closed' if s.closed_loop else 'open'} loop{f', {s.feedback}' if force else ''}"
            f"{' (PARTIAL)' if partial else ''}")


def _export(run, s, cfg, loop, export, traj, acq, rm, images, truth, error_img, signal, quality, partial, ph):
    """The files of ``export.formats`` (metres inside, as Gwyddion expects; the twin's µm / nm in NeXus);
    ``ph``, the exports phase, steps at every file."""
    formats = export.selected
    force = signal == "height"
    pixel_um = traj.pixel_pitch_um
    if "gwyddion" in formats:
        from twin.io.gwyddion import write_gsf, write_gwy, write_gxyzf

        mask = rm.index < 0
        meta = {"sample": run.summary.get("sample", ""), "mode": s.mode, "curves": s.curves, "radius_um": s.radius_um,
                "tier": s.tier, "closed_loop": s.closed_loop, "partial": partial, "feedback": s.feedback}
        label = signal.capitalize()
        channels = {f"{label} (measured positions)": images["measured"]}
        if force:
            channels["Error (deflection - set-point)"] = error_img
        channels["Truth (tip-convolved)"] = truth
        ph.step("image.gsf")
        write_gsf(run.path("image.gsf"), images["planned"], pixel_um, title=f"{label} (planned positions)",
                  extra_meta=meta, mask=mask)
        ph.step("image.gwy")
        write_gwy(run.path("image.gwy"), images["planned"], pixel_um, title=f"{label} (planned positions)",
                  mask=mask, channels=channels, meta=meta)
        ph.step("samples.gxyzf")
        write_gxyzf(run.path("samples.gxyzf"), acq.planned_um[:, 0], acq.planned_um[:, 1], acq.signal(signal),
                    titles=label)
    if "nexus" in formats:
        import datetime

        from twin.imaging.export import nexus_run, utc_now
        from twin.io.nexus import write_nexus

        ph.step("image.nxs")
        end = utc_now()
        frame = frame_samples(acq, traj.lead_in_s)
        write_nexus(run.path("image.nxs"), nexus_run(
            cfg, loop, s, traj, frame, rm, images, truth, identifier=str(run.out), user_name=export.user_name,
            start_time=end - datetime.timedelta(seconds=run.elapsed_s), end_time=end, quality=quality, partial=partial,
            error_image=error_img),
            gzip=export.nexus_gzip)


def _record(run, s, traj, res, acq, rmaps, images, truth, error_img) -> None:
    rec = run.recorder
    if not rec.enabled:
        return
    force = s.feedback == "constant-force"
    rec.log_run(res)  # scanner/..., trajectory/..., probe/deflection at the controller rate (full tier)
    if not np.any(np.isfinite(res.deflection_nm)):
        rec.log_scalars("probe/deflection", acq.t_s, acq.deflection_nm)  # fast tier: the lever pass
    elif acq.sample_hz != res.fs_hz:
        rec.log_scalars("probe/deflection/acquisition", acq.t_s, acq.deflection_nm)
    if force:
        rec.log_scalars("scanner/true/z", acq.t_s, -acq.height_nm)
        rec.log_scalars("probe/error", acq.t_s, acq.error_nm)
        rec.log_image("image/error", error_img)
    rec.log_image("image/truth", truth)
    if s.tier == "full" or run.args.scheduler:  # otherwise the image was drawn live during the lever pass
        rm = rmaps["planned"]
        frame = frame_samples(acq, traj.lead_in_s)  # the samples rm was built from
        values = frame.signal("height" if force else "deflection")
        frames = max(1, s.frames)
        m = len(frame.t_s)
        for j in range(1, frames + 1):
            k = int(round(m * j / frames))
            rec.log_image("image/height" if force else "image/reconstructed", rm.apply(values[:k]),
                          t_s=float(frame.t_s[k - 1]))
    if force:  # the finished height image also as a static image
        rec.log_image("image/height", images["planned"])


if __name__ == "__main__":
    raise SystemExit(main())
