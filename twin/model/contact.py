"""Tip-sample contact laws: Hertz's, and MuJoCo's soft contact shaped to follow it.

**Hertz** (Johnson, *Contact Mechanics*, 1985): a sphere of radius R pressed into a flat by a
force F indents it by delta, with F = 4/3 E* sqrt(R) delta^1.5 and 1/E* = (1 - nu_tip^2)/E_tip
+ (1 - nu_sample^2)/E_sample (``contact.*`` in :class:`twin.core.parameters.ContactConfig`).
For the twin's Si tip (R = 30 nm) on SiO2: E* = 51.7 GPa, 0.048 nm at 4 nN, 124 N/m of contact
stiffness there.

**MuJoCo's contact** is a soft constraint (MuJoCo's documentation, *Computation*: solver
parameters): with impedance d(r) at penetration r (``solimp``) and the reference spring of
``solref = (timeconst, dampratio)``, the constrained acceleration obeys
a1 + d (b v + k r) = (1 - d) a0, with b = 2 / (d_max tau) and k = d / (d_max^2 tau^2 zeta^2).
At rest (a1 = v = 0) under a force F (a0 = F / m, m the lever's mass) the penetration is
therefore F = m d^2 r / ((1 - d) d_max^2 tau^2 zeta^2): not a spring of its own, but one set by
the impedance curve, the time constant and the mass it holds. MuJoCo's default impedance
(0.9 -> 0.95 over 1 nm) keeps d nearly constant over the sub-nm penetrations here, so the
twin's ``soft`` law is nearly linear: 68 N/m, a fitted exponent of 1.04
(:func:`measure_force_indentation`). The ``hertz`` law (:func:`hertz_solimp`) keeps the time
constant at 2 physics steps (the stiffest reference dynamics MuJoCo allows, damping ratio 1) and
fits the impedance curve so that the static force follows Hertz; the result is measured in
MuJoCo, never taken from the formula alone (``tests/model/test_contact_law.py``).

Units: forces nN, indentations nm, moduli GPa, stiffness N/m; MuJoCo lengths µm inside.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from twin.core.errors import ConfigError

#: the largest relative force error the Hertz fit accepts over its range: MuJoCo's sigmoid
#: cannot make 1 - d fall as delta^-1/2 exactly; over the default 0.5-60 nN its model stays within
#: 14.4 % (11.5 % over 0.5-40 nN; not within 15 % up to 80 nN); MuJoCo measures exponent 1.46
MAX_FIT_ERROR = 0.15
#: seeded random restarts of the fit
RESTARTS = 24


def dmt_pull_off_nN(radius_nm: float, surface_energy_j_per_m2: float) -> float:
    """DMT's pull-off force 4 pi R gamma (nN) of a sphere of radius ``radius_nm`` (nm): with R in nm
    and gamma in J/m^2 the unit factors cancel (Derjaguin, Muller & Toporov, 1975).

    Parameters
    ----------
    radius_nm : float
        The apex radius (nm).
    surface_energy_j_per_m2 : float
        gamma (J/m^2; 0: no adhesion).
    """
    return 4 * math.pi * float(radius_nm) * float(surface_energy_j_per_m2)


def reduced_modulus_gpa(contact) -> float:
    """E* (GPa) of the tip-sample pair.

    Parameters
    ----------
    contact : twin.core.parameters.ContactConfig
        The materials.
    """
    c = contact
    return 1.0 / ((1 - c.tip_poisson**2) / c.tip_youngs_gpa + (1 - c.sample_poisson**2) / c.sample_youngs_gpa)


def hertz_force_nN(delta_nm, radius_nm: float, contact) -> np.ndarray:
    """Hertz's force (nN) at indentation ``delta_nm`` (nm) of a sphere of radius ``radius_nm`` (nm).

    With E* in GPa and lengths in nm the unit factors cancel: F[nN] = 4/3 E*[GPa] sqrt(R[nm]) delta[nm]^1.5.

    Parameters
    ----------
    delta_nm : array_like
        Indentation (nm, >= 0).
    radius_nm : float
        Tip radius (nm).
    contact : twin.core.parameters.ContactConfig
        The materials.
    """
    d = np.clip(np.asarray(delta_nm, dtype=float), 0.0, None)
    return 4.0 / 3.0 * reduced_modulus_gpa(contact) * math.sqrt(radius_nm) * d**1.5


def hertz_indentation_nm(force_nN, radius_nm: float, contact) -> np.ndarray:
    """The indentation (nm) at which Hertz's force is ``force_nN``.

    Parameters
    ----------
    force_nN : array_like
        Force (nN, >= 0).
    radius_nm : float
        Tip radius (nm).
    contact : twin.core.parameters.ContactConfig
        The materials.
    """
    f = np.clip(np.asarray(force_nN, dtype=float), 0.0, None)
    return (3.0 * f / (4.0 * reduced_modulus_gpa(contact) * math.sqrt(radius_nm))) ** (2.0 / 3.0)


def hertz_stiffness_n_per_m(force_nN, radius_nm: float, contact) -> np.ndarray:
    """Hertz's contact stiffness dF/d(delta) = 2 E* a (N/m) at force ``force_nN``, a = sqrt(R delta).

    Parameters
    ----------
    force_nN : array_like
        Force (nN).
    radius_nm : float
        Tip radius (nm).
    contact : twin.core.parameters.ContactConfig
        The materials.
    """
    delta = hertz_indentation_nm(force_nN, radius_nm, contact)
    return 2.0 * reduced_modulus_gpa(contact) * np.sqrt(radius_nm * delta)


def impedance(r_um, solimp) -> np.ndarray:
    """MuJoCo's impedance d(r) of ``solimp = (dmin, dmax, width, midpoint, power)`` at penetration ``r_um``
    (µm): the polynomial sigmoid of MuJoCo's documentation (*Computation*, solver parameters).

    Parameters
    ----------
    r_um : array_like
        Penetration (µm, >= 0).
    solimp : sequence of 5 floats
        The impedance parameters.
    """
    dmin, dmax, width, mid, p = (float(v) for v in solimp)
    x = np.clip(np.asarray(r_um, dtype=float) / width, 0.0, 1.0)
    if p == 1:
        y = x
    else:
        y = np.where(x <= mid, x**p / mid ** (p - 1), 1 - (1 - x) ** p / (1 - mid) ** (p - 1))
    return dmin + y * (dmax - dmin)


def static_force_nN(r_um, solimp, timeconst_ms: float, dampratio: float, mass_ug: float) -> np.ndarray:
    """The force (nN) that holds MuJoCo's soft contact at penetration ``r_um`` at rest:
    m d^2 r / ((1 - d) d_max^2 tau^2 zeta^2) (module docstring). :func:`measure_force_indentation`
    measures it in MuJoCo itself.

    Parameters
    ----------
    r_um : array_like
        Penetration (µm).
    solimp : sequence of 5 floats
        The impedance parameters.
    timeconst_ms, dampratio : float
        ``solref`` (MuJoCo time: ms).
    mass_ug : float
        The mass the contact holds (µg): the lever's.
    """
    d = impedance(r_um, solimp)
    dmax = float(solimp[1])
    return mass_ug * d**2 * np.asarray(r_um, dtype=float) / ((1 - d) * dmax**2 * timeconst_ms**2 * dampratio**2)


@dataclass
class HertzContact:
    """MuJoCo contact parameters that follow Hertz, and how well they do (by the static relation).

    Attributes
    ----------
    solref : list of 2 floats
        (timeconst ms, dampratio).
    solimp : list of 5 floats
        (dmin, dmax, width µm, midpoint, power).
    max_error : float
        Largest relative force error over the fitted range (the static relation).
    forces_nN : ndarray
        The fitted forces.
    """

    solref: list
    solimp: list
    max_error: float
    forces_nN: np.ndarray


def hertz_solimp(contact, radius_nm: float, mass_ug: float, dt_ms: float, n: int = 40) -> HertzContact:
    """solref and solimp under which MuJoCo's static contact force follows Hertz over
    [``contact.hertz_min_nN``, ``contact.hertz_max_nN``].

    ``timeconst`` = 2 ``dt_ms`` and ``dampratio`` = 1 (the stiffest critically damped reference
    MuJoCo allows), and the five impedance parameters fitted by least squares in log force.

    Parameters
    ----------
    contact : twin.core.parameters.ContactConfig
        The materials and the force range.
    radius_nm : float
        Tip radius (nm).
    mass_ug : float
        The lever's mass (µg).
    dt_ms : float
        Physics time step (ms).
    n : int
        Forces of the fit.

    Raises
    ------
    ConfigError
        The fit misses Hertz by more than :data:`MAX_FIT_ERROR` somewhere in the range.
    """
    from scipy.optimize import least_squares

    forces = np.geomspace(contact.hertz_min_nN, contact.hertz_max_nN, n)
    r_um = hertz_indentation_nm(forces, radius_nm, contact) * 1e-3
    tau, zeta = 2.0 * dt_ms, 1.0
    r_max = float(r_um[-1])

    def unpack(x):
        return [x[0], x[1], r_max * math.exp(x[2]), x[3], x[4]]

    def residual(x):
        if x[1] <= x[0]:
            return np.full(n, 10.0)
        f = static_force_nN(r_um, unpack(x), tau, zeta, mass_ug)
        return np.log(np.maximum(f, 1e-300) / forces)

    lo, hi = [1e-4, 0.5, -6.0, 0.02, 1.0], [0.999, 0.9999, 6.0, 0.98, 10.0]
    rng = np.random.default_rng(0)  # seeded restarts: the fit is the same every time
    best = None
    for _ in range(RESTARTS):
        x0 = rng.uniform(lo, hi)
        x0[0] = min(x0[0], 0.5 * x0[1])
        sol = least_squares(residual, x0, bounds=(lo, hi), method="trf", xtol=1e-10, ftol=1e-10, max_nfev=2000)
        if best is None or sol.cost < best.cost:
            best = sol
    solimp = unpack(best.x)
    err = float(np.max(np.abs(np.expm1(residual(best.x)))))
    if err > MAX_FIT_ERROR:
        raise ConfigError(
            f"contact.law = 'hertz': MuJoCo's impedance curve cannot follow Hertz within "
            f"{MAX_FIT_ERROR * 100:g} % over "
            f"[{contact.hertz_min_nN:g}, {contact.hertz_max_nN:g}] nN with a {tau * 1e3:g} µs time "
            f"constant (largest error {err * 100:.1f} %): narrow the range"
        )
    return HertzContact(solref=[tau, zeta], solimp=solimp, max_error=err, forces_nN=forces)


def contact_parameters(config, dt_ms: float, mass_ug: float, radius_nm: float) -> tuple[list, list | None]:
    """``(solref, solimp)`` of the stage's contacts for ``contact.law``: the ``soft`` law's
    ``(physics.contact_timeconst_us, 1)`` with MuJoCo's default impedance (None), or the ``hertz``
    law's fit (:func:`hertz_solimp`, cached per material, radius, mass and time step).

    Parameters
    ----------
    config : twin.core.parameters.StageConfig
        The stage.
    dt_ms : float
        Physics time step (ms).
    mass_ug : float
        The lever's mass (µg).
    radius_nm : float
        The tip's apex radius (nm), for which the Hertz law is fitted (:attr:`twin.model.tips.Tip.apex_radius_nm`).
    """
    if config.contact.law == "soft":
        return [config.physics.contact_timeconst_us * 1e-3, 1.0], None
    c = config.contact
    h = _hertz_cached(
        c.tip_youngs_gpa,
        c.tip_poisson,
        c.sample_youngs_gpa,
        c.sample_poisson,
        c.hertz_min_nN,
        c.hertz_max_nN,
        float(radius_nm),
        round(mass_ug, 15),
        dt_ms,
    )
    return list(h.solref), list(h.solimp)


@functools.lru_cache(maxsize=16)
def _hertz_cached(e_tip, nu_tip, e_sample, nu_sample, f_min, f_max, radius_nm, mass_ug, dt_ms) -> HertzContact:
    from twin.core.parameters import ContactConfig

    c = ContactConfig(
        law="hertz",
        tip_youngs_gpa=e_tip,
        tip_poisson=nu_tip,
        sample_youngs_gpa=e_sample,
        sample_poisson=nu_sample,
        hertz_min_nN=f_min,
        hertz_max_nN=f_max,
    )
    return hertz_solimp(c, radius_nm, mass_ug, dt_ms)


def vdw_force_nN(gap_nm, radius_nm: float, contact) -> np.ndarray:
    """The van der Waals attraction (nN, > 0 = towards the sample) on a sphere at ``gap_nm`` (nm) from
    a flat, outside contact: F = A R / (6 (D + D0)^2), the sphere-flat law of Israelachvili,
    *Intermolecular and Surface Forces*, 3rd ed. (2011), Ch. 13, with its cutoff D0 (Sec. 13.7) so
    that D = 0 meets the contact, A = ``contact.hamaker_zj``, D0 = ``contact.vdw_cutoff_nm``.

    With A in zJ and lengths in nm: F[nN] = A[zJ] R[nm] / (6 (D + D0)[nm]^2) x 1e-3.

    Parameters
    ----------
    gap_nm : array_like
        Gap between the apex and the surface (nm, >= 0).
    radius_nm : float
        The tip's radius (nm).
    contact : twin.core.parameters.ContactConfig
        ``hamaker_zj`` and ``vdw_cutoff_nm``.
    """
    d = np.maximum(np.asarray(gap_nm, dtype=float), 0.0) + contact.vdw_cutoff_nm
    return contact.hamaker_zj * radius_nm / (6.0 * d * d) * 1e-3


def jump_in_gap_nm(k_n_per_m: float, radius_nm: float, contact) -> float:
    """The gap (nm) at which a lever of stiffness ``k_n_per_m`` jumps to contact under
    :func:`vdw_force_nN`: where the attraction's gradient A R / (3 (D + D0)^3) reaches k, so
    D = (A R / 3 k)^(1/3) - D0 (quasi-static approach); 0 without attraction.

    Parameters
    ----------
    k_n_per_m : float
        The lever's spring constant (N/m).
    radius_nm : float
        The tip's radius (nm).
    contact : twin.core.parameters.ContactConfig
        ``hamaker_zj`` and ``vdw_cutoff_nm``.
    """
    if contact.hamaker_zj == 0:
        return 0.0
    # A R / 3 k in zJ nm / (N/m) = 1e-30 m^3 = 1e-3 nm^3
    reach = (contact.hamaker_zj * radius_nm / (3.0 * k_n_per_m) * 1e-3) ** (1.0 / 3.0)
    return max(0.0, reach - contact.vdw_cutoff_nm)


def measure_force_indentation(stage, forces_nN, settle_steps: int = 4000, xy_um=None, model=None, before_step=None):
    """Press the tip on the surface with each force and read MuJoCo's penetration at rest.

    The lever's preload presses with k x ``lever.preload_nm``; the ``lever_force`` motor adds
    the rest (or takes it away). The indentation is MuJoCo's own contact distance
    (``MjData.contact.dist``, the deepest where the tip meets several), the force the sum of its
    contacts' normal forces (``mj_contactForce``).

    Parameters
    ----------
    stage : twin.model.stage.Stage
        A stage with the lever.
    forces_nN : array_like
        Total contact forces to apply (nN, > 0).
    settle_steps : int
        Physics steps to rest (the lever's ring-down in contact is < 1 ms).
    xy_um : array_like, optional
        The scanner's displacement (µm; the tip over sample point -xy); default the floor between
        the pillars of a sample of square pillars.
    model : mujoco.MjModel, optional
        Another model of the same stage to press in (e.g. :class:`twin.sim.lever.one_contact.OneContact`'s).
    before_step : callable, optional
        ``before_step(model)`` once before the steps (e.g. posing a geom).

    Returns
    -------
    force_nN, indentation_nm : ndarray
        The contact force and the indentation MuJoCo reached.
    """
    import mujoco

    if xy_um is None:
        xy_um = -stage.require_pillars("the force-indentation measurement").rest_points_um()[1]
    m = stage.model if model is None else model
    preload_nN = stage.lever_stiffness * stage.config.lever.preload_nm * 1e-3
    out_f, out_d = [], []
    f6 = np.zeros(6)
    for F in np.asarray(forces_nN, dtype=float):
        stage.reset(np.asarray(xy_um, dtype=float))
        d = stage.data  # left pressed, at rest
        if model is not None:  # the same state in the other model
            d = mujoco.MjData(m)
            state = np.empty(mujoco.mj_stateSize(m, stage.state_spec))
            mujoco.mj_getState(stage.model, stage.data, state, stage.state_spec)
            mujoco.mj_setState(m, d, state, stage.state_spec)
            d.ctrl[:] = stage.data.ctrl
        d.ctrl[stage.lever_act] = -(F - preload_nN)  # + = up: pressing harder is negative
        if before_step is not None:
            before_step(m)
        mujoco.mj_step(m, d, nstep=settle_steps)
        if d.ncon == 0:
            raise ConfigError(f"no contact at {F:g} nN (the tip left the surface)")
        total = 0.0
        for k in range(d.ncon):
            mujoco.mj_contactForce(m, d, k, f6)
            total += f6[0]
        out_f.append(total)
        out_d.append(-min(d.contact[k].dist for k in range(d.ncon)) * 1e3)
    return np.array(out_f), np.array(out_d)


def fitted_exponent(force_nN, indentation_nm) -> float:
    """The exponent n of F ~ delta^n fitted in log-log (Hertz: 1.5).

    Parameters
    ----------
    force_nN, indentation_nm : array_like
        Forces (nN) and indentations (nm), > 0.
    """
    return float(np.polyfit(np.log(indentation_nm), np.log(force_nN), 1)[0])


def impact_speed_um_s(stage) -> float:
    """The impact speed (µm/s) restitution is set at: the speed the lever reaches falling its own
    preload, preload x f0 x 2 pi x sqrt 2 (2.3 mm/s for 20 nm at 13 kHz: the drop after a 20 nm step).

    Parameters
    ----------
    stage : twin.model.stage.Stage
        A stage with the lever (``lever.preload_nm``, ``lever.f0_hz``).
    """
    lv = stage.config.lever
    return lv.preload_nm * 1e-3 * 2 * math.pi * lv.f0_hz * math.sqrt(2.0)


def measure_restitution(stage, speed_um_s: float | None = None, max_steps: int = 20_000) -> float:
    """One impact of the lever on the floor, measured in MuJoCo: the rebound speed over the impact speed.

    The tip starts 0.5 nm above the floor moving down at ``speed_um_s``; the speeds are the
    lever's at the step before MuJoCo's first contact and at the first step after it in which
    the tip moves up out of contact. 0 when it never leaves.

    Parameters
    ----------
    stage : twin.model.stage.Stage
        A stage with the lever with a sample of square pillars (the tip lands between them).
    speed_um_s : float, optional
        Impact speed (µm/s); default :func:`impact_speed_um_s`.
    max_steps : int
        Physics steps at most.
    """
    import mujoco

    v0 = impact_speed_um_s(stage) if speed_um_s is None else float(speed_um_s)
    stage.reset(-stage.require_pillars("the impact measurement").rest_points_um()[1])
    m, d = stage.model, stage.data
    stage.set_tip_deflection(d, stage.tip_deflection_um(d.qpos) + 0.0005, -v0 * 1e-3)
    mujoco.mj_forward(m, d)
    v_in, prev_v = None, stage.tip_velocity_um_ms(d.qvel)
    for _ in range(max_steps):
        mujoco.mj_step(m, d)
        touching = d.ncon > 0 and min(d.contact[k].dist for k in range(d.ncon)) < 0
        v = stage.tip_velocity_um_ms(d.qvel)
        if touching and v_in is None:
            v_in = -prev_v
        elif v_in is not None and not touching and v > 0:
            return v / v_in
        prev_v = v
    return 0.0


def calibrate_dampratio(stage, restitution: float, tol: float = 1e-3) -> float:
    """The contact damping ratio at which :func:`measure_restitution` gives ``restitution``.

    The stage's contacts keep their time constant x damping ratio (so the reference spring, hence
    the static law and the contact's frequency, stay as they are; only the damping changes) and
    the damping ratio is bisected on the compiled model's ``geom_solref`` / ``pair_solref``
    (MuJoCo reads them at every step). The stage is left as it was.

    Parameters
    ----------
    stage : twin.model.stage.Stage
        A stage with the lever whose contacts have damping ratio 1.
    restitution : float
        The target, in (0, 1).
    tol : float
        Tolerance on the restitution.
    """
    m = stage.model
    saved = (m.geom_solref.copy(), m.pair_solref.copy())
    contacting = m.geom_solref[m.geom_contype > 0] if np.any(m.geom_contype > 0) else m.pair_solref
    tau_zeta = float(contacting[0, 0] * contacting[0, 1])

    def e_at(zeta):
        for arr, base in ((m.geom_solref, saved[0]), (m.pair_solref, saved[1])):
            arr[:, 0] = np.where(base[:, 0] > 0, tau_zeta / zeta, base[:, 0])
            arr[:, 1] = np.where(base[:, 0] > 0, zeta, base[:, 1])
        return measure_restitution(stage)

    lo, hi = 1e-3, 1.0  # e falls with the damping ratio
    try:
        e_max = e_at(lo)
        if e_max < restitution:
            raise ConfigError(
                f"contact.restitution = {restitution:g} is outside what the contact reaches at "
                f"physics.contact_dt_us = {m.opt.timestep * 1e3:g} µs: 0 to {e_max:.3f} (damping ratio "
                f"{lo:g}; the step's own loss in an impact bounds it, a finer step reaches more)"
            )
        for _ in range(60):
            mid = math.sqrt(lo * hi)
            e = e_at(mid)
            if abs(e - restitution) < tol:
                return mid
            lo, hi = (mid, hi) if e > restitution else (lo, mid)
        return math.sqrt(lo * hi)
    finally:
        m.geom_solref[:], m.pair_solref[:] = saved


def rest_chatter_nm(stage, settle_ms: float = 6.0, drop_nm: float = 0.9) -> float:
    """Peak-to-peak deflection (nm) of the tip dropped from ``drop_nm`` above its rest onto the floor
    and onto a top, over the last fifth of ``settle_ms``, the larger of the two: ~1e-10 nm for a
    contact that comes to rest; an underdamped soft contact at too coarse a step can instead hold a
    limit cycle, losing and regaining the face every few steps (0.39 nm on the floor at e = 0.9
    without adhesion at 1 µs; ~1.9 nm of bouncing on a top at e = 0.95 with air's adhesion at 0.5 µs).

    Parameters
    ----------
    stage : twin.model.stage.Stage
        A stage with the lever with a sample of square pillars.
    settle_ms : float
        Simulated time (ms).
    drop_nm : float
        How far above its rest (nm) the tip is let go.
    """
    import mujoco

    n = int(round(settle_ms / stage.model.opt.timestep))
    tail = n // 5
    out = 0.0
    for point in stage.require_pillars("the rest check").rest_points_um():
        stage.reset(-point)
        mujoco.mj_step(stage.model, stage.data, nstep=max(1, n // 3))  # at rest, or in its limit cycle
        d = stage.data
        stage.set_tip_deflection(d, stage.tip_deflection_um(d.qpos) + drop_nm * 1e-3, 0.0)
        mujoco.mj_step(stage.model, d, nstep=n - tail)
        q = np.empty(tail)
        for i in range(tail):
            mujoco.mj_step(stage.model, d)
            q[i] = stage.tip_deflection_um(d.qpos)
        out = max(out, float(np.ptp(q)) * 1e3)
    return out


def measure_pull_off(stage, ramp_ms: float = 20.0, settle_ms: float = 1.0) -> float:
    """Approach and retract: the force (nN) at which the resting tip leaves the floor, measured in MuJoCo.

    The tip settles on the floor for ``settle_ms``; then the ``lever_force`` motor pulls it up
    with a force u ramped from 0 to three times what holds it (the DMT force plus the preload)
    over ``ramp_ms`` (slow against the lever's < 0.1 ms settling in contact), stepped with
    ``mujoco.rollout``. The lever's spring pushes down with k q (q its deflection); the tip has
    left when its apex rises above the floor (q > ``lever.preload_nm``). The pull-off force is
    u - k q at the last step before. Without adhesion it is ~0.

    Parameters
    ----------
    stage : twin.model.stage.Stage
        A stage with the lever with a sample of square pillars.
    ramp_ms, settle_ms : float
        The retract ramp's and the settling's durations (ms).
    """
    import mujoco
    from mujoco import rollout

    stage.reset(-stage.require_pillars("the pull-off measurement").rest_points_um()[1])
    m, d = stage.model, stage.data
    k = stage.lever_stiffness
    dt = m.opt.timestep
    n_settle, n_ramp = int(round(settle_ms / dt)), int(round(ramp_ms / dt))
    u_max = 3.0 * (stage.pull_off_dmt_nN + k * stage.config.lever.preload_nm * 1e-3)
    u = np.concatenate([np.zeros(n_settle), np.linspace(0.0, u_max, n_ramp)])
    ctrl = np.tile(d.ctrl, (len(u), 1))
    ctrl[:, stage.lever_act] = u
    s0 = np.empty(mujoco.mj_stateSize(m, stage.state_spec))
    mujoco.mj_getState(m, d, s0, stage.state_spec)
    states, _ = rollout.rollout(
        m, mujoco.MjData(m), s0[None], ctrl[None], control_spec=mujoco.mjtState.mjSTATE_CTRL.value
    )
    q = stage.tip_deflection_from_states_um(states[0])
    off = np.flatnonzero(q[n_settle:] > stage.config.lever.preload_nm * 1e-3)
    if len(off) == 0:
        raise ConfigError(f"a {u_max:g} nN pull did not lift the tip")
    i = n_settle + int(off[0]) - 1  # the last step in contact
    return float(u[i] - k * q[i])
