"""NeXus export of an AFM run: ``image.nxs`` (HDF5) after FAIRmat's NXafm application definition.

NXafm (FAIRmat's contributed definitions, extending NXspm) describes an atomic force
microscopy run in a form that data repositories such as NOMAD ingest. This module writes
one from plain data (:class:`NexusRun`); :mod:`twin.imaging.export` fills it from a twin run.
The layout, with each group's NeXus class::

    /                                  @default = "entry", @creator, @file_time, ...
    entry                 NXentry      definition = "NXafm", experiment_technique = "AFM",
                                       scan_mode, scan_type, start_time, end_time, ...
      user                NXuser       name
      instrument          NXinstrument
        hardware          NXfabrication  the simulated instrument (vendor, name, model)
        software          NXfabrication  afm-twin and MuJoCo versions
        cantilever        NXspm_cantilever / cantilever_config (NXspm_cantilever_config):
                                       spring_constant, resonance_frequency, curvature_radius_tip
        photo_detector    NXdetector / deflection_sensor (NXsensor) / value_log (NXlog): the
                                       acquired signal of every sample (value, nm) and its time (s)
        piezo_sensor      NXspm_piezo_sensor: x, y (the measured positions of every sample, µm)
        scan_environment  NXenvironment / spm_scan_control (NXspm_scan_control): scan_type,
                                       scan_control_type, scan_region (NXspm_scan_region), the
                                       pattern group (``spiral_scan``, ``snake_scan`` or
                                       ``traj_scan``, NXspm_scan_pattern): its parameters and the
                                       planned positions of every sample (trajectory_points, µm)
        <collections>     NXcollection the twin's full configuration (stage, controller, scan)
      sample              NXsample     name
      data                NXdata       the images on x, y (µm): the primary one is the signal,
                                       the others (measured positions, truth, ...) auxiliary signals

Units are written as NeXus expects them, in a ``units`` attribute per field (``nm``,
``um``, ``s``, ``Hz``, ``N/m``), in the twin's own units: µm laterally, nm for heights and
deflections. What NXafm has no field for (the controller's gains, the scanner's modes) is
kept in NXcollection groups, which NeXus leaves free.

Arrays may be gzip-compressed (HDF5's built-in filter, readable everywhere; ``gzip`` level).
The paper-size image (1.02 M samples) takes 49 MB uncompressed and 26 MB at gzip 1 with
shuffle (gzip 4 is no smaller), written many times more slowly; the default is none. The file is
written atomically, straight into its temporary file (:func:`twin.io.atomic.atomic_file`).
The definitions version targeted is :data:`NXAFM_VERSION`; ``tests/io/test_nexus.py``
validates the files with pynxtools' own validator.
"""

from __future__ import annotations

import datetime as _dt
import io
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

import numpy as np

from twin.core.errors import ConfigError, require, require_choice
from twin.io.atomic import atomic_file

#: the NeXus definitions release whose NXafm (contributed) the files follow, as pynxtools 0.17 bundles it
NXAFM_VERSION = "v2024.02"
#: NeXus scan types (NXspm_scan_control/scan_type) and the pattern group each is written under
SCAN_TYPES = {"spiral": "spiral_scan", "snake": "snake_scan", "mesh": "mesh_scan", "trajectory": "traj_scan"}


@dataclass
class NexusImage:
    """One image on a regular grid.

    Attributes
    ----------
    signal : str
        Name of the image's field in ``entry/data``, e.g. ``"deflection"``.
    image : np.ndarray
        (ny, nx) values in ``units``; NaN outside the scanned region.
    x_um, y_um : np.ndarray
        Pixel centres (µm), (nx,) and (ny,); row 0 of ``image`` is at ``y_um[0]``.
    units : str
        Unit of the values (``"nm"``).
    title : str
        Long name shown by viewers.
    """

    signal: str
    image: np.ndarray
    x_um: np.ndarray
    y_um: np.ndarray
    units: str = "nm"
    title: str = ""


@dataclass
class NexusRun:
    """Everything an NXafm file of one run holds (plain data, the twin's units).

    Attributes
    ----------
    title : str
        One line describing the run.
    identifier : str
        An identifier of the run (e.g. its output folder).
    start_time, end_time : datetime.datetime
        When the run started and ended (timezone-aware).
    user_name : str
        Who ran it.
    scan_mode : str
        NXafm ``scan_mode``: ``"contact mode"`` (constant height or constant force is said in
        ``description``).
    description : str
        Free text: the physics of the run.
    scan_type : str
        One of :data:`SCAN_TYPES`.
    pattern : str
        The twin's pattern name (``cav``, ``clv``, ``raster``, ...).
    pattern_parameters : dict
        ``{name: (value, unit)}`` written into the pattern group (names as NXspm_scan_pattern
        spells them, e.g. ``scan_speed_angular``).
    region_um : (float, float, float, float)
        Scan region x0, x1, y0, y1 (µm).
    trajectory_um : np.ndarray
        (n, 2) planned positions of the samples (µm).
    t_s : np.ndarray
        (n,) sample times (s).
    measured_um : np.ndarray
        (n, 2) measured (sensor) positions (µm).
    signal : np.ndarray
        (n,) the acquired signal (``signal_units``) per sample.
    signal_name : str
        Its name, e.g. ``"deflection"``.
    images : list of NexusImage
        The images; the first is the primary (``entry/data``).
    cantilever : dict
        ``spring_constant_n_per_m``, ``resonance_frequency_hz``, ``tip_radius_nm``.
    sample_name : str
        The sample.
    hardware : dict
        ``vendor``, ``name``, ``model`` of the (simulated) instrument.
    software_version : str
        Version of afm-twin.
    software_model : str
        The simulator's versions (e.g. ``"afm-twin 0.1.0, MuJoCo 4.1.0"``).
    collections : dict
        ``{group: nested dict}`` written as NXcollection groups under ``instrument``.
    signal_units : str
        Unit of ``signal``.
    partial : bool
        The run stopped early: written as ``entry/notes`` ... and in the description.
    """

    title: str
    identifier: str
    start_time: _dt.datetime
    end_time: _dt.datetime
    user_name: str
    scan_mode: str
    description: str
    scan_type: str
    pattern: str
    pattern_parameters: dict
    region_um: tuple
    trajectory_um: np.ndarray
    t_s: np.ndarray
    measured_um: np.ndarray
    signal: np.ndarray
    signal_name: str
    images: list
    cantilever: dict
    sample_name: str
    hardware: dict
    software_version: str
    software_model: str
    collections: dict = field(default_factory=dict)
    signal_units: str = "nm"
    partial: bool = False


def _group(parent, name: str, nx_class: str):
    """A new HDF5 group ``name`` of NeXus class ``nx_class``."""
    g = parent.create_group(name)
    g.attrs["NX_class"] = nx_class
    return g


def _field(g, name: str, value, units: str | None = None, compress: int = 0):
    """A dataset ``name`` with its ``units``; arrays over 1024 values gzip-compressed at level ``compress``."""
    if isinstance(value, str):
        d = g.create_dataset(name, data=value)
    else:
        arr = np.asarray(value)
        kw = (
            {"compression": "gzip", "compression_opts": int(compress), "shuffle": True}
            if compress and arr.size > 1024
            else {}
        )
        d = g.create_dataset(name, data=arr, **kw)
    if units is not None:
        d.attrs["units"] = units
    return d


def _collection(parent, name: str, content: Mapping[str, Any]) -> None:
    """A nested mapping as an NXcollection group (unset and non-finite values left out)."""
    g = _group(parent, name, "NXcollection")
    for k, v in content.items():
        if v is None or (isinstance(v, float) and not np.isfinite(v)):  # unset or not measured: left out
            continue
        if isinstance(v, Mapping):
            _collection(g, k, v)
        elif isinstance(v, (bool, np.bool_)):
            _field(g, k, np.bool_(v))
        elif isinstance(v, (int, float, np.number)):
            _field(g, k, v)
        elif isinstance(v, str):
            _field(g, k, v)
        elif isinstance(v, Sequence) and all(isinstance(x, (int, float, np.number)) for x in v) and len(v) > 0:
            _field(g, k, np.asarray(v, dtype=float))
        else:
            _field(g, k, str(v))


def _iso(t: _dt.datetime) -> str:
    """ISO 8601 text of a timezone-aware time (ConfigError for a naive one)."""
    require(t.tzinfo is not None, "NeXus times must be timezone-aware (ISO 8601 with offset)")
    return t.isoformat()


def _images_group(entry, images: list, gzip: int) -> None:
    """All images in ``entry/data`` (NXdata): the first is the signal, the others auxiliary signals."""
    first = images[0]
    d = _group(entry, "data", "NXdata")
    d.attrs["signal"] = first.signal
    if len(images) > 1:
        d.attrs["auxiliary_signals"] = [img.signal for img in images[1:]]
    d.attrs["axes"] = ["y", "x"]
    d.attrs["y_indices"] = 0
    d.attrs["x_indices"] = 1
    names = set()
    for img in images:
        a = np.asarray(img.image, dtype=float)
        if a.ndim != 2 or a.shape != (len(first.y_um), len(first.x_um)):
            raise ConfigError(
                f"NeXus image {img.signal!r}: shape {a.shape} does not match the axes "
                f"({len(first.y_um)}, {len(first.x_um)})"
            )
        require(
            img.signal not in names and img.signal not in ("x", "y"),
            f"NeXus image names must be unique and not x or y, got {img.signal!r} twice",
        )
        names.add(img.signal)
        f = _field(d, img.signal, a, img.units, compress=gzip)
        if img.title:
            f.attrs["long_name"] = img.title
    _field(d, "x", np.asarray(first.x_um, dtype=float), "um").attrs["long_name"] = "x (µm)"
    _field(d, "y", np.asarray(first.y_um, dtype=float), "um").attrs["long_name"] = "y (µm)"


def nexus_bytes(run: NexusRun, file_name: str = "image.nxs", gzip: int = 0) -> bytes:
    """The NXafm file of ``run`` as bytes (see the module docstring for the layout).

    Parameters
    ----------
    run : NexusRun
        The content.
    file_name : str
        Written into the root's ``file_name`` attribute.
    gzip : int
        gzip level (1-9) of the arrays, 0 for none.
    """
    buf = io.BytesIO()
    _write(buf, run, file_name, gzip)
    return buf.getvalue()


def _check_run(run: NexusRun, gzip: int) -> None:
    """ConfigError for a gzip level, scan type, image list or array shape the writer cannot take."""
    require(isinstance(gzip, int) and 0 <= gzip <= 9, f"NeXus gzip level must be an integer in 0..9, got {gzip!r}")
    require_choice("NeXus scan_type", run.scan_type, SCAN_TYPES)
    if not run.images:
        raise ConfigError("a NeXus run needs at least one image")
    n = len(run.t_s)
    for name, arr, shape in (
        ("trajectory_um", run.trajectory_um, (n, 2)),
        ("measured_um", run.measured_um, (n, 2)),
        ("signal", run.signal, (n,)),
    ):
        if np.shape(arr) != shape:
            raise ConfigError(f"NeXus run: {name} has shape {np.shape(arr)}, expected {shape}")


def _root_attributes(f, run: NexusRun, file_name: str) -> None:
    """The file's root attributes: the default entry, the creator, the file's name and time, the HDF5 versions."""
    import h5py

    f.attrs["default"] = "entry"
    f.attrs["creator"] = "afm-twin"
    f.attrs["creator_version"] = run.software_version
    f.attrs["file_name"] = file_name
    f.attrs["file_time"] = _iso(run.end_time)
    f.attrs["HDF5_Version"] = h5py.version.hdf5_version
    f.attrs["h5py_version"] = h5py.version.version


def _entry_group(f, run: NexusRun):
    """``entry`` (NXentry) with the definition, the run's description and times, and its ``user``."""
    e = _group(f, "entry", "NXentry")
    e.attrs["default"] = "data"
    _field(e, "definition", "NXafm").attrs["version"] = NXAFM_VERSION
    _field(e, "title", run.title)
    _field(e, "experiment_technique", "AFM")
    _field(e, "scan_mode", run.scan_mode)
    _field(e, "scan_type", f"{run.pattern} ({run.scan_type}), trace only")
    _field(e, "experiment_description", run.description + (" PARTIAL: the run stopped early." if run.partial else ""))
    _field(e, "identifier_experiment", run.identifier)
    _field(e, "start_time", _iso(run.start_time))
    _field(e, "end_time", _iso(run.end_time))
    u = _group(e, "user", "NXuser")
    _field(u, "name", run.user_name)
    return e


def _fabrication_groups(ins, run: NexusRun) -> None:
    """``hardware`` (the simulated instrument) and ``software`` (afm-twin, MuJoCo), NXfabrication."""
    hw = _group(ins, "hardware", "NXfabrication")
    for k in ("vendor", "name", "model"):
        _field(hw, k, str(run.hardware.get(k, "")))
    sw = _group(ins, "software", "NXfabrication")
    _field(sw, "vendor", "afm-twin")
    _field(sw, "name", "afm-twin")
    _field(sw, "model", run.software_model)


def _cantilever_group(ins, run: NexusRun) -> None:
    """``cantilever/cantilever_config``: spring constant (N/m), resonance (Hz), tip radius (nm)."""
    can = _group(ins, "cantilever", "NXspm_cantilever")
    cc = _group(can, "cantilever_config", "NXspm_cantilever_config")
    _field(cc, "cantilever_type", "contact")
    _field(cc, "spring_constant", float(run.cantilever["spring_constant_n_per_m"]), "N/m")
    _field(cc, "resonance_frequency", float(run.cantilever["resonance_frequency_hz"]), "Hz")
    _field(cc, "curvature_radius_tip", float(run.cantilever["tip_radius_nm"]), "nm")


def _sensor_groups(ins, run: NexusRun, gzip: int) -> None:
    """``photo_detector`` (the acquired signal of every sample and its time, s) and ``piezo_sensor``
    (the measured x, y of every sample, µm)."""
    det = _group(ins, "photo_detector", "NXdetector")
    sen = _group(det, f"{run.signal_name}_sensor", "NXsensor")
    _field(sen, "name", f"lever {run.signal_name}")
    _field(sen, "measurement", run.signal_name).attrs["custom"] = np.bool_(True)  # not in NXsensor's list
    log = _group(sen, "value_log", "NXlog")
    _field(log, "time", np.asarray(run.t_s, dtype=float), "s", compress=gzip)
    _field(log, "value", np.asarray(run.signal, dtype=float), run.signal_units, compress=gzip)
    ps = _group(ins, "piezo_sensor", "NXspm_piezo_sensor")
    _field(ps, "x", run.measured_um[:, 0], "um", compress=gzip)
    _field(ps, "y", run.measured_um[:, 1], "um", compress=gzip)


def _scan_region_group(sc, region_um) -> None:
    """``scan_region`` (NXspm_scan_region): ranges, offsets, start and end of the region x0, x1, y0, y1 (µm)."""
    x0, x1, y0, y1 = (float(v) for v in region_um)
    reg = _group(sc, "scan_region", "NXspm_scan_region")
    for k, v in (
        ("scan_range_x", x1 - x0),
        ("scan_range_y", y1 - y0),
        ("scan_offset_value_x", 0.5 * (x0 + x1)),
        ("scan_offset_value_y", 0.5 * (y0 + y1)),
        ("scan_start_x", x0),
        ("scan_start_y", y0),
        ("scan_end_x", x1),
        ("scan_end_y", y1),
    ):
        _field(reg, k, v, "um")
    for k in ("scan_angle_x", "scan_angle_y"):
        _field(reg, k, 0.0, "deg")


def _scan_control_group(ins, run: NexusRun, gzip: int) -> None:
    """``scan_environment/spm_scan_control``: the scan type, the region and the pattern group (its
    parameters and the planned positions of every sample)."""
    env = _group(ins, "scan_environment", "NXenvironment")
    sc = _group(env, "spm_scan_control", "NXspm_scan_control")
    _field(sc, "scan_type", run.scan_type)
    _field(sc, "scan_control_type", "continuous")
    _scan_region_group(sc, run.region_um)
    pat = _group(sc, SCAN_TYPES[run.scan_type], "NXspm_scan_pattern")
    for k, (v, unit) in run.pattern_parameters.items():  # e.g. scan_speed_angular (rad/s)
        _field(pat, k, v, unit)
    _field(pat, "number_of_trajectory_points", np.int64(len(run.t_s)))
    # NXspm_scan_pattern gives trajectory_points no unit: they are the planned x, y in µm (as scan_region)
    _field(pat, "trajectory_points", np.asarray(run.trajectory_um, dtype=float), compress=gzip)


def _instrument_group(e, run: NexusRun, gzip: int) -> None:
    """``entry/instrument`` (NXinstrument): fabrication, cantilever, sensors, scan control and the
    twin's configuration as NXcollection groups."""
    ins = _group(e, "instrument", "NXinstrument")
    _fabrication_groups(ins, run)
    _cantilever_group(ins, run)
    _sensor_groups(ins, run, gzip)
    _scan_control_group(ins, run, gzip)
    for name, content in run.collections.items():
        _collection(ins, name, content)


def _write(fileobj, run: NexusRun, file_name: str, gzip: int) -> None:
    """The NXafm file of ``run`` written into the binary file object ``fileobj`` (:func:`nexus_bytes`)."""
    import h5py

    _check_run(run, gzip)
    with h5py.File(fileobj, "w") as f:
        _root_attributes(f, run, file_name)
        e = _entry_group(f, run)
        _instrument_group(e, run, gzip)
        smp = _group(e, "sample", "NXsample")
        _field(smp, "name", run.sample_name)
        _images_group(e, run.images, gzip)


def write_nexus(path, run: NexusRun, gzip: int = 0):
    """Write ``run`` as an NXafm file, atomically.

    Parameters
    ----------
    path : str or Path
        The ``.nxs`` file.
    run : NexusRun
        The content.
    gzip : int
        gzip level (1-9) of the arrays, 0 for none (see the module docstring).

    Returns
    -------
    Path
    """
    from pathlib import Path

    with atomic_file(path) as fh:  # written into the file as it is made (no copy of it in memory)
        _write(fh, run, Path(path).name, gzip)
    return Path(path)


def read_nexus_image(path, signal: str | None = None):
    """Read an image of an NXafm file written by :func:`write_nexus`.

    Parameters
    ----------
    path : str or Path
        The file.
    signal : str, optional
        The image's field in ``entry/data``; default the primary image (the group's ``signal``).

    Returns
    -------
    (np.ndarray, np.ndarray, np.ndarray, str)
        The image, x (µm), y (µm) and the image's units.
    """
    import h5py

    with h5py.File(path, "r") as f:
        d = f["entry"]["data"]
        sig = d.attrs["signal"] if signal is None else signal
        sig = sig.decode() if isinstance(sig, bytes) else str(sig)
        units = d[sig].attrs.get("units", "")
        return d[sig][()], d["x"][()], d["y"][()], units.decode() if isinstance(units, bytes) else str(units)
