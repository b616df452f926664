"""Your own z controller for constant force: integral + low-pass
=============================================================

Example: your own z controller for constant-force mode — integral + low-pass roll-off.

The built-in z loop (``controllers.z_loop``) cancels the tube's axial mode with a notch. A
simpler classic keeps the mode and rolls the loop gain off before it: an integrator followed
by a second-order low-pass (damping 0.7) at a quarter of the mode's frequency. It needs no
model of the mode's damping, only of its frequency. On the default tube it crosses over at
1.57 kHz (gain margin 7.6 dB, phase margin 45°, the phase margin setting the gain), where an
integrator alone stops at ~zeta f_n = 80 Hz; the built-in notch design crosses at 1.39 kHz
with 6 dB and 84°: less overshoot at the edges.

It is designed with python-control on the twin's own z plant (``controllers.z_loop.z_plant``:
the axial mode with the zero-order hold), with the integral gain the largest that keeps a
6 dB gain margin and a 45° phase margin, and returned as a discrete ``StateSpace`` from the
deflection error (nm) to the z drive (V), the sign included: the form of a user z controller (``z.controller``). The twin sees
a linear controller, so the event-driven constant-force pass applies.

Run it (any imaging option works; this is ``afm-twin imaging --feedback constant-force
--z-controller THIS_FILE:make``)::

    python examples/z_controller.py --quick
    python examples/z_controller.py --freq-hz 5 --curves 128 --radius-um 3
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import control
import numpy as np

#: the low-pass corner over the z mode's frequency, and its damping
CORNER_OVER_MODE, CORNER_ZETA = 0.25, 0.7
#: stability margins the integral gain must keep (the built-in design's)
MIN_GAIN_MARGIN_DB, MIN_PHASE_MARGIN_DEG = 6.0, 45.0


def design(stage_config, fs_hz: float) -> tuple[control.StateSpace, dict]:
    """Integral + low-pass, error (nm) -> u_z (V), and its margins."""
    from controllers.z_loop import z_plant

    T = 1.0 / fs_hz
    wc = 2 * math.pi * CORNER_OVER_MODE * stage_config.scanner.z.f_n_hz
    lowpass = control.sample_system(
        control.tf([wc**2], [1.0, 2 * CORNER_ZETA * wc, wc**2]), T, "tustin", prewarp_frequency=wc
    )
    integ = control.tf([T, 0.0], [1.0, -1.0], T)  # backward rectangle: T z / (z - 1)
    loop1 = integ * lowpass * z_plant(stage_config, fs_hz)  # the loop at unit integral gain
    gm1 = control.stability_margins(loop1, method="frd")[0]
    ki = gm1 / 10 ** (MIN_GAIN_MARGIN_DB / 20)  # the gain margin's limit ...
    omega = np.geomspace(2 * math.pi * 1.0, math.pi * fs_hz * 0.999, 4000)
    h = control.frequency_response(loop1, omega).complex.ravel()
    phase = np.degrees(np.unwrap(np.angle(h)))
    k = int(np.argmax(phase <= -180.0 + MIN_PHASE_MARGIN_DEG))
    ki = min(ki, 1.0 / float(np.abs(h[k - 1])))  # ... or the phase margin's
    gm, pm, _, _, _, w_pm = control.stability_margins(ki * loop1, method="frd")
    info = {
        "ki_v_per_nm_s": ki,
        "gain_margin_db": 20 * math.log10(gm),
        "phase_margin_deg": float(pm),
        "crossover_hz": float(w_pm) / (2 * math.pi),
    }
    if info["gain_margin_db"] < MIN_GAIN_MARGIN_DB - 0.05 or info["phase_margin_deg"] < MIN_PHASE_MARGIN_DEG - 0.5:
        raise ValueError(f"integral + low-pass design misses its margins: {info}")
    return -control.ss(ki * integ * lowpass), info


def make(stage_config, z_config, fs_hz: float) -> control.StateSpace:
    """The factory ``z.controller`` names: ``(stage_config, z_config, fs_hz) -> StateSpace``."""
    return design(stage_config, fs_hz)[0]


def main(argv=None) -> int:
    from twin.app.cli import main as afm_twin

    return afm_twin(
        [
            "imaging",
            "--feedback",
            "constant-force",
            "--z-controller",
            f"{Path(__file__).resolve()}:make",
            *(sys.argv[1:] if argv is None else argv),
        ]
    )


if __name__ == "__main__":
    raise SystemExit(main())
