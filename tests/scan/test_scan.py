"""Scan laws of Sec. II against their closed forms (eqs. 1–19, 25–35) and Table I."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from twin.scan import patterns as scan
from twin.core.errors import ConfigError

R_END = 6.0
N = 512
P = 2 * R_END / (N - 1)
CAV_OMEGAS = [31.4, 94.2, 188.5, 565.5, 754.0, 1131.0]
CAV_TABLE_I = [51.1, 17.0, 8.52, 2.84, 2.13, 1.42]
CLV_OMEGA_END = [31.4, 94.2, 188.5]
CLV_TABLE_I = [25.6, 8.52, 4.26]


def _matches_printed(value: float, printed: float) -> bool:
    """True when ``value`` rounds to ``printed`` at the printed precision (3 significant digits)."""
    digits = 3 - int(math.floor(math.log10(abs(printed)))) - 1
    return round(value, digits) == pytest.approx(printed)


def test_pitch_eq4():
    assert scan.pitch_um(R_END, N) == pytest.approx(0.02348, abs=5e-6)
    assert scan.pitch_um(0.5, 8) == pytest.approx(1 / 7)


@pytest.mark.parametrize("omega, printed", list(zip(CAV_OMEGAS, CAV_TABLE_I)))
def test_table1_cav_total_time(omega, printed):
    assert _matches_printed(scan.scan_time_cav(R_END, P, omega), printed)
    tr = scan.cav_spiral(R_END, N, omega, 20_000.0)
    assert tr.t_total_s == pytest.approx(scan.scan_time_cav(R_END, P, omega), rel=1e-12)
    assert tr.t_s[-1] - tr.dt_s < tr.t_total_s <= tr.t_s[-1] + 1e-12
    assert tr.r_um[-1] == pytest.approx(R_END, rel=1e-12)


@pytest.mark.parametrize("omega_end, printed", list(zip(CLV_OMEGA_END, CLV_TABLE_I)))
def test_table1_clv_total_time(omega_end, printed):
    v = omega_end * R_END
    assert _matches_printed(scan.scan_time_clv(R_END, P, v), printed)
    assert scan.scan_time_clv(R_END, P, v) == pytest.approx(scan.scan_time_clv_omega_end(R_END, P, omega_end))
    # eq. (16): half the CAV time at omega_end = omega
    assert scan.scan_time_cav(R_END, P, omega_end) / scan.scan_time_clv_omega_end(R_END, P, omega_end) == pytest.approx(
        2.0
    )
    tr = scan.clv_spiral(R_END, N, v, 50_000.0)
    assert tr.t_total_s == pytest.approx(scan.scan_time_clv(R_END, P, v), rel=1e-12)
    assert tr.r_um[0] == pytest.approx(R_END, rel=1e-12)  # reversed: starts at r_end


def test_paper_fastest_clv_needs_more_than_20khz():
    """v = 1.13 mm/s: the first revolution lasts pi P / v = 65 µs, 1.3 samples at 20 kHz."""
    with pytest.raises(ConfigError, match="v_um_s"):
        scan.clv_spiral(R_END, N, 188.5 * R_END, 20_000.0)
    lim = scan.clv_limits(R_END, N, 20_000.0)
    assert lim["v_first_rev_max_um_s"] == pytest.approx(math.pi * P * 20_000.0 / 2)
    # an explicitly relaxed limit lets it through
    tr = scan.clv_spiral(R_END, N, 188.5 * R_END, 20_000.0, min_first_revolution_samples=1.0)
    assert _matches_printed(tr.t_total_s, 4.26)


def test_cav_laws_at_samples():
    omega, fs = 565.5, 20_000.0
    tr = scan.cav_spiral(R_END, N, omega, fs)
    t = np.arange(len(tr)) / fs
    tau = np.minimum(t, 2 * math.pi * R_END / (P * omega))
    np.testing.assert_allclose(tr.t_s, t, rtol=0, atol=1e-15)
    np.testing.assert_allclose(tr.r_um, P * omega * tau / (2 * math.pi), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(tr.theta_rad, omega * tau, rtol=1e-12)
    np.testing.assert_allclose(tr.x_um, tr.r_um * np.cos(tr.theta_rad), atol=1e-12)
    np.testing.assert_allclose(tr.y_um, tr.r_um * np.sin(tr.theta_rad), atol=1e-12)
    # N curves: theta_end = pi (N - 1), so y = 0 at theta = 0, pi, ..., (N - 1) pi
    assert tr.theta_rad[-1] / math.pi == pytest.approx(N - 1)


def test_cav_pitch_between_crossings():
    """Consecutive crossings of the +x axis are exactly P apart (the Archimedean property)."""
    tr = scan.cav_spiral(1.0, 20, 2 * math.pi * 50, 50_000.0)
    turns = tr.theta_rad / (2 * math.pi)
    k = np.flatnonzero(np.floor(turns[1:]) > np.floor(turns[:-1]))  # theta passes a multiple of 2 pi
    frac = (np.ceil(turns[k]) - turns[k]) / (turns[k + 1] - turns[k])
    r_cross = tr.r_um[k] + frac * (tr.r_um[k + 1] - tr.r_um[k])
    np.testing.assert_allclose(np.diff(r_cross), tr.pitch_um, rtol=1e-9)


def test_clv_laws_at_samples_reversed():
    v, fs = 300.0, 20_000.0
    tr = scan.clv_spiral(R_END, 64, v, fs)
    p = 2 * R_END / 63
    t_total = math.pi * R_END**2 / (p * v)
    tau = np.minimum(np.arange(len(tr)) / fs, t_total)
    tau[0] = 1 / fs
    tau = tau[::-1]
    np.testing.assert_allclose(tr.r_um, np.sqrt(p * v * tau / math.pi), rtol=1e-12)
    np.testing.assert_allclose(tr.theta_rad, np.sqrt(4 * math.pi * v * tau / p), rtol=1e-12)
    assert tr.reverse and tr.r_um[0] > tr.r_um[-1]
    assert tr.r_um[-1] == pytest.approx(math.sqrt(p * v / (math.pi * fs)))  # t = 0 replaced by one period
    fwd = scan.clv_spiral(R_END, 64, v, fs, reverse=False)
    np.testing.assert_array_equal(fwd.x_um[::-1], tr.x_um)


@pytest.mark.parametrize("v_um_s, fs_hz", [(188.4, 20_000.0), (565.2, 20_000.0), (1131.0, 50_000.0)])
def test_clv_speed_constant(v_um_s, fs_hz):
    """Chord speed within 1 % of v wherever the angular step v / (r fs) < 0.05 rad."""
    tr = scan.clv_spiral(R_END, N, v_um_s, fs_hz)
    sp = tr.sample_speed_um_s()
    r_mid = 0.5 * (tr.r_um[1:] + tr.r_um[:-1])
    away = r_mid > 20 * v_um_s / fs_hz
    away[0] = False  # first step: from the end point held at t_total to the previous tick
    away[-1] = False
    assert away.mean() > 0.99
    assert np.max(np.abs(sp[away] / v_um_s - 1)) < 0.01
    # ...and not constant at all for CAV (speed grows with r)
    cav = scan.cav_spiral(R_END, N, 188.5, fs_hz)
    cs = cav.sample_speed_um_s()
    assert cs[-2] / cs[len(cs) // 4] == pytest.approx(4.0, rel=0.01)


def test_ratios_sqrt_pi_and_two():
    f = 30.0
    assert scan.scan_time_raster(R_END, P, f, flyback=False) / scan.scan_time_cav_hz(R_END, P, f) == pytest.approx(
        math.sqrt(math.pi), rel=1e-12
    )
    assert scan.scan_time_cav_hz(R_END, P, f) == pytest.approx(scan.scan_time_cav(R_END, P, 2 * math.pi * f))
    v = 565.5
    assert scan.scan_time_raster_speed(R_END, P, v) / scan.scan_time_clv(R_END, P, v) == pytest.approx(2.0)
    # with the sampled trajectories (integer number of lines)
    fs = 20_000.0
    cav = scan.cav_spiral(R_END, N, 2 * math.pi * f, fs)
    ras = scan.raster_equivalent(R_END, N, fs, f_hz=f)
    exact = scan.scan_time_raster(R_END, P, f) / cav.t_total_s
    assert ras.t_total_s / cav.t_total_s == pytest.approx(exact, rel=0.005)
    assert exact == pytest.approx(math.sqrt(math.pi), rel=0.005)
    clv = scan.clv_spiral(R_END, N, v, fs)
    ras_v = scan.raster_equivalent(R_END, N, fs, v_um_s=v)
    assert ras_v.v_um_s == pytest.approx(v)
    assert ras_v.t_total_s / clv.t_total_s == pytest.approx(2.0, rel=0.01)


def test_path_lengths():
    s_sp = scan.path_length_spiral(R_END, P)
    s_ra = scan.path_length_raster(R_END, P)
    L = scan.raster_side_um(R_END)
    assert s_ra == pytest.approx(scan.path_length_raster_lines(L, scan.raster_lines(L, P)), rel=1e-12)
    assert s_ra / s_sp >= 2.0
    cav = scan.cav_spiral(R_END, N, 188.5, 20_000.0)
    clv = scan.clv_spiral(R_END, N, 565.5, 20_000.0)
    assert cav.path_length_um() == pytest.approx(s_sp, rel=1e-3)
    assert clv.path_length_um() == pytest.approx(s_sp, rel=1e-3)
    # raster: 800 samples per line so the turning points are samples. Eq. (34) counts the fast
    # axis (trace + retrace); the slow-axis steps add L.
    ras = scan.raster_equivalent(R_END, N, 20_000.0, f_hz=25.0)
    side = ras.params["side_um"]
    assert np.abs(np.diff(ras.x_um)).sum() == pytest.approx(scan.path_length_raster_lines(side, ras.curves), rel=1e-9)
    assert np.abs(np.diff(ras.y_um)).sum() == pytest.approx(side, rel=1e-9)
    assert ras.path_length_um() == pytest.approx(2 * side * ras.curves + side, rel=1e-3)


@pytest.mark.parametrize("slow", ["staircase", "ramp"])
def test_raster_geometry(slow):
    side, lines, f, fs = 4.0, 9, 50.0, 10_000.0
    tr = scan.raster(side, lines, f, fs, slow=slow)
    p = side / (lines - 1)
    assert tr.pitch_um == pytest.approx(p)
    assert tr.t_total_s == pytest.approx(lines / f)
    assert tr.x_um.min() == pytest.approx(-side / 2) and tr.x_um.max() == pytest.approx(side / 2)
    assert tr.y_um.min() == pytest.approx(-side / 2) and tr.y_um.max() == pytest.approx(side / 2)
    per_line = int(fs / f)
    stair = -side / 2 + np.arange(lines) * p
    means = tr.y_um[: lines * per_line].reshape(lines, per_line).mean(axis=1)
    if slow == "staircase":
        assert set(np.round(np.unique(tr.y_um), 12)) == set(np.round(stair, 12))
        np.testing.assert_allclose(means, stair, atol=1e-12)
    else:
        assert np.all(np.diff(tr.y_um) >= -1e-15)
        np.testing.assert_allclose(means[1:-1], stair[1:-1], atol=p / per_line)
    # triangle: speed 2 L f on the fast axis
    np.testing.assert_allclose(np.abs(np.diff(tr.x_um[: per_line // 2])) * fs, 2 * side * f, rtol=1e-9)


def test_builtin_patterns_come_through_the_registry():
    from twin.scan import registry

    tr = registry.make_pattern("cav", radius_um=1.0, curves=8, fs_hz=5_000.0, freq_hz=100.0 / (2 * math.pi))
    np.testing.assert_allclose(tr.x_um, scan.cav_spiral(1.0, 8, 100.0, 5_000.0).x_um, rtol=0, atol=1e-12)
    assert set(registry.pattern_names()) >= {"cav", "clv", "raster"}
    assert registry.get_pattern("cav").auto_shaping == "phase+amplitude"
    assert registry.get_pattern("clv").params == {
        "v_mm_s": inspect.Parameter.empty,
        "min_first_revolution_samples": 1.0,
    }
    with pytest.raises(
        ConfigError,
        match="unknown scan pattern 'lissajous9'; registered: cav, clv, cycloid, lissajous, raster, rosette",
    ):
        registry.get_pattern("lissajous9")
    with pytest.raises(ConfigError, match="pattern 'cav' has no parameter turns"):
        registry.make_pattern("cav", radius_um=1.0, curves=8, fs_hz=5_000.0, freq_hz=5.0, turns=3)
    with pytest.raises(ConfigError, match="needs pattern.v_mm_s"):
        registry.make_pattern("clv", radius_um=1.0, curves=8, fs_hz=5_000.0)
    with pytest.raises(ConfigError, match="pattern.freq_hz must be finite and > 0 Hz"):
        registry.make_pattern("raster", radius_um=1.0, curves=8, fs_hz=5_000.0, freq_hz=-1)


def test_a_new_pattern_registers_in_the_registry():
    from twin.scan import registry

    def circle(*, radius_um, curves, fs_hz, f_hz=10.0):
        """A circle at the scan radius (a test pattern)."""
        t_s, tau = scan.sample_times(1.0 / f_hz, fs_hz)
        th = 2 * math.pi * f_hz * tau
        return scan.make_trajectory(
            "test-circle",
            t_s,
            radius_um * np.cos(th),
            radius_um * np.sin(th),
            pitch_um=radius_um,
            t_total_s=1.0 / f_hz,
            curves=curves,
            radius_um=radius_um,
            fs_hz=fs_hz,
            f_hz=f_hz,
            lobes=1,
        )

    entry = registry.register_pattern("test-circle", circle)
    try:
        assert entry.params == {"f_hz": 10.0} and entry.description.startswith("A circle")
        assert "test-circle" in registry.pattern_names()
        c = registry.make_pattern("test-circle", radius_um=2.0, curves=2, fs_hz=1000.0, f_hz=20.0)
        assert c.mode == "test-circle" and c.params == {"lobes": 1}
        np.testing.assert_allclose(c.r_um, 2.0)
        assert c.path_length_um() == pytest.approx(4 * math.pi, rel=1e-3)
        with pytest.raises(ConfigError, match="already registered"):
            registry.register_pattern("test-circle", lambda *, radius_um, curves, fs_hz: None)
    finally:
        registry.unregister_pattern("test-circle")
    with pytest.raises(ConfigError, match="must take the keyword arguments radius_um, curves, fs_hz"):
        registry.register_pattern("bad", lambda radius_um: None)
    with pytest.raises(ConfigError, match="lower-case identifier"):
        registry.register_pattern("Bad Name", circle)


def test_patterns_of_installed_packages_come_from_entry_points(tmp_path, monkeypatch):
    """The entry-point group afm_twin.patterns (as a package's metadata declares it)."""
    import importlib.metadata

    from twin.scan import registry

    (tmp_path / "my_patterns.py").write_text(
        "from twin.scan.registry import raster\n"
        "def wide_raster(*, radius_um, curves, fs_hz, freq_hz=5.0):\n"
        "    return raster(radius_um=radius_um, curves=curves, fs_hz=fs_hz, freq_hz=freq_hz)\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    ep = importlib.metadata.EntryPoint("wide-raster", "my_patterns:wide_raster", registry.ENTRY_POINT_GROUP)
    real = importlib.metadata.entry_points
    monkeypatch.setattr(
        importlib.metadata,
        "entry_points",
        lambda **kw: [ep] if kw.get("group") == registry.ENTRY_POINT_GROUP else real(**kw),
    )
    monkeypatch.setattr(registry.PATTERNS, "entry_points_loaded", False)
    try:
        assert "wide-raster" in registry.pattern_names()
        tr = registry.make_pattern("wide-raster", radius_um=1.0, curves=4, fs_hz=2000.0)
        assert tr.mode == "raster" and tr.f_hz == 5.0
    finally:
        registry.unregister_pattern("wide-raster")


def test_a_factory_that_returns_no_trajectory_is_refused():
    from twin.scan import registry

    registry.register_pattern("test-none", lambda *, radius_um, curves, fs_hz: None)
    try:
        with pytest.raises(ConfigError, match="returned NoneType, not a twin.scan.Trajectory"):
            registry.make_pattern("test-none", radius_um=1.0, curves=4, fs_hz=1000.0)
    finally:
        registry.unregister_pattern("test-none")


# ---------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(radius_um=0.0), "radius_um"),
        (dict(radius_um=-1.0), "radius_um"),
        (dict(radius_um=float("nan")), "radius_um"),
        (dict(radius_um=float("inf")), "radius_um"),
        (dict(curves=1), "curves"),
        (dict(curves=2.5), "curves"),
        (dict(curves=True), "curves"),
        (dict(curves=float("nan")), "curves"),
        (dict(omega_rad_s=0.0), "omega_rad_s"),
        (dict(omega_rad_s=float("nan")), "omega_rad_s"),
        (dict(fs_hz=float("inf")), "fs_hz"),
        (dict(fs_hz=700.0), "fs_hz"),  # 7 samples per revolution at 100 Hz
        (dict(fs_hz=100_000.0, max_samples=1000), "fs_hz"),
    ],
)
def test_cav_bad_input(kwargs, name):
    base = dict(radius_um=1.0, curves=8, omega_rad_s=2 * math.pi * 100, fs_hz=20_000.0)
    base.update(kwargs)
    with pytest.raises(ConfigError, match=name) as ei:
        scan.cav_spiral(**base)
    assert isinstance(ei.value, ValueError)


def test_cav_fs_limit_is_eight_samples_per_revolution():
    scan.cav_spiral(1.0, 8, 2 * math.pi * 100, 800.0)  # exactly 8: allowed
    with pytest.raises(ConfigError, match=r"fs_hz must be >= 800 Hz"):
        scan.cav_spiral(1.0, 8, 2 * math.pi * 100, 799.0)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(radius_um=-2.0), "radius_um"),
        (dict(curves=0), "curves"),
        (dict(v_um_s=-1.0), "v_um_s"),
        (dict(v_um_s=float("nan")), "v_um_s"),
        (dict(fs_hz=0.0), "fs_hz"),
        (dict(min_first_revolution_samples=0.0), "min_first_revolution_samples"),
    ],
)
def test_clv_bad_input(kwargs, name):
    base = dict(radius_um=1.0, curves=16, v_um_s=100.0, fs_hz=20_000.0)
    base.update(kwargs)
    with pytest.raises(ConfigError, match=name):
        scan.clv_spiral(**base)


def test_clv_first_revolution_limit():
    p = 2.0 / 15
    v_max = math.pi * p * 20_000.0 / 2
    scan.clv_spiral(1.0, 16, v_max * 0.999, 20_000.0)
    with pytest.raises(ConfigError, match="v_um_s must be <=.*first revolution"):
        scan.clv_spiral(1.0, 16, v_max * 1.01, 20_000.0)
    # outer revolution under 8 samples (large pitch, so the first-revolution rule is not the binding one)
    with pytest.raises(ConfigError, match="fs_hz must be >="):
        scan.clv_spiral(1.0, 2, 2 * math.pi * 1.0 * 1000.0 / 7, 1000.0)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        (dict(side_um=0.0), "side_um"),
        (dict(lines=1), "lines"),
        (dict(f_hz=-3.0), "f_hz"),
        (dict(fs_hz=70.0), "fs_hz"),
        (dict(slow="zigzag"), "slow"),
    ],
)
def test_raster_bad_input(kwargs, name):
    base = dict(side_um=1.0, lines=8, f_hz=10.0, fs_hz=1000.0)
    base.update(kwargs)
    with pytest.raises(ConfigError, match=name):
        scan.raster(**base)


def test_raster_equivalent_needs_one_rate():
    with pytest.raises(ConfigError, match="exactly one"):
        scan.raster_equivalent(1.0, 8, 1000.0)
    with pytest.raises(ConfigError, match="exactly one"):
        scan.raster_equivalent(1.0, 8, 1000.0, f_hz=1.0, v_um_s=1.0)


# ---------------------------------------------------------------------------------------
# properties over random valid parameters
# ---------------------------------------------------------------------------------------
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(radius=st.floats(0.05, 20.0), curves=st.integers(2, 600), f_hz=st.floats(1.0, 500.0), spr=st.floats(8.0, 400.0))
def test_cav_properties(radius, curves, f_hz, spr):
    omega = 2 * math.pi * f_hz
    fs = spr * f_hz
    p = 2 * radius / (curves - 1)
    assume(scan.scan_time_cav(radius, p, omega) * fs < 200_000)
    tr = scan.cav_spiral(radius, curves, omega, fs)
    assert len(tr) == math.ceil(tr.t_total_s * fs * (1 - 1e-12)) + 1
    assert tr.t_total_s == pytest.approx(radius / (p * f_hz), rel=1e-12)
    assert np.all(np.diff(tr.r_um) >= 0)
    assert tr.r_um[0] == 0.0 and tr.r_um[-1] == pytest.approx(radius, rel=1e-12)
    assert np.all(np.hypot(tr.x_um, tr.y_um) <= radius * (1 + 1e-12))
    np.testing.assert_allclose(tr.r_um, p * tr.theta_rad / (2 * math.pi), rtol=1e-9, atol=1e-15)
    # angular step per sample is omega / fs everywhere the law runs
    run = tr.t_s[1:] <= tr.t_total_s
    np.testing.assert_allclose(np.diff(tr.theta_rad)[run], omega / fs, rtol=1e-9)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    radius=st.floats(0.05, 20.0),
    curves=st.integers(2, 600),
    frac=st.floats(0.01, 1.0),
    fs=st.floats(2_000.0, 100_000.0),
    reverse=st.booleans(),
)
def test_clv_properties(radius, curves, frac, fs, reverse):
    v = frac * scan.clv_limits(radius, curves, fs)["v_max_um_s"]
    p = 2 * radius / (curves - 1)
    assume(scan.scan_time_clv(radius, p, v) * fs < 200_000)
    tr = scan.clv_spiral(radius, curves, v, fs, reverse=reverse)
    assert tr.t_total_s == pytest.approx(math.pi * radius**2 / (p * v), rel=1e-12)
    r = tr.r_um if not reverse else tr.r_um[::-1]
    assert np.all(np.diff(r) >= 0)
    assert r[-1] == pytest.approx(radius, rel=1e-12)
    assert r[0] == pytest.approx(math.sqrt(p * v / (math.pi * fs)), rel=1e-9)
    # the same Archimedean spiral as CAV: r = P theta / 2 pi at every sample
    th = tr.theta_rad if not reverse else tr.theta_rad[::-1]
    np.testing.assert_allclose(r, p * th / (2 * math.pi), rtol=1e-9)
    # chord speed never exceeds the path speed sqrt(v^2 + rdot^2), rdot = P v / (2 pi r)
    sp = tr.sample_speed_um_s() if not reverse else tr.sample_speed_um_s()[::-1]
    r_lo = np.minimum(r[1:], r[:-1])
    assert np.all(sp <= v * np.sqrt(1 + (p / (2 * math.pi * r_lo)) ** 2) * (1 + 1e-9))
