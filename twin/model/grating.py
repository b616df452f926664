"""TGQ1-style grating: pillar layout, MJCF generation and the true (tip-convolved) surface.

Sample frame: the grating body rides on the scanner; x, y in µm, heights in nm, the floor
at height 0 and the tops of the square pillars at ``height_nm``. A pillar is centred at
``(offset_x_um, offset_y_um)`` and the lattice repeats every ``period_um``.

Because the sample moves under a fixed tip, the sample point under the tip when the
scanner is displaced by (x, y) is (-x, -y): :meth:`Grating.height_under_tip_nm` does that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from twin.core.parameters import GratingConfig


@dataclass(frozen=True)
class Grating:
    """Pillar lattice built from a :class:`GratingConfig`."""

    config: GratingConfig

    @property
    def side_um(self) -> float:
        """Side of a square pillar (µm)."""
        return self.config.duty * self.config.period_um

    def centres_um(self) -> np.ndarray:
        """(n, 2) centres of all pillars that lie fully inside ±extent_um."""
        c = self.config
        half = self.side_um / 2
        n = int(math.ceil((c.extent_um + abs(c.offset_x_um) + abs(c.offset_y_um)) / c.period_um)) + 1
        k = np.arange(-n, n + 1)
        xs = c.offset_x_um + k * c.period_um
        ys = c.offset_y_um + k * c.period_um
        xs = xs[np.abs(xs) + half <= c.extent_um]
        ys = ys[np.abs(ys) + half <= c.extent_um]
        X, Y = np.meshgrid(xs, ys, indexing="xy")
        return np.column_stack([X.ravel(), Y.ravel()])

    def add_to_spec(self, body, default_class) -> int:
        """Add the pillars as box geoms (class ``sample_surface``) to an MjSpec body.

        Returns the number of pillars. Box pillars, not a height field: boxes are exact,
        height fields facet sharp steps (docs/physics.md#contact-at-nm-scale).
        """
        h_um = self.config.height_nm * 1e-3
        half = self.side_um / 2
        count = 0
        for i, (cx, cy) in enumerate(self.centres_um()):
            # the class must be given at creation: MjSpec copies a default's values only then
            # (assigning .classname later leaves MuJoCo's global defaults, e.g. condim 3)
            g = body.add_geom(default=default_class)
            g.name = f"pillar_{i}"
            g.type = mujoco.mjtGeom.mjGEOM_BOX
            g.size = [half, half, h_um / 2]
            g.pos = [cx, cy, h_um / 2]
            count += 1
        return count

    # -- truth ---------------------------------------------------------------------------
    def height_nm(self, x_um, y_um) -> np.ndarray:
        """True surface height (nm) at sample-frame points (no tip convolution)."""
        return self.tip_height_nm(x_um, y_um, tip_radius_nm=0.0)

    def tip_height_nm(self, x_um, y_um, tip_radius_nm: float) -> np.ndarray:
        """Height (nm) of the apex of a sphere tip resting on the surface at (x, y).

        This is the tip-convolved truth: a sphere of radius R resting near a pillar edge at
        horizontal distance d < R sits on the edge at apex height h - R + sqrt(R^2 - d^2).
        """
        c = self.config
        x = np.asarray(x_um, dtype=float)
        y = np.asarray(y_um, dtype=float)
        p = c.period_um
        half = self.side_um / 2
        # position relative to the nearest pillar centre of the (infinite) lattice
        dx = np.abs((x - c.offset_x_um + p / 2) % p - p / 2)
        dy = np.abs((y - c.offset_y_um + p / 2) % p - p / 2)
        ex = np.maximum(dx - half, 0.0)
        ey = np.maximum(dy - half, 0.0)
        d_nm = np.hypot(ex, ey) * 1e3
        h = c.height_nm
        R = float(tip_radius_nm)
        if R <= 0:
            z = np.where(d_nm <= 0, h, 0.0)
        else:
            z = np.where(d_nm < R, h - R + np.sqrt(np.maximum(R * R - d_nm * d_nm, 0.0)), 0.0)
            z = np.maximum(z, 0.0)
        inside = (np.abs(x) <= c.extent_um) & (np.abs(y) <= c.extent_um)
        return np.where(inside, z, 0.0)

    def footprint_distance_um(self, x_um, y_um) -> np.ndarray:
        """Signed horizontal distance (µm) from sample-frame points to the nearest pillar's
        footprint boundary: > 0 outside (over the floor), < 0 inside (over a pillar top).

        Points whose nearest lattice pillar lies outside ``±extent_um`` (no pillar there)
        get +inf (the floor, no edge near).
        """
        c = self.config
        x = np.asarray(x_um, dtype=float)
        y = np.asarray(y_um, dtype=float)
        p = c.period_um
        half = self.side_um / 2
        # position relative to the nearest lattice centre (in place: ~1 M points per lever pass)
        rx = x - c.offset_x_um
        rx -= p * np.rint(rx / p)
        ry = y - c.offset_y_um
        ry -= p * np.rint(ry / p)
        ex = np.abs(rx)
        ex -= half
        ey = np.abs(ry)
        ey -= half
        inside = np.maximum(ex, ey)  # <= 0 inside the footprint
        d = np.hypot(np.maximum(ex, 0.0), np.maximum(ey, 0.0))
        np.copyto(d, inside, where=inside <= 0)
        lim = c.extent_um + 1e-9 - half  # |centre| beyond it: no pillar there
        if d.size and max(float(np.max(np.abs(x))), float(np.max(np.abs(y)))) + p / 2 > lim:
            d[(np.abs(x - rx) > lim) | (np.abs(y - ry) > lim)] = np.inf
        return d

    def height_under_tip_nm(self, scanner_x_um, scanner_y_um, tip_radius_nm: float = 0.0) -> np.ndarray:
        """Surface (or tip-apex) height under the fixed tip for scanner displacement (x, y)."""
        return self.tip_height_nm(-np.asarray(scanner_x_um), -np.asarray(scanner_y_um), tip_radius_nm)
