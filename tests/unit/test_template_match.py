"""Frames over a waypoint match its template by plain NCC at the true scale and rotation."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.sim.render import Renderer


def _peak(frame: np.ndarray, template: np.ndarray) -> tuple[np.ndarray, float]:
    res = cv2.matchTemplate(frame, template, cv2.TM_CCOEFF_NORMED)
    _, score, _, loc = cv2.minMaxLoc(res)
    # Template centre ((T-1)/2) sits at loc + (T-1)/2 in the frame.
    return np.array(loc, dtype=float) + (template.shape[1] - 1) / 2.0, float(score)


def _derotate(frame: np.ndarray, yaw_rad: float) -> np.ndarray:
    """Rotate a frame taken at ``yaw_rad`` back to north-up about its centre."""
    h, w = frame.shape
    m = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), -math.degrees(yaw_rad), 1.0)
    return cv2.warpAffine(frame, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def _best_elsewhere(frame: np.ndarray, template: np.ndarray, centre_px: np.ndarray, radius_px: float) -> float:
    """The best NCC of ``template`` in ``frame`` with its centre more than ``radius_px`` from ``centre_px``."""
    res = cv2.matchTemplate(frame, template, cv2.TM_CCOEFF_NORMED)
    yy, xx = np.mgrid[: res.shape[0], : res.shape[1]]
    c = centre_px - (template.shape[1] - 1) / 2.0  # where the top-left corner goes for that centre
    res[(xx - c[0]) ** 2 + (yy - c[1]) ** 2 <= radius_px**2] = -1.0
    return float(res.max())


GSD_M_PX = 0.2  # 100 m up, f = 500 px


@pytest.mark.parametrize("yaw_deg", [0.0, 63.0, 217.0])
def test_frame_over_each_waypoint_peaks_at_the_true_offset_and_nowhere_else(paper, yaw_deg):
    """Over each waypoint, 1.3-7.9 m off it in a different direction each (sub-pixel offsets), at
    three yaws: the NCC peak is where the landmark truly is in the frame, it scores near 1, and no
    other place in the frame, nor another waypoint's template, comes close.

    Measured (seed 0, 21 frames): peak within 0.73 px (0.15 m) of the truth (the integer-pixel peak
    rounds each axis by up to 0.5); true place 0.932-0.993; best place more than 2 m (10 px) from
    it 0.49-0.754 (wp4's street repeats); the other six templates' best 0.467-0.705; true place
    minus best elsewhere at least 0.198."""
    cam = CameraModel.default(300, 300)
    renderer = Renderer(paper.world, cam, seed=2)
    centre = np.array([149.5, 149.5])
    for i, wp in enumerate(paper.mission.waypoints):
        a, r = math.radians(51.0 * i + yaw_deg), 1.3 + 1.1 * i
        dn, de = r * math.cos(a), r * math.sin(a)
        pose = Pose(wp.north_m + dn, wp.east_m + de, -100.0, yaw_rad=math.radians(yaw_deg))
        frame = _derotate(renderer.render(pose, t_s=0.0), pose.yaw_rad)
        # North-up, the waypoint is de east / dn north of the camera: left and down of the centre.
        truth = centre + np.array([-de / GSD_M_PX, dn / GSD_M_PX])
        peak, score = _peak(frame, wp.landmark.template)
        what = f"{wp.name} yaw {yaw_deg}: peak {peak}, truth {truth}, score {score:.3f}"
        assert np.linalg.norm(peak - truth) <= 1.0, what
        assert score >= 0.90, what
        elsewhere = _best_elsewhere(frame, wp.landmark.template, truth, 10.0)
        assert elsewhere <= 0.80 and score - elsewhere >= 0.15, (what, elsewhere)
        others = max(_peak(frame, w.landmark.template)[1] for w in paper.mission.waypoints if w is not wp)
        assert others <= 0.75, (what, others)


def test_frame_20_m_away_peaks_where_the_landmark_is_not_at_the_centre(paper):
    """20 m off each waypoint (north-up) the landmark is still in view, 100 px from the centre, and
    NCC finds it there; the frame's centre (where the waypoint would be, were the vehicle over it)
    scores nothing. Measured (seed 0): peak 0.0 px from the truth, 0.968-0.997; the centre -0.145
    to 0.085; best place more than 2 m from the truth 0.504-0.74."""
    cam = CameraModel.default(300, 300)
    renderer = Renderer(paper.world, cam, seed=3)
    centre = np.array([149.5, 149.5])
    offset_n, offset_e = 12.0, -16.0  # 20 m away
    for wp in paper.mission.waypoints:
        frame = renderer.render(Pose(wp.north_m + offset_n, wp.east_m + offset_e, -100.0), t_s=0.0)
        peak, score = _peak(frame, wp.landmark.template)
        truth = centre + np.array([-offset_e / GSD_M_PX, offset_n / GSD_M_PX])
        assert np.linalg.norm(peak - truth) <= 1.0, f"{wp.name}: peak {peak}, truth {truth}"
        assert score >= 0.90, (wp.name, score)
        res = cv2.matchTemplate(frame, wp.landmark.template, cv2.TM_CCOEFF_NORMED)
        corner = (centre - (wp.landmark.template.shape[1] - 1) / 2.0).astype(int)
        assert res[corner[1], corner[0]] <= 0.25, (wp.name, res[corner[1], corner[0]])
        assert _best_elsewhere(frame, wp.landmark.template, truth, 10.0) <= 0.80
