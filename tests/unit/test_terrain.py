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


def test_a_city_on_hills_reaches_its_relief_with_a_few_steps():
    """relief_for: zero at take-off, the largest height over the area is the relief asked for,
    three steps of 5-25 % of it, and slopes a city has (median under 15 %)."""
    from streetnavd.sim.terrain import RELIEF_STEPS, relief_for

    box = (-250.0, 250.0, -250.0, 250.0)
    for seed in range(5):
        t = relief_for(seed, (10.0, -20.0), 20.0, box)
        assert t.height_m(10.0, -20.0) == pytest.approx(0.0, abs=1e-9)
        nn, ee = np.meshgrid(np.arange(-250.0, 250.1, 10.0), np.arange(-250.0, 250.1, 10.0))
        h = t.height_m(nn, ee)
        assert float(np.abs(h).max()) == pytest.approx(20.0, abs=1e-6)
        assert len(t.steps) == RELIEF_STEPS
        rises = [abs(s.rise_m * t._scale) for s in t.steps]
        assert all(1.0 <= r <= 5.0 for r in rises), rises
        fine = t.height_m(*np.meshgrid(np.arange(-200.0, 200.0, 2.0), np.arange(-200.0, 200.0, 2.0)))
        gy, gx = np.gradient(fine, 2.0)
        assert float(np.median(np.hypot(gx, gy))) < 0.15
    assert relief_for(3, (0.0, 0.0), 0.0, box).height_m(50.0, 50.0) == 0.0


def test_a_footprint_over_a_step_in_the_ground_is_rendered_where_the_ground_is(world0):
    """Over a terrace step (sim --terrain-relief-m), the rays meet the ground within a few
    decimetres of the relief at p50 (two fixed-point steps on a fine grid)."""
    from streetnavd.sim.terrain import GroundStep, TerrainField

    step = TerrainField(0.0, 150.0, np.random.default_rng(0), (10.0, 20.0),
                        steps=(GroundStep((0.0, 1.0), 25.0, 4.0),))  # 4 m up east of east = 25 m
    cam = CameraModel.default(200, 200)
    pose = Pose(10.0, 20.0, -100.0, 0.02, -0.01, 0.3)
    rend = Renderer(world0, cam, seed=3, terrain=step)
    cols, rows, z_hit, _wall = rend.surface_points(pose)
    north, east = world0.raster.to_ned(cols, rows)
    ray = cv2.transform(rend._rays, pose.r_ned_from_cam().astype(np.float32))
    horiz = np.hypot(ray[..., 0], ray[..., 1]) / ray[..., 2]
    depth = np.hypot(north - pose.north_m, east - pose.east_m) / np.maximum(horiz, 1e-9)
    ground = (z_hit == 0) & (horiz > 0.05)
    want = 100.0 - step.height_m(north, east)
    err = np.abs(depth - want)[ground]
    assert float(np.median(err)) < 0.1
    assert float(np.percentile(err, 90)) < 0.5
