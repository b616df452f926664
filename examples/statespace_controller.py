"""Your own linear controller as a StateSpace: notch + integral
============================================================

Example: your own linear controller as a python-control StateSpace — notch + integral.

Instead of the paper's PPF damping loop, this controller cancels the tube's first mode with a
notch filter (zeros on the identified resonance, poles at damping 0.7) and tracks with an
integrator, one per axis (a classic alternative for piezo tubes, e.g. Schitter et al.,
IEEE Trans. Control Syst. Technol. 2007; Devasia, Eleftheriou & Moheimani, IEEE TCST 15(5),
2007). It is designed with python-control on the twin's own discrete plant of each axis
(:class:`twin.model.lti.StagePlant`: mode, sensor pole, IO delay), with the integral gain
set to the largest value that keeps a 6 dB gain margin and 45° phase margin, and returned as
one discrete ``StateSpace``: inputs [r_x, r_y, y_x, y_y] (µm), outputs [u_x, u_y] (V).

The twin sees a linear controller, so the scanner loop is solved through MuJoCo's tick map
(the fast path) and CAV scans are shaped with the closed loop this controller makes.

Run it (any imaging option works; this is ``afm-twin imaging --controller THIS_FILE:make``)::

    python examples/statespace_controller.py --quick
    python examples/statespace_controller.py --freq-hz 15 --curves 256
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import control
import numpy as np

#: damping of the notch's poles (its zeros sit on the plant's resonance)
NOTCH_POLE_ZETA = 0.7
#: stability margins the integral gain must keep (the built-in design's spec)
MIN_GAIN_MARGIN_DB, MIN_PHASE_MARGIN_DEG = 6.0, 45.0


def axis_controller(axis_plant, fs_hz: float) -> tuple[control.StateSpace, dict]:
    """Notch + integral for one axis, e -> u (V per µm), discrete at ``fs_hz``; and its margins."""
    wn, z = axis_plant.wn_rad_s, axis_plant.zeta
    T = 1.0 / fs_hz
    notch = control.ss(control.tf([1.0, 2 * z * wn, wn**2], [1.0, 2 * NOTCH_POLE_ZETA * wn, wn**2]))
    notch_d = control.sample_system(notch, T, method="bilinear", prewarp_frequency=wn)
    integ = control.ss([[1.0]], [[1.0]], [[T]], [[T]], T)  # 1/s, backward rectangle: T z / (z - 1)
    plant = axis_plant.discrete(fs_hz)  # u (V) -> sensor (µm), the twin's chain
    loop1 = integ * notch_d * plant  # the loop at unit integral gain
    # integral gain: the crossover where the phase has reached -180° + 45° (the phase margin
    # target) sets it; if that leaves less than the gain-margin target, the gain margin sets it
    omega = np.geomspace(2 * math.pi * 1.0, math.pi * fs_hz * 0.999, 1000)
    resp = control.frd(loop1, omega)  # python-control's frequency-response data of the loop
    h = resp.complex.ravel()
    phase_deg = np.degrees(np.unwrap(np.angle(h)))
    k = int(np.argmax(phase_deg <= -180.0 + MIN_PHASE_MARGIN_DEG))
    ki = 1.0 / float(np.abs(h[k - 1]))  # the last grid point with at least the phase margin
    gm1 = control.stability_margins(resp)[0]
    ki = min(ki, gm1 / 10 ** (MIN_GAIN_MARGIN_DB / 20))
    gm, pm, _, _, _, _ = control.stability_margins(ki * resp)
    info = {"ki_per_s": ki, "gain_margin_db": 20 * math.log10(gm), "phase_margin_deg": float(pm)}
    if info["gain_margin_db"] < MIN_GAIN_MARGIN_DB - 0.05 or info["phase_margin_deg"] < MIN_PHASE_MARGIN_DEG - 0.5:
        raise ValueError(f"notch + integral design misses its margins: {info}")
    return ki * integ * notch_d, info


def design(stage_config, fs_hz: float) -> tuple[control.StateSpace, dict]:
    """The two-axis controller as one StateSpace [r_x, r_y, y_x, y_y] -> [u_x, u_y], and its margins."""
    from twin.model.lti import StagePlant

    plant = StagePlant.from_stage_config(stage_config)
    parts = {ax: axis_controller(plant.axis(ax), fs_hz) for ax in "xy"}
    errors = np.array([[1.0, 0.0, -1.0, 0.0], [0.0, 1.0, 0.0, -1.0]])  # e = r - y per axis
    k = control.append(parts["x"][0], parts["y"][0]) * errors
    return k, {ax: info for ax, (_, info) in parts.items()}


def make(stage_config, fs_hz: float) -> control.StateSpace:
    """The controller factory ``--controller`` calls: ``(stage_config, fs_hz) -> StateSpace``."""
    return design(stage_config, fs_hz)[0]


def main(argv=None) -> int:
    from twin.app.cli import main as afm_twin

    return afm_twin(
        ["imaging", "--controller", f"{Path(__file__).resolve()}:make", *(sys.argv[1:] if argv is None else argv)]
    )


if __name__ == "__main__":
    raise SystemExit(main())
