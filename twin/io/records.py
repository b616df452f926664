"""Identification records from a lab: what a stage's drives and sensors did, sample by sample.

A record holds one open-loop experiment (or several drives excited at once), sampled
uniformly, with these five arrays (the unit is part of each name)::

    t_s, drive_x_v, drive_y_v, sensor_x_um, sensor_y_um

Accepted files:

* **CSV** (``.csv``, ``.txt``): a header row with exactly these names (any order), then one
  row per sample, comma separated.
* **NPZ** (``.npz``): arrays of these names, read with ``allow_pickle=False``.
* **HDF5** (``.h5``, ``.hdf5``): datasets of these names at the file's root, or under one
  group given as ``FILE.h5:/group``; only plain numeric datasets are read (no object,
  string or compound types). A dataset's ``units`` attribute, when present, must agree with
  its name (``s``, ``V``, ``um`` / ``µm``).

A record is data, never code: no pickles, no objects, and the array sizes are bounded
(:data:`MAX_SAMPLES`) from the file's own header before any array is read whole.

Units are checked where they can be: the sensor columns are in µm, so readings beyond
:data:`MAX_SENSOR_UM` (a tube scanner's range is ~100 µm) are refused as probably nm; the
time column must increase uniformly (relative jitter below :data:`UNIFORM_TOLERANCE`).
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twin.core.errors import ConfigError
from twin.io.npy import read_npy_header

#: the names of a record's arrays, in the CSV header's canonical order
RECORD_COLUMNS = ("t_s", "drive_x_v", "drive_y_v", "sensor_x_um", "sensor_y_um")
#: the unit of each column, as its name states it (HDF5 ``units`` attributes are checked against it)
COLUMN_UNITS = {
    "t_s": ("s",),
    "drive_x_v": ("V",),
    "drive_y_v": ("V",),
    "sensor_x_um": ("um", "µm", "micrometre", "micrometer"),
    "sensor_y_um": ("um", "µm", "micrometre", "micrometer"),
}
#: largest record read, in samples per column (10 min at 100 kHz); larger files are refused unread
MAX_SAMPLES = 60_000_000
#: largest |sensor reading| accepted as µm: ten times a tube scanner's ~100 µm range
MAX_SENSOR_UM = 1000.0
#: largest relative deviation of a sampling interval from the median interval
UNIFORM_TOLERANCE = 1e-3
#: fewest samples of a record
MIN_SAMPLES = 64
SUFFIXES = {".csv": "csv", ".txt": "csv", ".npz": "npz", ".h5": "hdf5", ".hdf5": "hdf5"}


@dataclass(frozen=True)
class IdentRecord:
    """One identification record, checked: uniform sampling, finite values, units in range.

    Attributes
    ----------
    source : str
        The file it was read from (as given), for messages and provenance.
    t_s : np.ndarray
        (n,) sample times (s), uniformly spaced.
    drive_v : np.ndarray
        (n, 2) drive voltages of x and y (V).
    sensor_um : np.ndarray
        (n, 2) position-sensor readings of x and y (µm).
    """

    source: str
    t_s: np.ndarray
    drive_v: np.ndarray
    sensor_um: np.ndarray

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self.t_s.size)

    @property
    def fs_hz(self) -> float:
        """Sample rate (Hz): 1 / the median sampling interval."""
        return float(1.0 / np.median(np.diff(self.t_s)))

    @property
    def duration_s(self) -> float:
        """Length of the record (s): samples / sample rate."""
        return self.n_samples / self.fs_hz


def _refuse(path, why: str):
    raise ConfigError(f"record {path}: {why}")


def _check_size(path, name: str, shape) -> None:
    n = int(np.prod(shape)) if len(shape) else 1
    if n > MAX_SAMPLES:
        _refuse(path, f"{name} holds {n} values, more than the {MAX_SAMPLES} a record may have (not read)")


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    # bound the size from the file's length before reading it: a row is at least 10 bytes
    if path.stat().st_size > 64 * MAX_SAMPLES:
        _refuse(
            path,
            f"the file is {path.stat().st_size / 1e9:.1f} GB, more than a record of "
            f"{MAX_SAMPLES} samples can be (not read)",
        )
    with path.open("r", encoding="utf-8", errors="replace") as fh:
        header = fh.readline().strip().lstrip("\ufeff")
    names = [h.strip() for h in header.split(",")]
    missing = [c for c in RECORD_COLUMNS if c not in names]
    if missing or len(set(names)) != len(names):
        _refuse(
            path,
            f"the header row must name the columns {', '.join(RECORD_COLUMNS)}; got {header!r}"
            + (f" (missing {', '.join(missing)})" if missing else " (a name repeats)"),
        )
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, dtype=float)
    except ValueError as exc:
        _refuse(path, f"not a numeric table after the header ({exc})")
    if data.shape[1] != len(names):
        _refuse(path, f"rows have {data.shape[1]} values, the header names {len(names)} columns")
    return {c: data[:, names.index(c)] for c in RECORD_COLUMNS}


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with zipfile.ZipFile(path) as zf:
            infos = {i.filename[:-4] if i.filename.endswith(".npy") else i.filename: i for i in zf.infolist()}
    except zipfile.BadZipFile:
        _refuse(path, "not an NPZ (zip) archive")
    missing = [c for c in RECORD_COLUMNS if c not in infos]
    if missing:
        _refuse(path, f"no array named {', '.join(missing)} (it has {', '.join(sorted(infos)) or 'none'})")
    with zipfile.ZipFile(path) as zf:  # each array's shape and type from its .npy header, before reading it
        for c in RECORD_COLUMNS:
            with zf.open(infos[c]) as fh:
                try:
                    shape, dtype = read_npy_header(fh)
                except ValueError as exc:
                    _refuse(path, f"{c} is not a .npy array ({exc})")
            if dtype.hasobject:
                _refuse(path, f"{c} holds Python objects (a pickle), not plain numeric data (not read)")
            _check_size(path, c, shape)
    out = {}
    try:
        with np.load(path, allow_pickle=False) as npz:
            for c in RECORD_COLUMNS:
                out[c] = npz[c]
    except ValueError as exc:  # object arrays need pickle: refused
        _refuse(path, f"array is not plain numeric data ({exc})")
    return out


def _read_hdf5(path: Path, group: str) -> dict[str, np.ndarray]:
    import h5py

    try:
        fh = h5py.File(path, "r")
    except OSError as exc:
        _refuse(path, f"not an HDF5 file ({exc})")
    out = {}
    with fh:
        if group not in fh or not isinstance(fh[group], h5py.Group):
            _refuse(path, f"no group {group!r}")
        g = fh[group]
        for c in RECORD_COLUMNS:
            obj = g.get(c, getlink=False) if c in g else None
            if not isinstance(obj, h5py.Dataset):
                _refuse(path, f"no dataset {c!r} in {group!r}" + ("" if obj is None else " (it is not a dataset)"))
            if obj.dtype.kind not in "fiu":
                _refuse(path, f"dataset {c!r} has type {obj.dtype}, not plain numbers")
            _check_size(path, c, obj.shape)
            units = obj.attrs.get("units")
            if units is not None:
                u = units.decode() if isinstance(units, bytes) else str(units)
                if u.strip() not in COLUMN_UNITS[c]:
                    _refuse(path, f"dataset {c!r} has units {u!r}; its name says {COLUMN_UNITS[c][0]}")
            out[c] = obj[()]
    return out


def _as_column(path, name: str, a) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype.kind not in "fiu":
        _refuse(path, f"{name} has type {a.dtype}, not plain numbers")
    a = np.squeeze(a).astype(float) if a.ndim > 1 else a.astype(float)
    if a.ndim != 1:
        _refuse(path, f"{name} must be one column of samples, got shape {a.shape}")
    bad = np.flatnonzero(~np.isfinite(a))
    if bad.size:
        _refuse(path, f"{name} has {bad.size} non-finite values (NaN or inf), the first at sample {bad[0]}")
    return a


def read_record(path) -> IdentRecord:
    """Read and check an identification record (CSV, NPZ or HDF5; see the module docstring).

    Parameters
    ----------
    path : str or Path
        The file; for HDF5, ``FILE.h5:/group`` reads the datasets of a group.

    Returns
    -------
    IdentRecord

    Raises
    ------
    ConfigError
        The file is missing, of an unknown type, not plain numeric data, too large, or its
        columns are missing, of unequal lengths, non-finite, non-uniformly sampled or out of
        range for their units. The message names the file and the problem.
    """
    text = str(path)
    group = "/"
    p = Path(text)
    if not p.exists() and ":" in text:
        head, _, tail = text.rpartition(":")
        if Path(head).suffix.lower() in (".h5", ".hdf5"):
            p, group = Path(head), tail or "/"
    if not p.is_file():
        _refuse(text, "file not found")
    kind = SUFFIXES.get(p.suffix.lower())
    if kind is None:
        _refuse(text, f"unknown file type {p.suffix!r}; use one of {', '.join(sorted(SUFFIXES))}")
    raw = {"csv": _read_csv, "npz": _read_npz}[kind](p) if kind != "hdf5" else _read_hdf5(p, group)
    cols = {c: _as_column(text, c, raw[c]) for c in RECORD_COLUMNS}
    lengths = {c: v.size for c, v in cols.items()}
    if len(set(lengths.values())) != 1:
        _refuse(text, "the columns differ in length: " + ", ".join(f"{c} {n}" for c, n in lengths.items()))
    n = lengths["t_s"]
    if n < MIN_SAMPLES:
        _refuse(text, f"{n} samples; a record needs at least {MIN_SAMPLES}")
    _check_size(text, "t_s", (n,))
    dt = np.diff(cols["t_s"])
    med = float(np.median(dt))
    if not med > 0:
        _refuse(text, "t_s does not increase")
    jitter = float(np.max(np.abs(dt - med)) / med)
    if jitter > UNIFORM_TOLERANCE:
        k = int(np.argmax(np.abs(dt - med)))
        _refuse(
            text,
            f"t_s is not uniformly sampled: interval {k} is {dt[k]:.6g} s against the median "
            f"{med:.6g} s ({100 * jitter:.2g} %; at most {100 * UNIFORM_TOLERANCE:g} %)",
        )
    for c in ("sensor_x_um", "sensor_y_um"):
        peak = float(np.max(np.abs(cols[c])))
        if peak > MAX_SENSOR_UM:
            _refuse(
                text,
                f"{c} reaches {peak:.4g}, beyond {MAX_SENSOR_UM:g} µm (ten times a tube scanner's "
                f"range): is it in nm or m rather than µm?",
            )
    return IdentRecord(
        text,
        cols["t_s"],
        np.column_stack([cols["drive_x_v"], cols["drive_y_v"]]),
        np.column_stack([cols["sensor_x_um"], cols["sensor_y_um"]]),
    )


def write_record_csv(path, t_s, drive_v, sensor_um, digits: int = 7) -> Path:
    """Write a record as CSV (the header of :data:`RECORD_COLUMNS`), atomically.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    t_s : array_like
        (n,) sample times (s).
    drive_v, sensor_um : array_like
        (n, 2) drive voltages (V) and sensor readings (µm) of x and y.
    digits : int
        Significant digits written per value.
    """
    from twin.io.atomic import atomic_write_bytes

    t = np.asarray(t_s, dtype=float).reshape(-1, 1)
    data = np.hstack(
        [t, np.asarray(drive_v, dtype=float).reshape(-1, 2), np.asarray(sensor_um, dtype=float).reshape(-1, 2)]
    )
    import io

    buf = io.StringIO()
    np.savetxt(buf, data, delimiter=",", fmt=f"%.{int(digits)}g", header=",".join(RECORD_COLUMNS), comments="")
    return atomic_write_bytes(path, buf.getvalue().encode())
