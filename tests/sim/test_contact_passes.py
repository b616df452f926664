"""The lever passes under the contact-mechanics options: the event-driven and quasi-static
passes keep their self-checks with less damping and with adhesion; auto steps a contact that never rests densely."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from twin.core.config import apply_overrides
from twin.core.parameters import StageConfig
from twin.model.stage import Stage
from twin.sim.lever import lever_pass


def _run(cfg, u, stepping):
    start = Stage(cfg, "scanner")._static_position(u[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return lever_pass(cfg, u, start_xy_um=start, stepping=stepping)


@pytest.mark.parametrize(
    "changes", [{"contact.restitution": 0.3}, {"contact.surface_energy_j_per_m2": 0.072}, {"contact.law": "hertz"}]
)
def test_events_equal_dense_under_the_contact_options(spiral_drive, changes):
    """Less damping: the windows run until the lever rests (longer); adhesion: the rest states hold it."""
    cfg = apply_overrides(StageConfig(), changes)
    u = spiral_drive(0.12, 30.0, 1.0, 2.6)
    dense, events = _run(cfg, u, "dense"), _run(cfg, u, "events")
    assert events.stepping == "events"
    d = events.deflection_nm - dense.deflection_nm
    assert np.sqrt(np.mean(d**2)) < 0.01 and np.max(np.abs(d)) < 0.5


def test_auto_with_adhesion_keeps_its_check(spiral_drive):
    cfg = apply_overrides(StageConfig(), {"contact.surface_energy_j_per_m2": 0.072})
    u = spiral_drive(0.12, 30.0, 1.0, 2.6)
    auto, dense = _run(cfg, u, "auto"), _run(cfg, u, "dense")
    assert auto.stepping in ("quasi-static", "events")
    d = auto.deflection_nm - dense.deflection_nm
    assert np.sqrt(np.mean(d**2)) < 0.05  # the quasi-static pass's own bar (imaging.quasi_static_rms_nm)


def _auto_with_warning(changes, u, match):
    """``lever_pass(stepping="auto")`` under ``changes``, which must warn with ``match``."""
    cfg = apply_overrides(StageConfig(), changes)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the chatter warning of the stage itself
        Stage(cfg, scene="lever")
    start = Stage(cfg, "scanner")._static_position(u[0])
    with pytest.warns(RuntimeWarning, match=match):
        return lever_pass(cfg, u, start_xy_um=start, stepping="auto")


def test_auto_steps_a_chattering_contact_densely(spiral_drive):
    res = _auto_with_warning(
        {"contact.restitution": 0.9},
        spiral_drive(0.02, 30.0, 1.0, 1.2),
        r"stepping every physics step \(1 µs\) instead",
    )
    assert res.stepping == "dense" and res.complete


def test_auto_steps_a_rarely_resting_lever_densely(spiral_drive):
    """A restitution from the physical range (0.95, reachable at 0.25 µs steps) with air's adhesion: the tip rests
    between edges, but after up-steps it rings for tens of arcs, so the event windows extend and merge until they
    would step the scan several times over (3.8x on this drive); auto gives up on them and steps every step."""
    u = spiral_drive(0.02, 120.0, 4.0, 6.0)
    res = _auto_with_warning(
        {"contact.restitution": 0.95, "physics.contact_dt_us": 0.25, "contact.surface_energy_j_per_m2": 0.072},
        u,
        r"rests too rarely.*stepping every physics step \(0.25 µs\)",
    )
    assert res.stepping == "dense" and res.complete and len(res.deflection_nm) == len(u)
