"""The fast tier's second pass: lever + tip-sample contact re-stepped in MuJoCo.

The fast tier runs the closed loop on the scanner-only model at the controller rate
(cheap), then replays the recorded drive voltages through the full MJCF stage (scanner,
grating, lever, contact at 1 µs) in C with ``mujoco.rollout`` — open loop, no Python per
step. The tube does not feel nN tip forces, so the replayed scanner follows the recorded
motion (to the sub-nm difference between RK4 at 50 µs and implicitfast at 1 µs, which the
tests measure); the lever and the contact see the real scanner velocity because the
sample moves through its joints (toolchain.md: not a mocap body).

Because the run is open loop, it can be cut into time slices that start from a recorded
scanner state; the lever's memory (~1/(zeta w0) ~ 1.2 ms in free flight, far less in
contact) sets the warm-up overlap. :func:`lever_pass` takes the state at the start of
the replayed segment, so slicing is a loop (or a pool) over segments.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import rollout

from .errors import ConfigError, SimulationError
from .parameters import StageConfig
from .stage import Stage


@dataclass
class LeverPassResult:
    """Samples of the lever pass at ``sample_hz``.

    Attributes
    ----------
    t_s : (m,) sample times (s) from the start of the replayed segment
    true_um : (m, 2) scanner displacement (µm)
    deflection_nm : (m,) lever deflection (nm)
    sample_hz : acquisition rate (Hz)
    complete : False when the pass stopped on a MuJoCo problem
    """

    t_s: np.ndarray
    true_um: np.ndarray
    deflection_nm: np.ndarray
    sample_hz: float
    complete: bool = True
    message: str = ""


def lever_pass(config: StageConfig, u_v: np.ndarray, start_xy_um=(0.0, 0.0), start_vel_um_s=(0.0, 0.0),
               sample_hz: float | None = None, block_ticks: int = 2000, progress=None,
               stage: Stage | None = None) -> LeverPassResult:
    """Replay drive voltages ``u_v`` (n, 2), one row per controller tick, through the full stage.

    Parameters
    ----------
    config : StageConfig
        The same configuration the scanner pass used.
    u_v : (n, 2) array
        Voltages held from tick k to k+1 (what the controller sent).
    start_xy_um, start_vel_um_s : (2,)
        Scanner displacement (µm) and velocity (µm/s) at the first tick. The lever starts
        resting on the surface there.
    sample_hz : float, optional
        Acquisition rate (default the controller rate); must divide 1 MHz.
    stage : Stage, optional
        A ``full``-tier stage to reuse (saves compiling the model).
    """
    u = np.asarray(u_v, dtype=float)
    if u.ndim != 2 or u.shape[1] != 2 or len(u) < 1 or not np.all(np.isfinite(u)):
        raise ConfigError(f"u_v must be a finite (n, 2) array with n >= 1, got shape {u.shape}")
    st = stage if stage is not None else Stage(config, tier="full")
    if st.tier != "full":
        raise ConfigError("lever_pass needs a full-tier stage")
    st.set_acquisition(sample_hz)
    st.reset(start_xy_um)
    m, d = st.model, st.data
    d.qvel[st.dadr["x"]] = start_vel_um_s[0] * 1e-3  # µm/s -> µm/ms
    d.qvel[st.dadr["y"]] = start_vel_um_s[1] * 1e-3
    mujoco.mj_forward(m, d)
    ns = st.substeps
    every = st.acq_steps
    spec = st.state_spec
    state = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, state, spec)
    qx, qy, ql = 1 + st.qadr["x"], 1 + st.qadr["y"], 1 + st.lever_qadr
    total_steps = (len(u) - 1) * ns
    n_samples = total_steps // every + 1
    true = np.empty((n_samples, 2))
    defl = np.empty(n_samples)
    true[0] = start_xy_um
    defl[0] = st.deflection_nm()
    filled = 1
    step0 = 0
    complete, message = True, ""
    ctrl_cols = [st.act[0], st.act[1]]
    k = 0
    while k < len(u) - 1:
        kb = min(block_ticks, len(u) - 1 - k)
        ctrl = np.zeros((1, kb * ns, m.nu))
        ctrl[0, :, ctrl_cols[0]] = np.repeat(u[k : k + kb, 0], ns)
        ctrl[0, :, ctrl_cols[1]] = np.repeat(u[k : k + kb, 1], ns)
        states, _ = rollout.rollout(m, d, state[None, :], ctrl, control_spec=mujoco.mjtState.mjSTATE_CTRL.value)
        states = states[0]
        # rows whose global step index (1-based) is a multiple of `every`
        first = (-step0 - 1) % every
        rows = states[first::every]
        if not np.all(np.isfinite(rows)):
            bad = int(np.argmax(~np.all(np.isfinite(rows), axis=1)))
            rows = rows[:bad]
            complete, message = False, f"non-finite lever-pass state at t = {(step0 + first + bad * every) * 1e-6:.6f} s"
        true[filled : filled + len(rows), 0] = rows[:, qx]
        true[filled : filled + len(rows), 1] = rows[:, qy]
        defl[filled : filled + len(rows)] = rows[:, ql] * 1e3
        filled += len(rows)
        if not complete:
            break
        state = states[-1].copy()
        step0 += kb * ns
        k += kb
        if progress is not None:
            progress.update(kb)
    res = LeverPassResult(
        t_s=np.arange(filled) / st.sample_hz,
        true_um=true[:filled],
        deflection_nm=defl[:filled],
        sample_hz=st.sample_hz,
        complete=complete,
        message=message,
    )
    if not complete:
        raise SimulationError(message, res.t_s[-1] if filled else 0.0, partial=res)
    return res
