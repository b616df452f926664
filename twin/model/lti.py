"""The stage and its closed loop as exactly discretised LTI systems at the controller rate.

This module is the "explainable" side of the twin: the same plant structure as the MuJoCo
stage (one lightly damped mode per axis driven through the x<->y coupling, the capacitive
sensor chain, the IO delay), written as discrete state-space models at ``fs``, and the
closed loop with a :class:`controllers.discrete.DiscreteController` simulated on it.

Plant of one axis (input V held by a zero-order hold, output the sensor reading in µm)::

    u --ZOH--> g wn^2 / (s^2 + 2 zeta wn s + wn^2) --> p (true position) --> sensor --> y

Two discretisations of the sensor part (``chain``):

``"twin"`` (default)
    What :mod:`twin.model.sensors` does at the controller rate: the true position sampled at each
    tick, a first-order low-pass discretised with a first-order hold, and the IO delay as
    whole samples plus a linearly interpolated fraction. The mode itself is discretised
    exactly (ZOH). This is the model the MuJoCo runner must agree with.
``"exact"``
    A continuous first-order sensor pole and a continuous delay ``delay_s`` in front of the
    ZOH'd plant, discretised exactly (modified z-transform, fractional input delay).

Timing convention (as the stage): at tick k the controller reads y_k, which depends on the
voltages up to u_{k-1} only (strictly proper plant), computes u_k, held over [t_k, t_k+1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from twin.core.lazy import lazy_import
from twin.core.errors import ConfigError, require

control = lazy_import("control")  # python-control, imported at first use (twin.core.lazy)
signal = lazy_import("scipy.signal")  # imported at first use (twin.core.lazy)

CHAINS = ("twin", "exact")


@dataclass(frozen=True)
class AxisPlant:
    """One axis: mode + sensor pole + IO delay (the explicit plant model).

    Parameters
    ----------
    f_n_hz : float
        Natural frequency of the mode (Hz).
    zeta : float
        Damping ratio of the mode.
    gain_um_per_v : float
        DC gain voltage -> position (µm/V).
    sensor_bw_hz : float or None
        Sensor first-order bandwidth (Hz); ``None`` for an ideal sensor.
    delay_s : float
        IO delay between the physics and the controller's reading (s), excluding the
        ZOH half sample and the sensor pole.
    """

    f_n_hz: float
    zeta: float
    gain_um_per_v: float = 1.0
    sensor_bw_hz: float | None = 10_000.0
    delay_s: float = 0.0

    def __post_init__(self):
        require(self.f_n_hz > 0 and math.isfinite(self.f_n_hz), f"plant f_n_hz must be > 0 Hz, got {self.f_n_hz}")
        require(0 < self.zeta < 1, f"plant zeta must be in (0, 1), got {self.zeta}")
        require(
            math.isfinite(self.gain_um_per_v) and self.gain_um_per_v != 0,
            f"plant gain_um_per_v must be finite and non-zero, got {self.gain_um_per_v}",
        )
        require(
            self.sensor_bw_hz is None or self.sensor_bw_hz > 0,
            f"plant sensor_bw_hz must be > 0 Hz or None, got {self.sensor_bw_hz}",
        )
        require(math.isfinite(self.delay_s) and self.delay_s >= 0, f"plant delay_s must be >= 0 s, got {self.delay_s}")

    @property
    def wn_rad_s(self) -> float:
        """Natural angular frequency of the mode (rad/s), ``2 pi f_n_hz``."""
        return 2 * math.pi * self.f_n_hz

    def effective_delay_s(self, fs_hz: float) -> float:
        """ZOH half sample + sensor time constant + IO delay (s): what an NMP zero pair encodes.

        Parameters
        ----------
        fs_hz : float
            Controller sample rate (Hz); the ZOH half sample is ``0.5 / fs_hz`` (s).
        """
        tau_s = 0.0 if self.sensor_bw_hz is None else 1.0 / (2 * math.pi * self.sensor_bw_hz)
        return 0.5 / fs_hz + tau_s + self.delay_s

    # -- constructors -------------------------------------------------------------------
    @classmethod
    def from_stage_config(cls, config, axis: str) -> "AxisPlant":
        """The plant the stage is built from (``scanner.<axis>``, ``sensor.bandwidth_hz``).

        Parameters
        ----------
        config : StageConfig
            The stage configuration: the axis' mode, gain and IO delay (µs) from ``scanner.<axis>``,
            the sensor bandwidth (Hz) from ``sensor.bandwidth_hz``.
        axis : {"x", "y"}
            The axis.
        """
        require(axis in ("x", "y"), f"axis must be 'x' or 'y', got {axis!r}")
        a = getattr(config.scanner, axis)
        return cls(a.f_n_hz, a.zeta, a.gain_um_per_v, config.sensor.bandwidth_hz, a.io_delay_us * 1e-6)

    @classmethod
    def from_reference(cls, axis: str, fs_hz: float = 20_000.0, sensor_bw_hz: float | None = 10_000.0) -> "AxisPlant":
        """The paper's identified model with its NMP numerator read as a delay.

        The numerator b2 s^2 + b1 s + b0 stands for exp(-s tau), tau = -b1/b0
        (:attr:`twin.model.reference.ReferenceAxis.delay_s`); the IO delay is what is left of
        tau after the ZOH half sample and the sensor time constant.

        Parameters
        ----------
        axis : {"x", "y"}
            The axis of the reference model (:func:`twin.model.reference.reference_axis`).
        fs_hz : float
            Controller sample rate (Hz) whose ZOH half sample is taken out of the delay.
        sensor_bw_hz : float or None
            Sensor first-order bandwidth (Hz) whose time constant is taken out of the delay;
            ``None`` for an ideal sensor.

        Raises
        ------
        ConfigError
            The reference delay is shorter than the ZOH half sample + the sensor time constant.
        """
        from twin.model.reference import reference_axis

        ref = reference_axis(axis)
        tau_s = 0.0 if sensor_bw_hz is None else 1.0 / (2 * math.pi * sensor_bw_hz)
        delay = ref.delay_s - 0.5 / fs_hz - tau_s
        if delay < 0:
            raise ConfigError(
                f"reference model {axis}: its delay {ref.delay_s * 1e6:.1f} µs is shorter than the ZOH "
                f"half sample + sensor pole at fs = {fs_hz:g} Hz; lower sensor_bw_hz or raise fs"
            )
        return cls(ref.f_n_hz, ref.zeta, 1.0, sensor_bw_hz, delay)

    def with_(self, **changes) -> "AxisPlant":
        """A copy with some fields changed (e.g. a detuned resonance)."""
        return replace(self, **changes)

    # -- models -------------------------------------------------------------------------
    def mode_ss(self) -> control.StateSpace:
        """Continuous mode, states [p (µm), dp/dt (µm/s)], input V, output p."""
        w, z, g = self.wn_rad_s, self.zeta, self.gain_um_per_v
        return control.ss([[0.0, 1.0], [-w * w, -2 * z * w]], [[0.0], [g * w * w]], [[1.0, 0.0]], [[0.0]])

    def continuous_tf(self, pade_order: int = 0) -> control.TransferFunction:
        """Mode x sensor pole (x Padé of the IO delay when ``pade_order`` > 0), continuous.

        Parameters
        ----------
        pade_order : int
            Order of the Padé approximation of the IO delay; 0 leaves the delay out.
        """
        G = control.tf(self.mode_ss())
        if self.sensor_bw_hz is not None:
            a = 2 * math.pi * self.sensor_bw_hz
            G = G * control.tf([a], [1.0, a])
        if pade_order > 0 and self.delay_s > 0:
            G = G * control.tf(*control.pade(self.delay_s, pade_order))
        return G

    def frequency_response(self, f_hz: np.ndarray) -> np.ndarray:
        """Continuous FRF including the exact delay (no ZOH), complex, µm/V.

        Parameters
        ----------
        f_hz : array_like
            Frequencies (Hz).
        """
        s = 2j * math.pi * np.asarray(f_hz, dtype=float)
        w, z, g = self.wn_rad_s, self.zeta, self.gain_um_per_v
        G = g * w * w / (s * s + 2 * z * w * s + w * w)
        if self.sensor_bw_hz is not None:
            a = 2 * math.pi * self.sensor_bw_hz
            G = G * a / (s + a)
        return G * np.exp(-s * self.delay_s)

    def discrete(self, fs_hz: float, chain: str = "twin") -> control.StateSpace:
        """Exactly discretised plant at ``fs_hz`` (input u_k in V, output y_k in µm).

        State: the mode's [p, dp/dt] first (so ``C_true = [1, 0, ...]`` reads the true
        position at the tick), then the sensor and delay states.

        Parameters
        ----------
        fs_hz : float
            Controller sample rate (Hz); the system's ``dt`` is ``1 / fs_hz`` (s).
        chain : {"twin", "exact"}
            Discretisation of the sensor part (see the module docstring).
        """
        require(chain in CHAINS, f"chain must be one of {CHAINS}, got {chain!r}")
        require(fs_hz > 0 and math.isfinite(fs_hz), f"fs_hz must be > 0, got {fs_hz}")
        A, B, C = (twin_chain if chain == "twin" else _exact_chain)(self, 1.0 / fs_hz)
        return control.ss(A, B, C, np.zeros((1, 1)), dt=1.0 / fs_hz)


def _zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Phi = e^{A h}, Gamma = int_0^h e^{A s} ds B: python-control's exact ZOH discretisation
    (``control.sample_system(..., "zoh")``, one matrix exponential)."""
    n, m = B.shape
    d = control.sample_system(control.ss(A, B, np.eye(n), np.zeros((n, m))), h, method="zoh")
    return np.asarray(d.A), np.asarray(d.B)


def sensor_filter_coeffs(bandwidth_hz: float, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """First-order low-pass a/(s+a), FOH-discretised: ``(b, a)`` of H(z) as in :mod:`twin.model.sensors`.

    Parameters
    ----------
    bandwidth_hz : float
        Bandwidth of the low-pass (Hz), ``a = 2 pi bandwidth_hz``.
    fs_hz : float
        Sample rate of the discretisation (Hz).
    """
    wa = 2 * math.pi * bandwidth_hz
    num, den, _ = signal.cont2discrete(([wa], [1.0, wa]), 1.0 / fs_hz, method="foh")
    return np.atleast_1d(np.squeeze(num)).astype(float), np.asarray(den, dtype=float)


def twin_chain(plant: AxisPlant, T: float):
    """Mode (ZOH) -> sampled p_k -> FOH low-pass -> whole + linearly interpolated delay.

    The ``"twin"`` chain of :meth:`AxisPlant.discrete`; returns its ``(A, B, C)``.

    Parameters
    ----------
    plant : AxisPlant
        The axis (mode, sensor bandwidth, IO delay).
    T : float
        Sample period (s), ``1 / fs``.
    """
    m = plant.mode_ss()
    Phi, Gam = _zoh(np.asarray(m.A), np.asarray(m.B), T)
    d = plant.delay_s / T
    n_whole = int(math.floor(d + 1e-12))
    frac = d - n_whole
    if frac < 1e-12:
        frac = 0.0
    if plant.sensor_bw_hz is None:
        b, a = np.array([1.0, 0.0]), np.array([1.0, 0.0])
    else:
        b, a = sensor_filter_coeffs(plant.sensor_bw_hz, 1.0 / T)
    b = np.concatenate([b, np.zeros(2 - len(b))]) / a[0]
    a1 = a[1] / a[0] if len(a) > 1 else 0.0
    # states: [p, v, zf, s_{k-1}, ..., s_{k-H}] with H = n_whole + 1 history samples
    H = n_whole + 1
    n = 3 + H
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    A[:2, :2] = Phi
    B[:2, 0] = Gam[:, 0]
    # s_k = b0 p_k + zf_k ;  zf_{k+1} = b1 p_k - a1 s_k
    s_row = np.zeros(n)
    s_row[0] = b[0]
    s_row[2] = 1.0
    A[2, 0] = b[1]
    A[2] -= a1 * s_row
    # history shift: new s_{k} into slot 3, s_{k-j} -> slot 3 + j
    A[3] = s_row
    for j in range(1, H):
        A[3 + j, 3 + j - 1] = 1.0

    def s_lag(lag: int) -> np.ndarray:  # row giving s_{k-lag} from the state at k
        return s_row.copy() if lag == 0 else np.eye(n)[3 + lag - 1]

    C = ((1 - frac) * s_lag(n_whole) + frac * s_lag(n_whole + 1)).reshape(1, n)
    return A, B, C


def _exact_chain(p: AxisPlant, T: float):
    """Continuous mode + sensor pole with an exact fractional input delay (modified z-transform)."""
    m = p.mode_ss()
    Ac, Bc, Cc = np.asarray(m.A), np.asarray(m.B), np.asarray(m.C)
    if p.sensor_bw_hz is not None:
        wa = 2 * math.pi * p.sensor_bw_hz
        Ac = np.block([[Ac, np.zeros((2, 1))], [wa * Cc, -wa * np.ones((1, 1))]])
        Bc = np.vstack([Bc, [[0.0]]])
        Cc = np.array([[0.0, 0.0, 1.0]])
    nc = Ac.shape[0]
    tau = p.delay_s
    k_d = int(math.floor(tau / T + 1e-12))  # d, the delay in whole ticks
    delta = tau - k_d * T
    if delta < 1e-12 * T:
        delta = 0.0
    Phi, Gam0 = _zoh(Ac, Bc, T - delta)  # input u_{k-d} acts over [kT + delta, (k+1)T)
    PhiD, GamD = _zoh(Ac, Bc, delta) if delta > 0 else (np.eye(nc), np.zeros((nc, 1)))
    Phi_full = Phi @ PhiD
    Gam1 = Phi @ GamD  # input u_{k-d-1} acts over [kT, kT + delta)
    # states: [x_c (nc), u_{k-1}, ..., u_{k-d-1}]  (d + 1 past inputs)
    H = k_d + 1
    n = nc + H
    A = np.zeros((n, n))
    B = np.zeros((n, 1))
    A[:nc, :nc] = Phi_full
    A[:nc, nc + H - 1] += Gam1[:, 0]  # u_{k-d-1}
    if k_d == 0:
        B[:nc, 0] += Gam0[:, 0]
    else:
        A[:nc, nc + k_d - 1] += Gam0[:, 0]  # u_{k-d}
    B[nc, 0] = 1.0  # u_k becomes u_{(k+1)-1}
    for j in range(1, H):
        A[nc + j, nc + j - 1] = 1.0
    C = np.zeros((1, n))
    C[0, :nc] = Cc[0]
    return A, B, C


def freqresp(sys, f_hz: np.ndarray) -> np.ndarray:
    """Complex frequency response of a SISO (or MIMO: (ny, nu, nf)) LTI system at ``f_hz``.

    python-control's ``control.frequency_response`` at ω = 2π f (discrete systems at
    z = exp(j ω T)), in Hz and with a SISO response squeezed to (nf,).

    Parameters
    ----------
    sys : control.LTI
        The system, continuous or discrete (anything :func:`control.ss` converts).
    f_hz : array_like
        Frequencies (Hz), shape (nf,).
    """
    f = np.asarray(f_hz, dtype=float)
    out = control.frequency_response(control.ss(sys), 2 * math.pi * f, squeeze=False).complex
    if out.shape[0] == 1 and out.shape[1] == 1:
        return out[0, 0]
    return out


# -- the two-axis stage ------------------------------------------------------------------------
@dataclass(frozen=True)
class StagePlant:
    """Both axes with the x<->y coupling of the stage (as :mod:`twin.model.stage` builds it).

    The stage's actuator tendons put a fraction of each axis' force on the other joint, so
    each mode is driven by ``v = M u`` with ``M = [[g_x, rho g_y], [rho g_x, g_y]]`` (µm/V,
    static positions), ``rho = 10^(coupling_db/20)``: the coupled motion has the dynamics of
    the *driven* mode. Each axis chain below is built with unit gain.

    Parameters
    ----------
    x, y : AxisPlant
        The two axes.
    coupling_db : float or None
        Coupling of each axis' drive into the other (dB, e.g. -40); ``None`` for no coupling.
    """

    x: AxisPlant
    y: AxisPlant
    coupling_db: float | None = None  # None = no coupling

    @classmethod
    def from_stage_config(cls, config) -> "StagePlant":
        """The plant the stage is built from: both axes and ``scanner.coupling_db``.

        Parameters
        ----------
        config : StageConfig
            The stage configuration (see :meth:`AxisPlant.from_stage_config`).
        """
        return cls(
            AxisPlant.from_stage_config(config, "x"),
            AxisPlant.from_stage_config(config, "y"),
            config.scanner.coupling_db,
        )

    @classmethod
    def from_reference(
        cls, fs_hz: float = 20_000.0, sensor_bw_hz: float | None = 10_000.0, coupling_db: float | None = None
    ) -> "StagePlant":
        """The paper's two SISO models (no coupling unless ``coupling_db`` is given).

        Parameters
        ----------
        fs_hz : float
            Controller sample rate (Hz), see :meth:`AxisPlant.from_reference`.
        sensor_bw_hz : float or None
            Sensor first-order bandwidth (Hz); ``None`` for an ideal sensor.
        coupling_db : float or None
            Coupling of each axis' drive into the other (dB); ``None`` for no coupling.
        """
        return cls(
            AxisPlant.from_reference("x", fs_hz, sensor_bw_hz),
            AxisPlant.from_reference("y", fs_hz, sensor_bw_hz),
            coupling_db,
        )

    def axis(self, name: str) -> AxisPlant:
        """The plant of one axis.

        Parameters
        ----------
        name : {"x", "y"}
            The axis.
        """
        require(name in ("x", "y"), f"axis must be 'x' or 'y', got {name!r}")
        return getattr(self, name)

    @property
    def rho(self) -> float:
        """Linear coupling factor ``10^(coupling_db/20)``; 0 without coupling."""
        return 0.0 if self.coupling_db is None else 10.0 ** (self.coupling_db / 20.0)

    @property
    def input_matrix(self) -> np.ndarray:
        """M (2, 2): static position per volt, coupling included (µm/V)."""
        gx, gy, r = self.x.gain_um_per_v, self.y.gain_um_per_v, self.rho
        return np.array([[gx, r * gy], [r * gx, gy]])

    def static_voltage(self, xy_um) -> np.ndarray:
        """Voltages (V) that hold the scanner at ``xy_um``.

        Parameters
        ----------
        xy_um : array_like, shape (2,)
            Static position (µm).
        """
        return np.linalg.solve(self.input_matrix, np.asarray(xy_um, dtype=float).reshape(2))

    def discrete(self, fs_hz: float, chain: str = "twin") -> control.StateSpace:
        """Discrete plant: inputs [u_x, u_y] (V), outputs [y_x, y_y, p_x, p_y] (sensor, true; µm).

        States: the x chain (mode first) then the y chain.

        Parameters
        ----------
        fs_hz : float
            Controller sample rate (Hz); the system's ``dt`` is ``1 / fs_hz`` (s).
        chain : {"twin", "exact"}
            Discretisation of the sensor part (see the module docstring).
        """
        parts = [self.axis(ax).with_(gain_um_per_v=1.0).discrete(fs_hz, chain) for ax in ("x", "y")]
        nx = parts[0].nstates
        n = nx + parts[1].nstates
        A = np.zeros((n, n))
        Bv = np.zeros((n, 2))
        C = np.zeros((4, n))
        for i, P in enumerate(parts):
            sl = slice(0, nx) if i == 0 else slice(nx, n)
            A[sl, sl] = P.A
            Bv[sl, i] = np.asarray(P.B)[:, 0]
            C[i, sl] = P.C
            C[2 + i, sl.start] = 1.0  # the mode's position is the chain's first state
        return control.ss(A, Bv @ self.input_matrix, C, np.zeros((4, 2)), dt=1.0 / fs_hz)

    def steady_state(self, sys: control.StateSpace, xy_um) -> np.ndarray:
        """State of ``sys`` (from :meth:`discrete`) at rest at ``xy_um``.

        Parameters
        ----------
        sys : control.StateSpace
            The discrete plant of :meth:`discrete`.
        xy_um : array_like, shape (2,)
            Rest position (µm), held by :meth:`static_voltage`.
        """
        u0 = self.static_voltage(xy_um)
        A, B = np.asarray(sys.A), np.asarray(sys.B)
        return np.linalg.solve(np.eye(A.shape[0]) - A, B @ u0)


# -- closed loop -------------------------------------------------------------------------------------
@dataclass
class LTIResult:
    """Signals of an LTI closed-loop run, one row per controller tick (as the runner's).

    Attributes
    ----------
    t_s : ndarray, shape (n,)
        Tick times (s).
    ref_um : ndarray, shape (n, 2)
        Reference at each tick (µm).
    u_v : ndarray, shape (n, 2)
        Controller output voltages, held from each tick to the next (V).
    sensor_um : ndarray, shape (n, 2)
        Position the controller reads at each tick (µm).
    true_um : ndarray, shape (n, 2)
        True scanner position at each tick (µm).
    """

    t_s: np.ndarray
    ref_um: np.ndarray
    u_v: np.ndarray
    sensor_um: np.ndarray
    true_um: np.ndarray


def feedback_loop(
    plant: control.StateSpace,
    controller: control.StateSpace,
    n_sensed: int,
    *,
    sensor_noise: bool = False,
    reference: bool = True,
    plant_input: bool = False,
) -> control.StateSpace:
    """A plant and a controller closed in a loop: the one implementation of the twin's loop closure.

    The plant maps the drives u to outputs ``[y; z]`` (D = 0): the first ``n_sensed`` are the
    sensed outputs y that the controller reads, the rest z are only reported. The controller
    maps ``[r; m]`` (references and measurements, ``n_sensed`` each) to u. The loop's states
    are the plant's, then the controller's.

    This is the interconnection that python-control's ``control.interconnect`` computes (with
    summing junctions for m = y + n and u + d; ``tests/model/test_lti.py`` checks the two agree
    to 1e-12 relative), written out as the block matrices so that its rounding stays that of
    the twin's numbers. ``interconnect`` orders the floating-point operations differently
    (2e-16 relative in A), and the stable inversion of the coupled CLV loop, which goes through
    a 15-state transfer function with near-cancelling zeros, turns that into a different
    command (tracking error 1.43 → 0.73 nm on ``examples/custom_pattern.py --quick``): a
    fragility of that inversion, which should not be hidden by a change of numbers here.

    Parameters
    ----------
    plant : control.StateSpace
        Discrete plant u -> [y; z], strictly proper.
    controller : control.StateSpace
        Discrete controller [r; m] -> u with the plant's ``dt``.
    n_sensed : int
        Number of sensed outputs y (and references r).
    sensor_noise : bool
        Add inputs n (``n_sensed``), the additive noise of the measurement m = y + n.
    reference : bool
        Keep the references r as the first inputs (False: r is held at zero).
    plant_input : bool
        Add inputs d (one per drive) added to u at the plant's input.

    Returns
    -------
    control.StateSpace
        Inputs ``[r] + [n] + [d]`` (as selected), outputs ``[m; z; u + d]``: the measurement,
        the reported outputs and the drive at the plant's input.
    """
    ny, nu = int(n_sensed), plant.ninputs
    require(
        controller.ninputs == 2 * ny and controller.noutputs == nu,
        f"the controller must map {2 * ny} inputs [r; m] to the plant's {nu} drives",
    )
    Ap, Bp, Cp = (np.asarray(M, dtype=float) for M in (plant.A, plant.B, plant.C))
    Cy, Cz = Cp[:ny], Cp[ny:]
    Ac, Bc, Cc, Dc = (np.asarray(M, dtype=float) for M in (controller.A, controller.B, controller.C, controller.D))
    nc = Ac.shape[0]
    Bcr, Bcy, Dcr, Dcy = Bc[:, :ny], Bc[:, ny:], Dc[:, :ny], Dc[:, ny:]
    A = np.block([[Ap + Bp @ Dcy @ Cy, Bp @ Cc], [Bcy @ Cy, Ac]])
    C = np.vstack(
        [np.hstack([Cy, np.zeros((ny, nc))]), np.hstack([Cz, np.zeros((len(Cz), nc))]), np.hstack([Dcy @ Cy, Cc])]
    )
    nyz = ny + len(Cz)
    Bs, Ds = [], []
    if reference:
        Bs.append(np.vstack([Bp @ Dcr, Bcr]))
        Ds.append(np.vstack([np.zeros((nyz, ny)), Dcr]))
    if sensor_noise:
        Bs.append(np.vstack([Bp @ Dcy, Bcy]))
        Ds.append(np.vstack([np.eye(ny), np.zeros((len(Cz), ny)), Dcy]))
    if plant_input:
        Bs.append(np.vstack([Bp, np.zeros((nc, nu))]))
        Ds.append(np.vstack([np.zeros((nyz, nu)), np.eye(nu)]))
    require(Bs, "the loop needs at least one input (reference, sensor_noise or plant_input)")
    B, D = (Bs[0], Ds[0]) if len(Bs) == 1 else (np.hstack(Bs), np.hstack(Ds))
    return control.ss(A, B, C, D, dt=plant.dt)


def closed_loop(plant: StagePlant, controller, chain: str = "twin") -> control.StateSpace:
    """Discrete closed loop of ``plant`` and a :class:`controllers.discrete.DiscreteController`.

    Inputs: references [r_x, r_y] (µm). Outputs: [y_x, y_y, p_x, p_y, u_x, u_y]
    (sensor µm, true µm, voltage V). States: plant (:meth:`StagePlant.discrete`) then
    controller (``controller.state.ravel()`` in mode "closed", none in mode "open").
    Closed by :func:`feedback_loop`.

    Parameters
    ----------
    plant : StagePlant
        The two-axis plant.
    controller : controllers.discrete.DiscreteController
        The controller; its ``fs_hz`` is the sample rate of the loop.
    chain : {"twin", "exact"}
        Discretisation of the sensor part (see the module docstring).
    """
    return feedback_loop(plant.discrete(controller.fs_hz, chain), controller.ss(), 2)


def spectral_radius(sys: control.StateSpace) -> float:
    """Largest modulus of the eigenvalues of a discrete system's ``A`` (< 1: stable); 0 without states.

    Parameters
    ----------
    sys : control.StateSpace
        A discrete system.
    """
    A = np.asarray(sys.A, dtype=float)
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def check_stable(sys: control.StateSpace, what: str = "closed loop", force: bool = False) -> float:
    """Spectral radius of ``sys``; raises :class:`ConfigError` when >= 1 unless ``force``.

    Parameters
    ----------
    sys : control.StateSpace
        A discrete system.
    what : str
        What ``sys`` is, for the error message.
    force : bool
        Return the spectral radius of an unstable system instead of raising.
    """
    rho = spectral_radius(sys)
    if rho >= 1.0 and not force:
        raise ConfigError(
            f"the {what} is unstable (spectral radius {rho:.6f} >= 1); "
            "choose controller gains inside the stability margins (controller.* parameters, e.g. --set "
            "controller.x.integrator.ki_per_s=...; scenarios/controller_design.py reports the margins)"
        )
    return rho


def _lifted(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, N: int):
    """Block (lifted) matrices over N steps: x_{k+N} = AN x_k + GN u_blk, y_blk = Ob x_k + H u_blk."""
    n, m = B.shape
    p = C.shape[0]
    Apow = [np.eye(n)]
    for _ in range(N):
        Apow.append(A @ Apow[-1])
    Ob = np.vstack([C @ Apow[i] for i in range(N)])  # (N p, n): the block's observability matrix
    markov = [D] + [C @ Apow[i - 1] @ B for i in range(1, N)]  # h_0 = D, h_i = C A^{i-1} B
    H = np.zeros((N * p, N * m))
    for i in range(N):
        for j in range(i + 1):
            H[i * p : (i + 1) * p, j * m : (j + 1) * m] = markov[i - j]
    GN = np.hstack([Apow[N - 1 - j] @ B for j in range(N)])  # (n, N m)
    return Apow[N], GN, Ob, H


#: above this many blocks, :func:`simulate` lifts the block-start recursion too, in blocks of
#: ``_NESTED_BLOCK`` (a Python loop over 1e4 blocks costs more than the matrix products)
_NESTED_BLOCKS = 1024
_NESTED_BLOCK = 32


def simulate(
    sys: control.StateSpace, u: np.ndarray, x0: np.ndarray | None = None, block: int = 200
) -> tuple[np.ndarray, np.ndarray]:
    """Outputs (n, p) and final state of a discrete system for inputs ``u`` (n, m).

    Vectorised by lifting: blocks of ``block`` steps become one matrix product over all
    blocks, with only the block-start states computed sequentially, themselves by the same
    lifting when there are many blocks (the block-start recursion is an LTI system too).
    Exact to rounding (same result as the step-by-step recursion).

    Parameters
    ----------
    sys : control.StateSpace
        A discrete system with m inputs and p outputs.
    u : array_like, shape (n, m)
        Input at each step.
    x0 : array_like, optional
        Initial state; default zero.
    block : int
        Steps per lifted block (a speed setting; the result does not depend on it).
    """
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    u = np.asarray(u, dtype=float)
    n_steps, m = u.shape
    nx = A.shape[0]
    x = np.zeros(nx) if x0 is None else np.asarray(x0, dtype=float).copy()
    N = max(1, min(block, n_steps))
    nb = -(-n_steps // N)
    pad = nb * N - n_steps
    U = (np.vstack([u, np.zeros((pad, m))]) if pad else np.ascontiguousarray(u)).reshape(nb, N * m)  # a block a row
    AN, GN, Ob, H = _lifted(A, B, C, D, N)
    forced_end = U @ GN.T  # (nb, nx)
    if nb > _NESTED_BLOCKS and N > 1:  # block starts x_{b+1} = AN x_b + f_b, lifted in turn
        outer = control.ss(AN, np.eye(nx), np.eye(nx), np.zeros((nx, nx)), dt=True)
        X, x = simulate(outer, forced_end, x, block=_NESTED_BLOCK)
    else:
        X = np.empty((nb, nx))
        for b in range(nb):
            X[b] = x
            x = AN @ x + forced_end[b]
    Y = U @ H.T  # (nb, N p); in place below: the arrays are ~10-100 MB
    Y += X @ Ob.T
    Y = Y.reshape(nb * N, C.shape[0])[:n_steps]
    if pad:  # the final state after exactly n_steps: step the last partial block explicitly
        x = X[-1]
        for k in range(N - pad):
            x = A @ x + B @ u[(nb - 1) * N + k]
    return Y, x


def simulate_closed_loop(
    plant: StagePlant, controller, ref_um: np.ndarray, start_xy_um=None, chain: str = "twin", force: bool = False
) -> LTIResult:
    """The closed loop as an LTI simulation, same signals and timing as :class:`twin.sim.runner.Runner`.

    The plant starts at rest at ``start_xy_um`` (default: the first reference), the
    controller at its matching steady state (:meth:`DiscreteController.reset_steady`), then
    the controller's state is advanced to the end of the run (as if it had been stepped).

    Parameters
    ----------
    plant : StagePlant
        The two-axis plant.
    controller : controllers.discrete.DiscreteController
        The controller (its ``fs_hz`` is the tick rate); its state is reset and advanced.
    ref_um : array_like, shape (n, 2)
        Reference at each tick (µm).
    start_xy_um : array_like, optional
        Position (µm) where the plant starts at rest; default ``ref_um[0]``.
    chain : {"twin", "exact"}
        Discretisation of the sensor part (see the module docstring).
    force : bool
        Simulate an unstable closed loop instead of raising.

    Raises
    ------
    ConfigError
        Bad shapes, or an unstable closed loop (unless ``force``).
    """
    ref = np.asarray(ref_um, dtype=float)
    require(ref.ndim == 2 and ref.shape[1] == 2 and len(ref) >= 1, f"ref_um must have shape (n, 2), got {ref.shape}")
    require(bool(np.all(np.isfinite(ref))), "ref_um contains non-finite values")
    start = ref[0] if start_xy_um is None else np.asarray(start_xy_um, dtype=float).reshape(2)
    cl = closed_loop(plant, controller, chain)
    if controller.mode == "closed":
        check_stable(cl, "LTI closed loop", force)
    P = plant.discrete(controller.fs_hz, chain)
    xp0 = plant.steady_state(P, start)
    controller.reset_steady(start, u_hold_v=plant.static_voltage(start))
    xc0 = controller.state.ravel() if controller.mode == "closed" else np.zeros(0)
    Y, xend = simulate(cl, ref, np.concatenate([xp0, xc0]))
    if controller.mode == "closed":
        controller.reset(xend[P.nstates :])
    t = np.arange(len(ref)) / controller.fs_hz
    return LTIResult(t, ref.copy(), Y[:, 4:6].copy(), Y[:, 0:2].copy(), Y[:, 2:4].copy())


def closed_loop_frequency_response(
    plant: StagePlant, controller, f_hz: np.ndarray, chain: str = "twin", output: str = "sensor"
) -> np.ndarray:
    """Complex 2x2 response (2, 2, nf) from references to ``output`` ('sensor' or 'true').

    Parameters
    ----------
    plant : StagePlant
        The two-axis plant.
    controller : controllers.discrete.DiscreteController
        The controller; its ``fs_hz`` is the sample rate of the loop.
    f_hz : array_like
        Frequencies (Hz), shape (nf,).
    chain : {"twin", "exact"}
        Discretisation of the sensor part (see the module docstring).
    output : {"sensor", "true"}
        The sensor reading or the true position (µm per µm of reference).
    """
    require(output in ("sensor", "true"), f"output must be 'sensor' or 'true', got {output!r}")
    cl = closed_loop(plant, controller, chain)
    rows = slice(0, 2) if output == "sensor" else slice(2, 4)
    sub = control.ss(cl.A, cl.B, np.asarray(cl.C)[rows], np.asarray(cl.D)[rows], dt=cl.dt)
    return freqresp(sub, f_hz)
