"""Ground relief: zero at take-off, smooth, metres over a mission; the camera sees it."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.sim.render import Renderer
from streetnavd.sim.terrain import RELIEF_STD_M, terrain_for


def test_relief_is_zero_at_take_off_smooth_and_metres_high():
    stds = []
    for seed in range(20):
        t = terrain_for(seed, (12.0, -40.0))
        assert t.height_m(12.0, -40.0) == pytest.approx(0.0, abs=1e-12)
        grid = np.array([t.height_m(n, e) for n in range(-300, 300, 20) for e in range(-300, 300, 20)])
        stds.append(grid.std())
        # Over one camera footprint (60 m) the slope stays gentle.
        assert abs(t.height_m(0.0, 30.0) - t.height_m(0.0, -30.0)) < 6.0
    assert float(np.mean(stds)) == pytest.approx(RELIEF_STD_M, rel=0.35)
    assert terrain_for(3, (0.0, 0.0)).height_m(50.0, 50.0) == terrain_for(3, (0.0, 0.0)).height_m(50.0, 50.0)


class _Hill:
    def height_m(self, north_m: float, east_m: float) -> float:
        return 3.0


def test_the_camera_is_at_its_height_above_the_local_ground(world0):
    cam = CameraModel.default(120, 120)
    pose = Pose(10.0, 20.0, -100.0, 0.01, -0.02, 0.4)
    on_hill = Renderer(world0, cam, seed=3, terrain=_Hill()).render(pose, t_s=1.0)
    lower = Renderer(world0, cam, seed=3).render(dataclasses.replace(pose, down_m=-97.0), t_s=1.0)
    flat = Renderer(world0, cam, seed=3).render(pose, t_s=1.0)
    assert np.array_equal(on_hill, lower)
    assert not np.array_equal(on_hill, flat)


class _Slope:
    """Ground rising 5 % to the east (a steep city street), zero at east 20 m."""

    def height_m(self, north_m: float, east_m: float) -> float:
        return 0.05 * (east_m - 20.0)


def test_a_footprint_on_a_slope_is_seen_as_a_slope(world0):
    """Every ground pixel's ray meets the relief where the relief is, not a flat ground at the
    nadir's height: the ground point's depth below the camera is the camera's height less the
    relief there (to a few centimetres: one fixed-point step on a smooth relief)."""
    cam = CameraModel.default(200, 200)
    pose = Pose(10.0, 20.0, -100.0, 0.03, -0.02, 0.4)
    rend = Renderer(world0, cam, seed=3, terrain=_Slope())
    cols, rows, z_hit, _wall = rend.surface_points(pose)  # pose: its nadir ground is at 0 here
    north, east = world0.raster.to_ned(cols, rows)
    ray = cv2.transform(rend._rays, pose.r_ned_from_cam().astype(np.float32))
    horiz = np.hypot(ray[..., 0], ray[..., 1]) / ray[..., 2]  # metres across per metre down
    across = np.hypot(north - pose.north_m, east - pose.east_m)
    depth = across / np.maximum(horiz, 1e-9)
    ground = (z_hit == 0) & (horiz > 0.05)
    want = 100.0 - np.vectorize(_Slope().height_m)(north, east)
    err = np.abs(depth - want)[ground]
    assert ground.sum() > 1000
    assert float(np.median(err)) < 0.05 and float(err.max()) < 0.3
    # Flat-at-the-nadir rendering would be off by the relief itself: up to 0.05 * 30 m = 1.5 m.
    assert float(np.abs(want - 100.0)[ground].max()) > 1.0
