"""scenarios/imaging.py with --sample FILE: TGQ1 as a 10 nm height map against the box-pillar grating, the
twin's own image.gwy read back as a sample, a map too small for the scan refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from twin.model.grating import TGQ1Grating

from conftest import run_script

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scenarios" / "imaging.py"


def _run(*args):
    return run_script(SCRIPT, "--quick", "--no-record", "--no-progress", *args)


@pytest.fixture(scope="module")
def box_and_map(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("heightmap")
    pitch, half = 0.01, 4.5  # µm: TGQ1 at 10 nm pixels over ±4.5 µm (900 x 900)
    x = (np.arange(int(round(2 * half / pitch))) + 0.5) * pitch - half
    X, Y = np.meshgrid(x, x)
    np.save(tmp / "tgq1.npy", TGQ1Grating().height_nm(X, Y))
    r_box = _run("--out", str(tmp / "box"))
    r_map = _run(
        "--sample",
        str(tmp / "tgq1.npy"),
        "--set",
        f"sample.size_um={2 * half}",
        "--out",
        str(tmp / "map"),
        "--set",
        "sample.lattice=2d",
        "--set",
        "sample.two_level=true",
    )  # the user says it is TGQ1
    assert r_box.returncode == 0, r_box.stderr
    assert r_map.returncode == 0, r_map.stderr
    return tmp


def _one_contact_indentation_nm() -> float:
    """How deep the tip indents a top of the box grating at rest, in its one contact (nm): a face of
    the height map can read higher than the box's by at most this, when MuJoCo's height field gives
    the resting tip n > 1 contacts that share the load (each indents ~1/n as deep: the soft contact
    is nearly linear)."""
    import mujoco
    from mujoco import rollout

    from twin.core.parameters import StageConfig
    from twin.model.stage import Stage

    stage = Stage(StageConfig(), scene="lever")
    m, spec = stage.model, stage.state_spec
    top, _ = stage.require_pillars("the check").rest_points_um()
    stage.reset(-top)
    nstep = int(round(2.0 / m.opt.timestep))  # 2 ms: the lever settles
    s0 = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, stage.data, s0, spec)
    states, _ = rollout.rollout(
        m,
        mujoco.MjData(m),
        s0[None],
        np.tile(stage.data.ctrl, (1, nstep, 1)),
        control_spec=mujoco.mjtState.mjSTATE_CTRL.value,
    )
    mujoco.mj_setState(m, stage.data, states[0, -1], spec)
    mujoco.mj_forward(m, stage.data)
    assert stage.data.ncon == 1
    return -float(stage.data.contact[0].dist) * 1e3


def test_tgq1_height_map_images_like_the_box_grating(box_and_map):
    """The same grating as a 10 nm-pixel height map and as boxes: the faces (floor and tops) read the
    same to 1e-3 nm (measured 4e-6 nm): the map's quasi-static pass rests the lever at the one-contact
    equilibrium that the box's faces give (a dense pass on the map reads high by up to 0.17 nm where
    the tip sits on a triangle edge of the height field and two contacts share the load), the edges
    by the pixel pitch."""
    from scipy.ndimage import maximum_filter, minimum_filter

    from twin.io.nexus import read_nexus_image

    tmp = box_and_map
    a = read_nexus_image(tmp / "map" / "image.nxs")[0]
    b = read_nexus_image(tmp / "box" / "image.nxs")[0]
    truth = np.nan_to_num(read_nexus_image(tmp / "box" / "image.nxs", "height_truth")[0], nan=0.0)
    edge = (maximum_filter(truth, 3) - minimum_filter(truth, 3)) > 1.0  # pixels next to a step
    ok = np.isfinite(a) & np.isfinite(b)
    faces = ok & ~edge
    assert faces.sum() > 0.5 * ok.sum()
    floor, top = faces & (truth < 10), faces & (truth > 10)
    delta_nm = _one_contact_indentation_nm()  # 0.415 nm under the adhesion of air
    assert 0.2 < delta_nm < 1.0, delta_nm
    for face in (floor, top):  # the one-contact rest of either (the surface pass's table, the box's face)
        assert np.max(np.abs(a - b)[face]) < 1e-3
    # at the edges the map's pixel pitch: an edge lies between two pixel centres, 5 nm from either,
    # and the map's dilation slopes across that pixel where the box is vertical (0.63 nm rms)
    rms_all = float(np.sqrt(np.mean((a - b)[ok] ** 2)))
    assert rms_all < 1.0, rms_all
    s_map = json.loads((tmp / "map" / "summary.json").read_text())
    s_box = json.loads((tmp / "box" / "summary.json").read_text())
    # auto: the quasi-static pass on the map's surface, its check accepted (the box: events)
    assert s_map["sample"] == "heightmap" and s_map["run_info"]["lever_stepping_used"] == "quasi-static"
    assert s_map["run_info"]["quasi_static"]["accepted"]
    assert abs(s_map["step_height_nm"] - s_box["step_height_nm"]) < delta_nm  # measured 0.001 nm (MuJoCo 4.2)
    assert abs(s_map["period_um"] - s_box["period_um"]) < 0.01


def test_the_twins_own_gwy_is_a_sample(box_and_map):
    """Round trip: an exported image.gwy (channel 0, the deflection image) read back as a height map."""
    from twin.core.parameters import StageConfig
    from twin.io.gwyddion import read_gsf
    from twin.model.samples import build_sample, with_sample

    out = box_and_map / "box"
    s = build_sample(with_sample(StageConfig(), "heightmap", {"path": str(out / "image.gwy")}))
    img = read_gsf(out / "image.gsf")
    assert s.height.shape == img.image_nm.shape
    assert s.pitch_um == pytest.approx(img.pixel_x_um)
    inside = np.isfinite(img.image_nm)  # outside the disc the .gwy holds the mean of the valid pixels
    expect = img.image_nm - np.nanmin(np.where(inside, img.image_nm, np.nan))
    lowest = float(np.min(np.where(inside, img.image_nm, np.nanmean(img.image_nm))))
    assert np.allclose(s.height[inside], (img.image_nm - lowest)[inside])
    assert np.nanmax(np.abs(expect)) > 15  # the 20 nm steps


def test_map_too_small_for_the_scan_is_refused(tmp_path):
    np.save(tmp_path / "small.npy", np.zeros((50, 50)))
    r = _run("--sample", str(tmp_path / "small.npy"), "--set", "sample.size_um=4", "--out", str(tmp_path / "o"))
    assert r.returncode == 2, r.stderr
    assert "imaging.radius_um = 3 µm is larger than the sample 'heightmap' (extent 2 µm" in r.stderr, r.stderr


def _write_gsf(path: Path, z_m: np.ndarray, size_m: float) -> Path:
    """A Gwyddion Simple Field file written here, not by the twin: text header, NUL padding to a
    multiple of 4 bytes, little-endian float32 heights (Gwyddion's GSF specification)."""
    ny, nx = z_m.shape
    head = (
        f"Gwyddion Simple Field 1.0\nXRes = {nx}\nYRes = {ny}\nXReal = {size_m}\nYReal = {size_m}\n"
        f"XYUnits = m\nZUnits = m\nTitle = lines\n"
    ).encode()
    path.write_bytes(head + b"\0" * (4 - len(head) % 4) + z_m.astype("<f4").tobytes())
    return path


@pytest.mark.slow  # 3 imaging runs of a height map, stepped densely (~20 s); the estimator's logic is
# tested in the default suite on images (tests/imaging/test_image_metrics.py::test_a_line_grating_reports_its_own_period)
def test_a_users_line_grating_reports_its_period_or_says_why_not(tmp_path):
    """45 nm lines of 2.5 µm period as a .gsf: over a 12 µm field (4.8 periods) the period within 2 %;
    over 6 µm (2.4 periods) null with the reason; declared a two-level 1-D grating, its period and its
    step however few periods. Never a 2-D lattice's number (1.70 µm on the 12 µm field)."""
    n, size = 140, 14.0e-6
    x = (np.arange(n) + 0.5) * size / n - size / 2
    X, _ = np.meshgrid(x, x)
    gsf = _write_gsf(tmp_path / "lines.gsf", 45e-9 * (np.mod(X * 1e6, 2.5) < 1.25), size)

    def summary(*args):
        r = _run("--sample", str(gsf), "--out", str(tmp_path / "o"), *args)
        assert r.returncode == 0, r.stderr
        return json.loads((tmp_path / "o" / "summary.json").read_text())

    wide = summary("--radius-um", "6", "--curves", "64")
    assert wide["period_reason"] is None and abs(wide["period_um"] / 2.5 - 1) < 0.02, wide["period_um"]
    assert wide["step_height_nm"] is None and "two levels" in wide["step_height_reason"]
    narrow = summary()
    assert narrow["period_um"] is None and "fits only 2.4 times in the field" in narrow["period_reason"]
    declared = summary("--set", "sample.lattice=1d", "--set", "sample.two_level=true")
    assert declared["period_reason"] is None and abs(declared["period_um"] / 2.5 - 1) < 0.05
    assert abs(declared["step_height_nm"] - 45.0) < 2.0
