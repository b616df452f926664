"""Cycloid scan: a circle whose centre moves at constant speed along x, in line pairs.

Yong, Moheimani and Petersen, "High-speed cycloid-scan atomic force microscopy",
Nanotechnology 21, 365503 (2010): both axes follow a sinusoid of one frequency f_c (the
circle) plus a slow motion of its centre, so the fast motion has no harmonics (a raster's
triangle has all the odd ones)::

    x = x_c(t) + r_c cos(2π f_c t),   y = y_c(t) + r_c sin(2π f_c t)

Here the square of side 2a is cut into ``lines`` horizontal bands of height 2 r_c = 2a / lines.
On line j the centre runs at y_j = −a + r_c (2j + 1) from one side x = ∓a to the other at
v = P f_c, so it advances one pixel pitch P = 2a / (N − 1) per revolution (each height is
crossed twice per revolution, so neighbouring crossings are at most ~P apart); lines
alternate in direction (forward and back: line pairs). Between lines the centre moves up by
2 r_c in one revolution (a quintic smoothstep) while the circle goes on. Per line 2a / P =
N − 1 revolutions, so a frame of ``lines`` lines takes

    T = (lines (N − 1) + lines − 1) / f_c    ->    f_c = (lines N − 1) / T

(:func:`cycloid_frequency_hz`). The circle reaches r_c beyond the square in x (the centre
goes to the edges so that the corners are covered).

Units: µm, s, Hz.
"""

from __future__ import annotations

import math

import numpy as np

from twin.core.errors import require, require_count, require_finite_positive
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
from twin.scan.tracking import smoothstep

#: default number of lines (one line pair; a choice, see the module docstring)
DEFAULT_LINES = 2


def _lines(lines) -> int:
    """``lines`` checked: an even integer >= 2 (line pairs of circles)."""
    require(
        not isinstance(lines, bool) and isinstance(lines, int) and lines >= 2 and lines % 2 == 0,
        f"pattern.lines must be an even integer >= 2 (line pairs), got {lines!r}",
    )
    return lines


def cycloid_frequency_hz(curves: int, lines: int, frame_time_s: float) -> float:
    """Circle frequency f_c = (lines N − 1) / T (Hz) (module docstring).

    Parameters
    ----------
    curves : int
        Image lines N over the side (pitch P = 2a / (N − 1)), >= 2.
    lines : int
        Number of horizontal lines of circles (even).
    frame_time_s : float
        Frame time T (s), > 0.
    """
    n = require_count("curves", curves)
    t = require_finite_positive("pattern.frame_time_s", frame_time_s, "s")
    return (_lines(lines) * n - 1) / t


def _centre(tau: np.ndarray, a: float, r_c: float, lines: int, t_line: float, t_turn: float):
    """Centre of the circle (x_c, y_c) (µm) at law times ``tau`` (s), and its velocity (µm/s)."""
    period = t_line + t_turn
    j = np.clip(np.floor(tau / period), 0, lines - 1).astype(np.int64)
    s = tau - j * period  # time into line j (and its turn)
    direction = np.where(j % 2 == 0, 1.0, -1.0)
    on_line = s < t_line
    u = np.clip(s / t_line, 0.0, 1.0)
    xc = direction * (-a + 2 * a * u)
    vx = np.where(on_line, direction * 2 * a / t_line, 0.0)
    w = np.clip((s - t_line) / t_turn, 0.0, 1.0)
    last = j == lines - 1
    w = np.where(last, 0.0, w)  # no turn after the last line
    yc = -a + r_c * (2 * j + 1) + 2 * r_c * smoothstep(w)
    vy = np.where(on_line | last, 0.0, 2 * r_c * 30 * w * w * (1 - w) ** 2 / t_turn)
    return xc, yc, vx, vy


def cycloid(
    radius_um: float,
    curves: int,
    frame_time_s: float,
    fs_hz: float,
    lines: int = DEFAULT_LINES,
    lead_in_s: float = 0.0,
    max_samples: int = DEFAULT_MAX_SAMPLES,
) -> Trajectory:
    """A cycloid frame over the square of half-side ``radius_um`` (see the module docstring).

    Parameters
    ----------
    radius_um : float
        Half the side a of the square (µm), > 0.
    curves : int
        Image lines N, >= 2: the centre advances 2a / (N − 1) per revolution.
    frame_time_s : float
        Frame time T (s), > 0.
    fs_hz : float
        Sampling rate (Hz), >= 8 f_c.
    lines : int
        Horizontal lines of circles (even: line pairs); circle radius r_c = a / lines.
    lead_in_s : float
        Lead-in (s): the circle's radius rises smoothly from 0 at the first line's start
        (:func:`twin.scan.patterns.lead_in_envelope`), so the loop starts at rest.
    max_samples : int
        Memory guard on the number of samples.
    """
    a = require_finite_positive("radius_um", radius_um, "µm")
    n = require_count("curves", curves)
    fs = require_finite_positive("fs_hz", fs_hz, "Hz")
    lines = _lines(lines)
    lead = require_lead_in(lead_in_s)
    fc = cycloid_frequency_hz(n, lines, frame_time_s)
    require_sampling(fs, fc, "f_c of the cycloid's circle")
    r_c = a / lines
    t_line, t_turn = (n - 1) / fc, 1.0 / fc
    t_frame = float(frame_time_s)
    t_s, tau = lead_in_times(t_frame, lead, fs, max_samples)
    xc, yc, _, _ = _centre(np.maximum(tau, 0.0), a, r_c, lines, t_line, t_turn)
    wc = 2 * math.pi * fc
    env = lead_in_envelope(tau, lead)
    x = xc + r_c * env * np.cos(wc * tau)
    y = yc + r_c * env * np.sin(wc * tau)
    return make_trajectory(
        "cycloid",
        t_s,
        x,
        y,
        pitch_um=2 * a / (n - 1),
        t_total_s=t_frame,
        curves=n,
        radius_um=a,
        fs_hz=fs,
        omega_rad_s=wc,
        v_um_s=2 * a / t_line,
        f_hz=fc,
        region="square",
        lead_in_s=lead,
        reference_hz={"x": (fc,), "y": (fc,)},
        lines=lines,
        circle_radius_um=r_c,
        extent_um=a + r_c,
    )


def path_length_cycloid(radius_um: float, curves: int, frame_time_s: float, lines: int = DEFAULT_LINES) -> float:
    """Length of the cycloid frame's path (µm), its speed integrated.

    Parameters
    ----------
    radius_um : float
        Half the side a of the square (µm).
    curves : int
        Image lines N.
    frame_time_s : float
        Frame time T (s).
    lines : int
        Horizontal lines of circles (even).
    """
    fc = cycloid_frequency_hz(curves, lines, frame_time_s)
    r_c = radius_um / lines
    t_line, t_turn = (curves - 1) / fc, 1.0 / fc
    wc = 2 * math.pi * fc

    def vel(t):
        _, _, vx, vy = _centre(t, radius_um, r_c, lines, t_line, t_turn)
        return vx - r_c * wc * np.sin(wc * t), vy + r_c * wc * np.cos(wc * t)

    return law_path_length_um(vel, 0.0, frame_time_s, fc)
