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

``sim --terrain-relief-m X`` (:func:`relief_for`) is a city on hills: the smooth relief scaled so
that the ground over the city reaches X metres above or below the take-off point, plus a few
steps (terraces, retaining walls, an embankment: the ground jumps by 8-20 % of X over 2 m). A
street 20 m below the take-off ground at 100 m is a 25 % larger image scale than the barometer
says (issue 19 item 2: the navigator measures the height above the ground from the landmark
scale and follows it with VO, ``core/ground_height.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Defaults: a relief of 2.5 m standard deviation over hills of ~150 m.
RELIEF_STD_M = 2.5
RELIEF_LENGTH_M = 150.0


#: ``relief_for``: steps in the ground (count, share of the relief each, width m).
RELIEF_STEPS = 3
RELIEF_STEP_SHARE = (0.08, 0.2)
RELIEF_STEP_WIDTH_M = 2.0
#: ``relief_for`` scales the ground so that its largest height over the city is the relief asked for,
#: measured on a grid of this spacing (m).
RELIEF_GRID_M = 10.0


@dataclass(frozen=True)
class GroundStep:
    """A straight step in the ground: ``rise_m`` higher on the side the unit ``normal_ne`` points to."""

    normal_ne: tuple[float, float]
    offset_m: float  # signed distance of the step line from the origin along the normal
    rise_m: float
    width_m: float = RELIEF_STEP_WIDTH_M


class TerrainField:
    """Ground height (m, up) relative to the take-off point, smooth over ``length_m``, with ``steps``."""

    def __init__(self, std_m: float, length_m: float, rng: np.random.Generator, origin_ne: tuple[float, float],
                 waves: int = 24, steps: tuple[GroundStep, ...] = (), scale: float = 1.0):
        self.std_m = std_m
        self.steps = steps
        self._k = rng.normal(0.0, 1.0 / length_m, (waves, 2))
        self._phase = rng.uniform(0.0, 2.0 * math.pi, waves)
        self._amp = std_m * math.sqrt(2.0 / waves)
        self._scale = scale
        self._origin = origin_ne
        self._zero = 0.0
        self._zero = self.height_m(*origin_ne)

    def scaled(self, factor: float) -> TerrainField:
        """The same relief ``factor`` times higher (still zero at the take-off point)."""
        out = object.__new__(TerrainField)
        out.__dict__.update(self.__dict__)
        out._scale = self._scale * factor
        out._zero = 0.0
        out._zero = out.height_m(*self._origin)
        return out

    def height_m(self, north_m, east_m):
        """Height at a point (float), or at arrays of points (an array of their shape)."""
        n, e = np.asarray(north_m, dtype=np.float64), np.asarray(east_m, dtype=np.float64)
        if self.std_m == 0.0 and not self.steps:
            return 0.0 if n.ndim == 0 else np.zeros(np.broadcast(n, e).shape)
        arg = np.multiply.outer(n, self._k[:, 0]) + np.multiply.outer(e, self._k[:, 1]) + self._phase
        h = self._amp * np.cos(arg).sum(axis=-1)
        for st in self.steps:
            d = n * st.normal_ne[0] + e * st.normal_ne[1] - st.offset_m
            h = h + st.rise_m * 0.5 * (1.0 + np.tanh(2.0 * d / st.width_m))
        h = self._scale * h - self._zero
        return float(h) if h.ndim == 0 else h

    @property
    def has_steps(self) -> bool:
        return bool(self.steps)


def terrain_for(seed: int, start_ne: tuple[float, float], std_m: float = RELIEF_STD_M,
                length_m: float = RELIEF_LENGTH_M) -> TerrainField:
    """The relief of world ``seed``, zero where the vehicle takes off."""
    return TerrainField(std_m, length_m, np.random.default_rng([seed, 7001]), start_ne)


def relief_for(seed: int, start_ne: tuple[float, float], relief_m: float,
               extent_ne: tuple[float, float, float, float], length_m: float = RELIEF_LENGTH_M) -> TerrainField:
    """A city on hills (``sim --terrain-relief-m``): the largest height above or below the take-off
    point over ``extent_ne`` (north min, north max, east min, east max) is ``relief_m``, with
    :data:`RELIEF_STEPS` steps of 8-20 % of it. Deterministic per seed; 0: flat ground."""
    if relief_m < 0:
        raise ValueError("relief_m must be >= 0")
    if relief_m == 0:
        return TerrainField(0.0, length_m, np.random.default_rng([seed, 7002]), start_ne)
    rng = np.random.default_rng([seed, 7002])
    n0, n1, e0, e1 = extent_ne
    nn, ee = np.meshgrid(np.arange(n0, n1 + 1e-9, RELIEF_GRID_M), np.arange(e0, e1 + 1e-9, RELIEF_GRID_M))
    hills = TerrainField(1.0, length_m, rng, start_ne)
    # The hills alone reach 80 % of the relief; then the steps, then all scaled to reach it exactly.
    share = 0.8 * relief_m / float(np.abs(hills.height_m(nn, ee)).max())
    steps = []
    for _ in range(RELIEF_STEPS):
        ang = rng.uniform(0.0, 2.0 * math.pi)
        normal = (math.cos(ang), math.sin(ang))
        centre_n, centre_e = rng.uniform(n0, n1), rng.uniform(e0, e1)
        rise = rng.uniform(*RELIEF_STEP_SHARE) * relief_m * rng.choice((-1.0, 1.0))
        steps.append(GroundStep(normal, centre_n * normal[0] + centre_e * normal[1], rise / share))
    field = TerrainField(1.0, length_m, np.random.default_rng([seed, 7002]), start_ne, steps=tuple(steps),
                         scale=share)
    return field.scaled(relief_m / float(np.abs(field.height_m(nn, ee)).max()))
