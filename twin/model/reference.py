"""The paper's identified plant models as python-control transfer functions.

The coefficients and their provenance are data, in ``twin/model/reference_models.toml``; this
module only loads them. Frequencies in the models are in rad/s; input V, output µm.

>>> G = reference_model("x")
>>> round(float(abs(G(0))), 6)
1.0
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np

from twin.core.lazy import lazy_import
from twin.core.errors import require_choice

control = lazy_import("control")  # python-control, imported at first use (twin.core.lazy)


@dataclass(frozen=True)
class ReferenceAxis:
    """Coefficients of one identified axis model (s in rad/s).

    ``G(s) = (b2 s^2 + b1 s + b0) / (s^2 + 2 zeta wn s + wn^2)`` with ``b0 = wn^2`` (DC gain 1),
    ``wn = 2 pi f_n_hz``; input V, output µm.

    Attributes
    ----------
    axis : str
        ``'x'`` or ``'y'``.
    f_n_hz : float
        Natural frequency of the resonance (Hz).
    zeta : float
        Damping ratio of the resonance.
    b2 : float
        Numerator coefficient of s^2 (dimensionless).
    b1 : float
        Numerator coefficient of s (rad/s); negative: the zeros are non-minimum-phase.
    provenance : dict
        Per coefficient, how sure its digits are (text of ``reference_models.toml``).
    """

    axis: str
    f_n_hz: float
    zeta: float
    b2: float
    b1: float
    provenance: dict

    @property
    def wn_rad_s(self) -> float:
        """Natural angular frequency of the resonance (rad/s), ``2 pi f_n_hz``."""
        return 2 * math.pi * self.f_n_hz

    @property
    def num(self) -> list[float]:
        """Numerator coefficients ``[b2, b1, b0]`` of G(s), highest power first (s in rad/s)."""
        return [self.b2, self.b1, self.wn_rad_s**2]

    @property
    def den(self) -> list[float]:
        """Denominator coefficients ``[1, 2 zeta wn, wn^2]`` of G(s), highest power first (s in rad/s)."""
        return [1.0, 2 * self.zeta * self.wn_rad_s, self.wn_rad_s**2]

    @property
    def delay_s(self) -> float:
        """Effective delay the NMP numerator stands for: tau = -b1 / b0 (s)."""
        return -self.b1 / self.wn_rad_s**2

    def tf(self) -> control.TransferFunction:
        """The model as a continuous transfer function (s in rad/s; input V, output µm)."""
        return control.tf(self.num, self.den)

    def zeros_rad_s(self) -> np.ndarray:
        """Zeros of G(s) (rad/s): with b1 < 0, a right-half-plane (non-minimum-phase) pair."""
        return np.roots(self.num)


@lru_cache(maxsize=None)
def _table() -> dict:
    text = resources.files("twin.model").joinpath("reference_models.toml").read_text()
    return tomllib.loads(text)


def reference_axis(axis: str) -> ReferenceAxis:
    """Coefficients and provenance of the paper's model for ``axis`` ('x' or 'y').

    Parameters
    ----------
    axis : str
        ``'x'`` or ``'y'``.
    """
    require_choice("axis", axis, ("x", "y"))
    row = _table()[axis]
    return ReferenceAxis(axis, row["f_n_hz"], row["zeta"], row["b2"], row["b1"], dict(row["provenance"]))


def reference_model(axis: str) -> control.TransferFunction:
    """G_cxux (``'x'``) or G_cyuy (``'y'``) from the paper, as a continuous transfer function.

    Parameters
    ----------
    axis : str
        ``'x'`` or ``'y'``.
    """
    return reference_axis(axis).tf()


def reference_margins_db() -> dict[str, float]:
    """Integrator gain margins the paper quotes on the undamped plant (dB)."""
    m = _table()["margins"]
    return {"x": m["gm_x_db"], "y": m["gm_y_db"]}
