"""The CI canary (.ci/canary.py): caps lifted, the packages beyond them found, failures read."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def canary():
    spec = importlib.util.spec_from_file_location("canary", ROOT / ".ci" / "canary.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize(
    "declared,lifted",
    [
        ("mujoco>=4.0.1,<4.3", "mujoco>=4.0.1"),
        ("dask[distributed]>=2024.8,<2027", "dask[distributed]>=2024.8"),
        ("control~=0.10.2", "control>=0.10.2"),
        ("numpy==2.1.0", "numpy"),
        ("scipy>=1.16,!=1.16.1,<=2", "scipy!=1.16.1,>=1.16"),
    ],
)
def test_caps_are_lifted_and_floors_kept(canary, declared, lifted):
    assert Requirement(canary.uncapped(Requirement(declared))) == Requirement(lifted)


def test_every_declared_requirement_is_covered_and_the_project_itself_is_not(canary):
    names = {r.name for r in canary.declared()}
    assert {"mujoco", "rerun-sdk", "numpy", "scipy", "control", "pytest", "scikit-image"} <= names
    assert "afm-twin" not in names


def test_packages_beyond_their_caps_are_named(canary):
    reqs = [Requirement("mujoco>=4.0.1,<4.3"), Requirement("rerun-sdk>=0.47,<0.48"), Requirement("numpy>=2")]
    have = {"mujoco": "4.3.0", "rerun-sdk": "0.47.0", "numpy": "3.0.0"}
    assert canary.beyond_caps(reqs, have) == [("mujoco", "4.3.0", "<4.3,>=4.0.1")]


def test_the_report_quotes_failures_not_the_runners_count_line(canary):
    log = "\n".join(
        [
            "tests/a.py ..F",
            "E   AssertionError: 1 != 2",
            "FAILED tests/a.py::test_x - boom",
            "1 failed, 30 passed in 20.1s",
            "error: imaging.radius_um out of range",
            "ok line",
        ]
    )
    got = canary.failure_lines(log)
    assert got == [
        "E   AssertionError: 1 != 2",
        "FAILED tests/a.py::test_x - boom",
        "error: imaging.radius_um out of range",
    ]
