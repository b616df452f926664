"""Sweep engine: a grid of scenario runs on Dask distributed, one run folder each, one table.

A sweep is a scenario (``imaging``, ``tracking``, ... or a path to any script that follows
:mod:`twin.app.scenario`) and a set of *points* (parameter values). Each point becomes one task
that runs the scenario into its own folder ``<out>/runs/<run name>/``; the engine collects
the scalar fields of every ``summary.json`` into one table (CSV, and Parquet when pyarrow is
installed) and a summary figure.

Parameters map onto scenario arguments by name:

* ``freq_hz = 5``          -> ``--freq-hz 5``   (underscores become dashes)
* ``open_loop = true``     -> ``--open-loop``   (``false`` leaves the flag out)
* ``controller.x.integrator.ki_per_s = 1500`` -> ``--set controller.x.integrator.ki_per_s=1500``
  (a dotted name is a configuration parameter, see :mod:`twin.core.config`)

Robustness:

* a task that fails (non-zero exit, timeout, a worker that died) is reported in the table with
  its status and the last lines of its error output; the other tasks go on;
* **resume**: a run folder whose ``summary.json`` says ``"complete": true`` and whose
  arguments are the same is not recomputed (its summary is read into the table), so rerunning
  a sweep with the same ``--out`` only runs what is missing or failed.

Executors: a Dask ``LocalCluster`` (default 2 worker processes, 1 thread each), any existing
Dask scheduler by address (e.g. one started by dask-jobqueue on SLURM/PBS; the workers must see
the same checkout and Python environment, i.e. a shared file system), or ``workers=0``: a plain
serial loop in this process (no Dask needed).

By default each task runs the scenario as a subprocess (``python <script> ... --out <dir>``):
isolation from crashes and memory, at the price of ~1-2 s of interpreter start and imports per
task. ``in_process=True`` calls the script's ``main(argv)`` inside the worker instead (use it
with process workers and one thread each: matplotlib's pyplot is not thread-safe).
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import itertools
import json
import math
import os
import re
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from twin.app import scripts
from twin.core.errors import ConfigError, require
from twin.io.atomic import atomic_write_bytes, atomic_write_json

#: summary.json fields left out of the table (bulky or meaningless per row)
SKIP_FIELDS = {"argv", "figures", "recording", "scenario"}
#: preferred metrics for the summary figure, in order (whatever the table has)
FIGURE_METRICS = (
    "step_height_nm",
    "height_rms_error_nm",
    "ssim",
    "psnr_db",
    "tracking_e_rms_nm",
    "e_rms_nm",
    "period_um",
    "mapping_error_rms_nm",
    "wall_s",
)
#: exit status meaning "bad input" in every scenario (twin.app.scenario)
EXIT_BAD_INPUT = 2


# -- scenario lookup --------------------------------------------------------------------------
def scenario_script(name_or_path: str) -> Path:
    """The script of a scenario to sweep, by name or path (:func:`twin.app.scripts.scenario_script`);
    the sweep scenario itself is refused.

    Parameters
    ----------
    name_or_path : str
        A scenario name (``imaging``, ``tracking``, ...) or the path of a script.
    """
    s = scripts.scenario_script(name_or_path)
    if s.stem == "sweep":
        raise ConfigError("a sweep cannot run the sweep scenario itself")
    return s


# -- grid -------------------------------------------------------------------------------------
def parse_value(raw: str) -> Any:
    """A grid value from the command line: a TOML scalar when it parses as one, else the string.

    Parameters
    ----------
    raw : str
        One value as typed, e.g. ``"5"``, ``"true"``, ``"fast"`` (surrounding blanks ignored).
    """
    raw = raw.strip()
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")


def _check_name(name: str) -> str:
    require(
        _NAME.match(name) is not None,
        f"grid parameter name {name!r} must be an identifier (letters, digits, _) or a dotted "
        "configuration name such as controller.x.integrator.ki_per_s",
    )
    return name


def parse_grid_options(items: Iterable[str]) -> dict[str, list]:
    """``["freq_hz=5,15,30", "tier=fast"]`` -> ``{"freq_hz": [5, 15, 30], "tier": ["fast"]}``.

    Parameters
    ----------
    items : iterable of str or None
        The ``--grid name=v1,v2,...`` strings; names are identifiers or dotted configuration
        names, each given once; values are parsed by :func:`parse_value`.
    """
    grid: dict[str, list] = {}
    for item in items or ():
        if "=" not in item:
            raise ConfigError(f"--grid expects name=v1,v2,..., got {item!r}")
        name, raw = item.split("=", 1)
        name = _check_name(name.strip())
        values = [parse_value(v) for v in raw.split(",") if v.strip() != ""]
        if not values:
            raise ConfigError(f"--grid {name}= has no values")
        if name in grid:
            raise ConfigError(f"--grid {name} given twice")
        grid[name] = values
    return grid


@dataclass
class SweepSpec:
    """What to run: a scenario, a grid (cartesian product) and/or explicit points, common args.

    Attributes
    ----------
    scenario : str
        Scenario name or script path (see :func:`scenario_script`).
    grid : dict of str to list
        Parameter name -> values; the points are the cartesian product (first key slowest).
    runs : list of dict
        Explicit points (parameter name -> value), added after the grid's.
    args : list of str
        Command-line arguments given to every run.
    """

    scenario: str
    grid: dict[str, list] = field(default_factory=dict)
    runs: list[dict] = field(default_factory=list)
    args: list[str] = field(default_factory=list)

    def points(self) -> list[dict]:
        """Grid product (first key varies slowest) followed by the explicit runs, duplicates dropped."""
        pts: list[dict] = []
        if self.grid:
            keys = list(self.grid)
            for combo in itertools.product(*(self.grid[k] for k in keys)):
                pts.append(dict(zip(keys, combo)))
        pts.extend(dict(r) for r in self.runs)
        seen, out = set(), []
        for p in pts:
            key = json.dumps(p, sort_keys=True, default=str)
            if key not in seen:
                seen.add(key)
                out.append(p)
        return out

    def varying(self) -> list[str]:
        """Parameter names that take more than one value over the points (in order of appearance)."""
        names: list[str] = []
        for p in self.points():
            for k in p:
                if k not in names:
                    names.append(k)
        pts = self.points()
        return [k for k in names if len({json.dumps(p.get(k), default=str) for p in pts}) > 1]


def load_spec_file(path: str | os.PathLike) -> SweepSpec:
    """Read a sweep file (TOML or JSON)::

        scenario = "imaging"
        args = ["--curves", "128"]          # optional, given to every run
        [grid]
        freq_hz = [5, 15, 30]
        tier = ["fast"]
        "controller.x.integrator.ki_per_s" = [1000, 1500]
        [[runs]]                            # optional explicit points (added to the grid)
        freq_hz = 90
        open_loop = true

    Parameters
    ----------
    path : path-like
        The sweep file; JSON when its suffix is ``.json``, TOML otherwise.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"sweep file not found: {p}")
    text = p.read_text()
    try:
        data = json.loads(text) if p.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"sweep file {p} is not valid {'JSON' if p.suffix.lower() == '.json' else 'TOML'}: {exc}")
    unknown = set(data) - {"scenario", "grid", "runs", "args"}
    if unknown:
        raise ConfigError(
            f"sweep file {p}: unknown key(s) {', '.join(sorted(unknown))} (allowed: scenario, grid, runs, args)"
        )
    grid = {}
    for k, v in (data.get("grid") or {}).items():
        values = v if isinstance(v, list) else [v]
        if not values:
            raise ConfigError(f"sweep file {p}: grid.{k} has no values")
        grid[_check_name(str(k))] = values
    runs = data.get("runs") or []
    require(
        isinstance(runs, list) and all(isinstance(r, dict) for r in runs),
        f"sweep file {p}: runs must be a list of tables",
    )
    for r in runs:
        for k in r:
            _check_name(str(k))
    args = data.get("args") or []
    require(isinstance(args, list), f"sweep file {p}: args must be a list of strings")
    return SweepSpec(str(data.get("scenario") or ""), grid, runs, [str(a) for a in args])


def format_value(v: Any) -> str:
    """A parameter value as it appears on the command line and in run names.

    Parameters
    ----------
    v : object
        The value: a bool becomes ``true``/``false``, a whole float loses its ``.0``.
    """
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return str(int(v)) if v.is_integer() and abs(v) < 1e15 else repr(v)
    return str(v)


def point_argv(point: dict) -> list[str]:
    """Scenario arguments for one point (see the module docstring for the mapping).

    Parameters
    ----------
    point : dict
        Parameter name -> value of one run.
    """
    argv: list[str] = []
    for k, v in point.items():
        if "." in k:
            argv += ["--set", f"{k}={format_value(v)}"]
        elif isinstance(v, bool):
            if v:
                argv.append("--" + k.replace("_", "-"))
        else:
            argv += ["--" + k.replace("_", "-"), format_value(v)]
    return argv


def run_name(point: dict) -> str:
    """Folder name of a point, e.g. ``freq_hz-5__tier-fast`` (safe characters, <= 120 chars).

    Parameters
    ----------
    point : dict
        Parameter name -> value of one run (``default`` for an empty point).
    """
    if not point:
        return "default"
    parts = [f"{k}-{format_value(v)}" for k, v in point.items()]
    name = re.sub(r"[^A-Za-z0-9._+-]", "_", "__".join(parts))
    if len(name) > 120:
        digest = hashlib.sha1(json.dumps(point, sort_keys=True, default=str).encode()).hexdigest()[:10]
        name = name[:108] + "__" + digest
    return name


# -- tasks ------------------------------------------------------------------------------------
@dataclass
class Task:
    """One scenario run of the sweep (plain data: it travels to a Dask worker).

    Attributes
    ----------
    name : str
        Run name, the name of its folder (:func:`run_name`).
    point : dict
        Parameter name -> value of this run.
    script : str
        Path of the scenario script.
    argv : list of str
        The script's arguments, everything but ``--out``.
    out : str
        The run folder (given as ``--out``).
    timeout_s : float or None
        Wall-time limit of the subprocess, s (None: no limit; not applied with ``in_process``).
    in_process : bool
        Call the script's ``main(argv)`` in the worker instead of a subprocess.
    """

    name: str
    point: dict
    script: str
    argv: list[str]  # everything but --out
    out: str
    timeout_s: float | None = None
    in_process: bool = False

    def command(self) -> list[str]:
        """The subprocess command line: this Python, the script, ``argv`` and ``--out <out>``."""
        return [sys.executable, self.script, *self.argv, "--out", self.out]


def make_tasks(
    spec: SweepSpec,
    out_dir: str | os.PathLike,
    common: Sequence[str] = (),
    timeout_s: float | None = None,
    in_process: bool = False,
) -> list[Task]:
    """One :class:`Task` per point, run folders under ``<out_dir>/runs/``.

    Parameters
    ----------
    spec : SweepSpec
        What to run.
    out_dir : path-like
        The sweep's output folder.
    common : sequence of str
        Arguments given to every run after the spec's own ``args`` (e.g. ``--seed``, ``--quick``).
    timeout_s : float, optional
        Wall-time limit per task, s (None: no limit).
    in_process : bool
        Run each task in its worker's process (see :class:`Task`).
    """
    script = str(scenario_script(spec.scenario))
    runs = Path(out_dir).resolve() / "runs"
    tasks, names = [], set()
    for p in spec.points():
        name = run_name(p)
        if name in names:  # two points that format alike (e.g. 5 and 5.0)
            digest = hashlib.sha1(json.dumps(p, sort_keys=True, default=repr).encode()).hexdigest()[:8]
            name = f"{name}__{digest}"
        names.add(name)
        argv = [*spec.args, *common, *point_argv(p)]
        tasks.append(Task(name, p, script, argv, str(runs / name), timeout_s, in_process))
    return tasks


def validate_options(tasks: Sequence[Task], help_text: str | None = None) -> None:
    """Raise :class:`ConfigError` when a task uses an option the scenario does not know.

    ``help_text`` is the scenario's ``--help`` output (computed once when not given).

    Parameters
    ----------
    tasks : sequence of Task
        The tasks, all of the same scenario script.
    help_text : str, optional
        The script's ``--help`` output; default: run ``python <script> --help``.
    """
    if not tasks:
        return
    if help_text is None:
        r = subprocess.run([sys.executable, tasks[0].script, "--help"], capture_output=True, text=True, timeout=120)
        if r.returncode != 0:
            raise ConfigError(f"{Path(tasks[0].script).name} --help failed: {r.stderr.strip()[-300:]}")
        help_text = r.stdout
    known = set(re.findall(r"(--[A-Za-z0-9][A-Za-z0-9-]*)", help_text))
    for t in tasks:
        for a in t.argv:
            if a.startswith("--") and a.split("=", 1)[0] not in known:
                raise ConfigError(
                    f"run {t.name}: {Path(t.script).name} has no option {a.split('=', 1)[0]} "
                    f"(see python {Path(t.script).name} --help)"
                )


def _read_summary(out: str | os.PathLike) -> dict | None:
    p = Path(out) / "summary.json"
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def _strip_out(argv: Sequence[str]) -> list[str]:
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a == "--out":
            skip = True
            continue
        if a.startswith("--out="):
            continue
        out.append(a)
    return out


def is_complete(task: Task) -> bool:
    """True when the task's folder holds a complete summary made with the same arguments.

    Parameters
    ----------
    task : Task
        The task whose ``summary.json`` is read.
    """
    s = _read_summary(task.out)
    if not s or s.get("complete") is not True:
        return False
    argv = s.get("argv")
    return argv is None or _strip_out(argv) == list(task.argv)


def run_task(task: Task) -> dict:
    """Run one task (on a worker); never raises: failures come back as ``status="failed"``.

    Parameters
    ----------
    task : Task
        The task; it is skipped (``status="skipped"``) when :func:`is_complete`.

    Returns
    -------
    dict
        ``run``, ``point``, ``out``, ``status`` (``ok``, ``skipped``, ``failed``), ``returncode``,
        ``task_wall_s`` (s), ``error`` (last lines of the error output) and ``summary``.
    """
    t0 = time.perf_counter()
    res = {
        "run": task.name,
        "point": dict(task.point),
        "out": task.out,
        "status": "failed",
        "returncode": None,
        "task_wall_s": None,
        "error": "",
    }
    if is_complete(task):
        res.update(status="skipped", returncode=0, task_wall_s=0.0, summary=_read_summary(task.out))
        return res
    Path(task.out).mkdir(parents=True, exist_ok=True)
    stdout = stderr = ""
    try:
        if task.in_process:
            code, stdout, stderr = _run_in_process(task)
        else:
            env = dict(os.environ)
            env.setdefault("MPLBACKEND", "Agg")
            p = subprocess.run(
                task.command(),
                capture_output=True,
                text=True,
                timeout=task.timeout_s,
                env=env,
                stdin=subprocess.DEVNULL,
            )
            code, stdout, stderr = p.returncode, p.stdout, p.stderr
        res["returncode"] = code
        if code == 0:
            res["status"] = "ok"
        else:
            res["error"] = _tail(stderr) or f"exit status {code}"
    except subprocess.TimeoutExpired as exc:
        res["error"] = f"timeout after {task.timeout_s:g} s"
        stdout = exc.stdout.decode(errors="replace") if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        stderr = exc.stderr.decode(errors="replace") if isinstance(exc.stderr, bytes) else (exc.stderr or "")
    except Exception as exc:  # a broken task must not take the sweep down
        res["error"] = f"{type(exc).__name__}: {exc}"
    res["task_wall_s"] = round(time.perf_counter() - t0, 3)
    try:
        atomic_write_bytes(
            Path(task.out) / "sweep_task.log",
            (f"$ {' '.join(task.command())}\n--- stdout\n{stdout}\n--- stderr\n{stderr}").encode(),
        )
    except OSError:
        pass
    res["summary"] = _read_summary(task.out)
    if res["status"] == "ok" and not (res["summary"] or {}).get("complete"):
        res["status"], res["error"] = "failed", "exit status 0 but summary.json is missing or not complete"
    return res


def _tail(text: str, lines: int = 6) -> str:
    t = [ln for ln in (text or "").strip().splitlines() if ln.strip()]
    return "\n".join(t[-lines:])


def _run_in_process(task: Task) -> tuple[int, str, str]:
    """Call the script's ``main(argv)`` in this process, capturing its output."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"_sweep_{Path(task.script).stem}", task.script)
    mod = importlib.util.module_from_spec(spec)
    out, err = io.StringIO(), io.StringIO()
    code = 0
    argv = [*task.argv, "--out", task.out]
    saved_argv = sys.argv
    sys.argv = [task.script, *argv]  # twin.app.scenario records sys.argv[1:] in summary.json (resume compares it)
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            spec.loader.exec_module(mod)
            code = int(mod.main(argv) or 0)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        except BaseException as exc:  # noqa: BLE001  (report it as the task's failure)
            import traceback

            traceback.print_exc(file=err)
            code = 1
            if isinstance(exc, KeyboardInterrupt):
                raise
        finally:
            sys.argv = saved_argv
    return code, out.getvalue(), err.getvalue()


# -- executors --------------------------------------------------------------------------------
def open_client(scheduler: str | None = None, workers: int = 2, threads_per_worker: int = 1, processes: bool = True):
    """A Dask client: on ``scheduler`` (address) or on a new LocalCluster; returns (client, cluster).

    Parameters
    ----------
    scheduler : str, optional
        Address of a running Dask scheduler (``cluster`` is then None); default: a new LocalCluster.
    workers : int
        Number of LocalCluster workers.
    threads_per_worker : int
        Threads per LocalCluster worker.
    processes : bool
        LocalCluster workers are processes (True) or threads of this process.
    """
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ConfigError(
            "Dask distributed is not installed: pip install 'afm-twin[sweep]' "
            "(or 'dask[distributed]'), or run serially with --workers 0"
        ) from None
    import logging

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except OSError as exc:
            raise ConfigError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    cluster = LocalCluster(
        n_workers=workers,
        threads_per_worker=threads_per_worker,
        processes=processes,
        dashboard_address=None,
        silence_logs=logging.ERROR,
    )
    return Client(cluster), cluster


def run_tasks(tasks: Sequence[Task], client=None, on_result: Callable[[dict], None] | None = None) -> list[dict]:
    """Run ``tasks`` on the Dask ``client`` (or serially when ``None``); results in task order.

    Tasks already complete are skipped here without being sent anywhere. A task whose worker
    fails (e.g. died) becomes a ``failed`` result; other tasks go on.

    Parameters
    ----------
    tasks : sequence of Task
        The tasks to run.
    client : dask.distributed.Client, optional
        Where to run them (e.g. from :func:`open_client`); None runs them one after the other here.
    on_result : callable, optional
        Called with each result dict (see :func:`run_task`) as it arrives, skipped ones included.
    """
    results: dict[str, dict] = {}
    todo = []
    for t in tasks:
        if is_complete(t):
            r = {
                "run": t.name,
                "point": dict(t.point),
                "out": t.out,
                "status": "skipped",
                "returncode": 0,
                "task_wall_s": 0.0,
                "error": "",
                "summary": _read_summary(t.out),
            }
            results[t.name] = r
            if on_result:
                on_result(r)
        else:
            todo.append(t)
    if client is None:
        for t in todo:
            r = run_task(t)
            results[t.name] = r
            if on_result:
                on_result(r)
    elif todo:
        from dask.distributed import as_completed

        futures = {}
        for t in todo:
            f = client.submit(run_task, t, key=f"afm-sweep-{t.name}-{os.getpid()}-{time.time_ns()}", pure=False)
            futures[f] = t
        try:
            for f in as_completed(list(futures)):
                t = futures[f]
                try:
                    r = f.result()
                except Exception as exc:  # KilledWorker, cancelled, ...
                    r = {
                        "run": t.name,
                        "point": dict(t.point),
                        "out": t.out,
                        "status": "failed",
                        "returncode": None,
                        "task_wall_s": None,
                        "error": f"{type(exc).__name__}: {exc}",
                        "summary": _read_summary(t.out),
                    }
                results[t.name] = r
                if on_result:
                    on_result(r)
        except BaseException:
            for f in futures:
                f.cancel()
            raise
    return [results[t.name] for t in tasks if t.name in results]


# -- results ----------------------------------------------------------------------------------
def _lookup(d: dict, dotted: str):
    cur: Any = d
    for part in dotted.split("."):
        if not isinstance(cur, dict) or part not in cur:
            return None
        cur = cur[part]
    return cur


def _scalar(v) -> bool:
    return v is None or isinstance(v, (bool, int, float, str))


def table_rows(results: Sequence[dict], fields: Sequence[str] | None = None) -> list[dict]:
    """One row per result: run, status, parameters, summary fields (all top-level scalars, or ``fields``).

    Parameters
    ----------
    results : sequence of dict
        Results of :func:`run_tasks` / :func:`run_task`.
    fields : sequence of str, optional
        Summary fields to take (dotted names reach into nested dicts; missing ones are None).
        Default: every top-level scalar field except :data:`SKIP_FIELDS`.
    """
    rows = []
    for r in results:
        row: dict[str, Any] = {"run": r["run"], "status": r["status"]}
        row.update({k: v for k, v in r["point"].items()})
        row["task_wall_s"] = r.get("task_wall_s")
        row["error"] = (r.get("error") or "").splitlines()[-1] if r.get("error") else ""
        s = r.get("summary") or {}
        if fields:
            for f in fields:
                row[f] = _lookup(s, f)
        else:
            for k, v in s.items():
                if k not in SKIP_FIELDS and k not in row and _scalar(v):
                    row[k] = v
        rows.append(row)
    return rows


def columns(rows: Sequence[dict]) -> list[str]:
    """Column names of a table: the keys of all rows, in order of first appearance.

    Parameters
    ----------
    rows : sequence of dict
        The table rows (:func:`table_rows`).
    """
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    return cols


def write_csv(rows: Sequence[dict], path: str | os.PathLike) -> Path:
    """Write the table as CSV, atomically (None values become empty cells).

    Parameters
    ----------
    rows : sequence of dict
        The table rows (:func:`table_rows`); the columns are :func:`columns` of them.
    path : path-like
        Output file (``sweep.csv``).
    """
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns(rows), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    return atomic_write_bytes(path, buf.getvalue().encode())


def write_parquet(rows: Sequence[dict], path: str | os.PathLike) -> Path | None:
    """Parquet table when pyarrow is installed (None otherwise, or when a column mixes types).

    Parameters
    ----------
    rows : sequence of dict
        The table rows (:func:`table_rows`).
    path : path-like
        Output file (``sweep.parquet``), written atomically.
    """
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return None
    cols = columns(rows)
    data = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        kinds = {type(v) for v in vals if v is not None}
        if kinds <= {int, float} and kinds:
            vals = [None if v is None else float(v) for v in vals] if float in kinds else vals
        elif len(kinds) > 1:
            vals = [None if v is None else str(v) for v in vals]
        data[c] = vals
    try:
        table = pa.table(data)
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return None
    buf = pa.BufferOutputStream()
    pq.write_table(table, buf)
    return atomic_write_bytes(path, buf.getvalue().to_pybytes())


def summary_figure(rows: Sequence[dict], varying: Sequence[str], metrics: Sequence[str] | None = None, title: str = ""):
    """Metrics vs the first varying parameter, one line per combination of the others.

    Parameters
    ----------
    rows : sequence of dict
        The table rows (:func:`table_rows`); failed runs are not plotted (listed in the title).
    varying : sequence of str
        Parameters that vary over the runs (:meth:`SweepSpec.varying`); the first is the x axis.
    metrics : sequence of str, optional
        Numeric columns to plot, one panel each; default: those of :data:`FIGURE_METRICS`
        present (else up to 5 other varying numeric columns), plus ``wall_s``.
    title : str
        Figure title.
    """
    import matplotlib.pyplot as plt

    ok = [r for r in rows if r["status"] in ("ok", "skipped")]

    def numeric(c):
        vals = [r.get(c) for r in ok]
        return any(v is not None for v in vals) and all(
            v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in vals
        )

    if metrics:
        mets = [m for m in metrics if numeric(m)]
    else:
        mets = [m for m in FIGURE_METRICS if m != "wall_s" and numeric(m)]
        if not mets:  # any other numeric result that varies over the runs
            mets = [
                c
                for c in columns(ok)
                if c not in varying
                and c not in ("task_wall_s", "seed", "wall_s")
                and numeric(c)
                and len({r.get(c) for r in ok}) > 1
            ][:5]
        mets = mets[:5] + (["wall_s"] if numeric("wall_s") else [])
    n = max(1, len(mets))
    ncol = min(3, n)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.6 * ncol, 3.4 * nrow), squeeze=False)
    xkey = varying[0] if varying else None
    others = list(varying[1:])
    xs_all = [r.get(xkey) for r in ok] if xkey else [r["run"] for r in ok]
    numeric_x = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in xs_all) and bool(xs_all)
    cats = sorted({format_value(x) for x in xs_all}) if not numeric_x else []
    groups: dict[str, list[dict]] = {}
    for r in ok:
        label = ", ".join(f"{k}={format_value(r.get(k))}" for k in others) or "runs"
        groups.setdefault(label, []).append(r)
    for i, m in enumerate(mets):
        ax = axes[i // ncol][i % ncol]
        for label, rs in groups.items():
            pts = [(r.get(xkey) if xkey else r["run"], r.get(m)) for r in rs if isinstance(r.get(m), (int, float))]
            if not pts:
                continue
            if numeric_x:
                pts.sort(key=lambda p: p[0])
                ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", label=label)
            else:
                ax.plot([cats.index(format_value(p[0])) for p in pts], [p[1] for p in pts], "o", label=label)
        if not numeric_x:
            ax.set_xticks(range(len(cats)))
            ax.set_xticklabels(cats, rotation=30, ha="right", fontsize=8)
        ax.set_xlabel(xkey or "run")
        ax.set_ylabel(m)
        ax.grid(True, alpha=0.3)
        if len(groups) > 1 and i == 0:
            ax.legend(fontsize=7)
    for j in range(len(mets), nrow * ncol):
        axes[j // ncol][j % ncol].axis("off")
    if not mets:
        axes[0][0].text(0.5, 0.5, "no numeric results to plot", ha="center", va="center")
        axes[0][0].axis("off")
    failed = [r["run"] for r in rows if r["status"] == "failed"]
    t = title + (
        f"\n{len(failed)} failed: {', '.join(failed[:4])}{' ...' if len(failed) > 4 else ''}" if failed else ""
    )
    fig.suptitle(t, fontsize=10)
    fig.tight_layout()
    return fig


def write_results(
    results: Sequence[dict], out_dir: str | os.PathLike, spec: SweepSpec, fields: Sequence[str] | None = None
) -> dict:
    """sweep.csv, sweep.parquet (if possible) and sweep.json in ``out_dir``; returns their paths.

    Parameters
    ----------
    results : sequence of dict
        Results of :func:`run_tasks`.
    out_dir : path-like
        The sweep's output folder.
    spec : SweepSpec
        The sweep, stored in ``sweep.json`` with the results.
    fields : sequence of str, optional
        Summary fields of the table (see :func:`table_rows`).

    Returns
    -------
    dict
        ``"paths"``: the written file names by format (``csv``, ``parquet`` when written,
        ``json``); ``"rows"``: the table rows (:func:`table_rows`).
    """
    out = Path(out_dir)
    rows = table_rows(results, fields)
    paths = {"csv": write_csv(rows, out / "sweep.csv").name}
    pq = write_parquet(rows, out / "sweep.parquet")
    if pq is not None:
        paths["parquet"] = pq.name
    atomic_write_json(
        out / "sweep.json",
        {"scenario": spec.scenario, "grid": spec.grid, "runs": spec.runs, "args": spec.args, "results": list(results)},
    )
    paths["json"] = "sweep.json"
    return {"paths": paths, "rows": rows}
