"""The lever on one flat face as a linear system: its step map read from MuJoCo, propagated exactly.

Away from every pillar edge the tip meets one horizontal, frictionless face (``condim = 1``)
or none. There one MuJoCo step maps the lever's joints x = [q, v] (µm, µm/ms) as an affine map,
x' = M (x - x_eq) + x_eq, in two regimes:

* **in flight** (no contact) the lever is its spring, damper and preload: the map is linear
  exactly, and x_eq is the free lever's rest, ``lever.preload_nm`` below the face;
* **on the face** (in contact) the soft contact adds its reference spring and damper
  (:mod:`twin.model.contact`); MuJoCo's impedance d(r) changes by 0.05 over 1 nm of
  penetration, so the map holds to the contact's linearity, which :data:`LINEAR_NM` bounds.

:func:`lever_map` reads M by central differences of one ``mj_step`` (MuJoCo's own step: nothing
of its integrator is re-derived, as for the scanner's maps in :mod:`twin.model.step_maps`), and
:meth:`LinearLever.states` propagates it in closed form through M's eigen-decomposition, so a
ringing of thousands of steps costs one vectorised evaluation. The event-driven pass
(:mod:`twin.sim.lever.events`) uses it where a window's lever rings on after the edges: a
physical contact (``contact.restitution`` ~0.95) loses ~10 % of the energy per impact and rings
on its face for milliseconds; MuJoCo steps the impacts, the maps the flights and the decay.

Units: MuJoCo's, µm and µm/ms; the physics step in ms.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from twin.core.errors import SimulationError

#: largest deviation (nm, in position and in velocity / the contact's angular frequency) from the
#: rest on a face at which the lever's contact is propagated as linear: MuJoCo's step and the map
#: then agree to < 1 % of the deviation (tests/sim/test_linear_lever.py)
LINEAR_NM = 0.02
#: the deepest rest penetration (µm) accepted as a rest on a face: 5 nm, ten times the soft contact's
#: under the air's adhesion and the preload (0.4 nm); deeper is another fixed point of the step
MAX_REST_PENETRATION_UM = 5e-3
#: central-difference steps of the map: position (µm) and velocity (µm/ms)
_EPS_Q_UM, _EPS_V_UM_MS = 1e-6, 1e-4


@dataclass(frozen=True)
class LinearLever:
    """One regime of the lever on a face: x' = M (x - eq) + eq per physics step.

    Attributes
    ----------
    M : ndarray, shape (2L, 2L)
        The step map of the lever's L joints' positions (µm) and velocities (µm/ms).
    eq : ndarray, shape (2L,)
        Its fixed point (the rest on the face, or the free lever's rest).
    """

    M: np.ndarray
    eq: np.ndarray

    def __post_init__(self):
        lam, vec = np.linalg.eig(self.M)
        object.__setattr__(self, "_lam", lam)
        object.__setattr__(self, "_vec", vec)
        object.__setattr__(self, "_vec_inv", np.linalg.inv(vec))

    @property
    def decay_per_step(self) -> float:
        """The slowest mode's amplitude ratio per step (< 1: the regime is stable)."""
        return float(np.max(np.abs(self._lam)))

    @property
    def natural_frequency_per_step(self) -> float:
        """The fastest mode's natural angular frequency times the step (rad): the largest
        ``abs(log(eigenvalue))`` of M (a damped mode's, or an overdamped one's decay rate)."""
        return float(np.max(np.abs(np.log(self._lam.astype(complex)))))

    def states(self, x0: np.ndarray, n_steps: np.ndarray) -> np.ndarray:
        """The lever's state (µm, µm/ms) ``n_steps`` physics steps after ``x0``, shape (len(n), 2L).

        Parameters
        ----------
        x0 : ndarray, shape (2L,)
            The starting state.
        n_steps : ndarray of int
            Steps after ``x0`` (>= 0).
        """
        n = np.asarray(n_steps, dtype=float)
        c = self._vec_inv @ (np.asarray(x0, dtype=float) - self.eq)
        powers = np.exp(np.log(self._lam.astype(complex))[None, :] * n[:, None])  # (k, 2L)
        return self.eq + np.real((powers * c[None, :]) @ self._vec.T)


def lever_stepper(stage, base_state: np.ndarray):
    """``f(x) -> x'``: one ``mj_step`` of the stage's model from ``base_state`` (its layout) with the
    lever's joints set to ``x`` = [q, v] (µm, µm/ms); the scanner as in ``base_state``, its controls
    the stage's data's.

    Parameters
    ----------
    stage : twin.model.stage.Stage
        A stage with the lever.
    base_state : ndarray
        A full state (``stage.state_spec``).
    """
    m, spec = stage.model, stage.state_spec
    d = mujoco.MjData(m)
    ctrl = stage.data.ctrl.copy()
    nq = len(stage.lever_qadrs)

    def f(x):
        mujoco.mj_setState(m, d, base_state, spec)
        d.ctrl[:] = ctrl
        d.qpos[stage.lever_qadrs] = x[:nq]
        d.qvel[stage.lever_dadrs] = x[nq:]
        mujoco.mj_step(m, d)
        return np.concatenate([d.qpos[stage.lever_qadrs], d.qvel[stage.lever_dadrs]])

    return f


def lever_map(stage, base_state: np.ndarray, x0: np.ndarray) -> LinearLever:
    """The lever's step map around the lever state ``x0`` (central differences of one MuJoCo step)
    and its fixed point.

    Parameters
    ----------
    stage : twin.model.stage.Stage
        A stage with the lever.
    base_state : ndarray
        The full state the lever's joints are set into (the scanner held on the face).
    x0 : ndarray, shape (2L,)
        The lever state around which the map is read.
    """
    f = lever_stepper(stage, base_state)
    x0 = np.asarray(x0, dtype=float)
    nq = len(x0) // 2
    M = np.empty((len(x0), len(x0)))
    for i in range(len(x0)):
        e = np.zeros(len(x0))
        e[i] = _EPS_Q_UM if i < nq else _EPS_V_UM_MS
        M[:, i] = (f(x0 + e) - f(x0 - e)) / (2 * e[i])
    offset = f(x0) - M @ x0
    eq = np.linalg.solve(np.eye(len(x0)) - M, offset)
    return LinearLever(M, eq)


def rest_on_face(stage, base_state: np.ndarray, x0: np.ndarray, iterations: int = 4) -> tuple[np.ndarray, LinearLever]:
    """The lever's rest on a face, the fixed point of MuJoCo's step (Newton's method on the step
    map from ``x0``), and the contact's map there.

    Parameters
    ----------
    stage : twin.model.stage.Stage
        A stage with the lever.
    base_state : ndarray
        A full state with the tip on the face (the scanner held).
    x0 : ndarray, shape (2L,)
        A lever state near the rest (in contact).
    iterations : int
        Newton steps.
    """
    x = np.asarray(x0, dtype=float)
    lin = lever_map(stage, base_state, x)
    for _ in range(iterations):
        x = lin.eq
        lin = lever_map(stage, base_state, x)
    if not np.all(np.isfinite(lin.eq)):
        raise SimulationError("the lever's rest on a face is not finite", 0.0)
    return lin.eq, lin


def flight_map(stage, base_state: np.ndarray, rest: np.ndarray, lift_nm: float = 20.0) -> LinearLever:
    """The free lever's step map (the tip ``lift_nm`` above its rest, out of contact).

    Parameters
    ----------
    stage : twin.model.stage.Stage
        A stage with the lever.
    base_state : ndarray
        A full state with the tip over the face (the scanner held).
    rest : ndarray, shape (2L,)
        The lever's rest on that face.
    lift_nm : float
        How far the tip is raised (nm) to read the map (the map is linear: any height clear of the face).
    """
    x = np.asarray(rest, dtype=float).copy()
    nq = len(x) // 2
    x[:nq] += stage.lever_static_split * lift_nm * 1e-3
    return lever_map(stage, base_state, x)


@dataclass(frozen=True)
class Face:
    """The lever over one flat face: its rest, the contact's and the flight's maps, and where the face is.

    Attributes
    ----------
    rest : ndarray, shape (2L,)
        The lever's rest on the face (µm, µm/ms): the fixed point of MuJoCo's step.
    contact, flight : LinearLever
        The maps in contact with the face and clear of it.
    rest_gap_um : float
        The tip's signed distance from the face at rest (µm, < 0: MuJoCo's penetration).
    step_ms : float
        The physics step the maps were read at (ms).
    """

    rest: np.ndarray
    contact: LinearLever
    flight: LinearLever
    rest_gap_um: float
    step_ms: float

    @property
    def contact_rad_ms(self) -> float:
        """The contact's natural angular frequency (rad/ms), from its map."""
        return self.contact.natural_frequency_per_step / self.step_ms

    def gap_um(self, x: np.ndarray) -> np.ndarray:
        """The tip's signed distance from the face (µm, > 0 clear of it) of lever states ``x`` (..., 2L):
        the rest's, moved by the tip's deflection (the sum of the joints) from its rest.

        Parameters
        ----------
        x : ndarray
            Lever states (µm, µm/ms).
        """
        nq = len(self.rest) // 2
        x = np.asarray(x)
        return self.rest_gap_um + (x[..., :nq].sum(axis=-1) - self.rest[:nq].sum())

    def offset_nm(self, x: np.ndarray) -> np.ndarray:
        """The largest distance (nm) of the lever's joints in states ``x`` (..., 2L) from their rest positions.

        Parameters
        ----------
        x : ndarray
            Lever states (µm, µm/ms).
        """
        nq = len(self.rest) // 2
        return np.abs(np.asarray(x)[..., :nq] - self.rest[:nq]).max(axis=-1) * 1e3

    def deviation_nm(self, x: np.ndarray, w_rad_ms: float) -> np.ndarray:
        """How far lever states ``x`` (..., 2L) are from the rest (nm): the largest of the joints'
        positions and of their velocities over ``w_rad_ms``.

        Parameters
        ----------
        x : ndarray
            Lever states (µm, µm/ms).
        w_rad_ms : float
            The angular frequency (rad/ms) that turns a velocity into a length.
        """
        nq = len(self.rest) // 2
        dv = np.abs(np.asarray(x)[..., nq:] - self.rest[nq:]).max(axis=-1) * 1e3
        return np.maximum(self.offset_nm(x), dv / w_rad_ms)


def face_of(stage, base_state: np.ndarray, x_guess: np.ndarray) -> Face:
    """The lever over a face (:class:`Face`): its rest by Newton's method from ``x_guess``, the two maps.

    Parameters
    ----------
    stage : twin.model.stage.Stage
        A stage with the lever.
    base_state : ndarray
        A full state with the tip on the face, far from any edge, the scanner held.
    x_guess : ndarray, shape (2L,)
        A lever state in contact near the rest (e.g. after stepping a while).
    """
    rest, contact = rest_on_face(stage, base_state, x_guess)
    m = stage.model
    d = mujoco.MjData(m)
    mujoco.mj_setState(m, d, base_state, stage.state_spec)
    nq = len(rest) // 2
    d.qpos[stage.lever_qadrs], d.qvel[stage.lever_dadrs] = rest[:nq], rest[nq:]
    mujoco.mj_forward(m, d)
    if d.ncon == 0:
        raise SimulationError("the lever's rest on a face does not touch it", 0.0)
    gap = min(float(d.contact[k].dist) for k in range(d.ncon))
    if gap < -MAX_REST_PENETRATION_UM:
        raise SimulationError(
            f"Newton's method found a rest {-gap * 1e3:.3g} nm deep in the face, not on it (from a guess "
            f"{(x_guess[: len(rest) // 2].sum() - rest[: len(rest) // 2].sum()) * 1e3:.3g} nm from it)",
            0.0,
        )
    return Face(rest, contact, flight_map(stage, base_state, rest), gap, float(m.opt.timestep))
