"""Local NED grids for georeferenced rasters (pure computation, no file I/O).

A GeoTIFF's pixels are a regular grid in its own CRS (UTM, a national grid, lat/lon). In the
mission's local NED frame that grid is, over a few kilometres, an affine map of (col, row): rotated
by the grid convergence, and anisotropic for lat/lon rasters. :func:`fit_ned_affine` fits that map
to sampled pixel -> NED points; :func:`north_up_grid` says whether the raster can be used as it is
(:class:`~streetnavd.core.raster.GeoRaster` needs north-up square pixels) and otherwise
:func:`resample_north_up` warps it onto a north-up grid.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from streetnavd.core.raster import GeoRaster


@dataclass(frozen=True)
class NedAffine:
    """``[north_m, east_m] = matrix @ [col, row] + offset_m`` for pixel centres, and how well it fits."""

    matrix: np.ndarray  # (2, 2)
    offset_m: np.ndarray  # (2,)
    max_residual_m: float

    @property
    def gsd_m_px(self) -> float:
        """Metres per pixel (square root of the area of one pixel)."""
        return math.sqrt(abs(float(np.linalg.det(self.matrix))))

    @property
    def rotation_deg(self) -> float:
        """Angle of the pixel column axis from east (0 for a north-up raster), degrees."""
        return math.degrees(math.atan2(float(self.matrix[0, 0]), float(self.matrix[1, 0])))

    def to_ned(self, col, row) -> tuple[np.ndarray, np.ndarray]:
        cr = np.stack([np.asarray(col, np.float64), np.asarray(row, np.float64)])
        ne = np.tensordot(self.matrix, cr, axes=1) + self.offset_m.reshape((2,) + (1,) * (cr.ndim - 1))
        return ne[0], ne[1]


def fit_ned_affine(cols: np.ndarray, rows: np.ndarray, north_m: np.ndarray, east_m: np.ndarray) -> NedAffine:
    """Least-squares affine map from pixel centres to NED (at least 3 points not on one line)."""
    a = np.column_stack([np.ravel(cols), np.ravel(rows), np.ones(np.size(cols))]).astype(np.float64)
    b = np.column_stack([np.ravel(north_m), np.ravel(east_m)]).astype(np.float64)
    coef, *_ = np.linalg.lstsq(a, b, rcond=None)
    resid = a @ coef - b
    return NedAffine(coef[:2].T.copy(), coef[2].copy(), float(np.hypot(resid[:, 0], resid[:, 1]).max()))


def north_up_grid(affine: NedAffine, width_px: int, height_px: int, tol_px: float = 0.25) -> GeoRaster | None:
    """The raster's :class:`GeoRaster` when its pixels are north-up and square within ``tol_px`` at
    every corner (else None: resample it)."""
    g = affine.gsd_m_px
    n0, e0 = (float(v) for v in affine.to_ned(0.0, 0.0))
    exact = GeoRaster(n0, e0, g, width_px, height_px)
    for col, row in ((width_px - 1, 0), (0, height_px - 1), (width_px - 1, height_px - 1)):
        n, e = (float(v) for v in affine.to_ned(float(col), float(row)))
        c2, r2 = exact.to_pixel(n, e)
        if math.hypot(float(c2) - col, float(r2) - row) > tol_px:
            return None
    return exact


def resample_north_up(image: np.ndarray, affine: NedAffine, gsd_m_px: float | None = None,
                      border_value: int = 0) -> tuple[np.ndarray, GeoRaster]:
    """Warp a raster onto a north-up NED grid covering it (bilinear); returns the image and its grid."""
    h, w = image.shape[:2]
    g = affine.gsd_m_px if gsd_m_px is None else gsd_m_px
    corners_c = np.array([0, w - 1, 0, w - 1], np.float64)
    corners_r = np.array([0, 0, h - 1, h - 1], np.float64)
    n, e = affine.to_ned(corners_c, corners_r)
    north0, east0 = float(n.max()), float(e.min())
    out_w = math.floor((float(e.max()) - east0) / g) + 1
    out_h = math.floor((north0 - float(n.min())) / g) + 1
    grid = GeoRaster(north0, east0, g, out_w, out_h)
    # Output pixel (c', r') -> NED -> source pixel: src = M^-1 (ned - offset).
    out_to_ned = np.array([[0.0, -g, north0], [g, 0.0, east0]])  # [n, e] = . @ [c', r', 1]
    inv = np.linalg.inv(affine.matrix)
    src = inv @ out_to_ned
    src[:, 2] -= inv @ affine.offset_m
    warped = cv2.warpAffine(image, src, (out_w, out_h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=border_value)
    return warped, grid
