"""Reading a recording back: its scalar series, its rows per entity and its blueprint's views.

For tests, quick checks and re-plotting a run from its ``.rrd`` (a repaired or still-open
``.recording.rrd.tmp`` is read as well). Chunks are selected with Rerun's own reader and stream
filters (:class:`rerun.chunk.RrdReader`), and columns are named by the archetypes' component
descriptors, so nothing here depends on how Rerun lays out a file.
"""

from __future__ import annotations

import os

import numpy as np

from twin.io.rerun.catalog import LOG_TIME, NS_PER_S, SAMPLE, SIM_TIME


def read_recording(path: str | os.PathLike) -> dict[str, dict[str, np.ndarray]]:
    """Timeful scalar data of a recording: ``{entity path: {"sim_time_s", "sample", "values"}}``.

    Rows are sorted by ``sim_time``. Meant for tests and quick checks (loads everything).
    The chunks are selected with Rerun's own stream filters (the ``Scalars`` component's
    descriptor and the ``sim_time`` timeline), and columns are named by that descriptor.

    Parameters
    ----------
    path : path-like
        The ``.rrd`` file (a repaired or still-open ``.recording.rrd.tmp`` is read as well).

    Returns
    -------
    dict
        Per entity path: ``sim_time_s`` (s), ``sample`` (tick index, -1 where not logged) and
        ``values`` (n,) or (n, k) in the entity's unit.
    """
    import pyarrow as pa
    import rerun as rr
    import rerun.chunk as rrc

    scalars = rr.Scalars.descriptor_scalars()
    out: dict[str, dict[str, list]] = {}
    chunks = rrc.RrdReader(path).stream().filter(is_static=False, has_timeline=SIM_TIME, components=scalars)
    for ch in chunks:
        rb = ch.to_record_batch()
        d = out.setdefault(ch.entity_path.strip("/"), {"sim_time_s": [], "sample": [], "values": []})
        t = rb.column(SIM_TIME).cast(pa.int64()).to_numpy(zero_copy_only=False) / NS_PER_S
        d["sim_time_s"].append(t)
        d["sample"].append(
            rb.column(SAMPLE).to_numpy(zero_copy_only=False)
            if SAMPLE in ch.timeline_names
            else np.full(len(t), -1, np.int64)
        )
        col = rb.column(scalars.component)
        flat = pa.concat_arrays(col.chunks) if isinstance(col, pa.ChunkedArray) else col
        v = np.asarray(flat.flatten().to_numpy(zero_copy_only=False)).reshape(len(t), -1)
        d["values"].append(v[:, 0] if v.shape[1] == 1 else v)
    res: dict[str, dict[str, np.ndarray]] = {}
    for p, d in out.items():
        t = np.concatenate(d["sim_time_s"])
        order = np.argsort(t, kind="stable")
        res[p] = {
            "sim_time_s": t[order],
            "sample": np.concatenate(d["sample"])[order],
            "values": np.concatenate(d["values"])[order],
        }
    return res


def entity_rows(path: str | os.PathLike, static: bool = False) -> dict[str, int]:
    """Rows per entity path of a recording's data store (timeful rows, or static ones).

    Parameters
    ----------
    path : path-like
        The ``.rrd`` file.
    static : bool
        Count the static rows instead of the timeful ones.
    """
    import rerun.chunk as rrc

    rows: dict[str, int] = {}
    for ch in rrc.RrdReader(path).stream().filter(is_static=static):
        p = ch.entity_path.strip("/")
        rows[p] = rows.get(p, 0) + ch.num_rows
    return rows


def blueprint_views(path: str | os.PathLike) -> list[dict[str, str]]:
    """The views of the latest blueprint stored in a recording: class, name and origin.

    Returns an empty list when the file holds no blueprint. Columns are named by the
    ``ViewBlueprint`` archetype's component descriptors.

    Parameters
    ----------
    path : path-like
        The ``.rrd`` file; with several blueprint stores, the one logged last is read.
    """
    import rerun.blueprint as rrb
    import rerun.chunk as rrc

    reader = rrc.RrdReader(path)
    bps = reader.blueprints()
    if not bps:
        return []

    def last_log_time(store) -> int:
        t = [
            max(c.to_record_batch().column(LOG_TIME).cast("int64").to_pylist() or [0])
            for c in reader.stream(store=store).filter(has_timeline=LOG_TIME)
        ]
        return max(t or [0])

    store = max(bps, key=last_log_time) if len(bps) > 1 else bps[0]
    vb = rrb.archetypes.ViewBlueprint
    fields = {
        "class": vb.descriptor_class_identifier(),
        "name": vb.descriptor_display_name(),
        "origin": vb.descriptor_space_origin(),
    }
    views = []
    for ch in reader.stream(store=store):
        rb = ch.to_record_batch()
        names = rb.schema.names
        if fields["class"].component not in names:
            continue

        def last(desc):
            v = rb.column(desc.component).to_pylist()[-1] if desc.component in names else None
            return v[0] if isinstance(v, list) and v else v

        views.append({key: last(desc) for key, desc in fields.items()})
    return views
