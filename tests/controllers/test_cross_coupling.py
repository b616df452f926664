"""Cross-coupling open vs closed loop (Fig. 13) on the MuJoCo twin, and its frequency-domain form."""

from __future__ import annotations

import json
import math

import pytest

from scenarios import cross_coupling


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("coupling")
    assert cross_coupling.main(["--quick", "--out", str(out), "--no-record", "--no-progress"]) == 0
    return json.loads((out / "summary.json").read_text()), out


def test_open_loop_coupling_is_the_configured_minus_30_db(quick):
    s, _ = quick
    for k in ("x_driven", "y_driven"):
        assert s[k]["open"]["ratio_db"] == pytest.approx(s["coupling_db"], abs=0.5)


def test_closed_loop_cuts_coupling_by_20_db_at_5_hz(quick):
    s, out = quick
    assert s["complete"] and (out / "cross_coupling.png").stat().st_size > 1000
    for k in ("x_driven", "y_driven"):
        r = s[k]
        assert r["reduction_db"] >= 20.0, (k, r["reduction_db"])
        # below crossover the integrator rejects the coupled motion by K_I / omega
        assert r["reduction_db"] == pytest.approx(r["estimate_ki_over_omega_db"], abs=1.0)
        assert r["closed"]["driven_rms_um"] == pytest.approx(6.0 / math.sqrt(2), rel=0.01)  # 12 µm range tracked


def test_design_scenario_reports_coupling_vs_frequency(tmp_path):
    from scenarios import controller_design

    assert controller_design.main(["--quick", "--out", str(tmp_path), "--no-record"]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    cc = s["cross_coupling"]
    for k in ("y_from_x", "x_from_y"):
        assert cc["open_db_at_5hz"][k] == pytest.approx(-30.0, abs=0.5)
        assert cc["open_db_at_5hz"][k] - cc["closed_db_at_5hz"][k] >= 20.0
        # K_I / omega: 20 dB of reduction reaches ~K_I / (20 pi) Hz, well short of 80 Hz
        ki = s["y" if k == "y_from_x" else "x"]["ki"]  # the loop of the axis that is disturbed
        assert cc["f_reduction_below_20db_hz"][k] == pytest.approx(ki / (20 * math.pi), rel=0.15)
    for ax in ("x", "y"):
        row = s[ax]
        for key in (
            "gm_undamped_db",
            "gm_damped_db",
            "ki",
            "ppf",
            "peak_reduction_db",
            "bandwidth_hz",
            "gm_db",
            "pm_deg",
        ):
            assert key in row
        assert set(row["ppf"]) >= {"gamma", "omega_f", "zeta_f"}
    assert (tmp_path / "damping.png").exists() and (tmp_path / "closed_loop.png").exists()
