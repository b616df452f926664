"""Benchmark 2: real-time factor of the fast tier, and its ratio to a pure LTI simulation.

Target (issue 8): the fast tier on the paper-size scan (CAV 5 Hz, 512 curves, r = 6 µm:
scanner closed loop in MuJoCo + lever pass with contact at 1 µs) runs at a real-time factor
>= 20, and within 3x of a pure LTI simulation of the same closed loop
(twin.lti.simulate_closed_loop), measured in the same run.

Measured here on the same commands (best of ``--repeat``, load average recorded):

* LTI closed loop (exactly discretised plant + the same DiscreteController, lifted, numpy);
* scanner closed loop in MuJoCo (twin.runner.Runner, scanner tier: RK4 at 20 kHz, Python per
  tick, ``method="tick"``) - and the same with contact detection switched off in the scanner
  model (it carries the 49 grating pillars but has no tip; twin/stage.py now does this itself,
  so the two rows measure the same model);
* the same loop solved through MuJoCo's own tick map (twin.loop_solve, ``method="linear"``, what
  the imaging run uses): on the segment and on the whole scan, with the full MuJoCo replay
  (every tick re-stepped in C on ``--threads`` threads; the result is the replayed trajectory)
  and with the sampled replay (``verify="sample"``), plus its residuals;
* the lever pass (contact at 1 µs, ``--slices`` on ``--threads``) as the imaging run calls it
  (reduced contact model), and with ``contact="stock"`` for reference (identical results);
* the image of the whole scan (spiral -> 512 x 512 map + apply).

The real-time factor is simulated time / wall time of plan + loop + lever pass + image,
EXTRAPOLATED from the first/last ``--seconds`` of the scan (default 1 s of 51.1 s) unless
``--seconds 0``. The loop-only ratio (MuJoCo loop / LTI loop) is the like-for-like comparison
(the LTI model has no lever).

Examples:
    python benchmarks/bench_fast_tier.py
    python benchmarks/bench_fast_tier.py --seconds 5 --repeat 2 --json fast.json
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import mujoco
import numpy as np

import _common  # noqa: F401  (puts the source checkout on sys.path)
import _pipeline as P
from _common import Bench, best_of, timed


def main(argv=None) -> int:
    b = Bench("bench_fast_tier", __doc__)
    p = b.parser
    p.add_argument("--freq-hz", type=float, default=5.0, help="CAV scan frequency (Hz, default 5)")
    p.add_argument("--curves", type=int, default=512, help="curves (default 512)")
    p.add_argument("--radius-um", type=float, default=6.0, help="scan radius (µm, default 6)")
    p.add_argument("--fs-hz", type=float, default=20_000.0, help="controller rate (Hz, default 20000)")
    p.add_argument("--seconds", type=float, default=1.0, help="simulated seconds (default 1; 0 = whole scan)")
    p.add_argument("--segment", choices=["end", "start"], default="end", help="part of the scan (default end)")
    p.add_argument("--threads", type=int, default=2, help="lever-pass threads (default 2)")
    p.add_argument("--slices", type=int, default=0, help="lever-pass slices (default 2 per thread)")
    a = b.parse(argv)
    slices = a.slices or 2 * a.threads

    t, scan = timed(lambda: P.plan(a.freq_hz, a.curves, a.radius_um, a.fs_hz, a.seconds or None, a.segment))
    plan_s = t.wall_s
    S, S_full = scan.seconds, scan.full_seconds
    extrapolated = S < S_full - 1e-9
    b.say(f"scan: CAV {a.freq_hz:g} Hz, {a.curves} curves, r = {a.radius_um:g} µm at {a.fs_hz:g} Hz: {S_full:.2f} s; "
          f"simulating {S:.3f} s ({a.segment if extrapolated else 'whole scan'}); plan + shaping {plan_s:.2f} s")

    from twin.lti import StagePlant

    plant = StagePlant.from_stage_config(scan.cfg)
    m_lti = b.add(best_of("LTI closed loop (twin.lti)", lambda: P.lti_loop(scan, plant), a.repeat))
    whole = scan.whole() if extrapolated else scan
    m_lti_whole = b.add(best_of("LTI closed loop, whole scan", lambda: P.lti_loop(whole, plant), a.repeat),
                        f"{whole.seconds:.2f} s simulated") if extrapolated else m_lti
    runner = P.scanner_runner(scan, method="tick")
    m_loop = b.add(best_of("MuJoCo scanner closed loop (twin.runner, tick by tick)",
                           lambda: P.run_loop(scan, runner), a.repeat))
    runner_nc = P.scanner_runner(scan, method="tick")
    runner_nc.stage.model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    m_loop_nc = b.add(best_of("  same, scanner model with contact detection off (proposal)",
                              lambda: P.run_loop(scan, runner_nc), a.repeat))
    run, lti = m_loop.value, m_lti.value
    d_lti = float(np.max(np.abs(np.asarray(run.true_um) - lti.true_um))) * 1e3
    d_nc = float(np.max(np.abs(np.asarray(m_loop_nc.value.true_um) - np.asarray(run.true_um)))) * 1e3
    b.say(f"MuJoCo loop vs LTI loop: max |true position difference| {d_lti:.3g} nm; contact-off model vs stock "
          f"{d_nc:.3g} nm")

    # the loop solved through MuJoCo's tick map (twin.loop_solve), verified by a MuJoCo replay
    lin_runner = P.scanner_runner(scan, method="linear", threads=a.threads)
    m_lin = b.add(best_of(f"MuJoCo scanner loop, linear solve + full replay ({a.threads} threads)",
                          lambda: P.run_loop(scan, lin_runner), a.repeat))
    lin = m_lin.value
    d_lin_tick = float(np.max(np.abs(np.asarray(lin.true_um) - np.asarray(run.true_um)))) * 1e3
    lin_whole_runner = P.scanner_runner(whole, method="linear", threads=a.threads)
    m_lin_whole = b.add(best_of("  same, whole scan", lambda: P.run_loop(whole, lin_whole_runner), a.repeat),
                        f"{whole.seconds:.2f} s simulated, {whole.n} ticks") if extrapolated else m_lin
    lin_s_runner = P.scanner_runner(whole, method="linear", verify="sample", threads=a.threads)
    m_lin_s = b.add(best_of("  same, whole scan, sampled replay (verify='sample')",
                            lambda: P.run_loop(whole, lin_s_runner), a.repeat))
    lw, ls = m_lin_whole.value, m_lin_s.value
    b.say(f"linear solve vs tick loop (segment): max |true position difference| {d_lin_tick:.3g} nm; whole-scan "
          f"residuals: full replay {lw.replay_diff_nm:.3g} nm / {lw.residual_v:.3g} V, sampled replay "
          f"({100 * ls.replay_fraction:.1f} % of the ticks) {ls.replay_diff_nm:.3g} nm / {ls.residual_v:.3g} V")

    lever_reps = max(1, min(a.repeat, 2))
    m_lev = b.add(best_of(f"lever pass ({slices} slices, {a.threads} threads)",
                          lambda: P.lever(scan, run, slices, a.threads), lever_reps))
    m_lev_stock = b.add(best_of("  reference: same with contact='stock'",
                                lambda: P.lever(scan, run, slices, a.threads, contact="stock"), 1))
    d_red = float(np.max(np.abs(m_lev_stock.value.deflection_nm - m_lev.value.deflection_nm)))
    b.say(f"reduced vs stock contact model: max |deflection difference| {d_red:.3g} nm")

    from twin.imaging import raster_map

    tr = scan.traj
    m_img = b.add(best_of("image of the whole scan (map + apply)", lambda: raster_map(
        tr.x_um, tr.y_um, tr.radius_um, tr.pitch_um).apply(np.zeros(len(tr.x_um))), a.repeat),
        f"{len(tr.x_um)} samples")

    per = {k: m.wall_s / S for k, m in (("lti", m_lti), ("loop", m_loop), ("loop_nc", m_loop_nc),
                                         ("lever", m_lev), ("lever_stock", m_lev_stock))}
    lti_whole_s = m_lti_whole.wall_s  # measured on the whole scan (its fixed set-up cost does not scale)
    img_s = m_img.wall_s if extrapolated else 0.0  # a whole-scan run maps its own samples: counted as measured

    def wall(loop_key, lever_key):
        return plan_s + (per[loop_key] + per[lever_key]) * S_full + img_s

    w_fast = wall("loop", "lever")
    w_best = wall("loop_nc", "lever")
    w_stock = wall("loop", "lever_stock")
    w_hybrid = plan_s + lti_whole_s + per["lever"] * S_full + img_s
    rtf = S_full / w_fast
    loop_ratio = m_loop.wall_s / m_lti.wall_s
    loop_ratio_nc = m_loop_nc.wall_s / m_lti.wall_s
    budget_s = S_full / 20  # wall allowed for the whole scan at RTF 20
    b.numbers.update({
        "simulated_s": S, "scan_s": S_full, "extrapolated": extrapolated, "plan_s": plan_s, "image_whole_scan_s": img_s,
        "s_per_sim_s": per, "rtf_fast": rtf, "rtf_contact_off_scanner": S_full / w_best,
        "rtf_stock_contact": S_full / w_stock, "rtf_lti_loop_plus_lever": S_full /
        w_hybrid, "rtf_scanner_loop_only": 1 / per["loop"], "rtf_lti_only": S_full / lti_whole_s, "lti_whole_scan_s": lti_whole_s,
        "loop_vs_lti": loop_ratio, "loop_vs_lti_whole_scan": per["loop"] * S_full / lti_whole_s,
        "loop_vs_lti_contact_off": loop_ratio_nc, "fast_tier_vs_lti": (w_fast - plan_s) / lti_whole_s,
        "mujoco_vs_lti_max_nm": d_lti, "reduced_max_abs_diff_nm": d_red,
        "lever_us_per_step_wall": per["lever"] / scan.cfg.physics.contact_substeps / scan.fs_hz * 1e6,
        "linear_loop_s": m_lin.wall_s, "linear_loop_whole_scan_s": m_lin_whole.wall_s,
        "linear_loop_sampled_whole_scan_s": m_lin_s.wall_s,
        "linear_vs_lti_whole_scan": m_lin_whole.wall_s / lti_whole_s,
        "linear_sampled_vs_lti_whole_scan": m_lin_s.wall_s / lti_whole_s,
        "linear_vs_tick_max_nm": d_lin_tick, "linear_replay_diff_nm": lw.replay_diff_nm,
        "linear_residual_v": lw.residual_v, "linear_sampled_replay_diff_nm": ls.replay_diff_nm,
        "linear_sampled_residual_v": ls.residual_v, "linear_sampled_replay_fraction": ls.replay_fraction,
        "rtf_linear_loop": S_full / m_lin_whole.wall_s, "rtf_linear_loop_sampled": S_full / m_lin_s.wall_s,
        "rtf_fast_linear": S_full / (plan_s + m_lin_whole.wall_s + per["lever"] * S_full + img_s),
    })
    how = f"extrapolated from {S:.3g} s" if extrapolated else "measured"
    b.target("real-time factor, fast tier", ">= 20", f"{rtf:.3f} ({w_fast:.0f} s for {S_full:.1f} s, {how})",
             rtf >= 20)
    b.target("  with contact detection off in the scanner model (proposal)", ">= 20",
             f"{S_full / w_best:.3f}", S_full / w_best >= 20)
    b.target("  LTI loop + lever pass (no MuJoCo scanner)", ">= 20", f"{S_full / w_hybrid:.3f}",
             S_full / w_hybrid >= 20)
    b.target("  with contact='stock' (before the reduced model)", "(reference)", f"{S_full / w_stock:.3f}", None)
    b.target(f"scanner loop alone: MuJoCo / LTI, same {S:.3g} s", "<= 3x", f"{loop_ratio:.2f}x (RTF "
             f"{1 / per['loop']:.2f} vs {1 / per['lti']:.2f})", loop_ratio <= 3)
    b.target("  same, contact detection off in the scanner model", "<= 3x", f"{loop_ratio_nc:.2f}x",
             loop_ratio_nc <= 3)
    r_lin = b.numbers["linear_vs_lti_whole_scan"]
    b.target("scanner loop, linear solve + full MuJoCo replay / LTI, whole scan", "<= 3x",
             f"{r_lin:.2f}x ({m_lin_whole.wall_s:.2f} s vs {lti_whole_s:.2f} s; RTF {S_full / m_lin_whole.wall_s:.1f})",
             r_lin <= 3, "the replay re-steps every tick in MuJoCo (RK4: 4 forward passes, ~6.5 µs per tick per core)")
    r_lin_s = b.numbers["linear_sampled_vs_lti_whole_scan"]
    b.target("  same, sampled replay", "<= 3x", f"{r_lin_s:.2f}x ({m_lin_s.wall_s:.2f} s; RTF "
             f"{S_full / m_lin_s.wall_s:.1f})", r_lin_s <= 3)
    b.target("  linear solve vs tick loop, max |true position difference|", "<= 1e-6 nm", f"{d_lin_tick:.2g} nm",
             d_lin_tick <= 1e-6)
    b.target("real-time factor, fast tier with the linear loop", ">= 20",
             f"{b.numbers['rtf_fast_linear']:.3f} ({how} lever pass)", b.numbers["rtf_fast_linear"] >= 20)
    r_whole = b.numbers["loop_vs_lti_whole_scan"]
    b.target("scanner loop alone: MuJoCo / LTI, whole scan", "<= 3x", f"{r_whole:.1f}x (LTI {lti_whole_s:.2f} s "
             f"measured, MuJoCo {per['loop'] * S_full:.0f} s {how})", r_whole <= 3,
             "the LTI loop has a fixed set-up cost (discretisation, lifting) that short runs do not amortise")
    b.target("whole fast tier / LTI loop", "<= 3x", f"{b.numbers['fast_tier_vs_lti']:.0f}x", 
             b.numbers["fast_tier_vs_lti"] <= 3, "the LTI model has no lever: not like for like")
    b.target("lever pass per 1 µs step (wall, all threads)", "<= 0.05 µs for RTF 20",
             f"{b.numbers['lever_us_per_step_wall']:.2f} µs", b.numbers["lever_us_per_step_wall"] <= 0.05)
    b.note(f"RTF 20 allows {budget_s:.2f} s of wall for the {S_full:.1f} s scan; the MuJoCo scanner loop alone takes "
           f"{per['loop'] * S_full:.0f} s ({how}) and the lever pass {per['lever'] * S_full:.0f} s; 51 M contact "
           f"steps in {budget_s:.2f} s would need {budget_s / (S_full * 1e6) * 1e6 * 1e3:.0f} ns per step, a trivial "
           "one-joint mj_step costs ~1200-2000 ns here (bench_step_cost.py)")
    b.note(f"load average during the timings: {min(r.load1 for m in b.measurements for r in m.runs):.2f}-"
           f"{max(r.load1 for m in b.measurements for r in m.runs):.2f} on {b.machine['nproc']} CPUs")
    return b.finish()


if __name__ == "__main__":
    raise SystemExit(main())
