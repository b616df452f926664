"""The lever's first two flexural modes as a two-body chain that MuJoCo steps, and the optical
lever's reading of them.

A clamped-free Euler-Bernoulli beam (docs/physics.md#the-levers-second-mode) has modes with
beta_n L = 1.8751, 4.6941, ...: f2 / f1 = (beta_2 / beta_1)^2 = 6.267. With tip-normalised mode
shapes every modal mass is m / 4, so the modal stiffness at the tip k_n = omega_n^2 m / 4 grows
as f_n^2: k2 / k1 = 39.27. The tip's deflection is the sum of the modal deflections; the optical
lever reads the slope at the tip, phi_n'(L) L / phi_n(L) = 1.3765 and 4.7808 per unit modal
deflection, calibrated (as on a real AFM, from a quasi-static force curve) so that a static tip
load reads as the tip's deflection.

MuJoCo steps joints, not modes, so the two modes are realised as a chain: body ``lever`` on the
``deflection`` slide joint (stiffness k_a, damping c_a, mass m_a) carries body ``lever_tip`` on
the ``deflection2`` slide joint (k_b, c_b, m_b) with the tip; the tip's deflection is q1 + q2.
:func:`two_mode_chain` picks the five values so that the chain's tip receptance has the two
modes' frequencies, damping ratios and the lever's static stiffness (the residues follow: the
tip's high-frequency mass m_b = 1 / (1/m1 + 1/m2)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.core.errors import ConfigError, require

#: beta_n L of a clamped-free beam's first two modes: the roots of cos(x) cosh(x) = -1
BETA_L = (1.8751040687119611, 4.694091132974175)
#: f2 / f1 of a clamped-free beam, (beta_2 / beta_1)^2
F2_OVER_F1 = (BETA_L[1] / BETA_L[0]) ** 2
#: k2 / k1, the modal stiffnesses at the tip (equal modal masses m / 4): (f2 / f1)^2
K2_OVER_K1 = F2_OVER_F1**2


def tip_slope_ratio(beta_l: float) -> float:
    """phi'(L) L / phi(L) of the clamped-free mode with ``beta_l``: the slope at the tip per unit
    tip deflection, times the length (1.3765 for mode 1, 4.7808 for mode 2).

    Parameters
    ----------
    beta_l : float
        beta_n L of the mode.
    """
    b = float(beta_l)
    s = (math.cosh(b) + math.cos(b)) / (math.sinh(b) + math.sin(b))
    phi = math.cosh(b) - math.cos(b) - s * (math.sinh(b) - math.sin(b))
    dphi = b * (math.sinh(b) + math.sin(b) - s * (math.cosh(b) - math.cos(b)))
    return dphi / phi


@dataclass(frozen=True)
class TwoModeChain:
    """The two-body chain that realises the lever's two modes (MuJoCo units: µg, nN/µm, rad/ms).

    Attributes
    ----------
    m_a, k_a, c_a : float
        Mass, stiffness and damping of the ``deflection`` joint's body (``lever``).
    m_b, k_b, c_b : float
        The same of the ``deflection2`` joint's body (``lever_tip``, which carries the tip).
    static_split : (2,) ndarray
        (q1, q2) per unit of the tip's deflection under a static tip load: k / k_a, k / k_b.
    readout : (2,) ndarray
        The optical lever's weights on (q1, q2): its reading is ``readout @ (q1, q2)``; a static
        load reads as the tip's deflection (``readout @ static_split`` = 1).
    modal_readout : (2,) ndarray
        The same on the modal tip deflections (eta1, eta2): the slope ratios, calibrated.
    """

    m_a: float
    k_a: float
    c_a: float
    m_b: float
    k_b: float
    c_b: float
    static_split: np.ndarray
    readout: np.ndarray
    modal_readout: np.ndarray

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M, C, K) of the chain in its joint coordinates (q1, q2)."""
        M = np.array([[self.m_a + self.m_b, self.m_b], [self.m_b, self.m_b]])
        return M, np.diag([self.c_a, self.c_b]), np.diag([self.k_a, self.k_b])

    def modes(self) -> tuple[np.ndarray, np.ndarray]:
        """(omega (2,) rad/ms, zeta (2,)) of the damped chain, from its state matrix."""
        return _modes(*self.matrices())


def _modes(M, C, K):
    n = len(M)
    Mi = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Mi @ K, -Mi @ C]])
    lam = np.linalg.eigvals(A)
    lam = lam[np.imag(lam) > 0]
    lam = lam[np.argsort(np.abs(lam))]
    w = np.abs(lam)
    return w, -np.real(lam) / w


def two_mode_chain(
    k: float,
    omega1: float,
    zeta1: float,
    f2_over_f1: float = F2_OVER_F1,
    k2_over_k1: float = K2_OVER_K1,
    zeta2: float | None = None,
) -> TwoModeChain:
    """The chain whose tip has the lever's two modes and its static stiffness.

    Parameters
    ----------
    k : float
        Static stiffness at the tip (nN/µm): 1/k = 1/k1 + 1/k2.
    omega1 : float
        First mode (rad/ms).
    zeta1 : float
        Its damping ratio.
    f2_over_f1, k2_over_k1 : float
        The second mode's frequency and modal stiffness over the first's (the beam's by default).
    zeta2 : float, optional
        The second mode's damping ratio (default ``zeta1``).

    Returns
    -------
    TwoModeChain
    """
    from scipy.optimize import fsolve

    zeta2 = zeta1 if zeta2 is None else zeta2
    require(
        f2_over_f1 > 1 and k2_over_k1 > 0,
        f"the second mode must lie above the first (f2/f1 = {f2_over_f1:g}, k2/k1 = {k2_over_k1:g})",
    )
    k1 = k * (1.0 + 1.0 / k2_over_k1)
    k2 = k2_over_k1 * k1
    w1, w2 = omega1, omega1 * f2_over_f1
    m1, m2 = k1 / w1**2, k2 / w2**2
    m_b = 1.0 / (1.0 / m1 + 1.0 / m2)  # the tip's mass at high frequency

    def undamped(p):
        m_a, k_a, k_b = np.exp(p)
        M = np.array([[m_a + m_b, m_b], [m_b, m_b]])
        lam = np.sort(np.real(np.linalg.eigvals(np.linalg.solve(M, np.diag([k_a, k_b])))))
        return [math.log(lam[0] / w1**2), math.log(lam[1] / w2**2), math.log((1 / (1 / k_a + 1 / k_b)) / k)]

    p0 = np.log([m1, k1 * 1.05, k2])
    p, info, ok, msg = fsolve(undamped, p0, full_output=True, xtol=1e-13)
    if ok != 1 or np.max(np.abs(undamped(p))) > 1e-9:
        raise ConfigError(f"no two-body chain realises the lever's two modes ({msg})")
    m_a, k_a, k_b = np.exp(p)
    M = np.array([[m_a + m_b, m_b], [m_b, m_b]])
    K = np.diag([k_a, k_b])

    def damped(c):
        w, z = _modes(M, np.diag(np.exp(c)), K)
        return [math.log(z[0] / zeta1), math.log(z[1] / zeta2)]

    c0 = np.log([2 * zeta1 * w1 * m1, 2 * zeta2 * w2 * m_b])
    c, info, ok, msg = fsolve(damped, c0, full_output=True, xtol=1e-13)
    if ok != 1 or np.max(np.abs(damped(c))) > 1e-9:
        raise ConfigError(
            f"no joint damping of the chain gives the modes' damping ratios {zeta1:g} and {zeta2:g} ({msg})"
        )
    c_a, c_b = np.exp(c)
    # undamped mode shapes in (q1, q2), scaled to a unit tip deflection (q1 + q2 = 1)
    lam, vec = np.linalg.eig(np.linalg.solve(M, K))
    vec = vec[:, np.argsort(np.real(lam))].real
    vec = vec / vec.sum(axis=0, keepdims=True)
    split = np.array([k / k_a, k / k_b])
    slopes = np.array([tip_slope_ratio(BETA_L[0]), tip_slope_ratio(BETA_L[1])])
    raw = slopes @ np.linalg.inv(vec)  # slope reading per (q1, q2)
    scale = 1.0 / float(raw @ split)  # a static tip load reads as the tip's deflection
    return TwoModeChain(
        m_a=float(m_a),
        k_a=float(k_a),
        c_a=float(c_a),
        m_b=float(m_b),
        k_b=float(k_b),
        c_b=float(c_b),
        static_split=split,
        readout=raw * scale,
        modal_readout=slopes * scale,
    )
