"""Scan methods on one stage: raster, CAV, CLV, Lissajous, cycloid and rosette imaging TGQ1.

One fair comparison (twin.imaging.comparison): the same tube scanner, the same PPF + integral
loop (with the input shaping each pattern allows) or the internal-model controller (feedback
only, for CAV, Lissajous and rosette), the same sample and the same metrics, at matched frame
time and resolution over the common square (side sqrt(2) R inscribed in the spirals' disc of
radius R = 6 µm; pixel pitch 23.5 nm). Frame times are those of the CAV spiral from the paper's
5 Hz (51 s) to beyond its 180 Hz (1.42 s).

Per row: method, controller, frame time, highest reference frequency, peak drive voltage,
tracking E_rms (sensor, nm and % of the scan size; and of the true position), image rms error
and SSIM against the tip-convolved truth (planned and measured positions), coverage (pixels
with a sample within half a pixel), step height and period. A pattern the stage cannot sample
at the controller rate, or an internal model without the margins, is a row whose ``status``
says why.

Outputs in --out: summary.json (``rows``, ``best_per_frame_time``), quality_vs_frame_time.png,
images.png (every method's image at the slowest, the second fastest and the fastest frame
time), recording.rrd (one tab per run:
trajectory, signals, live image and truth, as the imaging scenario).

Examples:
    python scenarios/scan_methods.py                        # paper size: 5 frame times
    python scenarios/scan_methods.py --quick                # R = 3 µm, 64 curves, 3 frame times
    python scenarios/scan_methods.py --methods cav,lissajous --cav-freqs-hz 30,180
    python scenarios/scan_methods.py --set bench.reconstruction=linear
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from controllers.internal_model import InternalModelSection
from controllers.loops import ControllerSection
from twin.app.scenario import Scenario
from twin.core.config import help_text, to_dict
from twin.core.errors import ConfigError
from twin.model.samples import sample_name
from twin.imaging import check_imaging_extras, frame_samples
from twin.imaging.plots import scale_bar, truth_range_nm
from twin.imaging.comparison import CONTROLLERS, IMC_METHODS, METHODS, BenchSection, BenchConfig, ROW_KEYS, run_method

#: rows per recorded series of one run (decimated: dozens of runs share one recording)
RECORD_ROWS = 5000
#: the --quick bench: a 3 µm disc, 64 curves, three frame times
QUICK = {"radius_um": 3.0, "curves": 64, "cav_freqs_hz": [5.0, 90.0, 180.0]}


def _list(text: str, kind=str) -> list:
    return [kind(v) for v in text.split(",") if v.strip()]


def add_arguments(p) -> None:
    g = p.add_argument_group("comparison")
    g.add_argument("--methods", default=None, help=help_text(BenchConfig, "methods", ", ".join(METHODS)))
    g.add_argument("--controllers", default=None, help=help_text(BenchConfig, "controllers", ", ".join(CONTROLLERS)))
    g.add_argument("--cav-freqs-hz", default=None, help=help_text(BenchConfig, "cav_freqs_hz", "comma-separated"))
    g.add_argument("--reconstruction", default=None, help=help_text(BenchConfig, "reconstruction", "nearest | linear"))


def bench_from_args(run) -> BenchConfig:
    a = run.args
    b = run.config_for(BenchSection()).bench
    if a.quick:
        for k, v in QUICK.items():
            if f"bench.{k}" not in run.overrides:
                setattr(b, k, v)
    try:
        if a.methods:
            b.methods = _list(a.methods)
        if a.controllers:
            b.controllers = _list(a.controllers)
        if a.cav_freqs_hz:
            b.cav_freqs_hz = _list(a.cav_freqs_hz, float)
    except ValueError as exc:
        raise ConfigError(f"--cav-freqs-hz must be comma-separated numbers (Hz): {exc}") from None
    if a.reconstruction:
        b.reconstruction = a.reconstruction
    return b.validate()


def _prefix(row: dict) -> str:
    t = f"{row['frame_time_s']:.3g}".replace(".", "_")
    return f"T{t}s/{row['method']}-{row['controller'].replace('+', '')}/"


def _record(rec, res, frames: int = 6) -> None:
    """One run under its own prefix, in the imaging scenario's layout."""
    if not rec.enabled or res.run is None:
        return
    pre = _prefix(res.row)
    rec.log_run(res.run, max_rows=RECORD_ROWS, prefix=pre)
    acq = res.acquisition
    step = max(1, -(-len(acq.t_s) // RECORD_ROWS))
    rec.log_scalars(f"{pre}probe/deflection", acq.t_s[::step], acq.deflection_nm[::step])
    rec.log_image(f"{pre}image/truth", res.truth_nm)
    frame = frame_samples(acq, res.traj.lead_in_s)  # the samples the map was built from
    m = len(frame.t_s)
    for j in range(1, frames + 1):  # the image as it fills in, from the nearest-sample map
        k = int(round(m * j / frames))
        rec.log_image(f"{pre}image/reconstructed", res.rmap.apply(frame.deflection_nm[:k]), t_s=float(frame.t_s[k - 1]))


def _figures(run, rows: list, results: dict, bench: BenchConfig) -> None:
    ok = [r for r in rows if r.get("status") == "ok"]
    colors = dict(zip(METHODS, plt.rcParams["axes.prop_cycle"].by_key()["color"]))
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    for m, c in sorted({(r["method"], r["controller"]) for r in ok}, key=lambda k: (METHODS.index(k[0]), k[1])):
        sel = sorted((r for r in ok if r["method"] == m and r["controller"] == c), key=lambda r: r["frame_time_s"])
        t = [r["frame_time_s"] for r in sel]
        style = dict(
            ls="-" if c == "ppf+i" else "--", marker="o" if c == "ppf+i" else "s", color=colors[m], label=f"{m}, {c}"
        )
        for ax, key in zip(axes, ("image_rms_error_nm", "ssim", "e_rms_nm")):
            ax.plot(t, [np.nan if r[key] is None else r[key] for r in sel], **style)
    ticks = sorted({r["frame_time_s"] for r in rows})
    for ax, lab in zip(axes, ("image rms error vs truth (nm)", "SSIM vs truth", "tracking E_rms, sensor (nm)")):
        ax.set_xscale("log")
        ax.set_xticks(ticks, [f"{v:.3g}" for v in ticks], minor=False)
        ax.minorticks_off()
        ax.set_xlabel("frame time (s)")
        ax.set_ylabel(lab)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_yscale("log")
    axes[2].set_yscale("log")
    axes[0].legend(fontsize=7, ncol=2)
    fig.suptitle(
        f"Scan methods on the twin: common square {bench.square_side_um:.2f} µm, "
        f"{bench.square_lines} x {bench.square_lines} pixels ({bench.pixel_pitch_um * 1e3:.1f} nm), "
        f"TGQ1; solid PPF + integral (+ shaping), dashed internal model"
    )
    fig.tight_layout()
    run.save_figure(fig, "quality_vs_frame_time.png")
    times = sorted({k[2] for k in results})
    if not times:
        return
    picks = [times[-1], times[1], times[0]] if len(times) > 2 else times[::-1]  # slowest, second fastest, fastest
    keys = sorted({(k[0], k[1]) for k in results}, key=lambda k: (METHODS.index(k[0]), k[1]))
    fig, axs = plt.subplots(len(picks), len(keys), figsize=(2.4 * len(keys), 3.0 * len(picks)), squeeze=False)
    for i, t in enumerate(picks):
        for j, (m, c) in enumerate(keys):
            ax = axs[i, j]
            ax.set_xticks([])
            ax.set_yticks([])
            res = results.get((m, c, t))
            if res is None or res.image_nm is None:
                ax.set_title(f"{m} {c}\nT = {t:.3g} s: no run", fontsize=7)
                continue
            r = res.row
            lo, hi = truth_range_nm(res.truth_nm, r.get("height_offset_nm") or 0.0)
            ax.imshow(res.image_nm, origin="lower", extent=res.extent_um, cmap="afmhot", vmin=lo, vmax=hi)
            scale_bar(ax, res.extent_um)
            ax.set_title(
                f"{m} {c}, T = {t:.3g} s\nrms {r['image_rms_error_nm']:.2f} nm, SSIM {r['ssim']:.2f}", fontsize=7
            )
    fig.tight_layout()
    run.save_figure(fig, "images.png")


def main(argv=None) -> int:
    sc = Scenario("scan_methods", __doc__)
    add_arguments(sc.parser)
    with sc.start(argv) as run:
        check_imaging_extras()
        cfg = run.stage_config()
        loop = run.config_for(ControllerSection()).controller
        run.check_overrides_used(cfg, ControllerSection(), BenchSection(), InternalModelSection())
        imc = run.config_for(InternalModelSection()).validate().imc
        bench = bench_from_args(run)
        times = bench.frame_times_s()
        jobs = [
            (t, m, c) for t in times for m in bench.methods for c in bench.controllers if c != "imc" or m in IMC_METHODS
        ]
        rec = run.recorder
        rec.log_config(
            {"stage": to_dict(cfg), "controller": to_dict(loop), "bench": to_dict(bench), "imc": to_dict(imc)}
        )
        run.summary.update(
            {
                "sample": sample_name(cfg),
                "square_side_um": bench.square_side_um,
                "square_lines": bench.square_lines,
                "pixel_pitch_nm": bench.pixel_pitch_um * 1e3,
                "radius_um": bench.radius_um,
                "curves": bench.curves,
                "frame_times_s": times,
                "reconstruction": bench.reconstruction,
                "fs_hz": cfg.physics.fs_hz,
                "sample_hz": bench.sample_hz or cfg.physics.fs_hz,
                "area_matching": "every method is measured on the common square of side sqrt(2) R inscribed in the "
                "spirals' disc; raster, Lissajous and cycloid scan that square, spirals and rosette "
                "the disc around it",
                "row_keys": list(ROW_KEYS),
                "rows": [],
            }
        )
        rows, results = run.summary["rows"], {}
        bar = run.progress(len(jobs), "scan methods", unit="run")
        with bar:
            for t, m, c in jobs:
                bar.set_postfix_str(f"{m} {c} T={t:.3g} s")
                res = run_method(cfg, loop, bench, m, c, t, imc=imc)
                rows.append(res.row)
                if res.image_nm is not None:
                    results[(m, c, t)] = res
                    _record(rec, res)
                    res.run = res.acquisition = res.rmap = None  # keep only the image for the figure
                run.write_summary()  # a stopped bench leaves the rows so far (complete: false)
                bar.update(1)
        run.stage("figures")
        _figures(run, rows, results, bench)
        best = _best_per_frame_time(rows)
        run.summary["best_per_frame_time"] = best
        done = sum(r.get("status") == "ok" for r in rows)
        line = "; ".join(
            f"T = {b['frame_time_s']:.3g} s: {b['method']} {b['controller']} ({b['image_rms_error_nm']:.2f} nm)"
            for b in best
        )
        run.finish(f"{done}/{len(rows)} runs; best image: {line}")
    return 0


def _best_per_frame_time(rows: list) -> list:
    """The row with the lowest image rms error at each frame time."""
    out = []
    for t in sorted({r["frame_time_s"] for r in rows}, reverse=True):
        ok = [
            r
            for r in rows
            if r["frame_time_s"] == t
            and r.get("status") == "ok"
            and r["image_rms_error_nm"] is not None
            and math.isfinite(r["image_rms_error_nm"])
        ]
        if ok:
            b = min(ok, key=lambda r: r["image_rms_error_nm"])
            out.append(
                {
                    k: b[k]
                    for k in ("frame_time_s", "method", "controller", "image_rms_error_nm", "ssim", "step_height_nm")
                }
            )
    return out


if __name__ == "__main__":
    raise SystemExit(main())
