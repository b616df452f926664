"""Your own sample: a line grating
===============================

Example: your own sample — a line grating (parallel SiO2 ridges), imaged like TGQ1.

Calibration gratings come as square pillars (TGQ1, the twin's default sample) or as lines
(NT-MDT's TGZ series: parallel steps on a 3 µm period, heights from ~20 nm up). This
sample is ridges along y: box geoms of width ``duty x period_um`` and height ``height_nm``,
repeating along x. The defaults (3 µm period, 20 nm, duty 0.5) mirror TGQ1 so the images
compare directly; they are this example's choice, not a manufacturer's datasheet.

A sample is an object with ``name``, ``config`` (a dataclass of :func:`twin.core.config.param`
fields with a ``validate()`` method), ``extent_um``, ``add_to_spec(body, default_class)``
(its MuJoCo geoms) and ``tip_height_nm(x_um, y_um, tip_radius_nm)`` (its tip-convolved
truth), registered with :func:`twin.model.samples.register_sample`. It declares what the image
metrics may report of it (``lattice = "1d"``: the period of the lines; ``two_level``: a step
height), so ``period_um`` is the lines' period rather than a 2-D lattice's. It has no box-pillar
lattice (``pillars``), so ``imaging.lever_stepping = "auto"`` takes the quasi-static pass on its
tip-convolved surface (:mod:`twin.sim.lever.surface`: the lever's equilibrium from its
``tip_height_nm``, checked by stepping windows in MuJoCo), or steps every 1 µs where the lever
would lag the surface or the check refuses it. Use it with any imaging option::

    python examples/custom_sample.py --quick
    afm-twin imaging --plugin examples/custom_sample.py --sample lines --set sample.period_um=2
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import mujoco
import numpy as np

from twin.core.config import param  # noqa: E402
from twin.core.errors import require, require_finite_positive  # noqa: E402
from twin.model.samples import register_sample  # noqa: E402


@dataclass
class LineGratingConfig:
    """Parallel ridges along y (``--set sample.*``)."""

    period_um: float = param(3.0, "µm", "as TGQ1 (paper Sec. VI-B), for a direct comparison", "choice")
    height_nm: float = param(20.0, "nm", "as TGQ1 (paper Sec. VI-B)", "choice")
    duty: float = param(0.5, "1", "ridge width / period, as TGQ1", "choice")
    extent_um: float = param(10.5, "µm", "half-width of the patterned square", "choice")
    offset_x_um: float = param(0.0, "µm", "x of a ridge centre in the sample frame", "choice")

    def validate(self) -> None:
        """Raise :class:`twin.core.errors.ConfigError` on a value out of range."""
        require_finite_positive("sample.period_um", self.period_um, "µm")
        require_finite_positive("sample.height_nm", self.height_nm, "nm")
        require(0 < self.duty < 1, f"sample.duty must be in (0, 1), got {self.duty}")
        require(
            math.isfinite(self.extent_um) and 8.0 <= self.extent_um <= 200.0,
            f"sample.extent_um must be in [8, 200] µm, got {self.extent_um}",
        )
        require(math.isfinite(self.offset_x_um), f"sample.offset_x_um must be finite, got {self.offset_x_um}")


class LineGrating:
    """Ridges along y on a flat floor (the sample protocol, :mod:`twin.model.samples`).

    Parameters
    ----------
    config : LineGratingConfig
        Its parameters.
    """

    name = "lines"
    Config = LineGratingConfig
    #: what the image metrics may report (twin.model.samples.declared_metrics): a 1-D grating's
    #: period, however few periods the field holds, and a step height between its two levels
    lattice = "1d"
    two_level = True

    def __init__(self, config: LineGratingConfig | None = None):
        self.config = config if config is not None else LineGratingConfig()

    @property
    def extent_um(self) -> float:
        """Half-width of the patterned square (µm)."""
        return self.config.extent_um

    def centres_um(self) -> np.ndarray:
        """x of every ridge that lies fully inside ±extent_um (µm)."""
        c = self.config
        half = c.duty * c.period_um / 2
        n = int(math.ceil((c.extent_um + abs(c.offset_x_um)) / c.period_um)) + 1
        xs = c.offset_x_um + np.arange(-n, n + 1) * c.period_um
        return xs[np.abs(xs) + half <= c.extent_um]

    def add_to_spec(self, body, default_class) -> list[str]:
        """Add the ridges as box geoms (class ``default_class``, given at creation) to the sample body.

        Parameters
        ----------
        body : mujoco.MjsBody
            The sample body.
        default_class : mujoco.MjsDefault
            The surface geoms' default class.
        """
        c = self.config
        h_um = c.height_nm * 1e-3
        names = []
        for i, x in enumerate(self.centres_um()):
            g = body.add_geom(default=default_class)
            g.name = f"ridge_{i}"
            g.type = mujoco.mjtGeom.mjGEOM_BOX
            g.size = [c.duty * c.period_um / 2, c.extent_um, h_um / 2]
            g.pos = [x, 0.0, h_um / 2]
            names.append(g.name)
        return names

    def tip_height_nm(self, x_um, y_um, tip_radius_nm: float) -> np.ndarray:
        """Apex height (nm) of a sphere tip resting on the ridges at sample points (x, y) µm.

        Over a ridge: the height; within R of an edge: h - R + sqrt(R^2 - d^2) (the sphere on
        the edge line); elsewhere the floor.

        Parameters
        ----------
        x_um, y_um : array_like
            Sample-frame points (µm).
        tip_radius_nm : float
            Radius of the sphere tip (nm).
        """
        c = self.config
        x = np.asarray(x_um, dtype=float)
        y = np.asarray(y_um, dtype=float)
        p, half, h, R = c.period_um, c.duty * c.period_um / 2, c.height_nm, float(tip_radius_nm)
        d_nm = np.maximum(np.abs((x - c.offset_x_um + p / 2) % p - p / 2) - half, 0.0) * 1e3
        if R <= 0:
            z = np.where(d_nm <= 0, h, 0.0)
        else:
            z = np.maximum(np.where(d_nm < R, h - R + np.sqrt(np.maximum(R * R - d_nm * d_nm, 0.0)), 0.0), 0.0)
        inside = (np.abs(x) <= c.extent_um) & (np.abs(y) <= c.extent_um)
        return np.where(inside, z, 0.0)


register_sample("lines", LineGrating, LineGratingConfig)


def main(argv=None) -> int:
    from twin.app.cli import main as afm_twin

    return afm_twin(["imaging", "--sample", "lines", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    raise SystemExit(main())
