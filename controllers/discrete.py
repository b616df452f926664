"""Run-time controller: the two-axis loop of :mod:`controllers.loops` in discrete time.

One object serves both the MuJoCo co-simulation (:meth:`DiscreteController.step`, one
tick at a time) and the pure LTI analysis (:meth:`DiscreteController.ss`, the same filters
as a state-space model, and :meth:`DiscreteController.simulate`, a vectorised block run).
All three use the same explicit state, so a block run and a tick loop from the same
state give the same voltages to rounding.

Per axis the state is ``[z_I, z_P1, z_P2]``: the transposed-direct-form-II state of the
integrator I(z) (1) and of the PPF filter K(z) (2) — exactly the ``zi`` that
:func:`scipy.signal.lfilter` uses. Each tick (ref r_k, sensor y_k in µm)::

    e   = r - y
    u_I = bI0 e + z_I ;           z_I  <- bI1 e - aI1 u_I
    u_P = bP0 y + z_P1 ;          z_P1 <- bP1 y - aP1 u_P + z_P2 ;   z_P2 <- bP2 y - aP2 u_P
    u   = u_I + u_P               (mode "closed")
    u   = feedforward * r         (mode "open"; the filters are not advanced)

Deterministic: no randomness, no dependence on wall time.
"""

from __future__ import annotations

import numpy as np

from twin.core.lazy import lazy_import
from twin.core.errors import require

from .integral import integrator_discrete_coeffs
from .loops import LoopConfig
from .ppf import ppf_discrete_coeffs

control = lazy_import("control")  # python-control, imported at first use (twin.core.lazy)
signal = lazy_import("scipy.signal")  # imported at first use (twin.core.lazy)

AXES = ("x", "y")


class DiscreteController:
    """Two-axis PPF + integral (or feed-forward) controller at ``fs_hz``.

    Parameters
    ----------
    loop : LoopConfig
        Coefficients and mode.
    fs_hz : float
        Controller sample rate (Hz), normally ``StageConfig().physics.fs_hz``.
    """

    n_state_per_axis = 3
    kind = "built-in"

    def __init__(self, loop: LoopConfig | None = None, fs_hz: float = 20_000.0):
        loop = LoopConfig() if loop is None else loop
        loop.validate()
        require(fs_hz > 0 and np.isfinite(fs_hz), f"fs_hz must be > 0 Hz, got {fs_hz}")
        self.loop = loop
        self.fs_hz = float(fs_hz)
        self.dt = 1.0 / self.fs_hz
        self.mode = loop.mode
        self.bI = np.zeros((2, 2))
        self.aI = np.zeros((2, 2))
        self.bP = np.zeros((2, 3))
        self.aP = np.zeros((2, 3))
        self.ff = np.zeros(2)
        for i, ax in enumerate(AXES):
            a = loop.axis(ax)
            self.bI[i], self.aI[i] = integrator_discrete_coeffs(a.integrator.ki_per_s, fs_hz, loop.integrator_method)
            self.bP[i], self.aP[i] = ppf_discrete_coeffs(a.ppf, fs_hz)
            self.ff[i] = a.feedforward_v_per_um
        self._coef = [
            tuple(float(v) for v in (*self.bI[i], self.aI[i, 1], *self.bP[i], *self.aP[i, 1:], self.ff[i]))
            for i in range(2)
        ]
        self.reset()

    def describe(self) -> dict:
        """Scalar description for ``summary.json``."""
        return {
            "kind": self.kind,
            "name": "PPF + integral (paper Sec. V)" if self.mode == "closed" else "feed-forward (open loop)",
            "states": 6 if self.mode == "closed" else 0,
            "fs_hz": self.fs_hz,
        }

    # -- state --------------------------------------------------------------------------
    def reset(self, state: np.ndarray | None = None) -> None:
        """Zero state (or the given (2, 3) state).

        Parameters
        ----------
        state : np.ndarray, optional
            Controller state, shape (2, 3) or (6,): per axis ``[z_I, z_P1, z_P2]`` (see module doc);
            ``None`` zeroes it.

        Raises
        ------
        ConfigError
            When ``state`` does not have 6 entries in shape (2, 3) or (6,).
        """
        if state is None:
            self.state = np.zeros((2, self.n_state_per_axis))
        else:
            s = np.asarray(state, dtype=float)
            require(
                s.size == 2 * self.n_state_per_axis and s.ndim in (1, 2),
                f"controller state must have shape (2, 3) or (6,), got {s.shape}",
            )
            self.state = s.reshape(2, self.n_state_per_axis).copy()

    def reset_steady(self, position_um, u_hold_v=None) -> None:
        """State of a loop resting at ``position_um`` (2,) with the reference there too.

        The PPF filter sits at its DC response to y = position and the integrator holds the
        rest of the voltage ``u_hold_v`` (2,) that keeps the plant there (default
        position * feedforward, i.e. position / G(0) without coupling), so a scan that starts
        away from the centre has no controller transient. No-op in mode "open".

        Parameters
        ----------
        position_um : array_like
            Rest position (2,) (µm), also the reference and the sensor reading.
        u_hold_v : array_like, optional
            Voltages (2,) that hold the plant at ``position_um`` (V); default position * feedforward.
        """
        p = np.asarray(position_um, dtype=float).reshape(2)
        u_hold = p * self.ff if u_hold_v is None else np.asarray(u_hold_v, dtype=float).reshape(2)
        state = np.zeros((2, 3))
        for i in range(2):
            bP, aP = self.bP[i], self.aP[i]
            zi = signal.lfilter_zi(bP, aP) * p[i]  # PPF at rest with input p
            uP = bP.sum() / aP.sum() * p[i]
            # integrator at rest with zero error: u_I = z_I, and z_I' = u_I (aI1 = -1)
            state[i] = [u_hold[i] - uP, zi[0], zi[1]]
        self.state = state

    # -- one tick -------------------------------------------------------------------------
    def step(self, ref, meas) -> np.ndarray:
        """Voltages (2,) for reference ``ref`` (2,) and sensor reading ``meas`` (2,) (µm).

        One controller tick (``1 / fs_hz`` s), the update of the module doc; in mode "open" the
        output is ``feedforward * ref`` and the state is not advanced.

        Parameters
        ----------
        ref : array_like
            Reference ``[r_x, r_y]`` (µm).
        meas : array_like
            Sensor reading ``[y_x, y_y]`` (µm).

        Returns
        -------
        np.ndarray
            Drive voltages ``[u_x, u_y]`` (V).
        """
        st = self.state
        out = np.empty(2)
        if self.mode == "open":
            out[0] = self._coef[0][-1] * ref[0]
            out[1] = self._coef[1][-1] * ref[1]
            return out
        for i in (0, 1):
            bI0, bI1, aI1, bP0, bP1, bP2, aP1, aP2, _ = self._coef[i]
            r = float(ref[i])
            y = float(meas[i])
            s = st[i]
            e = r - y
            uI = bI0 * e + s[0]
            uP = bP0 * y + s[1]
            s[0] = bI1 * e - aI1 * uI
            s[1] = bP1 * y - aP1 * uP + s[2]
            s[2] = bP2 * y - aP2 * uP
            out[i] = uI + uP
        return out

    # -- block (vectorised) -------------------------------------------------------------
    def simulate(self, ref: np.ndarray, meas: np.ndarray) -> np.ndarray:
        """Voltages (n, 2) for given reference and sensor sequences (n, 2), from the current
        state, which is advanced to the end (as ``n`` calls of :meth:`step`).

        This is the controller run "open" on recorded signals, e.g. to replay a MuJoCo run;
        the closed LTI loop is :func:`twin.model.lti.simulate_closed_loop`.

        Parameters
        ----------
        ref : np.ndarray
            Reference sequence (n, 2) (µm), one row per tick (``1 / fs_hz`` s).
        meas : np.ndarray
            Sensor sequence (n, 2) (µm), same shape as ``ref``.

        Returns
        -------
        np.ndarray
            Drive voltages (n, 2) (V).
        """
        ref = np.asarray(ref, dtype=float)
        meas = np.asarray(meas, dtype=float)
        require(
            ref.ndim == 2 and ref.shape[1] == 2 and meas.shape == ref.shape,
            f"ref and meas must both have shape (n, 2), got {ref.shape} and {meas.shape}",
        )
        if self.mode == "open":
            return ref * self.ff
        u = np.empty_like(ref)
        for i in range(2):
            e = ref[:, i] - meas[:, i]
            uI, zI = signal.lfilter(self.bI[i], self.aI[i], e, zi=self.state[i, :1])
            uP, zP = signal.lfilter(self.bP[i], self.aP[i], meas[:, i], zi=self.state[i, 1:])
            u[:, i] = uI + uP
            self.state[i, :1] = zI
            self.state[i, 1:] = zP
        return u

    # -- LTI form ---------------------------------------------------------------------------
    def axis_ss(self, axis: str) -> control.StateSpace:
        """Controller of one axis as a discrete state-space model, inputs [r, y], output u.

        States in the same order and meaning as ``state[axis]``.

        Parameters
        ----------
        axis : str
            ``"x"`` or ``"y"``.

        Returns
        -------
        control.StateSpace
            Discrete (``dt = 1 / fs_hz`` s), inputs [r, y] (µm), output u (V); three states in mode
            "closed", none (a pure feed-forward gain on r) in mode "open".
        """
        i = AXES.index(axis)
        if self.mode == "open":
            return control.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), [[self.ff[i], 0.0]], dt=self.dt)
        bI0, bI1, aI1, bP0, bP1, bP2, aP1, aP2, _ = self._coef[i]
        # z_I' = bI1 e - aI1 (bI0 e + z_I) ; e = r - y
        A = np.array([[-aI1, 0.0, 0.0], [0.0, -aP1, 1.0], [0.0, -aP2, 0.0]])
        kI = bI1 - aI1 * bI0
        B = np.array([[kI, -kI], [0.0, bP1 - aP1 * bP0], [0.0, bP2 - aP2 * bP0]])
        C = np.array([[1.0, 1.0, 0.0]])
        D = np.array([[bI0, bP0 - bI0]])
        return control.ss(A, B, C, D, dt=self.dt)

    def ss(self) -> control.StateSpace:
        """Both axes: inputs [r_x, r_y, y_x, y_y], outputs [u_x, u_y]; state = ``state.ravel()``."""
        return two_axis_ss(self.axis_ss("x"), self.axis_ss("y"))


def two_axis_ss(sx: control.StateSpace, sy: control.StateSpace) -> control.StateSpace:
    """Two per-axis controllers ([r, y] -> u each) as one: inputs [r_x, r_y, y_x, y_y] (µm),
    outputs [u_x, u_y] (V), states of x then y (a user controller's form, :mod:`controllers.custom`).

    Parameters
    ----------
    sx, sy : control.StateSpace
        Discrete controllers of the x and y axes, 2 inputs [r, y], 1 output u, the same ``dt``.
    """
    require(sx.dt == sy.dt, f"the axes' controllers must have the same dt, got {sx.dt} and {sy.dt}")
    nx, ny = sx.nstates, sy.nstates
    A = np.zeros((nx + ny,) * 2)
    B = np.zeros((nx + ny, 4))
    C = np.zeros((2, nx + ny))
    D = np.zeros((2, 4))
    for k, (s, sl) in enumerate(((sx, slice(0, nx)), (sy, slice(nx, nx + ny)))):
        A[sl, sl] = s.A
        B[sl, k] = np.asarray(s.B)[:, 0]
        B[sl, 2 + k] = np.asarray(s.B)[:, 1]
        C[k, sl] = s.C
        D[k, k] = s.D[0, 0]
        D[k, 2 + k] = s.D[0, 1]
    return control.ss(A, B, C, D, dt=sx.dt)
