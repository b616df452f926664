"""Closed-loop co-simulation of the MuJoCo stage with a discrete controller at ``fs``.

Per controller tick k (the stage's timing convention)::

    y_k  = sensor reading (physics up to t_k -> sensor bandwidth, noise, IO delay)
    u_k  = controller.step(command_k, y_k)           command = the (shaped) reference
    stage.tick(u_k)                                   u_k held (ZOH) over [t_k, t_k+1):
                                                      MuJoCo substeps -> y_{k+1}

Every signal is recorded in preallocated arrays (:class:`RunResult`): float64 for time,
sensor and true positions (the tracking error is a nm-scale difference of µm numbers),
float32 for references, commands, voltages and deflection (7 significant digits: < 1 pm at
a 6 µm radius). The same :class:`controllers.discrete.DiscreteController` runs in
:func:`twin.model.lti.simulate_closed_loop`, so the two can be compared tick by tick.

Divergence (MuJoCo warning, non-finite state or voltage, |position| > 10x the scanner
range) raises :class:`twin.core.errors.SimulationError` whose ``partial`` is the
:class:`RunResult` up to the failure, flagged ``complete=False``.

Two ways to run the same loop (``method``):

``"tick"``
    The loop above in Python, one ``Stage.tick`` per controller tick. Either scene.
``"linear"``
    The scanner scene only: the loop solved exactly through MuJoCo's own one-tick map and then
    replayed through the stage's model in C (:mod:`twin.sim.loop_solve`); the result carries
    the replayed (MuJoCo) positions and the residuals of that check. The MuJoCo replay (RK4,
    every tick) is most of its cost, a small part of it with ``verify="sample"`` (a sample of
    segments replayed); ``benchmarks/bench_fast_tier.py`` times both against the tick loop.
    The stage object itself is only reset, not stepped (its data stays at the start); the
    controller ends in its state after the run, as with ``"tick"``.
``"auto"`` (default)
    ``"linear"`` where it applies (scanner scene, model verified linear), else ``"tick"``;
    a failed linearity or replay check falls back to ``"tick"`` with a warning and the
    reason in :attr:`RunResult.method_note`.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass

import numpy as np

from twin.core.errors import ConfigError, SimulationError, require, require_choice, require_count
from twin.core.progress import close_bar, progress

#: ticks between full stage checks (MuJoCo warnings); positions are checked every tick
CHECK_EVERY = 64
#: runs longer than this many ticks get a progress bar (shorter ones take well under a second)
PROGRESS_MIN_TICKS = 20_000
#: loop methods of :meth:`Runner.run`
METHODS = ("auto", "tick", "linear")


@dataclass
class RunResult:
    """All signals of a closed-loop run, one row per controller tick.

    Attributes
    ----------
    t_s : ndarray, shape (n,)
        float64, tick times k / fs (s).
    ref_um : ndarray, shape (n, 2)
        float32, desired trajectory (µm).
    cmd_um : ndarray, shape (n, 2)
        float32, command fed to the controller (the shaped input; = ref if unshaped) (µm).
    u_v : ndarray, shape (n, 2)
        float32, voltage held from tick k to k+1 (V).
    drive_v : ndarray, shape (n, 2)
        The drive the actuator got over that tick: ``u_v`` after the stage's drive chain
        (hysteresis, creep; :mod:`twin.model.drive`), in V-equivalent; ``u_v`` itself (the
        same array) when the chain is linear.
    drive_iterations : int
        "linear" with a nonlinear drive chain: rounds of its fixed point (each solves the voltages once).
    sensor_um : ndarray, shape (n, 2)
        float64, sensor reading at tick k, used to compute u_k (µm).
    true_um : ndarray, shape (n, 2)
        float64, true scanner position at t_k (µm).
    deflection_nm : ndarray, shape (n,)
        float32, lever deflection at t_k (nm; NaN in the scanner scene).
    fs_hz : float
        Controller tick rate (Hz), the stage's ``physics.fs_hz``.
    complete : bool
        False when the run stopped early (rows beyond ``n_done`` are invalid and have been
        cut off).
    message : str
        Why it stopped.
    wall_s : float
        Wall-clock time of the run (s); NaN until measured.
    method : str
        The loop that ran: "tick" (Stage.tick per tick) or "linear" (:mod:`twin.sim.loop_solve`:
        solved through MuJoCo's tick map, replayed in MuJoCo).
    residual_v : float
        "linear": max |voltage recomputed by the controller from the replayed sensor - solved
        voltage| (V); 0 for "tick" (its voltages are the controller's).
    replay_diff_nm : float
        "linear": max |replayed - solved true position| (nm); 0 for "tick" (its positions are
        MuJoCo's stepped state).
    replay_fraction : float
        "linear": fraction of the ticks replayed in MuJoCo (1 with ``verify="full"``); 1 for
        "tick".
    method_note : str
        Why "auto" fell back to "tick" (empty otherwise).
    """

    t_s: np.ndarray
    ref_um: np.ndarray
    cmd_um: np.ndarray
    u_v: np.ndarray
    sensor_um: np.ndarray
    true_um: np.ndarray
    deflection_nm: np.ndarray
    fs_hz: float
    complete: bool = True
    message: str = ""
    wall_s: float = math.nan
    method: str = "tick"
    residual_v: float = 0.0
    replay_diff_nm: float = 0.0
    replay_fraction: float = 1.0
    method_note: str = ""
    drive_v: np.ndarray | None = None
    drive_iterations: int = 0

    def __post_init__(self):
        if self.drive_v is None:
            self.drive_v = self.u_v

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    @classmethod
    def allocate(cls, n: int, fs_hz: float) -> "RunResult":
        """A result of ``n`` rows to be filled: tick times set, the references uninitialised, the
        voltages, positions and deflection NaN.

        Parameters
        ----------
        n : int
            Number of controller ticks (rows).
        fs_hz : float
            Controller tick rate (Hz); ``t_s = k / fs_hz``.
        """
        return cls(
            t_s=np.arange(n, dtype=np.float64) / fs_hz,
            ref_um=np.empty((n, 2), np.float32),
            cmd_um=np.empty((n, 2), np.float32),
            u_v=np.full((n, 2), np.nan, np.float32),
            sensor_um=np.full((n, 2), np.nan, np.float64),
            true_um=np.full((n, 2), np.nan, np.float64),
            deflection_nm=np.full(n, np.nan, np.float32),
            fs_hz=fs_hz,
        )

    def truncate(self, n: int, message: str) -> "RunResult":
        """Keep the first ``n`` rows and flag the result incomplete (in place; returns ``self``).

        Parameters
        ----------
        n : int
            Number of rows (ticks) to keep.
        message : str
            Why the run stopped early, stored in :attr:`message`.
        """
        same = self.drive_v is self.u_v
        for name in ("t_s", "ref_um", "cmd_um", "u_v", "sensor_um", "true_um", "deflection_nm", "drive_v"):
            setattr(self, name, getattr(self, name)[:n])
        if same:
            self.drive_v = self.u_v
        self.complete = False
        self.message = message
        return self

    @property
    def nbytes(self) -> int:
        """Memory held by the signal arrays (bytes)."""
        extra = 0 if self.drive_v is self.u_v else self.drive_v.nbytes
        return extra + sum(
            getattr(self, k).nbytes for k in ("t_s", "ref_um", "cmd_um", "u_v", "sensor_um", "true_um", "deflection_nm")
        )


class _SolveThenCheck:
    """The linear loop's two phases as two bars of ticks: the solve (its ``n`` ticks at once, when
    solved), then the MuJoCo replay that checks it, tick by tick (``update``)."""

    def __init__(self, n: int, replayed: int, desc: str, enabled: bool):
        self.n, self.replayed, self.desc, self.enabled = n, replayed, desc, enabled
        self.bar = progress(n, f"{desc}: loop solve", unit="tick", enabled=enabled)

    def solved(self) -> None:
        self.bar.update(self.n)
        self.bar.close()
        self.bar = progress(self.replayed, f"{self.desc}: MuJoCo check", unit="tick", enabled=self.enabled)

    def update(self, k: int) -> None:
        self.bar.update(k)

    def __enter__(self) -> "_SolveThenCheck":
        return self

    def __exit__(self, *exc) -> bool:
        close_bar(self.bar, failed=exc[0] is not None)
        return False


class Runner:
    """Co-simulates a :class:`twin.model.stage.Stage` and a :class:`controllers.discrete.DiscreteController`.

    Parameters
    ----------
    stage : Stage
        Either scene; its ``fs_hz`` must equal the controller's.
    controller : DiscreteController
    show_progress : bool
        Progress bar for long runs (shown after 2 s of work).
    method : {"auto", "tick", "linear"}
        How the loop is run (module docstring); ``"linear"`` needs a scanner-scene stage
        whose model is linear, ``"auto"`` picks it when it applies.
    threads : int, optional
        Threads of the ``"linear"`` method's MuJoCo replay (default: CPUs, at most 4).
    verify : {"full", "sample"}
        ``"linear"`` method: replay every tick through MuJoCo (default; the result holds the
        replayed positions) or only a sample of segments (a few % of the ticks, for speed;
        the result holds the solved positions). :func:`twin.sim.loop_solve.solve_closed_loop`.
    """

    def __init__(
        self,
        stage,
        controller,
        show_progress: bool = True,
        method: str = "auto",
        threads: int | None = None,
        verify: str = "full",
    ):
        from twin.sim.loop_solve import VERIFY_MODES

        require(
            abs(stage.fs_hz - controller.fs_hz) <= 1e-9 * stage.fs_hz,
            f"controller rate {controller.fs_hz:g} Hz must equal the stage's physics.fs_hz = {stage.fs_hz:g} Hz",
        )
        require_choice("method", method, METHODS)
        threads = min(4, os.cpu_count() or 1) if threads is None else threads
        threads = require_count("threads", threads, minimum=1, maximum=64)
        require_choice("verify", verify, VERIFY_MODES)
        self.verify = verify
        self.stage = stage
        self.controller = controller
        self.show_progress = show_progress
        self.method = method
        self.threads = threads
        self._tick_map = None

    @property
    def linear_controller(self) -> bool:
        """Whether the controller is linear with a known state-space form (``ss()``): the
        built-in one or a python-control ``StateSpace`` (:mod:`controllers.custom`)."""
        return callable(getattr(self.controller, "ss", None))

    def tick_map(self):
        """The stage's one-tick MuJoCo map and its linearity verdict (:func:`twin.sim.loop_solve.scanner_tick_map`,
        computed once per runner)."""
        from twin.sim.loop_solve import scanner_tick_map

        if self._tick_map is None:
            self._tick_map = scanner_tick_map(self.stage)
        return self._tick_map

    def check_stable(self, force: bool = False) -> float:
        """Spectral radius of the LTI closed loop of this stage's configuration and controller
        (raises :class:`ConfigError` when unstable unless ``force``).

        0 without a check: an open-loop controller, or one without a state-space form
        (:attr:`linear_controller`).

        Parameters
        ----------
        force : bool
            Return the spectral radius of an unstable loop instead of raising.
        """
        from twin.model.lti import StagePlant, check_stable, closed_loop

        if self.controller.mode != "closed" or not self.linear_controller:
            return 0.0
        plant = StagePlant.from_stage_config(self.stage.config)
        return check_stable(closed_loop(plant, self.controller), "closed loop (LTI model of the stage)", force)

    def run(
        self,
        ref_um: np.ndarray,
        cmd_um: np.ndarray | None = None,
        start_xy_um=None,
        force: bool = False,
        desc: str = "closed loop",
        method: str | None = None,
    ) -> RunResult:
        """Run the closed loop over a reference (n, 2) in µm, one row per tick.

        Parameters
        ----------
        ref_um : (n, 2) desired trajectory (recorded; the tracking error is against it)
        cmd_um : (n, 2), optional. What the controller is given (e.g. a shaped input);
            default ``ref_um``.
        start_xy_um : (2,), optional. Rest position at t = 0 (default ``cmd_um[0]``); the
            controller starts at its matching steady state.
        force : bool. Run even if the LTI model of the loop is unstable.
        desc : str. Progress-bar label.
        method : {"auto", "tick", "linear"}, optional. Overrides the runner's ``method``.

        Raises
        ------
        ConfigError
            Bad shapes or non-finite inputs; an unstable loop (unless ``force``);
            ``method="linear"`` on a stage where it does not apply.
        SimulationError
            Divergence; ``partial`` holds the :class:`RunResult` so far (``complete=False``).
            With ``method="linear"`` also a failed replay check (``partial`` cut before the
            first tick that disagrees).
        """
        ref = np.asarray(ref_um, dtype=np.float64)
        require(
            ref.ndim == 2 and ref.shape[1] == 2 and len(ref) >= 1,
            f"ref_um must have shape (n, 2) with n >= 1, got {ref.shape}",
        )
        cmd = ref if cmd_um is None else np.asarray(cmd_um, dtype=np.float64)
        require(cmd.shape == ref.shape, f"cmd_um must have the shape of ref_um {ref.shape}, got {cmd.shape}")
        require(bool(np.all(np.isfinite(ref)) and np.all(np.isfinite(cmd))), "ref_um/cmd_um contain non-finite values")
        self.check_stable(force)
        method = self.method if method is None else method
        require_choice("method", method, METHODS)
        start = cmd[0] if start_xy_um is None else np.asarray(start_xy_um, dtype=float).reshape(2)
        note = ""
        if not self.linear_controller:
            if method == "linear":
                raise ConfigError(
                    "method='linear' needs a linear controller (the built-in one or a StateSpace); "
                    f"{getattr(self.controller, 'name', type(self.controller).__name__)} is a Python "
                    "object"
                )
            note = (
                f"controller {getattr(self.controller, 'name', type(self.controller).__name__)} is a Python "
                "object: the loop ran tick by tick through MuJoCo (no LTI fast path)"
            )
            method = "tick"
        if method != "tick":
            tm = self.tick_map()
            if tm.linear:
                from twin.sim.loop_solve import VerificationError

                try:
                    return self._run_linear(ref, cmd, start, force, desc, tm)
                except VerificationError as exc:
                    if method == "linear":
                        raise self._verification_failure(exc, ref, cmd) from None
                    note = f"linear solve rejected, ran tick by tick: {exc}"
                    warnings.warn(note, RuntimeWarning, stacklevel=2)
            elif method == "linear":
                raise ConfigError(f"method='linear' does not apply to this stage: {tm.reason}")
            elif self.stage.scene == "scanner":  # a scanner model that should have been linear
                note = f"linear solve not applicable, ran tick by tick: {tm.reason}"
                warnings.warn(note, RuntimeWarning, stacklevel=2)
        try:
            res = self._run_tick(ref, cmd, start, desc)
        except SimulationError as exc:
            if exc.partial is not None:
                exc.partial.method_note = note
            raise
        res.method_note = note
        return res

    # -- "linear": solved through MuJoCo's tick map, verified by a MuJoCo replay ---------------
    def _result_from_solution(self, sol, ref, cmd, n_rows: int) -> RunResult:
        res = RunResult.allocate(len(ref), self.stage.fs_hz)
        res.ref_um[:] = ref
        res.cmd_um[:] = cmd
        k = min(n_rows, sol.n_done)
        res.u_v[:k] = sol.u_v[:k]
        if sol.drive_v is not sol.u_v:
            res.drive_v = np.full(res.u_v.shape, np.nan)
            res.drive_v[:k] = sol.drive_v[:k]
            res.drive_iterations = sol.drive_iterations
        res.sensor_um[:k] = sol.sensor_um[:k]
        res.true_um[:k] = sol.true_um[:k]
        res.method = "linear"
        res.residual_v = sol.residual_v
        res.replay_diff_nm = sol.replay_diff_nm
        res.replay_fraction = sol.replay_fraction
        return res

    def _run_linear(self, ref, cmd, start, force, desc, tick_map) -> RunResult:
        import time

        from twin.sim.loop_solve import SAMPLE_SEGMENTS, SAMPLE_TICKS, solve_closed_loop

        n = len(ref)
        t0 = time.perf_counter()
        replayed = n - 1 if self.verify == "full" else min(n - 1, SAMPLE_SEGMENTS * SAMPLE_TICKS)
        with _SolveThenCheck(n, replayed, desc, self.show_progress and n >= PROGRESS_MIN_TICKS) as bar:
            sol = solve_closed_loop(
                self.stage,
                self.controller,
                cmd,
                start,
                tick_map=tick_map,
                threads=self.threads,
                force=force,
                progress=bar,
                verify=self.verify,
                on_solved=bar.solved,
            )
        res = self._result_from_solution(sol, ref, cmd, n)
        res.wall_s = time.perf_counter() - t0
        if sol.message:
            k = sol.n_done - 1
            res.truncate(sol.n_done, sol.message)
            raise SimulationError(
                f"{sol.message} (partial result of {sol.n_done} ticks kept, complete=False)",
                k / self.stage.fs_hz,
                partial=res,
            )
        return res

    def _verification_failure(self, exc, ref, cmd) -> SimulationError:
        sol = exc.partial
        k = max(1, exc.first_bad_tick)
        res = self._result_from_solution(sol, ref, cmd, k)
        res.truncate(k, str(exc))
        return SimulationError(
            f"{exc} (partial result of {k} ticks kept, complete=False)",
            exc.first_bad_tick / self.stage.fs_hz,
            partial=res,
        )

    # -- "tick": the stage stepped once per controller tick ---------------------------------------
    def _run_tick(self, ref, cmd, start, desc) -> RunResult:
        import time

        stage, ctrl = self.stage, self.controller
        n = len(ref)
        res = RunResult.allocate(n, stage.fs_hz)
        res.ref_um[:] = ref
        res.cmd_um[:] = cmd
        y = stage.reset(start)
        u_start = stage.static_voltage(start)
        ctrl.reset_steady(start, u_hold_v=u_start)
        limit = stage.divergence_limit_um
        lever = stage.has_lever
        sensor, true, u_rec, defl = res.sensor_um, res.true_um, res.u_v, res.deflection_nm
        step, tick, true_pos = ctrl.step, stage.tick, stage.true_position_um
        t0 = time.perf_counter()
        bar = progress(n, desc, unit="tick", enabled=self.show_progress and n >= PROGRESS_MIN_TICKS)
        k = 0
        try:
            with bar:
                chunk = 2000
                for k in range(n):
                    p = true_pos()
                    sensor[k] = y
                    true[k] = p
                    if lever:
                        defl[k] = stage.deflection_nm()
                    if not (abs(p[0]) < limit and abs(p[1]) < limit and math.isfinite(y[0]) and math.isfinite(y[1])):
                        raise SimulationError(
                            f"scanner diverged at t = {k / stage.fs_hz:.6f} s: position "
                            f"{p.tolist()} µm (limit ±{limit:g} µm, 10x the range) or "
                            f"non-finite sensor reading",
                            k / stage.fs_hz,
                        )
                    u = step(cmd[k], y)
                    if not (math.isfinite(u[0]) and math.isfinite(u[1])):
                        raise SimulationError(
                            f"non-finite controller voltage at t = {k / stage.fs_hz:.6f} s", k / stage.fs_hz
                        )
                    u_rec[k] = u
                    if k < n - 1:
                        y = tick(u[0], u[1], check=(k % CHECK_EVERY == 0))
                    if k % chunk == chunk - 1:
                        bar.update(chunk)
        except SimulationError as exc:
            res.wall_s = time.perf_counter() - t0
            res.truncate(k + 1, str(exc))
            raise SimulationError(
                f"{exc} (partial result of {k + 1} ticks kept, complete=False)", exc.time_s, partial=res
            ) from None
        res.wall_s = time.perf_counter() - t0
        self._record_drive(res, u_start)
        return res

    def _record_drive(self, res: RunResult, u_start) -> None:
        """The drive the actuator got, tick by tick (``res.drive_v``): the stage's chain applied to
        the recorded voltages from the rest drive ``u_start`` (what :meth:`Stage.tick` applied,
        tested equal), or ``u_v`` itself for a linear chain."""
        if not self.stage.drive.identity:
            res.drive_v = self.stage.drive.apply(np.asarray(res.u_v, dtype=np.float64), u_start)
