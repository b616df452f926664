"""scenarios/piezo.py --quick: the loops, creep, the open- and closed-loop images under voltage and
charge drive, the compensation and the drift, against the sources' numbers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import run_script, the_error_line

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scenarios" / "piezo.py"


@pytest.fixture(scope="module")
def summary(tmp_path_factory):
    out = tmp_path_factory.mktemp("piezo")
    r = run_script(SCRIPT, "--quick", "--curves", "16", "--no-record", "--no-progress", "--out", out)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (out / "loops.png").stat().st_size > 10_000
    return json.loads((out / "summary.json").read_text())


def _rows(summary, experiment):
    return [r for r in summary["rows"] if r["experiment"] == experiment]


def test_loops_have_the_sourced_widths(summary):
    v, c = summary["loop_width_percent"]["voltage"], summary["loop_width_percent"]["charge"]
    assert 10.0 <= v <= 15.0  # Physik Instrumente: 10-15 % at large signal; Fleming 2010: up to 14 %
    assert 0 < c <= 0.1 * v  # charge drive: at least 90 % less (paper Sec. III)
    v12, c12 = summary["loop_width_percent_at_12"]["voltage"], summary["loop_width_percent_at_12"]["charge"]
    assert 0 < v12 < v and 0 < c12 < c  # minor loops are narrower (Rayleigh)
    assert c12 <= 0.1 * v12


def test_creep_follows_the_log_law_open_loop_and_the_integrator_removes_it(summary):
    assert 0 < summary["creep_percent_per_decade"] <= 10
    assert summary["creep_percent_per_decade"] == pytest.approx(1.0, rel=0.05)  # the configured gamma = 0.01
    (b,) = _rows(summary, "b")
    assert b["open_loop_creep_nm"] > 30  # 6 µm x 1 %/decade over 1 s -> 10 s
    assert abs(b["closed_loop_creep_nm"]) < 0.02 * b["open_loop_creep_nm"]


def test_open_loop_images_voltage_worse_than_charge_and_the_compensation_recovers(summary):
    """At 5 and 30 Hz, where the open loop's error is the hysteresis' more than the tube's dynamics
    (at 90 Hz on a 16-curve image the dynamics' error dominates and the order varies)."""
    rows = [r for r in _rows(summary, "c") if r["coupling_db"] == -30.0]  # the default coupling
    for f in (5.0, 30.0):
        by = {(r["drive"], r["compensation"]): r["height_rms_error_nm"] for r in rows if r["freq_hz"] == f}
        assert by[("voltage", "none")] > by[("charge", "none")], (f, by)
        assert by[("voltage", "hysteresis")] <= 1.25 * by[("charge", "none")], (f, by)


@pytest.mark.parametrize("freq_hz", [5.0, 30.0])
def test_open_loop_hysteresis_alone_makes_the_voltage_drives_image_30_percent_worse(freq_hz):
    """Without the x-y coupling (a static shear of the open-loop image as large as the hysteresis'
    distortion, which at -30 dB partly adds to it and partly cancels it) the voltage drive's image
    error is at least 1.3x the charge drive's (128-curve images: 1.7-1.9x measured; 16 curves, as
    the quick run, are too coarse: their pixels' own error is most of it)."""
    import importlib.util

    from twin.core.config import apply_overrides
    from twin.core.parameters import StageConfig
    from twin.imaging import ImagingConfig

    spec = importlib.util.spec_from_file_location("piezo_scenario", SCRIPT)
    scenario = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scenario)
    s = ImagingConfig(mode="cav", freq_hz=freq_hz, curves=128, closed_loop=False)
    rms = {}
    for drive in ("charge", "voltage"):
        cfg = apply_overrides(StageConfig(), {"scanner.drive": drive, "scanner.coupling_db": scenario.NO_COUPLING_DB})
        rms[drive] = scenario.image_row(cfg, s, False, "c")["height_rms_error_nm"]
    assert rms["voltage"] >= 1.3 * rms["charge"], rms


def test_the_no_coupling_rows_are_there(summary):
    rows = [r for r in _rows(summary, "c") if r["coupling_db"] == -200.0]
    assert {(r["freq_hz"], r["drive"]) for r in rows} == {
        (f, d) for f in (5.0, 30.0, 90.0) for d in ("charge", "voltage")
    }


def test_raster_trace_retrace_offset_open_loop_is_the_hysteresis_closed_loop_removes_it(summary):
    open_, closed = (next(r for r in _rows(summary, "d") if r["closed_loop"] is c) for c in (False, True))
    assert abs(open_["trace_retrace_offset_nm"]) > 10 * abs(open_["linear_tube_offset_nm"])
    hyst = abs(closed["trace_retrace_offset_nm"] - closed["linear_tube_offset_nm"])
    assert hyst < 0.1 * abs(open_["trace_retrace_offset_nm"])


def test_closed_loop_images_under_voltage_drive_within_15_percent_of_the_linear_tube(summary):
    rows = _rows(summary, "e")
    for f in (5.0, 30.0):
        by = {r["drive"]: r["height_rms_error_nm"] for r in rows if r["freq_hz"] == f}
        assert by["voltage"] <= 1.15 * by["linear"], (f, by)


def test_drift_row_and_key(summary):
    assert summary["drift_nm_per_min"] > 0
    assert len(_rows(summary, "f")) == 2


@pytest.mark.parametrize(
    "args,fragment",
    [
        (["--set", "scanner.drive=volts"], "did you mean 'voltage'"),
        (["--set", "scanner.creep_gamma_per_decade=0.5"], "scanner.creep_gamma_per_decade must be in [0, 0.1]"),
    ],
)
def test_bad_input_is_refused_before_anything_runs(tmp_path, args, fragment):
    r = run_script(SCRIPT, "--quick", "--no-record", "--out", tmp_path / "o", *args)
    assert r.returncode == 2 and fragment in the_error_line(r.stderr), r.stderr
