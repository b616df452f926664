"""Calibrate the twin to your stage from an identification record, and check it.

Reads one or more open-loop identification records (CSV with the header
t_s,drive_x_v,drive_y_v,sensor_x_um,sensor_y_um, or NPZ / HDF5 with arrays of those names;
see twin/io/records.py), refuses a record that cannot be calibrated from (too short, NaNs,
saturated, correlated drives, coherence too low, a sample rate too low for the resonance),
then runs the paper's experiment on it: the H1 estimate with Welch averaging and coherence,
a second-order subspace fit refined by nonlinear least squares, mapped onto the twin's
parameters (f_n, zeta, gain, IO delay per axis, the x<->y coupling, the sensor noise) and
refined in them (twin/ident/refinement.py).

The calibrated twin is then built and the record's own drives are played into it (MuJoCo,
open loop); its FRF is compared with the record's over the coherent band.

A quasi-static record among them (slow drives: at least 90 % of their power below
calib.quasi_static_hz = 10 Hz, e.g. a 1 Hz triangle and then a step held for seconds) gives
the piezo's hysteresis and creep instead (twin/ident/quasi_static.py): the twin's
Prandtl-Ishlinskii loop matched to the record's last full cycle, and its creep bank fitted to
the held step. Without one they are reported as not identified; --set calib.quasi_static=required
refuses such a run, --set calib.quasi_static=off ignores the quasi-static records.

Writes calibrated.toml (a --config file, every value with its provenance "calibrated from
FILE"), bode.png (record, fit, calibrated twin, coherence), loops.png (with a quasi-static
record: its loop and the calibrated twin's), summary.json and recording.rrd into --out. One drive at a time (a record per axis, --record twice) or both drives excited
at once with independent signals are both accepted. --config gives the base configuration
(e.g. your sensor's bandwidth, which a record cannot identify).

Examples:
    python scenarios/calibrate.py --record examples/stage_record.csv --set ident.resolution_hz=1
    python scenarios/calibrate.py --record x_axis.csv --record y_axis.csv
    python scenarios/imaging.py --config runs/calibrate/calibrated.toml
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from twin.app.scenario import Scenario
from twin.core.config import to_dict
from twin.ident.plots import bode_png, label_bode_column
from twin.ident.calibrate import calibrate
from twin.ident.calibrated_toml import calibration_toml
from twin.ident.calibration_settings import CalibrationSection
from twin.ident.record_checks import fit_band
from twin.ident.verification import verify, verify_loops
from twin.io.atomic import atomic_write_bytes
from twin.io.records import read_record


def bode_figure(calibration, checks):
    """Per axis: the record's FRF, the fit and the calibrated twin's FRF, and the coherence."""
    axes_ = sorted(calibration.axes)
    fig, axs = plt.subplots(
        3,
        len(axes_),
        figsize=(6 * len(axes_), 9),
        squeeze=False,
        sharex=True,
        gridspec_kw={"height_ratios": [3, 3, 1.3]},
    )
    for c, ax in enumerate(axes_):
        a, v = calibration.axes[ax], checks[ax]
        d = a.frf
        f = d.f_hz
        lo, hi = fit_band(calibration.settings.ident, calibration.config.physics.fs_hz)
        band = (f >= lo) & (f <= hi)
        Hfit = a.fit.frequency_response(f)[:, 0, 0]
        am, ap, ac = axs[0, c], axs[1, c], axs[2, c]
        for H, lab, kw in (
            (d.H[:, 0, 0], "record (H1, Welch)", dict(color="0.55", lw=0.8)),
            (Hfit, f"fit, order {a.fit.order}", dict(color="C0", lw=1.3)),
            (v.twin_H, "calibrated twin (MuJoCo, record's drives)", dict(color="C1", lw=1.0, ls="--")),
        ):
            am.semilogx(f[band], 20 * np.log10(np.abs(H[band])), label=lab, **kw)
            ap.semilogx(f[band], np.degrees(np.unwrap(np.angle(H[band]))), **kw)
        ac.semilogx(f[band], d.coherence[band, 0, 0], color="C2", lw=0.8)
        ac.axhline(calibration.settings.calib.coherence_min, color="C3", lw=0.6, ls=":")
        for x_ in (am, ap, ac):
            x_.axvline(v.check_hi_hz, color="k", lw=0.6, ls=":")
            x_.grid(True, which="both", alpha=0.3)
        am.set_title(
            f"{ax}: f_n {a.f_n_hz:.2f} Hz, ζ {a.zeta:.5f}, gain {a.gain_um_per_v:.4f} µm/V, "
            f"IO delay {a.io_delay_us:.1f} µs\ntwin vs record up to {v.check_hi_hz:.0f} Hz: "
            f"{v.max_mag_db_to_check:.2f} dB, {v.max_phase_deg_to_check:.1f}°",
            fontsize=9,
        )
        label_bode_column(am, ap, ac)
    fig.suptitle(
        "Calibration: the record, the fit and the calibrated twin (the fitted band; dotted: 1.5 f_n)", fontsize=10
    )
    fig.tight_layout()
    return fig


def loops_figure(loops):
    """Per axis with a quasi-static record: the record's loop and the calibrated twin's (sensor vs drive)."""
    axes_ = sorted(loops)
    fig, axs = plt.subplots(1, len(axes_), figsize=(5.5 * len(axes_), 4.5), squeeze=False)
    for c, ax in enumerate(axes_):
        v, a = loops[ax], axs[0, c]
        a.plot(v.drive_v, v.record_um, color="0.55", lw=0.8, label=f"record ({v.record_loop_width_percent:.2f} %)")
        a.plot(
            v.drive_v,
            v.twin_um,
            color="C1",
            lw=1.0,
            ls="--",
            label=f"calibrated twin ({v.twin_loop_width_percent:.2f} %)",
        )
        a.set_xlabel(f"drive {ax} (V)")
        a.set_ylabel(f"sensor {ax} (µm)")
        a.set_title(f"{ax}: {v.source}", fontsize=9)
        a.grid(True, alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("Hysteresis: the record's loop and the calibrated twin's (MuJoCo, the record's drives)", fontsize=10)
    fig.tight_layout()
    return fig


def record_to_rerun(rec, calibration, checks, record_s: float):
    """The first ``record_s`` of each record on sim_time, and the Bode data per axis."""
    t_off = 0.0
    for r in calibration.records:
        k = min(r.n_samples, int(round(record_s * r.fs_hz)) + 1)
        t = r.t_s[:k] - r.t_s[0] + t_off
        for j, ax in enumerate(("x", "y")):
            rec.log_scalars(f"record/drive/{ax}", t, r.drive_v[:k, j])
            rec.log_scalars(f"record/sensor/{ax}", t, r.sensor_um[:k, j])
        t_off = float(t[-1]) + 1.0 / r.fs_hz
    for ax, a in calibration.axes.items():
        f = a.frf.f_hz
        rec.log_bode(
            ax,
            f,
            {
                "record": a.frf.H[:, 0, 0],
                "fit": a.fit.frequency_response(f)[:, 0, 0],
                "calibrated twin": checks[ax].twin_H,
            },
            figure=bode_png,
        )
        rec.log_frequency_series(f"frf/{ax}/coherence", f, a.frf.coherence[:, 0, 0])


def calibration_summary(cal, checks, loops, settings, scene: str, toml_name: str) -> dict:
    """The summary.json entries of the calibration: per axis, then the whole."""
    out = {
        ax: {
            **a.parameters(),
            "from_subspace_fit": a.subspace,
            "delay_us": a.delay_us,
            "source": a.source,
            "coherent_fraction": a.coherent_fraction,
            "fit_error": a.fit.fit_error,
            "verification": checks[ax].to_summary(),
        }
        for ax, a in cal.axes.items()
    }
    out.update(
        {
            "scene": scene,
            "calibrated": cal.values,
            "provenance": cal.provenance,
            "not_calibrated": [f"scanner.{ax}" for ax in ("x", "y") if ax not in cal.axes],
            "coupling_db_by_direction": cal.coupling_db,
            "sensor_noise_nm_rms": cal.noise_nm_rms,
            "config_file": toml_name,
            "settings": to_dict(settings),
            "quasi_static_records": [r.source for r in cal.quasi_static_records],
            "hysteresis_loop_width_percent": {ax: v.to_summary() for ax, v in sorted(loops.items())},
            "creep_gamma_per_decade": {ax: a.fit.creep_gamma_per_decade for ax, a in sorted(cal.quasi_static.items())},
            "quasi_static_fit": {
                ax: {
                    "gain_um_per_v": a.fit.gain_um_per_v,
                    "loop_width_percent_at_full_range": a.fit.loop_width_percent,
                    "residual_nm_rms": a.fit.residual_nm_rms,
                    "hold_s": a.hold_s,
                    "source": a.source,
                }
                for ax, a in sorted(cal.quasi_static.items())
            },
            "not_identified": cal.not_identified,
        }
    )
    return out


def final_line(cal, checks, loops, toml_name: str) -> str:
    """The run's last line: each axis' values and checks, each loop, what was not identified."""
    parts = [
        f"{ax} {a.f_n_hz:.2f} Hz ζ {a.zeta:.5f} {a.gain_um_per_v:.4f} µm/V "
        f"(twin vs record ≤ {checks[ax].max_mag_db_to_check:.2f} dB / "
        f"{checks[ax].max_phase_deg_to_check:.1f}° to {checks[ax].check_hi_hz:.0f} Hz, static gain "
        f"{checks[ax].low_frequency_gain_error_percent:+.2f} %)"
        for ax, a in sorted(cal.axes.items())
    ]
    parts += [
        f"{ax} loop {v.record_loop_width_percent:.2f} % (twin {v.twin_loop_width_percent:.2f} %)"
        for ax, v in sorted(loops.items())
    ]
    if cal.not_identified:
        parts.append("not identified: " + ", ".join(cal.not_identified))
    return "; ".join(parts) + f"; written {toml_name}"


def main(argv=None) -> int:
    sc = Scenario("calibrate", __doc__)
    sc.parser.add_argument(
        "--record",
        metavar="FILE",
        action="append",
        required=True,
        help="identification record (.csv, .npz, .h5[:/group]); give it twice for one record per axis",
    )
    sc.parser.add_argument(
        "--scene",
        choices=["scanner", "lever"],
        default="scanner",
        help="the stage's MJCF scene the calibrated twin is checked on (default scanner)",
    )
    sc.parser.add_argument(
        "--record-s", type=float, default=2.0, help="seconds of each record written to the recording (default 2)"
    )
    with sc.start(argv) as run:
        args = run.args
        base = run.stage_config()
        settings = run.config_for(CalibrationSection())
        run.check_overrides_used(base, settings)
        if args.quick:
            settings.ident = settings.ident.quick()
        records = [read_record(p) for p in args.record]  # refused here, before anything runs
        run.summary["records"] = [
            {"file": r.source, "fs_hz": r.fs_hz, "duration_s": r.duration_s, "n_samples": r.n_samples} for r in records
        ]
        run.stage(f"fitting the twin to {len(records)} record(s)")
        cal = calibrate(records, base, settings)

        def bar(total, desc, unit="tick"):
            return run.progress(total, desc, unit)

        checks = verify(cal, scene=args.scene, seed=args.seed, progress_factory=bar)
        loops = verify_loops(cal, scene=args.scene, seed=args.seed, progress_factory=bar)
        toml_path = run.path("calibrated.toml")
        atomic_write_bytes(toml_path, calibration_toml(cal).encode())
        run.summary.update(calibration_summary(cal, checks, loops, settings, args.scene, toml_path.name))
        run.stage("figures and recording")
        run.save_figure(bode_figure(cal, checks), "bode.png")
        if loops:
            run.save_figure(loops_figure(loops), "loops.png")
        rec = run.recorder
        rec.log_config({"calibrated": to_dict(cal.config), "settings": to_dict(settings)})
        record_to_rerun(rec, cal, checks, args.record_s)
        run.finish(final_line(cal, checks, loops, toml_path.name))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
