"""Benchmark: what the piezo's drive chain costs on the paper-size image.

The paper-size default image (CAV 5 Hz, 512 curves, r = 6 µm, 51.1 s simulated) under charge
drive with hysteresis, creep and drift on, against the same run with them off (the linear
tube), round-robin in one process (``interleaved``: a load change hits both alike), best of
``--repeat``. Target: the chain's run within 1.5x of the linear one. Also reports how many
solves of the loop the drive chain's fixed point took, and the image's difference.

    python benchmarks/bench_piezo.py
    python benchmarks/bench_piezo.py --quick      # 64 curves
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np

import _common  # noqa: F401  (puts the source checkout on sys.path)
from _common import Bench, interleaved

#: the chain as scenarios/piezo.py switches it on, with its drift rate
CHAIN_ON = {
    "scanner.hysteresis": True,
    "scanner.creep": True,
    "scanner.drive": "charge",
    "scanner.drift_nm_per_min": 2.0,
}


def main(argv=None) -> int:
    from controllers.loops import ControllerSection
    from twin.core.config import apply_overrides
    from twin.core.parameters import StageConfig
    from twin.imaging import ImagingConfig, form_images, run_scan

    b = Bench("bench_piezo", __doc__)
    b.parser.add_argument("--quick", action="store_true", help="64 curves instead of the paper's 512")
    a = b.parse(argv)
    s = ImagingConfig(freq_hz=5.0, curves=64 if a.quick else 512)
    from twin.model.drive import LINEAR_TUBE

    linear = apply_overrides(StageConfig(), LINEAR_TUBE)
    cfgs = {"linear tube": linear, "drive chain": apply_overrides(StageConfig(), CHAIN_ON)}

    def scan(cfg):
        return lambda: run_scan(cfg, ControllerSection().controller, s, show_progress=False)

    m = interleaved({k: scan(c) for k, c in cfgs.items()}, a.repeat)
    for meas in m.values():
        b.add(meas)
    ratio = m["drive chain"].wall_s / m["linear tube"].wall_s
    traj, run, acq, _ = m["drive chain"].value
    img_on = form_images(acq, traj, cfgs["drive chain"])[0]["planned"]
    traj0, _, acq0, _ = m["linear tube"].value
    img_off = form_images(acq0, traj0, cfgs["linear tube"])[0]["planned"]
    d = img_on - img_off
    b.target(
        "paper-size image with the drive chain / without",
        "<= 1.5x",
        f"{ratio:.2f}x",
        ratio <= 1.5,
        f"{m['drive chain'].wall_s:.2f} s / {m['linear tube'].wall_s:.2f} s",
    )
    b.target("the chain's fixed point: solves of the loop", "information", str(run.drive_iterations), None)
    b.target(
        "image difference (planned positions), rms", "information", f"{float(np.sqrt(np.nanmean(d * d))):.3g} nm", None
    )
    b.numbers = {"ratio": ratio, "solves": run.drive_iterations, "simulated_s": float(traj.t_total_s)}
    return b.finish()


if __name__ == "__main__":
    raise SystemExit(main())
