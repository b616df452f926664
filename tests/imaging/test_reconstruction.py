"""Reconstruction for any pattern: image regions, Delaunay-linear images, coverage, lead-ins."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.core.errors import ConfigError
from twin.imaging.mapping import linear_image, raster_map, trajectory_map
from twin.imaging.pipeline import frame_samples
from twin.imaging.stages import Acquisition
from twin.scan import registry
from twin.scan.patterns import cav_spiral

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)


def test_square_region_maps_every_pixel_and_the_disc_only_its_inside():
    x, y = np.meshgrid(np.linspace(-1, 1, 41), np.linspace(-1, 1, 41))
    sq = raster_map(x.ravel(), y.ravel(), 1.0, 0.1, region="square")
    disc = raster_map(x.ravel(), y.ravel(), 1.0, 0.1)
    assert sq.n_pixels_inside == 21 * 21 and sq.region == "square"
    assert disc.n_pixels_inside < sq.n_pixels_inside and disc.region == "disc"
    assert sq.coverage == 1.0  # samples every 0.05 µm: every pixel has one within 0.05
    with pytest.raises(ConfigError, match="region must be one of disc, square"):
        raster_map([0.0], [0.0], 1.0, 0.1, region="hexagon")


def test_coverage_counts_pixels_with_a_sample_within_half_a_pitch():
    # samples on every second grid column only: half the pixels are 1 pitch from a sample
    g = np.linspace(-1, 1, 21)
    X, Y = np.meshgrid(g[::2], g)
    m = raster_map(X.ravel(), Y.ravel(), 1.0, 0.1, region="square")
    assert m.coverage == pytest.approx(11 / 21)


def test_linear_image_is_exact_for_a_plane_on_any_pattern():
    tr = registry.make_pattern("lissajous", radius_um=1.0, curves=21, fs_hz=20_000.0, frame_time_s=0.05)
    plane = 3.0 * tr.x_um - 2.0 * tr.y_um + 5.0
    m = trajectory_map(tr)
    img = linear_image(tr.x_um, tr.y_um, plane, m)
    X, Y = np.meshgrid(m.x_um, m.y_um)
    from scipy.spatial import Delaunay

    hull = Delaunay(np.column_stack([tr.x_um, tr.y_um])).find_simplex(np.column_stack([X.ravel(), Y.ravel()])) >= 0
    hull = hull.reshape(X.shape)
    assert 0.75 < hull.mean() < 1  # a Lissajous figure does not reach the square's corners
    np.testing.assert_allclose(img[hull], (3.0 * X - 2.0 * Y + 5.0)[hull], atol=1e-9)
    near = m.apply(plane)  # the nearest sample is off by up to the gradient x the mapping error
    assert np.nanmax(np.abs(near - (3.0 * X - 2.0 * Y + 5.0))) > 1e-3
    np.testing.assert_array_equal(img[~hull], near[~hull])  # outside the hull: the nearest sample
    with pytest.raises(ConfigError, match="equal length >= 3"):
        linear_image([0.0, 1.0], [0.0, 1.0], [1.0, 2.0], m)


def test_the_image_grid_of_each_pattern():
    cav = cav_spiral(1.0, 11, 2 * math.pi * 50, 20_000.0)
    assert cav.region == "disc" and cav.pixel_pitch_um == cav.pitch_um
    ras = registry.make_pattern("raster", radius_um=1.0, curves=11, fs_hz=20_000.0, freq_hz=50.0)
    assert ras.region == "square" and trajectory_map(ras).n_pixels_inside == 121
    ros = registry.make_pattern("rosette", radius_um=1.0, curves=11, fs_hz=20_000.0, frame_time_s=0.5)
    assert ros.region == "disc" and ros.pixel_pitch_um == pytest.approx(0.2) and ros.pitch_um != ros.pixel_pitch_um


def test_frame_samples_drop_the_lead_in():
    t = np.arange(10) / 100.0
    acq = Acquisition(t, np.arange(10.0), np.zeros((10, 2)), np.zeros((10, 2)), np.zeros((10, 2)), 100.0)
    assert frame_samples(acq, 0.0) is acq
    f = frame_samples(acq, 0.03)
    np.testing.assert_array_equal(f.t_s, t[3:])
    np.testing.assert_array_equal(f.deflection_nm, np.arange(3.0, 10.0))
