"""Tracking-error measures of a scan (paper eq. 46 for spirals; the 2-D error for any pattern).

    E_rms = sqrt( (1 / t_total) * integral_0^t_total (r(t) - r_a(t))^2 dt ),
    r_a = sqrt(c_x^2 + c_y^2)

with r(t) the radius of the scan law and c_x, c_y the measured (sensor) positions. At
the uniform controller rate the integral is the mean over the samples. Lengths in µm in,
errors in nm out.
"""

from __future__ import annotations

import numpy as np

from twin.core.errors import require


def radial_error_um(r_desired_um: np.ndarray, xy_um: np.ndarray) -> np.ndarray:
    """r(t) - r_a(t) (µm) per sample.

    Parameters
    ----------
    r_desired_um : array (n,)
        Radius r(t) of the scan law at each sample (µm), e.g. ``Trajectory.r_um``.
    xy_um : array (n, 2)
        Measured (sensor) positions c_x, c_y at the same samples (µm).
    """
    r = np.asarray(r_desired_um, dtype=np.float64)
    xy = np.asarray(xy_um, dtype=np.float64)
    require(
        xy.ndim == 2 and xy.shape[1] == 2 and xy.shape[0] == r.shape[0],
        f"xy_um must have shape ({r.shape[0]}, 2), got {xy.shape}",
    )
    return r - np.hypot(xy[:, 0], xy[:, 1])


def e_rms_nm(r_desired_um: np.ndarray, xy_um: np.ndarray) -> float:
    """Eq. (46): rms radial tracking error (nm) over the whole run.

    Parameters
    ----------
    r_desired_um : array (n,)
        Radius r(t) of the scan law at each sample (µm), e.g. ``Trajectory.r_um``.
    xy_um : array (n, 2)
        Measured (sensor) positions c_x, c_y at the same samples (µm).
    """
    e = radial_error_um(r_desired_um, xy_um)
    return float(np.sqrt(np.mean(e * e)) * 1e3)


def tracking_error_rms_nm(reference_xy_um, measured_xy_um) -> float:
    """Rms of the 2-D tracking error |r(t) − c(t)| (nm), for any pattern.

    Eq. (46) measures only the radial part, which is what a spiral image feels; a raster or a
    Lissajous figure feels both components, so comparisons between patterns use this (it is
    >= eq. 46's value for a spiral).

    Parameters
    ----------
    reference_xy_um : array (n, 2)
        Set-points (µm).
    measured_xy_um : array (n, 2)
        Measured (sensor) positions at the same samples (µm).
    """
    r = np.asarray(reference_xy_um, dtype=np.float64)
    c = np.asarray(measured_xy_um, dtype=np.float64)
    require(
        r.ndim == 2 and r.shape[1] == 2 and c.shape == r.shape and len(r) > 0,
        f"reference_xy_um and measured_xy_um must both have shape (n >= 1, 2), got {r.shape} and {c.shape}",
    )
    d = r - c
    return float(np.sqrt(np.mean(d[:, 0] ** 2 + d[:, 1] ** 2)) * 1e3)


def e_rms_by_radius(r_desired_um: np.ndarray, xy_um: np.ndarray, edges_um) -> list[dict]:
    """Eq. (46) restricted to samples whose desired radius lies in each band [lo, hi) (µm).

    Returns one ``{"r_lo_um", "r_hi_um", "e_rms_nm", "samples"}`` per band (``e_rms_nm`` is
    NaN for an empty band).

    Parameters
    ----------
    r_desired_um : array (n,)
        Radius r(t) of the scan law at each sample (µm), e.g. ``Trajectory.r_um``.
    xy_um : array (n, 2)
        Measured (sensor) positions c_x, c_y at the same samples (µm).
    edges_um : sequence of float
        Increasing band edges (µm); band i is ``[edges_um[i], edges_um[i + 1])``.
    """
    r = np.asarray(r_desired_um, dtype=np.float64)
    e = radial_error_um(r, xy_um)
    edges = list(edges_um)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (r >= lo) & (r < hi)
        n = int(m.sum())
        out.append(
            {
                "r_lo_um": float(lo),
                "r_hi_um": float(hi),
                "samples": n,
                "e_rms_nm": float(np.sqrt(np.mean(e[m] ** 2)) * 1e3) if n else float("nan"),
            }
        )
    return out


def smoothstep(u: np.ndarray) -> np.ndarray:
    """Quintic 0 -> 1 on [0, 1] with zero first and second derivatives at both ends.

    Parameters
    ----------
    u : array_like
        Normalised position; values outside [0, 1] are clipped.
    """
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u * u)


def run_up(xy_um: np.ndarray, fs_hz: float, duration_s: float) -> np.ndarray:
    """Samples (m, 2) to play *before* ``xy_um`` so that a loop at rest reaches the trajectory's
    start with its velocity: polar extrapolation backwards from the first two samples, with the
    angular and radial rates ramped up from zero by :func:`smoothstep` (continuous acceleration).

    A spiral played from its outer end (CLV) starts with speed v; from rest that is a velocity
    step that no controller or inverse can follow. The tracking error is then taken over the
    scan law only, i.e. after the run-up.

    Parameters
    ----------
    xy_um : array (n, 2)
        The trajectory's set-points (µm), n >= 2, sampled at ``fs_hz``.
    fs_hz : float
        Sampling (controller) rate (Hz).
    duration_s : float
        Length of the run-up (s), >= 0; ``round(duration_s * fs_hz)`` samples (none for 0).
    """
    xy = np.asarray(xy_um, dtype=np.float64)
    require(xy.ndim == 2 and xy.shape[1] == 2 and len(xy) >= 2, f"xy_um must have shape (n >= 2, 2), got {xy.shape}")
    require(duration_s >= 0 and np.isfinite(duration_s), f"run-up duration must be >= 0 s, got {duration_s}")
    m = int(round(duration_s * fs_hz))
    if m == 0:
        return np.zeros((0, 2))
    r0, r1 = np.hypot(*xy[0]), np.hypot(*xy[1])
    th0, th1 = np.arctan2(xy[0, 1], xy[0, 0]), np.arctan2(xy[1, 1], xy[1, 0])
    dth = (th1 - th0 + np.pi) % (2 * np.pi) - np.pi
    w0, rdot0 = dth * fs_hz, (r1 - r0) * fs_hz  # rates at the start of the scan
    T = m / fs_hz
    t = (np.arange(m) - m) / fs_hz  # -T ... -1/fs
    # integral of smoothstep((tau + T)/T) from t to 0, in closed form via a fine cumulative sum
    fine = 16
    tt = np.linspace(-T, 0.0, m * fine + 1)
    s = smoothstep((tt + T) / T)
    cum = np.concatenate([[0.0], np.cumsum((s[1:] + s[:-1]) / 2 * np.diff(tt))])  # int_{-T}^{t}
    back = cum[-1] - np.interp(t, tt, cum)  # int_t^0
    th = th0 - w0 * back
    r = r0 - rdot0 * back
    return np.column_stack([r * np.cos(th), r * np.sin(th)])
