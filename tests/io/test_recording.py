"""Recordings written by twin.io.rerun.recorder read back correctly, carry a blueprint, survive interruption.

Every test reads the .rrd back (``rerun.chunk.RrdReader`` via the helpers of
:mod:`twin.io.rerun.readback`, and ``rerun rrd verify``) and compares against the in-memory arrays.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import twin.io.rerun.catalog as catalog
from twin.ident.plots import bode_png
from twin.io.rerun.catalog import ENTITY_PATHS
from twin.io.rerun.readback import blueprint_views, entity_rows, read_recording
from twin.io.rerun.recorder import Recorder
from twin.io.rerun.repair import repair, verify
from twin.io.rerun.viewer import reachable

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)

FS_HZ = 20_000.0
SCALARS = [
    "scanner/reference/x",
    "scanner/reference/y",
    "scanner/sensor/x",
    "scanner/sensor/y",
    "scanner/true/x",
    "scanner/true/y",
    "scanner/voltage/x",
    "scanner/voltage/y",
    "scanner/error/radial",
    "probe/deflection",
]


def _signals(n: int, seed: int = 0) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A spiral-like test run: reference, noisy sensor, true, voltage, error, deflection."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS_HZ
    r = 5.0 * t / t[-1]
    ref = np.c_[r * np.cos(2 * np.pi * 180 * t), r * np.sin(2 * np.pi * 180 * t)]
    true = ref + 0.01 * rng.standard_normal(ref.shape)
    sens = true + 0.003 * rng.standard_normal(ref.shape)
    ch = {}
    for k, ax in enumerate("xy"):
        ch[f"scanner/reference/{ax}"] = ref[:, k]
        ch[f"scanner/sensor/{ax}"] = sens[:, k]
        ch[f"scanner/true/{ax}"] = true[:, k]
        ch[f"scanner/voltage/{ax}"] = ref[:, k] / 0.95
    ch["scanner/error/radial"] = np.hypot(*(ref - true).T)
    ch["probe/deflection"] = 3.0 * np.sin(2 * np.pi * 50 * t) + rng.standard_normal(n)
    return t, ch


def _stream(rec: Recorder, t: np.ndarray, ch: dict[str, np.ndarray], blocks: list[int], image_every: int = 3):
    """Stream ``t``/``ch`` through ``rec`` in blocks of the given sizes; returns counts logged."""
    img = np.full((32, 32), np.nan, np.float32)
    a, n_blocks, n_images = 0, 0, 0
    for k, size in enumerate(blocks):
        b = min(len(t), a + size)
        xy = np.c_[ch["scanner/sensor/x"][a:b], ch["scanner/sensor/y"][a:b]]
        rec.stream_block(t[a:b], np.arange(a, b), {p: v[a:b] for p, v in ch.items()}, paths={"trajectory/measured": xy})
        n_blocks += 1
        if k % image_every == 0:
            img[: 1 + (32 * b) // len(t)] = float(k)
            rec.log_image("image/reconstructed", img, t[b - 1], sample=b - 1)
            n_images += 1
        a = b
        if a == len(t):
            break
    return a, n_blocks, n_images


def _block_sizes(n: int, seed: int) -> list[int]:
    rng = np.random.default_rng(seed)
    sizes = []
    while sum(sizes) < n:
        sizes.append(int(rng.integers(1, 3000)))
    return sizes


def test_streamed_run_reads_back_exactly(tmp_path):
    n = 40_000
    t, ch = _signals(n)
    rec = Recorder.for_run("afm-twin/test", tmp_path, chunk_rows=4096)
    rec.log_config({"scenario": "test", "fs_hz": FS_HZ})
    rec.log_trajectory("trajectory/planned", np.c_[ch["scanner/reference/x"], ch["scanner/reference/y"]])
    rec.log_image("image/truth", np.ones((32, 32)))
    sent, n_blocks, n_images = _stream(rec, t, ch, _block_sizes(n, seed=1))
    rec.close()
    assert sent == n
    path = tmp_path / "recording.rrd"
    assert path.exists() and not list(tmp_path.glob(".*.tmp")), "temporary file must be renamed at close"
    ok, text = verify(path)
    assert ok, text

    data = read_recording(path)
    assert set(data) == set(SCALARS)
    for p in SCALARS:
        d = data[p]
        assert len(d["values"]) == n, p
        np.testing.assert_allclose(d["values"], ch[p], rtol=1e-6, atol=1e-6 * np.abs(ch[p]).max())
        np.testing.assert_array_equal(d["sample"], np.arange(n))
        np.testing.assert_allclose(d["sim_time_s"], t, atol=1e-9)  # ns resolution
    rows = entity_rows(path)
    assert rows["trajectory/measured"] == n_blocks
    assert rows["image/reconstructed"] == n_images
    static = entity_rows(path, static=True)
    for p in ("run/config", "trajectory/planned", "image/truth"):
        assert static.get(p) == 1, p

    views = blueprint_views(path)
    names = {v["name"] for v in views}
    assert {
        "x: reference vs sensor (µm)",
        "y: reference vs sensor (µm)",
        "tracking error (µm)",
        "probe deflection (nm)",
        "drive voltage (V)",
        "reconstructed image (nm)",
        "true topography (nm)",
        "trajectory x-y (µm, y down)",
        "run/config",
    } <= names
    assert not any(v["origin"] and v["origin"].startswith("frf") for v in views)


def test_bulk_scalars_multi_column_and_chunking(tmp_path):
    n = 25_000
    t = np.arange(n) / FS_HZ
    v = np.c_[np.sin(t), np.cos(t)]
    with Recorder("afm-twin/test", path=tmp_path / "r.rrd", chunk_rows=4096) as rec:
        rec.log_scalars("scanner/sensor/x", t, v[:, 0], sample=np.arange(n))
        rec.log_scalars("custom/pair", t, v)
        rec.log_series_style("custom/pair", ["a (µm)", "b (µm)"])
    d = read_recording(tmp_path / "r.rrd")
    np.testing.assert_array_equal(d["scanner/sensor/x"]["values"], v[:, 0])
    assert d["custom/pair"]["values"].shape == (n, 2)
    np.testing.assert_array_equal(d["custom/pair"]["values"], v)
    assert (d["custom/pair"]["sample"] == -1).all(), "no sample timeline when none was given"
    import rerun.chunk as rrc

    chunks = [
        c
        for c in rrc.RrdReader(tmp_path / "r.rrd").stream()
        if c.entity_path == "/scanner/sensor/x" and not c.is_static
    ]
    assert max(c.num_rows for c in chunks) <= 4096 and sum(c.num_rows for c in chunks) == n
    # an unknown group still gets a view
    assert any(v["name"] == "custom" for v in blueprint_views(tmp_path / "r.rrd"))


def test_bode_data_and_blueprint(tmp_path):
    f = np.geomspace(10, 2000, 300)
    s = 2j * np.pi * f
    wn = 2 * np.pi * 570
    G = wn**2 / (s**2 + 2 * 0.01 * wn * s + wn**2)
    with Recorder("afm-twin/frf", path=tmp_path / "r.rrd") as rec:
        rec.log_bode("x", f, {"twin": G, "reference": 0.9 * G}, figure=bode_png)
        rec.log_bode("x_alone", f, G)  # no figure: the Bode data only
    rows = entity_rows(tmp_path / "r.rrd")
    assert rows["frf/x_alone/magnitude_db"] == 300
    static = entity_rows(tmp_path / "r.rrd", static=True)
    assert "frf/x/bode" in static and "frf/x_alone/bode" not in static
    assert rows["frf/x/magnitude_db"] == 300 and rows["frf/x/phase_deg"] == 300
    import pyarrow as pa
    import rerun.chunk as rrc

    mags = []
    for c in rrc.RrdReader(tmp_path / "r.rrd").stream():
        if c.entity_path == "/frf/x/magnitude_db" and not c.is_static:
            rb = c.to_record_batch()
            col = rb.column([k for k in rb.schema.names if k.endswith("Scalars:scalars")][0])
            mags.append(np.asarray(pa.array(col).flatten()).reshape(-1, 2))
            np.testing.assert_array_equal(rb.column("frequency_mhz").to_numpy(), np.round(f * 1e3).astype(int))
    mag = np.vstack(mags)
    np.testing.assert_allclose(mag[:, 0], 20 * np.log10(np.abs(G)), atol=1e-9)
    np.testing.assert_allclose(mag[:, 1] - mag[:, 0], 20 * np.log10(0.9), atol=1e-9)
    assert mag[np.argmin(abs(f - 570)), 0] > 30  # the resonance peak, 1/(2 zeta) = 50 -> 34 dB
    names = [
        c.to_record_batch()
        for c in rrc.RrdReader(tmp_path / "r.rrd").stream()
        if c.entity_path == "/frf/x/magnitude_db" and c.is_static
    ]
    assert names and names[-1].column("SeriesLines:names").to_pylist()[-1] == ["twin |G| (dB)", "reference |G| (dB)"]
    views = blueprint_views(tmp_path / "r.rrd")
    assert {"frf/x/bode", "frf/x/magnitude_db vs frequency (mHz)", "frf/x/phase_deg vs frequency (mHz)"} <= {
        v["name"] for v in views
    }
    assert not any(v["origin"] == "trajectory" for v in views)


def test_prefixed_runs_get_a_tab_each(tmp_path):
    """Several runs in one recording (cav/scanner/..., clv/scanner/...) each get the full layout."""
    t, ch = _signals(2000)
    with Recorder("afm-twin/test", path=tmp_path / "r.rrd") as rec:
        for prefix in ("cav/", "clv/"):
            for p in ("scanner/reference/x", "scanner/sensor/x", "scanner/error/radial"):
                rec.log_scalars(prefix + p, t, ch[p])
            rec.log_trajectory(
                prefix + "trajectory/planned", np.c_[ch["scanner/reference/x"], ch["scanner/reference/y"]]
            )
        rec.log_config({"a": 1})
    views = blueprint_views(tmp_path / "r.rrd")
    assert [v["name"] for v in views].count("x: reference vs sensor (µm)") == 2
    assert {v["origin"] for v in views if v["class"] == "2D"} == {"cav/trajectory", "clv/trajectory"}
    assert entity_rows(tmp_path / "r.rrd")["clv/scanner/error/radial"] == 2000


def test_disabled_recorder_is_a_noop(tmp_path):
    rec = Recorder.for_run("afm-twin/test", tmp_path, save=False)
    assert not rec.enabled and rec.path is None
    t, ch = _signals(100)
    rec.log_config({"a": 1})
    rec.stream_block(t, None, ch)
    rec.log_scalars("probe/deflection", t, ch["probe/deflection"])
    rec.log_image("image/reconstructed", np.zeros((4, 4)), 0.0)
    rec.log_bode("x", np.array([1.0, 2.0]), np.array([1 + 0j, 1 + 0j]), figure=bode_png)
    rec.close()
    assert list(tmp_path.iterdir()) == []


def test_documented_paths_are_in_the_docstring():
    for p in ENTITY_PATHS:
        stem = p.rsplit("/", 1)[0]
        assert p in catalog.__doc__ or f"{stem}/x|y" in catalog.__doc__, p


# -- interrupted runs --------------------------------------------------------------------------
_CHILD = textwrap.dedent("""
    import os, sys
    import numpy as np
    from twin.io.rerun.recorder import Recorder
    out, mode = sys.argv[1], sys.argv[2]
    rec = Recorder.for_run("afm-twin/test", out, flush_interval_s=0.0)
    rec.log_config({"mode": mode})
    n_blocks = 20
    for k in range(n_blocks):
        t = (np.arange(1000) + 1000 * k) / 20000.0
        rec.stream_block(t, None, {"scanner/sensor/x": np.sin(t), "probe/deflection": np.cos(t)})
        if k == 9:
            if mode == "kill":
                rec.flush()                   # what the periodic flush does during a long run
                os._exit(9)                    # like SIGKILL: no atexit, no close()
            if mode == "keyboard":
                try:
                    raise KeyboardInterrupt
                finally:
                    rec.close()
            if mode == "noclose":
                sys.exit(0)                    # close() never called; atexit must finalise
""")


def _child(tmp_path: Path, mode: str) -> subprocess.CompletedProcess:
    script = tmp_path / "child.py"
    script.write_text(_CHILD)
    return subprocess.run(
        [sys.executable, str(script), str(tmp_path / "run"), mode], capture_output=True, text=True, timeout=60
    )


@pytest.mark.parametrize("mode", ["keyboard", "noclose"])
def test_interrupted_run_leaves_a_valid_recording(tmp_path, mode):
    p = _child(tmp_path, mode)
    assert (p.returncode != 0 and "KeyboardInterrupt" in p.stderr) if mode == "keyboard" else p.returncode == 0, (
        p.stderr
    )
    path = tmp_path / "run" / "recording.rrd"
    assert path.exists(), list((tmp_path / "run").iterdir())
    ok, text = verify(path)
    assert ok, text
    rows = entity_rows(path)
    assert rows["scanner/sensor/x"] == 10_000 and rows["probe/deflection"] == 10_000
    assert blueprint_views(path), "the blueprint is written on the interrupted path too"


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_hard_killed_run_is_readable_and_repairable(tmp_path):
    p = _child(tmp_path, "kill")
    assert p.returncode == 9, p.stderr
    tmp = tmp_path / "run" / ".recording.rrd.tmp"
    assert tmp.exists() and not (tmp_path / "run" / "recording.rrd").exists()
    ok, _ = verify(tmp)
    assert not ok, "without a clean close the file lacks the footer (rerun rrd verify rejects it)"
    assert entity_rows(tmp)["scanner/sensor/x"] == 10_000, "everything flushed before the kill is readable"
    fixed = repair(tmp)
    assert fixed == tmp_path / "run" / "recording.rrd"
    ok, text = verify(fixed)
    assert ok, text
    np.testing.assert_array_equal(
        read_recording(fixed)["scanner/sensor/x"]["values"], np.sin(np.arange(10_000) / 20000.0)
    )
    # the same from the command line, as the README shows it
    import subprocess
    import sys

    again = tmp_path / "again.rrd"
    cli = subprocess.run(
        [sys.executable, "-m", "twin.io.rerun", "repair", str(tmp), str(again)], capture_output=True, text=True
    )
    assert cli.returncode == 0 and again.exists(), cli.stderr
    cli = subprocess.run([sys.executable, "-m", "twin.io.rerun", "verify", str(again)], capture_output=True, text=True)
    assert cli.returncode == 0, cli.stdout + cli.stderr


def test_scenario_ctrl_c_keeps_recording_valid(tmp_path):
    """Through twin.app.scenario: Ctrl-C mid-run -> exit 130, complete false, a valid recording."""
    from twin.app.scenario import Scenario

    t, ch = _signals(5000)

    def main(argv):
        sc = Scenario("rectest", "test")
        with sc.start(argv) as run:
            run.recorder.stream_block(t, None, ch)
            raise KeyboardInterrupt

    with pytest.raises(SystemExit) as e:
        main(["--out", str(tmp_path), "--record-rate", "0"])  # every sample kept, to count them
    assert e.value.code == 130
    import json

    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["complete"] is False and summary["recording"] == "recording.rrd"
    ok, text = verify(tmp_path / "recording.rrd")
    assert ok, text
    assert entity_rows(tmp_path / "recording.rrd")["probe/deflection"] == 5000


def test_a_stop_inside_an_import_is_a_stop(tmp_path):
    """A stop that lands in a compiled module's import surfaces as ImportError("initialization
    failed") caused by the KeyboardInterrupt: still exit 130 with flagged outputs, not exit 1."""
    import json

    from twin.app.scenario import Scenario

    with pytest.raises(SystemExit) as e:
        with Scenario("rectest", "test").start(["--out", str(tmp_path / "run")]):
            try:
                raise KeyboardInterrupt
            except KeyboardInterrupt as stop:
                raise ImportError("initialization failed") from stop
    assert e.value.code == 130
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["complete"] is False


def test_a_stop_before_anything_is_logged_still_leaves_a_readable_recording(tmp_path):
    """However early a run is stopped (here before it touched its recorder), recording.rrd holds
    the run's settings and the default layout; a refused run (bad input) records nothing."""
    import json

    from twin.app.scenario import Scenario
    from twin.core.errors import ConfigError

    def main(argv, error):
        with Scenario("rectest", "test").start(argv):
            raise error

    with pytest.raises(SystemExit) as e:
        main(["--out", str(tmp_path / "early"), "--seed", "7"], KeyboardInterrupt)
    assert e.value.code == 130
    path = tmp_path / "early" / "recording.rrd"
    ok, text = verify(path)
    assert ok, text
    assert entity_rows(path, static=True).get("run/config") == 1, "the run's settings are recorded"
    assert "run/config" in {v["name"] for v in blueprint_views(path)}, "under the default layout"
    assert json.loads((tmp_path / "early" / "summary.json").read_text())["complete"] is False

    with pytest.raises(SystemExit) as e:
        main(["--out", str(tmp_path / "refused")], ConfigError("bad"))
    assert e.value.code == 2 and not (tmp_path / "refused" / "recording.rrd").exists()


# -- live targets ------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_connect_streams_live_and_saves(tmp_path, monkeypatch):
    """--connect (and --spawn reusing a running viewer) against a headless sink on 127.0.0.1.

    The sink is `rerun --serve-relay --save live.rrd`; --spawn finds it listening on its port
    and streams to it instead of starting a viewer (a real spawn needs a display).
    """
    port = _free_port()
    live = tmp_path / "live.rrd"
    # its own process group: `python -m rerun` may run the `rerun` binary as a child, and the
    # stop below must reach both
    srv = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "rerun",
            "--serve-relay",
            "--bind",
            "127.0.0.1",
            "--port",
            str(port),
            "--save",
            str(live),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 15
        while not reachable(f"rerun+http://127.0.0.1:{port}/relay", 0.2):
            assert srv.poll() is None and time.monotonic() < deadline, "rerun server did not start"
            time.sleep(0.1)
        t, ch = _signals(8000)
        rec = Recorder.for_run(
            "afm-twin/test", tmp_path / "run", connect=f"rerun+http://127.0.0.1:{port}/relay", recording_id="connect"
        )
        assert rec.live
        _stream(rec, t, ch, [1000] * 8)
        rec.close()
        monkeypatch.setenv("DISPLAY", ":999")
        rec = Recorder.for_run("afm-twin/test", tmp_path / "spawn", spawn=True, spawn_port=port, recording_id="spawn")
        assert rec.live
        rec.stream_block(t[:500], None, {"probe/deflection": ch["probe/deflection"][:500]})
        rec.close()
    finally:
        os.killpg(srv.pid, signal.SIGINT)  # the relay saves live.rrd and exits
        try:
            srv.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(srv.pid, signal.SIGKILL)
            srv.wait()
    d = read_recording(tmp_path / "run" / "recording.rrd")
    assert set(d) == set(SCALARS)
    np.testing.assert_array_equal(d["probe/deflection"]["values"], ch["probe/deflection"])
    import rerun.chunk as rrc

    reader = rrc.RrdReader(live)
    stores = {s.recording_id: s for s in reader.recordings()}
    assert set(stores) == {"connect", "spawn"}
    rows = {}
    for c in reader.stream(store=stores["connect"]):
        if not c.is_static:
            rows[c.entity_path.strip("/")] = rows.get(c.entity_path.strip("/"), 0) + c.num_rows
    assert all(rows[p] == 8000 for p in SCALARS), rows
    spawned = sum(
        c.num_rows
        for c in reader.stream(store=stores["spawn"])
        if c.entity_path == "/probe/deflection" and not c.is_static
    )
    assert spawned == 500
    assert reader.blueprints(), "the live viewer receives the blueprint"


def test_unreachable_connect_and_headless_spawn_fall_back_to_file(tmp_path, monkeypatch, capsys):
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(var, raising=False)
    port = _free_port()  # nothing listens there
    rec = Recorder.for_run("afm-twin/test", tmp_path, spawn=True, connect=f"rerun+http://127.0.0.1:{port}/relay")
    err = capsys.readouterr().err
    assert "--spawn: no display" in err and "--connect: nothing listens" in err
    assert rec.enabled and not rec.live
    t, ch = _signals(1000)
    rec.stream_block(t, None, ch)
    rec.close()
    assert entity_rows(tmp_path / "recording.rrd")["scanner/sensor/x"] == 1000
    # no file and no live target: disabled
    rec = Recorder.for_run(
        "afm-twin/test", tmp_path / "none", save=False, connect=f"rerun+http://127.0.0.1:{port}/relay"
    )
    assert not rec.enabled
