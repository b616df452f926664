"""Your own controller as a Python object: PPF + integral behind rails
===================================================================

Example: your own controller as a Python object — PPF + integral behind voltage rails.

A real drive chain saturates: the DAC and the charge amplifier have rails. This controller is
the paper's PPF + integral loop (the twin's built-in :class:`controllers.discrete.DiscreteController`,
used as a building block) with its output clipped to ``±rail_v`` and *anti-windup*: while an
axis sits on its rail its integrator holds instead of winding up. That is nonlinear, so the
twin cannot solve the loop through MuJoCo's tick map; it steps the loop tick by tick through
MuJoCo (~24 µs per tick) and says so in ``summary.json`` (``controller.loop_method = "tick"``).
A Python object needs only ``reset()`` and ``step(reference_um, sensor_um) -> voltage_v``;
``reset_steady`` (optional) starts it at rest away from the centre.

Run it (this is ``afm-twin imaging --controller THIS_FILE:make``)::

    python examples/object_controller.py --quick
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

#: default rails (V): a ±10 V DAC into a charge amplifier of unit gain (the stage's drive is in V
#: per µm of static deflection, scanner.{x,y}.gain_um_per_v); a 6 µm scan needs < 7 V
DEFAULT_RAIL_V = 10.0


class RailLimitedController:
    """PPF + integral (built-in coefficients) with output rails and conditional integration.

    Parameters
    ----------
    fs_hz : float
        Controller rate (Hz).
    rail_v : float
        Output limit per axis (V).
    loop : controllers.loops.LoopConfig, optional
        Coefficients (default: the twin's built-in design).
    """

    def __init__(self, fs_hz: float, rail_v: float = DEFAULT_RAIL_V, loop=None):
        from controllers.discrete import DiscreteController
        from controllers.loops import ControllerSection

        if not (np.isfinite(rail_v) and rail_v > 0):
            raise ValueError(f"rail_v must be > 0 V, got {rail_v!r}")
        self.inner = DiscreteController(ControllerSection().controller if loop is None else loop, fs_hz)
        self.rail_v = float(rail_v)
        self.clipped_ticks = 0

    def reset(self) -> None:
        self.inner.reset()
        self.clipped_ticks = 0

    def reset_steady(self, position_um, u_hold_v) -> None:
        self.inner.reset_steady(position_um, u_hold_v=u_hold_v)
        self.clipped_ticks = 0

    def step(self, reference_um, sensor_um) -> np.ndarray:
        integrators = self.inner.state[:, 0].copy()  # state per axis: [integrator, PPF filter (2)]
        u = self.inner.step(reference_um, sensor_um)
        over = np.abs(u) > self.rail_v
        if over.any():
            self.inner.state[over, 0] = integrators[over]  # anti-windup: hold the integrator on the rail
            self.clipped_ticks += 1
        return np.clip(u, -self.rail_v, self.rail_v)


def make(stage_config, fs_hz: float) -> RailLimitedController:
    """The controller factory ``--controller`` calls: ``(stage_config, fs_hz) -> object``."""
    return RailLimitedController(fs_hz)


def main(argv=None) -> int:
    from twin.app.cli import main as afm_twin

    return afm_twin(
        ["imaging", "--controller", f"{Path(__file__).resolve()}:make", *(sys.argv[1:] if argv is None else argv)]
    )


if __name__ == "__main__":
    raise SystemExit(main())
