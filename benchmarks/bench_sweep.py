"""Benchmark: parallel efficiency of a sweep on 2 local Dask workers vs serial.

Target: parallel efficiency >= 80 % on 2 local workers vs serial, measured in one run.

The same grid of short CPU-bound scenario runs (default: scenarios/imaging.py --quick, the
fast tier with its lever pass, 4 scan frequencies) is run through the sweep engine
(twin.app.sweep) twice per repetition, into fresh folders: serially (one run after the other, each
a subprocess, no Dask) and on a Dask LocalCluster of ``--workers`` processes with one thread
each. Efficiency = T_serial / (workers x T_parallel), with the cluster's start-up both
excluded and included. Best of ``--repeat`` for each; the load average is recorded (on a
shared machine the second core may not be free).

Examples:
    python benchmarks/bench_sweep.py
    python benchmarks/bench_sweep.py --scenario frf --grid scanner.x.zeta=0.003,0.004,0.005,0.006
    python benchmarks/bench_sweep.py --workers 2 --repeat 3 --json sweep.json
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common  # noqa: F401  (puts the source checkout on sys.path)
from _common import Bench, Measurement, Timing, load1


def main(argv=None) -> int:
    b = Bench("bench_sweep", __doc__)
    p = b.parser
    p.add_argument("--scenario", default="imaging", help="scenario to sweep (default imaging)")
    p.add_argument(
        "--grid", action="append", default=None, help="grid NAME=V1,V2 (default freq_hz=20,25,30,35 for imaging)"
    )
    p.add_argument("--workers", type=int, default=2, help="local workers (default 2)")
    p.add_argument("--no-quick", action="store_true", help="run the scenario without --quick")
    b.parser.set_defaults(repeat=2)
    a = b.parse(argv)
    from twin.app import sweep as sw

    grid = sw.parse_grid_options(a.grid or ["freq_hz=20,25,30,35"])
    spec = sw.SweepSpec(a.scenario, grid)
    common = ["--no-record", "--no-progress"] + ([] if a.no_quick else ["--quick"])
    n = len(spec.points())
    b.say(
        f"grid: {a.scenario} {' '.join(f'{k}={v}' for k, v in grid.items())} -> {n} runs, "
        f"{'' if a.no_quick else '--quick '}--no-record"
    )
    m_ser, m_par, m_par_start = Measurement("serial"), Measurement("dask"), Measurement("dask incl. start-up")
    start_s = []
    tmp = Path(tempfile.mkdtemp(prefix="afm_bench_sweep_"))
    try:
        for rep in range(a.repeat):
            out = tmp / f"serial{rep}"
            tasks = sw.make_tasks(spec, out, common)
            la, c0, t0 = load1(), _children_cpu_s(), time.perf_counter()
            res = sw.run_tasks(tasks, None)
            m_ser.runs.append(Timing(time.perf_counter() - t0, _children_cpu_s() - c0, max(la, load1())))
            _check(res, "serial")
            out = tmp / f"dask{rep}"
            tasks = sw.make_tasks(spec, out, common)
            la, t0 = load1(), time.perf_counter()
            client, cluster = sw.open_client(None, a.workers, 1, processes=True)
            client.wait_for_workers(a.workers)
            t1 = time.perf_counter()
            try:
                res = sw.run_tasks(tasks, client)
            finally:
                t2 = time.perf_counter()
                client.close()
                cluster.close()
            lb = max(la, load1())
            start_s.append(t1 - t0)
            m_par.runs.append(Timing(t2 - t1, float("nan"), lb))
            m_par_start.runs.append(Timing(t2 - t0, float("nan"), lb))
            _check(res, "dask")
            b.say(
                f"repetition {rep + 1}: serial {m_ser.runs[-1].wall_s:.1f} s, {a.workers} workers "
                f"{m_par.runs[-1].wall_s:.1f} s (+ {start_s[-1]:.1f} s cluster start-up); load {lb:.2f}"
            )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    for m in (m_ser, m_par, m_par_start):
        b.add(m)
    eff = m_ser.wall_s / (a.workers * m_par.wall_s)
    eff_start = m_ser.wall_s / (a.workers * m_par_start.wall_s)
    b.numbers.update(
        {
            "n_runs": n,
            "workers": a.workers,
            "serial_s": m_ser.wall_s,
            "parallel_s": m_par.wall_s,
            "parallel_incl_startup_s": m_par_start.wall_s,
            "startup_s": min(start_s),
            "efficiency": eff,
            "efficiency_incl_startup": eff_start,
            "speedup": m_ser.wall_s / m_par.wall_s,
        }
    )
    b.target(
        f"parallel efficiency, {a.workers} local workers",
        ">= 80 %",
        f"{100 * eff:.0f} % (speed-up {m_ser.wall_s / m_par.wall_s:.2f}x)",
        eff >= 0.8,
        f"{n} runs: serial {m_ser.wall_s:.1f} s, parallel {m_par.wall_s:.1f} s (load {m_par.best.load1:.2f})",
    )
    b.target(
        "  including the LocalCluster start-up",
        "(reference)",
        f"{100 * eff_start:.0f} % (start-up {min(start_s):.1f} s)",
        None,
    )
    share = m_ser.cpu_s / m_ser.wall_s
    b.numbers["serial_cpu_share"] = share
    b.note(
        f"the serial runs used {m_ser.cpu_s:.1f} s of CPU in {m_ser.wall_s:.1f} s of wall ({100 * share:.0f} % of one "
        f"core): ideal parallel time {m_ser.cpu_s / a.workers:.1f} s"
    )
    b.note(
        f"load average during the timings: {min(r.load1 for m in (m_ser, m_par) for r in m.runs):.2f}-"
        f"{max(r.load1 for m in (m_ser, m_par) for r in m.runs):.2f} on {b.machine['nproc']} CPUs; "
        "with other work on the machine the efficiency measures the share of the second core we got"
    )
    return b.finish()


def _children_cpu_s() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _check(results, what):
    bad = [r for r in results if r["status"] != "ok"]
    if bad:
        raise SystemExit(f"{what} sweep: {len(bad)} run(s) failed: {bad[0]['run']}: {bad[0]['error']}")


if __name__ == "__main__":
    raise SystemExit(main())
