"""Every parameter carries its own provenance: the y axis does not borrow the x axis' (its values
differ), and no two different values share a provenance that names an axis."""

from __future__ import annotations

import re
from collections import defaultdict

import pytest

from controllers.loops import LoopConfig
from twin.core.config import describe
from twin.core.parameters import StageConfig

NAMES_AN_AXIS = re.compile(r"\b([xyz])\b(?: axis|:| resonance| damping| DC)")


@pytest.mark.parametrize("cfg, prefix", [(StageConfig(), ""), (LoopConfig(), "controller.")])
def test_no_two_different_values_share_a_provenance_naming_an_axis(cfg, prefix):
    by_text = defaultdict(set)  # (the parameter's own name, provenance) -> its values on every axis
    for row in describe(cfg, prefix):
        if NAMES_AN_AXIS.search(row["provenance"]):
            by_text[(row["name"].rsplit(".", 1)[-1], row["provenance"])].add(repr(row["value"]))
    shared = {key: values for key, values in by_text.items() if len(values) > 1}
    assert not shared, shared


@pytest.mark.parametrize("cfg, section", [(StageConfig(), "scanner.y."), (LoopConfig(), "controller.y.")])
def test_the_y_axis_names_itself(cfg, section):
    rows = [
        r
        for r in describe(cfg, "controller." if section.startswith("controller") else "")
        if r["name"].startswith(section)
    ]
    assert rows
    for r in rows:
        axes = set(NAMES_AN_AXIS.findall(r["provenance"]))
        assert "x" not in axes, (r["name"], r["provenance"])


def test_the_y_resonance_is_marked_as_the_paper_gives_it():
    rows = {r["name"]: r for r in describe(StageConfig())}
    assert rows["scanner.y.f_n_hz"]["value"] == 578.0 and rows["scanner.y.f_n_hz"]["confidence"] == "sure"
    assert "578" in rows["scanner.y.f_n_hz"]["provenance"]
    assert rows["scanner.x.f_n_hz"]["provenance"] != rows["scanner.y.f_n_hz"]["provenance"]
