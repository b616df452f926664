"""The scanner-scene closed loop solved exactly through MuJoCo's own one-tick map.

The scanner-only MJCF model is linear (two slide joints, springs, dampers, fixed tendons,
motors, no constraint), and RK4 (or any of MuJoCo's integrators) applied to a linear ODE
is a linear map. So one controller tick of the stage (``stage.substeps`` calls of
``mj_step`` with the voltage held) is exactly::

    x_{k+1} = A x_k + B u_k,   x = [q_x, q_y, v_x, v_y] (µm, µm/ms),  u = [u_x, u_y] (V)

:func:`scanner_tick_map` reads (A, B) from finite differences of ``mj_step`` on the
stage's own compiled model and checks that the map *is* linear (two base points and
amplitudes up to the divergence limit must agree to :data:`LINEARITY_RTOL`); a model
with a nonlinear element (joint limit, clamped control, contact, an offset) is reported
as not applicable and the caller falls back to the tick loop.

:func:`solve_closed_loop` then closes the loop exactly as :meth:`twin.sim.runner.Runner.run`
does tick by tick: this map, the sensor chain of :mod:`twin.model.sensors` (the same FOH
low-pass + whole/fractional IO delay states :func:`twin.model.lti.twin_chain` builds), the
sensor noise as an additive input (the identical random sequence), and
:meth:`controllers.discrete.DiscreteController.ss` (same state meaning), from the same
initial state (``stage.reset(start)`` + ``reset_steady``). The lifted recursion
:func:`twin.model.lti.simulate` solves the whole run in a few vectorised matrix products.

Verification (the trajectory is MuJoCo's, not the solver's): the solved voltages are
replayed through the stage's model with ``mujoco.rollout`` (C, no Python per step), cut
into segments started from the solved states and run on several threads; the sensor
readings are recomputed from the replayed positions by :meth:`SensorChain.block` and the
voltages by :meth:`DiscreteController.simulate`. The result carries the replayed
positions (MuJoCo's trajectory) and the solved voltages, and the two residuals
``replay_diff_nm`` = max |true replayed - true solved| and ``residual_v`` = max |u
recomputed - u solved|. Both are rounding-level (~3e-11 nm, ~1e-13 V measured on the
paper-size scan); above the tolerances (:data:`REPLAY_TOL_NM`, :data:`VOLTAGE_TOL_V`,
scaled with the signal size) the solve is rejected with :class:`VerificationError`
(a 1e-9 relative error in one entry of the map is caught, tests/sim/test_loop_solve.py).

Cost: the solve is a lifted linear recursion, cheap next to any MuJoCo stepping; the full
replay steps every tick in MuJoCo (RK4: four forward passes per tick), split over the
threads, and is most of the cost of ``verify="full"``. ``verify="sample"`` replays 8
segments of 0.1 s (1.6 % of the paper-size scan's ticks) and keeps the solved positions.
The solve, both verifications, the Python tick loop and the pure LTI loop are timed on the
paper-size scan by ``benchmarks/bench_fast_tier.py``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import rollout

from twin.core.lazy import lazy_import
from twin.core.errors import ConfigError, SimulationError, require_choice
from twin.model.lti import AxisPlant, feedback_loop, simulate, spectral_radius, twin_chain
from twin.model.step_maps import finite_difference_map, scanner_stepper

control = lazy_import("control")  # python-control, imported at first use (twin.core.lazy)

#: relative disagreement allowed between finite-difference estimates of the tick map
LINEARITY_RTOL = 1e-9
#: replay tolerance (nm) per µm of peak displacement (at least 1 µm): |true replayed - solved|.
#: Rounding gives ~1e-11 nm on a 6 µm scan; the smallest physical effect the twin reports is
#: ~1e-3 nm; 1e-6 nm/µm sits 1e4-1e5x above rounding and 1e3x below anything physical.
REPLAY_TOL_NM = 1e-6
#: voltage tolerance (V) per V of peak voltage (at least 1 V): |u recomputed - u solved|
VOLTAGE_TOL_V = 1e-9
#: the drive chain's fixed point (:func:`_solve_with_drive`): the largest change of its deviation
#: (V per V of peak voltage) at which the solve stops, and the most solves it may take. 1e-8 V/V of
#: a 6 V drive is 0.07 pm of position at 1.15 µm/V, 14x below the smallest physical effect the twin
#: reports (~1e-3 nm); each round shrinks the change 15-200x (measured on the paper-size image:
#: 1.8e-3, 8.2e-6, 1.2e-7, 2.7e-9 under charge drive; 2.4e-2 ... 2.0e-9 in 7 rounds under voltage)
DRIVE_TOL_V = 1e-8
DRIVE_MAX_ROUNDS = 60
#: lifted block length for :func:`twin.model.lti.simulate` (of the lengths 64, 200 and 400 tried on
#: this 16-state loop, the fastest; the result does not depend on it)
BLOCK_TICKS = 64
#: ticks per rollout call and segment (bounds the replay's memory to ~ segments x 20 MB)
REPLAY_BLOCK_TICKS = 100_000
#: verification modes: replay every tick, or a sample of segments
VERIFY_MODES = ("full", "sample")
#: ``verify="sample"``: number of replayed segments and their length (ticks; 0.1 s at 20 kHz,
#: longer than the tube's 1/(zeta wn) ~ 60 ms memory)
SAMPLE_SEGMENTS = 8
SAMPLE_TICKS = 2000


class VerificationError(RuntimeError):
    """The MuJoCo replay of a solved loop disagrees with the solution beyond tolerance.

    ``first_bad_tick`` is the first tick where it does (rows before it are good).

    Parameters
    ----------
    message : str
        What disagrees, by how much, and the tolerances.
    first_bad_tick : int
        First tick where the replay and the solution disagree beyond tolerance.
    partial : LinearSolution, optional
        The rejected solution (rows from ``first_bad_tick`` on are not to be trusted).
    """

    def __init__(self, message: str, first_bad_tick: int, partial=None):
        super().__init__(message)
        self.first_bad_tick = first_bad_tick
        self.partial = partial


@dataclass
class TickMap:
    """One controller tick of the scanner-scene model: x' = A x + B u.

    Attributes
    ----------
    A : (4, 4) state map, x = [q_x, q_y, v_x, v_y] (µm, µm/ms)
    B : (4, 2) input map (per V)
    linear : bool, whether the model passed the linearity check
    reason : str, why not (empty when linear)
    nonlinearity : float, largest relative disagreement found by the check
    """

    A: np.ndarray
    B: np.ndarray
    linear: bool
    reason: str = ""
    nonlinearity: float = 0.0


def scanner_tick_map(stage) -> TickMap:
    """Exact one-tick map of a scanner-scene stage from finite differences of ``mj_step``.

    The map is estimated at the origin with unit steps and checked: (1) no offset
    (f(0, 0) = 0), (2) a second estimate at another base point with another step size
    agrees, (3) random states and voltages from 1 µm up to the divergence limit
    (10x ``scanner.range_um``) follow x' = A x + B u; each to :data:`LINEARITY_RTOL`
    relative. MuJoCo warnings or extra degrees of freedom also make it not applicable.

    Parameters
    ----------
    stage : twin.model.stage.Stage

    Returns
    -------
    TickMap
    """
    m = stage.model
    nan = np.full((4, 4), np.nan), np.full((4, 2), np.nan)
    if stage.scene != "scanner":
        return TickMap(*nan, False, f"the {stage.scene} scene has lever/contact physics (not a linear model)")
    if stage.blend_first_substep:
        return TickMap(*nan, False, "the stage blends the first substep's voltage (tick map not of the ZOH form)")
    if m.nq != 2 or m.nv != 2 or m.na != 0 or m.nu != 2:
        return TickMap(
            *nan,
            False,
            f"the scanner model has nq={m.nq}, nv={m.nv}, na={m.na}, nu={m.nu}; the solver "
            "needs exactly the two scanner joints and two motors",
        )
    f = scanner_stepper(stage, nstep=stage.substeps)
    A, B, f0 = finite_difference_map(f)
    scale = max(np.abs(A).max(), np.abs(B).max())
    worst = float(np.abs(f0).max() / scale)
    reasons = []
    if worst > LINEARITY_RTOL:
        reasons.append(f"the map has an offset f(0, 0) = {f0.tolist()}")
    # second estimate: another base point, another step
    R = stage.config.scanner.range_um
    wn = 2 * math.pi * stage.config.scanner.x.f_n_hz * 1e-3  # rad/ms
    xb = np.array([0.31 * R, -0.17 * R, 0.05 * wn * R, 0.08 * wn * R])
    ub = np.array([0.23 * R, -0.41 * R]) / stage.config.scanner.x.gain_um_per_v
    h = 0.37 * R
    A2, B2, _ = finite_difference_map(f, xb, ub, h)
    dev = max(np.abs(A2 - A).max(), np.abs(B2 - B).max()) / scale
    worst = max(worst, float(dev))
    if dev > LINEARITY_RTOL:
        reasons.append(f"finite differences at two base points differ by {dev:.3g} (relative)")
    # random points over the whole envelope the loop may visit (up to the divergence limit)
    rng = np.random.default_rng(8)
    warned = False
    for amp in (1.0, 0.5 * R, stage.divergence_limit_um):
        for _ in range(3):
            x = amp * rng.uniform(-1, 1, 4) * np.array([1, 1, wn, wn])
            u = amp * rng.uniform(-1, 1, 2) / stage.config.scanner.x.gain_um_per_v
            fx, d = f(x, u)
            warned |= any(d.warning[w].number > 0 for w in range(len(d.warning)))
            dev = float(np.abs(fx - (A @ x + B @ u)).max() / max(np.abs(fx).max(), 1e-300))
            worst = max(worst, dev)
            if dev > LINEARITY_RTOL:
                reasons.append(f"x' = A x + B u fails by {dev:.3g} (relative) at amplitude {amp:g} µm")
                break
        else:
            continue
        break
    if warned:
        reasons.append("MuJoCo raised warnings while probing the model")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        reasons.append("non-finite finite differences")
    if reasons:
        return TickMap(A, B, False, "the scanner model is not linear: " + "; ".join(reasons), worst)
    return TickMap(A, B, True, "", worst)


@dataclass
class ClosedLoopSystem:
    """The discrete closed loop of :func:`closed_loop_system`.

    Attributes
    ----------
    sys : control.StateSpace
        Inputs ``[r_x, r_y]`` (µm; plus the two sensor-noise inputs with ``noise``), outputs
        ``[y_x, y_y, q_x, q_y, v_x, v_y, u_x, u_y]``, ``dt = 1 / fs``.
    n_plant : int
        Number of plant states (scanner and sensor chains) before the controller's.
    blocks : list
        The sensor chains' ``(S, a, C, d)`` per axis (for the rest state).
    """

    sys: control.StateSpace
    n_plant: int
    blocks: list


def closed_loop_system(
    tick_map: TickMap, config, controller, noise: bool = False, drive: bool = False
) -> ClosedLoopSystem:
    """The discrete closed loop of the MuJoCo tick map, the sensor chain and the controller.

    States: [q_x, q_y, v_x, v_y (MuJoCo, µm, µm/ms), sensor-chain states of x, of y
    (:func:`twin.model.lti.twin_chain` without its mode), controller ``state.ravel()``].
    Inputs: [cmd_x, cmd_y] (µm) and, with ``noise``, the additive sensor noise [n_x, n_y]
    (µm). Outputs: [y_x, y_y (sensor reading incl. noise), q_x, q_y, v_x, v_y, u_x, u_y].

    Parameters
    ----------
    tick_map : TickMap
        The scanner's one-tick map (:func:`scanner_tick_map`).
    config : StageConfig
        Its sensor chains come from ``scanner.{x,y}`` and ``sensor.bandwidth_hz``.
    controller : controllers.discrete.DiscreteController
        The controller (:meth:`~controllers.discrete.DiscreteController.ss`); its ``fs_hz``
        is the tick rate.
    noise : bool
        Add the two sensor-noise inputs [n_x, n_y] (µm).
    drive : bool
        Add the two drive-chain inputs [d_x, d_y] (V), added to the controller's voltage at the
        plant's input; the outputs u_x, u_y are then the drive u + d.

    Returns
    -------
    A :class:`ClosedLoopSystem` (python-control ``StateSpace`` and the plant's state count).
    """
    T = 1.0 / controller.fs_hz
    blocks = []
    for ax in ("x", "y"):
        Ai, Bi, Ci = twin_chain(AxisPlant.from_stage_config(config, ax), T)
        # the chain's sensor states (index 2 on) read only the sampled position p (index 0)
        if np.any(Ai[2:, 1] != 0) or np.any(Bi[2:] != 0) or Ci[0, 1] != 0:
            raise ConfigError("twin.model.lti.twin_chain changed structure: sensor states must depend on p only")
        blocks.append((Ai[2:, 2:], Ai[2:, 0], Ci[0, 0], Ci[0, 2:]))
    ns_x, ns_y = (len(b[1]) for b in blocks)
    npl = 4 + ns_x + ns_y
    Ap = np.zeros((npl, npl))
    Bp = np.zeros((npl, 2))
    Cy = np.zeros((2, npl))
    Ap[:4, :4] = tick_map.A
    Bp[:4] = tick_map.B
    off = 4
    for i, (S, a, c0, cs) in enumerate(blocks):
        sl = slice(off, off + len(a))
        Ap[sl, sl] = S
        Ap[sl, i] = a
        Cy[i, i] = c0
        Cy[i, sl] = cs
        off += len(a)
    # outputs of the plant: the sensed y, then q and v (reported); closed by twin.model.lti.feedback_loop
    C = np.vstack([Cy, np.hstack([np.eye(4), np.zeros((4, npl - 4))])])
    plant = control.ss(Ap, Bp, C, np.zeros((6, 2)), dt=1.0 / controller.fs_hz)
    loop = feedback_loop(plant, controller.ss(), 2, sensor_noise=noise, plant_input=drive)
    return ClosedLoopSystem(loop, npl, blocks)


def initial_state(system: ClosedLoopSystem, start_xy_um, controller_state: np.ndarray) -> np.ndarray:
    """State at rest at ``start_xy_um``: scanner at the position with zero velocity (as
    :meth:`Stage.reset`), each sensor chain at its steady state for that position (as
    :meth:`SensorChain.reset`), the controller state given (after ``reset_steady``).

    Parameters
    ----------
    system : ClosedLoopSystem
        The loop (:func:`closed_loop_system`).
    start_xy_um : array_like, shape (2,)
        Rest position (µm).
    controller_state : ndarray
        The controller's state after ``reset_steady`` (``controller.state``; empty in mode
        "open").
    """
    start = np.asarray(start_xy_um, dtype=float).reshape(2)
    parts = [start, np.zeros(2)]
    for i, (S, a, _, _) in enumerate(system.blocks):
        parts.append(np.linalg.solve(np.eye(len(a)) - S, a * start[i]))
    return np.concatenate(parts + [np.asarray(controller_state, dtype=float).ravel()])


def sensor_noise_um(stage, n: int) -> np.ndarray | None:
    """The noise the streaming :class:`twin.model.sensors.SensorChain` adds to readings 0..n-1
    (one ``rng.normal(0, sigma, 2)`` draw at reset and at every update, from a generator
    seeded with ``sensor.seed`` at reset), or ``None`` without noise.

    Parameters
    ----------
    stage : twin.model.stage.Stage
        Uses its sensor chain's noise level and ``sensor.seed``.
    n : int
        Number of readings (ticks).
    """
    sc = stage.sensors
    if sc.noise_um <= 0:
        return None
    return np.random.default_rng(stage.config.sensor.seed).normal(0.0, sc.noise_um, (n, 2))


def _row_max_abs(a: np.ndarray) -> np.ndarray:
    """max(|a[:, 0]|, |a[:, 1]|) per row (NaN propagates); faster than ``max(axis=1)`` on (n, 2)."""
    return np.maximum(np.abs(a[:, 0]), np.abs(a[:, 1]))


def _segments(n: int, count: int) -> list[tuple[int, int]]:
    """(start_tick, end_tick) of ``count`` contiguous replay segments covering ticks 0..n-1."""
    count = max(1, min(count, n - 1))
    edges = np.linspace(0, n - 1, count + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _sample_segments(n: int, count: int = SAMPLE_SEGMENTS, length: int = SAMPLE_TICKS) -> list[tuple[int, int]]:
    """``count`` replay segments of ``length`` ticks spread evenly over ticks 0..n-1 (the
    first from tick 0, the last ending at tick n-1); the whole run when that is shorter."""
    if count * length >= n - 1:
        return _segments(n, count)
    starts = np.linspace(0, n - 1 - length, count).round().astype(int)
    return [(int(a), int(a) + length) for a in starts]


def replay(
    stage, u_v: np.ndarray, states: np.ndarray, segments: list[tuple[int, int]], threads: int = 2, progress=None
) -> tuple[np.ndarray, bool]:
    """True positions (n, 2) from replaying ``u_v`` through the stage's MuJoCo model.

    Segment (a, b) starts at tick a from ``states[a]`` = [q_x, q_y, v_x, v_y] (µm, µm/ms)
    and steps ticks a -> b with ``mujoco.rollout`` (``stage.substeps`` physics steps per
    tick, the voltage held); the segments run concurrently on ``threads`` MjData. Rows not
    covered by a segment stay NaN; row 0 is ``states[0]``'s position.

    Parameters
    ----------
    stage : twin.model.stage.Stage
        The scanner scene.
    u_v : ndarray, shape (n, 2)
        Voltage held from each tick to the next (V).
    states : ndarray, shape (n, 4)
        Scanner state [q_x, q_y, v_x, v_y] at each tick (µm, µm/ms); only segment starts are
        read.
    segments : list of (int, int)
        ``(a, b)`` tick ranges to replay, ``a < b <= n - 1``.
    threads : int
        Number of threads (MjData) of the rollout.
    progress : tqdm-like, optional
        Advanced by the replayed ticks.

    Returns
    -------
    true_um : (n, 2) replayed positions
    warned : bool, whether MuJoCo raised a warning during the replay
    """
    m = stage.model
    ns = stage.substeps
    spec = stage.state_spec
    n = len(u_v)
    out = np.full((n, 2), np.nan)
    out[0] = states[0, :2]
    if not segments:
        return out, False
    d0 = mujoco.MjData(m)
    nstate = mujoco.mj_stateSize(m, spec)
    init = np.empty((len(segments), nstate))
    dt_ms = m.opt.timestep * ns
    iq = [stage.qadr["x"], stage.qadr["y"]]
    iv = [stage.dadr["x"], stage.dadr["y"]]
    for s, (a, _) in enumerate(segments):
        mujoco.mj_resetData(m, d0)
        d0.qpos[iq] = states[a, :2]
        d0.qvel[iv] = states[a, 2:4]
        d0.time = a * dt_ms
        mujoco.mj_getState(m, d0, init[s], spec)
    qx, qy = stage.state_q["x"], stage.state_q["y"]
    datas = [mujoco.MjData(m) for _ in range(max(1, threads))]
    lengths = [b - a for a, b in segments]
    state = init
    done = 0
    while done < max(lengths):
        kb = min(REPLAY_BLOCK_TICKS, max(lengths) - done)
        ctrl = np.zeros((len(segments), kb * ns, m.nu))
        for s, (a, b) in enumerate(segments):
            ticks = np.minimum(a + done + np.arange(kb), b - 1)
            for i in range(2):
                ctrl[s, :, stage.act[i]] = np.repeat(u_v[ticks, i], ns)
        st, _ = rollout.rollout(
            m, datas if len(datas) > 1 else datas[0], state, ctrl, control_spec=mujoco.mjtState.mjSTATE_CTRL.value
        )
        advanced = 0
        for s, (a, b) in enumerate(segments):
            k = min(kb, b - a - done)
            if k > 0:
                rows = st[s, ns - 1 :: ns][:k]
                out[a + done + 1 : a + done + 1 + k, 0] = rows[:, qx]
                out[a + done + 1 : a + done + 1 + k, 1] = rows[:, qy]
                advanced += k
        state = st[:, -1].copy()
        done += kb
        if progress is not None:
            progress.update(advanced)
    warned = any(d.warning[w].number > 0 for d in datas for w in range(len(d.warning)))
    return out, warned


@dataclass
class LinearSolution:
    """Output of :func:`solve_closed_loop` (float64, one row per tick; rows from ``n_done``
    on are invalid when the run diverged).

    Attributes
    ----------
    u_v : (n, 2) solved voltages (V)
    drive_v : (n, 2) the drive the actuator got (V; after the drive chain, ``u_v`` itself when it is linear)
    drive_iterations : int, rounds of the drive chain's fixed point (0: linear chain)
    sensor_um : (n, 2) sensor readings recomputed from the replayed positions (µm)
    true_um : (n, 2) replayed (MuJoCo) positions (µm)
    true_solved_um : (n, 2) the solver's positions (µm)
    u_check_v : (n, 2) voltages recomputed from (cmd, sensor) by the controller (V)
    n_done : int, valid rows (n unless diverged)
    message : str, divergence message ('' when none)
    residual_v, replay_diff_nm : float, verification residuals (max abs)
    spectral_radius : float, of the solved closed loop
    wall_solve_s, wall_verify_s : float
    replay_fraction : float, fraction of the tick transitions replayed in MuJoCo (1 = all)
    """

    u_v: np.ndarray
    drive_v: np.ndarray
    drive_iterations: int
    sensor_um: np.ndarray
    true_um: np.ndarray
    true_solved_um: np.ndarray
    u_check_v: np.ndarray
    n_done: int
    message: str
    residual_v: float
    replay_diff_nm: float
    spectral_radius: float
    wall_solve_s: float
    wall_verify_s: float
    replay_fraction: float = 1.0


def _solve_with_drive(stage, tick_map, controller, inputs, x0, u_hold, noise: bool, block: int, threads: int = 1):
    """The lifted loop solved with the nonlinear drive chain: a fixed point on the chain's deviation.

    ``d = chain(u) - u`` enters the linear loop as an input at the plant; the loop is solved for
    ``d`` (``d = 0`` first), ``d`` recomputed from the solved ``u``, and so on until ``d`` changes by
    less than :data:`DRIVE_TOL_V` per V of peak voltage. The chain's slope differs from 1 by the
    hysteresis' few % and the creep's ~5 %, so each round shrinks the change ~20x (charge drive)
    to ~5x (voltage drive).

    The loop is linear, so its outputs are those of the command (solved once, whole, as under a
    linear chain) plus those of ``d``. The rounds need only the controller's voltages ``u`` of
    ``d`` (two outputs: a fraction of the whole loop's cost); once ``d`` has converged, all of its
    outputs are solved once. Returns the outputs (their u = the drive u + d), the drive the solve
    used, the chain of the solved voltages (``u + d`` of the last round; None when the loop
    diverged) and the number of rounds. ``threads`` = 2 evaluates the chain's two axes on two threads.
    """
    full = closed_loop_system(tick_map, stage.config, controller, noise=noise, drive=True).sys
    n_cmd = full.ninputs - 2  # the inputs before d: the command (and the sensor noise)
    A, B, C, D = (np.asarray(M, dtype=float) for M in (full.A, full.B, full.C, full.D))
    of_command, of_d = (
        control.ss(A, B[:, cols], C, D[:, cols], dt=full.dt) for cols in (slice(0, n_cmd), slice(n_cmd, None))
    )
    u_of_d = control.ss(A, B[:, n_cmd:], C[6:8], D[6:8, n_cmd:], dt=full.dt)  # the u + d outputs alone
    with np.errstate(over="ignore", invalid="ignore"):
        Y = simulate(of_command, inputs, x0, block=block)[0]
    u_command = Y[:, 6:8].copy()
    d = np.zeros((len(inputs), 2))
    u, change = u_command, math.inf
    for rounds in range(1, DRIVE_MAX_ROUNDS + 1):
        if rounds > 1:
            with np.errstate(over="ignore", invalid="ignore"):
                u = simulate(u_of_d, d, None, block=block)[0]
                u += u_command
                u -= d
        if not np.isfinite(u).all():  # diverged: the caller reports where, from the outputs
            return (*_with_drive_outputs(Y, of_d, d, block), None, rounds)
        d_new = stage.drive.apply(u, u_hold, threads=threads) - u
        step = d_new - d
        change = max(float(step.max()), -float(step.min()))
        tol = DRIVE_TOL_V * max(1.0, float(u.max()), -float(u.min()))
        if change <= tol:  # the whole loop, with the d this round's u was solved with
            Y, drive = _with_drive_outputs(Y, of_d, d, block)
            return Y, drive, drive - d + d_new, rounds
        d = d_new
    raise SimulationError(
        f"the loop with the drive chain's hysteresis and creep did not converge in "
        f"{DRIVE_MAX_ROUNDS} rounds (last change {change:.3g} V); run it tick by tick "
        f"(imaging.tier = full, or Runner(method='tick'))",
        0.0,
    )


def _with_drive_outputs(Y_command: np.ndarray, of_d, d: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray]:
    """The whole loop's outputs with the drive input ``d`` (those of the command ``Y_command``, changed
    in place, plus those of ``d`` from rest): the u columns the controller's voltages, and the drive
    ``u + d`` at the plant."""
    with np.errstate(over="ignore", invalid="ignore"):
        Y_command += simulate(of_d, d, None, block=block)[0]
    drive = Y_command[:, 6:8].copy()
    Y_command[:, 6:8] -= d
    return Y_command, drive


@dataclass
class _SolvedLoop:
    """The lifted solve of the loop, before its verification (one row per tick).

    Attributes
    ----------
    qv_um : (n, 4) solved scanner states [q_x, q_y, v_x, v_y] (µm, µm/ms)
    u_v : (n, 2) solved voltages (V; NaN from ``n_u`` on)
    drive_v : (n, 2) or None, the drive the solve used (None: linear drive chain)
    chained_v : (n, 2) or None, the drive chain of the solved voltages (None: linear, or diverged)
    drive_iterations : int, rounds of the drive chain's fixed point (0: linear chain)
    spectral_radius : float, of the closed loop
    colmax : ndarray, max |output| per output column (NaN / inf propagate)
    u_hold_v : (2,) the static voltage at the start (V)
    n_done : int, valid rows (n unless diverged)
    n_u : int, rows with a voltage (the bad tick has none)
    message : str, divergence message ('' when none)
    """

    qv_um: np.ndarray
    u_v: np.ndarray
    drive_v: np.ndarray | None
    chained_v: np.ndarray | None
    drive_iterations: int
    spectral_radius: float
    colmax: np.ndarray
    u_hold_v: np.ndarray
    n_done: int
    n_u: int
    message: str


def _check_applicable(stage, tick_map: TickMap | None, verify: str) -> TickMap:
    """The tick map to solve with; ConfigError for an unknown ``verify`` or a map that is not linear."""
    require_choice("verify", verify, VERIFY_MODES)
    tm = scanner_tick_map(stage) if tick_map is None else tick_map
    if not tm.linear:
        raise ConfigError(f"the linear loop solver does not apply: {tm.reason}")
    return tm


def _reset_at_rest(stage, controller, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reset the stage and the controller at rest at ``start`` (as the tick loop); returns the static
    voltage (V) and the controller's state (empty in mode "open")."""
    stage.reset(start)
    u_hold = stage.static_voltage(start)
    controller.reset_steady(start, u_hold_v=u_hold)
    xc0 = controller.state.ravel().copy() if controller.mode == "closed" else np.zeros(0)
    return u_hold, xc0


def _stable_system(tick_map: TickMap, stage, controller, noise: bool, force: bool):
    """The closed loop and its spectral radius; ConfigError when it is unstable (unless ``force``)."""
    sys_ = closed_loop_system(tick_map, stage.config, controller, noise=noise)
    rho = spectral_radius(sys_.sys)
    if controller.mode == "closed" and rho >= 1.0 and not force:
        raise ConfigError(
            f"the closed loop (MuJoCo tick map) is unstable (spectral radius {rho:.6f} >= 1); "
            "choose controller gains inside the stability margins (controller.* parameters; "
            "scenarios/controller_design.py reports the margins)"
        )
    return sys_, rho


def _lifted_outputs(stage, tick_map, controller, sys_, inputs, x0, u_hold, noise: bool, block: int, threads: int):
    """The loop's outputs over the run: one lifted solve under a linear drive chain, else the chain's
    fixed point (:func:`_solve_with_drive`); returns (outputs, drive, chained drive, solves)."""
    if stage.drive.identity:
        with np.errstate(over="ignore", invalid="ignore"):
            Y, _ = simulate(sys_.sys, inputs, x0, block=block)
        return Y, None, None, 0
    return _solve_with_drive(stage, tick_map, controller, inputs, x0, u_hold, noise, block, threads)


def _first_bad_ticks(Y: np.ndarray, limit_um: float) -> tuple[int, int, np.ndarray]:
    """As the tick loop: the first tick whose position is beyond ``limit_um`` or whose reading is not
    finite, the first with a non-finite voltage (``len(Y)`` when none), and max |output| per column."""
    n = len(Y)
    y_s, qv_s, u_s = Y[:, 0:2], Y[:, 2:6], Y[:, 6:8]
    colmax = np.abs(Y).max(axis=0)  # one pass over the contiguous output; NaN / inf propagate
    if float(colmax[2:4].max()) < limit_um and np.isfinite(colmax[[0, 1, 6, 7]]).all():
        return n, n, colmax  # (NaN fails the first test)
    bad_p = ~(
        (np.abs(qv_s[:, 0]) < limit_um)
        & (np.abs(qv_s[:, 1]) < limit_um)
        & np.isfinite(y_s[:, 0])
        & np.isfinite(y_s[:, 1])
    )
    bad_u = ~(np.isfinite(u_s[:, 0]) & np.isfinite(u_s[:, 1]))
    kp = int(np.argmax(bad_p)) if bad_p.any() else n
    ku = int(np.argmax(bad_u)) if bad_u.any() else n
    return kp, ku, colmax


def _divergence(kp: int, ku: int, n: int, qv_s: np.ndarray, limit_um: float, fs_hz: float) -> tuple[int, str]:
    """Valid rows and the divergence message ('' when none) from the first bad ticks."""
    if kp < n and kp <= ku:
        p = qv_s[kp, :2]
        return kp + 1, (
            f"scanner diverged at t = {kp / fs_hz:.6f} s: position {p.tolist()} µm (limit ±{limit_um:g} µm, "
            f"10x the range) or non-finite sensor reading"
        )
    if ku < n:
        return ku + 1, f"non-finite controller voltage at t = {ku / fs_hz:.6f} s"
    return n, ""


def _solve(
    stage, controller, tick_map: TickMap, cmd: np.ndarray, start: np.ndarray, force: bool, block: int, threads: int
):
    """The lifted solve from rest at ``start`` under ``cmd``, cut where it diverges (:class:`_SolvedLoop`)."""
    n = len(cmd)
    u_hold, xc0 = _reset_at_rest(stage, controller, start)
    noise = sensor_noise_um(stage, n)
    sys_, rho = _stable_system(tick_map, stage, controller, noise is not None, force)
    x0 = initial_state(sys_, start, xc0)
    inputs = cmd if noise is None else np.hstack([cmd, noise])
    Y, drive_s, chained_s, drive_iterations = _lifted_outputs(
        stage, tick_map, controller, sys_, inputs, x0, u_hold, noise is not None, block, threads
    )
    qv_s, u_s = Y[:, 2:6], Y[:, 6:8]
    limit = stage.divergence_limit_um
    kp, ku, colmax = _first_bad_ticks(Y, limit)
    n_done, message = _divergence(kp, ku, n, qv_s, limit, controller.fs_hz)
    n_u = n_done if not message else n_done - 1  # the bad tick has no voltage
    if n_u < n:
        u_s = u_s.copy()
        u_s[n_u:] = np.nan
    return _SolvedLoop(qv_s, u_s, drive_s, chained_s, drive_iterations, rho, colmax, u_hold, n_done, n_u, message)


def _replay_segments(n_done: int, verify: str, threads: int) -> list[tuple[int, int]]:
    """The tick segments the verification replays: all ticks (``"full"``) or a sample of them."""
    if n_done <= 1:
        return []
    if verify == "full":
        return _segments(n_done, max(1, threads))
    return _sample_segments(n_done)


def _covered_ticks(n_done: int, segs: list[tuple[int, int]]) -> np.ndarray:
    """Whether each tick's position was replayed (tick 0, the reset state, always is)."""
    covered = np.zeros(n_done, bool)
    covered[0] = True
    for a, b in segs:
        covered[a + 1 : b + 1] = True
    return covered


def _reported_positions(verify: str, true_rep: np.ndarray, sv: _SolvedLoop, start: np.ndarray) -> np.ndarray:
    """The positions the solution reports: the replayed ones (``"full"``), else the solved ones."""
    if verify == "full":
        return true_rep
    true_out = sv.qv_um[: sv.n_done, :2].copy()
    true_out[0] = start
    return true_out


def _recompute_loop(stage, controller, cmd, true_um, start, sv: _SolvedLoop) -> tuple[np.ndarray, np.ndarray]:
    """The sensor readings of ``true_um`` and the controller's voltages for them (from rest at ``start``)."""
    sensor_rep = stage.sensors.block(true_um, initial_um=start)
    controller.reset_steady(start, u_hold_v=sv.u_hold_v)
    n_u = sv.n_u
    u_chk = controller.simulate(cmd[:n_u], sensor_rep[:n_u]) if n_u > 0 else np.empty((0, 2))
    return sensor_rep, u_chk


def _peaks(sv: _SolvedLoop, n: int) -> tuple[float, float]:
    """Peak |position| (µm) and |voltage| (V) of the solve, at least 1, that scale the tolerances."""
    n_done, n_u = sv.n_done, sv.n_u
    if n_done == n and n_u == n:  # nothing diverged: the column maxima are finite
        return max(1.0, float(sv.colmax[2:4].max())), max(1.0, float(sv.colmax[6:8].max()))
    peak_um = max(1.0, float(np.nanmax(np.abs(sv.qv_um[:n_done, :2])))) if n_done else 1.0
    peak_v = max(1.0, float(np.nanmax(np.abs(sv.u_v[:n_u])))) if n_u else 1.0
    return peak_um, peak_v


def _voltage_residual(stage, sv: _SolvedLoop, u_chk: np.ndarray, peak_v: float) -> tuple[np.ndarray, float]:
    """|u recomputed - u solved| per tick (and, under the drive chain, |chain(u) - drive used|) with
    its tolerance (V)."""
    n_u = sv.n_u
    d_v = _row_max_abs(u_chk - sv.u_v[:n_u])
    tol_v = VOLTAGE_TOL_V * peak_v
    if sv.drive_v is not None:  # the drive the solve used must be the chain's of the solved voltages
        tol_v = DRIVE_TOL_V * peak_v  # to the fixed point's own tolerance
        chained_s = sv.chained_v
        if chained_s is None:  # diverged: the chain of what was solved before the bad tick
            chained_s = stage.drive.apply(sv.u_v[:n_u], sv.u_hold_v)
        d_v = np.maximum(d_v, _row_max_abs(chained_s[:n_u] - sv.drive_v[:n_u]))
    return d_v, tol_v


def _raise_on_disagreement(sol: LinearSolution, d_um, d_v, tol_um, tol_v, warned: bool, fs_hz: float) -> None:
    """:class:`VerificationError` at the first tick where the replay or the recomputed voltage disagrees."""
    n_done = sol.n_done
    bad = ~(d_um <= tol_um)  # NaN counts as bad
    bad_v = ~(d_v <= tol_v)
    if warned or bad.any() or bad_v.any():
        k = min(int(np.argmax(bad)) if bad.any() else n_done, int(np.argmax(bad_v)) if bad_v.any() else n_done)
        what = "MuJoCo warnings during the replay; " if warned else ""
        raise VerificationError(
            f"{what}the MuJoCo replay of the solved loop disagrees: max |true replayed - solved| = "
            f"{sol.replay_diff_nm:.3g} nm (tolerance {tol_um * 1e3:.3g} nm), max |u recomputed - solved| = "
            f"{sol.residual_v:.3g} V (tolerance {tol_v:.3g} V); first bad tick {k} (t = {k / fs_hz:.6f} s)",
            k,
            sol,
        )


def solve_closed_loop(
    stage,
    controller,
    cmd_um: np.ndarray,
    start_xy_um,
    tick_map: TickMap | None = None,
    threads: int = 2,
    force: bool = False,
    progress=None,
    block: int = BLOCK_TICKS,
    verify: str = "full",
    on_solved=None,
) -> LinearSolution:
    """Solve the closed loop of :meth:`twin.sim.runner.Runner.run` on a scanner-scene stage, and
    verify it against a MuJoCo replay.

    Parameters
    ----------
    stage : twin.model.stage.Stage
        The scanner scene; it is reset to ``start_xy_um`` (and not stepped).
    controller : controllers.discrete.DiscreteController
        Reset to its steady state at the start; left at its state after the run.
    cmd_um : (n, 2) commands (µm)
    start_xy_um : (2,) rest position at t = 0 (µm)
    tick_map : TickMap, optional (default: :func:`scanner_tick_map`)
    threads : int, threads of the verification replay
    force : bool, solve an unstable loop anyway (it diverges)
    progress : tqdm-like, optional; advanced by replayed ticks
    on_solved : callable, optional
        Called with no argument once the loop is solved, before the replay (a progress phase).
    block : int, lifted block length
    verify : {"full", "sample"}
        ``"full"``: replay every tick in MuJoCo and return the replayed positions.
        ``"sample"``: replay :data:`SAMPLE_SEGMENTS` segments of :data:`SAMPLE_TICKS`
        ticks spread over the run (a few % of the ticks, ~20x cheaper on a paper-size
        scan) and return the solved positions; the sensor and controller recomputation
        still covers every tick.

    Raises
    ------
    ConfigError
        The map is not linear, or the loop is unstable (unless ``force``).
    VerificationError
        The replay disagrees beyond tolerance (``partial`` = this solution, cut before
        the first bad tick).
    """
    tm = _check_applicable(stage, tick_map, verify)
    cmd = np.asarray(cmd_um, dtype=float)
    n = len(cmd)
    start = np.asarray(start_xy_um, dtype=float).reshape(2)
    t0 = time.perf_counter()
    sv = _solve(stage, controller, tm, cmd, start, force, block, threads)
    wall_solve = time.perf_counter() - t0
    if on_solved is not None:
        on_solved()

    # verification: replay through MuJoCo, recompute the sensor and the controller
    t1 = time.perf_counter()
    n_done, n_u = sv.n_done, sv.n_u
    segs = _replay_segments(n_done, verify, threads)
    # segment (a, b) needs the voltages u[a..b-1]: all valid (b <= n_done - 1 <= n_u)
    held = sv.u_v if sv.drive_v is None else sv.drive_v  # what the actuator got
    true_rep, warned = replay(stage, held[:n_done], sv.qv_um[:n_done], segs, threads, progress)
    true_rep[0] = start  # the reset state (exactly what the tick loop records at tick 0)
    true_out = _reported_positions(verify, true_rep, sv, start)
    sensor_rep, u_chk = _recompute_loop(stage, controller, cmd, true_out, start, sv)
    wall_verify = time.perf_counter() - t1
    d_um = np.where(_covered_ticks(n_done, segs), _row_max_abs(true_rep - sv.qv_um[:n_done, :2]), 0.0)
    peak_um, peak_v = _peaks(sv, n)
    d_v, tol_v = _voltage_residual(stage, sv, u_chk, peak_v)
    sol = LinearSolution(
        u_v=sv.u_v,
        drive_v=sv.u_v if sv.drive_v is None else sv.drive_v,
        drive_iterations=sv.drive_iterations,
        sensor_um=sensor_rep,
        true_um=true_out,
        true_solved_um=sv.qv_um[:, :2],
        u_check_v=u_chk,
        n_done=n_done,
        message=sv.message,
        residual_v=float(d_v.max()) if n_u else 0.0,
        replay_diff_nm=float(np.max(np.nan_to_num(d_um, nan=np.inf))) * 1e3 if n_done else 0.0,
        spectral_radius=sv.spectral_radius,
        wall_solve_s=wall_solve,
        wall_verify_s=wall_verify,
        replay_fraction=sum(b - a for a, b in segs) / (n_done - 1) if n_done > 1 else 1.0,
    )
    _raise_on_disagreement(sol, d_um, d_v, REPLAY_TOL_NM * 1e-3 * peak_um, tol_v, warned, controller.fs_hz)
    return sol
