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


def test_installed_versions_are_supported():
    """CI installs inside the ranges: nothing is reported."""
    assert versions.unsupported() == []


@pytest.mark.parametrize("pkg,have", [("mujoco", "4.2.0"), ("rerun-sdk", "0.47.0"), ("mujoco", "3.17.0")])
def test_an_untested_version_gets_one_clear_warning(monkeypatch, pkg, have):
    real = importlib.metadata.version
    monkeypatch.setattr(versions, "_installed_version", lambda p: have if p == pkg else real(p))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        bad = versions.warn_unsupported()
    assert [b[:2] for b in bad] == [(pkg, have)]
    msgs = [str(w.message) for w in caught if issubclass(w.category, versions.UnsupportedVersionWarning)]
    assert len(msgs) == 1
    assert pkg in msgs[0] and have in msgs[0] and versions.supported_ranges()[pkg] in msgs[0]


def test_a_fresh_interpreter_imports_twin_without_warnings():
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-W", "error::UserWarning", "-c", "import twin"], capture_output=True,
                       text=True)
    assert p.returncode == 0, p.stderr
