"""The synthetic city: an orthophoto, a height map and street metadata, deterministic per seed.

It is made to be hard in the ways real cities are: streets of 6 to 25 m at many angles, kerbs that
are broken by side streets, occluded by parked cars and by tree canopies that overhang them, lane
markings and crossings that make extra parallel lines, buildings 3 to 15 m high (so the flat-ground
assumption of the visual odometry is wrong) with shadows, parks, and texture at every scale.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from streetnavd.core.raster import GeoRaster
from streetnavd.sim.map_gap import GAPS, MapCapture, finish_map, sun_of_map
from streetnavd.sim.streets import Intersection, Street, StreetIndex, find_intersections, plan_streets

WORLD_FORMAT_VERSION = 8

# Material labels (used for texture strength and for tests).
GROUND, GRASS, SIDEWALK, CURB, ASPHALT, MARKING, ROOF, CAR, TREE, PATH = range(10)
_TEXTURE_SIGMA = np.array([9, 12, 5, 3, 7, 3, 6, 5, 22, 6], dtype=np.float32)


@dataclass(frozen=True)
class WorldConfig:
    seed: int = 0
    half_extent_m: float = 300.0
    center_north_m: float = 150.0
    center_east_m: float = 150.0
    gsd_m_px: float = 0.1
    sun_elevation_deg: float | None = None  # None: drawn from the seed (35..60 deg)
    sun_azimuth_deg: float | None = None

    def cache_key(self) -> str:
        blob = json.dumps({"v": WORLD_FORMAT_VERSION, **asdict(self)}, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


@dataclass
class Building:
    corners_ne: np.ndarray  # (4, 2)
    height_m: float


@dataclass
class World:
    config: WorldConfig
    raster: GeoRaster
    ortho_bgr: np.ndarray  # (H, W, 3) uint8
    height_dm: np.ndarray  # (H, W) uint8, height above ground in decimetres
    material: np.ndarray  # (H, W) uint8 labels
    streets: list[Street]
    intersections: list[Intersection]
    buildings: list[Building]
    sun_azimuth_deg: float
    sun_elevation_deg: float
    generation_s: float = 0.0
    _gray_pyramid: list[np.ndarray] = field(default_factory=list, repr=False)

    @classmethod
    def from_arrays(cls, ortho_bgr: np.ndarray, height_dm: np.ndarray, raster: GeoRaster) -> World:
        """A world from given rasters (no street metadata): for tests and external orthophotos."""
        if ortho_bgr.ndim == 2:
            ortho_bgr = cv2.cvtColor(ortho_bgr, cv2.COLOR_GRAY2BGR)
        if ortho_bgr.shape[:2] != height_dm.shape or height_dm.dtype != np.uint8:
            raise ValueError("orthophoto and uint8 height map must have the same shape")
        return cls(config=WorldConfig(seed=-1), raster=raster, ortho_bgr=ortho_bgr, height_dm=height_dm,
                   material=np.zeros(height_dm.shape, np.uint8), streets=[], intersections=[], buildings=[],
                   sun_azimuth_deg=0.0, sun_elevation_deg=90.0)

    @property
    def ortho_gray(self) -> np.ndarray:
        return self.gray_level(0)

    def gray_level(self, level: int) -> np.ndarray:
        """Grey orthophoto area-averaged by 2**level (level 0 = full resolution)."""
        if not self._gray_pyramid:
            self._gray_pyramid.append(cv2.cvtColor(self.ortho_bgr, cv2.COLOR_BGR2GRAY))
        while len(self._gray_pyramid) <= level:
            prev = self._gray_pyramid[-1]
            h, w = prev.shape[0] // 2, prev.shape[1] // 2
            self._gray_pyramid.append(cv2.resize(prev[: 2 * h, : 2 * w], (w, h), interpolation=cv2.INTER_AREA))
        return self._gray_pyramid[level]

    def raster_level(self, level: int) -> GeoRaster:
        return self.raster.scaled(2**level) if level else self.raster

    def height_m_at(self, north_m, east_m) -> np.ndarray:
        col, row = self.raster.to_pixel(north_m, east_m)
        c = np.clip(np.rint(col).astype(int), 0, self.raster.width_px - 1)
        r = np.clip(np.rint(row).astype(int), 0, self.raster.height_px - 1)
        return self.height_dm[r, c].astype(np.float64) / 10.0

    def street(self, name: str) -> Street:
        for s in self.streets:
            if s.name == name:
                return s
        raise KeyError(name)

    def metadata(self) -> dict:
        """Street metadata as plain data (centre lines, widths, intersections)."""
        return {
            "seed": self.config.seed,
            "raster": asdict(self.raster),
            "sun": {"azimuth_deg": self.sun_azimuth_deg, "elevation_deg": self.sun_elevation_deg},
            "streets": [asdict(s) for s in self.streets],
            "intersections": [asdict(i) for i in self.intersections],
            "buildings": [
                {"corners_ne": b.corners_ne.round(3).tolist(), "height_m": round(b.height_m, 2)}
                for b in self.buildings
            ],
        }


class _NullPainter:
    """Paints nothing: what the flight day had and the map's capture does not (the random draws
    that made it are still taken, so everything after stays the same city)."""

    def poly(self, *args, **kwargs) -> None:
        pass

    def circle(self, *args, **kwargs) -> None:
        pass


_NULL = _NullPainter()


class _Painter:
    """Draws NED polygons into the rasters with sub-pixel precision."""

    SHIFT = 4

    def __init__(self, raster: GeoRaster, bgr: np.ndarray, height_dm: np.ndarray, material: np.ndarray):
        self.raster = raster
        self.bgr = bgr
        self.height = height_dm
        self.material = material

    def px(self, pts_ne: np.ndarray) -> np.ndarray:
        col, row = self.raster.to_pixel(pts_ne[:, 0], pts_ne[:, 1])
        return np.round(np.stack([col, row], axis=1) * (1 << self.SHIFT)).astype(np.int32)

    def poly(self, pts_ne: np.ndarray, color, material: int | None = None, height_dm: int | None = None) -> None:
        p = [self.px(pts_ne)]
        cv2.fillPoly(self.bgr, p, color, lineType=cv2.LINE_AA, shift=self.SHIFT)
        if material is not None:
            cv2.fillPoly(self.material, p, material, shift=self.SHIFT)
        if height_dm is not None:
            cv2.fillPoly(self.height, p, height_dm, shift=self.SHIFT)

    def circle(self, center_ne, radius_m: float, color, material: int | None = None) -> None:
        c = self.px(np.asarray(center_ne, dtype=np.float64).reshape(1, 2))[0]
        r = round(radius_m / self.raster.gsd_m_px * (1 << self.SHIFT))
        cv2.circle(self.bgr, (int(c[0]), int(c[1])), r, color, -1, cv2.LINE_AA, self.SHIFT)
        if material is not None:
            cv2.circle(self.material, (int(c[0]), int(c[1])), r, material, -1, cv2.LINE_8, self.SHIFT)


def _rect(center, axis, length_m, width_m) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    normal = np.array([-axis[1], axis[0]])
    c = np.asarray(center, dtype=np.float64)
    hl, hw = length_m / 2.0, width_m / 2.0
    return np.array([c - hl * axis - hw * normal, c + hl * axis - hw * normal,
                     c + hl * axis + hw * normal, c - hl * axis + hw * normal])


def _low_freq_noise(rng: np.random.Generator, shape: tuple[int, int], cell_px: int) -> np.ndarray:
    """Smooth noise in about [-1, 1] with features about ``cell_px`` pixels across."""
    small = rng.standard_normal(((shape[0] // cell_px) + 3, (shape[1] // cell_px) + 3)).astype(np.float32)
    big = cv2.resize(small, (small.shape[1] * cell_px, small.shape[0] * cell_px), interpolation=cv2.INTER_CUBIC)
    return big[cell_px : cell_px + shape[0], cell_px : cell_px + shape[1]]


def _vary(rng: np.random.Generator, color, spread: float) -> tuple[int, int, int]:
    c = np.asarray(color, dtype=np.float64) * rng.uniform(1 - spread, 1 + spread)
    c += rng.normal(0, spread * 40, size=3)
    return tuple(int(v) for v in np.clip(c, 0, 255))


def generate_world(config: WorldConfig = WorldConfig(), capture: MapCapture | None = None) -> World:
    """Build the city for ``config`` (deterministic: same config, same arrays).

    With ``capture``: the same city as a map survey saw it (streetnavd.sim.map_gap). The permanent
    city is drawn from the same random stream as the flight day's; what the capture changes is drawn
    from its own (``crng``), so the flight-day world is unchanged by the existence of maps.
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(config.seed)
    cap = capture
    crng = np.random.default_rng([config.seed, 7718, GAPS.index(cap.gap)]) if cap is not None else None

    def changed(share: float) -> bool:
        return crng is not None and share > 0.0 and bool(crng.random() < share)
    gsd = config.gsd_m_px
    size_px = round(2 * config.half_extent_m / gsd)
    raster = GeoRaster(
        north0_m=config.center_north_m + config.half_extent_m - gsd / 2,
        east0_m=config.center_east_m - config.half_extent_m + gsd / 2,
        gsd_m_px=gsd,
        width_px=size_px,
        height_px=size_px,
    )
    shape = (size_px, size_px)
    streets = plan_streets(rng, config.half_extent_m, (config.center_north_m, config.center_east_m))
    intersections = find_intersections(streets)

    # --- ground: a mix of bare earth, concrete and grass at several scales ---
    # Smooth fields are made at a quarter of the resolution and interpolated up (fine detail comes
    # from the texture pass at the end).
    q_shape = (shape[0] // 4, shape[1] // 4)
    lf = _low_freq_noise(rng, q_shape, 40)
    lf2 = _low_freq_noise(rng, q_shape, 10)
    base = np.array([105, 120, 128], dtype=np.float32)  # BGR: greyish earth
    grassy = np.array([70, 125, 95], dtype=np.float32)
    w = np.clip(0.5 + 0.6 * lf + 0.25 * lf2, 0, 1)[..., None]
    bgr = cv2.resize((base * (1 - w) + grassy * w).astype(np.uint8), shape[::-1], interpolation=cv2.INTER_LINEAR)
    del w, lf, lf2
    height_dm = np.zeros(shape, np.uint8)
    material = np.full(shape, GROUND, np.uint8)
    paint = _Painter(raster, bgr, height_dm, material)

    # --- streets: sidewalks, then all kerbs, then all carriageways (so mouths cut the kerbs) ---
    for s in streets:
        paint.poly(s.corners(s.width_m / 2 + s.sidewalk_m), _vary(rng, (150, 155, 158), 0.06), SIDEWALK)
    for s in streets:
        paint.poly(s.corners(s.width_m / 2 + 0.3), _vary(rng, (190, 192, 195), 0.04), CURB)
    asphalt_tone = {}
    resurfaced: dict[str, float] = {}  # street -> how far its markings moved (m)
    if cap is not None and cap.resurfaced_streets:
        for k in crng.choice(len(streets), size=min(cap.resurfaced_streets, len(streets)), replace=False):
            resurfaced[streets[int(k)].name] = float(crng.uniform(1.5, 4.0))
    for s in streets:
        grey = rng.uniform(66.0, 96.0)  # asphalt is grey: vary brightness, barely the hue
        tone = tuple(int(np.clip(grey + d, 0, 255)) for d in rng.normal(0.0, 2.0, size=3))
        if s.name in resurfaced:  # fresh asphalt is darker and even
            tone = tuple(int(v) for v in np.full(3, crng.uniform(42.0, 58.0)))
        asphalt_tone[s.name] = tone
        paint.poly(s.corners(s.width_m / 2), tone, ASPHALT)

    index = StreetIndex(streets)
    on_other_carriageway = index.on_other

    # Asphalt repairs and stains.
    for s in streets:
        for _ in range(int(s.length_m / 25)):
            c = np.array([s.north0_m, s.east0_m]) + rng.uniform(0, s.length_m) * s.direction
            c = c + rng.uniform(-0.4, 0.4) * s.width_m * s.normal
            tone = tuple(int(v) for v in np.clip(np.array(asphalt_tone[s.name]) + rng.normal(-12, 8), 0, 255))
            ax = s.direction if rng.random() < 0.5 else s.normal
            (_NULL if s.name in resurfaced else paint).poly(_rect(c, ax, rng.uniform(1, 6), rng.uniform(0.8, 3)), tone)

    # Lane markings (dashed centre lines, lane lines on avenues), never inside a junction.
    for s in streets:
        n_lanes = 4 if s.width_m >= 16 else (2 if s.width_m >= 7.5 else 0)
        offsets = [0.0] if n_lanes == 2 else ([-s.width_m / 4, 0.0, s.width_m / 4] if n_lanes == 4 else [])
        dash, gap = rng.uniform(2.5, 4), rng.uniform(4, 7)
        p0 = np.array([s.north0_m, s.east0_m])
        for off in offsets:
            if off == 0.0 and n_lanes == 4:  # solid centre line, broken only at junctions
                pos = np.arange(0.0, s.length_m, 0.5)
                keep = ~on_other_carriageway(p0 + pos[:, None] * s.direction + off * s.normal, s, 1.5)
                edges = np.flatnonzero(np.diff(np.concatenate([[0], keep.astype(np.int8), [0]])))
                runs = [(pos[a], pos[b - 1] + 0.5) for a, b in zip(edges[::2], edges[1::2], strict=True)]
            else:
                pos = np.arange(rng.uniform(0, gap), s.length_m, dash + gap)
                keep = ~on_other_carriageway(p0 + (pos[:, None] + dash / 2) * s.direction + off * s.normal, s, 1.5)
                runs = [(a, a + dash) for a in pos[keep]]
            for a0, a1 in runs:
                c = p0 + (0.5 * (a0 + a1) + resurfaced.get(s.name, 0.0)) * s.direction + off * s.normal
                paint.poly(_rect(c, s.direction, a1 - a0, 0.15), _marking_tone(cap, crng, asphalt_tone[s.name]),
                           MARKING)

    # Zebra crossings at some junctions.
    for inter in intersections:
        for name in inter.streets:
            s = next(x for x in streets if x.name == name)
            other = next(x for x in streets if x.name in inter.streets and x.name != name)
            if rng.random() < 0.5:
                continue
            along0, _ = s.local_coords(inter.north_m, inter.east_m)
            for side in (-1, 1):
                a = along0 + side * (other.width_m / 2 / max(0.3, math.sin(math.radians(inter.angle_deg))) + 2.0)
                if not 0 < a < s.length_m:
                    continue
                c0 = np.array([s.north0_m, s.east0_m]) + a * s.direction
                for k in np.arange(-s.width_m / 2 + 0.5, s.width_m / 2 - 0.3, 1.0):
                    paint.poly(_rect(c0 + k * s.normal, s.direction, 3.0, 0.5),
                               _marking_tone(cap, crng, asphalt_tone[s.name], (215, 218, 220)), MARKING)

    # --- parks and buildings on a coarse occupancy grid ---
    occ_gsd = 1.0
    occ_size = round(2 * config.half_extent_m / occ_gsd)
    occ_raster = GeoRaster(raster.north0_m + gsd / 2 - occ_gsd / 2, raster.east0_m - gsd / 2 + occ_gsd / 2,
                           occ_gsd, occ_size, occ_size)
    occ = np.zeros((occ_size, occ_size), np.uint8)
    occ_paint = _Painter(occ_raster, np.zeros((occ_size, occ_size, 3), np.uint8), occ, occ.copy())

    def occ_poly(pts_ne: np.ndarray, value: int = 1) -> None:
        cv2.fillPoly(occ, [occ_paint.px(pts_ne)], value, shift=_Painter.SHIFT)

    for s in streets:
        occ_poly(s.corners(s.width_m / 2 + s.sidewalk_m + 1.0, extend_m=1.0))
    n_blocks, labels = cv2.connectedComponents((occ == 0).astype(np.uint8), connectivity=4)
    block_sizes = np.bincount(labels.ravel())
    candidates = [k for k in range(1, n_blocks) if 1500 < block_sizes[k] < 9000]
    park_blocks: set[int] = set()
    if candidates:
        park_blocks = set(rng.choice(candidates, size=min(3, len(candidates)), replace=False).tolist())
    park_mask_occ = np.isin(labels, list(park_blocks))
    occ[park_mask_occ] = 2

    # Paint parks: grass, winding paths, then trees later.
    park_full = cv2.resize(park_mask_occ.astype(np.uint8), shape[::-1], interpolation=cv2.INTER_NEAREST)
    grass_tone = np.array([60, 130, 85], dtype=np.float32)
    grass_var = _low_freq_noise(rng, q_shape, 8)[..., None]
    grass = np.clip(grass_tone * (1 + 0.12 * grass_var), 0, 255).astype(np.uint8)
    cv2.copyTo(cv2.resize(grass, shape[::-1], interpolation=cv2.INTER_LINEAR), park_full, bgr)
    material[park_full > 0] = GRASS
    del grass_var, grass, park_full
    for k in park_blocks:
        rows, cols = np.nonzero(labels == k)
        for _ in range(3):
            i0, i1 = rng.integers(0, len(rows), size=2)
            pts = []
            for t in np.linspace(0, 1, 12):
                r = rows[i0] * (1 - t) + rows[i1] * t + 6 * math.sin(t * math.pi * 2)
                c = cols[i0] * (1 - t) + cols[i1] * t
                n_, e_ = occ_raster.to_ned(c, r)
                pts.append((float(n_), float(e_)))
            p = paint.px(np.array(pts))
            cv2.polylines(bgr, [p], False, (150, 175, 190), round(2.0 / gsd), cv2.LINE_AA, _Painter.SHIFT)
            cv2.polylines(material, [p], False, PATH, round(2.0 / gsd), cv2.LINE_8, _Painter.SHIFT)

    # Buildings aligned with the nearest street, with setbacks; heights 3..15 m.
    buildings: list[Building] = []
    # Candidate centres: free cells at least 4.5 m from anything taken (a distance map refreshed as
    # buildings fill the blocks), so most tries fit and few are wasted.
    dist = cv2.distanceTransform((occ == 0).astype(np.uint8), cv2.DIST_L2, 3)
    free_r, free_c = np.nonzero(dist >= 4.5)
    order = rng.permutation(len(free_r))
    tries = 0
    for idx in order:
        if tries > 6000 or len(buildings) > 3000:
            break
        r, c = free_r[idx], free_c[idx]
        if occ[r, c] != 0:
            continue
        if tries % 200 == 199:
            dist = cv2.distanceTransform((occ == 0).astype(np.uint8), cv2.DIST_L2, 3)
        room_m = float(dist[r, c]) * occ_gsd
        if room_m < 4.5:
            continue
        tries += 1
        cn, ce = occ_raster.to_ned(c, r)
        p = np.array([float(cn), float(ce)])
        axis = index.dirs[index.nearest(p)]
        if rng.random() < 0.5:
            axis = np.array([-axis[1], axis[0]])
        length = min(rng.uniform(10, 36), 2.6 * room_m)
        width = min(rng.uniform(9, 22), 2.2 * room_m)
        for _shrink in range(4):  # shrink a footprint that does not fit before giving up
            corners = _rect(p, axis, length, width)
            # Test the footprint against the occupancy grid inside its bounding box only.
            pix = occ_paint.px(corners)
            x0, y0 = np.maximum(pix.min(axis=0) >> _Painter.SHIFT, 0)
            x1, y1 = (pix.max(axis=0) >> _Painter.SHIFT) + 2
            roi = occ[y0:y1, x0:x1]
            mask = np.zeros_like(roi)
            cv2.fillPoly(mask, [pix - (np.array([x0, y0]) << _Painter.SHIFT)], 1, shift=_Painter.SHIFT)
            fits = mask.sum() > 0 and not (roi[mask > 0] != 0).any()
            if fits or min(length, width) < 7:
                break
            length, width = length * 0.7, width * 0.75
        if not fits:
            continue
        occ_poly(_rect(p, axis, length + rng.uniform(2, 5), width + rng.uniform(2, 5)), 3)
        height_m = float(rng.uniform(3, 15))
        buildings.append(Building(corners, height_m))

    painted: list[Building] = []
    for b in buildings:
        gone = changed(cap.buildings_removed if cap is not None else 0.0)  # demolished since the survey
        _paint_roof(_NULL if gone else paint, rng, b)
        if not gone:
            painted.append(b)
    if cap is not None and cap.buildings_added_per_km2 > 0:
        # Built since (or, seen from the flight day, demolished since): new buildings on free land.
        n_new = round(cap.buildings_added_per_km2 * (2 * config.half_extent_m / 1000.0) ** 2)
        dist = cv2.distanceTransform((occ == 0).astype(np.uint8), cv2.DIST_L2, 3)
        edge = round(10.0 / occ_gsd)  # not on the raster's rim
        dist[:edge], dist[-edge:], dist[:, :edge], dist[:, -edge:] = 0, 0, 0, 0
        free_r, free_c = np.nonzero(dist >= 3.5)  # the city is dense: infill, garages, extensions
        for idx in crng.permutation(len(free_r))[:n_new]:
            cn, ce = occ_raster.to_ned(free_c[idx], free_r[idx])
            p = np.array([float(cn), float(ce)])
            axis = index.dirs[index.nearest(p)]
            b = Building(_rect(p, axis, crng.uniform(5, 8), crng.uniform(4, 6)), float(crng.uniform(3, 9)))
            _paint_roof(paint, crng, b)
            painted.append(b)
    if cap is not None:
        buildings = painted

    # --- parked cars along kerbs (occlude the borders), some moving ones in lanes ---
    car_palette = [(40, 40, 40), (200, 200, 205), (30, 30, 160), (150, 60, 20), (120, 120, 120), (230, 230, 230),
                   (20, 90, 30), (0, 140, 200)]
    for s in streets:
        if s.width_m < 8:
            continue
        for side in (-1, 1):
            a = rng.uniform(0, 6)
            while a < s.length_m:
                length = rng.uniform(4.0, 4.9)
                if rng.random() < 0.35:
                    c = (np.array([s.north0_m, s.east0_m]) + (a + length / 2) * s.direction
                         + side * (s.width_m / 2 - 1.15) * s.normal)
                    if not on_other_carriageway(c[None, :], s, 3.0)[0]:
                        col = car_palette[rng.integers(len(car_palette))]
                        moved = changed(cap.cars_changed if cap is not None else 0.0)
                        _paint_car(_NULL if moved else paint, c, s.direction, length, _vary(rng, col, 0.05))
                        if moved and crng.random() < cap.car_replace:  # another car, elsewhere on the kerb
                            c2 = c + crng.uniform(-15.0, 15.0) * s.direction
                            if (0 < (c2 - [s.north0_m, s.east0_m]) @ s.direction < s.length_m
                                    and not on_other_carriageway(c2[None, :], s, 3.0)[0]):
                                col2 = car_palette[crng.integers(len(car_palette))]
                                _paint_car(paint, c2, s.direction, crng.uniform(4.0, 4.9), _vary(crng, col2, 0.05))
                a += length + rng.uniform(0.5, 12.0)
        for _ in range(int(s.length_m / 60)):
            a = rng.uniform(0, s.length_m)
            off = rng.choice([-1, 1]) * s.width_m / 4 * rng.uniform(0.6, 1.0)
            c = np.array([s.north0_m, s.east0_m]) + a * s.direction + off * s.normal
            if not on_other_carriageway(c[None, :], s, 1.0)[0]:
                col = car_palette[rng.integers(len(car_palette))]
                # Moving cars: never where they were on the other day.
                (_NULL if cap is not None else paint).poly(_rect(c, s.direction, rng.uniform(4.0, 4.9), 1.8),
                                                           _vary(rng, col, 0.05), CAR, 15)
            if cap is not None:
                c2 = (np.array([s.north0_m, s.east0_m]) + crng.uniform(0, s.length_m) * s.direction
                      + crng.choice([-1, 1]) * s.width_m / 4 * crng.uniform(0.6, 1.0) * s.normal)
                if not on_other_carriageway(c2[None, :], s, 1.0)[0]:
                    col2 = car_palette[crng.integers(len(car_palette))]
                    paint.poly(_rect(c2, s.direction, crng.uniform(4.0, 4.9), 1.8), _vary(crng, col2, 0.05), CAR, 15)

    # --- trees: along sidewalks (canopies overhang the kerbs) and in parks ---
    trees: list[tuple[np.ndarray, float, float]] = []
    for s in streets:
        spacing = rng.uniform(9, 18)
        for side in (-1, 1):
            if rng.random() < 0.35:
                continue
            for a in np.arange(rng.uniform(0, spacing), s.length_m, spacing):
                if rng.random() < 0.3:
                    continue
                offset_m = side * (s.width_m / 2 + s.sidewalk_m * 0.55)
                c = np.array([s.north0_m, s.east0_m]) + a * s.direction + offset_m * s.normal
                if on_other_carriageway(c[None, :], s, s.sidewalk_m + 1.0)[0]:
                    continue
                trees.append((c, rng.uniform(2.0, 4.5), rng.uniform(5, 11)))
    for k in park_blocks:
        rows, cols = np.nonzero(labels == k)
        for i in rng.integers(0, len(rows), size=max(4, len(rows) // 120)):
            n_, e_ = occ_raster.to_ned(cols[i] + rng.uniform(-0.5, 0.5), rows[i] + rng.uniform(-0.5, 0.5))
            trees.append((np.array([float(n_), float(e_)]), rng.uniform(2.5, 5.5), rng.uniform(6, 14)))
    for center, radius, top_m in trees:
        _paint_tree(paint, rng, center, radius, top_m, cap, crng)

    # --- texture, shadows ---
    if crng is None:
        _add_texture(rng, bgr, material)
    else:
        # The map's texture is its own draw; the flight day's stream advances as it does there, so
        # that the draws after it (the sun) are the flight day's.
        _add_texture(rng, bgr.copy(), material)
        _add_texture(crng, bgr, material)
    sun_el = config.sun_elevation_deg if config.sun_elevation_deg is not None else float(rng.uniform(35, 60))
    sun_az = config.sun_azimuth_deg if config.sun_azimuth_deg is not None else float(rng.uniform(0, 360))
    if cap is not None:
        sun_az, sun_el = sun_of_map(cap, sun_az, sun_el)
        _season_grass(bgr, material, cap)
    _apply_shadows(bgr, height_dm, gsd, sun_az, sun_el)
    if cap is not None:
        finish_map(bgr, height_dm, material, gsd, cap, crng, ROOF)

    world = World(
        config=config,
        raster=raster,
        ortho_bgr=bgr,
        height_dm=height_dm,
        material=material,
        streets=streets,
        intersections=intersections,
        buildings=buildings,
        sun_azimuth_deg=sun_az,
        sun_elevation_deg=sun_el,
    )
    world.generation_s = time.perf_counter() - t0
    return world


def _paint_tree(paint: _Painter, rng: np.random.Generator, center: np.ndarray, radius_m: float, top_m: float,
                cap: MapCapture | None = None, crng: np.random.Generator | None = None) -> None:
    """A canopy of a few overlapping lobes, dome-shaped in the height map.

    With a map capture the canopy is ``canopy_scale`` times the size, in the season's tone, and
    leaf-off lets the ground show through; the flight day's random draws are taken all the same."""
    gsd = paint.raster.gsd_m_px
    r_px = math.ceil((radius_m * 1.35) / gsd) + 2
    col, row = paint.raster.to_pixel(center[0], center[1])
    c0, r0 = round(float(col)), round(float(row))
    if not (r_px <= c0 < paint.raster.width_px - r_px and r_px <= r0 < paint.raster.height_px - r_px):
        return
    lobes = [(radius_m * rng.uniform(0.55, 0.85), rng.uniform(-0.45, 0.45, size=2) * radius_m)
             for _ in range(int(rng.integers(2, 5)))]
    tone = np.array(_vary(rng, (50, 95, 55), 0.15), dtype=np.float32)
    see_through = 0.0
    if cap is not None and crng is not None:
        scale = cap.canopy_scale * float(crng.uniform(0.92, 1.08)) if cap.canopy_scale != 1.0 else 1.0
        lobes = [(lr * scale, off * scale) for lr, off in lobes]
        r_px = math.ceil((radius_m * scale * 1.35) / gsd) + 2
        if not (r_px <= c0 < paint.raster.width_px - r_px and r_px <= r0 < paint.raster.height_px - r_px):
            return
        if cap.canopy_tone_bgr is not None:
            tone = np.array(_vary(crng, cap.canopy_tone_bgr, 0.15), dtype=np.float32)
        see_through = cap.canopy_see_through
    yy, xx = np.mgrid[-r_px : r_px + 1, -r_px : r_px + 1].astype(np.float32) * gsd
    dome = np.zeros_like(xx)
    for lr, off in lobes:
        d2 = ((xx - off[0]) ** 2 + (yy - off[1]) ** 2) / (lr * lr)
        dome = np.maximum(dome, np.sqrt(np.clip(1 - d2, 0, 1)))
    canopy = dome > 0
    h_dm = np.where(canopy, (top_m * (0.55 + 0.45 * dome)) * 10, 0).clip(0, 255).astype(np.uint8)
    sl = np.s_[r0 - r_px : r0 + r_px + 1, c0 - r_px : c0 + r_px + 1]
    np.maximum(paint.height[sl], h_dm, out=paint.height[sl])
    shade = (0.65 + 0.45 * dome)[..., None] * tone
    patch = paint.bgr[sl]
    if see_through > 0:  # bare branches: the ground below shows through, most at the crown's rim
        a = (see_through * (1.0 - 0.5 * dome))[..., None]
        shade = (1.0 - a) * shade + a * patch.astype(np.float32)
    patch[canopy] = np.clip(shade[canopy], 0, 255).astype(np.uint8)
    paint.material[sl][canopy] = TREE


def _paint_car(paint, c: np.ndarray, axis: np.ndarray, length_m: float, tone) -> None:
    paint.poly(_rect(c, axis, length_m, 1.8), tone, CAR, 15)
    paint.poly(_rect(c + 0.1 * length_m * axis, axis, length_m * 0.35, 1.5), (45, 45, 50))  # windscreen/roof band


_ROOF_PALETTE = [(120, 120, 125), (70, 80, 150), (95, 105, 120), (160, 160, 160), (60, 60, 70), (110, 130, 160)]


def _paint_roof(paint, rng: np.random.Generator, b: Building) -> None:
    """A gable or flat roof (with rooftop units) over the building's footprint."""
    tone = _vary(rng, _ROOF_PALETTE[rng.integers(len(_ROOF_PALETTE))], 0.1)
    h_dm = min(255, round(b.height_m * 10))
    paint.poly(b.corners_ne, tone, ROOF, h_dm)
    c = b.corners_ne.mean(axis=0)
    e1 = b.corners_ne[1] - b.corners_ne[0]
    e2 = b.corners_ne[3] - b.corners_ne[0]
    l1, l2 = np.linalg.norm(e1), np.linalg.norm(e2)
    if rng.random() < 0.5:  # gable roof: two halves shaded differently, a ridge line
        long_ax, short_ax = (e1 / l1, e2 / l2) if l1 >= l2 else (e2 / l2, e1 / l1)
        L, W = max(l1, l2), min(l1, l2)
        half = _rect(c + short_ax * W / 4, long_ax, L - 0.2, W / 2 - 0.1)
        shade = tuple(int(v * 0.82) for v in tone)
        paint.poly(half, shade)
        paint.poly(_rect(c, long_ax, L - 0.2, 0.3), tuple(min(255, int(v * 1.2)) for v in tone))
    else:  # flat roof: parapet, rooftop units
        inner = c + (b.corners_ne - c) * (1 - 0.6 / max(1.0, min(l1, l2) / 2))
        paint.poly(inner, tuple(int(v * 0.93) for v in tone))
        for _ in range(int(rng.integers(0, 4))):
            u = c + rng.uniform(-0.3, 0.3) * e1 + rng.uniform(-0.3, 0.3) * e2
            paint.poly(_rect(u, e1 / l1, rng.uniform(1, 3), rng.uniform(1, 2.5)),
                       _vary(rng, (170, 170, 175), 0.1), ROOF, min(255, h_dm + 12))


def _marking_tone(cap: MapCapture | None, crng: np.random.Generator | None, asphalt, base=(225, 228, 230)):
    """A road marking's paint: as new, or (a map capture's season) worn towards the asphalt."""
    if cap is None or crng is None or not cap.marking_worn_share or crng.random() >= cap.marking_worn_share:
        return base
    f = cap.marking_fade * float(crng.uniform(0.7, 1.0))
    return tuple(int((1 - f) * b + f * a) for b, a in zip(base, asphalt, strict=True))


def _season_grass(bgr: np.ndarray, material: np.ndarray, cap: MapCapture) -> None:
    """Grass and the greener ground in the season's tone (leaf-off: browner)."""
    if cap.grass_gain_bgr == (1.0, 1.0, 1.0):
        return
    g = bgr[..., 1].astype(np.float32)
    greenness = np.clip((g - 0.5 * (bgr[..., 0].astype(np.float32) + bgr[..., 2])) / 25.0, 0.0, 1.0)
    greenness[material == GRASS] = 1.0
    greenness[(material != GRASS) & (material != GROUND)] = 0.0
    for ch in range(3):
        gain = 1.0 + (cap.grass_gain_bgr[ch] - 1.0) * greenness
        bgr[..., ch] = np.clip(bgr[..., ch].astype(np.float32) * gain, 0, 255).astype(np.uint8)


def _add_texture(rng: np.random.Generator, bgr: np.ndarray, material: np.ndarray) -> None:
    """Grain whose strength depends on the material, plus mid-scale blotches everywhere."""
    sigma = _TEXTURE_SIGMA[material]
    grain = rng.standard_normal(material.shape, dtype=np.float32)
    grain = cv2.GaussianBlur(grain, (0, 0), 0.7) * 1.8
    mid = _low_freq_noise(rng, material.shape, 12) * 0.5
    delta = (grain + mid) * sigma
    del grain, mid, sigma
    for ch in range(3):
        plane = bgr[..., ch].astype(np.float32)
        plane += delta
        np.clip(plane, 0, 255, out=plane)
        bgr[..., ch] = plane.astype(np.uint8)


def _apply_shadows(
    bgr: np.ndarray, height_dm: np.ndarray, gsd: float, azimuth_deg: float, elevation_deg: float
) -> None:
    """Cast shadows of the height map away from the sun (computed at 0.4 m, softened, applied at full res)."""
    factor = max(1, round(0.4 / gsd))
    h, w = height_dm.shape
    small = cv2.resize(height_dm, (w // factor, h // factor), interpolation=cv2.INTER_AREA).astype(np.float32) / 10.0
    cell_m = gsd * factor
    tan_el = math.tan(math.radians(elevation_deg))
    az = math.radians(azimuth_deg)
    # Toward the sun, in raster (row, col) steps.
    d_row, d_col = -math.cos(az), math.sin(az)
    max_len_m = float(small.max()) / tan_el
    shadow = np.zeros_like(small, dtype=bool)
    steps = int(max_len_m / cell_m) + 1
    for k in range(1, steps + 1):
        dr, dc = round(k * d_row), round(k * d_col)
        rise = k * cell_m * tan_el
        shifted = np.zeros_like(small)
        src = small[max(0, dr) : small.shape[0] + min(0, dr), max(0, dc) : small.shape[1] + min(0, dc)]
        shifted[max(0, -dr) : small.shape[0] + min(0, -dr), max(0, -dc) : small.shape[1] + min(0, -dc)] = src
        shadow |= shifted - rise > small + 0.3
    soft = cv2.GaussianBlur(shadow.astype(np.float32), (0, 0), 0.8)
    soft = cv2.resize(soft, (w, h), interpolation=cv2.INTER_LINEAR)
    gain = 1.0 - 0.5 * soft
    for ch in range(3):
        bgr[..., ch] = (bgr[..., ch].astype(np.float32) * gain).astype(np.uint8)


# --------------------------------------------------------------------------------------------
# Cache: generation takes seconds; the arrays are large but cheap to save and load raw.


def default_cache_dir() -> Path:
    env = os.environ.get("STREETNAVD_CACHE")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "streetnavd"


def load_or_generate(config: WorldConfig = WorldConfig(), cache_dir: Path | None = None,
                     capture: MapCapture | None = None) -> World:
    """Generate the world (or, with ``capture``, a map survey of it), or load it from the cache
    (keyed by every config and capture field and the format)."""
    import pickle

    cache_dir = default_cache_dir() if cache_dir is None else cache_dir
    key = config.cache_key()
    if capture is not None:
        blob = json.dumps(capture.tag(), sort_keys=True).encode()
        key += "-map-" + hashlib.sha256(blob).hexdigest()[:12]
    path = cache_dir / f"world-{key}.npz"
    meta_path = path.with_suffix(".pkl")
    if path.exists() and meta_path.exists():
        try:
            t0 = time.perf_counter()
            arrays = np.load(path)
            with meta_path.open("rb") as fh:
                meta = pickle.load(fh)  # our own cache file, written below
            world = World(
                config=config,
                ortho_bgr=arrays["ortho_bgr"],
                height_dm=arrays["height_dm"],
                material=arrays["material"],
                **meta,
            )
            world.generation_s = time.perf_counter() - t0
            return world
        except (OSError, ValueError, KeyError, pickle.UnpicklingError, EOFError, TypeError):
            pass  # a damaged cache entry is regenerated
    world = generate_world(config, capture)
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + f".{os.getpid()}.tmp.npz")
        np.savez(tmp, ortho_bgr=world.ortho_bgr, height_dm=world.height_dm, material=world.material)
        meta = {
            "raster": world.raster,
            "streets": world.streets,
            "intersections": world.intersections,
            "buildings": world.buildings,
            "sun_azimuth_deg": world.sun_azimuth_deg,
            "sun_elevation_deg": world.sun_elevation_deg,
        }
        tmp_meta = meta_path.with_name(meta_path.name + f".{os.getpid()}.tmp")
        with tmp_meta.open("wb") as fh:
            pickle.dump(meta, fh)
        os.replace(tmp_meta, meta_path)
        os.replace(tmp, path)
    except OSError:
        pass  # caching is an optimisation; a read-only home is fine
    return world
