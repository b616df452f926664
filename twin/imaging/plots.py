"""Figures of AFM images and deflection traces (matplotlib, Agg)."""

from __future__ import annotations

import numpy as np


def scale_bar(ax, extent, length_um: float | None = None):
    """A scale bar that shows on any background: white with a black outline, centred near the
    bottom of the image, where a spiral's disc and a raster's square both hold data (a disc's
    chord at 12 % of its height is 1.3 radii wide; the bar is at most half a radius).

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The image's axes.
    extent : (float, float, float, float)
        (left, right, bottom, top) of the image (µm).
    length_um : float, optional
        The bar's length (µm); default a 1-2-5 length of at most a quarter of the width.
    """
    from matplotlib import patheffects

    x0, x1, y0, y1 = extent
    w = x1 - x0
    if length_um is None:
        length_um = float(10 ** np.floor(np.log10(w / 4)))
        for m in (5, 2):
            if m * length_um <= w / 4:
                length_um *= m
                break
    xc = 0.5 * (x0 + x1)
    ya = y0 + 0.12 * (y1 - y0)
    outline = [patheffects.withStroke(linewidth=5, foreground="black")]
    ax.plot(
        [xc - length_um / 2, xc + length_um / 2],
        [ya, ya],
        color="white",
        lw=3,
        solid_capstyle="butt",
        path_effects=outline,
    )
    ax.text(
        xc,
        ya + 0.03 * (y1 - y0),
        f"{length_um:g} µm",
        color="white",
        ha="center",
        va="bottom",
        fontsize=8,
        path_effects=[patheffects.withStroke(linewidth=2.5, foreground="black")],
    )


def fixed_layout(fig, rows: int, columns: int) -> None:
    """Place a grid of image panels (each with its colour bar) at fixed margins, instead of
    ``tight_layout``: measuring every tick label twice (the layout, then the tight bounding box at
    save) took about half of a figure's time.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure (``rows`` x ``columns`` panels from :func:`matplotlib.pyplot.subplots`).
    rows, columns : int
        The grid.
    """
    w, h = fig.get_size_inches()
    fig.subplots_adjust(
        left=0.55 / w,
        right=1 - 1.0 / w,
        bottom=0.5 / h,
        top=1 - (0.75 if rows > 1 else 0.45) / h,
        wspace=1.6 * columns / w,
        hspace=0.85 * rows / h,
    )


#: colours of values above / below a shared colour scale (clipped overshoots are marked, not hidden)
OVER_COLOR, UNDER_COLOR = "cyan", "royalblue"


def truth_range_nm(truth_nm, offset_nm: float, margin: float = 0.1) -> tuple[float, float]:
    """A colour range for images compared with a truth: the truth's range shifted by
    ``offset_nm`` (the lever's rest deflection on the floor), widened by ``margin`` of it on
    both sides. Shared by every panel that compares images, so the same height has the same
    colour in each.

    Parameters
    ----------
    truth_nm : array_like
        The truth image (nm); NaN pixels are ignored.
    offset_nm : float
        Shift of the range (nm).
    margin : float
        Widening on each side, as a fraction of the truth's range (of 1 nm for a flat truth).
    """
    lo, hi = float(np.nanmin(truth_nm)), float(np.nanmax(truth_nm))
    pad = margin * (hi - lo if hi > lo else 1.0)
    return offset_nm + lo - pad, offset_nm + hi + pad


def image_axes(
    ax,
    img_nm,
    extent,
    title: str,
    cmap: str = "afmhot",
    vmin=None,
    vmax=None,
    label: str = "deflection (nm)",
    mark_clipped: bool = False,
):
    """Draw one image (nm) with µm axes, a colour bar and a scale bar.

    With ``mark_clipped`` (and ``vmin``/``vmax``), values outside the range are drawn in
    :data:`OVER_COLOR` / :data:`UNDER_COLOR` and the colour bar shows both ends as arrows.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes to draw in.
    img_nm : array (ny, nx)
        The image (nm), ``img_nm[i, j]`` at x column j, y row i (y ascending).
    extent : (float, float, float, float)
        (left, right, bottom, top) pixel edges (µm), e.g. :attr:`RasterMap.extent_um`.
    title : str
        Axes title.
    cmap : str
        Matplotlib colour map name.
    vmin, vmax : float, optional
        Colour range (nm); default the image's range.
    label : str
        Colour bar label.
    mark_clipped : bool
        Mark values outside ``vmin``/``vmax`` (see above).
    """
    import matplotlib.pyplot as plt

    cm = plt.get_cmap(cmap)
    if mark_clipped:
        cm = cm.with_extremes(over=OVER_COLOR, under=UNDER_COLOR)
    im = ax.imshow(img_nm, origin="lower", extent=extent, cmap=cm, vmin=vmin, vmax=vmax, interpolation="nearest")
    # at the axes' top, as matplotlib would place it (no tick labels above): placed, not measured
    # against the tick labels at every draw (the same pixels, drawn sooner)
    ax.set_title(title, fontsize=9, y=1.0)
    ax.set_xlabel("x (µm)")
    ax.set_ylabel("y (µm)")
    cb = plt.colorbar(im, ax=ax, fraction=0.046, pad=0.04, extend="both" if mark_clipped else "neither")
    cb.set_label(label)
    scale_bar(ax, extent)
    return im


def _text(q: dict, key: str, spec: str) -> str:
    """A metric from a quality summary formatted with ``spec``; "n/a" when missing, not measurable
    or not what the sample has (None)."""
    v = q.get(key)
    return "n/a" if v is None else format(float(v), spec)


def _as_height(images: dict, truth_nm, quality: dict, signal: str):
    """A deflection image drawn as height above the floor (imaging_figure's Notes): the images less the
    floor offset, the truth's remaining offset (nm), the colour bar label and what the panels show."""
    offset = quality.get("planned", {}).get("height_offset_nm")
    if offset is None:
        offset = float(np.nanmedian(images["planned"] - truth_nm))
    shift = offset if signal == "deflection" else 0.0  # deflection -> height above the floor
    images = {k: v - shift for k, v in images.items()}
    offset -= shift
    label = f"height (nm; deflection - {shift:.2f} nm)" if shift else f"{signal} (nm)"
    shown = "height" if shift else signal
    return images, offset, label, shown


def _error_image_panel(axes, error_nm, extent) -> None:
    """Constant-force mode's error image (deflection - set-point, nm) in the third column."""
    e_rms = float(np.sqrt(np.nanmean(np.asarray(error_nm) ** 2)))
    ee = np.nanpercentile(np.abs(error_nm), 99.5) or 1.0
    image_axes(
        axes[0, 2],
        error_nm,
        extent,
        f"error image (deflection - set-point): rms {e_rms:.2f} nm",
        cmap="coolwarm",
        vmin=-ee,
        vmax=ee,
        label="error (nm)",
    )
    axes[1, 2].axis("off")


def _position_panels(axes, images: dict, extent, quality: dict, shown: str, label: str, lo, hi) -> None:
    """The images from the planned and from the measured (sensor) positions, on one colour range."""
    q = quality.get("planned", {})
    image_axes(
        axes[0, 0],
        images["planned"],
        extent,
        f"{shown} from planned positions: step {_text(q, 'step_height_nm', '.2f')} nm, "
        f"period {_text(q, 'period_um', '.3f')} µm",
        vmin=lo,
        vmax=hi,
        label=label,
    )
    qm = quality.get("measured", {})
    image_axes(
        axes[0, 1],
        images["measured"],
        extent,
        f"{shown} from measured (sensor) positions: rms err {_text(qm, 'height_rms_error_nm', '.2f')} nm",
        vmin=lo,
        vmax=hi,
        label=label,
    )


def _truth_panels(axes, planned, truth_nm, offset, extent, quality: dict, label: str, lo, hi, truth_label) -> None:
    """The truth (plus the image's offset) and the error map planned - truth (nm)."""
    image_axes(
        axes[1, 0],
        truth_nm + offset,
        extent,
        f"truth ({truth_label}" + (" + offset)" if offset else ")"),
        vmin=lo,
        vmax=hi,
        label=label,
    )
    err = planned - truth_nm - offset
    e = np.nanpercentile(np.abs(err), 99) or 1.0
    image_axes(
        axes[1, 1],
        err,
        extent,
        f"error (planned - truth): rms {_text(quality.get('planned', {}), 'height_rms_error_nm', '.2f')} nm",
        cmap="coolwarm",
        vmin=-e,
        vmax=e,
        label="error (nm)",
    )


def imaging_figure(
    images: dict,
    truth_nm,
    extent,
    title: str,
    quality: dict,
    signal: str = "deflection",
    error_nm=None,
    truth_label: str = "the tip-convolved sample",
):
    """Planned-position image, measured-position image, truth and error map (and, in
    constant-force mode, the error image: deflection - set-point).

    Parameters
    ----------
    images : dict
        Images (nm) with the keys ``planned`` and ``measured``
        (:func:`twin.imaging.pipeline.form_images`).
    truth_nm : array (ny, nx)
        The tip-convolved truth (nm) on the same pixels.
    extent : (float, float, float, float)
        (left, right, bottom, top) pixel edges (µm).
    title : str
        Figure title.
    quality : dict
        Quality summaries per image name (:func:`twin.imaging.pipeline.image_quality_summary`),
        shown in the panel titles; the ``planned`` image's ``height_offset_nm`` shifts the truth
        (default: the median image - truth difference).
    signal : str
        What the images show (``deflection`` or ``height``), named in the panel titles.
    error_nm : array (ny, nx), optional
        Constant-force mode: the error image (nm), in a panel of its own.
    truth_label : str
        What the truth is, for its panel's title (e.g. ``"tip-convolved TGQ1"``).

    Notes
    -----
    A deflection image is drawn as height above the floor: less its offset against the truth
    (the preload the lever carries on the floor), so its colour bar reads the sample's heights;
    the exported images keep the deflection as measured.
    """
    import matplotlib.pyplot as plt

    images, offset, label, shown = _as_height(images, truth_nm, quality, signal)
    planned = images["planned"]
    lo, hi = np.nanpercentile(planned, [0.5, 99.5])
    fig, axes = plt.subplots(2, 3 if error_nm is not None else 2, figsize=(16 if error_nm is not None else 11, 9.5))
    if error_nm is not None:
        _error_image_panel(axes, error_nm, extent)
    _position_panels(axes, images, extent, quality, shown, label, lo, hi)
    _truth_panels(axes, planned, truth_nm, offset, extent, quality, label, lo, hi, truth_label)
    fig.suptitle(title)
    fixed_layout(fig, 2, axes.shape[1])
    return fig


def single_image_figure(img_nm, extent, title: str, floor_offset_nm: float | None = None):
    """One image (nm) in a figure of its own, coloured over its 0.5-99.5 percentile range.

    Parameters
    ----------
    img_nm : array (ny, nx)
        The image (nm).
    extent : (float, float, float, float)
        (left, right, bottom, top) pixel edges (µm).
    title : str
        Axes title.
    floor_offset_nm : float, optional
        A deflection image's offset against the truth (the preload on the floor): given, the
        image is drawn as height above the floor, as in :func:`imaging_figure`.
    """
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.2, 5.4))
    label = "deflection (nm)"
    if floor_offset_nm is not None:
        img_nm = np.asarray(img_nm) - floor_offset_nm
        label = f"height (nm; deflection - {floor_offset_nm:.2f} nm)"
    lo, hi = np.nanpercentile(img_nm, [0.5, 99.5])
    image_axes(ax, img_nm, extent, title, vmin=lo, vmax=hi, label=label)
    fixed_layout(fig, 1, 1)
    return fig
