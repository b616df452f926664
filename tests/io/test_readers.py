"""The Gwyddion exports read by other AFM readers: TopoStats' AFMReader and pycroscopy's SciFiReaders
(optional test dependencies; skipped when missing).

The twin's images are square. Both readers have quirks on other files (README "Exports"): AFMReader
0.0.7 reshapes a data field as (xres, yres), so a non-square image comes back scrambled, and
SciFiReaders 0.12 spaces its axes np.linspace(0, real, n), a pitch of real / (n - 1), from 0
(the offsets are dropped)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import numpy as np
import pytest

from twin.io.gwyddion import write_gwy

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)

PIXEL_UM = 0.25


def _image():
    y, x = np.mgrid[0:24, 0:24]
    img = 20.0 + 20.0 * ((x // 6 + y // 6) % 2)  # a 20 nm checkerboard, row 0 = lowest y
    img[0, 0] = np.nan  # one pixel without data: masked, filled with the mean
    return img


@pytest.fixture
def gwy(tmp_path):
    img = _image()
    p = write_gwy(
        tmp_path / "image.gwy",
        img,
        PIXEL_UM,
        title="Deflection",
        channels={"Truth": 2 * img},
        meta={"mode": "cav", "closed_loop": True},
    )
    return p, img


def _expected_stored(img):
    """What the file holds: the top row first (Gwyddion's orientation), NaN pixels as the valid mean."""
    fill = np.nanmean(img)
    return np.where(np.isfinite(img), img, fill)[::-1]


@pytest.mark.skipif(importlib.util.find_spec("AFMReader") is None, reason="AFMReader not installed")
def test_afmreader_reads_the_gwy(gwy):
    """AFMReader 0.0.7 looped forever on a boolean component; run it in a subprocess with a timeout."""
    p, img = gwy
    code = (
        "import json, sys; from AFMReader import gwy; "
        "a, px = gwy.load_gwy(sys.argv[1], 'Deflection'); "
        "print(json.dumps({'img': a.tolist(), 'px': float(px)}))"
    )
    r = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["px"] == pytest.approx(PIXEL_UM * 1e3)  # nm per pixel
    assert np.allclose(np.array(out["img"]), _expected_stored(img))  # nm


@pytest.mark.skipif(importlib.util.find_spec("SciFiReaders") is None, reason="SciFiReaders not installed")
def test_scifireaders_reads_the_gwy(gwy):
    import warnings

    p, img = gwy
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import SciFiReaders

        datasets = SciFiReaders.GwyddionReader(str(p)).read()
    by_title = {d.title: d for d in datasets}
    assert {"Deflection", "Truth"} <= set(by_title)
    d = by_title["Deflection"]
    assert d.units == "m"
    assert np.allclose(np.asarray(d) * 1e9, _expected_stored(img))
    assert np.allclose(np.asarray(by_title["Truth"]) * 1e9, _expected_stored(2 * img))
    x = np.asarray(d.dim_0.values)
    assert x.size == 24 and x[0] == 0 and x[-1] == pytest.approx(24 * PIXEL_UM * 1e-6)  # metres: the real size


@pytest.mark.skipif(importlib.util.find_spec("SciFiReaders") is None, reason="SciFiReaders not installed")
@pytest.mark.xfail(
    strict=True,
    raises=TypeError,
    reason="SciFiReaders 0.12.7's .gsf reader sets `units = metadata['XYUnits'],` (a tuple: the "
    "trailing comma) and sidpy refuses it, for every .gsf; Gwyddion's own --check accepts "
    "the file (tests/io/test_export.py). Strict: passes the day the reader is fixed",
)
def test_scifireaders_reads_the_gsf(tmp_path):
    import warnings

    from twin.io.gwyddion import write_gsf

    img = _image()
    p = write_gsf(tmp_path / "image.gsf", img, PIXEL_UM, title="Deflection")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import SciFiReaders

        d = SciFiReaders.GwyddionReader(str(p)).read()[0]
    assert np.allclose(np.asarray(d) * 1e9, img[::-1], equal_nan=True)
