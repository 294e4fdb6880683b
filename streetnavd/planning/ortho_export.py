"""Writing an NED orthophoto in the forms ``landmark make`` reads (file I/O).

``NAME.png`` + ``NAME.json`` (GSD, the pixel of NED (0, 0), the WGS84 origin) always; ``NAME.tif``
(a GeoTIFF) when rasterio is installed. The GeoTIFF's CRS is a transverse Mercator projection centred
on the origin (scale 1, no false easting/northing): its x/y are east/north of the local NED frame to
well under a millimetre over the simulated city, so reading it back needs no resampling.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from streetnavd.core.mission import Origin
from streetnavd.core.raster import GeoRaster


@dataclass(frozen=True)
class WrittenOrtho:
    files: tuple[Path, ...]
    landmark_make_args: tuple[str, ...]  # how to give it to ``landmark make``


def local_tmerc_proj(origin: Origin) -> str:
    # Scale k: NED is at the origin's height, the projection on the ellipsoid (1.9e-5 at 120 m).
    k = 1.0 + origin.alt_m / 6378137.0
    return (f"+proj=tmerc +lat_0={origin.lat_deg!r} +lon_0={origin.lon_deg!r} +k={k!r} +x_0=0 +y_0=0 "
            "+ellps=WGS84 +units=m +no_defs")


def write_geotiff(path: Path, bgr: np.ndarray, raster: GeoRaster, origin: Origin) -> None:
    """A north-up GeoTIFF of an NED raster (RGB, deflate) in the origin's local transverse Mercator."""
    import rasterio
    from rasterio.crs import CRS
    from rasterio.transform import Affine

    g = raster.gsd_m_px
    # The geotransform maps pixel *corners*; raster.north0/east0 are the centre of pixel (0, 0).
    transform = Affine(g, 0.0, raster.east0_m - g / 2, 0.0, -g, raster.north0_m + g / 2)
    rgb = np.moveaxis(bgr[:, :, ::-1], -1, 0) if bgr.ndim == 3 else bgr[None]
    with rasterio.open(path, "w", driver="GTiff", width=raster.width_px, height=raster.height_px,
                       count=rgb.shape[0], dtype="uint8", crs=CRS.from_proj4(local_tmerc_proj(origin)),
                       transform=transform, compress="deflate", tiled=True) as ds:
        ds.write(rgb)


def write_ortho_files(out_dir: Path, stem: str, bgr: np.ndarray, raster: GeoRaster,
                      origin: Origin | None) -> WrittenOrtho:
    out_dir.mkdir(parents=True, exist_ok=True)
    png = out_dir / f"{stem}.png"
    if not cv2.imwrite(str(png), bgr):
        raise OSError(f"cannot write {png}")
    col0, row0 = (float(v) for v in raster.to_pixel(0.0, 0.0))
    meta = {"gsd_m_px": raster.gsd_m_px, "origin_px": [col0, row0], "width_px": raster.width_px,
            "height_px": raster.height_px,
            "origin": None if origin is None else {"lat_deg": origin.lat_deg, "lon_deg": origin.lon_deg,
                                                   "alt_m": origin.alt_m}}
    side = out_dir / f"{stem}.json"
    side.write_text(json.dumps(meta, indent=1) + "\n")
    files = [png, side]
    origin_arg = () if origin is None else ("--origin", f"{origin.lat_deg!r},{origin.lon_deg!r},{origin.alt_m!r}")
    args: tuple[str, ...] = (str(png), "--gsd-m-px", f"{raster.gsd_m_px!r}", "--origin-px", f"{col0!r},{row0!r}",
                             *origin_arg)
    try:
        import rasterio  # noqa: F401
    except ImportError:
        return WrittenOrtho(tuple(files), args)
    if origin is not None:
        tif = out_dir / f"{stem}.tif"
        write_geotiff(tif, bgr, raster, origin)
        files.append(tif)
        args = (str(tif), *origin_arg)
    return WrittenOrtho(tuple(files), args)


def write_world_orthophoto(world, origin: Origin | None, out_dir: Path, gsd_m_px: float = 0.2) -> WrittenOrtho:
    """The simulated city's orthophoto area-averaged to ``gsd_m_px`` (a whole multiple of its own)."""
    factor = round(gsd_m_px / world.raster.gsd_m_px)
    if factor < 1 or abs(factor * world.raster.gsd_m_px - gsd_m_px) > 1e-9:
        raise ValueError(f"must be a whole multiple of the world's {world.raster.gsd_m_px} m/px, got {gsd_m_px}")
    raster = world.raster.scaled(factor) if factor > 1 else world.raster
    bgr = world.ortho_bgr
    if factor > 1:
        h, w = raster.height_px * factor, raster.width_px * factor
        bgr = cv2.resize(bgr[:h, :w], (raster.width_px, raster.height_px), interpolation=cv2.INTER_AREA)
    return write_ortho_files(out_dir, "orthophoto", bgr, raster, origin)
