"""Regenerate the paper's imaging results (Figs. 15-17) on the twin and measure them.

* Fig. 15 (a)-(f): CAV at 5, 15, 30, 90, 120, 180 Hz, closed loop with phase + amplitude
  shaping (the twin's closed loop gains 12-16 % at 180 Hz): the grating is imaged at
  every speed; from ~90 Hz a wave-like artefact near the outer edge from the lever ringing
  after each step.
* Fig. 15 (g)-(i): CLV at 0.19, 0.57, 1.13 mm/s, closed loop, unshaped as in the paper: good
  at the slowest; a hole / skew at the centre at the faster ones (omega = v/r exceeds the
  bandwidth).
* Fig. 16: deflection across steps near the outer edge, slow (5 Hz) vs fast (120 Hz),
  sampled at 1 MHz (the lever's ~13 kHz ringing resolved) and as the 20 kHz acquisition
  sees it (13 kHz aliases to |13 - 20| = 7 kHz).
* Fig. 17: CAV in open loop (feed-forward only) at 5, 30, 90 Hz.

The ringing frequency is measured at 5, 90, 120 and 180 Hz from 1 MHz deflection traces
of short spirals with the same radius and speed (the outer-edge speed 2 pi f r sets the
ringing, not the pitch), after removing the tip-convolved topography under the tip.

Writes fig15.png, fig16.png, fig17.png, metrics.md (the metrics table),
one .gsf per panel, summary.json and recording.rrd into --out.

Paper size (512 curves, r = 6 µm, ~180 s simulated; ~35 s on 2 cores):
    python scenarios/paper_figures.py
A small version (32 curves, ~10 s):
    python scenarios/paper_figures.py --quick
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from controllers.loops import ControllerSection
from twin.core.config import to_dict
from twin.imaging.metrics import alias_frequency_hz
from twin.imaging.plots import image_axes, truth_range_nm
from twin.imaging import ImagingConfig, check_imaging_extras, form_images, image_quality_summary, run_scan
from twin.imaging.ringing import centre_error_nm, centre_position_error_nm, ringing_trace
from twin.app.scenario import Scenario
from twin.core.config import field_default, help_text

FIG15_CAV_HZ = (5.0, 15.0, 30.0, 90.0, 120.0, 180.0)
FIG15_CLV_MM_S = (0.19, 0.57, 1.13)
FIG17_OPEN_HZ = (5.0, 30.0, 90.0)
RINGING_HZ = (5.0, 90.0, 120.0, 180.0)
FIG16_HZ = (5.0, 120.0)  # paper: 31.4 and 754 rad/s
FIGURES = ("fig15", "fig16", "fig17")


def image_panel(cfg, loop, s: ImagingConfig, show_progress: bool):
    traj, run, acq, info = run_scan(cfg, loop, s, show_progress=show_progress)
    images, rmaps, truth = form_images(acq, traj, cfg)
    q = image_quality_summary({"planned": images["planned"]}, truth, traj.pitch_um, cfg)["planned"]
    row = {
        "mode": s.mode,
        "closed_loop": s.closed_loop,
        "shaping": s.resolved_shaping,
        "freq_hz": s.freq_hz if s.mode == "cav" else None,
        "v_mm_s": s.v_mm_s if s.mode == "clv" else None,
        "step_height_nm": q.get("step_height_nm"),
        "period_um": q.get("period_um"),
        "height_rms_error_nm": q.get("height_rms_error_nm"),
        "psnr_db": q.get("psnr_db"),
        "ssim": q.get("ssim"),
        "centre_error_nm": centre_error_nm(images["planned"], truth, rmaps["planned"]),
        "centre_position_error_nm": centre_position_error_nm(acq),
        "t_total_s": traj.t_total_s,
        "wall_s": info["wall_s"],
    }
    return row, images["planned"], truth, rmaps["planned"]


def main(argv=None) -> int:
    sc = Scenario("paper_figures", __doc__)
    sc.parser.add_argument(
        "--figures", default=",".join(FIGURES), help="comma-separated subset of fig15,fig16,fig17 (default all)"
    )
    sc.parser.add_argument("--curves", type=int, default=None, help="curves per image (default 512; --quick 32)")
    sc.parser.add_argument(
        "--radius-um",
        type=float,
        default=field_default(ImagingConfig, "radius_um"),
        help=help_text(ImagingConfig, "radius_um", "scan radius"),
    )
    sc.parser.add_argument(
        "--tier", choices=["fast", "full"], default="fast", help="physics tier (default %(default)s)"
    )
    with sc.start(argv) as run:
        check_imaging_extras(("skimage",))  # SSIM / PSNR of every image
        a = run.args
        cfg = run.stage_config()
        loop = run.config_for(ControllerSection()).controller
        run.check_overrides_used(cfg, ControllerSection())
        wanted = [f.strip() for f in a.figures.split(",") if f.strip()]
        bad = [f for f in wanted if f not in FIGURES]
        if bad:
            from twin.core.errors import ConfigError

            raise ConfigError(f"--figures: unknown {', '.join(bad)}; choose from {', '.join(FIGURES)}")
        curves = a.curves or (32 if a.quick else 512)
        base = dict(curves=curves, radius_um=a.radius_um, tier=a.tier)
        rec = run.recorder
        rec.log_config(
            {
                "stage": to_dict(cfg),
                "controller": to_dict(loop),
                "curves": curves,
                "radius_um": a.radius_um,
                "tier": a.tier,
            }
        )
        rows = []
        prog = run.progress_enabled

        def panels(specs, fig_name, title):
            fig, axes = plt.subplots(
                int(math.ceil(len(specs) / 3)), 3, figsize=(14, 4.4 * math.ceil(len(specs) / 3)), squeeze=False
            )
            from twin.io.gwyddion import write_gsf

            done = []
            for panel, s in specs:
                run.stage(
                    f"{fig_name} ({panel}): {s.mode.upper()} "
                    + (f"{s.freq_hz:g} Hz" if s.mode == "cav" else f"{s.v_mm_s:g} mm/s")
                )
                row, img, truth, rm = image_panel(cfg, loop, s, prog)
                row.update({"figure": fig_name, "panel": panel})
                rows.append(row)
                done.append((panel, s, row, img, truth, rm))
                write_gsf(
                    run.path(f"{fig_name}_{panel}.gsf"),
                    img,
                    rm.pitch_um,
                    title=f"{fig_name} ({panel})",
                    mask=rm.index < 0,
                )
                rec.log_image(f"image/{fig_name}/{panel}", img)
                run.summary["rows"] = rows
                run.write_summary()  # progress is kept if the run is interrupted later
            run.stage(f"figure {fig_name}.png")
            # one colour scale for every panel: the truth's range, the deflection drawn as height above
            # the floor (less the floor's rest deflection); overshoots beyond it are marked in their own
            # colours, not rescaled away
            offset = float(np.nanmedian([np.nanmedian(img - truth) for _, _, _, img, truth, _ in done]))
            lo, hi = truth_range_nm(done[0][4], 0.0)
            for ax, (panel, s, row, img, truth, rm) in zip(axes.ravel(), done):
                label = f"{s.freq_hz:g} Hz" if s.mode == "cav" else f"{s.v_mm_s:g} mm/s"
                image_axes(
                    ax,
                    img - offset,
                    rm.extent_um,
                    f"({panel}) {s.mode.upper()} {label}: step "
                    f"{row['step_height_nm']:.1f} nm, err {row['height_rms_error_nm']:.1f} nm",
                    vmin=lo,
                    vmax=hi,
                    mark_clipped=True,
                    label=f"height (nm; deflection - {offset:.2f} nm)",
                )
            for ax in axes.ravel()[len(specs) :]:
                ax.axis("off")
            fig.suptitle(title)
            fig.tight_layout()
            run.save_figure(fig, f"{fig_name}.png")

        if "fig15" in wanted:
            specs = [
                (chr(ord("a") + i), ImagingConfig(mode="cav", freq_hz=f, **base)) for i, f in enumerate(FIG15_CAV_HZ)
            ]
            # the paper's CLV images show the centre defect of lost tracking, i.e. they were not
            # corrected by an (effective) inversion: reproduce them unshaped (the twin's
            # inversion removes the defect; see scenarios/tracking.py)
            specs += [
                (chr(ord("g") + i), ImagingConfig(mode="clv", v_mm_s=v, shaping="none", **base))
                for i, v in enumerate(FIG15_CLV_MM_S)
            ]
            panels(specs, "fig15", f"Fig. 15: TGQ1, closed loop, {curves} curves, r = {a.radius_um:g} µm")
        if "fig17" in wanted:
            specs = [
                (chr(ord("a") + i), ImagingConfig(mode="cav", freq_hz=f, closed_loop=False, **base))
                for i, f in enumerate(FIG17_OPEN_HZ)
            ]
            panels(specs, "fig17", f"Fig. 17: TGQ1, CAV in open loop, {curves} curves")
        ringing = []
        if "fig16" in wanted:
            sample_hz = 1_000_000.0
            traces = {}
            for f in sorted(set(RINGING_HZ) | set(FIG16_HZ)):
                tr = ringing_trace(cfg, loop, f, a.radius_um, sample_hz, prog)
                traces[f] = tr
                ringing.append(
                    {
                        k: tr[k]
                        for k in (
                            "f_hz",
                            "ringing_hz",
                            "flight_fraction",
                            "spectral_peak_hz",
                            "peak_to_median_db",
                            "residual_rms_nm",
                            "edge_speed_mm_s",
                        )
                    }
                )
            run.summary["ringing"] = ringing
            run.summary["lever_f0_hz"] = cfg.lever.f0_hz
            run.summary["alias_at_20khz_hz"] = alias_frequency_hz(cfg.lever.f0_hz, cfg.physics.fs_hz)
            fig, axes = plt.subplots(len(FIG16_HZ), 1, figsize=(10, 3.4 * len(FIG16_HZ)), squeeze=False)
            for ax, f in zip(axes[:, 0], FIG16_HZ):
                tr = traces[f]
                t, d, outer = tr["t_s"], tr["defl_nm"], tr["outer"]
                # a window around the last step-up crossing in the outer revolution
                half = cfg.sample.height_nm / 2  # up-steps: the topography crosses half the step height
                jumps = np.nonzero((tr["topo_nm"][:-1] < half) & (tr["topo_nm"][1:] >= half))[0]
                jumps = jumps[outer[jumps]]
                k = int(jumps[-1]) if len(jumps) else int(np.argmax(outer))
                w = int(round(sample_hz * (0.6e-3 if f > 20 else 6e-3)))
                sl = slice(max(0, k - w // 4), min(len(t), k + w))
                ax.plot((t[sl] - t[k]) * 1e3, d[sl], lw=0.8, label="deflection, 1 MHz")
                step = int(round(sample_hz / cfg.physics.fs_hz))
                sub = slice(sl.start - sl.start % step, sl.stop, step)
                ax.plot(
                    (t[sub] - t[k]) * 1e3,
                    d[sub],
                    "o-",
                    ms=3,
                    lw=0.8,
                    label=f"as sampled at {cfg.physics.fs_hz / 1e3:g} kHz",
                )
                ax.plot(
                    (t[sl] - t[k]) * 1e3,
                    tr["topo_nm"][sl] + np.median(d[outer] - tr["topo_nm"][outer]),
                    "--",
                    color="0.5",
                    lw=0.8,
                    label="topography under the tip (+ preload)",
                )
                ring = (
                    "no lift-off"
                    if not math.isfinite(tr["ringing_hz"])
                    else f"free-flight ringing {tr['ringing_hz'] / 1e3:.2f} kHz, tip off the surface {100 * tr['flight_fraction']:.0f} %"
                )
                ax.set_title(
                    f"CAV {f:g} Hz, outer edge ({tr['edge_speed_mm_s']:.2f} mm/s): {ring}; "
                    f"residual {tr['residual_rms_nm']:.2f} nm rms",
                    fontsize=9,
                )
                lo, hi = np.min(d[sl]), np.max(d[sl])
                ax.set_ylim(min(lo, 15.0) - 2, max(hi, 45.0) + 2)
                ax.set_xlabel("time from the step (ms)")
                ax.set_ylabel("deflection (nm)")
                ax.legend(fontsize=8)
                ax.grid(alpha=0.3)
                rec.log_scalars(f"probe/fig16/{f:g}hz/deflection", t[sl] - t[sl][0], d[sl])
            fig.suptitle(
                f"Fig. 16: lever ringing after steps (f0 = {cfg.lever.f0_hz / 1e3:g} kHz; at "
                f"{cfg.physics.fs_hz / 1e3:g} kHz it aliases to "
                f"{run.summary['alias_at_20khz_hz'] / 1e3:g} kHz)"
            )
            fig.tight_layout()
            run.save_figure(fig, "fig16.png")
        run.summary["rows"] = rows
        run.summary["curves"] = curves
        run.summary["radius_um"] = a.radius_um
        from twin.io.atomic import atomic_write_bytes

        atomic_write_bytes(run.path("metrics.md"), metrics_table(rows, ringing, cfg).encode())
        run.finish(f"{len(rows)} images, {len(ringing)} ringing traces, {curves} curves")
    return 0


def metrics_table(rows, ringing, cfg) -> str:
    def f(v, fmt):
        return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)

    lines = [
        "| figure | scan | loop | step height (nm) | period (µm) | rms error (nm) | centre error (nm) | "
        "centre position error (nm) | SSIM | t_total (s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        scan = f"CAV {r['freq_hz']:g} Hz" if r["mode"] == "cav" else f"CLV {r['v_mm_s']:g} mm/s"
        lines.append(
            f"| {r['figure'][3:]} ({r['panel']}) | {scan} | {'closed' if r['closed_loop'] else 'open'} | "
            f"{f(r['step_height_nm'], '.2f')} | {f(r['period_um'], '.3f')} | {f(r['height_rms_error_nm'], '.2f')} | "
            f"{f(r['centre_error_nm'], '.2f')} | {f(r.get('centre_position_error_nm'), '.1f')} | "
            f"{f(r['ssim'], '.3f')} | {f(r['t_total_s'], '.2f')} |"
        )
    if ringing:
        lines += [
            "",
            f"| CAV speed | outer-edge speed (mm/s) | tip off surface | free-flight ringing (kHz) | "
            f"vs f0 = {cfg.lever.f0_hz / 1e3:g} kHz | spectral peak of residual (kHz) | residual (nm rms) |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in ringing:
            fr = r["ringing_hz"]
            lines.append(
                f"| {r['f_hz']:g} Hz | {r['edge_speed_mm_s']:.2f} | {100 * r['flight_fraction']:.1f} % | "
                f"{f(fr / 1e3, '.2f')} | "
                f"{f(100 * (fr / cfg.lever.f0_hz - 1), '+.1f')} % | {r['spectral_peak_hz'] / 1e3:.1f} | "
                f"{r['residual_rms_nm']:.3f} |"
            )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
