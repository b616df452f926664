"""A quasi-static lab record: hysteresis loops and creep
=====================================================

Make a quasi-static record of the made-up lab stage: its hysteresis loops and its creep.

The lab stage of ``make_stage_record.py`` (the same modes, gains and sample rate), driven by
voltage amplifiers, with the piezo's hysteresis and creep below: two cycles of a 1 Hz
triangle of +-20 V (about half the tube's range), then a step to +20 V held for 4 s. Played
into the twin's MuJoCo stage open loop, through its drive chain. ``scenarios/calibrate.py``
should find the loop and the creep again, together with the linear parameters from the noise
record::

    python examples/make_quasi_static_record.py runs/quasi_static_record.csv
    python scenarios/calibrate.py --record examples/stage_record.csv \\
        --record runs/quasi_static_record.csv --set ident.resolution_hz=1 --set scanner.drive=voltage

(The record is not kept in the repository: 30 000 rows, ~1.6 MB.)
"""

from __future__ import annotations

import sys
from pathlib import Path

from make_stage_record import LAB_STAGE  # noqa: E402

#: the lab stage's piezo: what the calibration should recover (with LAB_STAGE's linear values)
LAB_PIEZO = {
    "scanner.drive": "voltage",
    "scanner.hysteresis": True,
    "scanner.hysteresis_voltage_percent": 10.0,
    "scanner.creep": True,
    "scanner.creep_gamma_per_decade": 0.015,
}
AMPLITUDE_V = 20.0
CYCLES = 2
HOLD_S = 4.0
OUT = Path("quasi_static_record.csv")


def drive(fs_hz: float):
    """The drive (n, 2): the triangle on x and y (y in opposite phase), then the held step."""
    import numpy as np

    t = np.arange(int(round(CYCLES * fs_hz))) / fs_hz
    tri = AMPLITUDE_V * (2 * np.abs(2 * ((t + 0.25) % 1.0) - 1) - 1)  # starts at 0 V, rising
    u = np.r_[tri, np.linspace(tri[-1], AMPLITUDE_V, int(0.1 * fs_hz)), np.full(int(HOLD_S * fs_hz), AMPLITUDE_V)]
    return np.column_stack([u, -u])


def main(path: Path = OUT) -> Path:
    import numpy as np

    from twin.core.config import apply_overrides
    from twin.core.parameters import StageConfig
    from twin.io.records import write_record_csv
    from twin.model.stage import Stage

    stage = Stage(apply_overrides(StageConfig(), {**LAB_STAGE, **LAB_PIEZO}), scene="scanner")
    u = drive(stage.fs_hz)
    res = stage.simulate_open_loop(u, start_xy_um=(0.0, 0.0))
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_record_csv(path, np.arange(len(u)) / stage.fs_hz, u, np.asarray(res.sensor_um), digits=6)


if __name__ == "__main__":
    print(main(Path(sys.argv[1]) if len(sys.argv) > 1 else OUT))
