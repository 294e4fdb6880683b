"""Why the AHRS tilt error is a floor no camera measurement removes (docs/evaluation.md).

A roll/pitch error ``b`` makes every camera-derived position (VO and landmark fixes alike) wrong
by about ``h * b`` (``evaluation.tilt_offset_ne``). It is a floor if the picture cannot tell the
two worlds apart: the vehicle where it is with the attitude it has, and the vehicle where the
navigator puts it with the attitude the AHRS reports. Rendered from the seed-0 city at 100 m
(clean renders, so that only geometry differs), the two frames agree to a few hundredths of a
pixel, while the tilt error alone, without the displacement, moves the picture by ``f * b``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from streetnavd.analysis.evaluation import tilt_offset_ne
from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.core.time_offset import image_shift_px
from streetnavd.sim.render import Renderer

TILT_ERROR_RAD = math.radians(0.3)  # the simulator's AHRS roll/pitch bias, one standard deviation


@pytest.mark.parametrize(("north", "east", "yaw", "axis"), [
    (-40.0, 60.0, 0.4, "roll"), (90.0, 150.0, 2.2, "pitch"), (20.0, -30.0, -1.3, "both")])
def test_a_tilt_error_and_the_position_error_it_makes_look_the_same(world0, north, east, yaw, axis):
    cam = CameraModel.default(300, 300)
    rend = Renderer(world0, cam, seed=0)
    truth = Pose(north, east, -100.0, 0.03, -0.05, yaw)
    d_roll = TILT_ERROR_RAD if axis in ("roll", "both") else 0.0
    d_pitch = TILT_ERROR_RAD if axis in ("pitch", "both") else 0.0
    reported = (truth.roll_rad + d_roll, truth.pitch_rad + d_pitch, yaw, 100.0)
    off_n, off_e = tilt_offset_ne(reported, truth)  # where the navigator puts the vehicle, less truth
    believed = Pose(north + off_n, east + off_e, -100.0, reported[0], reported[1], yaw)
    tilted_only = Pose(north, east, -100.0, reported[0], reported[1], yaw)

    def shift(a: Pose, b: Pose) -> float:
        ia, ib = rend.render(a, clean=True), rend.render(b, clean=True)
        win = cv2.createHanningWindow(ia.shape[::-1], cv2.CV_32F)
        dx, dy, _ = image_shift_px(ia, ib, win)
        return math.hypot(dx, dy)

    expected_px = cam.fx_px * math.hypot(d_roll, d_pitch)
    assert math.hypot(off_n, off_e) == pytest.approx(100.0 * math.hypot(d_roll, d_pitch), rel=0.03)
    assert shift(truth, tilted_only) == pytest.approx(expected_px, rel=0.1)  # 2.6-3.7 px
    assert shift(truth, believed) < 0.1  # the image cannot tell the two apart (measured 0.06-0.07 px)
    # Nor can the picture's detail: the two renders differ by less than the sensor's noise
    # (~2 grey levels; measured 0.8-1.1 here, against 14-16 for the tilt error alone).
    a = rend.render(truth, clean=True).astype(np.float32)
    b = rend.render(believed, clean=True).astype(np.float32)
    c = rend.render(tilted_only, clean=True).astype(np.float32)
    inner = np.s_[20:-20, 20:-20]
    assert np.abs(a - b)[inner].mean() < 1.5
    assert np.abs(a - b)[inner].mean() < 0.1 * np.abs(a - c)[inner].mean()
