"""Street directions and carriageway widths measured from an orthophoto patch (pure computation).

Eq. 3 needs the landmark street's width in metres (``l_m``): the matcher's scale is that width over
the border distance it sees. When the user does not know it, it is measured here from the
orthophoto around a waypoint at an intersection, where the waypoint lies on the street's centre
line:

1. candidate street directions are the peaks of the gradient-orientation histogram of the patch;
2. for a direction, the grey level is sampled across the street at every step along it, on each
   side of the junction separately, and the median across-profile of each side is taken (cars,
   trees and the cross street's mouth are outliers along the street);
3. kerbs are steps at 1 m scale (thin lane markings barely register): the carriageway is the pair
   of a bright-to-dark step left of the centre and a dark-to-bright one right of it that is
   strongest and most symmetric about the centre;
4. the width is *confident* when both sides of the junction give the same width within 5 %
   (measured on the simulated city, tests/unit/test_planning_width.py: then within 5 % of the
   truth for nine junction streets in ten).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from streetnavd.core.borders import angle_diff_rad

#: Half-profiles must agree this closely for the width to count as measured.
AGREEMENT_TOL = 0.05


@dataclass(frozen=True)
class WidthMeasurement:
    """A carriageway width measured across a street of image direction ``angle_rad`` (north-up patch)."""

    angle_rad: float
    width_m: float  # nan: no kerb pair found
    confident: bool  # both sides of the junction agree
    strength_dn: float  # the weaker kerb's step (grey levels)
    side_widths_m: tuple[float, float]  # per side of the junction (nan where none)
    centre_m: float = float("nan")  # the band's middle along the normal (-sin a, cos a) from the patch centre

    def centre_ne_m(self) -> tuple[float, float]:
        """(north, east) shift from the patch centre to the street's centre line (image y points south)."""
        return -self.centre_m * math.cos(self.angle_rad), -self.centre_m * math.sin(self.angle_rad)

    @property
    def ok(self) -> bool:
        return math.isfinite(self.width_m)


def street_directions_rad(gray: np.ndarray, count: int = 2, min_separation_rad: float = math.radians(30.0),
                          bins: int = 90) -> list[float]:
    """The ``count`` strongest edge directions (image angles in [0, pi)) at least ``min_separation_rad`` apart."""
    f = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), 1.0)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1)
    mag2 = (gx * gx + gy * gy).ravel()
    # An edge runs perpendicular to its gradient.
    edge_dir = ((np.arctan2(gy, gx) + math.pi / 2) % math.pi).ravel()
    hist, _ = np.histogram(edge_dir, bins=bins, range=(0.0, math.pi), weights=mag2)
    hist = np.convolve(np.r_[hist[-2:], hist, hist[:2]], [1, 2, 3, 2, 1], "valid")  # circular smoothing
    out: list[float] = []
    for i in np.argsort(-hist):
        a = (i + 0.5) * math.pi / bins
        if all(angle_diff_rad(a, b) >= min_separation_rad for b in out):
            out.append(float(a))
        if len(out) == count:
            break
    return out


def half_profiles(gray: np.ndarray, angle_rad: float, along_px: float, across_px: float,
                  step_across_px: float = 0.5) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Median grey level across the street on each side of the patch centre.

    Returns the across offsets (pixels along the normal ``(-sin a, cos a)``) and the two median
    profiles (before and after the centre along the street, each ``along_px / 2`` long).
    """
    h, w = gray.shape
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    t = np.arange(-along_px / 2, along_px / 2 + 1e-9, 1.0)
    s = np.arange(-across_px / 2, across_px / 2 + 1e-9, step_across_px)
    d = np.array([math.cos(angle_rad), math.sin(angle_rad)])
    nv = np.array([-math.sin(angle_rad), math.cos(angle_rad)])
    pts = c + t[:, None, None] * d + s[None, :, None] * nv
    vals = cv2.remap(gray.astype(np.float32), pts[..., 0].astype(np.float32), pts[..., 1].astype(np.float32),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return s, (np.median(vals[t < 0], axis=0), np.median(vals[t > 0], axis=0))


def kerb_pair(offsets_px: np.ndarray, profile: np.ndarray, gsd_m_px: float, step_m: float = 1.0,
              min_width_m: float = 4.0, max_width_m: float = 30.0,
              symmetry_m: float = 1.0) -> tuple[float, float, float, float] | None:
    """(width_m, left_m, right_m, weaker step in DN) of the dark band around offset 0 between the best kerbs."""
    ds = float(offsets_px[1] - offsets_px[0])
    k = max(1, round(step_m / gsd_m_px / ds))
    cs = np.r_[0.0, np.cumsum(profile, dtype=np.float64)]
    x = np.arange(k, profile.size - k)
    step = (cs[x + k] - cs[x]) / k - (cs[x] - cs[x - k]) / k  # > 0: brighter on the + side
    pos_m = offsets_px[x] * gsd_m_px
    inner = step[1:-1]
    is_min = np.flatnonzero((inner <= step[:-2]) & (inner <= step[2:])) + 1
    is_max = np.flatnonzero((inner >= step[:-2]) & (inner >= step[2:])) + 1
    left = [i for i in is_min if pos_m[i] < 0 and step[i] < 0]
    right = [i for i in is_max if pos_m[i] > 0 and step[i] > 0]
    best, best_score = None, 0.0
    for i in left:
        for j in right:
            width = pos_m[j] - pos_m[i]
            if not min_width_m <= width <= max_width_m:
                continue
            score = min(-step[i], step[j]) * math.exp(-(((pos_m[i] + pos_m[j]) / symmetry_m) ** 2))
            if score > best_score:
                best, best_score = (float(width), float(pos_m[i]), float(pos_m[j]), min(-step[i], step[j])), score
    return best


def measure_width(gray: np.ndarray, gsd_m_px: float, angle_rad: float, along_m: float = 60.0,
                  across_m: float = 40.0) -> WidthMeasurement:
    """Carriageway width across direction ``angle_rad`` at the centre of a north-up patch."""
    s, profiles = half_profiles(gray, angle_rad, along_m / gsd_m_px, across_m / gsd_m_px)
    sides = [kerb_pair(s, p, gsd_m_px) for p in profiles]
    widths = tuple(float("nan") if r is None else r[0] for r in sides)
    if all(r is not None for r in sides):
        w1, w2 = widths
        if abs(w1 / w2 - 1.0) <= AGREEMENT_TOL:
            strength = min(r[3] for r in sides if r is not None)
            centre = float(np.mean([0.5 * (r[1] + r[2]) for r in sides if r is not None]))
            return WidthMeasurement(angle_rad, 0.5 * (w1 + w2), True, strength, widths, centre)
    # Sides disagree (a T-junction, a car row, a tree line): the better supported whole profile.
    whole = kerb_pair(s, 0.5 * (profiles[0] + profiles[1]), gsd_m_px)
    if whole is None:
        return WidthMeasurement(angle_rad, float("nan"), False, 0.0, widths)
    return WidthMeasurement(angle_rad, whole[0], False, whole[3], widths, 0.5 * (whole[1] + whole[2]))
