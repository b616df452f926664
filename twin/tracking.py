"""Tracking-error measures of a spiral scan (paper eq. 46) and where the error sits.

    E_rms = sqrt( (1 / t_total) * integral_0^t_total (r(t) - r_a(t))^2 dt ),
    r_a = sqrt(c_x^2 + c_y^2)

with r(t) the radius of the scan law and c_x, c_y the measured (sensor) positions. At
the uniform controller rate the integral is the mean over the samples. Lengths in µm in,
errors in nm out.
"""

from __future__ import annotations

import numpy as np

from .errors import require


def radial_error_um(r_desired_um: np.ndarray, xy_um: np.ndarray) -> np.ndarray:
    """r(t) - r_a(t) (µm) per sample."""
    r = np.asarray(r_desired_um, dtype=np.float64)
    xy = np.asarray(xy_um, dtype=np.float64)
    require(xy.ndim == 2 and xy.shape[1] == 2 and xy.shape[0] == r.shape[0],
            f"xy_um must have shape ({r.shape[0]}, 2), got {xy.shape}")
    return r - np.hypot(xy[:, 0], xy[:, 1])


def e_rms_nm(r_desired_um: np.ndarray, xy_um: np.ndarray) -> float:
    """Eq. (46): rms radial tracking error (nm) over the whole run."""
    e = radial_error_um(r_desired_um, xy_um)
    return float(np.sqrt(np.mean(e * e)) * 1e3)


def e_rms_by_radius(r_desired_um: np.ndarray, xy_um: np.ndarray, edges_um) -> list[dict]:
    """Eq. (46) restricted to samples whose desired radius lies in each band [lo, hi) (µm).

    Returns one ``{"r_lo_um", "r_hi_um", "e_rms_nm", "samples"}`` per band (``e_rms_nm`` is
    NaN for an empty band).
    """
    r = np.asarray(r_desired_um, dtype=np.float64)
    e = radial_error_um(r, xy_um)
    edges = list(edges_um)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (r >= lo) & (r < hi)
        n = int(m.sum())
        out.append({"r_lo_um": float(lo), "r_hi_um": float(hi), "samples": n,
                    "e_rms_nm": float(np.sqrt(np.mean(e[m] ** 2)) * 1e3) if n else float("nan")})
    return out
