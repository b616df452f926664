"""twin.image(): one call for one image, the same scan as the imaging pipeline's stages called by
hand; ScanResult's images, metrics, files and recording; bad arguments refused before anything runs."""

from __future__ import annotations

import json

import numpy as np
import pytest

import twin
from twin.core.errors import ConfigError


@pytest.fixture(scope="module")
def quick():
    return twin.image(quick=True)


def test_image_is_the_pipeline_run_by_hand(quick):
    """The same trajectory, acquisition, images and metrics as run_scan + form_images +
    image_quality_summary called with the scenario's quick settings."""
    from controllers.loops import ControllerSection
    from twin.core.parameters import StageConfig
    from twin.imaging import ImagingConfig, form_images, image_quality_summary, run_scan

    s = ImagingConfig(curves=24, radius_um=3.0, frames=6).validate()
    traj, run, acq, info = run_scan(StageConfig(), ControllerSection().controller, s, show_progress=False)
    images, _, truth = form_images(acq, traj, StageConfig())
    t2, r2, a2, i2 = quick  # unpacks as run_scan's 4-tuple
    assert len(quick) == 4 and quick[0] is t2
    np.testing.assert_array_equal(a2.deflection_nm, acq.deflection_nm)
    for name in ("planned", "measured"):
        np.testing.assert_array_equal(quick.images[name], images[name])
    np.testing.assert_array_equal(quick.truth_nm, truth)
    assert quick.quality() == image_quality_summary(images, truth, traj.pixel_pitch_um, StageConfig())
    assert abs(quick.quality()["planned"]["step_height_nm"] - 20.0) < 1.0
    assert quick.settings.curves == 24 and quick.traj.t_total_s == traj.t_total_s


def test_save_writes_the_scenarios_files_and_record_a_readable_recording(quick, tmp_path):
    from twin.io.gwyddion import read_gsf
    from twin.io.rerun.readback import entity_rows, read_recording
    from twin.io.rerun.repair import verify

    written = quick.save(tmp_path / "out")
    assert sorted(p.name for p in written) == [
        "image.gsf",
        "image.gwy",
        "image.nxs",
        "image.png",
        "image_planned.png",
        "quality.json",
        "samples.gxyzf",
    ]
    assert json.loads((tmp_path / "out" / "quality.json").read_text())["planned"]["ssim"] == pytest.approx(
        quick.quality()["planned"]["ssim"], rel=1e-12
    )
    gsf = read_gsf(tmp_path / "out" / "image.gsf")
    np.testing.assert_allclose(gsf.image_nm, quick.images["planned"], rtol=1e-6, atol=1e-6)
    rrd = quick.record(tmp_path / "run.rrd")
    assert verify(rrd)[0]
    deflection = read_recording(rrd)["probe/deflection"]["values"]
    assert len(deflection) > 100 and np.nanmax(deflection) > 10  # the lever on the pillars
    assert any(path.startswith("image/") for path in entity_rows(rrd))  # the frames of the image
    assert quick.plot().axes  # the figure, with its panels
    with pytest.raises(ConfigError, match="did you mean 'nexus'"):
        quick.save(tmp_path / "refused", formats=("nexsu",))
    assert not (tmp_path / "refused").exists() or not any((tmp_path / "refused").iterdir())


def test_keywords_pattern_and_sample(tmp_path):
    r = twin.image(quick=True, pattern="raster", freq_hz=10.0, curves=16)
    assert r.traj.region == "square" and r.settings.mode == "raster" and r.settings.curves == 16
    assert "raster" in repr(r).lower()


def test_bad_arguments_are_refused_before_anything_runs():
    with pytest.raises(ConfigError, match="did you mean 'curves'"):
        twin.image(curve=12)
    with pytest.raises(ConfigError, match="curves"):
        twin.image(curves=-3)
    with pytest.raises(ConfigError):
        twin.image(sample="no-such-sample")


def test_twin_exports_its_names_lazily():
    assert set(twin.__all__) >= {"image", "ScanResult", "ImagingConfig", "StageConfig"}
    assert twin.ScanResult is __import__("twin.imaging.result", fromlist=["ScanResult"]).ScanResult
    with pytest.raises(AttributeError):
        twin.no_such_name  # noqa: B018
