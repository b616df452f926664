"""What the benchmarks set up and compare; the imaging run itself is the public pipeline.

The scans are planned with :func:`twin.imaging.stages.plan_scan` and cut with
:meth:`twin.imaging.stages.ScanPlan.segment`; the benchmarks then call the stages that
``run_scan`` composes (:func:`scanner_runner`, :func:`run_scanner_loop`, :func:`run_lever_pass`,
:func:`acquire`, :func:`form_images`) one at a time, to time each. This module only holds the
benchmarks' scan presets and the comparisons (rms differences, slice-boundary errors).

Not a package: the scripts add this folder to ``sys.path``.
"""

from __future__ import annotations

import math

import numpy as np

import _common  # noqa: F401  (puts the source checkout on sys.path)
from controllers.discrete import DiscreteController
from controllers.loops import LoopConfig
from twin.core.config import apply_overrides
from twin.core.parameters import StageConfig
from twin.imaging import ImagingConfig, ScanPlan, acquire, form_images, plan_scan
from twin.model.drive import LINEAR_TUBE

#: scanner closed-loop methods (twin.sim.runner.Runner's ``method``)
LOOP_METHODS = ("auto", "tick", "linear")


def cav_plan(
    freq_hz: float = 5.0,
    curves: int = 512,
    radius_um: float = 6.0,
    fs_hz: float = 20_000.0,
    seconds: float | None = None,
    where: str = "start",
    closed_loop: bool = True,
    shaping: str = "auto",
    feedback: str = "constant-height",
    linear_tube: bool = False,
) -> ScanPlan:
    """A CAV scan (paper Fig. 15 (a) by default) with the imaging scenario's defaults, whole or
    its first / last ``seconds`` (:meth:`ScanPlan.segment`); ``feedback="constant-force"`` runs
    the z loop with its defaults; ``linear_tube``: the piezo without its drive chain (no hysteresis,
    creep or drift), the model an LTI reference simulates."""
    cfg = apply_overrides(StageConfig(), LINEAR_TUBE) if linear_tube else StageConfig()
    if fs_hz != cfg.physics.fs_hz:
        cfg = apply_overrides(cfg, {"physics.fs_hz": fs_hz})
    s = ImagingConfig(
        mode="cav",
        freq_hz=freq_hz,
        curves=curves,
        radius_um=radius_um,
        closed_loop=closed_loop,
        shaping=shaping,
        feedback=feedback,
    )
    plan = plan_scan(cfg, LoopConfig(), s)
    return plan.segment(seconds, where) if seconds else plan


def loop_method(run) -> str:
    """Which method produced a RunResult (and, for the linear one, its replay fraction)."""
    m = str(getattr(run, "method", "tick"))
    if m == "linear":
        m += f" (replayed {getattr(run, 'replay_fraction', 1.0) * 100:.1f} % of the ticks)"
    return m


def lti_loop(plan: ScanPlan, plant=None):
    """The same closed loop as an exactly discretised LTI simulation (twin.model.lti), the reference."""
    from twin.model.lti import StagePlant, simulate_closed_loop

    plant = plant or StagePlant.from_stage_config(plan.cfg)
    return simulate_closed_loop(
        plant, DiscreteController(plan.loop, plan.fs_hz), plan.commands_um, start_xy_um=plan.ref_um[0]
    )


def image(plan: ScanPlan, run, lp):
    """Planned-position image (nm) of a lever pass and the mask of mapped pixels (the public
    :func:`acquire` + :func:`form_images`; the height image in constant-force mode). A pixel counts
    as mapped when its nearest sample is closer than one pitch (for a segment the unscanned
    interior is masked out)."""
    acq = acquire(plan, run, lp.t_s, lp.true_um, lp.deflection_nm, z_nm=lp.z_nm)
    images, rmaps, _ = form_images(acq, plan.traj, plan.cfg, signal="height" if plan.constant_force else "deflection")
    rm = rmaps["planned"]
    return images["planned"], rm.inside & (rm.error_nm < plan.traj.pitch_um * 1e3)


def whole_image_mask(plan: ScanPlan) -> np.ndarray:
    """Pixels inside the disc of the whole scan's image (the grid of radius r_end, pitch P)."""
    from twin.imaging.mapping import pixel_grid

    g = pixel_grid(plan.traj.radius_um, plan.traj.pitch_um)
    gx, gy = np.meshgrid(g, g)
    return np.hypot(gx, gy) <= plan.traj.radius_um * (1 + 1e-9)


def rms_diff(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    """rms of ``a - b`` over the finite (and masked) pixels."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    ok = np.isfinite(d) if mask is None else (mask & np.isfinite(d))
    return float(np.sqrt(np.mean(d[ok] ** 2))) if np.any(ok) else math.nan


def boundary_error_nm(lp_serial, lp_sliced, n_ticks: int, slices: int, window_ticks: int = 100) -> float:
    """Max |deflection difference| within ``window_ticks`` after each interior slice boundary."""
    from twin.sim.lever import slice_plan

    if slices <= 1:
        return 0.0
    per_tick = max(1, int(round(len(lp_serial.t_s) / n_ticks)))
    worst = 0.0
    for _, a, _ in slice_plan(n_ticks, slices, 0)[1:]:
        i0 = a * per_tick
        i1 = min(len(lp_serial.t_s), i0 + window_ticks * per_tick)
        if i1 > i0:
            d = np.abs(lp_serial.deflection_nm[i0:i1] - lp_sliced.deflection_nm[i0:i1])
            worst = max(worst, float(np.max(d)))
    return worst
