"""The recorder: the object that streams a twin run into a Rerun recording.

Every scenario records through one :class:`Recorder` (``run.recorder`` in a scenario script).
It writes ``recording.rrd`` into the run folder and/or streams live to a Rerun viewer, and it
ships a default blueprint (:mod:`twin.io.rerun.blueprint`) so the viewer opens on a ready
layout. What it logs where, and in which unit, is :mod:`twin.io.rerun.catalog`.

Bulk data goes through ``send_columns`` in chunks of at most ``chunk_rows`` rows (per-row
``log`` is ~300x slower). Long runs call :meth:`Recorder.stream_block` once per block of
samples: data are buffered up to ``chunk_rows`` rows (or ``live_interval_s`` of wall time)
and then sent, and the sinks are flushed every ``flush_interval_s`` of wall time, so memory
stays bounded and a live viewer fills in as the scan runs.

Output targets
--------------
* a file (default): written to ``.recording.rrd.tmp`` next to the final path and renamed to
  ``recording.rrd`` by :meth:`Recorder.close`. Recorders still open when the interpreter
  exits (an exception, Ctrl-C, a script that forgot ``close()``) are closed by an ``atexit``
  hook, so the file is complete and valid. A hard kill (SIGKILL, ``os._exit``) leaves the
  temporary file with everything up to the last periodic flush; the viewer and
  :class:`rerun.chunk.RrdReader` read it, and :func:`twin.io.rerun.repair.repair` turns it
  into a valid ``recording.rrd`` (``python -m twin.io.rerun repair runs/.../.recording.rrd.tmp``).
* ``spawn=True``: start a native viewer on 127.0.0.1:``spawn_port`` (or reuse the one
  already listening there); it needs a display -- without one a warning is printed and only
  the file is written.
* ``connect=URL``: stream live to a running viewer or Rerun relay (``rerun --serve-relay``),
  e.g. ``rerun+http://127.0.0.1:9876/relay``; an unreachable URL prints a warning and only the file
  is written. Spawn/connect tee into the file as well.
* disabled (``--no-record``): every method is a cheap no-op.
"""

from __future__ import annotations

import atexit
import json
import os
import sys
import time
import weakref
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from twin.io.rerun.blueprint import default_blueprint
from twin.io.rerun.catalog import FREQUENCY, NS_PER_S, PALETTE, RECORDING_NAME, SAMPLE, SIM_TIME, entity_doc
from twin.io.rerun.decimate import envelope_indices
from twin.io.rerun.viewer import has_display, reachable, spawn_viewer


def _warn(msg: str) -> None:
    print(f"warning: {msg}", file=sys.stderr)


_OPEN: "weakref.WeakSet[Recorder]" = weakref.WeakSet()
_ATEXIT_REGISTERED = False


def _close_all_at_exit() -> None:
    for r in list(_OPEN):
        try:
            r.close()
        except Exception as exc:  # noqa: BLE001 - best effort at interpreter exit
            _warn(f"closing the recording at exit failed: {exc}")


class Recorder:
    """Owns a Rerun recording stream; every method is a no-op when disabled.

    Use :meth:`for_run` from scenario scripts.

    Parameters
    ----------
    app_id : str
        Rerun application id (``afm-twin/<scenario>``).
    path : path-like or None
        Final ``.rrd`` path; ``None`` for no file.
    spawn : bool
        Also stream to a newly spawned native viewer.
    connect : str or None
        Also stream to a running viewer / Rerun relay at this URL.
    enabled : bool
        ``False`` makes every method a no-op.
    recording_id : str or None
        Rerun recording id (random when ``None``).
    chunk_rows : int
        Rows per ``send_columns`` chunk (streamed data are buffered up to this).
    flush_interval_s : float
        Wall-clock seconds between sink flushes while streaming (keeps the temporary file
        near-complete for a hard kill).
    flush_rows : int
        Also flush after this many rows were sent since the last flush: the file sink writes
        asynchronously, so this bounds the data queued in memory (~24 MB per 1e6 rows).
    live_interval_s : float
        Wall-clock seconds after which buffered streamed data are sent even if fewer than
        ``chunk_rows`` rows are pending (only when streaming live).
    spawn_port : int
        Port of the spawned viewer.
    record_rate_hz : float
        Scalar series are kept at most at this many min/max buckets per simulated second
        (:func:`twin.io.rerun.decimate.envelope_indices`); 0 (the default) keeps every sample, as
        given. A scenario's recording uses ``--record-rate`` (default
        :data:`twin.io.rerun.decimate.RECORD_RATE_HZ`). What was decimated is in :attr:`decimated`.
    """

    def __init__(
        self,
        app_id: str,
        path: Path | None = None,
        spawn: bool = False,
        connect: str | None = None,
        enabled: bool = True,
        recording_id: str | None = None,
        chunk_rows: int = 16384,
        flush_interval_s: float = 2.0,
        flush_rows: int = 500_000,
        live_interval_s: float = 0.25,
        spawn_port: int = 9876,
        record_rate_hz: float = 0.0,
    ):
        self.app_id = app_id.replace("/", "-")  # rerun 0.41 warns about '/' in application ids
        self.path = Path(path) if path is not None else None
        self.chunk_rows = int(chunk_rows)
        self.flush_interval_s = float(flush_interval_s)
        self.flush_rows = int(flush_rows)
        self._rows_since_flush = 0
        self.live_interval_s = float(live_interval_s)
        self.kinds: dict[str, str] = {}  # logged entity path -> kind (drives the blueprint)
        self.rows: dict[str, int] = {}  # rows sent per entity path (timeful data)
        self.record_rate_hz = float(record_rate_hz)
        self.decimated: dict[str, list[int]] = {}  # scalar path -> [rows given, rows kept] where decimated
        self.live = False
        self._closed = False
        self._tmp: Path | None = None
        self._pending: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
        self._pending_rows = 0
        self._next_sample = 0
        self._last_send = self._last_flush = time.monotonic()
        self._blueprint_key: tuple | None = None
        self._blueprint_dirty = False
        self._last_blueprint = 0.0
        self._last_xy: dict[str, np.ndarray] = {}
        self._styled: set[str] = set()  # scalar paths with explicit series names
        self._image_range: dict[str, tuple[float, float]] = {}
        self.rec = None
        self.enabled = bool(enabled) and (path is not None or spawn or connect is not None)
        if self.enabled:
            self._open(spawn, connect, recording_id, spawn_port)

    @classmethod
    def for_run(
        cls, app_id: str, out_dir: Path, save: bool = True, spawn: bool = False, connect: str | None = None, **kwargs
    ) -> "Recorder":
        """The recorder of a scenario run: ``out_dir/recording.rrd`` unless ``save`` is false.

        Disabled (every method a no-op) when nothing is saved, spawned or connected.

        Parameters
        ----------
        app_id : str
            Rerun application id (``afm-twin/<scenario>``).
        out_dir : path-like
            The run folder; the recording is written to ``out_dir/recording.rrd``.
        save : bool
            Write the recording file (``--no-record`` gives False).
        spawn : bool
            Also stream to a newly spawned native viewer.
        connect : str or None
            Also stream to a running viewer / Rerun relay at this URL.
        **kwargs
            Further arguments of :class:`Recorder` (e.g. ``chunk_rows``, ``flush_interval_s``).
        """
        path = Path(out_dir) / RECORDING_NAME if save else None
        return cls(
            app_id, path=path, spawn=spawn, connect=connect, enabled=save or spawn or connect is not None, **kwargs
        )

    # -- internals ---------------------------------------------------------------------------
    def _open(self, spawn: bool, connect: str | None, recording_id: str | None, spawn_port: int) -> None:
        """Start the recording stream on its sinks; disabled when no target is left."""
        global _ATEXIT_REGISTERED
        import rerun as rr

        spawn, connect = self._live_targets(spawn, connect)
        if self.path is None and not spawn and connect is None:
            self.enabled = False
            return
        self.rec = rr.RecordingStream(self.app_id, recording_id=recording_id)
        sinks = []
        if spawn:
            url = spawn_viewer(spawn_port)
            if url is None:
                _warn(f"--spawn: the Rerun viewer did not start on port {spawn_port}; not streaming live")
            else:
                sinks.append(rr.GrpcSink(url))
        if connect is not None:
            sinks.append(rr.GrpcSink(connect))
        self.live = bool(sinks)
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = self.path.with_name(f".{self.path.name}.tmp")
            sinks.append(rr.FileSink(str(self._tmp)))
        self.rec.set_sinks(*sinks)
        _OPEN.add(self)
        if not _ATEXIT_REGISTERED:
            # registered after `import rerun`, so it runs before rerun's own shutdown hook
            atexit.register(_close_all_at_exit)
            _ATEXIT_REGISTERED = True

    def _live_targets(self, spawn: bool, connect: str | None) -> tuple[bool, str | None]:
        """``spawn`` and ``connect`` as far as they can work: no spawn without a display, no
        connect to a URL where nothing listens (each with a warning)."""
        saved = f"; the recording is saved to {self.path}" if self.path else ""
        if spawn and not has_display():
            _warn("--spawn: no display (DISPLAY/WAYLAND_DISPLAY unset), not starting a viewer" + saved)
            spawn = False
        if connect is not None and not reachable(connect):
            _warn(f"--connect: nothing listens at {connect}; not streaming live" + saved)
            connect = None
        return spawn, connect

    def _note(self, path: str, kind: str, rows: int | None = None) -> None:
        path = path.strip("/")
        new = path not in self.kinds
        self.kinds.setdefault(path, kind)
        if rows is not None:
            self.rows[path] = self.rows.get(path, 0) + int(rows)
            self._rows_since_flush += int(rows)
        if new:
            doc = entity_doc(path)
            if (
                kind in ("scalar", "frequency")
                and doc is not None
                and doc.kind == "scalar"
                and path not in self._styled
            ):
                import rerun as rr

                self.rec.log(
                    path, rr.SeriesLines(names=[doc.label], colors=[doc.color] if doc.color else None), static=True
                )
            if self.live:
                # live: the first layout at once, later changes at most once a second (each
                # send adds a blueprint store to the file), the final one at close
                if self._blueprint_key is None or time.monotonic() - self._last_blueprint >= 1.0:
                    self._send_blueprint()
                else:
                    self._blueprint_dirty = True

    def _send_blueprint(self) -> None:
        self._blueprint_dirty = False
        key = tuple(sorted(self.kinds.items()))
        if key == self._blueprint_key:
            return
        self._blueprint_key = key
        self._last_blueprint = time.monotonic()
        self.rec.send_blueprint(default_blueprint(self.kinds), make_active=True, make_default=True)

    def _time_columns(self, t_s: np.ndarray, sample: np.ndarray | None) -> list:
        import rerun as rr

        idx = [
            rr.TimeColumn(
                SIM_TIME, duration=np.round(np.asarray(t_s, dtype=np.float64) * NS_PER_S).astype("timedelta64[ns]")
            )
        ]
        if sample is not None:
            idx.append(rr.TimeColumn(SAMPLE, sequence=np.asarray(sample, dtype=np.int64)))
        return idx

    def _send_scalars(self, path: str, t_s: np.ndarray, sample: np.ndarray | None, values: np.ndarray) -> None:
        import rerun as rr

        keep = envelope_indices(t_s, values, self.record_rate_hz)
        if keep is not None:
            given = self.decimated.setdefault(path, [0, 0])
            given[0] += len(t_s)
            given[1] += len(keep)
            t_s, values = t_s[keep], values[keep]
            sample = None if sample is None else sample[keep]
        n = len(t_s)
        for a in range(0, n, self.chunk_rows):
            b = min(n, a + self.chunk_rows)
            self.rec.send_columns(
                path,
                indexes=self._time_columns(t_s[a:b], None if sample is None else sample[a:b]),
                columns=rr.Scalars.columns(scalars=values[a:b]),
            )
        self._note(path, "scalar", n)

    def _maybe_flush(self, force: bool = False) -> None:
        now = time.monotonic()
        if self._blueprint_dirty and now - self._last_blueprint >= 1.0:
            self._send_blueprint()
        if force or now - self._last_flush >= self.flush_interval_s or self._rows_since_flush >= self.flush_rows:
            self._last_flush = now
            self._rows_since_flush = 0
            try:
                self.rec.flush(timeout_sec=10.0 if not self.live else 2.0)
            except Exception as exc:  # noqa: BLE001 - a slow/dead live viewer must not stop the run
                if not getattr(self, "_flush_warned", False):
                    _warn(f"Rerun flush: {exc}")
                    self._flush_warned = True

    def _send_pending(self) -> None:
        for path, parts in self._pending.items():
            t = np.concatenate([p[0] for p in parts])
            s = np.concatenate([p[1] for p in parts])
            v = np.concatenate([p[2] for p in parts])
            self._send_scalars(path, t, s, v)
        self._pending.clear()
        self._pending_rows = 0
        self._last_send = time.monotonic()

    # -- logging -----------------------------------------------------------------------------
    def log_config(self, config: Mapping) -> None:
        """Static JSON of the run configuration at ``run/config`` (a markdown code block).

        Parameters
        ----------
        config : mapping
            The run configuration; values JSON cannot encode are written as their ``str``.
        """
        if not self.enabled:
            return
        import rerun as rr

        text = json.dumps(config, indent=2, default=str)
        self.rec.log("run/config", rr.TextDocument(f"```json\n{text}\n```", media_type="text/markdown"), static=True)
        self._note("run/config", "text")

    def log_scalars(self, path: str, t_s: np.ndarray, values: np.ndarray, sample: np.ndarray | None = None) -> None:
        """A whole scalar time series at once: ``values`` (n,) or (n, k) against ``sim_time`` = ``t_s``.

        Parameters
        ----------
        path : str
            Entity path, preferably one of :data:`ENTITY_PATHS`.
        t_s : array (n,)
            Simulated time of each row, s.
        values : array (n,) or (n, k)
            Values in the unit of the path (µm, nm, V, ...).
        sample : array (n,) of int, optional
            Controller tick index of each row (``sample`` timeline).
        """
        if not self.enabled:
            return
        t_s = np.asarray(t_s, dtype=np.float64)
        values = np.asarray(values, dtype=np.float64)
        if values.shape[0] != t_s.shape[0]:
            raise ValueError(f"log_scalars({path!r}): {values.shape[0]} values for {t_s.shape[0]} times")
        self._send_scalars(path.strip("/"), t_s, None if sample is None else np.asarray(sample, np.int64), values)
        self._maybe_flush()

    def stream_block(
        self,
        t_s: np.ndarray,
        sample: np.ndarray | None,
        channels: Mapping[str, np.ndarray],
        paths: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        """Record one block of a long run (call once per block; memory stays bounded).

        Parameters
        ----------
        t_s : array (n,)
            Simulated time of the block's samples, s.
        sample : array (n,) of int or None
            Tick indices; ``None`` continues a running counter.
        channels : mapping of str to array (n,)
            Entity path -> values, e.g. ``{"scanner/sensor/x": y[:, 0], ...}``.
        paths : mapping of str to array (n, 2), optional
            2-D path segments, e.g. ``{"trajectory/measured": xy_um}``; logged as one line
            strip per block at the block's last ``sim_time`` (joined to the previous block).
        """
        if not self.enabled:
            return
        t_s = np.asarray(t_s, dtype=np.float64).ravel()
        n = t_s.shape[0]
        if sample is None:
            sample = np.arange(self._next_sample, self._next_sample + n, dtype=np.int64)
        sample = np.asarray(sample, dtype=np.int64).ravel()
        if n:
            self._next_sample = int(sample[-1]) + 1
        for path, v in channels.items():
            v = np.asarray(v, dtype=np.float64)
            if v.shape[0] != n:
                raise ValueError(f"stream_block: channel {path!r} has {v.shape[0]} rows for {n} times")
            self._pending.setdefault(path.strip("/"), []).append((t_s, sample, v))
        self._pending_rows += n
        now = time.monotonic()
        if self._pending_rows >= self.chunk_rows or (self.live and now - self._last_send >= self.live_interval_s):
            self._send_pending()
        if paths and n:
            for path, xy in paths.items():
                self.stream_path(path, float(t_s[-1]), xy, sample=int(sample[-1]))
        self._maybe_flush()

    def stream_path(
        self, path: str, t_s: float, xy: np.ndarray, sample: int | None = None, max_points: int = 2000
    ) -> None:
        """One segment of a growing 2-D path (µm) at ``sim_time`` = ``t_s``.

        The segment starts at the previous segment's last point so the drawn path is
        continuous; it is decimated to at most ``max_points`` points. The trajectory view of
        the default blueprint shows all segments up to the time cursor.

        Parameters
        ----------
        path : str
            Entity path, e.g. ``trajectory/measured``.
        t_s : float
            Simulated time of the segment, s.
        xy : array (n, 2)
            The segment's x, y points, µm (an empty segment logs nothing).
        sample : int, optional
            Tick index of the segment (``sample`` timeline).
        max_points : int
            Largest number of points logged for the segment (its last point is always kept).
        """
        if not self.enabled:
            return
        import rerun as rr

        path = path.strip("/")
        xy = np.asarray(xy, dtype=np.float32).reshape(-1, 2)
        if xy.shape[0] == 0:
            return
        step = max(1, int(np.ceil(xy.shape[0] / max_points)))
        seg = xy[::step]
        if step > 1 and not np.array_equal(seg[-1], xy[-1]):
            seg = np.vstack([seg, xy[-1:]])
        if path in self._last_xy:
            seg = np.vstack([self._last_xy[path], seg])
        self._last_xy[path] = xy[-1:].copy()
        doc = entity_doc(path)
        self.rec.set_time(SIM_TIME, duration=float(t_s))
        if sample is not None:
            self.rec.set_time(SAMPLE, sequence=int(sample))
        self.rec.log(
            path,
            rr.LineStrips2D([seg], colors=[doc.color] if doc and doc.color else None, radii=rr.Radius.ui_points(1.0)),
        )
        self.rec.reset_time()
        self._note(path, "strips2d", 1)

    def log_series_style(self, path: str, names: list[str], colors: list | None = None) -> None:
        """Static series names (with units) and optional colours for a scalar entity.

        Parameters
        ----------
        path : str
            Entity path of the scalar series.
        names : list of str
            One name per series (column), with the unit, e.g. ``["sensor x (µm)"]``.
        colors : list of (int, int, int), optional
            One RGB colour (0-255) per series; None lets the viewer choose.
        """
        if not self.enabled:
            return
        import rerun as rr

        self.rec.log(path, rr.SeriesLines(names=names, colors=colors), static=True)
        self._styled.add(path.strip("/"))

    def log_line_strips2d(
        self, path: str, strips: list[np.ndarray], labels: list[str] | None = None, colors: list | None = None
    ) -> None:
        """Static 2-D line strips (e.g. a planned trajectory, µm).

        Parameters
        ----------
        path : str
            Entity path, e.g. ``trajectory/planned``.
        strips : list of array (n, 2)
            The strips' x, y points, µm.
        labels : list of str, optional
            One label per strip (not drawn on the view for a single strip).
        colors : list of (int, int, int), optional
            One RGB colour (0-255) per strip; default: the colour of the path in
            :data:`ENTITY_PATHS`, if any.
        """
        if not self.enabled:
            return
        import rerun as rr

        doc = entity_doc(path)
        if colors is None and doc is not None and doc.color is not None:
            colors = [doc.color] * len(strips)
        self.rec.log(
            path,
            rr.LineStrips2D(
                [np.asarray(s, dtype=np.float32) for s in strips],
                labels=labels,
                colors=colors,
                radii=rr.Radius.ui_points(1.0),
                show_labels=False if labels is not None and len(strips) == 1 else None,
            ),
            static=True,
        )
        self._note(path, "strips2d")

    def log_trajectory(self, path: str, xy_um: np.ndarray, label: str | None = None, max_points: int = 200_000) -> None:
        """A whole static 2-D path (µm), decimated to at most ``max_points`` points.

        Parameters
        ----------
        path : str
            Entity path, e.g. ``trajectory/planned``.
        xy_um : array (n, 2)
            The path's x, y points, µm.
        label : str, optional
            Label of the path (default: the label in :data:`ENTITY_PATHS`, else ``path``).
        max_points : int
            Largest number of points logged (every k-th point is kept).
        """
        if not self.enabled:
            return
        xy = np.asarray(xy_um, dtype=np.float32).reshape(-1, 2)
        step = max(1, int(np.ceil(xy.shape[0] / max_points)))
        doc = entity_doc(path)
        self.log_line_strips2d(path, [xy[::step]], labels=[label or (doc.label if doc else path)])

    def log_run(self, run, max_rows: int = 200_000, prefix: str = "") -> None:
        """Log a scanner closed-loop record (:class:`twin.sim.runner.RunResult`: plain arrays) under
        the documented entity paths (``scanner/reference|sensor|true|voltage/x|y``,
        ``scanner/error/radial``, ``probe/deflection``, ``trajectory/planned|measured``),
        decimated to ``max_rows`` rows.

        Parameters
        ----------
        run : RunResult
            Its ``t_s`` (s), ``ref_um``, ``sensor_um``, ``true_um`` (µm), ``u_v`` (V) and
            ``deflection_nm`` (nm; NaN on the fast tier's scanner loop) are read.
        max_rows : int
            Largest number of rows logged per series.
        prefix : str
            Prefix of every entity path (e.g. ``"run3/"``).
        """
        n = len(run.t_s)
        if not self.enabled or n == 0:
            return
        step = max(1, -(-n // max_rows))
        t = run.t_s[::step]
        k = np.arange(0, n, step)
        for name, arr in (
            ("reference", run.ref_um),
            ("sensor", run.sensor_um),
            ("true", run.true_um),
            ("voltage", run.u_v),
        ):
            for i, ax in enumerate("xy"):
                self.log_scalars(f"{prefix}scanner/{name}/{ax}", t, arr[::step, i], sample=k)
        err = np.hypot(*(run.ref_um[::step].astype(np.float64) - run.sensor_um[::step]).T)
        self.log_scalars(f"{prefix}scanner/error/radial", t, err, sample=k)
        if np.any(np.isfinite(run.deflection_nm)):
            self.log_scalars(f"{prefix}probe/deflection", t, run.deflection_nm[::step], sample=k)
        self.log_trajectory(f"{prefix}trajectory/planned", run.ref_um, max_points=max_rows)
        self.log_trajectory(f"{prefix}trajectory/measured", run.sensor_um, max_points=max_rows)

    def log_image(
        self,
        path: str,
        img: np.ndarray,
        t_s: float | None = None,
        sample: int | None = None,
        value_range: tuple[float, float] | None = None,
    ) -> None:
        """A height image (nm) at ``sim_time`` = ``t_s`` (static when ``t_s`` is None).

        Stored as a 2-D tensor (dims ``y``, ``x``) so the viewer shows the heights with a
        colour map and reports the value under the cursor. Call it every N blocks with the
        image reconstructed so far and the viewer shows it filling in; pixels not yet
        measured should be NaN. Each call stores the whole image (float32): 50 snapshots of
        512 x 512 cost ~50 MB.

        Parameters
        ----------
        path : str
            ``image/reconstructed``, ``image/truth`` or another ``image/...`` path.
        img : array (rows, cols)
            Heights, nm; row 0 is drawn at the top.
        t_s : float, optional
            Simulated time of this snapshot, s.
        sample : int, optional
            Tick index of this snapshot.
        value_range : (lo, hi), optional
            Colour-map range, nm. Default: the 0.5-99.5 percentile range of the finite
            pixels, widened over earlier snapshots of the same path. Pass a fixed range
            (e.g. ``(0, step_nm)``) to keep the colours fixed from the first snapshot.
        """
        if not self.enabled:
            return
        import rerun as rr

        img = np.asarray(img, dtype=np.float32)
        if img.ndim != 2:
            raise ValueError(f"log_image({path!r}): expected a 2-D array, got shape {img.shape}")
        finite = img[np.isfinite(img)]
        if value_range is None and finite.size:
            # robust (0.5 / 99.5 percentiles: a few outliers do not wash out the picture) and
            # widened over the snapshots of the same path, so colours keep their meaning
            lo, hi = (float(v) for v in np.percentile(finite, [0.5, 99.5]))
            if path in self._image_range:
                lo, hi = min(lo, self._image_range[path][0]), max(hi, self._image_range[path][1])
            self._image_range[path] = (lo, hi)
            value_range = (lo, hi if hi > lo else lo + 1.0)
        arch = rr.Tensor(img, dim_names=["y", "x"], value_range=value_range)
        if t_s is None:
            self.rec.log(path, arch, static=True)
            self._note(path, "tensor")
            return
        if self._pending:
            self._send_pending()
        self.rec.set_time(SIM_TIME, duration=float(t_s))
        if sample is not None:
            self.rec.set_time(SAMPLE, sequence=int(sample))
        self.rec.log(path, arch)
        self.rec.reset_time()
        self._note(path, "tensor", 1)
        self._maybe_flush()

    def log_bode(
        self,
        name: str,
        f_hz: np.ndarray,
        response,
        label: str | None = None,
        figure: Callable[[np.ndarray, np.ndarray, np.ndarray, list[str], str], bytes] | None = None,
    ) -> None:
        """FRF(s) as Bode data under ``frf/<name>/``.

        Logs ``frf/<name>/magnitude_db`` (dB) and ``frf/<name>/phase_deg`` (deg, unwrapped)
        on the ``frequency_mhz`` timeline (one series per response) and, with ``figure``, the
        Bode plot it draws (with a logarithmic frequency axis) at ``frf/<name>/bode`` (the
        viewer's plot view cannot use a logarithmic, non-time x axis).

        Parameters
        ----------
        name : str
            FRF name, e.g. ``"x"`` (the entity is ``frf/x/...``).
        f_hz : array (n,)
            Frequencies, Hz (positive, increasing).
        response : array (n,) complex, or mapping of label to array (n,) complex
            The complex frequency response(s), e.g. ``{"twin": H, "reference": G}``.
        label : str, optional
            Series label when ``response`` is a single array (default ``name``).
        figure : callable, optional
            Draws the Bode plot logged (as a PNG) at ``frf/<name>/bode``:
            ``figure(f_hz, mag_db, phase_deg, labels, title)`` gets the frequencies (Hz), one
            column of magnitude (dB) and of unwrapped phase (deg) per series, the series' labels
            and the title ``frf/<name>``, and returns the PNG's bytes (the identification plots'
            :func:`twin.ident.plots.bode_png`). None logs no plot.
        """
        if not self.enabled:
            return
        import rerun as rr

        f_hz = np.asarray(f_hz, dtype=np.float64)
        if isinstance(response, Mapping):
            labels = list(response)
            hs = [np.asarray(response[k], dtype=np.complex128) for k in labels]
        else:
            labels = [label or name]
            hs = [np.asarray(response, dtype=np.complex128)]
        for h in hs:
            if h.shape != f_hz.shape:
                raise ValueError(f"log_bode({name!r}): response shape {h.shape} != frequency shape {f_hz.shape}")
        mag_db = np.column_stack([20 * np.log10(np.maximum(np.abs(h), 1e-300)) for h in hs])
        phase_deg = np.column_stack([np.degrees(np.unwrap(np.angle(h))) for h in hs])
        for part, values, unit in (("magnitude_db", mag_db, "dB"), ("phase_deg", phase_deg, "deg")):
            path = f"frf/{name}/{part}"
            what = "|G|" if part == "magnitude_db" else "phase"
            self.log_frequency_series(
                path,
                f_hz,
                values if len(labels) > 1 else values[:, 0],
                names=[f"{lab} {what} ({unit})" for lab in labels],
            )
        if figure is not None:
            png = figure(f_hz, mag_db, phase_deg, labels, f"frf/{name}")
            self.rec.log(f"frf/{name}/bode", rr.EncodedImage(contents=png, media_type="image/png"), static=True)
            self._note(f"frf/{name}/bode", "image")

    def log_frequency_series(
        self, path: str, f_hz: np.ndarray, values: np.ndarray, names: list[str] | None = None
    ) -> None:
        """Scalars against frequency (e.g. coherence) on the ``frequency_mhz`` timeline.

        Parameters
        ----------
        path : str
            Entity path, e.g. ``frf/x/coherence``.
        f_hz : array (n,)
            Frequencies, Hz (rounded to 1 mHz on the timeline).
        values : array (n,) or (n, k)
            Values (unit in ``names``, e.g. ``["coherence (1)"]``).
        names : list of str, optional
            One series name (with the unit) per column, logged as the entity's static style.
        """
        if not self.enabled:
            return
        import rerun as rr

        f_mhz = np.round(np.asarray(f_hz, dtype=np.float64) * 1e3).astype(np.int64)
        values = np.asarray(values, dtype=np.float64)
        if values.shape[0] != f_mhz.shape[0]:
            raise ValueError(
                f"log_frequency_series({path!r}): {values.shape[0]} values for {f_mhz.shape[0]} frequencies"
            )
        if names is not None:
            colors = [PALETTE[k % len(PALETTE)] for k in range(len(names))] if len(names) > 1 else None
            self.log_series_style(path, names, colors=colors)
        self.rec.send_columns(
            path, indexes=[rr.TimeColumn(FREQUENCY, sequence=f_mhz)], columns=rr.Scalars.columns(scalars=values)
        )
        self._note(path, "frequency", len(f_mhz))

    # -- lifecycle ---------------------------------------------------------------------------
    def flush(self) -> None:
        """Send buffered rows and flush the sinks (blocking)."""
        if not self.enabled or self._closed:
            return
        if self._pending:
            self._send_pending()
        self._maybe_flush(force=True)

    def close(self) -> None:
        """Send buffered data and the blueprint, flush, finalise the file (atomic rename).

        Safe to call twice; called automatically at interpreter exit for open recorders.
        """
        if not self.enabled or self._closed:
            return
        self._closed = True
        _OPEN.discard(self)
        try:
            if self._pending:
                self._send_pending()
            self._blueprint_key = None
            self._send_blueprint()
            self._maybe_flush(force=True)
        finally:
            try:
                self.rec.disconnect()
            finally:
                if self.path is not None and self._tmp is not None and self._tmp.exists():
                    os.replace(self._tmp, self.path)

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
