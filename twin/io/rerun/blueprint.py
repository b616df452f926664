"""The default Rerun viewer layout (blueprint) of a recording, built from what it holds.

:func:`default_blueprint` takes the logged entity paths and their kinds (as the recorder
collects them) and lays out views only for what is present: time series on the left
(reference vs sensor per axis, tracking error, deflection, z, drive voltage), the trajectory,
the images, the Bode plots and the run configuration on the right. Several runs in one
recording under prefixes (``cav/scanner/...``, ``clv/scanner/...``) get one tab each, and paths
outside :data:`twin.io.rerun.catalog.ENTITY_PATHS` a generic view per top-level group.
"""

from __future__ import annotations

from typing import Iterable, Mapping

from twin.io.rerun.catalog import FREQUENCY, SIM_TIME

# Time-series panels of the default blueprint: (title, entity paths or '<prefix>/**').
_TIME_SERIES_PANELS: list[tuple[str, list[str]]] = [
    ("x: reference vs sensor (µm)", ["scanner/reference/x", "scanner/sensor/x", "scanner/true/x"]),
    ("y: reference vs sensor (µm)", ["scanner/reference/y", "scanner/sensor/y", "scanner/true/y"]),
    ("tracking error (µm)", ["scanner/error/**"]),
    ("probe deflection (nm)", ["probe/**"]),
    ("z extension (nm)", ["scanner/true/z"]),
    ("drive voltage (V)", ["scanner/voltage/**"]),
]

# the top-level groups of one run's entities (a run's prefix is what comes before them)
_RUN_GROUPS = ("scanner", "probe", "trajectory", "image")

# the order of an FRF's numeric series in the blueprint
_FRF_ORDER = {"magnitude_db": 0, "phase_deg": 1, "coherence": 2}


def _matches(path: str, pattern: str) -> bool:
    if pattern.endswith("/**"):
        prefix = pattern[:-3]
        return path == prefix or path.startswith(prefix + "/")
    return path == pattern


def _run_prefix(path: str) -> str | None:
    """``"cav/"`` for ``cav/scanner/sensor/x``, ``""`` for ``scanner/sensor/x``, None otherwise."""
    parts = path.split("/")
    for i, part in enumerate(parts[:-1]):
        if part in _RUN_GROUPS:
            return "/".join(parts[:i]) + "/" if i else ""
    return None


def _image_view(kinds: Mapping[str, str], name: str, path: str):
    """A height image as a tensor with a colour map (or a plain 2-D view of another kind)."""
    import rerun.blueprint as rrb

    if kinds[path] == "tensor":
        return rrb.TensorView(
            name=name,
            origin=path,
            scalar_mapping=rrb.TensorScalarMapping(colormap="viridis"),
            visual_bounds=rrb.VisualBounds2D(fit="letterbox"),
        )
    return rrb.Spatial2DView(name=name, origin=path)


def _run_views(kinds: Mapping[str, str], prefix: str, covered: set[str]):
    """Time-series and spatial views of one run (entities under ``prefix``)."""
    import rerun.blueprint as rrb

    paths = [p for p in kinds if _run_prefix(p) == prefix]

    def present(patterns: Iterable[str]) -> list[str]:
        hits = [p for p in paths if any(_matches(p, prefix + pat) for pat in patterns)]
        covered.update(hits)
        return hits

    series = []
    for title, patterns in _TIME_SERIES_PANELS:
        hits = [p for p in present(patterns) if kinds[p] == "scalar"]
        if hits:
            series.append(rrb.TimeSeriesView(name=title, origin="/", contents=sorted(hits)))
    spatial = []
    hist = [
        rrb.VisibleTimeRange(
            SIM_TIME, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative()
        )
    ]
    if present(["trajectory/**"]):
        spatial.append(
            rrb.Spatial2DView(name="trajectory x-y (µm, y down)", origin=prefix + "trajectory", time_ranges=hist)
        )
    images = []
    if present(["image/reconstructed"]):
        images.append(_image_view(kinds, "reconstructed image (nm)", prefix + "image/reconstructed"))
    if present(["image/truth"]):
        images.append(_image_view(kinds, "true topography (nm)", prefix + "image/truth"))
    for p in sorted(set(present(["image/**"])) - {prefix + "image/reconstructed", prefix + "image/truth"}):
        images.append(_image_view(kinds, p, p))
    if images:
        spatial.append(rrb.Horizontal(*images) if len(images) > 1 else images[0])
    # other scalars of this run (e.g. scanner/cmd/x) in one more plot
    rest = sorted(p for p in paths if p not in covered and kinds[p] == "scalar")
    if rest:
        covered.update(rest)
        series.append(rrb.TimeSeriesView(name=f"{prefix}other signals", origin="/", contents=rest))
    return series, spatial


def _frf_views(kinds: Mapping[str, str], frf: list[str]) -> list:
    """Per FRF (``frf/<name>/...``): its rendered plots, then one plot per numeric quantity."""
    import rerun.blueprint as rrb

    views = []
    whole = rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())
    for name in sorted({p.split("/")[1] for p in frf}):
        sub = [p for p in frf if p.split("/")[1] == name]
        for p in sorted(p for p in sub if kinds[p] in ("image", "tensor", "strips2d")):
            views.append(rrb.Spatial2DView(name=p, origin=p))
        for p in sorted(
            (p for p in sub if kinds[p] in ("frequency", "scalar")),
            key=lambda p: (_FRF_ORDER.get(p.rsplit("/", 1)[-1], 9), p),
        ):
            # one plot per quantity: dB and degrees do not share an axis
            views.append(
                rrb.TimeSeriesView(
                    name=f"{p} vs frequency (mHz)", origin="/", contents=[p], axis_x=rrb.TimeAxis(view_range=whole)
                )
            )
    return views


def _group_views(kinds: Mapping[str, str], paths: list[str]) -> tuple[list, list]:
    """Generic views of ``paths`` (text left out): one per top-level group and kind (series, spatial)."""
    import rerun.blueprint as rrb

    groups: dict[tuple[str, str], list[str]] = {}
    for p in paths:
        if kinds[p] == "text":
            continue
        kind = "scalar" if kinds[p] in ("scalar", "frequency") else "spatial"
        groups.setdefault((p.split("/")[0], kind), []).append(p)
    series, spatial = [], []
    for (group, kind), ps in sorted(groups.items()):
        if kind == "scalar":
            series.append(rrb.TimeSeriesView(name=group, origin="/", contents=ps))
        else:
            spatial.append(rrb.Spatial2DView(name=group, origin="/", contents=ps))
    return series, spatial


def _columns(series: list, spatial: list, extra: list):
    import rerun.blueprint as rrb

    right = spatial + ([rrb.Tabs(*extra)] if len(extra) > 1 else extra)
    columns = []
    if series:
        columns.append(rrb.Vertical(*series))
    if right:
        columns.append(
            rrb.Vertical(*right, row_shares=[2] * len(spatial) + [1] * min(len(extra), 1))
            if len(right) > 1
            else right[0]
        )
    return columns[0] if len(columns) == 1 else rrb.Horizontal(*columns, column_shares=[3, 2])


def _root(runs: list, generic_series: list, extra: list):
    """The root container: a tab per run when there are several, else two columns."""
    import rerun.blueprint as rrb

    if len(runs) > 1:
        tabs = [_named(_columns(series, spatial, []), prefix.rstrip("/") or "run") for prefix, series, spatial in runs]
        if generic_series:
            tabs.append(rrb.Vertical(*generic_series, name="other signals"))
        return rrb.Tabs(*tabs, *extra)
    if runs:
        _, series, spatial = runs[0]
        return _columns(series + generic_series, spatial, extra)
    if generic_series:
        return _columns(generic_series, [], extra)
    # e.g. an FRF-only recording: show every view at once
    return rrb.Grid(*extra) if len(extra) > 1 else (extra[0] if extra else rrb.Vertical())


def default_blueprint(kinds: Mapping[str, str]):
    """The default viewer layout for a recording whose logged entities are ``kinds``.

    Parameters
    ----------
    kinds : mapping of str to str
        Entity path -> kind ("scalar", "strips2d", "tensor", "image", "text", or
        "frequency" for scalars on the ``frequency_mhz`` timeline), as collected by
        :class:`twin.io.rerun.recorder.Recorder`.

    Returns
    -------
    rerun.blueprint.Blueprint
        Left column: time series (reference vs sensor per axis, error, deflection, voltage);
        right column: trajectory, reconstructed and true image, Bode plots and the
        configuration. Views only for what is present. Several runs in one recording under
        prefixes (``cav/scanner/...``, ``clv/scanner/...``) get one tab each.
    """
    import rerun.blueprint as rrb

    paths = set(kinds)
    covered: set[str] = set()
    runs = []
    for prefix in sorted({q for q in (_run_prefix(p) for p in paths) if q is not None}):
        series, spatial = _run_views(kinds, prefix, covered)
        if series or spatial:
            runs.append((prefix, series, spatial))
    frf = [p for p in paths if _matches(p, "frf/**") and len(p.split("/")) >= 3]
    covered.update(frf)
    # anything else: a generic view per top-level group and kind
    generic_series, generic_spatial = _group_views(kinds, sorted(paths - covered))
    texts = [rrb.TextDocumentView(name=p, origin=p) for p in sorted(p for p in paths if kinds[p] == "text")]
    extra = _frf_views(kinds, frf) + generic_spatial + texts
    only_frf = not runs and not generic_series and bool(frf)
    timeline = FREQUENCY if only_frf and any(kinds[p] == "frequency" for p in paths) else SIM_TIME
    return rrb.Blueprint(
        _root(runs, generic_series, extra),
        _time_panel(timeline),
        rrb.SelectionPanel(state="collapsed"),
        auto_views=False,
        auto_layout=False,
        collapse_panels=False,
    )


def _time_panel(timeline: str):
    """The time panel on ``timeline``, collapsed (the viewer follows live data by default)."""
    import rerun.blueprint as rrb

    return rrb.TimePanel(timeline=timeline, state="collapsed")


def _named(container, name: str):
    """``container`` (a view or container) with a display name (shown as the tab title)."""
    container.name = name
    return container
