"""Spiral -> raster mapping error, Table II of the paper (Sec. II-F), and the Fig. 5 picture.

Each pixel of the (2 r_end)^2 grid of pitch P (so lines = curves) takes its nearest spiral
sample; the mapping error of a pixel is the distance to that sample and E_maprms its rms
over the disc. The paper's Table II values are lost; it says they all came out below the
pitch. This script computes E_maprms for the paper's scans (r_end = 6 µm, 512 curves; CAV
omega = 31.4 ... 1131 rad/s, CLV v = omega_end r_end = 0.19, 0.57, 1.13 mm/s) at several
sampling rates, and times each map (a 512-curve spiral at 50 kHz has 2.6 M samples).

A CLV scan whose first revolution (pi P / v) holds fewer than 2 samples at a rate is not a
valid trajectory there (twin.scan.patterns); such rows are listed under "skipped" with the reason.

Writes summary.json (rows {mode, omega_rad_s or v_mm_s, f_samp_khz, e_maprms_nm, pitch_nm,
...}), table2.png (E_maprms vs sampling rate), fig5_mapping.png (r = 0.5 µm, 8 curves, 8x8
grid: spiral samples, pixel centres and the pixel -> sample links, CAV and CLV) and a
recording with the mapping-error images.

Examples:
    python scenarios/mapping.py                              # the full table (~20 s)
    python scenarios/mapping.py --f-samp-khz 20,100
    python scenarios/mapping.py --quick --out /tmp/map
"""

from __future__ import annotations

import math
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from twin.scan import patterns as scan
from twin.core.errors import ConfigError
from twin.imaging.mapping import trajectory_map
from twin.app.scenario import Scenario
from twin.core.config import field_default, help_text
from twin.imaging import ImagingConfig

PAPER_CAV_OMEGAS = "31.4,94.2,188.5,565.5,754.0,1131.0"
PAPER_CLV_OMEGA_END = "31.4,94.2,188.5"


def _floats(name: str, text: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"{name} must be a comma-separated list of numbers, got {text!r}") from None
    if not vals or not all(math.isfinite(v) and v > 0 for v in vals):
        raise ConfigError(f"{name} must list finite numbers > 0, got {text!r}")
    return vals


def table_rows(r_end: float, curves: int, cav_omegas, clv_omega_end, f_samp_khz, bar=None):
    """E_maprms for every (scan, sampling rate); returns (rows, skipped, maps kept for pictures)."""
    rows, skipped, keep = [], [], {}
    p = scan.pitch_um(r_end, curves)
    jobs = [("cav", w) for w in cav_omegas] + [("clv", w) for w in clv_omega_end]
    for mode, w in jobs:
        for fk in f_samp_khz:
            fs = fk * 1e3
            try:
                if mode == "cav":
                    tr = scan.cav_spiral(r_end, curves, w, fs)
                else:
                    tr = scan.clv_spiral(r_end, curves, w * r_end, fs)
            except ConfigError as exc:
                skipped.append(
                    {
                        "mode": mode,
                        "omega_rad_s" if mode == "cav" else "v_mm_s": w if mode == "cav" else w * r_end / 1e3,
                        "f_samp_khz": fk,
                        "reason": str(exc),
                    }
                )
                if bar is not None:
                    bar.update(1)
                continue
            t0 = time.perf_counter()
            m = trajectory_map(tr)
            map_s = time.perf_counter() - t0
            row = {"mode": mode}
            if mode == "cav":
                row["omega_rad_s"] = w
            else:
                row["v_mm_s"] = w * r_end / 1e3
                row["omega_end_rad_s"] = w
            row.update(
                {
                    "f_samp_khz": fk,
                    "e_maprms_nm": m.error_rms_nm,
                    "pitch_nm": p * 1e3,
                    "below_pitch": bool(m.error_rms_nm < p * 1e3),
                    "e_max_nm": m.error_max_nm,
                    "n_samples": len(tr),
                    "map_s": round(map_s, 4),
                    # sample spacing along the path at r_end (CAV) / everywhere (CLV), nm
                    "spacing_at_r_end_nm": (w * r_end / fs) * 1e3,
                }
            )
            rows.append(row)
            keep.setdefault(mode, (row, m))
            if bar is not None:
                bar.update(1)
    return rows, skipped, keep


def fig5(radius_um: float, curves: int, f_hz: float, fs_hz: float):
    """The paper's Fig. 5: spiral points, raster points and the mapping, CAV and CLV."""
    w = 2 * math.pi * f_hz
    trs = {
        "CAV": scan.cav_spiral(radius_um, curves, w, fs_hz),
        "CLV": scan.clv_spiral(radius_um, curves, w * radius_um, fs_hz),
    }
    fig, ax = plt.subplots(1, 2, figsize=(12, 6))
    info = {}
    for a, (name, tr) in zip(ax, trs.items()):
        m = trajectory_map(tr)
        gx, gy = np.meshgrid(m.x_um, m.y_um)
        ins = m.inside
        a.plot(tr.x_um, tr.y_um, ".", ms=2, color="C0", label=f"spiral points ({len(tr)})")
        a.plot(gx[~ins], gy[~ins], "s", mfc="none", mec="0.7", ms=7, label="raster points outside r_end")
        a.plot(gx[ins], gy[ins], "s", mfc="none", mec="C3", ms=7, label="raster points mapped")
        idx = m.index[ins]
        for px, py, sx, sy in zip(gx[ins], gy[ins], tr.x_um[idx], tr.y_um[idx]):
            a.plot([px, sx], [py, sy], "-", color="k", lw=1.2)
        a.plot(tr.x_um[idx], tr.y_um[idx], "o", ms=4, color="k", label="nearest spiral point")
        a.add_patch(plt.Circle((0, 0), radius_um, fill=False, ls=":", color="0.5"))
        e0, e1, e2, e3 = m.extent_um
        a.set_xlim(e0, e1)
        a.set_ylim(e2, e3)
        a.set_aspect("equal")
        a.set_title(
            f"{name}: r = {radius_um:g} µm, {curves} curves, {m.lines}x{m.lines} grid, "
            f"fs = {fs_hz / 1e3:g} kHz\nE_maprms = {m.error_rms_nm:.1f} nm (pitch {m.pitch_um * 1e3:.0f} nm)",
            fontsize=10,
        )
        a.set_xlabel("x (µm)")
        a.set_ylabel("y (µm)")
        a.set_xticks(m.x_um)
        a.set_yticks(m.y_um)
        a.tick_params(labelsize=7)
        a.grid(True, alpha=0.2)
        info[name.lower()] = {
            "e_maprms_nm": m.error_rms_nm,
            "pixels_inside": m.n_pixels_inside,
            "grid": m.lines,
            "n_samples": len(tr),
        }
    ax[0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return fig, info


def table_figure(rows, pitch_nm: float):
    fig, a = plt.subplots(figsize=(8, 5))
    keys = sorted({(r["mode"], r.get("omega_rad_s", r.get("v_mm_s"))) for r in rows})
    for i, (mode, val) in enumerate(keys):
        rr = [r for r in rows if r["mode"] == mode and r.get("omega_rad_s", r.get("v_mm_s")) == val]
        rr.sort(key=lambda r: r["f_samp_khz"])
        lab = f"CAV {val:g} rad/s" if mode == "cav" else f"CLV {val:.2f} mm/s"
        a.semilogx(
            [r["f_samp_khz"] for r in rr], [r["e_maprms_nm"] for r in rr], "o-" if mode == "cav" else "s--", label=lab
        )
    a.axhline(pitch_nm, color="k", lw=1, label=f"pitch P = {pitch_nm:.1f} nm")
    a.axhline(pitch_nm / math.sqrt(12), color="0.5", ls=":", lw=1, label="P/sqrt(12): dense-sampling limit")
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    fks = sorted({r["f_samp_khz"] for r in rows})
    a.set_xticks(fks)
    a.xaxis.set_major_formatter(ScalarFormatter())
    a.xaxis.set_minor_formatter(NullFormatter())
    a.set_ylim(bottom=0)
    a.set_xlabel("sampling rate f_samp (kHz)")
    a.set_ylabel("E_maprms (nm)")
    a.set_title("Spiral -> raster mapping error (Table II)")
    a.grid(True, which="both", alpha=0.3)
    a.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


def main(argv=None) -> int:
    sc = Scenario("mapping", __doc__)
    sc.parser.add_argument(
        "--radius-um",
        type=float,
        default=field_default(ImagingConfig, "radius_um"),
        help=help_text(ImagingConfig, "radius_um", "spiral end radius"),
    )
    sc.parser.add_argument(
        "--curves",
        type=int,
        default=field_default(ImagingConfig, "curves"),
        help=help_text(ImagingConfig, "curves", "number of curves"),
    )
    sc.parser.add_argument(
        "--cav-omega-rad-s",
        default=PAPER_CAV_OMEGAS,
        help=f"CAV angular velocities, comma-separated (default the paper's {PAPER_CAV_OMEGAS})",
    )
    sc.parser.add_argument(
        "--clv-omega-end-rad-s",
        default=PAPER_CLV_OMEGA_END,
        help="CLV omega_end, comma-separated; v = omega_end r_end (default 31.4,94.2,188.5)",
    )
    sc.parser.add_argument("--f-samp-khz", default="10,20,50", help="sampling rates (kHz, default %(default)s)")
    sc.parser.add_argument(
        "--fig5-f-hz",
        type=float,
        default=250.0,
        help="scan frequency of the Fig. 5 picture (Hz; CLV omega_end alike; default %(default)g)",
    )
    sc.parser.add_argument("--fig5-fs-khz", type=float, default=20.0, help="sampling rate of the Fig. 5 picture (kHz)")
    with sc.start(argv) as run:
        args = run.args
        if run.overrides:
            raise ConfigError(
                f"unknown parameter(s) {', '.join(run.overrides)}: mapping.py uses no stage or "
                f"controller parameters (pure geometry); use its command-line options"
            )
        cav = _floats("--cav-omega-rad-s", args.cav_omega_rad_s)
        clv = _floats("--clv-omega-end-rad-s", args.clv_omega_end_rad_s)
        fsk = _floats("--f-samp-khz", args.f_samp_khz)
        curves = args.curves
        if args.quick:
            curves = min(curves, 64)
            fsk = fsk[:2]
        p = scan.pitch_um(args.radius_um, curves)  # validates radius and curves
        with run.progress((len(cav) + len(clv)) * len(fsk), "mapping", "map") as bar:
            rows, skipped, keep = table_rows(args.radius_um, curves, cav, clv, fsk, bar)
        run.stage("Fig. 5 and Table II figures")
        fig, f5 = fig5(0.5, 8, args.fig5_f_hz, args.fig5_fs_khz * 1e3)
        run.save_figure(fig, "fig5_mapping.png")
        if rows:
            run.save_figure(table_figure(rows, p * 1e3), "table2.png")
        slowest = max(rows, key=lambda r: r["n_samples"]) if rows else None
        run.summary.update(
            {
                "radius_um": args.radius_um,
                "curves": curves,
                "pitch_nm": p * 1e3,
                "rows": rows,
                "skipped": skipped,
                "all_below_pitch": all(r["below_pitch"] for r in rows),
                "n_above_pitch": sum(not r["below_pitch"] for r in rows),
                "largest_map": (
                    {
                        "n_samples": slowest["n_samples"],
                        "map_s": slowest["map_s"],
                        "mode": slowest["mode"],
                        "f_samp_khz": slowest["f_samp_khz"],
                    }
                    if slowest
                    else None
                ),
                "fig5": f5,
            }
        )
        run.recorder.log_config({"scenario": "mapping", "args": vars(args) | {"out": str(run.out)}})
        for mode, (row, m) in keep.items():
            run.recorder.log_image(f"image/mapping_error_{mode}", m.error_nm[::-1])  # row 0 drawn on top
        run.say(f"{'mode':5} {'omega/v':>10} {'f_samp':>7} {'E_maprms':>9} {'pitch':>7} {'map':>7}")
        for r in rows:
            val = f"{r['omega_rad_s']:g} r/s" if r["mode"] == "cav" else f"{r['v_mm_s']:.3f} mm/s"
            run.say(
                f"{r['mode']:5} {val:>10} {r['f_samp_khz']:>5g}kHz {r['e_maprms_nm']:>7.2f}nm "
                f"{r['pitch_nm']:>5.1f}nm {r['map_s']:>6.3f}s"
            )
        for s in skipped:
            run.say(
                f"skipped {s['mode']} {s.get('omega_rad_s', s.get('v_mm_s'))} at {s['f_samp_khz']:g} kHz: {s['reason']}"
            )
        n_ok = sum(r["below_pitch"] for r in rows)
        run.finish(
            f"{n_ok}/{len(rows)} scans map below the pitch ({p * 1e3:.1f} nm); "
            f"largest map {slowest['n_samples'] if slowest else 0} samples in "
            f"{slowest['map_s'] if slowest else 0:.2f} s"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
