"""Ground relief under the city: the ground is not flat, and the barometer does not know it.

The synthetic city's height map holds buildings and trees on a flat ground. Real cities sit on
hills: over a mission the ground under the vehicle rises and falls by metres, so the height
*above the ground* (what sets the image scale) differs from the barometric height above the
take-off point by a few percent, and a VO that scales its increments by the barometer drifts by
metres. :class:`TerrainField` is a smooth random relief (a sum of plane waves, like
:class:`streetnavd.sim.sensors.MagneticHeadingField`), zero at the take-off point. The renderer
puts the camera at its true height above the ground under the nadir and meets every pixel's ray
with the relief where it is (a footprint on a slope is seen as a slope: a VO that assumed the
ground flat under the nadir and carried its depth from frame to frame would otherwise be
flattered, because the whole footprint would rise and fall with the nadir).
"""

from __future__ import annotations

import math

import numpy as np

#: Defaults: a relief of 2.5 m standard deviation over hills of ~150 m.
RELIEF_STD_M = 2.5
RELIEF_LENGTH_M = 150.0


class TerrainField:
    """Ground height (m, up) relative to the take-off point, smooth over ``length_m``."""

    def __init__(self, std_m: float, length_m: float, rng: np.random.Generator, origin_ne: tuple[float, float],
                 waves: int = 24):
        self.std_m = std_m
        self._k = rng.normal(0.0, 1.0 / length_m, (waves, 2))
        self._phase = rng.uniform(0.0, 2.0 * math.pi, waves)
        self._amp = std_m * math.sqrt(2.0 / waves)
        self._zero = 0.0
        self._zero = self.height_m(*origin_ne)

    def height_m(self, north_m, east_m):
        """Height at a point (float), or at arrays of points (an array of their shape)."""
        n, e = np.asarray(north_m, dtype=np.float64), np.asarray(east_m, dtype=np.float64)
        if self.std_m == 0.0:
            return 0.0 if n.ndim == 0 else np.zeros(np.broadcast(n, e).shape)
        arg = np.multiply.outer(n, self._k[:, 0]) + np.multiply.outer(e, self._k[:, 1]) + self._phase
        h = self._amp * np.cos(arg).sum(axis=-1) - self._zero
        return float(h) if h.ndim == 0 else h


def terrain_for(seed: int, start_ne: tuple[float, float], std_m: float = RELIEF_STD_M,
                length_m: float = RELIEF_LENGTH_M) -> TerrainField:
    """The relief of world ``seed``, zero where the vehicle takes off."""
    return TerrainField(std_m, length_m, np.random.default_rng([seed, 7001]), start_ne)
