"""The run-time discrete controller: one state, three equivalent forms (step, block, state space)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.design import loop_response
from controllers.discrete import DiscreteController
from controllers.integral import integrator_discrete_coeffs
from controllers.loops import ControllerSection, LoopConfig
from controllers.ppf import PPFConfig, ppf_discrete_coeffs, ppf_tf
from twin.core import config as tconfig
from twin.core.errors import ConfigError
from twin.model.lti import simulate

FS = 20_000.0


def _signals(n, seed):
    rng = np.random.default_rng(seed)
    ref = np.cumsum(rng.normal(0, 0.05, (n, 2)), axis=0)
    meas = ref + rng.normal(0, 0.02, (n, 2))
    return ref, meas


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(1, 300),
    mode=st.sampled_from(["closed", "open"]),
    method=st.sampled_from(["backward", "tustin"]),
)
def test_step_loop_equals_block_simulate(seed, n, mode, method):
    ref, meas = _signals(n, seed)
    a = DiscreteController(LoopConfig(mode=mode, integrator_method=method), FS)
    b = DiscreteController(LoopConfig(mode=mode, integrator_method=method), FS)
    u_step = np.array([a.step(ref[k], meas[k]) for k in range(n)])
    u_blk = b.simulate(ref, meas)
    np.testing.assert_allclose(u_step, u_blk, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(a.state, b.state, rtol=1e-10, atol=1e-10)


def test_state_space_form_matches_step():
    ref, meas = _signals(500, 3)
    c = DiscreteController(fs_hz=FS)
    c.reset(np.array([[0.1, 0.2, -0.3], [0.05, -0.1, 0.2]]))
    x0 = c.state.ravel().copy()
    u_step = np.array([c.step(ref[k], meas[k]) for k in range(len(ref))])
    Y, xend = simulate(DiscreteController(fs_hz=FS).ss(), np.hstack([ref, meas]), x0)
    np.testing.assert_allclose(Y, u_step, atol=1e-11)
    np.testing.assert_allclose(xend, c.state.ravel(), atol=1e-11)


def test_deterministic():
    ref, meas = _signals(200, 7)
    u1 = DiscreteController(fs_hz=FS).simulate(ref, meas)
    u2 = DiscreteController(fs_hz=FS).simulate(ref, meas)
    assert np.array_equal(u1, u2)


def test_integrator_ramps_by_ki_T_per_tick():
    loop = LoopConfig()
    loop.x.ppf.gamma = 0.0
    loop.y.ppf.gamma = 0.0
    c = DiscreteController(loop, FS)
    e = np.array([0.5, -0.25])
    u = np.array([c.step(e, np.zeros(2)) for _ in range(10)])
    ki = np.array([loop.x.integrator.ki_per_s, loop.y.integrator.ki_per_s])
    np.testing.assert_allclose(np.diff(u, axis=0), np.tile(ki * e / FS, (9, 1)), rtol=1e-12)
    np.testing.assert_allclose(u[0], ki * e / FS, rtol=1e-12)  # backward Euler: e_k acts at tick k


def test_tustin_ppf_is_prewarped_at_omega_f():
    cfg = PPFConfig()
    b, a = ppf_discrete_coeffs(cfg, FS)
    w = cfg.omega_f_rad_s
    z = np.exp(-1j * w / FS)
    Kd = np.polyval(b[::-1], z) / np.polyval(a[::-1], z)
    Kc = complex(ppf_tf(cfg)(1j * w))
    assert abs(Kd - Kc) / abs(Kc) < 1e-9  # exact at the pre-warp frequency
    assert math.degrees(np.angle(Kd)) == pytest.approx(-90.0, abs=1e-6)
    assert b.sum() / a.sum() == pytest.approx(cfg.dc_gain_v_per_um, rel=1e-12)  # DC preserved


def test_open_mode_is_feedforward():
    loop = LoopConfig(mode="open")
    loop.x.feedforward_v_per_um = 2.0
    c = DiscreteController(loop, FS)
    u = c.step(np.array([1.5, -1.0]), np.array([100.0, 100.0]))
    np.testing.assert_allclose(u, [3.0, -1.0])
    assert np.all(c.state == 0)


def test_reset_steady_holds_position_without_transient():
    c = DiscreteController(fs_hz=FS)
    p = np.array([6.0, -2.0])
    u_hold = np.array([6.1, -1.9])
    c.reset_steady(p, u_hold)
    s0 = c.state.copy()
    for _ in range(50):
        u = c.step(p, p)
        np.testing.assert_allclose(u, u_hold, rtol=1e-12)
    np.testing.assert_allclose(c.state, s0, rtol=1e-12, atol=1e-12)


def test_loop_response_uses_the_same_filters_as_the_run_time_controller():
    """The design's K(z) and I(z) are what the controller runs (checked on a sinusoid)."""
    loop = LoopConfig()
    c = DiscreteController(loop, FS)
    f0 = 500.0
    n = 20_000
    k = np.arange(n)
    y = np.sin(2 * np.pi * f0 * k / FS)
    u = c.simulate(np.zeros((n, 2)), np.column_stack([y, y]))[:, 0]
    # u = -I y + K y  (r = 0): compare steady-state amplitude/phase with the design's K - I
    lr = loop_response(np.ones(1, complex), np.array([f0]), loop.x.ppf, loop.x.integrator.ki_per_s, FS)
    H = lr.K[0] - loop.x.integrator.ki_per_s * lr.I1[0]
    tail = slice(n // 2, n)
    basis = np.column_stack([np.sin(2 * np.pi * f0 * k[tail] / FS), np.cos(2 * np.pi * f0 * k[tail] / FS)])
    coef, *_ = np.linalg.lstsq(basis, u[tail] - u[tail].mean(), rcond=None)
    got = complex(coef[0], coef[1])  # u = Re(H) sin + Im(H) cos
    assert abs(got - H) / abs(H) < 1e-6


def test_bad_parameters_raise_config_error():
    with pytest.raises(ConfigError, match="controller.mode"):
        DiscreteController(LoopConfig(mode="fast"), FS)
    loop = LoopConfig()
    loop.x.integrator.ki_per_s = -1.0
    with pytest.raises(ConfigError, match="ki_per_s"):
        DiscreteController(loop, FS)
    loop = LoopConfig()
    loop.y.ppf.omega_f_rad_s = 2 * np.pi * 12_000
    with pytest.raises(ConfigError, match="Nyquist"):
        DiscreteController(loop, FS)
    with pytest.raises(ConfigError):
        integrator_discrete_coeffs(1.0, FS, "euler")
    c = DiscreteController(fs_hz=FS)
    with pytest.raises(ConfigError):
        c.simulate(np.zeros((5, 3)), np.zeros((5, 3)))
    with pytest.raises(ConfigError):
        c.reset(np.zeros(3))


def test_settings_accept_overrides_with_units_and_provenance():
    s = tconfig.apply_overrides(
        ControllerSection(), {"controller.x.integrator.ki_per_s": 500.0, "controller.mode": "open"}
    )
    assert s.controller.x.integrator.ki_per_s == 500.0 and s.controller.mode == "open"
    rows = {r["name"]: r for r in tconfig.describe(ControllerSection())}
    r = rows["controller.x.ppf.gamma"]
    assert r["unit"] and "design" in r["provenance"] and r["confidence"] == "choice"
    with pytest.raises(ConfigError):
        tconfig.apply_overrides(ControllerSection(), {"controller.x.integrator.ki_per_s": -3.0})
