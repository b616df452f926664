"""Rosette scan: the sum of two counter-rotating circles.

Nikooienejad, Maroufi and Moheimani, "Rosette-scan video-rate atomic force microscopy:
trajectory patterning and control design", Rev. Sci. Instrum. 90, 073702 (2019) (10 frames/s
on a MEMS scanner)::

    x = (R/2) (cos 2π f_1 t + cos 2π f_2 t),   y = (R/2) (sin 2π f_1 t − sin 2π f_2 t)

Written as x + i y = R cos(π (f_1 + f_2) t) e^{i π (f_1 − f_2) t}: a diameter of the disc
traced back and forth (f_1 + f_2 diameters per second) that turns slowly (π (f_1 − f_2)
rad/s). With f_1 = p / T, f_2 = q / T, gcd(p, q) = 1 the figure repeats after T. With
p − q = 1 and M = p + q odd it draws M petals per frame; the k-th tip, at t = k / (f_1 + f_2),
is at angle π k (M + 1) / M, so the M tips are spread evenly 2π / M apart on the rim, the
largest gap is 2π R / M there, and every point is within about π R / M of the path. For N
lines over the diameter (pixel pitch P = 2R / (N − 1)) with every pixel within P/2:
M = the smallest odd integer >= π (N − 1) (:func:`rosette_petals`), i.e. f_1 + f_2 ≈ π N / T:
each circle at about π times the CAV spiral's revolution frequency for the same frame
(N / (2T)).

Units: µm, s, Hz.
"""

from __future__ import annotations

import math

import numpy as np

from twin.core.errors import require_count, require_finite_positive
from twin.scan.patterns import (
    DEFAULT_MAX_SAMPLES,
    Trajectory,
    law_path_length_um,
    lead_in_envelope,
    lead_in_times,
    make_trajectory,
    require_lead_in,
    require_sampling,
)


def rosette_petals(curves: int) -> int:
    """Petals M per frame: the smallest odd integer >= π (N − 1).

    Parameters
    ----------
    curves : int
        Image lines N over the diameter, >= 2.
    """
    n = require_count("curves", curves)
    m = max(3, int(math.ceil(math.pi * (n - 1) * (1 - 1e-12))))
    return m if m % 2 else m + 1


def rosette_frequencies_hz(curves: int, frame_time_s: float) -> tuple[float, float]:
    """(f_1, f_2) = ((M + 1) / 2T, (M − 1) / 2T) (Hz).

    Parameters
    ----------
    curves : int
        Image lines N, >= 2.
    frame_time_s : float
        Frame time T (s), > 0.
    """
    t = require_finite_positive("pattern.frame_time_s", frame_time_s, "s")
    m = rosette_petals(curves)
    return (m + 1) / (2 * t), (m - 1) / (2 * t)


def rosette(
    radius_um: float,
    curves: int,
    frame_time_s: float,
    fs_hz: float,
    lead_in_s: float = 0.0,
    max_samples: int = DEFAULT_MAX_SAMPLES,
) -> Trajectory:
    """A rosette frame over the disc of radius ``radius_um`` (see the module docstring).

    Parameters
    ----------
    radius_um : float
        Radius R of the disc (µm), > 0.
    curves : int
        Image lines N over the diameter, >= 2.
    frame_time_s : float
        Frame time T = repeat period (s), > 0.
    fs_hz : float
        Sampling rate (Hz), >= 8 f_1.
    lead_in_s : float
        Lead-in (s) with the radius rising smoothly from 0 (:func:`twin.scan.patterns.lead_in_envelope`).
    max_samples : int
        Memory guard on the number of samples.
    """
    r = require_finite_positive("radius_um", radius_um, "µm")
    n = require_count("curves", curves)
    fs = require_finite_positive("fs_hz", fs_hz, "Hz")
    lead = require_lead_in(lead_in_s)
    f1, f2 = rosette_frequencies_hz(n, frame_time_s)
    m = rosette_petals(n)
    require_sampling(fs, f1, "f_1 of the rosette")
    t_frame = float(frame_time_s)
    t_s, tau = lead_in_times(t_frame, lead, fs, max_samples)
    env = lead_in_envelope(tau, lead) * r / 2
    w1, w2 = 2 * math.pi * f1, 2 * math.pi * f2
    x = env * (np.cos(w1 * tau) + np.cos(w2 * tau))
    y = env * (np.sin(w1 * tau) - np.sin(w2 * tau))
    return make_trajectory(
        "rosette",
        t_s,
        x,
        y,
        pitch_um=2 * math.pi * r / m,
        t_total_s=t_frame,
        curves=n,
        radius_um=r,
        fs_hz=fs,
        omega_rad_s=w1,
        f_hz=f1,
        region="disc",
        lead_in_s=lead,
        reference_hz={"x": (f1, f2), "y": (f1, f2)},
        f_1_hz=f1,
        f_2_hz=f2,
        petals=m,
    )


def path_length_rosette(radius_um: float, f_1_hz: float, f_2_hz: float, t_total_s: float) -> float:
    """Length of the rosette path over ``t_total_s`` (µm), its speed integrated.

    Parameters
    ----------
    radius_um : float
        Radius R (µm).
    f_1_hz, f_2_hz : float
        Frequencies of the two circles (Hz).
    t_total_s : float
        Duration (s).
    """
    w1, w2 = 2 * math.pi * f_1_hz, 2 * math.pi * f_2_hz
    h = radius_um / 2

    def vel(t):
        return (-h * (w1 * np.sin(w1 * t) + w2 * np.sin(w2 * t)), h * (w1 * np.cos(w1 * t) - w2 * np.cos(w2 * t)))

    return law_path_length_um(vel, 0.0, t_total_s, f_1_hz)
