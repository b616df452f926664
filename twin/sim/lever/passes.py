"""The fast tier's second pass: lever + tip-sample contact re-stepped in MuJoCo.

The fast tier runs the closed loop on the scanner-only model at the controller rate
(cheap), then replays the recorded drive voltages through the full MJCF stage (scanner,
grating, lever, contact at 1 µs) in C with ``mujoco.rollout`` — open loop, no Python per
step. The tube does not feel nN tip forces, so the replayed scanner follows the recorded
motion (to the sub-nm difference between RK4 at 50 µs and implicitfast at 1 µs, which the
tests measure); the lever and the contact see the real scanner velocity because the
sample moves through its joints (docs/physics.md#contact-at-nm-scale: not a mocap body).

Because the replay is open loop it can be cut into time slices run in parallel threads
(``mujoco.rollout`` with one ``MjData`` per thread). Each slice starts ``overlap_s``
early from the scanner state recorded by the first pass, with the lever at rest on the
surface; the overlap is discarded. The lever's memory is ~1/(zeta w0) = 1.2 ms in free
flight and far shorter in contact, so a few ms of overlap make slices agree with the
serial pass (``benchmarks/`` and the tests measure the boundary error).

The scanner's memory is much longer (the tube mode rings for 1/(zeta wn) ~ 60 ms), so a
slice must start from the scanner state the *serial replay* has at that tick, not from the
first pass's record (RK4 at the controller rate differs from implicitfast at 1 µs by up to
~0.4 nm, and a slice started from the record rings with that offset for ~100 ms):
:func:`replay_scanner_states` computes those states exactly and cheaply from the replay's
linear scanner step map (the tube does not feel the tip). With the default
``contact="reduced"`` the replay model keeps only the pillars the tip can reach and uses
explicit tip-surface contact pairs instead of the broad phase: identical contacts, ~1.3-1.8x
fewer µs per step (``benchmarks/bench_step_cost.py``).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import rollout

from twin.core.errors import (
    ConfigError,
    SimulationError,
    require,
    require_choice,
    require_finite_positive,
    require_range,
)
from twin.core.parameters import StageConfig
from twin.model.drive import given_the_drive
from twin.model.stage import Stage
from twin.sim.lever.events import SETTLE_NM, NoRest, event_lever_pass
from twin.sim.lever.quasistatic import NoEquilibrium, check_tolerance_nm, choose_stepping, quasi_static_pass
from twin.sim.lever.replay import (
    REACH_MARGIN_UM,
    LeverReplay,
    reduced_contact_stage,
    replay_scanner_states,
    slice_plan,
    step_controls,
    units_dt_s,
)

#: pieces, and physics steps a piece, timed to predict a dense pass's wall time (:func:`predicted_dense_wall_s`)
PREDICT_PIECES, PREDICT_STEPS = 8, 250
#: a dense pass predicted to take longer than this (s) is warned about, with what cuts it
DENSE_WARN_S = 120.0
#: how the lever pass computes the samples (see :func:`lever_pass`)
STEPPINGS = ("auto", "dense", "events", "quasi-static")
#: what ``lever_pass(contact=...)`` accepts
CONTACTS = ("reduced", "stock", "one")


def steps_slices(config: StageConfig, stepping: str) -> bool:
    """Whether a lever pass of ``stepping`` may step time slices: the dense pass, and on a sample
    without square pillars the surface passes, which give way to dense when their check fails.

    Parameters
    ----------
    config : StageConfig
        The stage configuration (its sample).
    stepping : str
        The stepping (one of :data:`STEPPINGS`).
    """
    from twin.model.samples import build_sample, pillars_of

    return stepping == "dense" or pillars_of(build_sample(config)) is None


@dataclass
class LeverPassResult:
    """Samples of the lever pass at ``sample_hz``.

    Attributes
    ----------
    t_s : ndarray, shape (m,)
        Sample times (s), t = 0 at the first tick of ``u_v``.
    true_um : ndarray, shape (m, 2)
        Scanner displacement in the replay (µm).
    deflection_nm : ndarray, shape (m,)
        Lever deflection (nm).
    sample_hz : float
        Acquisition rate (Hz).
    slices : int
        Number of time slices used (windows with ``stepping="events"``).
    complete : bool
        False when the pass stopped on a MuJoCo problem.
    message : str
        What the problem was (empty for a complete pass).
    events : EventPlan, dict or None
        :class:`twin.sim.lever.events.EventPlan` of an event-driven pass (None when dense); for
        the constant-force events pass a dict (``windows``, ``stepped_fraction``, ``extended_ticks``).
    quasi_static : QuasiStaticCheck, SurfaceCheck or None
        :class:`twin.sim.lever.quasistatic.QuasiStaticCheck` of a quasi-static pass on square pillars,
        :class:`twin.sim.lever.surface.SurfaceCheck` of one on any other sample (also kept when the
        check refused the table and the pass fell back to events, or to dense).
    stepping : str
        How the samples were computed ("dense", "events" or "quasi-static").
    auto : AutoChoice or None
        :class:`twin.sim.lever.quasistatic.AutoChoice` of a ``stepping="auto"`` pass (None otherwise).
    tip_deflection_nm : ndarray, shape (m,), or None
        The tip's own deflection (nm), with ``lever.second_mode`` (where the optical lever's reading
        ``deflection_nm`` differs from it), from the dense, event-driven and quasi-static passes (not
        the Dask slices of :mod:`twin.sim.lever.distributed`); None otherwise.
    z_nm : ndarray, shape (m,), or None
        The z extension at the samples (nm, + = sample lifted), of a constant-force pass
        (:mod:`twin.sim.lever.constant_force`); None at constant height.
    predicted_wall_s : float or None
        A dense pass on a sample without square pillars: its wall time predicted before it ran
        (:func:`predicted_dense_wall_s`, s); None otherwise.
    """

    t_s: np.ndarray
    true_um: np.ndarray
    deflection_nm: np.ndarray
    sample_hz: float
    slices: int = 1
    complete: bool = True
    message: str = ""
    events: object = None
    quasi_static: object = None
    stepping: str = "dense"
    auto: object = None
    z_nm: np.ndarray | None = None
    tip_deflection_nm: np.ndarray | None = None
    predicted_wall_s: float | None = None


@dataclass(frozen=True)
class WindowTolerances:
    """The tolerances of the event-driven and quasi-static passes (:func:`lever_pass`'s keywords).

    Attributes
    ----------
    settle_nm : float
        Rest tolerance (nm) that ends a window (``settle_nm``).
    margin_nm : float
        Distance beyond the tip radius at which a window opens (nm, ``event_margin_nm``).
    rms_tol_nm, max_tol_nm : float
        The largest scan rms and single-sample deviation (nm) of the quasi-static table from the
        stepped windows that its check accepts (``quasi_static_rms_nm``, ``quasi_static_max_nm``).
    """

    settle_nm: float
    margin_nm: float
    rms_tol_nm: float
    max_tol_nm: float

    def check(self, stepping: str) -> None:
        """Raise :class:`ConfigError` for a tolerance out of range that ``stepping`` uses.

        Parameters
        ----------
        stepping : str
            The stepping; ``"dense"`` uses none.
        """
        if stepping in ("quasi-static", "auto"):
            check_tolerance_nm("quasi_static_rms_nm", self.rms_tol_nm)
            check_tolerance_nm("quasi_static_max_nm", self.max_tol_nm)
        if stepping in ("events", "quasi-static", "auto"):
            require_finite_positive("settle_nm", self.settle_nm, "nm")
            require_range("event_margin_nm", self.margin_nm, 0, 1000, "nm")


def _windowed_result(replay: LeverReplay, g, true, defl, plan, stepping: str, choice=None) -> LeverPassResult:
    """The samples of an event-driven or quasi-static pass as a LeverPassResult."""
    return LeverPassResult(
        t_s=g * units_dt_s(replay.stage),
        true_um=true,
        deflection_nm=defl,
        sample_hz=replay.stage.sample_hz,
        slices=len(plan.windows),
        events=plan,
        stepping=stepping,
        auto=choice,
        tip_deflection_nm=plan.tip_nm,
    )


def _events(replay: LeverReplay, tol: WindowTolerances, threads, progress, on_block, choice=None):
    """The event-driven pass (:func:`twin.sim.lever.events.event_lever_pass`) as a LeverPassResult.

    With auto's ``choice`` it steps the windows auto planned, and a lever that rests so rarely that
    its windows step more than a dense pass raises :class:`NoRest`.
    """
    try:
        g, true, defl, plan = event_lever_pass(
            replay,
            threads=threads,
            margin_nm=tol.margin_nm,
            settle_nm=tol.settle_nm,
            progress=progress,
            on_block=on_block,
            planned=choice.planned if choice is not None else None,
            max_stepped_fraction=None if choice is None else 1.0,
        )
    except NoRest:
        raise
    except SimulationError as exc:
        raise SimulationError(str(exc), exc.time_s, partial=None) from None
    return _windowed_result(replay, g, true, defl, plan, "events", choice)


def _quasi_static(replay: LeverReplay, tol: WindowTolerances, threads, progress, on_block, choice=None):
    """The quasi-static pass (:mod:`twin.sim.lever.quasistatic`), or the event pass if its check fails
    (with auto's ``choice``, as :func:`_events`)."""
    try:
        g, true, defl, plan, check = quasi_static_pass(
            replay,
            threads=threads,
            margin_nm=tol.margin_nm,
            settle_nm=tol.settle_nm,
            rms_tol_nm=tol.rms_tol_nm,
            max_tol_nm=tol.max_tol_nm,
            progress=progress,
            on_block=on_block,
            windows_plan=choice.planned if choice is not None else None,
        )
    except NoEquilibrium as exc:
        check, why = None, f"quasi-static lever: {exc}"
    except NoRest:
        raise
    except SimulationError as exc:
        raise SimulationError(str(exc), exc.time_s, partial=None) from None
    else:
        if check.accepted:
            res = _windowed_result(replay, g, true, defl, plan, "quasi-static", choice)
            res.quasi_static = check
            return res
        why = f"{check.describe()}: the lever does not follow the surface quasi-statically here"
    warnings.warn(
        f"{why}; stepping every window in MuJoCo instead (lever_stepping='events')", RuntimeWarning, stacklevel=3
    )
    if progress is not None:
        progress.restart("lever + contact pass (events)")  # the check's windows were a part of the work
    res = _events(replay, tol, threads, progress, on_block, choice)
    res.quasi_static = check
    return res


def lever_pass(
    config: StageConfig,
    u_v: np.ndarray,
    start_xy_um=(0.0, 0.0),
    start_vel_um_s=(0.0, 0.0),
    sample_hz: float | None = None,
    *,
    scanner_xy_um: np.ndarray | None = None,
    scanner_vel_um_s: np.ndarray | None = None,
    slices: int = 1,
    overlap_s: float = 5e-3,
    threads: int = 1,
    block_steps: int = 100_000,
    progress=None,
    stage: Stage | None = None,
    on_block=None,
    starts: str = "replay",
    contact: str = "reduced",
    stepping: str = "dense",
    settle_nm: float = SETTLE_NM,
    event_margin_nm: float = 2.0,
    quasi_static_rms_nm: float = 0.05,
    quasi_static_max_nm: float = 1.0,
) -> LeverPassResult:
    """Replay drive voltages ``u_v`` (n, 2), one row per controller tick, through the full stage.

    Parameters
    ----------
    config : StageConfig
        The configuration the scanner pass used (its drive chain is not applied again:
        :func:`twin.model.drive.given_the_drive`).
    u_v : (n, 2) array
        The drive held from tick k to k+1 (V): what the actuator got, after the drive chain
        (``RunResult.drive_v``; the controller's voltages when the chain is linear).
    start_xy_um, start_vel_um_s : (2,)
        Scanner displacement (µm) and velocity (µm/s) at the first tick (serial pass).
    sample_hz : float, optional
        Acquisition rate (default the controller rate); must divide the 1 MHz physics rate.
    scanner_xy_um, scanner_vel_um_s : (n, 2) arrays, optional
        Scanner state recorded at every tick by the first pass. With ``starts="replay"``
        only their first rows are used (as the start); ``starts="record"`` starts every
        slice from them (the previous behaviour).
    slices : int
        Number of time slices (1 = one serial replay).
    overlap_s : float
        Warm-up before each slice start (s), discarded.
    threads : int
        Threads for ``mujoco.rollout`` (slices run concurrently).
    block_steps : int
        Physics steps per rollout call of the dense pass (bounds memory).
    progress : twin.core.progress.FractionProgress, optional
        Told the fraction of the pass done (``fraction(done, of)``; ``restart`` when a pass gives
        way to dense stepping).
    stage : Stage, optional
        A stage with the lever (``scene="lever"``) to reuse (saves compiling the model).
    starts : {"replay", "record"}
        Scanner state of each slice: the exact state of the serial replay at its start tick
        (:func:`replay_scanner_states`, default) or the first pass's record.
    contact : {"reduced", "stock", "one"}
        Model built when ``stage`` is not given: :func:`reduced_contact_stage` (default;
        pillars pruned to the replayed reach, explicit contact pairs) or the stock stage;
        ``"one"``: the reduced stage with its tip meeting one face, the tangent plane of the
        tip-convolved surface under it, posed at every step (:mod:`twin.sim.lever.one_contact`:
        no height-field prisms sharing the load; dense stepping from the serial replay only,
        stepped in Python, one slice after another).
    on_block : callable, optional
        ``on_block(sample_index, deflection_nm)`` after every block with the acquisition
        samples just computed (their indices j, at t = j / sample_hz, and values), so an
        image can be drawn while the pass runs (slices fill in several places at once).
    stepping : {"dense", "events", "quasi-static", "auto"}
        ``"auto"`` chooses quasi-static or events from the scan before any stepping
        (:func:`twin.sim.lever.quasistatic.choose_stepping`; on a sample without box pillars
        :func:`surface_choice`, or dense); ``"dense"`` (default) steps every 1 µs of the scan;
        ``"events"`` steps only the windows around pillar edges until the lever is back at rest
        (:mod:`twin.sim.lever.events`; ``slices``, ``overlap_s`` and ``starts`` do not apply:
        every window starts from the serial replay's scanner state), on any other sample the
        windows where the lever lags its surface, on one contact
        (:mod:`twin.sim.lever.surface_events`); ``"quasi-static"`` takes the deflection from
        MuJoCo's static contact equilibrium and steps only a sample of the windows, to check it
        (:mod:`twin.sim.lever.quasistatic`, :mod:`twin.sim.lever.surface`); if the check fails
        it warns and runs ``"events"`` (pillars) or dense.
    settle_nm, event_margin_nm : float
        ``stepping="events"`` / ``"quasi-static"``: rest tolerance (nm) that ends a window, and
        the distance beyond the tip radius at which a window opens (nm).
    quasi_static_rms_nm, quasi_static_max_nm : float
        ``stepping="quasi-static"``: the largest scan rms and single-sample deviation (nm) of
        the table from the stepped windows that the check accepts.
    """
    u = np.asarray(u_v, dtype=float)
    config = given_the_drive(config)  # u_v is the drive after the chain
    stepping = _checked_stepping(u, slices, threads, overlap_s, starts, contact, stepping)
    tol = WindowTolerances(settle_nm, event_margin_nm, quasi_static_rms_nm, quasi_static_max_nm)
    tol.check(stepping)
    if not steps_slices(config if stage is None else stage.config, stepping):
        # the pillars' windowed passes: every window starts from the serial replay's scanner state
        slices, starts = 1, "replay"
    start, record = _scanner_record(
        len(u), slices, starts, start_xy_um, start_vel_um_s, scanner_xy_um, scanner_vel_um_s
    )
    replayed = starts == "replay" and (
        slices > 1 or stepping != "dense" or contact == "one" or (stage is None and contact == "reduced")
    )
    st, xy, vel = _replay_stage(config, stage, contact, u, start, record, replayed)
    st.set_acquisition(sample_hz)
    plan = slice_plan(len(u), slices, int(round(overlap_s * st.fs_hz)) if slices > 1 else 0)
    init = _slice_starts(st, u, plan, start, xy, vel)
    u_prev = _held_before(st, u, start[0])
    choice = surface_check = None
    if stepping != "dense" and st.pillars is None:  # any other sample: the surface pass
        replay = LeverReplay(st, u, u_prev, xy, vel, init[0])
        res, choice, surface_check = _surface(replay, tol, threads, progress, on_block, stepping)
        if res is not None:
            return res
    elif stepping != "dense":
        replay = LeverReplay(st, u, u_prev, xy, vel, init[0])
        if stepping == "auto":
            choice = choose_stepping(replay, max_tol_nm=tol.max_tol_nm, margin_nm=tol.margin_nm, threads=threads)
            stepping = choice.stepping
        if stepping in ("events", "quasi-static"):
            windowed = _events if stepping == "events" else _quasi_static
            try:
                return windowed(replay, tol, threads, progress, on_block, choice)
            except NoRest as exc:  # an underdamped contact that never or too rarely rests: auto steps every µs
                _dense_instead(exc, choice, st, progress)
    predicted, stepper = None, None
    if contact == "one":
        from twin.sim.lever.one_contact import OneContact

        stepper = OneContact(st, xy, init[0]).rollout
    elif st.pillars is None:  # a sample without pillars: its dense pass can be long; say how long first
        predicted = predicted_dense_wall_s(st, u, u_prev, xy, init[0], min(threads, len(plan)))
        _announce_dense(predicted, st, progress)
    res = _dense_pass(st, u, u_prev, init, plan, threads, block_steps, progress, on_block, stepper)
    res.predicted_wall_s = predicted
    res.auto = choice  # what auto chose (dense, or events before a tip that never rested)
    res.quasi_static = surface_check  # a surface pass's check that refused its table
    if not res.complete:
        raise SimulationError(res.message, float(res.t_s[-1]) if len(res.t_s) else 0.0, partial=res)
    return res


def _checked_stepping(u, slices, threads, overlap_s, starts, contact, stepping) -> str:
    """``stepping``, once the drive and the pass's options are checked."""
    require(
        u.ndim == 2 and u.shape[1] == 2 and len(u) >= 2 and bool(np.all(np.isfinite(u))),
        f"u_v must be a finite (n, 2) array with n >= 2, got shape {u.shape}",
    )
    most = max(1, (len(u) - 1) // 2)
    require(
        isinstance(slices, int) and 1 <= slices <= most, f"slices must be an integer in [1, {most}], got {slices!r}"
    )
    require(isinstance(threads, int) and 1 <= threads <= 64, f"threads must be an integer in [1, 64], got {threads!r}")
    require_range("overlap_s", overlap_s, 0, None, "s")
    require_choice("starts", starts, ("replay", "record"))
    require_choice("contact", contact, CONTACTS)
    require_choice("stepping", stepping, STEPPINGS)
    require(
        contact != "one" or (stepping == "dense" and starts == "replay"),
        f"contact='one' steps every µs from the serial replay: stepping='dense' and starts='replay' "
        f"(got stepping={stepping!r}, starts={starts!r})",
    )
    return stepping


def _scanner_record(n, slices, starts, start_xy_um, start_vel_um_s, scanner_xy_um, scanner_vel_um_s):
    """``((start_xy_um, start_vel_um_s), (scanner_xy_um, scanner_vel_um_s))``, checked: the start is
    the record's first row where a record is given; a record not given is None."""
    if slices > 1 and starts == "record" and (scanner_xy_um is None or scanner_vel_um_s is None):
        raise ConfigError(
            "starts='record' with slices > 1 needs scanner_xy_um and scanner_vel_um_s recorded at every tick"
        )
    for name, arr in (("scanner_xy_um", scanner_xy_um), ("scanner_vel_um_s", scanner_vel_um_s)):
        require(arr is None or np.asarray(arr).shape == (n, 2), f"{name} must have shape ({n}, 2)")
    if scanner_xy_um is not None:
        scanner_xy_um = np.asarray(scanner_xy_um, dtype=float)
        start_xy_um = scanner_xy_um[0]
    if scanner_vel_um_s is not None:
        scanner_vel_um_s = np.asarray(scanner_vel_um_s, dtype=float)
        start_vel_um_s = scanner_vel_um_s[0]
    return (start_xy_um, start_vel_um_s), (scanner_xy_um, scanner_vel_um_s)


def _replay_stage(config, stage, contact, u, start, record, replayed):
    """The replay's stage (``stage``, else the reduced contact model or the stock stage) and the scanner
    states at every tick: the serial replay's when ``replayed``, else the ``record`` (or None)."""
    st = stage if stage is not None else Stage(config, scene="lever")
    if not st.has_lever:
        raise ConfigError("lever_pass needs a stage with the lever")
    xy, vel = replay_scanner_states(st, u, *start) if replayed else record
    if stage is None and contact in ("reduced", "one"):
        reach = None
        if xy is not None:
            reach = float(np.max(np.hypot(xy[:, 0], xy[:, 1]))) + REACH_MARGIN_UM
        st = reduced_contact_stage(config, reach)
    return st, xy, vel


def _slice_starts(st, u, plan, start, xy_um, vel_um_s) -> np.ndarray:
    """MuJoCo state at the start of every slice: the scanner from the replay states (or the record,
    or ``start`` at tick 0), the lever resting; each slice counts its own time."""
    m, spec = st.model, st.state_spec
    init = np.empty((len(plan), mujoco.mj_stateSize(m, spec)))
    for k, (s0, _, _) in enumerate(plan):
        xy = start[0] if s0 == 0 or xy_um is None else xy_um[s0]
        vel = start[1] if s0 == 0 or vel_um_s is None else vel_um_s[s0]
        st.reset(xy)
        st.data.ctrl[st.act[0]], st.data.ctrl[st.act[1]] = u[s0]
        st.data.qvel[st.dadr["x"]] = vel[0] * 1e-3  # µm/s -> µm/ms
        st.data.qvel[st.dadr["y"]] = vel[1] * 1e-3
        mujoco.mj_forward(m, st.data)
        mujoco.mj_getState(m, st.data, init[k], spec)
        init[k, 0] = 0.0
    return init


def _held_before(st, u, start_xy_um) -> np.ndarray:
    """Voltage held before each tick (V); tick 0: the static voltage the stage is reset with (it is reset)."""
    st.reset(start_xy_um)
    return np.vstack([st.u_hold.reshape(1, 2), u[:-1]])


def _surface(replay: LeverReplay, tol: WindowTolerances, threads, progress, on_block, stepping: str):
    """The surface passes (:mod:`twin.sim.lever.surface`, :mod:`twin.sim.lever.surface_events`) on a
    sample without square pillars, as ``(result, choice, check)``; ``result`` None when dense stepping
    is to run instead (auto's choice, or a check that refused the table: warned), ``choice`` auto's
    :class:`AutoChoice` (None when not auto), ``check`` the pass's
    :class:`~twin.sim.lever.surface.SurfaceCheck` (None when not run)."""
    from twin.sim.lever.quasistatic import AutoChoice
    from twin.sim.lever.surface import plan_surface, surface_applies, surface_cost_steps
    from twin.sim.lever.surface_events import event_windows, planned_event_steps

    auto = stepping == "auto"
    why = "; ".join(surface_applies(replay.stage))
    if why and not auto:
        raise ConfigError(f"the {stepping} lever pass does not apply here: {why} (use dense)")
    if why:
        return None, AutoChoice("dense", f"the quasi-static surface pass does not apply: {why}"), None
    st = replay.stage
    dense_steps = (replay.n_ticks - 1) * st.substeps
    cost = surface_cost_steps(st)
    if auto and dense_steps < 2 * cost:
        reason = f"a short scan: stepping its {dense_steps} steps costs less than the check's ~{cost}"
        return None, AutoChoice("dense", reason, events_steps=0, quasi_static_steps=cost), None
    plan = plan_surface(replay)
    windows = [] if stepping == "quasi-static" else event_windows(plan.lag_nm, st.acq_steps, dense_steps)
    choice = None
    if auto:
        choice = surface_choice(plan, tol, cost, planned_event_steps(windows), dense_steps)
        if choice.stepping == "dense":
            return None, choice, None
        stepping = choice.stepping
    _announce_surface(
        progress, stepping, planned_event_steps(windows) if stepping == "events" else 0, cost, dense_steps
    )
    res, check, why = _surface_run(replay, plan, windows, tol, threads, progress, on_block, stepping, choice)
    if res is None and auto and stepping == "quasi-static" and check is not None:
        # the check refused the table: the event windows where the lever lags, if they cost less
        events = planned_event_steps(windows)
        if windows and events + cost <= EVENTS_DENSE_SHARE * dense_steps:
            warnings.warn(f"{why}; stepping its event windows instead", RuntimeWarning, stacklevel=3)
            choice = AutoChoice("events", f"{why}; its event windows instead", events_steps=events)
            _announce_surface(progress, "events", events, cost, dense_steps)
            res, check, why = _surface_run(replay, plan, windows, tol, threads, progress, on_block, "events", choice)
    if res is not None:
        return res, choice, check
    warnings.warn(f"{why}; stepping every µs in MuJoCo instead (lever_stepping='dense')", RuntimeWarning, stacklevel=3)
    if progress is not None:
        progress.restart("lever + contact pass (dense)")
    return None, choice, check


def _announce_surface(progress, stepping: str, events: int, cost: int, dense_steps: int) -> None:
    """Put the surface pass chosen, and the steps it plans to step, in its progress label."""
    if progress is not None:
        progress.restart(
            f"lever + contact pass ({stepping} on the surface: ~{events + cost:,} of the scan's {dense_steps:,} "
            "steps stepped)"
        )


#: auto steps a surface's event windows rather than every step when they (and the check) step at
#: most this share of the scan's steps (a window's step, one contact in Python, costs about what a
#: dense step of MuJoCo's height field costs on two threads: the validation page's height-map
#: benchmark)
EVENTS_DENSE_SHARE = 0.5


def surface_choice(plan, tol: WindowTolerances, cost: int, events: int, dense_steps: int):
    """Auto's :class:`AutoChoice` on a surface: quasi-static where the lever is predicted to follow it,
    else its event windows where they cost less than every step, else dense.

    Parameters
    ----------
    plan : twin.sim.lever.surface.SurfacePlan
        The surface under the scan (its predicted lag and lift-off margin).
    tol : WindowTolerances
        The pass's tolerances (``max_tol_nm``).
    cost : int
        The quasi-static pass's cost in physics steps (its check).
    events : int
        Physics steps the planned event windows step.
    dense_steps : int
        Physics steps of the scan.
    """
    from twin.sim.lever.quasistatic import AUTO_SAFETY, AutoChoice

    limit = AUTO_SAFETY * tol.max_tol_nm
    lag = plan.predicted_max_nm
    if plan.lift_off_margin <= 1.0 and lag <= limit:
        reason = f"the lever lags the surface by at most {lag:.2g} nm (predicted)"
        return AutoChoice("quasi-static", reason, predicted_max_nm=lag, quasi_static_steps=cost)
    if plan.lift_off_margin > 1.0:
        reason = (
            f"the tip would leave the surface: the surface under it falls at up to {plan.lift_off_margin:.2g}x "
            "what the preload can follow"
        )
    else:
        reason = f"the lever would lag the surface by up to {lag:.2g} nm, above {limit:g} nm"
    if events + cost <= EVENTS_DENSE_SHARE * dense_steps:
        return AutoChoice(
            "events",
            f"{reason}: MuJoCo steps the {events} steps where it lags (of {dense_steps})",
            predicted_max_nm=lag,
            events_steps=events,
            quasi_static_steps=cost,
        )
    reason = f"{reason}, and its event windows would step {events} of its {dense_steps} steps"
    return AutoChoice("dense", reason, predicted_max_nm=lag, events_steps=events)


def _surface_run(replay, plan, windows, tol, threads, progress, on_block, stepping: str, choice):
    """``(result, check, why)`` of the quasi-static or the event pass on a surface; ``result`` None
    (and ``why`` said) when its check refused it or its table could not be built."""
    from twin.sim.lever.surface import surface_pass
    from twin.sim.lever.surface_events import surface_events_pass

    run = surface_events_pass if stepping == "events" else surface_pass
    extra = {"windows": windows} if stepping == "events" else {}
    try:
        true, defl, check = run(
            replay,
            plan=plan,
            threads=threads,
            rms_tol_nm=tol.rms_tol_nm,
            max_tol_nm=tol.max_tol_nm,
            progress=progress,
            on_block=on_block,
            **extra,
        )
    except NoEquilibrium as exc:
        return None, None, f"quasi-static lever: {exc}"
    except SimulationError as exc:
        raise SimulationError(str(exc), exc.time_s, partial=None) from None
    if not check.accepted:
        return None, check, f"{check.describe()}: the lever does not follow the surface quasi-statically here"
    st = replay.stage
    res = LeverPassResult(
        t_s=np.arange(len(defl)) / st.sample_hz,
        true_um=true,
        deflection_nm=defl,
        sample_hz=st.sample_hz,
        slices=check.windows_checked + check.event_windows,
        stepping=stepping,
        quasi_static=check,
        auto=choice,
    )
    return res, check, ""


def predicted_dense_wall_s(st, u, u_prev, xy_um, first_state, parallel: int) -> float:
    """The wall time (s) a dense pass of the replay is predicted to take: :data:`PREDICT_PIECES`
    pieces of :data:`PREDICT_STEPS` physics steps spread over the scan (the tip set down on the
    surface at the replay's scanner position; its collision's cost varies over the sample), timed
    through ``mujoco.rollout`` and scaled to the scan's steps over ``parallel`` concurrent slices.

    Parameters
    ----------
    st : Stage
        The replay's stage.
    u, u_prev : ndarray, shape (n, 2)
        The voltages held from each tick, and before it (V).
    xy_um : ndarray, shape (n, 2), or None
        The replay's scanner displacement at every tick (µm); None: the first state only.
    first_state : ndarray
        The MuJoCo state at tick 0.
    parallel : int
        Slices stepped at once.
    """
    import time

    n, ns = len(u), st.substeps
    total = (n - 1) * ns
    k = min(PREDICT_STEPS, total)
    starts = [0] if xy_um is None else np.linspace(0, max(0, n - 1 - k // ns - 1), PREDICT_PIECES).astype(int)
    init = np.empty((len(starts), len(first_state)))
    for i, tick in enumerate(starts):
        if tick == 0 or xy_um is None:
            init[i] = first_state
        else:
            st.reset(xy_um[tick])  # the tip set down on the surface there
            mujoco.mj_getState(st.model, st.data, init[i], st.state_spec)
    ctrl = step_controls(st, u, u_prev, np.asarray(starts)[:, None] * ns + np.arange(k)[None, :])
    data = mujoco.MjData(st.model)
    t0 = time.perf_counter()
    rollout.rollout(st.model, data, init, ctrl, control_spec=mujoco.mjtState.mjSTATE_CTRL.value)
    per_step = (time.perf_counter() - t0) / (len(starts) * max(k, 1))
    return per_step * total / max(1, parallel)


def _announce_dense(predicted_s: float, st, progress) -> None:
    """Put the dense pass's predicted wall time in its progress label; warn, naming what cuts it,
    when it exceeds :data:`DENSE_WARN_S`."""
    if progress is not None:
        progress.restart(f"lever + contact pass (dense, ~{predicted_s:.0f} s predicted)")
    if predicted_s > DENSE_WARN_S:
        warnings.warn(
            f"the lever pass steps every {st.config.physics.contact_dt_us:g} µs of this scan in MuJoCo: predicted "
            f"{predicted_s / 60:.1f} min. Cut it with fewer curves or a shorter scan (--quick, --curves), a "
            "height map's sample.collision=probe (a one-pixel probe in the tip's place), or "
            "imaging.lever_stepping=quasi-static where the lever follows the surface",
            RuntimeWarning,
            stacklevel=3,
        )


def _dense_instead(exc: NoRest, choice, st, progress) -> None:
    """Auto's fallback from a windowed pass whose lever does not rest: warn, restart the progress
    (raise SimulationError when the stepping was not auto's choice)."""
    if choice is None:
        raise SimulationError(str(exc), exc.time_s, partial=None) from None
    warnings.warn(
        f"{exc}; stepping every physics step ({st.config.physics.contact_dt_us:g} µs) instead (lever_stepping='dense')",
        RuntimeWarning,
        stacklevel=3,  # lever_pass's caller
    )
    if progress is not None:
        progress.restart("lever + contact pass (dense)")  # the given-up pass may have stepped (and shown) windows


def _dense_pass(st, u, u_prev, init, plan, threads, block_steps, progress, on_block, stepper=None) -> LeverPassResult:
    """Every physics step of every slice through ``mujoco.rollout`` in blocks (or ``stepper(init,
    ctrl, first_steps)``, :meth:`twin.sim.lever.one_contact.OneContact.rollout`), stitched into one
    result (``complete`` False and ``message`` set when a state went non-finite)."""
    n_steps = [(b - s0) * st.substeps for (s0, _, b) in plan]
    max_steps = max(n_steps)
    datas = [mujoco.MjData(st.model) for _ in range(threads)]
    outs = [[] for _ in plan]  # per-slice rows at the acquisition steps (global step index multiple of `every`)
    state = init.copy()
    done = 0
    complete, message = True, ""
    while done < max_steps:
        nb = min(block_steps, max_steps - done)
        ctrl = _block_controls(st, u, u_prev, plan, done, nb)
        if stepper is not None:
            states = stepper(state, ctrl, [s0 * st.substeps + done for (s0, _, _) in plan])
        else:
            states, _ = rollout.rollout(
                st.model,
                datas if threads > 1 else datas[0],
                state,
                ctrl,
                control_spec=mujoco.mjtState.mjSTATE_CTRL.value,
            )
        for k, sl in enumerate(plan):
            if not _keep_block_rows(st, sl, states[k], done, n_steps[k], outs[k], on_block):
                complete, message = False, f"non-finite lever-pass state in slice {k}"
        state = states[:, -1].copy()
        done += nb
        if progress is not None:
            progress.fraction(done, max_steps)
        if not complete:
            break
    rows = _stitch_slices(st, init[0], plan, outs)
    return LeverPassResult(
        t_s=rows[:, 0] * (1.0 / (st.fs_hz * st.substeps)),
        true_um=rows[:, 1:3].copy(),
        deflection_nm=rows[:, 3] * 1e3,
        sample_hz=st.sample_hz,
        slices=len(plan),
        complete=complete,
        message=message,
        tip_deflection_nm=rows[:, 4] * 1e3 if st.lever_chain is not None else None,
    )


def _block_controls(st, u, u_prev, plan, done: int, nb: int) -> np.ndarray:
    """Controls (slices, nb, nu) of every slice for physics steps [done, done + nb) of its own count
    (:func:`step_controls`; past a slice's last tick, that tick's voltage held)."""
    ns = st.substeps
    local = np.arange(done, done + nb)
    ctrl = np.empty((len(plan), nb, st.model.nu))
    for k, (s0, _, b) in enumerate(plan):
        last = b - 1 if b > s0 else s0
        steps = s0 * ns + local
        ctrl[k] = step_controls(st, u, u_prev, np.where(steps // ns > last, last * ns + local % ns, steps))
    return ctrl


def _keep_block_rows(st, sl, states, done: int, n_steps: int, out: list, on_block) -> bool:
    """Append one slice's rows ``[global step, q_x, q_y, reading, tip]`` (µm) at the acquisition steps of a
    block to ``out``, tell ``on_block`` its kept samples; False when a state is non-finite."""
    s0, a, b = sl
    ns, every = st.substeps, st.acq_steps
    local = np.arange(done + 1, done + len(states) + 1)  # step count after each row
    glob = local + s0 * ns
    keep = (glob % every == 0) & (local <= n_steps)
    rows = states[keep]
    defl_um = st.deflection_from_states_nm(rows) * 1e-3  # the optical lever's reading
    tip_um = st.tip_deflection_from_states_um(rows)
    out.append(np.column_stack([glob[keep], rows[:, st.state_q["x"]], rows[:, st.state_q["y"]], defl_um, tip_um]))
    if on_block is not None and len(rows):
        sel = (glob[keep] > a * ns) & (glob[keep] <= b * ns)
        on_block(glob[keep][sel] // every, defl_um[sel] * 1e3)
    return bool(np.all(np.isfinite(rows)))


def _stitch_slices(st, first_state, plan, outs) -> np.ndarray:
    """Sample 0 from slice 0's initial state, then each slice's kept ticks: rows as :func:`_keep_block_rows`."""
    ns, qx, qy = st.substeps, st.state_q["x"], st.state_q["y"]
    first_row = np.array(
        [
            [
                0,
                first_state[qx],
                first_state[qy],
                st.deflection_from_states_nm(first_state) * 1e-3,
                st.tip_deflection_from_states_um(first_state),
            ]
        ]
    )
    pieces = [first_row]
    for k, (s0, a, b) in enumerate(plan):
        rows = np.concatenate(outs[k]) if outs[k] else np.empty((0, 5))
        sel = (rows[:, 0] > a * ns) & (rows[:, 0] <= b * ns)
        pieces.append(rows[sel])
    return np.concatenate(pieces)
