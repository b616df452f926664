"""Model inversion for CLV shaping: the paper's backward recursion (eq. 22) and the split stable inverse."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import inversion as inv
from twin.core.errors import ConfigError
from twin.model.reference import reference_axis, reference_model
from twin.scan.patterns import clv_spiral

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)

FS = 20_000.0
WN = 2 * math.pi * 570.0


@pytest.fixture(scope="module")
def clv():
    return clv_spiral(6.0, 128, 565.2, FS)  # 0.57 mm/s, 2.1 s, 42 k samples


def _mixed_biproper():
    """One RHP zero (3 kHz) and one LHP zero (2 kHz) on the 570 Hz mode."""
    z_rhp, z_lhp = 2 * math.pi * 3000, 2 * math.pi * 2000
    num = np.polymul([-1 / z_rhp, 1], [1 / z_lhp, 1]) * WN**2
    return control.tf(num, [1, 2 * 0.0045 * WN, WN**2])


def _mixed_strictly_proper():
    """Third order, one RHP and one LHP zero: ZOH gives relative degree 1 (a one-sample preview)."""
    z_rhp, z_lhp = 2 * math.pi * 3000, 2 * math.pi * 2000
    num = np.polymul([-1 / z_rhp, 1], [1 / z_lhp, 1]) * WN**2
    den = np.polymul([1, 2 * 0.0045 * WN, WN**2], [1 / (2 * math.pi * 5000), 1])
    return control.tf(num, den)


def _paper_loop(b, a, x, u_end):
    """Eq. (22) literally: u[n-m] = (x[n] + a1 x[n-1] + ... - b0 u[n] - ... - b(m-1) u[n-m+1]) / bm."""
    m = len(a) - 1
    n_tot = len(x)
    u = np.zeros(n_tot)
    u[n_tot - m :] = u_end
    for n in range(n_tot - 1, m - 1, -1):
        acc = sum(a[j] * x[n - j] for j in range(m + 1)) - sum(b[j] * u[n - j] for j in range(m))
        u[n - m] = acc / b[m]
    return u


@pytest.mark.parametrize("axis", ["x", "y"])
def test_reference_models_have_all_zeros_outside(axis):
    """Bilinear maps the continuous RHP pair s_i to z_i = (1 + s_i T/2) / (1 - s_i T/2), outside |z| = 1."""
    Gz = inv.discretise(reference_model(axis), FS)
    zl = inv.zero_locations(Gz)
    assert zl.all_outside and zl.outside.size == 2
    s = reference_axis(axis).zeros_rad_s()
    assert np.all(s.real > 0)
    z_expected = (1 + s / (2 * FS)) / (1 - s / (2 * FS))
    np.testing.assert_allclose(np.sort_complex(zl.zeros), np.sort_complex(z_expected), rtol=1e-9)


def test_lfilter_recursion_is_the_literal_eq22():
    Gz = inv.discretise(reference_model("x"), FS)
    p = inv.polynomials(Gz)
    x = np.sin(np.linspace(0, 20, 3000)) * np.linspace(1, 0, 3000)
    u_end = np.array([0.3, -0.2])
    u = inv.paper_recursion(Gz, x, u_end=u_end)
    np.testing.assert_allclose(u, _paper_loop(p.b, p.a, x, u_end), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("axis", ["x", "y"])
def test_paper_recursion_reproduces_clv(clv, axis):
    G = reference_model(axis)
    x = clv.x_um if axis == "x" else clv.y_um
    res = inv.invert(G, x, FS)
    assert res.method == "paper" and res.preview_samples == 0
    assert inv.reproduction_error(res) < 1e-9
    assert np.max(np.abs(res.u)) < 10 * np.max(np.abs(x))  # bounded: the recursion is stable
    # the start of the forward model from rest is not the desired one: the consistent state matters
    y_rest = inv.simulate(res.model, res.u)
    assert np.max(np.abs(y_rest - x)) > 1e-3


def test_paper_recursion_diverges_with_an_inside_zero(clv):
    """The detection matters: eq. (22) on a model with a zero at |z| = 0.52 blows up backwards."""
    Gz = inv.discretise(_mixed_biproper(), FS)
    zl = inv.zero_locations(Gz)
    assert zl.mixed and zl.inside.size == 1 and zl.outside.size == 1
    with pytest.raises(ConfigError, match="inside the unit circle"):
        inv.paper_recursion(Gz, clv.x_um[:500])
    with np.errstate(over="ignore", invalid="ignore"):
        u = inv.paper_recursion(Gz, clv.x_um[:500], check=False)
    bad = ~np.isfinite(u) | (np.abs(u) > 1e6)
    assert bad[:100].all()  # 400 steps back: grows like (1/0.52)^400


@pytest.mark.parametrize(
    "name, model, method, d",
    [
        ("bilinear, one zero each side", _mixed_biproper, "bilinear", 0),
        ("zoh, one zero each side", _mixed_biproper, "zoh", 0),
        ("zoh, strictly proper, preview 1", _mixed_strictly_proper, "zoh", 1),
        ("zoh, plain mode, sampling zero inside", lambda: control.tf([WN**2], [1, 2 * 0.0045 * WN, WN**2]), "zoh", 1),
        ("zoh of the paper's x model, both outside", lambda: reference_model("x"), "zoh", 0),
    ],
)
def test_stable_inversion_any_zeros(clv, name, model, method, d):
    Gz = inv.discretise(model(), FS, method=method)
    res = inv.invert(Gz, clv.x_um, FS, method="stable")
    assert res.preview_samples == d
    assert inv.reproduction_error(res) < 1e-9, name
    assert np.all(np.isfinite(res.u))


def test_auto_picks_the_paper_recursion_only_when_safe(clv):
    x = clv.x_um[:5000]
    assert inv.invert(reference_model("y"), x, FS).method == "paper"
    assert inv.invert(_mixed_biproper(), x, FS).method == "stable"
    assert inv.invert(inv.discretise(_mixed_strictly_proper(), FS, "zoh"), x).method == "stable"


def test_stable_and_paper_agree_when_all_zeros_are_outside(clv):
    """Same inverse; they differ only by the end transient (decaying backwards)."""
    Gz = inv.discretise(reference_model("x"), FS)
    u_p = inv.paper_recursion(Gz, clv.x_um)
    u_s = inv.stable_inversion(Gz, clv.x_um)
    half = len(u_p) // 2
    np.testing.assert_allclose(u_s[10:half], u_p[10:half], atol=1e-9 * np.max(np.abs(u_p)))


def test_unit_circle_zeros_are_a_clear_error():
    plain = control.tf([WN**2], [1, 2 * 0.0045 * WN, WN**2])
    with pytest.raises(ConfigError, match="strictly proper.*z = -1"):
        inv.discretise(plain, FS)
    Gz = control.sample_system(plain, 1 / FS, method="bilinear")  # bypassing the check
    with pytest.raises(ConfigError, match="unit circle"):
        inv.invert(Gz, np.ones(100))
    on = control.tf([1.0, -1.00001], [1.0, -0.5], 1 / FS)
    with pytest.raises(ConfigError, match="unit circle"):
        inv.stable_inversion(on, np.ones(100))
    assert inv.zero_locations(on, circle_tol=1e-6).outside.size == 1  # tolerance is a parameter


def test_bad_input(clv):
    G = reference_model("x")
    with pytest.raises(ConfigError, match="fs_hz"):
        inv.invert(G, clv.x_um)
    with pytest.raises(ConfigError, match="does not match"):
        inv.invert(inv.discretise(G, FS), clv.x_um, 10_000.0)
    with pytest.raises(ConfigError, match="method"):
        inv.invert(G, clv.x_um, FS, method="fast")
    with pytest.raises(ConfigError, match="finite"):
        inv.invert(G, np.array([0.0, np.nan, 1.0]), FS)
    with pytest.raises(ConfigError, match="SISO"):
        inv.discretise(control.tf([[[1]], [[1]]], [[[1, 1]], [[1, 2]]]), FS)
    with pytest.raises(ConfigError, match="fs_hz"):
        inv.discretise(G, -1.0)
    with pytest.raises(ConfigError, match="discrete"):
        inv.polynomials(G)
    with pytest.raises(ConfigError, match="u_end"):
        inv.paper_recursion(inv.discretise(G, FS), clv.x_um[:100], u_end=[1.0])


def test_shape_clv_both_axes(clv):
    sh = inv.shape_clv(clv, reference_model("x"), reference_model("y"))
    assert sh.method == "inversion-paper/paper"
    assert sh.info["x"]["all_outside"] and sh.info["y"]["n_outside"] == 2
    for axis, u, x in (("x", sh.x_um, clv.x_um), ("y", sh.y_um, clv.y_um)):
        Gz = inv.discretise(reference_model(axis), FS)
        y = inv.simulate(Gz, u, y_init=x[:2])
        assert np.max(np.abs(y - x)) < 1e-9 * np.max(np.abs(x))


@settings(max_examples=30, deadline=None)
@given(
    z1=st.floats(0.2, 5.0),
    z2=st.floats(-5.0, -0.2),
    pr=st.floats(0.3, 0.995),
    pa=st.floats(0.01, 3.0),
    d=st.integers(0, 2),
    seed=st.integers(0, 2**16),
)
def test_random_models_property(z1, z2, pr, pa, d, seed):
    """Any two real zeros off the circle, a stable complex pole pair, 0-2 samples of delay."""
    if abs(abs(z1) - 1) < 0.05 or abs(abs(z2) - 1) < 0.05:
        z1 = z1 * 1.2 if abs(z1) > 1 else z1 * 0.8
        z2 = z2 * 1.2 if abs(z2) > 1 else z2 * 0.8
    num = np.poly([z1, z2])
    den = np.polymul(np.poly([pr * np.exp(1j * pa), pr * np.exp(-1j * pa)]).real, np.r_[1.0, np.zeros(d)])
    Gz = control.tf(num, den, 1 / FS)
    rng = np.random.default_rng(seed)
    t = np.arange(3000) / FS
    x = sum(rng.normal() * np.sin(2 * math.pi * f * t + rng.uniform(0, 6)) for f in rng.uniform(5, 300, 4))
    res = inv.invert(Gz, x)
    assert res.preview_samples == d
    zl = res.zeros
    assert res.method == ("paper" if zl.all_outside else "stable")
    assert inv.reproduction_error(res) < 1e-9
