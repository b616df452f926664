"""Figures that compare images share one colour scale, and mark what it clips."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402

from twin.imaging.plots import OVER_COLOR, UNDER_COLOR, image_axes, truth_range_nm  # noqa: E402


def test_truth_range_is_the_truth_shifted_by_the_rest_deflection():
    truth = np.array([[0.0, 20.0], [np.nan, 10.0]])
    lo, hi = truth_range_nm(truth, 19.94)
    assert (lo, hi) == (19.94 - 2.0, 19.94 + 22.0)


def test_clipped_overshoots_are_marked_not_rescaled():
    fig, axes = plt.subplots(1, 2)
    a = np.full((4, 4), 30.0)
    b = a.copy()
    b[0, 0] = 110.0  # an overshoot (a landing after an up-step)
    ims = [
        image_axes(ax, img, (0, 1, 0, 1), "x", vmin=18.0, vmax=42.0, mark_clipped=True) for ax, img in zip(axes, (a, b))
    ]
    assert all(im.get_clim() == (18.0, 42.0) for im in ims)  # the same scale in both panels
    cm = ims[1].get_cmap()
    assert tuple(cm.get_over()) == to_rgba(OVER_COLOR) and tuple(cm.get_under()) == to_rgba(UNDER_COLOR)
    assert tuple(ims[1].to_rgba(np.array([110.0]))[0]) == to_rgba(OVER_COLOR)
    plt.close(fig)
