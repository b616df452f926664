"""Benchmark 4: peak memory (RSS) of an imaging run.

Target: peak RSS of the paper-size run (CAV 5 Hz, 512 curves, r = 6 µm: 51.1 s
simulated, contact physics) <= 2 GiB.

Each run is the real imaging scenario (scenarios/imaging.py, recording on unless --no-record)
in a fresh Python process; its peak RSS is ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` read
at exit. By default it is the paper-size run itself (``--curves 512``, 51.1 s simulated; the
fast tier takes ~10-15 s end to end on 2 cores, the full tier, ``--tier full``, stepped tick by tick with the
controller, ~5 min). With several shorter runs (``--curves 16,32``: 1.6 and 3.2 s simulated) peak
RSS is fitted as a + b * (simulated seconds) and EXTRAPOLATED to the paper-size scan (the fit
was ~10 % low against the measured paper-size run).

Examples:
    python benchmarks/bench_memory.py                        # the paper-size fast-tier run, measured
    python benchmarks/bench_memory.py --tier full            # the paper-size full-tier run (~5 min)
    python benchmarks/bench_memory.py --curves 16,32,64      # shortened runs, extrapolated
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np

import _common  # noqa: F401  (puts the source checkout on sys.path)
from _common import Bench, load1

WRAPPER = r"""
import json, resource, runpy, sys, time
script, report = sys.argv[1], sys.argv[2]
sys.argv = [script] + sys.argv[3:]
t0 = time.perf_counter()
code = 0
try:
    runpy.run_path(script, run_name="__main__")
except SystemExit as exc:
    code = exc.code if isinstance(exc.code, int) else 0
ru = resource.getrusage(resource.RUSAGE_SELF)
json.dump({"code": code, "maxrss_kib": ru.ru_maxrss, "wall_s": time.perf_counter() - t0,
           "cpu_s": ru.ru_utime + ru.ru_stime}, open(report, "w"))
"""

GIB = 1024.0


def run_once(curves: int, a, tmp: Path) -> dict:
    out = tmp / f"c{curves}"
    report = tmp / f"c{curves}.json"
    script = _common.ROOT / "scenarios" / "imaging.py"
    args = [
        "--mode",
        "cav",
        "--freq-hz",
        str(a.freq_hz),
        "--curves",
        str(curves),
        "--radius-um",
        str(a.radius_um),
        "--tier",
        a.tier,
        "--out",
        str(out),
        "--no-progress",
    ]
    if a.no_record:
        args.append("--no-record")
    la = load1()
    p = subprocess.run([sys.executable, "-c", WRAPPER, str(script), str(report), *args], capture_output=True, text=True)
    r = json.loads(report.read_text()) if report.exists() else {"code": p.returncode}
    if r.get("code") != 0:
        raise SystemExit(f"imaging run with {curves} curves failed: {p.stderr.strip()[-500:]}")
    s = json.loads((out / "summary.json").read_text())
    r.update(
        {
            "curves": curves,
            "t_total_s": s["t_total_s"],
            "load1": max(la, load1()),
            "samples": s.get("samples"),
            "recording_mib": (out / "recording.rrd").stat().st_size / 2**20
            if (out / "recording.rrd").exists()
            else 0.0,
        }
    )
    return r


def main(argv=None) -> int:
    b = Bench("bench_memory", __doc__)
    p = b.parser
    p.add_argument(
        "--curves",
        default="512",
        help="comma-separated curve counts at the same frequency (default 512 = the paper-size run)",
    )
    p.add_argument("--freq-hz", type=float, default=5.0, help="CAV frequency (Hz, default 5)")
    p.add_argument("--radius-um", type=float, default=6.0, help="radius (µm, default 6)")
    p.add_argument("--tier", choices=["fast", "full"], default="fast", help="imaging tier (default fast)")
    p.add_argument("--no-record", action="store_true", help="runs without the Rerun recording")
    b.parser.set_defaults(repeat=1)
    a = b.parse(argv)
    curves = [int(c) for c in a.curves.split(",") if c.strip()]
    paper_s = (512 - 1) / (2 * a.freq_hz)  # CAV: two curves per revolution, N - 1 pitches
    results = []
    with tempfile.TemporaryDirectory(prefix="afm_mem_") as tmp:
        for c in curves:
            best = None
            for _ in range(a.repeat):
                r = run_once(c, a, Path(tmp))
                if best is None or r["maxrss_kib"] < best["maxrss_kib"]:
                    best = r
            results.append(best)
            b.say(
                f"{c:4d} curves ({best['t_total_s']:.2f} s simulated, {best['samples']} samples): peak RSS "
                f"{best['maxrss_kib'] / 1024:.0f} MiB, wall {best['wall_s']:.1f} s, CPU {best['cpu_s']:.1f} s, "
                f"recording {best['recording_mib']:.1f} MiB (load {best['load1']:.2f})"
            )
    t = np.array([r["t_total_s"] for r in results])
    rss = np.array([r["maxrss_kib"] / 1024 for r in results])
    measured_paper = [r for r in results if abs(r["t_total_s"] - paper_s) < 1e-6 * paper_s + 0.1]
    if measured_paper:
        est, how, slope = float(measured_paper[0]["maxrss_kib"] / 1024), "measured", float("nan")
    elif len(results) >= 2:
        slope, icpt = np.polyfit(t, rss, 1)
        est, how = (
            float(icpt + slope * paper_s),
            f"extrapolated linearly from {', '.join(str(c) for c in curves)} curves",
        )
    else:
        slope, est, how = float("nan"), float("nan"), "needs >= 2 shortened runs to extrapolate"
    b.numbers.update(
        {
            "runs": results,
            "paper_scan_s": paper_s,
            "peak_rss_mib_paper": est,
            "mib_per_simulated_s": float(slope),
            "how": how,
        }
    )
    b.target(
        f"peak RSS, paper-size {a.tier}-tier run ({paper_s:.1f} s)",
        "<= 2048 MiB",
        f"{est:.0f} MiB ({how})",
        bool(est <= 2 * GIB) if np.isfinite(est) else None,
        f"slope {slope:.1f} MiB per simulated second" if np.isfinite(slope) else "",
    )
    for r in results:
        b.target(
            f"  peak RSS, {r['curves']} curves ({r['t_total_s']:.1f} s)",
            "(measured)",
            f"{r['maxrss_kib'] / 1024:.0f} MiB",
            None,
        )
    return b.finish()


if __name__ == "__main__":
    raise SystemExit(main())
