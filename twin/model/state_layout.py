"""Where a joint's position and velocity sit in a MuJoCo state vector, as MuJoCo lays it out.

``mujoco.rollout`` returns states of the signature ``mjSTATE_FULLPHYSICS`` (one row per
physics step), and :func:`mujoco.mj_getState` / :func:`mujoco.mj_setState` use the same
layout. The order and size of the components in such a vector are MuJoCo's business (they
have changed between releases before), so the columns are not counted by hand here: they
are asked of MuJoCo once, by extracting each component (:func:`mujoco.mj_extractState`)
from a vector that holds its own indices. Joints are found by name (``model.joint(name)``).
"""

from __future__ import annotations

import mujoco
import numpy as np

#: the state signature the twin's rollouts use
FULLPHYSICS = mujoco.mjtState.mjSTATE_FULLPHYSICS


def component_columns(
    model: mujoco.MjModel, component: mujoco.mjtState, signature: mujoco.mjtState = FULLPHYSICS
) -> np.ndarray:
    """Columns of ``component`` (e.g. ``mjSTATE_QPOS``) in a state vector of ``signature``.

    Parameters
    ----------
    model : mujoco.MjModel
        The model whose state is laid out.
    component : mujoco.mjtState
        One state component (or a union of components) contained in ``signature``.
    signature : mujoco.mjtState
        Signature of the full state vector (default ``mjSTATE_FULLPHYSICS``).

    Returns
    -------
    numpy.ndarray of int
        ``columns[i]`` is where element ``i`` of ``component`` sits in the state vector.
    """
    size = mujoco.mj_stateSize(model, int(signature))
    index = np.arange(size, dtype=np.float64)
    out = np.empty(mujoco.mj_stateSize(model, int(component)))
    mujoco.mj_extractState(model, index, int(signature), out, int(component))
    return out.astype(np.intp)


class StateLayout:
    """Columns of named joints in the state vectors of one model (MuJoCo's layout).

    Parameters
    ----------
    model : mujoco.MjModel
        The compiled model.
    signature : mujoco.mjtState
        State signature of the vectors (default ``mjSTATE_FULLPHYSICS``, what
        ``mujoco.rollout`` returns).

    Attributes
    ----------
    signature : mujoco.mjtState
        The state signature.
    size : int
        Length of a state vector (``mj_stateSize``).
    time : int
        Column of the simulation time (ms).
    """

    def __init__(self, model: mujoco.MjModel, signature: mujoco.mjtState = FULLPHYSICS):
        self.model = model
        self.signature = signature
        self.size = int(mujoco.mj_stateSize(model, int(signature)))
        self.time = int(component_columns(model, mujoco.mjtState.mjSTATE_TIME, signature)[0])
        self._qpos = component_columns(model, mujoco.mjtState.mjSTATE_QPOS, signature)
        self._qvel = component_columns(model, mujoco.mjtState.mjSTATE_QVEL, signature)

    def qpos(self, joint: str) -> int:
        """Column of the (first) position coordinate of joint ``joint``.

        Parameters
        ----------
        joint : str
            Name of the joint in the model.
        """
        return int(self._qpos[self.model.joint(joint).qposadr[0]])

    def qvel(self, joint: str) -> int:
        """Column of the (first) velocity coordinate of joint ``joint``.

        Parameters
        ----------
        joint : str
            Name of the joint in the model.
        """
        return int(self._qvel[self.model.joint(joint).dofadr[0]])

    def empty(self, rows: int | None = None) -> np.ndarray:
        """An uninitialised state vector (or ``(rows, size)`` array of them).

        Parameters
        ----------
        rows : int, optional
            Number of state vectors; ``None`` for a single vector of shape ``(size,)``.
        """
        return np.empty(self.size if rows is None else (rows, self.size))
