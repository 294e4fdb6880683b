"""A distorting lens (issue 19 item 3): the simulator draws through it, the navigator undistorts."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel
from streetnavd.core.vision_geometry import FrameUndistorter
from streetnavd.sim.lens import CalibrationErrorConfig, LensDistortionConfig, true_camera, with_lens_distortion


def _straight_lines_image(cam: CameraModel) -> np.ndarray:
    img = np.full((cam.height_px, cam.width_px), 40, np.uint8)
    for x in range(20, cam.width_px, 40):
        cv2.line(img, (x, 0), (x, cam.height_px - 1), 220, 3)
    return cv2.GaussianBlur(img, (5, 5), 1.0)


def _through_lens(pinhole_img: np.ndarray, cam: CameraModel) -> np.ndarray:
    """What the distorting camera records of a scene whose pinhole picture is ``pinhole_img``."""
    v, u = np.mgrid[0 : cam.height_px, 0 : cam.width_px].astype(np.float64)
    xy = cam.normalized_from_pixels(np.stack([u.ravel(), v.ravel()], axis=1))  # distorted px -> ray
    map_x = (cam.fx_px * xy[:, 0] + cam.cx_px).reshape(u.shape).astype(np.float32)
    map_y = (cam.fy_px * xy[:, 1] + cam.cy_px).reshape(u.shape).astype(np.float32)
    return cv2.remap(pinhole_img, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def test_the_lens_is_drawn_per_seed_in_the_stated_range():
    cams = [with_lens_distortion(CameraModel.default(), LensDistortionConfig(), np.random.default_rng([s, 9002]))
            for s in range(40)]
    k1 = np.array([c.dist[0] for c in cams])
    assert k1.min() >= -0.3 and k1.max() <= -0.1
    assert k1.std() > 0.04  # really drawn, not one lens
    assert all(c.has_distortion for c in cams)
    # The true lens is off the calibration by what a checkerboard leaves (k1 to 0.005).
    true = [true_camera(c, CalibrationErrorConfig(), np.random.default_rng(s)) for s, c in enumerate(cams)]
    dk1 = np.array([t.dist[0] - c.dist[0] for t, c in zip(true, cams, strict=True)])
    assert 0.002 < dk1.std() < 0.01


@pytest.mark.parametrize("k1", [-0.1, -0.3])
def test_undistorting_straightens_what_the_lens_bent(k1):
    cam = CameraModel.default(dist=(k1, 0.02, 3e-4, -2e-4, 0.0))
    pinhole = _straight_lines_image(cam)
    recorded = _through_lens(pinhole, cam)
    inner = (slice(15, -15), slice(15, -15))
    bent = np.abs(recorded.astype(float) - pinhole)[inner].mean()
    fixed = np.abs(FrameUndistorter(cam)(recorded).astype(float) - pinhole)[inner].mean()
    # Measured (mean |difference| from the pinhole picture, grey levels): k1 -0.1: 4.0 recorded,
    # 1.05 undistorted; k1 -0.3: 11.8 -> 1.20 (what is left is the two resamplings' blur).
    assert bent > 3.5
    assert fixed < 0.3 * bent and fixed < 1.5


def test_without_distortion_the_frame_is_passed_through_untouched():
    cam = CameraModel.default()
    img = _straight_lines_image(cam)
    assert FrameUndistorter(cam)(img) is img
