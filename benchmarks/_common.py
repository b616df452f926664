"""Shared plumbing of the benchmark scripts in ``benchmarks/``.

Every benchmark is one command (``python benchmarks/bench_<name>.py``), runs a short version
by default (a few minutes on 2 cores) and prints, at the end, a table of *target vs measured*
with the ratios computed from measurements taken in the same run. Because this machine may
be shared, every measurement is repeated (best of N) and stored with the 1-minute load
average at the time, the process CPU time next to the wall time, and the machine (nproc,
CPU model, load average at start). ``--json FILE`` writes all of it machine-readably.

Not a package: the scripts add this folder to ``sys.path`` and ``import _common``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # run from a source checkout


# -- machine --------------------------------------------------------------------------------
def load1() -> float:
    """1-minute load average (NaN where unavailable)."""
    try:
        return float(os.getloadavg()[0])
    except OSError:
        return float("nan")


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _cpu_jiffies() -> tuple[int, int] | None:
    """(busy, total) jiffies of all CPUs from /proc/stat."""
    try:
        f = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    except (OSError, ValueError, IndexError):
        return None
    idle = f[3] + (f[4] if len(f) > 4 else 0)
    return sum(f) - idle, sum(f)


def others_busy_pct(seconds: float = 1.0) -> float:
    """Percent of all CPUs busy during ``seconds`` while this process sleeps (other work)."""
    a = _cpu_jiffies()
    time.sleep(seconds)
    b = _cpu_jiffies()
    if a is None or b is None or b[1] == a[1]:
        return float("nan")
    return 100.0 * (b[0] - a[0]) / (b[1] - a[1])


def machine() -> dict[str, Any]:
    """nproc, usable CPUs, CPU model, load averages at start, CPU use by others, versions."""
    import mujoco
    import numpy

    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    try:
        la = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        la = []
    try:
        autogroup = Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        autogroup = False
    return {
        "others_busy_pct": round(others_busy_pct(), 1),
        "sched_autogroup": autogroup,
        "nproc": os.cpu_count(),
        "usable_cpus": usable,
        "cpu_model": cpu_model(),
        "loadavg_start": la,
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
        "numpy": numpy.__version__,
        "platform": platform.platform(),
    }


def machine_line(m: dict[str, Any]) -> str:
    la = "/".join(f"{x:.2f}" for x in m["loadavg_start"])
    line = (
        f"machine: {m['nproc']} CPUs ({m['usable_cpus']} usable), {m['cpu_model']}, load average at start "
        f"{la} (1/5/15 min), other work used {m['others_busy_pct']:.0f} % of the CPUs in the second before; "
        f"Python {m['python']}, MuJoCo {m['mujoco']}, NumPy {m['numpy']}"
    )
    if m["others_busy_pct"] > 20:
        line += "\n  WARNING: the machine is busy; wall times are inflated and parallel speed-ups understated" + (
            " (kernel autogroup scheduling shares the CPUs per session: while another session is busy this "
            "one gets about one CPU, whatever its thread count)"
            if m["sched_autogroup"]
            else ""
        )
    return line


# -- timing ---------------------------------------------------------------------------------
@dataclass
class Timing:
    """One timed call: wall and CPU (all threads of this process) seconds, load average."""

    wall_s: float
    cpu_s: float
    load1: float


@dataclass
class Measurement:
    """Best of ``repeat`` timed calls of the same work (plus every repetition)."""

    name: str
    runs: list[Timing] = field(default_factory=list)
    value: Any = None  # what the last call returned (not serialised)

    @property
    def best(self) -> Timing:
        return min(self.runs, key=lambda t: t.wall_s)

    @property
    def wall_s(self) -> float:
        return self.best.wall_s

    @property
    def cpu_s(self) -> float:
        return self.best.cpu_s

    def as_dict(self) -> dict[str, Any]:
        b = self.best
        return {
            "name": self.name,
            "best_wall_s": b.wall_s,
            "cpu_s_of_best": b.cpu_s,
            "load1_of_best": b.load1,
            "runs": [asdict(r) for r in self.runs],
        }


def timed(fn: Callable[[], Any]) -> tuple[Timing, Any]:
    la = load1()
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn()
    t1, c1 = time.perf_counter(), time.process_time()
    return Timing(t1 - t0, c1 - c0, max(la, load1())), out


def best_of(name: str, fn: Callable[[], Any], repeat: int = 3) -> Measurement:
    """Call ``fn`` ``repeat`` times; keep every timing, the best is the least wall time."""
    m = Measurement(name)
    for _ in range(max(1, repeat)):
        t, m.value = timed(fn)
        m.runs.append(t)
    return m


def interleaved(fns: dict[str, Callable[[], Any]], repeat: int = 3) -> dict[str, Measurement]:
    """Best of ``repeat`` for several variants, run round-robin so a load change hits all alike."""
    out = {k: Measurement(k) for k in fns}
    for _ in range(max(1, repeat)):
        for k, fn in fns.items():
            t, out[k].value = timed(fn)
            out[k].runs.append(t)
    return out


def peak_rss_mib(children: bool = False) -> float:
    """Peak resident set size of this process (or of its waited-for children), MiB."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN if children else resource.RUSAGE_SELF)
    return r.ru_maxrss / 1024.0  # Linux: kilobytes


# -- reporting ------------------------------------------------------------------------------
@dataclass
class Target:
    """One row of the final table."""

    name: str
    target: str
    measured: str
    met: bool | None  # None: not a pass/fail quantity (information)
    note: str = ""


class Bench:
    """Argument parsing, collected measurements and the final target table of one benchmark."""

    def __init__(self, name: str, description: str | None):
        self.name = name
        self.parser = argparse.ArgumentParser(
            prog=f"{name}.py", description=description, formatter_class=argparse.RawDescriptionHelpFormatter
        )
        g = self.parser.add_argument_group("common benchmark options")
        g.add_argument("--repeat", type=int, default=3, help="repetitions per timing, best kept (default 3)")
        g.add_argument("--json", metavar="FILE", type=Path, default=None, help="also write all numbers as JSON")
        self.machine: dict[str, Any] = {}
        self.measurements: list[Measurement] = []
        self.numbers: dict[str, Any] = {}
        self.targets: list[Target] = []
        self.notes: list[str] = []
        self.args = None

    def parse(self, argv=None):
        self.args = self.parser.parse_args(argv)
        if self.args.repeat < 1:
            self.parser.error("--repeat must be >= 1")
        self.machine = machine()
        print(f"{self.name}: {machine_line(self.machine)}", flush=True)
        return self.args

    def say(self, line: str) -> None:
        print(f"  {line}", flush=True)

    def add(self, m: Measurement, what: str = "") -> Measurement:
        self.measurements.append(m)
        b = m.best
        runs = ", ".join(f"{r.wall_s:.3f}" for r in m.runs)
        self.say(
            f"{m.name}: best {b.wall_s:.3f} s wall ({b.cpu_s:.3f} s CPU, load {b.load1:.2f}) "
            f"of [{runs}] s{' - ' + what if what else ''}"
        )
        return m

    def target(self, name: str, target: str, measured: str, met: bool | None, note: str = "") -> None:
        self.targets.append(Target(name, target, measured, met, note))

    def note(self, text: str) -> None:
        self.notes.append(text)

    def finish(self) -> int:
        print()
        print(f"{self.name}: target vs measured (load average now {load1():.2f})")
        rows = [("quantity", "target", "measured", "met")]
        for t in self.targets:
            rows.append((t.name, t.target, t.measured, {True: "yes", False: "NO", None: "-"}[t.met]))
        w = [max(len(r[i]) for r in rows) for i in range(4)]
        for j, r in enumerate(rows):
            print("  " + " | ".join(c.ljust(w[i]) for i, c in enumerate(r)))
            if j == 0:
                print("  " + "-+-".join("-" * x for x in w))
        for t in self.targets:
            if t.note:
                print(f"  note ({t.name}): {t.note}")
        for n in self.notes:
            print(f"  note: {n}")
        if self.args is not None and self.args.json is not None:
            from twin.io.atomic import atomic_write_json

            atomic_write_json(
                self.args.json,
                {
                    "benchmark": self.name,
                    "argv": sys.argv[1:],
                    "machine": self.machine,
                    "loadavg_end": load1(),
                    "measurements": [m.as_dict() for m in self.measurements],
                    "numbers": self.numbers,
                    "targets": [asdict(t) for t in self.targets],
                    "notes": self.notes,
                },
            )
            print(f"  numbers written to {self.args.json}")
        return 0


def fmt_ratio(x: float) -> str:
    return f"{x:.3g}x"


def dump_json(obj) -> str:
    return json.dumps(obj, indent=2, default=str)


def two_interpreters(b: "Bench", argv, quick_help: str):
    """Parse the options of a benchmark that compares two venvs (``--python`` twice, ``--quick``).

    Parameters
    ----------
    b : Bench
        The benchmark (its parser gets the two options).
    argv : list of str or None
        The command line.
    quick_help : str
        Help text of ``--quick``.
    """
    b.parser.add_argument(
        "--python",
        action="append",
        required=True,
        metavar="EXE",
        help="Python of a venv (give it twice; the first is the reference)",
    )
    b.parser.add_argument("--quick", action="store_true", help=quick_help)
    a = b.parse(argv)
    if len(a.python) != 2:
        b.parser.error("--python must be given exactly twice")
    return a
