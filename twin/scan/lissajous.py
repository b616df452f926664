"""Lissajous scan: one sinusoid per axis at two close frequencies.

Tuma, Lygeros, Kartik, Sebastian and Pantazi, "High-speed multiresolution scanning probe
microscopy based on Lissajous scan trajectories", Nanotechnology 23, 185501 (2012);
Bazaei, Yong and Moheimani, "High-speed Lissajous-scan atomic force microscopy: scan pattern
planning and control design issues", Rev. Sci. Instrum. 83, 063701 (2012)::

    x = A sin(2π f_x t),   y = A sin(2π f_y t + φ),   f_x = n / T,  f_y = (n − 1) / T

Two close frequencies whose greatest common divisor is 1/T: the figure repeats after the
frame time T (gcd(n, n − 1) = 1) and covers the square of side 2A. Near the centre, where
the lines are farthest apart, the curve forms a grid of diamonds whose parallel sides are
``π A / (√2 n)`` apart (for φ = π/2, or any φ that keeps the two half-figures interleaved:
φ = π/(2n) instead makes the figure retrace itself and halves its lines). Every point of the
square is then within half that distance of the path (checked numerically in
``tests/scan/test_periodic_patterns.py``), provided n is even: for odd n, gcd(n − 1, 2n) = 2
and the second half of the frame retraces the first (twice the largest gap). To image N lines
over the side (pixel pitch P = 2A / (N − 1)) with every pixel within P/2 of the path, the
figure needs n = the smallest even integer >= π (N − 1) / (2 √2) (:func:`lissajous_periods`):
about 1.11 N periods of x per frame against the raster's N lines.

Units: µm, s, Hz.
"""

from __future__ import annotations

import math

import numpy as np

from twin.core.errors import require_count, require_finite, require_finite_positive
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

#: default relative phase φ of y (rad): the figure of the literature (Bazaei et al. 2012)
DEFAULT_PHASE_RAD = math.pi / 2


def lissajous_periods(curves: int) -> int:
    """Periods n of x per frame that image ``curves`` lines: the smallest even n >= π (N − 1) / (2 √2).

    Parameters
    ----------
    curves : int
        Image lines N over the side 2A (pixel pitch 2A / (N − 1)), >= 2.
    """
    n = require_count("curves", curves)
    m = max(2, int(math.ceil(math.pi * (n - 1) / (2 * math.sqrt(2)) * (1 - 1e-12))))
    return m + m % 2


def lissajous_frequencies_hz(curves: int, frame_time_s: float) -> tuple[float, float]:
    """(f_x, f_y) = (n / T, (n − 1) / T) (Hz) for N = ``curves`` lines in the frame time T.

    Parameters
    ----------
    curves : int
        Image lines N, >= 2.
    frame_time_s : float
        Frame time T (s), > 0: the repeat period of the figure.
    """
    t = require_finite_positive("pattern.frame_time_s", frame_time_s, "s")
    n = lissajous_periods(curves)
    return n / t, (n - 1) / t


def lissajous_pitch_um(radius_um: float, periods: int) -> float:
    """Distance between neighbouring parallel lines at the centre, ``π A / (√2 n)`` (µm).

    Parameters
    ----------
    radius_um : float
        Amplitude A (µm).
    periods : int
        Periods n of x per frame.
    """
    return math.pi * radius_um / (math.sqrt(2) * periods)


def scan_time_lissajous(f_x_hz: float, f_y_hz: float) -> float:
    """Repeat period of the figure, ``1 / gcd(f_x, f_y)`` for commensurate frequencies (s).

    Parameters
    ----------
    f_x_hz, f_y_hz : float
        Frequencies of x and y (Hz), whose ratio is a ratio of small integers within 1e-9.
    """
    from fractions import Fraction

    fr = Fraction(f_x_hz / f_y_hz).limit_denominator(100_000)
    return fr.numerator / f_x_hz


def lissajous(
    radius_um: float,
    curves: int,
    frame_time_s: float,
    fs_hz: float,
    phase_rad: float = DEFAULT_PHASE_RAD,
    lead_in_s: float = 0.0,
    max_samples: int = DEFAULT_MAX_SAMPLES,
) -> Trajectory:
    """A Lissajous frame over the square of side 2 ``radius_um`` (see the module docstring).

    Parameters
    ----------
    radius_um : float
        Amplitude A = half the side of the square (µm), > 0.
    curves : int
        Image lines N, >= 2; the frequencies follow from it (:func:`lissajous_frequencies_hz`).
    frame_time_s : float
        Frame time T = repeat period (s), > 0.
    fs_hz : float
        Sampling rate (Hz), >= 8 f_x.
    phase_rad : float
        Relative phase φ of y (rad).
    lead_in_s : float
        Lead-in before the frame (s): the same figure with an amplitude rising smoothly from 0
        (:func:`twin.scan.patterns.lead_in_envelope`), so the loop starts at rest at the centre
        and is in the figure's steady state when the frame starts.
    max_samples : int
        Memory guard on the number of samples.
    """
    a = require_finite_positive("radius_um", radius_um, "µm")
    n_lines = require_count("curves", curves)
    fs = require_finite_positive("fs_hz", fs_hz, "Hz")
    lead = require_lead_in(lead_in_s)
    require_finite("pattern.phase_rad", phase_rad, "rad")
    n = lissajous_periods(n_lines)
    fx, fy = lissajous_frequencies_hz(n_lines, frame_time_s)
    require_sampling(fs, fx, "f_x of the Lissajous figure")
    t_frame = float(frame_time_s)
    t_s, tau = lead_in_times(t_frame, lead, fs, max_samples)
    env = lead_in_envelope(tau, lead)
    wx, wy = 2 * math.pi * fx, 2 * math.pi * fy
    x = a * env * np.sin(wx * tau)
    y = a * env * np.sin(wy * tau + phase_rad)
    return make_trajectory(
        "lissajous",
        t_s,
        x,
        y,
        pitch_um=lissajous_pitch_um(a, n),
        t_total_s=t_frame,
        curves=n_lines,
        radius_um=a,
        fs_hz=fs,
        omega_rad_s=wx,
        f_hz=fx,
        region="square",
        lead_in_s=lead,
        reference_hz={"x": (fx,), "y": (fy,)},
        f_x_hz=fx,
        f_y_hz=fy,
        periods=n,
        phase_rad=float(phase_rad),
    )


def path_length_lissajous(radius_um: float, f_x_hz: float, f_y_hz: float, phase_rad: float, t_total_s: float) -> float:
    """Length of the Lissajous path over ``t_total_s`` (µm), its speed integrated.

    Parameters
    ----------
    radius_um : float
        Amplitude A (µm).
    f_x_hz, f_y_hz : float
        Frequencies of x and y (Hz).
    phase_rad : float
        Relative phase φ of y (rad).
    t_total_s : float
        Duration (s).
    """
    wx, wy = 2 * math.pi * f_x_hz, 2 * math.pi * f_y_hz

    def vel(t):
        return radius_um * wx * np.cos(wx * t), radius_um * wy * np.cos(wy * t + phase_rad)

    return law_path_length_um(vel, 0.0, t_total_s, max(f_x_hz, f_y_hz))
