"""Rerun recordings of twin runs (first version; see issue 7 for the full layout).

One :class:`Recorder` per run owns the ``rerun.RecordingStream``. Bulk data goes through
``send_columns`` in blocks (per-row ``log`` is ~300x slower). Timelines: ``sim_time``
(simulated time, duration) and ``sample`` (controller tick index).
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np


class Recorder:
    """Owns a Rerun recording stream; every method is a no-op when disabled.

    Use :meth:`for_run` from scenario scripts.
    """

    def __init__(self, app_id: str, path: Path | None = None, spawn: bool = False,
                 connect: str | None = None, enabled: bool = True):
        self.app_id = app_id
        self.path = Path(path) if path is not None else None
        self.enabled = enabled and (path is not None or spawn or connect is not None)
        self._blueprint_parts: set[str] = set()
        self._closed = False
        self.rec = None
        if not self.enabled:
            return
        import rerun as rr

        self.rec = rr.RecordingStream(app_id)
        if spawn:
            self.rec.spawn()
        if connect is not None:
            self.rec.connect_grpc(connect)
        self._tmp = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = self.path.with_name(f".{self.path.name}.tmp")
            if spawn or connect is not None:
                # tee: keep streaming live and also write the file
                self.rec.set_sinks(rr.GrpcSink(connect) if connect else rr.GrpcSink(), rr.FileSink(str(self._tmp)))
            else:
                self.rec.save(self._tmp)

    @classmethod
    def for_run(cls, app_id: str, out_dir: Path, save: bool = True, spawn: bool = False,
                connect: str | None = None) -> "Recorder":
        path = Path(out_dir) / "recording.rrd" if save else None
        return cls(app_id, path=path, spawn=spawn, connect=connect, enabled=save or spawn or connect is not None)

    # -- logging -----------------------------------------------------------------------
    def log_config(self, config: Mapping) -> None:
        """Static JSON of the run configuration at ``run/config``."""
        if not self.enabled:
            return
        import json

        import rerun as rr

        self.rec.log("run/config", rr.TextDocument(json.dumps(config, indent=2, default=str),
                                                   media_type="text/markdown"), static=True)

    def log_scalars(self, path: str, t_s: np.ndarray, values: np.ndarray, sample: np.ndarray | None = None) -> None:
        """A scalar time series ``values`` (n,) or (n, k) against ``sim_time`` = ``t_s``."""
        if not self.enabled:
            return
        import rerun as rr

        t_s = np.asarray(t_s, dtype=np.float64)
        values = np.asarray(values, dtype=np.float64)
        idx = [rr.TimeColumn("sim_time", duration=t_s)]
        if sample is not None:
            idx.append(rr.TimeColumn("sample", sequence=np.asarray(sample, dtype=np.int64)))
        self.rec.send_columns(path, indexes=idx, columns=rr.Scalars.columns(scalars=values))
        self._blueprint_parts.add(path.split("/")[0])

    def log_series_style(self, path: str, names: list[str]) -> None:
        if not self.enabled:
            return
        import rerun as rr

        self.rec.log(path, rr.SeriesLines(names=names), static=True)

    def log_line_strips2d(self, path: str, strips: list[np.ndarray], labels: list[str] | None = None) -> None:
        """Static 2-D line strips (e.g. Bode curves or trajectories)."""
        if not self.enabled:
            return
        import rerun as rr

        self.rec.log(path, rr.LineStrips2D([np.asarray(s, dtype=np.float32) for s in strips], labels=labels),
                     static=True)
        self._blueprint_parts.add(path.split("/")[0])

    def close(self) -> None:
        """Flush and finalise the recording file (atomic rename)."""
        if not self.enabled or self._closed:
            return
        self._closed = True
        import os

        import rerun as rr
        import rerun.blueprint as rrb

        self.rec.send_blueprint(rrb.Blueprint(rrb.Grid(
            *[rrb.TimeSeriesView(origin=p) if p not in ("frf", "trajectory", "image") else rrb.Spatial2DView(origin=p)
              for p in sorted(self._blueprint_parts)]
        )))
        self.rec.flush()
        self.rec.disconnect()
        if self.path is not None and self._tmp is not None and self._tmp.exists():
            os.replace(self._tmp, self.path)
