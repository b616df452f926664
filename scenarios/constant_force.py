"""Constant height against constant force on TGQ1 across CAV speeds, the z loop's bandwidth as a parameter.

The paper images at constant height: z is held and the image is the lever's deflection. Most
contact-mode users run constant force: a z loop (controllers.z_loop: PI on the deflection
error, with a notch at the tube's z mode) holds the deflection at z.setpoint_nm and the image
is the height the z actuator moved. This scenario runs both on the same scans, one row per
feedback x CAV frequency x z bandwidth, and reports per row:

* the image's step height and period (the height image in constant force, the deflection image
  at constant height), its rms error against the tip-convolved truth, SSIM;
* the error image's rms (deflection - set-point; constant force only);
* the peak tip force (k d) and where the tip left the surface (lift-offs, how many after
  down-steps: parachuting), twin.imaging.force_metrics;
* the edges' 10-90 % rise at up-steps (time, distance travelled, in pixels) against the z
  loop's closed-loop bandwidth: a first-order loop rises in 0.35 / f_bw, so above the speed
  v* = pixel pitch * f_bw / 0.35 an edge takes more than one pixel.

Outputs in --out: constant_force.png (the images of every speed), constant_force_rows.png
(error rms and rise against speed), summary.json (rows, the z designs), recording.rrd.

Examples:
    python scenarios/constant_force.py                              # r = 6 µm, 512 curves, 5/30/90 Hz
    python scenarios/constant_force.py --freqs-hz 5 --z-bandwidth-hz 0,300,80
    python scenarios/constant_force.py --quick --out /tmp/cf
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import numpy as np

from controllers.loops import ControllerSection
from controllers.z_loop import ZLoopConfig, ZLoopSection, design_z_loop
from twin.app.scenario import Scenario, number_list
from twin.core.config import help_text, to_dict
from twin.imaging import (
    ImagingSection,
    ImagingConfig,
    form_images,
    frame_samples,
    image_quality_summary,
    run_scan,
    signal_image,
)
from twin.imaging.force_metrics import contact_loss, edge_rise, tip_record

#: a first-order loop's 10-90 % rise time is this over its bandwidth
RISE_PER_BANDWIDTH = math.log(9) / (2 * math.pi)


def one_row(cfg, loop, s: ImagingConfig, z, progress_enabled: bool) -> tuple[dict, dict]:
    """One scan: its row for the table and what the figure needs."""
    traj, res, acq, info = run_scan(cfg, loop, s, show_progress=progress_enabled, z=z)
    force = s.feedback == "constant-force"
    signal = "height" if force else "deflection"
    images, rmaps, truth = form_images(acq, traj, cfg, reconstruction=s.reconstruction, signal=signal)
    q = image_quality_summary(images, truth, traj.pixel_pitch_um, cfg)["planned"]
    frame = frame_samples(acq, traj.lead_in_s)
    rec = tip_record(frame, cfg)
    row = {
        "feedback": s.feedback,
        "freq_hz": s.freq_hz,
        "image_signal": signal,
        **{k: q.get(k, float("nan")) for k in ("step_height_nm", "period_um", "height_rms_error_nm", "ssim")},
        "peak_force_nN": float(np.max(rec.force_nN)),
        "mean_force_nN": float(np.mean(rec.force_nN)),
        **contact_loss(rec),
        **edge_rise(rec, traj.pixel_pitch_um),
        "pixel_pitch_um": traj.pixel_pitch_um,
        "t_total_s": traj.t_total_s,
        "wall_s": info.get("wall_s"),
        "lever_stepping_used": info.get("lever_stepping_used"),
    }
    err_img = None
    if force:
        err_img = signal_image(acq, traj, rmaps["planned"], "error", s.reconstruction)
        zl = info["z_loop"]
        row.update(
            error_rms_nm=float(np.sqrt(np.nanmean(err_img**2))),
            error_samples_rms_nm=float(np.sqrt(np.mean(frame.error_nm**2))),
            z_bandwidth_hz=zl["bandwidth_hz"],
            z_crossover_hz=zl["crossover_hz"],
        )
        v_star = traj.pixel_pitch_um * zl["bandwidth_hz"] / RISE_PER_BANDWIDTH  # µm/s
        row["predicted_rise_us"] = RISE_PER_BANDWIDTH / zl["bandwidth_hz"] * 1e6
        row["speed_for_one_pixel_rise_um_s"] = v_star
        row["outer_speed_um_s"] = 2 * math.pi * s.freq_hz * s.radius_um
    return row, {
        "image": images["planned"],
        "error": err_img,
        "extent": rmaps["planned"].extent_um,
        "truth": truth,
        "traj": traj,
        "acq": acq,
        "res": res,
    }


def figures(rows, shown, title):
    """The images of every row (deflection / height / error) and the rows against speed."""
    import matplotlib.pyplot as plt

    from twin.imaging.plots import image_axes

    cols = len(shown)
    fig, axes = plt.subplots(3, cols, figsize=(4.6 * cols, 12.5), squeeze=False)
    for j, (freq, parts) in enumerate(shown):
        ch, cf = parts.get("constant-height"), parts.get("constant-force")
        for i, (what, part) in enumerate((("deflection, constant height", ch), ("height, constant force", cf))):
            ax = axes[i, j]
            if part is None:
                ax.axis("off")
                continue
            row, data = part
            lo, hi = np.nanpercentile(data["image"], [0.5, 99.5])
            image_axes(
                ax,
                data["image"],
                data["extent"],
                f"{freq:g} Hz: {what}\nstep {row['step_height_nm']:.2f} nm, period {row['period_um']:.3f} µm",
                vmin=lo,
                vmax=hi,
                label="nm",
            )
        ax = axes[2, j]
        if cf is None:
            ax.axis("off")
            continue
        row, data = cf
        e = np.nanpercentile(np.abs(data["error"]), 99.5) or 1.0
        image_axes(
            ax,
            data["error"],
            data["extent"],
            f"{freq:g} Hz: error image, rms {row['error_rms_nm']:.2f} nm",
            cmap="coolwarm",
            vmin=-e,
            vmax=e,
            label="nm",
        )
    fig.suptitle(title)
    fig.tight_layout()

    fig2, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.8))
    force_rows = [r for r in rows if r["feedback"] == "constant-force"]
    for bw in sorted({round(r["z_bandwidth_hz"]) for r in force_rows}):
        rs = sorted([r for r in force_rows if round(r["z_bandwidth_hz"]) == bw], key=lambda r: r["freq_hz"])
        f = [r["freq_hz"] for r in rs]
        a1.plot(f, [r["error_rms_nm"] for r in rs], "o-", label=f"error image rms, f_bw {bw} Hz")
        a2.plot(f, [100 * r["edges_slower_than_a_pixel"] for r in rs], "o-", label=f"constant force, f_bw {bw} Hz")
    ch_rows = sorted([r for r in rows if r["feedback"] == "constant-height"], key=lambda r: r["freq_hz"])
    if ch_rows:
        a1.plot(
            [r["freq_hz"] for r in ch_rows],
            [r["step_height_nm"] / 10 for r in ch_rows],
            "k--",
            label="constant-height step / 10 (the target)",
        )
        a2.plot(
            [r["freq_hz"] for r in ch_rows],
            [100 * r["edges_slower_than_a_pixel"] for r in ch_rows],
            "ks--",
            label="constant height (the lever)",
        )
    a1.set_xscale("log")
    a1.set_xlabel("CAV frequency (Hz)")
    a1.set_ylabel("nm")
    a1.set_title("error image rms")
    a1.legend(fontsize=8)
    a2.set_xscale("log")
    a2.set_xlabel("CAV frequency (Hz)")
    a2.set_ylabel("up-steps whose 10-90 % rise exceeds a pixel (%)")
    a2.set_title("edge rise against the z loop's bandwidth")
    a2.legend(fontsize=8)
    fig2.tight_layout()
    return fig, fig2


def main(argv=None) -> int:
    sc = Scenario("constant_force", __doc__)
    p = sc.parser
    p.add_argument("--freqs-hz", default="5,30,90", help="CAV frequencies (Hz, comma separated; default %(default)s)")
    p.add_argument(
        "--z-bandwidth-hz",
        default="0,300",
        help="z loop crossovers to run (Hz, comma separated; 0 = the highest the margins allow; "
        "default %(default)s; " + help_text(ZLoopConfig, "bandwidth_hz", "--set z.bandwidth_hz alone") + ")",
    )
    p.add_argument("--curves", type=int, default=None, help=help_text(ImagingConfig, "curves", "curves per scan"))
    p.add_argument("--radius-um", type=float, default=None, help=help_text(ImagingConfig, "radius_um", "scan radius"))
    p.add_argument("--no-constant-height", action="store_true", help="skip the constant-height rows")
    with sc.start(argv) as run:
        a = run.args
        cfg = run.stage_config()
        loop = run.config_for(ControllerSection()).controller
        run.check_overrides_used(cfg, ControllerSection(), ImagingSection(), ZLoopSection(), free_sections=("pattern",))
        base = run.config_for(ImagingSection()).imaging
        z0 = run.config_for(ZLoopSection()).z.validate()
        base.mode = "cav"
        if a.quick:
            base.curves, base.radius_um = 24, 3.0
        if a.curves is not None:
            base.curves = a.curves
        if a.radius_um is not None:
            base.radius_um = a.radius_um
        freqs = number_list("--freqs-hz", "5,30" if a.quick and a.freqs_hz == "5,30,90" else a.freqs_hz, 1e-6)
        bandwidths = number_list("--z-bandwidth-hz", a.z_bandwidth_hz, 0.0)
        designs = {}
        for bw in bandwidths:  # every design before any scan: a bandwidth the margins refuse stops here
            z = type(z0)(**{**vars(z0), "bandwidth_hz": bw})
            designs[bw] = (z, design_z_loop(cfg, z).summary() if not z.controller else {})
        settings = []
        for f in freqs:
            if not a.no_constant_height:
                settings.append((f, "constant-height", None))
            settings.extend((f, "constant-force", bw) for bw in bandwidths)
        for f, fb, _ in settings:  # every scan checked before the first runs
            s = type(base)(**{**vars(base), "freq_hz": f, "feedback": fb})
            s.validate()
        run.summary.update(
            {
                "radius_um": base.radius_um,
                "curves": base.curves,
                "freqs_hz": freqs,
                "z_bandwidths_hz": bandwidths,
                "setpoint_nm": z0.setpoint_nm,
                "z_designs": {str(bw): d for bw, (_, d) in designs.items()},
            }
        )
        run.recorder.log_config({"stage": to_dict(cfg), "z": to_dict(z0), "imaging": to_dict(base)})
        rows, shown = [], {}
        for i, (f, fb, bw) in enumerate(settings, 1):
            run.stage(f"scan {i}/{len(settings)}: {fb}, {f:g} Hz" + (f", z bandwidth {bw:g} Hz" if bw else ""))
            s = type(base)(**{**vars(base), "freq_hz": f, "feedback": fb}).validate()
            z = designs[bw][0] if bw is not None else z0
            row, data = one_row(cfg, loop, s, z, run.progress_enabled)
            if bw is not None:
                row["z_bandwidth_setting_hz"] = bw
            rows.append(row)
            if fb == "constant-height" or bw == bandwidths[0]:
                shown.setdefault(f, {})[fb] = (row, data)
            prefix = f"{fb}/{f:g}Hz" + (f"/bw{bw:g}" if bw is not None else "")
            run.recorder.log_image(f"image/{prefix}/{row['image_signal']}", data["image"])
            if data["error"] is not None:
                run.recorder.log_image(f"image/{prefix}/error", data["error"])
            run.say(
                f"  {fb:15s} {f:6g} Hz"
                + (f" f_bw {row['z_bandwidth_hz']:6.0f} Hz" if bw is not None else " " * 15)
                + f": step {row['step_height_nm']:.2f} nm, period {row['period_um']:.3f} µm, "
                + (f"error rms {row['error_rms_nm']:.2f} nm, " if bw is not None else "")
                + f"peak force {row['peak_force_nN']:.2f} nN, lift-offs {row['lift_offs']} "
                f"({row['lift_offs_after_down_steps']} after down-steps), up-step rise {row['rise_distance_nm']:.0f} nm "
                f"= {row['rise_pixels']:.2f} px, {row['edges_slower_than_a_pixel'] * 100:.0f} % of {row['edges']} "
                f"slower than a pixel"
            )
        run.summary["rows"] = rows
        run.stage("figures")
        title = f"TGQ1, CAV, {base.curves} curves, r = {base.radius_um:g} µm, set-point {z0.setpoint_nm:g} nm"
        fig, fig2 = figures(rows, sorted(shown.items()), title)
        run.save_figure(fig, "constant_force.png")
        run.save_figure(fig2, "constant_force_rows.png")
        force_rows = [r for r in rows if r["feedback"] == "constant-force"]
        slow = min(force_rows, key=lambda r: r["freq_hz"]) if force_rows else None
        run.finish(
            f"{len(rows)} scans; slowest constant force ({slow['freq_hz']:g} Hz, f_bw "
            f"{slow['z_bandwidth_hz']:.0f} Hz): step {slow['step_height_nm']:.2f} nm, period "
            f"{slow['period_um']:.3f} µm, error rms {slow['error_rms_nm']:.2f} nm"
            if slow
            else f"{len(rows)} scans"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
