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

import functools
import math

import cv2
import numpy as np

from streetnavd.core.geometry import R_BODY_FROM_CAM, CameraModel, rotation_2d, rotation_ned_from_body

__all__ = ["LevelView", "body_level_offset", "frame_footprint_mask", "frame_polygon", "level_from_cam",
           "levelling_homography", "ned_offset", "points_in_convex_polygon", "require_grey_frame", "rotation_2d"]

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


@functools.lru_cache(maxsize=8)
def _lens_r2_max(camera: CameraModel) -> float:
    """The squared normalized radius of the frame's farthest corner, undistorted."""
    w1, h1 = camera.width_px - 1.0, camera.height_px - 1.0
    xy = camera.normalized_from_pixels(np.array([[0.0, 0.0], [w1, 0.0], [0.0, h1], [w1, h1]]))
    return float(np.max(np.sum(xy * xy, axis=1)))


class LevelView:
    """One frame's way into the level view, and into any view made from it by a homography, in a
    single resampling, the lens and a rolling shutter included.

    ``warp(image, h_out_from_level, size)`` samples the *raw* frame where output pixel o looks:
    level-view pixel q = h_out_from_level^-1 o, its ray K^-1 q in the level camera, turned into the
    camera of the row that saw it, projected through the lens. A pinhole camera with a global
    shutter (or without the body rates) is ``warpPerspective`` with ``h_out_from_level @ h_lvl``, the
    very call the matcher made before; otherwise a ``remap`` with per-pixel sources, so the frame
    is interpolated once (undistorting first and levelling after interpolated twice, and took every
    row at the centre row's attitude). The sources come from one map per frame, computed when
    first needed (:meth:`frame_map`: where each pixel of the centre row's pinhole view lies in the
    raw frame); a warp then is that map warped by ``h_out_from_level @ h_lvl`` (OpenCV, 1/32 px
    weights on a smooth map: under 0.02 px) and one ``remap`` of the frame.

    Rolling shutter: row v was exposed dt = ``camera.row_time_offsets_s(v)`` after the frame's time
    (the centre row's), when the camera had turned by theta = w_cam dt (the body rates held over the
    readout, as VO's model: R_ned_from_cam(dt) = R_ned_from_cam exp([theta]x)), so a level ray r
    was seen in that row's camera as exp(-[theta]x) L^T r (second order in theta). The row is that
    of the ray's pixel; one fixed-point step (the row from the centre-row projection, then again)
    leaves under 0.01 px at 60 deg/s. The camera's own motion during the readout (0.1 m at the top
    and bottom rows at 10 m/s and 20 ms, nothing at the centre row) is not modelled.
    """

    #: Fixed-point steps of the row each level ray was seen in (see the class docstring).
    ROW_ITERATIONS = 2
    #: A ray this close to the image plane (or behind it) sees nothing of the frame.
    MIN_RAY_DEPTH = 1e-6
    #: The radius (times the frame corners') beyond which the lens's radial factor is held.
    LENS_RADIUS_MARGIN = 1.1
    #: Spacing (output px) of the exactly computed sources; bilinear in between.
    GRID_STEP_PX = 4
    #: The frame map's margin around the pinhole view (share of its larger side, and px): wide
    #: enough that its edge lies outside the raw frame (a barrel lens sees past the pinhole's edge).
    MAP_MARGIN_SHARE = 0.1
    MAP_MARGIN_MIN_PX = 4
    MAP_MARGIN_TRIES = 3

    def __init__(self, camera: CameraModel, roll_rad: float, pitch_rad: float,
                 body_rates_rad_s: tuple[float, float, float] | None = None):
        self.camera = camera
        self.h_lvl = levelling_homography(camera, roll_rad, pitch_rad)
        self._cam_from_level = level_from_cam(roll_rad, pitch_rad).T
        turn = camera.row_turn_rad_s(body_rates_rad_s)  # with a rolling shutter; None: one attitude
        self._turn = turn if turn is not None and np.any(turn != 0.0) else None
        #: One warpPerspective does it: no lens to undo, every row at one attitude.
        self.direct = not camera.has_distortion and self._turn is None
        self._map: np.ndarray | None = None  # frame_map(), once computed
        self._margin_px = 0
        # The lens's radial factor is held beyond the frame's corners (it folds there): per camera, once.
        self._r2_max = _lens_r2_max(camera) * self.LENS_RADIUS_MARGIN**2 if camera.has_distortion else math.inf

    def warp(self, image: np.ndarray, h_out_from_level: np.ndarray, size: tuple[int, int],
             border_mode: int = cv2.BORDER_CONSTANT, border_value: float = 0.0,
             out_scale: float = 1.0) -> np.ndarray:
        """``image`` (the raw frame, or a smoothed copy of it) seen through ``h_out_from_level``
        into an output of ``size`` (w, h), bilinear; ``out_scale`` scales the output's pixels
        (0.5: a half-resolution grid)."""
        if self.direct:
            h = h_out_from_level @ self.h_lvl
            if out_scale != 1.0:
                h[:2] *= out_scale
            return cv2.warpPerspective(image, h, size, flags=cv2.INTER_LINEAR, borderMode=border_mode,
                                       borderValue=border_value)
        fmap = self.frame_map()
        m = float(self._margin_px)
        h = h_out_from_level @ self.h_lvl @ np.array([[1.0, 0.0, -m], [0.0, 1.0, -m], [0.0, 0.0, 1.0]])
        if out_scale != 1.0:
            h[:2] *= out_scale
        # Beyond the map's edge its edge (outside the raw frame) is repeated: the remap's border then.
        sources = cv2.warpPerspective(fmap, h, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return cv2.remap(image, sources, None, cv2.INTER_LINEAR, borderMode=border_mode, borderValue=border_value)

    def frame_map(self) -> np.ndarray:
        """(H + 2 m, W + 2 m, 2) float32: the raw-frame pixel seen at each pixel of the pinhole
        view (the frame as a pinhole camera with a global shutter at the frame's time would have
        taken it), with ``m`` px of margin around it."""
        if self._map is not None:
            return self._map
        cam = self.camera
        w, h = cam.width_px, cam.height_px
        inv_lvl = np.linalg.inv(self.h_lvl)
        m = max(self.MAP_MARGIN_MIN_PX, math.ceil(self.MAP_MARGIN_SHARE * max(w, h)))
        for _ in range(self.MAP_MARGIN_TRIES):
            shift = np.array([[1.0, 0.0, m], [0.0, 1.0, m], [0.0, 0.0, 1.0]])
            u, v = self.source_pixels(shift @ inv_lvl, (w + 2 * m, h + 2 * m))
            eu = np.concatenate([u[0], u[-1], u[:, 0], u[:, -1]])
            ev = np.concatenate([v[0], v[-1], v[:, 0], v[:, -1]])
            if not np.any((eu > -1.0) & (eu < w) & (ev > -1.0) & (ev < h)):
                break
            m *= 2  # the lens or the readout's turn reaches further: a wider margin
        self._margin_px = m
        self._map = cv2.merge([u, v])
        return self._map

    def source_pixels(self, h_out_from_level: np.ndarray, size: tuple[int, int],
                      out_scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
        """Raw-frame pixel (x, y) that each output pixel of ``size`` (w, h) samples: float32 maps.

        Computed exactly every ``GRID_STEP_PX`` output pixels and interpolated bilinearly in between
        (the map is smooth: a homography, the lens, the readout's turn): within 0.004 px of the exact
        map at k1 -0.3, a 20 ms readout and 60 deg/s of yaw, ten times faster on a whole frame."""
        w, h = int(size[0]), int(size[1])
        out_from_level = np.array(h_out_from_level, dtype=np.float64)
        if out_scale != 1.0:
            out_from_level = np.diag([out_scale, out_scale, 1.0]) @ out_from_level
        step = self.GRID_STEP_PX
        if min(w, h) < 2 * step:
            ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
            return self._sources(out_from_level, xs, ys)
        # Samples at output positions (k + 0.5) step - 0.5 - step: cv2.resize by ``step`` puts sample
        # k's value at its pixel (k + 0.5) step - 0.5, i.e. at output position X - step; one sample
        # beyond either end, so that every kept pixel is interpolated, none clamped.
        nx, ny = -(-w // step) + 2, -(-h // step) + 2
        gx = (np.arange(nx, dtype=np.float32) + 0.5) * step - 0.5 - step
        gy = (np.arange(ny, dtype=np.float32) + 0.5) * step - 0.5 - step
        xs, ys = np.meshgrid(gx, gy)
        coarse = self._sources(out_from_level, xs, ys)
        full = [cv2.resize(c, (nx * step, ny * step), interpolation=cv2.INTER_LINEAR)[step: step + h, step: step + w]
                for c in coarse]
        return np.ascontiguousarray(full[0]), np.ascontiguousarray(full[1])

    def _sources(self, out_from_level: np.ndarray, xs: np.ndarray,
                 ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The raw-frame pixels that output pixels (xs, ys) sample (see the class docstring)."""
        cam = self.camera
        # Output pixel -> ray in the centre row's camera: one 3x3 (K^-1 to the level ray, L^T to the camera).
        m = (self._cam_from_level @ np.linalg.inv(cam.k_matrix) @ np.linalg.inv(out_from_level)).astype(np.float32)
        rx = m[0, 0] * xs + m[0, 1] * ys + m[0, 2]
        ry = m[1, 0] * xs + m[1, 1] * ys + m[1, 2]
        rz = m[2, 0] * xs + m[2, 1] * ys + m[2, 2]
        u, v = self._project(rx, ry, rz)
        if self._turn is not None:
            wx, wy, wz = (float(c) for c in self._turn)
            for _ in range(self.ROW_ITERATIONS):
                dt = cam.row_time_offsets_s(v).astype(np.float32)
                tx, ty, tz = wx * dt, wy * dt, wz * dt  # theta = w dt, per pixel
                # exp(-[theta]x) r = r - theta x r + 1/2 theta x (theta x r)
                cx1, cy1, cz1 = ty * rz - tz * ry, tz * rx - tx * rz, tx * ry - ty * rx
                cx2, cy2, cz2 = ty * cz1 - tz * cy1, tz * cx1 - tx * cz1, tx * cy1 - ty * cx1
                u, v = self._project(rx - cx1 + 0.5 * cx2, ry - cy1 + 0.5 * cy2, rz - cz1 + 0.5 * cz2)
        return u, v

    def _project(self, rx: np.ndarray, ry: np.ndarray, rz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera rays -> raw pixels through the lens (rays at or behind the image plane go far outside)."""
        cam = self.camera
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(rz > self.MIN_RAY_DEPTH, 1.0 / rz, np.float32(np.nan)).astype(np.float32)
        xn, yn = rx * inv, ry * inv
        if cam.has_distortion:
            xn, yn = cam.distort_normalized(xn, yn, max_r2=self._r2_max)
        u = (cam.fx_px * xn + cam.cx_px).astype(np.float32)
        v = (cam.fy_px * yn + cam.cy_px).astype(np.float32)
        far = np.float32(-1e5)  # remap treats it as outside the frame
        return np.nan_to_num(u, nan=far), np.nan_to_num(v, nan=far)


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
