"""The scanner's linear step maps, read from MuJoCo, and their composition over a tick.

The scanner part of every MJCF stage is linear (slide joints with springs and dampers, a
fixed tendon, motors; constant mass matrix), so one ``mj_step`` maps the scanner state
x = [q_x, q_y, v_x, v_y] (µm, µm/ms) and the held voltages u = [u_x, u_y] (V) as
x' = Phi x + Gamma u. :func:`finite_difference_map` reads (Phi, Gamma) from MuJoCo itself
(unit steps of :func:`scanner_stepper`); nothing of MuJoCo's integrator is re-derived.

One controller tick is ``substeps`` physics steps. A stage with the lever holds the mean of the
previous and the new voltage during the first substep of each tick
(:attr:`twin.model.stage.Stage.blend_first_substep`, the zero-order-hold blend), so the map
j substeps into a tick is ``x_j = Phi^j x + M_prev u_prev + M_new u`` with
:func:`substep_map`; the fast tier's lever replay and the event windows both use it.
"""

from __future__ import annotations

import mujoco
import numpy as np


def scanner_stepper(stage, model: mujoco.MjModel | None = None, nstep: int = 1):
    """``f(x, u) -> (x', data)``: the scanner state after ``nstep`` physics steps from state
    ``x`` (4,) with voltages ``u`` (2,) held, on a fresh MjData (the stage's data is not touched).

    Parameters
    ----------
    stage : twin.model.stage.Stage
        The stage (its joint and actuator addresses).
    model : mujoco.MjModel, optional
        The model to step (default ``stage.model``).
    nstep : int
        Physics steps per call.
    """
    m = stage.model if model is None else model
    d = mujoco.MjData(m)
    iq = [stage.qadr["x"], stage.qadr["y"]]
    iv = [stage.dadr["x"], stage.dadr["y"]]

    def f(x, u):
        mujoco.mj_resetData(m, d)
        d.qpos[iq] = x[:2]
        d.qvel[iv] = x[2:]
        d.ctrl[stage.act[0]], d.ctrl[stage.act[1]] = u
        mujoco.mj_step(m, d, nstep=nstep)
        return np.concatenate([d.qpos[iq], d.qvel[iv]]), d

    return f


def finite_difference_map(f, x0: np.ndarray | None = None, u0: np.ndarray | None = None, h: float = 1.0):
    """(A, B, f0) of ``f(x, u) = A x + B u + offset`` from one-sided differences of step ``h``
    around the base point (x0, u0) (default the origin; f0 = f(x0, u0)).

    Parameters
    ----------
    f : callable
        ``f(x, u) -> (x', ...)`` as :func:`scanner_stepper` returns.
    x0 : (4,) array, optional
        Base state.
    u0 : (2,) array, optional
        Base voltages.
    h : float
        Step (µm, µm/ms and V alike).
    """
    x0 = np.zeros(4) if x0 is None else np.asarray(x0, dtype=float)
    u0 = np.zeros(2) if u0 is None else np.asarray(u0, dtype=float)
    f0 = f(x0, u0)[0]
    A = np.column_stack([(f(x0 + h * e, u0)[0] - f0) / h for e in np.eye(len(x0))])
    B = np.column_stack([(f(x0, u0 + h * e)[0] - f0) / h for e in np.eye(len(u0))])
    return A, B, f0


def scanner_step_map(stage) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Gamma) of one physics step of the scanner DOFs of a stage: x' = Phi x + Gamma u.

    Read on a contact-free copy of the stage's model: the tip's nN forces move the 1 g tube by
    < 1e-3 nm and are left out (docs/physics.md#contact-at-nm-scale).

    Parameters
    ----------
    stage : twin.model.stage.Stage
        Either scene.
    """
    m = stage.spec.compile()
    m.wrap_prm[:] = stage.model.wrap_prm
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    phi, gam, _ = finite_difference_map(scanner_stepper(stage, m))
    return phi, gam


def substep_map(phi: np.ndarray, gam: np.ndarray, j: int, blend: bool):
    """(Phi^j, M_prev, M_new): the scanner state ``j`` physics steps into a tick,
    ``x_j = Phi^j x + M_prev u_prev + M_new u``, from the state at the tick and the previous
    and new voltages; with ``blend`` the first substep holds their mean (the ZOH blend).

    Parameters
    ----------
    phi, gam : arrays
        One physics step (:func:`scanner_step_map`).
    j : int
        Substeps into the tick (0 = the tick itself).
    blend : bool
        Whether the first substep holds the mean voltage.
    """
    n = len(phi)
    z = np.zeros((n, gam.shape[1]))
    if j == 0:
        return np.eye(n), z, z.copy()
    pj = np.linalg.matrix_power(phi, j)
    if blend:
        g1 = np.linalg.matrix_power(phi, j - 1) @ gam
        rest = sum((np.linalg.matrix_power(phi, i) for i in range(j - 1)), np.zeros((n, n))) @ gam
        return pj, 0.5 * g1, 0.5 * g1 + rest
    allg = sum((np.linalg.matrix_power(phi, i) for i in range(j)), np.zeros((n, n))) @ gam
    return pj, z, allg
