"""scenarios/contact.py: Hertz exponent, DMT pull-off, restitution, and the ringing table (no ringing at 5 Hz)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import run_script

ROOT = Path(__file__).resolve().parents[2]


def run_contact(out, freqs_hz):
    """The scenario with two restitutions, one adhesion, two wall angles, at the given CAV speeds."""
    p = run_script(
        ROOT / "scenarios" / "contact.py",
        "--no-progress",
        "--no-record",
        "--out",
        out,
        "--restitutions",
        "0,0.5",
        "--surface-energies",
        "0.03",
        "--wall-angles",
        "90,45",
        "--freqs-hz",
        freqs_hz,
        cwd=ROOT,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_no_ringing_at_5_hz(tmp_path):
    """At 5 Hz the tip never leaves the surface, whatever the contact (1.6 s of every-µs stepping per setting)."""
    s = run_contact(tmp_path / "contact", "5")
    assert s["complete"] is True and len(s["rows"]) == 6
    for r in s["rows"]:
        assert r["off_surface_fraction"] == 0.0 and r["max_cycles"] == 0, r["setting"]


def test_contact_scenario(tmp_path):
    out = tmp_path / "contact"
    s = run_contact(out, "120")
    assert s["complete"] is True
    assert s["hertz_exponent"] == pytest.approx(1.5, abs=0.1)
    assert s["pull_off_nN"] == pytest.approx(s["pull_off_dmt_nN"], rel=0.05)
    assert s["pull_off_dmt_nN"] == pytest.approx(4 * 3.14159265 * 30 * 0.03, rel=1e-6)
    assert s["restitution_measured"] == pytest.approx(s["restitution_parameter"], rel=0.05)
    rows = {(r["setting"], r["freq_hz"]): r for r in s["rows"]}
    # e = 0, e = 0.5, gamma = 0.03, a 45 deg wall (90 is the configured one), the second mode, e = 0.95 at
    # 0.25 us steps; at 120 Hz (5 Hz: test_no_ringing_at_5_hz, slow)
    assert len(rows) == 6
    assert rows[("wall 45 deg", 120.0)]["wall_angle_deg"] == 45.0 and rows[("e = 0", 120.0)]["wall_angle_deg"] == 90.0
    fast0, fast5 = rows[("e = 0", 120.0)], rows[("e = 0.5", 120.0)]
    assert fast0["off_surface_fraction"] > 0 and fast0["ringing_hz"] == pytest.approx(13_000, rel=0.05)
    assert fast5["cycles_above_threshold"] > fast0["cycles_above_threshold"]  # less energy lost, more arcs
    # the second mode: the energy the lever keeps in its 58 kHz in-contact mode relaunches the tip (~4x the arcs)
    two = rows[("second mode", 120.0)]
    assert two["second_mode"] is True and fast0["second_mode"] is False
    assert two["cycles_above_threshold"] > 2 * fast0["cycles_above_threshold"]
    # the default contact (air's adhesion) with the physical restitution 0.95, reachable at 0.25 us steps: the
    # impact keeps it, and the lever rings on
    fine = rows[("e = 0.95, gamma = 0.072, 0.25 µs steps", 120.0)]
    assert fine["contact_dt_us"] == 0.25 and fast0["contact_dt_us"] == 1.0 and fine["restitution"] == 0.95
    impact = {i["restitution_parameter"]: i for i in s["impacts"]}[0.95]
    assert impact["contact_dt_us"] == 0.25 and impact["restitution_measured"] == pytest.approx(0.95, rel=0.05)
    assert fine["cycles_above_threshold"] > 2 * fast5["cycles_above_threshold"]
    assert fine["ringing_hz"] == pytest.approx(13_000, rel=0.05) and fine["off_surface_fraction"] > 0.2
    assert (out / "contact.png").stat().st_size > 10_000
