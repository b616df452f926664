"""Run a grid of scenario configurations on Dask distributed and collect one table.

Each grid point runs the chosen scenario (python scenarios/<name>.py ...) into its own folder
<out>/runs/<run name>/; the sweep writes sweep.csv (and sweep.parquet when pyarrow is
installed), sweep.json (every task with its status and summary), sweep.png (metrics against the
first varying parameter) and summary.json into --out.

Parameters map onto the scenario's options by name: freq_hz=5 -> --freq-hz 5; open_loop=true ->
--open-loop (false leaves it out); a dotted name is a configuration parameter:
controller.x.integrator.ki_per_s=1500 -> --set controller.x.integrator.ki_per_s=1500.
Arguments after "--" are given to every run. --quick, --no-record, --seed, --config and --set of
the sweep are passed on to every run.

A failed run (bad input, simulation failure, timeout, a dead worker) is reported in the table
and on stderr, the others are kept (exit status 3 when any failed). Rerunning with the same
--out resumes: a run whose summary.json says "complete": true (same arguments) is not recomputed.

Executors:
  default             a Dask LocalCluster on this machine, --workers 2, 1 thread each
  --workers 0         no Dask: one run after the other in this process
  --scheduler ADDR    an existing Dask cluster, e.g. tcp://10.0.0.5:8786. The workers need this
                      checkout at the same path and the same Python environment (shared file
                      system). On SLURM / PBS clusters start one with dask-jobqueue
                      (pip install dask-jobqueue), in a Python session on the login node:
                          from dask_jobqueue import SLURMCluster     # or PBSCluster
                          cluster = SLURMCluster(cores=1, processes=1, memory="4GB",
                                                 walltime="02:00:00", queue="normal",
                                                 python="/path/to/venv/bin/python")
                          cluster.scale(jobs=20)            # 20 batch jobs = 20 workers
                          print(cluster.scheduler_address)  # pass this as --scheduler
                      and keep that session open while the sweep runs.

Examples:
    python scenarios/sweep.py --scenario imaging --grid freq_hz=5,15,30 --grid tier=fast
    python scenarios/sweep.py --scenario tracking --grid modes=cav,clv --quick --out runs/sw1
    python scenarios/sweep.py --grid-file table1.toml --out runs/table1    # rerun to resume
    python scenarios/sweep.py --scenario imaging --grid freq_hz=5,30 -- --curves 128
    python scenarios/sweep.py --scenario frf --grid scanner.x.zeta=0.003,0.0045,0.006 --workers 0

Grid file (TOML; JSON with the same keys also works):
    scenario = "imaging"
    args = ["--curves", "256"]               # optional, given to every run
    [grid]
    freq_hz = [5, 15, 30]
    "controller.x.integrator.ki_per_s" = [1000, 1500]
    [[runs]]                                 # optional explicit points, added to the grid
    freq_hz = 90
    open_loop = true
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

from twin.app import sweep as sw
from twin.core.errors import ConfigError, SimulationError
from twin.app.scenario import Scenario


def add_arguments(p) -> None:
    g = p.add_argument_group("sweep")
    g.add_argument("--scenario", default=None, help="scenario name (imaging, tracking, frf, ...) or script path")
    g.add_argument(
        "--grid",
        metavar="NAME=V1,V2,...",
        action="append",
        default=[],
        help="a parameter and its values (repeatable; the grid is the cartesian product)",
    )
    g.add_argument("--grid-file", metavar="FILE", type=Path, default=None, help="TOML or JSON sweep file")
    g.add_argument(
        "--workers", type=int, default=2, help="LocalCluster worker processes (default %(default)s; 0 = serial)"
    )
    g.add_argument("--threads-per-worker", type=int, default=1, help="threads per local worker (default %(default)s)")
    g.add_argument("--scheduler", metavar="ADDRESS", default=None, help="use an existing Dask scheduler")
    g.add_argument(
        "--in-process", action="store_true", help="call the scenario's main() inside the worker instead of a subprocess"
    )
    g.add_argument("--task-timeout", type=float, default=None, metavar="S", help="fail a run after S seconds")
    g.add_argument(
        "--fields",
        default=None,
        help="comma-separated summary fields for the table (dotted names "
        "reach nested values; default: every top-level scalar)",
    )
    g.add_argument("--metrics", default=None, help="comma-separated fields to plot in sweep.png")
    p.add_argument("run_args", nargs="*", help="arguments after -- are given to every run")


def build_spec(a) -> sw.SweepSpec:
    spec = sw.load_spec_file(a.grid_file) if a.grid_file is not None else sw.SweepSpec("")
    if a.scenario:
        spec.scenario = a.scenario
    if not spec.scenario:
        raise ConfigError('no scenario: give --scenario NAME (or scenario = "..." in the grid file)')
    cli = sw.parse_grid_options(a.grid)
    clash = set(cli) & set(spec.grid)
    if clash:
        raise ConfigError(f"parameter(s) {', '.join(sorted(clash))} given both in --grid and in the grid file")
    spec.grid.update(cli)
    spec.args = [*spec.args, *a.run_args]
    if not spec.points():
        raise ConfigError("the sweep has no runs: give --grid NAME=V1,V2 or a grid file")
    if a.workers < 0 or a.threads_per_worker < 1:
        raise ConfigError("--workers must be >= 0 and --threads-per-worker >= 1")
    if a.task_timeout is not None and not a.task_timeout > 0:
        raise ConfigError(f"--task-timeout must be > 0 s, got {a.task_timeout}")
    return spec


def common_args(a) -> list[str]:
    """Sweep options every run inherits."""
    out = ["--seed", str(a.seed), "--no-progress"]
    if a.quick:
        out.append("--quick")
    if a.no_record:
        out.append("--no-record")
    if a.config is not None:
        out += ["--config", str(Path(a.config).resolve())]
    for s in a.set:
        out += ["--set", s]
    return out


def main(argv=None) -> int:
    sc = Scenario("sweep", __doc__)
    add_arguments(sc.parser)
    with sc.start(argv) as run:
        a = run.args
        spec = build_spec(a)
        tasks = sw.make_tasks(spec, run.out, common_args(a), a.task_timeout, a.in_process)
        sw.validate_options(tasks)
        varying = spec.varying()
        executor = (
            "serial"
            if a.workers == 0 and not a.scheduler
            else f"scheduler {a.scheduler}"
            if a.scheduler
            else f"LocalCluster {a.workers} workers x {a.threads_per_worker} thread(s)"
        )
        run.summary.update(
            {
                "scenario_run": spec.scenario,
                "grid": spec.grid,
                "n_runs": len(tasks),
                "executor": executor,
                "varying": varying,
            }
        )
        run.recorder.log_config(
            {"scenario": spec.scenario, "grid": spec.grid, "runs": spec.runs, "args": spec.args, "executor": executor}
        )
        bar = run.progress(len(tasks), f"sweep {spec.scenario}", unit="run")
        done = []

        def on_result(r):
            done.append(r)
            bar.update(1)
            if r["status"] == "failed":
                bar.write(
                    f"sweep: run {r['run']} FAILED: {(r['error'] or '').splitlines()[-1] if r['error'] else ''}",
                    file=sys.stderr,
                )

        client = cluster = None
        try:
            if a.scheduler or a.workers > 0:
                client, cluster = sw.open_client(a.scheduler, a.workers, a.threads_per_worker, processes=True)
            with bar:
                results = sw.run_tasks(tasks, client, on_result)
        except KeyboardInterrupt:
            sw.write_results(done, run.out, spec, _split(a.fields))
            raise
        finally:
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
        written = sw.write_results(results, run.out, spec, _split(a.fields))
        rows = written["rows"]
        counts = {k: sum(1 for r in results if r["status"] == k) for k in ("ok", "skipped", "failed")}
        fig = sw.summary_figure(
            rows, varying, _split(a.metrics), title=f"sweep of {spec.scenario}: {len(rows)} runs ({executor})"
        )
        run.save_figure(fig, "sweep.png")
        run.summary.update(
            {
                "n_ok": counts["ok"],
                "n_skipped": counts["skipped"],
                "n_failed": counts["failed"],
                "failed": [{"run": r["run"], "error": r["error"]} for r in results if r["status"] == "failed"],
                "tables": written["paths"],
            }
        )
        if counts["failed"]:
            raise SimulationError(
                f"{counts['failed']} of {len(results)} runs failed "
                f"({', '.join(r['run'] for r in results if r['status'] == 'failed')[:300]}); "
                "the others are in sweep.csv; rerun the same command to retry them",
                0.0,
            )
        run.finish(
            f"{spec.scenario}: {counts['ok']} runs done, {counts['skipped']} already complete, "
            f"table {written['paths']['csv']}"
        )
    return 0


def _split(s):
    return [x.strip() for x in s.split(",") if x.strip()] if s else None


if __name__ == "__main__":
    raise SystemExit(main())
