"""CAV input shaping (eqs. 9–10) and the amplitude / envelope corrections, against simulated loops."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from controllers.shaping import frequency_response_at, log_derivative_at, phase_angles, shape_cav
from twin.core.errors import ConfigError
from twin.scan.patterns import cav_spiral, clv_spiral

FS = 20_000.0


def _loop(wc_hz: float, zeta: float, pole_hz: float) -> control.TransferFunction:
    wc = 2 * math.pi * wc_hz
    return control.tf([wc**2], [1, 2 * zeta * wc, wc**2]) * control.tf([1], [1 / (2 * math.pi * pole_hz), 1])


def _run(Tz, u):
    """Output of a discrete SISO model from rest (numerator padded to the model order)."""
    b, a = np.asarray(Tz.num[0][0], float), np.asarray(Tz.den[0][0], float)
    b = np.concatenate([np.zeros(len(a) - len(b)), b])
    return signal.lfilter(b, a, u)


def test_sign_convention_lagging_loop_gets_a_lead():
    T = 0.8 * np.exp(-0.3j)
    ax, ay = phase_angles(T, np.exp(-0.1j), 100.0)
    assert ax == pytest.approx(0.3) and ay == pytest.approx(0.1)
    tr = cav_spiral(1.0, 8, 100.0, 5_000.0)
    sh = shape_cav(tr, T, np.exp(-0.1j), method="phase")
    np.testing.assert_allclose(sh.x_um, tr.r_um * np.cos(tr.theta_rad + 0.3), atol=1e-14)
    np.testing.assert_allclose(sh.y_um, tr.r_um * np.sin(tr.theta_rad + 0.1), atol=1e-14)
    sa = shape_cav(tr, T, np.exp(-0.1j), method="phase+amplitude")
    np.testing.assert_allclose(sa.x_um, tr.r_um / 0.8 * np.cos(tr.theta_rad + 0.3), atol=1e-14)
    assert sa.info["gain_x"] == pytest.approx(0.8) and sa.info["alpha_x_deg"] == pytest.approx(math.degrees(0.3))


def test_frequency_response_sources_agree():
    T = _loop(400.0, 0.5, 2000.0)
    w = 2 * math.pi * 90
    ref = complex(T(1j * w))
    assert frequency_response_at(T, w) == pytest.approx(ref)
    assert frequency_response_at(lambda om: complex(T(1j * om)), w) == pytest.approx(ref)
    assert frequency_response_at(ref, w) == ref
    Tz = control.sample_system(T, 1 / FS, method="zoh")
    assert frequency_response_at(Tz, w) == pytest.approx(complex(Tz(np.exp(1j * w / FS))))
    frd = control.frd(T, np.array([w / 2, w, 2 * w]))
    assert frequency_response_at(frd, w) == pytest.approx(ref)
    # group delay of a pure delay of k samples: k / fs
    k = 7
    D = control.tf([1.0], [1.0] + [0.0] * k, 1 / FS)
    assert -log_derivative_at(D, w).real == pytest.approx(k / FS, rel=1e-8)


@pytest.mark.parametrize("bad", [0.0, complex("nan"), "abc", control.tf([[[1]], [[1]]], [[[1, 1]], [[1, 2]]])])
def test_frequency_response_bad(bad):
    with pytest.raises(ConfigError):
        frequency_response_at(bad, 10.0)


def test_frd_without_the_frequency_is_a_clear_error():
    frd = control.frd([1.0, 0.5], [10.0, 100.0])
    with pytest.raises(ConfigError, match="cannot evaluate"):
        frequency_response_at(frd, 50.0)


def test_bad_calls():
    tr = cav_spiral(1.0, 8, 100.0, 5_000.0)
    with pytest.raises(ConfigError, match="method"):
        shape_cav(tr, 1.0, method="magic")
    with pytest.raises(ConfigError, match="CAV"):
        shape_cav(clv_spiral(1.0, 8, 50.0, 5_000.0), 1.0)
    with pytest.raises(ConfigError, match="envelope"):
        shape_cav(tr, 0.9 + 0.1j, method="envelope")


def test_shaping_through_a_simulated_loop():
    """Two different axes (400 / 300 Hz loops), a 100 Hz CAV spiral: each correction removes what it claims.

    * no shaping: lag of angle(T) -> position error ~ 2 r sin(phi/2);
    * phase (paper): the radius is still |T| r (and lags by the group delay);
    * phase + amplitude: the envelope lags by the group delay -> radial error ~ tau_g * rdot;
    * envelope: exact after the transient.
    """
    Tx = control.sample_system(_loop(400.0, 0.5, 2000.0), 1 / FS, method="zoh")
    Ty = control.sample_system(_loop(300.0, 0.6, 2500.0), 1 / FS, method="zoh")
    tr = cav_spiral(1.0, 32, 2 * math.pi * 100, FS)
    steady = (tr.t_s > 0.02) & (tr.t_s < tr.t_total_s)
    rdot = tr.pitch_um * tr.omega_rad_s / (2 * math.pi)
    w = tr.omega_rad_s

    def errors(x_ref, y_ref):
        x, y = _run(Tx, x_ref), _run(Ty, y_ref)
        ex, ey = (x - tr.x_um)[steady], (y - tr.y_um)[steady]
        return np.sqrt(np.mean(ex**2)), np.sqrt(np.mean(ey**2)), x, y

    tx, ty = frequency_response_at(Tx, w), frequency_response_at(Ty, w)
    lx, ly = log_derivative_at(Tx, w), log_derivative_at(Ty, w)  # T'/T
    r = tr.r_um[steady]

    def predicted(env_err):
        """Per-axis rms of a complex envelope error e(t) (output envelope minus r): |e| / sqrt(2)."""
        return np.sqrt(np.mean(np.abs(env_err) ** 2) / 2)

    # first-order envelope theory: input a e^{j theta} -> output (T a + T' a') e^{j theta}
    ex0, ey0, *_ = errors(tr.x_um, tr.y_um)  # no shaping: e = (T - 1) r + T' rdot
    assert ex0 == pytest.approx(predicted((tx - 1) * r + tx * lx * rdot), rel=0.02)
    assert ey0 == pytest.approx(predicted((ty - 1) * r + ty * ly * rdot), rel=0.02)
    # phase only (paper): e = (|T| - 1) r + |T| (T'/T) rdot
    sh = shape_cav(tr, Tx, Ty, method="phase")
    ex1, ey1, *_ = errors(sh.x_um, sh.y_um)
    assert ex1 == pytest.approx(predicted((abs(tx) - 1) * r + abs(tx) * lx * rdot), rel=0.02)
    assert ey1 == pytest.approx(predicted((abs(ty) - 1) * r + abs(ty) * ly * rdot), rel=0.02)
    assert ex1 < 0.5 * ex0 and ey1 < 0.5 * ey0
    # phase + amplitude: e = (T'/T) rdot, mostly the group delay tau_g rdot
    sa = shape_cav(tr, Tx, Ty, method="phase+amplitude")
    ex2, ey2, *_ = errors(sa.x_um, sa.y_um)
    tau_x = -lx.real
    assert ex2 == pytest.approx(abs(lx) * rdot / math.sqrt(2), rel=0.02)
    assert ey2 == pytest.approx(abs(ly) * rdot / math.sqrt(2), rel=0.02)
    assert ex2 < 0.5 * ex1 and ey2 < ey1
    # envelope: exact (to the decay of the start transient)
    se = shape_cav(tr, Tx, Ty, method="envelope")
    ex3, ey3, *_ = errors(se.x_um, se.y_um)
    assert ex3 < 1e-9 and ey3 < 1e-9
    assert se.info["group_delay_x_s"] == pytest.approx(tau_x)


def test_continuous_model_shapes_like_its_exact_discretisation():
    """Shaping from the continuous T and from its ZOH discretisation differ by the ZOH half-sample lag only."""
    T = _loop(400.0, 0.5, 2000.0)
    w = 2 * math.pi * 100
    a_c = phase_angles(T, T, w)[0]
    a_d = phase_angles(control.sample_system(T, 1 / FS, method="zoh"), T, w)[0]
    assert a_d - a_c == pytest.approx(w / (2 * FS), rel=0.02)


@settings(max_examples=25, deadline=None)
@given(gain=st.floats(0.3, 3.0), k=st.integers(0, 20), f_hz=st.floats(5.0, 400.0), curves=st.integers(4, 40))
def test_pure_delay_property(gain, k, f_hz, curves):
    """Through y[n] = g u[n-k]: phase+amplitude leaves exactly rdot k/fs of radius error, envelope none."""
    D = control.tf([gain], [1.0] + [0.0] * k, 1 / FS)
    tr = cav_spiral(0.5, curves, 2 * math.pi * f_hz, FS)
    run = np.arange(len(tr)) >= k
    run &= tr.t_s < tr.t_total_s
    rdot = tr.pitch_um * f_hz
    sa = shape_cav(tr, D, method="phase+amplitude")
    ya = np.concatenate([np.zeros(k), gain * sa.x_um[: len(tr) - k]])
    yb = np.concatenate([np.zeros(k), gain * sa.y_um[: len(tr) - k]])
    r_out = np.hypot(ya, yb)
    np.testing.assert_allclose((tr.r_um - r_out)[run], rdot * k / FS, atol=1e-9)
    lit = run & (r_out > 1e-6)
    dphi = np.angle(np.exp(1j * (np.arctan2(yb, ya) - np.arctan2(tr.y_um, tr.x_um))))
    np.testing.assert_allclose(dphi[lit], 0.0, atol=1e-6)
    se = shape_cav(tr, D, method="envelope")
    ye = np.concatenate([np.zeros(k), gain * se.x_um[: len(tr) - k]])
    np.testing.assert_allclose(ye[run], tr.x_um[run], atol=1e-9)
