"""A distorting lens and a rolling shutter (issue 19 item 3): the simulator draws through them, the
navigator's level view (streetnavd.core.vision_geometry.LevelView) undoes both in one resampling."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel
from streetnavd.core.vision_geometry import LevelView, levelling_homography
from streetnavd.sim.lens import CalibrationErrorConfig, LensDistortionConfig, true_camera, with_lens_distortion


def _undistorted(cam: CameraModel, image: np.ndarray) -> np.ndarray:
    """The frame as the pinhole camera with the same K sees it: the level view at zero roll and pitch."""
    return LevelView(cam, 0.0, 0.0).warp(image, np.eye(3), (cam.width_px, cam.height_px),
                                         border_mode=cv2.BORDER_REPLICATE)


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
    fixed = np.abs(_undistorted(cam, recorded).astype(float) - pinhole)[inner].mean()
    # Measured (mean |difference| from the pinhole picture, grey levels): k1 -0.1: 4.0 recorded,
    # 1.05 undistorted; k1 -0.3: 11.8 -> 1.20 (what is left is the two resamplings' blur: the
    # lens drawn by one here, undone by the other).
    assert bent > 3.5
    assert fixed < 0.3 * bent and fixed < 1.5


def test_without_distortion_the_frame_is_passed_through_untouched():
    cam = CameraModel.default()
    img = _straight_lines_image(cam)
    view = LevelView(cam, 0.02, -0.03)
    assert view.direct  # one warpPerspective, as before the lens was modelled
    h = np.diag([0.5, 0.5, 1.0])
    assert np.array_equal(view.warp(img, h, (150, 150)),
                          cv2.warpPerspective(img, h @ levelling_homography(cam, 0.02, -0.03), (150, 150),
                                              flags=cv2.INTER_LINEAR))



@pytest.mark.parametrize("k1", [-0.1, -0.3])
def test_a_distorted_render_undistorted_by_the_navigator_places_ground_points_on_the_pinhole_render(world0, k1):
    """Issue 19 item 3: the simulated city rendered through the lens and undistorted with its
    calibration (the navigator's level view at zero roll and pitch) sees, at each pixel, the ground point the
    pinhole render sees there. The renderer's own ray-city intersections are carried through the
    undistortion as the frame's grey levels are (bilinear), so this is the frame's geometry without
    the grey levels' aliasing. Measured (300x300, f 500 px, 100 m; k1 -0.1 / -0.3): median 0.012 /
    0.013 px, worst 0.023 / 0.025 px over the 85 % of the frame that is ground; the recorded
    frame's ground points are up to 3.6 / 12.5 px off."""
    from streetnavd.core.geometry import Pose
    from streetnavd.sim.render import Renderer

    pinhole = CameraModel.default()
    lens = CameraModel.default(dist=(k1, 0.02, 3e-4, -2e-4, 0.0))
    pose = Pose(30.0, -20.0, -100.0, 0.0, 0.0, 0.4)
    col_p, row_p, z_p, _ = Renderer(world0, pinhole).surface_points(pose)
    col_d, row_d, z_d, _ = Renderer(world0, lens).surface_points(pose)
    def und(a):
        return LevelView(lens, 0.0, 0.0).warp(a, np.eye(3), (lens.width_px, lens.height_px))

    col_u, row_u = und(col_d), und(row_d)
    z_u = und(z_d.astype(np.float32))  # nonzero where any of the four samples hit a roof or wall
    inner = np.zeros(z_p.shape, bool)
    inner[3:-3, 3:-3] = True
    ground = inner & (z_p == 0.0) & (z_u == 0.0)
    px_per_raster_px = world0.raster.gsd_m_px * pinhole.fx_px / 100.0
    err_px = np.hypot(col_u - col_p, row_u - row_p)[ground] * px_per_raster_px
    bent_px = np.hypot(col_d - col_p, row_d - row_p)[ground] * px_per_raster_px
    assert ground.mean() > 0.3  # most of the frame is checked, not a few pixels
    assert float(bent_px.max()) > 3.0  # the lens really moves the ground points
    assert float(np.median(err_px)) < 0.05 and float(err_px.max()) < 0.3


@pytest.mark.parametrize(("k1", "readout_s", "euler_rates_deg_s"), [
    (-0.3, 0.0, (0.0, 0.0, 0.0)),
    (0.0, 0.020, (20.0, -15.0, 60.0)),
    (-0.3, 0.020, (20.0, -15.0, 60.0)),
    (-0.1, 0.030, (-30.0, 25.0, -40.0)),
])
def test_the_level_view_of_a_tilted_turning_rolling_shutter_frame_lands_on_the_level_pinhole_render(
        world0, k1, readout_s, euler_rates_deg_s):
    """What the landmark matcher and the street-heading meter correlate: a frame taken 10 deg off
    level through the lens, each row at its own attitude (the renderer's rolling shutter, Euler
    angles moving at the given rates), levelled by LevelView from the body rates the gyros give,
    sees at each pixel the ground point a level pinhole camera at the centre row's pose sees.
    Measured (median / worst over the ground pixels): 0.000 / 0.001 px lens only; 0.002 / 0.013 px
    at 20 ms and 60 deg/s of yaw, with or without the lens; 0.004 / 0.030 px at 30 ms. Taking every
    row at the centre row's attitude (the matcher before) leaves 0.9-2.0 px median, 6-12 px worst."""
    import dataclasses
    import math

    from streetnavd.core.geometry import Pose, body_rates_from_euler_rates
    from streetnavd.sim.render import Renderer

    roll, pitch, yaw = math.radians(6.0), math.radians(-8.0), 0.4
    pinhole = CameraModel.default()
    cam = dataclasses.replace(CameraModel.default(dist=(k1, 0.02, 3e-4, -2e-4, 0.0)), readout_s=readout_s)
    rates = np.radians(euler_rates_deg_s)
    dts = cam.row_time_offsets_s(np.arange(cam.height_px))
    n = cam.height_px
    row_poses = np.stack([np.full(n, 30.0), np.full(n, -20.0), np.full(n, -100.0), roll + rates[0] * dts,
                          pitch + rates[1] * dts, yaw + rates[2] * dts], axis=1)
    pose = Pose(30.0, -20.0, -100.0, roll, pitch, yaw)
    col_p, row_p, z_p, _ = Renderer(world0, pinhole).surface_points(Pose(30.0, -20.0, -100.0, 0.0, 0.0, yaw))
    col_d, row_d, z_d, _ = Renderer(world0, cam).surface_points(pose, row_poses if readout_s > 0 else None)
    view = LevelView(cam, roll, pitch, body_rates_from_euler_rates(roll, pitch, *rates))
    assert not view.direct
    size = (cam.width_px, cam.height_px)
    col_l, row_l = (view.warp(a, np.eye(3), size, border_value=np.nan) for a in (col_d, row_d))
    z_l = view.warp(z_d.astype(np.float32), np.eye(3), size, border_value=1.0)
    ground = (z_p == 0.0) & (z_l == 0.0) & np.isfinite(col_l)
    ground[:3], ground[-3:], ground[:, :3], ground[:, -3:] = False, False, False, False
    px_per_raster_px = world0.raster.gsd_m_px * pinhole.fx_px / 100.0
    err_px = np.hypot(col_l - col_p, row_l - row_p)[ground] * px_per_raster_px
    assert ground.mean() > 0.3
    assert float(np.median(err_px)) < 0.05 and float(err_px.max()) < 0.3
    if readout_s > 0:  # the shutter matters: every row at the centre row's attitude is pixels off
        centre = LevelView(dataclasses.replace(cam, readout_s=0.0), roll, pitch)
        col_c, row_c = (centre.warp(a, np.eye(3), size, border_value=np.nan) for a in (col_d, row_d))
        ok = ground & np.isfinite(col_c)
        assert float(np.median(np.hypot(col_c - col_p, row_c - row_p)[ok] * px_per_raster_px)) > 0.5


def test_the_sim_camera_has_a_lens_and_a_20_ms_rolling_shutter_by_default():
    """Issue 19 item 3: the new defaults of `streetnavd sim` (and tools/evaluate.py, which takes the
    same options), and the switches back to a pinhole global-shutter camera."""
    from streetnavd.cli import build_parser
    from streetnavd.commands.sim import vehicle_options
    from streetnavd.sim.closed_loop import SimOptions

    p = build_parser()
    opts = vehicle_options(p.parse_args(["sim"]))
    assert opts["lens_distortion"] is True and opts["rolling_shutter_s"] == pytest.approx(0.020)
    assert SimOptions().lens_distortion is True and SimOptions().rolling_shutter_s == pytest.approx(0.020)
    old = vehicle_options(p.parse_args(["sim", "--no-lens-distortion", "--rolling-shutter-ms", "0"]))
    assert old["lens_distortion"] is False and old["rolling_shutter_s"] == 0.0
    assert vehicle_options(p.parse_args(["sim", "--lens-distortion"]))["lens_distortion"] is True  # still accepted
