"""Spiral tracking, paper Table I and Fig. 14: CAV and CLV scans in closed loop, with and
without input shaping, measured on the MuJoCo twin (scanner scene) with the configured
PPF + integral controller.

Rows: r_end = 6 µm, 512 curves; CAV at omega = 31.4, 94.2, 188.5, 565.5, 754.0, 1131.0
rad/s with shaping ``none``, ``phase`` (paper eqs. 9-10) and ``phase+amplitude``; CLV at
v = omega_end r_end = 0.19, 0.57, 1.13 mm/s (played from r_end to the centre) with shaping
``none`` and ``inversion``. E_rms is eq. (46) from the sensor readings (``e_rms_true_nm``:
from the true position).

Shaping model (``--shaping-model``): ``twin`` (default) is the 2x2 LTI closed loop of the
configured stage, coupling included — what a perfect identification of the twin's closed
loop gives (the MuJoCo loop matches it to picometres); ``reference`` is the paper's two
SISO models with the design controller (no coupling known). The default run adds
``reference`` rows for the fastest CAV and CLV cases to show what the coupling costs.

CLV scans start at r_end with speed v; from rest that is a velocity step, so every CLV run
(shaped or not) is preceded by a run-up (``--run-up-revs`` revolutions at r_end with the
speed ramped from zero, :func:`twin.scan.tracking.run_up`) and E_rms is taken over the scan law
only. Shaped commands are clipped to +-scanner.range_um/2 (the tube's reach).

``--quick``: 32 curves, CAV at 188.5, 565.5, 1131 rad/s and CLV at 1.13 mm/s.
``--engine lti`` runs the LTI closed loop instead of MuJoCo (seconds for the whole table).

    python -m scenarios.tracking --out runs/tracking          # ~35 s on 2 cores
"""

from __future__ import annotations

import math
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from controllers.closed_loop import ClosedLoopModel  # noqa: E402
from controllers.discrete import DiscreteController  # noqa: E402
from controllers.loops import ControllerSection  # noqa: E402
from controllers.shaping import shape_cav  # noqa: E402
from twin.scan import patterns as scan  # noqa: E402
from twin.core.errors import ConfigError, require  # noqa: E402
from twin.model.lti import StagePlant, simulate_closed_loop  # noqa: E402
from twin.app.scenario import Scenario  # noqa: E402
from twin.scan.tracking import e_rms_by_radius, e_rms_nm, radial_error_um, run_up  # noqa: E402
from twin.sim.runner import RunResult  # noqa: E402
from twin.core.config import field_default, help_text  # noqa: E402
from twin.imaging import ImagingConfig  # noqa: E402

PAPER_OMEGAS = (31.4, 94.2, 188.5, 565.5, 754.0, 1131.0)
PAPER_CLV_OMEGA_END = (31.4, 94.2, 188.5)  # v = omega_end * r_end = 0.19, 0.57, 1.13 mm/s
CAV_SHAPINGS = ("none", "phase", "phase+amplitude")
CLV_SHAPINGS = ("none", "inversion")
CLV_BANDS_UM = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0)


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"expected a comma-separated list of numbers, got {text!r}") from None


def phase_only_prediction_nm(traj, tx: complex, ty: complex, alpha_x: float, alpha_y: float) -> float:
    """Steady-state E_rms (nm) of a CAV spiral commanded as r (cos(th + ax), sin(th + ay)) through
    per-axis responses tx, ty: r_a = r |(tx e^{j ax}, -j ty e^{j ay}) . e^{j th}| (closed form in theta)."""
    th = np.linspace(0, 2 * np.pi, 721)[:-1]
    cx = np.real(tx * np.exp(1j * (th + alpha_x)))
    cy = np.real(-1j * ty * np.exp(1j * (th + alpha_y)))
    g = np.hypot(cx, cy)  # output radius per unit commanded radius
    r_rms = float(np.sqrt(np.mean(traj.r_um**2)))
    return float(r_rms * np.sqrt(np.mean((1 - g) ** 2)) * 1e3)


class Engine:
    """Runs one reference on the MuJoCo stage or on the LTI model of the same loop."""

    def __init__(self, kind: str, cfg, loop, show_progress: bool):
        self.kind = kind
        self.cfg = cfg
        self.loop = loop
        self.fs = cfg.physics.fs_hz
        self.show_progress = show_progress
        if kind == "mujoco":
            from twin.model.stage import Stage

            self.stage = Stage(cfg, scene="scanner")
        self.plant = StagePlant.from_stage_config(cfg)

    def run(self, ref_um, cmd_um, desc: str):
        ctrl = DiscreteController(self.loop, self.fs)
        if self.kind == "mujoco":
            from twin.sim.runner import Runner

            return Runner(self.stage, ctrl, show_progress=self.show_progress).run(
                ref_um, cmd_um, start_xy_um=cmd_um[0], desc=desc
            )
        t0 = time.perf_counter()
        res = simulate_closed_loop(self.plant, ctrl, cmd_um, start_xy_um=cmd_um[0])
        res.wall_s = time.perf_counter() - t0
        return res


def main(argv=None):
    sc = Scenario("tracking", __doc__)
    p = sc.parser
    p.add_argument(
        "--radius-um",
        type=float,
        default=field_default(ImagingConfig, "radius_um"),
        help=help_text(ImagingConfig, "radius_um", "end radius r_end"),
    )
    p.add_argument("--curves", type=int, default=None, help="number of curves (default 512; --quick 32)")
    p.add_argument("--omegas", default=None, help="CAV angular velocities, rad/s, comma-separated (default: Table I)")
    p.add_argument(
        "--clv-omega-end",
        default=None,
        help="CLV omega_end = v / r_end, rad/s, comma-separated (default 31.4,94.2,188.5)",
    )
    p.add_argument("--shapings", default=None, help="subset of none,phase,phase+amplitude,inversion (default all)")
    p.add_argument("--modes", default="cav,clv", help="cav, clv or both (default)")
    p.add_argument(
        "--shaping-model",
        choices=("twin", "reference"),
        default="twin",
        help="closed-loop model the shaping uses (see above)",
    )
    p.add_argument("--no-reference-rows", action="store_true", help="skip the extra reference-model rows")
    p.add_argument("--engine", choices=("mujoco", "lti"), default="mujoco", help="simulate on MuJoCo (default) or LTI")
    p.add_argument(
        "--run-up-revs", type=float, default=1.0, help="CLV run-up in revolutions at omega_end (default %(default)g)"
    )
    with sc.start(argv) as run:
        a = run.args
        cfg = run.stage_config()
        settings = run.config_for(ControllerSection())
        run.check_overrides_used(cfg, settings)
        loop = settings.controller
        loop.mode = "closed"
        fs = cfg.physics.fs_hz
        radius = a.radius_um
        require(
            math.isfinite(radius) and 0 < radius <= cfg.scanner.range_um / 2,
            f"--radius-um must be in (0, scanner.range_um/2 = {cfg.scanner.range_um / 2:g}] µm, got {radius}",
        )
        curves = a.curves if a.curves is not None else (32 if a.quick else 512)
        require(isinstance(curves, int) and 2 <= curves <= 100_000, f"--curves must be in [2, 100000], got {curves}")
        omegas = _floats(a.omegas) if a.omegas else ([188.5, 565.5, 1131.0] if a.quick else list(PAPER_OMEGAS))
        clv_w = _floats(a.clv_omega_end) if a.clv_omega_end else ([188.5] if a.quick else list(PAPER_CLV_OMEGA_END))
        modes = [m.strip() for m in a.modes.split(",") if m.strip()]
        require(set(modes) <= {"cav", "clv"} and modes, f"--modes must list cav and/or clv, got {a.modes!r}")
        shapings = [s.strip() for s in a.shapings.split(",")] if a.shapings else list(CAV_SHAPINGS + CLV_SHAPINGS)
        bad = set(shapings) - set(CAV_SHAPINGS + CLV_SHAPINGS)
        require(not bad, f"--shapings: unknown {sorted(bad)}; allowed none, phase, phase+amplitude, inversion")
        for w in omegas + clv_w:
            require(math.isfinite(w) and w > 0, f"angular velocities must be > 0 rad/s, got {w}")
        require(
            0 <= a.run_up_revs <= 100 and math.isfinite(a.run_up_revs),
            f"--run-up-revs must be in [0, 100], got {a.run_up_revs}",
        )
        cmd_limit = cfg.scanner.range_um / 2

        models = {
            "twin": ClosedLoopModel(StagePlant.from_stage_config(cfg), loop, fs),
            "reference": ClosedLoopModel(StagePlant.from_reference(fs, cfg.sensor.bandwidth_hz), loop, fs),
        }
        default_model = a.shaping_model
        engine = Engine(a.engine, cfg, loop, run.progress_enabled)
        rec = run.recorder
        rec.log_config(
            {
                "radius_um": radius,
                "curves": curves,
                "fs_hz": fs,
                "engine": a.engine,
                "shaping_model": default_model,
                "controller": loop.__class__.__name__,
            }
        )

        # -- the list of runs ---------------------------------------------------------------
        jobs = []
        if "cav" in modes:
            for w in omegas:
                for s in CAV_SHAPINGS:
                    if s in shapings:
                        jobs.append(("cav", w, s, default_model))
            if not a.no_reference_rows and default_model != "reference" and omegas:
                for s in ("phase", "phase+amplitude"):
                    if s in shapings:
                        jobs.append(("cav", max(omegas), s, "reference"))
        if "clv" in modes:
            for w in clv_w:
                for s in CLV_SHAPINGS:
                    if s in shapings:
                        jobs.append(("clv", w, s, default_model))
            if not a.no_reference_rows and default_model != "reference" and clv_w and "inversion" in shapings:
                jobs.append(("clv", max(clv_w), "inversion", "reference"))

        rows, keep = [], {}
        run.summary.update(
            {
                "radius_um": radius,
                "curves": curves,
                "fs_hz": fs,
                "engine": a.engine,
                "shaping_model": default_model,
                "pitch_um": scan.pitch_um(radius, curves),
                "cmd_limit_um": cmd_limit,
                "rows": rows,
            }
        )
        for i, (mode, w, shaping, model_name) in enumerate(jobs, 1):
            run.stage(f"run {i}/{len(jobs)}: {mode.upper()} {w:g} rad/s, shaping {shaping}")
            model = models[model_name]
            if mode == "cav":
                traj = scan.cav_spiral(radius, curves, w, fs)
                lead = np.zeros((0, 2))
            else:
                traj = scan.clv_spiral(radius, curves, w * radius, fs, reverse=True, min_first_revolution_samples=1.0)
                lead = run_up(traj.xy_um, fs, a.run_up_revs * 2 * math.pi / w)
            m = len(lead)
            desired = np.vstack([lead, traj.xy_um])
            row = {
                "mode": mode,
                ("omega_rad_s" if mode == "cav" else "v_mm_s"): (w if mode == "cav" else round(w * radius * 1e-3, 4)),
                "shaping": shaping,
                "model": model_name if shaping != "none" else None,
            }
            if mode == "clv":
                row["omega_end_rad_s"] = w
                row["run_up_s"] = m / fs
            info = {}
            if shaping == "none":
                cmd = desired
            elif mode == "cav":
                tx, ty = model.cav_equivalents(w, mimo=True)
                sh = shape_cav(traj, tx, ty, method=shaping)
                cmd = np.clip(sh.xy_um, -cmd_limit, cmd_limit)
                info = {k: sh.info[k] for k in ("alpha_x_deg", "alpha_y_deg", "gain_x", "gain_y")}
                if shaping == "phase":
                    info["predicted_phase_only_nm"] = phase_only_prediction_nm(
                        traj, tx, ty, sh.info["alpha_x_rad"], sh.info["alpha_y_rad"]
                    )
            else:
                inv = model.invert(desired[:, 0], desired[:, 1], cmd_limit, mimo=True)
                cmd = inv.cmd_um
                info = {
                    "clipped_samples": inv.clipped,
                    "coupling_iterations": inv.iterations,
                    "dropped_zeros": inv.dropped_zeros,
                }
            label = f"{mode}_{w:g}_{shaping}" + (
                "_reference" if model_name == "reference" and shaping != "none" else ""
            )
            try:
                res = engine.run(desired, cmd, desc=label)
            except Exception:
                run.summary["failed_row"] = label
                raise
            sens = res.sensor_um[m:]
            true = res.true_um[m:]
            row.update(
                {
                    "e_rms_nm": e_rms_nm(traj.r_um, sens),
                    "e_rms_true_nm": e_rms_nm(traj.r_um, true),
                    "t_total_s": traj.t_total_s,
                    "ticks": len(desired),
                    "wall_s": round(float(res.wall_s), 3),
                    "max_cmd_um": float(np.abs(cmd).max()),
                }
            )
            row["e_rms_percent_of_diameter"] = 100 * row["e_rms_nm"] * 1e-3 / (2 * radius)
            if mode == "cav" and shaping == "none":
                T = model.frequency_response(w / (2 * math.pi))[:, :, 0]
                row["closed_loop_gain"] = [abs(T[0, 0]), abs(T[1, 1])]
            if mode == "clv":
                row["bands"] = e_rms_by_radius(traj.r_um, sens, CLV_BANDS_UM + (radius * 1.0001,))
            row.update(info)
            rows.append(row)
            run.say(
                f"  {label:34s} E_rms {row['e_rms_nm']:9.2f} nm  ({row['e_rms_percent_of_diameter']:.3f} % of "
                f"2 r_end), t_total {traj.t_total_s:.2f} s, wall {row['wall_s']:.1f} s"
            )
            # recording: decimated radial error per row, full signals for the fastest rows
            err = radial_error_um(traj.r_um, sens)
            step = max(1, len(err) // 20_000)
            rec.log_scalars(f"tracking/{label.replace('+', '_')}/error_radial_um", res.t_s[m::step], err[::step])
            featured = (
                mode == "cav" and w == max(omegas) and shaping == "phase+amplitude" and model_name == default_model
            )
            if featured and isinstance(res, RunResult):  # the documented scanner/... paths for one run
                rec.log_run(res)
                run.summary["recorded_run"] = label
            key = (mode, shaping, model_name)
            if mode == "cav" and w == max(omegas) or mode == "clv" and w == max(clv_w):
                keep[key] = {
                    "sens": sens.astype(np.float32),
                    "ref": traj.xy_um.astype(np.float32),
                    "label": label,
                    "w": w,
                    "e_rms_nm": row["e_rms_nm"],
                }
            run.write_summary()

        # -- table --------------------------------------------------------------------------
        run.say(f"\nTable I (twin, {a.engine}, r_end = {radius:g} µm, {curves} curves, fs = {fs:g} Hz)")
        run.say(
            f"  {'mode':4s} {'omega / v':>14s} {'shaping':16s} {'model':9s} {'E_rms (nm)':>10s} {'% of 2r':>8s} "
            f"{'t_total (s)':>11s}"
        )
        for r in rows:
            sp = f"{r['omega_rad_s']:.1f} rad/s" if r["mode"] == "cav" else f"{r['v_mm_s']:.3f} mm/s"
            run.say(
                f"  {r['mode']:4s} {sp:>14s} {r['shaping']:16s} {str(r['model'] or '-'):9s} {r['e_rms_nm']:10.2f} "
                f"{r['e_rms_percent_of_diameter']:8.3f} {r['t_total_s']:11.2f}"
            )

        # -- figures ------------------------------------------------------------------------
        run.stage("figures")
        _figures(run, rows, keep, radius, omegas, clv_w)
        fastest = [
            r
            for r in rows
            if r["mode"] == "cav"
            and r.get("omega_rad_s") == max(omegas, default=None)
            and r["shaping"] == "phase+amplitude"
            and r["model"] == default_model
        ]
        line = f"{len(rows)} rows"
        if fastest:
            line += f"; CAV {max(omegas):g} rad/s phase+amplitude E_rms {fastest[0]['e_rms_nm']:.1f} nm"
        run.finish(line)
    return 0


def _figures(run, rows, keep, radius, omegas, clv_w):
    cav = [r for r in rows if r["mode"] == "cav" and (r["model"] in (None, run.args.shaping_model))]
    if cav:
        fig, ax = plt.subplots(figsize=(6.5, 4.5))
        for s, mk in (("none", "o-"), ("phase", "s-"), ("phase+amplitude", "^-")):
            pts = sorted((r["omega_rad_s"], r["e_rms_nm"]) for r in cav if r["shaping"] == s)
            if pts:
                ax.loglog(*zip(*pts), mk, label=s)
        ax.axhline(0.003 * 2 * radius * 1e3, color="k", ls=":", lw=0.8, label="0.3 % of 2 r_end")
        ax.set_xlabel("omega (rad/s)")
        ax.set_ylabel("E_rms (nm)")
        ax.set_title("CAV tracking error vs scan speed")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
        run.save_figure(fig, "cav_error.png")
    default = run.args.shaping_model
    layout = [
        [("cav", s, default if s != "none" else default) for s in CAV_SHAPINGS],
        [("clv", s, default) for s in CLV_SHAPINGS],
    ]
    layout = [[k for k in line if k in keep] for line in layout]
    layout = [line for line in layout if line]
    if layout:
        ncol = max(len(line) for line in layout)
        fig, axs = plt.subplots(len(layout), ncol, figsize=(3.8 * ncol, 3.9 * len(layout)), squeeze=False)
        for i, line in enumerate(layout):
            for j in range(ncol):
                ax = axs[i, j]
                if j >= len(line):
                    ax.axis("off")
                    continue
                mode, shaping, model = line[j]
                v = keep[line[j]]
                ref, sens = v["ref"], v["sens"]
                if mode == "cav":  # radius vs angle over the last two revolutions (the outer edge)
                    nrev = int(round(2 * np.pi * 2 / (v["w"] / run.summary["fs_hz"])))
                    sl = slice(max(0, len(ref) - nrev), len(ref))
                    th = np.arange(sl.stop - sl.start) * v["w"] / run.summary["fs_hz"]
                    ax.plot(th, np.hypot(*ref[sl].T.astype(float)), color="0.55", lw=1.0, label="reference")
                    ax.plot(th, np.hypot(*sens[sl].T.astype(float)), color="tab:red", lw=0.8, label="measured (sensor)")
                    ax.set_xlabel("angle over the last two turns (rad)")
                    ax.set_ylabel("radius (µm)")
                else:  # the centre, where the CLV spiral outruns the loop
                    c, h = np.array([0.0, 0.0]), 0.5
                    for xy, color, lab in ((ref, "0.55", "reference"), (sens, "tab:red", "measured (sensor)")):
                        pts = xy.astype(float).copy()
                        pts[~np.all(np.abs(pts - c) < 1.5 * h, axis=1)] = np.nan  # break the line outside
                        ax.plot(pts[:, 0], pts[:, 1], color=color, lw=0.8, label=lab)
                    ax.set_xlim(c[0] - h, c[0] + h)
                    ax.set_ylim(c[1] - h, c[1] + h)
                    ax.set_aspect("equal")
                    ax.set_xlabel("x (µm)")
                    ax.set_ylabel("y (µm)")
                e = v["e_rms_nm"]
                ax.set_title(
                    f"{mode.upper()} {v['w']:g} rad/s, {shaping}"
                    + ("" if shaping == "none" else f" ({model})")
                    + f"\nE_rms {e:.1f} nm",
                    fontsize=9,
                )
        axs[0, 0].legend(loc="lower left", fontsize=7)
        fig.suptitle("Fig. 14: CAV radius at the outer edge; CLV trajectory at the centre")
        fig.tight_layout()
        run.save_figure(fig, "trajectories.png")
    clv = [r for r in rows if r["mode"] == "clv"]
    if clv:
        fig, ax = plt.subplots(figsize=(6.5, 4.5))
        for r in clv:
            b = r["bands"]
            mids = [0.5 * (x["r_lo_um"] + x["r_hi_um"]) for x in b]
            ax.semilogy(
                mids,
                [x["e_rms_nm"] for x in b],
                "o-",
                label=f"{r['v_mm_s']:.2f} mm/s {r['shaping']}" + (" (ref.)" if r["model"] == "reference" else ""),
            )
        ax.set_xlabel("desired radius (µm)")
        ax.set_ylabel("E_rms in the band (nm)")
        ax.set_title("CLV: where the error is")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        run.save_figure(fig, "clv_error_vs_radius.png")


if __name__ == "__main__":
    raise SystemExit(main())
