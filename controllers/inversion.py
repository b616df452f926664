"""Model inversion for CLV input shaping (paper Sec. II-C, eqs. 20–24), made stable for any zeros.

The model is a discrete SISO transfer function, usually obtained from a continuous one by
the bilinear transform (python-control ``sample_system(..., method="bilinear")``), written in
powers of z⁻¹ with both polynomials padded to the model order m:

    G(z) = (b0 + b1 z⁻¹ + … + bm z⁻ᵐ) / (1 + a1 z⁻¹ + … + am z⁻ᵐ)              (eq. 20)

so that ``A(q⁻¹) x[n] = B(q⁻¹) u[n]`` (eq. 21). Leading zeros ``b0 = … = b(d−1) = 0`` mean a
relative degree d (the input acts d samples later).

* :func:`paper_recursion` — eq. (22), run backwards from arbitrary end values
  ``u[N−1], …, u[N−m]`` (we take the DC inverse of the last desired sample). Its homogeneous
  modes are zᵏ for the zeros z of G, so it is stable exactly when every zero lies outside the
  unit circle (the paper's assumption; true for the repo's reading of the paper's models,
  whose continuous zeros are a right-half-plane pair). Relative degree needs no special care
  here: the recursion solves eq. (21) directly.
* :func:`stable_inversion` — any mix of zeros: factor B = b_d z⁻ᵈ B_in B_out (zeros inside /
  outside), run ``w = A / B_in · x[k + d]`` forwards (stable: the poles are the inside zeros)
  and solve ``B_out u = w / b_d`` backwards (stable: the outside zeros). The d-sample preview
  pads the desired output with its last value. A zero within ``circle_tol`` of the unit
  circle has no stable inverse either way and raises :class:`~twin.core.errors.ConfigError`.

Both return ``u`` such that the model, started in the state consistent with the first m
samples of the desired output (see :func:`simulate`), reproduces ``x`` to rounding. A
physical scanner starting at rest needs a lead-in to reach that state; that is the caller's
business (a CLV spiral played in reverse starts at r_end).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.core.lazy import lazy_import
from twin.core.errors import ConfigError, require, require_choice, require_finite_positive, require_vector

signal = lazy_import("scipy.signal")  # imported at first use (twin.core.lazy)

#: default half-width of the band around |z| = 1 where a zero counts as "on the unit circle"
#: (its inverse mode would need more than ~1/tol samples to decay)
DEFAULT_CIRCLE_TOL = 1e-4


# ---------------------------------------------------------------------------------------
# models
# ---------------------------------------------------------------------------------------
def discretise(model, fs_hz: float, method: str = "bilinear", prewarp_frequency_rad_s: float | None = None):
    """Discretise a continuous SISO model at ``fs_hz`` (default: the paper's bilinear transform).

    Parameters
    ----------
    model : control.LTI
        Continuous SISO python-control system (anything ``control.tf`` accepts).
    fs_hz : float
        Sampling rate (Hz); the sampling period is 1 / ``fs_hz``.
    method : str
        Discretisation method of ``control.sample_system`` (``"bilinear"``/``"tustin"``, ``"zoh"``, …).
    prewarp_frequency_rad_s : float, optional
        Frequency (rad/s) at which the bilinear transform is pre-warped (default: none).

    Returns
    -------
    control.TransferFunction
        The discrete model, ``dt = 1 / fs_hz``.

    Raises
    ------
    ConfigError
        For a non-SISO or already discrete model, or a strictly proper model with the
        bilinear transform (that maps its relative degree to zeros at z = −1, on the unit
        circle, which no inversion can handle; use ``method="zoh"`` or a biproper model).
    """
    import control

    fs = require_finite_positive("fs_hz", fs_hz, "Hz")
    sys = control.tf(model)
    require(sys.ninputs == 1 and sys.noutputs == 1, f"the model must be SISO, got {sys.noutputs}x{sys.ninputs}")
    if sys.isdtime(strict=True):
        raise ConfigError("the model is already discrete; pass it directly")
    num = np.trim_zeros(np.atleast_1d(np.asarray(sys.num[0][0], dtype=float)), "f")
    den = np.trim_zeros(np.atleast_1d(np.asarray(sys.den[0][0], dtype=float)), "f")
    if method in ("bilinear", "tustin") and len(num) < len(den):
        raise ConfigError(
            f"the bilinear transform of a strictly proper model (relative degree {len(den) - len(num)}) puts zeros "
            f"at z = -1, on the unit circle; use method='zoh' or a biproper model"
        )
    kw = {}
    if prewarp_frequency_rad_s is not None:
        kw["prewarp_frequency"] = float(prewarp_frequency_rad_s)
    return control.sample_system(sys, 1.0 / fs, method=method, **kw)


@dataclass(frozen=True)
class Polynomials:
    """A discrete SISO model in powers of z⁻¹ (both arrays of length order + 1, a[0] = 1).

    Attributes
    ----------
    b : np.ndarray
        Numerator coefficients b0 … bm of z⁻⁰ … z⁻ᵐ (leading zeros: the relative degree).
    a : np.ndarray
        Denominator coefficients 1, a1 … am.
    dt_s : float or None
        Sampling period (s); None when unknown (``(num, den)`` given, or ``dt = True``).
    """

    b: np.ndarray
    a: np.ndarray
    dt_s: float | None

    @property
    def order(self) -> int:
        """Model order m (``len(a) - 1``)."""
        return len(self.a) - 1

    @property
    def relative_degree(self) -> int:
        """Number of leading zero coefficients of b (input delay in samples)."""
        nz = np.flatnonzero(self.b)
        return int(nz[0]) if nz.size else len(self.b)

    @property
    def dc_gain(self) -> float:
        """Static gain G(1) = sum(b) / sum(a)."""
        return float(self.b.sum() / self.a.sum())


def polynomials(Gz, rel_tol: float = 1e-12) -> Polynomials:
    """z⁻¹ coefficients of a discrete SISO model (python-control system or ``(num, den)`` in z).

    Numerator coefficients smaller than ``rel_tol`` times the largest are set to zero.

    Parameters
    ----------
    Gz : control.LTI or (num, den)
        Discrete SISO python-control system, or numerator and denominator coefficients in
        descending powers of z.
    rel_tol : float
        Relative threshold (dimensionless) below which numerator coefficients are zeroed.
    """
    if isinstance(Gz, tuple) and len(Gz) == 2:
        num, den, dt = np.asarray(Gz[0], float), np.asarray(Gz[1], float), None
    else:
        import control

        require(
            isinstance(Gz, control.LTI),
            f"model must be a discrete python-control system or (num, den), got {type(Gz).__name__}",
        )
        sys = control.tf(Gz)
        require(sys.ninputs == 1 and sys.noutputs == 1, f"the model must be SISO, got {sys.noutputs}x{sys.ninputs}")
        require(sys.isdtime(strict=True), "the model must be discrete; discretise it first (discretise(model, fs_hz))")
        num, den = np.asarray(sys.num[0][0], float), np.asarray(sys.den[0][0], float)
        dt = None if sys.dt is True else float(sys.dt)
    num = np.atleast_1d(num)
    den = np.trim_zeros(np.atleast_1d(den), "f")
    require(
        den.size > 0 and bool(np.all(np.isfinite(den))) and bool(np.all(np.isfinite(num))),
        "model coefficients must be finite with a non-zero denominator",
    )
    num = num.copy()
    if np.any(num):
        num[np.abs(num) < rel_tol * np.abs(num).max()] = 0.0
    num = np.trim_zeros(num, "f")
    if num.size == 0:
        raise ConfigError("model numerator is zero: nothing to invert")
    if len(num) > len(den):
        raise ConfigError(f"model is improper (numerator degree {len(num) - 1} > denominator degree {len(den) - 1})")
    b = np.concatenate([np.zeros(len(den) - len(num)), num]) / den[0]
    a = den / den[0]
    return Polynomials(b, a, dt)


@dataclass(frozen=True)
class ZeroLocations:
    """Finite zeros of G(z), sorted by where they are relative to the unit circle.

    Attributes
    ----------
    zeros : np.ndarray
        All finite zeros (complex).
    inside, outside, on_circle : np.ndarray
        The zeros with |z| < 1 − ``circle_tol``, |z| > 1 + ``circle_tol``, and | |z| − 1 | <= ``circle_tol``.
    circle_tol : float
        Half-width of the band around |z| = 1 (dimensionless) used to sort them.
    """

    zeros: np.ndarray
    inside: np.ndarray
    outside: np.ndarray
    on_circle: np.ndarray
    circle_tol: float

    @property
    def all_outside(self) -> bool:
        """True when the paper's backward recursion is stable."""
        return self.inside.size == 0 and self.on_circle.size == 0

    @property
    def mixed(self) -> bool:
        """True when there are zeros both inside and outside the unit circle."""
        return self.inside.size > 0 and self.outside.size > 0

    @property
    def min_distance_to_circle(self) -> float:
        """Smallest | |z| - 1 | over the zeros (dimensionless; ``inf`` without zeros)."""
        return float(np.min(np.abs(np.abs(self.zeros) - 1.0))) if self.zeros.size else math.inf

    def describe(self) -> dict:
        """Scalar description (zeros as ``[real, imag]`` pairs, counts per region) for ``summary.json``."""
        fmt = lambda z: [[float(v.real), float(v.imag)] for v in z]  # noqa: E731
        return {
            "zeros": fmt(self.zeros),
            "n_inside": int(self.inside.size),
            "n_outside": int(self.outside.size),
            "n_on_circle": int(self.on_circle.size),
            "all_outside": self.all_outside,
            "min_distance_to_circle": self.min_distance_to_circle,
        }


def zero_locations(Gz, circle_tol: float = DEFAULT_CIRCLE_TOL) -> ZeroLocations:
    """Finite zeros of a discrete model and their position relative to |z| = 1.

    Parameters
    ----------
    Gz : control.LTI, (num, den) or Polynomials
        Discrete SISO model: a python-control system, coefficients ``(num, den)`` in powers of z, or
        :func:`polynomials` of it.
    circle_tol : float
        Half-width of the band around |z| = 1 (dimensionless) in which a zero counts as on the unit
        circle (default :data:`DEFAULT_CIRCLE_TOL`).
    """
    p = Gz if isinstance(Gz, Polynomials) else polynomials(Gz)
    bz = p.b[p.relative_degree :]
    z = np.roots(bz) if bz.size > 1 else np.zeros(0, complex)
    z = np.asarray(z, dtype=complex)
    m = np.abs(z)
    return ZeroLocations(z, z[m < 1 - circle_tol], z[m > 1 + circle_tol], z[np.abs(m - 1) <= circle_tol], circle_tol)


def _require_off_circle(zl: ZeroLocations) -> None:
    if zl.on_circle.size:
        zs = ", ".join(f"{v.real:.6g}{v.imag:+.6g}j (|z| = {abs(v):.8f})" for v in zl.on_circle)
        raise ConfigError(
            f"G(z) has zero(s) on the unit circle within circle_tol = {zl.circle_tol:g}: {zs}; no stable inverse "
            f"exists (a bilinear transform of a strictly proper model does this at z = -1)"
        )


def _signal(name: str, x) -> np.ndarray:
    """``x`` as a finite non-empty 1-D float64 array (a reference to invert)."""
    return require_vector(name, x)


def _backward_solve(c: np.ndarray, v: np.ndarray, u_end: np.ndarray) -> np.ndarray:
    """Solve ``sum_j c[j] u[n-j] = v[n]`` for n = mo … N−1 backwards, u[N−mo:] = u_end.

    Reversed time turns it into a causal filter: with ũ[k] = u[N−1−k],
    ``sum_i c[mo−i] ũ[k−i] = ṽ[k−mo]``.
    """
    n = v.size
    mo = c.size - 1
    if mo == 0:
        return v / c[0]
    if n <= mo:
        return np.asarray(u_end[-n:], dtype=float).copy()
    u_rev_head = np.asarray(u_end, dtype=float)[::-1]  # ũ[0..mo-1] = u[N-1], ..., u[N-mo]
    a_f = c[::-1]
    zi = signal.lfiltic([1.0], a_f, y=u_rev_head[::-1])  # y = [ũ[mo-1], ..., ũ[0]] (most recent first)
    v_rev = v[::-1]
    tail, _ = signal.lfilter([1.0], a_f, v_rev[: n - mo], zi=zi)
    u_rev = np.concatenate([u_rev_head, tail])
    return u_rev[::-1].copy()


# ---------------------------------------------------------------------------------------
# inversions
# ---------------------------------------------------------------------------------------
def paper_recursion(
    Gz, x_desired, u_end=None, check: bool = True, circle_tol: float = DEFAULT_CIRCLE_TOL
) -> np.ndarray:
    """The paper's backward recursion, eq. (22), for a desired output ``x_desired``.

    ``u[n−m] = (x[n] + a1 x[n−1] + … + am x[n−m] − b0 u[n] − … − b(m−1) u[n−m+1]) / bm``,
    for n = N−1 down to m, from end values ``u_end`` (length m; default: the DC inverse of
    the last desired sample). Implemented as a reversed-time ``scipy.signal.lfilter``.

    Parameters
    ----------
    Gz : control.LTI, (num, den) or Polynomials
        Discrete SISO model: a python-control system, coefficients ``(num, den)`` in powers of z, or
        :func:`polynomials` of it.
    x_desired : array_like (n,)
        Desired output samples (the model's output unit, µm for the twin's closed loops).
    u_end : array_like (m,), optional
        End values u[N−m] … u[N−1] of the input (default: the DC inverse of ``x_desired[-1]``).
    check : bool
        Check first that every zero lies outside the unit circle.
    circle_tol : float
        Half-width of the band around |z| = 1 (dimensionless) in which a zero counts as on the unit
        circle (default :data:`DEFAULT_CIRCLE_TOL`).

    Raises
    ------
    ConfigError
        If ``check`` and any zero of G(z) is not outside the unit circle (the recursion would
        diverge; use :func:`stable_inversion`), or bm = 0 (a zero at z = 0).
    """
    p = Gz if isinstance(Gz, Polynomials) else polynomials(Gz)
    x = _signal("x_desired", x_desired)
    if check:
        zl = zero_locations(p, circle_tol)
        _require_off_circle(zl)
        if zl.inside.size:
            zs = ", ".join(f"{abs(v):.4g}" for v in zl.inside)
            raise ConfigError(
                f"G(z) has {zl.inside.size} zero(s) inside the unit circle (|z| = {zs}): the backward recursion of "
                f"eq. (22) is unstable; use stable_inversion (method='stable' or 'auto')"
            )
    m = p.order
    if m == 0:
        return x / p.b[0]
    if p.b[m] == 0:
        raise ConfigError("bm = 0 (a zero at z = 0): the recursion of eq. (22) divides by bm; use stable_inversion")
    if u_end is None:
        u_end = np.full(m, x[-1] / p.dc_gain if p.dc_gain != 0 else 0.0)
    u_end = np.asarray(u_end, dtype=float)
    require(u_end.shape == (m,), f"u_end must hold m = {m} values, got shape {u_end.shape}")
    n = x.size
    if n <= m:
        return u_end[-n:].copy()
    # sum_j b_j u[n-j] = sum_j a_j x[n-j]; reversed: sum_i b[m-i] ũ[k-i] = sum_i a[m-i] x̃[k-i], k = m..N-1
    b_f, a_f = p.a[::-1], p.b[::-1]
    x_rev, u_head = x[::-1], u_end[::-1]  # ũ[0..m-1]
    zi = signal.lfiltic(b_f, a_f, y=u_head[::-1], x=x_rev[:m][::-1])
    tail, _ = signal.lfilter(b_f, a_f, x_rev[m:], zi=zi)
    return np.concatenate([u_head, tail])[::-1].copy()


def stable_inversion(Gz, x_desired, circle_tol: float = DEFAULT_CIRCLE_TOL) -> np.ndarray:
    """Stable inverse for any mix of zeros inside and outside the unit circle.

    ``u[k] = B_out⁻¹ (A / B_in) x[k + d] / b_d``: the minimum-phase factor runs forwards
    (from the steady state of ``x[0]``), the non-minimum-phase factor backwards (from the DC
    solution at the end), d = relative degree (the last d desired samples are held).

    Parameters
    ----------
    Gz : control.LTI, (num, den) or Polynomials
        Discrete SISO model: a python-control system, coefficients ``(num, den)`` in powers of z, or
        :func:`polynomials` of it.
    x_desired : array_like (n,)
        Desired output samples (the model's output unit, µm for the twin's closed loops).
    circle_tol : float
        Half-width of the band around |z| = 1 (dimensionless) in which a zero counts as on the unit
        circle (default :data:`DEFAULT_CIRCLE_TOL`).

    Raises
    ------
    ConfigError
        For a zero within ``circle_tol`` of the unit circle.
    """
    p = Gz if isinstance(Gz, Polynomials) else polynomials(Gz)
    x = _signal("x_desired", x_desired)
    zl = zero_locations(p, circle_tol)
    _require_off_circle(zl)
    d = p.relative_degree
    k = p.b[d]
    b_in = np.real(np.poly(zl.inside)) if zl.inside.size else np.ones(1)
    b_out = np.real(np.poly(zl.outside)) if zl.outside.size else np.ones(1)
    xs = np.concatenate([x[d:], np.full(min(d, x.size), x[-1])])[: x.size]
    # forwards: B_in w = A xs, started in steady state
    zi = signal.lfilter_zi(p.a, b_in) * xs[0] if max(len(p.a), len(b_in)) > 1 else None
    w = signal.lfilter(p.a, b_in, xs, zi=zi)[0] if zi is not None else p.a[0] / b_in[0] * xs
    v = w / k
    # backwards: B_out u = v, ending at the DC solution of the last value
    mo = len(b_out) - 1
    u_end = np.full(mo, v[-1] / b_out.sum()) if mo else np.zeros(0)
    return _backward_solve(b_out, v, u_end)


@dataclass(frozen=True, eq=False)
class Inversion:
    """Result of :func:`invert`.

    Attributes
    ----------
    u : np.ndarray
        (n,) input that makes the model output ``x_desired``.
    x_desired : np.ndarray
        (n,) desired output samples.
    model : Polynomials
        The discrete model that was inverted.
    zeros : ZeroLocations
        Its zeros relative to the unit circle.
    method : {"paper", "stable"}
        The inversion used (``"auto"`` resolved).
    preview_samples : int
        Relative degree d of the model (samples by which the input leads the output).
    """

    u: np.ndarray
    x_desired: np.ndarray
    model: Polynomials
    zeros: ZeroLocations
    method: str
    preview_samples: int

    @property
    def exact_from(self) -> int:
        """First sample from which ``G u`` equals ``x`` exactly when the model starts in the state
        consistent with the earlier desired samples: m for the paper's recursion, m + d for the
        split one (its forward part assumes ``x[k<0] = x[d]``)."""
        return self.model.order + (self.preview_samples if self.method == "stable" else 0)

    def describe(self) -> dict:
        """Scalar description for ``summary.json``: method, preview, model order and :meth:`ZeroLocations.describe`."""
        return {
            "method": self.method,
            "preview_samples": self.preview_samples,
            "order": self.model.order,
            **self.zeros.describe(),
        }


def invert(
    model, x_desired, fs_hz: float | None = None, method: str = "auto", circle_tol: float = DEFAULT_CIRCLE_TOL
) -> Inversion:
    """Input ``u`` that makes ``model`` output ``x_desired`` (sampled at ``fs_hz``).

    Parameters
    ----------
    model : control.LTI or Polynomials
        A discrete SISO python-control system (or its :func:`polynomials`), or a continuous one (then
        discretised by the bilinear transform at ``fs_hz``).
    x_desired : array_like (n,)
        Desired output samples.
    fs_hz : float, optional
        Sampling rate (Hz); required for a continuous model, checked against a discrete one.
    method : {"auto", "paper", "stable"}
        ``"paper"``: eq. (22) (raises if any zero is inside the circle); ``"stable"``: the
        split inversion; ``"auto"``: the paper's recursion when every zero is outside,
        otherwise the split one.
    circle_tol : float
        Half-width of the band around |z| = 1 (dimensionless) in which a zero counts as on the unit
        circle (default :data:`DEFAULT_CIRCLE_TOL`). A zero there raises :class:`ConfigError`.
    """
    import control

    require_choice("method", method, ("auto", "paper", "stable"))
    if isinstance(model, control.LTI) and not control.tf(model).isdtime(strict=True):
        if fs_hz is None:
            raise ConfigError("fs_hz is required to discretise a continuous model")
        model = discretise(model, fs_hz)
    p = model if isinstance(model, Polynomials) else polynomials(model)
    if fs_hz is not None and p.dt_s is not None and abs(p.dt_s * float(fs_hz) - 1.0) > 1e-9:
        raise ConfigError(f"model sampling period {p.dt_s:g} s does not match fs_hz = {fs_hz:g} Hz")
    zl = zero_locations(p, circle_tol)
    _require_off_circle(zl)
    if method == "auto":
        method = "paper" if (zl.all_outside and p.b[-1] != 0) else "stable"
    x = _signal("x_desired", x_desired)
    if method == "paper":
        u = paper_recursion(p, x, circle_tol=circle_tol)
    else:
        u = stable_inversion(p, x, circle_tol=circle_tol)
    return Inversion(u, x, p, zl, method, p.relative_degree)


def simulate(Gz, u, y_init=None) -> np.ndarray:
    """Forward model output for input ``u`` (eq. 21).

    With ``y_init`` (the first L >= m outputs, e.g. desired samples) the result starts with
    ``y_init`` and continues from the state consistent with its last m samples and
    ``u[L−m:L]``. Without it the model starts at rest (zero past).

    Parameters
    ----------
    Gz : control.LTI, (num, den) or Polynomials
        Discrete SISO model: a python-control system, coefficients ``(num, den)`` in powers of z, or
        :func:`polynomials` of it.
    u : array_like (n,)
        Input samples.
    y_init : array_like (L,), optional
        First L >= m output samples (L < n), returned as they are; the model continues from them.

    Returns
    -------
    np.ndarray
        (n,) output samples.
    """
    p = Gz if isinstance(Gz, Polynomials) else polynomials(Gz)
    u = _signal("u", u)
    m = p.order
    if y_init is None or m == 0:
        return signal.lfilter(p.b, p.a, u)
    y_init = np.asarray(y_init, dtype=float)
    n0 = y_init.size
    if n0 < m or u.size <= n0:
        raise ConfigError(f"y_init needs at least m = {m} samples and u more than len(y_init) = {n0}")
    zi = signal.lfiltic(p.b, p.a, y=y_init[n0 - m :][::-1], x=u[n0 - m : n0][::-1])
    tail, _ = signal.lfilter(p.b, p.a, u[n0:], zi=zi)
    return np.concatenate([y_init, tail])


def reproduction_error(result: "Inversion") -> float:
    """max |G u − x| / max |x| after the first ``result.exact_from`` samples (consistent start).

    Parameters
    ----------
    result : Inversion
        What :func:`invert` returned.

    Returns
    -------
    float
        Relative error (dimensionless); 0 when ``x`` is not longer than ``exact_from``.
    """
    x = result.x_desired
    n0 = result.exact_from
    if x.size <= n0:
        return 0.0
    y = simulate(result.model, result.u, y_init=x[:n0])
    scale = max(float(np.max(np.abs(x))), 1e-300)
    return float(np.max(np.abs(y - x)) / scale)


def shape_clv(traj, G_x, G_y=None, method: str = "auto", circle_tol: float = DEFAULT_CIRCLE_TOL):
    """Shaped x/y references for any trajectory (the paper uses it for CLV) by inversion.

    ``G_x`` / ``G_y`` are the closed-loop models per axis (continuous: bilinear at
    ``traj.fs_hz``; or discrete at that rate). Returns a
    :class:`controllers.shaping.ShapedInput` whose ``info`` has the zero locations.

    Parameters
    ----------
    traj : twin.scan.patterns.Trajectory
        The desired trajectory (µm, sampled at ``traj.fs_hz``).
    G_x, G_y : control.LTI or Polynomials
        Closed-loop model of each axis (reference -> sensor, µm/µm); ``G_y`` defaults to ``G_x``.
    method : {"auto", "paper", "stable"}
        Inversion method (:func:`invert`).
    circle_tol : float
        Half-width of the band around |z| = 1 (dimensionless) in which a zero counts as on the unit
        circle (default :data:`DEFAULT_CIRCLE_TOL`).
    """
    from .shaping import ShapedInput

    G_y = G_x if G_y is None else G_y
    rx = invert(G_x, traj.x_um, traj.fs_hz, method, circle_tol)
    ry = invert(G_y, traj.y_um, traj.fs_hz, method, circle_tol)
    info = {"x": rx.describe(), "y": ry.describe()}
    return ShapedInput(traj.t_s, rx.u, ry.u, traj, f"inversion-{rx.method}/{ry.method}", info)
