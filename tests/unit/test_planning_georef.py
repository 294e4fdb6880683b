"""Orthophotos on the mission's NED grid: GeoTIFFs written here with rasterio, PNG with a GSD."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from streetnavd.core.mission import Origin
from streetnavd.errors import InputError
from streetnavd.mission import geodetic_to_ned, ned_to_geodetic
from streetnavd.planning.orthophoto import load_orthophoto

rasterio = pytest.importorskip("rasterio")
from rasterio.transform import Affine  # noqa: E402
from rasterio.warp import transform as crs_transform  # noqa: E402

ORIGIN = Origin(56.4690, 84.9480, 120.0)


def _markers_ned(ortho) -> list[tuple[float, float]]:
    """NED of the centroids of the bright blobs in the loaded (north-up) orthophoto."""
    count, _labels, _stats, centroids = cv2.connectedComponentsWithStats((ortho.gray > 180).astype(np.uint8))
    out = []
    for col, row in centroids[1:count]:
        n, e = ortho.raster.to_ned(col, row)
        out.append((float(n), float(e)))
    return out


def test_utm_geotiff_lands_on_ned_where_its_markers_are(tmp_path: Path):
    # UTM zone 45N: Tomsk is 2 deg west of the central meridian, so the grid is rotated ~1.7 deg
    # against north and must be resampled. Markers at known WGS84 points must end up at their NED.
    marks = [(-40.0, 25.0), (55.0, -70.0), (10.0, 90.0)]  # true NED
    lat0, lon0 = ORIGIN.lat_deg, ORIGIN.lon_deg
    (x0,), (y0,) = crs_transform("EPSG:4326", "EPSG:32645", [lon0], [lat0])
    gsd = 0.25
    size = 1000  # 250 m
    transform = Affine(gsd, 0, x0 - size * gsd / 2, 0, -gsd, y0 + size * gsd / 2)
    img = np.full((size, size), 100, np.uint8)
    for n, e in marks:
        lat, lon = ned_to_geodetic(n, e, ORIGIN)
        (x,), (y,) = crs_transform("EPSG:4326", "EPSG:32645", [lon], [lat])
        inv = ~transform
        col, row = inv.a * x + inv.b * y + inv.c, inv.d * x + inv.e * y + inv.f
        # Pixel (c, r) covers [c, c+1): its centre is c + 0.5 in geotransform coordinates.
        cv2.circle(img, (round(col - 0.5), round(row - 0.5)), 3, 255, -1)
    path = tmp_path / "utm.tif"
    with rasterio.open(path, "w", driver="GTiff", width=size, height=size, count=1, dtype="uint8",
                       crs="EPSG:32645", transform=transform) as ds:
        ds.write(img[None])
    ortho = load_orthophoto(path, origin=ORIGIN)
    assert any("resampled north-up" in n for n in ortho.notes)
    assert ortho.raster.gsd_m_px == pytest.approx(gsd, rel=2e-3)  # UTM scale factor near 87E: ~0.9997
    found = _markers_ned(ortho)
    assert len(found) == len(marks)
    for n, e in marks:
        err = min(math.hypot(fn - n, fe - e) for fn, fe in found)
        # The marker is drawn at whole pixels (+-0.5 px) and resampled once.
        assert err < 0.6 * gsd, (n, e, found)


def test_world_style_geotiff_needs_no_resampling(tmp_path: Path):
    from streetnavd.core.raster import GeoRaster
    from streetnavd.planning.ortho_export import write_geotiff

    raster = GeoRaster(north0_m=49.9, east0_m=-29.9, gsd_m_px=0.2, width_px=400, height_px=500)
    bgr = np.full((500, 400, 3), 128, np.uint8)
    truth = (12.3, 4.5)  # NED of a marker
    c, r = raster.to_pixel(*truth)
    bgr[round(float(r)), round(float(c))] = (0, 0, 0)
    write_geotiff(tmp_path / "w.tif", bgr, raster, ORIGIN)
    ortho = load_orthophoto(tmp_path / "w.tif", origin=ORIGIN)
    assert ortho.notes == ()
    assert ortho.raster.north0_m == pytest.approx(raster.north0_m, abs=0.01)
    assert ortho.raster.east0_m == pytest.approx(raster.east0_m, abs=0.01)
    assert ortho.raster.gsd_m_px == pytest.approx(0.2, rel=1e-5)
    rows, cols = np.nonzero(ortho.gray < 50)
    n, e = ortho.raster.to_ned(cols.mean(), rows.mean())
    assert math.hypot(float(n) - truth[0], float(e) - truth[1]) < 0.15


def test_geotiff_origin_defaults_to_its_centre(tmp_path: Path):
    from streetnavd.core.raster import GeoRaster
    from streetnavd.planning.ortho_export import write_geotiff

    raster = GeoRaster(north0_m=100.0, east0_m=300.0, gsd_m_px=0.5, width_px=201, height_px=201)
    write_geotiff(tmp_path / "c.tif", np.full((201, 201, 3), 90, np.uint8), raster, ORIGIN)
    ortho = load_orthophoto(tmp_path / "c.tif")
    # The centre pixel (100, 100) is NED (50, 350) of ORIGIN: it becomes the new origin.
    lat, lon = ned_to_geodetic(50.0, 350.0, ORIGIN)
    assert ortho.origin is not None
    assert geodetic_to_ned(ortho.origin.lat_deg, ortho.origin.lon_deg, Origin(lat, lon, 0.0)) == pytest.approx(
        (0.0, 0.0), abs=0.05)
    assert ortho.raster.to_ned(100, 100) == pytest.approx((0.0, 0.0), abs=0.05)


def test_png_with_gsd_and_origin_pixel(tmp_path: Path):
    img = np.zeros((300, 200), np.uint8)
    cv2.imwrite(str(tmp_path / "o.png"), img)
    ortho = load_orthophoto(tmp_path / "o.png", gsd_m_px=0.1, origin_px=(50.0, 120.0))
    assert ortho.raster.to_ned(50.0, 120.0) == pytest.approx((0.0, 0.0))
    assert ortho.raster.to_ned(60.0, 100.0) == pytest.approx((2.0, 1.0))  # 20 rows up = north, 10 cols = east
    top_left = load_orthophoto(tmp_path / "o.png", gsd_m_px=0.1)
    assert top_left.raster.to_ned(0, 0) == pytest.approx((0.0, 0.0))


def test_orthophoto_errors_name_the_file(tmp_path: Path):
    cv2.imwrite(str(tmp_path / "o.png"), np.zeros((20, 20), np.uint8))
    with pytest.raises(InputError, match=r"o\.png: a PNG/JPEG orthophoto needs --gsd-m-px"):
        load_orthophoto(tmp_path / "o.png")
    (tmp_path / "bad.png").write_bytes(b"not an image")
    with pytest.raises(InputError, match=r"bad\.png: not a readable image"):
        load_orthophoto(tmp_path / "bad.png", gsd_m_px=0.1)
    with pytest.raises(InputError, match=r"missing\.tif: orthophoto not found"):
        load_orthophoto(tmp_path / "missing.tif")
    with pytest.warns(rasterio.errors.NotGeoreferencedWarning), rasterio.open(
            tmp_path / "nocrs.tif", "w", driver="GTiff", width=10, height=10, count=1, dtype="uint8") as ds:
        ds.write(np.zeros((1, 10, 10), np.uint8))
    with pytest.raises(InputError, match=r"nocrs\.tif: GeoTIFF has no CRS"):
        load_orthophoto(tmp_path / "nocrs.tif")
    (tmp_path / "o.bmp").write_bytes(b"x")
    with pytest.raises(InputError, match=r"o\.bmp: unknown orthophoto type"):
        load_orthophoto(tmp_path / "o.bmp")


def test_a_png_with_the_world_sidecar_needs_no_georeference_options(tmp_path):
    import json

    import cv2
    import numpy as np

    from streetnavd.planning.orthophoto import load_orthophoto

    png = tmp_path / "orthophoto.png"
    cv2.imwrite(str(png), np.full((40, 60, 3), 128, np.uint8))
    (tmp_path / "orthophoto.json").write_text(json.dumps(
        {"gsd_m_px": 0.2, "origin_px": [10.0, 30.0], "width_px": 60, "height_px": 40,
         "origin": {"lat_deg": 56.469, "lon_deg": 84.948, "alt_m": 120.0}}))
    o = load_orthophoto(png)
    assert o.raster.gsd_m_px == 0.2 and o.origin.lat_deg == 56.469
    assert o.raster.to_pixel(0.0, 0.0) == pytest.approx((10.0, 30.0))
    assert load_orthophoto(png, gsd_m_px=0.5).raster.gsd_m_px == 0.5  # the command line wins


def test_a_metric_local_frame_tagged_as_lat_lon_is_read_as_metres(tmp_path: Path):
    # OrthoLoC's tiles: transform in metres of a local frame (x east, y north, 0,0 at the centre), CRS
    # tag EPSG:4326. Read as degrees the tile spans 180 "deg": the frame is taken as NED instead.
    gsd, size = 0.2, 500  # 100 m
    transform = Affine(gsd, 0, -size * gsd / 2, 0, -gsd, size * gsd / 2)
    img = np.full((size, size), 100, np.uint8)
    marks = [(29.9, -19.9), (-34.9, 40.1)]  # (north, east) = (y, x) of the frame: pixel centres
    for n, e in marks:
        cv2.circle(img, (round(e / gsd + size / 2 - 0.5), round(-n / gsd + size / 2 - 0.5)), 3, 255, -1)
    path = tmp_path / "local.tif"
    with rasterio.open(path, "w", driver="GTiff", width=size, height=size, count=1, dtype="uint8",
                       crs="EPSG:4326", transform=transform) as ds:
        ds.write(img[None])
    ortho = load_orthophoto(path)
    assert any("local metric frame" in n for n in ortho.notes)
    assert ortho.origin is None and ortho.raster.gsd_m_px == pytest.approx(gsd)
    assert ortho.raster.north_extent_m == pytest.approx((-50.0, 50.0))
    found = _markers_ned(ortho)
    for n, e in marks:
        assert min(math.hypot(fn - n, fe - e) for fn, fe in found) < 0.6 * gsd, (n, e, found)
    # A real lat/lon raster (small pixels, inside +-90/180) is still read as degrees.
    geo = tmp_path / "geo.tif"
    t = Affine(2e-6, 0, ORIGIN.lon_deg - 0.0005, 0, -2e-6, ORIGIN.lat_deg + 0.0005)
    with rasterio.open(geo, "w", driver="GTiff", width=500, height=500, count=1, dtype="uint8",
                       crs="EPSG:4326", transform=t) as ds:
        ds.write(np.full((1, 500, 500), 90, np.uint8))
    ortho = load_orthophoto(geo, origin=ORIGIN)
    assert not any("local metric frame" in n for n in ortho.notes)
    assert ortho.raster.gsd_m_px < 0.25
