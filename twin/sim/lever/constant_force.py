"""The constant-force lever pass: the lever, the contact and the z loop stepped together.

In constant-force mode the z loop reads the deflection at every controller tick and moves
the tube's z mode, which moves the sample under the tip: the lever and the z loop form one
closed loop through the contact, so they are stepped together, in MuJoCo at 1 µs with the z
controller at every tick (:meth:`twin.model.stage.Stage.tick` with
:meth:`~twin.model.stage.Stage.set_z_loop`). The x/y split of the fast tier still holds:
the tube's lateral modes do not feel the nN tip forces nor the z mode (orthogonal slides in
series: a diagonal mass matrix), so the scanner loop runs first, alone, and its drive
voltages are replayed here, as in :func:`twin.sim.lever.passes.lever_pass`.

Two ways of stepping (``stepping``):

``"dense"``
    Every tick stepped through MuJoCo with the controller in Python (any z controller, any
    sample, any acquisition rate; ~0.15x real time on one core).
``"events"``
    While the tip rests on a flat, frictionless face away from any pillar edge, the lever on
    its contact, the z mode and a linear z controller form a linear time-invariant loop: its
    tick map (the closed loop's, from finite differences of MuJoCo's own tick around the rest
    state on that face, as the scanner's step maps of :mod:`twin.model.step_maps`) advances
    the state exactly (to the contact's linearity) with :func:`twin.model.lti.simulate`. MuJoCo
    steps only the windows where the tip can touch an edge (the windows of
    :mod:`twin.sim.lever.events`), from the propagated state, and each window continues until
    the tip is back on a face; a linear stretch in which the tip would leave the surface
    (the contact would pull) is cut there and stepped too, and so is one in which the z voltage
    would move a play of the z hysteresis (:class:`twin.model.drive.AxisHysteresis`: inside its
    band the z drive is the loop's voltage plus a constant offset, which shifts the face loop's
    rest by :attr:`FaceLoop.offset_shift`). Needs a sample of square pillars, a
    z controller that is a ``StateSpace`` (:class:`controllers.z_loop.ZController`) and the
    acquisition at the controller rate; ``"auto"`` picks it when these hold, dense otherwise.

The z controller is any object with ``reset_steady(u_hold_v)`` and ``step(error_nm) ->
voltage_v`` (:mod:`controllers.z_loop` builds the built-in PI and loads the user z controller's); the
events pass also reads and sets its state vector ``x`` and needs its matrices ``A, B, C, D``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from twin.core.lazy import lazy_import
from twin.core.errors import ConfigError, SimulationError, require, require_choice
from twin.core.parameters import StageConfig
from twin.model.drive import given_the_drive, z_hysteresis
from twin.model.lti import simulate
from twin.sim.lever.events import FLOOR, TOP, active_ticks, plan_windows
from twin.sim.lever.passes import STEPPINGS
from twin.sim.lever.replay import REACH_MARGIN_UM, reduced_contact_stage, replay_scanner_states

control = lazy_import("control")  # python-control, imported at first use (twin.core.lazy)

#: ticks between the divergence checks and progress updates of the dense tick loop
CHECK_TICKS = 2000
#: how the constant-force pass steps (see the module docstring)
#: the constant-force pass's stepping choices: the lever pass's, but quasi-static (the z loop moves the
#: sample, so no table of rest states holds)
CF_STEPPINGS = tuple(s for s in STEPPINGS if s != "quasi-static")
#: the longest a window may be extended while the tip is off the surface (ticks)
MAX_EXTENSION_TICKS = 20_000
#: ticks between the events pass's live-image callbacks
LIVE_TICKS = 20_000


@dataclass
class FaceLoop:
    """The constant-force loop's linear tick map while the tip rests on one face.

    State ``X = [z, v_z, d, v_d, u_z held, controller state]`` (MuJoCo units: µm, µm/ms; V):
    ``X_{k+1} = X* + M (X_k - X*) + b n_k`` with ``n_k`` the deflection noise at tick k (nm).

    Attributes
    ----------
    rest : ndarray
        X* on the face with the loop at its set-point.
    M : ndarray
        The closed-loop tick map.
    b : ndarray
        The noise input column.
    offset_shift : ndarray
        How far X* moves per volt of a constant offset between the z loop's voltage and the z
        actuator's drive (the z hysteresis inside its linear band,
        :meth:`twin.model.drive.AxisHysteresis.offset_v`): ``X*(c) = X* + c offset_shift``.
    height_um : float
        The face's height (µm, 0 = the floor).
    """

    rest: np.ndarray
    M: np.ndarray
    b: np.ndarray
    offset_shift: np.ndarray
    height_um: float


def _linear_controller(ctl) -> bool:
    return all(hasattr(ctl, k) for k in ("A", "B", "C", "D", "x"))


class _LoopState:
    """Reads and writes X (see :class:`FaceLoop`) of a z-axis stage and its z controller."""

    def __init__(self, st, ctl):
        self.st, self.ctl = st, ctl
        self.iz, self.vz = st.qadr["z"], st.dadr["z"]
        self.il, self.vl = st.lever_qadr, st.lever_dadr

    def get(self) -> np.ndarray:
        q, v = self.st.data.qpos, self.st.data.qvel
        return np.concatenate([[q[self.iz], v[self.vz], q[self.il], v[self.vl], self.st.u_z_hold], self.ctl.x])

    def set(self, X, xy_um, vel_um_s, u_hold_v, tick: int) -> None:
        st, d = self.st, self.st.data
        d.qpos[st.qadr["x"]], d.qpos[st.qadr["y"]] = xy_um
        d.qvel[st.dadr["x"]], d.qvel[st.dadr["y"]] = np.asarray(vel_um_s) * 1e-3
        d.qpos[self.iz], d.qvel[self.vz], d.qpos[self.il], d.qvel[self.vl] = X[:4]
        st.u_z_hold = float(X[4])
        d.ctrl[st.z_act] = X[4] if st.z_drive is None else st.z_drive.hold(float(X[4]))
        d.ctrl[st.act[0]], d.ctrl[st.act[1]] = u_hold_v
        st.u_hold = np.asarray(u_hold_v, dtype=float).copy()
        self.ctl.x = np.array(X[5:], dtype=float)
        st.tick_index = tick
        st.t_s = tick / st.fs_hz
        mujoco.mj_forward(st.model, d)

    def gap_um(self, X, face_um: float) -> np.ndarray:
        """Apex height above the face (µm; < 0 = pressed into it) for states X (..., n)."""
        X = np.asarray(X)
        return (self.st.head_z_um + X[..., 2]) - (face_um + X[..., 0])


def face_loops(stage, ctl, settle_ticks: int = 600) -> dict:
    """The :class:`FaceLoop` of the floor and of a pillar top, from MuJoCo's tick and the controller.

    The tip is set down far from any edge, the loop run ``settle_ticks`` to its rest, and the
    closed-loop tick map taken by central differences around that rest.

    Parameters
    ----------
    stage : Stage
        A z-axis, stage with the lever with a sample of square pillars and the z loop set.
    ctl : object
        Its linear z controller.
    settle_ticks : int
        Ticks run to the rest (30 ms: > 40 time constants of a 1 kHz loop).
    """
    g = stage.require_pillars("the event-driven constant-force pass")
    top, floor = g.rest_points_um()
    points = {TOP: (top, g.height_nm * 1e-3), FLOOR: (floor, 0.0)}
    io = _LoopState(stage, ctl)
    out = {}
    saved_noise, saved_hysteresis = stage.z_noise_nm, stage.z_hysteresis
    stage.z_noise_nm = np.zeros(settle_ticks + 2)  # the maps are taken without the deflection noise
    stage.z_hysteresis = None  # and of the linear z drive (the hysteresis inside its band, offset apart)
    try:
        for level, (pt, h_um) in points.items():
            out[level] = _face_loop(stage, io, pt, h_um, settle_ticks, level)
    finally:
        stage.z_noise_nm, stage.z_hysteresis = saved_noise, saved_hysteresis
    return out


class _ActuatorOffset:
    """The z actuator's drive offset by ``offset_v`` from the z loop's voltage: stands in for
    :class:`twin.model.drive.AxisHysteresis` inside its band, to take the face loop's
    :attr:`FaceLoop.offset_shift`."""

    def __init__(self, offset_v: float):
        self.offset_v, self.v = float(offset_v), 0.0

    def hold(self, u_v: float) -> float:
        self.v = u_v + self.offset_v
        return self.v

    step = hold


def _face_loop(st, io, pt, h_um, settle_ticks, level) -> FaceLoop:
    """The :class:`FaceLoop` of one face: the loop settled on it, the tick map by central differences."""
    xy = -pt
    u0 = st.static_voltage(xy)
    st.reset(xy)
    for _ in range(settle_ticks):
        st.tick(u0[0], u0[1], check=False)
    st.check_state()
    rest = io.get()
    n = len(rest)
    scale = np.concatenate([[1e-5, 1e-3, 1e-5, 1e-3, 1e-3], np.maximum(1e-3, 1e-3 * np.abs(rest[5:]))])

    def tick_from(X, dsp=0.0):
        io.set(X, xy, (0.0, 0.0), u0, 0)
        sp = st.z_setpoint_nm
        st.z_setpoint_nm = sp - dsp  # a noise n on the reading = the set-point lowered by n
        try:
            st.tick(u0[0], u0[1], check=False)
        finally:
            st.z_setpoint_nm = sp
        return io.get()

    M = np.empty((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = scale[i]
        M[:, i] = (tick_from(rest + e) - tick_from(rest - e)) / (2 * scale[i])
    b = (tick_from(rest, 1e-3) - tick_from(rest, -1e-3)) / 2e-3
    g = []
    for offset_v in (1e-3, -1e-3):
        st.z_drive = _ActuatorOffset(offset_v)
        g.append(tick_from(rest))
    st.z_drive = None
    offset_shift = np.linalg.solve(np.eye(n) - M, (g[0] - g[1]) / 2e-3)
    drift = tick_from(rest) - rest
    if np.max(np.abs(drift[:4])) > 1e-7:  # µm: the rest must map onto itself
        raise SimulationError(
            f"constant-force pass: the loop is not at rest on the {'top' if level else 'floor'} "
            f"after {settle_ticks} ticks (drift {np.max(np.abs(drift[:4])) * 1e3:.2g} nm)",
            0.0,
        )
    return FaceLoop(rest=rest, M=M, b=b, offset_shift=offset_shift, height_um=h_um)


def resolve_cf_stepping(stage, ctl, sample_hz: float | None, stepping: str) -> str:
    """``"events"`` or ``"dense"`` for ``stepping`` (``"auto"``: events where it applies).

    Parameters
    ----------
    stage : Stage
        The replay's stage.
    ctl : object
        The z controller.
    sample_hz : float or None
        The acquisition rate (None = the controller rate).
    stepping : str
        One of :data:`CF_STEPPINGS`.

    Raises
    ------
    ConfigError
        ``"events"`` where it does not apply (the message says why).
    """
    require_choice("the constant-force stepping", stepping, CF_STEPPINGS)
    why = []
    if stage.pillars is None:
        why.append(f"sample {stage.sample.name!r} has no square pillars")
    if not _linear_controller(ctl):
        why.append("the z controller is a Python object (not a StateSpace)")
    if stage.config.lever.second_mode:
        why.append("lever.second_mode is on (the face loops carry the lumped lever's one joint)")
    if sample_hz is not None and abs(sample_hz - stage.fs_hz) > 1e-9 * stage.fs_hz:
        why.append(f"the acquisition rate {sample_hz:g} Hz is not the controller rate")
    if stepping == "events" and why:
        raise ConfigError(f"the event-driven constant-force pass does not apply: {'; '.join(why)} (use dense)")
    if stepping == "auto":
        return "dense" if why else "events"
    return stepping


def constant_force_pass(
    config: StageConfig,
    u_v: np.ndarray,
    z_controller,
    setpoint_nm: float,
    start_xy_um=(0.0, 0.0),
    start_vel_um_s=(0.0, 0.0),
    sample_hz: float | None = None,
    *,
    progress=None,
    on_block=None,
    stepping: str = "auto",
    margin_nm: float = 2.0,
):
    """Replay drive voltages ``u_v`` (n, 2) through the full stage with its z mode and z loop.

    Parameters
    ----------
    config : StageConfig
        The configuration the scanner pass used (``scanner.z`` for the z mode, with the z drive's
        hysteresis, :func:`twin.model.drive.z_hysteresis`; its x/y drive chain is not applied
        again: :func:`twin.model.drive.given_the_drive`).
    u_v : (n, 2) array
        The x/y drive held from tick k to k+1 (V): what the actuator got, after the drive chain
        (the scanner loop's ``RunResult.drive_v``).
    z_controller : object
        ``reset_steady(u_hold_v)`` and ``step(error_nm) -> voltage_v``.
    setpoint_nm : float
        Deflection set-point (nm).
    start_xy_um, start_vel_um_s : (2,)
        Scanner displacement (µm) and velocity (µm/s) at the first tick.
    sample_hz : float, optional
        Acquisition rate (default the controller rate); must divide the physics rate.
    progress : tqdm-like, optional
        Advanced by the ticks computed.
    on_block : callable, optional
        ``on_block(sample_index, height_nm)`` with the samples computed since the last call: the
        height signal, minus the z extension (nm), the constant-force image's signal.
    stepping : {"auto", "dense", "events"}
        See the module docstring.
    margin_nm : float
        Events: the distance beyond the edge-contact reach at which a window opens (nm), as
        :func:`twin.sim.lever.events.active_ticks`.

    Returns
    -------
    twin.sim.lever.passes.LeverPassResult
        With ``z_nm`` (the z extension at the samples, nm) and ``stepping`` =
        ``"constant-force dense"`` or ``"constant-force events"`` (``slices`` = windows stepped).

    Raises
    ------
    SimulationError
        A MuJoCo warning, a non-finite state, a diverged scanner or a tip that stays off the
        surface; ``partial`` holds the samples computed until then (a prefix of the scan, flagged
        ``complete = False``).
    """
    u = np.asarray(u_v, dtype=float)
    require(
        u.ndim == 2 and u.shape[1] == 2 and len(u) >= 2 and bool(np.all(np.isfinite(u))),
        f"u_v must be a finite (n, 2) array with n >= 2, got shape {u.shape}",
    )
    z_operator = z_hysteresis(config)  # the z drive's own, which the x/y chain's replay does not carry
    config = given_the_drive(config)  # u_v is the drive after the chain
    probe = reduced_contact_stage(config, None, z_axis=True)
    xy, vel = replay_scanner_states(probe, u, start_xy_um, start_vel_um_s)
    reach = float(np.max(np.hypot(xy[:, 0], xy[:, 1]))) + REACH_MARGIN_UM
    st = reduced_contact_stage(config, reach, z_axis=True)
    st.z_hysteresis = z_operator
    st.set_acquisition(sample_hz)
    st.set_z_loop(z_controller, setpoint_nm)
    stepping = resolve_cf_stepping(st, z_controller, sample_hz, stepping)
    if stepping == "events":
        return _events_pass(st, z_controller, u, xy, vel, progress, on_block, margin_nm)
    return _dense_pass(st, u, start_xy_um, start_vel_um_s, progress, on_block)


def _start(st, start_xy_um, start_vel_um_s) -> None:
    st.reset(np.asarray(start_xy_um, dtype=float))
    vel = np.asarray(start_vel_um_s, dtype=float)
    st.data.qvel[st.dadr["x"]] = vel[0] * 1e-3  # µm/s -> µm/ms
    st.data.qvel[st.dadr["y"]] = vel[1] * 1e-3
    mujoco.mj_forward(st.model, st.data)


def _dense_pass(st, u, start_xy_um, start_vel_um_s, progress, on_block):
    from twin.sim.lever.passes import LeverPassResult

    n = len(u)
    _start(st, start_xy_um, start_vel_um_s)
    tick = st.tick
    sent = 1
    complete, message, t_fail = True, "", 0.0
    for k0 in range(0, n - 1, CHECK_TICKS):
        k1 = min(n - 1, k0 + CHECK_TICKS)
        try:
            for k in range(k0, k1):
                tick(u[k, 0], u[k, 1], check=False)
            st.check_state()
        except SimulationError as exc:
            complete, message, t_fail = False, str(exc), exc.time_s
            break
        if progress is not None:
            progress.update(k1 - k0)
        if on_block is not None:
            z_a = st.acquired_z_nm()
            on_block(np.arange(sent, len(z_a)), -z_a[sent:])
            sent = len(z_a)
    t_a, xy_a, d_a = st.acquired()
    res = LeverPassResult(
        t_s=t_a,
        true_um=xy_a,
        deflection_nm=d_a,
        sample_hz=st.sample_hz,
        complete=complete,
        message=message,
        stepping="constant-force dense",
        z_nm=st.acquired_z_nm(),
    )
    if not complete:
        raise SimulationError(message, t_fail, partial=res)
    return res


def _events_pass(st, ctl, u, xy, vel, progress, on_block, margin_nm):
    from collections import deque

    n = len(u)
    fs = st.fs_hz
    io = _LoopState(st, ctl)
    loops = face_loops(st, ctl)
    active, level = active_ticks(st, xy, margin_nm)
    windows = deque(plan_windows(active, 1, 2, 5))
    n_windows = len(windows)
    noise = st.z_loop_noise_nm(n)
    st.z_noise_nm = noise  # the windows read the same noise of each tick as the linear stretches
    u_prev = np.vstack([st.static_voltage(xy[0]).reshape(1, 2), u[:-1]])
    _start(st, xy[0], vel[0])
    X_all = np.empty((n, len(loops[FLOOR].rest)))
    X_all[0] = io.get()
    k, stepped, extended, shown, sent = 0, 0, 0, 0, 0
    while k < n - 1:
        while windows and windows[0][1] <= k:
            windows.popleft()
        if windows and windows[0][0] <= k:  # inside a window: MuJoCo steps it from the state at k
            b = windows.popleft()[1]
            if k > 0:
                io.set(X_all[k], xy[k], vel[k], u_prev[k], k)
            j = k
            try:
                while j < n - 1:
                    st.tick(u[j, 0], u[j, 1], check=False)
                    X = io.get()
                    if not np.all(np.isfinite(X)):
                        raise SimulationError(f"non-finite lever / z state at t = {(j + 1) / fs:.6f} s", (j + 1) / fs)
                    j += 1
                    X_all[j] = X
                    if j >= b and (j == n - 1 or not active[j]):
                        if io.gap_um(X_all[j], loops[int(level[j])].height_um) < 0:
                            break  # back on a face, away from the edges
                        if j - b > MAX_EXTENSION_TICKS:
                            raise SimulationError(
                                f"the tip stayed off the surface for {MAX_EXTENSION_TICKS} ticks "
                                f"after t = {b / fs:.6f} s",
                                j / fs,
                            )
                st.check_state()
            except SimulationError as exc:  # the ticks up to j are computed: a valid prefix of the scan
                part = _result(st, xy[: j + 1], X_all[: j + 1], n_windows, stepped + j - k, extended, fs)
                part.complete, part.message = False, str(exc)
                raise SimulationError(f"constant-force pass: {exc}", j / fs, partial=part) from None
            extended += max(0, j - b)
            stepped += j - k
            k = j
        else:  # a linear stretch on one face, to the next window (or to where the tip would leave the face)
            a = windows[0][0] if windows else n - 1
            k_new = _propagate(loops[int(level[k])], io, X_all, noise, k, a)
            if k_new < a:
                windows.appendleft([k_new, k_new + 1])
            k = k_new
        if progress is not None and k > shown:
            progress.update(k - shown)
            shown = k
        if on_block is not None and (k - sent >= LIVE_TICKS or k >= n - 1):
            on_block(np.arange(sent + 1, k + 1), -X_all[sent + 1 : k + 1, 0] * 1e3)
            sent = k
    return _result(st, xy, X_all, n_windows, stepped, extended, fs)


def _result(st, xy, X, n_windows, stepped, extended, fs):
    """The events pass's :class:`~twin.sim.lever.passes.LeverPassResult` of the ticks in ``X``."""
    from twin.sim.lever.passes import LeverPassResult

    n = len(X)
    res = LeverPassResult(
        t_s=np.arange(n) / fs,
        true_um=np.array(xy[:n]),
        deflection_nm=X[:, 2] * 1e3,
        sample_hz=fs,
        slices=n_windows,
        stepping="constant-force events",
        z_nm=X[:, 0] * 1e3,
    )
    res.events = {"windows": n_windows, "stepped_fraction": stepped / max(1, n - 1), "extended_ticks": extended}
    return res


def _propagate(face: FaceLoop, io: _LoopState, X_all, noise, k: int, a: int) -> int:
    """Advance X_all from tick k to tick a with the face's linear map; returns the tick up to which
    the tip stays on the face (a, or earlier where it would leave it, or where the z drive would leave
    its hysteresis' linear band: the window starts there)."""
    M, r = face.M, face.rest
    z_drive = io.st.z_drive
    if z_drive is not None:
        r = r + z_drive.offset_v() * face.offset_shift  # the rest with the hysteresis' present offset
    sys_ = control.ss(M, face.b.reshape(-1, 1), np.eye(len(r)), np.zeros((len(r), 1)), dt=True)
    y, _ = simulate(sys_, noise[k:a].reshape(-1, 1), X_all[k] - r, block=16)
    # y[i] is the state at tick k + i (outputs are the states); the state at a is one step further
    nxt = M @ y[-1] + face.b * noise[a - 1]
    states = np.vstack([y[1:], nxt[None]]) + r  # ticks k+1 .. a
    leaves = io.gap_um(states, face.height_um) >= 0
    if z_drive is not None:  # a play of the z hysteresis would move: the loop is not linear there
        leaves |= ~z_drive.inside_band(states[:, 4])
    off = np.flatnonzero(leaves)
    if len(off):  # the tip would leave the face: stop one tick before, MuJoCo steps from there
        last = int(off[0])  # index into ticks k+1..a
        X_all[k + 1 : k + 1 + last] = states[:last]
        return k + last
    X_all[k + 1 : a + 1] = states
    return a
