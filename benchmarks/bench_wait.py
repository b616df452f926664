"""Benchmark: where the user's wait goes in the paper-size main job, timed phase by phase from outside.

The job is ``scenarios/imaging.py --freq-hz 5`` (CAV 5 Hz, 512 curves, r = 6 µm: 51.1 s simulated).
It runs as a user runs it, in a fresh process with stderr on a pipe, so every phase writes its
plain ``<phase>: started`` / ``<phase>: done in`` lines (twin.core.progress); each line is
timestamped here as it arrives. Two runs back to back: with ``--export none --no-record`` (the
least output) and with the default outputs (every export and the recording).

Targets (every figure a ratio of the same run):
- everything but the imports and the simulation (planning, truth, mapping, metrics, figures,
  exports, recording) takes at most the simulation's own time (the scanner loop and the lever
  pass);
- the first progress line appears within 1.5 s of the command's start.

The imports are the time to the first line plus the ``loading python-control`` phase (the
heavy dependency is imported lazily, where the run first needs it).

    python benchmarks/bench_wait.py
    python benchmarks/bench_wait.py --repeat 1 --freq-hz 30      # the default run instead
"""

from __future__ import annotations

import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common  # noqa: F401  (puts the source checkout on sys.path)
from _common import ROOT, Bench

SCRIPT = ROOT / "scenarios" / "imaging.py"
#: the phases that are the simulation itself (their labels start so)
SIMULATION = ("scanner closed loop", "lever + contact pass")
#: the phases that import a heavy dependency
LOADING = ("loading ",)


def timed_run(args: list[str]) -> dict:
    """One run of the job; every stderr line with its time since the command started (s)."""
    t0 = time.perf_counter()
    p = subprocess.Popen(
        [sys.executable, str(SCRIPT), *args], stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    lines = [(time.perf_counter() - t0, ln.rstrip("\n")) for ln in p.stderr]
    out = p.stdout.read()
    code = p.wait()
    total = time.perf_counter() - t0
    if code != 0:
        raise SystemExit(f"the job failed ({code}): {lines[-3:]}")
    return {"lines": lines, "total_s": total, "summary_line": out.strip()}


def phases(lines) -> dict[str, float]:
    """Each phase's wall time (s), from its ``started`` line to its ``done`` line, as seen from outside."""
    start, walls = {}, {}
    for t, ln in lines:
        m = re.match(r"^(.*?): (started|done in)", ln)  # a label may hold ": " itself ("recording: ...")
        if m is None:
            continue
        name, what = m.groups()
        if what == "started":
            start[name] = t
        elif name in start:
            walls[name] = walls.get(name, 0.0) + t - start.pop(name)
    return walls


def breakdown(run: dict) -> dict:
    walls = phases(run["lines"])
    first = run["lines"][0][0] if run["lines"] else run["total_s"]
    sim = sum(v for k, v in walls.items() if k.startswith(SIMULATION))
    imports = first + sum(v for k, v in walls.items() if k.startswith(LOADING))
    rest = run["total_s"] - imports - sim
    return {
        "first_line_s": first,
        "imports_s": imports,
        "simulation_s": sim,
        "rest_s": rest,
        "rest_over_simulation": rest / sim if sim > 0 else float("nan"),
        "total_s": run["total_s"],
        "phases_s": walls,
    }


def main(argv=None) -> int:
    b = Bench("bench_wait", __doc__)
    b.parser.add_argument("--freq-hz", type=float, default=5.0, help="CAV frequency (default 5: the paper-size job)")
    a = b.parse(argv)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, extra in (("no outputs", ["--export", "none", "--no-record"]), ("all outputs", [])):
            best = None
            for k in range(a.repeat):
                r = breakdown(timed_run(["--freq-hz", f"{a.freq_hz:g}", "--out", f"{tmp}/{label[:2]}{k}", *extra]))
                best = r if best is None or r["total_s"] < best["total_s"] else best
            results[label] = best
            ph = ", ".join(f"{k} {v:.2f}" for k, v in best["phases_s"].items())
            b.say(
                f"{label}: total {best['total_s']:.2f} s = imports {best['imports_s']:.2f} + simulation "
                f"{best['simulation_s']:.2f} + the rest {best['rest_s']:.2f} s (first line at "
                f"{best['first_line_s']:.2f} s); phases: {ph}"
            )
    for label, r in results.items():
        b.target(
            f"rest / simulation ({label})", "<= 1", f"{r['rest_over_simulation']:.2f}", r["rest_over_simulation"] <= 1.0
        )
    first = max(r["first_line_s"] for r in results.values())
    b.target("first progress line", "<= 1.5 s", f"{first:.2f} s", first <= 1.5)
    b.numbers.update({"freq_hz": a.freq_hz, "runs": results})
    return b.finish()


if __name__ == "__main__":
    raise SystemExit(main())
