"""Controller design, paper Sec. V (Figs. 11-12): PPF damping + integral tracking, per axis.

Designs both axes in discrete time at the controller rate (ZOH and IO delay included) on
the paper's reference models (default) or on the configured stage (``--plant stage``):
the PPF that minimises the damped plant's resonant peak under K(0)G(0) < 1, then the
integral gain with the highest closed-loop -3 dB bandwidth at GM >= 6 dB, PM >= 45 deg.
With ``--from-config`` it analyses the configured coefficients instead
(``--set controller.x.integrator.ki_per_s=...``).

Outputs: ``summary.json`` (per axis: gm_undamped_db, gm_damped_db, ki, ppf {gamma,
omega_f, zeta_f}, peak_reduction_db, bandwidth_hz, gm_db, pm_deg and more, plus the
``controller`` section to reuse with ``--set``), ``damping.png`` (Fig. 11: open loop vs
PPF-damped), ``closed_loop.png`` (Fig. 12: closed loop and x<->y cross-coupling, open vs
closed) and a Rerun recording of the Bode data.

    python -m scenarios.controller_design --out runs/design
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from controllers.design import DesignSpec, analyse_axis, design, design_grid, loop_response  # noqa: E402
from controllers.discrete import DiscreteController  # noqa: E402
from controllers.loops import ControllerSection, LoopConfig  # noqa: E402
from twin.core import config as tconfig  # noqa: E402
from twin.ident.plots import bode_png  # noqa: E402
from twin.model.lti import AxisPlant, StagePlant, closed_loop_frequency_response, freqresp  # noqa: E402
from twin.app.scenario import Scenario  # noqa: E402

SUMMARY_KEYS = ("gm_undamped_db", "gm_damped_db", "ki", "ppf", "peak_reduction_db", "bandwidth_hz", "gm_db", "pm_deg")


def _db(h):
    return 20 * np.log10(np.maximum(np.abs(h), 1e-300))


def _deg(h):
    return np.degrees(np.unwrap(np.angle(h)))


def axis_summary(rep) -> dict:
    """The summary.json row of one axis: the issue's keys first, then the rest of the report."""
    d = rep.to_dict()
    out = {k: d[k] for k in SUMMARY_KEYS}
    out.update({k: v for k, v in d.items() if k not in out and k != "axis"})
    return out


def coupling_reduction(plant: StagePlant, loop: LoopConfig, fs_hz: float, f_hz: np.ndarray) -> dict:
    """Open-loop vs closed-loop cross-coupling |y/r_x|, |x/r_y| (sensor) at ``f_hz``."""
    closed = DiscreteController(loop, fs_hz)
    open_ = DiscreteController(LoopConfig(mode="open", x=loop.x, y=loop.y), fs_hz)
    Tc = closed_loop_frequency_response(plant, closed, f_hz)
    To = closed_loop_frequency_response(plant, open_, f_hz)
    return {"f_hz": f_hz, "open": To, "closed": Tc}


def add_arguments(parser) -> None:
    """The scenario's own options: the design model, --from-config, the margins, --force."""
    parser.add_argument(
        "--plant",
        choices=("reference", "stage"),
        default="reference",
        help="design model: the paper's identified models (default) or the configured stage",
    )
    parser.add_argument(
        "--from-config",
        action="store_true",
        help="analyse the configured controller coefficients instead of designing new ones",
    )
    parser.add_argument("--gm-min-db", type=float, default=6.0, help="gain margin target (dB, default %(default)g)")
    parser.add_argument("--pm-min-deg", type=float, default=45.0, help="phase margin target (deg, default %(default)g)")
    parser.add_argument("--force", action="store_true", help="report an unstable design instead of refusing it")


def design_loops(args, settings, plants: dict, spec: DesignSpec, fs_hz: float):
    """The loop and the per-axis reports: the configured coefficients analysed (``--from-config``)
    or a new PPF + integral design."""
    if not args.from_config:
        return design(plants, spec, force=args.force)
    loop = settings.controller
    loop.mode = "closed"
    reports = {
        ax: analyse_axis(plants[ax].discrete(fs_hz), loop.axis(ax), ax, spec, force=args.force) for ax in ("x", "y")
    }
    return loop, reports


def design_summary(plant: str, fs_hz: float, spec: DesignSpec, plants: dict, reports: dict, loop) -> dict:
    """The summary.json keys of the design: the plants, the per-axis reports, the controller and
    its ``--set`` options."""
    out = {
        "plant": plant,
        "fs_hz": fs_hz,
        "spec": {"gm_min_db": spec.gm_min_db, "pm_min_deg": spec.pm_min_deg, "ppf_dc_max": spec.ppf_dc_max},
        "plants": {
            ax: {
                "f_n_hz": p.f_n_hz,
                "zeta": p.zeta,
                "delay_us": p.delay_s * 1e6,
                "sensor_bw_hz": p.sensor_bw_hz,
                "effective_delay_us": p.effective_delay_s(fs_hz) * 1e6,
            }
            for ax, p in plants.items()
        },
    }
    for ax in ("x", "y"):
        out[ax] = axis_summary(reports[ax])
    out["controller"] = tconfig.to_dict(loop)
    out["set_options"] = [
        f"controller.{ax}.{k}={v:.6g}"
        for ax in ("x", "y")
        for k, v in (
            ("ppf.gamma", loop.axis(ax).ppf.gamma),
            ("ppf.omega_f_rad_s", loop.axis(ax).ppf.omega_f_rad_s),
            ("ppf.zeta_f", loop.axis(ax).ppf.zeta_f),
            ("integrator.ki_per_s", loop.axis(ax).integrator.ki_per_s),
        )
    ]
    return out


def axis_responses(plants: dict, loop, spec: DesignSpec, fs_hz: float, quick: bool) -> dict:
    """Per axis: the design grid ``f`` (Hz), the plant ``G``, the PPF-damped ``Td`` and the closed loop ``T``."""
    resp = {}
    for ax in ("x", "y"):
        P = plants[ax].discrete(fs_hz)
        f = design_grid(P, n_log=800 if quick else 3000)
        G = freqresp(P, f)
        a = loop.axis(ax)
        lr = loop_response(G, f, a.ppf, a.integrator.ki_per_s, fs_hz, spec.integrator_method)
        resp[ax] = {"f": f, "G": G, "Td": lr.Td, "T": lr.T}
    return resp


def coupling_summary(coupling_db: float, fc: np.ndarray, cc: dict) -> dict:
    """The summary.json ``cross_coupling`` section: open and closed loop at 5 Hz, the reduction."""
    low = fc <= 80.0
    red_yx = _db(cc["open"][1, 0]) - _db(cc["closed"][1, 0])
    red_xy = _db(cc["open"][0, 1]) - _db(cc["closed"][0, 1])
    f_20 = {
        k: float(fc[np.argmax(r < 20.0)]) if np.any(r < 20.0) else math.inf
        for k, r in (("y_from_x", red_yx), ("x_from_y", red_xy))
    }
    return {
        "coupling_db": coupling_db,
        "open_db_at_5hz": {
            "y_from_x": float(np.interp(5.0, fc, _db(cc["open"][1, 0]))),
            "x_from_y": float(np.interp(5.0, fc, _db(cc["open"][0, 1]))),
        },
        "closed_db_at_5hz": {
            "y_from_x": float(np.interp(5.0, fc, _db(cc["closed"][1, 0]))),
            "x_from_y": float(np.interp(5.0, fc, _db(cc["closed"][0, 1]))),
        },
        "min_reduction_below_80hz_db": {"y_from_x": float(red_yx[low].min()), "x_from_y": float(red_xy[low].min())},
        "reduction_at_80hz_db": {
            "y_from_x": float(np.interp(80.0, fc, red_yx)),
            "x_from_y": float(np.interp(80.0, fc, red_xy)),
        },
        "f_reduction_below_20db_hz": f_20,
        "note": "below crossover the reduction is ~K_I/omega (the integrator's loop gain); 20 dB needs K_I >= 10 omega",
    }


def damping_figure(resp: dict, reports: dict, fs_hz: float):
    """Fig. 11: the open-loop and the PPF-damped responses per axis."""
    fig, axs = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for j, ax in enumerate(("x", "y")):
        r = resp[ax]
        axs[0, j].semilogx(r["f"], _db(r["G"]), label="open loop G")
        axs[0, j].semilogx(r["f"], _db(r["Td"]), label="PPF-damped T_d")
        axs[1, j].semilogx(r["f"], _deg(r["G"]))
        axs[1, j].semilogx(r["f"], _deg(r["Td"]))
        rep = reports[ax]
        axs[0, j].set_title(
            f"{ax}: peak reduced by {rep.peak_reduction_db:.1f} dB (abs. {rep.peak_reduction_abs_db:.1f} dB)"
        )
        axs[0, j].legend(loc="lower left")
        axs[1, j].set_xlabel("frequency (Hz)")
        axs[0, j].set_ylabel("magnitude (dB)")
        axs[1, j].set_ylabel("phase (deg)")
        for a_ in axs[:, j]:
            a_.grid(True, which="both", alpha=0.3)
            a_.set_xlim(10, 0.5 * fs_hz)
    fig.suptitle("Fig. 11: open-loop and PPF-damped frequency responses")
    return fig


def closed_loop_figure(resp: dict, reports: dict, fc: np.ndarray, cc: dict, fs_hz: float):
    """Fig. 12: the closed loop per axis, and the cross-coupling open vs closed."""
    fig, axs = plt.subplots(2, 2, figsize=(11, 7))
    for j, ax in enumerate(("x", "y")):
        r = resp[ax]
        rep = reports[ax]
        axs[0, j].semilogx(r["f"], _db(r["G"]), label="open loop G", alpha=0.6)
        axs[0, j].semilogx(r["f"], _db(r["T"]), label="closed loop T")
        axs[0, j].axhline(-3, color="k", lw=0.6, ls=":")
        axs[0, j].axvline(rep.bandwidth_hz, color="r", lw=0.6, ls="--", label=f"-3 dB: {rep.bandwidth_hz:.0f} Hz")
        axs[0, j].set_title(f"{ax}: GM {rep.gm_db:.1f} dB, PM {rep.pm_deg:.1f} deg, K_I {rep.ki:.0f}")
        axs[0, j].set_ylim(-60, 45)
        axs[0, j].legend(loc="lower left")
        axs[0, j].set_ylabel("magnitude (dB)")
        axs[0, j].set_xlim(1, 0.5 * fs_hz)
        i, k = (1, 0) if ax == "x" else (0, 1)
        lab = "y from r_x" if ax == "x" else "x from r_y"
        axs[1, j].semilogx(fc, _db(cc["open"][i, k]), label=f"open loop ({lab})")
        axs[1, j].semilogx(fc, _db(cc["closed"][i, k]), label=f"closed loop ({lab})")
        axs[1, j].axvline(80, color="k", lw=0.6, ls=":")
        axs[1, j].set_ylabel("cross-coupling (dB)")
        axs[1, j].set_xlabel("frequency (Hz)")
        axs[1, j].legend(loc="lower right")
        axs[1, j].set_xlim(1, 0.5 * fs_hz)
        for a_ in axs[:, j]:
            a_.grid(True, which="both", alpha=0.3)
    fig.suptitle("Fig. 12: closed loop and cross-coupling, open vs closed")
    return fig


def record_design(rec, summary: dict, resp: dict, fc: np.ndarray, cc: dict) -> None:
    """The recording: the design's summary and the Bode data (damping, closed loop, cross-coupling)."""
    rec.log_config({"summary": {k: summary[k] for k in ("plant", "fs_hz", "spec", "plants", "controller")}})
    for ax in ("x", "y"):
        r = resp[ax]
        rec.log_bode(f"{ax}/damping", r["f"], {"open loop G": r["G"], "damped T_d": r["Td"]}, figure=bode_png)
        rec.log_bode(f"{ax}/closed_loop", r["f"], {"open loop G": r["G"], "closed loop T": r["T"]}, figure=bode_png)
    rec.log_bode(
        "cross_coupling",
        fc,
        {
            "open y/r_x": cc["open"][1, 0],
            "closed y/r_x": cc["closed"][1, 0],
            "open x/r_y": cc["open"][0, 1],
            "closed x/r_y": cc["closed"][0, 1],
        },
        figure=bode_png,
    )


def main(argv=None):
    sc = Scenario("controller_design", __doc__)
    add_arguments(sc.parser)
    with sc.start(argv) as run:
        cfg = run.stage_config()
        settings = run.config_for(ControllerSection())
        run.check_overrides_used(cfg, settings)
        fs = cfg.physics.fs_hz
        spec = DesignSpec(
            gm_min_db=run.args.gm_min_db,
            pm_min_deg=run.args.pm_min_deg,
            fs_hz=fs,
            integrator_method=settings.controller.integrator_method,
        ).validate()
        if run.args.plant == "reference":
            plants = {ax: AxisPlant.from_reference(ax, fs, cfg.sensor.bandwidth_hz) for ax in ("x", "y")}
        else:
            plants = {ax: AxisPlant.from_stage_config(cfg, ax) for ax in ("x", "y")}
        run.stage("analysing the configured loops" if run.args.from_config else "designing the PPF + integral loops")
        loop, reports = design_loops(run.args, settings, plants, spec, fs)
        run.summary.update(design_summary(run.args.plant, fs, spec, plants, reports, loop))

        run.stage("frequency responses and cross-coupling")
        resp = axis_responses(plants, loop, spec, fs, run.args.quick)
        stage_plant = StagePlant(plants["x"], plants["y"], cfg.scanner.coupling_db)
        fc = np.logspace(0, math.log10(0.45 * fs), 300 if run.args.quick else 1200)
        cc = coupling_reduction(stage_plant, loop, fs, fc)
        run.summary["cross_coupling"] = coupling_summary(cfg.scanner.coupling_db, fc, cc)

        run.stage("figures")
        run.save_figure(damping_figure(resp, reports, fs), "damping.png")
        run.save_figure(closed_loop_figure(resp, reports, fc, cc, fs), "closed_loop.png")

        record_design(run.recorder, run.summary, resp, fc, cc)
        rx, ry = reports["x"], reports["y"]
        run.finish(
            f"x: K_I {rx.ki:.0f} ({rx.ki_gain_ratio:.0f}x), bw {rx.bandwidth_hz:.0f} Hz, GM {rx.gm_db:.1f} dB, "
            f"PM {rx.pm_deg:.1f} deg; y: K_I {ry.ki:.0f} ({ry.ki_gain_ratio:.0f}x), bw {ry.bandwidth_hz:.0f} Hz, "
            f"GM {ry.gm_db:.1f} dB, PM {ry.pm_deg:.1f} deg"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
