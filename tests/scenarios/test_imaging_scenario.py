"""scenarios/imaging.py: the main job, end to end (quick), exports, bad input, Ctrl-C."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import run_script, the_error_line

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scenarios" / "imaging.py"


def _run(*args, timeout=600):
    return run_script(SCRIPT, *args)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("imaging") / "q"
    r = _run("--quick", "--out", str(out))  # stderr is a pipe: the phases as plain lines
    assert r.returncode == 0, r.stderr
    return out, r


def test_without_a_terminal_every_phase_is_a_plain_line(quick_run):
    """Piped to a file, the progress is whole lines (no carriage returns): each phase starts and ends."""
    _, r = quick_run
    assert "\r" not in r.stderr
    lines = r.stderr.splitlines()
    for phase in (
        "planning the scan",
        "lever + contact pass (auto)",
        "mapping the samples to images",
        "image metrics",
        "exports",
        "figures",
        "recording: logging the run",
    ):
        assert any(ln.startswith(f"{phase}: started") for ln in lines), (phase, r.stderr)
        assert any(ln.startswith(f"{phase}: done in ") for ln in lines), (phase, r.stderr)
    started = [ln.split(": started")[0] for ln in lines if ": started" in ln]
    assert started.index("planning the scan") < started.index("exports") < started.index("figures")
    s = json.loads((quick_run[0] / "summary.json").read_text())
    assert set(s["wall_s_phases"]) >= {"mapping", "metrics", "exports", "figures", "recording"}


def test_quick_run_summary_and_one_line(quick_run):
    out, r = quick_run
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(out) in lines[0]
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is True
    for key in (
        "mode",
        "omega_rad_s",
        "curves",
        "radius_um",
        "tier",
        "closed_loop",
        "step_height_nm",
        "period_um",
        "height_rms_error_nm",
        "psnr_db",
        "ssim",
        "t_total_s",
        "wall_s",
    ):
        assert key in s, key
    assert s["mode"] == "cav" and s["tier"] == "fast" and s["closed_loop"] is True
    # the grating is imaged: 20 nm steps (tolerance 20 +- 1 nm)
    assert abs(s["step_height_nm"] - 20.0) < 1.0
    assert s["ssim"] > 0.6


def test_exports_are_readable(quick_run):
    from twin.io.gwyddion import read_gsf, read_gxyzf

    out, _ = quick_run
    g = read_gsf(out / "image.gsf")
    assert g.image_nm.shape[0] == g.image_nm.shape[1] == 24
    assert abs(g.pixel_x_um - 6.0 / 23) < 1e-9
    finite = g.image_nm[np.isfinite(g.image_nm)]
    assert 15 < np.ptp(finite) < 60  # a ~20 nm step (plus ringing)
    raw = (out / "image.gsf").read_bytes()
    assert b"XYUnits = m" in raw and b"ZUnits = m" in raw
    xyz = read_gxyzf(out / "samples.gxyzf")
    assert len(xyz.x_um) > 1000
    import gwyfile

    obj = gwyfile.load(str(out / "image.gwy"))
    assert "/0/data" in obj
    assert not any(t == "b" for t in obj.typecodes.values())  # no booleans: AFMReader loops on them
    from twin.io.nexus import read_nexus_image

    img, x, y, units = read_nexus_image(out / "image.nxs")
    assert units == "nm" and img.shape == (24, 24) and np.allclose(np.diff(x), 6.0 / 23)
    assert np.allclose(img, read_gsf(out / "image.gsf").image_nm, equal_nan=True)  # the same image, row 0 at low y
    s = json.loads((out / "summary.json").read_text())
    assert s["exports"] == ["image.gsf", "image.gwy", "samples.gxyzf", "image.nxs"]
    for name in ("image.png", "image_planned.png", "recording.rrd"):
        assert (out / name).stat().st_size > 1000


def test_recording_has_scan_and_image(quick_run):
    from twin.io.rerun.readback import entity_rows

    out, _ = quick_run
    rows = entity_rows(out / "recording.rrd")
    for path in (
        "scanner/reference/x",
        "scanner/sensor/y",
        "scanner/voltage/x",
        "probe/deflection",
        "image/reconstructed",
    ):
        assert any(p.startswith(path) for p in rows), (path, sorted(rows))
    s = json.loads((out / "summary.json").read_text())
    ref = [v for p, v in rows.items() if p.startswith("scanner/reference/x")][0]
    # every tick was given to the recording, which kept the min/max envelope at the default --record-rate
    given, kept = s["recording_decimation"]["series"]["scanner/reference/x"]
    assert given == s["run_info"]["n_ticks"] and ref == kept
    rate = s["recording_decimation"]["record_rate_hz"]
    assert kept <= 2 * math.ceil(s["t_total_s"] * rate) + 4 and kept < given / 2


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--set", "lever.preload_nm=0"], "lever.preload_nm"),
        (["--radius-um", "12"], "larger than the sample"),
        (
            ["--mode", "spiral"],
            "imaging.mode must be a registered scan pattern (cav, clv, cycloid, lissajous, raster, rosette), got 'spiral'",
        ),
        (["--set", "pattern.turns=3"], "pattern 'cav' has no parameter turns"),
        (["--plugin", "no/such/plugin.py"], "--plugin no/such/plugin.py: file not found"),
        (["--plugin", "no_such_plugin_module_xyz"], "--plugin no_such_plugin_module_xyz: ModuleNotFoundError"),
        (["--controller", "nocolon"], "--controller expects MODULE:FACTORY"),
        (["--controller", "examples/object_controller.py:make", "--open-loop"], "--controller runs the closed loop"),
        (["--tier", "medium"], "imaging.tier"),
        (["--curves", "1"], "curves"),
        (["--freq-hz", "-5"], "freq_hz"),
        (["--export", "gwyddion,tiff"], "--export / export.formats must be a comma-separated list of gwyddion, nexus"),
        (["--set", "scaner.x.f_n_hz=600"], "unknown parameter(s) scaner.x.f_n_hz (--set) (did you mean 'scanner'?)"),
        (["--set", "scanner.x.fn_hz=600"], "(did you mean 'scanner.x.f_n_hz'?)"),
    ],
)
def test_bad_input(tmp_path, args, fragment):
    r = _run("--quick", "--out", str(tmp_path / "bad"), *args)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert fragment in the_error_line(r.stderr), r.stderr


def _default_sigint():
    """In the child: SIGINT as a terminal's foreground process has it (Python turns it into
    KeyboardInterrupt only when it is not inherited as ignored, e.g. from a shell's background job)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.parametrize("stop", ["SIGINT", "SIGTERM"])
def test_a_stop_mid_scan_leaves_valid_outputs(tmp_path, stop):
    out = tmp_path / "int"
    # the dense lever pass keeps this run busy for ~30 s (the default event-driven one ends in a few)
    p = subprocess.Popen(
        [
            sys.executable,
            str(SCRIPT),
            "--curves",
            "256",
            "--out",
            str(out),
            "--no-progress",
            "--set",
            "imaging.lever_stepping=dense",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
    )
    # stop it once it is simulating: the recording is opened just before the scan starts
    deadline = time.monotonic() + 120
    while not (out / ".recording.rrd.tmp").exists():
        assert p.poll() is None and time.monotonic() < deadline, "the run did not start"
        time.sleep(0.05)
    time.sleep(1.0)
    assert p.poll() is None, "the run ended before the stop"
    p.send_signal(getattr(signal, stop))
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False
    from twin.io.rerun.repair import verify

    ok, msg = verify(out / "recording.rrd")
    assert ok, msg
    assert not list(out.glob("*.tmp")) and not list(out.glob(".*.tmp"))


def test_bad_sample_rate_is_refused_before_simulating(tmp_path):
    r = _run("--quick", "--out", str(tmp_path / "bad"), "--sample-hz", "30001")
    assert r.returncode == 2 and "sample" in the_error_line(r.stderr), r.stderr


def test_acquisition_faster_than_the_controller(tmp_path):
    out = tmp_path / "fast_acq"
    r = _run("--quick", "--out", str(out), "--no-progress", "--no-record", "--sample-hz", "100000")
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["sample_hz"] == 100000 and s["samples"] == 5 * (s["run_info"]["n_ticks"] - 1) + 1


def test_lever_pass_slices_on_a_dask_scheduler_give_the_same_image(tmp_path):
    """--scheduler: the fast tier's time slices as Dask tasks equal the threaded slices."""
    distributed = pytest.importorskip("distributed")
    from twin.io.gwyddion import read_gsf

    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None, protocol="tcp://", host="127.0.0.1"
    ) as cluster:
        args = ["--quick", "--no-progress", "--no-record", "--set", "imaging.slices=2"]
        a = _run(*args, "--out", str(tmp_path / "threads"))
        b = _run(*args, "--out", str(tmp_path / "dask"), "--scheduler", cluster.scheduler_address)
    assert a.returncode == 0 and b.returncode == 0, (a.stderr, b.stderr)
    ia, ib = read_gsf(tmp_path / "threads" / "image.gsf"), read_gsf(tmp_path / "dask" / "image.gsf")
    np.testing.assert_array_equal(ia.image_nm, ib.image_nm)


def test_unreachable_scheduler_is_a_clear_error(tmp_path):
    pytest.importorskip("distributed")
    r = _run("--quick", "--no-record", "--out", str(tmp_path / "x"), "--scheduler", "tcp://127.0.0.1:9")
    assert r.returncode == 2 and "--scheduler" in the_error_line(r.stderr), r.stderr


def test_quasi_static_lever_is_reported(tmp_path):
    out = tmp_path / "qs"
    r = _run(
        "--quick", "--out", str(out), "--no-progress", "--no-record", "--set", "imaging.lever_stepping=quasi-static"
    )
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    info = s["run_info"]
    assert info["lever_stepping"] == "quasi-static" and info["lever_stepping_used"] in ("quasi-static", "events")
    chk = info["quasi_static"]
    assert chk["accepted"] == (info["lever_stepping_used"] == "quasi-static")
    assert chk["windows_checked"] >= 1 and chk["max_nm"] >= 0 and chk["rms_tol_nm"] == 0.05
    assert f"({info['lever_stepping_used']} lever)" in r.stdout
    assert abs(s["step_height_nm"] - 20.0) < 1.0


def test_missing_imaging_extras_are_named_before_simulating(monkeypatch):
    """Without scikit-image / gwyfile the imaging job stops at once and names the extra to install."""
    import importlib.util

    from twin.core.errors import ConfigError
    from twin.imaging import check_imaging_extras

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "skimage" else real(name, *a))
    with pytest.raises(ConfigError, match=r'scikit-image not installed .*pip install "\.\[imaging\]"'):
        check_imaging_extras()
    check_imaging_extras(("gwyfile",))


def test_a_later_pattern_with_linear_reconstruction(tmp_path):
    """A Lissajous scan with a lead-in, reconstructed by Delaunay-linear interpolation: the
    summary says so, every pixel of its square has a sample within half a pixel, and the image
    has the grating's step."""
    out = tmp_path / "lin"
    r = _run(
        "--quick",
        "--mode",
        "lissajous",
        "--reconstruction",
        "linear",
        "--set",
        "pattern.frame_time_s=1",
        "--set",
        "pattern.lead_in_s=0.02",
        "--out",
        str(out),
        "--no-progress",
        "--no-record",
    )
    assert r.returncode == 0, r.stderr
    d = json.loads((out / "summary.json").read_text())
    assert d["complete"] and d["mode"] == "lissajous" and d["reconstruction"] == "linear"
    assert d["coverage"] == 1.0 and d["highest_reference_hz"] > 0
    assert 19.0 <= d["step_height_nm"] <= 21.0
    assert d["tracking_error_2d_rms_nm"] > 0 and d["pixel_pitch_um"] == pytest.approx(6.0 / 23)


def test_export_selects_the_files(tmp_path):
    out = tmp_path / "nx"
    r = _run(
        "--quick",
        "--no-record",
        "--no-progress",
        "--export",
        "nexus",
        "--set",
        "export.user_name=A. Researcher",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    assert (out / "image.nxs").is_file()
    assert not any((out / n).exists() for n in ("image.gsf", "image.gwy", "samples.gxyzf"))
    import h5py

    with h5py.File(out / "image.nxs", "r") as f:
        assert f["entry/user/name"][()].decode() == "A. Researcher"
        assert f["entry/instrument/scan_environment/spm_scan_control/scan_type"][()].decode() == "spiral"
        assert f["entry/instrument/twin_stage/scanner/x/f_n_hz"][()] == 570.0
