"""Event windows on any sample: MuJoCo steps the lever where its dynamics matter, the quasi-static table holds the rest.

The quasi-static pass (:mod:`twin.sim.lever.surface`) puts the lever at its static equilibrium on
the tip-convolved surface ``h`` under the tip, and predicts its lag behind that equilibrium,
about ``|h''| / w0^2``, at every sample before anything is stepped. Where the prediction exceeds
:data:`EVENT_LAG_NM`, this pass steps MuJoCo: each run of such samples becomes a window that
starts :data:`EVENT_LEAD_STEPS` before it from the quasi-static state (the table's deflection and
velocity there; the scanner's exact state at that tick) and ends :data:`EVENT_TAIL_STEPS` after
it, or later, in pieces of as many steps, until the lever's ringing has decayed below
:data:`EVENT_LAG_NM` over two of its periods (at most :data:`EVENT_MAX_TAIL_STEPS`). The
windows step on one contact, the tip against the tangent plane of the surface
(:mod:`twin.sim.lever.one_contact`): the contact the table assumes, so the window's ends meet the
table's samples without the height field's prisms sharing the load between them. The windows'
samples replace the table's; the rest of the scan is the quasi-static pass, checked as it checks
itself, with its check windows kept out of the event windows.

Where a window ends the stepped lever and the table differ by what the table leaves out, the
surface's tilt and any ringing left (reported: ``seam_max_nm``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from twin.core.errors import SimulationError
from twin.sim.lever.one_contact import OneContact
from twin.sim.lever.replay import LeverReplay, step_controls
from twin.sim.lever.surface import LANDING_STEPS, SurfacePlan, plan_surface, surface_pass, window_start_state

#: predicted lag (nm) above which a sample is stepped in MuJoCo: a fifth of the quasi-static pass's
#: default rms tolerance (0.05 nm), so that what the table leaves out elsewhere stays well within it
EVENT_LAG_NM = 0.01
#: physics steps a window starts before its first sample above :data:`EVENT_LAG_NM`: the lever
#: starts from the table's state there, whose lag is below that bound
EVENT_LEAD_STEPS = 200
#: physics steps a window goes on after its last such sample, at least, and each further piece
EVENT_TAIL_STEPS = 500
#: the most steps a window's tail may add
EVENT_MAX_TAIL_STEPS = 10_000


def event_windows(lag_nm: np.ndarray, every: int, n_steps: int) -> list[tuple[int, int]]:
    """The planned windows ``[a, b)`` (physics steps from tick 0, ``a`` on a sample): each run of samples
    whose predicted lag exceeds :data:`EVENT_LAG_NM`, widened by the lead and the tail, merged where
    they meet, after the landing.

    Parameters
    ----------
    lag_nm : ndarray
        Predicted lag at the samples (nm; :class:`twin.sim.lever.surface.SurfacePlan`).
    every : int
        Physics steps per sample.
    n_steps : int
        Physics steps of the scan.
    """
    hot = np.flatnonzero(np.asarray(lag_nm) > EVENT_LAG_NM)
    if len(hot) == 0:
        return []
    breaks = np.flatnonzero(np.diff(hot) > 1)
    firsts, lasts = hot[np.r_[0, breaks + 1]], hot[np.r_[breaks, len(hot) - 1]]
    first_step = min(LANDING_STEPS, n_steps)  # the landing is stepped from the reset state already
    out: list[tuple[int, int]] = []
    for j0, j1 in zip(firsts, lasts):
        a = max(first_step, int(j0) * every - EVENT_LEAD_STEPS) // every * every
        b = min(n_steps, int(j1) * every + EVENT_TAIL_STEPS)
        if b <= a:
            continue
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def surface_events_pass(
    replay: LeverReplay,
    *,
    plan: SurfacePlan | None = None,
    windows: list[tuple[int, int]] | None = None,
    threads: int = 1,
    rms_tol_nm: float = 0.05,
    max_tol_nm: float = 1.0,
    progress=None,
    on_block=None,
):
    """The quasi-static pass with its event windows stepped on one contact.

    Returns ``(true_um, deflection_nm, check)`` as :func:`twin.sim.lever.surface.surface_pass`, the
    check's ``event_windows``, ``event_steps`` and ``seam_max_nm`` set.

    Parameters
    ----------
    replay : LeverReplay
        The serial replay (its stage as :func:`~twin.sim.lever.surface.surface_applies` wants it).
    plan : SurfacePlan, optional
        :func:`~twin.sim.lever.surface.plan_surface` of the replay, if made already.
    windows : list of (int, int), optional
        :func:`event_windows` of the plan, if planned already.
    threads : int
        Threads that step the quasi-static pass's check windows.
    rms_tol_nm, max_tol_nm : float
        What the quasi-static pass's check accepts (nm).
    progress : twin.core.progress.FractionProgress, optional
        Told the fraction done.
    on_block : callable, optional
        ``on_block(sample_index, deflection_nm)`` once, with every sample.
    """
    stage = replay.stage
    every, ns = stage.acq_steps, stage.substeps
    n_steps = (replay.n_ticks - 1) * ns
    plan = plan_surface(replay) if plan is None else plan
    windows = event_windows(plan.lag_nm, every, n_steps) if windows is None else windows
    true, defl, check = surface_pass(
        replay, plan=plan, threads=threads, rms_tol_nm=rms_tol_nm, max_tol_nm=max_tol_nm, avoid=windows
    )
    if progress is not None:
        progress.fraction(1, 10)
    table = defl.copy()
    contact = OneContact(stage, replay.xy_um, replay.first_state)
    seam, stepped = 0.0, 0
    total = planned_event_steps(windows) or 1
    i = 0
    while i < len(windows):
        j, reading, steps, i = _step_window(replay, contact, table, windows, i, n_steps)
        defl[j : j + len(reading)] = reading
        if len(reading):
            seam = max(seam, abs(float(reading[-1] - table[j + len(reading) - 1])))
        stepped += steps
        if progress is not None:
            progress.fraction(1 + min(9 * stepped // total, 8), 10)
    check = replace(check, event_windows=len(windows), event_steps=stepped, seam_max_nm=seam)
    if progress is not None:
        progress.fraction(10, 10)
    if on_block is not None:
        on_block(np.arange(len(defl)), defl)
    return true, defl, check


def _step_window(replay, contact: OneContact, table: np.ndarray, windows, i: int, n_steps: int):
    """``(j, readings, steps, next)``: the reading (nm) at samples j, j+1, ... of window ``i`` stepped
    from the table's state at its start ``a`` (sample j - 1) to its end and on, piece by piece,
    until the ringing has decayed (on through any later window it reaches), the physics steps
    stepped, and the index of the next window not stepped."""
    a, b = windows[i]
    i += 1
    stage = replay.stage
    m, every = contact.model, stage.acq_steps
    j = a // every
    dt_ms = every * m.opt.timestep
    v = (table[min(j + 1, len(table) - 1)] - table[max(j - 1, 0)]) / (2 * dt_ms)  # nm/ms: the table's
    state = window_start_state(replay, m, a, float(table[j]), float(v))
    period = max(2, int(round(1 / (stage.config.lever.f0_hz * m.opt.timestep * 1e-3))))  # a lever period (steps)
    pieces, start, end = [], a, b
    while True:
        ctrl = step_controls(stage, replay.u_v, replay.u_prev_v, np.arange(start, end)[None, :])
        states = contact.rollout(state[None, :], ctrl, [start])[0]
        if not np.isfinite(states).all():
            raise SimulationError("non-finite lever state in an event window of the surface pass", start * 1e-6)
        pieces.append(states)
        state = states[-1]
        while i < len(windows) and windows[i][0] <= end:  # a later window reached: stepped on through it
            b = max(b, windows[i][1])
            i += 1
        settled = _ringing_nm(stage.deflection_from_states_nm(states[-3 * period :]), period) < EVENT_LAG_NM
        if end >= n_steps or (end >= b and (settled or end - b >= EVENT_MAX_TAIL_STEPS)):
            break
        start, end = end, min(n_steps, max(b, end + EVENT_TAIL_STEPS) if end < b else end + EVENT_TAIL_STEPS)
    states = np.concatenate(pieces)
    steps = a + 1 + np.arange(len(states))  # the step count after each row
    rows = np.flatnonzero(steps % every == 0)
    return j + 1, stage.deflection_from_states_nm(states[rows]), len(states), i


def _ringing_nm(reading_nm: np.ndarray, period: int) -> float:
    """The lever's ringing (nm) over the last two of its periods: the largest |reading - its mean over
    one period around it| (the running mean over a period passes the surface's slow motion and
    takes out the ringing at the lever's frequency and above)."""
    if len(reading_nm) < 3 * period:
        return np.inf
    mean = np.convolve(reading_nm, np.ones(period) / period, mode="valid")  # centred at i + period/2
    lo = period // 2
    ring = reading_nm[lo : lo + len(mean)] - mean
    return float(np.max(np.abs(ring[-2 * period :])))


def planned_event_steps(windows: list[tuple[int, int]]) -> int:
    """Physics steps the planned windows step (their tails may add some).

    Parameters
    ----------
    windows : list of (int, int)
        :func:`event_windows`.
    """
    return int(sum(b - a for a, b in windows))
