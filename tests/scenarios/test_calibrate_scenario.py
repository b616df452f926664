"""scenarios/calibrate.py on the example record (examples/stage_record.csv), end to end."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from conftest import run_script

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scenarios" / "calibrate.py"
RECORD = ROOT / "examples" / "stage_record.csv"
sys.path.insert(0, str(ROOT / "examples"))
from make_quasi_static_record import LAB_PIEZO  # noqa: E402  the example's true piezo
from make_stage_record import LAB_STAGE  # noqa: E402  the example's true values


def _run(*args):
    return run_script(SCRIPT, *args)


@pytest.fixture(scope="module")
def example_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("calibrate") / "ex"
    r = _run("--record", str(RECORD), "--set", "ident.resolution_hz=1", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    return out, r


def test_example_record_is_calibrated(example_run):
    out, r = example_run
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1 and "calibrated.toml" in lines[0]
    assert "not identified: hysteresis, creep" in lines[0]
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is True and s["not_calibrated"] == []
    assert set(s["not_identified"]) == {"hysteresis", "creep"} and s["hysteresis_loop_width_percent"] == {}
    cal = s["calibrated"]
    for ax in ("x", "y"):
        for name, tol in (("f_n_hz", 0.002), ("zeta", 0.05), ("gain_um_per_v", 0.01)):
            key = f"scanner.{ax}.{name}"
            assert abs(cal[key] / LAB_STAGE[key] - 1) < tol, (key, cal[key])
            assert s["provenance"][key].startswith(f"calibrated from {RECORD}")
        v = s[ax]["verification"]
        assert v["max_mag_db_to_check"] < 1.5 and v["max_phase_deg_to_check"] < 10, v  # a 2.6 s record: noisy
    assert cal["physics.fs_hz"] == 5000.0 and cal["physics.scanner_substeps"] == 3
    assert abs(cal["scanner.coupling_db"] - LAB_STAGE["scanner.coupling_db"]) < 1.0
    assert abs(cal["sensor.noise_nm_rms"] / LAB_STAGE["sensor.noise_nm_rms"] - 1) < 0.2
    for f in ("bode.png", "calibrated.toml", "recording.rrd"):
        assert (out / f).is_file(), f


def test_calibrated_toml_runs_a_scenario(example_run, tmp_path):
    out, _ = example_run
    r = run_script(
        ROOT / "scenarios" / "identify.py",
        "--quick",
        "--no-record",
        "--no-progress",
        "--config",
        out / "calibrated.toml",
        "--set",
        "ident.band_hi_hz=2000",
        "--out",
        tmp_path / "id",
    )
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "id" / "summary.json").read_text())
    assert s["config"]["physics"]["fs_hz"] == 5000.0
    assert abs(s["x"]["f_n_hz"] / LAB_STAGE["scanner.x.f_n_hz"] - 1) < 0.003


def test_bad_record_is_refused_before_anything(tmp_path):
    bad = tmp_path / "bad.csv"
    lines = RECORD.read_text().splitlines()
    lines[500] = ",".join(lines[500].split(",")[:3] + ["nan", "0"])
    bad.write_text("\n".join(lines) + "\n")
    r = _run("--record", str(bad), "--out", str(tmp_path / "o"), "--no-progress")
    assert r.returncode == 2
    assert f"record {bad}: sensor_x_um has 1 non-finite values (NaN or inf), the first at sample 499" in r.stderr
    assert not (tmp_path / "o").exists()  # refused before it started: no run folder


def test_recording_has_the_record_and_the_bode_data(example_run):
    from twin.io.rerun.readback import entity_rows

    out, _ = example_run
    rows = entity_rows(out / "recording.rrd")
    for path in ("record/drive/x", "record/sensor/y", "frf/x/magnitude_db", "frf/y/phase_deg", "frf/x/coherence"):
        assert any(p.startswith(path) for p in rows), (path, sorted(rows))
    assert [v for p, v in rows.items() if p.startswith("record/drive/x")][0] == 10_001  # 2 s at 5 kHz, + 1


def test_quasi_static_example_gives_the_loop_and_the_creep(tmp_path):
    import make_quasi_static_record

    qs = make_quasi_static_record.main(tmp_path / "qs.csv")
    out = tmp_path / "cal"
    r = _run(
        "--record",
        str(RECORD),
        "--record",
        str(qs),
        "--set",
        "ident.resolution_hz=1",
        "--set",
        "scanner.drive=voltage",
        "--out",
        str(out),
        "--no-progress",
        "--no-record",
    )
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is True and s["not_identified"] == {} and s["quasi_static_records"] == [str(qs)]
    for ax in ("x", "y"):
        loop = s["hysteresis_loop_width_percent"][ax]
        assert loop["record"] > 1 and abs(loop["twin"] / loop["record"] - 1) < 0.10, loop
        assert abs(s["creep_gamma_per_decade"][ax] / LAB_PIEZO["scanner.creep_gamma_per_decade"] - 1) < 0.05
    cal = s["calibrated"]
    assert cal["scanner.drive"] == "voltage" and cal["scanner.hysteresis"] is True
    assert abs(cal["scanner.hysteresis_voltage_percent"] / LAB_PIEZO["scanner.hysteresis_voltage_percent"] - 1) < 0.05
    assert (out / "loops.png").is_file()
    toml = (out / "calibrated.toml").read_text()
    assert "hysteresis_voltage_percent = " in toml and "creep_gamma_per_decade = " in toml


def test_asking_for_hysteresis_without_a_quasi_static_record_is_refused(tmp_path):
    r = _run(
        "--record",
        str(RECORD),
        "--set",
        "calib.quasi_static=required",
        "--out",
        str(tmp_path / "o"),
        "--no-progress",
        "--no-record",
    )
    assert r.returncode == 2
    assert "calib.quasi_static = required, but hysteresis cannot be identified: no quasi-static record" in r.stderr
    assert not (tmp_path / "o" / "calibrated.toml").exists()
