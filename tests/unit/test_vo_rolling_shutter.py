"""VO under a rolling shutter against truth: rendered frames whose rows see the camera turning.

Each frame's rows are rendered from the pose at their own time (``Renderer.render(row_poses=)``,
as SimCameraSource does), row 0 first over the readout, the frame's time the centre row's. The
vehicle flies north at 10 m/s, 100 m up, wobbling (the 7 deg vibration's body rates are tens of
deg/s). VO gets the true attitude and height at each frame's time, so what is left is the
shutter: with its model (the body rates given, the camera's ``readout_s``) the increments are as
good as a global shutter's; with one rotation per frame they are off by decimetres and frames
fail. (At a constant rate every frame is sheared alike and the increments hardly notice: it is
the change of the rates between the keyframe and the frame that VO reads as motion.)
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from streetnavd.core.geometry import (
    CameraModel,
    Pose,
    body_rates_from_euler_rates,
    rotation_ned_from_body,
    rotations_from_vectors,
)
from streetnavd.core.vo import VisualOdometry
from streetnavd.sim.render import Renderer, SensorEffects

ALT_M = 100.0
SPEED_M_S = 10.0
FPS = 20.0
READOUT_S = 0.020
#: The wobble: roll and pitch swing 5 deg at 1 Hz, a quarter period apart (31 deg/s at the peak,
#: the rates turning through a full circle in the 20 frames), the heading turning slowly.
WOBBLE_RAD, WOBBLE_HZ, YAW_RATE = math.radians(5.0), 1.0, math.radians(5.0)
N_FRAMES = 20


def _pose_at(t_s: float) -> np.ndarray:
    """The truth (north, east, down, roll, pitch, yaw) at ``t_s``: flying north, wobbling."""
    ph = 2 * math.pi * WOBBLE_HZ * t_s
    return np.array([SPEED_M_S * t_s, 30.0, -ALT_M, WOBBLE_RAD * math.sin(ph), WOBBLE_RAD * math.cos(ph),
                     0.4 + YAW_RATE * t_s])


def _euler_rates_at(t_s: float) -> tuple[float, float, float]:
    w = 2 * math.pi * WOBBLE_HZ
    ph = w * t_s
    return WOBBLE_RAD * w * math.cos(ph), -WOBBLE_RAD * w * math.sin(ph), YAW_RATE


@pytest.fixture(scope="module")
def frames(world0):
    """(t, truth at t, image) of a rolling-shutter camera, rendered once for the module."""
    cam = CameraModel.default(300, 300)
    rend = Renderer(world0, cam, effects=SensorEffects.none(), terrain=None)
    offsets = (np.arange(cam.height_px) - (cam.height_px - 1) / 2.0) * READOUT_S / (cam.height_px - 1)
    out = []
    for k in range(N_FRAMES):
        t = k / FPS
        rows = np.stack([_pose_at(t + dt) for dt in offsets])
        truth = _pose_at(t)
        img = rend.render(Pose(*truth), row_poses=rows, clean=True)
        out.append((t, truth, img))
    return cam, out


def _fly(cam, frames, with_rates: bool):
    vo = VisualOdometry(cam)
    errs, failed = [], 0
    prev = None
    for t, truth, img in frames:
        roll, pitch, yaw = truth[3:6]
        rates = body_rates_from_euler_rates(roll, pitch, *_euler_rates_at(t)) if with_rates else None
        r = vo.step(img, roll, pitch, yaw, ALT_M, t, body_rates_rad_s=rates)
        if prev is not None:
            if r.ok:
                errs.append(np.linalg.norm(r.delta_ned_m - (truth[:3] - prev)))
            else:
                failed += 1
        prev = truth[:3]
    return np.array(errs), failed


def test_the_row_rotation_is_the_attitude_at_the_rows_time():
    # The convention against the Euler angles themselves: the body turned by its rates for dt
    # is the attitude whose Euler angles moved by the Euler rates for dt (to first order).
    cam = dataclasses.replace(CameraModel.default(300, 300), readout_s=READOUT_S)
    vo = VisualOdometry(cam)
    roll, pitch, yaw = 0.1, -0.08, 1.2
    roll_rate, pitch_rate, yaw_rate = math.radians(30.0), math.radians(-25.0), math.radians(5.0)
    rates = body_rates_from_euler_rates(roll, pitch, roll_rate, pitch_rate, yaw_rate)
    vo._set_row_turn(rates)
    r0 = vo._r_ned_from_cam(roll, pitch, yaw)
    rows = np.array([0.0, 149.5, 299.0])
    got = vo._row_rotations(r0, rows)
    for v, r in zip(rows, got, strict=True):
        dt = (v - 149.5) * READOUT_S / 299.0
        want = vo._r_ned_from_cam(roll + roll_rate * dt, pitch + pitch_rate * dt, yaw + yaw_rate * dt)
        # 10 ms at ~40 deg/s: 7 mrad turned, second-order residue ~ 1e-5 (0.005 px at f = 500).
        assert np.abs(r - want).max() < 3e-5
        assert dt == 0.0 or np.abs(r0 - want).max() > 3e-3  # the single rotation is off by the turn
    # The Rodrigues formula against a rotation about one axis.
    rz = rotations_from_vectors(np.array([[0.0, 0.0, 0.3], [0.0, 0.0, 0.0]]))
    assert np.allclose(rz[0], rotation_ned_from_body(0.0, 0.0, 0.3)) and np.allclose(rz[1], np.eye(3))
    # No rates, or a global shutter: the frame's one rotation, unchanged.
    vo._set_row_turn(None)
    assert vo._row_rotations(r0, rows) is r0
    vo_global = VisualOdometry(CameraModel.default(300, 300))
    vo_global._set_row_turn(rates)
    assert vo_global._row_rotations(r0, rows) is r0


def test_vo_with_the_shutter_model_measures_the_increments_of_a_wobbling_camera(frames):
    cam, fr = frames
    rs_cam = dataclasses.replace(cam, readout_s=READOUT_S)
    errs, failed = _fly(rs_cam, fr, with_rates=True)
    # Measured: 19 of 19 increments (0.5 m each), error median 14 mm, max 46 mm: what VO gives
    # on the same path with a global shutter (median 18, max 48 mm: the roofs' parallax).
    assert failed == 0 and len(errs) == N_FRAMES - 1
    assert np.median(errs) < 0.03 and errs.max() < 0.07
    # One rotation per frame, the same frames: the camera's turn over the readout (f w X, up to
    # 5 px top to bottom) is read as motion where the rates differ from the keyframe's.
    # Measured: 4 frames failed, error median 0.21 m, max 0.48 m.
    errs_off, failed_off = _fly(rs_cam, fr, with_rates=False)
    assert failed_off + len(errs_off) == N_FRAMES - 1
    assert failed_off >= 2 and np.median(errs_off) > 0.1 and errs_off.max() > 0.3
    # A global-shutter camera model given the rates ignores them: the same as without.
    errs_global, failed_global = _fly(cam, fr, with_rates=True)
    assert failed_global == failed_off and np.array_equal(errs_global, errs_off)


def _straight(world0, rolling: bool):
    """60 frames flying straight (10 m/s at yaw 0.4, level: no turn), rows from their own time."""
    cam = CameraModel.default(300, 300)
    rend = Renderer(world0, cam, effects=SensorEffects.none(), terrain=None)
    offsets = (np.arange(cam.height_px) - (cam.height_px - 1) / 2.0) * READOUT_S / (cam.height_px - 1)
    d = np.array([math.cos(0.4), math.sin(0.4)])

    def pose(t):
        return np.array([-100.0 + SPEED_M_S * t * d[0], 30.0 + SPEED_M_S * t * d[1], -ALT_M, 0.0, 0.0, 0.4])

    frames = []
    for k in range(60):
        t = k / FPS
        rows = np.stack([pose(t + dt) for dt in offsets]) if rolling else None
        frames.append((t, rend.render(Pose(*pose(t)), row_poses=rows, clean=True)))
    return cam, frames, float(np.linalg.norm(pose(59 / FPS)[:2] - pose(0.0)[:2])), d


def _length_error(cam, frames, truth_m, d) -> float:
    vo = VisualOdometry(cam)
    total = np.zeros(3)
    for t, img in frames:
        r = vo.step(img, 0.0, 0.0, 0.4, ALT_M, t, body_rates_rad_s=(0.0, 0.0, 0.0))
        assert r.ok or r.reason == "first_frame"
        total += r.delta_ned_m
    return float(total[:2] @ d / truth_m - 1.0)


def test_the_cameras_travel_during_the_readout_is_no_longer_read_as_a_longer_path(world0):
    # Rows exposed later see the ground from further on: one camera per frame makes the path
    # v X / ((H - 1) GSD) too long (0.33 % at 10 m/s, 20 ms, 0.2 m/px); each row's camera moved
    # by the measured velocity does not. Measured over 29.5 m: global shutter -0.20 %; rolling
    # shutter without the model +0.20 %, with it -0.14 %.
    cam, global_frames, truth_m, d = _straight(world0, rolling=False)
    _cam, rolling_frames, _truth, _d = _straight(world0, rolling=True)
    rs_cam = dataclasses.replace(cam, readout_s=READOUT_S)
    base = _length_error(cam, global_frames, truth_m, d)
    assert abs(base) < 0.004
    assert _length_error(cam, rolling_frames, truth_m, d) - base > 0.0025
    assert abs(_length_error(rs_cam, rolling_frames, truth_m, d) - base) < 0.001
