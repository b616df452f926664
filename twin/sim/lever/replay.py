"""The lever pass's replay: its contact model, the scanner's exact states, its time slices.

The lever + contact pass replays the scanner loop's drive voltages through the full stage.
This module holds what every way of stepping it (dense, event-driven, quasi-static,
distributed) shares: the replay model with only the reachable pillars and explicit contact
pairs (:func:`reduced_contact_stage`), the scanner's linear step map and its exact states at
every tick (:func:`replay_scanner_states`), and the cut of a scan into time slices
(:func:`slice_plan`).
"""

from __future__ import annotations

import math

import control
import mujoco
import numpy as np

from twin.core.parameters import StageConfig
from twin.model.lti import simulate
from twin.model.stage import PAIR_CLASS, Stage

#: margin added to the largest replayed scanner displacement when pruning pillars (µm)
REACH_MARGIN_UM = 0.05


def units_dt_s(st: Stage) -> float:
    """Physics step of the stage (s)."""
    return 1.0 / (st.fs_hz * st.substeps)


def slice_plan(n_ticks: int, slices: int, overlap_ticks: int) -> list[tuple[int, int, int]]:
    """(start_tick, first_kept_tick, end_tick) per slice; ticks [first_kept, end) are kept."""
    edges = np.linspace(0, n_ticks - 1, slices + 1).round().astype(int)
    plan = []
    for k in range(slices):
        a, b = int(edges[k]), int(edges[k + 1])
        plan.append((max(0, a - overlap_ticks), a, b))
    return plan


def scanner_step_map(st: Stage):
    """(Phi, Gamma) of one physics step of the scanner DOFs: x' = Phi x + Gamma u.

    x = [q_x, q_y, v_x, v_y] (µm, µm/ms), u = [u_x, u_y] (V). The scanner part of the full
    model is linear (springs, dampers, tendons; implicitfast with a constant mass matrix),
    so finite differences of ``mj_step`` on a contact-free copy give the map exactly (to
    rounding); the tip's nN forces move the 1 g tube by < 1e-3 nm and are left out.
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
    """Scanner displacement (µm) and velocity (µm/s) at every tick of the serial replay.

    The exact tick-to-tick map of the replay (``substeps`` physics steps, the first holding
    the mean of the previous and the new voltage, as :meth:`Stage.tick`), run as a lifted
    linear recursion (:func:`twin.model.lti.simulate`): ~0.1 s for a million ticks.
    """
    u = np.asarray(u_v, dtype=float)
    phi, gam = scanner_step_map(st)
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
    sys_ = control.ss(a_tick, b, np.eye(4), np.zeros((4, 4)), dt=1.0 / st.fs_hz)
    x0 = np.concatenate([np.asarray(start_xy_um, dtype=float), np.asarray(start_vel_um_s, dtype=float) * 1e-3])
    y, _ = simulate(sys_, np.hstack([u_prev, u]), x0, block=16)  # 16: fastest lifting for 4 states
    return y[:, :2].copy(), y[:, 2:] * 1e3


def reduced_contact_stage(config: StageConfig, reach_um: float | None) -> Stage:
    """Full-tier stage whose model collides the tip only with the surfaces it can reach.

    Pillars whose box is farther than ``reach_um`` + tip radius from the sample origin are
    removed (never touched while |scanner displacement| <= reach_um; ``None`` keeps all) and
    the broad phase is replaced by explicit tip <-> surface contact pairs carrying the
    contact parameters of the geom classes (MJCF default class ``tip_surface``), and
    constraint islands are off: the same contacts,
    bit-identical trajectories.
    """
    st = Stage(config, tier="full")
    spec = st.spec.copy()
    tip_r_um = config.lever.tip_radius_nm * 1e-3
    half = st.grating.side_um / 2
    if reach_um is not None:
        for g in [g for g in spec.geoms if g.name.startswith("pillar_")]:
            ex, ey = max(abs(g.pos[0]) - half, 0.0), max(abs(g.pos[1]) - half, 0.0)
            if math.hypot(ex, ey) > reach_um + tip_r_um:
                spec.delete(g)
    # the pairs take their contact parameters from their MJCF default class (the same normal
    # contact as the tip and surface geom classes; tests compare MuJoCo's contacts of both models)
    pair_class = spec.find_default(PAIR_CLASS)
    for name in [g.name for g in spec.geoms if g.name == "substrate" or g.name.startswith("pillar_")]:
        spec.add_pair(default=pair_class, geomname1="tip", geomname2=name)
    for g in spec.geoms:
        g.contype, g.conaffinity = 0, 0
    model = spec.compile()
    # one tip, at most a few contacts: constraint islands only cost their discovery (~0.3 µs of
    # the ~3.2 µs step); the single-island solve gives the same numbers (tested bit-identical)
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ISLAND)
    st.use_model(spec, model)
    return st
