"""The AHRS tilt error's share of the position error: the formula against the matcher itself.

A camera-derived position carries ``h * tilt error`` (VO and fixes alike), so the sim report
gives it apart. Here a frame rendered from a known pose is matched with a roll and pitch that
are off, and the fix's error must be what ``tilt_offset_ne`` predicts, sign and size.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.analysis.evaluation import tilt_offset_ne
from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.core.landmark import LandmarkMatcher
from streetnavd.sim.render import Renderer


def test_level_and_exact_attitude_has_no_offset():
    pose = Pose(0.0, 0.0, -100.0, 0.02, -0.03, 1.0)
    assert tilt_offset_ne((0.02, -0.03, 1.0, 100.0), pose) == pytest.approx((0.0, 0.0), abs=1e-12)


def test_pitch_read_high_puts_the_estimate_behind_heading_north():
    pose = Pose(0.0, 0.0, -100.0, 0.0, 0.0, 0.0)
    n, e = tilt_offset_ne((0.0, 0.01, 0.0, 100.0), pose)
    assert n == pytest.approx(-100 * math.tan(0.01)) and e == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(("d_roll_deg", "d_pitch_deg"), [(0.5, 0.0), (0.0, -0.5), (0.4, 0.4)])
def test_a_fix_with_a_wrong_tilt_is_off_by_the_predicted_offset(paper, d_roll_deg, d_pitch_deg):
    cam = CameraModel.default(300, 300)
    wp = paper.mission.waypoints[0]
    lm = wp.landmark
    m = LandmarkMatcher(cam, lm.template, lm.gsd_m_px, lm.street_width_m, wp.north_m, wp.east_m)
    rend = Renderer(paper.world, cam, seed=5)
    rng = np.random.default_rng(1)
    misses = []
    for k in range(6):
        pose = Pose(wp.north_m + rng.normal(0, 3), wp.east_m + rng.normal(0, 3), -100.0,
                    rng.normal(0, 0.03), rng.normal(0, 0.03), rng.uniform(-math.pi, math.pi))
        roll, pitch = pose.roll_rad + math.radians(d_roll_deg), pose.pitch_rad + math.radians(d_pitch_deg)
        m.reset()
        fix = m.match(rend.render(pose, t_s=0.1 * k), roll, pitch, pose.yaw_rad, 100.0,
                      pose.north_m, pose.east_m, np.eye(2) * 4.0)
        if not fix.accepted:
            continue
        tn, te = tilt_offset_ne((roll, pitch, pose.yaw_rad, 100.0), pose)
        err_n, err_e = fix.north_m - pose.north_m, fix.east_m - pose.east_m
        assert math.hypot(tn, te) > 0.6  # 0.5 deg at 100 m is 0.87 m: the effect is real
        misses.append(math.hypot(err_n - tn, err_e - te))
    assert len(misses) >= 4
    # What is left after the predicted offset is the matcher's own error (0.1-0.2 m).
    assert max(misses) < 0.35, misses
