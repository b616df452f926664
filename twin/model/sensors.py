"""The capacitive position-sensor chain as the controller sees it.

Per axis, at the controller rate fs: true position p_k (µm) -> first-order low-pass of
bandwidth ``sensor.bandwidth_hz`` (discretised exactly for a piecewise-linear input, i.e.
first-order hold between ticks) -> computation/IO delay ``io_delay_us`` (whole samples
plus a linearly interpolated fraction) -> optional white noise (nm rms, seeded).

Together with the zero-order hold of the controller output (T/2), this chain is the
delay that the paper's identified models encode with their non-minimum-phase zeros.
"""

from __future__ import annotations

import math

import numpy as np

from twin.core.lazy import lazy_import
from twin.core.parameters import StageConfig

signal = lazy_import("scipy.signal")  # imported at first use (twin.core.lazy)


def _lowpass_foh(bandwidth_hz: float, fs_hz: float):
    """Exact FOH discretisation of a/(s + a), a = 2 pi bandwidth: returns (b, a) of H(z)."""
    a = 2 * math.pi * bandwidth_hz
    num, den, _ = signal.cont2discrete(([a], [1.0, a]), 1.0 / fs_hz, method="foh")
    b = np.atleast_1d(np.squeeze(num)).astype(float)
    return b, np.asarray(den, dtype=float)


class SensorChain:
    """Two-axis sensor chain with explicit state (streaming or block use).

    Parameters
    ----------
    config : StageConfig
        Uses ``sensor.*``, ``scanner.{x,y}.io_delay_us`` and ``physics.fs_hz``.
    """

    def __init__(self, config: StageConfig):
        self.config = config
        fs = config.physics.fs_hz
        self.fs_hz = fs
        self.b, self.a = _lowpass_foh(config.sensor.bandwidth_hz, fs)
        d = np.array([config.scanner.x.io_delay_us, config.scanner.y.io_delay_us]) * 1e-6 * fs
        self.delay_samples = d
        self.n_whole = np.floor(d).astype(int)
        self.frac = d - self.n_whole
        self.depth = int(self.n_whole.max()) + 2
        self.noise_um = config.sensor.noise_nm_rms * 1e-3
        self.rng = np.random.default_rng(config.sensor.seed)
        self.reset(np.zeros(2))

    def reset(self, position_um) -> np.ndarray:
        """Steady state at ``position_um`` (2,); returns the first reading.

        Also restarts the noise generator from ``sensor.seed``.

        Parameters
        ----------
        position_um : array_like, shape (2,)
            True position (µm) the chain has been at forever.
        """
        p = np.asarray(position_um, dtype=float).reshape(2)
        if len(self.b) != 2 or len(self.a) != 2:
            raise ValueError("the sensor low-pass must be first order")
        self._b0, self._b1 = float(self.b[0]), float(self.b[1])
        self._a1 = float(self.a[1])
        # transposed direct form II state at steady state y = p: s = (b1 - a1) p
        self._s = [(self._b1 - self._a1) * float(p[i]) for i in range(2)]
        self._ring = [[float(p[i])] * self.depth for i in range(2)]  # circular buffers
        self._head = 0  # index of the most recent filtered sample
        self._n0 = [int(v) for v in self.n_whole]
        self._f = [float(v) for v in self.frac]
        self.rng = np.random.default_rng(self.config.sensor.seed)
        return self._read()

    def _read(self) -> np.ndarray:
        d = self.depth
        out = np.empty(2)
        for i in range(2):
            ring = self._ring[i]
            k0 = (self._head - self._n0[i]) % d
            k1 = (k0 - 1) % d
            out[i] = (1.0 - self._f[i]) * ring[k0] + self._f[i] * ring[k1]
        if self.noise_um > 0:
            out += self.rng.normal(0.0, self.noise_um, 2)
        return out

    def update(self, position_um) -> np.ndarray:
        """Feed the true position at the new tick; return what the controller reads now.

        Parameters
        ----------
        position_um : array_like, shape (2,)
            True position at the new tick (µm).
        """
        self._head = (self._head + 1) % self.depth
        b0, b1, a1 = self._b0, self._b1, self._a1
        for i in range(2):
            p = float(position_um[i])
            y = b0 * p + self._s[i]
            self._s[i] = b1 * p - a1 * y
            self._ring[i][self._head] = y
        return self._read()

    def block(self, positions_um: np.ndarray, initial_um=None) -> np.ndarray:
        """Readings for a whole block of true positions (n, 2) from steady state at
        ``initial_um`` (default: the first position). Equivalent to reset + update loop,
        where reading k corresponds to position k.

        Does not change the chain's streaming state; the noise restarts from ``sensor.seed``.

        Parameters
        ----------
        positions_um : array_like, shape (n, 2)
            True position at each tick (µm).
        initial_um : array_like, shape (2,), optional
            Position (µm) of the steady state before the block; default ``positions_um[0]``.
        """
        p = np.asarray(positions_um, dtype=float)
        p0 = p[0] if initial_um is None else np.asarray(initial_um, dtype=float)
        zi = signal.lfilter_zi(self.b, self.a)
        filt = np.empty_like(p)
        for i in range(2):
            filt[:, i], _ = signal.lfilter(self.b, self.a, p[:, i], zi=zi * p0[i])
        out = np.empty_like(p)
        n = len(p)
        for i in range(2):
            padded = np.concatenate([np.full(self.depth, p0[i]), filt[:, i]])
            j = self.depth - int(self.n_whole[i])  # reading k = filtered sample k - n0 (and one older)
            f = self.frac[i]
            out[:, i] = (1 - f) * padded[j : j + n] + f * padded[j - 1 : j - 1 + n]
        if self.noise_um > 0:
            rng = np.random.default_rng(self.config.sensor.seed)
            out += rng.normal(0.0, self.noise_um, out.shape)
        return out


def deflection_reading_nm(deflection_nm: np.ndarray, config: StageConfig, stream: int = 1) -> np.ndarray:
    """The optical-lever deflection signal (nm): the lever deflection plus white noise of
    ``sensor.deflection_noise_nm_rms`` (seeded by ``sensor.seed``; ``stream`` separates
    independent records). Noise-free when the rms is 0.

    Parameters
    ----------
    deflection_nm : array_like
        The lever deflection (nm), any shape.
    config : StageConfig
        Uses ``sensor.deflection_noise_nm_rms`` and ``sensor.seed``.
    stream : int
        Noise stream: records with different streams get independent noise.
    """
    d = np.asarray(deflection_nm, dtype=np.float64)
    rms = config.sensor.deflection_noise_nm_rms
    if rms <= 0:
        return d
    rng = np.random.default_rng([config.sensor.seed, stream])
    return d + rng.normal(0.0, rms, d.shape)
