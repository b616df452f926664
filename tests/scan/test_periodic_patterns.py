"""Lissajous, cycloid and rosette: closed forms against the sampled trajectories, scan times,
path lengths, coverage of the imaged region, lead-ins and refused parameters."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from twin.core.errors import ConfigError
from twin.scan import registry
from twin.scan.cycloid import cycloid, cycloid_frequency_hz, path_length_cycloid
from twin.scan.lissajous import (
    lissajous,
    lissajous_frequencies_hz,
    lissajous_periods,
    path_length_lissajous,
    scan_time_lissajous,
)
from twin.scan.rosette import path_length_rosette, rosette, rosette_frequencies_hz, rosette_petals

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)

FS = 200_000.0  # dense sampling, so the sampled path resolves the law


def largest_gap_ratio(traj, region: str, lines: int = 241) -> float:
    """max over a fine grid of the region of (distance to the nearest sample) / (pixel pitch / 2)."""
    a = traj.radius_um
    g = np.linspace(-a, a, lines)
    X, Y = np.meshgrid(g, g)
    m = np.ones(X.shape, bool) if region == "square" else np.hypot(X, Y) <= a
    k = traj.frame_start
    d, _ = cKDTree(np.column_stack([traj.x_um[k:], traj.y_um[k:]])).query(np.column_stack([X[m], Y[m]]))
    return float(d.max() / (traj.pixel_pitch_um / 2))


def test_lissajous_law_frequencies_and_repeat_period():
    tr = lissajous(1.5, 41, 1.0, FS)
    n = lissajous_periods(41)
    assert n % 2 == 0 and n >= math.pi * 40 / (2 * math.sqrt(2))  # even, >= pi (N - 1) / (2 sqrt 2)
    fx, fy = lissajous_frequencies_hz(41, 1.0)
    assert (fx, fy) == (n / 1.0, (n - 1) / 1.0)
    np.testing.assert_allclose(tr.x_um, 1.5 * np.sin(2 * math.pi * fx * tr.t_s), atol=1e-12)
    np.testing.assert_allclose(tr.y_um, 1.5 * np.sin(2 * math.pi * fy * tr.t_s + math.pi / 2), atol=1e-12)
    assert scan_time_lissajous(fx, fy) == pytest.approx(1.0, rel=1e-12) == tr.t_total_s
    np.testing.assert_allclose([tr.x_um[-1], tr.y_um[-1]], [tr.x_um[0], tr.y_um[0]], atol=1e-9)  # closes at T
    assert tr.reference_hz == {"x": (fx,), "y": (fy,)} and tr.highest_reference_hz == fx
    assert tr.region == "square" and tr.pixel_pitch_um == pytest.approx(2 * 1.5 / 40)
    assert tr.path_length_um() == pytest.approx(path_length_lissajous(1.5, fx, fy, math.pi / 2, 1.0), rel=1e-4)


def test_every_pattern_passes_within_half_a_pixel_of_every_pixel():
    """The density rules of the three modules: the largest gap is <= the pixel pitch."""
    assert largest_gap_ratio(lissajous(1.0, 41, 1.0, FS), "square") <= 1.0
    assert largest_gap_ratio(cycloid(1.0, 41, 1.0, 2 * FS), "square") <= 1.0 + 1e-3
    assert largest_gap_ratio(cycloid(1.0, 41, 1.0, 2 * FS, lines=4), "square") <= 1.0 + 1e-3
    assert largest_gap_ratio(rosette(1.0, 41, 1.0, 2 * FS), "disc") <= 1.0


def test_odd_lissajous_periods_retrace_the_figure():
    """Why n is even: with n odd the second half of the frame retraces the first (twice the gap)."""
    t = np.arange(0, 1, 1 / FS)
    ratios = {}
    for n in (44, 45):
        x, y = np.sin(2 * math.pi * n * t), np.sin(2 * math.pi * (n - 1) * t + math.pi / 2)
        g = np.linspace(-0.5, 0.5, 101)
        X, Y = np.meshgrid(g, g)
        d, _ = cKDTree(np.column_stack([x, y])).query(np.column_stack([X.ravel(), Y.ravel()]))
        ratios[n] = d.max() * n / math.pi * math.sqrt(2) * 2  # in units of the even-n gap pi / (sqrt 2 n) / 2
    assert ratios[44] <= 1.01
    assert ratios[45] > 1.8


def test_cycloid_law_and_scan_time():
    a, n, t_frame = 2.0, 33, 0.5
    tr = cycloid(a, n, t_frame, FS)
    fc = cycloid_frequency_hz(n, 2, t_frame)
    assert fc == pytest.approx((2 * n - 1) / t_frame)
    r_c = a / 2
    # line 0 runs from x = -a to +a in (N - 1) revolutions: the centre advances one pixel pitch per revolution
    t_line = (n - 1) / fc
    k = np.flatnonzero(tr.t_s <= t_line)
    xc = tr.x_um[k] - r_c * np.cos(2 * math.pi * fc * tr.t_s[k])
    yc = tr.y_um[k] - r_c * np.sin(2 * math.pi * fc * tr.t_s[k])
    np.testing.assert_allclose(xc, -a + 2 * a * tr.t_s[k] / t_line, atol=1e-9)
    np.testing.assert_allclose(yc, -a + r_c, atol=1e-9)
    assert 2 * a / t_line / fc == pytest.approx(tr.pixel_pitch_um)
    # the second line runs back, one band higher
    k2 = np.flatnonzero((tr.t_s > t_line + 1 / fc) & (tr.t_s <= 2 * t_line + 1 / fc))
    yc2 = tr.y_um[k2] - r_c * np.sin(2 * math.pi * fc * tr.t_s[k2])
    np.testing.assert_allclose(yc2, -a + 3 * r_c, atol=1e-9)
    assert tr.t_total_s == t_frame and tr.t_s[-1] == pytest.approx(t_frame, abs=1 / FS)
    assert np.abs(tr.x_um).max() == pytest.approx(a + r_c, rel=1e-4)
    assert tr.path_length_um() == pytest.approx(path_length_cycloid(a, n, t_frame), rel=1e-4)


def test_rosette_law_petals_and_tips():
    r, n, t_frame = 1.0, 21, 0.4
    tr = rosette(r, n, t_frame, FS)
    m = rosette_petals(n)
    assert m % 2 == 1 and m >= math.pi * (n - 1)
    f1, f2 = rosette_frequencies_hz(n, t_frame)
    assert (f1 + f2) * t_frame == pytest.approx(m) and (f1 - f2) * t_frame == pytest.approx(1.0)
    z = tr.x_um + 1j * tr.y_um
    np.testing.assert_allclose(
        z, r * np.cos(math.pi * (f1 + f2) * tr.t_s) * np.exp(1j * math.pi * (f1 - f2) * tr.t_s), atol=1e-12
    )  # a turning diameter
    tips = np.angle(r * np.exp(1j * math.pi * np.arange(m) * (m + 1) / m))
    gaps = np.diff(np.sort(np.mod(tips, 2 * math.pi)))
    np.testing.assert_allclose(gaps, 2 * math.pi / m, rtol=1e-9)  # the M tips are evenly spread
    assert tr.path_length_um() == pytest.approx(path_length_rosette(r, f1, f2, t_frame), rel=1e-4)
    assert tr.reference_hz == {"x": (f1, f2), "y": (f1, f2)} and tr.region == "disc"


@pytest.mark.parametrize("name", ["lissajous", "cycloid", "rosette"])
def test_lead_in_starts_at_rest_and_leaves_the_frame_unchanged(name):
    plain = registry.make_pattern(name, radius_um=1.0, curves=17, fs_hz=20_000.0, frame_time_s=0.2)
    led = registry.make_pattern(name, radius_um=1.0, curves=17, fs_hz=20_000.0, frame_time_s=0.2, lead_in_s=0.01)
    k = led.frame_start
    assert k == 200 and len(led) == len(plain) + 200 and led.lead_in_s == 0.01
    np.testing.assert_allclose(led.x_um[k:], plain.x_um, atol=1e-12)
    np.testing.assert_allclose(led.y_um[k:], plain.y_um, atol=1e-12)
    v0 = np.hypot(np.diff(led.x_um[:2]), np.diff(led.y_um[:2]))[0] * 20_000.0
    v_frame = np.median(plain.sample_speed_um_s())
    assert v0 < 1e-4 * v_frame  # from rest (the first chord, 50 µs into the 10 ms lead-in)


@pytest.mark.parametrize(
    "name,kw,match",
    [
        ("lissajous", {"frame_time_s": 0.0}, "pattern.frame_time_s must be"),
        ("lissajous", {"frame_time_s": 1.0, "phase_rad": float("nan")}, "pattern.phase_rad must be"),
        ("lissajous", {"frame_time_s": 1.0, "lead_in_s": -1.0}, "pattern.lead_in_s must be"),
        ("cycloid", {"frame_time_s": 1.0, "lines": 3}, "pattern.lines must be an even integer"),
        ("rosette", {"frame_time_s": float("inf")}, "pattern.frame_time_s must be"),
        ("lissajous", {"frame_time_s": 0.01}, r"fs_hz must be >= .* f_x of the Lissajous figure"),
        ("cycloid", {"frame_time_s": 0.01}, r"fs_hz must be >= .* f_c of the cycloid"),
        ("rosette", {"frame_time_s": 0.03}, r"fs_hz must be >= .* f_1 of the rosette"),
        ("rosette", {"frame_time_s": 1.0, "turns": 2}, "pattern 'rosette' has no parameter turns"),
    ],
)
def test_bad_parameters_are_refused_naming_them(name, kw, match):
    with pytest.raises(ConfigError, match=match):
        registry.make_pattern(name, radius_um=3.0, curves=64, fs_hz=20_000.0, **kw)
