"""Identify the twin as the paper identified its scanner, and compare (Fig. 9).

Each axis of the MuJoCo stage is driven in turn, open loop, with band-limited random noise
(~0.5 Vpk, as in Sec. IV of the paper; or a Schroeder multisine with --set
ident.excitation=multisine), the capacitive-sensor outputs are recorded, the 2x2 FRF is
estimated (H1 with Welch averaging, plus coherence), and a second-order model is fitted per
axis by frequency-domain subspace identification (McKelvey, Akcay & Ljung 1996) refined by
nonlinear least squares. The identified models are compared with the paper's models
G_cxux, G_cyuy (twin/model/reference_models.toml): f_n, zeta, zeros (the non-minimum-phase pair
stands for the sensor/sampling delay), magnitude/phase deviation over 10 Hz-2 kHz.

Writes bode.png (data, fit, reference, coherence), cross_coupling.png, summary.json (per
axis f_n_hz, zeta, num, den, nmp_zeros, max_mag_dev_db, max_phase_dev_deg, ...; the
cross-coupling level) and recording.rrd into --out.

Examples:
    python scenarios/identify.py                               # 0.25 Hz resolution, 8 averages
    python scenarios/identify.py --quick                       # 0.5 Hz, 3 averages (seconds)
    python scenarios/identify.py --set ident.excitation=multisine
    python scenarios/identify.py --set sensor.noise_nm_rms=2 --set ident.order=4
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from twin.core.config import to_dict
from twin.core.errors import ConfigError
from twin.ident.experiment import AXES, IdentScenarioConfig, identify_stage
from twin.ident.plots import bode_png, label_bode_column
from twin.app.scenario import Scenario
from twin.model.stage import Stage

# Foundation tolerances: twin vs reference over 10 Hz-2 kHz; looser within ±5 % of f_n.
TOL = {"mag_db": 1.0, "phase_deg": 10.0, "mag_res_db": 3.0, "phase_res_deg": 20.0}


def bode_figure(ident, band_plot):
    """Fig. 9 style: measured FRF, identified model and the paper's model per axis."""
    fig, axes = plt.subplots(3, 2, figsize=(12, 9), sharex=True, gridspec_kw={"height_ratios": [3, 3, 1.3]})
    frf = ident.frf
    sel = (frf.f_hz >= band_plot[0]) & (frf.f_hz <= band_plot[1])
    f = frf.f_hz[sel]
    fd = np.geomspace(band_plot[0], band_plot[1], 3000)
    fb = ident.config.fit_lo_hz, ident.config.fit_hi_hz
    for j, ax in enumerate(AXES):
        H = frf.H[sel, j, j]
        fit = ident.fits[ax]
        ref = ident.references[ax]
        fm = np.union1d(fd, f[np.abs(f - fit.f_n_hz[0]) < 0.05 * fit.f_n_hz[0]])
        Hf = fit.frequency_response(fm)[:, 0, 0]
        Hr = np.asarray(ref.frequency_response(2 * np.pi * fm).complex).reshape(-1)
        am, ap, ac = axes[0, j], axes[1, j], axes[2, j]
        am.semilogx(f, 20 * np.log10(np.abs(H)), color="0.55", lw=0.8, label="twin data (H1, Welch)")
        am.semilogx(fm, 20 * np.log10(np.abs(Hf)), color="C0", lw=1.4, label=f"identified, order {fit.order}")
        am.semilogx(fm, 20 * np.log10(np.abs(Hr)), "--", color="k", lw=1.0, label="paper model (reference)")
        ph = np.degrees(np.unwrap(np.angle(H)))
        ap.semilogx(f, ph, color="0.55", lw=0.8)
        ap.semilogx(fm, np.degrees(np.unwrap(np.angle(Hf))), color="C0", lw=1.4)
        ap.semilogx(fm, np.degrees(np.unwrap(np.angle(Hr))), "--", color="k", lw=1.0)
        ac.semilogx(f, frf.coherence[sel, j, j], color="C2", lw=0.8)
        ac.axhline(0.9, color="C3", lw=0.6, ls=":")
        for a in (am, ap, ac):
            a.axvspan(band_plot[0], fb[0], color="0.92", zorder=0)
            a.axvspan(fb[1], band_plot[1], color="0.92", zorder=0)
            a.grid(True, which="both", alpha=0.3)
        zs = ", ".join(f"{z.real:.0f}{z.imag:+.0f}j" for z in fit.zeros_rad_s)
        am.set_title(f"G_c{ax}u{ax}: f_n {fit.f_n_hz[0]:.2f} Hz, ζ {fit.zeta[0]:.5f}\nzeros {zs} rad/s", fontsize=9)
        label_bode_column(am, ap, ac)
    fig.suptitle(
        "System identification of the twin (open loop, band-limited noise) vs the paper's models\n"
        "(shaded: outside the fitted band)",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def cross_figure(ident, band_plot):
    frf = ident.frf
    sel = (frf.f_hz >= band_plot[0]) & (frf.f_hz <= band_plot[1])
    f = frf.f_hz[sel]
    fig, a = plt.subplots(figsize=(8, 4.5))
    for i, j, lab, c in (
        (0, 0, "x per u_x", "C0"),
        (1, 1, "y per u_y", "C1"),
        (1, 0, "y per u_x (cross)", "C2"),
        (0, 1, "x per u_y (cross)", "C3"),
    ):
        a.semilogx(f, 20 * np.log10(np.abs(frf.H[sel, i, j])), color=c, lw=0.8, label=lab)
    cc = ident.cross_coupling_db
    a.set_title(
        f"Open-loop cross-coupling: y/x {cc['y_from_x']:.1f} dB, x/y {cc['x_from_y']:.1f} dB "
        f"(median {ident.config.fit_lo_hz:g}-{ident.config.coupling_hi_hz:g} Hz)",
        fontsize=10,
    )
    a.set_xlabel("frequency (Hz)")
    a.set_ylabel("magnitude (dB re 1 µm/V)")
    a.grid(True, which="both", alpha=0.3)
    a.legend(fontsize=8)
    fig.tight_layout()
    return fig


def record(rec, ident, record_s: float):
    """Rerun: the first ``record_s`` of each experiment on sim_time (x run, then y run,
    full rate) and the Bode data of the FRFs, fits and reference models."""
    t_off = 0.0
    for ax in AXES:
        r = ident.records[ax]
        j = AXES.index(ax)
        k = min(r.t_s.size, int(round(record_s * r.excitation.fs_hz)) + 1)
        t = r.t_s[:k] + t_off
        rec.log_scalars(f"scanner/voltage/{ax}", t, r.u_v[:k, j])
        rec.log_scalars("scanner/sensor/x", t, r.sensor_um[:k, 0])
        rec.log_scalars("scanner/sensor/y", t, r.sensor_um[:k, 1])
        t_off = float(t[-1]) + 1.0 / r.excitation.fs_hz
    frf = ident.frf
    for j, ax in enumerate(AXES):
        d = frf.channel(j, j)
        fit = ident.fits[ax]
        ref = ident.references[ax]
        rec.log_bode(
            ax,
            d.f_hz,
            {
                "twin data": d.siso(),
                "identified": fit.frequency_response(d.f_hz)[:, 0, 0],
                "reference": np.asarray(ref.frequency_response(2 * np.pi * d.f_hz).complex).reshape(-1),
            },
            figure=bode_png,
        )
        rec.log_frequency_series(f"frf/{ax}/coherence", d.f_hz, d.coherence[:, 0, 0])
    rec.log_bode("cross", frf.f_hz, {"y per u_x": frf.H[:, 1, 0], "x per u_y": frf.H[:, 0, 1]}, figure=bode_png)


def main(argv=None) -> int:
    sc = Scenario("identify", __doc__)
    sc.parser.add_argument(
        "--scene",
        choices=["scanner", "lever"],
        default="scanner",
        help="the stage's MJCF scene to identify (default scanner; the lever does not load the tube)",
    )
    sc.parser.add_argument(
        "--record-s",
        type=float,
        default=2.0,
        help="seconds of each axis experiment written to the recording at full rate "
        "(default 2; the FRFs and fits are always recorded)",
    )
    with sc.start(argv) as run:
        args = run.args
        cfg = run.stage_config()
        scen = run.config_for(IdentScenarioConfig())
        run.check_overrides_used(cfg, scen)
        icfg = scen.ident.quick() if args.quick else scen.ident
        icfg.validate(cfg.physics.fs_hz)
        if not (args.record_s >= 0):
            raise ConfigError(f"--record-s must be >= 0 s, got {args.record_s}")
        stage = Stage(cfg, scene=args.scene)

        def bar(total, desc, unit="tick"):
            return run.progress(total, desc, unit)

        ident = identify_stage(stage, icfg, seed=args.seed, progress_factory=bar)
        run.summary.update(
            {
                "scene": args.scene,
                "fs_hz": cfg.physics.fs_hz,
                "excitation": icfg.excitation,
                "amplitude_vpk": icfg.amplitude_vpk,
                "resolution_hz": ident.frf.resolution_hz,
                "n_averages": ident.frf.n_averages,
                "fit_band_hz": [icfg.fit_lo_hz, icfg.fit_hi_hz],
                "order": icfg.order,
                "tolerances": TOL,
            }
        )
        for ax in AXES:
            s = ident.axis_summary(ax, cfg)
            dev = ident.comparisons[ax].deviation
            s["within_foundation_tolerances"] = dev.within(
                TOL["mag_db"], TOL["phase_deg"], TOL["mag_res_db"], TOL["phase_res_deg"]
            )
            run.summary[ax] = s
        cc = ident.cross_coupling_db
        run.summary["cross_coupling_db"] = max(cc.values())
        run.summary["cross_coupling_db_by_direction"] = cc
        run.summary["ident_config"] = to_dict(icfg)  # the experiment as run (--quick shortens it)
        run.stage("figures and recording")
        band_plot = (max(1.0, icfg.band_lo_hz), min(icfg.band_hi_hz, cfg.physics.fs_hz / 2))
        run.save_figure(bode_figure(ident, band_plot), "bode.png")
        run.save_figure(cross_figure(ident, band_plot), "cross_coupling.png")
        rec = run.recorder
        rec.log_config({"stage": to_dict(cfg), "ident": to_dict(icfg)})
        record(rec, ident, args.record_s)
        x, y = run.summary["x"], run.summary["y"]
        run.finish(
            f"x {x['f_n_hz']:.2f} Hz zeta {x['zeta']:.4f} ({x['zeta_error_pct']:+.1f} %), "
            f"y {y['f_n_hz']:.2f} Hz zeta {y['zeta']:.4f} ({y['zeta_error_pct']:+.1f} %); "
            f"vs paper model max {max(x['max_mag_dev_db'], y['max_mag_dev_db']):.2f} dB / "
            f"{max(x['max_phase_dev_deg'], y['max_phase_dev_deg']):.1f} deg; "
            f"coupling {run.summary['cross_coupling_db']:.1f} dB"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
