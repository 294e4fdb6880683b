"""Camera geometry shared by the VO and the landmark matcher: levelling and ground offsets.

A *level* view is the image a camera at the same place and yaw would take with zero roll and
pitch. Over flat ground it has one scale everywhere (``height / f`` metres per pixel) and its
principal point is the nadir, so the vehicle position is read off it without tilt corrections.
The real frame maps to it by the pure-rotation homography ``K R_level_from_cam K^-1``; the yaw
cancels out (see :func:`level_from_cam`).

Level image axes (FORMATS.md section 1): u grows toward the right wing, v toward the tail. A
ground offset of ``forward_m`` ahead and ``right_m`` to the right of the nadir appears at
``u = cx + f right / h``, ``v = cy - f forward / h``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from streetnavd.core.geometry import R_BODY_FROM_CAM, CameraModel, rotation_2d, rotation_ned_from_body

__all__ = ["body_level_offset", "frame_footprint_mask", "frame_polygon", "level_from_cam", "levelling_homography",
           "ned_offset", "points_in_convex_polygon", "require_grey_frame", "rotation_2d"]

#: Dimensions of a grey image (rows, columns: one channel).
GREY_NDIM = 2

#: Sub-pixel bits of the polygon vertices given to OpenCV's fill and line drawing (1/16 px).
_DRAW_SHIFT_BITS = 4


def require_grey_frame(image: np.ndarray, camera: CameraModel) -> None:
    """Raise ValueError unless ``image`` is a uint8 grey frame of the camera's size."""
    cam = camera
    if image.ndim != GREY_NDIM or image.shape != (cam.height_px, cam.width_px) or image.dtype != np.uint8:
        raise ValueError(f"expected a {cam.width_px}x{cam.height_px} uint8 grey frame, got {image.shape} "
                         f"{image.dtype}")


class FrameUndistorter:
    """The frame as a pinhole camera would have seen it (the camera's own K), for the steps that
    work on pixels (borders, correlation, the street heading); VO undistorts its points instead.
    The identity for a camera without distortion."""

    def __init__(self, camera: CameraModel):
        self._maps = None
        if camera.has_distortion:
            k = camera.k_matrix
            self._maps = cv2.initUndistortRectifyMap(k, np.asarray(camera.dist, dtype=np.float64), None, k,
                                                     (camera.width_px, camera.height_px), cv2.CV_16SC2)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        if self._maps is None:
            return image
        return cv2.remap(image, self._maps[0], self._maps[1], cv2.INTER_LINEAR)


def level_from_cam(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """Rotation taking camera-frame vectors to the level camera's frame (same yaw, no roll/pitch).

    R_ned_from_cam = Rz(yaw) Ry(pitch) Rx(roll) R_body_from_cam and R_ned_from_level = Rz(yaw)
    R_body_from_cam, so R_level_from_cam = R_body_from_cam^T Ry(pitch) Rx(roll) R_body_from_cam.
    """
    return R_BODY_FROM_CAM.T @ rotation_ned_from_body(roll_rad, pitch_rad, 0.0) @ R_BODY_FROM_CAM


def levelling_homography(camera: CameraModel, roll_rad: float, pitch_rad: float) -> np.ndarray:
    """3x3 homography from (undistorted) frame pixels to level-view pixels."""
    k = camera.k_matrix
    return k @ level_from_cam(roll_rad, pitch_rad) @ np.linalg.inv(k)


def body_level_offset(d_north_m: float, d_east_m: float, yaw_rad: float) -> tuple[float, float]:
    """A horizontal NED offset as (forward_m, right_m) in the yaw-only (level) body frame."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * d_north_m + s * d_east_m, -s * d_north_m + c * d_east_m


def ned_offset(forward_m: float, right_m: float, yaw_rad: float) -> tuple[float, float]:
    """Inverse of :func:`body_level_offset`: (d_north_m, d_east_m)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * forward_m - s * right_m, s * forward_m + c * right_m


def frame_polygon(camera: CameraModel, h: np.ndarray, inset_px: float = 0.0) -> np.ndarray:
    """The frame's outline (4 corners, optionally inset) mapped by homography ``h``; (4, 2)."""
    w, hh = camera.width_px, camera.height_px
    i = inset_px
    corners = np.array([[i, i, 1.0], [w - 1 - i, i, 1.0], [w - 1 - i, hh - 1 - i, 1.0], [i, hh - 1 - i, 1.0]])
    m = corners @ h.T
    return m[:, :2] / m[:, 2:3]


def frame_footprint_mask(shape: tuple[int, int], polygon: np.ndarray, edge_px: int,
                         origin_px: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """uint8 mask (255 = usable) of an image of ``shape`` whose pixel (0, 0) is ``origin_px`` of the
    level view: inside the frame's outline ``polygon`` (level-view px, from :func:`frame_polygon`),
    less a line ``edge_px`` wide along it (a warped frame's border is itself an edge, and Canny and
    Hough would take it for a kerb)."""
    mask = np.zeros(shape, np.uint8)
    scale = float(1 << _DRAW_SHIFT_BITS)
    poly = np.round((polygon - [origin_px[0], origin_px[1]]) * scale).astype(np.int32)
    cv2.fillConvexPoly(mask, poly, 255, cv2.LINE_8, _DRAW_SHIFT_BITS)
    cv2.polylines(mask, [poly], True, 0, edge_px, cv2.LINE_8, _DRAW_SHIFT_BITS)
    return mask


def points_in_convex_polygon(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Boolean mask of points (N, 2) inside a convex polygon (M, 2) given in either winding order."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    poly = np.asarray(polygon, dtype=np.float64)
    edges = np.roll(poly, -1, axis=0) - poly
    rel = p[:, None, :] - poly[None, :, :]
    cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]
    return (cross >= 0).all(axis=1) | (cross <= 0).all(axis=1)
