"""Frames and the pinhole camera against hand-computed truth (FORMATS.md section 1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.core.geometry import (
    CameraModel,
    Pose,
    body_rates_from_euler_rates,
    euler_from_rotation,
    pixels_to_ground,
    project_ned,
    rotation_ned_from_body,
    wrap_angle_rad,
)


def test_default_camera_gives_0_2_m_per_px_at_100_m_and_33_deg():
    cam = CameraModel.default()
    assert cam.gsd_m_px(100.0) == pytest.approx(0.2)
    assert cam.hfov_deg == pytest.approx(33.4, abs=0.1)
    assert (cam.cx_px, cam.cy_px) == (149.5, 149.5)


def test_yaw_zero_is_north_up_east_right():
    cam = CameraModel.default()
    pose = Pose(0.0, 0.0, -100.0)
    uv = project_ned(cam, pose, np.array([[10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 0.0]]))
    north, east, nadir = uv
    assert nadir == pytest.approx([149.5, 149.5])
    assert north == pytest.approx([149.5, 149.5 - 50.0])  # 10 m north = 50 px up
    assert east == pytest.approx([149.5 + 50.0, 149.5])  # 10 m east = 50 px right


def test_yaw_90_puts_east_up():
    cam = CameraModel.default()
    uv = project_ned(cam, Pose(0, 0, -100, yaw_rad=math.pi / 2), np.array([[0.0, 10.0, 0.0]]))[0]
    assert uv == pytest.approx([149.5, 99.5])


def test_positive_roll_moves_the_nadir_toward_the_right_of_the_image():
    # Right wing down tilts the body z axis (the optical axis) toward the left wing, so the
    # camera looks left of the nadir and the point straight below appears right of the centre.
    cam = CameraModel.default()
    uv = project_ned(cam, Pose(0, 0, -100, roll_rad=math.radians(7)), np.array([[0.0, 0.0, 0.0]]))[0]
    assert uv[0] == pytest.approx(149.5 + 500 * math.tan(math.radians(7)))
    assert uv[1] == pytest.approx(149.5)


@pytest.mark.parametrize("angles", [(0.1, -0.05, 2.0), (-0.12, 0.12, -2.9), (0.0, 0.0, math.pi / 3)])
def test_euler_round_trip(angles):
    r = rotation_ned_from_body(*angles)
    assert r @ r.T == pytest.approx(np.eye(3))
    assert np.linalg.det(r) == pytest.approx(1.0)
    assert euler_from_rotation(r) == pytest.approx(angles)


@pytest.mark.parametrize("dist", [(0, 0, 0, 0, 0), (-0.12, 0.03, 0.001, -0.0005, 0.0)])
def test_back_projection_inverts_projection(dist):
    cam = CameraModel.default(640, 480, dist=dist)
    pose = Pose(12.0, -7.0, -95.0, math.radians(6), math.radians(-4), math.radians(217))
    rng = np.random.default_rng(1)
    uv = np.column_stack([rng.uniform(0, 640, 50), rng.uniform(0, 480, 50)])
    ground = pixels_to_ground(cam, pose, uv, ground_down_m=-3.0)
    assert ground[:, 2] == pytest.approx(-3.0)
    assert project_ned(cam, pose, ground) == pytest.approx(uv, abs=1e-6)


def test_wrap_angle():
    assert wrap_angle_rad(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle_rad(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle_rad(-0.5) == pytest.approx(-0.5)


def test_body_rates_are_the_turn_of_the_body_frame():
    # [w]x = R^T dR/dt for R = rotation_ned_from_body of Euler angles moving at the given rates.
    rpy, rates, h = np.array([0.3, -0.2, 2.5]), np.array([0.7, -0.4, 0.25]), 1e-6
    r0 = rotation_ned_from_body(*(rpy - h * rates))
    r1 = rotation_ned_from_body(*(rpy + h * rates))
    k = rotation_ned_from_body(*rpy).T @ (r1 - r0) / (2 * h)
    want = (k[2, 1], k[0, 2], k[1, 0])
    assert body_rates_from_euler_rates(rpy[0], rpy[1], *rates) == pytest.approx(want, abs=1e-6)
    assert np.allclose(k, -k.T, atol=1e-6)
    # The camera's row times: row 0 first, the centre row at the frame's time.
    cam = CameraModel.default(300, 200)
    assert np.allclose(cam.row_time_offsets_s(np.array([0.0, 99.5, 199.0])), 0.0)
    rs = CameraModel(300, 200, 500.0, 500.0, 149.5, 99.5, readout_s=0.02)
    assert rs.row_time_offsets_s(np.array([0.0, 99.5, 199.0])) == pytest.approx([-0.01, 0.0, 0.01])
