"""Dependency ranges: declared once (pyproject.toml), checked at import."""

from __future__ import annotations

import importlib.metadata
import warnings

import pytest

from twin.core import versions

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)


def test_ranges_come_from_the_declaration_and_cap_the_fast_movers():
    r = versions.supported_ranges()
    for pkg in ("mujoco", "rerun-sdk"):
        assert "<" in r[pkg] and ">=" in r[pkg], (pkg, r[pkg])


@pytest.mark.in_range
def test_installed_versions_are_supported():
    """CI installs inside the ranges: nothing is reported."""
    assert versions.unsupported() == []


def _pretend(monkeypatch, installed: dict[str, str]):
    """Make ``versions`` see ``installed`` versions for some packages, the real ones for the rest."""
    real = importlib.metadata.version
    monkeypatch.setattr(versions, "_installed_version", lambda p: installed.get(p) or real(p))
    monkeypatch.setattr(versions, "_WARNED", False)


@pytest.mark.parametrize(
    "pkg,have", [("mujoco", "4.3.0"), ("rerun-sdk", "0.48.0"), ("mujoco", "3.17.0"), ("control", "0.11.0")]
)
def test_an_untested_version_gets_one_clear_warning(monkeypatch, pkg, have):
    _pretend(monkeypatch, {pkg: have})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        bad = versions.warn_unsupported()
    assert (pkg, have) in [b[:2] for b in bad]  # (others only where the installed set is itself beyond its caps)
    msgs = [str(w.message) for w in caught if issubclass(w.category, versions.UnsupportedVersionWarning)]
    assert len(msgs) == 1
    assert f"{pkg} {have} (tested: {pkg}{versions.supported_ranges()[pkg]})" in msgs[0], msgs[0]


def test_one_warning_per_process_names_every_package(monkeypatch):
    _pretend(monkeypatch, {"mujoco": "4.3.0", "mujoco-core": "4.3.0", "rerun-sdk": "0.48.0"})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first = versions.warn_unsupported()
        again = versions.warn_unsupported()
    msgs = [str(w.message) for w in caught if issubclass(w.category, versions.UnsupportedVersionWarning)]
    assert len(msgs) == 1, msgs
    assert all(
        f"{p} {v}" in msgs[0] for p, v in (("mujoco", "4.3.0"), ("mujoco-core", "4.3.0"), ("rerun-sdk", "0.48.0"))
    ), msgs[0]
    assert first == again and len(first) == 3, "a second call reports the same, silently"


def test_the_warning_can_be_filtered_like_any_warning(tmp_path):
    """A user silences it through the warnings machinery (-W / PYTHONWARNINGS / filterwarnings)."""
    import subprocess
    import sys

    code = (
        "import warnings, importlib.metadata as md\n"
        "real = md.version\n"
        "md.version = lambda p: '4.3.0' if p == 'mujoco' else real(p)\n"
        "import twin\n"
    )
    loud = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert loud.returncode == 0 and "UnsupportedVersionWarning" in loud.stderr and "mujoco 4.3.0" in loud.stderr
    assert len([ln for ln in loud.stderr.splitlines() if "UnsupportedVersionWarning" in ln]) == 1, loud.stderr
    quiet = subprocess.run(
        [sys.executable, "-W", "ignore:afm-twin is not tested", "-c", code], capture_output=True, text=True
    )
    assert quiet.returncode == 0 and quiet.stderr == "", quiet.stderr


@pytest.mark.in_range
def test_a_fresh_interpreter_imports_twin_without_warnings():
    import subprocess
    import sys

    p = subprocess.run(
        [sys.executable, "-W", "error::UserWarning", "-c", "import twin"], capture_output=True, text=True
    )
    assert p.returncode == 0, p.stderr


def test_a_run_records_the_versions_it_was_made_with(tmp_path):
    import importlib.metadata as md
    import json
    import platform
    import subprocess
    import sys
    from pathlib import Path

    from twin.core.versions import run_versions

    v = run_versions()
    assert list(v) == ["afm-twin", "python", "mujoco", "rerun-sdk", "numpy", "scipy", "control"]
    assert v["python"] == platform.python_version() and v["mujoco"] == md.version("mujoco")
    root = Path(__file__).resolve().parents[2]
    r = subprocess.run(
        [
            sys.executable,
            str(root / "scenarios" / "spiral_vs_raster.py"),
            "--quick",
            "--no-record",
            "--no-progress",
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["versions"] == v
