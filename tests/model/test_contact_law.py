"""The tip-sample contact law: Hertz's numbers, MuJoCo's soft contact measured against them, and the
Hertz-shaped impedance (contact.law = "hertz") measured in MuJoCo."""

from __future__ import annotations

import numpy as np
import pytest

from twin.core.config import apply_overrides
from twin.core.errors import ConfigError
from twin.core.parameters import ContactConfig, StageConfig
from twin.model.contact import (
    fitted_exponent,
    hertz_force_nN,
    hertz_indentation_nm,
    hertz_solimp,
    hertz_stiffness_n_per_m,
    measure_force_indentation,
    reduced_modulus_gpa,
    static_force_nN,
)
from twin.model.stage import Stage

#: forces over the Hertz fit's default range (contact.hertz_min_nN-hertz_max_nN)
FORCES = np.geomspace(ContactConfig().hertz_min_nN, ContactConfig().hertz_max_nN, 10)
#: the contact law alone, without the default's ambient-air adhesion (its pull would add to the measured force)
DRY = {"contact.surface_energy_j_per_m2": 0.0}


@pytest.fixture(scope="module")
def measured():
    out = {}
    for law in ("soft", "hertz"):
        cfg = apply_overrides(StageConfig(), {"contact.law": law, **DRY})
        st = Stage(cfg, scene="lever")
        out[law] = (cfg, st, *measure_force_indentation(st, FORCES))
    return out


def test_hertz_numbers():
    c = ContactConfig()
    assert reduced_modulus_gpa(c) == pytest.approx(51.7, abs=0.1)  # Si (Hill) on SiO2
    assert hertz_indentation_nm(4.0, 30.0, c) == pytest.approx(0.048, abs=0.001)
    assert hertz_stiffness_n_per_m(4.0, 30.0, c) == pytest.approx(124.0, abs=1.0)
    d = np.geomspace(0.001, 1.0, 7)
    assert np.allclose(hertz_indentation_nm(hertz_force_nN(d, 30.0, c), 30.0, c), d, rtol=1e-12)


def test_static_relation_is_what_mujoco_does(measured):
    """The design's reading of MuJoCo's soft constraint (F = m d^2 r / ((1 - d) dmax^2 tau^2 zeta^2)) against
    MuJoCo's own rest penetrations, for the soft law: within 1 %."""
    cfg, st, f, d = measured["soft"]
    model = static_force_nN(
        d * 1e-3, [0.9, 0.95, 0.001, 0.5, 2.0], cfg.physics.contact_timeconst_us * 1e-3, 1.0, st.lever_mass_ug
    )
    np.testing.assert_allclose(model, f, rtol=0.01)


def test_soft_law_is_nearly_linear(measured):
    _, _, f, d = measured["soft"]
    assert 1.0 <= fitted_exponent(f, d) <= 1.1
    k4 = 4.0 / np.interp(4.0, f, d)  # secant stiffness at the preload (N/m = nN/nm)
    assert 60 < k4 < 75


def test_hertz_law_follows_hertz_in_mujoco(measured):
    cfg, _, f, d = measured["hertz"]
    assert fitted_exponent(f, d) == pytest.approx(1.5, abs=0.1)
    ratio = f / hertz_force_nN(d, cfg.tip.radius_nm, cfg.contact)
    # the fit holds its model of MuJoCo within 15 % over the default 0.5-60 nN (MAX_FIT_ERROR; 14.4 %); MuJoCo's own
    # rest at the smallest force adds ~5 %: measured 1.20x at 0.5 nN, 0.82x at 60 nN, within 8 % in between
    assert np.all(np.abs(ratio - 1) < 0.25)
    assert np.all(np.abs(ratio[f >= 1.0] - 1) < 0.2)
    assert np.interp(4.0, f, d) == pytest.approx(hertz_indentation_nm(4.0, 30.0, cfg.contact), rel=0.1)


def test_impossible_hertz_range_is_refused():
    c = ContactConfig(law="hertz", hertz_min_nN=0.01, hertz_max_nN=5000.0)
    with pytest.raises(ConfigError, match="narrow the range"):
        hertz_solimp(c, 30.0, 0.03, 0.001)
    with pytest.raises(ConfigError, match="contact.hertz_max_nN"):
        ContactConfig(hertz_min_nN=5.0, hertz_max_nN=8.0).validate()
    with pytest.raises(ConfigError, match="contact.law"):
        ContactConfig(law="jkr").validate()


@pytest.mark.parametrize("law", ["soft", "hertz"])
@pytest.mark.parametrize("e", [0.3, 0.6, 0.9])
def test_restitution_of_a_single_impact(law, e):
    """contact.restitution sets the damping ratio so that one impact at the calibration speed (the lever
    falling its preload, 2.3 mm/s) rebounds with that ratio: within 5 % (measured in MuJoCo)."""
    from twin.model.contact import impact_speed_um_s, measure_restitution

    import warnings

    cfg = apply_overrides(StageConfig(), {"contact.law": law, "contact.restitution": e})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the rest chatter of some e (tested below)
        st = Stage(cfg, scene="lever")
    assert impact_speed_um_s(st) == pytest.approx(2310.0, rel=0.01)
    assert measure_restitution(st) == pytest.approx(e, rel=0.05)


def test_static_law_is_unchanged_by_the_damping():
    """tau x zeta is kept, so where the contact comes to rest its indentation at 4 nN is the same."""
    f, d = measure_force_indentation(
        Stage(apply_overrides(StageConfig(), {"contact.restitution": 0.3}), scene="lever"), [4.0]
    )
    f0, d0 = measure_force_indentation(Stage(StageConfig(), scene="lever"), [4.0])
    assert d[0] == pytest.approx(d0[0], rel=1e-3)


def test_underdamped_contact_chatter_is_measured_and_warned():
    """At 1 µs steps an underdamped contact can hold a limit cycle at rest (measured: 0.39 nm p-p at e = 0.9);
    the stage warns. At e = 0.3 the tip comes to rest."""
    from twin.model.contact import rest_chatter_nm

    # a configuration of its own (the calibration and its warning happen once per configuration)
    with pytest.warns(RuntimeWarning, match="chatters by"):
        st = Stage(
            apply_overrides(StageConfig(), {"contact.restitution": 0.9, "lever.zeta": 0.0101, **DRY}), scene="lever"
        )
    assert rest_chatter_nm(st) > 0.1
    assert (
        rest_chatter_nm(Stage(apply_overrides(StageConfig(), {"contact.restitution": 0.3, **DRY}), scene="lever"))
        < 1e-6
    )


def test_a_tip_dropped_on_a_top_that_bounces_for_ever_is_warned():
    """With air's adhesion, e = 0.95 at 0.5 µs steps: a tip let go 0.9 nm above a top bounces at ~1.9 nm p-p
    for ever (a limit cycle of the step); at 0.25 µs it comes to rest on both faces."""
    from twin.model.contact import rest_chatter_nm

    # a configuration of its own (the calibration and its warning happen once per configuration)
    own = {"contact.restitution": 0.95, "physics.contact_dt_us": 0.5, "lever.zeta": 0.0099}
    with pytest.warns(RuntimeWarning, match="chatters by"):
        st = Stage(apply_overrides(StageConfig(), own), scene="lever")
    assert rest_chatter_nm(st) > 1.0
    fine = {"contact.restitution": 0.95, "physics.contact_dt_us": 0.25}
    assert rest_chatter_nm(Stage(apply_overrides(StageConfig(), fine), scene="lever")) < 1e-6


def test_critically_damped_contact_does_not_rebound():
    from twin.model.contact import measure_restitution

    assert measure_restitution(Stage(StageConfig(), scene="lever")) == 0.0


def test_unreachable_restitution_is_refused():
    cfg = apply_overrides(StageConfig(), {"contact.restitution": 0.97})
    with pytest.raises(
        ConfigError,
        match=r"contact.restitution = 0.97 is outside what the contact reaches at physics.contact_dt_us = 1 µs: 0 to 0.9",
    ):
        Stage(cfg, scene="lever")


@pytest.mark.parametrize("gamma", [0.03, 0.072])
def test_pull_off_is_dmt(gamma):
    """Approach, rest, retract: the tip leaves the floor at 4 pi R gamma (within 5 %; dry N2 and a water meniscus)."""
    from twin.model.contact import measure_pull_off

    st = Stage(apply_overrides(StageConfig(), {"contact.surface_energy_j_per_m2": gamma}), scene="lever")
    dmt = 4 * np.pi * 30.0 * gamma
    assert st.pull_off_dmt_nN == pytest.approx(dmt)
    assert measure_pull_off(st) == pytest.approx(dmt, rel=0.05)


def test_no_adhesion_no_pull_off():
    from twin.model.contact import measure_pull_off

    assert abs(measure_pull_off(Stage(apply_overrides(StageConfig(), DRY), scene="lever"))) < 0.05  # nN


def test_impedance_reading_is_mujocos_own(measured):
    """The design's copy of MuJoCo's impedance sigmoid and reference stiffness against what MuJoCo itself
    reports for the resting contact (MjData.efc_KBIP: stiffness without d, damping, impedance): to 1e-9."""
    import mujoco

    from twin.model.contact import impedance

    _, st, _, _ = measured["hertz"]
    measure_force_indentation(st, [4.0])
    mujoco.mj_forward(st.model, st.data)
    d = st.data
    assert d.nefc == 1
    k, _, imp, _ = d.efc_KBIP[0]
    solimp = st.model.geom_solimp[st.model.geom_contype > 0][0]
    tau, zeta = st.model.geom_solref[st.model.geom_contype > 0][0]
    assert imp == pytest.approx(float(impedance(-d.efc_pos[0], solimp)), rel=1e-9)
    assert k == pytest.approx(1.0 / (solimp[1] ** 2 * tau**2 * zeta**2), rel=1e-9)
