"""PPF + integral design on the paper's reference models (the design part of the tracking acceptance)."""

from __future__ import annotations

import copy
import json
import math
import warnings

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.design import DesignSpec, analyse_axis, bandwidth_hz, closed_loop_ss, design, design_axis, margins
from controllers.integral import IntegratorConfig
from controllers.loops import AxisLoopConfig, LoopConfig
from controllers.ppf import PPFConfig, ppf_discrete_coeffs
from twin.core.errors import ConfigError
from twin.model.lti import AxisPlant, spectral_radius
from twin.model.reference import reference_axis, reference_margins_db

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)

FS = 20_000.0


@pytest.fixture(scope="module")
def designed():
    loop, reps = design()
    return loop, reps


@pytest.fixture(scope="module")
def plants():
    return {ax: AxisPlant.from_reference(ax, FS).discrete(FS) for ax in ("x", "y")}


def test_undamped_integrator_gain_margin_matches_paper_and_closed_form(designed):
    _, reps = designed
    paper = reference_margins_db()
    for ax, nominal in (("x", 30.0), ("y", 36.0)):
        gm = reps[ax].gm_undamped_db
        assert abs(gm - nominal) <= 2.0, (ax, gm)
        assert abs(gm - paper[ax]) <= 1.0, (ax, gm, paper[ax])
        # lightly damped mode: GM of K_I = 1 is ~ 20 log10(2 zeta wn)
        ref = reference_axis(ax)
        assert abs(gm - 20 * math.log10(2 * ref.zeta * ref.wn_rad_s)) < 1.0


def test_ppf_raises_integral_gain_by_more_than_tenfold(designed):
    _, reps = designed
    for ax in ("x", "y"):
        r = reps[ax]
        assert r.ki >= 10 * r.ki_undamped_design, (ax, r.ki, r.ki_undamped_design)
        assert r.ki >= 10 * r.ki_limit_undamped  # even against the undamped stability limit
        assert r.ki_limit_damped >= 10 * r.ki_limit_undamped
        # the undamped design (GM >= 6 dB) is bounded by the undamped limit minus 6 dB
        assert r.ki_undamped_design <= r.ki_limit_undamped / 10 ** (6 / 20) * 1.001


def test_resonant_peak_reduced_by_30_db(designed):
    _, reps = designed
    for ax in ("x", "y"):
        r = reps[ax]
        assert r.peak_reduction_db >= 30.0, (ax, r.peak_reduction_db)
        assert r.peak_open_db > 30.0  # the lightly damped mode: 1/(2 zeta) ~ 41 dB (x), 35 dB (y)
        assert abs(r.peak_open_db - 20 * math.log10(1 / (2 * reference_axis(ax).zeta))) < 0.5
        assert r.ppf_dc_loop_gain < 1.0  # PPF DC stability condition


def test_bandwidth_and_margins(designed):
    _, reps = designed
    for ax in ("x", "y"):
        r = reps[ax]
        assert r.stable and r.spectral_radius < 1
        assert r.bandwidth_hz >= 350.0, (ax, r.bandwidth_hz)
        assert r.gm_db >= 6.0 - 1e-6 and r.pm_deg >= 45.0 - 1e-6, (ax, r.gm_db, r.pm_deg)
        # the design sits on the margin boundary (otherwise K_I could go higher)
        assert min(r.gm_db - 6.0, r.pm_deg - 45.0) < 0.05


def test_margins_agree_with_python_control_and_eigenvalues(designed, plants):
    loop, reps = designed
    fs = FS
    for ax in ("x", "y"):
        a = loop.axis(ax)
        r = reps[ax]
        b, aa = ppf_discrete_coeffs(a.ppf, fs)
        Kz = control.tf(b, aa, dt=1 / fs)
        Iz = control.tf([a.integrator.ki_per_s / fs, 0], [1, -1], dt=1 / fs)
        L = Iz * control.feedback(control.tf(plants[ax]), Kz, sign=+1)
        with warnings.catch_warnings():  # python-control may fall back to its FRD method here
            warnings.simplefilter("ignore")
            gm, pm, wcg, wcp = control.margin(L)
        assert abs(20 * math.log10(gm) - r.gm_db) < 0.05
        assert abs(pm - r.pm_deg) < 0.2
        # the gain margin is where the discrete closed loop really goes unstable
        k_crit = a.integrator.ki_per_s * 10 ** (r.gm_db / 20)
        for fac, stable in ((0.98, True), (1.02, False)):
            b2 = copy.deepcopy(a)
            b2.integrator.ki_per_s = k_crit * fac
            rho = spectral_radius(closed_loop_ss(plants[ax], b2, fs))
            assert (rho < 1) == stable, (ax, fac, rho)


def test_defaults_are_this_projects_design(designed):
    """LoopConfig's defaults are the (rounded) output of the design routine."""
    loop, _ = designed
    d = LoopConfig()
    for ax in ("x", "y"):
        got, want = d.axis(ax), loop.axis(ax)
        assert got.integrator.ki_per_s == pytest.approx(want.integrator.ki_per_s, rel=0.01)
        assert got.ppf.gamma == pytest.approx(want.ppf.gamma, rel=0.01)
        assert got.ppf.omega_f_rad_s == pytest.approx(want.ppf.omega_f_rad_s, rel=0.01)
        assert got.ppf.zeta_f == pytest.approx(want.ppf.zeta_f, rel=0.01)
        r = analyse_axis(AxisPlant.from_reference(ax, FS).discrete(FS), got, ax)
        assert r.gm_db >= 5.95 and r.pm_deg >= 44.8 and r.bandwidth_hz >= 350


def test_unstable_design_is_refused_unless_forced(plants):
    bad = AxisLoopConfig(ppf=PPFConfig(), integrator=IntegratorConfig(ki_per_s=5000.0))
    with pytest.raises(ConfigError, match="unstable"):
        analyse_axis(plants["x"], bad, "x")
    rep = analyse_axis(plants["x"], bad, "x", force=True)
    assert not rep.stable and rep.spectral_radius > 1
    # PPF alone past its DC condition K(0)G(0) >= 1 destabilises the inner loop
    w = 2 * math.pi * 800
    ppf = PPFConfig(gamma=1.2 * w * w, omega_f_rad_s=w, zeta_f=0.5)
    with pytest.raises(ConfigError):
        analyse_axis(plants["x"], AxisLoopConfig(ppf=ppf, integrator=IntegratorConfig(10.0)), "x")


def test_bandwidth_is_the_first_minus_3db_crossing():
    f = np.linspace(1, 1000, 10_000)
    mag = np.where((f > 300) & (f < 400), 0.6, 1.0)  # a dip below -3 dB, then recovery
    mag = mag * np.where(f > 700, 0.3, 1.0)
    assert 299 < bandwidth_hz(mag.astype(complex), f) < 301
    mag2 = np.where((f > 300) & (f < 400), 0.72, 1.0) * np.where(f > 700, 0.3, 1.0)  # just above -3 dB
    assert 699 < bandwidth_hz(mag2.astype(complex), f) < 701


def test_margins_of_a_known_loop():
    # L = k / (s (s + 1)) sampled finely: PM from closed form, GM infinite (continuous)
    f = np.logspace(-3, 2, 20000)
    s = 2j * np.pi * f
    k = 1.0
    L = k / (s * (s + 1))
    m = margins(L, f)
    wc = math.sqrt((math.sqrt(5) - 1) / 2)  # |L| = 1
    assert m["pm_deg"] == pytest.approx(180 - 90 - math.degrees(math.atan(wc)), abs=0.01)
    assert math.isinf(m["gm_db"])


@settings(max_examples=4, deadline=None)
@given(f_n=st.floats(540.0, 620.0), zeta=st.floats(0.003, 0.012), delay_us=st.floats(30.0, 110.0))
def test_design_meets_the_spec_on_other_plants(f_n, zeta, delay_us):
    plant = AxisPlant(f_n, zeta, 1.0, 10_000.0, delay_us * 1e-6)
    d = design_axis(plant, "x", DesignSpec())
    r = d.report
    assert r.stable
    assert r.gm_db >= 6.0 - 1e-6 and r.pm_deg >= 45.0 - 1e-6
    assert r.ppf_dc_loop_gain < 1.0
    assert r.ki > r.ki_undamped_design
    json.dumps(r.to_dict())  # serialisable
