"""Benchmark 5: wall time vs number of curves and controller rate, both tiers (README table).

Target (issue 8): a table of wall time vs curves (128, 256, 512) and vs controller rate (20, 50
kHz) for both tiers, with the machine stated.

Scan: CAV, r = 6 µm, ``--freq-hz`` (default 5 Hz, the paper's Fig. 15 (a): 512 curves = 51.1 s
simulated). For every (tier, rate, curves) the script plans the whole scan, simulates the
last ``--seconds`` of it (default 0.2 s: the outermost curves, the costliest per second) and
extrapolates the wall time of the whole scan as plan + (cost per simulated second) x duration +
image (the spiral -> raster map of all samples, measured on the whole scan). ``--seconds 0``
runs every scan completely (hours for the full tier at 512 curves).

Tiers:
  fast  scanner closed loop (MuJoCo RK4 at the controller rate) + lever pass with contact at
        1 µs, ``--slices`` on ``--threads``;
  full  stage + lever + contact at 1 µs stepped together with the controller (twin.runner).

Prints a Markdown table (and writes it with --markdown FILE) headed by the machine: nproc, CPU
model, load average at start, and the load average of each row's timing.

Examples:
    python benchmarks/bench_scaling.py
    python benchmarks/bench_scaling.py --curves 128,256 --rates 20000 --tiers fast --seconds 1
    python benchmarks/bench_scaling.py --markdown scaling.md --json scaling.json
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
    b = Bench("bench_scaling", __doc__)
    p = b.parser
    p.add_argument("--curves", default="128,256,512", help="curve counts (default 128,256,512)")
    p.add_argument("--rates", default="20000,50000", help="controller rates in Hz (default 20000,50000)")
    p.add_argument("--tiers", default="fast,full", help="tiers (default fast,full)")
    p.add_argument("--freq-hz", type=float, default=5.0, help="CAV frequency (Hz, default 5)")
    p.add_argument("--radius-um", type=float, default=6.0, help="radius (µm, default 6)")
    p.add_argument("--seconds", type=float, default=0.2, help="simulated seconds per row (default 0.2; 0 = whole)")
    p.add_argument("--threads", type=int, default=2, help="lever-pass threads, fast tier (default 2)")
    p.add_argument("--slices", type=int, default=0, help="lever-pass slices (default 2 per thread)")
    p.add_argument("--markdown", metavar="FILE", type=Path, default=None, help="also write the Markdown table")
    b.parser.set_defaults(repeat=2)
    a = b.parse(argv)
    curves = [int(x) for x in a.curves.split(",") if x.strip()]
    rates = [float(x) for x in a.rates.split(",") if x.strip()]
    tiers = [x.strip() for x in a.tiers.split(",") if x.strip()]
    bad = set(tiers) - {"fast", "full"}
    if bad:
        b.parser.error(f"unknown tier(s) {', '.join(sorted(bad))}")
    slices = a.slices or 2 * a.threads
    from twin.imaging import raster_map

    rows = []
    for fs in rates:
        for c in curves:
            t_plan, scan = timed(lambda: P.plan(a.freq_hz, c, a.radius_um, fs, a.seconds or None, "end"))
            tr = scan.traj
            m_img = best_of(f"image {c} curves {fs / 1e3:g} kHz", lambda: raster_map(
                tr.x_um, tr.y_um, tr.radius_um, tr.pitch_um).apply(np.zeros(len(tr.x_um))), a.repeat)
            b.measurements.append(m_img)
            S, S_full = scan.seconds, scan.full_seconds
            for tier in tiers:
                if tier == "fast":
                    runner = P.scanner_runner(scan)
                    def work():
                        run = P.run_loop(scan, runner)
                        return P.lever(scan, run, slices, a.threads)
                    reps = a.repeat
                else:
                    runner = P.full_runner(scan)

                    def work():
                        return P.run_loop(scan, runner)
                    reps = max(1, min(a.repeat, 2))
                m = best_of(f"{tier} {c} curves {fs / 1e3:g} kHz", work, reps)
                b.measurements.append(m)
                per_s = m.wall_s / S
                wall = t_plan.wall_s + per_s * S_full + (m_img.wall_s if S < S_full else 0.0)
                row = {"tier": tier, "fs_hz": fs, "curves": c, "scan_s": S_full, "simulated_s": S,
                       "wall_s": wall, "rtf": S_full / wall, "s_per_sim_s": per_s, "load1": m.best.load1,
                       "cpu_s_per_sim_s": m.cpu_s / S, "extrapolated": S < S_full - 1e-9, "image_s": m_img.wall_s,
                       "plan_s": t_plan.wall_s}
                rows.append(row)
                b.say(f"{tier:4s} {fs / 1e3:4.0f} kHz {c:4d} curves: {per_s:6.2f} s wall per simulated s (CPU "
                      f"{row['cpu_s_per_sim_s']:.2f}) -> {wall:7.1f} s for {S_full:.1f} s, RTF {row['rtf']:.3f} "
                      f"(load {m.best.load1:.2f})")
    b.numbers["rows"] = rows
    md = markdown(rows, b.machine, a, slices)
    print()
    print(md)
    if a.markdown is not None:
        from twin.io import atomic_write_bytes

        atomic_write_bytes(a.markdown, (md + "\n").encode())
    b.target("scaling table (curves x rate x tier)", "in the README", f"{len(rows)} rows", True)
    for tier in tiers:
        for fs in rates:
            sel = [r for r in rows if r["tier"] == tier and r["fs_hz"] == fs]
            if len(sel) >= 2:
                k = np.polyfit([r["scan_s"] for r in sel], [r["wall_s"] for r in sel], 1)[0]
                b.target(f"{tier}, {fs / 1e3:g} kHz: wall per simulated second", "(slope)", f"{k:.2f} s/s", None)
    return b.finish()


def markdown(rows, mach, a, slices) -> str:
    la = "/".join(f"{x:.2f}" for x in mach["loadavg_start"])
    how = (f"extrapolated from the last {a.seconds:g} s of each scan" if any(r["extrapolated"] for r in rows)
           else "whole scans")
    lines = [
        f"Machine: {mach['nproc']} CPUs, {mach['cpu_model']}, load average at start {la}, other work using "
        f"{mach['others_busy_pct']:.0f} % of the CPUs (shared machine); "
        f"MuJoCo {mach['mujoco']}. CAV {a.freq_hz:g} Hz, r = {a.radius_um:g} µm; wall times {how}; "
        f"fast tier lever pass {slices} slices on {a.threads} threads; best of {a.repeat}.",
        "",
        "| tier | controller rate | curves | simulated | wall | real-time factor | wall per simulated s | load |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['tier']} | {r['fs_hz'] / 1e3:g} kHz | {r['curves']} | {r['scan_s']:.1f} s | "
                     f"{r['wall_s']:.0f} s{'*' if r['extrapolated'] else ''} | {r['rtf']:.3f} | "
                     f"{r['s_per_sim_s']:.2f} s | {r['load1']:.1f} |")
    if any(r["extrapolated"] for r in rows):
        lines.append("")
        lines.append("\\* extrapolated: plan + (wall per simulated second, measured on the outermost part of the "
                     "scan) x duration + image of the whole scan.")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
