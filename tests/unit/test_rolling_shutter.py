"""A rolling shutter and the rotation blur (issue 19 item 3) against projection truth.

A straight north-south kerb seen from 100 m at yaw 0 is a vertical line in the image: a point at
east offset ``e`` from the nadir is at column u = cx + f tan(roll + atan(e / h)) whatever its
row (roll only turns the camera about its image y axis). Under a rolling shutter row v is seen
at roll(t_v), t_v = t_exp + (v - (H - 1) / 2) X / (H - 1): a roll rate shears the kerb by
f X d(roll)/dt pixels from the first row to the last, a changing rate bends it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.core.raster import GeoRaster
from streetnavd.onboard.camera.sources import SimCameraSource
from streetnavd.sim.city import World
from streetnavd.sim.render import Renderer, SensorEffects

GSD = 0.1
HALF_M = 50.0
KERBS_E_M = (0.0, 12.0)  # east offsets of the two kerbs from the nadir
ALT_M = 100.0
GROUND_DN, KERB_DN = 40, 220


@pytest.fixture(scope="module")
def kerb_world() -> World:
    """Dark ground with two bright kerbs 0.6 m wide running north-south."""
    n_px = round(2 * HALF_M / GSD)
    raster = GeoRaster(HALF_M - GSD / 2, -HALF_M + GSD / 2, GSD, n_px, n_px)
    gray = np.full((n_px, n_px), GROUND_DN, np.uint8)
    for e in KERBS_E_M:
        c, _ = raster.to_pixel(0.0, e)
        gray[:, round(float(c)) - 3 : round(float(c)) + 3] = KERB_DN
    return World.from_arrays(gray, np.zeros((n_px, n_px), np.uint8), raster)


def _kerb_columns(img: np.ndarray, near_u: np.ndarray, half_px: int = 7) -> np.ndarray:
    """The kerb's column in every row: the intensity centroid within ``half_px`` of ``near_u``."""
    out = np.empty(img.shape[0])
    for v in range(img.shape[0]):
        u0 = round(float(near_u[v]))
        win = img[v, u0 - half_px : u0 + half_px + 1].astype(np.float64) - GROUND_DN
        w = np.clip(win, 0.0, None)
        out[v] = u0 - half_px + (w * np.arange(w.size)).sum() / w.sum()
    return out


def _expected_u(cam: CameraModel, roll_rad: np.ndarray, e_m: float) -> np.ndarray:
    return cam.cx_px + cam.fx_px * np.tan(roll_rad + math.atan(e_m / ALT_M))


def _row_times(h: int, t_exp: float, readout_s: float) -> np.ndarray:
    return t_exp + (np.arange(h) - (h - 1) / 2.0) * readout_s / (h - 1)


def test_a_roll_rate_during_the_readout_shears_the_kerb_by_f_times_the_turn(kerb_world):
    cam = CameraModel.default(300, 300)
    r = Renderer(kerb_world, cam, effects=SensorEffects.none())
    rate_rad_s, readout_s, roll0 = math.radians(40.0), 0.020, math.radians(2.0)
    roll_rows = roll0 + rate_rad_s * (_row_times(cam.height_px, 0.0, readout_s))
    rows = np.zeros((cam.height_px, 6))
    rows[:, 2], rows[:, 3] = -ALT_M, roll_rows
    pose = Pose(0.0, 0.0, -ALT_M, roll0)
    rolling = r.render(pose, row_poses=rows, clean=True)
    global_ = r.render(pose, clean=True)
    inner = slice(5, -5)  # the centroid window needs the whole kerb in the row
    for e in KERBS_E_M:
        want = _expected_u(cam, roll_rows, e)
        got = _kerb_columns(rolling, want)
        # Measured: within 0.004 px of the truth in every row at the nadir, 0.015 px at 12 m east.
        assert np.abs(got - want)[inner].max() < 0.05
        # The shear itself: f * rate * readout / cos^2 = 6.99 px (nadir), 7.15 px (12 m) from the
        # first row to the last.
        shear = got[-1] - got[0]
        assert shear == pytest.approx(cam.fx_px * rate_rad_s * readout_s / math.cos(roll0 + math.atan(e / ALT_M)) ** 2,
                                      abs=0.1)
        assert shear > 6.5
        # The global shutter sees the same kerb straight, at the centre row's roll.
        flat = _kerb_columns(global_, np.full(cam.height_px, _expected_u(cam, np.array(roll0), e)))
        assert np.ptp(flat[inner]) < 0.05
        assert np.abs(flat - _expected_u(cam, np.array(roll0), e))[inner].max() < 0.05


def test_one_pose_for_every_row_is_the_global_shutter(kerb_world):
    cam = CameraModel.default(300, 300)
    r = Renderer(kerb_world, cam, effects=SensorEffects.none())
    pose = Pose(1.5, -2.0, -ALT_M, 0.04, -0.03, 0.3)
    rows = np.tile([pose.north_m, pose.east_m, pose.down_m, pose.roll_rad, pose.pitch_rad, pose.yaw_rad],
                   (cam.height_px, 1))
    a = r.render(pose, clean=True).astype(int)
    b = r.render(pose, row_poses=rows, clean=True).astype(int)
    # Only float rounding between the two ray rotations (measured: 1 grey level at one pixel).
    assert np.abs(a - b).max() <= 1
    assert (a != b).mean() < 1e-3
    with pytest.raises(ValueError, match="one pose per image row"):
        r.render(pose, row_poses=rows[:-1])


class _Truth:
    """A hovering vehicle whose roll swings like the vibration (5 deg at 1.9 Hz: up to 60 deg/s),
    stepped 10 ms per call as the simulator's ticks."""

    AMP_RAD, FREQ_HZ = math.radians(5.0), 1.9

    def __init__(self):
        self.k = 0

    def roll(self, t_s):
        return self.AMP_RAD * np.sin(2 * math.pi * self.FREQ_HZ * np.asarray(t_s))

    def __call__(self):
        t = 0.01 * self.k
        self.k += 1
        return t, Pose(0.0, 0.0, -ALT_M, float(self.roll(t))), (0.0, 0.0, 0.0)


def _fly(world: World, rolling_shutter_s: float, latency_s: float = 0.05, n_ticks: int = 60):
    cam = CameraModel.default(300, 300)
    truth = _Truth()
    src = SimCameraSource(Renderer(world, cam, effects=SensorEffects.none()), truth, fps=20.0,
                          latency_s=latency_s, rolling_shutter_s=rolling_shutter_s)
    got = []
    for _ in range(n_ticks):
        f = src.latest()
        if f is not None:
            got.append((f, src.exposure_of(f)))
    return cam, truth, got


def test_the_camera_renders_each_row_from_the_truth_at_its_time(kerb_world):
    readout_s = 0.020
    cam, truth, frames = _fly(kerb_world, readout_s)
    assert len(frames) >= 8
    worst_global_px = 0.0
    for frame, (t_exp, pose_exp) in frames:
        # The bookkeeping: the exposure is the centre row's time and the truth then, the latency
        # counted from it (each frame arrives 50 ms after, long after its last row).
        assert frame.t_s - t_exp == pytest.approx(0.05, abs=1e-9)
        assert pose_exp.roll_rad == pytest.approx(float(truth.roll(t_exp)), abs=1e-12)
        want = _expected_u(cam, truth.roll(_row_times(cam.height_px, t_exp, readout_s)), 0.0)
        got = _kerb_columns(frame.image, want)
        # Measured: within 0.084 px, the linear interpolation between 10 ms ticks of the truth
        # (dt^2 / 8 * A (2 pi f)^2 * f_px = 0.078 px for this swing; 0.02 px for the sim's 7 deg).
        assert np.abs(got - want)[5:-5].max() < 0.15
        centre = np.full(cam.height_px, _expected_u(cam, np.array(pose_exp.roll_rad), 0.0))
        worst_global_px = max(worst_global_px, float(np.abs(got - centre)[5:-5].max()))
    # What a global shutter would have shown is off by up to half the shear (5 px at the peak rate).
    assert worst_global_px > 3.0


def test_without_a_rolling_shutter_frames_are_the_global_shutters(kerb_world):
    cam, _truth, frames = _fly(kerb_world, 0.0, n_ticks=30)
    r = Renderer(kerb_world, cam, effects=SensorEffects.none())
    assert frames
    for frame, (t_exp, pose_exp) in frames:
        assert np.array_equal(frame.image, r.render(pose_exp, t_s=t_exp, velocity_ned_m_s=(0.0, 0.0, 0.0)))


def test_the_last_row_is_read_before_the_frame_arrives(kerb_world):
    # A latency shorter than half the readout: the frame waits for its last row.
    _cam, _truth, frames = _fly(kerb_world, 0.040, latency_s=0.0, n_ticks=30)
    assert frames
    for frame, (t_exp, _pose) in frames:
        assert frame.t_s - t_exp == pytest.approx(0.020, abs=1e-9)


def test_rotation_blur_is_the_flow_of_the_turn_over_the_exposure(kerb_world):
    cam = CameraModel.default(300, 300)
    effects = SensorEffects(read_noise_dn=0, shot_noise_gain=0, exposure_wander=0, offset_wander_dn=0,
                            vignetting=0, motion_blur=True, rotation_blur=True, exposure_time_s=0.005)
    r = Renderer(kerb_world, cam, effects=effects)
    pose = Pose(0.0, 0.0, -ALT_M)
    rate = math.radians(60.0)
    # Roll turns the view across the image (u), pitch along it (v): f * rate * exposure = 2.6 px
    # (nose up: the belly camera looks forward, the ground moves back, down the image).
    du, dv = r.rotation_flow_px(pose, (rate, 0.0, 0.0))
    assert du == pytest.approx(cam.fx_px * math.tan(rate * 0.005), rel=1e-3) and abs(dv) < 1e-6
    du, dv = r.rotation_flow_px(pose, (0.0, rate, 0.0))
    assert dv == pytest.approx(cam.fy_px * math.tan(rate * 0.005), rel=1e-3) and abs(du) < 1e-6
    # The kerb (a vertical line) is smeared by a roll rate, not by a pitch rate.
    def width(img):
        prof = np.clip(img[50:250].astype(float).mean(axis=0) - GROUND_DN, 0, None)[130:170]
        x = np.arange(prof.size)
        m = (prof * x).sum() / prof.sum()
        return math.sqrt((prof * (x - m) ** 2).sum() / prof.sum())

    still = width(r.render(pose, velocity_ned_m_s=(0.0, 0.0, 0.0)))
    rolled = width(r.render(pose, velocity_ned_m_s=(0.0, 0.0, 0.0), attitude_rates_rad_s=(rate, 0.0, 0.0)))
    pitched = width(r.render(pose, velocity_ned_m_s=(0.0, 0.0, 0.0), attitude_rates_rad_s=(0.0, rate, 0.0)))
    assert rolled > still + 0.3
    assert pitched == pytest.approx(still, abs=0.05)
