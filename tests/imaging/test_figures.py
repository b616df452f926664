"""The imaging figure: a scale bar that shows on a spiral's white surround (outlined, inside the
disc), constant-height images as height above the floor, and titles from the sample."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import numpy as np

from twin.imaging.plots import imaging_figure


def _disc_pair(n=128, radius_um=6.0, preload_nm=19.6):
    px = 2 * radius_um / n
    c = -radius_um + (np.arange(n) + 0.5) * px
    X, Y = np.meshgrid(c, c)
    truth = 20.0 * ((np.mod(X, 3) < 1.5) & (np.mod(Y, 3) < 1.5))
    out = np.hypot(X, Y) > radius_um
    truth[out] = np.nan
    img = truth + preload_nm + np.random.default_rng(0).normal(0, 0.3, truth.shape)
    return img, truth, (-radius_um, radius_um, -radius_um, radius_um)


def test_the_scale_bar_is_outlined_and_inside_the_disc():
    img, truth, extent = _disc_pair()
    q = {"planned": {"height_offset_nm": 19.6}, "measured": {}}
    fig = imaging_figure({"planned": img, "measured": img}, truth, extent, "t", q, truth_label="tip-convolved TGQ1")
    for ax in fig.axes:
        bars = [ln for ln in ax.get_lines() if ln.get_linewidth() == 3]
        if not bars:
            continue  # a colour bar
        (x0, x1), (y0, _) = bars[0].get_xdata(), bars[0].get_ydata()
        assert np.hypot(x0, y0) < 6.0 and np.hypot(x1, y0) < 6.0  # both ends inside the disc
        assert bars[0].get_path_effects(), "no outline: a white bar vanishes on a white surround"
    titles = [ax.get_title() for ax in fig.axes]
    assert "truth (tip-convolved TGQ1)" in titles
    assert any(t.startswith("height from planned positions") for t in titles)


def test_constant_height_images_read_as_height_above_the_floor():
    img, truth, extent = _disc_pair()
    q = {"planned": {"height_offset_nm": 19.6}, "measured": {}}
    fig = imaging_figure({"planned": img, "measured": img}, truth, extent, "t", q)
    planned_ax = next(ax for ax in fig.axes if ax.get_title().startswith("height from planned"))
    lo, hi = planned_ax.get_images()[0].get_clim()
    assert -2.0 < lo < 1.0 and 19.0 < hi < 22.0, (lo, hi)  # 0-20 nm, not the 20-40 nm of the deflection
    force = imaging_figure(
        {"planned": truth + 5.0, "measured": truth + 5.0},
        truth,
        extent,
        "t",
        {"planned": {"height_offset_nm": 5.0}},
        signal="height",
    )
    ax = next(ax for ax in force.axes if ax.get_title().startswith("height from planned"))
    assert ax.get_images()[0].get_clim()[0] > 4.0  # a height image is shown as it is
