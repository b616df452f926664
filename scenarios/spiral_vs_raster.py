"""Spiral vs raster: scan time and path length for equal area and pitch (paper Sec. II-D, II-E).

For a spiral of end radius r_end with N curves (pitch P = 2 r_end / (N - 1)) and the raster
of equal area (side L = sqrt(pi) r_end) and equal pitch:

* CAV at scan frequency f vs raster at line rate f: t_raster / t_CAV = sqrt(pi) (+ 1/f), eqs. (30)-(31);
* CLV at linear speed v vs raster at line speed v_r = 2 L f = v: t_raster / t_CLV = 2, eqs. (15), (32);
* CAV vs CLV with omega_end = omega: CLV takes half the time, eq. (16);
* path lengths: s_spiral = pi r_end^2 / P, s_raster = 2 pi r_end^2 / P + 2 sqrt(pi) r_end, eqs. (33)-(35).

Prints the numbers, writes them to summary.json (closed forms, and the same quantities
measured on the sampled trajectories at the stage rate physics.fs_hz, with an integer number
of raster lines), and draws the trajectories (a reduced spiral and its raster so the lines
are visible) in trajectories.png.

Examples:
    python scenarios/spiral_vs_raster.py                         # r = 6 µm, 512 curves, 30 Hz
    python scenarios/spiral_vs_raster.py --f-hz 180 --v-um-s 188.4
    python scenarios/spiral_vs_raster.py --quick --out /tmp/svr
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from twin.scan import patterns as scan
from twin.core.config import to_dict
from twin.app.scenario import Scenario
from twin.core.config import field_default, help_text
from twin.imaging import ImagingConfig


def closed_forms(r_end: float, curves: int, f_hz: float, v_um_s: float) -> dict:
    """Every closed-form quantity of the comparison (paper equation numbers in the keys' docs)."""
    p = scan.pitch_um(r_end, curves)
    w = 2 * math.pi * f_hz
    side = scan.raster_side_um(r_end)
    t_cav = scan.scan_time_cav(r_end, p, w)  # eq. (6) = (31)
    t_ras = scan.scan_time_raster(r_end, p, f_hz)  # eq. (30)
    t_ras0 = scan.scan_time_raster(r_end, p, f_hz, flyback=False)
    t_clv = scan.scan_time_clv(r_end, p, v_um_s)  # eq. (15)
    t_ras_v = scan.scan_time_raster_speed(r_end, p, v_um_s)  # eq. (32)
    t_clv_w = scan.scan_time_clv_omega_end(r_end, p, w)  # eq. (16), omega_end = omega
    s_sp = scan.path_length_spiral(r_end, p)  # eq. (33)
    s_ras = scan.path_length_raster(r_end, p)  # eq. (35)
    return {
        "pitch_um": p,
        "raster_side_um": side,
        "raster_lines": scan.raster_lines(side, p),
        "t_cav_s": t_cav,
        "t_raster_s": t_ras,
        "t_raster_no_flyback_s": t_ras0,
        "ratio_raster_to_cav": t_ras / t_cav,
        "ratio_raster_to_cav_no_flyback": t_ras0 / t_cav,
        "sqrt_pi": math.sqrt(math.pi),
        "t_clv_s": t_clv,
        "t_raster_at_v_s": t_ras_v,
        "ratio_raster_to_clv": t_ras_v / t_clv,
        "t_clv_at_omega_end_s": t_clv_w,
        "ratio_cav_to_clv_same_omega": t_cav / t_clv_w,
        "s_spiral_um": s_sp,
        "s_raster_um": s_ras,
        "ratio_path_raster_to_spiral": s_ras / s_sp,
    }


def sampled(r_end: float, curves: int, f_hz: float, v_um_s: float, fs_hz: float, slow: str) -> tuple[dict, dict]:
    """The same quantities from the sampled trajectories (integer raster lines)."""
    cav = scan.cav_spiral(r_end, curves, 2 * math.pi * f_hz, fs_hz)
    clv = scan.clv_spiral(r_end, curves, v_um_s, fs_hz)
    ras = scan.raster_equivalent(r_end, curves, fs_hz, f_hz=f_hz, slow=slow)
    ras_v = scan.raster_equivalent(r_end, curves, fs_hz, v_um_s=v_um_s, slow=slow)
    out = {
        "n_curves": curves,
        "raster_lines": ras.curves,
        "raster_side_um": ras.params["side_um"],
        "n_samples_cav": len(cav),
        "n_samples_raster": len(ras),
        "t_cav_s": cav.t_total_s,
        "t_raster_s": ras.t_total_s,
        "ratio_raster_to_cav": ras.t_total_s / cav.t_total_s,
        "t_clv_s": clv.t_total_s,
        "t_raster_at_v_s": ras_v.t_total_s,
        "raster_line_rate_at_v_hz": ras_v.f_hz,
        "ratio_raster_to_clv": ras_v.t_total_s / clv.t_total_s,
        "path_cav_um": cav.path_length_um(),
        "path_clv_um": clv.path_length_um(),
        "path_raster_um": ras.path_length_um(),
        "ratio_path_raster_to_cav": ras.path_length_um() / cav.path_length_um(),
    }
    return out, {"cav": cav, "clv": clv, "raster": ras}


def figure(r_end: float, fig_curves: int, f_hz: float, fs_hz: float, cf: dict, sm: dict):
    """Reduced spiral + equal-area raster (same pitch), their x(t), and the full-size numbers."""
    cav = scan.cav_spiral(r_end, fig_curves, 2 * math.pi * f_hz, fs_hz)
    ras = scan.raster_equivalent(r_end, fig_curves, fs_hz, f_hz=f_hz)
    fig, ax = plt.subplots(2, 2, figsize=(11, 9))
    a = ax[0, 0]
    a.plot(cav.x_um, cav.y_um, lw=0.8, label=f"CAV spiral, {fig_curves} curves")
    a.add_patch(plt.Circle((0, 0), r_end, fill=False, ls=":", color="0.5"))
    a.set_aspect("equal")
    a.set_title(f"spiral: r_end = {r_end:g} µm, P = {cav.pitch_um * 1e3:.0f} nm")
    a.set_xlabel("x (µm)")
    a.set_ylabel("y (µm)")
    a = ax[0, 1]
    a.plot(ras.x_um, ras.y_um, lw=0.8, color="C1", label="raster")
    a.add_patch(plt.Circle((0, 0), r_end, fill=False, ls=":", color="0.5"))
    a.set_aspect("equal")
    a.set_xlim(ax[0, 0].get_xlim())
    a.set_ylim(ax[0, 0].get_ylim())
    a.set_title(f"raster of equal area and pitch: L = sqrt(pi) r_end, {ras.curves} lines")
    a.set_xlabel("x (µm)")
    a = ax[1, 0]
    a.plot(cav.t_s, cav.x_um, lw=0.8, label="CAV x(t)")
    a.plot(ras.t_s, ras.x_um, lw=0.8, label="raster x(t)")
    a.axvline(cav.t_total_s, color="C0", ls="--", lw=0.8)
    a.axvline(ras.t_total_s, color="C1", ls="--", lw=0.8)
    a.set_xlabel("t (s)")
    a.set_ylabel("x set-point (µm)")
    a.set_title(
        f"same f = {f_hz:g} Hz: raster/CAV = {ras.t_total_s / cav.t_total_s:.3f} "
        f"(N = {fig_curves}; -> sqrt(pi) for large N)",
        fontsize=10,
    )
    a.legend(fontsize=8, loc="lower left")
    a = ax[1, 1]
    names = ["CAV", "raster\n(same f)", "CLV", "raster\n(same v)"]
    vals = [cf["t_cav_s"], cf["t_raster_s"], cf["t_clv_s"], cf["t_raster_at_v_s"]]
    bars = a.bar(names, vals, color=["C0", "C1", "C2", "C3"])
    for b, v in zip(bars, vals):
        a.annotate(f"{v:.3g} s", (b.get_x() + b.get_width() / 2, v), ha="center", va="bottom", fontsize=8)
    a.set_ylabel("scan time (s)")
    a.set_title(
        f"N = {sm['n_curves']}: raster/CAV x{cf['ratio_raster_to_cav_no_flyback']:.3f} (x"
        f"{cf['ratio_raster_to_cav']:.3f} with +1/f), raster/CLV x{cf['ratio_raster_to_clv']:.2f}, "
        f"path x{cf['ratio_path_raster_to_spiral']:.2f}",
        fontsize=9,
    )
    fig.tight_layout()
    return fig, cav, ras


def _positive_arg(name: str, value: float) -> float:
    from twin.core.errors import ConfigError

    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be finite and > 0, got {value}")
    return value


def main(argv=None) -> int:
    sc = Scenario("spiral_vs_raster", __doc__)
    sc.parser.add_argument(
        "--radius-um",
        type=float,
        default=field_default(ImagingConfig, "radius_um"),
        help=help_text(ImagingConfig, "radius_um", "spiral end radius r_end"),
    )
    sc.parser.add_argument(
        "--curves",
        type=int,
        default=field_default(ImagingConfig, "curves"),
        help=help_text(ImagingConfig, "curves", "number of curves N"),
    )
    sc.parser.add_argument(
        "--f-hz",
        type=float,
        default=30.0,
        help="CAV scan frequency = raster line rate (Hz, default %(default)g; Table I: 5..180)",
    )
    sc.parser.add_argument(
        "--v-um-s",
        type=float,
        default=565.2,
        help="CLV speed = raster line speed (µm/s, default 565.2 = 0.57 mm/s of Table I)",
    )
    sc.parser.add_argument("--slow", choices=["staircase", "ramp"], default="staircase", help="raster slow axis")
    sc.parser.add_argument("--figure-curves", type=int, default=12, help="curves of the spiral drawn in the figure")
    with sc.start(argv) as run:
        args = run.args
        cfg = run.stage_config()
        run.check_overrides_used(cfg)
        fs = cfg.physics.fs_hz
        curves = min(args.curves, 64) if args.quick else args.curves
        r_end = _positive_arg("--radius-um", args.radius_um)
        f_hz = _positive_arg("--f-hz", args.f_hz)
        v = _positive_arg("--v-um-s", args.v_um_s)
        scan.pitch_um(r_end, curves)  # validates radius and curves
        run.stage("scan times: closed forms and sampled trajectories")
        cf = closed_forms(r_end, curves, f_hz, v)
        sm, trajs = sampled(r_end, curves, f_hz, v, fs, args.slow)
        run.summary.update(
            {
                "radius_um": r_end,
                "curves": curves,
                "f_hz": f_hz,
                "omega_rad_s": 2 * math.pi * f_hz,
                "v_um_s": v,
                "v_mm_s": v / 1000,
                "fs_hz": fs,
                "raster_slow_axis": args.slow,
                **cf,
                "sampled": sm,
            }
        )
        run.recorder.log_config(
            {"scenario": "spiral_vs_raster", "args": vars(args) | {"out": str(run.out)}, "stage": to_dict(cfg)}
        )
        run.stage("figures")
        fig, cav_s, ras_s = figure(r_end, max(2, args.figure_curves), f_hz, fs, cf, sm)
        run.save_figure(fig, "trajectories.png")
        run.recorder.log_trajectory("trajectory/planned", trajs["cav"].xy_um, label="CAV spiral (µm)")
        run.recorder.log_trajectory("trajectory/raster", trajs["raster"].xy_um, label="equal-area raster (µm)")
        run.recorder.log_trajectory("trajectory/clv", trajs["clv"].xy_um, label="CLV spiral (µm)")
        lines = [
            f"r_end = {r_end:g} µm, N = {curves}, P = {cf['pitch_um'] * 1e3:.2f} nm, f = {f_hz:g} Hz, v = {v:g} µm/s",
            f"  CAV {cf['t_cav_s']:.4g} s | raster (same f) {cf['t_raster_s']:.4g} s -> x{cf['ratio_raster_to_cav']:.4f}"
            f" (sqrt(pi) = {math.sqrt(math.pi):.4f} without the 1/f term: x{cf['ratio_raster_to_cav_no_flyback']:.4f})",
            f"  CLV {cf['t_clv_s']:.4g} s | raster (same v) {cf['t_raster_at_v_s']:.4g} s -> x{cf['ratio_raster_to_clv']:.4f}",
            f"  CLV at omega_end = omega: {cf['t_clv_at_omega_end_s']:.4g} s (CAV/CLV x{cf['ratio_cav_to_clv_same_omega']:.3f})",
            f"  path: spiral {cf['s_spiral_um']:.5g} µm, raster {cf['s_raster_um']:.5g} µm -> x{cf['ratio_path_raster_to_spiral']:.4f}",
            f"  sampled at {fs:g} Hz: raster {sm['raster_lines']} lines, raster/CAV x{sm['ratio_raster_to_cav']:.4f}, "
            f"raster/CLV x{sm['ratio_raster_to_clv']:.4f}, path x{sm['ratio_path_raster_to_cav']:.4f}",
        ]
        run.say("\n".join(lines))
        run.finish(
            f"raster/CAV x{cf['ratio_raster_to_cav']:.3f}, raster/CLV x{cf['ratio_raster_to_clv']:.2f}, "
            f"path x{cf['ratio_path_raster_to_spiral']:.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
