"""Finding landmark points (pure computation): better points near a bad one, and points along a path.

With a street map (:func:`pick_mapped_junctions`) the junctions near the path are known and each is
rated fully (:func:`score_point`, about a second each, most of it the template's border model)
with its streets' known widths. From the imagery alone, :func:`pick_along_path` takes the maxima of
a junction map (:mod:`.junction_map`: two street directions' kerb-pair responses both high), moves
each onto the centre lines of the streets measured there
(:func:`~streetnavd.planning.scoring.street_evidence`) and rates the best fully; it finds fewer
junctions than a street map gives (on the simulated city's test route one good one of three), so
give a street map when there is one. :func:`suggest_nearby` rates a grid around the point.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from streetnavd.core.raster import GeoRaster, crop_north_up
from streetnavd.planning.junction_map import EDGE_M, junction_map, junction_peaks
from streetnavd.planning.scoring import (
    GOOD_SCORE,
    LandmarkScore,
    ScoreConfig,
    quick_score,
    score_point,
    street_evidence,
)
from streetnavd.planning.street_map import MapJunction

ProgressFn = Callable[[str, int, int], None]
DEFAULT_CONFIG = ScoreConfig()


def _no_progress(_stage: str, _done: int, _total: int) -> None:
    return None


def required_margin_m(config: ScoreConfig) -> float:
    """Ground a candidate needs around it inside the orthophoto (template, search area, width profile)."""
    return max(config.template_px * config.template_gsd_m_px / 2 + config.search_radius_m,
               config.width_profile_m / 2) + 1.0


def _best_apart(points: np.ndarray, values: np.ndarray, min_apart_m: float, limit: int) -> list[int]:
    """Indices of the highest values, greedily, no two closer than ``min_apart_m``."""
    chosen: list[int] = []
    for i in np.argsort(-values, kind="stable"):
        if len(chosen) >= limit:
            break
        if all(np.hypot(*(points[i] - points[j])) >= min_apart_m for j in chosen):
            chosen.append(int(i))
    return chosen


def junction_candidates(gray: np.ndarray, raster: GeoRaster, centre_ne: tuple[float, float], size_m: float,
                        config: ScoreConfig, progress: ProgressFn = _no_progress, gsd_m_px: float = 0.4,
                        min_apart_m: float = 6.0, limit: int = 150,
                        keep: Callable[[float, float], bool] = lambda _n, _e: True) -> list[tuple[float, float]]:
    """Junction candidates in a square of ``size_m`` around ``centre_ne``, strongest first.

    Local maxima of the junction map (:mod:`.junction_map`, at ``gsd_m_px``), each moved onto the
    centre lines of the streets measured there (:func:`street_evidence`).
    """
    size_px = max(16, round((size_m + 2 * EDGE_M) / gsd_m_px))
    patch = crop_north_up(gray, raster, centre_ne[0], centre_ne[1], size_px, gsd_m_px)
    progress("junction map", 0, 1)
    peaks = junction_peaks(junction_map(patch, gsd_m_px), gsd_m_px, min_apart_m, limit)
    progress("junction map", 1, 1)
    c0 = (size_px - 1) / 2.0
    margin = required_margin_m(config)
    out: list[tuple[float, float]] = []
    for k, (col, row, _v) in enumerate(peaks):
        n, e = centre_ne[0] - (row - c0) * gsd_m_px, centre_ne[1] + (col - c0) * gsd_m_px
        if not raster.contains(n, e, margin) or not keep(n, e):
            continue
        ev = street_evidence(gray, raster, n, e, config)
        if ev.confident_streets and raster.contains(ev.north_m, ev.east_m, margin) and \
                math.hypot(ev.north_m - n, ev.east_m - e) <= 6.0:
            n, e = ev.north_m, ev.east_m
        if all(math.hypot(n - a, e - b) >= min_apart_m / 2 for a, b in out):
            out.append((n, e))
        progress("junction candidates", k + 1, len(peaks))
    return out


def _full_scores(gray: np.ndarray, raster: GeoRaster, points: list[tuple[float, float]], config: ScoreConfig,
                 known_width_m: float | None, progress: ProgressFn) -> list[LandmarkScore]:
    out = []
    for k, (n, e) in enumerate(points):
        out.append(score_point(gray, raster, n, e, known_width_m, config))
        progress("full scores", k + 1, len(points))
    return out


def suggest_nearby(gray: np.ndarray, raster: GeoRaster, north_m: float, east_m: float,
                   known_width_m: float | None = None, config: ScoreConfig = DEFAULT_CONFIG,
                   radius_m: float = 20.0, step_m: float = 4.0, count: int = 3, full_limit: int = 10,
                   progress: ProgressFn = _no_progress,
                   junctions: Sequence[MapJunction] = ()) -> list[LandmarkScore]:
    """Good landmark points within ``radius_m`` of a requested one, best first (ties: nearer first).

    A grid of points passing the cheap correlation score is rated fully (the best ``full_limit`` by
    that score, ``step_m`` apart), and so are the street map's junctions within the radius (with
    their streets' known widths) when ``junctions`` are given.
    """
    margin = required_margin_m(config)
    offs = np.arange(-radius_m, radius_m + 1e-9, step_m)
    grid = np.array([(north_m + dn, east_m + de) for dn in offs for de in offs
                     if 0 < math.hypot(dn, de) <= radius_m and raster.contains(north_m + dn, east_m + de, margin)])
    scores: list[LandmarkScore] = []
    if grid.size:
        quick = np.array([quick_score(gray, raster, float(n), float(e), config) for n, e in grid])
        progress("quick scores", len(grid), len(grid))
        ok = np.flatnonzero(quick >= GOOD_SCORE)
        picked = [tuple(grid[ok[i]]) for i in _best_apart(grid[ok], quick[ok], step_m, full_limit)]
        scores = _full_scores(gray, raster, [(float(n), float(e)) for n, e in picked], config, known_width_m,
                              progress)
    for j in junctions:
        if math.hypot(j.north_m - north_m, j.east_m - east_m) <= radius_m and raster.contains(j.north_m, j.east_m,
                                                                                             margin):
            scores.extend(score_point(gray, raster, j.north_m, j.east_m, w, config, width_source="map")
                          for w in sorted(set(j.street_widths_m)))
    good = [s for s in scores if s.good]
    good.sort(key=lambda s: (-round(s.total, 2), math.hypot(s.north_m - north_m, s.east_m - east_m)))
    out: list[LandmarkScore] = []
    for s in good:
        if all(math.hypot(s.north_m - o.north_m, s.east_m - o.east_m) >= step_m for o in out):
            out.append(s)
    return out[:count]


@dataclass(frozen=True)
class PathPosition:
    along_m: float  # from the path's start
    offset_m: float  # distance from the path


def locate_on_path(path_ne: Sequence[tuple[float, float]], north_m: float, east_m: float) -> PathPosition:
    """Nearest point of a polyline: distance along it and distance from it."""
    p = np.array([north_m, east_m])
    best = PathPosition(0.0, float("inf"))
    along0 = 0.0
    for a, b in itertools.pairwise(path_ne):
        a_, b_ = np.asarray(a, float), np.asarray(b, float)
        seg = b_ - a_
        length = float(np.hypot(*seg))
        t = 0.0 if length == 0 else float(np.clip((p - a_) @ seg / length**2, 0.0, 1.0))
        d = float(np.hypot(*(a_ + t * seg - p)))
        if d < best.offset_m:
            best = PathPosition(along0 + t * length, d)
        along0 += length
    return best


def pick_along_path(gray: np.ndarray, raster: GeoRaster, path_ne: Sequence[tuple[float, float]],
                    config: ScoreConfig = DEFAULT_CONFIG, corridor_m: float = 20.0,
                    spacing_m: float = 40.0, count: int | None = None, full_limit: int | None = None,
                    progress: ProgressFn = _no_progress) -> tuple[list[LandmarkScore], int]:
    """Good landmark points within ``corridor_m`` of a path, ``spacing_m`` apart (from each other and
    from the path's start), in path order; at most ``count``. Returns them and the number of candidates rated."""
    if len(path_ne) < 2:
        raise ValueError("a path needs at least two points")
    pts = np.asarray(path_ne, float)
    lo, hi = pts.min(axis=0) - corridor_m, pts.max(axis=0) + corridor_m
    if full_limit is None:
        full_limit = 24 if count is None else max(8, 4 * count)
    centre = (float(lo[0] + hi[0]) / 2, float(lo[1] + hi[1]) / 2)

    def in_corridor(n: float, e: float) -> bool:
        return locate_on_path(path_ne, n, e).offset_m <= corridor_m and \
            math.hypot(n - pts[0][0], e - pts[0][1]) >= spacing_m

    found = junction_candidates(gray, raster, centre, float(max(hi - lo)), config, progress, keep=in_corridor)
    cands = [p for p in found if in_corridor(*p)][:full_limit]
    scores = [s for s in _full_scores(gray, raster, cands, config, None, progress) if s.good]
    chosen = _choose_spaced(scores, pts[0], spacing_m, count, path_ne)
    chosen.sort(key=lambda s: locate_on_path(path_ne, s.north_m, s.east_m).along_m)
    return chosen, len(cands)


def _choose_spaced(scores: list[LandmarkScore], start_ne: np.ndarray, spacing_m: float,
                   count: int | None, path_ne: Sequence[tuple[float, float]] | None = None) -> list[LandmarkScore]:
    """The best-rated points ``spacing_m`` apart; with ``count`` and ``path_ne``, spread along the
    path first: the path is cut into ``count`` equal stretches and each gets its best point (VO
    drifts with the distance flown since the last fix, so the longest stretch without a landmark
    matters more than a slightly better rating), the slots left go to the best of the rest."""
    def apart(s: LandmarkScore, chosen: list[LandmarkScore]) -> bool:
        return (math.hypot(s.north_m - start_ne[0], s.east_m - start_ne[1]) >= spacing_m
                and all(math.hypot(s.north_m - c.north_m, s.east_m - c.east_m) >= spacing_m for c in chosen))

    ranked = sorted(scores, key=lambda s: -s.total)
    chosen: list[LandmarkScore] = []
    if count and path_ne is not None and len(path_ne) >= 2:
        length = sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(path_ne))
        along = {id(s): locate_on_path(path_ne, s.north_m, s.east_m).along_m for s in ranked}
        for k in range(count):
            lo, hi = k * length / count, (k + 1) * length / count
            for s in ranked:
                if lo <= along[id(s)] <= hi and not any(s is c for c in chosen) and apart(s, chosen):
                    chosen.append(s)
                    break
    for s in ranked:
        if count is not None and len(chosen) >= count:
            break
        if not any(s is c for c in chosen) and apart(s, chosen):
            chosen.append(s)
    return chosen


def pick_mapped_junctions(gray: np.ndarray, raster: GeoRaster, path_ne: Sequence[tuple[float, float]],
                          junctions: Sequence[MapJunction], config: ScoreConfig = DEFAULT_CONFIG,
                          corridor_m: float = 20.0, spacing_m: float = 40.0, count: int | None = None,
                          progress: ProgressFn = _no_progress) -> tuple[list[LandmarkScore], int]:
    """Like :func:`pick_along_path`, with the junctions and street widths taken from a street map:
    each junction near the path is rated with each of its streets' known widths (the best counts)."""
    pts = np.asarray(path_ne, float)
    margin = required_margin_m(config)
    near = [j for j in junctions if locate_on_path(path_ne, j.north_m, j.east_m).offset_m <= corridor_m
            and raster.contains(j.north_m, j.east_m, margin)
            and math.hypot(j.north_m - pts[0][0], j.east_m - pts[0][1]) >= spacing_m]
    scores = []
    for k, j in enumerate(near):
        best = None
        for width in sorted(set(j.street_widths_m)):
            s = score_point(gray, raster, j.north_m, j.east_m, width, config, width_source="map")
            if best is None or s.total > best.total:
                best = s
        if best is not None and best.good:
            scores.append(best)
        progress("junctions rated", k + 1, len(near))
    chosen = _choose_spaced(scores, pts[0], spacing_m, count, path_ne)
    chosen.sort(key=lambda s: locate_on_path(path_ne, s.north_m, s.east_m).along_m)
    return chosen, len(near)
