"""Spiral tracking on the MuJoCo twin (the tracking acceptance: Table I, Fig. 14)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from scenarios import tracking
from twin.scan.tracking import e_rms_by_radius, e_rms_nm, run_up

RADIUS_UM = 6.0


def _run(tmp_path, *args):
    code = tracking.main(["--out", str(tmp_path), "--no-record", "--no-progress", *args])
    assert code == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["complete"] is True
    return s


def _row(s, mode, shaping, model="twin", **match):
    for r in s["rows"]:
        if (
            r["mode"] == mode
            and r["shaping"] == shaping
            and (shaping == "none" or r["model"] == model)
            and all(r.get(k) == v for k, v in match.items())
        ):
            return r
    raise KeyError((mode, shaping, model, match))


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("tracking_quick")
    return _run(out, "--quick", "--no-reference-rows"), out


def test_quick_run_writes_the_table(quick):
    s, out = quick
    assert s["engine"] == "mujoco" and s["radius_um"] == RADIUS_UM and s["fs_hz"] == 20_000.0
    for r in s["rows"]:
        assert r["shaping"] in ("none", "phase", "phase+amplitude", "inversion")
        assert ("omega_rad_s" in r) == (r["mode"] == "cav") and ("v_mm_s" in r) == (r["mode"] == "clv")
        assert math.isfinite(r["e_rms_nm"]) and r["t_total_s"] > 0
        assert math.isfinite(r["e_rms_true_nm"])
    for name in ("cav_error.png", "trajectories.png", "clv_error_vs_radius.png"):
        assert (out / name).stat().st_size > 1000


def test_cav_error_grows_with_speed(quick):
    s, _ = quick
    for shaping in ("none", "phase", "phase+amplitude"):
        rows = sorted(
            (r["omega_rad_s"], r["e_rms_nm"]) for r in s["rows"] if r["mode"] == "cav" and r["shaping"] == shaping
        )
        e = [v for _, v in rows]
        assert len(e) >= 3 and all(b > a for a, b in zip(e, e[1:])), (shaping, rows)
    # unshaped error follows the closed-loop gain error |T| - 1 at the scan frequency
    for r in (r for r in s["rows"] if r["mode"] == "cav" and r["shaping"] == "none"):
        assert max(r["closed_loop_gain"]) > 1.0


def test_clv_loses_tracking_near_the_centre_and_inversion_halves_it(quick):
    s, _ = quick
    none = _row(s, "clv", "none", v_mm_s=1.131)
    inv = _row(s, "clv", "inversion", v_mm_s=1.131)
    inner = [b["e_rms_nm"] for b in none["bands"] if b["r_hi_um"] <= 1.0 and b["samples"]]
    outer = [b["e_rms_nm"] for b in none["bands"] if b["r_lo_um"] >= 2.0 and b["samples"]]
    assert min(inner) > 2 * max(outer), none["bands"]  # the error sits where omega = v/r is large
    assert inv["e_rms_nm"] <= 0.5 * none["e_rms_nm"], (inv["e_rms_nm"], none["e_rms_nm"])


def test_phase_amplitude_shaping_at_1131_rad_s_within_0p3_percent(tmp_path):
    """Table I, full 512 curves at the fastest CAV speed (1.42 s of scan)."""
    s = _run(
        tmp_path, "--modes", "cav", "--omegas", "1131", "--shapings", "phase,phase+amplitude", "--no-reference-rows"
    )
    pa = _row(s, "cav", "phase+amplitude", omega_rad_s=1131.0)
    ph = _row(s, "cav", "phase", omega_rad_s=1131.0)
    print(
        f"\nCAV 1131 rad/s, 512 curves: phase+amplitude {pa['e_rms_nm']:.2f} nm, phase only {ph['e_rms_nm']:.1f} nm "
        f"(closed-form {ph['predicted_phase_only_nm']:.1f} nm from |T_x|, |T_y| = {ph['gain_x']:.3f}, "
        f"{ph['gain_y']:.3f})"
    )
    assert pa["e_rms_nm"] <= 0.003 * 2 * RADIUS_UM * 1e3  # <= 36 nm
    assert pa["e_rms_percent_of_diameter"] <= 0.3
    # phase shaping alone leaves the closed loop's gain error: explained by |T(j 2 pi 180 Hz)|
    assert ph["e_rms_nm"] == pytest.approx(ph["predicted_phase_only_nm"], rel=0.1)
    assert ph["e_rms_nm"] > 5 * pa["e_rms_nm"]


def test_bad_arguments_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        tracking.main(["--out", str(tmp_path), "--no-record", "--omegas", "fast"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        tracking.main(["--out", str(tmp_path), "--no-record", "--radius-um", "-1"])
    assert e.value.code == 2
    assert "radius" in capsys.readouterr().err


def test_e_rms_and_run_up_closed_forms():
    # a circle of radius 1 measured at radius 1.01 everywhere: E_rms = 10 nm
    th = np.linspace(0, 2 * np.pi, 1000, endpoint=False)
    xy = 1.01 * np.column_stack([np.cos(th), np.sin(th)])
    assert e_rms_nm(np.ones_like(th), xy) == pytest.approx(10.0)
    b = e_rms_by_radius(np.linspace(0, 2, 1000), np.zeros((1000, 2)), [0, 1, 2.1])
    assert b[0]["e_rms_nm"] == pytest.approx(1e3 * np.sqrt(np.mean(np.linspace(0, 2, 1000)[:500] ** 2)), rel=1e-6)
    # run-up: starts at rest, ends at the trajectory's start with its velocity
    fs = 20_000.0
    w, r = 188.5, 6.0
    t = np.arange(200) / fs
    traj = np.column_stack([r * np.cos(w * t), r * np.sin(w * t)])
    lead = run_up(traj, fs, 2 * np.pi / w)
    joined = np.vstack([lead, traj])
    v = np.diff(joined, axis=0) * fs
    m = len(lead)
    assert np.linalg.norm(v[0]) < 1e-3 * r * w  # from rest
    assert np.linalg.norm(v[m - 1] - v[m]) < 0.01 * r * w  # no velocity step into the scan
    assert np.allclose(np.hypot(*lead.T), r, atol=1e-9)


@pytest.mark.slow
def test_full_512_curve_5hz_cav_run(tmp_path):
    """The longest Table I row: CAV at 31.4 rad/s, 51.1 s of scan (1.02 M ticks) on MuJoCo."""
    s = _run(
        tmp_path, "--modes", "cav", "--omegas", "31.4", "--shapings", "none,phase+amplitude", "--no-reference-rows"
    )
    none = _row(s, "cav", "none", omega_rad_s=31.4)
    pa = _row(s, "cav", "phase+amplitude", omega_rad_s=31.4)
    assert none["t_total_s"] == pytest.approx(51.1, abs=0.05) and none["ticks"] > 1_000_000
    assert none["e_rms_nm"] < 20.0 and pa["e_rms_nm"] < none["e_rms_nm"]


@pytest.mark.slow
def test_full_512_curve_clv_1p13_mm_s(tmp_path):
    s = _run(tmp_path, "--modes", "clv", "--clv-omega-end", "188.5", "--no-reference-rows")
    none = _row(s, "clv", "none")
    inv = _row(s, "clv", "inversion")
    assert inv["e_rms_nm"] <= 0.5 * none["e_rms_nm"]
    inner = [b["e_rms_nm"] for b in none["bands"] if b["r_hi_um"] <= 1.0]
    assert min(inner) > 2 * none["bands"][-1]["e_rms_nm"]
