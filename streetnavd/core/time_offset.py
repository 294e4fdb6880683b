"""When was the frame taken? The camera's latency, measured from the images themselves.

A capture pipeline stamps a frame when it reaches the daemon (``OpenCvSource``: when
``VideoCapture.read`` returns), tens of milliseconds after the exposure: sensor readout, the
driver's and the ISP's buffers, decoding, the capture thread. Under 7 deg of vibration the
airframe turns at up to ~40 deg/s, so the attitude at the stamp is not the attitude of the
image: 50 ms of latency is up to 2 deg, 3.5 m on the ground at 100 m, on every frame. This is
the camera-IMU time offset that visual-inertial systems calibrate (Kalibr offline, VINS-Mono
online); here it is measured online from what the vibration does to the picture:

- between two frames the picture shifts by what the camera turned (``f`` times the angle: many
  pixels under vibration) plus a little translation; phase correlation measures the shift
  (:func:`image_shift_px`);
- for each candidate latency ``L`` on a grid, the attitude history at ``stamp - L`` predicts the
  shift of the image centre under pure rotation (:func:`rotation_shift_px`, the infinite
  homography);
- the residual's rate (px/s) still holds the translation, which changes slowly; its change from
  one frame pair to the next does not, and is near zero only at the right ``L`` (a wrong one
  leaves ``f * angular acceleration * error * dt``, about a pixel per 10 ms of error);
- the sum of the truncated squares of those changes over a window of frames is least at the
  latency; a parabola fitted over the least grid point and four either side gives it between
  grid points, its curvature the standard deviation. Until that is small the configured latency
  is used;
- a pair is compared one frame later, when the history holds the attitude past its stamp for
  every candidate (no extrapolation), and through AHRS samples smoothed by (1 2 1)/4 (with linear
  interpolation alone the white noise is half as large between samples as at them: a ripple at
  the 20 ms sample period that pulled the minimum by 3-4 ms).

Pure computation: images, times and an attitude lookup in, an estimate out.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from streetnavd.core.geometry import R_BODY_FROM_CAM, CameraModel, rotations_ned_from_body

#: Two time stamps closer than this (s) are the same frame's.
SAME_STAMP_S = 1e-9


@dataclass(frozen=True)
class TimeOffsetConfig:
    min_latency_s: float = -0.04  # negative: frames stamped before their exposure (a clock offset)
    max_latency_s: float = 0.25
    step_s: float = 0.0025
    window_frames: int = 400  # 20 s at 20 Hz
    min_frames: int = 100  # frame pairs in the window before the estimate is trusted
    #: ... and its standard deviation below this (8 ms of error is at most 0.3 deg under 7 deg
    #: of vibration; a latency not corrected at all is tens of ms). It goes on refining.
    max_std_s: float = 0.008
    #: Residual-rate changes above this count as this (outliers). Under 7 deg of vibration the
    #: AHRS's noise and its 50 Hz sampling leave ~2-5 px per frame pair, so this is not low.
    truncate_px_s: float = 150.0
    min_response: float = 0.05  # phase correlation peak below this: no shift measured
    max_gap_s: float = 0.25  # frames further apart are not a pair
    downscale: int = 2  # phase correlation on a pyrDown of the frame
    fit_half_width: int = 4  # grid steps either side of the least point in the parabola fit
    #: How the caller's attitude lookup should smooth the AHRS samples
    #: (:meth:`streetnavd.onboard.attitude_history.AttitudeHistory.at_many`'s ``smooth``).
    attitude_smoothing: int = 1
    #: The curvature's standard deviation assumes independent terms; consecutive terms share a
    #: frame pair and the pure-rotation model leaves some structure (parallax, yaw, the
    #: control's tilt). In closed-loop flights errors against the simulator's truth reached ~5x
    #: the formula's (2-3.4 ms against 0.3-0.5 ms), so it is scaled by this.
    std_inflation: float = 5.0


def image_shift_px(prev: np.ndarray, cur: np.ndarray, window: np.ndarray | None = None) -> tuple[float, float, float]:
    """How far the picture moved from ``prev`` to ``cur`` (px of these images, x right, y down).

    A feature at (u, v) in ``prev`` is near (u + dx, v + dy) in ``cur``. Returns (dx, dy,
    response), the response being the phase correlation's peak (0..1).
    """
    a, b = np.float32(prev), np.float32(cur)
    (dx, dy), response = cv2.phaseCorrelate(a, b, window)
    return float(dx), float(dy), float(response)


def rotation_shift_px(camera: CameraModel, rpy_prev: np.ndarray, rpy_cur: np.ndarray) -> np.ndarray:
    """Where the image centre of the earlier attitude lands at the later one (pure rotation).

    ``rpy_*``: (n, 3) ZYX Euler angles of the body. Returns (n, 2) shifts in px (x right, y down):
    ``K R_cur^T R_prev K^-1`` applied to the principal point, less the principal point.
    """
    r_prev = rotations_ned_from_body(rpy_prev) @ R_BODY_FROM_CAM
    r_cur = rotations_ned_from_body(rpy_cur) @ R_BODY_FROM_CAM
    ray_ned = r_prev[:, :, 2]  # the optical axis of the earlier frame, in NED
    ray_cam = np.einsum("nji,nj->ni", r_cur, ray_ned)  # R_cur^T ray
    z = np.maximum(ray_cam[:, 2], 1e-6)
    return np.stack([camera.fx_px * ray_cam[:, 0] / z, camera.fy_px * ray_cam[:, 1] / z], axis=1)


class TimeOffsetEstimator:
    """Online camera latency (exposure -> stamp) from frame shifts and the attitude history."""

    def __init__(self, camera: CameraModel, config: TimeOffsetConfig | None = None,
                 initial_latency_s: float = 0.0):
        self.camera = camera
        self.config = cfg = config or TimeOffsetConfig()
        self.initial_latency_s = initial_latency_s
        n = round((cfg.max_latency_s - cfg.min_latency_s) / cfg.step_s) + 1
        self.grid_s = cfg.min_latency_s + cfg.step_s * np.arange(n)
        self._terms: deque[np.ndarray] = deque(maxlen=cfg.window_frames)
        self._sum = np.zeros(n)
        self._prev: tuple[float, np.ndarray] | None = None  # (stamp, small image)
        self._pending: tuple[float, float, np.ndarray] | None = None  # (t0, t1, shift px): compared next frame
        self._prev_rate: tuple[float, np.ndarray] | None = None  # (t1, (n, 2) residual rate px/s) of the last pair
        self._window: np.ndarray | None = None
        self.pairs = 0  # frame pairs with a measured shift, all flight
        self.estimate_s: float | None = None
        self.std_s: float | None = None
        self._trusted_s: float | None = None

    @property
    def confident(self) -> bool:
        cfg = self.config
        return (self.estimate_s is not None and self.std_s is not None and len(self._terms) >= cfg.min_frames
                and self.std_s <= cfg.max_std_s)

    @property
    def trusted(self) -> bool:
        """A measured latency is in use (it was confident at least once)."""
        return self._trusted_s is not None

    @property
    def latency_s(self) -> float:
        """The latency to use now: the measured one while trusted, the last trusted one when it
        is not (a stretch without vibration, a bad patch of frames), else the configured one."""
        return self._trusted_s if self._trusted_s is not None else self.initial_latency_s

    def observe(self, image: np.ndarray, stamp_s: float,
                attitudes_at: Callable[[np.ndarray], np.ndarray | None]) -> None:
        """One frame: ``attitudes_at(times)`` gives (n, 3) roll, pitch, yaw (or None).

        The shift from the previous frame is measured now; it is compared with the attitude one
        frame later, when the history holds the attitude past this frame's stamp for every
        candidate latency (no extrapolation).
        """
        cfg = self.config
        small = image
        for _ in range(max(0, int(math.log2(max(1, cfg.downscale))))):
            small = cv2.pyrDown(small)
        prev, self._prev = self._prev, (stamp_s, small)
        pending, self._pending = self._pending, None
        if pending is not None:
            self._compare(*pending, attitudes_at)
        if prev is None or not (0.0 < stamp_s - prev[0] <= cfg.max_gap_s) or prev[1].shape != small.shape:
            self._prev_rate = None
            return
        if self._window is None or self._window.shape != small.shape:
            self._window = cv2.createHanningWindow(small.shape[::-1], cv2.CV_32F)
        dx, dy, response = image_shift_px(prev[1], small, self._window)
        if response < cfg.min_response:
            self._prev_rate = None
            return
        self._pending = (prev[0], stamp_s, np.array([dx, dy]) * float(cfg.downscale))

    def _compare(self, t0_s: float, t1_s: float, shift_px: np.ndarray,
                 attitudes_at: Callable[[np.ndarray], np.ndarray | None]) -> None:
        cfg = self.config
        k = len(self.grid_s)
        rpy = attitudes_at(np.concatenate([t0_s - self.grid_s, t1_s - self.grid_s]))
        if rpy is None:
            self._prev_rate = None
            return
        predicted = rotation_shift_px(self.camera, rpy[:k], rpy[k:])
        rate = (shift_px - predicted) / (t1_s - t0_s)  # translation (and error) in px/s
        last, self._prev_rate = self._prev_rate, (t1_s, rate)
        if last is None or abs(last[0] - t0_s) > SAME_STAMP_S:  # not the pair right before this one
            return
        change = np.sum((rate - last[1]) ** 2, axis=1)
        term = np.minimum(change, cfg.truncate_px_s ** 2)
        if len(self._terms) == self._terms.maxlen:
            self._sum -= self._terms[0]
        self._terms.append(term)
        self._sum += term
        self.pairs += 1
        self._solve()

    def _solve(self) -> None:
        j = self._sum
        i = int(np.argmin(j))
        h = self.config.fit_half_width
        if i < h or i > len(j) - 1 - h:
            self.estimate_s, self.std_s = float(self.grid_s[i]), None  # at the grid's end: not a minimum
            return
        # A parabola through the least point and its neighbours either side (least squares over
        # +-fit_half_width steps: noise wiggles at the grid's scale do not make a sharp minimum).
        x = self.grid_s[i - h:i + h + 1] - self.grid_s[i]
        c2, c1, _c0 = np.polyfit(x, j[i - h:i + h + 1], 2)
        if c2 <= 0.0:
            self.estimate_s, self.std_s = float(self.grid_s[i]), None
            return
        self.estimate_s = float(self.grid_s[i] - c1 / (2.0 * c2))
        # J = sum over terms of |d(L)|^2 (2 components each): noise variance per component from
        # the minimum, information from the curvature (J'' = 2 sum |dd/dL|^2).
        n = len(self._terms)
        sigma2 = float(j[i]) / max(1, 2 * n - 1)
        self.std_s = self.config.std_inflation * float(math.sqrt(2.0 * sigma2 / (2.0 * c2)))
        if self.confident:
            self._trusted_s = self.estimate_s

    def report(self) -> dict:
        return {"camera_latency_ms": None if self.estimate_s is None else round(self.estimate_s * 1e3, 2),
                "camera_latency_std_ms": None if self.std_s is None else round(self.std_s * 1e3, 3),
                "camera_latency_used_ms": round(self.latency_s * 1e3, 2), "camera_latency_pairs": self.pairs}
