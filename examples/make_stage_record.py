"""An identification record of a made-up lab stage
===============================================

Make ``examples/stage_record.csv``: an identification record of a made-up lab stage.

The "lab stage" is the twin with the values below (not the paper's): both drives excited at
once with independent band-limited noise (0.5 Vpk, 1 Hz-2 kHz), sampled at 5 kHz for 2.6 s,
with 2 nm rms of sensor noise. ``scenarios/calibrate.py`` should find these values again::

    python examples/make_stage_record.py                  # rewrites examples/stage_record.csv
    python scenarios/calibrate.py --record examples/stage_record.csv --set ident.resolution_hz=1

The record is short (to keep the file small), so it is calibrated at 1 Hz resolution; the
modes' half-power bandwidths 2 ζ f_n are 10 and 16 Hz.
"""

from __future__ import annotations

import sys
from pathlib import Path


#: the made-up lab stage: what the calibration should recover
LAB_STAGE = {
    "physics.fs_hz": 5000.0,
    "physics.scanner_substeps": 4,  # RK4 true to the mode at 5 kHz (rk4_substeps)
    "scanner.x.f_n_hz": 640.0,
    "scanner.x.zeta": 0.008,
    "scanner.x.gain_um_per_v": 1.2,
    "scanner.x.io_delay_us": 40.0,
    "scanner.y.f_n_hz": 655.0,
    "scanner.y.zeta": 0.012,
    "scanner.y.gain_um_per_v": 1.05,
    "scanner.y.io_delay_us": 25.0,
    "scanner.coupling_db": -33.0,
    "sensor.noise_nm_rms": 2.0,
    "sensor.seed": 11,
}
DURATION_S = 2.6
OUT = Path(__file__).with_name("stage_record.csv")


def main(path: Path = OUT) -> Path:
    from twin.core.config import apply_overrides
    from twin.core.parameters import StageConfig
    from twin.ident.experiment import IdentConfig, twin_record
    from twin.io.records import write_record_csv
    from twin.model.stage import Stage

    stage = Stage(apply_overrides(StageConfig(), LAB_STAGE), scene="scanner")
    rec = twin_record(stage, ("x", "y"), DURATION_S, IdentConfig(band_hi_hz=2000.0), seed=5)
    return write_record_csv(path, rec.t_s, rec.drive_v, rec.sensor_um, digits=6)


if __name__ == "__main__":
    print(main(Path(sys.argv[1]) if len(sys.argv) > 1 else OUT))
