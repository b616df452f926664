"""Per-axis design of the PPF damping loop and the integral tracking loop (paper Sec. V).

Everything is designed in **discrete time at the controller rate** on a discrete plant
that includes the zero-order hold and the IO delay (:meth:`twin.model.lti.AxisPlant.discrete`),
with the controller filters exactly as :class:`controllers.discrete.DiscreteController`
runs them (Tustin PPF pre-warped at omega_f, backward-Euler integrator): the margins
reported are those of the loop that runs.

Two steps per axis (:func:`design_axis`):

1. **PPF** (:func:`design_ppf`): choose omega_f, zeta_f, Gamma to maximise the damping of
   the resonance, i.e. minimise the peak (H-infinity norm) of the damped plant
   T_d = G / (1 - K G) relative to the plant's DC gain G(0) — which also charges the DC
   rise 1 / (1 - K(0) G(0)) that a strong PPF causes — under the PPF stability condition
   K(0) G(0) = Gamma / omega_f^2 * G(0) <= ``ppf_dc_max`` < 1 (and a stable inner loop).
2. **Integrator** (:func:`design_integrator`): the K_I giving the highest closed-loop -3 dB
   bandwidth with gain margin >= 6 dB and phase margin >= 45 deg on the damped plant.

:func:`analyse_axis` reports, for any given coefficients: the unity-integrator gain margin on
the undamped and on the damped plant (and the K_I limit each allows), the resonant peak
reduction (``peak_reduction_db``: the height of the resonant peak above the DC gain, open
loop G minus damped T_d, each over its own DC gain; ``peak_reduction_abs_db``: max|G| over
max|T_d|), the closed-loop -3 dB bandwidth (the first crossing of -3 dB, not a later dip),
the margins, and closed-loop stability from the eigenvalues. It raises
:class:`twin.core.errors.ConfigError` for an unstable closed loop unless ``force=True``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from twin.core.lazy import lazy_import
from twin.core.errors import ConfigError, require
from twin.model.lti import AxisPlant, feedback_loop, freqresp, spectral_radius

from .integral import IntegratorConfig, integrator_discrete_coeffs
from .loops import AxisLoopConfig, LoopConfig
from .ppf import PPFConfig, ppf_discrete_coeffs

control = lazy_import("control")  # python-control, imported at first use (twin.core.lazy)
optimize = lazy_import("scipy.optimize")  # imported at first use (twin.core.lazy)

SQRT_HALF = 1.0 / math.sqrt(2.0)


@dataclass
class DesignSpec:
    """Targets and limits of the design.

    Attributes
    ----------
    gm_min_db : float
        Smallest gain margin of the integral loop (dB), in [0, 60).
    pm_min_deg : float
        Smallest phase margin of the integral loop (deg), in [0, 90).
    ppf_dc_max : float
        Largest PPF DC loop gain K(0) G(0) (dimensionless), in (0, 1): the PPF stability
        condition K(0) G(0) < 1 with a margin.
    fs_hz : float
        Controller rate (Hz) at which the loops are designed.
    integrator_method : {"backward", "tustin"}
        Discretisation of the integrator (as :class:`controllers.loops.LoopConfig`).
    chain : {"twin", "exact"}
        Discretisation of the sensor part when an :class:`twin.model.lti.AxisPlant` is given
        (see :mod:`twin.model.lti`).
    """

    gm_min_db: float = 6.0
    pm_min_deg: float = 45.0
    ppf_dc_max: float = 0.9  # K(0) G(0) <= this (< 1: the PPF DC stability condition with a margin)
    fs_hz: float = 20_000.0
    integrator_method: str = "backward"
    chain: str = "twin"  # plant discretisation, see twin.model.lti

    def validate(self) -> "DesignSpec":
        """Check the ranges of the attributes; returns ``self`` (raises :class:`ConfigError`)."""
        require(0 <= self.gm_min_db < 60, f"gm_min_db must be in [0, 60) dB, got {self.gm_min_db}")
        require(0 <= self.pm_min_deg < 90, f"pm_min_deg must be in [0, 90) deg, got {self.pm_min_deg}")
        require(
            0 < self.ppf_dc_max < 1, f"ppf_dc_max must be in (0, 1) (PPF stability K(0)G(0) < 1), got {self.ppf_dc_max}"
        )
        require(self.fs_hz > 0, f"fs_hz must be > 0 Hz, got {self.fs_hz}")
        return self


# -- frequency grid and responses --------------------------------------------------------------
def design_grid(plant: control.StateSpace, n_log: int = 3000) -> np.ndarray:
    """Frequencies (Hz) from 0.5 Hz to 0.999 Nyquist, refined around lightly damped poles.

    Parameters
    ----------
    plant : control.StateSpace
        Discrete plant; its ``dt`` (s) sets Nyquist, and 401 points are added around each pole
        pair with damping ratio zeta < 0.2 (its damped frequency ± 12 zeta f_n).
    n_log : int
        Number of log-spaced points of the base grid.

    Returns
    -------
    np.ndarray
        Sorted, unique frequencies (Hz).
    """
    fs = 1.0 / plant.dt
    f = list(np.logspace(math.log10(0.5), math.log10(0.4995 * fs), n_log))
    for p in np.asarray(plant.poles()):
        if abs(p) < 1e-9:
            continue
        s = np.log(p) * fs
        wn = abs(s)
        if wn <= 0 or s.imag <= 0:
            continue
        z = -s.real / wn
        if z < 0.2:
            fd = s.imag / (2 * math.pi)
            bw = max(z, 1e-4) * wn / (2 * math.pi)
            f += list(np.linspace(fd - 12 * bw, fd + 12 * bw, 401))
    f = np.unique(np.clip(np.array(f), 0.5, 0.4995 * fs))
    return f


def _tf_z(b: np.ndarray, a: np.ndarray, f_hz: np.ndarray, fs_hz: float) -> np.ndarray:
    """Response of b(z^-1)/a(z^-1) at f (Hz)."""
    zi = np.exp(-2j * math.pi * f_hz / fs_hz)
    return np.polyval(b[::-1], zi) / np.polyval(a[::-1], zi)


@dataclass
class LoopResponse:
    """Frequency responses of one axis' loops on a grid (complex arrays).

    Attributes
    ----------
    f_hz : np.ndarray
        Frequency grid (Hz).
    G : np.ndarray
        Plant (V -> µm, µm/V).
    K : np.ndarray
        Discrete PPF filter (µm -> V, V/µm).
    I1 : np.ndarray
        Discrete integrator with K_I = 1 V/(µm·s).
    Td : np.ndarray
        Damped plant G / (1 - K G) (µm/V).
    ki : float
        Integral gain K_I (V/(µm·s)) of the loop ``L = ki * I1 * Td``.
    """

    f_hz: np.ndarray
    G: np.ndarray  # plant, V -> µm
    K: np.ndarray  # PPF filter, µm -> V
    I1: np.ndarray  # integrator with K_I = 1
    Td: np.ndarray  # damped plant G / (1 - K G)
    ki: float

    @property
    def L1(self) -> np.ndarray:
        """Outer loop with unity integrator gain: I1 Td."""
        return self.I1 * self.Td

    @property
    def L(self) -> np.ndarray:
        """Outer (integral) loop: ki I1 Td."""
        return self.ki * self.L1

    @property
    def T(self) -> np.ndarray:
        """Closed loop r -> y."""
        L = self.L
        return L / (1 + L)

    @property
    def S(self) -> np.ndarray:
        """Sensitivity 1 / (1 + L)."""
        return 1 / (1 + self.L)


def loop_response(
    G: np.ndarray, f_hz: np.ndarray, ppf: PPFConfig, ki: float, fs_hz: float, integrator_method: str = "backward"
) -> LoopResponse:
    """Loop responses from a plant FRF ``G`` (at ``f_hz``) and the discrete controller filters.

    Parameters
    ----------
    G : np.ndarray
        Plant response (complex, µm/V) at ``f_hz``.
    f_hz : np.ndarray
        Frequencies (Hz).
    ppf : PPFConfig
        PPF filter coefficients (discretised as at run time: Tustin pre-warped at omega_f).
    ki : float
        Integral gain K_I (V/(µm·s)).
    fs_hz : float
        Controller rate (Hz).
    integrator_method : {"backward", "tustin"}
        Discretisation of the integrator.
    """
    bP, aP = ppf_discrete_coeffs(ppf, fs_hz)
    bI, aI = integrator_discrete_coeffs(1.0, fs_hz, integrator_method)
    K = _tf_z(bP, aP, f_hz, fs_hz)
    I1 = _tf_z(bI, aI, f_hz, fs_hz)
    Td = G / (1 - K * G)
    return LoopResponse(f_hz, G, K, I1, Td, ki)


# -- margins and bandwidth ----------------------------------------------------------------
def _interp_crossings(x: np.ndarray, f: np.ndarray) -> list[tuple[int, float]]:
    """Indices i and fractions t where x changes sign between i and i+1."""
    s = np.sign(x)
    idx = np.nonzero(s[:-1] * s[1:] < 0)[0]
    out = []
    for i in idx:
        t = x[i] / (x[i] - x[i + 1])
        out.append((int(i), float(t)))
    return out


def margins(L: np.ndarray, f_hz: np.ndarray) -> dict:
    """Gain and phase margins of a loop response ``L`` (negative feedback) from a dense grid.

    Returns ``gm_db`` (smallest upper gain margin over the crossings of the negative real
    axis with |L| < 1; +inf when there is none), ``f_gm_hz``, ``pm_deg`` (smallest phase
    margin over the unity-gain crossings), ``f_pm_hz``, and ``gm_lower_db`` (crossings with
    |L| > 1: how far the gain may *drop*; -inf when none).

    Parameters
    ----------
    L : np.ndarray
        Loop response (complex) at ``f_hz``; the grid must be dense enough to resolve the crossings.
    f_hz : np.ndarray
        Frequencies (Hz, increasing).
    """
    gm, f_gm, gm_low = math.inf, math.nan, -math.inf
    for i, t in _interp_crossings(L.imag, f_hz):
        Lc = L[i] + t * (L[i + 1] - L[i])
        if Lc.real >= 0:
            continue
        fc = f_hz[i] + t * (f_hz[i + 1] - f_hz[i])
        m = -20 * math.log10(abs(Lc.real))
        if m > 0 and m < gm:
            gm, f_gm = m, fc
        elif m < 0:
            gm_low = max(gm_low, m)
    pm, f_pm = math.inf, math.nan
    mag = np.abs(L)
    for i, t in _interp_crossings(np.log(mag), f_hz):
        Lc = L[i] + t * (L[i + 1] - L[i])
        ph = math.degrees(np.angle(Lc))  # (-180, 180]
        m = 180.0 + ph if ph <= 0 else ph - 180.0
        m = (m + 180.0) % 360.0 - 180.0
        if abs(m) < abs(pm):
            pm, f_pm = m, f_hz[i] + t * (f_hz[i + 1] - f_hz[i])
    return {"gm_db": gm, "f_gm_hz": f_gm, "pm_deg": pm, "f_pm_hz": f_pm, "gm_lower_db": gm_low}


def bandwidth_hz(T: np.ndarray, f_hz: np.ndarray, ref_gain: float | None = None) -> float:
    """First frequency (Hz) where |T| falls below -3 dB of ``ref_gain`` (default |T| at the
    lowest grid frequency); log-interpolated. ``nan`` if it never does on the grid.

    Parameters
    ----------
    T : np.ndarray
        Closed-loop response (complex) at ``f_hz``.
    f_hz : np.ndarray
        Frequencies (Hz, increasing).
    ref_gain : float, optional
        Reference magnitude |T| (linear, not dB), e.g. 1 for a loop with an integrator.
    """
    mag = np.abs(T)
    g0 = mag[0] if ref_gain is None else ref_gain
    below = np.nonzero(mag < SQRT_HALF * g0)[0]
    if len(below) == 0:
        return math.nan
    i = int(below[0])
    if i == 0:
        return float(f_hz[0])
    m0, m1 = math.log(mag[i - 1] / g0), math.log(mag[i] / g0)
    t = (math.log(SQRT_HALF) - m0) / (m1 - m0)
    return float(math.exp(math.log(f_hz[i - 1]) + t * (math.log(f_hz[i]) - math.log(f_hz[i - 1]))))


def peak_db(H: np.ndarray, relative_to_dc: bool = True) -> float:
    """Largest |H| on the grid (dB), relative to |H| at the lowest frequency by default.

    Parameters
    ----------
    H : np.ndarray
        Response (complex) on a frequency grid, lowest frequency first.
    relative_to_dc : bool
        Divide by |H| at the lowest frequency; otherwise the absolute peak (dB re 1).
    """
    mag = np.abs(H)
    ref = mag[0] if relative_to_dc else 1.0
    return float(20 * math.log10(mag.max() / ref))


# -- closed-loop stability (eigenvalues of the discrete interconnection) -----------------------
def closed_loop_ss(
    plant: control.StateSpace,
    axis_loop: AxisLoopConfig,
    fs_hz: float,
    integrator_method: str = "backward",
    outer: bool = True,
) -> control.StateSpace:
    """Discrete closed loop r -> y of one axis (plant in feedback with the run-time controller).

    With ``outer=False`` the integrator is left out (inner PPF loop only: the damped plant).

    Parameters
    ----------
    plant : control.StateSpace
        Discrete, strictly proper SISO plant of one axis (V -> µm) at ``fs_hz``.
    axis_loop : AxisLoopConfig
        PPF and integrator coefficients of the axis.
    fs_hz : float
        Controller rate (Hz).
    integrator_method : {"backward", "tustin"}
        Discretisation of the integrator.
    outer : bool
        Close the integral tracking loop too (r enters the controller); ``False``: the inner PPF
        loop only, r added at the plant input (V).

    Returns
    -------
    control.StateSpace
        r -> [y, u] (:func:`close_loop`); states: plant then controller.
    """
    from .discrete import DiscreteController

    loop = LoopConfig(mode="closed", integrator_method=integrator_method, x=axis_loop, y=axis_loop)
    if not outer:
        loop.x = AxisLoopConfig(ppf=axis_loop.ppf, integrator=IntegratorConfig(ki_per_s=0.0))
        loop.y = loop.x
    Cs = DiscreteController(loop, fs_hz).axis_ss("x")
    if not outer:  # drop the (disconnected) integrator state, which sits at z = 1
        Cs = control.ss(np.asarray(Cs.A)[1:, 1:], np.asarray(Cs.B)[1:], np.asarray(Cs.C)[:, 1:], Cs.D, dt=Cs.dt)
    return close_loop(plant, Cs, feed_r=outer)


def close_loop(plant: control.StateSpace, ctrl: control.StateSpace, feed_r: bool = True) -> control.StateSpace:
    """Interconnect a strictly proper SISO plant (u -> y) and a controller ([r, y] -> u).

    Returns r -> [y, u] (``feed_r=False``: input r enters at the plant input instead, which
    gives the damped plant when the controller has no integrator). States: plant then controller.

    Parameters
    ----------
    plant : control.StateSpace
        Discrete, strictly proper (D = 0) SISO plant u (V) -> y (µm).
    ctrl : control.StateSpace
        Discrete controller with inputs ``[r, y]`` (µm) and output u (V), same ``dt`` as ``plant``.
    feed_r : bool
        Feed r to the controller's first input (the tracking loop); ``False``: add r to u at the plant
        input (the controller's r input unused).
    """
    require(np.allclose(np.asarray(plant.D), 0), "plant must be strictly proper (D = 0)")
    return feedback_loop(plant, ctrl, 1, reference=feed_r, plant_input=not feed_r)


# -- analysis of a given design --------------------------------------------------------------------
@dataclass
class AxisReport:
    """What :func:`analyse_axis` reports for one axis (all margins of the discrete loop).

    "Unity integrator" is the integral loop with K_I = 1 V/(µm·s); its gain margin, as a factor,
    is the K_I at which the loop goes unstable.

    Attributes
    ----------
    axis : str
        ``"x"`` or ``"y"``.
    fs_hz : float
        Controller rate (Hz).
    ppf : dict
        The PPF coefficients: ``gamma`` (V/µm·(rad/s)^2), ``omega_f`` (rad/s), ``omega_f_hz`` (Hz), ``zeta_f``.
    ki : float
        Integral gain K_I analysed (V/(µm·s)).
    gm_undamped_db : float
        Gain margin (dB) of the unity integrator on the undamped plant G.
    ki_limit_undamped : float
        K_I (V/(µm·s)) at which the loop on the undamped plant goes unstable.
    ki_undamped_design : float
        Highest-bandwidth K_I (V/(µm·s)) meeting the margins on the undamped plant (no PPF).
    bandwidth_undamped_hz : float
        Closed-loop -3 dB bandwidth (Hz) with ``ki_undamped_design`` on the undamped plant.
    gm_damped_db : float
        Gain margin (dB) of the unity integrator on the PPF-damped plant T_d.
    ki_limit_damped : float
        K_I (V/(µm·s)) at which the loop on the damped plant goes unstable.
    ki_gain_ratio : float
        ``ki / ki_undamped_design``: the integral gain the PPF allows, relative to no PPF.
    peak_open_db : float
        Resonant peak of G over its DC gain (dB).
    peak_damped_db : float
        Peak of T_d over the DC gain of T_d (dB).
    peak_reduction_db : float
        ``peak_open_db - peak_damped_db`` (dB): the resonant peak's height removed.
    peak_reduction_abs_db : float
        max|G| / max|T_d| (dB); stricter, it also charges the DC rise 1 / (1 - K(0) G(0)).
    ppf_dc_loop_gain : float
        PPF DC loop gain K(0) G(0) (dimensionless); must be < 1.
    bandwidth_hz : float
        Closed-loop -3 dB bandwidth (Hz; first crossing, relative to a gain of 1).
    peak_closed_db : float
        Largest |T| of the closed loop (dB re 1).
    gm_db, pm_deg : float
        Gain margin (dB) and phase margin (deg) of the integral loop with ``ki``.
    f_gm_hz, f_pm_hz : float
        Frequencies (Hz) of the gain and phase margins.
    spectral_radius : float
        Largest pole magnitude of the full and the inner (PPF) closed loops; < 1 = stable.
    stable : bool
        Both closed loops are stable.
    t_180hz_mag : float
        |T| at 180 Hz (the fastest CAV scan), linear.
    t_180hz_phase_deg : float
        Phase of T at 180 Hz (deg).
    """

    axis: str
    fs_hz: float
    ppf: dict
    ki: float
    gm_undamped_db: float  # unity integrator on the undamped plant
    ki_limit_undamped: float  # K_I at which the undamped loop goes unstable
    ki_undamped_design: float  # highest K_I with the margins on the undamped plant
    bandwidth_undamped_hz: float  # bandwidth with ki_undamped_design
    gm_damped_db: float  # unity integrator on the PPF-damped plant
    ki_limit_damped: float
    ki_gain_ratio: float  # ki / ki_undamped_design
    peak_open_db: float  # resonant peak of G over its DC gain
    peak_damped_db: float  # peak of T_d over the DC gain of T_d
    peak_reduction_db: float  # peak_open_db - peak_damped_db (the resonant peak's height removed)
    peak_reduction_abs_db: float  # max|G| / max|T_d| (stricter: also charges the DC rise 1/(1 - K(0)G(0)))
    ppf_dc_loop_gain: float  # K(0) G(0), must be < 1
    bandwidth_hz: float  # closed loop -3 dB (first crossing)
    peak_closed_db: float  # largest |T| (dB)
    gm_db: float
    f_gm_hz: float
    pm_deg: float
    f_pm_hz: float
    spectral_radius: float  # of the closed loop; < 1 = stable
    stable: bool
    t_180hz_mag: float  # |T| at 180 Hz (the fastest CAV scan)
    t_180hz_phase_deg: float

    def to_dict(self) -> dict:
        """All fields as a plain dict (for ``summary.json``)."""
        return asdict(self)


def _best_ki(
    L1: np.ndarray, I1: np.ndarray, Td: np.ndarray, f: np.ndarray, spec: DesignSpec, plant=None, axis_loop=None
) -> tuple[float, float]:
    """K_I with the highest -3 dB bandwidth under the margin constraints; returns (ki, bandwidth)."""
    gm1 = margins(L1, f)["gm_db"]
    if not math.isfinite(gm1):
        raise ConfigError("the unity-integrator loop has no phase crossover: cannot bound K_I")
    k_max = 10 ** ((gm1 - spec.gm_min_db) / 20)

    def feasible(k):
        m = margins(k * L1, f)
        return m["gm_db"] >= spec.gm_min_db - 1e-9 and m["pm_deg"] >= spec.pm_min_deg - 1e-9

    def bw(k):
        L = k * L1
        return bandwidth_hz(L / (1 + L), f)

    ks = np.geomspace(k_max * 1e-3, k_max, 241)
    ok = [k for k in ks if feasible(k)]
    if not ok:
        raise ConfigError(
            f"no integrator gain meets the margins (GM >= {spec.gm_min_db} dB, PM >= {spec.pm_min_deg} deg)"
        )
    bws = np.array([bw(k) for k in ok])
    j = int(np.nanargmax(bws))
    k_best = ok[j]
    # refine towards the next (infeasible or lower) grid point by bisection on feasibility
    i = int(np.searchsorted(ks, k_best))
    if i + 1 < len(ks) and not feasible(ks[i + 1]):
        lo, hi = k_best, ks[i + 1]
        for _ in range(30):
            mid = math.sqrt(lo * hi)
            if feasible(mid):
                lo = mid
            else:
                hi = mid
        if bw(lo) >= bws[j]:
            k_best = lo
    return float(k_best), float(bw(k_best))


def analyse_axis(
    plant: control.StateSpace,
    axis_loop: AxisLoopConfig,
    axis: str = "x",
    spec: DesignSpec | None = None,
    force: bool = False,
    f_hz: np.ndarray | None = None,
    G: np.ndarray | None = None,
) -> AxisReport:
    """Margins, bandwidth and damping of one axis' loop on a discrete plant.

    Parameters
    ----------
    plant : control.StateSpace
        Discrete SISO plant of one axis (V -> µm) at the controller rate ``1 / spec.fs_hz``.
    axis_loop : AxisLoopConfig
        The PPF and integrator coefficients to analyse.
    axis : str
        Name of the axis (``"x"`` or ``"y"``), for the report and the error messages.
    spec : DesignSpec, optional
        Targets and limits (default :class:`DesignSpec`).
    force : bool
        Return the report of an unstable closed loop instead of raising.
    f_hz : np.ndarray, optional
        Frequency grid (Hz, increasing; default :func:`design_grid` of ``plant``).
    G : np.ndarray, optional
        Plant response (complex, µm/V) at ``f_hz`` (default: computed from ``plant``).

    Returns
    -------
    AxisReport

    Raises
    ------
    ConfigError
        When the closed loop (inner PPF loop or the full loop) is unstable, unless ``force``.
    """
    spec = (spec or DesignSpec()).validate()
    require(
        plant.isdtime(strict=True) and abs(plant.dt - 1 / spec.fs_hz) < 1e-12,
        f"plant must be discrete at the controller rate 1/{spec.fs_hz:g} s, got dt = {plant.dt}",
    )
    f = design_grid(plant) if f_hz is None else f_hz
    G = freqresp(plant, f) if G is None else G
    lr = loop_response(G, f, axis_loop.ppf, axis_loop.integrator.ki_per_s, spec.fs_hz, spec.integrator_method)
    # undamped: unity integrator on G
    L1u = lr.I1 * G
    gm_u = margins(L1u, f)["gm_db"]
    ki_u, bw_u = _best_ki(L1u, lr.I1, G, f, spec)
    m1 = margins(lr.L1, f)
    gm_d = m1["gm_db"]
    m = margins(lr.L, f)
    T = lr.T
    cl = closed_loop_ss(plant, axis_loop, spec.fs_hz, spec.integrator_method, outer=True)
    inner = closed_loop_ss(plant, axis_loop, spec.fs_hz, spec.integrator_method, outer=False)
    rho = max(spectral_radius(cl), spectral_radius(inner))
    stable = rho < 1 - 1e-12
    T180 = np.interp(180.0, f, T.real) + 1j * np.interp(180.0, f, T.imag)
    peak_open = peak_db(G)
    peak_damped = peak_db(lr.Td)
    peak_abs = float(20 * math.log10(np.abs(G).max() / np.abs(lr.Td).max()))
    rep = AxisReport(
        axis=axis,
        fs_hz=spec.fs_hz,
        ppf={
            "gamma": axis_loop.ppf.gamma,
            "omega_f": axis_loop.ppf.omega_f_rad_s,
            "omega_f_hz": axis_loop.ppf.omega_f_rad_s / (2 * math.pi),
            "zeta_f": axis_loop.ppf.zeta_f,
        },
        ki=axis_loop.integrator.ki_per_s,
        gm_undamped_db=gm_u,
        ki_limit_undamped=10 ** (gm_u / 20),
        ki_undamped_design=ki_u,
        bandwidth_undamped_hz=bw_u,
        gm_damped_db=gm_d,
        ki_limit_damped=10 ** (gm_d / 20),
        ki_gain_ratio=axis_loop.integrator.ki_per_s / ki_u,
        peak_open_db=peak_open,
        peak_damped_db=peak_damped,
        peak_reduction_db=peak_open - peak_damped,
        peak_reduction_abs_db=peak_abs,
        ppf_dc_loop_gain=axis_loop.ppf.dc_gain_v_per_um * float(np.real(G[0])),
        bandwidth_hz=bandwidth_hz(T, f, ref_gain=1.0),
        peak_closed_db=float(20 * math.log10(np.abs(T).max())),
        gm_db=m["gm_db"],
        f_gm_hz=m["f_gm_hz"],
        pm_deg=m["pm_deg"],
        f_pm_hz=m["f_pm_hz"],
        spectral_radius=rho,
        stable=stable,
        t_180hz_mag=float(abs(T180)),
        t_180hz_phase_deg=float(np.degrees(np.angle(T180))),
    )
    if not stable and not force:
        raise ConfigError(
            f"axis {axis}: the closed loop is unstable (spectral radius {rho:.6f} >= 1) with "
            f"ki_per_s = {rep.ki:g}, ppf = {rep.ppf}; choose gains inside the stability margins"
        )
    return rep


# -- design ------------------------------------------------------------------------------------------
def _ppf_from_x(x: np.ndarray, wn: float, g0: float) -> PPFConfig:
    """Decision variables -> PPF: x = [omega_f / wn, zeta_f, K(0) G(0)]."""
    wf = x[0] * wn
    return PPFConfig(gamma=float(x[2] / g0 * wf * wf), omega_f_rad_s=float(wf), zeta_f=float(x[1]))


def _mode_wn(plant: control.StateSpace) -> float:
    """Natural frequency (rad/s) of the most lightly damped pole pair of a discrete plant."""
    fs = 1.0 / plant.dt
    best, wn = math.inf, math.nan
    for p in np.asarray(plant.poles()):
        if abs(p) < 1e-9:
            continue
        s = np.log(p) * fs
        if s.imag <= 0:
            continue
        z = -s.real / abs(s)
        if z < best:
            best, wn = z, abs(s)
    if not math.isfinite(wn):
        raise ConfigError("the plant has no resonant pole pair to damp")
    return wn


def design_ppf(plant: control.StateSpace, spec: DesignSpec | None = None, f_hz=None, G=None) -> PPFConfig:
    """PPF coefficients that minimise the damped plant's peak |T_d| / |G(0)| (see module doc).

    Parameters
    ----------
    plant : control.StateSpace
        Discrete SISO plant of one axis (V -> µm) at the controller rate ``1 / spec.fs_hz``.
        It must have a resonant (complex) pole pair.
    spec : DesignSpec, optional
        Targets and limits (default :class:`DesignSpec`).
    f_hz : np.ndarray, optional
        Frequency grid (Hz, increasing; default :func:`design_grid` of ``plant``).
    G : np.ndarray, optional
        Plant response (complex, µm/V) at ``f_hz`` (default: computed from ``plant``).
    """
    spec = (spec or DesignSpec()).validate()
    f = design_grid(plant) if f_hz is None else f_hz
    G = freqresp(plant, f) if G is None else G
    g0 = float(np.real(G[0]))
    wn = _mode_wn(plant)
    bounds = [(0.5, 2.0), (0.05, 1.5), (0.02, spec.ppf_dc_max)]

    def cost(x):
        ppf = _ppf_from_x(x, wn, g0)
        if ppf.omega_f_rad_s / spec.fs_hz >= 0.95 * math.pi:
            return 1e3
        lr = loop_response(G, f, ppf, 0.0, spec.fs_hz, spec.integrator_method)
        inner = closed_loop_ss(
            plant,
            AxisLoopConfig(ppf=ppf, integrator=IntegratorConfig(0.0)),
            spec.fs_hz,
            spec.integrator_method,
            outer=False,
        )
        rho = spectral_radius(inner)
        pen = 0.0 if rho < 1 else 1e3 * (rho - 1 + 1e-3)
        return float(np.log(np.abs(lr.Td).max() / abs(g0))) + pen

    best = None
    for wr in (0.9, 1.0, 1.1, 1.25):
        for zf in (0.2, 0.4, 0.7):
            for dc in (0.3, 0.6, 0.85):
                x0 = np.array([wr, zf, min(dc, spec.ppf_dc_max * 0.99)])
                c = cost(x0)
                if best is None or c < best[0]:
                    best = (c, x0)
    res = optimize.minimize(
        cost, best[1], method="Nelder-Mead", bounds=bounds, options={"xatol": 1e-4, "fatol": 1e-6, "maxiter": 2000}
    )
    return _ppf_from_x(res.x, wn, g0)


def design_integrator(
    plant: control.StateSpace, ppf: PPFConfig, spec: DesignSpec | None = None, f_hz=None, G=None
) -> float:
    """K_I (V/(µm s)) with the highest -3 dB bandwidth at GM >= gm_min_db, PM >= pm_min_deg.

    Parameters
    ----------
    plant : control.StateSpace
        Discrete SISO plant of one axis (V -> µm) at the controller rate ``1 / spec.fs_hz``.
    ppf : PPFConfig
        The PPF filter that damps the plant (the integrator is designed on the damped plant).
    spec : DesignSpec, optional
        Targets and limits (default :class:`DesignSpec`).
    f_hz : np.ndarray, optional
        Frequency grid (Hz, increasing; default :func:`design_grid` of ``plant``).
    G : np.ndarray, optional
        Plant response (complex, µm/V) at ``f_hz`` (default: computed from ``plant``).
    """
    spec = (spec or DesignSpec()).validate()
    f = design_grid(plant) if f_hz is None else f_hz
    G = freqresp(plant, f) if G is None else G
    lr = loop_response(G, f, ppf, 1.0, spec.fs_hz, spec.integrator_method)
    ki, _ = _best_ki(lr.L1, lr.I1, lr.Td, f, spec)
    return ki


@dataclass
class AxisDesign:
    """Result of :func:`design_axis`.

    Attributes
    ----------
    loop : AxisLoopConfig
        The designed PPF and integrator coefficients.
    report : AxisReport
        Their analysis (:func:`analyse_axis`).
    """

    loop: AxisLoopConfig
    report: AxisReport


def design_axis(
    plant: control.StateSpace | AxisPlant, axis: str = "x", spec: DesignSpec | None = None, force: bool = False
) -> AxisDesign:
    """PPF then integrator for one axis; ``plant`` is a discrete model at ``spec.fs_hz`` or an
    :class:`twin.model.lti.AxisPlant` (discretised here with ``spec.chain``).

    Parameters
    ----------
    plant : control.StateSpace or AxisPlant
        The axis' plant (V -> µm): discrete at ``spec.fs_hz``, or continuous parameters to discretise.
    axis : str
        Name of the axis (``"x"`` or ``"y"``), for the report.
    spec : DesignSpec, optional
        Targets and limits (default :class:`DesignSpec`).
    force : bool
        Return the design even if its closed loop is unstable (instead of raising).
    """
    spec = (spec or DesignSpec()).validate()
    if isinstance(plant, AxisPlant):
        plant = plant.discrete(spec.fs_hz, spec.chain)
    f = design_grid(plant)
    G = freqresp(plant, f)
    ppf = design_ppf(plant, spec, f, G)
    ki = design_integrator(plant, ppf, spec, f, G)
    loop = AxisLoopConfig(ppf=ppf, integrator=IntegratorConfig(ki_per_s=ki))
    rep = analyse_axis(plant, loop, axis, spec, force=force, f_hz=f, G=G)
    return AxisDesign(loop, rep)


def design(plants: dict | None = None, spec: DesignSpec | None = None, force: bool = False) -> tuple[LoopConfig, dict]:
    """Both axes. ``plants`` maps 'x'/'y' to discrete models or :class:`AxisPlant`; default: the
    paper's reference models (:meth:`AxisPlant.from_reference`). Returns (LoopConfig, reports).

    Parameters
    ----------
    plants : dict, optional
        ``{"x": plant, "y": plant}``, each a discrete ``control.StateSpace`` (V -> µm) at
        ``spec.fs_hz`` or an :class:`AxisPlant`.
    spec : DesignSpec, optional
        Targets and limits (default :class:`DesignSpec`).
    force : bool
        Return designs whose closed loop is unstable instead of raising.

    Returns
    -------
    loop : LoopConfig
        Both axes' designs, mode "closed".
    reports : dict
        ``{"x": AxisReport, "y": AxisReport}``.
    """
    spec = (spec or DesignSpec()).validate()
    if plants is None:
        plants = {ax: AxisPlant.from_reference(ax, spec.fs_hz) for ax in ("x", "y")}
    out = LoopConfig(mode="closed", integrator_method=spec.integrator_method)
    reports = {}
    for ax in ("x", "y"):
        d = design_axis(plants[ax], ax, spec, force=force)
        setattr(out, ax, d.loop)
        reports[ax] = d.report
    return out, reports
