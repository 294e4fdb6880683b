"""Frames, rotations and the down-looking pinhole camera (FORMATS.md section 1).

World frame: local NED in metres. Body frame: FRD, attitude as ZYX Euler angles (yaw about down,
then pitch, then roll; yaw 0 = north, positive clockwise seen from above).

Camera frame (OpenCV convention, x right / y down / z forward along the optical axis), rigidly
mounted looking along body +z (down) with image row 0 toward the nose and columns growing toward
the right wing:

    x_cam = +y_body (right wing)      y_cam = -x_body (toward the tail)      z_cam = +z_body (down)

So with zero roll and pitch and yaw 0 a frame is north-up, east-right.

Pixel coordinates follow OpenCV: (u, v) = (column, row) with integer values at pixel centres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Rotation taking camera-frame vectors to body-frame vectors (columns: camera axes in body).
R_BODY_FROM_CAM = np.array(
    [
        [0.0, -1.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
    ]
)


def _zyx_rotation(cr, sr, cp, sp, cy, sy) -> np.ndarray:
    """The ZYX (yaw, pitch, roll) rotation body -> NED from the angles' cosines and sines: floats
    give (3, 3), arrays of one shape (n,) give (n, 3, 3). The one place the matrix is written."""
    r = np.empty((*np.shape(cr), 3, 3))
    r[..., 0, 0], r[..., 0, 1], r[..., 0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    r[..., 1, 0], r[..., 1, 1], r[..., 1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    r[..., 2, 0], r[..., 2, 1], r[..., 2, 2] = -sp, cp * sr, cp * cr
    return r


def rotation_ned_from_body(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """ZYX Euler angles -> rotation matrix taking body (FRD) vectors to NED vectors."""
    return _zyx_rotation(math.cos(roll_rad), math.sin(roll_rad), math.cos(pitch_rad), math.sin(pitch_rad),
                         math.cos(yaw_rad), math.sin(yaw_rad))


def rotations_ned_from_body(rpy_rad: np.ndarray) -> np.ndarray:
    """Many :func:`rotation_ned_from_body` at once: ``rpy_rad`` (n, 3) -> (n, 3, 3)."""
    rpy = np.asarray(rpy_rad, dtype=np.float64).reshape(-1, 3)
    return _zyx_rotation(np.cos(rpy[:, 0]), np.sin(rpy[:, 0]), np.cos(rpy[:, 1]), np.sin(rpy[:, 1]),
                         np.cos(rpy[:, 2]), np.sin(rpy[:, 2]))


#: Below this angle (rad) :func:`rotations_from_vectors` uses the series of sin(t) / t, (1 - cos t) / t^2.
_SMALL_ANGLE_RAD = 1e-6


def rotations_from_vectors(rotvecs_rad: np.ndarray) -> np.ndarray:
    """Rotation vectors (n, 3) -> rotation matrices (n, 3, 3), exp([phi]x) (Rodrigues)."""
    phi = np.asarray(rotvecs_rad, dtype=np.float64).reshape(-1, 3)
    theta2 = np.einsum("ij,ij->i", phi, phi)
    theta = np.sqrt(theta2)
    small = theta < _SMALL_ANGLE_RAD
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)  # sin(t) / t
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))  # (1 - cos t) / t^2
    k = np.zeros((len(phi), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -phi[:, 2], phi[:, 1], -phi[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = phi[:, 2], -phi[:, 1], phi[:, 0]
    return np.eye(3) + a[:, None, None] * k + b[:, None, None] * (k @ k)


def body_rates_from_euler_rates(roll_rad: float, pitch_rad: float, roll_rate_rad_s: float, pitch_rate_rad_s: float,
                                yaw_rate_rad_s: float) -> tuple[float, float, float]:
    """ZYX Euler angle rates -> body rates (p, q, r: about the FRD body axes, what gyros measure)."""
    sr, cr = math.sin(roll_rad), math.cos(roll_rad)
    sp, cp = math.sin(pitch_rad), math.cos(pitch_rad)
    return (roll_rate_rad_s - sp * yaw_rate_rad_s,
            cr * pitch_rate_rad_s + sr * cp * yaw_rate_rad_s,
            -sr * pitch_rate_rad_s + cr * cp * yaw_rate_rad_s)


def rotation_2d(angle_rad: float) -> np.ndarray:
    """Image-plane rotation by ``angle_rad`` in the (x right, y down) sense: clockwise on screen."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s], [s, c]])


def rotation_about_down(yaw_rad: float) -> np.ndarray:
    """Rotation about the NED down axis (a heading change): :func:`rotation_2d` on north and east."""
    r = np.eye(3)
    r[:2, :2] = rotation_2d(yaw_rad)
    return r


def euler_from_rotation(r_ned_from_body: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rotation_ned_from_body`: returns (roll_rad, pitch_rad, yaw_rad)."""
    r = r_ned_from_body
    pitch = -math.asin(max(-1.0, min(1.0, float(r[2, 0]))))
    roll = math.atan2(float(r[2, 1]), float(r[2, 2]))
    yaw = math.atan2(float(r[1, 0]), float(r[0, 0]))
    return roll, pitch, yaw


def wrap_angle_rad(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    wrapped = math.remainder(angle_rad, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def nearest_branch_rad(angle_rad: float, reference_rad: float) -> float:
    """``angle_rad + k pi`` nearest to ``reference_rad``, wrapped to (-pi, pi]: an undirected
    direction (a street border's, known modulo pi) given the sense a prediction implies."""
    k = round((reference_rad - angle_rad) / math.pi)
    return wrap_angle_rad(angle_rad + k * math.pi)


@dataclass(frozen=True)
class Pose:
    """Vehicle pose: NED position (m) and ZYX Euler attitude (rad)."""

    north_m: float
    east_m: float
    down_m: float
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0

    @property
    def alt_m(self) -> float:
        """Height above the NED origin plane."""
        return -self.down_m

    def position_ned(self) -> np.ndarray:
        return np.array([self.north_m, self.east_m, self.down_m])

    def r_ned_from_body(self) -> np.ndarray:
        return rotation_ned_from_body(self.roll_rad, self.pitch_rad, self.yaw_rad)

    def r_ned_from_cam(self) -> np.ndarray:
        return self.r_ned_from_body() @ R_BODY_FROM_CAM


@dataclass(frozen=True)
class CameraModel:
    """Pinhole camera with optional OpenCV (Brown-Conrady) distortion ``dist = (k1, k2, p1, p2, k3)``."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    #: A rolling shutter: seconds from the first row's exposure to the last's, row 0 first; the
    #: frame's time is the centre row's, (H - 1) / 2 (:meth:`row_time_offsets_s`). 0: a global
    #: shutter. VO (its points, given the body rates, streetnavd.core.vo) and the landmark and
    #: street-heading views (streetnavd.core.vision_geometry.LevelView) model it.
    readout_s: float = 0.0
    _rays_cache: dict = field(default_factory=dict, init=False, repr=False, compare=False, hash=False)

    #: Default focal length: 0.2 m per pixel at 100 m, i.e. a 33.4 deg field of view at 300 px.
    DEFAULT_FOCAL_PX = 500.0

    @classmethod
    def default(
        cls,
        width_px: int = 300,
        height_px: int = 300,
        focal_px: float = DEFAULT_FOCAL_PX,
        dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0),
    ) -> CameraModel:
        """A camera whose principal point is the geometric image centre."""
        return cls(
            width_px=width_px,
            height_px=height_px,
            fx_px=focal_px,
            fy_px=focal_px,
            cx_px=(width_px - 1) / 2.0,
            cy_px=(height_px - 1) / 2.0,
            dist=tuple(float(d) for d in dist),  # type: ignore[arg-type]
        )

    def row_time_offsets_s(self, rows_px: np.ndarray) -> np.ndarray:
        """When pixels of image row ``rows_px`` were exposed, relative to the frame's time (the
        centre row's): (v - (H - 1) / 2) readout / (H - 1); zeros for a global shutter."""
        rows = np.asarray(rows_px, dtype=np.float64)
        return (rows - 0.5 * (self.height_px - 1)) * (self.readout_s / max(1, self.height_px - 1))

    def row_turn_rad_s(self, body_rates_rad_s) -> np.ndarray | None:
        """The body rates (p, q, r: FRD, the gyros) in the camera frame, R_BODY_FROM_CAM^T w: how
        the camera turns from row to row under a rolling shutter. None for a global shutter or
        without (finite) rates: every row at the frame's attitude."""
        if self.readout_s <= 0.0 or body_rates_rad_s is None:
            return None
        w = np.asarray(body_rates_rad_s, dtype=np.float64).reshape(3)
        return R_BODY_FROM_CAM.T @ w if np.isfinite(w).all() else None

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.width_px / (2.0 * self.fx_px)))

    def gsd_m_px(self, height_above_ground_m: float) -> float:
        """Ground sample distance at the image centre for a nadir view."""
        return height_above_ground_m / self.fx_px

    @property
    def k_matrix(self) -> np.ndarray:
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return any(d != 0.0 for d in self.dist)

    def distort_normalized(self, xn: np.ndarray, yn: np.ndarray,
                           max_r2: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Apply the Brown-Conrady model to normalized (undistorted) image coordinates.

        ``max_r2``: beyond this squared radius the radial factor is held at its value there (the
        polynomial, fitted inside the frame, folds back further out; held, the map stays monotone)."""
        k1, k2, p1, p2, k3 = self.dist
        r2 = xn * xn + yn * yn
        rr = r2 if max_r2 is None else np.minimum(r2, max_r2)
        radial = 1.0 + rr * (k1 + rr * (k2 + rr * k3))
        xd = xn * radial + 2.0 * p1 * xn * yn + p2 * (r2 + 2.0 * xn * xn)
        yd = yn * radial + p1 * (r2 + 2.0 * yn * yn) + 2.0 * p2 * xn * yn
        return xd, yd

    def project_cam(self, points_cam: np.ndarray) -> np.ndarray:
        """Project camera-frame points (N, 3) to pixels (N, 2); points behind the camera give NaN."""
        pts = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        z = pts[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = np.where(z > 0, pts[:, 0] / z, np.nan)
            yn = np.where(z > 0, pts[:, 1] / z, np.nan)
        if self.has_distortion:
            xn, yn = self.distort_normalized(xn, yn)
        return np.stack([self.fx_px * xn + self.cx_px, self.fy_px * yn + self.cy_px], axis=1)

    def normalized_from_pixels(self, uv_px: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) -> undistorted normalized coordinates (N, 2)."""
        uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion:
            return np.stack(
                [(uv[:, 0] - self.cx_px) / self.fx_px, (uv[:, 1] - self.cy_px) / self.fy_px], axis=1
            )
        import cv2  # local: only needed with distortion

        und = cv2.undistortPoints(
            uv.reshape(-1, 1, 2),
            self.k_matrix,
            np.asarray(self.dist, dtype=np.float64),
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10),
        )
        return und.reshape(-1, 2)

    def pixel_rays_cam(self) -> np.ndarray:
        """Unit-z rays (x_n, y_n, 1) of every pixel centre, shape (H, W, 3), cached per camera."""
        rays = self._rays_cache.get("rays")
        if rays is None:
            u, v = np.meshgrid(
                np.arange(self.width_px, dtype=np.float64), np.arange(self.height_px, dtype=np.float64)
            )
            xy = self.normalized_from_pixels(np.stack([u.ravel(), v.ravel()], axis=1))
            rays = np.empty((self.height_px, self.width_px, 3))
            rays[..., 0] = xy[:, 0].reshape(self.height_px, self.width_px)
            rays[..., 1] = xy[:, 1].reshape(self.height_px, self.width_px)
            rays[..., 2] = 1.0
            rays.setflags(write=False)
            self._rays_cache["rays"] = rays
        return rays


def project_ned(camera: CameraModel, pose: Pose, points_ned: np.ndarray) -> np.ndarray:
    """Project NED world points (N, 3) into the image of ``camera`` at ``pose``; returns (N, 2) pixels."""
    pts = np.asarray(points_ned, dtype=np.float64).reshape(-1, 3)
    r_cam_from_ned = pose.r_ned_from_cam().T
    p_cam = (pts - pose.position_ned()) @ r_cam_from_ned.T
    return camera.project_cam(p_cam)


#: A ray whose down component (per unit of depth along the optical axis) is below this points at
#: or above the horizon: it does not reach the ground.
_HORIZON_RAY_DOWN = 1e-9


def pixels_to_ground(
    camera: CameraModel, pose: Pose, uv_px: np.ndarray, ground_down_m: float = 0.0
) -> np.ndarray:
    """Back-project pixels (N, 2) onto the horizontal plane ``down = ground_down_m``; returns (N, 3) NED.

    Rays that do not reach the plane (pointing at or above the horizon) give NaN.
    """
    xy = camera.normalized_from_pixels(uv_px)
    rays_cam = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    rays_ned = rays_cam @ pose.r_ned_from_cam().T
    depth_m = ground_down_m - pose.down_m
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(rays_ned[:, 2] > _HORIZON_RAY_DOWN, depth_m / rays_ned[:, 2], np.nan)
    return pose.position_ned() + rays_ned * t[:, None]
