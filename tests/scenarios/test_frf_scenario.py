"""scenarios/frf.py end to end, and the scenario conventions every script follows."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import run_script, the_error_line

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scenarios" / "frf.py"


def _run(*args, cwd=None):
    return run_script(SCRIPT, *args, cwd=cwd)


def test_frf_quick_writes_summary_figure_recording(tmp_path):
    out = tmp_path / "frf"
    r = _run("--quick", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(out) in lines[0]
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is True
    for axis, f in (("x", 570.0), ("y", 578.0)):
        assert abs(s[axis]["f_n_hz"] / f - 1) < 0.005
    assert (out / "bode.png").stat().st_size > 10_000
    assert (out / "recording.rrd").stat().st_size > 1_000


def test_no_record_and_default_out_dir(tmp_path):
    r = _run("--quick", "--no-record", "--no-progress", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    runs = list((tmp_path / "runs" / "frf").iterdir())
    assert len(runs) == 1
    assert not (runs[0] / "recording.rrd").exists()
    assert json.loads((runs[0] / "summary.json").read_text())["complete"] is True


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--set", "scanner.x.zeta=-1"], "scanner.x.zeta"),
        (["--set", "nosuch.param=1"], "unknown parameter"),
        (["--config", "/nonexistent.toml"], "config file not found"),
        (["--set", "physics.fs_hz=1000"], "physics.fs_hz"),
    ],
)
def test_bad_input_is_one_line_error_exit_2(tmp_path, args, fragment):
    r = _run("--quick", "--out", str(tmp_path / "bad"), *args)
    assert r.returncode == 2
    assert fragment in the_error_line(r.stderr), r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "bad").exists()  # refused before it started: no run folder


def test_help():
    r = _run("--help")
    assert r.returncode == 0
    for flag in ("--out", "--quick", "--seed", "--no-record", "--config", "--set", "--scene"):
        assert flag in r.stdout


def test_a_refused_run_leaves_an_earlier_runs_folder_untouched(tmp_path):
    out = tmp_path / "earlier"
    out.mkdir()
    (out / "summary.json").write_text('{"complete": true}')
    import os

    os.utime(out / "summary.json", (1e9, 1e9))  # written long before
    r = _run("--quick", "--out", str(out), "--set", "physics.fs_hz=1000")
    assert r.returncode == 2
    assert (out / "summary.json").read_text() == '{"complete": true}' and sorted(p.name for p in out.iterdir()) == [
        "summary.json"
    ]
