"""North-up georeferenced rasters (orthophotos, height maps) and template cropping.

A raster's pixel (col, row) centre lies at

    north_m = north0_m - row * gsd_m_px
    east_m  = east0_m  + col * gsd_m_px

so ``(north0_m, east0_m)`` is the NED position of the centre of pixel (0, 0). The same code crops
landmark templates from the simulated city and, later, from users' orthophotos (``landmark make``).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class GeoRaster:
    """Georeference of a north-up raster: NED of pixel (0, 0) centre and metres per pixel."""

    north0_m: float
    east0_m: float
    gsd_m_px: float
    width_px: int
    height_px: int

    def __post_init__(self) -> None:
        if not self.gsd_m_px > 0:
            raise ValueError(f"gsd_m_px must be positive, got {self.gsd_m_px}")

    def to_pixel(self, north_m, east_m):
        """NED -> (col, row) as floats (arrays accepted)."""
        col = (np.asarray(east_m, dtype=np.float64) - self.east0_m) / self.gsd_m_px
        row = (self.north0_m - np.asarray(north_m, dtype=np.float64)) / self.gsd_m_px
        return col, row

    def to_ned(self, col, row):
        """(col, row) -> (north_m, east_m) (arrays accepted)."""
        north = self.north0_m - np.asarray(row, dtype=np.float64) * self.gsd_m_px
        east = self.east0_m + np.asarray(col, dtype=np.float64) * self.gsd_m_px
        return north, east

    @property
    def north_extent_m(self) -> tuple[float, float]:
        """(south edge, north edge) of the covered area in metres."""
        half = 0.5 * self.gsd_m_px
        return self.north0_m - (self.height_px - 1) * self.gsd_m_px - half, self.north0_m + half

    @property
    def east_extent_m(self) -> tuple[float, float]:
        half = 0.5 * self.gsd_m_px
        return self.east0_m - half, self.east0_m + (self.width_px - 1) * self.gsd_m_px + half

    def contains(self, north_m: float, east_m: float, margin_m: float = 0.0) -> bool:
        s, n = self.north_extent_m
        w, e = self.east_extent_m
        return s + margin_m <= north_m <= n - margin_m and w + margin_m <= east_m <= e - margin_m

    def scaled(self, factor: int) -> GeoRaster:
        """Georeference of a ``factor``-times downsampled raster (area averaging over factor x factor)."""
        # The centre of output pixel (0,0) is the centre of the first factor x factor block.
        offset_m = (factor - 1) / 2.0 * self.gsd_m_px
        return GeoRaster(
            north0_m=self.north0_m - offset_m,
            east0_m=self.east0_m + offset_m,
            gsd_m_px=self.gsd_m_px * factor,
            width_px=self.width_px // factor,
            height_px=self.height_px // factor,
        )


def crop_north_up(
    image: np.ndarray,
    raster: GeoRaster,
    center_north_m: float,
    center_east_m: float,
    size_px: int | tuple[int, int],
    gsd_m_px: float,
    border_value: int = 0,
) -> np.ndarray:
    """Crop a north-up patch centred on a NED point, resampled to ``gsd_m_px``.

    The patch centre (``(size - 1) / 2`` in pixel-centre coordinates) is the requested point.
    When the output is coarser than the source the source is area-averaged first, so the patch
    looks like a camera image at that resolution rather than a point-sampled, aliased one.
    """
    width_px, height_px = (size_px, size_px) if isinstance(size_px, int) else size_px
    if width_px <= 0 or height_px <= 0:
        raise ValueError("template size must be positive")
    src, src_raster = image, raster
    factor = int(gsd_m_px / raster.gsd_m_px + 1e-9)
    if factor > 1:
        # Area-average only the neighbourhood we need, then sample the coarser grid.
        margin_m = 0.5 * max(width_px, height_px) * gsd_m_px + 4 * factor * raster.gsd_m_px
        c0, r0 = raster.to_pixel(center_north_m + margin_m, center_east_m - margin_m)
        c0 = max(0, int(np.floor(c0)) // factor * factor)
        r0 = max(0, int(np.floor(r0)) // factor * factor)
        c1, r1 = raster.to_pixel(center_north_m - margin_m, center_east_m + margin_m)
        c1 = min(raster.width_px, int(np.ceil(c1)) + factor)
        r1 = min(raster.height_px, int(np.ceil(r1)) + factor)
        c1 = c0 + (c1 - c0) // factor * factor
        r1 = r0 + (r1 - r0) // factor * factor
        if c1 <= c0 or r1 <= r0:
            raise ValueError("crop centre is outside the raster")
        block = image[r0:r1, c0:c1]
        src = cv2.resize(
            block, ((c1 - c0) // factor, (r1 - r0) // factor), interpolation=cv2.INTER_AREA
        )
        north0, east0 = raster.to_ned(c0, r0)
        src_raster = GeoRaster(
            float(north0), float(east0), raster.gsd_m_px, c1 - c0, r1 - r0
        ).scaled(factor)
    # Output pixel (j, i) centre -> NED -> source pixel.
    cols = (np.arange(width_px) - (width_px - 1) / 2.0) * gsd_m_px + center_east_m
    rows = center_north_m - (np.arange(height_px) - (height_px - 1) / 2.0) * gsd_m_px
    map_x = ((cols - src_raster.east0_m) / src_raster.gsd_m_px).astype(np.float32)
    map_y = ((src_raster.north0_m - rows) / src_raster.gsd_m_px).astype(np.float32)
    map_x, map_y = np.meshgrid(map_x, map_y)
    return cv2.remap(
        src,
        map_x,
        map_y,
        interpolation=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=border_value,
    )
