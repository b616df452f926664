"""Positive position feedback (PPF) damping controller, one axis.

    K_PPF(s) = Gamma / (s^2 + 2 zeta_f omega_f s + omega_f^2)

fed back **positively** from the position sensor to the actuator voltage (paper Sec. V,
Fig. 10; Bhikkaji, Ratnam, Fleming & Moheimani 2007). With a plant G the damped plant is
T_d = G / (1 - K_PPF G), stable for a collocated second-order mode when the DC loop gain
K_PPF(0) G(0) = Gamma / omega_f^2 * G(0) < 1.

Units: the sensor reads µm and the actuator takes V, so K_PPF is in V/µm and ``gamma`` in
V/µm * (rad/s)^2; ``omega_f_rad_s`` in rad/s; ``zeta_f`` dimensionless.

The paper lost the coefficients; the defaults of :class:`PPFConfig` are this project's
design (:mod:`controllers.design` on the reference models at 20 kHz), not the paper's.

The run-time controller is the bilinear (Tustin) transform of K_PPF with pre-warping at
omega_f, so the discrete filter peaks exactly at omega_f.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.core.lazy import lazy_import
from twin.core.config import param
from twin.core.errors import require

control = lazy_import("control")  # python-control, imported at first use (twin.core.lazy)


@dataclass
class PPFConfig:
    """Coefficients of one PPF filter (defaults: x axis of this project's design).

    Attributes
    ----------
    gamma : float
        Gain Gamma of K_PPF (V/µm·(rad/s)^2), >= 0 (0 switches PPF off).
    omega_f_rad_s : float
        Filter frequency omega_f (rad/s), > 0.
    zeta_f : float
        Filter damping ratio zeta_f (dimensionless), in (0, 10).
    """

    gamma: float = param(
        1.214e7,
        "V/µm·(rad/s)^2",
        "this project's design (controllers.design on the x axis' reference model at 20 kHz); the paper lost it",
        "choice",
    )
    omega_f_rad_s: float = param(
        4966.0,
        "rad/s",
        "this project's design (controllers.design on the x axis' reference model); the paper lost it",
        "choice",
    )
    zeta_f: float = param(
        0.607,
        "1",
        "this project's design (controllers.design on the x axis' reference model); the paper lost it",
        "choice",
    )

    def validate(self, name: str = "ppf") -> None:
        """Check that the coefficients are finite and in range (raises :class:`ConfigError`).

        Parameters
        ----------
        name : str
            How the error messages name this filter (e.g. ``"controller.x.ppf"``).
        """
        for key, v in (("gamma", self.gamma), ("omega_f_rad_s", self.omega_f_rad_s), ("zeta_f", self.zeta_f)):
            require(
                isinstance(v, (int, float)) and math.isfinite(v), f"{name}.{key} must be a finite number, got {v!r}"
            )
        require(self.gamma >= 0, f"{name}.gamma must be >= 0 V/µm·(rad/s)^2 (0 switches PPF off), got {self.gamma}")
        require(self.omega_f_rad_s > 0, f"{name}.omega_f_rad_s must be > 0 rad/s, got {self.omega_f_rad_s}")
        require(0 < self.zeta_f < 10, f"{name}.zeta_f must be in (0, 10), got {self.zeta_f}")

    @property
    def dc_gain_v_per_um(self) -> float:
        """K_PPF(0) = gamma / omega_f^2 (V/µm)."""
        return self.gamma / self.omega_f_rad_s**2


def ppf_tf(cfg: PPFConfig) -> control.TransferFunction:
    """Continuous K_PPF(s) (V/µm, s in rad/s).

    Parameters
    ----------
    cfg : PPFConfig
        The filter's coefficients.
    """
    w, z = cfg.omega_f_rad_s, cfg.zeta_f
    return control.tf([cfg.gamma], [1.0, 2 * z * w, w * w])


def ppf_discrete_coeffs(cfg: PPFConfig, fs_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Tustin (pre-warped at omega_f) coefficients ``(b, a)`` of K_PPF(z), ``a[0] = 1``.

    Parameters
    ----------
    cfg : PPFConfig
        The filter's coefficients.
    fs_hz : float
        Controller sample rate (Hz); omega_f must lie below Nyquist.
    """
    T = 1.0 / fs_hz
    w, z, g = cfg.omega_f_rad_s, cfg.zeta_f, cfg.gamma
    require(
        w * T < math.pi,
        f"ppf.omega_f_rad_s = {w:g} rad/s must be below the Nyquist rate pi*fs = {math.pi * fs_hz:g} rad/s",
    )
    # s -> c (z - 1)/(z + 1) with c = w / tan(w T / 2) (pre-warp at w)
    c = w / math.tan(w * T / 2)
    a0 = c * c + 2 * z * w * c + w * w
    a1 = 2 * (w * w - c * c)
    a2 = c * c - 2 * z * w * c + w * w
    b = np.array([g, 2 * g, g]) / a0
    a = np.array([1.0, a1 / a0, a2 / a0])
    return b, a
