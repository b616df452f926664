"""Proposals for twin/lever_pass.py, measured by the benchmarks (patch: /work/briefs/speed_patches/).

1. :func:`reduced_contact_stage` - a cheaper but equivalent full-tier MuJoCo model;
2. :func:`replay_scanner_states` - exact scanner states of the serial replay at every tick,
   so time slices start where the serial pass would be (no lateral offset at boundaries).

A cheaper but equivalent full-tier MuJoCo model for the lever pass:

Profiling the full stage (``benchmarks/bench_step_cost.py``) shows that with one active
contact about a third of ``mj_step`` goes to collision detection of the 49 box pillars, most
of it in the broad phase, although at any time the tip can touch at most the pillars along
the scanned disc. Two changes keep the physics bit-identical and remove most of that:

1. **prune** the pillars the tip cannot reach during the scan (a pillar whose box is farther
   than ``reach_um`` + tip radius from the origin of the sample frame is never touched when
   the scanner stays within ``reach_um``);
2. **explicit contact pairs** tip <-> each remaining surface geom (``<contact><pair>``) with
   the parameters MuJoCo's mixing rules give for that geom pair, and ``contype =
   conaffinity = 0`` everywhere, so there is no broad/mid phase at all.

The result is a :class:`twin.stage.Stage` whose ``model`` is the reduced one; pass it as
``lever_pass(..., stage=...)``. ``bench_step_cost.py`` checks the deflection against the
stock model (max difference 0 nm) and times both in the same run.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from twin.parameters import StageConfig
from twin.stage import Stage


def _mixed(m: mujoco.MjModel, g1: int, g2: int) -> dict:
    """Contact parameters MuJoCo uses for the geom pair (g1, g2) (same priority, solmix rules)."""
    if m.geom_priority[g1] != m.geom_priority[g2]:
        hi = g1 if m.geom_priority[g1] > m.geom_priority[g2] else g2
        return {"condim": int(m.geom_condim[hi]), "friction": m.geom_friction[hi].copy(),
                "solref": m.geom_solref[hi].copy(), "solimp": m.geom_solimp[hi].copy(),
                "margin": max(m.geom_margin[g1], m.geom_margin[g2]), "gap": max(m.geom_gap[g1], m.geom_gap[g2])}
    s1, s2 = m.geom_solmix[g1], m.geom_solmix[g2]
    mix = 0.5 if (s1 + s2) == 0 else s1 / (s1 + s2)
    return {
        "condim": int(max(m.geom_condim[g1], m.geom_condim[g2])),
        "friction": np.maximum(m.geom_friction[g1], m.geom_friction[g2]),
        "solref": mix * m.geom_solref[g1] + (1 - mix) * m.geom_solref[g2],
        "solimp": mix * m.geom_solimp[g1] + (1 - mix) * m.geom_solimp[g2],
        "margin": max(m.geom_margin[g1], m.geom_margin[g2]),
        "gap": max(m.geom_gap[g1], m.geom_gap[g2]),
    }


def reduced_contact_stage(config: StageConfig, reach_um: float | None = None, pairs: bool = True) -> Stage:
    """A full-tier :class:`Stage` with unreachable pillars removed and explicit contact pairs.

    Parameters
    ----------
    config : StageConfig
    reach_um : float, optional
        Largest scanner displacement |(x, y)| of the run (µm), including overshoot; ``None``
        keeps every pillar.
    pairs : bool
        Replace the broad phase by explicit tip <-> surface contact pairs.
    """
    st = Stage(config, tier="full")
    m0 = st.model
    spec = st.spec.copy()
    tip_r_um = config.lever.tip_radius_nm * 1e-3
    half = st.grating.side_um / 2
    if reach_um is not None:
        for g in [g for g in spec.geoms if g.name.startswith("pillar_")]:
            ex, ey = max(abs(g.pos[0]) - half, 0.0), max(abs(g.pos[1]) - half, 0.0)
            if math.hypot(ex, ey) > reach_um + tip_r_um + 1e-3:
                spec.delete(g)
    if pairs:
        tip = mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_GEOM, "tip")
        surf = [g.name for g in spec.geoms if g.name == "substrate" or g.name.startswith("pillar_")]
        for name in surf:
            p = _mixed(m0, tip, mujoco.mj_name2id(m0, mujoco.mjtObj.mjOBJ_GEOM, name))
            pr = spec.add_pair()
            pr.geomname1, pr.geomname2 = "tip", name
            pr.condim = p["condim"]
            pr.friction = [p["friction"][0], p["friction"][0], p["friction"][1], p["friction"][2], p["friction"][2]]
            pr.solref = list(p["solref"])
            pr.solimp = list(p["solimp"])
            pr.margin, pr.gap = float(p["margin"]), float(p["gap"])
        for g in spec.geoms:
            g.contype, g.conaffinity = 0, 0
    st.spec = spec
    st.model = spec.compile()
    st.data = mujoco.MjData(st.model)
    st._ids()  # joint/actuator addresses and the tendon coupling on the new model
    st.set_acquisition(None)
    st.reset()
    return st


def _scanner_step_map(st: Stage):
    """(Phi, Gamma) of one physics step of the scanner DOFs: x' = Phi x + Gamma u (exact, linear).

    x = [q_x, q_y, v_x, v_y] (µm, µm/ms), u = [u_x, u_y] (V); finite differences of mj_step on a
    contact-free copy of the model (the tip's nN forces move the 1 g tube by < 1e-3 nm).
    """
    m = st.spec.compile()
    m.wrap_prm[:] = st.model.wrap_prm
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    d = mujoco.MjData(m)
    iq = [st.qadr["x"], st.qadr["y"]]
    iv = [st.dadr["x"], st.dadr["y"]]

    def step(x, u):
        mujoco.mj_resetData(m, d)
        d.qpos[iq], d.qvel[iv] = x[:2], x[2:]
        d.ctrl[st.act[0]], d.ctrl[st.act[1]] = u
        mujoco.mj_step(m, d)
        return np.concatenate([d.qpos[iq], d.qvel[iv]])

    f0 = step(np.zeros(4), np.zeros(2))
    phi = np.column_stack([step(e, np.zeros(2)) - f0 for e in np.eye(4)])
    gam = np.column_stack([step(np.zeros(4), e) - f0 for e in np.eye(2)])
    return phi, gam


def replay_scanner_states(st: Stage, u_v: np.ndarray, start_xy_um, start_vel_um_s):
    """Scanner displacement (µm) and velocity (µm/s) at every tick of the serial lever-pass replay.

    The exact tick map (``substeps`` physics steps, the first holding the mean of the previous
    and the new voltage as Stage.tick does) run as a lifted linear recursion (twin.lti.simulate).
    """
    from types import SimpleNamespace

    from twin.lti import simulate

    u = np.asarray(u_v, dtype=float)
    phi, gam = _scanner_step_map(st)
    ns = st.substeps
    a_tick = np.linalg.matrix_power(phi, ns)
    if st.blend_first_substep:
        g_first = np.linalg.matrix_power(phi, ns - 1) @ gam
        g_rest = sum((np.linalg.matrix_power(phi, j) for j in range(ns - 1)), np.zeros((4, 4))) @ gam
        b = np.hstack([0.5 * g_first, 0.5 * g_first + g_rest])  # inputs [u_prev, u]
    else:
        g_all = sum((np.linalg.matrix_power(phi, j) for j in range(ns)), np.zeros((4, 4))) @ gam
        b = np.hstack([np.zeros((4, 2)), g_all])
    st.reset(np.asarray(start_xy_um, dtype=float))
    u_prev = np.vstack([st.u_hold.reshape(1, 2), u[:-1]])
    sys_ = SimpleNamespace(A=a_tick, B=b, C=np.eye(4), D=np.zeros((4, 4)))
    x0 = np.concatenate([np.asarray(start_xy_um, dtype=float), np.asarray(start_vel_um_s, dtype=float) * 1e-3])
    y, _ = simulate(sys_, np.hstack([u_prev, u]), x0)
    return y[:, :2].copy(), y[:, 2:] * 1e3
