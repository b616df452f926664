"""Height maps from AFM files, read as data: ``.gwy``, ``.gsf``, ``.npy`` and 16-bit ``.png``.

:func:`read_height_map` returns a :class:`HeightMap`: heights in nm on a regular grid, row 0
at the lowest y (the twin's orientation), with its physical size when the file has one.

* ``.gwy`` (Gwyddion native, read with ``gwyfile``): channel ``/0/data`` (or the channel whose
  title is given), heights in metres, size from ``xreal`` / ``yreal``; stored top row first,
  flipped here. The twin's own ``image.gwy`` is such a file.
* ``.gsf`` (Gwyddion Simple Field, :func:`twin.io.gwyddion.read_gsf`): heights and size in the
  file's SI units.
* ``.npy``: a 2-D float array of heights in nm, read with ``allow_pickle=False``, row 0 at the
  lowest y; no size (give ``sample.size_um``).
* ``.png``: 8- or 16-bit greyscale; grey 0 .. max maps to 0 .. ``height_range_nm``; no size.
  Row 0 of a PNG is its top: it is flipped so the picture keeps its look.

A file is data, never code: no pickles, and its array size is bounded (:data:`MAX_PIXELS`)
from the file's own header before it is read whole. Every problem is a
:class:`twin.core.errors.ConfigError` naming the file and the reason.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twin.core.errors import ConfigError

#: largest height map read (pixels): 4096 x 4096
MAX_PIXELS = 4096 * 4096
#: fewest pixels along a side
MIN_SIDE = 4
SUFFIXES = (".gwy", ".gsf", ".npy", ".png")


@dataclass(frozen=True)
class HeightMap:
    """A height map read from a file.

    Attributes
    ----------
    source : str
        The file.
    height_nm : np.ndarray
        (ny, nx) heights (nm), row 0 at the lowest y; finite.
    size_um : tuple of float or None
        (x, y) physical size (µm) from the file, None when the file has none (.npy, .png).
    """

    source: str
    height_nm: np.ndarray
    size_um: tuple | None


def _refuse(path, why: str):
    raise ConfigError(f"height map {path}: {why}")


def _check_pixels(path, shape) -> None:
    if len(shape) != 2:
        _refuse(path, f"must be a 2-D array of heights, got shape {tuple(shape)}")
    if min(shape) < MIN_SIDE:
        _refuse(path, f"shape {tuple(shape)}: at least {MIN_SIDE} pixels a side are needed")
    n = int(shape[0]) * int(shape[1])
    if n > MAX_PIXELS:
        _refuse(path, f"{shape[1]} x {shape[0]} pixels, more than the {MAX_PIXELS} a height map may have (not read)")


def _read_npy(path: Path) -> HeightMap:
    from twin.io.npy import read_npy_header

    with path.open("rb") as fh:
        try:
            shape, dtype = read_npy_header(fh)
        except ValueError as exc:
            _refuse(path, f"not a .npy array ({exc})")
    if dtype.hasobject:
        _refuse(path, "holds Python objects (a pickle), not plain numbers (not read)")
    if dtype.kind not in "fiu":
        _refuse(path, f"has type {dtype}, not plain numbers")
    _check_pixels(path, shape)
    return HeightMap(str(path), np.load(path, allow_pickle=False).astype(float), None)


def _read_gsf(path: Path) -> HeightMap:
    from twin.io.gwyddion import read_gsf

    if path.stat().st_size > 4 * MAX_PIXELS + 65536:
        _refuse(
            path,
            f"the file is {path.stat().st_size / 1e6:.0f} MB, more than a height map of {MAX_PIXELS} "
            f"pixels can be (not read)",
        )
    g = read_gsf(path)
    ny, nx = g.image_nm.shape
    _check_pixels(path, (ny, nx))
    return HeightMap(str(path), np.asarray(g.image_nm, dtype=float), (nx * g.pixel_x_um, ny * g.pixel_y_um))


def _read_gwy(path: Path, channel: str | None) -> HeightMap:
    try:
        import gwyfile
        import gwyfile.util
    except ImportError:
        _refuse(path, 'reading .gwy needs gwyfile (pip install ".[imaging]")')
    if path.stat().st_size > 8 * MAX_PIXELS * 8:
        _refuse(path, f"the file is {path.stat().st_size / 1e6:.0f} MB, too large for a height map (not read)")
    try:
        obj = gwyfile.load(str(path))
    except Exception as exc:  # gwyfile raises plain exceptions on foreign files
        _refuse(path, f"not a Gwyddion file ({type(exc).__name__}: {exc})")
    channels = sorted(gwyfile.util.find_datafields(obj))  # (channel number, title)
    if not channels:
        _refuse(path, "holds no data channel (/N/data)")
    if channel is not None:
        titled = [n for n, title in channels if title == channel]
        if not titled:
            _refuse(path, f"has no channel titled {channel!r} (it has {', '.join(repr(t) for _, t in channels)})")
        number = titled[0]
    else:
        number = channels[0][0]
    key = f"/{number}/data"
    field = obj[key]
    data = np.asarray(field.data, dtype=float)
    _check_pixels(path, data.shape)
    unit = ""
    si = field.get("si_unit_z")
    if si is not None:
        unit = str(si.get("unitstr", "")) if hasattr(si, "get") else ""
    if unit not in ("m", ""):
        _refuse(path, f"channel {key} has z unit {unit!r}; a height map needs metres")
    return HeightMap(str(path), data[::-1] * 1e9, (float(field["xreal"]) * 1e6, float(field["yreal"]) * 1e6))


def _read_png(path: Path, height_range_nm: float) -> HeightMap:
    from PIL import Image

    if not (height_range_nm and height_range_nm > 0 and np.isfinite(height_range_nm)):
        _refuse(path, "a PNG holds grey levels, not heights: give sample.height_range_nm (the height of full grey, nm)")
    try:
        with Image.open(path) as im:
            nx, ny = im.size
            _check_pixels(path, (ny, nx))
            if im.mode not in ("I;16", "I;16B", "I;16L", "I", "L"):
                _refuse(path, f"is a {im.mode} image; a height map needs 8- or 16-bit greyscale")
            bits = 8 if im.mode == "L" else 16
            a = np.asarray(im, dtype=float)
    except ConfigError:
        raise
    except Exception as exc:  # PIL's own errors (truncated file, decompression bomb, ...)
        _refuse(path, f"not a readable PNG ({type(exc).__name__}: {exc})")
    return HeightMap(str(path), a[::-1] / (2**bits - 1) * float(height_range_nm), None)


def read_height_map(path, height_range_nm: float = 0.0, channel: str | None = None) -> HeightMap:
    """Read a height map (see the module docstring for the formats).

    Parameters
    ----------
    path : str or Path
        The file: ``.gwy``, ``.gsf``, ``.npy`` or ``.png``.
    height_range_nm : float
        PNG only: the height (nm) of full grey.
    channel : str, optional
        ``.gwy`` only: the title of the channel to read (default ``/0/data``).

    Returns
    -------
    HeightMap

    Raises
    ------
    ConfigError
        Missing file, unknown type, a pickle, too many pixels, not 2-D, non-finite heights.
    """
    p = Path(path)
    if not p.is_file():
        _refuse(path, "file not found")
    suffix = p.suffix.lower()
    if suffix == ".npy":
        hm = _read_npy(p)
    elif suffix == ".gsf":
        hm = _read_gsf(p)
    elif suffix == ".gwy":
        hm = _read_gwy(p, channel)
    elif suffix == ".png":
        hm = _read_png(p, height_range_nm)
    else:
        _refuse(path, f"unknown file type {p.suffix!r}; use one of {', '.join(SUFFIXES)}")
    bad = np.flatnonzero(~np.isfinite(hm.height_nm))
    if bad.size:
        ny, nx = hm.height_nm.shape
        _refuse(
            path,
            f"{bad.size} of its {ny * nx} heights are not finite (NaN or inf), the first at row "
            f"{bad[0] // nx}, column {bad[0] % nx}",
        )
    return hm
