"""The canary: the newest releases with pyproject.toml's caps lifted, so a release that breaks
afm-twin is seen before a user meets it.

Run by ``.ci/run`` (step ``canary``) with the Python of a venv that has ``packaging``:

    .venv/bin/python .ci/canary.py REPORT_FILE

It makes a fresh venv, installs every declared requirement (core, the extras the tests use)
with its upper bound removed (``<``, ``<=``, ``==`` dropped; ``~=`` kept as its ``>=``), then
the project itself without dependencies, and lists the packages that came in beyond their
declared range. When there are any, it runs the quick imaging run and the smoke tests (but
those marked ``in_range``, which check that the versions are inside the ranges). For
each failure it names the test and, by putting each package beyond its cap back inside its
range one at a time and running the failed checks again, the package that broke it. The
report goes to REPORT_FILE and stdout. The exit status is 0 whatever broke: the canary
informs, it does not block (``.ci/run`` also runs it with ``|| true``).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
#: the extras whose requirements the canary installs besides the core ones
EXTRAS = ("imaging", "sweep", "nexus", "readers", "test")
#: the core packages the report always lists, beyond their caps or not
NAMED = ("mujoco", "rerun-sdk", "numpy", "scipy", "control")
#: one check of the canary may take this long (s) before it counts as broken
CHECK_TIMEOUT_S = 900


def declared() -> list[Requirement]:
    """The core requirements and those of :data:`EXTRAS`, the project's own extras expanded."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    name = project["name"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in EXTRAS:
        reqs += [Requirement(r) for r in project["optional-dependencies"].get(extra, [])]
    return [r for r in reqs if r.name != name]


def uncapped(req: Requirement) -> str:
    """``req`` without its upper bounds: the lower bounds and exclusions only."""
    keep = []
    for spec in req.specifier:
        if spec.operator in (">=", ">", "!="):
            keep.append(str(spec))
        elif spec.operator == "~=":
            keep.append(f">={spec.version}")
    extras = f"[{','.join(sorted(req.extras))}]" if req.extras else ""
    marker = f"; {req.marker}" if req.marker else ""
    return f"{req.name}{extras}{','.join(keep)}{marker}"


def run(cmd: list[str], log: Path, timeout_s: float = CHECK_TIMEOUT_S, env: dict | None = None) -> int:
    """Run ``cmd`` in the repository, its output appended to ``log``; the exit status (124: timed out)."""
    with open(log, "a") as f:
        f.write(f"\n$ {' '.join(cmd)}\n")
        f.flush()
        try:
            return subprocess.run(
                cmd, cwd=ROOT, stdout=f, stderr=subprocess.STDOUT, timeout=timeout_s, env=env
            ).returncode
        except subprocess.TimeoutExpired:
            f.write(f"canary: timed out after {timeout_s:.0f} s\n")
            return 124


def installed_versions(python: str) -> dict[str, str]:
    """``{normalised distribution name: version}`` in the venv of ``python``."""
    code = (
        "import importlib.metadata as md, json; "
        "print(json.dumps({d.metadata['Name']: d.version for d in md.distributions()}))"
    )
    import json

    out = subprocess.run([python, "-c", code], capture_output=True, text=True, check=True).stdout
    return {norm(k): v for k, v in json.loads(out).items()}


def norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def beyond_caps(reqs: list[Requirement], have: dict[str, str]) -> list[tuple[str, str, str]]:
    """``(package, installed, declared range)`` of the packages outside their declared range."""
    out = []
    for r in reqs:
        v = have.get(norm(r.name))
        if v is not None and r.specifier and not r.specifier.contains(Version(v), prereleases=True):
            out.append((norm(r.name), v, str(r.specifier)))
    return sorted(set(out))


def failure_lines(log: str, limit: int = 60) -> list[str]:
    """The lines of ``log`` that say what failed: pytest's ``E`` / ``FAILED`` / ``ERROR`` lines and
    the scenario's ``error:`` / ``Error`` lines (not pytest's own count line, which a CI reader
    would take for the run's)."""
    keep = re.compile(r"^(E |FAILED |ERROR |error:|\w*Error\b|canary:)")
    return [ln for ln in log.splitlines() if keep.match(ln)][-limit:]


class Checks:
    """The canary's checks in one venv: the quick imaging run and the smoke tests."""

    def __init__(self, python: str, work: Path, log: Path):
        self.python, self.work, self.log = python, work, log

    def imaging(self) -> bool:
        out = self.work / f"imaging-{len(os.listdir(self.work))}"
        return run([self.python, "scenarios/imaging.py", "--quick", "--no-progress", "--out", str(out)], self.log) == 0

    def tests(self, ids: list[str] | None = None) -> list[str]:
        """Run the smoke tests (or only ``ids``); the ids of those that failed."""
        xml = self.work / f"junit-{len(os.listdir(self.work))}.xml"
        cmd = [self.python, "-m", "pytest", "-q", "-p", "no:cacheprovider", f"--junitxml={xml}"]
        cmd += ids if ids else ["-m", "smoke and not slow and not in_range"]  # in_range: fails by design there
        code = run(cmd, self.log)
        if not xml.exists():
            return [f"pytest exited {code} before reporting"]
        failed = []
        for case in ET.parse(xml).iter("testcase"):
            if case.find("failure") is not None or case.find("error") is not None:
                path = case.get("classname", "").replace(".", "/") + ".py"
                failed.append(f"{path}::{case.get('name')}")
        return failed


def main(argv: list[str]) -> int:
    report_file = Path(argv[0]) if argv else ROOT / "canary-report.txt"
    reqs = declared()
    lines = ["canary: the newest releases with the caps of pyproject.toml lifted"]

    def say(text: str) -> None:
        lines.append(text)
        print(text, flush=True)

    with tempfile.TemporaryDirectory(prefix="afm-twin-canary-") as tmp:
        work, venv, log = Path(tmp), Path(tmp) / "venv", Path(tmp) / "canary.log"
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
        py = str(venv / "bin" / "python")
        run([py, "-m", "pip", "install", "--quiet", "--upgrade", "pip"], log)
        if (
            run([py, "-m", "pip", "install", "--quiet", *[uncapped(r) for r in reqs]], log) != 0
            or run([py, "-m", "pip", "install", "--quiet", "--no-deps", "."], log) != 0
        ):
            say("canary: could not install the uncapped set (pip's log follows)")
            lines.append(log.read_text()[-3000:])
            report_file.write_text("\n".join(lines) + "\n")
            return 0
        have = installed_versions(py)
        say("canary: installed " + ", ".join(f"{p} {have.get(p, '-')}" for p in NAMED))
        beyond = beyond_caps(reqs, have)
        if not beyond:
            say("canary: no release beyond the caps; the newest set is the one the main job tested")
            report_file.write_text("\n".join(lines) + "\n")
            return 0
        say("canary: beyond the caps: " + ", ".join(f"{p} {v} (declared {s})" for p, v, s in beyond))
        checks = Checks(py, work, log)
        imaging_ok = checks.imaging()
        failed = checks.tests()
        if imaging_ok and not failed:
            say("canary: OK, the quick imaging run and every smoke test pass on this set")
        else:
            if not imaging_ok:
                say("canary: BROKE: scenarios/imaging.py --quick")
            for t in failed:
                say(f"canary: BROKE: {t}")
            blame(checks, beyond, imaging_ok, failed, say)
            say("canary: the failures' messages, from its log:")
            lines.extend(f"  | {ln}" for ln in failure_lines(log.read_text()))
    report_file.write_text("\n".join(lines) + "\n")
    return 0


def blame(checks: Checks, beyond, imaging_ok: bool, failed: list[str], say) -> None:
    """Put each package beyond its cap back inside its range, one at a time, and run the failed
    checks again: those that pass then were broken by that package."""
    for pkg, version, spec in beyond:
        if run([checks.python, "-m", "pip", "install", "--quiet", f"{pkg}{SpecifierSet(spec)}"], checks.log) != 0:
            say(f"canary: {pkg}: could not install a version inside {spec} beside the rest")
            continue
        fixed = []
        if not imaging_ok and checks.imaging():
            fixed.append("scenarios/imaging.py --quick")
        real = [t for t in failed if "::" in t]
        if real:
            still = set(checks.tests(real))
            fixed += [t for t in real if t not in still]
        say(
            f"canary: {pkg} {version}: "
            + (
                f"broke {', '.join(fixed)} (they pass with {pkg}{spec})"
                if fixed
                else "not the cause of any failure on its own"
            )
        )
        run([checks.python, "-m", "pip", "install", "--quiet", f"{pkg}=={version}"], checks.log)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
