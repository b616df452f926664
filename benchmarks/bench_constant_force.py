"""Benchmark: the paper-size constant-force image (CAV 5 Hz, 512 curves, r = 6 µm, 51.1 s simulated).

Target: a constant-force user runs this mode all day, so the image must take no
longer than the instrument: real-time factor >= 1 on 2 cores, with the image equal to the
tick-by-tick reference (every 1 µs step through MuJoCo, the z controller at every tick).

Measured in the same run, on the same closed-loop record:

* the pipeline the imaging run uses: the scanner closed loop (fast tier) + the constant-force
  pass with ``stepping="events"`` (twin.sim.lever.constant_force: the loop's linear tick map on
  the faces, MuJoCo in the edge windows) + the height image, on the whole scan;
* THE TICK-BY-TICK REFERENCE: the constant-force pass with ``stepping="dense"`` on the last
  ``--reference-seconds`` of the scan (the outermost curves: the most edges per second), and
  the event-driven pass on the same segment: the speed ratio per simulated second and the
  height image's difference;
* for scale, the full tier stepped tick by tick (scanner, lever, contact and z loop together,
  both controllers in Python) on ``--tick-seconds``.

Every timing is the best of ``--repeat`` with the load average recorded (the machine may be shared).

Examples:
    python benchmarks/bench_constant_force.py
    python benchmarks/bench_constant_force.py --reference-seconds 5 --repeat 1 --json cf.json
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
    b = Bench("bench_constant_force", __doc__)
    p = b.parser
    p.add_argument("--freq-hz", type=float, default=5.0, help="CAV scan frequency (Hz, default 5)")
    p.add_argument("--curves", type=int, default=512, help="curves (default 512)")
    p.add_argument("--radius-um", type=float, default=6.0, help="scan radius (µm, default 6)")
    p.add_argument(
        "--reference-seconds",
        type=float,
        default=2.0,
        help="segment of the tick-by-tick reference (s, default 2; it runs at ~0.15x real time)",
    )
    p.add_argument(
        "--tick-seconds",
        type=float,
        default=0.05,
        help="simulated seconds of the full tier tick by tick (default 0.05; 0 skips it)",
    )
    a = b.parse(argv)
    cf = "constant-force"
    t, scan = timed(lambda: M.cav_plan(a.freq_hz, a.curves, a.radius_um, feedback=cf))
    plan_s = t.wall_s
    S = scan.seconds
    b.say(
        f"scan: CAV {a.freq_hz:g} Hz, {a.curves} curves, r = {a.radius_um:g} µm, constant force: {S:.2f} s "
        f"simulated ({scan.n} ticks); plan + shaping + z design {plan_s:.2f} s (load {t.load1:.2f})"
    )
    d = scan.z_design
    b.say(
        f"z loop: crossover {d.crossover_hz:.0f} Hz, closed-loop bandwidth {d.bandwidth_hz:.0f} Hz, "
        f"GM {d.gm_db:.2f} dB, PM {d.pm_deg:.1f} deg"
    )
    runner = scanner_runner(scan, tier="fast")
    reps = 1 if S > 10 else a.repeat
    m_loop = b.add(
        best_of("scanner closed loop (fast tier)", lambda: run_scanner_loop(scan, runner), reps), f"{S:.3g} s simulated"
    )
    run = m_loop.value
    m_ev = b.add(
        best_of(
            "constant-force pass, events (linear faces + stepped edge windows)",
            lambda: run_lever_pass(scan, run, stepping="events"),
            min(a.repeat, 2),
        ),
        f"{S:.3g} s simulated",
    )
    lp = m_ev.value
    ev = lp.events
    b.say(
        f"windows: {ev['windows']}, {ev['stepped_fraction'] * 100:.2f} % of the ticks stepped in MuJoCo, "
        f"{ev['extended_ticks']} ticks of extensions"
    )
    m_img = b.add(best_of("height image (spiral -> 512x512 map + apply)", lambda: M.image(scan, run, lp), a.repeat))

    seg = M.cav_plan(a.freq_hz, a.curves, a.radius_um, seconds=a.reference_seconds, where="end", feedback=cf)
    seg_run = run_scanner_loop(seg, scanner_runner(seg, tier="fast"))
    Sr = seg.seconds
    m_dense = b.add(
        best_of(
            "THE TICK-BY-TICK REFERENCE: constant-force pass, dense (every 1 µs step)",
            lambda: run_lever_pass(seg, seg_run, stepping="dense"),
            1,
        ),
        f"{Sr:.3g} s simulated",
    )
    m_seg = b.add(
        best_of(
            "constant-force pass, events, on the same segment",
            lambda: run_lever_pass(seg, seg_run, stepping="events"),
            a.repeat,
        ),
        f"{Sr:.3g} s simulated",
    )
    img_d, ok = M.image(seg, seg_run, m_dense.value)
    img_e, _ = M.image(seg, seg_run, m_seg.value)
    rms_img = M.rms_diff(img_e, img_d, ok)
    dz = np.abs(m_seg.value.z_nm - m_dense.value.z_nm)
    b.say(
        f"events vs tick by tick on the last {Sr:.3g} s: height image rms {rms_img:.3g} nm over {int(ok.sum())} "
        f"pixels; z samples rms {float(np.sqrt(np.mean(dz**2))):.3g} nm, max {float(dz.max()):.3g} nm"
    )
    m_tick = None
    if a.tick_seconds > 0:
        short = M.cav_plan(a.freq_hz, a.curves, a.radius_um, seconds=a.tick_seconds, where="end", feedback=cf)
        full_runner = scanner_runner(short, tier="full")
        m_tick = b.add(
            best_of(
                "  reference: full tier tick by tick (both loops in Python, 1 µs)",
                lambda: run_scanner_loop(short, full_runner),
                1,
            ),
            f"{short.seconds:.3f} s simulated",
        )

    wall = plan_s + m_loop.wall_s + m_ev.wall_s + m_img.wall_s
    rtf = S / wall
    per_dense, per_ev = m_dense.wall_s / Sr, m_seg.wall_s / Sr
    b.numbers.update(
        {
            "simulated_s": S,
            "plan_s": plan_s,
            "loop_s": m_loop.wall_s,
            "events_s": m_ev.wall_s,
            "image_s": m_img.wall_s,
            "wall_s": wall,
            "rtf": rtf,
            "windows": ev["windows"],
            "stepped_fraction": ev["stepped_fraction"],
            "reference_s": Sr,
            "dense_s_per_sim_s": per_dense,
            "events_s_per_sim_s_segment": per_ev,
            "events_vs_dense_speedup": per_dense / per_ev,
            "image_rms_diff_nm": rms_img,
            "z_max_diff_nm": float(dz.max()),
            "rtf_dense": 1 / per_dense,
            "full_tier_tick_rtf": (short.seconds / m_tick.wall_s) if m_tick else None,
            "z_crossover_hz": d.crossover_hz,
            "z_bandwidth_hz": d.bandwidth_hz,
        }
    )
    b.target(
        "real-time factor (constant force, events)",
        ">= 1",
        f"{rtf:.2f} ({wall:.1f} s wall for {S:.1f} s, measured)",
        rtf >= 1.0,
        f"plan {plan_s:.1f} s + scanner loop {m_loop.wall_s:.1f} s + constant-force pass {m_ev.wall_s:.1f} s "
        f"+ image {m_img.wall_s:.1f} s",
    )
    b.target(
        "height image: events vs tick by tick",
        "<= 0.05 nm rms",
        f"{rms_img:.2g} nm rms on the last {Sr:.3g} s",
        rms_img <= 0.05,
        f"z samples max {dz.max():.2g} nm",
    )
    b.target(
        "events vs tick by tick, per simulated second",
        "(ratio)",
        f"{per_dense / per_ev:.1f}x faster (tick by tick: real-time factor {1 / per_dense:.3f})",
        None,
    )
    if m_tick:
        b.target(
            "  full tier tick by tick", "(reference)", f"real-time factor {short.seconds / m_tick.wall_s:.3f}", None
        )
    return b.finish()


if __name__ == "__main__":
    raise SystemExit(main())
