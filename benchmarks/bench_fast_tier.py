"""Benchmark 2: real-time factor of the fast tier, and its ratio to a pure LTI simulation.

Target: the fast tier on the paper-size scan (CAV 5 Hz, 512 curves, r = 6 µm:
scanner closed loop in MuJoCo + lever pass with contact at 1 µs) runs at a real-time factor
>= 20, and within 3x of a pure LTI simulation of the same closed loop
(twin.model.lti.simulate_closed_loop), measured in the same run. Everything here runs the linear
tube (``--set scanner.hysteresis=off --set scanner.creep=off``), the model the LTI reference
simulates; what the piezo's drive chain adds is ``bench_piezo.py``'s ratio.

The fast tier as ``scenarios/imaging.py`` runs it by default, stage by stage, on the whole
scan (measured, not extrapolated; ``--seconds S`` runs the last S s and extrapolates):

1. plan + MIMO shaping of the commands;
2. the scanner closed loop in MuJoCo, solved through MuJoCo's own tick map and verified by a
   sampled MuJoCo replay (twin.sim.loop_solve; ``imaging.loop_verify = "sample"``), and for
   reference with the full replay (every tick re-stepped in MuJoCo, ``loop_verify = "full"``);
3. the lever pass, both ways:
   - event-driven (twin.sim.lever.events; ``imaging.lever_stepping = "events"``): the
     contact stepped by MuJoCo at 1 µs in windows around pillar edges, on ``--threads``;
   - quasi-static (twin.sim.lever.quasistatic; ``imaging.lever_stepping = "quasi-static"``): MuJoCo's
     static contact equilibrium at every sample, checked against ~5 % of the windows stepped at 1 µs;
   - and ``auto`` (the default), which picks one of the two from the scan before stepping, with
     the table's cost in event-pass steps measured in the same run (its cost model's constant);
4. the image (spiral -> 512 x 512 map + apply).

The real-time factor is reported for both lever passes; the quasi-static image is compared with
the event-driven one on the whole scan (and both with the dense pass on the reference segment).

In the same run, for the ratios: the LTI closed loop on the whole scan, and on a
``--reference-seconds`` segment at the end of the scan (extrapolated): the scanner loop tick by
tick in Python (``method="tick"``, the reference the linear solve must reproduce) and the dense
lever pass (every 1 µs step, ``imaging.lever_stepping = "dense"``).

Examples:
    python benchmarks/bench_fast_tier.py
    python benchmarks/bench_fast_tier.py --repeat 5 --json fast.json
    python benchmarks/bench_fast_tier.py --seconds 5 --threads 1
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np

import _common  # noqa: F401  (puts the source checkout on sys.path)
import _measure as M
from twin.imaging import run_lever_pass, run_scanner_loop, scanner_runner
from _common import Bench, best_of, timed


def main(argv=None) -> int:
    b = Bench("bench_fast_tier", __doc__)
    p = b.parser
    p.add_argument("--freq-hz", type=float, default=5.0, help="CAV scan frequency (Hz, default 5)")
    p.add_argument("--curves", type=int, default=512, help="curves (default 512)")
    p.add_argument("--radius-um", type=float, default=6.0, help="scan radius (µm, default 6)")
    p.add_argument("--fs-hz", type=float, default=20_000.0, help="controller rate (Hz, default 20000)")
    p.add_argument(
        "--seconds",
        type=float,
        default=0.0,
        help="run the pipeline on only the last S s of the scan and extrapolate (default 0 = whole scan)",
    )
    p.add_argument(
        "--reference-seconds",
        type=float,
        default=1.0,
        help="segment (end of the scan) for the tick-by-tick loop and the dense lever pass (default 1 s)",
    )
    p.add_argument("--threads", type=int, default=2, help="lever-pass and replay threads (default 2)")
    a = b.parse(argv)
    if a.seconds < 0 or a.reference_seconds <= 0:
        b.parser.error("--seconds must be >= 0 and --reference-seconds > 0")

    t, scan = timed(
        lambda: M.cav_plan(a.freq_hz, a.curves, a.radius_um, a.fs_hz, a.seconds or None, "end", linear_tube=True)
    )
    plan_s = t.wall_s
    S, S_full = scan.seconds, scan.full_seconds
    extrapolated = S < S_full - 1e-9
    how = f"extrapolated from the last {S:.3g} s" if extrapolated else "measured on the whole scan"
    b.say(
        f"scan: CAV {a.freq_hz:g} Hz, {a.curves} curves, r = {a.radius_um:g} µm at {a.fs_hz:g} Hz: {S_full:.2f} s "
        f"({len(scan.traj.t_s)} ticks); pipeline on {S:.3f} s; plan + shaping {plan_s:.2f} s (load {t.load1:.2f})"
    )
    whole = scan.whole() if extrapolated else scan

    # -- the pipeline ---------------------------------------------------------------------------
    from twin.model.lti import StagePlant

    plant = StagePlant.from_stage_config(scan.cfg)
    m_lti = b.add(
        best_of("LTI closed loop (twin.model.lti), whole scan", lambda: M.lti_loop(whole, plant), a.repeat),
        f"{whole.seconds:.2f} s simulated",
    )
    r_sample = scanner_runner(scan, tier="fast", method="linear", verify="sample", threads=a.threads)
    m_loop = b.add(
        best_of(
            "scanner loop in MuJoCo: linear solve + sampled replay (the imaging default)",
            lambda: run_scanner_loop(scan, r_sample),
            a.repeat,
        ),
        f"{S:.3g} s simulated",
    )
    r_full = scanner_runner(scan, tier="fast", method="linear", verify="full", threads=a.threads)
    m_loop_full = b.add(
        best_of(
            f"  same, full MuJoCo replay of every tick ({a.threads} threads)",
            lambda: run_scanner_loop(scan, r_full),
            a.repeat,
        )
    )
    run, run_full = m_loop.value, m_loop_full.value
    b.say(
        f"loop: {M.loop_method(run)}; residuals {run.replay_diff_nm:.2g} nm / {run.residual_v:.2g} V (sampled), "
        f"{run_full.replay_diff_nm:.2g} nm / {run_full.residual_v:.2g} V (full)"
    )
    lev_reps = min(a.repeat, 3)
    m_lev = b.add(
        best_of(
            f"lever pass, event-driven ({a.threads} threads)",
            lambda: run_lever_pass(scan, run, slices=1, threads=a.threads, stepping="events"),
            lev_reps,
        )
    )
    lp = m_lev.value
    ev = lp.events
    m_qs = b.add(
        best_of(
            f"lever pass, quasi-static, checked on stepped windows ({a.threads} threads)",
            lambda: run_lever_pass(scan, run, slices=1, threads=a.threads, stepping="quasi-static"),
            a.repeat,
        )
    )
    lq = m_qs.value
    chk = lq.quasi_static
    b.say(f"quasi-static check: {chk.describe()}; used: {lq.stepping}")
    m_auto = b.add(
        best_of(
            f"lever pass, auto (the default: chosen before stepping, {a.threads} threads)",
            lambda: run_lever_pass(scan, run, slices=1, threads=a.threads, stepping="auto"),
            a.repeat,
        )
    )
    la = m_auto.value
    b.say(f"auto chose {la.auto.stepping}: {la.auto.reason}")
    # what the table costs in steps of the event pass on these threads (auto's cost model), this run
    import mujoco

    from twin.sim.lever import quasistatic as qs
    from twin.sim.lever.replay import reduced_contact_stage

    st_tab = reduced_contact_stage(scan.cfg, scan.traj.radius_um + 0.1)
    evals = [0]
    real_forward = mujoco.mj_forward

    def counting(m, d):
        evals[0] += 1
        return real_forward(m, d)

    qs.mujoco.mj_forward = counting
    try:
        qs.equilibrium_table(st_tab, 300)
    finally:
        qs.mujoco.mj_forward = real_forward
    m_tab = best_of(
        "quasi-static equilibrium table (300 distances)", lambda: qs.equilibrium_table(st_tab, 300), a.repeat
    )
    per_step = m_lev.wall_s / max(ev.stepped_steps, 1)
    ratio = m_tab.wall_s / evals[0] / per_step
    b.say(
        f"table: {evals[0]} mj_forward calls in {m_tab.wall_s:.3f} s = {ratio:.2f} event-pass steps each on "
        f"{a.threads} threads (auto assumes {qs.TABLE_EVAL_COST_STEPS * a.threads})"
    )
    b.say(
        f"event windows: {len(ev.windows)}, {ev.stepped_steps / 1e6:.3g} M of {ev.total_steps / 1e6:.3g} M "
        f"physics steps stepped ({ev.stepped_fraction * 100:.2f} %), {ev.extensions} extensions"
    )
    m_img = b.add(best_of("image (spiral -> 512 x 512 map + apply)", lambda: M.image(scan, run, lp), a.repeat))
    img_ev, ok = m_img.value
    img_qs, _ = M.image(scan, run, lq)
    d_img = np.abs(img_qs - img_ev)[ok & np.isfinite(img_qs) & np.isfinite(img_ev)]
    qs_img_rms, qs_img_max = float(np.sqrt(np.mean(d_img**2))), float(d_img.max())
    b.say(f"quasi-static vs event-driven image (whole scan): rms {qs_img_rms:.2g} nm, max {qs_img_max:.2g} nm")
    if extrapolated:  # the map's cost is set by the grid and the sample count: time the whole scan's
        from twin.imaging.mapping import raster_map

        tr = scan.traj
        m_img = b.add(
            best_of(
                "image of the whole scan (map + apply)",
                lambda: raster_map(tr.x_um, tr.y_um, tr.radius_um, tr.pitch_um).apply(np.zeros(len(tr.x_um))),
                a.repeat,
            )
        )

    # -- references on a segment at the end of the scan ---------------------------------------------
    seg = M.cav_plan(
        a.freq_hz, a.curves, a.radius_um, a.fs_hz, min(a.reference_seconds, S_full), "end", linear_tube=True
    )
    Sr = seg.seconds
    r_tick = scanner_runner(seg, tier="fast", method="tick")
    m_tick = b.add(
        best_of(
            "reference: scanner loop tick by tick in Python (method='tick')",
            lambda: run_scanner_loop(seg, r_tick),
            min(a.repeat, 2),
        ),
        f"{Sr:.3g} s simulated",
    )
    m_seg_lin = b.add(
        best_of(
            "  linear solve + sampled replay on the same segment",
            lambda: run_scanner_loop(
                seg, scanner_runner(seg, tier="fast", method="linear", verify="sample", threads=a.threads)
            ),
            1,
        )
    )
    d_lin_tick = float(np.max(np.abs(np.asarray(m_seg_lin.value.true_um) - np.asarray(m_tick.value.true_um)))) * 1e3
    m_dense = b.add(
        best_of(
            f"reference: dense lever pass (every 1 µs step, {2 * a.threads} slices, {a.threads} threads)",
            lambda: run_lever_pass(seg, m_tick.value, slices=2 * a.threads, threads=a.threads, stepping="dense"),
            1,
        ),
        f"{Sr:.3g} s simulated",
    )
    seg_ev = run_lever_pass(seg, m_tick.value, slices=1, threads=a.threads, stepping="events")
    d_ev = np.abs(seg_ev.deflection_nm - m_dense.value.deflection_nm)
    seg_qs = run_lever_pass(seg, m_tick.value, slices=1, threads=a.threads, stepping="quasi-static")
    d_qs = np.abs(seg_qs.deflection_nm - m_dense.value.deflection_nm)
    b.say(
        f"segment checks: linear vs tick loop max {d_lin_tick:.2g} nm; event-driven vs dense lever pass: rms "
        f"{float(np.sqrt(np.mean(d_ev**2))):.2g} nm, max {float(d_ev.max()):.2g} nm; "
        f"quasi-static ({seg_qs.stepping}) "
        f"vs dense: rms {float(np.sqrt(np.mean(d_qs**2))):.2g} nm, max {float(d_qs.max()):.2g} nm"
    )

    # -- ratios ---------------------------------------------------------------------------------
    k = S_full / S  # per-simulated-second costs scale by this to the whole scan
    loop_s, loop_full_s, lever_s = m_loop.wall_s * k, m_loop_full.wall_s * k, m_lev.wall_s * k
    qs_s = m_qs.wall_s * k
    lti_s, img_s = m_lti.wall_s, m_img.wall_s
    sim_s = loop_s + lever_s
    wall = plan_s + sim_s + img_s
    sim_qs = loop_s + qs_s
    wall_qs = plan_s + sim_qs + img_s
    rtf_qs = S_full / wall_qs
    tick_s, dense_s = m_tick.wall_s * S_full / Sr, m_dense.wall_s * S_full / Sr
    rtf, rtf_sim = S_full / wall, S_full / sim_s
    b.numbers.update(
        {
            "simulated_s": S,
            "scan_s": S_full,
            "extrapolated": extrapolated,
            "threads": a.threads,
            "plan_s": plan_s,
            "loop_s": loop_s,
            "loop_full_replay_s": loop_full_s,
            "lever_s": lever_s,
            "image_s": img_s,
            "lti_s": lti_s,
            "wall_s": wall,
            "rtf": rtf,
            "rtf_loop_plus_lever": rtf_sim,
            "loop_vs_lti": loop_s / lti_s,
            "loop_full_replay_vs_lti": loop_full_s / lti_s,
            "loop_plus_lever_vs_lti": sim_s / lti_s,
            "fast_tier_vs_lti": wall / lti_s,
            "tick_loop_s_extrapolated": tick_s,
            "dense_lever_s_extrapolated": dense_s,
            "rtf_before": S_full / (plan_s + tick_s + dense_s + img_s),
            "loop_residual_nm": run.replay_diff_nm,
            "loop_residual_v": run.residual_v,
            "loop_full_residual_nm": run_full.replay_diff_nm,
            "linear_vs_tick_max_nm": d_lin_tick,
            "events_stepped_fraction": ev.stepped_fraction,
            "events_stepped_steps": ev.stepped_steps,
            "events_vs_dense_max_nm": float(d_ev.max()),
            "events_vs_dense_rms_nm": float(np.sqrt(np.mean(d_ev**2))),
            "lever_us_per_stepped_step_wall": m_lev.wall_s / max(ev.stepped_steps, 1) * 1e6,
            "quasi_static_lever_s": qs_s,
            "quasi_static_wall_s": wall_qs,
            "quasi_static_rtf": rtf_qs,
            "quasi_static_used": lq.stepping,
            "quasi_static_check": chk.summary(),
            "quasi_static_vs_events_image_rms_nm": qs_img_rms,
            "quasi_static_vs_events_image_max_nm": qs_img_max,
            "quasi_static_vs_dense_segment_max_nm": float(d_qs.max()),
            "quasi_static_vs_dense_segment_rms_nm": float(np.sqrt(np.mean(d_qs**2))),
            "fast_tier_quasi_static_vs_lti": sim_qs / lti_s,
        }
    )
    parts = f"plan/shaping {plan_s:.2f} + loop {loop_s:.2f} + lever pass {lever_s:.2f} + image {img_s:.2f} s"
    parts_qs = (
        f"plan/shaping {plan_s:.2f} + loop {loop_s:.2f} + lever pass {qs_s:.2f} + image {img_s:.2f} s; "
        f"{chk.describe()}; image vs the event-driven one: rms {qs_img_rms:.2g} nm, max {qs_img_max:.2g} nm"
    )
    b.target(
        "real-time factor, fast tier, quasi-static lever (checked)",
        ">= 20",
        f"{rtf_qs:.1f} ({wall_qs:.2f} s for {S_full:.1f} s, {how}; {lq.stepping} used)",
        rtf_qs >= 20 and lq.stepping == "quasi-static",
        parts_qs,
    )
    b.target(
        "real-time factor, fast tier, contact stepped at 1 µs near edges (default)",
        ">= 20",
        f"{rtf:.1f} ({wall:.2f} s for {S_full:.1f} s, {how})",
        rtf >= 20,
        parts,
    )
    b.target(
        "  real-time factor, loop + event-driven lever pass only",
        ">= 20",
        f"{rtf_sim:.1f} ({sim_s:.2f} s)",
        rtf_sim >= 20,
    )
    b.target(
        "  before the event pass and the loop solve (tick loop + dense pass)",
        "(reference)",
        f"{b.numbers['rtf_before']:.2f} (tick loop {tick_s:.0f} s + dense pass {dense_s:.0f} s, extrapolated "
        f"from {Sr:.3g} s)",
        None,
    )
    b.target(
        "scanner loop in MuJoCo / LTI loop, whole scan",
        "<= 3x",
        f"{loop_s / lti_s:.2f}x ({loop_s:.2f} s vs {lti_s:.2f} s)",
        loop_s / lti_s <= 3,
        f"sampled replay: {100 * run.replay_fraction:.1f} % of the ticks re-stepped in MuJoCo",
    )
    b.target(
        "  same with the full replay",
        "<= 3x",
        f"{loop_full_s / lti_s:.2f}x ({loop_full_s:.2f} s)",
        loop_full_s / lti_s <= 3,
        "every tick re-stepped in MuJoCo (RK4: 4 forward passes per tick)",
    )
    b.target("  tick-by-tick Python loop / LTI", "(reference)", f"{tick_s / lti_s:.0f}x (extrapolated)", None)
    b.target(
        "fast tier, quasi-static lever (loop + lever pass) / LTI loop",
        "<= 3x",
        f"{sim_qs / lti_s:.1f}x",
        sim_qs / lti_s <= 3,
        "the LTI model has no lever or contact",
    )
    b.target(
        "fast tier, event-driven lever (loop + lever pass) / LTI loop",
        "<= 3x",
        f"{sim_s / lti_s:.1f}x",
        sim_s / lti_s <= 3,
        "the LTI model has no lever or contact: this ratio is the contact pass's cost",
    )
    b.target(
        "linear solve vs tick loop, max |true position difference|",
        "<= 1e-6 nm",
        f"{d_lin_tick:.2g} nm",
        d_lin_tick <= 1e-6,
    )
    b.target(
        "event-driven vs dense lever pass, max |deflection difference|",
        "(accuracy)",
        f"{d_ev.max():.2g} nm (rms {b.numbers['events_vs_dense_rms_nm']:.2g} nm)",
        None,
    )
    b.target(
        "quasi-static vs event-driven image, whole scan",
        "<= 0.05 nm rms",
        f"{qs_img_rms:.2g} nm rms (max {qs_img_max:.2g} nm)",
        qs_img_rms <= 0.05,
        "the issue's bar for an image equal to the serial run (target 1)",
    )
    budget = S_full / 20
    b.note(
        f"RTF 20 allows {budget:.2f} s of wall for the {S_full:.1f} s scan; the lever pass steps "
        f"{ev.stepped_steps / 1e6:.2f} M MuJoCo steps at {b.numbers['lever_us_per_stepped_step_wall']:.2f} µs of "
        f"wall each on {a.threads} threads"
    )
    b.note(
        f"load average during the timings: {min(r.load1 for m in b.measurements for r in m.runs):.2f}-"
        f"{max(r.load1 for m in b.measurements for r in m.runs):.2f} on {b.machine['nproc']} CPUs"
    )
    return b.finish()


if __name__ == "__main__":
    raise SystemExit(main())
