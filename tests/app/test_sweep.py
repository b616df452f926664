"""Sweeps on Dask (twin.app.sweep, scenarios/sweep.py): grid -> run folders -> one table; failures; resume."""

from __future__ import annotations

import csv
import json
import re
import sys
import textwrap
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.app import sweep as sw
from twin.sim.lever import lever_pass_distributed
from twin.core.errors import ConfigError

pytest.importorskip("dask.distributed")

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scenarios"))

FAKE = textwrap.dedent('''
    """A tiny scenario for the sweep tests: y = x^2; x < 0 "diverges" (exit 3)."""
    import sys
    from pathlib import Path
    sys.path.insert(0, {root!r})
    from twin.core.errors import SimulationError
    from twin.app.scenario import Scenario

    def main(argv=None):
        sc = Scenario("fake", __doc__)
        sc.parser.add_argument("--x", type=float, default=1.0)
        sc.parser.add_argument("--double", action="store_true")
        with sc.start(argv) as run:
            with open(Path(run.out).parent.parent / "calls.txt", "a") as fh:  # <sweep out>/calls.txt
                fh.write(f"{{run.args.x}}\\n")
            if run.args.x < 0:
                raise SimulationError("x < 0 diverges", 0.0)
            run.summary["y"] = run.args.x ** 2 * (2 if run.args.double else 1)
            run.summary["label"] = "neg" if run.args.x < 0 else "pos"
            run.finish(f"y = {{run.summary['y']}}")
        return 0

    if __name__ == "__main__":
        raise SystemExit(main())
''')


@pytest.fixture()
def fake_script(tmp_path):
    p = tmp_path / "fake_scenario.py"
    p.write_text(FAKE.format(root=str(ROOT)))
    return p


def _rows(out: Path) -> list[dict]:
    with open(out / "sweep.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _calls(out: Path) -> list[float]:
    p = out / "calls.txt"
    return [float(x) for x in p.read_text().split()] if p.exists() else []


# -- grid and argument mapping ------------------------------------------------------------------
def test_grid_options_product_and_argument_mapping():
    grid = sw.parse_grid_options(
        ["freq_hz=5,15.5", "open_loop=true,false", "controller.x.integrator.ki_per_s=1500", "mode=cav"]
    )
    assert grid == {
        "freq_hz": [5, 15.5],
        "open_loop": [True, False],
        "controller.x.integrator.ki_per_s": [1500],
        "mode": ["cav"],
    }
    pts = sw.SweepSpec("imaging", grid).points()
    assert len(pts) == 4 and pts[0] == {
        "freq_hz": 5,
        "open_loop": True,
        "controller.x.integrator.ki_per_s": 1500,
        "mode": "cav",
    }
    assert sw.SweepSpec("imaging", grid).varying() == ["freq_hz", "open_loop"]
    assert sw.point_argv(pts[0]) == [
        "--freq-hz",
        "5",
        "--open-loop",
        "--set",
        "controller.x.integrator.ki_per_s=1500",
        "--mode",
        "cav",
    ]
    assert "--open-loop" not in sw.point_argv(pts[1])
    assert sw.run_name({"freq_hz": 5.0, "tier": "fast"}) == "freq_hz-5__tier-fast"
    for bad in (["freq_hz"], ["freq_hz="], ["a b=1"], ["x=1", "x=2"]):
        with pytest.raises(ConfigError):
            sw.parse_grid_options(bad)


@settings(max_examples=40, deadline=None)
@given(
    st.dictionaries(
        st.from_regex(r"[a-z_][a-z0-9_]{0,20}", fullmatch=True),
        st.one_of(st.integers(), st.floats(allow_nan=False), st.text(max_size=30), st.booleans()),
        min_size=1,
        max_size=6,
    )
)
def test_run_names_are_safe_folder_names(point):
    name = sw.run_name(point)
    assert re.fullmatch(r"[A-Za-z0-9._+-]+", name) and len(name) <= 120 and name not in (".", "..")


def test_grid_file_toml_with_explicit_runs(tmp_path):
    f = tmp_path / "g.toml"
    f.write_text(
        'scenario = "imaging"\nargs = ["--curves", "64"]\n[grid]\nfreq_hz = [5, 30]\n'
        '"controller.x.integrator.ki_per_s" = 1500\n[[runs]]\nfreq_hz = 90\nopen_loop = true\n'
    )
    spec = sw.load_spec_file(f)
    assert spec.scenario == "imaging" and spec.args == ["--curves", "64"]
    pts = spec.points()
    assert len(pts) == 3 and pts[-1] == {"freq_hz": 90, "open_loop": True}
    (tmp_path / "bad.toml").write_text("scenario = 'x'\ncolumns = 3\n")
    with pytest.raises(ConfigError, match="unknown key"):
        sw.load_spec_file(tmp_path / "bad.toml")


# -- the sweep scenario -----------------------------------------------------------------------
def test_failed_run_is_reported_and_resume_skips_complete_runs(tmp_path, fake_script):
    """LocalCluster, 2 workers: x = -1 fails, x = 1, 2 are kept; a rerun recomputes only x = -1."""
    import sweep as sweep_scenario

    out = tmp_path / "sw"
    argv = [
        "--scenario",
        str(fake_script),
        "--grid",
        "x=1,2,-1",
        "--out",
        str(out),
        "--no-record",
        "--no-progress",
        "--workers",
        "2",
    ]
    with pytest.raises(SystemExit) as e:
        sweep_scenario.main(argv)
    assert e.value.code == 3  # some runs failed: the scenario convention for a simulation failure
    rows = {r["x"]: r for r in _rows(out)}
    assert set(rows) == {"1", "2", "-1"}
    assert rows["1"]["status"] == rows["2"]["status"] == "ok"
    assert float(rows["2"]["y"]) == 4.0  # the table holds each run's summary.json values
    assert rows["-1"]["status"] == "failed" and "x < 0 diverges" in rows["-1"]["error"]
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and s["n_ok"] == 2 and s["n_failed"] == 1
    assert s["failed"][0]["run"] == "x--1"
    assert (out / "sweep.png").stat().st_size > 1000
    assert sorted(_calls(out)) == [-1.0, 1.0, 2.0]
    for name in ("x-1", "x-2"):
        assert json.loads((out / "runs" / name / "summary.json").read_text())["complete"] is True

    with pytest.raises(SystemExit) as e:  # resume: the two complete runs are not recomputed
        sweep_scenario.main(argv)
    assert e.value.code == 3
    assert sorted(_calls(out)) == [-1.0, -1.0, 1.0, 2.0]
    rows = {r["x"]: r for r in _rows(out)}
    assert rows["1"]["status"] == rows["2"]["status"] == "skipped" and float(rows["2"]["y"]) == 4.0

    # changed arguments for the same point are not "complete": the run is redone
    with pytest.raises(SystemExit):
        sweep_scenario.main(argv + ["--workers", "0", "--", "--double"])
    assert sorted(_calls(out)).count(2.0) == 2
    assert float({r["x"]: r for r in _rows(out)}["2"]["y"]) == 8.0


def test_in_process_runs_record_their_own_arguments_and_resume(tmp_path, fake_script):
    """--in-process calls main(argv) in the worker; the run's summary.json must carry its argv."""
    import sweep as sweep_scenario

    out = tmp_path / "inproc"
    argv = [
        "--scenario",
        str(fake_script),
        "--grid",
        "x=3",
        "--out",
        str(out),
        "--no-record",
        "--no-progress",
        "--workers",
        "0",
        "--in-process",
    ]
    assert sweep_scenario.main(argv) == 0
    s = json.loads((out / "runs" / "x-3" / "summary.json").read_text())
    assert s["complete"] is True and s["y"] == 9.0 and "--x" in s["argv"]
    assert sweep_scenario.main(argv) == 0  # resume: nothing recomputed
    assert _calls(out) == [3.0] and _rows(out)[0]["status"] == "skipped"


def test_bad_input_exits_2_before_running_anything(tmp_path, fake_script):
    import sweep as sweep_scenario

    out = tmp_path / "bad"
    for extra in (["--grid", "nope=1,2"], ["--grid", "x"], []):
        with pytest.raises(SystemExit) as e:
            sweep_scenario.main(["--scenario", str(fake_script), "--out", str(out), "--no-record", *extra])
        assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        sweep_scenario.main(["--scenario", "no_such_scenario", "--grid", "x=1", "--out", str(out), "--no-record"])
    assert e.value.code == 2
    assert not (out / "runs").exists() and _calls(out) == []


def test_real_scenario_on_an_existing_scheduler(tmp_path):
    """Two quick mapping runs sent to an existing scheduler (--scheduler ADDRESS): table == summaries."""
    import sweep as sweep_scenario
    from dask.distributed import LocalCluster

    out = tmp_path / "map"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        code = sweep_scenario.main(
            [
                "--scenario",
                "mapping",
                "--grid",
                "f_samp_khz=20,100",
                "--quick",
                "--no-record",
                "--no-progress",
                "--out",
                str(out),
                "--scheduler",
                cluster.scheduler_address,
            ]
        )
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is True and s["n_ok"] == 2 and s["executor"].startswith("scheduler ")
    for r in _rows(out):
        run = json.loads((out / "runs" / r["run"] / "summary.json").read_text())
        assert r["status"] == "ok" and float(r["pitch_nm"]) == pytest.approx(run["pitch_nm"], rel=1e-12)
        assert r["all_below_pitch"] == "True"  # paper Table II: every mapping error is below the pitch
    if (out / "sweep.parquet").exists():
        import pyarrow.parquet as pq

        t = pq.read_table(out / "sweep.parquet")
        assert t.num_rows == 2 and sorted(t.column("f_samp_khz").to_pylist()) == [20, 100]


def test_lever_pass_time_slices_on_dask_equal_the_threaded_slices():
    """The long scan's time slices as Dask tasks give the threaded lever pass's numbers exactly."""
    import numpy as np
    from dask.distributed import Client, LocalCluster

    from twin.imaging import velocity_um_s
    from twin.sim.lever import lever_pass
    from twin.core.parameters import StageConfig
    from twin.model.stage import Stage

    cfg = StageConfig()
    fs = cfg.physics.fs_hz
    t = np.arange(int(0.03 * fs)) / fs
    u = np.column_stack([3 * np.cos(2 * np.pi * 30 * t), 3 * np.sin(2 * np.pi * 30 * t)])  # crosses pillars
    start = Stage(cfg, "scanner")._static_position(u[0])
    xy = lever_pass(cfg, u, start_xy_um=start).true_um  # a scanner record at every tick
    vel = velocity_um_s(xy, fs)
    kw = dict(scanner_xy_um=xy, scanner_vel_um_s=vel, slices=3, overlap_s=2e-3, sample_hz=100_000)
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cl,
        Client(cl) as client,
    ):
        for starts in ("replay", "record"):
            threaded = lever_pass(cfg, u, starts=starts, **kw)
            dist = lever_pass_distributed(client, cfg, u, starts=starts, **kw)
            assert dist.slices == 3 and len(dist.t_s) == len(threaded.t_s) == (len(u) - 1) * 5 + 1
            np.testing.assert_array_equal(dist.t_s, threaded.t_s)
            np.testing.assert_array_equal(dist.deflection_nm, threaded.deflection_nm)
            np.testing.assert_array_equal(dist.true_um, threaded.true_um)
            if starts == "replay":
                dense = threaded
        # event-driven slices (each an event pass over its ticks): the threaded event pass and
        # the dense pass to their rest tolerance, at 100 kHz (samples between ticks)
        ev = lever_pass(cfg, u, stepping="events", threads=2, scanner_xy_um=xy, scanner_vel_um_s=vel, sample_hz=100_000)
        dist_ev = lever_pass_distributed(client, cfg, u, stepping="events", **kw)
        np.testing.assert_array_equal(dist_ev.t_s, dense.t_s)
        assert np.max(np.abs(dist_ev.deflection_nm - ev.deflection_nm)) < 1e-3
        assert np.max(np.abs(ev.deflection_nm - dense.deflection_nm)) < 5e-3
        assert np.max(np.abs(dist_ev.true_um - dense.true_um)) * 1e3 < 5e-3
    assert np.ptp(dist.deflection_nm) > 15  # the 20 nm pillar steps are in the replay
