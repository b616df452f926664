"""The imaging pipeline cut into separately timed stages (for the benchmarks).

Same calls as :func:`twin.imaging.pipeline.run_scan` (plan -> shaping -> closed loop -> lever pass
-> images), but each stage is exposed so a benchmark can time it on its own, run the lever
pass serially and sliced on the same closed-loop record, and simulate only the first
``seconds`` of a long scan (the cost per simulated second is what extrapolates; the scan law
itself is the paper-size one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import _common  # noqa: F401  (puts the source checkout on sys.path)
from controllers.discrete import DiscreteController
from controllers.loops import LoopConfig
from twin.core.config import apply_overrides
from twin.imaging.pipeline import ImagingSettings, velocity_um_s as tick_velocity_um_s, acquisition_from_run, plan_trajectory, scan_commands
from twin.core.parameters import StageConfig


@dataclass
class Scan:
    """A planned scan, possibly truncated to its first ``n`` ticks."""

    cfg: StageConfig
    loop: LoopConfig
    settings: ImagingSettings
    traj: object  # the whole twin.scan.patterns.Trajectory
    ref_um: np.ndarray  # (n, 2) set-points of the simulated part
    cmd_um: np.ndarray  # (n, 2) shaped commands of the simulated part
    fs_hz: float
    k0: int = 0  # first tick of the simulated part within the whole scan
    cmd_full_um: np.ndarray | None = None  # (N, 2) commands of the whole scan

    def whole(self) -> "Scan":
        """The whole scan (same plan, no truncation)."""
        ref = np.column_stack([self.traj.x_um, self.traj.y_um])
        return Scan(self.cfg, self.loop, self.settings, self.traj, ref, self.cmd_full_um, self.fs_hz, 0,
                    self.cmd_full_um)

    @property
    def n(self) -> int:
        return len(self.ref_um)

    @property
    def seconds(self) -> float:
        """Simulated duration (s)."""
        return self.n / self.fs_hz

    @property
    def full_seconds(self) -> float:
        """Duration of the whole scan (s)."""
        return len(self.traj.t_s) / self.fs_hz


def plan(freq_hz: float = 5.0, curves: int = 512, radius_um: float = 6.0, fs_hz: float = 20_000.0,
         seconds: float | None = None, segment: str = "start", closed_loop: bool = True,
         shaping: str = "auto") -> Scan:
    """CAV scan (paper Fig. 15 (a) by default) with the imaging scenario's defaults.

    ``seconds`` keeps only that much of the scan: its beginning (``segment="start"``, the
    centre of the spiral) or its end (``"end"``, the outermost curves, where the tip crosses
    the most pillar edges per second: the costliest part of the lever pass). A segment that
    does not start at t = 0 starts from rest at its first set-point (a short transient).
    """
    cfg = StageConfig()
    if fs_hz != cfg.physics.fs_hz:
        cfg = apply_overrides(cfg, {"physics.fs_hz": fs_hz})
    cfg.validate()
    s = ImagingSettings(mode="cav", freq_hz=freq_hz, curves=curves, radius_um=radius_um, closed_loop=closed_loop,
                        shaping=shaping).validate()
    loop = LoopConfig()
    loop.mode = "closed" if closed_loop else "open"
    traj = plan_trajectory(s, fs_hz)
    cmd, _ = scan_commands(traj, cfg, loop, s.resolved_shaping)
    ref = np.column_stack([traj.x_um, traj.y_um])
    cmd = np.asarray(cmd)
    n = len(ref) if not seconds else min(len(ref), max(3, int(round(seconds * fs_hz))))
    k0 = 0 if segment == "start" else len(ref) - n
    return Scan(cfg, loop, s, traj, ref[k0:k0 + n].copy(), cmd[k0:k0 + n].copy(), fs_hz, k0, cmd)


#: scanner closed-loop methods (twin.sim.runner.Runner's ``method``)
LOOP_METHODS = ("auto", "tick", "linear")


def loop_method(run) -> str:
    """Which method produced a RunResult (and, for the linear one, its replay fraction)."""
    m = str(getattr(run, "method", "tick"))
    if m == "linear":
        m += f" (replayed {getattr(run, 'replay_fraction', 1.0) * 100:.1f} % of the ticks)"
    return m


def scanner_runner(scan: Scan, method: str = "auto", verify: str | None = None, threads: int | None = None):
    """A ready :class:`twin.sim.runner.Runner` on the scanner-only MuJoCo model (RK4 at fs).

    ``method`` as :class:`twin.sim.runner.Runner`: ``"auto"`` (what the imaging run uses: the loop
    solved through MuJoCo's tick map and replayed, twin.sim.loop_solve), ``"tick"`` (Python per
    tick), ``"linear"``; ``verify`` (default: the imaging run's ``imaging.loop_verify``) and
    ``threads`` for the linear method.
    """
    from twin.sim.runner import Runner
    from twin.model.stage import Stage

    verify = verify or scan.settings.loop_verify
    return Runner(Stage(scan.cfg, tier="scanner"), DiscreteController(scan.loop, scan.fs_hz), show_progress=False,
                  method=method, verify=verify, threads=threads)


def full_runner(scan: Scan, sample_hz: float | None = None):
    """A ready Runner on the full stage (scanner + lever + contact at 1 µs, controller in the loop)."""
    from twin.sim.runner import Runner
    from twin.model.stage import Stage

    stage = Stage(scan.cfg, tier="full")
    stage.set_acquisition(sample_hz)
    return Runner(stage, DiscreteController(scan.loop, scan.fs_hz), show_progress=False)


def run_loop(scan: Scan, runner):
    """Run the closed loop of ``scan`` on ``runner`` (any tier)."""
    return runner.run(scan.ref_um, scan.cmd_um, start_xy_um=scan.ref_um[0])


def lti_loop(scan: Scan, plant=None):
    """The same closed loop as an exactly discretised LTI simulation (twin.model.lti)."""
    from twin.model.lti import StagePlant, simulate_closed_loop

    plant = plant or StagePlant.from_stage_config(scan.cfg)
    return simulate_closed_loop(plant, DiscreteController(scan.loop, scan.fs_hz), scan.cmd_um,
                                start_xy_um=scan.ref_um[0])


def lever(scan: Scan, run, slices: int = 1, threads: int = 1, overlap_s: float = 5e-3,
          sample_hz: float | None = None, stage=None, **kw):
    """The lever + contact pass replaying ``run.u_v`` as twin.imaging.pipeline calls it (twin.sim.lever.passes).

    ``stage=None`` builds the model the way the imaging run does (the default reduced contact
    model); ``kw`` are further lever_pass options (``starts``, ``contact``).
    """
    from twin.sim.lever import lever_pass

    true = np.asarray(run.true_um, dtype=np.float64)
    u = np.asarray(run.u_v, dtype=np.float64)
    vel = tick_velocity_um_s(true, scan.fs_hz)
    slices = max(1, min(slices, (len(u) - 1) // 2))
    return lever_pass(scan.cfg, u, start_xy_um=true[0], start_vel_um_s=vel[0], sample_hz=sample_hz,
                      scanner_xy_um=true, scanner_vel_um_s=vel, slices=slices, threads=threads,
                      overlap_s=overlap_s, stage=stage, **kw)


def velocity_um_s(scan: Scan, xy_um: np.ndarray) -> np.ndarray:
    return tick_velocity_um_s(np.asarray(xy_um, dtype=np.float64), scan.fs_hz)


def full_stage(scan: Scan):
    from twin.model.stage import Stage

    return Stage(scan.cfg, tier="full")


def image(scan: Scan, run, t_s, true_um, deflection_nm, sample_hz: float | None = None):
    """Planned-position image (nm) on the paper-size grid and the mask of mapped pixels.

    A pixel counts as mapped when its nearest sample is closer than one pitch (for a
    truncated scan the unscanned interior is masked out).
    """
    from twin.imaging.mapping import raster_map

    sample_hz = sample_hz or scan.fs_hz
    seg = _Segment(scan)
    acq = acquisition_from_run(run, seg, scan.cfg, np.asarray(t_s), np.asarray(true_um),
                               np.asarray(deflection_nm), sample_hz)
    rm = raster_map(acq.planned_um[:, 0], acq.planned_um[:, 1], scan.traj.radius_um, scan.traj.pitch_um)
    img = rm.apply(acq.deflection_nm)
    ok = rm.inside & (rm.error_nm < scan.traj.pitch_um * 1e3)
    return img, ok


def whole_image_mask(scan: Scan) -> np.ndarray:
    """Pixels inside the disc of the whole scan's image (the grid of radius r_end, pitch P)."""
    from twin.imaging.mapping import pixel_grid

    g = pixel_grid(scan.traj.radius_um, scan.traj.pitch_um)
    gx, gy = np.meshgrid(g, g)
    return np.hypot(gx, gy) <= scan.traj.radius_um * (1 + 1e-9)


class _Segment:
    """The simulated part of the trajectory with its own time origin (what acquisition_from_run reads)."""

    def __init__(self, scan: Scan):
        k0, n = scan.k0, scan.n
        self.t_s = np.arange(n) / scan.fs_hz
        self.x_um = scan.traj.x_um[k0:k0 + n]
        self.y_um = scan.traj.y_um[k0:k0 + n]


def rms_diff(a: np.ndarray, b: np.ndarray, mask: np.ndarray | None = None) -> float:
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    ok = np.isfinite(d) if mask is None else (mask & np.isfinite(d))
    return float(np.sqrt(np.mean(d[ok] ** 2))) if np.any(ok) else math.nan


def boundary_error_nm(lp_serial, lp_sliced, n_ticks: int, slices: int, window_ticks: int = 100) -> float:
    """Max |deflection difference| within ``window_ticks`` after each interior slice boundary."""
    from twin.sim.lever import slice_plan as _slice_plan

    if slices <= 1:
        return 0.0
    per_tick = max(1, int(round(len(lp_serial.t_s) / n_ticks)))
    worst = 0.0
    for _, a, _ in _slice_plan(n_ticks, slices, 0)[1:]:
        i0 = a * per_tick
        i1 = min(len(lp_serial.t_s), i0 + window_ticks * per_tick)
        if i1 > i0:
            d = np.abs(lp_serial.deflection_nm[i0:i1] - lp_sliced.deflection_nm[i0:i1])
            worst = max(worst, float(np.max(d)))
    return worst
