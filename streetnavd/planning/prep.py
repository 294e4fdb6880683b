"""What the landmark ratings look at on a real orthophoto (pure computation, no file I/O).

A real map is another capture than the flight (issue 17): hard sun shadows across the street,
other parked cars, dark tree canopies next to faint kerbs. Two things make the ratings of
:mod:`.scoring` hold up on such a map:

- :func:`normalise_contrast`: local mean and contrast normalisation (Gaussian, ``sigma_m`` 3 m).
  The border extraction's Canny thresholds are relative to the patch's grey-level spread; on a real
  orthophoto that spread is set by shadows and trees (std 40 DN on the OrthoLoC map tile) while a
  kerb between light asphalt and a light pavement is a 10 DN step, below both thresholds. After
  normalisation a kerb in the sun, one in a shadow and one next to a tree have comparable
  contrast. The template's border model, the border search and the correlation scores all run on
  normalised images (the template written to disk stays the orthophoto's own grey levels).
- :func:`kerb_lines` and :func:`cross_structure_m`: what pins a template's position *along* its
  street, counted from geometry that stays from capture to capture. Straight edges of at least
  ``min_length_m`` (3 m, LSD) with smooth ground on at least one side (asphalt or pavement: the
  grey-level spread 0.5 to 1.5 m from the edge at most ``smooth_dn``; the other side may be a zebra
  crossing) are kerb-like: a side street's kerbs, a kerb corner, a stop line. Parked cars give
  shorter edges, tree crowns textured ground on both sides; both are left out. A mid-block stretch
  has kerb lines along the street only; a junction has some across it. A hard shadow's straight
  edge passes for a kerb (it is one on the map, not on the flight day).
- :func:`kerb_pair`: the landmark street's two kerbs as the pair of straight edges a given width
  apart with the most edge length along them.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from streetnavd.core.borders import angle_diff_rad
from streetnavd.core.raster import GeoRaster, crop_north_up

#: Local normalisation: Gaussian window (m) and the contrast floor (DN) that keeps flat areas flat.
CONTRAST_SIGMA_M = 3.0
CONTRAST_FLOOR_DN = 8.0
#: The normalised image is 128 + GAIN * (grey - local mean) / local spread.
CONTRAST_GAIN = 40.0


def normalise_contrast(gray: np.ndarray, gsd_m_px: float, sigma_m: float = CONTRAST_SIGMA_M,
                       floor_dn: float = CONTRAST_FLOOR_DN) -> np.ndarray:
    """Local mean/contrast normalisation of a grey image (uint8 out, 128 = the local mean)."""
    f = gray.astype(np.float32)
    s = max(0.5, sigma_m / gsd_m_px)
    mu = cv2.GaussianBlur(f, (0, 0), s)
    var = cv2.GaussianBlur((f - mu) ** 2, (0, 0), s)
    z = (f - mu) / np.sqrt(var + floor_dn**2)
    return np.clip(128.0 + CONTRAST_GAIN * z, 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class LocalPatch:
    """A north-up patch around a point at one GSD, raw and normalised, with its own georeference
    (so :func:`~streetnavd.core.raster.crop_north_up` crops placements from it as from the orthophoto)."""

    raw: np.ndarray
    norm: np.ndarray
    raster: GeoRaster


def local_patch(gray: np.ndarray, raster: GeoRaster, north_m: float, east_m: float, size_px: int,
                gsd_m_px: float, sigma_m: float = CONTRAST_SIGMA_M) -> LocalPatch:
    """``size_px`` square around the point at ``gsd_m_px``; normalised with 3 sigma of ground around
    it, so the normalisation is the same as on the whole orthophoto (up to its edges)."""
    margin = math.ceil(3.0 * sigma_m / gsd_m_px)
    big = crop_north_up(gray, raster, north_m, east_m, size_px + 2 * margin, gsd_m_px)
    norm = normalise_contrast(big, gsd_m_px, sigma_m)
    sl = slice(margin, margin + size_px)
    half = (size_px - 1) / 2.0
    local = GeoRaster(north_m + half * gsd_m_px, east_m - half * gsd_m_px, gsd_m_px, size_px, size_px)
    return LocalPatch(np.ascontiguousarray(big[sl, sl]), np.ascontiguousarray(norm[sl, sl]), local)


@dataclass(frozen=True)
class KerbLine:
    """A kerb-like straight edge in patch pixels."""

    x1_px: float
    y1_px: float
    x2_px: float
    y2_px: float
    angle_rad: float  # image angle in [0, pi)
    length_m: float


@functools.cache
def _lsd():
    return cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)


def _side_spread_dn(gray_f32: np.ndarray, p1: np.ndarray, p2: np.ndarray, near_px: float,
                    far_px: float) -> tuple[float, float]:
    """Grey-level standard deviation in the strips ``near_px..far_px`` on either side of a segment."""
    length = float(np.hypot(*(p2 - p1)))
    d = (p2 - p1) / length
    nv = np.array([-d[1], d[0]])
    t = np.arange(0.0, length + 1e-9, 1.0)
    o = np.arange(near_px, far_px + 1e-9, 0.5)
    out = []
    for sgn in (1.0, -1.0):
        pts = p1 + t[:, None, None] * d + sgn * o[None, :, None] * nv
        v = cv2.remap(gray_f32, pts[..., 0].astype(np.float32), pts[..., 1].astype(np.float32), cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_REFLECT)
        out.append(float(v.std()))
    return out[0], out[1]


def kerb_lines(gray: np.ndarray, gsd_m_px: float, min_length_m: float = 3.0,
               smooth_dn: float = 12.0) -> list[KerbLine]:
    """Straight edges of at least ``min_length_m`` with smooth ground on at least one side (raw grey levels)."""
    img = gray if gray.dtype == np.uint8 else np.clip(gray, 0, 255).astype(np.uint8)
    found = _lsd().detect(cv2.GaussianBlur(img, (0, 0), 0.8))[0]
    if found is None:
        return []
    f = img.astype(np.float32)
    near, far = 0.5 / gsd_m_px, 1.5 / gsd_m_px
    out = []
    for x1, y1, x2, y2 in found.reshape(-1, 4).astype(np.float64):
        length_m = math.hypot(x2 - x1, y2 - y1) * gsd_m_px
        if length_m < min_length_m:
            continue
        p1, p2 = np.array([x1, y1]), np.array([x2, y2])
        if min(_side_spread_dn(f, p1, p2, near, far)) > smooth_dn:
            continue
        out.append(KerbLine(float(x1), float(y1), float(x2), float(y2), math.atan2(y2 - y1, x2 - x1) % math.pi,
                            length_m))
    return out


def cross_structure_m(gray: np.ndarray, gsd_m_px: float, street_angle_rad: float, half_side_m: float,
                      min_angle_rad: float = math.radians(30.0), lines: list[KerbLine] | None = None) -> float:
    """Kerb-line length across the street (weighted by the sine of the angle to it, metres) inside the
    square of ``half_side_m`` about the patch centre: how much geometry fixes the position along it."""
    if lines is None:
        lines = kerb_lines(gray, gsd_m_px)
    h, w = gray.shape
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    half_px = half_side_m / gsd_m_px
    ts = np.linspace(0.0, 1.0, 41)
    total = 0.0
    for ln in lines:
        d = angle_diff_rad(ln.angle_rad, street_angle_rad)
        if d < min_angle_rad:
            continue
        xs = ln.x1_px + ts * (ln.x2_px - ln.x1_px)
        ys = ln.y1_px + ts * (ln.y2_px - ln.y1_px)
        inside = float(((np.abs(xs - c[0]) <= half_px) & (np.abs(ys - c[1]) <= half_px)).mean())
        total += ln.length_m * inside * math.sin(d)
    return total


@dataclass(frozen=True)
class KerbPair:
    """Two kerb lines of one street in a north-up patch: direction, offsets and their support."""

    angle_rad: float  # image angle in [0, pi)
    offsets_m: tuple[float, float]  # along the normal (-sin a, cos a) from the patch centre, lower first
    support_m: tuple[float, float]  # length of the straight edges on each

    @property
    def width_m(self) -> float:
        return self.offsets_m[1] - self.offsets_m[0]


def kerb_pair(gray: np.ndarray, gsd_m_px: float, angle_rad: float, width_m: float, width_tol: float = 0.08,
              angle_tol_rad: float = math.radians(4.0), bin_m: float = 0.2, min_segment_m: float = 1.0,
              centre_band: float = 0.25, max_offset_m: float = float("inf")) -> KerbPair | None:
    """The street of about ``width_m`` at about ``angle_rad`` through the patch centre, from its straight edges.

    Every straight edge (LSD, at least ``min_segment_m``) within ``angle_tol_rad`` of the direction
    votes with its length for its offset across the street; the pair of offsets ``width_m`` apart
    (within ``width_tol``), one on each side of the centre and the centre within the middle half of
    the street (``centre_band`` of the width from either kerb) and both kerbs within ``max_offset_m``
    of it (inside the template), whose weaker side has the most edge length wins. This is what a
    kerb is on a real orthophoto: a long straight edge, broken by parked cars and tree shadows but
    always on the same line, where the grey levels on either side (light asphalt, light pavement, a
    granite gutter) often do not make the carriageway a darker band.
    """
    img = gray if gray.dtype == np.uint8 else np.clip(gray, 0, 255).astype(np.uint8)
    found = _lsd().detect(cv2.GaussianBlur(img, (0, 0), 0.8))[0]
    if found is None:
        return None
    seg = found.reshape(-1, 4).astype(np.float64)
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) * gsd_m_px
    ang = np.arctan2(seg[:, 3] - seg[:, 1], seg[:, 2] - seg[:, 0]) % math.pi
    diff = np.abs(ang - angle_rad) % math.pi
    diff = np.minimum(diff, math.pi - diff)
    keep = (length >= min_segment_m) & (diff <= angle_tol_rad)
    if not keep.any():
        return None
    seg, length, ang = seg[keep], length[keep], ang[keep]
    h, w = img.shape
    c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    nv = np.array([-math.sin(angle_rad), math.cos(angle_rad)])
    mid = 0.5 * (seg[:, :2] + seg[:, 2:])
    off = (mid - c) @ nv * gsd_m_px
    half_span = 0.5 * math.hypot(h, w) * gsd_m_px
    nb = int(2 * half_span / bin_m) + 1
    idx = np.clip(np.rint((off + half_span) / bin_m).astype(int), 0, nb - 1)
    hist = np.bincount(idx, length, nb)
    sm = np.convolve(hist, [1.0, 1.0, 1.0], "same")  # a kerb stone's two edges, sub-bin positions
    centres = np.arange(nb) * bin_m - half_span
    lo_w, hi_w = width_m * (1 - width_tol), width_m * (1 + width_tol)
    best: tuple[float, int, int] | None = None
    for i in np.flatnonzero(sm > 0):
        o1 = centres[i]
        if o1 > -centre_band * lo_w:
            break
        if o1 < -max_offset_m:
            continue
        js = np.flatnonzero((centres >= o1 + lo_w) & (centres <= o1 + hi_w) & (centres >= centre_band * lo_w)
                            & (centres <= max_offset_m))
        if js.size == 0:
            continue
        j = int(js[np.argmax(sm[js])])
        s = min(sm[i], sm[j])
        if s > 0 and (best is None or s > best[0]):
            best = (s, int(i), j)
    if best is None:
        return None
    _s, i, j = best
    groups = [np.abs(off - centres[k]) <= 1.5 * bin_m for k in (i, j)]
    offsets = tuple(float(np.average(off[g], weights=length[g])) for g in groups)
    both = groups[0] | groups[1]
    # Length-weighted mean direction of the supporting edges (doubled angles: undirected lines).
    a = 0.5 * math.atan2(float(np.sum(length[both] * np.sin(2 * ang[both]))),
                         float(np.sum(length[both] * np.cos(2 * ang[both]))))
    a = angle_rad + ((a - angle_rad + math.pi / 2) % math.pi - math.pi / 2)  # the hint's branch: same normal
    support = (float(length[groups[0]].sum()), float(length[groups[1]].sum()))
    if not 0.0 <= a < math.pi:  # folding the angle by pi flips the normal
        a %= math.pi
        offsets, support = (-offsets[1], -offsets[0]), (support[1], support[0])
    return KerbPair(a, (offsets[0], offsets[1]), support)

