"""The z loop of constant-force contact mode: PI on the deflection error, designed on the z plant.

In constant-force mode the z actuator holds the lever's deflection at a set-point; the image
is the height the z actuator had to move (the sample rides on the tube, so a higher surface
makes the loop retract it). At every controller tick the loop reads the deflection signal d
(nm) and drives the tube's z electrode (V)::

    e = d - z.setpoint_nm                       deflection error (nm): the error image
    u_z = -(K_p + K_i T z / (z - 1)) N(z) e     PI (backward-Euler integral, as the x/y
                                                integrator) and the optional notch N

The plant from the z drive to the deflection, with the tip resting on a face, is the tube's
axial mode (``scanner.z``; docs/physics.md#the-z-axis): the lever only follows the surface,
so d = g wn^2 / (s^2 + 2 zeta wn s + wn^2) u_z, sampled with a zero-order hold
(:func:`z_plant`). The notch (``z.notch``, on by default) cancels the lightly damped mode
and puts a damped pair (``z.notch_zeta``) in its place, Tustin pre-warped at the mode: with
a PI alone the gain margin at the mode limits the loop to ~zeta f_n (80 Hz for the
default tube), the reason the paper gives for imaging at constant height.

:func:`design_z_loop` returns the discrete python-control ``StateSpace`` of the controller
and its margins: the integral gain is the highest with gain margin >= ``z.min_gain_margin_db``
and phase margin >= ``z.min_phase_margin_deg`` (``z.bandwidth_hz = 0``, the default), or
the one that puts the loop's crossover at ``z.bandwidth_hz`` (refused, naming the largest
allowed, when it breaks the margins). The same margin rule designs the x/y integrators
(:mod:`controllers.design`).

A **user z controller**: ``z.controller = "MODULE:FACTORY"`` (``--z-controller``), ``FACTORY(stage_config,
z_config, fs_hz)`` returns a discrete ``StateSpace`` (input e in nm, output u_z in V, the
sign included: u_z = K e) or an object with ``reset_steady(u_hold_v)`` and
``step(error_nm) -> voltage_v`` (:func:`load_z_controller`). ``examples/z_controller.py`` is one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.core.lazy import lazy_import
from twin.core.config import param, section
from twin.core.errors import ConfigError, SimulationError, require, require_finite_positive
from twin.core.user_code import load_factory

from .design import bandwidth_hz, margins

control = lazy_import("control")  # python-control, imported at first use (twin.core.lazy)

#: the feedback modes (``imaging.feedback``)
FEEDBACKS = ("constant-height", "constant-force")


@dataclass
class ZLoopConfig:
    """The constant-force z loop (``--set z.*``).

    Attributes
    ----------
    setpoint_nm : float
        Deflection set-point, nm (the force is ``lever.k_n_per_m`` times it).
    bandwidth_hz : float
        Crossover of the loop, Hz; 0 = the highest the margins allow.
    kp_v_per_nm : float
        Proportional gain, V/nm (>= 0).
    notch : bool
        Cancel the z mode with a notch before the PI.
    notch_zeta : float
        Damping ratio of the pole pair the notch puts in place of the mode, 1.
    min_gain_margin_db, min_phase_margin_deg : float
        The margins the design keeps (dB, deg).
    controller : str
        ``MODULE:FACTORY`` of a user z controller; empty for the built-in PI.
    """

    setpoint_nm: float = param(
        20.0,
        "nm",
        "4 nN at lever.k_n_per_m = 0.2 N/m: the constant-height preload's force "
        "(not in the paper; contact mode on SiO2 runs at nN)",
        "guess",
    )
    bandwidth_hz: float = param(
        0.0,
        "Hz",
        "0 = the highest crossover with z.min_gain_margin_db and "
        "z.min_phase_margin_deg (the x/y integrators' rule, controllers.design)",
        "choice",
    )
    kp_v_per_nm: float = param(
        0.0,
        "V/nm",
        "integral action only: below the z mode the plant is flat, and a proportional term only adds gain at the mode",
        "choice",
    )
    notch: bool = param(
        True,
        "1",
        "notch at the z mode, the usual step in fast AFM z loops (Schitter et al., IEEE "
        "TCST 15(5) 2007; Kodera et al., RSI 76, 053708, 2005); without it the PI stays near "
        "zeta f_n",
        "choice",
    )
    notch_zeta: float = param(
        0.7, "1", "damping of the pole pair that replaces the z mode (a well-damped pair)", "choice"
    )
    min_gain_margin_db: float = param(
        6.0, "dB", "the x/y design's gain margin (control-feasibility: GM >= 6 dB)", "choice"
    )
    min_phase_margin_deg: float = param(45.0, "deg", "the x/y design's phase margin (PM >= 45 deg)", "choice")
    controller: str = param("", "", "MODULE:FACTORY of a user z controller; empty = the built-in PI", "choice")

    def validate(self) -> "ZLoopConfig":
        """Raise :class:`ConfigError` when a field is out of range; returns ``self``.

        ``setpoint_nm`` > 0, ``bandwidth_hz`` >= 0, ``kp_v_per_nm`` >= 0, ``notch_zeta`` in
        (0, 2], ``min_gain_margin_db`` in [0, 40], ``min_phase_margin_deg`` in [0, 89].
        """
        require_finite_positive("z.setpoint_nm", self.setpoint_nm, "nm (the tip must press on the sample)")
        require(
            math.isfinite(self.bandwidth_hz) and self.bandwidth_hz >= 0,
            f"z.bandwidth_hz must be >= 0 Hz (0 = the highest the margins allow), got {self.bandwidth_hz}",
        )
        require(
            math.isfinite(self.kp_v_per_nm) and self.kp_v_per_nm >= 0,
            f"z.kp_v_per_nm must be >= 0 V/nm, got {self.kp_v_per_nm}",
        )
        require(isinstance(self.notch, bool), f"z.notch must be true or false, got {self.notch!r}")
        require(
            math.isfinite(self.notch_zeta) and 0 < self.notch_zeta <= 2,
            f"z.notch_zeta must be in (0, 2], got {self.notch_zeta}",
        )
        require(
            math.isfinite(self.min_gain_margin_db) and 0 <= self.min_gain_margin_db <= 40,
            f"z.min_gain_margin_db must be in [0, 40] dB, got {self.min_gain_margin_db}",
        )
        require(
            math.isfinite(self.min_phase_margin_deg) and 0 <= self.min_phase_margin_deg <= 89,
            f"z.min_phase_margin_deg must be in [0, 89] deg, got {self.min_phase_margin_deg}",
        )
        require(
            isinstance(self.controller, str) and (not self.controller or ":" in self.controller),
            f"z.controller must be MODULE:FACTORY or empty, got {self.controller!r}",
        )
        return self


@dataclass
class ZLoopSection:
    """Wrapper so scenario overrides read ``z.<...>`` (:meth:`twin.app.scenario.Run.config_for`).

    Attributes
    ----------
    z : ZLoopConfig
        The z loop.
    """

    z: ZLoopConfig = section(ZLoopConfig)

    def validate(self) -> "ZLoopSection":
        """Check the wrapped :class:`ZLoopConfig`; returns ``self``."""
        self.z.validate()
        return self


def z_plant(stage_config, fs_hz: float | None = None) -> control.TransferFunction:
    """The z plant, z drive (V) -> deflection (nm) with the tip resting on a face: the axial mode.

    Parameters
    ----------
    stage_config : twin.core.parameters.StageConfig
        Uses ``scanner.z`` (and ``physics.fs_hz`` when ``fs_hz`` is None).
    fs_hz : float, optional
        Sample with a zero-order hold at this rate (Hz); ``0`` = the continuous plant.

    Returns
    -------
    control.TransferFunction
        Continuous (s) or discrete (``dt = 1 / fs_hz``).
    """
    zc = stage_config.scanner.z
    wn = 2 * math.pi * zc.f_n_hz
    g = control.tf([zc.gain_nm_per_v * wn**2], [1.0, 2 * zc.zeta * wn, wn**2])
    fs = stage_config.physics.fs_hz if fs_hz is None else fs_hz
    return g if fs == 0 else control.sample_system(g, 1.0 / fs, "zoh")


def notch_filter(stage_config, zeta_to: float, fs_hz: float) -> control.TransferFunction:
    """N(z): the z mode's poles cancelled, a pole pair of damping ``zeta_to`` in their place
    (unit DC gain), Tustin pre-warped at the mode.

    Parameters
    ----------
    stage_config : twin.core.parameters.StageConfig
        Uses ``scanner.z.f_n_hz`` and ``scanner.z.zeta``.
    zeta_to : float
        Damping ratio of the new pole pair.
    fs_hz : float
        Controller rate (Hz).
    """
    zc = stage_config.scanner.z
    wn = 2 * math.pi * zc.f_n_hz
    n = control.tf([1.0, 2 * zc.zeta * wn, wn**2], [1.0, 2 * zeta_to * wn, wn**2])
    return control.sample_system(n, 1.0 / fs_hz, "tustin", prewarp_frequency=wn)


def pi_controller(ki_v_per_nm_s: float, kp_v_per_nm: float, fs_hz: float) -> control.TransferFunction:
    """C(z) = K_p + K_i T z / (z - 1): the backward-Euler PI, error (nm) -> drive (V), positive.

    Parameters
    ----------
    ki_v_per_nm_s : float
        Integral gain (V per nm s).
    kp_v_per_nm : float
        Proportional gain (V/nm).
    fs_hz : float
        Controller rate (Hz).
    """
    T = 1.0 / fs_hz
    return control.tf([kp_v_per_nm + ki_v_per_nm_s * T, -kp_v_per_nm], [1.0, -1.0], T)


def design_grid(stage_config, fs_hz: float, n: int = 4000) -> np.ndarray:
    """Frequencies (Hz) for the margins: log-spaced to Nyquist, dense around the z mode.

    Parameters
    ----------
    stage_config : twin.core.parameters.StageConfig
        Uses ``scanner.z.f_n_hz``.
    fs_hz : float
        Controller rate (Hz).
    n : int
        Log-spaced points.
    """
    f_n = stage_config.scanner.z.f_n_hz
    nyq = fs_hz / 2
    base = np.geomspace(0.1, nyq * 0.9999, n)
    near = f_n * (1 + np.linspace(-0.2, 0.2, 2001)) if f_n < nyq else np.empty(0)
    return np.unique(np.concatenate([base, near[(near > 0) & (near < nyq)]]))


@dataclass
class ZLoopDesign:
    """A z loop's controller and what it achieves.

    Attributes
    ----------
    controller : control.StateSpace
        Discrete, error (nm) -> u_z (V), the sign included (u_z = K e, negative feedback).
    ki_v_per_nm_s, kp_v_per_nm : float
        The PI's gains.
    notch : bool
        Whether the notch is in.
    gm_db, pm_deg : float
        Gain and phase margins of the loop.
    crossover_hz : float
        Unity-gain crossover of the loop (Hz).
    bandwidth_hz : float
        Closed-loop -3 dB bandwidth of T = L / (1 + L) (Hz): how fast the height follows the topography.
    max_ki_v_per_nm_s : float
        The largest integral gain the margins allow.
    """

    controller: control.StateSpace
    ki_v_per_nm_s: float
    kp_v_per_nm: float
    notch: bool
    gm_db: float
    pm_deg: float
    crossover_hz: float
    bandwidth_hz: float
    max_ki_v_per_nm_s: float

    def runnable(self, fs_hz: float) -> "ZController":
        """A fresh :class:`ZController` of this design (its own state), for one run.

        Parameters
        ----------
        fs_hz : float
            Controller rate (Hz).
        """
        return ZController(self.controller, fs_hz, "PI + notch" if self.notch else "PI")

    def summary(self) -> dict:
        """Plain data for ``summary.json``."""
        return {
            "ki_v_per_nm_s": self.ki_v_per_nm_s,
            "kp_v_per_nm": self.kp_v_per_nm,
            "notch": self.notch,
            "gm_db": self.gm_db,
            "pm_deg": self.pm_deg,
            "crossover_hz": self.crossover_hz,
            "bandwidth_hz": self.bandwidth_hz,
            "max_ki_v_per_nm_s": self.max_ki_v_per_nm_s,
        }


def _loop(stage_config, z: ZLoopConfig, fs_hz: float, ki: float):
    """C N P (discrete TF) for integral gain ``ki``."""
    c = pi_controller(ki, z.kp_v_per_nm, fs_hz)
    if z.notch:
        c = c * notch_filter(stage_config, z.notch_zeta, fs_hz)
    return c, c * z_plant(stage_config, fs_hz)


def _evaluate(stage_config, z, fs_hz, ki, f):
    c, L = _loop(stage_config, z, fs_hz, ki)
    Lf = control.frequency_response(L, 2 * math.pi * f).complex
    Lf = np.asarray(Lf).reshape(-1)
    m = margins(Lf, f)
    stable = bool(np.all(np.abs(control.poles(control.feedback(L, 1))) < 1))
    return c, Lf, m, stable


def design_z_loop(stage_config, z: ZLoopConfig | None = None, fs_hz: float | None = None) -> ZLoopDesign:
    """Design the built-in z loop (PI + optional notch) on :func:`z_plant`.

    Parameters
    ----------
    stage_config : twin.core.parameters.StageConfig
        The stage (``scanner.z``, ``physics.fs_hz``).
    z : ZLoopConfig, optional
        The loop's settings (default :class:`ZLoopConfig`).
    fs_hz : float, optional
        Controller rate (Hz); default ``physics.fs_hz``.

    Raises
    ------
    ConfigError
        ``z.bandwidth_hz`` breaks the margins (the message names the largest crossover allowed).
    """
    z = (z or ZLoopConfig()).validate()
    fs = stage_config.physics.fs_hz if fs_hz is None else float(fs_hz)
    f = design_grid(stage_config, fs)
    g = stage_config.scanner.z.gain_nm_per_v

    def ok(ki):
        _, _, m, stable = _evaluate(stage_config, z, fs, ki, f)
        return stable and m["gm_db"] >= z.min_gain_margin_db and m["pm_deg"] >= z.min_phase_margin_deg

    # the largest feasible integral gain: bisection between a tiny one (feasible) and an infeasible one
    lo = 2 * math.pi * 0.1 / g
    require(
        ok(lo),
        f"the z loop cannot meet GM >= {z.min_gain_margin_db} dB and PM >= {z.min_phase_margin_deg} deg "
        f"even at a 0.1 Hz crossover (z.kp_v_per_nm = {z.kp_v_per_nm} too high?)",
    )
    hi = lo
    while ok(hi) and hi < 1e9:
        lo, hi = hi, hi * 2
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        if hi / lo < 1 + 1e-6:
            break
    ki_max = lo
    ki = ki_max
    if z.bandwidth_hz > 0:
        ki = _ki_for_crossover(stage_config, z, fs, z.bandwidth_hz, f)
        if ki > ki_max * (1 + 1e-6):
            fc_max = _evaluate(stage_config, z, fs, ki_max, f)[2]["f_pm_hz"]
            raise ConfigError(
                f"z.bandwidth_hz = {z.bandwidth_hz:g} Hz breaks the z loop's margins (GM >= "
                f"{z.min_gain_margin_db:g} dB, PM >= {z.min_phase_margin_deg:g} deg): the largest "
                f"crossover allowed is {fc_max:.0f} Hz{'' if z.notch else ' without the notch (z.notch = true raises it)'}"
            )
    c, Lf, m, _ = _evaluate(stage_config, z, fs, ki, f)
    T = Lf / (1 + Lf)
    K = -control.ss(c)
    return ZLoopDesign(
        controller=K,
        ki_v_per_nm_s=ki,
        kp_v_per_nm=z.kp_v_per_nm,
        notch=z.notch,
        gm_db=m["gm_db"],
        pm_deg=m["pm_deg"],
        crossover_hz=m["f_pm_hz"],
        bandwidth_hz=bandwidth_hz(T, f, ref_gain=1.0),
        max_ki_v_per_nm_s=ki_max,
    )


def _ki_for_crossover(stage_config, z, fs, fc_hz, f) -> float:
    """The integral gain with |L| = 1 at ``fc_hz`` (|L| is proportional to K_i when K_p = 0; else solved)."""
    from scipy.optimize import brentq

    w = np.array([2 * math.pi * fc_hz])

    def mag(ki):
        _, L = _loop(stage_config, z, fs, ki)
        return abs(complex(np.asarray(control.frequency_response(L, w).complex).reshape(-1)[0])) - 1.0

    lo, hi = 1e-9, 1.0
    while mag(hi) < 0 and hi < 1e12:
        hi *= 4
    return float(brentq(mag, lo, hi, xtol=1e-12, rtol=1e-12)) if mag(lo) < 0 else lo


class ZController:
    """A discrete SISO ``StateSpace`` (error nm -> u_z V) run tick by tick by the stage.

    Parameters
    ----------
    sys : control.StateSpace
        Discrete at the controller rate, one input, one output, u_z = K e.
    fs_hz : float
        Controller rate (Hz).
    name : str
        How the summary names it.
    """

    kind = "statespace"

    def __init__(self, sys: control.StateSpace, fs_hz: float, name: str = "PI"):
        require(
            isinstance(sys, control.StateSpace) and sys.ninputs == 1 and sys.noutputs == 1,
            "the z controller must be a SISO control.StateSpace (error nm -> u_z V)",
        )
        require(
            sys.dt not in (0, None, True) and abs(float(sys.dt) * fs_hz - 1) < 1e-9,
            f"the z controller must be discrete with dt = 1 / physics.fs_hz = {1 / fs_hz:g} s, got dt = {sys.dt}",
        )
        self.sys = sys
        self.A, self.B = np.asarray(sys.A, float), np.asarray(sys.B, float).reshape(-1)
        self.C, self.D = np.asarray(sys.C, float).reshape(-1), float(np.asarray(sys.D).reshape(-1)[0])
        self.fs_hz = fs_hz
        self.name = name
        self.x = np.zeros(len(self.A))

    def reset_steady(self, u_hold_v: float) -> None:
        """At rest with zero error, holding ``u_hold_v``: x = A x and C x = u (least squares).

        Parameters
        ----------
        u_hold_v : float
            The drive voltage to hold (V).
        """
        n = len(self.A)
        if n == 0:
            return
        M = np.vstack([self.A - np.eye(n), self.C.reshape(1, -1)])
        rhs = np.concatenate([np.zeros(n), [u_hold_v]])
        self.x = np.linalg.lstsq(M, rhs, rcond=None)[0]

    def step(self, error_nm: float) -> float:
        """The drive (V) for this tick's deflection error (nm); advances the state.

        Parameters
        ----------
        error_nm : float
            Deflection minus set-point (nm).
        """
        u = float(self.C @ self.x + self.D * error_nm)
        self.x = self.A @ self.x + self.B * error_nm
        return u

    def describe(self) -> dict:
        """Plain data for ``summary.json``."""
        return {"name": self.name, "kind": self.kind, "states": len(self.A)}


class ObjectZController:
    """A user z controller that is a Python object (``reset_steady`` and ``step``), checked for finite voltages.

    Parameters
    ----------
    obj : object
        With ``reset_steady(u_hold_v)`` and ``step(error_nm) -> voltage_v``.
    name : str
        How the summary names it.
    """

    kind = "object"

    def __init__(self, obj, name: str):
        for m in ("reset_steady", "step"):
            require(callable(getattr(obj, m, None)), f"z controller {name}: it has no {m}() method")
        self.obj, self.name = obj, name

    def reset_steady(self, u_hold_v: float) -> None:
        """Forwarded to the object.

        Parameters
        ----------
        u_hold_v : float
            The drive voltage to hold at rest (V).
        """
        self.obj.reset_steady(u_hold_v)

    def step(self, error_nm: float) -> float:
        """Forwarded to the object; a non-finite voltage is an error naming the controller.

        Parameters
        ----------
        error_nm : float
            Deflection minus set-point (nm).
        """
        u = float(self.obj.step(error_nm))
        if not math.isfinite(u):
            raise SimulationError(f"z controller {self.name} returned a non-finite voltage ({u})", 0.0)
        return u

    def describe(self) -> dict:
        """Plain data for ``summary.json``."""
        return {"name": self.name, "kind": self.kind}


def load_z_controller(stage_config, z: ZLoopConfig, fs_hz: float):
    """The z loop's controller: the built-in design, or ``z.controller``'s factory (a user z controller).

    Parameters
    ----------
    stage_config : twin.core.parameters.StageConfig
        The stage.
    z : ZLoopConfig
        The z loop's settings.
    fs_hz : float
        Controller rate (Hz).

    Returns
    -------
    (controller, ZLoopDesign or None)
        The runnable controller (:class:`ZController` or :class:`ObjectZController`) and the
        built-in design (None for a user controller).
    """
    if not z.controller:
        d = design_z_loop(stage_config, z, fs_hz)
        return d.runnable(fs_hz), d
    spec = z.controller
    factory, _ = load_factory(spec, "z.controller", "afm_twin_z_controller", ("stage_config", "z_config", "fs_hz"))
    try:
        made = factory(stage_config, z, fs_hz)
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError(f"z.controller {spec}: the factory failed: {type(exc).__name__}: {exc}") from None
    if isinstance(made, control.TransferFunction):
        raise ConfigError(
            f"z.controller {spec}: return a discrete control.StateSpace (control.ss(tf)), not a TransferFunction"
        )
    if isinstance(made, control.StateSpace):
        return ZController(made, fs_hz, spec), None
    return ObjectZController(made, spec), None
