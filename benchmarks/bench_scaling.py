"""Benchmark 5: wall time vs number of curves and controller rate, both tiers (the validation page's table).

Target: a table of wall time vs curves (128, 256, 512) and vs controller rate (20, 50
kHz) for both tiers, with the machine stated.

Scan: CAV, r = 6 µm, ``--freq-hz`` (default 5 Hz, the paper's Fig. 15 (a): 512 curves = 51.1 s
simulated). For every (tier, rate, curves) the script plans the whole scan and times:

  fast  what ``scenarios/imaging.py`` runs by default: the scanner closed loop in MuJoCo (RK4 at
        the controller rate, solved through MuJoCo's tick map, sampled replay) + the
        event-driven lever pass (contact stepped by MuJoCo at 1 µs near pillar edges, on
        ``--threads``) + the image. Whole scans, measured (``--fast-seconds S`` simulates
        the last S s and extrapolates);
  fast-qs  the same with the quasi-static lever pass (``imaging.lever_stepping = "quasi-static"``:
        MuJoCo's static contact equilibrium, checked on ~5 % of the windows stepped at 1 µs; the
        table says which pass each row used);
  full  stage + lever + contact at 1 µs stepped together with the controller, tick by tick
        (twin.sim.runner): the last ``--seconds`` of the scan (default 0.2 s: the outermost curves,
        the costliest per second), extrapolated as plan + (cost per simulated second) x duration
        + image (the spiral -> raster map of all samples, measured on the whole scan).
        ``--seconds 0`` runs every scan completely (~5 min for 512 curves at 20 kHz).

Prints a Markdown table (and writes it with --markdown FILE) headed by the machine: nproc, CPU
model, load average at start, and the load average of each row's timing.

Examples:
    python benchmarks/bench_scaling.py
    python benchmarks/bench_scaling.py --curves 128,256 --rates 20000 --tiers fast,fast-qs --seconds 1
    python benchmarks/bench_scaling.py --markdown scaling.md --json scaling.json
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
    b = Bench("bench_scaling", __doc__)
    p = b.parser
    p.add_argument("--curves", default="128,256,512", help="curve counts (default 128,256,512)")
    p.add_argument("--rates", default="20000,50000", help="controller rates in Hz (default 20000,50000)")
    p.add_argument(
        "--tiers",
        default="fast,fast-qs,full",
        help="tiers (default fast,fast-qs,full; fast-qs = fast with the quasi-static lever)",
    )
    p.add_argument("--freq-hz", type=float, default=5.0, help="CAV frequency (Hz, default 5)")
    p.add_argument("--radius-um", type=float, default=6.0, help="radius (µm, default 6)")
    p.add_argument(
        "--seconds", type=float, default=0.2, help="simulated seconds per full-tier row (default 0.2; 0 = whole scan)"
    )
    p.add_argument(
        "--fast-seconds", type=float, default=0.0, help="simulated seconds per fast-tier row (default 0 = whole scan)"
    )
    p.add_argument("--threads", type=int, default=2, help="lever-pass and replay threads, fast tier (default 2)")
    p.add_argument("--markdown", metavar="FILE", type=Path, default=None, help="also write the Markdown table")
    b.parser.set_defaults(repeat=2)
    a = b.parse(argv)
    curves = [int(x) for x in a.curves.split(",") if x.strip()]
    rates = [float(x) for x in a.rates.split(",") if x.strip()]
    tiers = [x.strip() for x in a.tiers.split(",") if x.strip()]
    bad = set(tiers) - {"fast", "fast-qs", "full"}
    if bad:
        b.parser.error(f"unknown tier(s) {', '.join(sorted(bad))}")
    if a.seconds < 0 or a.fast_seconds < 0:
        b.parser.error("--seconds and --fast-seconds must be >= 0")
    from twin.imaging.mapping import raster_map

    rows = []
    for fs in rates:
        for c in curves:
            m_img = None
            for tier in tiers:
                seconds = a.seconds if tier == "full" else a.fast_seconds
                t_plan, scan = timed(lambda: M.cav_plan(a.freq_hz, c, a.radius_um, fs, seconds or None, "end"))
                S, S_full = scan.seconds, scan.full_seconds
                if S < S_full and m_img is None:  # the image of the whole scan, timed once per (rate, curves)
                    tr = scan.traj
                    m_img = best_of(
                        f"image {c} curves {fs / 1e3:g} kHz",
                        lambda: raster_map(tr.x_um, tr.y_um, tr.radius_um, tr.pitch_um).apply(np.zeros(len(tr.x_um))),
                        a.repeat,
                    )
                    b.measurements.append(m_img)
                used = "events" if tier == "fast" else "-"
                if tier != "full":
                    runner = scanner_runner(scan, tier="fast", threads=a.threads)
                    stepping = "events" if tier == "fast" else "quasi-static"

                    def work():
                        run = run_scanner_loop(scan, runner)
                        lp = run_lever_pass(scan, run, slices=1, threads=a.threads, stepping=stepping)
                        if S >= S_full:  # a whole scan maps its own samples
                            M.image(scan, run, lp)
                        return lp

                    reps = a.repeat
                else:
                    runner = scanner_runner(scan, tier="full")

                    def work():
                        return run_scanner_loop(scan, runner)

                    reps = max(1, min(a.repeat, 2))
                m = best_of(f"{tier} {c} curves {fs / 1e3:g} kHz", work, reps)
                b.measurements.append(m)
                if tier == "fast-qs":
                    used = m.value.stepping  # quasi-static, or events where its check refused the table
                per_s = m.wall_s / S
                wall = t_plan.wall_s + per_s * S_full + (m_img.wall_s if S < S_full else 0.0)
                row = {
                    "tier": tier,
                    "fs_hz": fs,
                    "curves": c,
                    "scan_s": S_full,
                    "simulated_s": S,
                    "wall_s": wall,
                    "rtf": S_full / wall,
                    "s_per_sim_s": per_s,
                    "load1": m.best.load1,
                    "cpu_s_per_sim_s": m.cpu_s / S,
                    "extrapolated": S < S_full - 1e-9,
                    "image_s": m_img.wall_s if S < S_full else None,
                    "plan_s": t_plan.wall_s,
                    "lever": used,
                }
                rows.append(row)
                b.say(
                    f"{tier:7s} {fs / 1e3:4.0f} kHz {c:4d} curves: {per_s:6.2f} s wall per simulated s (CPU "
                    f"{row['cpu_s_per_sim_s']:.2f}) -> {wall:7.1f} s for {S_full:.1f} s, RTF {row['rtf']:.3f} "
                    f"(load {m.best.load1:.2f})"
                )
    b.numbers["rows"] = rows
    md = markdown(rows, b.machine, a)
    print()
    print(md)
    if a.markdown is not None:
        from twin.io.atomic import atomic_write_bytes

        atomic_write_bytes(a.markdown, (md + "\n").encode())
    b.target("scaling table (curves x rate x tier)", "on the validation page", f"{len(rows)} rows", True)
    for tier in tiers:
        for fs in rates:
            sel = [r for r in rows if r["tier"] == tier and r["fs_hz"] == fs]
            if len(sel) >= 2:
                k = np.polyfit([r["scan_s"] for r in sel], [r["wall_s"] for r in sel], 1)[0]
                b.target(f"{tier}, {fs / 1e3:g} kHz: wall per simulated second", "(slope)", f"{k:.2f} s/s", None)
    return b.finish()


def _num(x: float) -> str:
    """Three significant digits, without switching to exponent notation (12.7, 1.30, 0.166, 307)."""
    return f"{x:.0f}" if x >= 100 else f"{x:.3g}" if x >= 10 else f"{x:.2f}" if x >= 1 else f"{x:.3f}"


def markdown(rows, mach, a) -> str:
    la = "/".join(f"{x:.2f}" for x in mach["loadavg_start"])
    ext = sorted({r["tier"] for r in rows if r["extrapolated"]})
    secs = {"fast": a.fast_seconds, "full": a.seconds}
    parts = [f"{t} tier extrapolated from the last {secs[t]:g} s of each scan" for t in ext]
    how = "; ".join(parts + (["the rest whole scans"] if len(ext) < len({r["tier"] for r in rows}) else []))
    lines = [
        f"Machine: {mach['nproc']} CPUs, {mach['cpu_model']}, load average at start {la}, other work using "
        f"{mach['others_busy_pct']:.0f} % of the CPUs (shared machine); "
        f"MuJoCo {mach['mujoco']}. CAV {a.freq_hz:g} Hz, r = {a.radius_um:g} µm; wall times {how}; "
        f"fast tier: linear-solved loop + lever pass on {a.threads} threads (events: contact stepped at 1 µs near "
        f"pillar edges; quasi-static: static contact equilibrium, checked on stepped windows); best of {a.repeat}.",
        "",
        "| tier | lever pass | controller rate | curves | simulated | wall | real-time factor | wall per simulated s "
        "| load |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        tier = "fast" if r["tier"] == "fast-qs" else r["tier"]
        lines.append(
            f"| {tier} | {r.get('lever', '-')} | {r['fs_hz'] / 1e3:g} kHz | {r['curves']} | "
            f"{r['scan_s']:.1f} s | "
            f"{_num(r['wall_s'])} s{'*' if r['extrapolated'] else ''} | {_num(r['rtf'])} | "
            f"{_num(r['s_per_sim_s'])} s | {r['load1']:.1f} |"
        )
    if any(r["extrapolated"] for r in rows):
        lines.append("")
        lines.append(
            "\\* extrapolated: plan + (wall per simulated second, measured on the outermost part of the "
            "scan) x duration + image of the whole scan."
        )
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
