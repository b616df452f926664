"""Spiral -> raster mapping (Sec. II-F, Table II): nearest-sample index, mapping error, streaming."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.core.errors import ConfigError
from twin.imaging.mapping import pixel_grid, raster_map, trajectory_map
from twin.scan.patterns import cav_spiral, clv_spiral

P_PAPER = 12.0 / 511  # r_end = 6 µm, 512 curves


def _brute(x, y, gx, gy):
    d = np.hypot(gx[:, None] - x[None, :], gy[:, None] - y[None, :])
    return d.min(axis=1)


def test_fig5_geometry():
    """r = 0.5 µm, 8 curves: an 8 x 8 grid of pitch 1/7 µm over 1 x 1 µm, outer centres at +-r."""
    tr = cav_spiral(0.5, 8, 2 * math.pi * 250, 20_000.0)
    m = trajectory_map(tr)
    assert m.shape == (8, 8) and m.lines == 8
    np.testing.assert_allclose(m.x_um, (np.arange(8) - 3.5) / 7)
    assert m.x_um[0] == pytest.approx(-0.5) and m.x_um[-1] == pytest.approx(0.5)
    assert m.extent_um == pytest.approx((-0.5 - 1 / 14, 0.5 + 1 / 14, -0.5 - 1 / 14, 0.5 + 1 / 14))
    gx, gy = np.meshgrid(m.x_um, m.y_um)
    inside = np.hypot(gx, gy) <= 0.5 + 1e-12
    np.testing.assert_array_equal(m.inside, inside)
    assert m.n_pixels_inside == 32  # counted by hand, see test_fig5_inside_count_by_rows
    # the nearest sample, by brute force
    d = _brute(tr.x_um, tr.y_um, gx[inside], gy[inside])
    np.testing.assert_allclose(m.error_nm[inside], d * 1e3, rtol=1e-12)
    assert np.all(np.isnan(m.error_nm[~inside])) and np.all(m.index[~inside] == -1)
    assert m.error_rms_nm < tr.pitch_um * 1e3


def test_fig5_inside_count_by_rows():
    """By hand: centres at +-0.5, +-0.357, +-0.214, +-0.071 µm; the rows at y = +-0.5 have no centre
    inside r = 0.5 (there is no x = 0 column), |y| = 0.357 allows |x| <= 0.35, 0.214 allows 0.45, 0.071 allows 0.495."""
    m = trajectory_map(cav_spiral(0.5, 8, 1000.0, 20_000.0))
    assert m.inside.sum(axis=1).tolist() == [0, 4, 6, 6, 6, 6, 4, 0]


@pytest.mark.parametrize("v_um_s, fs_hz", [(188.4, 20_000.0), (565.2, 20_000.0), (1131.0, 50_000.0)])
def test_clv_mapping_error_matches_lattice_estimate(v_um_s, fs_hz):
    """Uniform CLV samples form a near-rectangular lattice P x s (s = v / fs): E_maprms = sqrt((P^2 + s^2) / 12)."""
    tr = clv_spiral(6.0, 512, v_um_s, fs_hz)
    m = trajectory_map(tr)
    s = v_um_s / fs_hz
    assert m.error_rms_nm == pytest.approx(math.sqrt((P_PAPER**2 + s**2) / 12) * 1e3, rel=0.03)
    assert m.error_rms_nm < P_PAPER * 1e3  # Table II: below the pitch
    assert m.error_max_nm < math.hypot(P_PAPER, s) * 1e3


def test_cav_mapping_error_below_pitch_and_slower_scans_map_better():
    e = [trajectory_map(cav_spiral(6.0, 512, w, 20_000.0)).error_rms_nm for w in (31.4, 188.5, 565.5)]
    assert e[0] < e[1] < e[2]
    assert e[0] < P_PAPER * 1e3 and e[1] < P_PAPER * 1e3
    # the densest case is the P x P/sqrt(12) limit: nearest curve uniformly within +-P/2
    assert e[0] == pytest.approx(math.sqrt((P_PAPER**2 + (31.4 * 3.0 / 20_000.0) ** 2) / 12) * 1e3, rel=0.05)


def test_full_size_mapping_maps_every_pixel_inside_the_disc():
    """512 curves at 50 kHz (2.56 M samples): every pixel inside the scan disc gets a sample
    within the Table II bound. Its speed is measured in benchmarks/bench_mapping.py (speed is
    never asserted here: these machines drift ~2x within an hour)."""
    tr = cav_spiral(6.0, 512, 31.4, 50_000.0)
    assert len(tr) > 2_500_000
    m = trajectory_map(tr)
    assert m.shape == (512, 512)
    assert np.all(m.index[m.inside] >= 0)
    assert m.error_max_nm < math.hypot(P_PAPER, 31.4 * 6.0 / 50_000.0) * 1e3


def test_apply_growing_prefix():
    tr = cav_spiral(1.0, 32, 2 * math.pi * 50, 10_000.0)
    m = trajectory_map(tr)
    values = np.sin(tr.x_um * 3) + tr.y_um
    full = m.apply(values)
    np.testing.assert_array_equal(np.isnan(full), ~m.inside)
    np.testing.assert_allclose(full[m.inside], values[m.index[m.inside]])
    filled = []
    for n in (0, 1, len(tr) // 4, len(tr) // 2, m.complete_after - 1, m.complete_after, len(tr)):
        img = m.apply(values[:n])
        ok = m.available(n)
        np.testing.assert_array_equal(~np.isnan(img), ok)
        np.testing.assert_array_equal(img[ok], full[ok])
        filled.append(int(ok.sum()))
    assert filled == sorted(filled) and filled[0] == 0
    assert filled[-3] < m.n_pixels_inside == filled[-2] == filled[-1]
    # a CAV scan runs outwards: half of the samples fill less than half of the disc (pixels are area)
    assert filled[3] < 0.55 * m.n_pixels_inside
    # several channels at once
    two = m.apply(np.column_stack([values, 2 * values]))
    assert two.shape == (32, 32, 2)
    np.testing.assert_allclose(two[..., 1][m.inside], 2 * full[m.inside])


def test_measured_positions():
    """The map accepts measured positions: here the planned spiral lagging by 0.05 rad and 2 % small."""
    tr = cav_spiral(1.0, 32, 2 * math.pi * 50, 10_000.0)
    meas = 0.98 * tr.r_um * np.exp(1j * (tr.theta_rad - 0.05))
    m = trajectory_map(tr, np.column_stack([meas.real, meas.imag]))
    planned = trajectory_map(tr)
    assert not np.array_equal(m.index, planned.index)
    gx, gy = np.meshgrid(m.x_um, m.y_um)
    d = _brute(meas.real, meas.imag, gx[m.inside], gy[m.inside])
    np.testing.assert_allclose(m.error_nm[m.inside], d * 1e3, rtol=1e-12)
    # the outer ring of pixels is now 20 nm beyond the measured disc
    assert m.error_max_nm > 0.02 * 1e3 * 0.9


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(x_um=[0.0, np.nan]), "finite"),
        (dict(x_um=[0.0]), "equal length"),
        (dict(x_um=[]), "non-empty"),
        (dict(radius_um=0.0), "radius_um"),
        (dict(radius_um=float("nan")), "radius_um"),
        (dict(pitch_um=-0.1), "pitch_um"),
        (dict(pitch_um=1e-5), "at most"),
    ],
)
def test_bad_input(kwargs, match):
    base = dict(x_um=[0.0, 0.1], y_um=[0.0, 0.1], radius_um=1.0, pitch_um=0.1)
    base.update(kwargs)
    if len(base["x_um"]) == 0:
        base["y_um"] = []
    with pytest.raises(ConfigError, match=match):
        raster_map(**base)


def test_stream_image_equals_apply_in_order_and_out_of_order():
    tr = cav_spiral(1.0, 32, 2 * math.pi * 50, 10_000.0)
    m = trajectory_map(tr)
    values = np.cos(tr.x_um * 5) - tr.y_um
    n = len(tr)
    # in stream order, uneven blocks: after each block the same image as apply on the prefix
    st = m.stream()
    edges = [0, 1, 7, n // 5, n // 2, n // 2, m.complete_after, n]
    for lo, hi in zip(edges[:-1], edges[1:]):
        img = st.extend(values[lo:hi])
        np.testing.assert_array_equal(np.nan_to_num(img, nan=-9.0), np.nan_to_num(m.apply(values[:hi]), nan=-9.0))
    assert st.n == n
    # any order (event windows first, quiet stretches later), with repeats: the same final image
    rng = np.random.default_rng(3)
    perm = rng.permutation(n)
    su = m.stream()
    for part in np.array_split(perm, 9):
        su.update(part, values[part])
    su.update(perm[:50], values[perm[:50]])
    np.testing.assert_array_equal(np.nan_to_num(su.image, nan=-9.0), np.nan_to_num(m.apply(values), nan=-9.0))
    # a sample nearest to several pixels writes all of them (sparse spiral, dense grid)
    sparse = raster_map(tr.x_um[::40], tr.y_um[::40], 1.0, 1.0 / 31)
    assert np.bincount(sparse.index[sparse.inside]).max() > 1
    ss = sparse.stream(fill=0.0)
    k = np.arange(sparse.n_samples)
    ss.update(k[::-1], 1.0 + k[::-1])
    np.testing.assert_array_equal(ss.image[sparse.inside], 1.0 + sparse.index[sparse.inside])
    assert np.all(ss.image[~sparse.inside] == 0.0)


def test_stream_image_bad_input():
    m = raster_map([0.0, 0.1], [0.0, 0.1], 1.0, 0.5)
    st = m.stream()
    with pytest.raises(ConfigError, match="built from 2"):
        st.extend(np.zeros(3))
    with pytest.raises(ConfigError, match="1-D"):
        st.extend(np.zeros((1, 2)))
    with pytest.raises(ConfigError, match=r"in \[0, 2\)"):
        st.update([2], [1.0])
    with pytest.raises(ConfigError, match="same length"):
        st.update([0, 1], [1.0])


def test_apply_bad_input():
    m = raster_map([0.0, 0.1], [0.0, 0.1], 1.0, 0.5)
    with pytest.raises(ConfigError, match="built from 2"):
        m.apply(np.zeros(3))
    with pytest.raises(ConfigError, match="shape"):
        m.apply(np.zeros((2, 2, 2)))
    with pytest.raises(ConfigError, match=r"\(n, 2\)"):
        trajectory_map(cav_spiral(1.0, 8, 100.0, 5_000.0), np.zeros((5, 3)))


def test_pixel_grid_lines_equal_curves():
    for n in (2, 8, 64, 511, 512):
        r = 3.7
        assert pixel_grid(r, 2 * r / (n - 1)).size == n


@settings(max_examples=25, deadline=None)
@given(n=st.integers(1, 400), radius=st.floats(0.1, 5.0), lines=st.integers(2, 40), seed=st.integers(0, 2**16))
def test_nearest_sample_property(n, radius, lines, seed):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(-1.2 * radius, 1.2 * radius, (2, n))
    m = raster_map(x, y, radius, 2 * radius / (lines - 1))
    assert m.lines == lines
    gx, gy = np.meshgrid(m.x_um, m.y_um)
    ins = m.inside
    d = _brute(x, y, gx[ins], gy[ins])
    np.testing.assert_allclose(m.error_nm[ins], d * 1e3, rtol=1e-9, atol=1e-9)
    chosen = np.hypot(x[m.index[ins]] - gx[ins], y[m.index[ins]] - gy[ins])
    np.testing.assert_allclose(chosen, d, rtol=1e-9, atol=1e-12)
    if ins.any():
        assert m.error_rms_nm == pytest.approx(math.sqrt(np.mean((d * 1e3) ** 2)))
    else:  # lines = 2: the four pixel centres sit at the corners, outside the disc
        assert lines == 2 and math.isnan(m.error_rms_nm)
