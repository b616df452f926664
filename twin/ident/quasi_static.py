"""Hysteresis and creep from a quasi-static lab record: the drive chain's parameters.

A **quasi-static record** is a record in the identification format (:mod:`twin.io.records`)
whose drives move slowly against the tube's resonance: at least ``calib.quasi_static_power_fraction``
of each excited drive's power lies below ``calib.quasi_static_hz``. There the mode's dynamic
gain departs from the static one by ``(f / f_n)^2`` (0.03 % at 10 Hz against 570 Hz), so the
sensor reads the drive chain itself (:mod:`twin.model.drive`): position
``x = g (u0 + C(H(u) - H(u0))) + offset``. The usual experiment is a slow triangle (hysteresis
loops, e.g. 1 Hz; Fleming & Leang, *Ultramicroscopy* 108, 2008) and a drive step held for
seconds or more (creep; Jung & Gweon, *Rev. Sci. Instrum.* 71, 2000).

The model is the twin's own chain, so that what is identified is what the twin will run:

- ``H(u) = u + a P(u)``, ``P`` the sum of the twin's plays (``HYSTERESIS_PLAYS`` thresholds
  equally spaced to half the full range, the full range ``scanner.range_um / gain``), so a
  single ``a >= 0`` sets the major-loop width at full range
  (``W = 100 g_w a / (1 + a (n - 1) / 2)``, :meth:`twin.model.piezo.PrandtlIshlinskii.from_loop_width`);
- ``C(x) = x + gamma L(x)``, ``L`` the twin's creep bank per unit ``gamma`` (the law's ``t0``
  is a convention: ``x0 (1 + gamma log10(t / t0))`` with another ``t0`` is the same curve with
  another ``x0`` and ``gamma``, so ``t0`` is kept from the base configuration).

For a given ``gamma`` the sensor is linear in ``(g, g a, offset)``: ordinary least squares.
:func:`fit_drive_chain` finds ``gamma`` by a bounded scalar search over ``[0, GAMMA_MAX]``
(:func:`scipy.optimize.minimize_scalar`) against the held step, then the width whose loop is as
wide as the record's, then the gain; the chain is fed the drive delayed by the axis' own
low-frequency lag, which opens a loop too. Creep is identified only when the record holds a
drive step for ``calib.creep_hold_min_s`` or longer: over a triangle alone, creep and hysteresis
both open the loop and cannot be told apart, so there ``gamma = 0`` is fitted and creep is
reported as not identified. A hold is a run of equal drive samples (to 1e-9 of the drive's
span): the drive as commanded, not a measured, noisy voltage.

The **loop width** of a record (:func:`record_loop_width_percent`) is measured on its last full
drive cycle, as :func:`twin.model.piezo.loop_width_percent` defines it, after averaging each
branch in drive bins (a sensor's noise would otherwise inflate the largest gap).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.core.errors import ConfigError
from twin.model.drive import CREEP_T_MAX_S, HYSTERESIS_PLAYS
from twin.model.piezo import GAMMA_MAX, Creep, PrandtlIshlinskii, loop_width_percent, play

__all__ = [
    "LOOP_BINS",
    "REVERSAL_FRACTION",
    "QuasiStaticAxis",
    "QuasiStaticFit",
    "drive_reversals",
    "fit_drive_chain",
    "identify_axis",
    "is_quasi_static",
    "last_cycle",
    "longest_hold",
    "loop_part",
    "record_loop_width_percent",
    "width_to_parameters",
]

#: a drive reversal counts when the drive comes back by this fraction of its peak-to-peak
#: (a play of half that threshold: noise and ripple below it are not reversals)
REVERSAL_FRACTION = 0.05
#: drive bins per branch when a loop is measured on a noisy record
LOOP_BINS = 64


def is_quasi_static(drive_v: np.ndarray, fs_hz: float, below_hz: float, power_fraction: float) -> bool:
    """Whether at least ``power_fraction`` of the drive's power (mean removed) lies below ``below_hz``.

    Parameters
    ----------
    drive_v : numpy.ndarray
        One drive column (V).
    fs_hz : float
        Its sample rate (Hz).
    below_hz : float
        The quasi-static band's upper edge (Hz).
    power_fraction : float
        The fraction of the power that must lie in it (0-1).
    """
    u = np.asarray(drive_v, dtype=np.float64)
    spectrum = np.abs(np.fft.rfft(u - u.mean())) ** 2
    total = float(spectrum.sum())
    if not total > 0:
        return False
    f = np.fft.rfftfreq(u.size, 1.0 / fs_hz)
    return float(spectrum[f <= below_hz].sum()) >= power_fraction * total


def drive_reversals(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The drive's significant reversals: indices and kinds (+1 a maximum, -1 a minimum).

    A play of threshold ``REVERSAL_FRACTION / 2`` of the drive's peak-to-peak follows the drive
    while it moves on and stands still while it turns back by less than the threshold; each
    stretch in which the play rises ends at a maximum of the drive, each in which it falls at a
    minimum.

    Parameters
    ----------
    u : numpy.ndarray
        The drive (V), 1-D.
    """
    u = np.asarray(u, dtype=np.float64)
    span = float(np.ptp(u))
    if not span > 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    z = play(u, 0.5 * REVERSAL_FRACTION * span, z0=u[0])
    dz = np.diff(z)
    moving = np.flatnonzero(dz != 0)
    if moving.size < 2:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    direction = np.sign(dz[moving])
    flips = np.flatnonzero(direction[1:] != direction[:-1])
    # the last step of a stretch: the drive is at its extreme one sample later
    return moving[flips] + 1, direction[flips].astype(int)


def last_cycle(u: np.ndarray) -> slice | None:
    """The last full drive cycle (from one reversal to the next of the same kind), or None.

    Parameters
    ----------
    u : numpy.ndarray
        The drive (V), 1-D.
    """
    idx, _ = drive_reversals(u)
    if idx.size < 3:
        return None
    return slice(int(idx[-3]), int(idx[-1]) + 1)


def _binned_branch(u: np.ndarray, y: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Means of ``u`` and ``y`` in the drive bins ``edges`` that hold samples, by increasing drive."""
    which = np.clip(np.searchsorted(edges, u, side="right") - 1, 0, edges.size - 2)
    count = np.bincount(which, minlength=edges.size - 1)
    keep = count > 0
    mean_u = np.bincount(which, weights=u, minlength=edges.size - 1)[keep] / count[keep]
    mean_y = np.bincount(which, weights=y, minlength=edges.size - 1)[keep] / count[keep]
    return mean_u, mean_y


def record_loop_width_percent(u, y, bins: int = LOOP_BINS) -> float | None:
    """The loop width (%) of the last full drive cycle of a record, each branch binned by drive.

    The cycle is cut at its lowest and highest drive into the ascending and the descending
    branch; each is averaged in ``bins`` equal drive bins, and the binned loop (ascending, then
    descending) is measured with :func:`twin.model.piezo.loop_width_percent`.

    Parameters
    ----------
    u : array_like
        The drive (V), 1-D.
    y : array_like
        The position (any unit), the same length.
    bins : int
        Drive bins per branch.

    Returns
    -------
    float or None
        The width, % of the cycle's travel; None when the record holds no full cycle.
    """
    u = np.asarray(u, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    cycle = last_cycle(u)
    if cycle is None:
        return None
    u, y = u[cycle], y[cycle]
    lo, hi = int(np.argmin(u)), int(np.argmax(u))
    first, second = sorted((lo, hi))
    middle = slice(first, second + 1)
    outer = np.r_[second : u.size, 1 : first + 1]  # the cycle closes on itself (its ends are the same reversal)
    up, down = (middle, outer) if lo < hi else (outer, middle)
    edges = np.linspace(u.min(), u.max(), bins + 1)
    up_u, up_y = _binned_branch(u[up], y[up], edges)
    down_u, down_y = _binned_branch(u[down], y[down], edges)
    return loop_width_percent(np.r_[up_u, down_u[::-1]], np.r_[up_y, down_y[::-1]])


def longest_hold(u: np.ndarray) -> slice | None:
    """The longest stretch over which the drive is held constant after moving, or None.

    Parameters
    ----------
    u : numpy.ndarray
        The drive (V), 1-D.

    Returns
    -------
    slice or None
        The held samples (the first one is the step's last); None when the drive never holds
        after a move.
    """
    u = np.asarray(u, dtype=np.float64)
    span = float(np.ptp(u))
    if not span > 0:
        return None
    still = np.abs(np.diff(u)) <= 1e-9 * span
    edges = np.diff(np.r_[0, still.astype(np.int8), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    moved = starts > 0  # a hold from the record's first sample follows no step
    if not np.any(moved):
        return None
    starts, ends = starts[moved], ends[moved]
    k = int(np.argmax(ends - starts))
    return slice(int(starts[k]), int(ends[k]) + 1)


def loop_part(u: np.ndarray, hold: slice | None) -> slice | None:
    """The part of a record whose last full drive cycle gives its loop, or None.

    The record before its longest hold when that holds a full cycle, else the record after it;
    the whole record when it holds nothing.

    Parameters
    ----------
    u : numpy.ndarray
        The drive (V), 1-D.
    hold : slice or None
        The longest hold (:func:`longest_hold`).
    """
    parts = [slice(0, u.size)] if hold is None else [slice(0, hold.start + 1), slice(hold.stop - 1, u.size)]
    for part in parts:
        if last_cycle(u[part]) is not None:
            return part
    return None


@dataclass
class QuasiStaticFit:
    """The drive chain fitted to one axis of a quasi-static record.

    Attributes
    ----------
    gain_um_per_v : float
        The small-signal static gain ``g`` (µm/V).
    loop_width_percent : float
        Major-loop width at full range of the fitted operator (%); None when the record holds
        no full drive cycle.
    creep_gamma_per_decade : float or None
        The creep coefficient; None when the record holds no step long enough.
    residual_nm_rms : float
        rms of the sensor minus the fitted chain over the whole record (nm).
    record_loop_width_percent : float or None
        The record's own loop width that the fit matched (:func:`record_loop_width_percent`,
        % of its last cycle's travel); None without a full cycle.
    """

    gain_um_per_v: float
    loop_width_percent: float | None
    creep_gamma_per_decade: float | None
    residual_nm_rms: float
    record_loop_width_percent: float | None = None


def _rest_relative(op_apply, u: np.ndarray) -> np.ndarray:
    """``F(u) - F(u0)`` for an operator reached at ``u0 = u[0]`` from 0 V by a monotone ramp."""
    y = op_apply(np.r_[0.0, u])
    return y[1:] - y[1]


class _ChainBasis:
    """The fitted chain's parts on one record: ``m(a, gamma) = (h1 + gamma l1) + a (hp + gamma lp)``
    (V-equivalent, rest-relative), the position being ``g m + offset``."""

    def __init__(self, u: np.ndarray, fs_hz: float, full_range_v: float, t0_s: float, with_creep: bool):
        unit = PrandtlIshlinskii.from_loop_width(0.0, full_range_v, n=HYSTERESIS_PLAYS)
        plays = PrandtlIshlinskii(unit.thresholds_v, np.ones(HYSTERESIS_PLAYS))  # u + P(u)
        self.h1 = u - u[0]
        self.hp = _rest_relative(lambda v: plays.apply(v)[0] - v, u)
        self.l1 = self.lp = np.zeros_like(self.h1)
        if with_creep:  # the bank is linear in gamma: L = (C_gamma - 1) / gamma
            bank = Creep(GAMMA_MAX, t0_s, CREEP_T_MAX_S)
            self.l1 = (bank.apply(self.h1, 1.0 / fs_hz)[0] - self.h1) / GAMMA_MAX
            self.lp = (bank.apply(self.hp, 1.0 / fs_hz)[0] - self.hp) / GAMMA_MAX

    def chain(self, a: float, gamma: float) -> np.ndarray:
        return self.h1 + gamma * self.l1 + a * (self.hp + gamma * self.lp)

    def least_squares(self, y: np.ndarray, gamma: float) -> tuple[float, float]:
        """``(g, a)`` of the least-squares fit of ``y`` at this ``gamma`` (``a >= 0``)."""
        lin, hyst = self.h1 + gamma * self.l1, self.hp + gamma * self.lp
        coef = np.linalg.lstsq(np.column_stack([lin, hyst, np.ones_like(y)]), y, rcond=None)[0]
        if coef[1] < 0:  # no hysteresis rather than an inverted loop
            coef = np.r_[np.linalg.lstsq(np.column_stack([lin, np.ones_like(y)]), y, rcond=None)[0][0], 0.0]
        return float(coef[0]), float(coef[1]) / float(coef[0])

    def gain_and_residual(self, y: np.ndarray, a: float, gamma: float) -> tuple[float, float]:
        """``(g, rms)``: the gain and offset fitted to ``y`` for this chain, and the residual's rms."""
        m = self.chain(a, gamma)
        coef = np.linalg.lstsq(np.column_stack([m, np.ones_like(m)]), y, rcond=None)[0]
        return float(coef[0]), float(np.sqrt(np.mean((y - coef[0] * m - coef[1]) ** 2)))


def _width_weight(width_percent: float) -> float:
    """The twin's ``a`` (weights ``(1, a, ..., a)``) for a major-loop width at full range (%)."""
    c = width_percent / PrandtlIshlinskii.uniform_loop_width_percent(1.0, HYSTERESIS_PLAYS)
    return c / (1.0 - c * (HYSTERESIS_PLAYS - 1) / 2.0)


def _weight_width(a: float) -> float:
    """Inverse of :func:`_width_weight`: ``c = a w_0``, ``w_0 = 1 - c (n - 1) / 2``."""
    c = a / (1.0 + a * (HYSTERESIS_PLAYS - 1) / 2.0)
    return PrandtlIshlinskii.uniform_loop_width_percent(c, HYSTERESIS_PLAYS)


def fit_drive_chain(
    u,
    y_um,
    fs_hz: float,
    full_range_v: float,
    t0_s: float,
    creep_from: slice | None,
    loops_in: slice | None,
    lag_s: float = 0.0,
) -> QuasiStaticFit:
    """Fit the twin's drive chain (module docstring) to one axis of a quasi-static record.

    1. ``gamma`` (when ``creep_from`` is given): the bounded scalar search that best explains
       the held part of the record, the gain and loop weight at each trial ``gamma`` fitted by
       least squares over the whole record and an offset over the held part (the level the hold
       starts from is the hysteresis' business, its slow growth the creep's).
    2. The loop width: the one at which the fitted chain's loop over the record's last full
       drive cycle is as wide as the record's own (:func:`record_loop_width_percent`, a root
       of a monotone function). Least squares over the whole trajectory would also weigh the
       branches' curvature, which the twin's uniform play density (Rayleigh's law) cannot follow
       for every actuator (e.g. a Bouc-Wen-like loop that flattens at large drive): that biased
       the width by 25 % on such a record, the matched width by construction does not.
    3. The gain: least squares of the whole record with the chain of 1 and 2.

    Parameters
    ----------
    u : array_like
        The axis' drive (V).
    y_um : array_like
        Its sensor (µm).
    fs_hz : float
        Sample rate (Hz).
    full_range_v : float
        The tube's full range in volts (the plays' thresholds span half of it).
    t0_s : float
        The creep law's reference time (s).
    creep_from : slice or None
        The held part of the record to fit the creep to (None: ``gamma = 0``).
    loops_in : slice or None
        The part whose last full drive cycle the loop width is matched on (:func:`loop_part`);
        None: the least-squares loop weight, and no width is reported.
    lag_s : float
        The axis' low-frequency lag (s): the chain is fitted to the drive delayed by it, while
        the loops are drawn against the drive as recorded. A lag opens a loop too (by
        ``2 lag rate / travel``: 0.04 % of the travel for 89 µs at 20 V/s over 10 V), which on
        a charge drive's ~0.6 % loop is not negligible; the twin adds its own lag again.

    Raises
    ------
    ConfigError
        The sensor does not follow the drive, or the loop is wider than the operator can make.
    """
    from scipy.optimize import brentq, minimize_scalar

    u = np.asarray(u, dtype=np.float64)
    y = np.asarray(y_um, dtype=np.float64)
    t = np.arange(u.size) / fs_hz
    u_in = np.interp(t - lag_s, t, u) if lag_s else u
    basis = _ChainBasis(u_in, fs_hz, full_range_v, t0_s, with_creep=creep_from is not None)
    gamma = None
    if creep_from is not None:

        def held_residual(g_):
            gain, a_ = basis.least_squares(y, g_)
            r = y[creep_from] - gain * basis.chain(a_, g_)[creep_from]
            return float(np.std(r))

        gamma = float(
            minimize_scalar(held_residual, bounds=(0.0, GAMMA_MAX), method="bounded", options={"xatol": 1e-6}).x
        )
    g_ls, a = basis.least_squares(y, gamma or 0.0)
    if not g_ls > 0:
        raise ConfigError(f"the quasi-static record's sensor does not follow its drive (gain {g_ls:.4g} µm/V)")
    width = target = None
    if loops_in is not None:
        target = record_loop_width_percent(u[loops_in], y[loops_in])
        top = PrandtlIshlinskii.max_loop_width_percent(HYSTERESIS_PLAYS)

        def excess(w):
            return (
                record_loop_width_percent(u[loops_in], basis.chain(_width_weight(w), gamma or 0.0)[loops_in]) - target
            )

        if excess(0.0) >= 0:
            width = 0.0  # creep alone opens the loop as far as the record's
        elif excess(0.999 * top) <= 0:
            raise ConfigError(
                f"the quasi-static record's loop ({target:.3g} % of its travel) is wider than "
                f"the twin's hysteresis operator can make ({top:.3g} % at full range)"
            )
        else:
            width = float(brentq(excess, 0.0, 0.999 * top, xtol=1e-6))
        a = _width_weight(width)
    g, rms = basis.gain_and_residual(y, a, gamma or 0.0)
    return QuasiStaticFit(g, width, gamma, 1e3 * rms, target)


def width_to_parameters(width_percent: float, scanner) -> dict:
    """The ``scanner.*`` values that make the major-loop width ``width_percent`` under ``scanner.drive``.

    Under voltage drive that is ``hysteresis_voltage_percent``; under charge drive the voltage
    drive's width is kept and ``hysteresis_charge_fraction`` carries the identified width.

    Parameters
    ----------
    width_percent : float
        The identified major-loop width (%).
    scanner : twin.core.parameters.ScannerConfig
        The base configuration's scanner.
    """
    if scanner.drive == "voltage":
        return {"scanner.hysteresis": True, "scanner.hysteresis_voltage_percent": width_percent}
    return {
        "scanner.hysteresis": True,
        "scanner.hysteresis_charge_fraction": width_percent / scanner.hysteresis_voltage_percent,
    }


@dataclass
class QuasiStaticAxis:
    """What one axis of a quasi-static record gave.

    Attributes
    ----------
    axis : str
        ``"x"`` or ``"y"``.
    source : str
        The record.
    fit : QuasiStaticFit
        The fitted drive chain.
    loops_in : slice or None
        The record's part whose last full cycle gives its loop (:func:`loop_part`).
    record_loop_width_percent : float or None
        The record's own loop width there (% of that cycle's travel).
    hold_s : float
        The record's longest hold after a step (s).
    """

    axis: str
    source: str
    fit: QuasiStaticFit
    loops_in: slice | None
    record_loop_width_percent: float | None
    hold_s: float


def identify_axis(
    record, axis: str, full_range_v: float, t0_s: float, hold_min_s: float, lag_s: float = 0.0
) -> QuasiStaticAxis:
    """Fit the drive chain to one excited axis of a quasi-static record (:func:`fit_drive_chain`).

    Creep is fitted when the axis' drive holds a step for ``hold_min_s`` or longer, over the
    hold from ``3 t0_s`` after its start (where the twin's bank follows the log law,
    :data:`twin.model.piezo.CREEP_LAW_TOLERANCE`); the loop width when the record holds a full
    drive cycle outside that hold.

    Parameters
    ----------
    record : twin.io.records.IdentRecord
        The record.
    axis : str
        ``"x"`` or ``"y"``.
    full_range_v : float
        The tube's full range (V): ``scanner.range_um / gain``.
    t0_s : float
        The creep law's reference time (s).
    hold_min_s : float
        Shortest hold that identifies creep (s).
    lag_s : float
        The axis' low-frequency lag (s; :func:`fit_drive_chain`).
    """
    j = "xy".index(axis)
    u, y = record.drive_v[:, j], record.sensor_um[:, j]
    fs = record.fs_hz
    hold = longest_hold(u)
    hold_s = 0.0 if hold is None else (hold.stop - hold.start) / fs
    creep_from = None
    if hold is not None and hold_s >= hold_min_s:
        creep_from = slice(hold.start + int(round(3 * t0_s * fs)), hold.stop)
    loops_in = loop_part(u, hold)
    fit = fit_drive_chain(u, y, fs, full_range_v, t0_s, creep_from, loops_in, lag_s)
    return QuasiStaticAxis(axis, record.source, fit, loops_in, fit.record_loop_width_percent, hold_s)
