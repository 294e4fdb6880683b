"""The camera's latency measured from the images (core/time_offset.py), against simulator truth.

Frames of the seed-0 city are rendered from a vibrating flight (7 deg, 6 m/s, 100 m) and stamped
``latency`` (plus 0-3 ms of jitter) after their exposure, as a capture pipeline stamps them on
arrival; the attitude comes at 50 Hz with the AHRS's white noise.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel, Pose, project_ned
from streetnavd.core.time_offset import TimeOffsetEstimator, image_shift_px, rotation_shift_px
from streetnavd.onboard.attitude_history import AttitudeHistory
from streetnavd.sim.render import Renderer
from streetnavd.sim.trajectory import straight_segment

JITTER_S = 0.003
SMOOTH = 1


def _fly(world, latency_s: float, seconds: float = 15.0, vibration_deg: float = 7.0, seed: int = 1,
         initial_latency_s: float = 0.0):
    cam = CameraModel.default(300, 300)
    traj = straight_segment((-100.0, 50.0), 0.3, 6.0, int(100 * seconds), 100.0, 100.0, vibration_deg, seed=seed)
    rend = Renderer(world, cam, seed=seed)
    hist = AttitudeHistory()
    est = TimeOffsetEstimator(cam, initial_latency_s=initial_latency_s)
    rng = np.random.default_rng(seed + 10)
    in_flight: list[tuple[float, np.ndarray]] = []
    used = []
    for k, s in enumerate(traj):  # 100 Hz truth: attitude at 50 Hz, frames at 20 Hz
        p = s.pose
        if k % 2 == 0:
            noise = rng.normal(0.0, math.radians(0.05), 2)
            hist.add(s.t_s, p.roll_rad + noise[0], p.pitch_rad + noise[1], p.yaw_rad)
        if k % 5 == 0:
            img = rend.render(p, t_s=s.t_s, velocity_ned_m_s=s.velocity_ned_m_s)
            in_flight.append((s.t_s + latency_s + rng.uniform(0.0, JITTER_S), img))
        while in_flight and in_flight[0][0] <= s.t_s:
            stamp, img = in_flight.pop(0)
            est.observe(img, stamp, lambda t: hist.at_many(t, smooth=SMOOTH))
            used.append(est.latency_s)
    return est, used


def test_the_shift_of_the_picture_is_measured_in_the_direction_it_moved():
    rng = np.random.default_rng(0)
    a = cv2.GaussianBlur((rng.random((150, 150)) * 255).astype(np.uint8), (0, 0), 2)
    b = cv2.warpAffine(a, np.float32([[1, 0, 3.0], [0, 1, -2.0]]), (150, 150))
    dx, dy, response = image_shift_px(a, b, cv2.createHanningWindow((150, 150), cv2.CV_32F))
    assert dx == pytest.approx(3.0, abs=0.1) and dy == pytest.approx(-2.0, abs=0.1) and response > 0.5


def test_the_rotation_shift_is_where_a_far_ground_point_moves_in_the_image():
    cam = CameraModel.default(300, 300)
    before = np.array([[0.02, -0.05, 0.3]])
    after = np.array([[0.05, -0.01, 0.32]])
    # A point far below the camera (pure rotation: translation does not matter at that range).
    p0, p1 = (Pose(0.0, 0.0, -1e6, *before[0]), Pose(0.0, 0.0, -1e6, *after[0]))
    ground = np.array([[0.0, 0.0, 0.0]])
    centre = np.array([cam.cx_px, cam.cy_px])
    ray = p0.r_ned_from_cam()[:, 2]  # the point the centre saw first
    point = np.array([[0.0, 0.0, -1e6]]) + ray * 1e6 / ray[2]
    uv0 = project_ned(cam, p0, point)[0]
    uv1 = project_ned(cam, p1, point)[0]
    assert uv0 == pytest.approx(centre, abs=1e-3)
    assert rotation_shift_px(cam, before, after)[0] == pytest.approx(uv1 - uv0, abs=0.02)
    assert ground.shape == (1, 3)


@pytest.mark.parametrize("latency_s", [0.0, 0.07, 0.12])
@pytest.mark.slow
def test_the_latency_is_measured_from_the_vibration(world0, latency_s):
    est, used = _fly(world0, latency_s)
    truth = latency_s + JITTER_S / 2.0
    print(f"\nlatency {truth * 1e3:.1f} ms: measured {est.estimate_s * 1e3:.2f} ms, std {est.std_s * 1e3:.2f} ms")
    assert est.confident
    assert abs(est.estimate_s - truth) < 0.002
    assert est.std_s < 0.005
    assert used[-1] == est.estimate_s
    # Until the window holds enough frame pairs, the configured latency (0) is used.
    assert used[:50] == [0.0] * 50


def test_without_vibration_nothing_is_measured_and_the_configured_latency_stays(world0):
    est, used = _fly(world0, 0.08, seconds=8.0, vibration_deg=0.0, initial_latency_s=0.05)
    assert not est.trusted
    assert set(used) == {0.05}


def test_at_many_is_at_for_many_times_and_smoothing_keeps_the_timing():
    hist = AttitudeHistory()
    for k in range(60):  # 50 Hz: a ramp in roll, a sine in pitch, yaw across +-pi
        t = 0.02 * k
        hist.add(t, 0.1 * t, 0.05 * math.sin(2 * math.pi * 1.5 * t), math.remainder(3.0 + 0.5 * t, 2 * math.pi),
                 (0.1, 0.0, 0.5))
    times = np.array([0.031, 0.5, 0.777, 1.1, 1.18 + 0.05])
    many = hist.at_many(times)
    for t, row in zip(times, many, strict=True):
        one = hist.at(float(t))
        assert row[:2] == pytest.approx([one.roll_rad, one.pitch_rad], abs=1e-9)
        assert math.remainder(row[2] - one.yaw_rad, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    # The filter is zero-phase: a ramp comes through unchanged away from the ends, and a 1.5 Hz
    # sine is neither delayed nor advanced (its zero crossing stays put), only 3 % smaller.
    smooth = hist.at_many(np.array([0.5, 0.7]), smooth=2)
    assert smooth[:, 0] == pytest.approx(0.1 * np.array([0.5, 0.7]), abs=1e-9)
    zero = 1.0 / 1.5  # pitch crosses zero here
    assert hist.at_many(np.array([zero]), smooth=2)[0, 1] == pytest.approx(0.0, abs=2e-4)
