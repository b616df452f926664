"""Hysteresis compensation of an open-loop (feed-forward) drive: the paper's remedy.

Sec. VI of the paper proposes pre-distorting the single-tone CAV inputs so that a voltage
drive's hysteresis cancels. Here the pre-distortion is the exact inverse of the tube's own
Prandtl-Ishlinskii operator (:meth:`twin.model.piezo.PrandtlIshlinskii.inverse`, Krejčí &
Kuhnen, IEE Proc. Control Theory Appl. 148(3), 2001): the feed-forward voltage ``u_ff`` of the
command is replaced by ``u`` with ``H(u) = u_ff`` from the rest state at t = 0, so that the
actuator strains as the linear tube would under ``u_ff``. It uses the twin's own operator, as a
compensator identified on the instrument would (``scenarios/calibrate.py`` learns one from a
record); creep is not compensated (it is slow, and the paper waited it out).
"""

from __future__ import annotations

import numpy as np

from twin.core.errors import ConfigError


def amplifier_limit_v(config) -> float:
    """The x/y amplifier's limit (V): the drive that reaches the edge of the scanner's range,
    ``scanner.range_um / 2 / |gain|`` (±50 V for the paper's 100 µm tube at 1 µm/V).

    Parameters
    ----------
    config : StageConfig
        The stage configuration.
    """
    sc = config.scanner
    return sc.range_um / 2 / max(abs(sc.x.gain_um_per_v), abs(sc.y.gain_um_per_v))


def compensate_hysteresis(cmd_um: np.ndarray, config, loop, u0_v) -> tuple[np.ndarray, dict]:
    """The open-loop command whose feed-forward voltage cancels the tube's hysteresis.

    Parameters
    ----------
    cmd_um : ndarray, shape (n, 2)
        The command (µm); the open loop drives ``u_ff = feedforward_v_per_um * cmd``.
    config : StageConfig
        With ``scanner.hysteresis`` on (the operator to invert: :class:`twin.model.drive.DriveChain`).
    loop : LoopConfig
        The open loop's feed-forward gains (``x.feedforward_v_per_um``, ``y.feedforward_v_per_um``).
    u0_v : array_like, shape (2,)
        The rest voltage before t = 0 (V).

    Returns
    -------
    cmd_um : ndarray, shape (n, 2)
        The pre-distorted command (µm).
    info : dict
        ``peak_v`` (the compensated drive's peak) and ``limit_v``.

    Raises
    ------
    ConfigError
        Without hysteresis to compensate, or when the compensated drive would exceed the
        amplifier's limit (:func:`amplifier_limit_v`).
    """
    from twin.model.drive import DriveChain

    chain = DriveChain.from_config(config, config.physics.fs_hz)
    if chain.hysteresis is None:
        raise ConfigError("imaging.compensation = hysteresis needs the tube's hysteresis: --set scanner.hysteresis=on")
    ff = np.array([loop.x.feedforward_v_per_um, loop.y.feedforward_v_per_um])
    u_ff = np.asarray(cmd_um, dtype=np.float64) * ff
    h, inv = chain.hysteresis, chain.hysteresis.inverse()
    u = np.empty_like(u_ff)
    for axis in range(2):
        y0, state = h.apply(np.array([0.0, float(u0_v[axis])]))  # the rest state: a ramp from 0 V
        target = u_ff[:, axis] - u0_v[axis] + y0[-1]  # v = u0 + H(u) - H(u0) = u_ff
        u[:, axis] = inv.apply(target, h.inverse_state(state))[0]
    limit = amplifier_limit_v(config)
    peak = float(np.max(np.abs(u)))
    if peak > limit:
        raise ConfigError(
            f"the hysteresis compensation would drive {peak:.3g} V, beyond the amplifier's limit "
            f"±{limit:g} V (scanner.range_um / 2 / gain): scan a smaller radius"
        )
    return u / ff, {"compensation": "hysteresis", "peak_v": peak, "limit_v": limit}
