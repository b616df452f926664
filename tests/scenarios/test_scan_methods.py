"""The scan-method bench: matched scans, every pattern's slow-scan image of TGQ1, the
internal model's CAV target on the MuJoCo twin, and scenarios/scan_methods.py end to end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from controllers.loops import LoopConfig
from twin.core.errors import ConfigError
from twin.core.parameters import StageConfig
from twin.imaging.comparison import METHODS, ROW_KEYS, BenchConfig, matched_scan, run_method
from twin.imaging.stages import plan_trajectory

from conftest import run_script, the_error_line

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scenarios" / "scan_methods.py"
FS = 20_000.0


def test_matched_scans_share_the_frame_time_and_the_common_square():
    b = BenchConfig()
    assert b.square_side_um == pytest.approx(6 * math.sqrt(2))
    assert b.square_lines == 362 and b.pixel_pitch_um >= 12 / 511  # no coarser than the paper's spiral pitch
    t = b.frame_times_s()
    assert t[0] == pytest.approx(51.1) and t[3] == pytest.approx(511 / 360)  # CAV 5 Hz and 180 Hz frames
    for m in METHODS:
        s = matched_scan(m, b, 2.0)
        tr = plan_trajectory(s, 100_000.0)
        assert tr.t_total_s == pytest.approx(2.0, rel=1e-12), m  # the closed-form scan time is the frame time
        half = b.square_side_um / 2
        assert tr.radius_um == pytest.approx(half if tr.region == "square" else b.radius_um), m
        assert tr.pixel_pitch_um <= b.pixel_pitch_um * (1 + 1e-9), m  # at least the common resolution
    with pytest.raises(ConfigError, match="bench.methods must be taken from"):
        BenchConfig(methods=["spiral"]).validate()


@pytest.fixture(scope="module")
def slow_rows():
    """Every method with PPF + integral at the CAV 5 Hz frame time, 6 µm, 128 curves (12.7 s)."""
    b = BenchConfig(curves=128, cav_freqs_hz=[5.0])
    cfg, loop = StageConfig(), LoopConfig()
    return {m: run_method(cfg, loop, b, m, "ppf+i", b.frame_times_s()[0]).row for m in METHODS}


@pytest.mark.parametrize("method", METHODS)
def test_every_pattern_images_tgq1_at_a_slow_frame_time(slow_rows, method):
    r = slow_rows[method]
    assert r["status"] == "ok", r["status"]
    assert 19.0 <= r["step_height_nm"] <= 21.0
    assert abs(r["period_um"] - 3.00) <= 0.03
    assert r["coverage"] >= 0.99
    assert set(ROW_KEYS) <= set(r)


def test_internal_model_cav_target_on_the_mujoco_twin():
    """CAV at 1131 rad/s, r = 6 µm, 512 curves, feedback only: E_rms <= 0.3 % of 12 µm with
    GM >= 6 dB and PM >= 45 deg (the scanner loop through MuJoCo; no lever pass needed)."""
    from controllers.custom import StateSpaceController
    from controllers.internal_model import design_internal_model
    from twin.imaging import ImagingConfig, plan_scan, run_scanner_loop, scanner_runner
    from twin.model.lti import StagePlant
    from twin.scan.tracking import tracking_error_rms_nm

    cfg, loop = StageConfig(), LoopConfig()
    s = ImagingConfig(mode="cav", freq_hz=1131.0 / (2 * math.pi), shaping="none")
    tr = plan_trajectory(s, FS)
    d = design_internal_model(StagePlant.from_stage_config(cfg), loop, tr.reference_hz, FS)
    assert min(d.x.gm_db, d.y.gm_db) >= 6.0 and min(d.x.pm_deg, d.y.pm_deg) >= 45.0
    plan = plan_scan(cfg, loop, s, StateSpaceController(d.ss, FS, "internal-model"))
    run = run_scanner_loop(plan, scanner_runner(plan))
    assert run.method == "linear", run.method_note  # solved and verified through MuJoCo
    e = tracking_error_rms_nm(np.asarray(run.ref_um, float), np.asarray(run.sensor_um, float))
    assert e <= 0.003 * 12_000.0


def test_scenario_quick(tmp_path):
    out = tmp_path / "q"
    r = run_script(
        SCRIPT, "--quick", "--methods", "cav,lissajous,raster", "--cav-freqs-hz", "180", "--out", out, "--no-progress"
    )
    assert r.returncode == 0, r.stderr
    d = json.loads((out / "summary.json").read_text())
    assert d["complete"] is True and d["square_lines"] == 45
    rows = d["rows"]
    assert len(rows) == 3 + 2  # ppf+i for 3 methods, imc for cav and lissajous (the slow frame: the next test)
    for row in rows:
        assert set(ROW_KEYS) <= set(row) and row["status"] == "ok", row
    assert {(r["method"], r["controller"]) for r in rows} >= {("cav", "imc"), ("lissajous", "imc")}
    for name in ("quality_vs_frame_time.png", "images.png", "recording.rrd"):
        assert (out / name).stat().st_size > 1000
    assert "best image" in r.stdout and d["best_per_frame_time"]
    # one run per prefix, in the imaging scenario's layout (its own tab in the viewer)
    from twin.io.rerun.readback import read_recording

    rec = read_recording(out / "recording.rrd")
    prefixes = {p.split("/scanner/")[0] for p in rec if "/scanner/" in p}
    assert len(prefixes) == len(rows)
    for pre in prefixes:
        assert {f"{pre}/scanner/reference/x", f"{pre}/scanner/sensor/y", f"{pre}/probe/deflection"} <= set(rec)


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--methods", "spiral"], "bench.methods must be taken from"),
        (["--cav-freqs-hz", "5,x"], "--cav-freqs-hz must be comma-separated numbers"),
        (["--set", "bench.lead_in_s=-1"], "bench.lead_in_s must be in [0, 5] s"),
        (["--reconstruction", "cubic"], "bench.reconstruction must be one of nearest, linear"),
    ],
)
def test_bad_input(tmp_path, args, fragment):
    r = run_script(SCRIPT, "--quick", "--out", tmp_path / "bad", *args)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert fragment in the_error_line(r.stderr), r.stderr


def test_a_pattern_that_leaves_the_sample_is_refused_before_it_runs():
    """A cycloid's circle reaches r_c beyond its square: radius 8 µm reaches 12 µm, past TGQ1's
    10.5 µm half-width (imaging.radius_um alone would pass)."""
    from twin.imaging import ImagingConfig, plan_scan

    s = ImagingConfig(mode="cycloid", radius_um=8.0, pattern_params={"frame_time_s": 10.0})
    with pytest.raises(ConfigError, match=r"the cycloid pattern reaches 12.000 µm from the centre, beyond the sample"):
        plan_scan(StageConfig(), LoopConfig(), s)
