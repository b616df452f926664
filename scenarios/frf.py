"""Measure the twin's open-loop frequency response and compare it with the paper's models.

Drives each axis of the MuJoCo stage in turn with a periodic multisine (open loop, charge-
amplifier voltage in V), reads the capacitive-sensor chain (µm) and compares the measured
2x2 FRF with the identified models G_cxux, G_cyuy of the paper (twin/model/reference_models.toml):
resonance, damping ratio, magnitude/phase deviation, DC gain, cross-coupling, and the gain
margin of a unity integrator around each undamped axis (paper: 30.2 dB x, 36.1 dB y).

Writes bode.png, summary.json and recording.rrd (frf/... entities) into --out.

Examples:
    python scenarios/frf.py                    # scanner scene, 0.5 Hz lines, 10 Hz-2 kHz
    python scenarios/frf.py --scene lever      # with lever + contact (slower)
    python scenarios/frf.py --set scanner.x.zeta=0.006 --out runs/frf-damped
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from twin.core.config import to_dict
from twin.ident.plots import bode_png
from twin.ident.stage_frf import fit_mode, integrator_gain_margin_db, measure_stage_frf
from twin.model.reference import reference_axis, reference_margins_db
from twin.app.scenario import Scenario
from twin.model.stage import Stage


def compare_axis(F, axis: str, cfg) -> dict:
    """Summary numbers of one axis: fit, deviations from the reference model, margins."""
    ref = reference_axis(axis)
    G = ref.tf()
    f = F.f_hz
    H = F.direct(axis)
    Gr = np.asarray(G(2j * np.pi * f))
    dmag = 20 * np.log10(np.abs(H) / np.abs(Gr))
    dph = np.degrees(np.angle(H / Gr))
    fit = fit_mode(f, H, getattr(cfg.scanner, axis).f_n_hz)
    gm, fc = integrator_gain_margin_db(f, H)
    near = np.abs(f - ref.f_n_hz) <= 0.05 * ref.f_n_hz
    low = f <= 100
    cross = F.cross(axis)
    i_lo = np.argmin(f)
    return {
        "f_n_hz": fit.f_n_hz,
        "zeta": fit.zeta,
        "delay_us": fit.delay_s * 1e6,
        "ref_f_n_hz": ref.f_n_hz,
        "ref_zeta": ref.zeta,
        "ref_delay_us": ref.delay_s * 1e6,
        "f_n_error_pct": 100 * (fit.f_n_hz / ref.f_n_hz - 1),
        "zeta_error_pct": 100 * (fit.zeta / ref.zeta - 1),
        "dc_gain_db": float(20 * np.log10(np.abs(H[i_lo]))),
        "max_mag_dev_db": float(np.max(np.abs(dmag[~near]))),
        "max_mag_dev_db_below_1khz": float(np.max(np.abs(dmag[(~near) & (f <= 1000)]))),
        "max_phase_dev_deg": float(np.max(np.abs(dph[~near]))),
        "max_mag_dev_db_near_resonance": float(np.max(np.abs(dmag[near]))),
        "max_phase_dev_deg_near_resonance": float(np.max(np.abs(dph[near]))),
        "integrator_gm_db": gm,
        "integrator_gm_ref_db": reference_margins_db()[axis],
        "phase_crossover_hz": fc,
        "cross_coupling_db_below_100hz": float(np.median(20 * np.log10(np.abs(cross[low])))),
    }


def bode_figure(F):
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    f = F.f_hz
    for j, axis in enumerate("xy"):
        G = reference_axis(axis).tf()
        Gr = np.asarray(G(2j * np.pi * f))
        H = F.direct(axis)
        am, ap = axes[0, j], axes[1, j]
        am.semilogx(f, 20 * np.log10(np.abs(H)), label="twin (MuJoCo, measured)")
        am.semilogx(f, 20 * np.log10(np.abs(Gr)), "--", label="paper model (reference)")
        am.semilogx(f, 20 * np.log10(np.abs(F.cross(axis))), color="0.6", lw=0.8, label=f"cross-coupling into {axis}")
        ap.semilogx(f, np.degrees(np.unwrap(np.angle(H))), label="twin")
        ap.semilogx(f, np.degrees(np.unwrap(np.angle(Gr))), "--", label="reference")
        am.set_title(f"G_c{axis}u{axis}: {axis}-sensor (µm) per {axis}-input (V)")
        am.set_ylabel("magnitude (dB)")
        ap.set_ylabel("phase (deg)")
        ap.set_xlabel("frequency (Hz)")
        am.grid(True, which="both", alpha=0.3)
        ap.grid(True, which="both", alpha=0.3)
        am.legend(fontsize=8)
    fig.suptitle("Open-loop FRF of the twin vs the paper's identified models")
    fig.tight_layout()
    return fig


def main(argv=None) -> int:
    sc = Scenario("frf", __doc__)
    sc.parser.add_argument(
        "--scene",
        choices=["scanner", "lever"],
        default="scanner",
        help="the stage's MJCF scene: scanner, or lever (with the cantilever and contact; slower) (default %(default)s)",
    )
    sc.parser.add_argument("--f-lo-hz", type=float, default=10.0, help="lowest excited line (Hz)")
    sc.parser.add_argument("--f-hi-hz", type=float, default=2000.0, help="highest excited line (Hz)")
    sc.parser.add_argument(
        "--resolution-hz",
        type=float,
        default=0.5,
        help="line spacing = 1/period (Hz); resolve the ~5 Hz half-power width",
    )
    with sc.start(argv) as run:
        args = run.args
        cfg = run.stage_config()
        run.check_overrides_used(cfg)
        resolution = 2.0 if args.quick else args.resolution_hz
        settle = 0.6 if args.quick else 1.0
        stage = Stage(cfg, scene=args.scene)
        period = 1.0 / resolution
        n_ticks = int(2 * (np.ceil(settle / period) + 1) * period * cfg.physics.fs_hz)
        with run.progress(n_ticks, "simulating multisine", "tick") as bar:
            F = measure_stage_frf(stage, args.f_lo_hz, args.f_hi_hz, period_s=period, settle_s=settle, progress=bar)
        run.stage("comparing the FRFs with the paper's models")
        run.summary.update(
            {
                "scene": args.scene,
                "fs_hz": cfg.physics.fs_hz,
                "resolution_hz": resolution,
                "band_hz": [args.f_lo_hz, args.f_hi_hz],
            }
        )
        for axis in "xy":
            run.summary[axis] = compare_axis(F, axis, cfg)
        run.stage("figures and recording")
        run.save_figure(bode_figure(F), "bode.png")
        rec = run.recorder
        rec.log_config(to_dict(cfg))
        for axis in "xy":
            Gr = np.asarray(reference_axis(axis).tf()(2j * np.pi * F.f_hz))
            rec.log_bode(axis, F.f_hz, {"twin": F.direct(axis), "reference": Gr}, figure=bode_png)
            rec.log_bode(f"{axis}_cross", F.f_hz, {"twin": F.cross(axis)})
        x, y = run.summary["x"], run.summary["y"]
        run.finish(
            f"x {x['f_n_hz']:.2f} Hz zeta {x['zeta']:.4f} GM {x['integrator_gm_db']:.1f} dB; "
            f"y {y['f_n_hz']:.2f} Hz zeta {y['zeta']:.4f} GM {y['integrator_gm_db']:.1f} dB; "
            f"coupling {x['cross_coupling_db_below_100hz']:.1f} dB"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
