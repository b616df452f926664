"""Benchmark: what the physical contact (restitution 0.95) costs against the default contact.

Measured in one run, round-robin (a load change hits every variant alike), on the default 30 Hz
CAV image (``twin.image()``; ``--quick``: 24 curves over r = 3 µm):

* the default contact: ``contact.restitution = 0`` at ``physics.contact_dt_us = 1``;
* the physical candidate: ``contact.restitution = 0.95`` (Garcia et al., PRL 97, 016103, 2006: at
  most 50 eV of a ~500 eV landing) at ``physics.contact_dt_us = 0.25``, the coarsest step at which a
  tip dropped onto either face comes to rest (at 0.5 µs it bounces on a top for ever, a limit cycle
  of the discretised contact: ``tests/sim/test_linear_lever.py``);

each with the lever pass ``auto`` chooses (the event windows, their rings and flights carried on in
closed form, ``twin.sim.lever.linear_lever``). With ``--quick`` the candidate is also stepped
densely, and the event-driven image is compared with it (rms, nm). The targets: the
candidate at most 1.5x the default's on the default image, and events within 0.01 nm rms of dense.

    python benchmarks/bench_physical_contact.py --quick
    python benchmarks/bench_physical_contact.py
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common  # noqa: F401  (puts the source checkout on sys.path)
from _common import Bench, interleaved

DEFAULT = {"contact.restitution": 0.0, "physics.contact_dt_us": 1.0}
PHYSICAL = {"contact.restitution": 0.95, "physics.contact_dt_us": 0.25}


def main(argv=None) -> int:
    import warnings

    import numpy as np

    import twin
    from twin.core.config import apply_overrides
    from twin.core.parameters import StageConfig

    b = Bench("bench_physical_contact", __doc__)
    b.parser.add_argument("--quick", action="store_true", help="the quick image (24 curves over r = 3 µm)")
    a = b.parse(argv)
    results = {}

    def image(name, changes, **kw):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            r = twin.image(stage=apply_overrides(StageConfig(), changes), quick=a.quick, **kw)
        results[name] = r
        return r

    size = "quick" if a.quick else "default"
    runs = {
        f"{size} image, default contact (e = 0, 1 µs)": lambda: image("default", DEFAULT),
        f"{size} image, physical contact (e = 0.95, 0.25 µs)": lambda: image("physical", PHYSICAL),
    }
    m = interleaved(runs, a.repeat)
    for meas in m.values():
        b.add(meas)
    default, physical = (meas.wall_s for meas in m.values())
    ev = results["physical"].info.get("lever_events") or {}
    b.target(
        f"physical / default, {size} 30 Hz image",
        "<= 1.5",
        f"{physical / default:.1f}",
        physical / default <= 1.5,
        f"lever pass {results['physical'].info.get('lever_stepping_used')}, "
        f"{ev.get('stepped_fraction', float('nan')):.3f} of the steps stepped in MuJoCo",
    )
    b.numbers.update({"physical_over_default": physical / default, "physical_events": ev})
    if a.quick:
        dense = interleaved(
            {"quick image, physical contact, dense": lambda: image("dense", PHYSICAL, lever_stepping="dense")}, 1
        )
        for meas in dense.values():
            b.add(meas)
        d = np.asarray(results["physical"].acq.deflection_nm) - np.asarray(results["dense"].acq.deflection_nm)
        rms = float(np.sqrt(np.mean(d**2)))
        b.target("events against dense, physical contact (rms)", "<= 0.01 nm", f"{rms:.4f} nm", rms <= 0.01)
        b.numbers.update({"events_vs_dense_rms_nm": rms, "events_vs_dense_max_nm": float(np.max(np.abs(d)))})
    return b.finish()


if __name__ == "__main__":
    raise SystemExit(main())
