"""Constant-force imaging end to end: the summary keys, the Gwyddion channels, the Rerun entities;
the scenario that compares it with constant height; both tiers agree."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import run_script

ROOT = Path(__file__).resolve().parents[2]


def _scenario(name, out, *args):
    p = run_script(ROOT / "scenarios" / f"{name}.py", "--quick", "--no-progress", "--out", out, *args, cwd=ROOT)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def cf_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cf")
    return out, _scenario("imaging", out, "--feedback", "constant-force")


def test_constant_force_summary(cf_run):
    _, s = cf_run
    assert s["complete"] is True and s["feedback"] == "constant-force" and s["image_signal"] == "height"
    assert s["step_height_nm"] == pytest.approx(20.0, abs=1.0)
    assert s["period_um"] == pytest.approx(3.0, abs=0.1)
    assert 0 < s["error_rms_nm"] < 0.1 * 20.0
    z = s["z_loop"]
    assert z["gm_db"] >= 6.0 - 1e-3 and z["pm_deg"] >= 45.0 and z["setpoint_nm"] == 20.0
    assert s["run_info"]["lever_stepping_used"] == "constant-force events"
    assert s["z_saturated_fraction"] == 0.0  # 20 nm of z against a 10 µm range


def test_constant_force_exports_and_recording(cf_run):
    out, _ = cf_run
    import gwyfile

    obj = gwyfile.load(str(out / "image.gwy"))
    titles = {obj[k] for k in obj if k.endswith("/data/title")}
    assert {
        "Height (planned positions)",
        "Height (measured positions)",
        "Error (deflection - set-point)",
        "Truth (tip-convolved)",
    } <= titles
    from twin.io.rerun.readback import entity_rows, read_recording

    scalars = read_recording(out / "recording.rrd")
    for path in ("scanner/true/z", "probe/error"):
        assert path in scalars and len(scalars[path]["values"]) > 1000, path
    z = scalars["scanner/true/z"]["values"]
    assert np.ptp(z) == pytest.approx(20.0, abs=2.0)  # nm: the loop lifts the tip over the 20 nm steps
    assert entity_rows(out / "recording.rrd").get("image/height", 0) >= 1  # the live height image
    static = entity_rows(out / "recording.rrd", static=True)
    assert static.get("image/error", 0) >= 1 and static.get("image/height", 0) >= 1


def _quick_image(out, *args):
    """The quick imaging scenario without a recording, into ``out``, with ``args``."""
    return run_script(ROOT / "scenarios" / "imaging.py", "--quick", "--no-record", "--out", out, *args, cwd=ROOT)


def test_constant_force_needs_its_flag_for_a_z_controller(tmp_path):
    p = _quick_image(tmp_path / "x", "--z-controller", "examples/z_controller.py:make")
    assert p.returncode != 0 and "--feedback constant-force" in p.stderr


def test_refused_bandwidth_stops_before_any_scan(tmp_path):
    p = _quick_image(tmp_path / "x", "--feedback", "constant-force", "--set", "z.bandwidth_hz=9000")
    assert p.returncode != 0 and "z.bandwidth_hz = 9000 Hz breaks" in p.stderr
    assert not (tmp_path / "x" / "image.gwy").exists()


def test_constant_force_scenario_rows(tmp_path):
    s = _scenario("constant_force", tmp_path / "cfs", "--freqs-hz", "5,30", "--z-bandwidth-hz", "0,300", "--no-record")
    rows = s["rows"]
    assert len(rows) == 6 and s["complete"] is True
    ch = {r["freq_hz"]: r for r in rows if r["feedback"] == "constant-height"}
    cf = {(r["freq_hz"], r["z_bandwidth_setting_hz"]): r for r in rows if r["feedback"] == "constant-force"}
    for r in rows:
        assert r["step_height_nm"] == pytest.approx(20.0, abs=1.0)
        assert r["peak_force_nN"] > 0
    # the error image grows with speed and with a slower loop; the edges round off with it
    assert cf[(5.0, 0.0)]["error_rms_nm"] < cf[(30.0, 0.0)]["error_rms_nm"]
    assert cf[(5.0, 0.0)]["error_rms_nm"] < cf[(5.0, 300.0)]["error_rms_nm"] < cf[(30.0, 300.0)]["error_rms_nm"]
    assert cf[(5.0, 0.0)]["error_rms_nm"] < 0.1 * ch[5.0]["step_height_nm"]
    assert cf[(30.0, 300.0)]["rise_distance_nm"] > cf[(30.0, 0.0)]["rise_distance_nm"] > ch[30.0]["rise_distance_nm"]
    # the rise follows the loop's bandwidth: within a factor 2 of the first-order 0.35 / f_bw
    slow = cf[(30.0, 300.0)]
    assert 0.5 < slow["rise_time_us"] / slow["predicted_rise_us"] < 2.0
    assert (tmp_path / "cfs" / "constant_force.png").stat().st_size > 10_000
    assert (tmp_path / "cfs" / "constant_force_rows.png").stat().st_size > 10_000


def test_fast_and_full_tiers_agree_at_constant_force():
    from controllers.loops import LoopConfig
    from twin.core.parameters import StageConfig
    from twin.imaging import ImagingConfig, run_scan

    cfg = StageConfig()
    out = {}
    for tier in ("fast", "full"):
        s = ImagingConfig(curves=8, radius_um=1.5, freq_hz=30.0, feedback="constant-force", tier=tier)
        _, _, acq, _ = run_scan(cfg, LoopConfig(), s, show_progress=False)
        out[tier] = acq
    a, b = out["fast"], out["full"]
    assert len(a.t_s) == len(b.t_s)
    assert (
        np.sqrt(np.mean((a.height_nm - b.height_nm) ** 2)) < 0.05
    )  # nm: RK4 x/y vs implicitfast, as at constant height


def test_failing_z_controller_leaves_flagged_partial_outputs(tmp_path):
    """A user z controller that returns NaN after 2000 ticks: exit 3, summary complete false, the image of the prefix."""
    zc = tmp_path / "zbad.py"
    zc.write_text(
        "class Bad:\n    def reset_steady(self, u):\n        self.u, self.k = u, 0\n"
        "    def step(self, e):\n        self.k += 1\n        self.u -= 0.05 * e\n"
        "        return float('nan') if self.k > 2000 else self.u\n"
        "def make(cfg, z, fs):\n    return Bad()\n"
    )
    out = tmp_path / "run"
    p = _quick_image(out, "--no-progress", "--feedback", "constant-force", "--z-controller", f"{zc}:make")
    assert p.returncode == 3, p.stderr[-2000:]
    assert "non-finite voltage" in p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and s["feedback"] == "constant-force"
    assert (out / "image.gwy").exists() and s["samples"] >= 1900  # the prefix before the failure, imaged
