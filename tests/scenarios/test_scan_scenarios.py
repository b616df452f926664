"""scenarios/spiral_vs_raster.py and scenarios/mapping.py end to end (--quick)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from conftest import run_script, the_error_line

ROOT = Path(__file__).resolve().parents[2]
SVR = ROOT / "scenarios" / "spiral_vs_raster.py"
MAPPING = ROOT / "scenarios" / "mapping.py"


def _run(script, *args, cwd=None):
    return run_script(script, *args, cwd=cwd)


def test_spiral_vs_raster_quick(tmp_path):
    out = tmp_path / "svr"
    r = _run(SVR, "--quick", "--out", str(out), "--no-record", "--no-progress")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1].startswith("spiral_vs_raster:") and str(out) in r.stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is True and s["quick"] is True
    r_end, n, f = s["radius_um"], s["curves"], s["f_hz"]
    p = 2 * r_end / (n - 1)
    assert s["pitch_um"] == pytest.approx(p)
    # the paper's ratios, eqs. (30)-(32), (16)
    assert s["ratio_raster_to_cav_no_flyback"] == pytest.approx(math.sqrt(math.pi), rel=1e-12)
    assert s["ratio_raster_to_cav"] == pytest.approx(math.sqrt(math.pi) + p / r_end, rel=1e-12)
    assert s["ratio_raster_to_clv"] == pytest.approx(2.0, rel=1e-12)
    assert s["ratio_cav_to_clv_same_omega"] == pytest.approx(2.0, rel=1e-12)
    assert s["t_cav_s"] == pytest.approx(r_end / (p * f))
    # path lengths, eqs. (33), (35)
    assert s["s_spiral_um"] == pytest.approx(math.pi * r_end**2 / p)
    assert s["s_raster_um"] == pytest.approx(2 * math.pi * r_end**2 / p + 2 * math.sqrt(math.pi) * r_end)
    assert s["ratio_path_raster_to_spiral"] >= 2.0
    # sampled trajectories: an integer number of lines (side (lines - 1) P), t = lines / f
    sm = s["sampled"]
    lines, side = sm["raster_lines"], sm["raster_side_um"]
    assert abs(lines - s["raster_lines"]) <= 0.5 and side == pytest.approx((lines - 1) * p)
    assert sm["ratio_raster_to_cav"] == pytest.approx(lines * p / r_end, rel=1e-9)
    assert sm["ratio_raster_to_cav"] == pytest.approx(s["ratio_raster_to_cav"], rel=1 / lines)
    # same line speed v = 2 side f: t_raster = 2 side lines / v, t_CLV = pi r^2 / (P v)
    assert sm["ratio_raster_to_clv"] == pytest.approx(2 * side * lines * p / (math.pi * r_end**2), rel=1e-9)
    assert sm["ratio_raster_to_clv"] == pytest.approx(2.0, rel=2.5 / lines)
    assert sm["path_cav_um"] == pytest.approx(s["s_spiral_um"], rel=0.01)
    assert (out / "trajectories.png").stat().st_size > 10_000
    assert s["figures"] == ["trajectories.png"]


def test_spiral_vs_raster_records(tmp_path):
    from twin.io.rerun.repair import verify

    out = tmp_path / "svr_rec"
    r = _run(SVR, "--quick", "--out", str(out), "--no-progress", "--curves", "16")
    assert r.returncode == 0, r.stderr
    ok, msg = verify(out / "recording.rrd")
    assert ok, msg
    assert json.loads((out / "summary.json").read_text())["recording"] == "recording.rrd"


def test_mapping_quick(tmp_path):
    out = tmp_path / "map"
    r = _run(MAPPING, "--quick", "--out", str(out), "--no-record", "--no-progress")
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is True
    p_nm = 2 * s["radius_um"] / (s["curves"] - 1) * 1e3
    assert s["pitch_nm"] == pytest.approx(p_nm)
    rows = s["rows"]
    cav = [row for row in rows if row["mode"] == "cav"]
    clv = [row for row in rows if row["mode"] == "clv"]
    assert len(cav) == 6 * 2 and {row["omega_rad_s"] for row in cav} == {31.4, 94.2, 188.5, 565.5, 754.0, 1131.0}
    assert len(clv) + len(s["skipped"]) == 3 * 2
    for row in rows:
        assert {"mode", "f_samp_khz", "e_maprms_nm", "pitch_nm"} <= set(row)
        assert ("omega_rad_s" in row) == (row["mode"] == "cav") and ("v_mm_s" in row) == (row["mode"] == "clv")
        assert row["pitch_nm"] == pytest.approx(p_nm)
        # never better than the dense-sampling limit P / sqrt(12), and below the pitch at this coarse pitch
        assert p_nm / math.sqrt(12) * 0.97 < row["e_maprms_nm"] < p_nm
    assert {round(row["v_mm_s"], 4) for row in clv} <= {round(w * s["radius_um"] / 1e3, 4) for w in (31.4, 94.2, 188.5)}
    # faster CAV scans at the same rate map worse
    at20 = sorted((row["omega_rad_s"], row["e_maprms_nm"]) for row in cav if row["f_samp_khz"] == 20)
    assert at20[0][1] < at20[-1][1]
    f5 = s["fig5"]
    assert f5["cav"]["grid"] == 8 and f5["cav"]["pixels_inside"] == 32
    assert f5["cav"]["e_maprms_nm"] < 1e3 / 7 and f5["clv"]["e_maprms_nm"] < 1e3 / 7
    for name in ("fig5_mapping.png", "table2.png"):
        assert (out / name).stat().st_size > 10_000


@pytest.mark.parametrize(
    "script, args, fragment",
    [
        (MAPPING, ["--f-samp-khz", "abc"], "--f-samp-khz"),
        (MAPPING, ["--curves", "1"], "curves"),
        (MAPPING, ["--set", "scanner.x.zeta=0.1"], "unknown parameter"),
        (SVR, ["--radius-um", "-1"], "--radius-um"),
        (SVR, ["--set", "nosuch.x=1"], "unknown parameter"),
    ],
)
def test_bad_input_exit_2(tmp_path, script, args, fragment):
    r = _run(script, "--quick", "--no-record", "--out", str(tmp_path / "bad"), *args)
    assert r.returncode == 2, r.stderr
    assert fragment in the_error_line(r.stderr), r.stderr
    assert not (tmp_path / "bad").exists()  # refused before it started: no run folder


@pytest.mark.parametrize("script", [SVR, MAPPING])
def test_help(script):
    r = _run(script, "--help")
    assert r.returncode == 0 and "--out" in r.stdout and "--quick" in r.stdout
