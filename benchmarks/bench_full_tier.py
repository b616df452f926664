"""Benchmark 1: the paper-size contact-physics image (CAV 5 Hz, 512 curves, r = 6 µm).

Target (issue 8): real-time factor >= 1 on 2 cores (wall <= simulated time, 51.2 s for this
scan), with the image equal to the serial run within 0.05 nm rms.

The contact-physics image is made by the scanner closed loop followed by the lever + contact
pass at 1 µs (twin.lever_pass), which is open loop and can be cut into overlapping time slices
run in parallel threads (``mujoco.rollout``). This script measures, on the same closed-loop
record and in the same run:

* the scanner closed loop (MuJoCo scanner tier + discrete controller, Python per tick);
* the lever pass as the imaging run calls it (reduced contact model, slices started from the
  exact serial-replay scanner state), serially (1 slice, 1 thread) and sliced (``--slices`` on
  ``--threads``): speed-up, speed-up per core, CPU time, and the slice-boundary error (image
  rms difference and the largest deflection difference just after a boundary);
* for reference, the sliced pass with ``contact="stock"`` (all 49 pillars through MuJoCo's broad
  phase: what the reduced model saves, same numbers) and with ``starts="record"`` (slices
  started from the first pass's RK4 record: the previous behaviour's boundary error);
* the full tier stepped tick by tick (stage + lever + contact at 1 µs with the controller in
  the loop, twin.runner) over ``--tick-seconds``, for its cost per simulated second.

By default only the first ``--seconds 1`` of the 51.2 s scan is simulated (a few minutes on 2
cores) and the wall time of the whole scan is EXTRAPOLATED from the cost per simulated second
(the scan law, planning and shaping are the paper-size ones); ``--seconds 0`` runs the whole
scan (about 5-10 min serial + parallel on 2 idle cores). Every timing is the best of
``--repeat`` with the load average recorded (the machine may be shared).

Examples:
    python benchmarks/bench_full_tier.py                       # 1 s of the scan, extrapolated
    python benchmarks/bench_full_tier.py --seconds 0 --repeat 1   # the whole 51.2 s scan
    python benchmarks/bench_full_tier.py --seconds 2 --threads 2 --slices 8 --json full.json
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np

import _common  # noqa: F401  (puts the source checkout on sys.path)
import _pipeline as P
from _common import Bench, best_of, timed


def main(argv=None) -> int:
    b = Bench("bench_full_tier", __doc__)
    p = b.parser
    p.add_argument("--freq-hz", type=float, default=5.0, help="CAV scan frequency (Hz, default 5)")
    p.add_argument("--curves", type=int, default=512, help="curves (default 512)")
    p.add_argument("--radius-um", type=float, default=6.0, help="scan radius (µm, default 6)")
    p.add_argument("--seconds", type=float, default=1.0,
                   help="simulate only the first S s of the scan and extrapolate (default 1; 0 = whole scan)")
    p.add_argument("--threads", type=int, default=2, help="lever-pass threads (default 2)")
    p.add_argument("--slices", type=int, default=0, help="time slices (default 2 per thread)")
    p.add_argument("--overlap-ms", type=float, default=5.0, help="warm-up per slice (ms, default 5)")
    p.add_argument("--tick-seconds", type=float, default=0.05,
                   help="simulated seconds of the tick-by-tick full tier (default 0.05; 0 skips it)")
    p.add_argument("--segment", choices=["end", "start"], default="end",
                   help="which part of the scan --seconds simulates: end = the outermost curves (most pillar-edge "
                        "crossings per second: the costliest part, default), start = the centre")
    p.add_argument("--no-reference", action="store_true",
                   help="skip the reference variants (contact='stock', starts='record')")
    a = b.parse(argv)
    slices = a.slices or 2 * a.threads

    t, scan = timed(lambda: P.plan(a.freq_hz, a.curves, a.radius_um, seconds=a.seconds or None,
                                       segment=a.segment))
    plan_s = t.wall_s
    S, S_full = scan.seconds, scan.full_seconds
    extrapolated = S < S_full - 1e-9
    b.say(f"scan: CAV {a.freq_hz:g} Hz, {a.curves} curves, r = {a.radius_um:g} µm: {S_full:.2f} s simulated in full; "
          f"running {S:.3f} s ({scan.n} ticks, {a.segment if extrapolated else 'whole scan'})"
          f"{' and extrapolating' if extrapolated else ''}; "
          f"plan + shaping {plan_s:.2f} s (load {t.load1:.2f})")

    runner = P.scanner_runner(scan)
    m_loop = b.add(best_of("scanner closed loop (MuJoCo RK4 + controller)", lambda: P.run_loop(scan, runner), a.repeat),
                   f"{S:.3g} s simulated")
    run = m_loop.value
    ov = a.overlap_ms * 1e-3
    m_ser = b.add(best_of("lever pass serial (1 slice, 1 thread)", lambda: P.lever(scan, run, 1, 1), a.repeat))
    m_par = b.add(best_of(f"lever pass sliced ({slices} slices, {a.threads} threads)",
                          lambda: P.lever(scan, run, slices, a.threads, ov), a.repeat))
    lp_ser, lp_par = m_ser.value, m_par.value
    m_img = b.add(best_of("image (spiral -> 512x512 map + apply)",
                          lambda: P.image(scan, run, lp_ser.t_s, lp_ser.true_um, lp_ser.deflection_nm), a.repeat))
    img_ser, ok = m_img.value
    if extrapolated:  # the map's cost is set by the grid and the total sample count: time the whole scan's
        from twin.imaging import raster_map

        tr = scan.traj
        m_img_full = b.add(best_of("image of the whole scan (map all planned samples + apply)",
                                   lambda: raster_map(tr.x_um, tr.y_um, tr.radius_um, tr.pitch_um).apply(
                                       np.zeros(len(tr.x_um))), a.repeat), f"{len(tr.x_um)} samples")
        image_full_s = m_img_full.wall_s
    else:
        image_full_s = m_img.wall_s
    img_par, _ = P.image(scan, run, lp_par.t_s, lp_par.true_um, lp_par.deflection_nm)
    rms_img = P.rms_diff(img_par, img_ser, ok)
    rms_samples = P.rms_diff(lp_par.deflection_nm, lp_ser.deflection_nm)
    bnd = P.boundary_error_nm(lp_ser, lp_par, scan.n, slices)
    b.say(f"slice-boundary error: image rms {rms_img:.3g} nm over {int(ok.sum())} mapped pixels; deflection rms "
          f"{rms_samples:.3g} nm over all samples; max {bnd:.3g} nm within 5 ms after a boundary")

    m_stock = m_rec = None
    if not a.no_reference:
        m_stock = b.add(best_of("  reference: same slices, contact='stock' (49 pillars, broad phase)",
                                lambda: P.lever(scan, run, slices, a.threads, ov, contact="stock"), a.repeat))
        d_stock = float(np.max(np.abs(m_stock.value.deflection_nm - lp_par.deflection_nm)))
        m_rec = b.add(best_of("  reference: same slices, starts='record' (slices from the RK4 record)",
                              lambda: P.lever(scan, run, slices, a.threads, ov, starts="record"), 1))
        lp_rec = m_rec.value
        img_rec, _ = P.image(scan, run, lp_rec.t_s, lp_rec.true_um, lp_rec.deflection_nm)
        rms_img_rec = P.rms_diff(img_rec, img_ser, ok)
        xy_rec = float(np.max(np.abs(lp_rec.true_um - lp_ser.true_um))) * 1e3
        xy_par = float(np.max(np.abs(lp_par.true_um - lp_ser.true_um))) * 1e3
        b.say(f"reduced vs stock contact model: max |deflection difference| {d_stock:.3g} nm; slices from the record: "
              f"image rms {rms_img_rec:.3g} nm, lateral max {xy_rec:.3g} nm (replay starts: {xy_par:.3g} nm)")
        b.numbers.update({"stock_vs_reduced_max_nm": d_stock, "record_starts_image_rms_diff_nm": rms_img_rec,
                          "record_starts_xy_max_nm": xy_rec, "replay_starts_xy_max_nm": xy_par,
                          "reduced_speedup_vs_stock_sliced": m_stock.wall_s / m_par.wall_s})

    m_tick = None
    if a.tick_seconds > 0:
        short = P.plan(a.freq_hz, a.curves, a.radius_um, seconds=a.tick_seconds, segment=a.segment)
        full_runner = P.full_runner(short)
        m_tick = b.add(best_of("full tier tick by tick (stage+lever+contact with the controller)",
                               lambda: P.run_loop(short, full_runner), 1), f"{short.seconds:.3f} s simulated")
        tick_per_s = m_tick.wall_s / short.seconds

    # -- ratios -----------------------------------------------------------------------------
    loop_per_s = m_loop.wall_s / S
    ser_per_s, par_per_s = m_ser.wall_s / S, m_par.wall_s / S
    speedup = m_ser.wall_s / m_par.wall_s
    cpu_speedup = m_ser.cpu_s / m_par.wall_s
    wall_full = plan_s + (loop_per_s + par_per_s) * S_full + image_full_s
    wall_full_serial = plan_s + (loop_per_s + ser_per_s) * S_full + image_full_s
    rtf = S_full / wall_full
    b.numbers.update({
        "simulated_s": S, "scan_s": S_full, "extrapolated": extrapolated, "plan_s": plan_s,
        "scanner_loop_s_per_sim_s": loop_per_s, "lever_serial_s_per_sim_s": ser_per_s,
        "lever_sliced_s_per_sim_s": par_per_s, "image_whole_scan_s": image_full_s, "slices": slices,
        "threads": a.threads, "speedup": speedup, "speedup_per_core": speedup / a.threads,
        "lever_serial_us_per_step": m_ser.wall_s / (scan.n * scan.cfg.physics.contact_substeps) * 1e6,
        "lever_serial_cpu_us_per_step": m_ser.cpu_s / (scan.n * scan.cfg.physics.contact_substeps) * 1e6,
        "image_rms_diff_nm": rms_img, "deflection_rms_diff_nm": rms_samples, "boundary_max_nm": bnd,
        "wall_full_scan_s": wall_full, "wall_full_scan_serial_s": wall_full_serial, "rtf": rtf,
    })
    b.say(f"lever pass serial: {b.numbers['lever_serial_us_per_step']:.2f} µs wall "
          f"({b.numbers['lever_serial_cpu_us_per_step']:.2f} µs CPU) per 1 µs physics step")
    how = "extrapolated from " + f"{S:.3g} s" if extrapolated else "measured"
    b.target("real-time factor, sliced pipeline", ">= 1", f"{rtf:.3f} ({wall_full:.0f} s wall for {S_full:.1f} s, "
             f"{how})", rtf >= 1.0,
             "plan/shaping + scanner loop + sliced lever pass + image of the whole scan")
    b.target("real-time factor, serial pipeline", "(reference)", f"{S_full / wall_full_serial:.3f} "
             f"({wall_full_serial:.0f} s)", None)
    # the segment holds (slices - 1) boundaries in S s; the whole scan has as many in S_full s
    n_pix_whole = int(np.count_nonzero(P.whole_image_mask(scan)))
    rms_whole = rms_img * np.sqrt(ok.sum() / n_pix_whole) if extrapolated else rms_img
    b.numbers["image_rms_diff_whole_scan_nm"] = rms_whole
    b.target("image: sliced vs serial", "<= 0.05 nm rms", f"{rms_img:.3g} nm rms on the {S:.3g} s segment"
             + (f", {rms_whole:.2g} nm for the whole image" if extrapolated else ""), rms_whole <= 0.05,
             f"{slices} slices, {a.overlap_ms:g} ms overlap; boundary max {bnd:.3g} nm"
             + ("; whole image: the same boundaries spread over all its pixels" if extrapolated else ""))
    b.target(f"lever-pass speed-up on {a.threads} threads", f"<= {a.threads} (ideal)",
             f"{speedup:.2f}x ({speedup / a.threads:.2f} per core)", None,
             f"wall serial / wall sliced; serial CPU / sliced wall = {cpu_speedup:.2f}")
    if m_stock is not None:
        b.target("  reduced contact model vs contact='stock'", "same numbers, faster",
                 f"{m_stock.wall_s / m_par.wall_s:.2f}x faster, max diff {b.numbers['stock_vs_reduced_max_nm']:.3g} nm",
                 None)
        b.target("  image with slices from the record (previous)", "(reference)",
                 f"{b.numbers['record_starts_image_rms_diff_nm']:.3g} nm rms on the segment, lateral offset "
                 f"{b.numbers['record_starts_xy_max_nm']:.3g} nm (replay starts: {b.numbers['replay_starts_xy_max_nm']:.3g})",
                 None)
    if m_tick is not None:
        b.numbers["full_tier_tick_s_per_sim_s"] = tick_per_s
        b.target("full tier tick by tick (controller in the loop)", "(reference)",
                 f"{tick_per_s:.2f} s wall per simulated s (RTF {1 / tick_per_s:.3f}; "
                 f"{tick_per_s * S_full:.0f} s for the scan, serial only)", None)
    b.note(f"load average during the timings: {min(r.load1 for m in b.measurements for r in m.runs):.2f}-"
           f"{max(r.load1 for m in b.measurements for r in m.runs):.2f} on {b.machine['nproc']} CPUs")
    return b.finish()


if __name__ == "__main__":
    raise SystemExit(main())
