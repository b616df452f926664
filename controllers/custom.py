"""User controllers: a user's own x/y position controller in the twin's loop.

A controller runs at the controller rate ``fs_hz`` and maps, at every tick, the reference
and the sensor reading (µm, two axes each) to the two drive voltages (V). It can be

* a **discrete-time python-control** ``StateSpace`` with ``dt = 1 / fs_hz``, inputs
  ``[r_x, r_y, y_x, y_y]`` (µm) and outputs ``[u_x, u_y]`` (V). It is linear, so the twin
  solves the scanner loop through MuJoCo's tick map (:mod:`twin.sim.loop_solve`, the fast
  path) and can shape the scan with the closed loop it forms (:class:`StateSpaceController`);
* any **Python object** with ``reset()`` and ``step(reference_um, sensor_um) -> voltage_v``
  (arrays of 2). The twin cannot see inside it, so the loop runs tick by tick through MuJoCo
  (:class:`ObjectController`, the slow path) and the run's summary says so. An optional
  ``reset_steady(position_um, u_hold_v)`` lets it start at rest away from the centre;

The built-in PPF + integral design (paper Sec. V) is :class:`controllers.discrete.DiscreteController`;
:func:`builtin_statespace` gives it as a python-control ``StateSpace`` of the same form.

Select one on the command line with ``--controller MODULE:FACTORY``: ``FACTORY(stage_config,
fs_hz)`` returns either kind (:func:`load_controller`); a factory that also takes a keyword
``trajectory`` gets the scan's :class:`twin.scan.Trajectory` (to design for its frequencies),
one that takes ``loop`` the run's PPF + integral configuration.
Built-in names (:data:`BUILTIN_CONTROLLERS`): ``internal-model``, the resonant controller of
:mod:`controllers.internal_model` at the pattern's frequencies (``Trajectory.reference_hz``).
"""

from __future__ import annotations


import numpy as np

from twin.core.lazy import lazy_import
from twin.core.errors import ConfigError, require, require_finite_positive
from twin.core.user_code import load_factory
from twin.model.lti import simulate

from .discrete import DiscreteController
from .loops import LoopConfig

control = lazy_import("control")  # python-control, imported at first use (twin.core.lazy)


def builtin_statespace(loop: LoopConfig | None = None, fs_hz: float = 20_000.0) -> control.StateSpace:
    """The built-in PPF + integral controller (:class:`DiscreteController`) as a discrete
    python-control ``StateSpace``: inputs ``[r_x, r_y, y_x, y_y]`` (µm), outputs ``[u_x, u_y]`` (V),
    ``dt = 1 / fs_hz``.

    Parameters
    ----------
    loop : LoopConfig, optional
        Coefficients (default :class:`LoopConfig`, the paper's structure with this project's design).
    fs_hz : float
        Controller rate (Hz).

    Returns
    -------
    control.StateSpace
        Six states (integrator and PPF filter per axis).
    """
    return DiscreteController(loop, fs_hz).ss()


class StateSpaceController:
    """A discrete python-control ``StateSpace`` as the twin's controller (linear: fast path).

    Parameters
    ----------
    sys : control.StateSpace
        Discrete, ``dt = 1 / fs_hz``, 4 inputs ``[r_x, r_y, y_x, y_y]`` (µm), 2 outputs ``[u_x, u_y]`` (V).
    fs_hz : float
        Controller rate (Hz); must equal the stage's ``physics.fs_hz``.
    name : str
        How the run's summary names it.
    """

    mode = "closed"
    kind = "statespace"

    def __init__(self, sys: control.StateSpace, fs_hz: float, name: str = "StateSpace"):
        require(
            isinstance(sys, control.StateSpace),
            f"the controller must be a control.StateSpace, got {type(sys).__name__}",
        )
        fs_hz = require_finite_positive("fs_hz", fs_hz, "Hz")
        dt = sys.dt
        require(
            dt not in (None, 0, True) and abs(float(dt) * fs_hz - 1.0) < 1e-9,
            f"the controller StateSpace must be discrete with dt = 1/fs = {1 / fs_hz:.6g} s, got dt = {dt!r}",
        )
        require(
            sys.ninputs == 4 and sys.noutputs == 2,
            f"the controller StateSpace must have 4 inputs [r_x, r_y, "
            f"y_x, y_y] (µm) and 2 outputs [u_x, u_y] (V), got {sys.ninputs} inputs and {sys.noutputs} outputs",
        )
        A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
        require(all(np.all(np.isfinite(M)) for M in (A, B, C, D)), "the controller StateSpace has non-finite entries")
        self.sys = sys
        self.fs_hz = float(fs_hz)
        self.dt = 1.0 / self.fs_hz
        self.name = name
        self._A, self._B, self._C, self._D = A, B, C, D
        self.reset()

    @property
    def nstates(self) -> int:
        """Number of controller states (the order of ``sys``)."""
        return self._A.shape[0]

    def ss(self) -> control.StateSpace:
        """The controller as given (``state`` is its state vector)."""
        return self.sys

    def reset(self, state=None) -> None:
        """Zero state, or the given state vector.

        Parameters
        ----------
        state : array_like, optional
            State vector of ``sys`` (:attr:`nstates` entries, flattened); ``None`` zeroes the state.

        Raises
        ------
        ConfigError
            When ``state`` has the wrong number of entries.
        """
        if state is None:
            self.state = np.zeros(self.nstates)
            return
        s = np.asarray(state, dtype=float).ravel()
        require(s.shape == (self.nstates,), f"controller state must have {self.nstates} entries, got {s.shape}")
        self.state = s.copy()

    def reset_steady(self, position_um, u_hold_v=None) -> None:
        """The state of a loop at rest at ``position_um`` with the reference there too and the
        output ``u_hold_v`` (V): x = A x + B w, u_hold = C x + D w, w = [p, p], solved in the
        least-squares sense (exact when such a rest exists, e.g. with an integrator per axis).
        Without ``u_hold_v`` the state is the zero-output rest, or zero.

        Parameters
        ----------
        position_um : array_like
            Rest position (2,) of the loop (µm), also the reference and the sensor reading.
        u_hold_v : array_like, optional
            Output voltages (2,) held at rest (V); default zero.
        """
        p = np.asarray(position_um, dtype=float).reshape(2)
        w = np.concatenate([p, p])
        n = self.nstates
        if n == 0:
            self.state = np.zeros(0)
            return
        rhs_u = (np.zeros(2) if u_hold_v is None else np.asarray(u_hold_v, dtype=float).reshape(2)) - self._D @ w
        M = np.vstack([np.eye(n) - self._A, self._C])
        rhs = np.concatenate([self._B @ w, rhs_u])
        self.state = np.linalg.lstsq(M, rhs, rcond=None)[0]

    def step(self, ref, meas) -> np.ndarray:
        """Voltages (2,) for reference ``ref`` (2,) and sensor reading ``meas`` (2,) (µm).

        One controller tick (``1 / fs_hz`` s): the output u = C x + D w is computed from the current
        state, then the state is advanced.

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
        w = np.array([ref[0], ref[1], meas[0], meas[1]], dtype=float)
        u = self._C @ self.state + self._D @ w
        self.state = self._A @ self.state + self._B @ w
        return u

    def simulate(self, ref: np.ndarray, meas: np.ndarray) -> np.ndarray:
        """Voltages (n, 2) for reference and sensor sequences (n, 2), from the current state,
        which is advanced to the end (as ``n`` calls of :meth:`step`).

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
        ref, meas = np.asarray(ref, dtype=float), np.asarray(meas, dtype=float)
        require(
            ref.ndim == 2 and ref.shape[1] == 2 and meas.shape == ref.shape,
            f"ref and meas must both have shape (n, 2), got {ref.shape} and {meas.shape}",
        )
        y, self.state = simulate(self.sys, np.hstack([ref, meas]), self.state)
        return y

    def describe(self) -> dict:
        """Scalar description for ``summary.json``."""
        return {"kind": self.kind, "name": self.name, "states": self.nstates, "fs_hz": self.fs_hz}


class ObjectController:
    """A Python object with ``reset()`` and ``step(reference_um, sensor_um) -> voltage_v`` as the
    twin's controller (not linear: the loop runs tick by tick).

    Parameters
    ----------
    obj : object
        The controller. ``step`` gets two arrays of 2 (µm) and returns 2 voltages (V);
        ``reset()`` puts it in its initial state; an optional ``reset_steady(position_um,
        u_hold_v)`` puts it at rest at a position holding the given voltages.
    fs_hz : float
        Controller rate (Hz); must equal the stage's ``physics.fs_hz``.
    name : str
        How the run's summary names it.
    """

    mode = "closed"
    kind = "object"

    def __init__(self, obj, fs_hz: float, name: str | None = None):
        for method in ("reset", "step"):
            require(
                callable(getattr(obj, method, None)),
                f"the controller object {type(obj).__name__} has no "
                f"{method}() method (it needs reset() and step(reference_um, sensor_um) -> voltage_v)",
            )
        fs_hz = require_finite_positive("fs_hz", fs_hz, "Hz")
        self.obj = obj
        self.fs_hz = float(fs_hz)
        self.dt = 1.0 / self.fs_hz
        self.name = name or type(obj).__name__
        self.state = np.zeros(0)

    def reset(self, state=None) -> None:
        """``obj.reset()``: the object's initial state.

        Parameters
        ----------
        state : object, optional
            Ignored (the object's state is not visible); accepted for the interface of the other
            controllers.
        """
        self.obj.reset()

    def reset_steady(self, position_um, u_hold_v=None) -> None:
        """``obj.reset_steady(position_um, u_hold_v)`` where the object has it, else ``obj.reset()``.

        Parameters
        ----------
        position_um : array_like
            Rest position (2,) of the loop (µm), passed on as a float array.
        u_hold_v : array_like, optional
            Voltages (2,) held at rest (V), passed on as a float array (or ``None``).
        """
        fn = getattr(self.obj, "reset_steady", None)
        if callable(fn):
            fn(
                np.asarray(position_um, dtype=float).reshape(2),
                None if u_hold_v is None else np.asarray(u_hold_v, dtype=float).reshape(2),
            )
        else:
            self.obj.reset()

    def step(self, ref, meas) -> np.ndarray:
        """Voltages (2,) from ``obj.step(ref, meas)`` for one controller tick (``1 / fs_hz`` s).

        Parameters
        ----------
        ref : array_like
            Reference ``[r_x, r_y]`` (µm), passed on as a float array.
        meas : array_like
            Sensor reading ``[y_x, y_y]`` (µm), passed on as a float array.

        Returns
        -------
        np.ndarray
            Drive voltages ``[u_x, u_y]`` (V).

        Raises
        ------
        ConfigError
            When the object does not return 2 voltages.
        """
        u = np.asarray(self.obj.step(np.asarray(ref, dtype=float), np.asarray(meas, dtype=float)), dtype=float)
        if u.shape != (2,):
            raise ConfigError(f"controller {self.name}.step returned shape {u.shape}; it must return 2 voltages (V)")
        return u

    def describe(self) -> dict:
        """Scalar description for ``summary.json``."""
        return {"kind": self.kind, "name": self.name, "fs_hz": self.fs_hz}


def as_controller(obj, fs_hz: float, name: str | None = None):
    """Wrap what a controller factory returned: a ``StateSpace`` -> :class:`StateSpaceController`,
    a :class:`DiscreteController` or an already wrapped one as it is, an object with
    ``reset``/``step`` -> :class:`ObjectController`.

    Parameters
    ----------
    obj : object
        What a controller factory returned.
    fs_hz : float
        Controller rate (Hz).
    name : str, optional
        How the run's summary names it.
    """
    if isinstance(obj, (DiscreteController, StateSpaceController, ObjectController)):
        return obj
    if isinstance(obj, control.StateSpace):
        return StateSpaceController(obj, fs_hz, name or "StateSpace")
    if isinstance(obj, (control.TransferFunction,)):
        raise ConfigError(
            "the controller factory returned a TransferFunction: return a discrete control.StateSpace "
            "(control.ss(tf)) with inputs [r_x, r_y, y_x, y_y] and outputs [u_x, u_y]"
        )
    return ObjectController(obj, fs_hz, name)


#: built-in user-controller factories, by the name ``--controller`` takes
BUILTIN_CONTROLLERS = {"internal-model": "controllers.internal_model:make"}


def load_controller(spec: str, stage_config, fs_hz: float, trajectory=None, loop=None):
    """The controller named by ``MODULE:FACTORY`` or a built-in name (``--controller``), built for this stage.

    ``MODULE`` is a dotted module name (on ``sys.path``, or a module a ``--plugin`` loaded) or
    a ``.py`` file; ``FACTORY(stage_config, fs_hz)`` returns a ``StateSpace`` or an object with
    ``reset``/``step``; a factory with a ``trajectory`` keyword also gets the scan. Errors name
    the spec and the reason (:class:`ConfigError`).

    Parameters
    ----------
    spec : str
        ``MODULE:FACTORY``, or a key of :data:`BUILTIN_CONTROLLERS` (e.g. ``internal-model``).
    stage_config : twin.core.parameters.StageConfig
        The stage the controller is for (the factory may design against it).
    fs_hz : float
        Controller rate (Hz).
    trajectory : twin.scan.Trajectory, optional
        The scan, for factories that take a ``trajectory`` keyword.
    loop : controllers.loops.LoopConfig, optional
        The run's PPF + integral configuration (``--set controller.*``), for factories that
        take a ``loop`` keyword (the internal model keeps its PPF).
    """
    name = spec
    spec = BUILTIN_CONTROLLERS.get(spec, spec)
    if not isinstance(spec, str) or ":" not in spec:
        raise ConfigError(
            f"--controller expects MODULE:FACTORY (e.g. examples.statespace_controller:make) or a "
            f"built-in name ({', '.join(BUILTIN_CONTROLLERS)}), got {spec!r}"
        )
    factory, accepted = load_factory(spec, "--controller", "afm_twin_controller", ("stage_config", "fs_hz"))
    extra = {k: v for k, v in (("trajectory", trajectory), ("loop", loop)) if k in accepted and v is not None}
    try:
        made = factory(stage_config, fs_hz, **extra)
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(f"--controller {spec}: the factory failed: {type(exc).__name__}: {exc}") from None
    return as_controller(made, fs_hz, name=name)
