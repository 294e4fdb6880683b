"""Where two streets cross, from the imagery alone (pure computation on a north-up grey patch).

A street is a darker band between two kerb steps. For each direction (every 5 deg) the patch is
rotated so that the direction is horizontal, smoothed along it over ``along_m`` on one side of each
pixel (then the other: at a junction the kerbs stop on one side for the cross street), and the
street response of a pixel is, over the widths tried, the weaker of the two kerb steps at +-width/2
across it (bright-to-dark then dark-to-bright, 1 m steps). A junction is where the responses of two
directions at least ``min_angle_deg`` apart are both high: the junction map is, per pixel, the
larger over direction pairs of the smaller of the two responses. Its local maxima are candidates.
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def street_response(gray: np.ndarray, gsd_m_px: float, angle_deg: float, along_m: float = 10.0,
                    step_m: float = 1.0, widths_m: np.ndarray | None = None) -> np.ndarray:
    """Street centre-line response (DN) for streets running at image angle ``angle_deg``."""
    widths = np.arange(5.0, 24.0, 1.0) if widths_m is None else widths_m
    h, w = gray.shape
    diag = math.ceil(math.hypot(h, w)) + 2
    # Rotating the image by -angle about its centre makes that direction the x axis.
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), angle_deg, 1.0)
    m[:, 2] += [(diag - w) / 2.0, (diag - h) / 2.0]
    rot = cv2.warpAffine(gray.astype(np.float32), m, (diag, diag), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REFLECT)
    n_along = max(1, round(along_m / gsd_m_px))
    n_step = max(1, round(step_m / gsd_m_px))
    box = np.ones((1, n_along), np.float32) / n_along
    col = np.ones((n_step, 1), np.float32) / n_step
    best = np.zeros_like(rot)
    for anchor in ((0, 0), (n_along - 1, 0)):  # ahead of the pixel, behind it
        sm = cv2.filter2D(rot, -1, box, anchor=anchor, borderType=cv2.BORDER_REFLECT)
        below = cv2.filter2D(sm, -1, col, anchor=(0, 0), borderType=cv2.BORDER_REFLECT)
        above = cv2.filter2D(sm, -1, col, anchor=(0, n_step - 1), borderType=cv2.BORDER_REFLECT)
        step = below - np.roll(above, 1, axis=0)  # > 0: brighter further down (larger y)
        for width in widths:
            k = round(width / 2 / gsd_m_px)
            resp = np.minimum(-np.roll(step, k, axis=0), np.roll(step, -k, axis=0))
            np.maximum(best, resp, out=best)
    back = cv2.warpAffine(best, cv2.invertAffineTransform(m), (w, h), flags=cv2.INTER_LINEAR)
    return np.maximum(back, 0.0)


#: Ground near a patch's edge where the rotations see mirrored streets (along_m + half the widest street).
EDGE_M = 22.0


def junction_map(gray: np.ndarray, gsd_m_px: float, angle_step_deg: float = 5.0,
                 min_angle_deg: float = 35.0, edge_m: float = EDGE_M) -> np.ndarray:
    """Per pixel: the best pair of street directions' weaker response (DN); 0 within ``edge_m`` of the edge."""
    angles = np.arange(0.0, 180.0, angle_step_deg)
    resp = np.stack([street_response(gray, gsd_m_px, a) for a in angles])
    out = np.zeros(gray.shape, np.float32)
    for i, a in enumerate(angles):
        d = np.abs(angles - a) % 180.0
        d = np.minimum(d, 180.0 - d)
        np.maximum(out, np.minimum(resp[i], resp[d >= min_angle_deg].max(axis=0)), out=out)
    k = round(edge_m / gsd_m_px)
    out[:k], out[-k:], out[:, :k], out[:, -k:] = 0.0, 0.0, 0.0, 0.0
    return out


def junction_peaks(jmap: np.ndarray, gsd_m_px: float, min_apart_m: float = 8.0,
                   limit: int = 30) -> list[tuple[float, float, float]]:
    """(col, row, value) of the strongest local maxima of a junction map, ``min_apart_m`` apart."""
    sm = cv2.GaussianBlur(jmap, (0, 0), max(0.5, 0.8 / gsd_m_px))
    k = max(3, round(min_apart_m / gsd_m_px) | 1)
    is_max = (sm >= cv2.dilate(sm, np.ones((k, k), np.uint8))) & (sm > 0)
    rows, cols = np.nonzero(is_max)
    order = np.argsort(-sm[rows, cols])[:limit]
    return [(float(cols[i]), float(rows[i]), float(sm[rows[i], cols[i]])) for i in order]
