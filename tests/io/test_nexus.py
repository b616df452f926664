"""NeXus export (twin/io/nexus.py): an NXafm file validated by pynxtools' own validator, and its content."""

from __future__ import annotations

import datetime as dt
import logging
import re

import numpy as np
import pytest

from twin.core.errors import ConfigError
from twin.io.nexus import NXAFM_VERSION, NexusImage, NexusRun, read_nexus_image, write_nexus

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)

h5py = pytest.importorskip("h5py")

#: what pynxtools 0.17.1's validator reports on every NXdata it checks, though the fields have units: its
#: ValidationVisitor._remove_from_req_entities strips "/@units" with str.rstrip (a character set: the field
#: "height" becomes "heigh") and then looks the field up as an attribute, so a required @units of a
#: variadic field (DATA, AXISNAME) is never matched. test_known_false_positives_are_false checks the units.
KNOWN_FALSE = {
    "The required attribute /entry/data/AXISNAME/@units hasn't been supplied.",
    "The required attribute /entry/data/DATA/@units hasn't been supplied.",
}


def _run(n=500, scan_type="spiral", **changes) -> NexusRun:
    t = np.arange(n) / 20_000.0
    th = 2 * np.pi * 30 * t
    xy = np.column_stack([3 * t / t[-1] * np.cos(th), 3 * t / t[-1] * np.sin(th)])
    x = np.linspace(-3, 3, 16)
    img = np.sin(x)[None, :] * np.cos(x)[:, None]
    start = dt.datetime(1999, 12, 31, 12, 0, tzinfo=dt.timezone.utc)
    kw = dict(
        title="test run",
        identifier="runs/test",
        start_time=start,
        end_time=start + dt.timedelta(seconds=3),
        user_name="A. Researcher",
        scan_mode="contact mode",
        description="a test",
        scan_type=scan_type,
        pattern="cav",
        pattern_parameters={"scan_speed_angular": (188.5, "rad/s"), "spiral_radius_outer": (3.0, "um")},
        region_um=(-3.0, 3.0, -3.0, 3.0),
        trajectory_um=xy,
        t_s=t,
        measured_um=xy + 1e-3,
        signal=np.cos(th),
        signal_name="deflection",
        images=[
            NexusImage("deflection", img, x, x, "nm", "planned"),
            NexusImage("height_truth", 2 * img, x, x, "nm", "truth"),
        ],
        cantilever={"spring_constant_n_per_m": 0.2, "resonance_frequency_hz": 13_000.0, "tip_radius_nm": 30.0},
        sample_name="tgq1",
        hardware={"vendor": "v", "name": "n", "model": "m"},
        software_version="0.1.0",
        software_model="afm-twin 0.1.0, MuJoCo 4.1.0",
        collections={
            "twin_stage": {
                "scanner": {"x": {"f_n_hz": 570.0, "zeta": 0.0045}},
                "ok": True,
                "list": [1.0, 2.0],
                "none": None,
            }
        },
    )
    kw.update(changes)
    return NexusRun(**kw)


def validate(path) -> tuple[bool, set[str]]:
    """pynxtools' validator on ``path`` (NXafm): (valid, the problems it logged)."""
    pytest.importorskip("pynxtools")
    from pynxtools.dataconverter.validation import validate_hdf_group_against

    msgs = []

    class Grab(logging.Handler):
        def emit(self, record):
            if record.levelno >= logging.WARNING:
                msgs.append(re.sub(r"^WARNING: ", "", record.getMessage()))

    h = Grab()
    log = logging.getLogger("pynxtools")
    log.addHandler(h)
    try:
        with h5py.File(path, "r") as f:
            ok = validate_hdf_group_against("NXafm", f["entry"], str(path))
    finally:
        log.removeHandler(h)
    return ok, set(msgs)


@pytest.mark.parametrize("scan_type, gzip", [("spiral", 0), ("snake", 0), ("trajectory", 1)])
def test_validates_against_nxafm(tmp_path, scan_type, gzip):
    p = write_nexus(tmp_path / "image.nxs", _run(n=3000, scan_type=scan_type), gzip=gzip)
    ok, problems = validate(p)
    assert problems == KNOWN_FALSE, problems - KNOWN_FALSE


def test_known_false_positives_are_false(tmp_path):
    """The fields the two reports are about exist and carry units."""
    p = write_nexus(tmp_path / "image.nxs", _run())
    with h5py.File(p, "r") as f:
        d = f["entry/data"]
        assert d.attrs["NX_class"] == "NXdata" and d.attrs["signal"] == "deflection"
        for name in ("deflection", "height_truth", "x", "y"):
            assert d[name].attrs["units"] in ("nm", "um"), name


def test_validator_is_not_blind(tmp_path):
    """A file without the required user name and with an undocumented field is reported."""
    p = write_nexus(tmp_path / "image.nxs", _run())
    with h5py.File(p, "r+") as f:
        del f["entry/user/name"]
        f["entry/instrument/cantilever/cantilever_config/colour"] = "red"
    ok, problems = validate(p)
    assert not ok
    assert "The required field /entry/user/name hasn't been supplied." in problems
    assert any("colour" in m for m in problems)


def test_content_and_units(tmp_path):
    r = _run(n=3000)
    p = write_nexus(tmp_path / "image.nxs", r, gzip=1)
    with h5py.File(p, "r") as f:
        assert f.attrs["default"] == "entry" and f.attrs["creator"] == "afm-twin"
        e = f["entry"]
        assert e["definition"][()].decode() == "NXafm" and e["definition"].attrs["version"] == NXAFM_VERSION
        assert e["experiment_technique"][()].decode() == "AFM" and e["scan_mode"][()].decode() == "contact mode"
        assert e["start_time"][()].decode() == "1999-12-31T12:00:00+00:00"
        cc = e["instrument/cantilever/cantilever_config"]
        assert cc["spring_constant"][()] == 0.2 and cc["spring_constant"].attrs["units"] == "N/m"
        assert cc["resonance_frequency"].attrs["units"] == "Hz" and cc["curvature_radius_tip"][()] == 30.0
        sc = e["instrument/scan_environment/spm_scan_control"]
        assert sc["scan_type"][()].decode() == "spiral"
        assert sc["scan_region/scan_range_x"][()] == 6.0 and sc["scan_region/scan_range_x"].attrs["units"] == "um"
        pat = sc["spiral_scan"]
        assert pat["scan_speed_angular"].attrs["units"] == "rad/s"
        assert np.array_equal(pat["trajectory_points"][()], r.trajectory_um)
        assert pat["number_of_trajectory_points"][()] == 3000
        assert pat["trajectory_points"].compression == "gzip"
        log = e["instrument/photo_detector/deflection_sensor/value_log"]
        assert np.array_equal(log["time"][()], r.t_s) and log["value"].attrs["units"] == "nm"
        assert np.array_equal(e["instrument/piezo_sensor/x"][()], r.measured_um[:, 0])
        col = e["instrument/twin_stage"]
        assert col.attrs["NX_class"] == "NXcollection" and col["scanner/x/f_n_hz"][()] == 570.0
        assert "none" not in col
    img, x, y, units = read_nexus_image(p)
    assert np.array_equal(img, r.images[0].image) and units == "nm"
    assert np.array_equal(read_nexus_image(p, "height_truth")[0], r.images[1].image)


def test_bad_content_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="scan_type must be one of"):
        write_nexus(tmp_path / "a.nxs", _run(scan_type="zigzag"))
    with pytest.raises(ConfigError, match="signal has shape"):
        write_nexus(tmp_path / "a.nxs", _run(signal=np.zeros(3)))
    with pytest.raises(ConfigError, match="gzip level must be an integer in 0..9"):
        write_nexus(tmp_path / "a.nxs", _run(), gzip=12)
    with pytest.raises(ConfigError, match="timezone-aware"):
        write_nexus(tmp_path / "a.nxs", _run(end_time=dt.datetime(1999, 1, 1)))
    x = np.arange(3.0)
    with pytest.raises(ConfigError, match="does not match the axes"):
        write_nexus(tmp_path / "a.nxs", _run(images=[NexusImage("deflection", np.zeros((2, 2)), x, x)]))
    assert not (tmp_path / "a.nxs").exists()


def test_constant_force_images_validate(tmp_path):
    """A constant-force run's NeXus file: the height as the signal, the error image among the auxiliary signals."""
    x = np.linspace(-3.0, 3.0, 24)
    img = np.add.outer(x, x)
    run = _run(
        n=2000,
        images=[
            NexusImage("height", img, x, x, "nm", "Height (planned positions)"),
            NexusImage("height_measured_positions", img, x, x, "nm", "Height (measured positions)"),
            NexusImage("height_truth", img, x, x, "nm", "Truth"),
            NexusImage("error", 0.01 * img, x, x, "nm", "Error (deflection - set-point)"),
        ],
    )
    p = write_nexus(tmp_path / "image.nxs", run)
    ok, problems = validate(p)
    assert problems == KNOWN_FALSE, problems - KNOWN_FALSE
    img_read, _, _, units = read_nexus_image(p)
    assert units == "nm" and np.allclose(img_read, img)
    err, *_ = read_nexus_image(p, "error")
    assert np.allclose(err, 0.01 * img)
