"""Benchmark 1: the paper-size contact-physics image (CAV 5 Hz, 512 curves, r = 6 µm).

Target: real-time factor >= 1 on 2 cores (wall <= simulated time, 51.1 s for this
scan), with the image equal to the serial run within 0.05 nm rms.

The contact-physics image is made by the scanner closed loop followed by the lever + contact
pass at 1 µs (twin.sim.lever.passes), which is open loop. The imaging run's default is the
event-driven pass (``stepping="events"``, twin.sim.lever.events): MuJoCo steps the contact at 1 µs
only in windows around pillar edges (run as independent batches on ``--threads``, like time
slices), the lever's rest states elsewhere. This script measures, on the same closed-loop
record and in the same run:

* the scanner closed loop (MuJoCo scanner tier + discrete controller, ``--loop``: ``auto``
  = what the imaging run uses, ``tick`` = Python per tick);
* the event-driven lever pass on ``--threads`` and on 1 thread (speed-up per core);
* THE SERIAL RUN: the dense lever pass, every 1 µs step, 1 slice, 1 thread (the reference the
  image must equal within 0.05 nm rms);
* the dense pass cut into ``--slices`` overlapping time slices on ``--threads`` (the
  previous default): speed-up per core and slice-boundary error;
* for reference, the sliced pass with ``contact="stock"`` (all pillars through MuJoCo's broad
  phase) and the full tier stepped tick by tick (controller in the loop at 1 µs).

By default the pipeline runs the whole 51.1 s scan (measured, not extrapolated; ~1-2 min)
and the dense references and the accuracy check run on its last ``--reference-seconds 2``
(the outermost curves: the most pillar-edge crossings per second; the dense pass costs
~4 s per simulated second); ``--reference-seconds 0`` compares against the serial run of the
whole scan (~4 min more). ``--seconds S`` runs the pipeline on the last S s only and
extrapolates. Every timing is the best of ``--repeat`` with the load average recorded (the
machine may be shared).

Examples:
    python benchmarks/bench_full_tier.py                              # whole scan, 2 s reference
    python benchmarks/bench_full_tier.py --reference-seconds 0 --repeat 1   # against the whole serial run
    python benchmarks/bench_full_tier.py --seconds 2 --threads 2 --slices 8 --json full.json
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
    b = Bench("bench_full_tier", __doc__)
    p = b.parser
    p.add_argument("--freq-hz", type=float, default=5.0, help="CAV scan frequency (Hz, default 5)")
    p.add_argument("--curves", type=int, default=512, help="curves (default 512)")
    p.add_argument("--radius-um", type=float, default=6.0, help="scan radius (µm, default 6)")
    p.add_argument(
        "--seconds",
        type=float,
        default=0.0,
        help="run the pipeline on only the last S s of the scan and extrapolate (default 0 = whole scan)",
    )
    p.add_argument(
        "--reference-seconds",
        type=float,
        default=2.0,
        help="segment for the dense serial reference and the accuracy check (default 2; 0 = the "
        "pipeline's whole run, ~4 min for the whole scan)",
    )
    p.add_argument("--threads", type=int, default=2, help="lever-pass threads (default 2)")
    p.add_argument("--slices", type=int, default=0, help="dense-pass time slices (default 2 per thread)")
    p.add_argument("--overlap-ms", type=float, default=5.0, help="warm-up per dense slice (ms, default 5)")
    p.add_argument(
        "--loop",
        choices=M.LOOP_METHODS,
        default="auto",
        help="scanner closed-loop method (default auto: what the imaging run uses)",
    )
    p.add_argument(
        "--tick-seconds",
        type=float,
        default=0.05,
        help="simulated seconds of the tick-by-tick full tier (default 0.05; 0 skips it)",
    )
    p.add_argument(
        "--segment",
        choices=["end", "start"],
        default="end",
        help="which part of the scan --seconds simulates: end = the outermost curves (most pillar-edge "
        "crossings per second: the costliest part, default), start = the centre",
    )
    p.add_argument(
        "--no-reference",
        action="store_true",
        help="skip the reference variants (contact='stock', tick-by-tick full tier)",
    )
    a = b.parse(argv)
    slices = a.slices or 2 * a.threads
    ov = a.overlap_ms * 1e-3

    t, scan = timed(lambda: M.cav_plan(a.freq_hz, a.curves, a.radius_um, seconds=a.seconds or None, where=a.segment))
    plan_s = t.wall_s
    S, S_full = scan.seconds, scan.full_seconds
    extrapolated = S < S_full - 1e-9
    b.say(
        f"scan: CAV {a.freq_hz:g} Hz, {a.curves} curves, r = {a.radius_um:g} µm: {S_full:.2f} s simulated in full; "
        f"pipeline on {S:.3f} s ({scan.n} ticks, {a.segment if extrapolated else 'whole scan'})"
        f"{' and extrapolating' if extrapolated else ''}; plan + shaping {plan_s:.2f} s (load {t.load1:.2f})"
    )

    # -- the pipeline the imaging run uses: scanner loop + event-driven lever pass + image ------------
    runner = scanner_runner(scan, tier="fast", method=a.loop, threads=a.threads)
    loop_reps = 1 if S > 10 else a.repeat
    m_loop = b.add(
        best_of(
            f"scanner closed loop (MuJoCo scanner tier, {a.loop})", lambda: run_scanner_loop(scan, runner), loop_reps
        ),
        f"{S:.3g} s simulated",
    )
    run = m_loop.value
    b.say(f"scanner loop method: {M.loop_method(run)}")
    ev_reps = min(a.repeat, 2) if S > 10 else a.repeat
    m_ev = b.add(
        best_of(
            f"lever pass event-driven ({a.threads} threads)",
            lambda: run_lever_pass(scan, run, slices=1, threads=a.threads, stepping="events"),
            ev_reps,
        )
    )
    m_ev1 = (
        b.add(
            best_of(
                "lever pass event-driven (1 thread)",
                lambda: run_lever_pass(scan, run, slices=1, threads=1, stepping="events"),
                ev_reps,
            )
        )
        if a.threads > 1
        else m_ev
    )
    lp_ev = m_ev.value
    ev = lp_ev.events
    b.say(
        f"event windows: {len(ev.windows)}, {ev.stepped_steps / 1e6:.3g} M of {ev.total_steps / 1e6:.3g} M physics "
        f"steps stepped ({ev.stepped_fraction * 100:.2f} %), {ev.padded_steps / 1e6:.3g} M with batch padding, "
        f"{ev.extensions} extensions, {ev.merges} merges; rest {ev.rest_nm[0]:.4f} / {ev.rest_nm[1]:.4f} nm"
    )
    m_img = b.add(best_of("image (spiral -> 512x512 map + apply)", lambda: M.image(scan, run, lp_ev), a.repeat))
    if extrapolated:  # the map's cost is set by the grid and the total sample count: time the whole scan's
        from twin.imaging.mapping import raster_map

        tr = scan.traj
        m_img_full = b.add(
            best_of(
                "image of the whole scan (map all planned samples + apply)",
                lambda: raster_map(tr.x_um, tr.y_um, tr.radius_um, tr.pitch_um).apply(np.zeros(len(tr.x_um))),
                a.repeat,
            ),
            f"{len(tr.x_um)} samples",
        )
        image_full_s = m_img_full.wall_s
    else:
        image_full_s = m_img.wall_s

    # -- accuracy and the dense references on a segment (the serial run of the whole scan: ~4 min) ----
    if a.reference_seconds and a.reference_seconds < S - 1e-9:
        seg = M.cav_plan(a.freq_hz, a.curves, a.radius_um, seconds=a.reference_seconds, where=a.segment)
        seg_run = run_scanner_loop(seg, scanner_runner(seg, tier="fast", method=a.loop, threads=a.threads))
        seg_ev = run_lever_pass(seg, seg_run, slices=1, threads=a.threads, stepping="events")
    else:
        seg, seg_run, seg_ev = scan, run, lp_ev
    Sr = seg.seconds
    b.say(f"reference segment: {Sr:.3g} s ({'the whole scan' if seg is scan else a.segment + ' of the scan'})")
    ser_reps = 1 if Sr > 10 else min(a.repeat, 2)
    m_ser = b.add(
        best_of(
            "THE SERIAL RUN: dense lever pass (every 1 µs step, 1 slice, 1 thread)",
            lambda: run_lever_pass(seg, seg_run, slices=1, threads=1, stepping="dense"),
            ser_reps,
        ),
        f"{Sr:.3g} s simulated",
    )
    m_par = b.add(
        best_of(
            f"dense lever pass sliced ({slices} slices, {a.threads} threads)",
            lambda: run_lever_pass(seg, seg_run, slices=slices, threads=a.threads, overlap_s=ov, stepping="dense"),
            ser_reps,
        ),
        f"{Sr:.3g} s simulated",
    )
    lp_ser, lp_par = m_ser.value, m_par.value
    img_ser, ok = M.image(seg, seg_run, lp_ser)
    img_ev, _ = M.image(seg, seg_run, seg_ev)
    img_par, _ = M.image(seg, seg_run, lp_par)
    rms_ev = M.rms_diff(img_ev, img_ser, ok)
    d_ev = np.abs(seg_ev.deflection_nm - lp_ser.deflection_nm)
    rms_img = M.rms_diff(img_par, img_ser, ok)
    rms_samples = M.rms_diff(lp_par.deflection_nm, lp_ser.deflection_nm)
    bnd = M.boundary_error_nm(lp_ser, lp_par, seg.n, slices)
    b.say(
        f"event-driven vs serial: image rms {rms_ev:.3g} nm over {int(ok.sum())} mapped pixels; samples rms "
        f"{float(np.sqrt(np.mean(d_ev**2))):.3g} nm, max {float(d_ev.max()):.3g} nm "
        f"({int(np.count_nonzero(d_ev > 0.01))} samples > 0.01 nm: floor landings after an edge)"
    )
    b.say(
        f"dense sliced vs serial: image rms {rms_img:.3g} nm; deflection rms {rms_samples:.3g} nm over all samples; "
        f"max {bnd:.3g} nm within 5 ms after a boundary"
    )
    m_stock = m_tick = None
    if not a.no_reference:
        m_stock = b.add(
            best_of(
                "  reference: dense sliced, contact='stock' (all pillars, broad phase)",
                lambda: run_lever_pass(
                    seg, seg_run, slices=slices, threads=a.threads, overlap_s=ov, contact="stock", stepping="dense"
                ),
                1,
            )
        )
        b.numbers["stock_vs_reduced_max_nm"] = float(np.max(np.abs(m_stock.value.deflection_nm - lp_par.deflection_nm)))
        if a.tick_seconds > 0:
            short = M.cav_plan(a.freq_hz, a.curves, a.radius_um, seconds=a.tick_seconds, where=a.segment)
            full_runner = scanner_runner(short, tier="full")
            m_tick = b.add(
                best_of(
                    "  reference: full tier tick by tick (stage+lever+contact, controller in the loop)",
                    lambda: run_scanner_loop(short, full_runner),
                    1,
                ),
                f"{short.seconds:.3f} s simulated",
            )
            b.numbers["full_tier_tick_s_per_sim_s"] = m_tick.wall_s / short.seconds

    # -- ratios -----------------------------------------------------------------------------
    per = {
        "loop": m_loop.wall_s / S,
        "events": m_ev.wall_s / S,
        "events_1": m_ev1.wall_s / S,
        "serial": m_ser.wall_s / Sr,
        "sliced": m_par.wall_s / Sr,
    }

    def wall(lever_key):
        return plan_s + (per["loop"] + per[lever_key]) * S_full + image_full_s

    w_ev, w_ser, w_par = wall("events"), wall("serial"), wall("sliced")
    rtf = S_full / w_ev
    n_pix_whole = int(np.count_nonzero(M.whole_image_mask(scan)))
    scale = np.sqrt(ok.sum() / n_pix_whole) if seg is not scan or extrapolated else 1.0
    b.numbers.update(
        {
            "simulated_s": S,
            "scan_s": S_full,
            "extrapolated": extrapolated,
            "plan_s": plan_s,
            "loop_method": M.loop_method(run),
            "s_per_sim_s": per,
            "image_whole_scan_s": image_full_s,
            "slices": slices,
            "threads": a.threads,
            "events_windows": len(ev.windows),
            "events_stepped_fraction": ev.stepped_fraction,
            "events_stepped_steps": ev.stepped_steps,
            "events_padded_steps": ev.padded_steps,
            "events_extensions": ev.extensions,
            "events_image_rms_diff_nm": rms_ev,
            "events_samples_max_diff_nm": float(d_ev.max()),
            "events_speedup_threads": m_ev1.wall_s / m_ev.wall_s,
            "events_vs_serial_speedup_per_sim_s": per["serial"] / per["events"],
            "dense_speedup": m_ser.wall_s / m_par.wall_s,
            "dense_image_rms_diff_nm": rms_img,
            "dense_boundary_max_nm": bnd,
            "wall_full_scan_s": w_ev,
            "wall_full_scan_dense_sliced_s": w_par,
            "wall_full_scan_serial_s": w_ser,
            "rtf": rtf,
            "rtf_dense_sliced": S_full / w_par,
            "rtf_serial": S_full / w_ser,
            "reference_s": Sr,
            "lever_serial_us_per_step": m_ser.wall_s / (seg.n * seg.cfg.physics.contact_substeps) * 1e6,
            "events_us_per_stepped_step_1thread": m_ev1.wall_s / max(ev.stepped_steps, 1) * 1e6,
        }
    )
    how = f"extrapolated from {S:.3g} s" if extrapolated else "measured"
    b.target(
        "real-time factor (event-driven lever pass)",
        ">= 1",
        f"{rtf:.2f} ({w_ev:.0f} s wall for {S_full:.1f} s, {how})",
        rtf >= 1.0,
        f"plan/shaping {plan_s:.1f} s + scanner loop {per['loop'] * S_full:.1f} s + lever pass "
        f"{per['events'] * S_full:.1f} s + image {image_full_s:.1f} s",
    )
    b.target(
        "image: event-driven vs the serial run",
        "<= 0.05 nm rms",
        f"{rms_ev:.2g} nm rms on the {Sr:.3g} s "
        f"segment" + (f" ({rms_ev * scale:.2g} nm spread over the whole image)" if scale != 1.0 else ""),
        rms_ev <= 0.05,
        f"{ev.stepped_fraction * 100:.2f} % of the 1 µs steps taken; sample max {d_ev.max():.2g} nm",
    )
    b.target(
        f"event-driven speed-up on {a.threads} threads",
        f"<= {a.threads} (ideal)",
        f"{m_ev1.wall_s / m_ev.wall_s:.2f}x ({m_ev1.wall_s / m_ev.wall_s / a.threads:.2f} per core); "
        f"{per['serial'] / per['events']:.0f}x faster than the serial run per simulated s",
        None,
    )
    how_ref = "measured" if seg is scan and not extrapolated else f"lever pass extrapolated from {Sr:.3g} s"
    b.target(
        "  real-time factor, dense sliced pass", "(reference)", f"{S_full / w_par:.3f} ({w_par:.0f} s, {how_ref})", None
    )
    b.target("  real-time factor, serial run", "(reference)", f"{S_full / w_ser:.3f} ({w_ser:.0f} s, {how_ref})", None)
    b.target(
        "  image: dense sliced vs the serial run",
        "<= 0.05 nm rms",
        f"{rms_img:.3g} nm rms",
        rms_img <= 0.05,
        f"{slices} slices, {a.overlap_ms:g} ms overlap; boundary max {bnd:.3g} nm",
    )
    b.target(
        f"  dense sliced speed-up on {a.threads} threads",
        f"<= {a.threads} (ideal)",
        f"{m_ser.wall_s / m_par.wall_s:.2f}x ({m_ser.wall_s / m_par.wall_s / a.threads:.2f} per core)",
        None,
    )
    if m_stock is not None:
        b.target(
            "  reduced contact model vs contact='stock'",
            "same numbers, faster",
            f"{m_stock.wall_s / m_par.wall_s:.2f}x faster, max diff {b.numbers['stock_vs_reduced_max_nm']:.3g} nm",
            None,
        )
    if m_tick is not None:
        tps = b.numbers["full_tier_tick_s_per_sim_s"]
        b.target(
            "  full tier tick by tick (controller in the loop)",
            "(reference)",
            f"{tps:.2f} s wall per simulated s (RTF {1 / tps:.3f}; {tps * S_full:.0f} s for the scan)",
            None,
        )
    b.note(
        f"load average during the timings: {min(r.load1 for m in b.measurements for r in m.runs):.2f}-"
        f"{max(r.load1 for m in b.measurements for r in m.runs):.2f} on {b.machine['nproc']} CPUs"
    )
    return b.finish()


if __name__ == "__main__":
    raise SystemExit(main())
