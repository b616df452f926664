"""The lever pass with its time slices run as Dask tasks (same cut, same result as threads).

:func:`lever_pass_distributed` takes a ``dask.distributed`` client (``twin.app.sweep.open_client``
makes one); each slice is a serial :func:`twin.sim.lever.passes.lever_pass` on a worker.
"""

from __future__ import annotations


import numpy as np

from twin.core.errors import ConfigError, require, require_choice, require_range
from twin.model.stage import Stage
from twin.sim.lever.events import SETTLE_NM
from twin.sim.lever.passes import LeverPassResult, lever_pass
from twin.sim.lever.replay import REACH_MARGIN_UM, reduced_contact_stage, replay_scanner_states, slice_plan


def _lever_slice(
    config,
    u_v,
    xy_um,
    vel_um_s,
    sample_hz,
    u_before_v,
    reach_um,
    contact: str,
    stepping: str = "dense",
    settle_nm: float = SETTLE_NM,
):
    """One slice on a worker: a serial lever pass from the scanner state at its first tick.

    ``u_before_v`` is the voltage held before that tick: the first physics step of the slice
    holds the mean of it and ``u_v[0]``, as in the serial pass (:attr:`Stage.blend_first_substep`).
    """
    st = reduced_contact_stage(config, reach_um) if contact == "reduced" else Stage(config, scene="lever")
    if u_before_v is not None:
        plain_reset = st.reset

        def reset(start_xy_um=(0.0, 0.0)):  # "voltage held before t = 0" = u_before_v, not the static one
            y = plain_reset(start_xy_um)
            st.u_hold = np.asarray(u_before_v, dtype=float).copy()
            return y

        st.reset = reset
    lp = lever_pass(
        config,
        u_v,
        start_xy_um=xy_um,
        start_vel_um_s=vel_um_s,
        sample_hz=sample_hz,
        stage=st,
        stepping=stepping,
        settle_nm=settle_nm,
    )
    return lp.t_s, lp.true_um, lp.deflection_nm, lp.sample_hz


def lever_pass_distributed(
    client,
    config,
    u_v,
    start_xy_um=(0.0, 0.0),
    start_vel_um_s=(0.0, 0.0),
    sample_hz: float | None = None,
    *,
    scanner_xy_um=None,
    scanner_vel_um_s=None,
    slices: int | None = None,
    overlap_s: float = 5e-3,
    starts: str = "replay",
    contact: str = "reduced",
    stepping: str = "dense",
    settle_nm: float = SETTLE_NM,
):
    """:func:`twin.sim.lever.passes.lever_pass` with its time slices run as Dask tasks on ``client``.

    The same cut and the same slice starts as the threaded version, so the result is the same
    (bit-identical): slice k replays ticks [s0, b) from the scanner state of the serial replay
    at s0 (``starts="replay"``, :func:`twin.sim.lever.passes.replay_scanner_states`, computed here) or
    from the first pass's record (``starts="record"``), with the lever at rest on the surface;
    the warm-up [s0, a) is discarded. Each task builds its own model (``contact="reduced"``:
    pillars pruned to the replayed reach, explicit contact pairs).

    Parameters are those of :func:`twin.sim.lever.passes.lever_pass` (``slices`` default: two per
    worker); returns a :class:`twin.sim.lever.passes.LeverPassResult`. With ``stepping="events"``
    every slice is an event-driven pass over its ticks (its warm-up holds the tip's landing
    window); the result equals the threaded event-driven pass to its rest tolerance.

    Parameters
    ----------
    client : dask.distributed.Client
        Runs the slices (e.g. from ``twin.app.sweep.open_client``).
    config : StageConfig
        The configuration the scanner pass used.
    u_v : (n, 2) array
        Voltages held from tick k to k+1 (V), n >= 3.
    start_xy_um, start_vel_um_s : (2,)
        Scanner displacement (µm) and velocity (µm/s) at the first tick.
    sample_hz : float, optional
        Acquisition rate (default the controller rate); must divide the 1 MHz physics rate.
    scanner_xy_um, scanner_vel_um_s : (n, 2) arrays, optional
        Scanner state recorded at every tick by the first pass; their first rows are the start,
        and ``starts="record"`` starts every slice from them.
    slices : int, optional
        Number of time slices; default two per worker of ``client``.
    overlap_s : float
        Warm-up before each slice start (s), discarded.
    starts : {"replay", "record"}
        Scanner state of each slice: the exact state of the serial replay at its start tick
        (default) or the first pass's record.
    contact : {"reduced", "stock"}
        Model each task builds: :func:`twin.sim.lever.replay.reduced_contact_stage` (default)
        or the stock stage with the lever.
    stepping : {"dense", "events"}
        How each slice is stepped (see above).
    settle_nm : float
        ``stepping="events"``: rest tolerance (nm) that ends a window.
    """
    u = np.asarray(u_v, dtype=float)
    n = len(u)
    _check_options(u, stepping, starts, contact, scanner_xy_um, scanner_vel_um_s)
    if slices is None:
        slices = 2 * max(1, len(client.scheduler_info().get("workers", {})))
    _check_slicing(n, slices, overlap_s)
    start_xy = np.asarray(scanner_xy_um, dtype=float)[0] if scanner_xy_um is not None else np.asarray(start_xy_um)
    start_vel = (
        np.asarray(scanner_vel_um_s, dtype=float)[0] if scanner_vel_um_s is not None else np.asarray(start_vel_um_s)
    )
    if starts == "replay":
        xy, vel = replay_scanner_states(Stage(config, scene="lever"), u, start_xy, start_vel)
    else:
        xy, vel = np.asarray(scanner_xy_um, dtype=float), np.asarray(scanner_vel_um_s, dtype=float)
    reach = float(np.max(np.hypot(xy[:, 0], xy[:, 1]))) + REACH_MARGIN_UM
    fs = config.physics.fs_hz
    ns = config.physics.contact_substeps
    plan = slice_plan(n, slices, int(round(overlap_s * fs)) if slices > 1 else 0)
    futures = [
        client.submit(
            _lever_slice,
            config,
            u[s0 : b + 1],
            start_xy if s0 == 0 else xy[s0],
            start_vel if s0 == 0 else vel[s0],
            sample_hz,
            u[s0 - 1] if s0 > 0 else None,
            reach,
            contact,
            stepping,
            settle_nm,
            pure=False,
        )
        for (s0, _, b) in plan
    ]
    return _stitch_slices(plan, client.gather(futures), fs, ns, stepping)


def _check_options(u, stepping, starts, contact, scanner_xy_um, scanner_vel_um_s) -> None:
    """Raise :class:`ConfigError` for a drive, an option or a scanner record out of range."""
    n = len(u)
    require(
        u.ndim == 2 and u.shape[1] == 2 and n >= 3 and bool(np.all(np.isfinite(u))),
        f"u_v must be a finite (n, 2) array with n >= 3, got shape {u.shape}",
    )
    require_choice("stepping", stepping, ("dense", "events"))
    require(
        starts in ("replay", "record") and contact in ("reduced", "stock"),
        f"starts must be 'replay' or 'record' and contact 'reduced' or 'stock', got {starts!r}, {contact!r}",
    )
    for name, arr in (("scanner_xy_um", scanner_xy_um), ("scanner_vel_um_s", scanner_vel_um_s)):
        require(arr is None or np.asarray(arr).shape == (n, 2), f"{name} must have shape ({n}, 2)")
    if starts == "record" and (scanner_xy_um is None or scanner_vel_um_s is None):
        raise ConfigError("starts='record' needs scanner_xy_um and scanner_vel_um_s recorded at every tick")


def _check_slicing(n: int, slices, overlap_s: float) -> None:
    """Raise :class:`ConfigError` for a slice count or an overlap (s) out of range for ``n`` ticks."""
    require(
        isinstance(slices, int) and 1 <= slices <= (n - 1) // 2,
        f"slices must be an integer in [1, {(n - 1) // 2}], got {slices!r}",
    )
    require_range("overlap_s", overlap_s, 0, None, "s")


def _stitch_slices(plan, parts, fs: float, ns: int, stepping: str) -> LeverPassResult:
    """The slices' kept samples (ticks (a, b] of each, and t = 0 of the first) as one LeverPassResult
    (``fs``: the controller rate, Hz; ``ns``: physics steps per tick)."""
    t_all, xy_all, d_all = [], [], []
    for k, ((s0, a, b), (t, pxy, d, _)) in enumerate(zip(plan, parts)):
        step = np.round(t * (fs * ns)).astype(np.int64) + s0 * ns  # global physics-step index
        keep = (step > a * ns) & (step <= b * ns)
        if k == 0:
            keep |= step == 0  # the first sample, at t = 0
        t_all.append(step[keep] * (1.0 / (fs * ns)))  # as twin.sim.lever.passes computes its times
        xy_all.append(pxy[keep])
        d_all.append(d[keep])
    return LeverPassResult(
        np.concatenate(t_all),
        np.concatenate(xy_all),
        np.concatenate(d_all),
        parts[0][3],
        slices=len(plan),
        stepping=stepping,
    )
