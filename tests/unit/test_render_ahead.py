"""The render-ahead worker process gives the very frames that rendering in line gives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.core.raster import GeoRaster
from streetnavd.onboard.camera.sources import SimCameraSource
from streetnavd.sim.city import World
from streetnavd.sim.render import Renderer
from streetnavd.sim.render_ahead import RENDER_AHEAD_ENV, RenderAhead, render_ahead

GSD = 0.1
HALF_M = 60.0
ALT_M = 80.0


@pytest.fixture(scope="module")
def world() -> World:
    """Textured ground with a few roofs: the renderer's march and its sensor noise both run."""
    n_px = round(2 * HALF_M / GSD)
    raster = GeoRaster(HALF_M - GSD / 2, -HALF_M + GSD / 2, GSD, n_px, n_px)
    rng = np.random.default_rng(7)
    gray = np.clip(90 + rng.normal(0, 25, (n_px, n_px)), 0, 255).astype(np.uint8)
    height = np.zeros((n_px, n_px), np.uint8)
    height[200:420, 300:520] = 120  # a 12 m roof
    height[700:900, 650:800] = 60
    return World.from_arrays(gray, height, raster)


def _poses(n: int) -> list[Pose]:
    return [Pose(0.5 * k, -0.3 * k, -ALT_M, 0.02 * math.sin(k), -0.03 * math.cos(k), 0.1 * k) for k in range(n)]


def test_the_worker_renders_the_same_frames_in_the_same_order(world):
    cam = CameraModel.default(200, 160)
    # Default sensor effects: noise from the renderer's generator, so the order of renders matters.
    inline = Renderer(world, cam, seed=3)
    ahead = RenderAhead(Renderer(world, cam, seed=3))
    try:
        poses = _poses(8)
        want = [inline.render(p, t_s=0.05 * k, velocity_ned_m_s=(1.0, 0.5, 0.0)) for k, p in enumerate(poses)]
        pending = [ahead.submit(p, t_s=0.05 * k, velocity_ned_m_s=(1.0, 0.5, 0.0)) for k, p in enumerate(poses)]
        # Frames 1, 2 and 5 are never collected (a newer frame overtook them): the rest still match.
        for k in (0, 3, 4, 6, 7):
            got = pending[k].result()
            assert got.dtype == np.uint8 and got.shape == (160, 200)
            assert np.array_equal(got, want[k]), k
        with pytest.raises(RuntimeError, match="already taken or dropped"):
            pending[5].result()
        # The noise differs from frame to frame, so equal frames are not equal by accident.
        assert not np.array_equal(want[0], want[3])
    finally:
        ahead.close()


def test_a_failed_render_is_raised_where_its_frame_is_collected(world):
    cam = CameraModel.default(200, 160)
    ahead = RenderAhead(Renderer(world, cam, seed=1))
    try:
        bad = ahead.submit(Pose(0.0, 0.0, -ALT_M, math.radians(85.0)), t_s=0.0)  # sees the horizon
        good = ahead.submit(Pose(0.0, 0.0, -ALT_M), t_s=0.05)
        with pytest.raises(ValueError, match="horizon"):
            bad.result()
        assert good.result().shape == (160, 200)  # the worker serves on
        assert ahead.camera is cam
    finally:
        ahead.close()
    ahead.close()  # twice is harmless


class _Truth:
    """A vehicle drifting east and rolling, 10 ms per call as the simulator's ticks."""

    def __init__(self):
        self.k = 0

    def __call__(self):
        t = 0.01 * self.k
        self.k += 1
        return t, Pose(0.0, 2.0 * t, -ALT_M, 0.05 * math.sin(4.0 * t), 0.0, 0.2), (0.0, 2.0, 0.0)


@pytest.mark.parametrize("rolling_shutter_s", [0.0, 0.02])
def test_the_sim_camera_delivers_the_same_frames_with_the_renderer_ahead(world, rolling_shutter_s, monkeypatch):
    monkeypatch.delenv(RENDER_AHEAD_ENV, raising=False)  # the suite's workers turn it off (tests/conftest.py)
    cam = CameraModel.default(200, 160)

    def fly(renderer):
        src = SimCameraSource(renderer, _Truth(), fps=20.0, latency_s=0.06, jitter_s=0.02, seed=4,
                              rolling_shutter_s=rolling_shutter_s)
        got = []
        try:
            for _ in range(80):
                f = src.latest()
                if f is not None:
                    got.append((f.t_s, f.index, f.image, src.exposure_of(f)[0]))
        finally:
            src.close()
        return got

    inline = fly(Renderer(world, cam, seed=2))
    ahead_renderer = render_ahead(Renderer(world, cam, seed=2))
    assert isinstance(ahead_renderer, RenderAhead)
    ahead = fly(ahead_renderer)
    assert len(inline) >= 12
    assert len(ahead) == len(inline)
    for a, b in zip(inline, ahead, strict=True):
        assert a[0] == b[0] and a[1] == b[1] and a[3] == b[3]
        assert np.array_equal(a[2], b[2])


def test_the_environment_can_keep_the_renderer_in_line(world, monkeypatch):
    """Several flights on as many cores: no core is free for a second process per flight."""
    renderer = Renderer(world, CameraModel.default(200, 160), seed=4)
    monkeypatch.setenv(RENDER_AHEAD_ENV, "0")
    assert render_ahead(renderer) is renderer
    monkeypatch.setenv(RENDER_AHEAD_ENV, "1")
    ahead = render_ahead(renderer)
    try:
        assert isinstance(ahead, RenderAhead)
    finally:
        ahead.close()
