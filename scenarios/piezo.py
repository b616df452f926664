"""The piezo as it is: hysteresis under voltage vs charge drive, creep, thermal drift, and what
the paper did about them (Secs. I, III, VI).

The tube's drive chain (twin.model.drive: a Prandtl-Ishlinskii hysteresis operator, a
logarithmic creep bank, the tube's own drift; twin.model.drift for the sample's) is switched on
here, whatever the stage's defaults, with the sourced values of scanner.* (afm-twin params);
every experiment compares the drives or the loops on the same stage:

(a) loops: a 1 Hz triangular drive at full range and at the paper's 12 %, open loop, voltage
    and charge drive (creep off: the loop is the hysteresis);
(b) creep: a 6 µm drive step held 100 s (--quick 10 s), open loop against closed loop (the
    integrator removes it);
(c) Fig. 17 again: open-loop CAV at 5 / 30 / 90 Hz under charge drive, voltage drive and voltage
    drive with the inverse-hysteresis feed-forward (imaging.compensation = hysteresis); and both
    drives again without the x-y coupling (scanner.coupling_db = -200 dB), which in open loop
    distorts the image as much as the voltage drive's hysteresis does;
(d) the raster's trace/retrace offset, open vs closed loop, voltage drive against the linear tube;
(e) Fig. 15 (a), (c): closed loop (PPF + integral) at 5 and 30 Hz under voltage drive against the
    linear tube;
(f) drift: the CAV 5 Hz image with scanner.drift_nm_per_min = 2 against none, raw and after
    plane levelling.

Writes summary.json (loop_width_percent, loop_width_percent_at_12, creep_percent_per_decade,
drift_nm_per_min, rows), loops.png (the loops and the creep step) and recording.rrd.

    python scenarios/piezo.py            # 512-curve images (~3 min on 2 cores)
    python scenarios/piezo.py --quick    # 32-curve images, 10 s creep step (~40 s)
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from controllers.loops import ControllerSection
from twin.app.scenario import Scenario
from twin.core.config import apply_overrides, to_dict
from twin.imaging import ImagingConfig, form_images, image_quality_summary, run_scan
from twin.model.piezo import loop_width_percent

#: what this scenario switches on before the user's --config and --set (the stage's defaults have them on too)
PIEZO_ON = {"scanner.hysteresis": True, "scanner.creep": True}
#: (c) the open-loop CAV speeds of the paper's Fig. 17
FIG17_HZ = (5.0, 30.0, 90.0)
#: (c) "without the x-y coupling": the lowest scanner.coupling_db allowed (a ratio of 1e-10)
NO_COUPLING_DB = -200.0
#: (e) the closed-loop CAV speeds of the paper's Fig. 15 (a), (c)
FIG15_HZ = (5.0, 30.0)
#: (f) the drift rate tried (nm/min): inside the 1-5 nm/min of ambient AFMs (scanner.drift_nm_per_min)
DRIFT_TRIED_NM_PER_MIN = 2.0
#: (a) the paper's excursion: 12 % of the lateral range
PAPER_EXCURSION = 0.12
#: (b) the creep plot starts here (s): the open loop's 570 Hz ringing after the step decays with
#: 1 / (zeta omega_n) = 62 ms, so it is gone by then
CREEP_PLOT_FROM_S = 0.5


def open_loop(cfg):
    from controllers.loops import LoopConfig

    loop = LoopConfig()
    loop.mode = "open"
    return loop


def scanner_run(cfg, loop, ref_um, desc: str, show: bool):
    """The scanner tier's loop over ``ref_um`` (n, 2) from rest at 0 (twin.sim.runner)."""
    from controllers.discrete import DiscreteController
    from twin.model.stage import Stage
    from twin.sim.runner import Runner

    return Runner(Stage(cfg), DiscreteController(loop, cfg.physics.fs_hz), show_progress=show).run(
        ref_um, start_xy_um=np.zeros(2), desc=desc
    )


def triangle(n_cycles: float, f_hz: float, amp: float, fs: float) -> np.ndarray:
    """A triangle from 0 to ``amp``, then between ``-amp`` and ``amp`` (one value per tick)."""
    t = np.arange(int(round(n_cycles / f_hz * fs))) / fs
    phase = (t * f_hz + 0.75) % 1.0  # starts at 0, rising
    return amp * (4 * np.abs(phase - 0.5) - 1)


def loops(cfg, show: bool):
    """(a) the loops: x position against drive voltage, per drive and excursion."""
    fs = cfg.physics.fs_hz
    full_v = cfg.scanner.range_um / 2 / cfg.scanner.x.gain_um_per_v
    out, traces = {}, {}
    for drive in ("voltage", "charge"):
        c = apply_overrides(cfg, {"scanner.drive": drive, "scanner.creep": False})
        for name, amp in (("full", full_v), ("12", PAPER_EXCURSION * full_v)):
            u = triangle(1.25, 1.0, amp, fs)
            ref = np.column_stack([u, np.zeros_like(u)]) * cfg.scanner.x.gain_um_per_v
            res = scanner_run(c, open_loop(c), ref, f"(a) loop, {drive} drive, {name}", show)
            cycle = slice(int(0.25 * fs), None)  # one whole cycle after the first rise
            x = res.true_um[cycle, 0]
            out[(drive, name)] = loop_width_percent(np.asarray(res.u_v[cycle, 0], float), x)
            traces[(drive, name)] = (np.asarray(res.u_v[cycle, 0], float), x)
    return out, traces


def creep_step(cfg, hold_s: float, show: bool):
    """(b) a 6 µm step held ``hold_s``: open loop (the log law) against closed loop."""
    fs = cfg.physics.fs_hz
    n = int(round(hold_s * fs))
    ref = np.zeros((n, 2))
    ref[1:, 0] = PAPER_EXCURSION / 2 * cfg.scanner.range_um  # +6 µm: the paper's half-excursion
    c = apply_overrides(cfg, {"scanner.hysteresis": False})
    res = {}
    for mode in ("open", "closed"):
        loop = ControllerSection().controller if mode == "closed" else open_loop(c)
        res[mode] = scanner_run(c, loop, ref, f"(b) creep step, {mode} loop", show).true_um[:, 0]
    t = (np.arange(n) - 1) / fs
    t0 = 1.0  # fit the log law between 1 s and the end of the hold
    k0, k1 = int(round(t0 * fs)) + 1, n - 1
    x = res["open"]
    # x(t) = x0 (1 + gamma L(t)), L = log10(t / t0): from x(t1) / x(t0) = r, gamma = (r - 1) / (L1 - r L0)
    r = x[k1] / x[k0]
    L0, L1 = (np.log10(t[k] / cfg.scanner.creep_t0_s) for k in (k0, k1))
    gamma = (r - 1) / (L1 - r * L0)
    closed_drift_nm = float(res["closed"][k1] - res["closed"][k0]) * 1e3
    open_drift_nm = float(x[k1] - x[k0]) * 1e3
    return 100 * gamma, open_drift_nm, closed_drift_nm, (t, res)


def image_row(cfg, s: ImagingConfig, show: bool, experiment: str, **labels) -> dict:
    """One image: rms error and SSIM of the planned-position image after plane levelling (the
    imaging metrics), and its rms error unlevelled."""
    traj, run, acq, info = run_scan(cfg, ControllerSection().controller, s, show_progress=show)
    images, _, truth = form_images(acq, traj, cfg)
    q = image_quality_summary({"planned": images["planned"]}, truth, traj.pitch_um, cfg)["planned"]
    return {
        "experiment": experiment,
        **labels,
        "mode": s.mode,
        "freq_hz": s.freq_hz,
        "closed_loop": s.closed_loop,
        "height_rms_error_nm": q.get("height_rms_error_nm"),
        "ssim": q.get("ssim"),
        "unlevelled_height_rms_error_nm": q.get("unlevelled_height_rms_error_nm"),
        "loop_solves": run.drive_iterations,
        "t_total_s": traj.t_total_s,
    }


def trace_retrace_offset_nm(cfg, closed: bool, curves: int, show: bool) -> float:
    """(d) the raster's trace/retrace offset: the mean x lag of the tip behind the plan on trace
    lines minus that on retrace lines, over the lines' middle half (nm)."""
    from twin.imaging.stages import plan_scan

    s = ImagingConfig(mode="raster", freq_hz=5.0, curves=curves, closed_loop=closed)
    plan = plan_scan(cfg, ControllerSection().controller, s)
    ref = np.asarray(plan.cmd_um)
    res = scanner_run(cfg, plan.loop, ref, f"(d) raster, {'closed' if closed else 'open'} loop", show)
    planned = np.column_stack([plan.traj.x_um, plan.traj.y_um])[: len(res.true_um)]
    vx = np.gradient(planned[:, 0])
    mid = np.abs(planned[:, 0]) < 0.5 * np.max(np.abs(planned[:, 0]))
    lag = res.true_um[:, 0] - planned[:, 0]
    return float(np.mean(lag[mid & (vx > 0)]) - np.mean(lag[mid & (vx < 0)])) * 1e3


def main(argv=None) -> int:
    sc = Scenario("piezo", __doc__)
    sc.parser.add_argument("--curves", type=int, default=None, help="curves per image (default 512; --quick 32)")
    with sc.start(argv) as run:
        from twin.core.parameters import StageConfig

        cfg = run.stage_config(apply_overrides(StageConfig(), PIEZO_ON))
        run.check_overrides_used(cfg)
        show = run.progress_enabled
        curves = run.args.curves or (32 if run.args.quick else 512)
        hold_s = 10.0 if run.args.quick else 100.0
        run.recorder.log_config({"stage": to_dict(cfg), "curves": curves, "creep_hold_s": hold_s})
        rows = []

        run.stage("(a) hysteresis loops: voltage and charge drive, full range and 12 %")
        widths, traces = loops(cfg, show)
        for (drive, name), w in widths.items():
            rows.append(
                {
                    "experiment": "a",
                    "drive": drive,
                    "excursion": "full" if name == "full" else "12 %",
                    "loop_width_percent": w,
                }
            )
        run.summary["loop_width_percent"] = {d: widths[(d, "full")] for d in ("voltage", "charge")}
        run.summary["loop_width_percent_at_12"] = {d: widths[(d, "12")] for d in ("voltage", "charge")}

        run.stage(f"(b) creep after a step, held {hold_s:g} s")
        gamma_pct, open_nm, closed_nm, creep_trace = creep_step(cfg, hold_s, show)
        run.summary["creep_percent_per_decade"] = gamma_pct
        rows.append(
            {
                "experiment": "b",
                "hold_s": hold_s,
                "creep_percent_per_decade": gamma_pct,
                "open_loop_creep_nm": open_nm,
                "closed_loop_creep_nm": closed_nm,
            }
        )
        run.summary["rows"] = rows
        run.write_summary()

        variants = (("charge", "none", None), ("voltage", "none", None), ("voltage", "hysteresis", None))
        variants += (("charge", "none", NO_COUPLING_DB), ("voltage", "none", NO_COUPLING_DB))
        for f in FIG17_HZ:
            for drive, comp, coupling in variants:
                c = apply_overrides(cfg, {"scanner.drive": drive})
                if coupling is not None:
                    c = apply_overrides(c, {"scanner.coupling_db": coupling})
                run.stage(
                    f"(c) open-loop image, {f:g} Hz, {drive} drive"
                    + (", inverse hysteresis" if comp != "none" else "")
                    + (", no x-y coupling" if coupling is not None else "")
                )
                s = ImagingConfig(mode="cav", freq_hz=f, curves=curves, closed_loop=False, compensation=comp)
                labels = {"drive": drive, "compensation": comp, "coupling_db": c.scanner.coupling_db}
                rows.append(image_row(c, s, show, "c", **labels))
        for closed in (False, True):
            run.stage(f"(d) trace and retrace, {'closed' if closed else 'open'} loop")
            lin = apply_overrides(cfg, {"scanner.hysteresis": False, "scanner.creep": False})
            volt = apply_overrides(cfg, {"scanner.drive": "voltage"})
            rows.append(
                {
                    "experiment": "d",
                    "closed_loop": closed,
                    "trace_retrace_offset_nm": trace_retrace_offset_nm(volt, closed, curves, show),
                    "linear_tube_offset_nm": trace_retrace_offset_nm(lin, closed, curves, show),
                }
            )
        for f in FIG15_HZ:
            run.stage(f"(e) closed-loop images, {f:g} Hz: linear tube and voltage drive")
            s = ImagingConfig(mode="cav", freq_hz=f, curves=curves)
            lin = apply_overrides(cfg, {"scanner.hysteresis": False, "scanner.creep": False})
            rows.append(image_row(lin, s, show, "e", drive="linear"))
            rows.append(image_row(apply_overrides(cfg, {"scanner.drive": "voltage"}), s, show, "e", drive="voltage"))
        run.summary["rows"] = rows
        run.write_summary()

        s = ImagingConfig(mode="cav", freq_hz=5.0, curves=curves)
        run.summary["drift_nm_per_min"] = DRIFT_TRIED_NM_PER_MIN
        for rate in (0.0, DRIFT_TRIED_NM_PER_MIN):
            run.stage(f"(f) a 5 Hz image, thermal drift {rate:g} nm/min")
            rows.append(
                image_row(
                    apply_overrides(cfg, {"scanner.drift_nm_per_min": rate}),
                    s,
                    show,
                    "f",
                    drive=cfg.scanner.drive,
                    drift_nm_per_min=rate,
                )
            )
        run.summary["rows"] = rows
        run.stage("figures")
        run.save_figure(figure(traces, creep_trace, widths), "loops.png")
        v, ch = run.summary["loop_width_percent"]["voltage"], run.summary["loop_width_percent"]["charge"]
        run.finish(
            f"loop width {v:.2f} % (voltage) / {ch:.2f} % (charge) at full range, "
            f"{widths[('voltage', '12')]:.2f} / {widths[('charge', '12')]:.3f} % at 12 %; creep "
            f"{gamma_pct:.2f} %/decade open loop, {closed_nm:.2g} nm closed loop"
        )
    return 0


def figure(traces, creep_trace, widths):
    """The loops (voltage vs charge, major and minor) and the creep step (open vs closed loop)."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    for ax, name, title in ((axes[0], "full", "full range"), (axes[1], "12", "12 % of the range")):
        for drive, colour in (("voltage", "tab:red"), ("charge", "tab:blue")):
            u, x = traces[(drive, name)]
            ax.plot(u, x, color=colour, lw=1, label=f"{drive} drive: loop width {widths[(drive, name)]:.2f} %")
        ax.set_xlabel("drive voltage (V)")
        ax.set_ylabel("x position (µm)")
        ax.set_title(f"(a) 1 Hz triangle, open loop, {title}")
        ax.legend(loc="upper left", fontsize=8)
    t, res = creep_trace
    keep = t >= CREEP_PLOT_FROM_S
    for mode, colour in (("open", "tab:red"), ("closed", "tab:green")):
        axes[2].semilogx(t[keep], res[mode][keep] * 1e3, color=colour, lw=1, label=f"{mode} loop")
    axes[2].set_xlabel("time after the step (s)")
    axes[2].set_ylabel("x position (nm)")
    axes[2].set_title(f"(b) 6 µm step: creep (from {CREEP_PLOT_FROM_S:g} s, the tube's ringing gone)")
    axes[2].legend(fontsize=8)
    fig.tight_layout()
    return fig


if __name__ == "__main__":
    raise SystemExit(main())
