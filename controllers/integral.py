"""Integral tracking controller I(s) = K_I / s, one axis (paper Sec. V, Fig. 10).

It acts on the tracking error e = r - y (µm) and outputs volts, so ``ki_per_s`` is in
V/(µm·s). Wrapped around the PPF-damped plant it gives zero steady-state error to a step.

Run-time form: backward Euler, I(z) = K_I T z / (z - 1), i.e.
``u[k] = u[k-1] + K_I T e[k]``: the error read at tick k acts in the voltage of tick k
(the plant's delay is modelled in the plant, not here). Tustin is available as an option.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.core.lazy import lazy_import
from twin.core.config import param
from twin.core.errors import require

control = lazy_import("control")  # python-control, imported at first use (twin.core.lazy)

METHODS = ("backward", "tustin")


@dataclass
class IntegratorConfig:
    """Integral gain of one axis (default: x axis of this project's design).

    Attributes
    ----------
    ki_per_s : float
        Integral gain K_I (V/(µm·s)), >= 0 (0 switches the integrator off).
    """

    ki_per_s: float = param(
        750.0,
        "V/(µm·s)",
        "this project's design (controllers.design: highest bandwidth with GM >= 6 dB, PM >= 45 deg on the "
        "PPF-damped reference model of the x axis at 20 kHz); the paper lost it",
        "choice",
    )

    def validate(self, name: str = "integrator") -> None:
        """Check that ``ki_per_s`` is a finite number >= 0 V/(µm·s) (raises :class:`ConfigError`).

        Parameters
        ----------
        name : str
            How the error message names this configuration (e.g. ``"x.integrator"``).
        """
        require(
            isinstance(self.ki_per_s, (int, float)) and math.isfinite(self.ki_per_s) and self.ki_per_s >= 0,
            f"{name}.ki_per_s must be a finite number >= 0 V/(µm·s), got {self.ki_per_s!r}",
        )


def integrator_tf(ki_per_s: float) -> control.TransferFunction:
    """Continuous I(s) = K_I / s.

    Parameters
    ----------
    ki_per_s : float
        Integral gain K_I (V/(µm·s)).

    Returns
    -------
    control.TransferFunction
        I(s) from tracking error (µm) to voltage (V).
    """
    return control.tf([ki_per_s], [1.0, 0.0])


def integrator_discrete_coeffs(
    ki_per_s: float, fs_hz: float, method: str = "backward"
) -> tuple[np.ndarray, np.ndarray]:
    """``(b, a)`` of I(z) in powers of z^-1 (``a[0] = 1``).

    ``backward``: K_I T / (1 - z^-1); ``tustin``: K_I T/2 (1 + z^-1) / (1 - z^-1).

    Parameters
    ----------
    ki_per_s : float
        Integral gain K_I (V/(µm·s)).
    fs_hz : float
        Controller sample rate (Hz); T = 1 / ``fs_hz``.
    method : {"backward", "tustin"}
        Discretisation of K_I / s.

    Returns
    -------
    b, a : np.ndarray
        Numerator and denominator (length 2 each) of I(z) from tracking error (µm) to voltage (V).
    """
    require(method in METHODS, f"integrator method must be one of {METHODS}, got {method!r}")
    T = 1.0 / fs_hz
    if method == "backward":
        return np.array([ki_per_s * T, 0.0]), np.array([1.0, -1.0])
    return np.array([ki_per_s * T / 2, ki_per_s * T / 2]), np.array([1.0, -1.0])
