"""Synthetic orthophotos with known streets for the planning tests (not a test module itself)."""

from __future__ import annotations

import math

import cv2
import numpy as np

from streetnavd.core.raster import GeoRaster

GSD_M_PX = 0.1


def _band(img: np.ndarray, raster: GeoRaster, p_ne: tuple[float, float], azimuth_deg: float, half_m: float,
          value: float, length_m: float = 1000.0) -> None:
    az = math.radians(azimuth_deg)
    d = np.array([math.cos(az), math.sin(az)])  # (north, east)
    n = np.array([-d[1], d[0]])
    p = np.asarray(p_ne, float)
    corners = [p - length_m * d - half_m * n, p + length_m * d - half_m * n, p + length_m * d + half_m * n,
               p - length_m * d + half_m * n]
    px = np.array([[float(v) for v in raster.to_pixel(c[0], c[1])] for c in corners])
    cv2.fillPoly(img, [np.round(px * 16).astype(np.int32)], float(value), cv2.LINE_AA, shift=4)


def street_scene(seed: int = 0, half_extent_m: float = 80.0,
                 streets: tuple[tuple[tuple[float, float], float, float], ...] = (((0.0, 0.0), 10.0, 12.0),
                                                                                 ((0.0, 0.0), 100.0, 9.0)),
                 ) -> tuple[np.ndarray, GeoRaster]:
    """A textured city block pattern with streets ((north, east) through-point, azimuth deg, width m).

    Each street: grey asphalt between bright 0.3 m kerbs and 2.5 m sidewalks, a dashed centre line;
    blocks are roofs of random grey with fine texture, so correlation has something to lock onto.
    """
    rng = np.random.default_rng(seed)
    size = round(2 * half_extent_m / GSD_M_PX)
    raster = GeoRaster(half_extent_m - GSD_M_PX / 2, -half_extent_m + GSD_M_PX / 2, GSD_M_PX, size, size)
    img = np.zeros((size, size), np.float32)
    # Roof blocks of 6..14 m with different grey levels.
    y = 0
    while y < size:
        hgt = int(rng.integers(60, 140))
        x = 0
        while x < size:
            wid = int(rng.integers(60, 140))
            img[y:y + hgt, x:x + wid] = rng.uniform(90, 200)
            x += wid
        y += hgt
    for p, az, width in streets:
        _band(img, raster, p, az, width / 2 + 2.8, 185.0)  # sidewalk
        _band(img, raster, p, az, width / 2 + 0.3, 225.0)  # kerb stones
    for p, az, width in streets:
        _band(img, raster, p, az, width / 2, 70.0)  # carriageway
    for p, az, _width in streets:  # dashed centre line: 3 m dashes every 9 m
        d = np.array([math.cos(math.radians(az)), math.sin(math.radians(az))])
        for k in range(-60, 61):
            c = np.asarray(p, float) + (9.0 * k + rng.uniform(-0.2, 0.2)) * d
            _band(img, raster, (float(c[0]), float(c[1])), az, 0.08, 235.0, length_m=1.5)
    # Roof details (vents, skylights): small squares that make every block different.
    for _ in range(int(4 * half_extent_m)):
        c, r = rng.integers(0, size, 2)
        s = int(rng.integers(6, 20))
        img[r:r + s, c:c + s] = rng.uniform(40, 250)
    for p, az, width in streets:  # the streets themselves stay clear of roof details
        _band(img, raster, p, az, width / 2, 70.0)
    for p, az, _width in streets:
        d = np.array([math.cos(math.radians(az)), math.sin(math.radians(az))])
        for k in range(-60, 61):
            c = np.asarray(p, float) + 9.0 * k * d
            _band(img, raster, (float(c[0]), float(c[1])), az, 0.08, 235.0, length_m=1.5)
    noise = cv2.GaussianBlur(rng.normal(0, 14, img.shape).astype(np.float32), (0, 0), 1.2)
    img = np.clip(img + noise, 0, 255).astype(np.uint8)
    return img, raster
