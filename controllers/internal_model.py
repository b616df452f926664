"""Internal-model (resonant) control for periodic references, as a user controller (``--controller internal-model``).

A loop follows a sinusoid of frequency ω_r with zero steady-state error when its controller
contains the sinusoid's model, a pair of poles at ±jω_r (the internal model principle,
Francis & Wonham 1976). Bazaei, Yong and Moheimani ("Combining spiral scanning and
internal model control for sequential AFM imaging at video rate", IEEE/ASME Trans.
Mechatronics 2016) put such resonators into a spiral scanner's loop: 0.31 % tracking error
at 37.5 frames/s. Here, per axis, on top of this project's PPF + integral loop (the PPF
damping is kept)::

    u = (I(s) + Σ_k R_k(s)) (r − y) + K_PPF(s) y,     R_k(s) = k_k (s cos φ_k + ω_k sin φ_k) / (s² + ω_k²)

With the damped plant T_d = G / (1 − K_PPF G) and the controller C_{k−1} = I + R_1 + … + R_{k−1}
already in place, the k-th resonator sees P_k = T_d / (1 + C_{k−1} T_d). Near s = jω_k,
R_k ≈ k_k e^{−jφ_k} / (2 (s − jω_k)), so the new closed-loop pole pair sits at
s ≈ jω_k − (k_k / 2) |P_k(jω_k)| e^{j(∠P_k − φ_k)}: choosing φ_k = ∠P_k(jω_k) moves it straight
into the left half-plane, with decay rate σ = k_k |P_k(jω_k)| / 2 (rad/s), the rate at which
the tracking error at ω_k dies out. :func:`design_internal_model` places the resonators in
turn for a common σ, for each fraction of the PPF + integral design's K_I
(:data:`KI_FRACTIONS`) finds the largest σ whose loop L = (I + Σ R_k) T_d keeps the gain and
phase margins of :class:`controllers.design.DesignSpec` (GM >= 6 dB, PM >= 45° by default)
with a stable closed loop, and keeps the design whose slowest resonator pole, read from the
closed loop's eigenvalues, decays fastest (the placement rule is first order in σ/ω, so
at low ω the actual decay peaks below the largest feasible σ). No σ that meets the margins
-> :class:`twin.core.errors.ConfigError`.

Everything is discrete at the controller rate: each R_k is sampled with Tustin pre-warped at
ω_k (python-control ``sample_system``), which keeps its poles exactly at e^{±jω_k T}, and the
margins are those of the discrete loop with the plant's ZOH, sensor and delay
(:meth:`twin.model.lti.AxisPlant.discrete`), as for the PPF + integral design.

A reference whose amplitude grows linearly (the CAV spiral: r = P f t) is a sinusoid times
a ramp; one resonator leaves an error of about (dr/dt) / σ (the lag of its envelope: the
pitch times the revolution rate over σ, 4.2 µm/s / σ at 180 Hz and 512 curves over 6 µm).
Its exact model, (s² + ω²)², cannot be placed by a gain and a phase: from a double pole the
root locus leaves in opposite directions, one branch into the right half-plane, so it needs
a numerator of its own (lead terms), which is not built here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from twin.core.lazy import lazy_import
from twin.core.config import param, section
from twin.core.errors import ConfigError, require
from twin.model.lti import StagePlant, freqresp, spectral_radius

from .design import DesignSpec, close_loop, design_grid, loop_response, margins
from .discrete import two_axis_ss
from .integral import integrator_discrete_coeffs
from .loops import LoopConfig
from .ppf import ppf_discrete_coeffs

control = lazy_import("control")  # python-control, imported at first use (twin.core.lazy)

#: fractions of the PPF + integral design's K_I tried (largest first)
KI_FRACTIONS = (1.0, 0.8, 0.6, 0.45, 0.3, 0.2, 0.1)
#: resonator decay rates compared per K_I, log-spaced up to the largest that meets the margins
SIGMA_CANDIDATES = 10


@dataclass
class InternalModelConfig:
    """Options of the internal-model design (``--set imc.*``).

    Attributes
    ----------
    sigma_min_rad_s, sigma_max_rad_s : float
        Range searched for the resonators' decay rate σ (rad/s); a design whose slowest
        resonator pole decays slower than ``sigma_min_rad_s`` is refused.
    """

    sigma_min_rad_s: float = param(
        2.0,
        "rad/s",
        "smallest resonator decay rate tried, and accepted from the "
        "closed loop's eigenvalues (error time constant 0.5 s)",
        "choice",
    )
    sigma_max_rad_s: float = param(
        3000.0, "rad/s", "largest resonator decay rate tried (about the loop's bandwidth)", "choice"
    )

    def validate(self) -> "InternalModelConfig":
        """Check the ranges; returns ``self`` (raises :class:`ConfigError`)."""
        require(
            0 < self.sigma_min_rad_s < self.sigma_max_rad_s <= 1e5,
            f"imc.sigma_min_rad_s and imc.sigma_max_rad_s must satisfy 0 < min < max <= 1e5 rad/s, got "
            f"{self.sigma_min_rad_s} and {self.sigma_max_rad_s}",
        )
        return self


@dataclass
class InternalModelSection:
    """Wrapper so scenario overrides read ``imc.<name>`` (:meth:`twin.app.scenario.Run.config_for`).

    Attributes
    ----------
    imc : InternalModelConfig
        The internal-model design's options.
    """

    imc: InternalModelConfig = section(InternalModelConfig)

    def validate(self) -> "InternalModelSection":
        """Validate the options; returns ``self``."""
        self.imc.validate()
        return self


@dataclass
class AxisInternalModel:
    """The internal-model design of one axis.

    Attributes
    ----------
    axis : str
        ``"x"`` or ``"y"``.
    frequencies_hz : tuple of float
        The resonators' frequencies (Hz).
    ki_per_s : float
        Integral gain kept (V/(µm·s)).
    gains : list of float
        Resonator gains k_k (V/µm·rad/s).
    phases_rad : list of float
        Resonator phases φ_k (rad).
    sigma_design_rad_s : float
        The decay rate σ the resonators were placed for (rad/s).
    sigma_rad_s : list of float
        Decay rate of the closed-loop pole nearest each resonator (rad/s), from the eigenvalues.
    gm_db, pm_deg : float
        Gain and phase margins of the loop (I + Σ R) T_d.
    spectral_radius : float
        Largest closed-loop pole magnitude (< 1: stable).
    controller : control.StateSpace
        The axis' controller, inputs [r, y] (µm), output u (V).
    """

    axis: str
    frequencies_hz: tuple
    ki_per_s: float
    gains: list
    phases_rad: list
    sigma_design_rad_s: float
    sigma_rad_s: list
    gm_db: float
    pm_deg: float
    spectral_radius: float
    controller: control.StateSpace = field(repr=False)

    def summary(self) -> dict:
        """Plain data for ``summary.json``."""
        return {
            "axis": self.axis,
            "frequencies_hz": list(self.frequencies_hz),
            "ki_per_s": self.ki_per_s,
            "gains": self.gains,
            "phases_rad": self.phases_rad,
            "sigma_design_rad_s": self.sigma_design_rad_s,
            "sigma_rad_s": self.sigma_rad_s,
            "gm_db": self.gm_db,
            "pm_deg": self.pm_deg,
            "spectral_radius": self.spectral_radius,
        }


@dataclass
class InternalModelDesign:
    """Both axes' internal-model controllers.

    Attributes
    ----------
    x, y : AxisInternalModel
        The axes.
    ss : control.StateSpace
        The two-axis user controller: discrete, inputs [r_x, r_y, y_x, y_y]
        (µm), outputs [u_x, u_y] (V).
    fs_hz : float
        Controller rate (Hz).
    """

    x: AxisInternalModel
    y: AxisInternalModel
    ss: control.StateSpace = field(repr=False)
    fs_hz: float

    def summary(self) -> dict:
        """Plain data for ``summary.json``."""
        return {"x": self.x.summary(), "y": self.y.summary(), "fs_hz": self.fs_hz}


def resonator(omega_rad_s: float, phase_rad: float, fs_hz: float) -> control.TransferFunction:
    """Unit-gain discrete resonator (s cos φ + ω sin φ) / (s² + ω²), Tustin pre-warped at ω.

    Parameters
    ----------
    omega_rad_s : float
        Frequency ω (rad/s), below Nyquist.
    phase_rad : float
        Phase φ (rad).
    fs_hz : float
        Controller rate (Hz).
    """
    require(
        0 < omega_rad_s < math.pi * fs_hz,
        f"a resonator frequency must lie in (0, {fs_hz / 2:g}) Hz, got {omega_rad_s / (2 * math.pi):g} Hz",
    )
    c, s = math.cos(phase_rad), math.sin(phase_rad)
    num = [c, omega_rad_s * s] if abs(c) > 1e-12 else [omega_rad_s * s]  # no spurious leading ~1e-17 coefficient
    sys = control.tf(num, [1.0, 0.0, omega_rad_s**2])
    return control.sample_system(sys, 1.0 / fs_hz, method="tustin", prewarp_frequency=omega_rad_s)


def _axis_controller(error_parts, ppf: control.TransferFunction) -> control.StateSpace:
    """[r, y] -> u for u = (Σ error_parts) (r − y) + K_PPF y.

    Each part is realised on its own (1 state for the integrator, 2 per resonator and for the
    PPF; a resonator in rotation form, :func:`rotation_form`) and the parts are put side by
    side: the transfer function of their sum has clustered poles near z = 1 (integrator,
    resonators at ω T << 1), whose single companion-form realisation amplifies rounding
    (measured: the loop solve's replay check then fails, by 3e-7 to 3e-5 V against its 3e-9 V tolerance).
    """
    blocks = [
        (rotation_form(part) if len(np.atleast_1d(np.squeeze(part.den[0][0]))) == 3 else control.ss(part), 0)
        for part in error_parts
    ]
    blocks.append((control.ss(ppf), 1))
    n = sum(b.nstates for b, _ in blocks)
    A, B, C, D = np.zeros((n, n)), np.zeros((n, 2)), np.zeros((1, n)), np.zeros((1, 2))
    i = 0
    for b, on_y in blocks:
        sl = slice(i, i + b.nstates)
        A[sl, sl] = b.A
        col = np.asarray(b.B)[:, 0]
        if on_y:  # K_PPF y
            B[sl, 1] = col
            D[0, 1] += b.D[0, 0]
        else:  # part (r - y)
            B[sl, 0], B[sl, 1] = col, -col
            D[0, 0] += b.D[0, 0]
            D[0, 1] -= b.D[0, 0]
        C[0, sl] = np.asarray(b.C)[0]
        i += b.nstates
    return control.ss(A, B, C, D, dt=blocks[0][0].dt)


def rotation_form(tf: control.TransferFunction) -> control.StateSpace:
    """A discrete second-order SISO ``tf`` with poles e^{±jθ} on the unit circle, realised with
    A = [[cos θ, −sin θ], [sin θ, cos θ]] (a rotation: no growth of rounding), B = [1, 0]ᵀ.

    With b(z) = b0 z² + b1 z + b2 and a(z) = z² − 2 cos θ z + 1: D = b0, and
    C (zI − A)⁻¹ B = (g1 (z − cos θ) + g2 sin θ) / a(z) matches b(z) − b0 a(z) = c1 z + c0 for
    g1 = c1, g2 = (c0 + c1 cos θ) / sin θ.

    Parameters
    ----------
    tf : control.TransferFunction
        Discrete, order 2, denominator z² + a1 z + 1 with |a1| < 2 (e.g. :func:`resonator`).
    """
    b = np.asarray(tf.num[0][0], dtype=float).ravel()
    a = np.asarray(tf.den[0][0], dtype=float).ravel()
    require(a.size == 3 and b.size <= 3, "rotation_form needs a second-order transfer function")
    b = np.concatenate([np.zeros(3 - b.size), b]) / a[0]
    a = a / a[0]
    require(abs(a[2] - 1) < 1e-9 and abs(a[1]) < 2, f"rotation_form needs poles on the unit circle, got den {a}")
    c = -a[1] / 2
    sn = math.sqrt(max(1 - c * c, 0.0))
    c1, c0 = b[1] - b[0] * a[1], b[2] - b[0]
    A = np.array([[c, -sn], [sn, c]])
    return control.ss(A, [[1.0], [0.0]], [[c1, (c0 + c1 * c) / sn]], [[b[0]]], dt=tf.dt)


def _refined_grid(plant: control.StateSpace, freqs_hz) -> np.ndarray:
    """:func:`controllers.design.design_grid` with points crowding each resonator frequency."""
    f = [design_grid(plant)]
    for fr in freqs_hz:
        d = np.geomspace(1e-7, 0.3, 400) * fr
        f += [fr - d, fr + d]
    f = np.unique(np.concatenate(f))
    return f[(f > 0) & (f < 0.4995 / plant.dt)]


def loop_margins(L: np.ndarray, f_hz: np.ndarray, poles_hz) -> dict:
    """:func:`controllers.design.margins` of a loop with poles on the jω axis at ``poles_hz``.

    L passes through infinity at each resonator's pole, where its imaginary part changes sign
    without crossing the real axis; interpolating across it would report a phase crossover
    that is not there. The grid is cut at each pole and the margins of the pieces combined
    (the smallest gain margin, the phase margin of smallest magnitude).

    Parameters
    ----------
    L : np.ndarray
        Loop response (complex) at ``f_hz``.
    f_hz : np.ndarray
        Frequencies (Hz, increasing), none exactly at a pole.
    poles_hz : sequence of float
        Frequencies of the loop's poles on the jω axis (Hz).
    """
    cuts = np.searchsorted(f_hz, sorted(poles_hz))
    out = {"gm_db": math.inf, "f_gm_hz": math.nan, "pm_deg": math.inf, "f_pm_hz": math.nan, "gm_lower_db": -math.inf}
    for sl in np.split(np.arange(len(f_hz)), cuts):
        if len(sl) < 2:
            continue
        m = margins(L[sl], f_hz[sl])
        if m["gm_db"] < out["gm_db"]:
            out["gm_db"], out["f_gm_hz"] = m["gm_db"], m["f_gm_hz"]
        if abs(m["pm_deg"]) < abs(out["pm_deg"]):
            out["pm_deg"], out["f_pm_hz"] = m["pm_deg"], m["f_pm_hz"]
        out["gm_lower_db"] = max(out["gm_lower_db"], m["gm_lower_db"])
    return out


def _nearest_decay(cl: control.StateSpace, omega_rad_s: float, fs_hz: float) -> float:
    """Decay rate (rad/s) of the closed-loop pole nearest e^{jω T}."""
    z = np.asarray(cl.poles())
    target = np.exp(1j * omega_rad_s / fs_hz)
    p = z[np.argmin(np.abs(z - target))]
    return float(-math.log(max(abs(p), 1e-300)) * fs_hz)


def _check_frequencies(frequencies_hz, fs_hz: float, axis: str) -> tuple:
    """The distinct resonator frequencies in increasing order (Hz); each must lie in (0, fs/2)."""
    freqs = tuple(sorted({float(f) for f in frequencies_hz}))
    require(
        len(freqs) >= 1 and all(math.isfinite(f) and 0 < f < fs_hz / 2 for f in freqs),
        f"the internal model of axis {axis} needs frequencies in (0, {fs_hz / 2:g}) Hz, got {tuple(frequencies_hz)}",
    )
    return freqs


@dataclass
class _ResonatorProblem:
    """What every trial design of one axis shares: the plant, the kept PPF and the responses on the grid.

    Attributes
    ----------
    plant : control.StateSpace, the axis' discrete plant (V -> µm)
    freqs : tuple, resonator frequencies (Hz)
    fs_hz : float, controller rate (Hz)
    integrator_method : str, the integrator's discretisation
    ppf : control.TransferFunction, the kept PPF
    f : ndarray, the frequency grid (Hz)
    Td : ndarray, the damped plant on the grid
    I1 : ndarray, the unit integrator on the grid
    lr_r : the loop response at the resonator frequencies (:func:`controllers.design.loop_response`)
    basis : list, per resonator (ω, responses of its two unit parts on the grid, and at the others' frequencies)
    """

    plant: control.StateSpace
    freqs: tuple
    fs_hz: float
    integrator_method: str
    ppf: control.TransferFunction
    f: np.ndarray
    Td: np.ndarray
    I1: np.ndarray
    lr_r: object
    basis: list


def _resonator_basis(freqs: tuple, f: np.ndarray, fs_hz: float) -> list:
    """Responses of each resonator's two unit parts on the grid ``f`` and at the other resonators' frequencies.

    R(φ) = cos φ R_c + sin φ R_s with R_c = s / (s² + ω²), R_s = ω / (s² + ω²), and Tustin is linear:
    the responses of the two unit parts, computed once, give every resonator's.
    """
    basis = []
    for i, fr in enumerate(freqs):
        w = 2 * math.pi * fr
        rc, rs = resonator(w, 0.0, fs_hz), resonator(w, math.pi / 2, fs_hz)
        others = np.array([g if j != i else 0.5 * fr for j, g in enumerate(freqs)])  # own pole: not evaluated
        basis.append((w, (freqresp(rc, f), freqresp(rs, f)), (freqresp(rc, others), freqresp(rs, others))))
    return basis


def _resonator_problem(plant, loop: LoopConfig, axis: str, freqs: tuple, fs_hz: float) -> _ResonatorProblem:
    """The axis' PPF kept, its damped plant and integrator on a grid refined at ``freqs``, the resonator basis."""
    al = loop.axis(axis)
    bP, aP = ppf_discrete_coeffs(al.ppf, fs_hz)
    ppf = control.tf(bP, aP, 1.0 / fs_hz)
    f = _refined_grid(plant, freqs)
    G = freqresp(plant, f)
    lr = loop_response(G, f, al.ppf, 1.0, fs_hz, loop.integrator_method)
    at_r = freqresp(plant, np.array(freqs))
    lr_r = loop_response(at_r, np.array(freqs), al.ppf, 1.0, fs_hz, loop.integrator_method)
    basis = _resonator_basis(freqs, f, fs_hz)
    return _ResonatorProblem(plant, freqs, fs_hz, loop.integrator_method, ppf, f, lr.Td, lr.I1, lr_r, basis)


def _place_resonators(pb: _ResonatorProblem, ki: float, sigma: float):
    """The integrator and the resonators placed in turn for decay rate ``sigma`` (rad/s): the error
    parts of the controller, its response on the grid, the resonators' gains and phases."""
    fs_hz = pb.fs_hz
    bI, aI = integrator_discrete_coeffs(ki, fs_hz, pb.integrator_method)
    ce = [control.tf(bI, aI, 1.0 / fs_hz)]
    c_grid = ki * pb.I1
    c_r = ki * pb.lr_r.I1
    gains, phases = [], []
    for i, (w, (gc, gs), (oc, os_)) in enumerate(pb.basis):
        p_eff = pb.lr_r.Td[i] / (1 + c_r[i] * pb.lr_r.Td[i])
        phi = float(np.angle(p_eff))
        k = 2 * sigma / abs(p_eff)
        ce.append(k * resonator(w, phi, fs_hz))
        c_grid = c_grid + k * (math.cos(phi) * gc + math.sin(phi) * gs)
        c_r = c_r + k * (math.cos(phi) * oc + math.sin(phi) * os_)
        gains.append(float(k))
        phases.append(phi)
    return ce, c_grid, gains, phases


def _evaluate(pb: _ResonatorProblem, spec: DesignSpec, ki: float, sigma: float):
    """One trial design: whether it meets the margins with a stable loop, and what it is."""
    ce, c_grid, gains, phases = _place_resonators(pb, ki, sigma)
    m = loop_margins(c_grid * pb.Td, pb.f, pb.freqs)
    ctrl = _axis_controller(ce, pb.ppf)
    cl = close_loop(pb.plant, ctrl)
    rho = spectral_radius(cl)
    ok = rho < 1 - 1e-12 and m["gm_db"] >= spec.gm_min_db and m["pm_deg"] >= spec.pm_min_deg
    return ok, dict(ctrl=ctrl, cl=cl, rho=rho, m=m, gains=gains, phases=phases)


def _slowest_decay(pb: _ResonatorProblem, res: dict) -> float:
    """Decay rate (rad/s) of the slowest closed-loop pole near a resonator."""
    return min(_nearest_decay(res["cl"], 2 * math.pi * fr, pb.fs_hz) for fr in pb.freqs)


def _largest_feasible_sigma(pb: _ResonatorProblem, spec: DesignSpec, cfg: InternalModelConfig, ki: float) -> float:
    """The largest σ in the configured range that meets the margins at ``ki`` (bisection in log σ)."""
    lo, hi = cfg.sigma_min_rad_s, cfg.sigma_max_rad_s
    if _evaluate(pb, spec, ki, hi)[0]:
        return hi
    for _ in range(14):
        mid = math.sqrt(lo * hi)
        if _evaluate(pb, spec, ki, mid)[0]:
            lo = mid
        else:
            hi = mid
    return lo


def _best_design(pb: _ResonatorProblem, spec: DesignSpec, cfg: InternalModelConfig, ki_max: float):
    """Over :data:`KI_FRACTIONS` of ``ki_max`` and σ up to the largest feasible, the design whose slowest
    resonator pole decays fastest: (its decay rate, ki, sigma, result), or None when none is feasible."""
    best = None
    for frac in KI_FRACTIONS:
        ki = frac * ki_max
        if not _evaluate(pb, spec, ki, cfg.sigma_min_rad_s)[0]:
            continue
        lo = _largest_feasible_sigma(pb, spec, cfg, ki)
        # the placement rule is first order in sigma / omega: the fastest actual decay may lie below
        # the largest feasible sigma, so the candidates are compared by their eigenvalues
        for sigma in np.geomspace(cfg.sigma_min_rad_s, lo, SIGMA_CANDIDATES) if lo > cfg.sigma_min_rad_s else [lo]:
            ok, res = _evaluate(pb, spec, ki, float(sigma))
            if not ok:
                continue
            slowest = _slowest_decay(pb, res)
            if best is None or slowest > best[0] * (1 + 1e-3):
                best = (slowest, ki, float(sigma), res)
    return best


def _require_design(best, axis: str, freqs: tuple, spec: DesignSpec, cfg: InternalModelConfig) -> None:
    """ConfigError when no design meets the margins, or the best decays slower than ``cfg.sigma_min_rad_s``."""
    if best is None:
        raise ConfigError(
            f"axis {axis}: no internal model at {', '.join(f'{fr:.4g}' for fr in freqs)} Hz keeps "
            f"GM >= {spec.gm_min_db:g} dB and PM >= {spec.pm_min_deg:g} deg with a stable loop (even "
            f"at sigma = {cfg.sigma_min_rad_s:g} rad/s and {KI_FRACTIONS[-1]:g} x K_I): lower the "
            f"reference frequencies or the margins required"
        )
    if best[0] < cfg.sigma_min_rad_s:
        raise ConfigError(
            f"axis {axis}: the internal model at {', '.join(f'{fr:.4g}' for fr in freqs)} Hz meets the "
            f"margins only with its slowest pole decaying at {best[0]:.3g} rad/s < imc.sigma_min_rad_s = "
            f"{cfg.sigma_min_rad_s:g} rad/s (an error time constant of {1 / max(best[0], 1e-9):.3g} s)"
            + (
                f": resonators {min(np.diff(freqs)):.3g} Hz apart act as one double pole, whose root "
                f"locus leaves into the right half-plane"
                if len(freqs) > 1
                else ""
            )
        )


def design_axis_internal_model(
    plant: control.StateSpace,
    loop: LoopConfig,
    axis: str,
    frequencies_hz,
    fs_hz: float,
    cfg: InternalModelConfig | None = None,
    spec: DesignSpec | None = None,
) -> AxisInternalModel:
    """Resonators at ``frequencies_hz`` on one axis' PPF + integral loop (module docstring).

    Parameters
    ----------
    plant : control.StateSpace
        Discrete SISO plant of the axis (V -> µm) at ``fs_hz``.
    loop : LoopConfig
        The PPF + integral loop whose PPF is kept and whose K_I is the largest tried.
    axis : str
        ``"x"`` or ``"y"``.
    frequencies_hz : sequence of float
        The reference's frequencies on this axis (Hz), e.g. ``Trajectory.reference_hz[axis]``.
    fs_hz : float
        Controller rate (Hz).
    cfg : InternalModelConfig, optional
        Options (default :class:`InternalModelConfig`).
    spec : DesignSpec, optional
        Margins required (default :class:`DesignSpec`: GM >= 6 dB, PM >= 45°).

    Returns
    -------
    AxisInternalModel
        The resonators' gains and phases, the K_I kept, the decay rates and margins, the controller.

    Raises
    ------
    ConfigError
        When no resonator gain meets the margins with a stable loop, or the best one leaves a
        pole decaying slower than ``cfg.sigma_min_rad_s``.
    """
    cfg = (cfg or InternalModelConfig()).validate()
    spec = (spec or DesignSpec(fs_hz=fs_hz)).validate()
    freqs = _check_frequencies(frequencies_hz, fs_hz, axis)
    pb = _resonator_problem(plant, loop, axis, freqs, fs_hz)
    best = _best_design(pb, spec, cfg, loop.axis(axis).integrator.ki_per_s)
    _require_design(best, axis, freqs, spec, cfg)
    _, ki, sigma, res = best
    decays = [_nearest_decay(res["cl"], 2 * math.pi * fr, fs_hz) for fr in freqs]
    return AxisInternalModel(
        axis,
        freqs,
        float(ki),
        res["gains"],
        res["phases"],
        float(sigma),
        decays,
        float(res["m"]["gm_db"]),
        float(res["m"]["pm_deg"]),
        float(res["rho"]),
        res["ctrl"],
    )


def design_internal_model(
    stage: StagePlant,
    loop: LoopConfig,
    reference_hz: dict,
    fs_hz: float,
    cfg: InternalModelConfig | None = None,
    spec: DesignSpec | None = None,
    chain: str = "twin",
) -> InternalModelDesign:
    """Internal-model controllers for both axes at the reference's frequencies.

    Parameters
    ----------
    stage : StagePlant
        The twin's plant (:meth:`StagePlant.from_stage_config` for the configured stage, or an
        identified one); each axis is designed on its own discrete model.
    loop : LoopConfig
        The PPF + integral loop kept underneath (the PPF as it is, K_I up to its value).
    reference_hz : dict
        ``{"x": (f, ...), "y": (f, ...)}`` (Hz), e.g. :attr:`twin.scan.Trajectory.reference_hz`.
    fs_hz : float
        Controller rate (Hz).
    cfg : InternalModelConfig, optional
        Options.
    spec : DesignSpec, optional
        Margins required.
    chain : {"twin", "exact"}
        Discretisation of the sensor part (:mod:`twin.model.lti`).

    Returns
    -------
    InternalModelDesign
    """
    require(
        isinstance(reference_hz, dict) and set(reference_hz) >= {"x", "y"},
        "the internal model needs the reference's frequencies per axis ({'x': (...), 'y': (...)}); this pattern "
        "declares none (Trajectory.reference_hz is None)",
    )
    axes = {}
    for ax in ("x", "y"):
        p = stage.axis(ax).discrete(fs_hz, chain)
        axes[ax] = design_axis_internal_model(p, loop, ax, reference_hz[ax], fs_hz, cfg, spec)
    ss = two_axis_ss(axes["x"].controller, axes["y"].controller)
    return InternalModelDesign(axes["x"], axes["y"], ss, float(fs_hz))


def make(
    stage_config, fs_hz: float, trajectory=None, loop: LoopConfig | None = None, cfg: InternalModelConfig | None = None
):
    """User-controller factory (``--controller internal-model``): the internal-model design
    for ``trajectory``'s frequencies on the configured stage, as a python-control ``StateSpace``.

    Parameters
    ----------
    stage_config : twin.core.parameters.StageConfig
        The stage (its plant parameters, :meth:`StagePlant.from_stage_config`).
    fs_hz : float
        Controller rate (Hz).
    trajectory : twin.scan.Trajectory
        The scan: its ``reference_hz``.
    loop : LoopConfig, optional
        The PPF + integral loop underneath (default: this project's design).
    cfg : InternalModelConfig, optional
        Options.
    """
    if trajectory is None:
        raise ConfigError(
            "the internal-model controller needs the scan's frequencies: it is built for a trajectory "
            "(the imaging scenario passes it)"
        )
    d = design_internal_model(
        StagePlant.from_stage_config(stage_config), loop or LoopConfig(), trajectory.reference_hz, fs_hz, cfg
    )
    return d.ss
