"""The picture ``landmark make`` writes for a person to check: orthophoto, path, waypoints, template
boxes coloured by score, suggested points."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from streetnavd.core.raster import GeoRaster
from streetnavd.planning.scoring import LandmarkScore

GOOD_BGR, BAD_BGR, ROUTE_BGR, PATH_BGR, SUGGEST_BGR = (60, 200, 60), (40, 40, 230), (0, 0, 255), (255, 200, 0), \
    (0, 220, 255)


@dataclass(frozen=True)
class PreviewItem:
    name: str
    score: LandmarkScore
    template_m: float
    suggestions: tuple[LandmarkScore, ...] = ()


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.5) -> None:
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)


def planning_preview(gray: np.ndarray, raster: GeoRaster, items: Sequence[PreviewItem],
                     start_ne: tuple[float, float], path_ne: Sequence[tuple[float, float]] = (),
                     max_side_px: int = 1600, margin_m: float = 40.0) -> np.ndarray:
    """BGR picture of the mission area (the waypoints' bounding box plus ``margin_m``)."""
    pts = [start_ne, *((it.score.north_m, it.score.east_m) for it in items), *path_ne]
    ns, es = [p[0] for p in pts], [p[1] for p in pts]
    c0, r0 = raster.to_pixel(max(ns) + margin_m, min(es) - margin_m)
    c1, r1 = raster.to_pixel(min(ns) - margin_m, max(es) + margin_m)
    c0, r0 = max(0, int(c0)), max(0, int(r0))
    c1, r1 = min(raster.width_px, int(c1) + 1), min(raster.height_px, int(r1) + 1)
    crop = gray[r0:r1, c0:c1]
    factor = max(1.0, max(crop.shape) / max_side_px)
    img = cv2.resize(crop, (max(1, round(crop.shape[1] / factor)), max(1, round(crop.shape[0] / factor))),
                     interpolation=cv2.INTER_AREA)
    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    gsd = raster.gsd_m_px * factor

    def px(n: float, e: float) -> tuple[int, int]:
        c, r = raster.to_pixel(n, e)
        return round((float(c) - c0) / factor), round((float(r) - r0) / factor)

    if len(path_ne) > 1:
        cv2.polylines(img, [np.array([px(*p) for p in path_ne], np.int32)], False, PATH_BGR, 1, cv2.LINE_AA)
    route = [px(*start_ne), *(px(it.score.north_m, it.score.east_m) for it in items)]
    cv2.polylines(img, [np.array(route, np.int32)], False, ROUTE_BGR, 2, cv2.LINE_AA)
    cv2.circle(img, route[0], 7, (255, 255, 255), 2, cv2.LINE_AA)
    _text(img, "start", (route[0][0] + 9, route[0][1] + 4))
    for it, p in zip(items, route[1:], strict=True):
        half = max(2, round(it.template_m / 2 / gsd))
        colour = GOOD_BGR if it.score.good else BAD_BGR
        cv2.rectangle(img, (p[0] - half, p[1] - half), (p[0] + half, p[1] + half), colour, 2)
        if math.isfinite(it.score.street_angle_rad):  # the landmark street's direction
            d = np.array([math.cos(it.score.street_angle_rad), math.sin(it.score.street_angle_rad)]) * half
            cv2.line(img, (round(p[0] - d[0]), round(p[1] - d[1])), (round(p[0] + d[0]), round(p[1] + d[1])),
                     colour, 1, cv2.LINE_AA)
        for s in it.suggestions:
            q = px(s.north_m, s.east_m)
            cv2.drawMarker(img, q, SUGGEST_BGR, cv2.MARKER_CROSS, 12, 2)
            _text(img, f"{s.total:.2f}", (q[0] + 6, q[1] + 14), 0.4)
        _text(img, f"{it.name} {it.score.total:.2f}", (p[0] + half + 4, p[1] - half + 12))
    bar_m = 50 if img.shape[1] * gsd < 400 else 100
    x0, y0 = 20, img.shape[0] - 20
    cv2.line(img, (x0, y0), (x0 + round(bar_m / gsd), y0), (255, 255, 255), 3)
    _text(img, f"{bar_m} m", (x0, y0 - 8))
    _text(img, "N^", (img.shape[1] - 40, 25), 0.7)
    return img
