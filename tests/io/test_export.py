"""Gwyddion exports: byte layout against the format specs, round trips, gwyfile read-back,
and Gwyddion itself (``--identify``, ``--check``, ``--convert-to-gwy``) where it is installed."""

from __future__ import annotations

import os
import shutil
import subprocess

import numpy as np
import pytest

from twin.core.errors import ConfigError
from twin.io.gwyddion import (
    GSF_MAGIC,
    GXYZF_MAGIC,
    gsf_bytes,
    gxyzf_bytes,
    read_gsf,
    read_gxyzf,
    write_gsf,
    write_gwy,
    write_gxyzf,
)
from twin.model.grating import TGQ1Grating
from twin.core.parameters import TGQ1Config

GWYDDION = shutil.which("gwyddion")
needs_gwyddion = pytest.mark.skipif(GWYDDION is None, reason="gwyddion not installed (apt-get install gwyddion)")


def disc_image(n=64, radius_um=6.0, x0_um=-6.0, y0_um=-6.0):
    """Tip-convolved TGQ1 truth on an n x n grid over [x0, x0 + 2r], NaN outside the disc."""
    px = 2 * radius_um / n
    x = x0_um + (np.arange(n) + 0.5) * px
    y = y0_um + (np.arange(n) + 0.5) * px
    X, Y = np.meshgrid(x, y)
    img = TGQ1Grating(TGQ1Config()).tip_height_nm(X, Y, 20.0) + 0.01 * X  # a tilt makes rows distinct
    img[np.hypot(X - x0_um - radius_um, Y - y0_um - radius_um) > radius_um] = np.nan
    return img, px


def header_and_data(buf: bytes, magic: bytes, data_bytes: int):
    """Header text, index of the first NUL, and the data start implied by the data size."""
    nul = buf.index(b"\0", len(magic))
    start = len(buf) - data_bytes
    assert buf[nul:start] == b"\0" * (start - nul)  # only NULs between header and data
    return buf[len(magic) : nul].decode(), nul, start


def run_gwyddion(tmp_path, *args):
    env = {**os.environ, "HOME": str(tmp_path)}  # gwyddion writes ~/.gwyddion
    return subprocess.run([GWYDDION, *args], capture_output=True, text=True, env=env, timeout=60)


# ------------------------------------------------------------------------------------------
# .gsf
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("title", ["a" * k for k in range(1, 5)])  # all 4 header lengths mod 4
def test_gsf_layout_matches_spec(title):
    img, px = disc_image(16)
    buf = gsf_bytes(img, px, -6.0, -6.0, title=title)
    assert buf.startswith(GSF_MAGIC)
    text, nul, start = header_and_data(buf, GSF_MAGIC, 4 * 16 * 16)
    # spec: 1..4 NULs, data start aligned to 4 (the reader jumps to nul + 4 - nul % 4)
    assert start % 4 == 0 and 1 <= start - nul <= 4 and start == nul + 4 - nul % 4
    kv = dict(line.split(" = ", 1) for line in text.splitlines())
    assert kv["XRes"] == "16" and kv["YRes"] == "16" and kv["Title"] == title
    assert kv["XYUnits"] == "m" and kv["ZUnits"] == "m"
    assert float(kv["XReal"]) == pytest.approx(12e-6) and float(kv["YReal"]) == pytest.approx(12e-6)
    assert float(kv["XOffset"]) == pytest.approx(-6e-6) and float(kv["YOffset"]) == pytest.approx(-6e-6)
    data = np.frombuffer(buf[start:], dtype="<f4")
    assert data.size == 16 * 16
    # row-major, top row (largest y) first, metres
    np.testing.assert_array_equal(data.reshape(16, 16), (img[::-1] * 1e-9).astype("<f4"))


def test_gsf_round_trip_offsets_and_meta(tmp_path):
    img, px = disc_image(48, radius_um=4.0, x0_um=1.5, y0_um=-2.0)
    p = write_gsf(
        tmp_path / "img.gsf", img, px, 1.5, -2.0, title="Deflection", extra_meta={"Mode": "cav", "FreqHz": 30.0}
    )
    r = read_gsf(p)
    assert r.image_nm.shape == img.shape
    np.testing.assert_array_equal(np.isnan(r.image_nm), np.isnan(img))
    ok = np.isfinite(img)
    assert np.max(np.abs(r.image_nm[ok] - img[ok])) < 1e-5  # float32 of metres: ~1e-7 relative
    assert r.pixel_um == pytest.approx(px) and r.pixel_y_um == pytest.approx(px)
    assert (r.x0_um, r.y0_um) == (pytest.approx(1.5), pytest.approx(-2.0))
    assert r.title == "Deflection" and r.meta == {"Mode": "cav", "FreqHz": "30.0"}
    assert sorted(os.listdir(tmp_path)) == ["img.gsf"]  # no temp file left behind


def test_gsf_default_origin_centred_and_mask_argument():
    img = np.arange(12.0).reshape(3, 4)
    mask = np.zeros_like(img, dtype=bool)
    mask[1, 2] = True
    buf = gsf_bytes(img, 0.5, mask=mask)
    text, _, start = header_and_data(buf, GSF_MAGIC, 4 * 12)
    kv = dict(line.split(" = ", 1) for line in text.splitlines())
    assert float(kv["XOffset"]) == pytest.approx(-1e-6) and float(kv["YOffset"]) == pytest.approx(-0.75e-6)
    data = np.frombuffer(buf[start:], dtype="<f4").reshape(3, 4)[::-1]
    assert np.isnan(data[1, 2]) and np.isfinite(np.delete(data.ravel(), 6)).all()


# ------------------------------------------------------------------------------------------
# .gwy
# ------------------------------------------------------------------------------------------
def test_gwy_read_back_with_gwyfile(tmp_path):
    gwyfile = pytest.importorskip("gwyfile")
    img, px = disc_image(40)
    truth = np.nan_to_num(img, nan=0.0) - 3.0
    p = write_gwy(
        tmp_path / "img.gwy", img, px, -6.0, -6.0, title="Z", channels={"Truth": truth}, meta={"Mode": "cav", "R": "6"}
    )
    c = gwyfile.load(str(p))
    d = c["/0/data"]
    assert (d["xres"], d["yres"]) == (40, 40)
    assert d["xreal"] == pytest.approx(12e-6) and d["yreal"] == pytest.approx(12e-6)
    assert d["xoff"] == pytest.approx(-6e-6) and d["yoff"] == pytest.approx(-6e-6)
    assert d["si_unit_xy"]["unitstr"] == "m" and d["si_unit_z"]["unitstr"] == "m"
    assert c["/0/data/title"] == "Z" and c.typecodes["/0/data/title"] == "s"  # not a 'c' char item
    data = d.data[::-1] / 1e-9
    mask = c["/0/mask"].data[::-1] > 0.5
    np.testing.assert_array_equal(mask, np.isnan(img))
    assert np.isfinite(data).all()
    np.testing.assert_allclose(data[~mask], img[~mask], atol=1e-9)
    np.testing.assert_allclose(data[mask], np.nanmean(img), rtol=1e-12)  # documented fill value
    assert c["/1/data/title"] == "Truth"
    np.testing.assert_allclose(c["/1/data"].data[::-1] / 1e-9, truth, atol=1e-9)
    assert "/1/mask" not in c  # truth has no invalid pixel and no mask was given
    assert dict(c["/0/meta"]) == {"Mode": "cav", "R": "6"}


def test_gwy_explicit_mask_applies_to_all_channels(tmp_path):
    gwyfile = pytest.importorskip("gwyfile")
    img = np.ones((5, 6))
    mask = np.zeros((5, 6), dtype=bool)
    mask[0, :2] = True
    p = write_gwy(tmp_path / "m.gwy", img, 0.1, mask=mask, channels={"Other": 2 * img})
    c = gwyfile.load(str(p))
    for i in (0, 1):
        np.testing.assert_array_equal(c[f"/{i}/mask"].data[::-1] > 0.5, mask)


# ------------------------------------------------------------------------------------------
# .gxyzf
# ------------------------------------------------------------------------------------------
def spiral(n=2000, r_um=6.0, turns=20):
    t = np.linspace(0, 2 * np.pi * turns, n)
    r = r_um * t / t[-1]
    x, y = r * np.cos(t), r * np.sin(t)
    return x, y, TGQ1Grating(TGQ1Config()).height_nm(-x, -y)


@pytest.mark.parametrize("title", ["d" * k for k in range(1, 9)])  # all 8 header lengths mod 8
def test_gxyzf_layout_matches_spec(title):
    x, y, z = spiral(10)
    buf = gxyzf_bytes(x, y, z, titles=title)
    assert buf.startswith(GXYZF_MAGIC)
    text, nul, start = header_and_data(buf, GXYZF_MAGIC, 8 * 3 * 10)
    assert start % 8 == 0 and 1 <= start - nul <= 8 and start == nul + 8 - nul % 8
    kv = dict(line.split(" = ", 1) for line in text.splitlines())
    assert kv == {"NChannels": "1", "NPoints": "10", "XYUnits": "m", "ZUnits1": "m", "Title1": title}
    pts = np.frombuffer(buf[start:], dtype="<f8").reshape(10, 3)
    np.testing.assert_array_equal(pts[:, 0], x * 1e-6)
    np.testing.assert_array_equal(pts[:, 1], -y * 1e-6)
    np.testing.assert_array_equal(pts[:, 2], z * 1e-9)


def test_gxyzf_round_trip_two_channels(tmp_path):
    x, y, z = spiral()
    p = write_gxyzf(
        tmp_path / "raw.gxyzf",
        x,
        y,
        np.column_stack([z, z + 1]),
        titles=["Deflection", "Truth"],
        extra_meta={"FsHz": 20000},
    )
    d = read_gxyzf(p)
    np.testing.assert_allclose(d.x_um, x, rtol=1e-15, atol=1e-12)
    np.testing.assert_allclose(d.y_um, y, rtol=1e-15, atol=1e-12)
    np.testing.assert_allclose(d.z_nm[:, 0], z, atol=1e-9)
    np.testing.assert_allclose(d.z_nm[:, 1], z + 1, atol=1e-9)
    assert d.titles == ["Deflection", "Truth"] and d.meta == {"FsHz": "20000"}


# ------------------------------------------------------------------------------------------
# Gwyddion itself
# ------------------------------------------------------------------------------------------
@pytest.fixture
def three_files(tmp_path):
    img, px = disc_image(64)
    x, y, z = spiral()
    return (
        {
            "gsf": write_gsf(tmp_path / "img.gsf", img, px, -6.0, -6.0, title="Deflection", extra_meta={"Mode": "cav"}),
            "gwy": write_gwy(
                tmp_path / "img.gwy", img, px, -6.0, -6.0, title="Deflection", channels={"Truth": np.nan_to_num(img)}
            ),
            "gxyzf": write_gxyzf(tmp_path / "raw.gxyzf", x, y, z),
        },
        img,
        (x, y, z),
    )


@needs_gwyddion
def test_gwyddion_identifies_and_checks_exports(tmp_path, three_files):
    files, _, _ = three_files
    expected = {"gsf": "[gsffile,", "gwy": "[gwyfile,", "gxyzf": "[gxyzfile,"}
    for kind, path in files.items():
        ident = run_gwyddion(tmp_path, "--identify", str(path))
        assert ident.returncode == 0 and expected[kind] in ident.stdout, ident
        check = run_gwyddion(tmp_path, "--check", str(path))
        # --check reports problems on stdout or stderr (load errors go to stderr)
        assert check.returncode == 0 and check.stdout == "" and check.stderr == "", check


@needs_gwyddion
def test_gwyddion_check_is_not_blind(tmp_path, three_files):
    """Negative control: a truncated .gsf makes --check complain and the conversion fail."""
    files, _, _ = three_files
    bad = tmp_path / "bad.gsf"
    bad.write_bytes(files["gsf"].read_bytes()[:-100])
    check = run_gwyddion(tmp_path, "--check", str(bad))
    assert (check.stdout + check.stderr).strip() != ""
    assert run_gwyddion(tmp_path, f"--convert-to-gwy={tmp_path / 'bad.gwy'}", str(bad)).returncode == 1


@needs_gwyddion
def test_gwyddion_converts_exports_and_keeps_values(tmp_path, three_files):
    gwyfile = pytest.importorskip("gwyfile")
    files, img, (x, y, z) = three_files
    out = {}
    for kind, path in files.items():
        out[kind] = tmp_path / f"conv_{kind}.gwy"
        r = run_gwyddion(tmp_path, f"--convert-to-gwy={out[kind]}", str(path))
        assert r.returncode == 0, r
    # .gsf: Gwyddion turns the NaN pixels into a mask and keeps the metres
    c = gwyfile.load(str(out["gsf"]))
    d = c["/0/data"]
    assert d["si_unit_xy"]["unitstr"] == "m" and d["si_unit_z"]["unitstr"] == "m"
    assert d["xreal"] == pytest.approx(12e-6) and d["xoff"] == pytest.approx(-6e-6)
    np.testing.assert_array_equal(c["/0/mask"].data[::-1] > 0.5, np.isnan(img))
    ok = np.isfinite(img)
    np.testing.assert_allclose(d.data[::-1][ok] / 1e-9, img[ok], atol=1e-5)
    assert c["/0/data/title"] == "Deflection" and c["/0/meta"]["Mode"] == "cav"
    # .gwy: both channels and the mask survive Gwyddion's own load/save
    c = gwyfile.load(str(out["gwy"]))
    assert c["/0/data/title"] == "Deflection" and c["/1/data/title"] == "Truth"
    np.testing.assert_array_equal(c["/0/mask"].data[::-1] > 0.5, np.isnan(img))
    # .gxyzf: imported as XYZ surface with the same points (metres, y negated)
    c = gwyfile.load(str(out["gxyzf"]))
    s = c["/surface/0"]
    assert s["si_unit_xy"]["unitstr"] == "m" and s["si_unit_z"]["unitstr"] == "m"
    pts = np.asarray(s["data"]).reshape(-1, 3)
    assert pts.shape[0] == x.size
    np.testing.assert_allclose(pts, np.column_stack([x * 1e-6, -y * 1e-6, z * 1e-9]), rtol=0, atol=1e-20)


# ------------------------------------------------------------------------------------------
# bad input
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "image, pixel, match",
    [
        (np.zeros((0, 4)), 0.1, "non-empty 2-D"),
        (np.zeros(5), 0.1, "non-empty 2-D"),
        (np.full((3, 3), np.nan), 0.1, "no finite pixel"),
        ([["a", "b"]], 0.1, "array of numbers"),
        (np.ones((3, 3)), 0.0, "pixel_um"),
        (np.ones((3, 3)), -1.0, "pixel_um"),
        (np.ones((3, 3)), float("nan"), "pixel_um"),
        (np.ones((3, 3)), float("inf"), "pixel_um"),
    ],
)
def test_image_exports_reject_bad_input(tmp_path, image, pixel, match):
    with pytest.raises(ConfigError, match=match):
        write_gsf(tmp_path / "x.gsf", image, pixel)
    with pytest.raises(ConfigError, match=match):
        write_gwy(tmp_path / "x.gwy", image, pixel)
    assert not list(tmp_path.iterdir())  # nothing written, no temp file


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(x0_um=float("nan")), "x0_um"),
        (dict(title="two\nlines"), "title"),
        (dict(extra_meta={"1bad": 1}), "identifier"),
        (dict(extra_meta={"has space": 1}), "identifier"),
        (dict(extra_meta={"XRes": 3}), "reserved"),
        (dict(extra_meta={"Note": "a\nb"}), "one line"),
        (dict(mask=np.zeros((2, 2), dtype=bool)), "mask"),
    ],
)
def test_gsf_rejects_bad_options(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        gsf_bytes(np.ones((3, 3)), 0.1, **kwargs)


def test_gwy_rejects_mismatched_channel(tmp_path):
    with pytest.raises(ConfigError, match="channels"):
        write_gwy(tmp_path / "x.gwy", np.ones((3, 3)), 0.1, channels={"Truth": np.ones((3, 4))})


@pytest.mark.parametrize(
    "x, y, z, titles, match",
    [
        ([], [], [], "d", "empty"),
        ([0.0, 1.0], [0.0], [1.0, 2.0], "d", "same number"),
        ([0.0, 1.0], [0.0, 1.0], [1.0, 2.0, 3.0], "d", "same number"),
        ([0.0, np.nan], [0.0, 1.0], [1.0, 2.0], "d", "x_um has non-finite"),
        ([0.0, 1.0], [0.0, 1.0], [1.0, np.inf], "d", "z_nm has non-finite"),
        ([0.0, 1.0], [0.0, 1.0], [[1.0, 2.0], [3.0, 4.0]], "d", "titles"),
        ([0.0, 1.0], [0.0, 1.0], np.zeros((2, 2, 2)), "d", r"\(n,\) or \(n, k\)"),
    ],
)
def test_gxyzf_rejects_bad_input(tmp_path, x, y, z, titles, match):
    with pytest.raises(ConfigError, match=match):
        write_gxyzf(tmp_path / "x.gxyzf", x, y, z, titles=titles)
    assert not list(tmp_path.iterdir())


def test_failed_write_keeps_previous_file(tmp_path):
    p = write_gsf(tmp_path / "img.gsf", np.ones((4, 4)), 0.1)
    before = p.read_bytes()
    with pytest.raises(ConfigError):
        write_gsf(p, np.ones((4, 4)), -0.1)
    assert p.read_bytes() == before


def test_readers_reject_foreign_and_truncated_files(tmp_path):
    junk = tmp_path / "junk.gsf"
    junk.write_bytes(b"hello world\n")
    with pytest.raises(ConfigError, match="magic"):
        read_gsf(junk)
    with pytest.raises(ConfigError, match="magic"):
        read_gxyzf(junk)
    p = write_gsf(tmp_path / "img.gsf", np.ones((4, 4)), 0.1)
    p.write_bytes(p.read_bytes()[:-4])
    with pytest.raises(ConfigError, match="expected"):
        read_gsf(p)
    q = write_gxyzf(tmp_path / "raw.gxyzf", [0.0, 1.0], [0.0, 1.0], [1.0, 2.0])
    q.write_bytes(q.read_bytes()[:-8])
    with pytest.raises(ConfigError, match="multiple"):
        read_gxyzf(q)
