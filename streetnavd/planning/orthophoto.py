"""Reading orthophotos for ``landmark make`` (file I/O): GeoTIFF with its georeference, or PNG/JPEG.

Either way the result is a grey north-up image on a local NED grid (:class:`Orthophoto`). A GeoTIFF
(read with rasterio, the optional ``geo`` extra) is placed in NED through the mission origin: pixel
centres -> the file's CRS -> WGS84 -> NED (pymap3d), fitted by an affine map and resampled north-up
when its grid is rotated (UTM grid convergence) or not square (lat/lon rasters). A PNG/JPEG needs
``gsd_m_px``; its top-left pixel centre is NED (0, 0) unless ``origin_px`` says where the origin is.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from streetnavd.core.mission import Origin
from streetnavd.core.raster import GeoRaster
from streetnavd.errors import InputError
from streetnavd.mission import geodetic_to_ned
from streetnavd.planning.georef import NedAffine, fit_ned_affine, north_up_grid, resample_north_up

GEOTIFF_SUFFIXES = (".tif", ".tiff", ".gtif")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
#: Beyond this the affine fit of the local NED frame is no longer good to a fraction of a pixel.
MAX_FIT_RESIDUAL_PX = 0.5


@dataclass(frozen=True)
class Orthophoto:
    """A grey north-up orthophoto on the mission's local NED grid."""

    gray: np.ndarray  # uint8 (H, W)
    raster: GeoRaster
    valid: np.ndarray | None  # uint8 mask, nonzero = imaged (None: everywhere)
    origin: Origin | None  # WGS84 of NED (0, 0) when known
    source: Path
    notes: tuple[str, ...] = ()  # what was done to it (resampled, rescaled), for the user

    def covers(self, north_m: float, east_m: float, margin_m: float = 0.0) -> bool:
        if not self.raster.contains(north_m, east_m, margin_m):
            return False
        if self.valid is None:
            return True
        c, r = self.raster.to_pixel(north_m, east_m)
        return bool(self.valid[round(float(r)), round(float(c))])


def load_orthophoto(path: Path, gsd_m_px: float | None = None, origin_px: tuple[float, float] | None = None,
                    origin: Origin | None = None) -> Orthophoto:
    """Read ``path``: a GeoTIFF (georeferenced; ``origin`` defaults to its centre) or PNG/JPEG (``gsd_m_px``)."""
    if not path.is_file():
        raise InputError(f"{path}: orthophoto not found")
    suffix = path.suffix.lower()
    if suffix in GEOTIFF_SUFFIXES:
        if gsd_m_px is not None or origin_px is not None:
            raise InputError(f"{path}: a GeoTIFF carries its own georeference; drop --gsd-m-px/--origin-px")
        return _load_geotiff(path, origin)
    if suffix in IMAGE_SUFFIXES:
        return _load_plain_image(path, gsd_m_px, origin_px, origin)
    raise InputError(f"{path}: unknown orthophoto type {suffix!r} (GeoTIFF .tif, or .png/.jpg with --gsd-m-px)")


def _load_plain_image(path: Path, gsd_m_px: float | None, origin_px: tuple[float, float] | None,
                      origin: Origin | None) -> Orthophoto:
    if gsd_m_px is None:
        gsd_m_px, origin_px, origin = _sidecar(path, origin_px, origin)
    if gsd_m_px is None:
        raise InputError(f"{path}: a PNG/JPEG orthophoto needs --gsd-m-px (metres per pixel), or the .json "
                         "sidecar that streetnavd world writes beside it")
    img = cv2.imdecode(np.fromfile(path, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: not a readable image")
    gray, notes = _to_gray_u8(img, str(path))
    h, w = gray.shape
    col0, row0 = origin_px if origin_px is not None else (0.0, 0.0)
    # Pixel (col0, row0) is NED (0, 0): north0 = row0 * gsd, east0 = -col0 * gsd.
    raster = GeoRaster(north0_m=row0 * gsd_m_px, east0_m=-col0 * gsd_m_px, gsd_m_px=gsd_m_px, width_px=w,
                       height_px=h)
    valid = None
    if img.ndim == 3 and img.shape[2] == 4:
        valid = (img[:, :, 3] > 0).astype(np.uint8)
    return Orthophoto(gray, raster, valid, origin, path, tuple(notes))


def _sidecar(path: Path, origin_px, origin):
    """``NAME.json`` beside ``NAME.png`` (streetnavd world): its GSD, the pixel of NED (0, 0) and the
    WGS84 origin, each unless given on the command line. (None, ...) when there is none."""
    side = path.with_suffix(".json")
    if not side.is_file():
        return None, origin_px, origin
    try:
        meta = json.loads(side.read_text())
        gsd = float(meta["gsd_m_px"])
        px = origin_px if origin_px is not None else tuple(float(v) for v in meta["origin_px"])
        o = meta.get("origin")
        if origin is None and o is not None:
            origin = Origin(float(o["lat_deg"]), float(o["lon_deg"]), float(o.get("alt_m", 0.0)))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{side}: not an orthophoto sidecar (gsd_m_px, origin_px, origin): {exc}") from None
    if not (math.isfinite(gsd) and gsd > 0):
        raise InputError(f"{side}: gsd_m_px must be positive")
    return gsd, px, origin


def _to_gray_u8(img: np.ndarray, where: str) -> tuple[np.ndarray, list[str]]:
    notes = []
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[:, :, :3]
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.shape[2] == 3 else img[:, :, 0]
    if img.dtype != np.uint8:
        vals = img[np.isfinite(img)] if img.dtype.kind == "f" else img.ravel()
        if vals.size == 0:
            raise InputError(f"{where}: image has no valid pixels")
        lo, hi = (float(v) for v in np.percentile(vals, [0.5, 99.5]))
        if not hi > lo:
            raise InputError(f"{where}: image is flat (every pixel {lo:g})")
        img = np.clip((np.nan_to_num(img.astype(np.float64), nan=lo) - lo) * (255.0 / (hi - lo)), 0, 255)
        img = img.astype(np.uint8)
        notes.append(f"rescaled {lo:g}..{hi:g} to 8 bit")
    return np.ascontiguousarray(img), notes


def _load_geotiff(path: Path, origin: Origin | None) -> Orthophoto:
    try:
        import rasterio
        from rasterio.warp import transform as crs_transform
    except ImportError:
        raise InputError(f"{path}: reading GeoTIFFs needs rasterio: pip install 'streetnavd[geo]' "
                         "(or convert it to PNG and give --gsd-m-px)") from None
    try:
        # A file without georeference gets our own message below instead of rasterio's warning.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            ds = rasterio.open(path)
        with ds:
            if ds.crs is None:
                raise InputError(f"{path}: GeoTIFF has no CRS (no georeference); give a PNG with --gsd-m-px")
            if ds.transform.is_identity:
                raise InputError(f"{path}: GeoTIFF has no geotransform (no georeference)")
            bands = min(ds.count, 3)
            data = ds.read(list(range(1, bands + 1)))
            mask = ds.dataset_mask()
            transform, crs, w, h = ds.transform, ds.crs, ds.width, ds.height
    except rasterio.errors.RasterioError as exc:
        raise InputError(f"{path}: cannot read GeoTIFF: {exc}") from None
    # Bands are RGB in a GeoTIFF; OpenCV's grey conversion wants BGR.
    img = data[0] if bands == 1 else np.ascontiguousarray(np.moveaxis(data[::-1] if bands == 3 else data[:1], 0, -1))
    gray, notes = _to_gray_u8(img, str(path))
    # Pixel centres on a 9x9 lattice -> CRS -> WGS84.
    cs, rs = np.meshgrid(np.linspace(0, w - 1, 9), np.linspace(0, h - 1, 9))
    xs, ys = _apply(transform, cs.ravel() + 0.5, rs.ravel() + 0.5)
    if crs.is_geographic and not _plausible_degrees(transform, w, h):
        # The CRS tag says lat/lon but the grid cannot be degrees (OrthoLoC's tiles: a local metric
        # frame, x east, y north, tagged EPSG:4326): read the transform as metres, its (0, 0) = NED (0, 0).
        notes.append(f"the CRS says {crs.to_string()} but the geotransform ({abs(transform.a):g} per pixel, "
                     f"x {float(np.min(xs)):.1f}..{float(np.max(xs)):.1f}) cannot be degrees: read as a local "
                     "metric frame (x east, y north, its 0,0 = NED 0,0)")
        affine = fit_ned_affine(cs.ravel(), rs.ravel(), np.asarray(ys), np.asarray(xs))
        if origin is None:
            notes.append("origin not given: the mission has no WGS84 origin (give --origin LAT,LON)")
        return _north_up(path, gray, (mask > 0).astype(np.uint8), affine, origin, notes)
    lons, lats = crs_transform(crs, "EPSG:4326", list(np.ravel(xs)), list(np.ravel(ys)))
    lats, lons = np.asarray(lats), np.asarray(lons)
    if origin is None:
        mid = len(lats) // 2  # the lattice centre is the raster centre
        origin = Origin(float(lats[mid]), float(lons[mid]), 0.0)
        notes.append(f"origin not given: using the orthophoto centre {origin.lat_deg:.6f}, {origin.lon_deg:.6f}")
    ne = np.array([geodetic_to_ned(float(la), float(lo), origin) for la, lo in zip(lats, lons, strict=True)])
    affine = fit_ned_affine(cs.ravel(), rs.ravel(), ne[:, 0], ne[:, 1])
    return _north_up(path, gray, (mask > 0).astype(np.uint8), affine, origin, notes)


#: A geographic raster with pixels larger than this (degrees, about 100 m) is not an orthophoto in degrees.
MAX_PLAUSIBLE_DEG_PX = 1e-3


def _plausible_degrees(t, w: int, h: int) -> bool:
    """Whether geotransform ``t`` of a ``w`` x ``h`` raster can be in degrees of lat/lon: its corners
    within +-90 / +-180 and its pixels small enough to be an orthophoto's."""
    cols = np.array([0.0, w, 0.0, w])
    rows = np.array([0.0, 0.0, h, h])
    lon, lat = _apply(t, cols, rows)
    pixel = max(math.hypot(t.a, t.d), math.hypot(t.b, t.e))
    return bool(np.all(np.abs(lat) <= 90.0) and np.all(np.abs(lon) <= 180.0) and pixel <= MAX_PLAUSIBLE_DEG_PX)


def _apply(t, col, row) -> tuple[np.ndarray, np.ndarray]:
    """A geotransform (``affine.Affine``) on pixel coordinates, written out (its ``*`` is deprecated)."""
    return t.a * col + t.b * row + t.c, t.d * col + t.e * row + t.f


def _north_up(path: Path, gray: np.ndarray, valid: np.ndarray, affine: NedAffine, origin: Origin,
              notes: list[str]) -> Orthophoto:
    g = affine.gsd_m_px
    if affine.max_residual_m > MAX_FIT_RESIDUAL_PX * g:
        raise InputError(f"{path}: the orthophoto is too large for one local NED frame (affine fit off by "
                         f"{affine.max_residual_m:.2f} m); crop it to the mission area")
    h, w = gray.shape
    raster = north_up_grid(affine, w, h)
    if raster is None:
        gray, raster = resample_north_up(gray, affine)
        valid, _ = resample_north_up(valid * 255, affine)
        valid = (valid > 127).astype(np.uint8)
        notes.append(f"resampled north-up (grid rotated {affine.rotation_deg:+.3f} deg), {g:.3f} m/px")
    valid_mask = None if valid.all() else valid
    if not math.isfinite(g) or g <= 0:
        raise InputError(f"{path}: degenerate georeference (pixel size {g})")
    return Orthophoto(gray, raster, valid_mask, origin, path, tuple(notes))
