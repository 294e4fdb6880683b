"""Ground relief: zero at take-off, smooth, metres over a mission; the camera sees it."""

from __future__ import annotations

import dataclasses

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
