"""AFM file exports that Gwyddion opens: .gsf (image), .gwy (image + mask + metadata), .gxyzf (raw samples).

Units: Gwyddion stores base SI units, so lateral sizes are written in metres
(``XYUnits = m``) and heights/deflections in metres (``ZUnits = m``); the twin's µm and nm
are converted on write and back on read.

Orientation: the twin's images have row 0 at the *lowest* y (shown with
``imshow(origin="lower")``), Gwyddion draws row 0 at the *top* with its y axis pointing down
the screen. The exports therefore store the top row (largest y) first and use the Gwyddion
coordinate ``y_file = −y_twin`` (``YOffset = −(y0 + YReal)``; the .gxyzf points are written
with y negated). The picture in Gwyddion then looks exactly like the PNG, and Gwyddion's
coordinates are a proper (not mirrored) description of the surface. The readers undo this.

Pixels outside the spiral disc (NaN):

* .gsf has no mask; NaN pixels are written as NaN. Gwyddion (checked with 2.62, Debian)
  replaces NaN pixels on import and creates a mask over exactly those pixels.
* .gwy: NaN pixels are replaced by the mean of the valid pixels (Gwyddion's data fields are
  expected to be finite) and a mask channel ``/N/mask`` marks them (1 = outside the disc, the
  same convention Gwyddion uses for invalid data).
* .gxyzf holds only real samples: non-finite values are refused.

Every file is written atomically (:func:`twin.io.atomic_write_bytes`). Format specifications:
gwyddion.net user guide, "Simple Field Files" (gsf.html) and "Simple XYZ Files"
(gxyzf.html); the .gwy container is written with the ``gwyfile`` package.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from twin.core.errors import ConfigError, require, require_finite, require_finite_positive, require_image, require_shape
from twin.io.atomic import atomic_write_bytes

GSF_MAGIC = b"Gwyddion Simple Field 1.0\n"
GXYZF_MAGIC = b"Gwyddion XYZ Field 1.0\n"

#: header keys written by :func:`write_gsf` itself (``extra_meta`` may not use them)
GSF_RESERVED = ("XRes", "YRes", "XReal", "YReal", "XOffset", "YOffset", "XYUnits", "ZUnits", "Title")

_KEY_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_UM = 1e-6  # metres per µm
_NM = 1e-9  # metres per nm


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------
def _image(name: str, image_nm) -> np.ndarray:
    a = require_image(name, image_nm)
    if not np.isfinite(a).any():
        raise ConfigError(f"{name} has no finite pixel: nothing to export")
    return np.where(np.isfinite(a), a, np.nan)


def _text(name: str, value) -> str:
    s = str(value)
    require(not any(c in s for c in "\n\r\0"), f"{name} must be one line of text without NUL, got {s!r}")
    return s.strip()


def _meta_lines(extra_meta: Mapping | None, reserved: Sequence[str]) -> list[str]:
    lines = []
    for k, v in (extra_meta or {}).items():
        k = str(k)
        require(
            _KEY_RE.match(k) is not None,
            f"extra_meta key {k!r} must be an identifier (letters, digits, _; not starting with a digit)",
        )
        if k in reserved or re.match(r"^(ZUnits|Title)\d+$", k):
            raise ConfigError(f"extra_meta key {k!r} is reserved for the format itself ({', '.join(reserved)})")
        if isinstance(v, float):
            v = repr(v)
        lines.append(f"{k} = {_text(f'extra_meta[{k!r}]', v)}")
    return lines


def _origin(x0_um, y0_um, shape, pixel_um) -> tuple[float, float]:
    ny, nx = shape
    x0 = -nx * pixel_um / 2 if x0_um is None else require_finite("x0_um", x0_um, "µm")
    y0 = -ny * pixel_um / 2 if y0_um is None else require_finite("y0_um", y0_um, "µm")
    return x0, y0


def _header(magic: bytes, lines: list[str], align: int) -> bytes:
    """Magic line, ``Key = Value`` lines and 1..align NULs so the data start is aligned."""
    text = magic + "".join(line + "\n" for line in lines).encode("utf-8")
    return text + b"\0" * (align - len(text) % align)


def _split_header(buf: bytes, magic: bytes, align: int, path) -> tuple[dict[str, str], int]:
    if not buf.startswith(magic):
        raise ConfigError(f"{path}: not a {magic.decode().strip()!r} file (bad magic line)")
    nul = buf.find(b"\0", len(magic))
    if nul < 0:
        raise ConfigError(f"{path}: header is not terminated by NUL padding")
    start = nul + align - nul % align
    meta: dict[str, str] = {}
    for line in buf[len(magic) : nul].decode("utf-8").splitlines():
        if "=" in line:
            k, v = line.split("=", 1)
            meta[k.strip()] = v.strip()
    return meta, start


# --------------------------------------------------------------------------------------------
# .gsf
# --------------------------------------------------------------------------------------------
def gsf_bytes(image_nm, pixel_um, x0_um=None, y0_um=None, title="Deflection", extra_meta=None, mask=None) -> bytes:
    """The bytes of a Gwyddion Simple Field file (see :func:`write_gsf`).

    Parameters
    ----------
    image_nm : array (ny, nx)
        Heights or deflections (nm), row 0 = lowest y; NaN (or ±inf) marks pixels without data.
    pixel_um : float
        Pixel pitch (µm), the same in x and y.
    x0_um, y0_um : float, optional
        Lower-left *corner* of the image (pixel edge, µm); default: image centred on 0.
    title : str
        Channel title.
    extra_meta : mapping, optional
        Extra ``Key = Value`` header lines (identifier keys, not those of :data:`GSF_RESERVED`).
    mask : bool array (ny, nx), optional
        True marks pixels to write as NaN (in addition to the non-finite ones).
    """
    img = _image("image_nm", image_nm)
    px = require_finite_positive("pixel_um", pixel_um, "µm")
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        require_shape("mask", m.shape, img.shape)
        img = np.where(m, np.nan, img)
    x0, y0 = _origin(x0_um, y0_um, img.shape, px)
    ny, nx = img.shape
    lines = [
        f"XRes = {nx}",
        f"YRes = {ny}",
        f"XReal = {nx * px * _UM!r}",
        f"YReal = {ny * px * _UM!r}",
        f"XOffset = {x0 * _UM!r}",
        f"YOffset = {-(y0 + ny * px) * _UM!r}",
        "XYUnits = m",
        "ZUnits = m",
        f"Title = {_text('title', title)}",
    ] + _meta_lines(extra_meta, GSF_RESERVED)
    data = (img[::-1] * _NM).astype("<f4")  # top row (largest y) first
    return _header(GSF_MAGIC, lines, 4) + data.tobytes()


def write_gsf(path, image_nm, pixel_um, x0_um=None, y0_um=None, title="Deflection", extra_meta=None, mask=None) -> Path:
    """Write an image as a Gwyddion Simple Field (.gsf) file, atomically.

    Parameters
    ----------
    path : path-like
        Output file (conventionally ``*.gsf``).
    image_nm : array (ny, nx)
        Heights or deflections (nm); ``image[i, j]`` is the pixel at x0 + (j + ½) pixel,
        y0 + (i + ½) pixel (row 0 = lowest y, the twin's convention). NaN (or ±inf) marks
        pixels without data (outside the disc); Gwyddion masks them on import.
    pixel_um : float
        Pixel pitch (µm), the same in x and y.
    x0_um, y0_um : float, optional
        Lower-left *corner* of the image (pixel edge, µm); default: image centred on 0.
    title : str
        Channel title.
    extra_meta : mapping, optional
        Extra ``Key = Value`` header lines (keys must be identifiers); Gwyddion shows them
        as metadata.
    mask : bool array (ny, nx), optional
        True marks pixels to write as NaN (in addition to the non-finite ones).

    Returns
    -------
    Path
        The written file. Data are little-endian float32 in metres.
    """
    return atomic_write_bytes(path, gsf_bytes(image_nm, pixel_um, x0_um, y0_um, title, extra_meta, mask))


@dataclass(frozen=True)
class GsfImage:
    """A .gsf read back in the twin's convention (row 0 = lowest y, nm, µm).

    Attributes
    ----------
    image_nm : ndarray (ny, nx)
        Heights or deflections (nm), row 0 = lowest y; NaN where the file has no data.
    pixel_x_um, pixel_y_um : float
        Pixel pitch in x and y (µm).
    x0_um, y0_um : float
        Lower-left corner of the image (pixel edge, µm).
    title : str
        Channel title.
    meta : dict
        The header's other ``Key = Value`` lines (strings), e.g. the ``extra_meta`` written.
    """

    image_nm: np.ndarray
    pixel_x_um: float
    pixel_y_um: float
    x0_um: float
    y0_um: float
    title: str
    meta: dict = field(default_factory=dict)

    @property
    def pixel_um(self) -> float:
        """Pixel pitch in x (µm), the pitch of square pixels such as :func:`write_gsf` writes."""
        return self.pixel_x_um


def read_gsf(path) -> GsfImage:
    """Read a .gsf written by :func:`write_gsf` (XYUnits and ZUnits must be ``m``).

    Parameters
    ----------
    path : path-like
        The .gsf file.

    Returns
    -------
    GsfImage
        The image in the twin's units and orientation.
    """
    buf = Path(path).read_bytes()
    meta, start = _split_header(buf, GSF_MAGIC, 4, path)
    for key in ("XYUnits", "ZUnits"):
        if meta.get(key, "m") != "m":
            raise ConfigError(f"{path}: {key} = {meta[key]!r}; only metres are supported by this reader")
    try:
        nx, ny = int(meta["XRes"]), int(meta["YRes"])
    except (KeyError, ValueError):
        raise ConfigError(f"{path}: XRes and YRes must be present and integers") from None
    expected = start + 4 * nx * ny
    if len(buf) != expected:
        raise ConfigError(f"{path}: expected {expected} bytes from the header, file has {len(buf)}")
    data = np.frombuffer(buf, dtype="<f4", count=nx * ny, offset=start).reshape(ny, nx)
    xreal_um = float(meta.get("XReal", 1.0)) / _UM
    yreal_um = float(meta.get("YReal", 1.0)) / _UM
    yoff_um = float(meta.get("YOffset", 0.0)) / _UM
    extra = {k: v for k, v in meta.items() if k not in GSF_RESERVED}
    return GsfImage(
        image_nm=data[::-1].astype(np.float64) / _NM,
        pixel_x_um=xreal_um / nx,
        pixel_y_um=yreal_um / ny,
        x0_um=float(meta.get("XOffset", 0.0)) / _UM,
        y0_um=-(yoff_um + yreal_um),
        title=meta.get("Title", ""),
        meta=extra,
    )


# --------------------------------------------------------------------------------------------
# .gwy
# --------------------------------------------------------------------------------------------
def _gwy_string(container, key: str, value: str) -> None:
    # gwyfile guesses typecode 'c' (char) for one-character strings; Gwyddion wants 's'
    container[key] = value
    container.typecodes[key] = "s"


def gwy_container(image_nm, pixel_um, x0_um=None, y0_um=None, title="Deflection", mask=None, channels=None, meta=None):
    """Build the ``gwyfile.objects.GwyContainer`` written by :func:`write_gwy`.

    Parameters
    ----------
    image_nm : array (ny, nx)
        Heights or deflections (nm), row 0 = lowest y; channel 0. Non-finite pixels are masked.
    pixel_um : float
        Pixel pitch (µm), the same in x and y.
    x0_um, y0_um : float, optional
        Lower-left *corner* of the image (pixel edge, µm); default: image centred on 0.
    title : str
        Title of channel 0.
    mask : bool array (ny, nx), optional
        True marks pixels without data; stored as ``/N/mask`` for every channel.
    channels : mapping title -> array (ny, nx) nm, optional
        Further channels of the same geometry, stored as ``/1``, ``/2``, ….
    meta : mapping, optional
        Metadata stored as ``/N/meta`` (strings; identifier keys).
    """
    from gwyfile.objects import GwyContainer, GwyDataField

    img = _image("image_nm", image_nm)
    px = require_finite_positive("pixel_um", pixel_um, "µm")
    x0, y0 = _origin(x0_um, y0_um, img.shape, px)
    if mask is not None:
        base_mask = np.asarray(mask, dtype=bool)
        require_shape("mask", base_mask.shape, img.shape)
    else:
        base_mask = np.zeros(img.shape, dtype=bool)
    all_channels = [(title, img)]
    for name, arr in (channels or {}).items():
        a = _image(f"channels[{name!r}]", arr)
        require_shape(f"channels[{name!r}]", a.shape, img.shape)
        all_channels.append((name, a))
    meta_lines = _meta_lines(meta, ())  # same key rules as the .gsf header

    ny, nx = img.shape
    geom = dict(xreal=nx * px * _UM, yreal=ny * px * _UM, xoff=x0 * _UM, yoff=-(y0 + ny * px) * _UM)
    c = GwyContainer()
    for i, (name, a) in enumerate(all_channels):
        bad = base_mask | ~np.isfinite(a)
        fill = float(np.mean(a[~bad])) if (~bad).any() else 0.0
        z = np.where(bad, fill, a)[::-1] * _NM
        c[f"/{i}/data"] = GwyDataField(np.ascontiguousarray(z, dtype=np.float64), si_unit_xy="m", si_unit_z="m", **geom)
        _gwy_string(c, f"/{i}/data/title", _text("channel title", name))
        if bad.any():
            c[f"/{i}/mask"] = GwyDataField(
                np.ascontiguousarray(bad[::-1], dtype=np.float64), si_unit_xy="m", si_unit_z="", **geom
            )
        if meta_lines:
            mc = GwyContainer()
            for line in meta_lines:
                k, v = line.split(" = ", 1)
                _gwy_string(mc, k, v)
            c[f"/{i}/meta"] = mc
    # No boolean component (``/0/data/visible``): TopoStats' AFMReader 0.0.7 loops forever on one, and
    # Gwyddion needs none: when it opens a file in which no channel is marked visible it shows the
    # first one (app/file.c, gwy_app_data_browser_reset_visibility(..., GWY_VISIBILITY_RESET_DEFAULT)).
    return c


def write_gwy(
    path, image_nm, pixel_um, x0_um=None, y0_um=None, title="Deflection", mask=None, channels=None, meta=None
) -> Path:
    """Write a Gwyddion native (.gwy) file with the image, a mask and metadata, atomically.

    Parameters
    ----------
    path : path-like
        Output file (``*.gwy``).
    image_nm : array (ny, nx)
        Heights or deflections (nm), row 0 = lowest y. As for :func:`write_gsf`; this image
        becomes channel 0.
    pixel_um : float
        Pixel pitch (µm), the same in x and y.
    x0_um, y0_um : float, optional
        Lower-left *corner* of the image (pixel edge, µm); default: image centred on 0.
    title : str
        Title of channel 0.
    mask : bool array (ny, nx), optional
        True marks pixels without data (outside the disc); non-finite pixels are always
        masked. Stored as ``/N/mask`` (1 = masked); masked pixels of the data field hold the
        mean of the valid pixels.
    channels : mapping title -> array (ny, nx) nm, optional
        Further channels of the same geometry (e.g. the truth image), written as ``/1``,
        ``/2``, … with their own masks (``mask`` plus their non-finite pixels).
    meta : mapping, optional
        Metadata shown by Gwyddion's metadata browser (``/N/meta``, strings; identifier keys).

    Returns
    -------
    Path
        The written file.
    """
    c = gwy_container(image_nm, pixel_um, x0_um, y0_um, title, mask, channels, meta)
    return atomic_write_bytes(path, b"GWYP" + c.serialize())


# --------------------------------------------------------------------------------------------
# .gxyzf
# --------------------------------------------------------------------------------------------
def gxyzf_bytes(x_um, y_um, z_nm, titles="Deflection", extra_meta=None) -> bytes:
    """The bytes of a Gwyddion XYZ Field file (see :func:`write_gxyzf`).

    Parameters
    ----------
    x_um, y_um : array (n,)
        Sample positions (µm); all values finite.
    z_nm : array (n,) or (n, k)
        Values (nm) of k channels (1..1024) per sample; all values finite.
    titles : str or sequence of k str
        Channel titles.
    extra_meta : mapping, optional
        Extra header lines (identifier keys).
    """
    try:
        x = np.asarray(x_um, dtype=np.float64).ravel()
        y = np.asarray(y_um, dtype=np.float64).ravel()
        z = np.asarray(z_nm, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError("x_um, y_um and z_nm must be arrays of numbers") from None
    if z.ndim == 1:
        z = z[:, None]
    require(z.ndim == 2, f"z_nm must be (n,) or (n, k) (k channels), got shape {z.shape}")
    n, k = z.shape
    if n == 0:
        raise ConfigError("x_um, y_um, z_nm are empty: nothing to export")
    require(
        x.size == n and y.size == n,
        f"x_um, y_um and z_nm must have the same number of points, got {x.size}, {y.size}, {n}",
    )
    require(1 <= k <= 1024, f"z_nm must have 1..1024 channels, got {k}")
    for name, a in (("x_um", x), ("y_um", y), ("z_nm", z)):
        if not np.isfinite(a).all():
            raise ConfigError(f"{name} has non-finite values: export only the samples that were recorded")
    names = [titles] if isinstance(titles, str) else list(titles)
    require(len(names) == k, f"titles must name each of the {k} z channels, got {len(names)}")
    lines = [f"NChannels = {k}", f"NPoints = {n}", "XYUnits = m"]
    lines += [f"ZUnits{i + 1} = m" for i in range(k)]
    lines += [f"Title{i + 1} = {_text('title', t)}" for i, t in enumerate(names)]
    lines += _meta_lines(extra_meta, ("NChannels", "NPoints", "XYUnits", "ZUnits", "XRes", "YRes"))
    pts = np.empty((n, k + 2), dtype="<f8")
    pts[:, 0] = x * _UM
    pts[:, 1] = -y * _UM  # Gwyddion's y points down the screen (module docstring)
    pts[:, 2:] = z * _NM
    return _header(GXYZF_MAGIC, lines, 8) + pts.tobytes()


def write_gxyzf(path, x_um, y_um, z_nm, titles="Deflection", extra_meta=None) -> Path:
    """Write raw (non-grid) samples as a Gwyddion XYZ Field (.gxyzf) file, atomically.

    Parameters
    ----------
    path : path-like
        Output file (``*.gxyzf``).
    x_um, y_um : array (n,)
        Sample positions (µm), e.g. the spiral positions of each acquisition sample.
    z_nm : array (n,) or (n, k)
        Values (nm) of k channels per sample (e.g. deflection, true height).
    titles : str or sequence of k str
        Channel titles.
    extra_meta : mapping, optional
        Extra header lines (identifier keys); Gwyddion ignores unknown keys.

    Returns
    -------
    Path
        The written file: header, 1–8 NULs to a multiple of 8 bytes, then per point
        little-endian float64 ``x, y, z1..zk`` in metres (y negated, see module docstring).
        Gwyddion imports it as XYZ data (regularise with Data Process → XYZ → Rasterize).
    """
    return atomic_write_bytes(path, gxyzf_bytes(x_um, y_um, z_nm, titles, extra_meta))


@dataclass(frozen=True)
class XyzData:
    """A .gxyzf read back in the twin's units and orientation.

    Attributes
    ----------
    x_um, y_um : ndarray (n,)
        Sample positions (µm), y in the twin's orientation (not negated).
    z_nm : ndarray (n, k)
        Values (nm) of the k channels per sample.
    titles : list of str
        Channel titles, one per z channel.
    meta : dict
        The header's other ``Key = Value`` lines (strings).
    """

    x_um: np.ndarray
    y_um: np.ndarray
    z_nm: np.ndarray  # (n, k)
    titles: list
    meta: dict = field(default_factory=dict)


def read_gxyzf(path) -> XyzData:
    """Read a .gxyzf written by :func:`write_gxyzf`.

    Parameters
    ----------
    path : path-like
        The .gxyzf file (XYUnits and ZUnits must be ``m``).

    Returns
    -------
    XyzData
        The samples in the twin's units and orientation.
    """
    buf = Path(path).read_bytes()
    meta, start = _split_header(buf, GXYZF_MAGIC, 8, path)
    try:
        k = int(meta["NChannels"])
    except (KeyError, ValueError):
        raise ConfigError(f"{path}: NChannels must be present and an integer") from None
    if meta.get("XYUnits", "m") != "m" or any(meta.get(f"ZUnits{i + 1}", "m") != "m" for i in range(k)):
        raise ConfigError(f"{path}: only metres are supported by this reader")
    size = len(buf) - start
    if k < 1 or size % (8 * (k + 2)):
        raise ConfigError(f"{path}: data size {size} is not a multiple of the point size {8 * (k + 2)}")
    n = size // (8 * (k + 2))
    if "NPoints" in meta and int(meta["NPoints"]) != n:
        raise ConfigError(f"{path}: NPoints = {meta['NPoints']} but the file holds {n} points")
    pts = np.frombuffer(buf, dtype="<f8", offset=start).reshape(n, k + 2)
    reserved = {"NChannels", "NPoints", "XYUnits"}
    extra = {a: b for a, b in meta.items() if a not in reserved and not re.match(r"^(ZUnits|Title)\d+$", a)}
    return XyzData(
        x_um=pts[:, 0] / _UM,
        y_um=-pts[:, 1] / _UM,
        z_nm=pts[:, 2:] / _NM,
        titles=[meta.get(f"Title{i + 1}", "") for i in range(k)],
        meta=extra,
    )


def gwyddion_executable() -> str | None:
    """Path of the ``gwyddion`` program if installed (for checks in tests), else None."""
    import shutil

    return shutil.which("gwyddion")


__all__ = [
    "write_gsf",
    "read_gsf",
    "gsf_bytes",
    "write_gwy",
    "gwy_container",
    "write_gxyzf",
    "read_gxyzf",
    "gxyzf_bytes",
    "GsfImage",
    "XyzData",
    "gwyddion_executable",
]
