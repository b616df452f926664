"""The twin against the paper's identified transfer functions.

Everything here is measured by running the MuJoCo plant and the sensor chain with a
multisine; nothing is read back from the XML.
"""

from __future__ import annotations

import numpy as np
import pytest

from twin.ident.stage_frf import fit_mode, integrator_gain_margin_db
from twin.model.reference import reference_axis

pytestmark = pytest.mark.smoke  # also run on the oldest allowed dependency set (CI)


def _dev(F, axis):
    ref = reference_axis(axis)
    f = F.f_hz
    H = F.direct(axis)
    G = np.asarray(ref.tf()(2j * np.pi * f))
    return f, H, 20 * np.log10(np.abs(H) / np.abs(G)), np.degrees(np.angle(H / G)), ref


@pytest.mark.parametrize("axis", ["x", "y"])
def test_resonance_and_damping_match_reference(scanner_frf, axis):
    f, H, *_, ref = _dev(scanner_frf, axis)
    fit = fit_mode(f, H, ref.f_n_hz)
    assert abs(fit.f_n_hz / ref.f_n_hz - 1) < 0.005
    assert abs(fit.zeta / ref.zeta - 1) < 0.15
    # the delay the twin's chain produces is the one the reference NMP numerator encodes
    assert abs(fit.delay_s / ref.delay_s - 1) < 0.10


@pytest.mark.parametrize("axis", ["x", "y"])
def test_phase_within_10_deg_over_10hz_2khz(scanner_frf, axis):
    f, H, dmag, dph, ref = _dev(scanner_frf, axis)
    near = np.abs(f - ref.f_n_hz) <= 0.05 * ref.f_n_hz
    assert np.max(np.abs(dph[~near])) < 10.0
    assert np.max(np.abs(dph[near])) < 20.0
    assert np.max(np.abs(dmag[near])) < 3.0


@pytest.mark.parametrize("axis", ["x", "y"])
def test_magnitude_within_1db_where_the_reference_numerator_models_a_delay(scanner_frf, axis):
    """|G_twin / G_ref| within 1 dB from 10 Hz to 1 kHz.

    Above ~1.1 kHz (x) / ~1.4 kHz (y) the reference numerator b2 s^2 + b1 s + b0 - the
    2nd-order Taylor series of exp(-s tau) that the paper's fit used for the sensor and
    sampling delay - rises as sqrt(1 + (w tau)^4 / 4) while a real delay has unit gain.
    The twin has a real delay, so there the twin must match the reference *mode* times
    that exact delay instead, within 1 dB over the whole 10 Hz - 2 kHz band.
    """
    f, H, dmag, dph, ref = _dev(scanner_frf, axis)
    near = np.abs(f - ref.f_n_hz) <= 0.05 * ref.f_n_hz
    band = (f <= 1000) & ~near
    assert np.max(np.abs(dmag[band])) < 1.0
    s = 2j * np.pi * f
    wn = ref.wn_rad_s
    mode_delay = wn**2 / (s**2 + 2 * ref.zeta * wn * s + wn**2) * np.exp(-s * ref.delay_s)
    d2 = 20 * np.log10(np.abs(H) / np.abs(mode_delay))
    assert np.max(np.abs(d2[~near])) < 1.0
    # and the reference numerator's own excess gain explains the deviation at 2 kHz
    w = 2 * np.pi * 2000
    excess_db = 20 * np.log10(abs(np.polyval([ref.b2, ref.b1, wn**2], 1j * w)) / wn**2)
    assert abs(-dmag[np.argmin(np.abs(f - 2000))] - excess_db) < 1.0


@pytest.mark.parametrize("axis", ["x", "y"])
def test_dc_gain_is_0db(scanner_frf, axis):
    H = scanner_frf.direct(axis)
    assert abs(20 * np.log10(abs(H[0]))) < 0.1  # 10 Hz line


@pytest.mark.parametrize("axis", ["x", "y"])
def test_cross_coupling_minus_30db_below_100hz(scanner_frf, axis):
    f = scanner_frf.f_hz
    c = 20 * np.log10(np.abs(scanner_frf.cross(axis)[f <= 100]))
    assert np.all(np.abs(c + 30.0) < 2.0)


@pytest.mark.parametrize("axis,expected_db", [("x", 30.0), ("y", 36.0)])
def test_unity_integrator_gain_margin(scanner_frf, axis, expected_db):
    """Paper: K_I < 32 (x) and < 64 (y) on the undamped plant, i.e. ~30 and ~36 dB."""
    gm, fc = integrator_gain_margin_db(scanner_frf.f_hz, scanner_frf.direct(axis))
    assert abs(gm - expected_db) < 2.0
    assert 0.97 < fc / reference_axis(axis).f_n_hz < 1.0  # just below the resonance
