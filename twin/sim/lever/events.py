"""Event-driven lever pass: MuJoCo steps the contact at 1 µs only where it can change.

In constant-height contact mode the tip rests on flat, frictionless faces (the floor or a
pillar top) for most of a scan. There the sphere touches one horizontal face only; the
face's lateral motion exerts no vertical force (``condim = 1``: normal force only), so the
lever sits at its static equilibrium on that face and 1 µs steps only reproduce that rest
state. The contact can change only

* within ``sqrt(R^2 - (R - h)^2) + margin`` of a pillar footprint (height h) *outside* it:
  the sphere (radius R) meets the sidewall or rolls over the top edge (on a top face, a centre inside the footprint
  touches the face alone: the edge line lies at distance >= R from the centre), and
* while the lever still moves after such a crossing (after an up-step at high speed the
  tip flies; the lever rings in free flight at f0).

This module finds those *windows* from the replayed scanner motion and the grating
geometry, steps every window through the full MJCF stage with ``mujoco.rollout`` (all
windows are independent, so they run in batches on threads, like time slices) and extends a
window until the lever is back at rest to ``settle_nm`` (past its edges a window's lever goes on in
closed form where it is linear, in flight or ringing near its rest on the face:
:mod:`twin.sim.lever.linear_lever`, :meth:`WindowStepper.propagate`); outside the windows the samples are
the rest states, computed once by MuJoCo itself (the fixed point of its step on the floor and on a top),
with the scanner position from the replay's exact linear step map. The windows start at
rest on a face: what a dense (every-step) replay has there to ``settle_nm``.

Windows open and close inside ticks (at ``cell_steps`` = 10 physics steps); a window's scanner
state there comes from the replay's exact step map. Measured on the paper's 5 Hz, 512-curve
scan (51.1 s): 1.17 M of the 51 M physics steps are stepped (2.3 %; the band where the sphere
can touch an edge is 2.1 % of the scan), the image equals the dense serial pass to ~2e-4 nm
rms. Single samples can
differ by up to ~0.1 nm where the tip lands on the floor after rolling off an edge: a contact
that starts within a 1 µs step is detected at the next step, so the landing "kick" depends on
where in the step the floor is reached, which a pm of lateral difference shifts (the dense
pass has the same discretisation effect, at a different phase).

``benchmarks/bench_full_tier.py`` and the tests measure the event-driven image against the
dense serial pass (every step at 1 µs).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import mujoco
import numpy as np
from mujoco import rollout

from twin.core.errors import SimulationError, require, require_finite_positive, require_range
from twin.model.stage import held_voltages
from twin.model.step_maps import scanner_step_map, substep_map
from twin.sim.lever.linear_lever import LINEAR_NM, Face, face_of
from twin.sim.lever.replay import LeverReplay
from twin.sim.lever.window_models import WindowModels

#: levels of the rest states
FLOOR, TOP = 0, 1


class NoRest(SimulationError):
    """The tip does not come to rest on a flat face (an underdamped contact that chatters): the
    event-driven and quasi-static passes, which start windows from rest, do not apply.

    Parameters
    ----------
    message : str
        How far from rest the tip stayed.
    time_s : float
        Simulated time (s); 0: the rest states are found before any window is stepped.
    partial : object, optional
        Unused (no partial result), as :class:`twin.core.errors.SimulationError`.
    """


#: a window ends when the lever is this close to its rest state, in position and in velocity
#: divided by its angular resonance (nm); imaging.settle_nm defaults to it
SETTLE_NM = 1e-4


@dataclass
class EventPlan:
    """Windows (ticks) in which the contact is stepped, and what was done.

    Attributes
    ----------
    windows : list of [a, b] ranges in ticks (fractional: windows start and end inside ticks, at
        ``cell_steps`` resolution), stepped after extensions and merges
    planned_steps : physics steps of the windows as first planned
    stepped_steps : physics steps actually taken (padding of batched rollouts excluded)
    total_steps : physics steps of the whole pass (what a dense pass takes)
    extensions : windows extended because the lever was not yet at rest
    merges : windows absorbed by an extended neighbour
    settle_residual_nm : largest |deflection - rest| at a window end that was accepted
    padded_steps : steps MuJoCo computed, including the padding of batched rollouts
    propagated_steps : physics steps carried on in closed form after a window's edges (the lever
        ringing on a face or flying over it, :meth:`WindowStepper.propagate`)
    rest_nm : rest deflection on the floor and on a top (nm)
    covered : (m,) bool per acquisition sample: computed by MuJoCo in a window (None until assembled)
    tip_nm : (m,) the tip's own deflection (nm) per acquisition sample when the lever has its second
        mode (the optical reading, the pass's deflection, is then the slope, not the tip; at rest the
        two agree by the reading's calibration), else None
    """

    windows: list = field(default_factory=list)
    planned_steps: int = 0
    stepped_steps: int = 0
    total_steps: int = 0
    extensions: int = 0
    merges: int = 0
    settle_residual_nm: float = 0.0
    rest_nm: tuple = (math.nan, math.nan)
    padded_steps: int = 0
    propagated_steps: int = 0
    covered: np.ndarray | None = None
    tip_nm: np.ndarray | None = None

    @property
    def stepped_fraction(self) -> float:
        """Fraction of the dense pass's physics steps that were stepped."""
        return self.stepped_steps / self.total_steps if self.total_steps else 0.0


def active_ticks(
    stage, xy_um: np.ndarray, margin_nm: float, sd_nm: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(active (n,) bool, level (n,) int) per tick from the scanner displacement (µm).

    Tick k is active when, during [t_k, t_k+1], the tip centre can come within
    :func:`reach_nm` ``+ margin`` of a pillar footprint from outside, or within
    :func:`inner_band_nm` ``+ margin`` of its edge from inside; ``level`` is :data:`TOP` over a
    footprint and :data:`FLOOR` elsewhere (inactive ticks lie on one of the two).
    ``sd_nm`` (n,), if given, is the tip's signed footprint distance (nm) at the ticks.

    Parameters
    ----------
    stage : Stage
        stage with the lever (``scene="lever"``) with a sample of square pillars.
    xy_um : (n, 2) array
        Scanner displacement (µm) of the serial replay at every tick.
    margin_nm : float
        Distance beyond the edge-contact reach (and the contact margin) at which a tick is active (nm).
    sd_nm : (n,) array, optional
        The tip's signed footprint distance at the ticks (nm, :func:`tick_footprint_distance_nm`);
        computed when not given.
    """
    xy = np.asarray(xy_um, dtype=float)
    if sd_nm is None:
        sd_nm = tick_footprint_distance_nm(stage, xy)
    step_nm = np.zeros(len(xy))
    if len(xy) > 1:
        mv = np.hypot(*np.diff(xy, axis=0).T) * 1e3
        step_nm[:-1] = mv
        step_nm[1:] = np.maximum(step_nm[1:], mv)  # the tick before and after each move
    r_nm = reach_nm(stage) + contact_margin_nm(stage.model)
    in_nm = inner_band_nm(stage)
    active = (sd_nm < r_nm + margin_nm + step_nm) & (sd_nm > -(in_nm + margin_nm + step_nm))
    level = np.where(sd_nm < 0, TOP, FLOOR)
    return active, level


def tick_footprint_distance_nm(stage, xy_um: np.ndarray) -> np.ndarray:
    """Signed distance (nm) of the tip from the nearest pillar footprint for scanner
    displacements ``xy_um`` (n, 2) µm: > 0 over the floor, < 0 over a top.

    Parameters
    ----------
    stage : Stage
        A stage with a sample of square pillars.
    xy_um : (n, 2) array
        Scanner displacements (µm); the tip is over the sample point ``-xy_um``.
    """
    xy = np.asarray(xy_um, dtype=float)
    return stage.require_pillars("the event-driven lever pass").footprint_distance_um(-xy[:, 0], -xy[:, 1]) * 1e3


def inner_band_nm(stage) -> float:
    """Distance (nm) inside a pillar footprint over which the tip is on a sidewall, not the flat
    top: the wall's horizontal run (0 for box pillars; :attr:`twin.model.grating.PillarLattice.wall_run_um`).

    Parameters
    ----------
    stage : Stage
        A stage with a sample of pillars.
    """
    return stage.require_pillars("the event-driven lever pass").wall_run_um * 1e3


def reach_nm(stage) -> float:
    """Horizontal distance (nm) from a pillar footprint within which a tip resting on the floor
    touches the pillar: the tip's reach at the pillar height h (:meth:`twin.model.tips.Tip.reach_nm`;
    a sphere of radius R: sqrt(R^2 - (R - h)^2) for h < R, else R). For sloped walls that is an
    upper bound (the sphere meets the face at R tan(angle / 2) and the top edge at the vertical
    wall's reach minus the wall's run, both less; docs/physics.md#sloped-sidewalls).

    Parameters
    ----------
    stage : Stage
        A stage with a sample of square pillars.
    """
    h = stage.require_pillars("the event-driven lever pass").height_nm
    return stage.tip.reach_nm(h)


def contact_margin_nm(model: mujoco.MjModel) -> float:
    """Largest contact margin of the model's geoms and pairs (nm).

    Parameters
    ----------
    model : mujoco.MjModel
        The model (lengths in µm).
    """
    vals = [0.0]
    if model.ngeom:
        vals.append(float(np.max(model.geom_margin)))
    if model.npair:
        vals.append(float(np.max(model.pair_margin)))
    return max(vals) * 1e3


def plan_windows(active: np.ndarray, pre: int, post: int, merge_gap: int, limit: int | None = None) -> list[list[int]]:
    """Ranges [a, b] around the active units (ticks or cells; unit 0 always opens a window:
    the tip lands), ``pre`` / ``post`` units added, ranges closer than ``merge_gap`` merged,
    ends capped at ``limit`` (default ``len(active) - 1``).

    Parameters
    ----------
    active : (n,) bool array
        Active flag per unit.
    pre, post : int
        Units added before and after each active unit.
    merge_gap : int
        Ranges separated by at most this many units are merged.
    limit : int, optional
        Largest range end.
    """
    n = len(active)
    limit = n - 1 if limit is None else int(limit)
    act = np.asarray(active, dtype=bool).copy()
    act[0] = True
    idx = np.flatnonzero(act)
    a = np.maximum(0, idx - pre)
    b = np.minimum(limit, idx + 1 + post)  # non-decreasing with idx
    new = np.flatnonzero(a[1:] > b[:-1] + merge_gap) + 1
    first = np.concatenate([[0], new])
    last = np.concatenate([new - 1, [len(idx) - 1]])
    windows = [[int(a[i]), int(b[j])] for i, j in zip(first, last) if b[j] > a[i]]
    return windows or [[0, min(1, limit)]]


def planned_windows(
    stage, xy_um: np.ndarray, margin_nm: float = 2.0, cell_steps: int = 10, merge_gap_cells: int = 5
) -> tuple[list[list[int]], np.ndarray, np.ndarray]:
    """The windows the event-driven pass plans from the scanner motion, before any stepping.

    Parameters
    ----------
    stage : Stage
        stage with the lever (``scene="lever"``) with a sample of square pillars.
    xy_um : (n, 2) array
        Scanner displacement (µm) of the serial replay at every tick.
    margin_nm : float
        As :func:`event_lever_pass`.
    cell_steps, merge_gap_cells : int
        As :func:`event_lever_pass`.

    Returns
    -------
    windows : list of [a, b]
        Physics-step ranges to step (before any extension while the lever is not yet at rest).
    level : (n_cells + 1,) int8 array
        :data:`TOP` or :data:`FLOOR` at every cell boundary.
    sd_tick_nm : (n,) array
        Signed footprint distance of the tip at every tick (nm, :func:`tick_footprint_distance_nm`).
    """
    cs = int(cell_steps)
    sd_tick_nm = tick_footprint_distance_nm(stage, xy_um)
    active, level = active_cells(stage, xy_um, margin_nm, cs, sd_tick_nm)
    wins = [[a * cs, b * cs] for a, b in plan_windows(active, 0, 0, merge_gap_cells, limit=len(active))]
    return wins, level, sd_tick_nm


def rest_states(stage, settle_ms: float = 2.0) -> tuple[dict, float]:
    """Lever rest state on the floor and on a top, from MuJoCo itself.

    The tip is set down on a flat face far from any edge with the scanner held still and
    the full model stepped ``settle_ms``; from there Newton's method on MuJoCo's step finds the
    rest, the step's fixed point (:func:`twin.sim.lever.linear_lever.face_of`: an underdamped,
    physical contact still rings after 2 ms), and the rest is stepped on for a tenth of
    ``settle_ms``. Returns ``({FLOOR: RestState, TOP: RestState}, drift)`` (:class:`RestState`: the
    reading and tip velocity, ``rest[FLOOR][0]`` and ``[1]``, in MuJoCo units, µm and µm/ms, every
    lever joint's position and velocity, and the face's linear maps) and the largest change of a
    lever joint over that tenth (nm), which must be ~0 for a rest state, or the chatter of a tip
    dropped onto the face (:func:`_chatter_nm`) where it never comes to rest.

    Parameters
    ----------
    stage : Stage
        stage with the lever (``scene="lever"``) with a sample of square pillars; it is reset.
    settle_ms : float
        Time stepped on each face (ms).
    """
    top, floor = stage.require_pillars("the event-driven lever pass").rest_points_um()
    points = {TOP: top, FLOOR: floor}
    m = stage.model
    spec = stage.state_spec
    nstep = int(round(settle_ms / m.opt.timestep))
    out, drift = {}, 0.0
    d = mujoco.MjData(m)
    ql, vl = stage.lever_state_q, stage.lever_state_v  # every lever joint (the second mode's too)
    cspec = mujoco.mjtState.mjSTATE_CTRL.value
    for level, pt in points.items():
        stage.reset(-pt)  # scanner displacement that puts the tip over pt
        s0 = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, stage.data, s0, spec)
        ctrl = np.tile(stage.data.ctrl, (1, nstep, 1))
        states, _ = rollout.rollout(m, d, s0[None], ctrl, control_spec=cspec)
        settling = states[0, -max(1, nstep // 10) :]  # its mean: near the rest even while it still rings
        face = face_of(stage, s0, np.concatenate([settling[:, ql].mean(axis=0), np.zeros(len(vl))]))
        s1 = states[0, -1].copy()
        s1[ql], s1[vl] = face.rest[: len(ql)], face.rest[len(ql) :]
        tail, _ = rollout.rollout(m, d, s1[None], ctrl[:, : max(1, nstep // 10)], control_spec=cspec)
        drift = max(drift, float(np.max(np.ptp(tail[0][:, ql], axis=0))) * 1e3, _chatter_nm(stage, face, s1, ctrl))
        out[level] = RestState(
            float(stage.deflection_from_states_nm(s1)) * 1e-3, float(np.sum(s1[vl])), s1[ql].copy(), s1[vl].copy(), face
        )
    return out, drift


def _chatter_nm(stage, face: Face, rest_state: np.ndarray, ctrl: np.ndarray) -> float:
    """The tip dropped onto the face from just above it (its rest penetration + 0.5 nm higher),
    stepped as long as ``ctrl`` runs: the peak-to-peak deflection (nm) over the last tenth if the
    tip still leaves the face there (a discretised contact's limit cycle: an underdamped soft
    contact at too coarse a step loses and regains the face every few steps; a rest that is a
    fixed point of the step but never reached), else 0. A map that grows is infinite chatter.

    Parameters
    ----------
    stage : Stage
        The stage.
    face : twin.sim.lever.linear_lever.Face
        The face's rest and maps.
    rest_state : ndarray
        The full state at rest on the face.
    ctrl : ndarray, shape (1, n, nu)
        The held controls of the drop.
    """
    if face.contact.decay_per_step >= 1.0:
        return math.inf
    ql, vl = stage.lever_state_q, stage.lever_state_v
    s = rest_state.copy()
    s[ql] = face.rest[: len(ql)] + stage.lever_static_split * (abs(face.rest_gap_um) + 5e-4)
    states, _ = rollout.rollout(
        stage.model, mujoco.MjData(stage.model), s[None], ctrl, control_spec=mujoco.mjtState.mjSTATE_CTRL.value
    )
    last = states[0, -max(1, ctrl.shape[1] // 10) :]
    x = np.concatenate([last[:, ql], last[:, vl]], axis=1)
    return float(np.max(np.ptp(last[:, ql], axis=0))) * 1e3 if np.any(face.gap_um(x) > 0) else 0.0


@dataclass(frozen=True)
class RestState:
    """The lever at rest on one face (:func:`rest_states`).

    Attributes
    ----------
    deflection_um : float
        The optical lever's reading (µm; the tip's deflection with one mode).
    velocity_um_ms : float
        The tip's vertical velocity (µm/ms; ~0 at rest).
    q, v : ndarray
        Positions (µm) and velocities (µm/ms) of every lever joint.
    face : twin.sim.lever.linear_lever.Face
        The lever's linear maps on the face (in contact and in flight).
    """

    deflection_um: float
    velocity_um_ms: float
    q: np.ndarray
    v: np.ndarray
    face: Face

    def __getitem__(self, i):
        return (self.deflection_um, self.velocity_um_ms)[i]


def active_cells(
    stage, xy_um: np.ndarray, margin_nm: float, cell_steps: int, sd_nm: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(active, level) per *cell* of ``cell_steps`` physics steps (``ns / cell_steps`` per tick).

    The ticks :func:`active_ticks` flags are refined: the tip position at every cell boundary
    of such a tick is interpolated linearly between the tick's two positions (the chord of a
    ~9 nm arc at r = 6 µm is off by < 0.01 nm, inside the margin) and a cell is active when
    either end is within the band widened by the motion over one cell. ``level`` (per cell
    boundary, ``n_cells + 1``) is :data:`TOP` over a footprint.

    Parameters
    ----------
    stage : Stage
        stage with the lever (``scene="lever"``) with a sample of square pillars.
    xy_um : (n, 2) array
        Scanner displacement (µm) of the serial replay at every tick.
    margin_nm : float
        As :func:`active_ticks` (nm).
    cell_steps : int
        Physics steps per cell (must divide the steps per tick).
    sd_nm : (n,) array, optional
        As :func:`active_ticks`.
    """
    xy = np.asarray(xy_um, dtype=float)
    n = len(xy)
    ns = stage.substeps
    c = ns // cell_steps
    coarse, level_t = active_ticks(stage, xy, margin_nm, sd_nm)
    coarse = coarse[: n - 1] | coarse[1:n]  # tick k's cells span [k, k+1]
    n_cells = (n - 1) * c
    active = np.zeros(n_cells, dtype=bool)
    level = np.empty(n_cells + 1, dtype=np.int8)
    level[:-1] = np.repeat(level_t[: n - 1].astype(np.int8), c)
    level[-1] = level_t[n - 1]
    k = np.flatnonzero(coarse)
    if len(k):
        f = np.arange(c + 1) / c
        p0, p1 = xy[k], xy[k + 1]
        pts = p0[:, None, :] + (p1 - p0)[:, None, :] * f[None, :, None]  # (nk, c+1, 2)
        sd = stage.pillars.footprint_distance_um(-pts[..., 0], -pts[..., 1]) * 1e3
        cell_nm = np.hypot(*(p1 - p0).T) * 1e3 / c
        r_nm = reach_nm(stage) + contact_margin_nm(stage.model)
        in_nm = inner_band_nm(stage)
        near = (sd < r_nm + margin_nm + cell_nm[:, None]) & (sd > -(in_nm + margin_nm + cell_nm[:, None]))
        act = near[:, :-1] | near[:, 1:]  # (nk, c)
        idx = (k[:, None] * c + np.arange(c)[None, :]).ravel()
        active[idx] = act.ravel()
        lv = np.where(sd < 0, TOP, FLOOR)
        level[(k[:, None] * c + np.arange(c)[None, :]).ravel()] = lv[:, :-1].ravel()
    return active, level


@dataclass
class Window:
    """One window of the event-driven pass while it is stepped.

    Attributes
    ----------
    a, b : int
        Its physics-step range [a, b) in the whole pass (``b`` grows when it is extended).
    state : numpy.ndarray
        The MuJoCo state (``mjSTATE_INTEGRATION`` layout of the stage) after ``done`` steps.
    done : int
        Steps taken so far.
    rows : list of numpy.ndarray
        Acquisition rows ``[global step, q_x, q_y, q_lever]`` (MuJoCo units) collected so far.
    alive : bool
        False once an extended neighbour has absorbed it.
    settled : bool
        True once the lever is back at rest at its end (or the pass ends).
    """

    a: int
    b: int
    state: np.ndarray
    done: int = 0
    rows: list = field(default_factory=list)
    alive: bool = True
    settled: bool = False


class WindowStepper:
    """Steps the windows of one event-driven pass in MuJoCo (:func:`event_lever_pass` builds it).

    The main thread prepares batches of windows (initial states, controls, per-window models)
    and collects them; ``mujoco.rollout`` steps them on worker threads. Each window is stepped
    alone, so the result does not depend on the batching or the number of threads.

    Parameters
    ----------
    replay : LeverReplay
        The serial replay: its stage with the lever (acquisition set), voltages, scanner states
        at every tick and MuJoCo state at tick 0.
    maps : dict
        In-tick offset j -> :func:`twin.model.step_maps.substep_map` of the scanner.
    rest : dict
        :data:`FLOOR` / :data:`TOP` -> lever rest state (q, v) in MuJoCo units (:func:`rest_states`).
    level : (n_cells + 1,) array
        Face under the tip at every cell boundary (:func:`planned_windows`).
    cell_steps : int
        Physics steps per cell of ``level``.
    window_models : WindowModels or None
        Per-window models with only the pillars a window can touch.
    plan : EventPlan
        Where the counts go.
    progress : twin.core.progress.FractionProgress, optional
        Told the fraction done after every collected batch.
    on_block : callable, optional
        ``on_block(sample_index, deflection_nm)`` after every collected batch.
    """

    def __init__(
        self, replay: LeverReplay, maps, rest, level, cell_steps, window_models, plan, progress=None, on_block=None
    ):
        stage = replay.stage
        self.replay, self.stage, self.model = replay, stage, stage.model
        self.maps, self.rest, self.level = maps, rest, level
        self.cell_steps = int(cell_steps)
        self.wm, self.plan, self.progress, self.on_block = window_models, plan, progress, on_block
        self.ns, self.every = stage.substeps, stage.acq_steps
        self.qx, self.qy, self.ql = stage.state_q["x"], stage.state_q["y"], stage.lever_state_q
        self.vx, self.vy, self.vl = stage.state_v["x"], stage.state_v["y"], stage.lever_state_v
        self.cspec = mujoco.mjtState.mjSTATE_CTRL.value
        self.local = threading.local()
        self.remaining = 0  # physics steps left in the windows of the current round
        self.linear = True  # carry rings and flights on in closed form (:meth:`propagate`)

    def scanner_at(self, step: int) -> np.ndarray:
        """Scanner state [q_x, q_y, v_x, v_y] (µm, µm/ms) of the serial replay at a physics step.

        Parameters
        ----------
        step : int
            Global physics step.
        """
        r = self.replay
        k, j = divmod(int(step), self.ns)
        pj, mp, mn = self.maps[j]
        x = np.concatenate([r.xy_um[k], r.vel_um_s[k] * 1e-3])
        return pj @ x + mp @ r.u_prev_v[k] + mn @ r.u_v[k]

    def start_state(self, a: int) -> np.ndarray:
        """MuJoCo state at the start of a window: the replay's scanner state, the lever at rest.

        Parameters
        ----------
        a : int
            The window's first physics step (0: the reset state itself).
        """
        s = np.array(self.replay.first_state, dtype=float)
        if a == 0:
            return s
        s[0] = a * self.model.opt.timestep
        s[self.qx], s[self.qy], s[self.vx], s[self.vy] = self.scanner_at(a)
        r = self.rest[int(self.level[a // self.cell_steps])]
        s[self.ql], s[self.vl] = r.q, r.v
        return s

    def prepare(self, seg, group):
        """Initial states, controls and models of one batch (main thread).

        Parameters
        ----------
        seg : list of Window
            All windows.
        group : list of (int, int)
            (steps to take, window index) of the batch.
        """
        m, ns, wm = self.model, self.ns, self.wm
        u, u_prev, xy_um = self.replay.u_v, self.replay.u_prev_v, self.replay.xy_um
        L = max(r for r, _ in group)
        g0 = np.array([seg[i].a + seg[i].done for _, i in group])
        steps = g0[:, None] + np.arange(L)[None, :]  # global index of each row's step
        last = np.array([seg[i].b - 1 for _, i in group])
        tick = np.minimum(steps, last[:, None]) // ns
        ctrl = np.zeros((len(group), L, m.nu))
        blend = self.stage.blend_first_substep
        v = held_voltages(u, u_prev, tick, (steps % ns == 0) & (steps <= last[:, None]) if blend else None)
        ax_, ay_ = self.stage.act
        ctrl[:, :, ax_], ctrl[:, :, ay_] = v[..., 0], v[..., 1]
        init = np.stack([seg[i].state for _, i in group])
        if wm is None:
            return init, ctrl, m
        # the pillars each row can touch: the nearest pillar at both ends of every tick it spans
        n = len(u)
        sets = [
            wm.pillar_set(wm.nearest_pillar(xy_um[s0 // ns : min(n - 1, (s1 - 1) // ns + 1) + 1]))
            for s0, s1 in zip(g0, np.minimum(g0 + L, last + 1))
        ]
        k = max(1, max(len(p) for p in sets))
        return init, ctrl, [wm.model(p, k) for p in sets]

    def step_batch(self, init, ctrl, models):
        """One batch through MuJoCo (worker thread; rollout releases the GIL).

        Parameters
        ----------
        init, ctrl : arrays
            Initial states and controls (:meth:`prepare`).
        models : mujoco.MjModel or list
            One model, or one per window.
        """
        mm = models if isinstance(models, mujoco.MjModel) else models[0]
        datas = getattr(self.local, "datas", None)
        if datas is None:
            datas = self.local.datas = {}
        key = (mm.ngeom, mm.npair)  # one MjData per size signature
        if key not in datas:
            datas[key] = mujoco.MjData(mm)
        states, _ = rollout.rollout(models, datas[key], init, ctrl, control_spec=self.cspec)
        return states

    def collect(self, seg, group, states):
        """Keep the acquisition rows of a finished batch (main thread, in submission order).

        Parameters
        ----------
        seg : list of Window
            All windows.
        group : list of (int, int)
            (steps taken, window index) of the batch.
        states : array
            What :meth:`step_batch` returned.
        """
        qx, qy, ql, every = self.qx, self.qy, self.ql, self.every
        if not np.isfinite(states[:, :, [*ql, qx, qy]]).all():
            bad = next(i for gi, (r, i) in enumerate(group) if not np.isfinite(states[gi, :r]).all())
            t = seg[bad].a / (self.stage.fs_hz * self.ns)
            raise SimulationError(f"non-finite lever-pass state in the window starting at t = {t:.6f} s", t)
        for gi, (r, i) in enumerate(group):
            w = seg[i]
            first_g = w.a + w.done + 1  # global step after the first row
            off = (-first_g) % every  # rows whose step count is a multiple of `every`
            keep = np.arange(off, r, every)
            if len(keep):
                g = first_g + keep
                kept = states[gi, keep]
                vals = np.column_stack(
                    [
                        kept[:, qx],
                        kept[:, qy],
                        self.stage.deflection_from_states_nm(kept) * 1e-3,
                        self.stage.tip_deflection_from_states_um(kept),
                    ]
                )  # x, y, reading, tip (µm)
                w.rows.append(np.column_stack([g, vals]))
                if self.on_block is not None:
                    self.on_block(g // every, vals[:, 2] * 1e3)
            w.state = states[gi, r - 1].copy()
            w.done += r
            self.plan.stepped_steps += r
        self.remaining -= sum(r for r, _ in group)
        if self.progress is not None:  # the fraction done of the work known now (extensions add to it)
            self.progress.fraction(self.plan.stepped_steps, self.plan.stepped_steps + max(0, self.remaining))

    def propagate(self, w: Window, face: Face, limit: int, settle_nm: float, w0: float) -> tuple[bool, int]:
        """Carry a window's lever on in closed form over its face (:mod:`twin.sim.lever.linear_lever`)
        where that is exact: in flight (until two steps before the tip would reach the face) or in
        contact within :data:`twin.sim.lever.linear_lever.LINEAR_NM` of the rest (until it is at rest
        to ``settle_nm``). The propagated samples join the window's rows, its end moves on, and
        its state is MuJoCo's at the new end. Returns ``(rested, ring_steps)``: whether the lever came
        to rest (else MuJoCo must step on: an impact ahead, a contact too far from rest, or ``limit``
        reached), and the physics steps (whole cells) MuJoCo should step at least for a ring the face
        holds too far from rest (:meth:`_ring_steps`; 0 otherwise).

        Parameters
        ----------
        w : Window
            A window stepped to its end ``b``, its lever not at rest.
        face : twin.sim.lever.linear_lever.Face
            The face under the tip there.
        limit : int
            The global step the propagation may reach at most (the next window's start).
        settle_nm : float
            The rest tolerance (nm), velocities over ``w0``.
        w0 : float
            The lever's angular resonance (rad/ms).
        """
        nq = len(self.ql)
        x0 = self.lever_state(w)
        gap = float(face.gap_um(x0))
        dev_nm = float(face.deviation_nm(x0, face.contact_rad_ms))
        cs = self.cell_steps  # windows end on cell boundaries (where the scanner's maps are)
        if gap < 0 and dev_nm > LINEAR_NM:  # too far from rest to be linear: MuJoCo steps it
            return False, -(-self._ring_steps(face, x0, dev_nm) // cs) * cs
        lever = face.contact if gap < 0 else face.flight
        n_max = limit - w.b
        if n_max < 1:
            return False, 0
        n, rested = 0, False
        while n < n_max:  # in pieces: a ringing is long, an arc of flight short
            k = np.arange(n + 1, min(n_max, n + self.PIECE_STEPS) + 1)
            xs = lever.states(x0, k)
            gaps = face.gap_um(xs)
            crossed = np.flatnonzero(gaps >= 0) if gap < 0 else np.flatnonzero(gaps < 0)
            if gap < 0:
                quiet = np.flatnonzero((face.deviation_nm(xs, w0) <= settle_nm)[: crossed[0] if len(crossed) else None])
                if len(quiet):
                    n, rested = int(k[quiet[0]]), True
                    break
            if len(crossed):  # the contact would open, or the tip reach the face: MuJoCo from 2 steps before
                n = max(0, int(k[crossed[0]]) - 2)
                break
            n = int(k[-1])
        n = min(-(-n // cs) * cs, n_max) if rested else (n // cs) * cs
        if n == 0:
            return False, 0
        x_end = lever.states(x0, [n])[0]
        self._keep_propagated(w, lever, x0, n)
        w.state = self.mujoco_state(w.b + n, x_end[:nq], x_end[nq:], w.state)
        w.done += n
        w.b += n
        self.plan.propagated_steps += n
        if rested:
            w.settled = True
            self.plan.settle_residual_nm = max(self.plan.settle_residual_nm, float(face.offset_nm(x_end)))
        return rested, 0

    def lever_state(self, w: Window) -> np.ndarray:
        """The lever's joints [q, v] (µm, µm/ms) in a window's current state.

        Parameters
        ----------
        w : Window
            The window.
        """
        return np.concatenate([w.state[self.ql], w.state[self.vl]])

    def _ring_steps(self, face: Face, x0: np.ndarray, dev_nm: float) -> int:
        """Physics steps MuJoCo should step a lever in contact, too far from rest to be linear: 0 for a
        bounce (the contact's map, roughly, opens the contact within two of its periods: the next
        extension steps the impact), else the time its own decay takes to bring it within
        :data:`twin.sim.lever.linear_lever.LINEAR_NM` (a ring the face holds).

        Parameters
        ----------
        face : twin.sim.lever.linear_lever.Face
            The face.
        x0 : ndarray
            The lever state (in contact).
        dev_nm : float
            Its deviation from the rest (nm).
        """
        period = 2 * math.pi / max(face.contact.natural_frequency_per_step, 1e-9)
        k = np.arange(1, int(2 * period) + 2)
        if np.any(face.gap_um(face.contact.states(x0, k)) >= 0):
            return 0
        return int(math.ceil(math.log(dev_nm / LINEAR_NM) / -math.log(face.contact.decay_per_step)))

    #: steps of closed-form propagation evaluated at once
    PIECE_STEPS = 4096

    def _keep_propagated(self, w: Window, lever, x0: np.ndarray, n: int) -> None:
        """The acquisition rows of ``n`` propagated steps after the window's end (``w.b``).

        Parameters
        ----------
        w : Window
            The window.
        lever : twin.sim.lever.linear_lever.LinearLever
            The map propagated.
        x0 : ndarray
            The lever state at ``w.b``.
        n : int
            Steps propagated.
        """
        every = self.every
        g = np.arange(-(-(w.b + 1) // every) * every, w.b + n + 1, every)
        if not len(g):
            return
        xs = lever.states(x0, g - w.b)
        nq = len(self.ql)
        q = xs[:, :nq]
        xy = replay_positions(self.replay, g)
        vals = np.column_stack([xy, q @ self.stage.lever_readout, q.sum(axis=1)])
        w.rows.append(np.column_stack([g, vals]))
        if self.on_block is not None:
            self.on_block(g // every, vals[:, 2] * 1e3)

    def mujoco_state(self, step: int, q: np.ndarray, v: np.ndarray, like: np.ndarray) -> np.ndarray:
        """A MuJoCo state at a global physics step: the replay's scanner there, the lever at (q, v).

        Parameters
        ----------
        step : int
            Global physics step.
        q, v : ndarray
            The lever's joints (µm, µm/ms).
        like : ndarray
            A state of the same layout (its other entries are kept).
        """
        s = np.array(like, dtype=float)
        s[0] = step * self.model.opt.timestep
        s[self.qx], s[self.qy], s[self.vx], s[self.vy] = self.scanner_at(step)
        s[self.ql], s[self.vl] = q, v
        return s

    def run(
        self,
        seg,
        *,
        threads: int,
        batch: int,
        chunk_steps: int,
        settle_nm: float,
        extend_steps: int,
        merge_gap_steps: int,
        end_step: int,
        max_stepped_steps: int | None = None,
    ) -> None:
        """Step every window until its lever is back at rest, extending and merging windows.

        Batches run as tasks on ``threads`` worker threads, each with its own MjData; the main
        thread prepares the next batches and collects finished ones meanwhile (its Python work
        overlaps the C stepping).

        Parameters
        ----------
        seg : list of Window
            The windows, in time order (changed in place).
        threads, batch, chunk_steps : int
            Worker threads, windows per rollout task, most steps per window per task.
        settle_nm : float
            Rest tolerance (nm) of position and velocity / w0 at a window's end.
        extend_steps, merge_gap_steps : int
            Steps added to a window not yet at rest; neighbours closer than this are merged.
        end_step : int
            The last physics step of the pass.
        max_stepped_steps : int, optional
            Raise :class:`NoRest` once the windows have stepped more physics steps than this.
        """
        plan, rest, level = self.plan, self.rest, self.level
        w0 = 2 * math.pi * self.stage.config.lever.f0_hz * 1e-3  # rad/ms: velocity tolerance = settle / w0
        pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="lever-events") if threads > 1 else None
        in_flight = 2 * threads
        try:
            pending = list(range(len(seg)))
            while pending:
                self.remaining = sum(seg[i].b - seg[i].a - seg[i].done for i in pending)
                runs = sorted((min(seg[i].b - seg[i].a - seg[i].done, chunk_steps), i) for i in pending)
                queue = deque()
                for j0 in range(0, len(runs), batch):
                    group = runs[j0 : j0 + batch]
                    plan.padded_steps += max(r for r, _ in group) * len(group)
                    init, ctrl, models = self.prepare(seg, group)
                    if pool is None:
                        self.collect(seg, group, self.step_batch(init, ctrl, models))
                        continue
                    queue.append((group, pool.submit(self.step_batch, init, ctrl, models)))
                    while len(queue) >= in_flight:
                        g, fut = queue.popleft()
                        self.collect(seg, g, fut.result())
                while queue:
                    g, fut = queue.popleft()
                    self.collect(seg, g, fut.result())
                if max_stepped_steps is not None and plan.stepped_steps > max_stepped_steps:
                    reached = max(w.a + w.done for w in seg if w.alive)
                    raise NoRest(
                        f"the lever rests too rarely: its windows have stepped {plan.stepped_steps} physics "
                        f"steps ({plan.extensions} extensions, {plan.merges} merges), more than the "
                        f"{max_stepped_steps} of stepping every step",
                        reached * self.model.opt.timestep * 1e-3,
                    )  # ms -> s
                pending = []
                for i, w in enumerate(seg):
                    if not w.alive or w.settled:
                        continue
                    if w.done < w.b - w.a:
                        pending.append(i)
                        continue
                    face = rest[int(level[w.b // self.cell_steps])].face
                    x = self.lever_state(w)
                    if face.deviation_nm(x, w0) <= settle_nm or w.b >= end_step:
                        w.settled = True
                        if w.b < end_step:
                            plan.settle_residual_nm = max(plan.settle_residual_nm, float(face.offset_nm(x)))
                        continue
                    nxt = next((k for k in range(i + 1, len(seg)) if seg[k].alive), None)
                    limit = end_step if nxt is None else max(w.b, seg[nxt].a - merge_gap_steps)
                    rested, ring = self.propagate(w, face, limit, settle_nm, w0) if self.linear else (False, 0)
                    if rested:
                        continue  # it came to rest in closed form
                    if w.b >= end_step:  # propagated to the end of the pass
                        w.settled = True
                        continue
                    # not at rest yet: extend (by the ring's decay time at least), absorbing the next window if reached
                    plan.extensions += 1
                    new_b = min(end_step, w.b + max(extend_steps, ring))
                    if nxt is not None and new_b >= seg[nxt].a - merge_gap_steps:
                        new_b = max(new_b, seg[nxt].b)
                        seg[nxt].alive = False
                        plan.merges += 1
                    w.b = new_b
                    pending.append(i)
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)


def event_lever_pass(
    replay: LeverReplay,
    threads: int = 1,
    margin_nm: float = 2.0,
    cell_steps: int = 10,
    merge_gap_cells: int = 5,
    settle_nm: float = SETTLE_NM,
    extend_cells: int = 5,
    chunk_steps: int = 200_000,
    batch: int | None = None,
    progress=None,
    on_block=None,
    window_models: bool = True,
    window_filter=None,
    fill=None,
    planned=None,
    max_stepped_fraction: float | None = None,
    propagate: bool = True,
):
    """Run the lever pass in windows; returns ``(global_step (m,), true_um (m, 2), deflection_nm (m,), plan)``.

    Parameters
    ----------
    replay : LeverReplay
        The serial replay: its stage with the lever (normally the reduced contact model) with the
        acquisition set, the voltages of every tick and before it (V), the scanner displacement (µm)
        and velocity (µm/s) at every tick and the MuJoCo state at tick 0 (the reset stage: the tip
        set down on the surface).
    threads : int
        Worker threads that step the batches of windows (each with its own MjData); the result
        does not depend on it.
    margin_nm : float
        Distance beyond the edge-contact reach (and the contact margin) at which a window opens.
    cell_steps : int
        Resolution of the window boundaries (physics steps; must divide the steps per tick).
        A window may start inside a tick: its scanner state there comes from the replay's
        exact step map.
    merge_gap_cells : int
        Windows closer than this many cells are merged.
    settle_nm : float
        A window ends only once |deflection - rest| and |velocity| / (2 pi f0) are below it.
    extend_cells : int
        Cells added to a window whose lever is not yet at rest.
    chunk_steps : int
        Largest number of physics steps per window per rollout call (bounds memory).
    batch : int, optional
        Windows per rollout task (default 4: windows of similar length, little padding).
    progress : twin.core.progress.FractionProgress, optional
        Told the fraction of the windows' physics steps done, of those known now
        (``fraction(done, of)``: an extended window slows the bar, its total stays).
    on_block : callable, optional
        ``on_block(sample_index, deflection_nm)`` with the acquisition samples of every stepped
        batch (their indices j, at t = j / sample_hz, and values), then once with all the
        samples outside the windows.
    window_models : bool
        Step each window on a copy of the model that keeps only the pillars it can touch
        (:class:`twin.sim.lever.window_models.WindowModels`: ~10 % cheaper steps, bit-identical);
        False steps every window on ``stage.model``.
    window_filter : callable, optional
        ``window_filter(windows)`` with the planned windows (list of [a, b] in physics steps)
        returns the indices of the windows to step; the others are left to ``fill``.
    fill : callable, optional
        ``fill(true_um (k, 2), sd_nm (k,))`` gives the deflection (nm) of the samples outside
        the stepped windows from the scanner displacement and the signed distance of the tip
        from the nearest pillar footprint (:mod:`twin.sim.lever.quasistatic`); default: the rest
        state of the face under the tip.
    planned : tuple, optional
        What :func:`planned_windows` returned for the same stage, motion, ``margin_nm``,
        ``cell_steps`` and ``merge_gap_cells`` (``lever_stepping = "auto"`` planned them to
        decide), so they are not planned twice.
    max_stepped_fraction : float, optional
        Raise :class:`NoRest` once the windows (with their extensions, and the steps of windows
        merged into a neighbour) have stepped more than this fraction of the pass's physics
        steps: a lever that rests that rarely is stepped more cheaply everywhere
        (``lever_stepping = "auto"`` passes 1). None: no limit.
    propagate : bool
        Carry a window's lever on in closed form once it is past its edges, in flight or ringing
        on its face (:meth:`WindowStepper.propagate`); False steps MuJoCo until it rests.
    """
    stage = replay.stage
    ns = stage.substeps
    _check_window_options(ns, settle_nm, margin_nm, cell_steps, merge_gap_cells, extend_cells)
    require(
        stage.tip.single_apex,
        "the event-driven lever pass rests one apex on the faces between edges; a double tip needs "
        'imaging.lever_stepping = "dense" (or "auto")',
    )
    cs = int(cell_steps)
    end_step = (replay.n_ticks - 1) * ns
    rest = _settled_rest_states(stage, settle_nm)
    wins, level, sd_tick_nm = (
        planned if planned is not None else planned_windows(stage, replay.xy_um, margin_nm, cs, merge_gap_cells)
    )
    wins = _windows_to_step(wins, window_filter)
    plan = EventPlan(total_steps=end_step, rest_nm=(rest[FLOOR][0] * 1e3, rest[TOP][0] * 1e3))
    plan.planned_steps = sum(b - a for a, b in wins)
    maps = _in_tick_maps(stage, cs)
    wm = _pruned_window_models(replay, margin_nm) if window_models else None
    stepper = WindowStepper(replay, maps, rest, level, cs, wm, plan, progress=progress, on_block=on_block)
    stepper.linear = bool(propagate)
    seg = [Window(a, b, stepper.start_state(a)) for a, b in wins]
    stepper.run(
        seg,
        threads=threads,
        batch=batch or 4,
        chunk_steps=chunk_steps,
        settle_nm=settle_nm,
        extend_steps=extend_cells * cs,
        merge_gap_steps=merge_gap_cells * cs,
        end_step=end_step,
        max_stepped_steps=_stepped_steps_budget(max_stepped_fraction, end_step),
    )
    return _assemble_samples(replay, seg, plan, sd_tick_nm, fill if fill is not None else _rest_fill(rest), on_block)


def _check_window_options(ns: int, settle_nm, margin_nm, cell_steps, merge_gap_cells, extend_cells) -> None:
    """Raise :class:`ConfigError` for an option of :func:`event_lever_pass` out of range.

    Parameters
    ----------
    ns : int
        Physics steps per tick (``cell_steps`` must divide them).
    settle_nm, margin_nm : float
        Rest tolerance (> 0 nm) and window margin (>= 0 nm).
    cell_steps, merge_gap_cells, extend_cells : int
        As :func:`event_lever_pass` (>= 1, >= 0, >= 1).
    """
    require_finite_positive("settle_nm", settle_nm, "nm")
    require_range("margin_nm", margin_nm, 0, None, "nm")
    require(
        isinstance(cell_steps, (int, np.integer)) and cell_steps >= 1 and ns % cell_steps == 0,
        f"cell_steps must be an integer dividing the {ns} physics steps per tick, got {cell_steps!r}",
    )
    for name, v, lo in (("merge_gap_cells", merge_gap_cells, 0), ("extend_cells", extend_cells, 1)):
        require(isinstance(v, (int, np.integer)) and v >= lo, f"{name} must be an integer >= {lo}, got {v!r}")


def _settled_rest_states(stage, settle_nm: float) -> dict:
    """:func:`rest_states` of the stage; raises :class:`NoRest` when the tip drifts more than ``settle_nm``.

    Parameters
    ----------
    stage : Stage
        stage with the lever (``scene="lever"``) with a sample of square pillars; it is reset.
    settle_nm : float
        The rest tolerance (nm) of the pass.
    """
    rest, drift_nm = rest_states(stage)
    if drift_nm > settle_nm:
        raise NoRest(
            f"the tip does not come to rest on a flat face (drift {drift_nm:.3g} nm > "
            f"settle_nm = {settle_nm:g} nm): the event-driven pass does not apply",
            0.0,
        )
    return rest


def _windows_to_step(wins, window_filter=None) -> list[list[int]]:
    """Copies of the planned windows [a, b] (physics steps) that ``window_filter`` keeps (default all).

    Parameters
    ----------
    wins : list of [a, b]
        The planned windows (:func:`planned_windows`).
    window_filter : callable, optional
        As :func:`event_lever_pass`.
    """
    wins = [list(w) for w in wins]
    if window_filter is not None:
        wins = [wins[i] for i in sorted({int(i) for i in window_filter(wins)})]
    return wins


def _in_tick_maps(stage, cell_steps: int) -> dict:
    """In-tick offset j -> :func:`twin.model.step_maps.substep_map` of the scanner, at every cell boundary.

    Parameters
    ----------
    stage : Stage
        The replay's stage (``substeps`` physics steps per tick).
    cell_steps : int
        Physics steps per cell (divides the steps per tick).
    """
    phi, gam = scanner_step_map(stage)
    return {j: substep_map(phi, gam, j, stage.blend_first_substep) for j in range(0, stage.substeps, cell_steps)}


def _pruned_window_models(replay: LeverReplay, margin_nm: float) -> WindowModels | None:
    """Per-window models with the pillars a window can touch, or None where they do not apply.

    The band is the edge-contact reach, the contact margin, ``margin_nm`` and the motion over
    one tick, bounded from the ticks' speeds (|vx| + |vy|, +25 %: the speed changes little within
    a 50 µs tick).

    Parameters
    ----------
    replay : LeverReplay
        The serial replay (its stage and scanner velocities).
    margin_nm : float
        As :func:`event_lever_pass` (nm).
    """
    stage, vel = replay.stage, replay.vel_um_s
    tick_nm = 1.25 * float(np.max(np.abs(vel[:, 0]) + np.abs(vel[:, 1]))) / stage.fs_hz * 1e3
    band = reach_nm(stage) + contact_margin_nm(stage.model) + margin_nm + tick_nm
    wm = WindowModels(stage, band)
    return wm if wm.applies and wm.n_pillars else None


def _stepped_steps_budget(max_stepped_fraction: float | None, end_step: int) -> int | None:
    """The most physics steps the windows may take (None: no limit), checked.

    Parameters
    ----------
    max_stepped_fraction : float or None
        As :func:`event_lever_pass` (> 0).
    end_step : int
        The physics steps of the whole pass.
    """
    if max_stepped_fraction is not None:
        require_range("max_stepped_fraction", max_stepped_fraction, 0, None, low_open=True)
    return None if max_stepped_fraction is None else int(max_stepped_fraction * end_step)


def _rest_fill(rest: dict):
    """The default ``fill`` of :func:`event_lever_pass`: the rest deflection (nm) of the face under the tip.

    Parameters
    ----------
    rest : dict
        :data:`FLOOR` / :data:`TOP` -> :class:`RestState` (:func:`rest_states`).
    """
    floor_nm, top_nm = rest[FLOOR][0] * 1e3, rest[TOP][0] * 1e3

    def fill(true_um, sd):
        return np.where(sd < 0, top_nm, floor_nm)

    return fill


def _assemble_samples(replay: LeverReplay, seg, plan: EventPlan, sd_tick_nm: np.ndarray, fill, on_block=None):
    """All acquisition samples of the pass; returns ``(global_step, true_um, deflection_nm, plan)``.

    Every sample first from the replay and ``fill`` (the face under the tip); the samples of
    the stepped windows then overwrite theirs, and sample 0 is the first state's. Sets the
    plan's ``windows``, ``covered`` and ``tip_nm``; ``on_block`` is told the samples outside
    the windows.

    Parameters
    ----------
    replay : LeverReplay
        The serial replay.
    seg : list of Window
        The stepped windows (:meth:`WindowStepper.run`).
    plan : EventPlan
        The pass's plan (``total_steps`` set).
    sd_tick_nm : (n,) array
        Signed footprint distance of the tip at every tick (nm, :func:`planned_windows`).
    fill : callable
        ``fill(true_um (k, 2), sd_nm (k,))`` -> deflection (nm) outside the windows.
    on_block : callable, optional
        As :func:`event_lever_pass`.
    """
    stage = replay.stage
    gsteps = np.arange(plan.total_steps // stage.acq_steps + 1) * stage.acq_steps
    true = _sample_positions(replay, gsteps)
    defl = np.asarray(fill(true, _sample_footprint_distance_nm(stage, gsteps, true, sd_tick_nm)), dtype=float)
    tip = defl.copy()  # outside the windows the lever is static: the reading is the tip (its calibration)
    covered = np.zeros(len(gsteps), dtype=bool)
    for w in seg:
        if w.alive:
            _keep_window_samples(stage, w, true, defl, tip, covered)
            plan.windows.append([w.a / stage.substeps, w.b / stage.substeps])
    first = replay.first_state
    true[0] = first[[stage.state_q["x"], stage.state_q["y"]]]
    defl[0] = float(stage.deflection_from_states_nm(first))
    tip[0] = float(stage.tip_deflection_from_states_um(first)) * 1e3
    covered[0] = True
    plan.covered = covered
    plan.tip_nm = tip if stage.lever_chain is not None else None
    if on_block is not None:
        quiet = np.flatnonzero(~covered)
        if len(quiet):
            on_block(quiet, defl[quiet])
    return gsteps, true, defl, plan


def _sample_positions(replay: LeverReplay, gsteps: np.ndarray) -> np.ndarray:
    """Scanner displacement (µm, (m, 2)) of the serial replay at the acquisition steps ``gsteps``.

    Parameters
    ----------
    replay : LeverReplay
        The serial replay.
    gsteps : (m,) int array
        Global physics steps of the samples (multiples of ``stage.acq_steps``, from 0).
    """
    every, ns = replay.stage.acq_steps, replay.stage.substeps
    if every % ns == 0:  # acquisition on ticks (the default): the replayed states themselves
        return replay.xy_um[:: every // ns][: len(gsteps)].copy()
    return replay_positions(replay, gsteps)


def _sample_footprint_distance_nm(stage, gsteps: np.ndarray, true_um: np.ndarray, sd_tick_nm: np.ndarray) -> np.ndarray:
    """Signed footprint distance (nm) of the tip at the samples: the ticks' (computed for the plan) on ticks.

    Parameters
    ----------
    stage : Stage
        The replay's stage.
    gsteps : (m,) int array
        Global physics steps of the samples.
    true_um : (m, 2) array
        Scanner displacement at the samples (µm).
    sd_tick_nm : (n,) array
        The distance at every tick (nm).
    """
    k, off = np.divmod(gsteps, stage.substeps)
    on_tick = off == 0
    sd_nm = np.empty(len(gsteps))
    sd_nm[on_tick] = sd_tick_nm[k[on_tick]]
    if not on_tick.all():
        sd_nm[~on_tick] = tick_footprint_distance_nm(stage, true_um[~on_tick])
    return sd_nm


def _keep_window_samples(stage, w, true_um, defl_nm, tip_nm, covered) -> None:
    """Overwrite the samples of one stepped window with its rows (in place) and flag them covered.

    Parameters
    ----------
    stage : Stage
        The replay's stage (``acq_steps``).
    w : Window
        The window, stepped.
    true_um, defl_nm, tip_nm : arrays, shape (m, 2), (m,), (m,)
        Scanner displacement (µm), reading and tip deflection (nm) of all samples.
    covered : (m,) bool array
        Samples computed by MuJoCo in a window.
    """
    rows = np.concatenate(w.rows) if w.rows else np.empty((0, 5))
    j = (rows[:, 0] // stage.acq_steps).astype(np.int64)
    true_um[j] = rows[:, 1:3]
    defl_nm[j] = rows[:, 3] * 1e3
    tip_nm[j] = rows[:, 4] * 1e3
    covered[j] = True


def replay_positions(replay: LeverReplay, gsteps: np.ndarray) -> np.ndarray:
    """Scanner displacement (µm, (k, 2)) of the serial replay at global physics steps ``gsteps``.

    On a tick it is the replayed state itself; inside a tick, the exact in-tick step maps
    (:func:`twin.model.step_maps.substep_map`) from the tick's state and voltages.

    Parameters
    ----------
    replay : LeverReplay
        The serial replay: its stage (``substeps`` physics steps per tick, its scanner step map),
        the voltages of every tick and before it (V), the scanner displacement (µm) and velocity
        (µm/s) at every tick.
    gsteps : (k,) int array
        Global physics-step indices.
    """
    stage, xy_um, vel_um_s, u, u_prev = replay.stage, replay.xy_um, replay.vel_um_s, replay.u_v, replay.u_prev_v
    ns = stage.substeps
    k, off = np.divmod(np.asarray(gsteps, dtype=np.int64), ns)
    out = np.empty((len(k), 2))
    at_tick = off == 0
    out[at_tick] = xy_um[k[at_tick]]
    mid = np.flatnonzero(~at_tick)
    if len(mid):
        km, om = k[mid], off[mid]
        X = np.column_stack([xy_um[km], vel_um_s[km] * 1e-3])
        xq = np.empty((len(mid), 4))
        phi, gam = scanner_step_map(stage)
        for j in np.unique(om):
            pj, mp, mn = substep_map(phi, gam, int(j), stage.blend_first_substep)
            sel = om == j
            xq[sel] = X[sel] @ pj.T + u_prev[km[sel]] @ mp.T + u[km[sel]] @ mn.T
        out[mid] = xq[:, :2]
    return out
