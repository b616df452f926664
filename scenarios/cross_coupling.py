"""x<->y cross-coupling, paper Fig. 13: a 5 Hz sine over a 12 µm range on one axis, the
measured motion of the other, open loop (feed-forward) vs closed loop (PPF + integral).

Runs the MuJoCo stage (scanner scene) with the configured controller. The driven axis gets
r = A sin(2 pi f t) (A = range/2); the other axis' reference is 0. The rms coupling ratio is
rms(other) / rms(driven) of the sensor readings over the last ``--periods - 1`` periods (the
first period, with the start transient, is skipped).

Outputs: ``summary.json`` (per driven axis: open/closed ratio in % and dB, the reduction in
dB and the closed-form estimate K_I / omega), ``cross_coupling.png`` and a Rerun recording.

    python -m scenarios.cross_coupling --out runs/coupling
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from controllers.discrete import DiscreteController  # noqa: E402
from controllers.loops import ControllerSection, LoopConfig  # noqa: E402
from twin.core.errors import require  # noqa: E402
from twin.sim.runner import Runner  # noqa: E402
from twin.model.stage import Stage  # noqa: E402
from twin.app.scenario import Scenario  # noqa: E402


def _rms(v):
    v = np.asarray(v, dtype=np.float64)
    return float(np.sqrt(np.mean((v - v.mean()) ** 2)))


def main(argv=None):
    sc = Scenario("cross_coupling", __doc__)
    sc.parser.add_argument("--f-hz", type=float, default=5.0, help="drive frequency (Hz, default %(default)g)")
    sc.parser.add_argument("--range-um", type=float, default=12.0, help="peak-to-peak range of the drive (µm)")
    sc.parser.add_argument("--periods", type=int, default=6, help="periods simulated (default %(default)s; --quick: 2)")
    with sc.start(argv) as run:
        cfg = run.stage_config()
        settings = run.config_for(ControllerSection())
        run.check_overrides_used(cfg, settings)
        a = run.args
        require(
            math.isfinite(a.f_hz) and 0 < a.f_hz <= cfg.physics.fs_hz / 20,
            f"--f-hz must be in (0, fs/20 = {cfg.physics.fs_hz / 20:g}] Hz, got {a.f_hz}",
        )
        require(
            math.isfinite(a.range_um) and 0 < a.range_um <= cfg.scanner.range_um,
            f"--range-um must be in (0, scanner.range_um = {cfg.scanner.range_um:g}] µm, got {a.range_um}",
        )
        periods = 2 if a.quick else a.periods
        require(2 <= periods <= 1000, f"--periods must be in [2, 1000], got {periods}")
        fs = cfg.physics.fs_hz
        n = int(round(periods * fs / a.f_hz)) + 1
        t = np.arange(n) / fs
        drive = 0.5 * a.range_um * np.sin(2 * np.pi * a.f_hz * t)
        skip = int(round(fs / a.f_hz))
        closed_loop = settings.controller
        closed_loop.mode = "closed"
        open_loop = LoopConfig(mode="open", x=closed_loop.x, y=closed_loop.y)
        stage = Stage(cfg, scene="scanner")
        rec = run.recorder
        rec.log_config(
            {"f_hz": a.f_hz, "range_um": a.range_um, "periods": periods, "coupling_db": cfg.scanner.coupling_db}
        )
        results = {}
        out = {}
        for i, driven in enumerate(("x", "y")):
            other = 1 - i
            ref = np.zeros((n, 2))
            ref[:, i] = drive
            row = {}
            for mode, loop in (("open", open_loop), ("closed", closed_loop)):
                run.stage(f"{driven} driven, {mode} loop ({n} ticks)")
                res = Runner(stage, DiscreteController(loop, fs), show_progress=run.progress_enabled).run(
                    ref, start_xy_um=[0.0, 0.0], desc=f"{driven} driven, {mode} loop"
                )
                results[(driven, mode)] = res
                s = res.sensor_um[skip:]
                ratio = _rms(s[:, other]) / _rms(s[:, i])
                ratio_true = _rms(res.true_um[skip:, other]) / _rms(res.true_um[skip:, i])
                row[mode] = {
                    "ratio": ratio,
                    "ratio_percent": 100 * ratio,
                    "ratio_db": 20 * math.log10(ratio),
                    "ratio_true_db": 20 * math.log10(ratio_true),
                    "driven_rms_um": _rms(s[:, i]),
                    "other_rms_nm": 1e3 * _rms(s[:, other]),
                }
                base = f"coupling/{driven}_driven/{mode}"
                step = max(1, n // 20000)
                rec.log_scalars(f"{base}/sensor", res.t_s[::step], res.sensor_um[::step])
                rec.log_scalars(f"{base}/voltage", res.t_s[::step], res.u_v[::step])
            ki = closed_loop.axis("yx"[i]).integrator.ki_per_s  # the loop rejecting the coupled motion
            row["reduction_db"] = row["open"]["ratio_db"] - row["closed"]["ratio_db"]
            row["estimate_ki_over_omega_db"] = 20 * math.log10(ki / (2 * math.pi * a.f_hz))
            out[f"{driven}_driven"] = row
        run.summary.update(
            {"f_hz": a.f_hz, "range_um": a.range_um, "periods": periods, "coupling_db": cfg.scanner.coupling_db, **out}
        )
        run.stage("figures")

        fig, axs = plt.subplots(2, 2, figsize=(11, 6), sharex=True)
        for i, driven in enumerate(("x", "y")):
            other = "yx"[i]
            for mode, color in (("open", "tab:blue"), ("closed", "tab:orange")):
                res = results[(driven, mode)]
                axs[0, i].plot(res.t_s, res.sensor_um[:, i], color=color, label=f"{mode} loop")
                axs[1, i].plot(res.t_s, 1e3 * res.sensor_um[:, 1 - i], color=color, label=f"{mode} loop")
            r = out[f"{driven}_driven"]
            axs[0, i].set_title(f"{driven} driven, {a.f_hz:g} Hz, {a.range_um:g} µm range")
            axs[1, i].set_title(
                f"{other}: open {r['open']['ratio_percent']:.2f} %, closed "
                f"{r['closed']['ratio_percent']:.3f} % ({r['reduction_db']:.1f} dB less)"
            )
            axs[0, i].set_ylabel(f"{driven} sensor (µm)")
            axs[1, i].set_ylabel(f"{other} sensor (nm)")
            axs[1, i].set_xlabel("time (s)")
            axs[0, i].legend(loc="upper right")
            for a_ in axs[:, i]:
                a_.grid(True, alpha=0.3)
        fig.suptitle("Fig. 13: cross-coupling, open vs closed loop")
        run.save_figure(fig, "cross_coupling.png")
        xr, yr = out["x_driven"], out["y_driven"]
        run.finish(
            f"y from x: open {xr['open']['ratio_db']:.1f} dB, closed {xr['closed']['ratio_db']:.1f} dB; "
            f"x from y: open {yr['open']['ratio_db']:.1f} dB, closed {yr['closed']['ratio_db']:.1f} dB"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
