"""Height above the ground: the barometer corrected by the image scale (issue 19 item 2).

The barometer gives the height above the take-off point; the image scale is set by the height
above the ground under the camera, and a city's streets lie metres to tens of metres above or
below the take-off point. VO scales every increment by the height it is given (1 m at 100 m is
1 % of the distance flown), the landmark search predicts the template's size from it, and Eq. 3's
border scale is checked against it. This filter keeps the number that links them,

    offset = height above the ground under the nadir - baro height,

and the ground's slope (north, east), with their covariance, as a three-state Kalman filter:

* **predict**: the ground under the vehicle rises by the slope times the distance flown, and
  more than the slope says (``terrain_var_m2_per_m`` per metre: steps, the curvature of hills);
  the slope itself wanders (``slope_var_per_m``) and the baro drifts (``baro_var_m2_per_s``);
* **measure** the height above the ground from a scale: a landmark fix's (Eq. 3, ``s = l_m / l_p``,
  refined by the correlation against the template's known ground resolution) and a mapped
  street's kerbs during cruise (the map's width over the kerbs' distance in the levelled frame,
  the paper's "image scale from the known street width" away from any landmark). Each gives
  ``f * s``, the height above that ground, with a relative error. A landmark is measured where it
  is (beside the nadir: the slope carries it to the nadir, and is measured by it). The kerbs' heights have a heavy
  tail (a kerb and a line of parked cars, a junction's mouth, a street that is not where the nadir
  is: 5-13 % of them more than 5 % off in the simulator, p50 within 1 %), so they are fused as the
  median of ``street_window`` consecutive ones, flown within ``street_window_m``.

A measurement more than ``gate_sigma`` standard deviations off is refused (a wrong kerb pair is
12 % off at most: ``BorderConfig.width_tol``) and the variance grows by ``refused_var_m2``, so that
a real step in the ground (a terrace, an embankment) is taken after a few refusals instead of
being refused for ever. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GroundHeightConfig:
    #: Variance at take-off (m^2): the vehicle stands on the ground the baro was zeroed on.
    start_var_m2: float = 0.25
    #: The ground's slope at take-off (rise over run, 1 sigma per axis): a city's streets.
    start_slope_sigma: float = 0.08
    #: Growth of the offset's variance per metre flown (m^2/m) beyond what the slope predicts:
    #: steps in the ground, the curvature of hills (0.03: 1.7 m over 100 m).
    terrain_var_m2_per_m: float = 0.03
    #: The slope wanders as the vehicle flies on (per axis, sigma^2 per metre: 0.05 over 50 m).
    slope_var_per_m: float = 5e-5
    #: Growth per second (m^2/s): the baro's drift and wander (sim/sensors.BaroErrorConfig).
    baro_var_m2_per_s: float = 0.005
    #: Relative errors (1 sigma) of a height from a scale: a landmark fix's (the correlation's
    #: scale against the template's ground resolution, and the camera's focal length) and the
    #: median of a window of mapped streets' kerbs (the map's width 1-2 % off, the kerbs' distance
    #: to a few tenths of a px, the street not under the nadir).
    fix_rel_sigma: float = 0.012
    street_rel_sigma: float = 0.015
    street_window: int = 7
    #: Kerbs move the offset only, never the slope (a Schmidt update): a window of the wrong
    #: street's kerbs (another width, 10-20 % off) once taught a slope that the filter then carried
    #: on for 40 m (seed 2 at --terrain-relief-m 20: 17 m rms). The slope is learnt from the fixes.
    street_updates_slope: bool = False
    street_window_m: float = 20.0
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
    """State: the baro's offset to the height above the ground under the nadir (m) and the
    ground's slope (north, east; rise over run), so that the height follows a hillside between
    measurements and a landmark beside the nadir is measured where it is. See the module."""

    def __init__(self, config: GroundHeightConfig | None = None):
        self.config = c = config or GroundHeightConfig()
        self.x = np.zeros(3)
        self.p = np.diag([c.start_var_m2, c.start_slope_sigma**2, c.start_slope_sigma**2])
        self.accepted = {"fix": 0, "street": 0}
        self.refused = {"fix": 0, "street": 0}
        self._street: list[float] = []  # the pending window's innovations (m)
        self._street_flown_m = 0.0

    @property
    def offset_m(self) -> float:
        return float(self.x[0])

    @property
    def var_m2(self) -> float:
        return float(self.p[0, 0])

    @property
    def sigma_m(self) -> float:
        return math.sqrt(max(0.0, self.var_m2))

    @property
    def slope_ne(self) -> tuple[float, float]:
        return float(self.x[1]), float(self.x[2])

    def height_above_ground_m(self, baro_alt_m: float) -> float:
        return baro_alt_m + self.offset_m

    def predict(self, d_north_m: float, d_east_m: float, dt_s: float) -> None:
        """The vehicle moved (d_north_m, d_east_m) in ``dt_s``: the ground under it rose by the
        slope times that, give or take what the slope does not say."""
        c = self.config
        flown = math.hypot(d_north_m, d_east_m)
        f = np.array([[1.0, -d_north_m, -d_east_m], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        self.x = f @ self.x  # higher ground ahead: less height above it
        self.p = f @ self.p @ f.T
        self.p[0, 0] += c.terrain_var_m2_per_m * flown + c.baro_var_m2_per_s * max(0.0, dt_s)
        self.p[1, 1] += c.slope_var_per_m * flown
        self.p[2, 2] += c.slope_var_per_m * flown
        if self._street:
            self._street_flown_m += flown
            if self._street_flown_m > c.street_window_m:
                self._street.clear()

    def _h(self, at_ne_m: tuple[float, float]) -> np.ndarray:
        """Height above the ground at ``at_ne_m`` from the nadir, as a function of the state."""
        return np.array([1.0, -at_ne_m[0], -at_ne_m[1]])

    def measure(self, height_from_scale_m: float, baro_alt_m: float, kind: str,
                at_ne_m: tuple[float, float] = (0.0, 0.0)) -> HeightMeasurement:
        """Fuse a height above the ground from an image scale (``kind``: "fix" or "street"),
        measured ``at_ne_m`` (north, east metres) from the nadir."""
        c = self.config
        rel = c.fix_rel_sigma if kind == "fix" else c.street_rel_sigma
        if not (math.isfinite(height_from_scale_m) and height_from_scale_m > 0.0 and math.isfinite(baro_alt_m)):
            return HeightMeasurement(False, math.nan, math.nan)
        h = self._h(at_ne_m)
        r_m2 = (rel * height_from_scale_m) ** 2
        innovation = height_from_scale_m - (baro_alt_m + float(h @ self.x))
        s_m2 = float(h @ self.p @ h) + r_m2
        limit = c.max_offset_share * max(baro_alt_m, height_from_scale_m)
        if innovation**2 > c.gate_sigma**2 * s_m2 or abs(self.offset_m + innovation) > limit:
            self.p[0, 0] += c.refused_var_m2
            self.refused[kind] += 1
            return HeightMeasurement(False, innovation, math.sqrt(s_m2))
        k = self.p @ h / s_m2
        if kind == "street" and not c.street_updates_slope:
            k[1:] = 0.0  # consider the slope: its estimate and its variance stay as they are
            # Joseph form, valid for any gain.
            a = np.eye(3) - np.outer(k, h)
            self.p = a @ self.p @ a.T + np.outer(k, k) * r_m2
        else:
            self.p = (np.eye(3) - np.outer(k, h)) @ self.p
        self.x = self.x + k * innovation
        self.p = 0.5 * (self.p + self.p.T)
        self.accepted[kind] += 1
        return HeightMeasurement(True, innovation, math.sqrt(s_m2))

    def measure_street(self, height_from_width_m: float, baro_alt_m: float) -> HeightMeasurement | None:
        """A mapped street's kerbs: collected, and fused as the median of the window's
        innovations once it is full (None until then)."""
        c = self.config
        if not (math.isfinite(height_from_width_m) and height_from_width_m > 0.0 and math.isfinite(baro_alt_m)):
            return None
        if not self._street:
            self._street_flown_m = 0.0
        self._street.append(height_from_width_m - (baro_alt_m + self.offset_m))
        if len(self._street) < c.street_window:
            return None
        innovation = float(sorted(self._street)[len(self._street) // 2])
        self._street.clear()
        return self.measure(baro_alt_m + self.offset_m + innovation, baro_alt_m, "street")

    def report(self) -> dict:
        return {"offset_m": round(self.offset_m, 3), "sigma_m": round(self.sigma_m, 3),
                "slope_ne": [round(v, 4) for v in self.slope_ne],
                "accepted": dict(self.accepted), "refused": dict(self.refused)}
