"""Height above the ground: the barometer corrected by the image scale (issue 19 item 2).

The barometer gives the height above the take-off point; the image scale is set by the height
above the ground under the camera, and a city's streets lie metres to tens of metres above or
below the take-off point. VO scales every increment by the height it is given (1 m at 100 m is
1 % of the distance flown), the landmark search predicts the template's size from it, and Eq. 3's
border scale is checked against it. This filter keeps the one number that links them,

    offset = height above the ground - baro height,

with its variance, as a one-state Kalman filter:

* **predict**: the ground under the vehicle changes as it flies (``terrain_var_m2_per_m`` per
  metre flown: a random walk in distance, the relief's slopes) and the baro drifts
  (``baro_var_m2_per_s``);
* **measure** the height above the ground from a scale: a landmark fix's (Eq. 3, ``s = l_m / l_p``,
  refined by the correlation against the template's known ground resolution) and a mapped
  street's kerbs during cruise (the map's width over the kerbs' distance in the levelled frame,
  the paper's "image scale from the known street width" away from any landmark). Each gives
  ``f * s``, the height above that ground, with a relative error. The kerbs' heights have a heavy
  tail (a kerb and a line of parked cars, a junction's mouth, a street that is not where the nadir
  is: 5-13 % of them more than 5 % off in the simulator, p50 within 1 %), so they are fused as the
  median of ``street_window`` consecutive ones, flown within ``street_window_m``.

A measurement more than ``gate_sigma`` standard deviations off is refused. A refused fix grows
the variance by ``refused_var_m2``, so that a real step in the ground (a terrace, an embankment)
is taken after a few refusals instead of being refused for ever. Kerbs never do that, and are
refused beyond ``street_max_rel`` of the height however uncertain it is: their failure is a
wrong pair (a kerb and a line of parked cars, a narrower street beside the mapped one), 10-20 %
off and the same frame after frame along a street (seed 13 of the default relief: a street
measured 15 % low for 8 s was taken once the refusals had widened the gate, and put the height
14 m off). Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class GroundHeightConfig:
    #: Variance at take-off (m^2): the vehicle stands on the ground the baro was zeroed on.
    start_var_m2: float = 0.25
    #: Growth per metre flown (m^2/m): 0.02 is 1.4 m over 100 m. 0.1 (3.2 m over 100 m, the
    #: slopes of --terrain-relief-m 20) let the kerbs' per-street bias in on the gentle default
    #: relief (seed 10: 0.95 -> 2.05 m rms); 0.02 with kerbs at 4 %: 1.12 m there, and seeds 1
    #: and 5 at relief 20 at 1.57 / 1.21 m (1.53 / 1.05 with 0.1 and 2 %).
    terrain_var_m2_per_m: float = 0.02
    #: Growth per second (m^2/s): the baro's drift and wander (sim/sensors.BaroErrorConfig).
    baro_var_m2_per_s: float = 0.005
    #: Relative errors (1 sigma) of a height from a scale: a landmark fix's (the correlation's
    #: scale against the template's ground resolution, and the camera's focal length) and a
    #: mapped street's kerbs (the map's width 1-2 % off, the kerbs' distance to a few tenths of a px).
    fix_rel_sigma: float = 0.012
    street_rel_sigma: float = 0.04
    street_window: int = 7
    street_window_m: float = 20.0
    street_max_rel: float = 0.08
    #: Refuse a measurement this many standard deviations (of its innovation) off ...
    gate_sigma: float = 3.5
    #: ... and grow the variance by this much (m^2) when one is refused.
    refused_var_m2: float = 0.5
    #: The offset is never larger than this share of the height (a scale that far off is no street).
    max_offset_share: float = 0.5


@dataclass(frozen=True)
class HeightMeasurement:
    """The outcome of one height-from-scale measurement."""

    accepted: bool
    innovation_m: float
    sigma_m: float  # of the innovation


class GroundHeightFilter:
    """The barometer's offset to the height above the ground, and its variance; see the module."""

    def __init__(self, config: GroundHeightConfig | None = None):
        self.config = config or GroundHeightConfig()
        self.offset_m = 0.0
        self.var_m2 = self.config.start_var_m2
        self.accepted = {"fix": 0, "street": 0}
        self.refused = {"fix": 0, "street": 0}
        self._street: list[float] = []  # the pending window: height from the kerbs minus the baro (m)
        self._street_flown_m = 0.0

    @property
    def sigma_m(self) -> float:
        return math.sqrt(self.var_m2)

    def height_above_ground_m(self, baro_alt_m: float) -> float:
        return baro_alt_m + self.offset_m

    def predict(self, flown_m: float, dt_s: float) -> None:
        """The vehicle flew ``flown_m`` horizontally in ``dt_s``: the ground under it may have changed."""
        c = self.config
        self.var_m2 += c.terrain_var_m2_per_m * max(0.0, flown_m) + c.baro_var_m2_per_s * max(0.0, dt_s)
        if self._street:
            self._street_flown_m += max(0.0, flown_m)
            if self._street_flown_m > c.street_window_m:
                self._street.clear()

    def measure_street(self, height_from_width_m: float, baro_alt_m: float) -> HeightMeasurement | None:
        """A mapped street's kerbs: collected, and fused as the window's median once it is full
        (None until then)."""
        c = self.config
        if not (math.isfinite(height_from_width_m) and height_from_width_m > 0.0 and math.isfinite(baro_alt_m)):
            return None
        if not self._street:
            self._street_flown_m = 0.0
        self._street.append(height_from_width_m - baro_alt_m)
        if len(self._street) < c.street_window:
            return None
        offset = float(sorted(self._street)[len(self._street) // 2])
        self._street.clear()
        return self.measure(baro_alt_m + offset, baro_alt_m, "street")

    def measure(self, height_from_scale_m: float, baro_alt_m: float, kind: str) -> HeightMeasurement:
        """Fuse a height above the ground from an image scale (``kind``: "fix" or "street")."""
        c = self.config
        rel = c.fix_rel_sigma if kind == "fix" else c.street_rel_sigma
        if not (math.isfinite(height_from_scale_m) and height_from_scale_m > 0.0 and math.isfinite(baro_alt_m)):
            return HeightMeasurement(False, math.nan, math.nan)
        r_m2 = (rel * height_from_scale_m) ** 2
        innovation = height_from_scale_m - (baro_alt_m + self.offset_m)
        s_m2 = self.var_m2 + r_m2
        limit = c.max_offset_share * max(baro_alt_m, height_from_scale_m)
        if kind == "street" and abs(innovation) > c.street_max_rel * height_from_scale_m:
            self.refused[kind] += 1
            return HeightMeasurement(False, innovation, math.sqrt(s_m2))
        if innovation**2 > c.gate_sigma**2 * s_m2 or abs(self.offset_m + innovation) > limit:
            if kind == "fix":
                self.var_m2 += c.refused_var_m2
            self.refused[kind] += 1
            return HeightMeasurement(False, innovation, math.sqrt(s_m2))
        gain = self.var_m2 / s_m2
        self.offset_m += gain * innovation
        self.var_m2 *= 1.0 - gain
        self.accepted[kind] += 1
        return HeightMeasurement(True, innovation, math.sqrt(s_m2))

    def report(self) -> dict:
        return {"offset_m": round(self.offset_m, 3), "sigma_m": round(self.sigma_m, 3),
                "accepted": dict(self.accepted), "refused": dict(self.refused)}
