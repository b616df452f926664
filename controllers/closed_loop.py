"""The closed loop as a model for input shaping and inversion (2x2, coupling included).

A scan is shaped from a model of the closed loop r -> y (sensor). On the twin the natural
model is the LTI closed loop of the configured stage (:func:`twin.model.lti.closed_loop`), which
the MuJoCo co-simulation matches to picometres: the equivalent of identifying the closed
loop perfectly. A plant without coupling (the paper's two SISO models) gives diagonal T.

Why 2x2: with the stage's -30 dB force coupling, the closed-loop cross terms reach about
-26 dB at 180 Hz (the PPF's 1/(1 - K G) raises them above the open loop's), so a per-axis
(SISO) correction leaves ~0.1 µm of radial error on a 6 µm, 180 Hz spiral.

* CAV (:meth:`ClosedLoopModel.cav_equivalents`): the desired output is
  Re(r e^{j theta} [1, -j]); the command Re(r e^{j theta} T(j w)^-1 [1, -j]) gives it in
  steady state. Written per axis as an equivalent scalar response, it feeds
  :func:`controllers.shaping.shape_cav` unchanged (phase = its angle, amplitude = its modulus).
* CLV (:meth:`ClosedLoopModel.invert`): per-axis stable inversion
  (:func:`controllers.inversion.invert`) inside a fixed-point iteration on the coupling,
  c <- T_d^-1 (d - T_o c), T_d / T_o the diagonal / off-diagonal parts (it converges when
  |T_o / T_d| < 1, here <= 0.13 at every frequency).
  Zeros of the diagonal models close to z = -1 (the ZOH's sampling zero, |z| ~ 0.9995) have
  an inverse that rings at the Nyquist rate for thousands of samples with hundreds of µm;
  they are replaced by their DC gain (as in Tomizuka's ZPETC), which costs < 0.1 % of gain
  and half a sample of phase at 180 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.core.lazy import lazy_import
from twin.core.errors import ConfigError, require
from twin.model.lti import StagePlant, closed_loop, freqresp, simulate

from .discrete import DiscreteController
from .loops import LoopConfig

control = lazy_import("control")  # python-control, imported at first use (twin.core.lazy)

#: zeros within this distance of |z| = 1 in the left half plane are not inverted
SAMPLING_ZERO_BAND = 0.05
#: a Markov parameter below this fraction of the largest one is a rounding residue, not a path
MARKOV_REL_TOL = 1e-9


def markov_relative_degree(T: control.StateSpace, rel_tol: float = MARKOV_REL_TOL) -> int:
    """Samples of delay from input to output of a discrete SISO state space, from its Markov
    parameters: the index of the first of D, CB, CAB, ... that is not zero.

    The transfer function's polynomials cannot tell this reliably: ``ss2tf`` leaves a rounding
    residue of order eps x max|den| (1e-14 on a 15-state loop) where the coefficient is exactly
    zero, which makes the model one sample faster than it is, with a zero near infinity whose
    inverse has a wrong static gain (8e-4 on the x loop, 2 nm on a CLV spiral; how large depends
    on the BLAS kernel the machine uses).

    Parameters
    ----------
    T : control.StateSpace
        Discrete SISO model.
    rel_tol : float
        A Markov parameter below ``rel_tol`` times the largest of the first ``n + 1`` counts as
        zero (dimensionless).
    """
    A, B, C, D = (np.asarray(m, float) for m in (T.A, T.B, T.C, T.D))
    markov = [float(D[0, 0])]
    x = B
    for _ in range(A.shape[0]):
        markov.append(float((C @ x)[0, 0]))
        x = A @ x
    scale = max(abs(m) for m in markov)
    return next((k for k, m in enumerate(markov) if abs(m) > rel_tol * scale), len(markov))


def inversion_polynomials(T: control.StateSpace, band: float = SAMPLING_ZERO_BAND):
    """z^-1 polynomials ``(b, a)`` of a discrete SISO model with its near-Nyquist zeros
    (Re z < 0, | |z| - 1 | < ``band``) replaced by their DC gain; also returns the dropped zeros.

    Parameters
    ----------
    T : control.StateSpace
        Discrete SISO model (e.g. one axis' closed loop r_i -> y_i, :meth:`ClosedLoopModel.diagonal`).
    band : float
        Half-width of the band around |z| = 1 (dimensionless, in the z-plane) in which a zero with
        Re z < 0 is dropped (default :data:`SAMPLING_ZERO_BAND`).

    Returns
    -------
    (b, a) : tuple of np.ndarray
        Numerator and denominator in powers of z^-1 (same length, ``a[0] = 1``); the numerator keeps
        the relative degree (leading zeros) and the DC gain of ``T``.
    dropped : np.ndarray
        The dropped zeros (complex; empty when none).
    """
    from .inversion import polynomials

    p = polynomials(control.tf(T))
    # the polynomial's leading coefficients below the state space's relative degree are rounding
    # residues (markov_relative_degree); drop them
    d = max(p.relative_degree, markov_relative_degree(T))
    bz = p.b[d:]
    z = np.roots(bz) if bz.size > 1 else np.zeros(0, complex)
    drop = np.array([v for v in z if v.real < 0 and abs(abs(v) - 1) < band])
    keep = np.array([v for v in z if not (v.real < 0 and abs(abs(v) - 1) < band)])
    k = bz[0] * float(np.real(np.prod(1 - drop))) if drop.size else bz[0]
    nb = np.real(np.poly(keep)) * k if keep.size else np.array([k])
    b = np.concatenate([np.zeros(d), nb])
    b = np.concatenate([b, np.zeros(len(p.a) - len(b))]) if len(b) < len(p.a) else b
    return (b, p.a), drop


@dataclass
class InversionResult:
    """Result of :meth:`ClosedLoopModel.invert`.

    Attributes
    ----------
    cmd_um : np.ndarray
        (n, 2) command (reference for x and y, µm), clipped to ``cmd_limit_um``.
    clipped : int
        Number of clipped samples (both axes counted).
    iterations : int
        Fixed-point iterations on the coupling that were run (0 without coupling or with ``mimo=False``).
    coupling_residual_um : float
        Largest change of the command in the last iteration (µm; 0 without iterations).
    dropped_zeros : dict
        Per axis (``"x"``, ``"y"``), the near-Nyquist zeros replaced by their DC gain, as
        ``[real, imag]`` pairs (:func:`inversion_polynomials`).
    """

    cmd_um: np.ndarray  # (n, 2) command (clipped)
    clipped: int  # number of clipped samples (both axes)
    iterations: int
    coupling_residual_um: float  # max change of the command in the last iteration
    dropped_zeros: dict


class ClosedLoopModel:
    """Discrete closed loop of a :class:`twin.model.lti.StagePlant` with a loop configuration.

    Parameters
    ----------
    plant : StagePlant
        The stage's LTI plant (both axes; force coupling included when ``rho > 0``).
    loop : LoopConfig
        Run in mode "closed" (open-loop shaping would be G^-1, not modelled here).
    fs_hz : float
        Controller rate (Hz).
    controller : optional
        A linear controller with ``ss()`` (e.g. :class:`controllers.custom.StateSpaceController`)
        instead of the built-in PPF + integral loop of ``loop``.
    """

    def __init__(self, plant: StagePlant, loop: LoopConfig, fs_hz: float, controller=None):
        require(loop.mode == "closed", f"ClosedLoopModel needs controller.mode 'closed', got {loop.mode!r}")
        self.plant = plant
        self.loop = loop
        self.fs_hz = float(fs_hz)
        # a linear user controller (controllers.custom) replaces the built-in one
        self.controller = DiscreteController(loop, fs_hz) if controller is None else controller
        self.builtin = controller is None
        cl = closed_loop(plant, self.controller)
        self.sys = control.ss(cl.A, cl.B, np.asarray(cl.C)[:2], np.asarray(cl.D)[:2], dt=cl.dt)  # r -> sensor
        self.coupled = plant.rho > 0

    def siso(self, i: int, j: int) -> control.StateSpace:
        """r_j -> y_i as a discrete SISO state-space model.

        Parameters
        ----------
        i : int
            Output index (0 = x, 1 = y sensor).
        j : int
            Input index (0 = x, 1 = y reference).

        Returns
        -------
        control.StateSpace
            The full-order channel (all states of the closed loop, sample time ``1 / fs_hz`` s).
        """
        return control.ss(
            self.sys.A,
            np.asarray(self.sys.B)[:, j : j + 1],
            np.asarray(self.sys.C)[i : i + 1],
            np.asarray(self.sys.D)[i : i + 1, j : j + 1],
            dt=self.sys.dt,
        )

    def diagonal(self, axis: str) -> control.StateSpace:
        """The axis' own closed loop as a minimal SISO model (the other axis' states removed when
        uncoupled; with coupling, the full-order r_i -> y_i).

        Parameters
        ----------
        axis : str
            ``"x"`` or ``"y"``.

        Returns
        -------
        control.StateSpace
            Discrete SISO model r_i -> y_i (µm/µm).
        """
        from controllers.design import closed_loop_ss

        i = "xy".index(axis)
        if not self.coupled and self.builtin:
            s = closed_loop_ss(self.plant.axis(axis).discrete(self.fs_hz), self.loop.axis(axis), self.fs_hz)
            return control.ss(s.A, s.B, np.asarray(s.C)[:1], np.asarray(s.D)[:1], dt=s.dt)
        return self.siso(i, i)

    def frequency_response(self, f_hz) -> np.ndarray:
        """T(e^{j w T}) as (2, 2, nf).

        Parameters
        ----------
        f_hz : float or array_like
            Frequencies (Hz); a scalar gives nf = 1.

        Returns
        -------
        np.ndarray
            Complex (2, 2, nf) response, ``[i, j]`` = r_j -> y_i.
        """
        return freqresp(self.sys, np.atleast_1d(np.asarray(f_hz, dtype=float)))

    # -- CAV ----------------------------------------------------------------------------------
    def cav_equivalents(self, omega_rad_s: float, mimo: bool = True) -> tuple[complex, complex]:
        """Per-axis complex responses for :func:`controllers.shaping.shape_cav` at the scan frequency.

        ``mimo=False`` gives the diagonal T_xx, T_yy (the paper's per-axis shaping).

        Parameters
        ----------
        omega_rad_s : float
            Scan (angular) frequency (rad/s).
        mimo : bool
            Include the coupling: the equivalents of the command T(j w)^-1 [1, -j] (default); with
            ``False``, the diagonal terms only.

        Returns
        -------
        (complex, complex)
            Equivalent scalar responses of the x and y axes.
        """
        T = self.frequency_response(omega_rad_s / (2 * math.pi))[:, :, 0]
        if not mimo:
            return complex(T[0, 0]), complex(T[1, 1])
        v = np.linalg.solve(T, np.array([1.0, -1j]))
        return complex(1.0 / v[0]), complex(-1j / v[1])

    # -- CLV / any trajectory --------------------------------------------------------------------
    def invert(
        self, x_um: np.ndarray, y_um: np.ndarray, cmd_limit_um: float = math.inf, mimo: bool = True, iterations: int = 4
    ) -> InversionResult:
        """Command (n, 2) whose closed-loop output is the desired (x, y) (see module doc).

        Parameters
        ----------
        x_um : np.ndarray
            Desired x sensor output (µm), one value per controller sample (``1 / fs_hz`` s).
        y_um : np.ndarray
            Desired y sensor output (µm), same length as ``x_um``.
        cmd_limit_um : float
            Limit on the command's magnitude (µm, > 0); larger values are clipped (default: no limit).
        mimo : bool
            Correct for the coupling by the fixed-point iteration (only when the plant is coupled;
            default ``True``); ``False`` inverts each axis on its own.
        iterations : int
            Maximum number of fixed-point iterations on the coupling (stops early when the command
            changes by less than 1e-6 µm).

        Returns
        -------
        InversionResult
            The (clipped) command and the inversion's diagnostics.

        Raises
        ------
        ConfigError
            When ``cmd_limit_um <= 0`` or the inversion gives non-finite commands.
        """
        from .inversion import invert

        require(cmd_limit_um > 0, f"cmd_limit_um must be > 0 µm, got {cmd_limit_um}")
        d = np.column_stack([np.asarray(x_um, float), np.asarray(y_um, float)])
        polys, dropped = {}, {}
        for ax in ("x", "y"):
            polys[ax], dz = inversion_polynomials(self.diagonal(ax))
            dropped[ax] = [[float(z.real), float(z.imag)] for z in dz]
        inv = lambda target: np.column_stack([invert(polys[ax], target[:, i]).u for i, ax in enumerate("xy")])  # noqa: E731
        c = inv(d)
        n_iter = 0
        change = 0.0
        if mimo and self.coupled:
            # off-diagonal part of the 2x2 closed loop as one system: r -> y minus the diagonals
            T_xy, T_yx = self.siso(0, 1), self.siso(1, 0)
            x0 = np.zeros(self.sys.nstates)
            for n_iter in range(1, iterations + 1):
                # the loop starts at rest at the first point (integrators: T(1) = I, no static
                # coupling), so the coupled motion is the response to the command's deviation
                dc = c - c[0]
                off = np.column_stack(
                    [simulate(T_xy, dc[:, 1:2], x0)[0][:, 0], simulate(T_yx, dc[:, 0:1], x0)[0][:, 0]]
                )
                c_new = inv(d - off)
                change = float(np.max(np.abs(c_new - c)))
                c = c_new
                if change < 1e-6:
                    break
        clipped = int(np.count_nonzero(np.abs(c) > cmd_limit_um))
        c = np.clip(c, -cmd_limit_um, cmd_limit_um)
        if not np.all(np.isfinite(c)):
            raise ConfigError("the inversion produced non-finite commands (model zeros too close to |z| = 1?)")
        return InversionResult(c, clipped, n_iter, change, dropped)
