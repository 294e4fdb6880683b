"""Pictures for people: the world with a mission drawn on it, and contact sheets of frames."""

from __future__ import annotations

import math

import cv2
import numpy as np

from streetnavd.core.mission import Mission
from streetnavd.sim.city import World


def world_preview(world: World, mission: Mission | None = None, max_side_px: int = 1600,
                  track_ne: np.ndarray | None = None) -> np.ndarray:
    """Downscaled colour orthophoto with the path, waypoints and template boxes."""
    h, w = world.ortho_bgr.shape[:2]
    factor = max(1, math.ceil(max(h, w) / max_side_px))
    img = cv2.resize(world.ortho_bgr, (w // factor, h // factor), interpolation=cv2.INTER_AREA)
    gsd = world.raster.gsd_m_px * factor

    def px(n: float, e: float) -> tuple[int, int]:
        c, r = world.raster.to_pixel(n, e)
        return round(float(c) / factor), round(float(r) / factor)

    if track_ne is not None and len(track_ne) > 1:
        pts = np.array([px(n, e) for n, e in track_ne], dtype=np.int32)
        cv2.polylines(img, [pts], False, (255, 255, 0), 1, cv2.LINE_AA)
    if mission is not None:
        start = px(mission.start_north_m, mission.start_east_m)
        pts = [start, *(px(wp.north_m, wp.east_m) for wp in mission.waypoints)]
        cv2.polylines(img, [np.array(pts, np.int32)], False, (0, 0, 255), 2, cv2.LINE_AA)
        cv2.circle(img, pts[0], 6, (255, 255, 255), 2, cv2.LINE_AA)
        for wp, p in zip(mission.waypoints, pts[1:], strict=True):
            if wp.landmark is not None:
                sw, sh = wp.landmark.size_m
                half = (round(sw / 2 / gsd), round(sh / 2 / gsd))
                cv2.rectangle(img, (p[0] - half[0], p[1] - half[1]), (p[0] + half[0], p[1] + half[1]),
                              (0, 255, 255), 2)
            cv2.circle(img, p, 3, (0, 0, 255), -1, cv2.LINE_AA)
            cv2.putText(img, wp.name, (p[0] + 8, p[1] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(img, wp.name, (p[0] + 8, p[1] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1,
                        cv2.LINE_AA)
    scale_m = 100
    x0, y0 = 20, img.shape[0] - 20
    cv2.line(img, (x0, y0), (x0 + round(scale_m / gsd), y0), (255, 255, 255), 3)
    cv2.putText(img, f"{scale_m} m", (x0, y0 - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
    cv2.putText(img, "N^", (img.shape[1] - 50, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
    return img


def contact_sheet(frames: list[np.ndarray], labels: list[str], columns: int = 4, tile_px: int = 240) -> np.ndarray:
    """Frames side by side with a caption each."""
    if not frames:
        raise ValueError("no frames for the contact sheet")
    rows = math.ceil(len(frames) / columns)
    sheet = np.full((rows * (tile_px + 22), columns * tile_px, 3), 30, np.uint8)
    for i, (f, label) in enumerate(zip(frames, labels, strict=True)):
        tile = cv2.resize(f, (tile_px, round(tile_px * f.shape[0] / f.shape[1])), interpolation=cv2.INTER_AREA)
        tile = tile[:tile_px]
        if tile.ndim == 2:
            tile = cv2.cvtColor(tile, cv2.COLOR_GRAY2BGR)
        r, c = divmod(i, columns)
        y, x = r * (tile_px + 22), c * tile_px
        sheet[y : y + tile.shape[0], x : x + tile_px] = tile
        cv2.putText(sheet, label, (x + 4, y + tile_px + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (230, 230, 230), 1,
                    cv2.LINE_AA)
    return sheet
