"""The nonlinear drive chain of a piezo actuator: rate-independent hysteresis and creep.

Both operators act on sampled drive sequences, one value per controller tick: volts in,
volts-equivalent out (the displacement the actuator would make, expressed as the drive that
would make it on the linear, creep-free actuator).

**Hysteresis** is a Prandtl-Ishlinskii (PI) operator (Krasnosel'skii & Pokrovskii, *Systems
with Hysteresis*, 1989; Kuhnen, *Eur. J. Control* 9(4), 2003): a weighted sum of play
(backlash) operators, ``y = sum_i w_i play(u, r_i)``, ``r_0 = 0`` (``w_0`` is the linear part).
It has an exact analytic inverse, again a PI operator (Krejčí & Kuhnen, *IEE Proc. Control
Theory Appl.* 148(3), 2001): :meth:`PrandtlIshlinskii.inverse`.

**Creep** is the slow logarithmic drift after a step, ``x(t) = x0 (1 + gamma log10(t / t0))``,
realised as a bank of first-order elements with log-spaced time constants (:class:`Creep`): a
linear operator with an exact zero-order-hold discretisation and a state-space form.

The play operator on a sampled sequence
---------------------------------------
``z_k = max(u_k - r, min(u_k + r, z_{k-1}))``, ``z_{-1} = z0``: each tick applies the clamp
``c_k(z) = clip(z, u_k - r, u_k + r)``. Clamps compose into clamps:
``clip(clip(z, a, b), c, d) = clip(z, clip(a, c, d), clip(b, c, d))``, so any composite is
``clip(z, lo, hi)`` with ``lo`` and ``hi`` the images of ``-inf`` and ``+inf``. Hence
``z_k = (c_k o ... o c_0)(z0)`` is a prefix scan over the associative composition of clamps,
computed here as a *blocked* parallel scan
(:func:`play`, :meth:`PrandtlIshlinskii.apply`):

1. cut the sequence into ``B`` contiguous blocks of ``m`` samples and compose each block's ``m``
   clamps into one clamp ``(lo_b, hi_b)`` by pushing ``-inf`` and ``+inf`` through it; this
   runs ``m`` vectorised steps, each over all blocks and all thresholds at once;
2. scan the ``B`` block clamps the same way (recursively, blocks of ``~sqrt(B)``) to get the play
   state entering every block;
3. replay every block from its entry state, again ``m`` vectorised steps over all blocks.

The work is ~11 array operations per sample and threshold, independent of the signal: a
noisy controller voltage that reverses at every tick costs what a smooth ramp costs. The
Python-level loop runs over the ``m`` (~10-150) positions inside a block (and the recursion's
shorter ones), never over samples or reversals. The result is **exact**: max/min only select
among their arguments, so every output is bit-for-bit the value the plain per-sample loop
gives (``z0`` or one of the ``u_k -/+ r`` computed the same way).

Why not running maxima alone: inside a stretch where the play follows ``u - r`` its output is
a running maximum of ``u - r`` since the stretch began, but where the stretches begin (the
reversals larger than ``2 r``) is itself a hysteresis decision that depends on the whole past.
Finding them reversal by reversal would cost one Python iteration per reversal (thousands in
a raster scan, one every few ticks in a z-feedback voltage); the scan above costs the same for
every input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twin.core.errors import (
    require,
    require_count,
    require_finite,
    require_finite_positive,
    require_range,
    require_vector,
)

__all__ = [
    "CREEP_LAW_TOLERANCE",
    "GAMMA_MAX",
    "SCAN_BLOCK_ELEMENTS",
    "Creep",
    "PrandtlIshlinskii",
    "loop_width_percent",
    "play",
]

#: elements (blocks x thresholds) each vectorised step of the blocked play scan works on: large
#: enough to hide numpy's per-call cost, small enough for the working rows to stay in cache
SCAN_BLOCK_ELEMENTS = 1 << 16
#: below this many clamps a scan is a plain loop over them (vectorised over thresholds)
_DIRECT_SCAN_MAX = 64
#: largest creep coefficient accepted (relative growth per decade of time)
GAMMA_MAX = 0.1
#: |creep step response - (1 + gamma log10(t / t0))| <= CREEP_LAW_TOLERANCE * gamma over
#: [3 t0, t_max / 3] (measured worst case 0.047 gamma, 1-6 elements per decade, 1-7 decades)
CREEP_LAW_TOLERANCE = 0.05
_EULER_GAMMA = 0.5772156649015329


# -- input checks ------------------------------------------------------------------------------
def _signal(name: str, u) -> np.ndarray:
    """``u`` as a finite 1-D float64 array of drive samples (V, one per tick; may be empty)."""
    return require_vector(name, u, "V", min_size=0)


# -- the blocked scan of clamps ----------------------------------------------------------------
def _block_layout(n_samples: int, n_rows: int) -> tuple[int, int]:
    """``(blocks, length)``, ``blocks * length >= n_samples``, for ``n_rows`` thresholds."""
    blocks = max(1, min(n_samples, SCAN_BLOCK_ELEMENTS // max(n_rows, 1)))
    length = -(-n_samples // blocks)
    return -(-n_samples // length), length


def _clamp_step(lo: np.ndarray, hi: np.ndarray, z: np.ndarray) -> None:
    """``z <- clip(z, lo, hi)`` in place, written as the play's ``max(lo, min(hi, z))``."""
    np.minimum(hi, z, out=z)
    np.maximum(lo, z, out=z)


def _entry_states(block_lo: np.ndarray, block_hi: np.ndarray, z0: np.ndarray) -> np.ndarray:
    """State entering each block (rows: thresholds) given the blocks' composite clamps."""
    after = _scan_clamps(block_lo, block_hi, z0)
    z = np.empty_like(block_lo)
    z[:, 0] = z0
    z[:, 1:] = after[:, :-1]
    return z


def _scan_clamps(lo: np.ndarray, hi: np.ndarray, z0: np.ndarray) -> np.ndarray:
    """``z[:, j] = clip(z[:, j-1], lo[:, j], hi[:, j])``, ``z[:, -1] = z0``: a scan of clamps.

    ``lo``, ``hi`` are ``(rows, n)`` with ``lo <= hi``; rows are independent (thresholds).
    """
    rows, n = lo.shape
    if n <= _DIRECT_SCAN_MAX:
        out = np.empty((rows, n))
        z = z0.copy()
        for j in range(n):
            _clamp_step(lo[:, j], hi[:, j], z)
            out[:, j] = z
        return out
    length = math.isqrt(n - 1) + 1
    blocks = -(-n // length)
    pad = blocks * length - n  # identity clamps: clip(z, -inf, +inf) = z

    def columns(a, fill):
        a = np.concatenate([a, np.full((rows, pad), fill)], axis=1) if pad else a
        return np.ascontiguousarray(a.reshape(rows, blocks, length).transpose(2, 0, 1))

    lo3, hi3 = columns(lo, -np.inf), columns(hi, np.inf)
    block_lo, block_hi = lo3[0].copy(), hi3[0].copy()
    for j in range(1, length):
        _clamp_step(lo3[j], hi3[j], block_lo)
        _clamp_step(lo3[j], hi3[j], block_hi)
    z = _entry_states(block_lo, block_hi, z0)
    out3 = np.empty_like(lo3)
    for j in range(length):
        _clamp_step(lo3[j], hi3[j], z)
        out3[j] = z
    return out3.transpose(1, 2, 0).reshape(rows, blocks * length)[:, :n]


def _play_bank(u: np.ndarray, r: np.ndarray, z0: np.ndarray, weights: np.ndarray | None = None):
    """Plays of thresholds ``r`` (rows) on ``u`` from states ``z0``, by the blocked scan.

    Returns ``(z, last)`` with ``z`` the ``(len(r), len(u))`` play outputs, or, if ``weights`` is
    given, ``(weights @ z, last)`` without storing ``z``; ``last`` is each play's last output.
    ``u`` must be non-empty.
    """
    rows, n = r.size, u.size
    blocks, length = _block_layout(n, rows)
    pad = blocks * length - n  # repeating the last drive leaves every play where it was
    u_pad = np.concatenate([u, np.full(pad, u[-1])]) if pad else u
    cols = np.ascontiguousarray(u_pad.reshape(blocks, length).T)  # row j: j-th sample of each block
    rc = r[:, None]
    a, b = np.empty((rows, blocks)), np.empty((rows, blocks))

    def bounds(j):
        np.subtract(cols[j], rc, out=a)
        np.add(cols[j], rc, out=b)

    # 1. each block's composite clamp: -inf and +inf pushed through its clamps
    bounds(0)
    block_lo, block_hi = a.copy(), b.copy()
    for j in range(1, length):
        bounds(j)
        _clamp_step(a, b, block_lo)
        _clamp_step(a, b, block_hi)
    # 2. the state entering each block
    z = _entry_states(block_lo, block_hi, z0)
    # 3. every block replayed from its entry state
    if weights is None:
        out = np.empty((length, rows, blocks))
        for j in range(length):
            bounds(j)
            _clamp_step(a, b, z)
            out[j] = z
        result = out.transpose(1, 2, 0).reshape(rows, blocks * length)[:, :n]
    else:
        out = np.empty((length, blocks))
        for j in range(length):
            bounds(j)
            _clamp_step(a, b, z)
            np.dot(weights, z, out=out[j])
        result = out.T.reshape(-1)[:n]
    return result, z[:, -1].copy()


def play(u, threshold_v, z0=0.0) -> np.ndarray:
    """The play (backlash) operator on a sampled drive.

    ``z_k = max(u_k - r, min(u_k + r, z_{k-1}))`` with ``r = threshold_v`` and ``z_{-1} = z0``;
    for ``r = 0`` the identity. Computed by the exact blocked scan of clamps described in the module docstring
    (bit-for-bit the per-sample loop, with no Python loop over samples).

    Parameters
    ----------
    u : array_like
        Drive, one value per tick (V), 1-D and finite.
    threshold_v : float
        Threshold r (half the backlash width, V), finite and >= 0.
    z0 : float
        Output before the first sample (V).

    Returns
    -------
    numpy.ndarray
        The play output ``z`` (V), same length as ``u``.
    """
    u = _signal("play u", u)
    threshold_v = require_range("play threshold_v", threshold_v, 0, None, "V")
    z0 = require_finite("play z0", z0, "V")
    if u.size == 0 or threshold_v == 0:
        return u.copy()
    z, _ = _play_bank(u, np.array([threshold_v]), np.array([z0]))
    return z[0]


# -- Prandtl-Ishlinskii hysteresis -------------------------------------------------------------
class PrandtlIshlinskii:
    """Prandtl-Ishlinskii hysteresis: ``y = sum_i w_i play(u, r_i)``.

    ``r_0 = 0``, so ``w_0 u`` is the linear part; the other plays add the hysteresis. With all
    partial sums ``w_0 + ... + w_j`` positive the operator is strictly increasing along every
    monotone input and has an exact inverse (:meth:`inverse`); negative weights beyond ``w_0``
    are allowed (an inverse operator has them).

    Parameters
    ----------
    thresholds_v : array_like
        Play thresholds ``r_i`` (V): ``r_0 = 0``, strictly increasing, finite.
    weights : array_like
        Play weights ``w_i`` (volts-equivalent per volt), one per threshold, finite, with
        ``w_0 > 0`` and every partial sum ``w_0 + ... + w_j > 0``.

    Notes
    -----
    The state of the operator is the vector of the plays' last outputs (V), threshold order
    (the ``r = 0`` entry is the last drive); all-zero is the demagnetised (virgin) actuator.
    """

    def __init__(self, thresholds_v, weights):
        r = require_vector("PI thresholds_v", thresholds_v)
        require(r[0] == 0, f"PI thresholds_v[0] must be 0 V (the linear part), got {r[0]}")
        require(
            r.size == 1 or bool(np.all(np.diff(r) > 0)),
            f"PI thresholds_v must be >= 0 V and strictly increasing, got {r.tolist()}",
        )
        w = require_vector("PI weights", weights)
        require(w.size == r.size, f"PI weights must have {r.size} values (one per threshold), got {w.size}")
        require_range("PI weights[0] (the linear part)", w[0], 0, None, low_open=True)
        sums = np.cumsum(w)
        j = int(np.argmax(sums <= 0))  # the first partial sum <= 0 (0 when there is none)
        require(
            not np.any(sums <= 0),
            f"PI weights: every partial sum w_0 + ... + w_j must be > 0 (invertibility), "
            f"got {sums[j]} at j = {j} (weights {w.tolist()})",
        )
        self._r, self._w = r, w
        self._r.setflags(write=False)
        self._w.setflags(write=False)

    def __repr__(self) -> str:
        return f"PrandtlIshlinskii(thresholds_v={self._r.tolist()}, weights={self._w.tolist()})"

    @property
    def thresholds_v(self) -> np.ndarray:
        """Play thresholds ``r_i`` (V), read-only, ``r_0 = 0``."""
        return self._r

    @property
    def weights(self) -> np.ndarray:
        """Play weights ``w_i``, read-only; ``w_0`` is the linear part."""
        return self._w

    @property
    def n(self) -> int:
        """Number of plays, the linear one included."""
        return int(self._r.size)

    def zero_state(self) -> np.ndarray:
        """The virgin state: every play output at 0 V (what ``state=None`` means).

        Returns
        -------
        numpy.ndarray
            ``(n,)`` zeros (V).
        """
        return np.zeros(self.n)

    def _state(self, state) -> np.ndarray:
        if state is None:
            return self.zero_state()
        return require_vector("PI state", state, size=self.n).copy()

    def apply(self, u, state=None) -> tuple[np.ndarray, np.ndarray]:
        """Run the drive ``u`` through the operator.

        Processing a long sequence block by block, passing each call's returned state to the
        next, gives the one-call result (the plays exactly; ``y`` to rounding of the weighted
        sum). Cost: ~11 vectorised array operations per sample and threshold, whatever the
        number of reversals.

        Parameters
        ----------
        u : array_like
            Drive, one value per tick (V), 1-D and finite.
        state : array_like or None
            Each play's output before the first sample (V), ``(n,)``, threshold order, as
            returned by a previous call; ``None`` for the virgin state (all zero).

        Returns
        -------
        y : numpy.ndarray
            Output (volts-equivalent), same length as ``u``.
        state : numpy.ndarray
            Each play's last output (V), to continue with the next block.
        """
        u = _signal("PI u", u)
        z0 = self._state(state)
        if u.size == 0:
            return u.copy(), z0
        y = self._w[0] * u
        state_out = z0.copy()
        state_out[0] = u[-1]
        if self.n > 1:
            # a play whose band [u - r, u + r] always holds its state never moves: it adds w z0 and
            # costs nothing (a scan over 12 % of the range moves only the few smallest thresholds)
            r, z, w = self._r[1:], z0[1:], self._w[1:]
            moves = ~((u.max() - r <= z) & (z <= u.min() + r))
            y += float(np.dot(w[~moves], z[~moves]))
            if moves.any():
                hyst, state_out[1:][moves] = _play_bank(u, r[moves], z[moves], w[moves])
                y += hyst
        return y, state_out

    def inverse(self) -> PrandtlIshlinskii:
        """The exact inverse operator, again Prandtl-Ishlinskii (Krejčí & Kuhnen 2001).

        With ``S_j = w_0 + ... + w_j``: thresholds ``r'_j = sum_{i<=j} w_i (r_j - r_i)``, weights
        ``w'_0 = 1 / w_0``, ``w'_j = -w_j / (S_{j-1} S_j)``. Why: along a monotone input from
        the virgin state the operator is its loading curve ``phi(s) = sum_i w_i max(s - r_i, 0)``
        (slope ``S_j`` on ``[r_j, r_j+1]``), and a PI operator is fixed by its loading curve; the
        inverse is the PI operator whose loading curve is ``phi^-1``, with breakpoints
        ``r'_j = phi(r_j)`` and slopes ``1 / S_j``, i.e. ``w'_j = 1/S_j - 1/S_{j-1}``.
        ``inverse().apply(apply(u)[0])[0] == u`` (to rounding) from the virgin states; for
        other states map them with :meth:`inverse_state`. ``inverse().inverse()`` is this
        operator again.

        Returns
        -------
        PrandtlIshlinskii
            The inverse: input volts-equivalent, output volts.
        """
        r, w = self._r, self._w
        sums = np.cumsum(w)
        # r'_j - r'_{j-1} = S_{j-1} (r_j - r_{j-1}) > 0: summed as such, the thresholds stay increasing
        r_inv = np.concatenate([[0.0], np.cumsum(sums[:-1] * np.diff(r))])
        w_inv = np.empty_like(w)
        w_inv[0] = 1.0 / w[0]
        w_inv[1:] = -w[1:] / (sums[:-1] * sums[1:])
        return PrandtlIshlinskii(r_inv, w_inv)

    def inverse_state(self, state) -> np.ndarray:
        """The state of :meth:`inverse` that continues inverting from this operator's ``state``.

        ``q_j = S_j z_j + sum_{i>j} w_i z_i`` (``S_j = w_0 + ... + w_j``, ``z`` the plays' outputs):
        the inverse's play of threshold ``r'_j`` follows exactly this combination of the forward
        plays (Krejčí & Kuhnen 2001). The virgin state maps to the virgin state.

        Parameters
        ----------
        state : array_like
            A state of this operator (V), ``(n,)``.

        Returns
        -------
        numpy.ndarray
            The inverse operator's state (volts-equivalent), ``(n,)``.
        """
        z = self._state(state)
        wz = self._w * z
        tail = np.concatenate([np.cumsum(wz[::-1])[::-1][1:], [0.0]])  # sum_{i>j} w_i z_i
        return np.cumsum(self._w) * z + tail

    @staticmethod
    def max_loop_width_percent(n: int = 10) -> float:
        """Largest loop width :meth:`from_loop_width` can build with ``n`` plays (``w_0 > 0``).

        Parameters
        ----------
        n : int
            Number of plays, the linear one included (>= 2).

        Returns
        -------
        float
            The bound (%, exclusive).
        """
        n = require_count("PI n", n, minimum=2)
        return 100.0 * _width_per_weight(n) * 2.0 / (n - 1)

    @staticmethod
    def uniform_loop_width_percent(weight: float, n: int = 10) -> float:
        """Major-loop width (%) of the :meth:`from_loop_width` operator whose plays all weigh ``weight``.

        The inverse of :meth:`from_loop_width`'s ``c = W / g``: ``W = 100 c g``, with
        ``g = sum_i min(i, n - i) / n`` (that method's notes).

        Parameters
        ----------
        weight : float
            The common weight ``c`` of the plays beyond the linear one (>= 0).
        n : int
            Number of plays, the linear one included (>= 2).

        Returns
        -------
        float
            The width (%).
        """
        n = require_count("PI n", n, minimum=2)
        return 100.0 * float(weight) * _width_per_weight(n)

    @classmethod
    def from_loop_width(cls, width_percent, full_range_v, n=10) -> PrandtlIshlinskii:
        """A PI operator with the requested major-loop width and unit gain over the full range.

        Thresholds ``r_i = i A / n``, ``i = 0 .. n-1``, ``A = full_range_v / 2`` (equally spaced
        over ``[0, A)``: a play of threshold ``>= A`` would never move under a full-range drive).
        Weights: ``w_0`` linear and one equal weight ``c`` for every other play, i.e. a uniform
        density of plays over the threshold. This is the discrete form of a uniform Preisach
        density near the diagonal, Rayleigh's law: a small loop of amplitude ``a`` has a gap
        ``~ c a^2`` on a travel ``~ 2 w_0 a``, so its width in % grows in proportion to the
        excursion, and minor loops are nested inside the major one. (With ``n`` plays the
        resolution is ``A / n``: loops of amplitude below ``r_1`` have no hysteresis.)

        Under the symmetric triangle ``+-A`` the play ``r`` has branches ``max(r - A, u - r)``
        and ``min(A - r, u + r)``, a gap ``min(2 r, 2 (A - r), A - |u|)`` that is largest at
        ``u = 0``. Hence, with ``g = sum_i min(i, n - i) / n``:

        - loop width ``W = G / (2 A) = c g`` (``G`` the gap at ``u = 0``), so ``c = W / g``;
        - output travel ``2 A sum_i w_i (1 - r_i / A) = 2 A``, so ``w_0 = 1 - c (n - 1) / 2``.

        For ``n = 10``, 10 %: ``c = 0.04``, ``w_0 = 0.82``; measured with
        :func:`loop_width_percent`, the major loop is 10.0 % wide and a 12 %-excursion minor
        loop (drive peak-to-peak 12 % of the full range) 0.81 %.

        Parameters
        ----------
        width_percent : float
            Major-loop width (%): the largest gap between the branches at equal drive, in % of
            the loop's output peak-to-peak, for a triangle of peak-to-peak ``full_range_v``.
            ``0 <= width_percent <`` :meth:`max_loop_width_percent` (55.6 % for ``n = 10``).
        full_range_v : float
            The drive's full range, peak-to-peak (V), > 0.
        n : int
            Number of plays, the linear one included (>= 2).

        Returns
        -------
        PrandtlIshlinskii
            The operator; its major loop spans the input's peak-to-peak (static gain 1).
        """
        n = require_count("PI n", n, minimum=2)
        full = require_finite_positive("PI full_range_v", full_range_v, "V")
        top = cls.max_loop_width_percent(n)
        width = require_range(
            "PI width_percent", width_percent, 0, top, "%", high_open=True, note=f" for n = {n} plays", fmt=".4g"
        )
        c = width / 100.0 / _width_per_weight(n)
        weights = np.full(n, c)
        weights[0] = 1.0 - c * (n - 1) / 2.0
        return cls(np.arange(n) * (full / 2.0) / n, weights)


def _width_per_weight(n: int) -> float:
    """``g = sum_{i=1}^{n-1} min(i, n - i) / n``: major-loop width per unit play weight."""
    i = np.arange(1, n)
    return float(np.minimum(i, n - i).sum() / n)


def loop_width_percent(u, y) -> float:
    """Loop width of one drive cycle: largest branch gap at equal drive, % of output travel.

    The cycle is cut at its lowest drive and at its highest: the ascending branch runs from
    the lowest to the highest, the descending one back (closing on the first sample). Each
    branch is ordered by drive value and interpolated linearly; the gap is evaluated at every
    drive value either branch was sampled at inside their common drive range, which is the
    exact largest gap between the two piecewise-linear branches.

    Parameters
    ----------
    u : array_like
        Drive over exactly one period of a periodic drive (V), 1-D, finite, not constant.
    y : array_like
        Output over the same samples (volts-equivalent), not constant.

    Returns
    -------
    float
        ``100 max |y_desc(u) - y_asc(u)| / (max y - min y)`` (%).
    """
    u = _signal("loop u", u)
    y = _signal("loop y", y)
    require(u.size == y.size and u.size >= 4, f"loop u and y must have the same length >= 4, got {u.size} and {y.size}")
    require(np.ptp(u) > 0, "loop u must vary over the cycle (its peak-to-peak is 0 V)")
    travel = float(np.ptp(y))
    require(travel > 0, "loop y must vary over the cycle (its peak-to-peak is 0)")
    start = int(np.argmin(u))
    u, y = np.roll(u, -start), np.roll(y, -start)
    top = int(np.argmax(u))
    up_u, up_y = _branch(u[: top + 1], y[: top + 1])
    down_u, down_y = _branch(np.append(u[top:], u[0]), np.append(y[top:], y[0]))
    lo, hi = max(up_u[0], down_u[0]), min(up_u[-1], down_u[-1])
    grid = np.concatenate([up_u, down_u])
    grid = grid[(grid >= lo) & (grid <= hi)]
    gap = np.abs(np.interp(grid, down_u, down_y) - np.interp(grid, up_u, up_y))
    return 100.0 * float(gap.max()) / travel


def _branch(u: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One branch ordered by increasing drive (stable, so a monotone branch keeps its order)."""
    order = np.argsort(u, kind="stable")
    return u[order], y[order]


# -- creep --------------------------------------------------------------------------------------
#: lifted block length of :meth:`Creep.apply` (of 32, 64, 128 and 256 ticks tried on a 1 M-tick
#: drive, the fastest; the result does not depend on it)
CREEP_BLOCK_TICKS = 64


@dataclass(frozen=True)
class _StateSpace:
    """A discrete system's matrices, as :func:`twin.model.lti.simulate` reads them."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


class Creep:
    """Logarithmic creep as a linear operator: a bank of first-order elements.

    After a drive step of height ``x0`` at ``t = 0`` the output is
    ``x0 (1 + gamma log10(t / t0))`` (piezo creep, e.g. Jung & Gweon, *Rev. Sci. Instrum.*
    71, 2000), within ``CREEP_LAW_TOLERANCE * gamma * x0`` for ``3 t0 <= t <= t_max / 3``.

    The operator is ``y = u + sum_k g_k x_k`` with ``tau_k dx_k/dt = u - x_k``. A continuum of
    elements with density ``rho`` per unit ``ln tau`` has the step response slope
    ``dy/d ln t = rho`` wherever ``t`` is well inside the covered ``tau`` range; the law needs
    ``gamma / ln 10`` per unit ``ln t``, so an element standing for ``Delta`` decades of
    ``tau`` gets ``g_k = (gamma / ln 10) Delta ln tau = gamma Delta``. The continuum's step
    response is ``rho (ln(t / tau_lo) + euler_gamma)``: the bank starts at
    ``tau_lo = t0 e^euler_gamma`` so that the offset vanishes, and runs to ``3 t_max`` so that
    the missing slow elements cost little at ``t_max / 3``. It is cut into
    ``ceil(per_decade * decades)`` equal bands in ``log tau``, one element at each band's
    geometric centre. The static gain is ``1 + sum_k g_k`` (the creep never ends in the law;
    the bank settles after ``~3 t_max``).

    Parameters
    ----------
    gamma_per_decade : float
        Creep coefficient ``gamma``: relative growth per decade of time, in [0, 0.1].
    t0_s : float
        Reference time ``t0`` of the law (s), > 0: where the log term is zero.
    t_max_s : float
        Longest time the law has to hold to (s), >= 10 ``t0_s``.
    per_decade : int
        Elements per decade of time constants (1 to 10).
    """

    def __init__(self, gamma_per_decade, t0_s, t_max_s, per_decade=2):
        gamma = require_range("creep gamma_per_decade", gamma_per_decade, 0, GAMMA_MAX)
        t0 = require_finite_positive("creep t0_s", t0_s, "s")
        t_max = require_finite("creep t_max_s", t_max_s, "s")
        require(t_max >= 10 * t0, f"creep t_max_s must be >= 10 t0_s = {10 * t0} s, got {t_max}")
        per_decade = require_count("creep per_decade", per_decade, minimum=1)
        require(per_decade <= 10, f"creep per_decade must be in [1, 10], got {per_decade}")
        lo = math.log10(t0) + _EULER_GAMMA / math.log(10)
        hi = math.log10(3 * t_max)
        count = math.ceil(per_decade * (hi - lo) - 1e-9)
        band = (hi - lo) / count
        self._gamma, self._t0, self._t_max, self._per_decade = gamma, t0, t_max, per_decade
        self._tau = 10.0 ** (lo + band * (np.arange(count) + 0.5))
        self._g = np.full(count, gamma * band)
        self._tau.setflags(write=False)
        self._g.setflags(write=False)

    def __repr__(self) -> str:
        return (
            f"Creep(gamma_per_decade={self._gamma}, t0_s={self._t0}, t_max_s={self._t_max}, "
            f"per_decade={self._per_decade})"
        )

    @property
    def gamma_per_decade(self) -> float:
        """Creep coefficient ``gamma`` (per decade of time)."""
        return self._gamma

    @property
    def t0_s(self) -> float:
        """Reference time of the law (s)."""
        return self._t0

    @property
    def time_constants_s(self) -> np.ndarray:
        """The elements' time constants ``tau_k`` (s), increasing, read-only."""
        return self._tau

    @property
    def gains(self) -> np.ndarray:
        """The elements' gains ``g_k`` (dimensionless), read-only."""
        return self._g

    @property
    def static_gain(self) -> float:
        """DC gain of the operator, ``1 + sum_k g_k``."""
        return 1.0 + float(self._g.sum())

    def log_law(self, t_s) -> np.ndarray:
        """The law the bank approximates: ``1 + gamma log10(t / t0)`` (unit step).

        Parameters
        ----------
        t_s : array_like
            Times after the step (s), > 0.

        Returns
        -------
        numpy.ndarray
            The law's output (volts-equivalent per volt of step).
        """
        t = np.asarray(t_s, dtype=np.float64)
        lowest = np.min(t) if t.size else np.inf
        require(bool(np.all(t > 0)), f"creep log_law t_s must be > 0 s, got a minimum of {lowest} s")
        return 1.0 + self._gamma * np.log10(t / self._t0)

    def step_response(self, t_s) -> np.ndarray:
        """Response to a unit drive step at ``t = 0``: ``1 + sum_k g_k (1 - exp(-t / tau_k))``.

        Parameters
        ----------
        t_s : array_like
            Times (s); 0 before the step (``t < 0``).

        Returns
        -------
        numpy.ndarray
            Output (volts-equivalent per volt), shape of ``t_s``.
        """
        t = np.asarray(t_s, dtype=np.float64)
        tt = np.maximum(t, 0.0)
        y = np.ones_like(tt)
        for g, tau in zip(self._g, self._tau):
            y -= g * np.expm1(-tt / tau)
        return np.where(t >= 0, y, 0.0)

    def _discrete(self, dt_s) -> tuple[np.ndarray, np.ndarray]:
        dt = require_finite_positive("creep dt_s", dt_s, "s")
        b = -np.expm1(-dt / self._tau)  # 1 - exp(-dt / tau), accurate for dt << tau
        return 1.0 - b, b

    def state_space(self, dt_s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Exact zero-order-hold discretisation of the bank for one axis.

        ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]``: the state ``x_i`` is the
        output of the ``i``-th first-order element (V, the drive low-passed with
        ``tau_i``, time constant order), the same vector :meth:`apply` returns as its state;
        ``A = diag(exp(-dt / tau))``, ``B = 1 - exp(-dt / tau)``, ``C = gains``, ``D = 1``.

        Parameters
        ----------
        dt_s : float
            Sample time (s), > 0.

        Returns
        -------
        A, B, C, D : numpy.ndarray
            Shapes ``(K, K)``, ``(K, 1)``, ``(1, K)``, ``(1, 1)``, ``K`` the element count.
        """
        a, b = self._discrete(dt_s)
        return np.diag(a), b[:, None], self._g[None, :].copy(), np.ones((1, 1))

    def zero_state(self) -> np.ndarray:
        """Every element at 0 V (the actuator rested at 0 V; what ``state=None`` means).

        Returns
        -------
        numpy.ndarray
            ``(K,)`` zeros (V).
        """
        return np.zeros(self._tau.size)

    def apply(self, u, dt_s, state=None) -> tuple[np.ndarray, np.ndarray]:
        """Run the drive ``u`` (held over each tick) through the creep operator.

        The bank's exact (ZOH) state space (:meth:`state_space`) is simulated by
        :func:`twin.model.lti.simulate` (lifted blocks: a few matrix products over the run instead
        of a recursion per sample); the output at tick ``k`` depends on the drive up to ``k``
        through the feedthrough and up to ``k-1`` through the elements. A unit step sampled at
        ``dt`` gives :meth:`step_response` at ``k dt`` (to rounding). Block-wise calls passing the
        state on give the one-call result (to rounding).

        Parameters
        ----------
        u : array_like
            Drive, one value per tick (V), 1-D and finite.
        dt_s : float
            Sample time (s), > 0.
        state : array_like or None
            The elements' outputs at the first tick (V), ``(K,)`` (see :meth:`state_space`);
            ``None`` for :meth:`zero_state`.

        Returns
        -------
        y : numpy.ndarray
            Output (volts-equivalent), same length as ``u``.
        state : numpy.ndarray
            The elements' outputs at the tick after the last one (V).
        """
        from twin.model.lti import simulate

        u = _signal("creep u", u)
        A, B, C, D = self.state_space(dt_s)
        x0 = self.zero_state() if state is None else require_vector("creep state", state, size=self._tau.size)
        if u.size == 0:
            return u.copy(), x0.copy()
        y, out = simulate(_StateSpace(A, B, C, D), u[:, None], x0, block=CREEP_BLOCK_TICKS)
        return y[:, 0], out
