"""Fitting continuous-time LTI models to FRF data: frequency-domain subspace + NLS refinement.

Method
------
**Frequency-domain subspace identification** after T. McKelvey, H. Akçay and L. Ljung,
"Subspace-based multivariable system identification from frequency response data",
IEEE Trans. Automatic Control 41(7):960-979, 1996 (the projection algorithm for arbitrary,
non-equidistant frequencies), as used by Mahmood, Moheimani & Bhikkaji (2011) for the
scanner models:

1. Map every measured frequency ω_k to the unit circle with the bilinear (Möbius) map
   ``z_k = (α + jω_k) / (α - jω_k)``, i.e. the discrete-time frequency 2 atan(ω_k / α).
2. Stack the data in the block matrices ``G_q = [z_k^i G_k]`` and ``W_q = [z_k^i I]``
   (i = 0..q-1 block rows), take real and imaginary parts side by side, and remove the
   input term by projecting ``G_q`` onto the orthogonal complement of the row space of
   ``W_q`` (an LQ factorisation). In the noise-free case ``G_q Π⊥ = O_q X Π⊥``: its range
   is that of the extended observability matrix ``O_q``.
3. The ``n`` leading left singular vectors give ``O_q``; ``C_d`` is its first block row and
   ``A_d`` follows from the shift invariance ``O_q[:-p] A_d = O_q[p:]`` (least squares).
4. Map back to continuous time exactly, ``A = α (I + A_d)^-1 (A_d - I)``,
   ``C ∝ C_d (I + A_d)^-1`` (the bilinear map takes a state-space model to a state-space
   model of the same order without approximation), and solve the **linear** least-squares
   problem ``G_k ≈ D + C (jω_k I - A)^-1 B`` for real ``B`` and ``D``.

**Why continuous time through the bilinear map** (McKelvey et al. Sec. V): the paper's and
the reference models are continuous (s in rad/s) and the user-facing quantities (ω_n, ζ,
zeros in the s-plane) are continuous. Fitting in s directly would need powers (jω)^i up to
q-1, which are hopelessly ill-conditioned at kHz; on the unit circle |z_k^i| = 1 and the
problem is well conditioned. A discrete-time fit at the controller rate would describe the
sampled twin exactly but give z-plane zeros that do not compare with the paper's model.
``α`` (rad/s) only sets where the frequency axis is warped; by default it is the geometric
mean of the band edges, so the band spreads around the circle.

**Nonlinear least-squares refinement** (optional, default on): the subspace model is
converted to its real modal (residue) form,
``G(s) = D + Σ (R1 s + R0) / (s² + 2 ζ ω_n s + ω_n²) + Σ R / (s - p)``, and
:func:`scipy.optimize.least_squares` minimises the weighted complex error
``w_k (G(jω_k) - G_k)`` (real and imaginary parts) over ``ln ω_n``, ``ζ``, the residues,
the real poles and ``D``. By default the weights are 1 (the plain complex least squares of
McKelvey et al.); ``"relative"`` (``1 / |G_k|``) and ``"std"`` (the estimator's own
standard deviations, H1: from the coherence) are options — see :func:`fit_model`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from twin.core.lazy import lazy_import
from twin.core.errors import ConfigError, require, require_finite_positive
from twin.ident.frf import FRFData

control = lazy_import("control")  # python-control, imported at first use (twin.core.lazy)
linalg = lazy_import("scipy.linalg")
optimize = lazy_import("scipy.optimize")


# ---------------------------------------------------------------------------------------
@dataclass
class IdentifiedModel:
    """A fitted continuous-time model and what describes it.

    Attributes
    ----------
    model : control.TransferFunction
        The fitted model (s in rad/s), p outputs x m inputs.
    ss : control.StateSpace
        A state-space realisation of ``model`` (minimal for SISO).
    poles_rad_s : ndarray
        All poles (rad/s).
    f_n_hz, zeta : ndarray
        Natural frequency (Hz) and damping ratio of every complex pole pair, sorted by
        frequency (``f_n = |p| / 2π``, ``ζ = -Re p / |p|``).
    real_poles_rad_s : ndarray
        Real poles (rad/s).
    zeros_rad_s : ndarray
        Zeros of a SISO model (rad/s); for MIMO those of channel (0, 0) — see
        :meth:`channel_zeros`.
    nmp : ndarray of bool
        Flags the zeros in the right half-plane (non-minimum phase).
    fit_error : float
        Relative rms complex error over the fitted band,
        ``sqrt(mean |G(jω) - G_k|² / |G_k|²)``.
    max_mag_err_db, max_phase_err_deg : float
        Largest magnitude (dB) and phase (deg) deviation of the fit from the data.
    order : int
        Number of states of the subspace model.
    band_hz : (float, float)
        Frequency band used (Hz).
    method : str
        ``"subspace"`` or ``"subspace+nls"``.
    info : dict
        Singular values, α, block rows, NLS status, number of frequencies.
    """

    model: control.TransferFunction
    ss: control.StateSpace
    poles_rad_s: np.ndarray
    f_n_hz: np.ndarray
    zeta: np.ndarray
    real_poles_rad_s: np.ndarray
    zeros_rad_s: np.ndarray
    nmp: np.ndarray
    fit_error: float
    max_mag_err_db: float
    max_phase_err_deg: float
    order: int
    band_hz: tuple[float, float]
    method: str
    info: dict = field(default_factory=dict)

    @property
    def nmp_zeros_rad_s(self) -> np.ndarray:
        """The right-half-plane (non-minimum-phase) zeros (rad/s) of :attr:`zeros_rad_s`."""
        return self.zeros_rad_s[self.nmp]

    @property
    def num(self) -> list[float]:
        """Numerator coefficients (descending powers of s) of a SISO model, denominator monic."""
        return [float(c) for c in np.atleast_1d(np.squeeze(self.model.num[0][0]))]

    @property
    def numerator_delay_s(self) -> float:
        """The delay (s) a SISO numerator ``... + b1 s + b0`` stands for, ``-b1 / b0`` (a non-minimum-phase
        pair approximates ``exp(-s tau)``); NaN with fewer than two coefficients or ``b0 = 0``."""
        num = self.num
        return float(-num[-2] / num[-1]) if len(num) >= 2 and num[-1] != 0 else float("nan")

    @property
    def den(self) -> list[float]:
        """Denominator coefficients (descending powers of s, monic) of a SISO model."""
        return [float(c) for c in np.atleast_1d(np.squeeze(self.model.den[0][0]))]

    def channel_zeros(self, i: int = 0, j: int = 0) -> np.ndarray:
        """Zeros (rad/s) of channel output ``i`` / input ``j``.

        Parameters
        ----------
        i : int
            Output index, in [0, p).
        j : int
            Input index, in [0, m).

        Returns
        -------
        np.ndarray
            The roots of that channel's numerator (complex, rad/s).
        """
        return np.roots(np.atleast_1d(np.squeeze(self.model.num[i][j])))

    def frequency_response(self, f_hz) -> np.ndarray:
        """Complex response (nf, p, m) at ``f_hz``.

        Parameters
        ----------
        f_hz : array_like
            Frequencies (Hz); the model is evaluated at s = j 2π f.

        Returns
        -------
        np.ndarray
            Complex response, ``[k, i, j]`` = output i per input j at ``f_hz[k]``.
        """
        return _tf_response(self.model, np.asarray(f_hz, dtype=float))

    def to_summary(self) -> dict:
        """JSON-ready description."""
        z = self.zeros_rad_s
        out = {
            "order": self.order,
            "method": self.method,
            "band_hz": list(self.band_hz),
            "f_n_hz": [float(v) for v in self.f_n_hz],
            "zeta": [float(v) for v in self.zeta],
            "real_poles_rad_s": [float(v) for v in self.real_poles_rad_s],
            "zeros_rad_s": [[float(v.real), float(v.imag)] for v in z],
            "nmp_zeros_rad_s": [[float(v.real), float(v.imag)] for v in z[self.nmp]],
            "fit_error": float(self.fit_error),
            "max_mag_err_db": float(self.max_mag_err_db),
            "max_phase_err_deg": float(self.max_phase_err_deg),
        }
        if self.model.ninputs == 1 and self.model.noutputs == 1:
            out["num"] = self.num
            out["den"] = self.den
        return out


# ---------------------------------------------------------------------------------------
def _tf_response(sys, f_hz: np.ndarray) -> np.ndarray:
    H = np.asarray(sys.frequency_response(2 * np.pi * f_hz).complex)
    if H.ndim == 1:
        H = H[None, None, :]
    return np.moveaxis(H.reshape(sys.noutputs, sys.ninputs, f_hz.size), -1, 0)


def _select(frf: FRFData, band_hz):
    f = frf.f_hz
    H = frf.H
    ok = np.all(np.isfinite(H.reshape(H.shape[0], -1)), axis=1) & (f > 0)
    if band_hz is not None:
        try:
            lo, hi = (float(v) for v in band_hz)
        except (TypeError, ValueError):
            raise ConfigError(f"band_hz must be a pair (f_lo, f_hi) in Hz, got {band_hz!r}") from None
        require(0 <= lo < hi, f"band_hz must satisfy 0 <= f_lo < f_hi (Hz), got {band_hz!r}")
        require(
            hi <= float(np.max(f)) * (1 + 1e-9) and lo >= 0,
            f"band_hz {band_hz!r} reaches beyond the data ({f.min():g}..{f.max():g} Hz); "
            f"allowed f_hi <= {f.max():g} Hz",
        )
        ok &= (f >= lo) & (f <= hi)
    else:
        lo, hi = float(f[ok].min()) if np.any(ok) else 0.0, float(f[ok].max()) if np.any(ok) else 0.0
    return ok, (lo, hi)


def _weights(frf: FRFData, ok, weighting) -> np.ndarray:
    H = frf.H[ok]
    if isinstance(weighting, str):
        require(
            weighting in ("relative", "none", "std"),
            f"weighting must be 'relative', 'none', 'std' or an array, got {weighting!r}",
        )
        if weighting == "relative":
            a = np.abs(H)
            w = np.divide(1.0, a, out=np.zeros_like(a), where=a > 0)
        elif weighting == "none":
            w = np.ones(H.shape)
        else:  # "std"
            s = frf.H_std[ok]
            require(
                np.all(np.isfinite(s)) and np.all(s > 0),
                "weighting='std' needs finite, positive H_std at every fitted frequency "
                "(noise-free or single-average data has none); use 'relative'",
            )
            w = 1.0 / s
    else:
        w = np.asarray(weighting, dtype=float)
        if w.ndim == 1:
            require(
                w.shape[0] == frf.f_hz.shape[0],
                f"weighting array must have one value per frequency ({frf.f_hz.shape[0]}), got {w.shape}",
            )
            w = np.broadcast_to(w[ok][:, None, None], H.shape)
        else:
            require(w.shape == frf.H.shape, f"weighting array must have shape {frf.H.shape} or (nf,), got {w.shape}")
            w = w[ok]
        require(np.all(np.isfinite(w)) and np.all(w >= 0), "weighting must be finite and >= 0")
    return np.asarray(w, dtype=float)


def _check_order(order) -> int:
    require(
        not isinstance(order, bool) and isinstance(order, (int, np.integer)) and order >= 1,
        f"order must be an integer >= 1 (number of states), got {order!r}",
    )
    return int(order)


# ---------------------------------------------------------------------------------------
def subspace_fit(
    frf: FRFData,
    order: int = 2,
    *,
    band_hz: tuple[float, float] | None = None,
    block_rows: int | None = None,
    alpha_rad_s: float | None = None,
    feedthrough: bool = True,
    stable: bool = True,
    weighting="none",
    dc_gain=None,
):
    """McKelvey-Akçay-Ljung frequency-domain subspace fit; returns ``(A, B, C, D, info)``.

    Parameters
    ----------
    frf : FRFData
        Measured response (nf, p, m).
    order : int
        Model order n (states), >= 1.
    band_hz : (float, float), optional
        Frequencies used (Hz); default all finite rows.
    block_rows : int, optional
        Block rows q of the Hankel-like data matrices (q > n / p); default ``max(2n, n + 2)``.
        Larger q averages more noise at the cost of more computation.
    alpha_rad_s : float, optional
        Bilinear-map frequency α (rad/s); default ``2π sqrt(f_lo f_hi)`` of the band.
    feedthrough : bool
        Estimate a direct term D (True; the paper's models are biproper) or fix D = 0.
    stable : bool
        Reflect right-half-plane poles of the subspace estimate to the left half-plane
        before estimating B and D.
    weighting : str or array
        Weights of the linear B/D least-squares step (see :func:`fit_model`).
    dc_gain : float or array (p, m), optional
        Constrain ``G(0) = D - C A^-1 B`` to this value (D then follows from B).

    Returns
    -------
    A, B, C, D : ndarray
        Continuous-time real state-space matrices (s in rad/s).
    info : dict
        ``singular_values``, ``alpha_rad_s``, ``block_rows``, ``n_freqs``.
    """
    n = _check_order(order)
    ok, band = _select(frf, band_hz)
    p, m = frf.shape
    q = max(2 * n, n + 2) if block_rows is None else block_rows
    require(
        isinstance(q, (int, np.integer)) and q * p > n,
        f"block_rows must be an integer with block_rows * outputs > order ({n}), got {block_rows!r}",
    )
    f = frf.f_hz[ok]
    M = f.size
    require(
        2 * M * m >= q * (m + p) + n,
        f"too few frequencies in the band: {M} frequencies with block_rows = {q} for order {n}; "
        f"need at least {math.ceil((q * (m + p) + n) / (2 * m))}",
    )
    G = frf.H[ok]  # (M, p, m)
    w = 2 * np.pi * f
    if alpha_rad_s is None:
        alpha = 2 * np.pi * math.sqrt(max(band[0], f.min()) * band[1])
    else:
        alpha = require_finite_positive("alpha_rad_s", alpha_rad_s, "rad/s")
    z = (alpha + 1j * w) / (alpha - 1j * w)  # |z| = 1
    zp = z[None, :] ** np.arange(q)[:, None]  # (q, M)
    # G_q: (q p, M m), block (i, k) = z_k^i G_k ; W_q: (q m, M m), block (i, k) = z_k^i I_m
    Gq = (zp[:, None, :, None] * np.transpose(G, (1, 0, 2))[None, :, :, :]).reshape(q * p, M * m)
    eye = np.eye(m)
    Wq = (zp[:, None, :, None] * eye[None, :, None, :]).reshape(q * m, M * m)
    Gr = np.hstack([Gq.real, Gq.imag]) / math.sqrt(M)
    Wr = np.hstack([Wq.real, Wq.imag]) / math.sqrt(M)
    # LQ of [W; G]: [W; G] = L Q^T; the (2,2) block L22 spans G projected off the rows of W.
    stack = np.vstack([Wr, Gr])
    R = np.linalg.qr(stack.T, mode="r")
    L = R.T
    L22 = L[q * m :, q * m : q * m + q * p]
    U, sv, _ = np.linalg.svd(L22)
    Us = U[:, :n]
    Cd = Us[:p, :]
    Ad = np.linalg.lstsq(Us[:-p, :], Us[p:, :], rcond=None)[0]
    eye = np.eye(n)
    inv = np.linalg.inv(eye + Ad)
    A = alpha * inv @ (Ad - eye)
    C = Cd @ inv
    if stable:
        A = _reflect_unstable(A)
    wts = _weights(frf, ok, weighting)
    G0 = _check_dc(dc_gain, p, m, feedthrough)
    B, D = _fit_BD(A, C, w, G, wts, feedthrough, G0)
    info = {"singular_values": sv.tolist(), "alpha_rad_s": alpha, "block_rows": int(q), "n_freqs": int(M)}
    return A, B, C, D, info


def _reflect_unstable(A: np.ndarray) -> np.ndarray:
    lam, V = np.linalg.eig(A)
    if np.all(lam.real <= 0):
        return A
    lam2 = -np.abs(lam.real) + 1j * lam.imag
    A2 = (V @ np.diag(lam2) @ np.linalg.inv(V)).real
    return A2


def _check_dc(dc_gain, p, m, feedthrough):
    if dc_gain is None:
        return None
    require(feedthrough, "dc_gain needs feedthrough=True (D follows from the DC constraint)")
    g = np.broadcast_to(np.asarray(dc_gain, dtype=float), (p, m)).copy()
    require(np.all(np.isfinite(g)), f"dc_gain must be finite, got {dc_gain!r}")
    return g


def _fit_BD(A, C, w, G, wts, feedthrough, G0=None):
    """Real B (n, m), D (p, m) minimising sum_k |wts (D + C (jw_k - A)^-1 B - G_k)|^2.

    With ``G0`` the DC gain is constrained: ``D = G0 + C A^-1 B``, so the model is
    ``G0 + C [(jw - A)^-1 + A^-1] B`` and only B is estimated.
    """
    n = A.shape[0]
    M, p, m = G.shape
    # K_k = C (jw_k I - A)^-1 : (M, p, n)
    Z = 1j * w[:, None, None] * np.eye(n)[None] - A[None]
    K = np.swapaxes(np.linalg.solve(np.swapaxes(Z, 1, 2), np.broadcast_to(C.T, (M, n, p))), 1, 2)
    B = np.zeros((n, m))
    D = np.zeros((p, m))
    if G0 is not None:
        CAi = C @ np.linalg.inv(A)  # (p, n)
        K = K + CAi[None]
    for j in range(m):
        wj = wts[:, :, j]  # (M, p)
        cols = [K * wj[:, :, None]]  # (M, p, n)
        if feedthrough and G0 is None:
            cols.append(np.broadcast_to(np.eye(p)[None], (M, p, p)) * wj[:, :, None])
        Phi = np.concatenate(cols, axis=2).reshape(M * p, -1)
        target = G[:, :, j] if G0 is None else G[:, :, j] - G0[None, :, j]
        rhs = (target * wj).reshape(M * p)
        Pr = np.vstack([Phi.real, Phi.imag])
        rr = np.concatenate([rhs.real, rhs.imag])
        x = np.linalg.lstsq(Pr, rr, rcond=None)[0]
        B[:, j] = x[:n]
        if G0 is not None:
            D[:, j] = G0[:, j] + CAi @ B[:, j]
        elif feedthrough:
            D[:, j] = x[n:]
    return B, D


# ---------------------------------------------------------------------------------------
# Modal (residue) parametrisation for the NLS refinement.
@dataclass
class _Modal:
    wn: np.ndarray  # (npair,) rad/s
    zeta: np.ndarray  # (npair,)
    R1: np.ndarray  # (npair, p, m)
    R0: np.ndarray  # (npair, p, m)
    pr: np.ndarray  # (nreal,) rad/s
    Rr: np.ndarray  # (nreal, p, m)
    D: np.ndarray  # (p, m)

    def response(self, w: np.ndarray) -> np.ndarray:
        s = 1j * w[:, None, None, None]
        H = np.broadcast_to(self.D, (w.size,) + self.D.shape).astype(complex)
        if self.wn.size:
            den = (
                s**2
                + 2 * self.zeta[None, :, None, None] * self.wn[None, :, None, None] * s
                + self.wn[None, :, None, None] ** 2
            )
            H = H + np.sum((self.R1[None] * s + self.R0[None]) / den, axis=1)
        if self.pr.size:
            H = H + np.sum(self.Rr[None] / (s - self.pr[None, :, None, None]), axis=1)
        return H


def _ss_to_modal(A, B, C, D) -> _Modal:
    lam, V = np.linalg.eig(A)
    W = np.linalg.inv(V)
    p, m = D.shape
    wn, ze, R1, R0, pr, Rr = [], [], [], [], [], []
    used = np.zeros(lam.size, dtype=bool)
    scale = max(float(np.max(np.abs(lam))), 1.0)
    for k in np.argsort(-lam.imag):
        if used[k]:
            continue
        lk = lam[k]
        Rk = np.outer(C @ V[:, k], W[k, :] @ B)  # (p, m) complex residue
        if abs(lk.imag) > 1e-9 * scale:
            # pair with its conjugate
            kc = int(np.argmin(np.abs(lam - np.conj(lk)) + used * 1e300 + (np.arange(lam.size) == k) * 1e300))
            used[k] = used[kc] = True
            a = abs(lk)
            wn.append(a)
            ze.append(-lk.real / a)
            R1.append(2 * Rk.real)
            R0.append(-2 * (Rk * np.conj(lk)).real)
        else:
            used[k] = True
            pr.append(lk.real)
            Rr.append(Rk.real)
    e = np.zeros((0, p, m))
    return _Modal(
        np.array(wn),
        np.array(ze),
        np.array(R1) if R1 else e,
        np.array(R0) if R0 else e,
        np.array(pr),
        np.array(Rr) if Rr else e,
        D.copy(),
    )


def _dc_feedthrough(md: _Modal, G0: np.ndarray) -> np.ndarray:
    """D that makes G(0) = G0: G(0) = D + sum R0 / wn^2 - sum Rr / pr."""
    D = G0.copy()
    if md.wn.size:
        D = D - np.sum(md.R0 / (md.wn**2)[:, None, None], axis=0)
    if md.pr.size:
        D = D + np.sum(md.Rr / md.pr[:, None, None], axis=0)
    return D


def _pack(md: _Modal, wref: float, feedthrough: bool) -> np.ndarray:
    parts = [
        np.log(md.wn / wref),
        md.zeta,
        (md.R1 / wref).ravel(),
        (md.R0 / wref**2).ravel(),
        md.pr / wref,
        (md.Rr / wref).ravel(),
    ]
    if feedthrough:
        parts.append(md.D.ravel())
    return np.concatenate([np.ravel(x) for x in parts])


def _unpack(
    x: np.ndarray, npair: int, nreal: int, p: int, m: int, wref: float, feedthrough: bool, G0: np.ndarray | None = None
) -> _Modal:
    i = 0

    def take(k):
        nonlocal i
        v = x[i : i + k]
        i += k
        return v

    wn = wref * np.exp(take(npair))
    ze = take(npair)
    R1 = take(npair * p * m).reshape(npair, p, m) * wref
    R0 = take(npair * p * m).reshape(npair, p, m) * wref**2
    pr = take(nreal) * wref
    Rr = take(nreal * p * m).reshape(nreal, p, m) * wref
    if G0 is not None:
        md = _Modal(wn, ze, R1, R0, pr, Rr, np.zeros((p, m)))
        md.D = _dc_feedthrough(md, G0)
        return md
    D = take(p * m).reshape(p, m) if feedthrough else np.zeros((p, m))
    return _Modal(wn, ze, R1, R0, pr, Rr, D)


def _modal_to_models(md: _Modal):
    """TransferFunction (common denominator per channel) and a block-diagonal StateSpace."""
    p, m = md.D.shape
    den = np.array([1.0])
    for a, z in zip(md.wn, md.zeta):
        den = np.polymul(den, [1.0, 2 * z * a, a * a])
    for r in md.pr:
        den = np.polymul(den, [1.0, -r])
    nums = []
    for i in range(p):
        row = []
        for j in range(m):
            num = md.D[i, j] * den
            for k, (a, z) in enumerate(zip(md.wn, md.zeta)):
                other = np.polydiv(den, [1.0, 2 * z * a, a * a])[0]
                num = np.polyadd(num, np.polymul([md.R1[k, i, j], md.R0[k, i, j]], other))
            for k, r in enumerate(md.pr):
                other = np.polydiv(den, [1.0, -r])[0]
                num = np.polyadd(num, md.Rr[k, i, j] * other)
            row.append(np.atleast_1d(num))
        nums.append(row)
    dens = [[den.copy() for _ in range(m)] for _ in range(p)]
    tf = control.tf(nums, dens)
    # state space: per input j, one 2x2 companion block per pair and a 1x1 block per real pole
    blocks_A, cols_B, rows_C = [], [], []
    nstate = 2 * md.wn.size + md.pr.size
    for j in range(m):
        for k, (a, z) in enumerate(zip(md.wn, md.zeta)):
            blocks_A.append(np.array([[0.0, 1.0], [-a * a, -2 * z * a]]))
            b = np.zeros((2, m))
            b[1, j] = 1.0
            cols_B.append(b)
            rows_C.append(np.column_stack([md.R0[k, :, j], md.R1[k, :, j]]))
        for k, r in enumerate(md.pr):
            blocks_A.append(np.array([[r]]))
            b = np.zeros((1, m))
            b[0, j] = 1.0
            cols_B.append(b)
            rows_C.append(md.Rr[k, :, j][:, None])
    if nstate:
        A = linalg.block_diag(*blocks_A)
        B = np.vstack(cols_B)
        C = np.hstack(rows_C)
    else:
        A, B, C = np.zeros((0, 0)), np.zeros((0, m)), np.zeros((p, 0))
    ss = control.ss(A, B, C, md.D) if nstate else control.ss([], [], [], md.D)
    return tf, ss


def _describe(md: _Modal):
    order = np.argsort(md.wn)
    poles = []
    for a, z in zip(md.wn, md.zeta):
        re = -z * a
        im = a * math.sqrt(max(1 - z * z, 0.0))
        poles += [re + 1j * im, re - 1j * im]
    poles += [complex(r) for r in md.pr]
    return md.wn[order] / (2 * np.pi), md.zeta[order], np.array(poles), np.sort(md.pr)


# ---------------------------------------------------------------------------------------
def fit_model(
    frf: FRFData,
    order: int = 2,
    *,
    band_hz: tuple[float, float] | None = None,
    refine: bool = True,
    weighting="none",
    block_rows: int | None = None,
    alpha_rad_s: float | None = None,
    feedthrough: bool = True,
    stable: bool = True,
    dc_gain=None,
    max_nfev: int = 200,
) -> IdentifiedModel:
    """Fit a continuous-time model of order ``order`` to FRF data (subspace, then NLS).

    Parameters
    ----------
    frf : FRFData
        Measured response, e.g. from :func:`twin.ident.frf.estimate_frf` (any p x m).
    order : int
        Number of states n >= 1 (2 for one lightly damped mode, as in the paper).
    band_hz : (float, float), optional
        Frequencies to fit (Hz), within the data. Default: all finite rows.
    refine : bool
        Refine the subspace estimate by weighted nonlinear least squares.
    weighting : {"none", "relative", "std"} or array
        Residual weights: 1 (default, as in McKelvey et al.), ``1/|G_k|``, ``1/H_std``, or
        user weights of shape (nf,) or (nf, p, m) on the rows of ``frf``. Unweighted, the
        large response near the resonance dominates, so ω_n and ζ are fitted where the
        data determine them, and a low-order model's unavoidable mismatch elsewhere (the
        delay a 2nd-order numerator can only approximate) does not bias them. ``relative``
        is the maximum-likelihood choice for a purely multiplicative error and fits the
        roll-off better, but on the twin it biased ζ by -10 % for x over 10 Hz-2 kHz.
    block_rows : int, optional
        Block rows q of the subspace step's data matrices (see :func:`subspace_fit`).
    alpha_rad_s : float, optional
        Bilinear-map frequency α (rad/s) of the subspace step (see :func:`subspace_fit`).
    feedthrough : bool
        Estimate a direct term D (True) or fix D = 0 (see :func:`subspace_fit`).
    stable : bool
        Reflect right-half-plane poles of the subspace estimate to the left half-plane
        (see :func:`subspace_fit`).
    dc_gain : float or array (p, m), optional
        Constrain the model's static gain ``G(0)`` to this value (the paper normalised its
        models to a DC gain of 1, b0 = a0). Needs ``feedthrough=True``.
    max_nfev : int
        Iteration limit of the refinement.

    Returns
    -------
    IdentifiedModel

    Raises
    ------
    ConfigError
        ``order < 1``, a band outside the data, too few frequencies, bad weights.
    """
    n = _check_order(order)
    A, B, C, D, info = subspace_fit(
        frf,
        n,
        band_hz=band_hz,
        block_rows=block_rows,
        alpha_rad_s=alpha_rad_s,
        feedthrough=feedthrough,
        stable=stable,
        weighting=weighting,
        dc_gain=dc_gain,
    )
    ok, band = _select(frf, band_hz)
    w = 2 * np.pi * frf.f_hz[ok]
    G = frf.H[ok]
    wts = _weights(frf, ok, weighting)
    md = _ss_to_modal(A, B, C, D)
    G0 = _check_dc(dc_gain, *frf.shape, feedthrough)
    method = "subspace"
    if refine:
        md, improved, nls_info = _nls_refine(md, w, G, wts, band, feedthrough, G0, max_nfev)
        info.update(nls_info)
        if improved:
            method = "subspace+nls"
    return _identified_model(md, w, G, n, band, method, info)


def _nls_refine(md: _Modal, w, G, wts, band, feedthrough: bool, G0, max_nfev: int):
    """The modal model refined by weighted nonlinear least squares from ``md``.

    Returns the refined model and True when the refinement at least halves the subspace
    model's cost (else ``md`` and False), and the refinement's ``nls_*`` entries of ``info``.
    """
    p, m = G.shape[1], G.shape[2]
    npair, nreal = md.wn.size, md.pr.size
    wref = float(np.exp(np.mean(np.log(md.wn)))) if npair else 2 * np.pi * math.sqrt(band[0] * band[1] or band[1])
    x0 = _pack(md, wref, feedthrough and G0 is None)

    def resid(x):
        e = (_unpack(x, npair, nreal, p, m, wref, feedthrough, G0).response(w) - G) * wts
        return np.concatenate([e.real.ravel(), e.imag.ravel()])

    sol = optimize.least_squares(
        resid, x0, method="trf", x_scale="jac", max_nfev=max_nfev, xtol=1e-12, ftol=1e-12, gtol=1e-12
    )
    r0 = float(np.sum(resid(x0) ** 2))
    improved = bool(np.all(np.isfinite(sol.x)) and sol.cost * 2 <= r0)
    if improved:
        md = _unpack(sol.x, npair, nreal, p, m, wref, feedthrough, G0)
    info = dict(
        nls_success=bool(sol.success),
        nls_nfev=int(sol.nfev),
        nls_cost=float(sol.cost),
        subspace_cost=0.5 * r0,
        nls_status=int(sol.status),
    )
    return md, improved, info


def _identified_model(md: _Modal, w, G, order: int, band, method: str, info: dict) -> IdentifiedModel:
    """The :class:`IdentifiedModel` of the modal model ``md``, with its errors against ``G`` at ``w``."""
    tf, ss = _modal_to_models(md)
    f_n, zeta, poles, real_poles = _describe(md)
    Hm = md.response(w)
    err = Hm - G
    absG = np.abs(G)
    rel = np.divide(np.abs(err), absG, out=np.zeros_like(absG), where=absG > 0)
    fit_error = float(np.sqrt(np.mean(rel**2)))
    mag = np.abs(20 * np.log10(np.abs(Hm) / np.where(absG > 0, absG, np.nan)))
    ph = np.abs(np.degrees(np.angle(Hm * np.conj(G))))
    zeros = np.roots(np.atleast_1d(np.squeeze(tf.num[0][0])))
    if zeros.size:
        zeros = zeros[np.argsort(zeros.imag)]
    return IdentifiedModel(
        model=tf,
        ss=ss,
        poles_rad_s=poles,
        f_n_hz=f_n,
        zeta=zeta,
        real_poles_rad_s=real_poles,
        zeros_rad_s=zeros,
        nmp=zeros.real > 0,
        fit_error=fit_error,
        max_mag_err_db=float(np.nanmax(mag)),
        max_phase_err_deg=float(np.max(ph)),
        order=order,
        band_hz=band,
        method=method,
        info=info,
    )
