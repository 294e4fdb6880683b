"""Camera renderer geometry against projection truth, including parallax of roofs 15 m up."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel, Pose, project_ned
from streetnavd.core.raster import GeoRaster
from streetnavd.sim.city import World, WorldConfig, generate_world
from streetnavd.sim.render import Renderer, SensorEffects

GSD = 0.1
HALF_M = 100.0
MARK_R_M = 0.45


def _marker_world() -> tuple[World, list[tuple[float, float, float]]]:
    """Grey ground with white disk markers on the ground and on roofs of known height."""
    n_px = round(2 * HALF_M / GSD)
    raster = GeoRaster(HALF_M - GSD / 2, -HALF_M + GSD / 2, GSD, n_px, n_px)
    rng = np.random.default_rng(3)
    gray = np.clip(70 + rng.normal(0, 6, (n_px, n_px)), 0, 255).astype(np.uint8)
    height = np.zeros((n_px, n_px), np.uint8)

    def px(n, e):
        c, r = raster.to_pixel(n, e)
        return float(c), float(r)

    # Buildings: (north_min, north_max, east_min, east_max, height_m).
    blocks = [(4.0, 26.0, 6.0, 28.0, 15.0), (-28.0, -10.0, -26.0, -6.0, 8.0), (-26.0, -8.0, 8.0, 24.0, 15.0)]
    for n0, n1, e0, e1, h in blocks:
        c0, r1 = px(n0, e0)
        c1, r0 = px(n1, e1)
        cv2.rectangle(gray, (round(c0), round(r0)), (round(c1), round(r1)), 110, -1)
        cv2.rectangle(height, (round(c0), round(r0)), (round(c1), round(r1)), round(h * 10), -1)
    markers = [
        (0.0, 0.0, 0.0), (12.0, -14.0, 0.0), (-6.0, 3.0, 0.0), (-14.0, 16.0 + 14.0, 0.0), (20.0, -25.0, 0.0),
        (15.0, 17.0, 15.0), (22.0, 10.0, 15.0), (-19.0, -16.0, 8.0), (-17.0, 16.0, 15.0),
        (8.0, 24.0, 15.0), (-12.0, -9.0, 8.0), (-11.0, 20.0, 15.0),
    ]
    for n, e, _h in markers:
        c, r = px(n, e)
        cv2.circle(gray, (round(c * 16), round(r * 16)), round(MARK_R_M / GSD * 16), 250, -1, cv2.LINE_AA, 4)
    return World.from_arrays(gray, height, raster), markers


@pytest.fixture(scope="module")
def marker_world():
    return _marker_world()


def _find_blob(img: np.ndarray, near_uv: np.ndarray, radius_px: int = 12) -> np.ndarray | None:
    """Intensity-weighted centroid of the one bright blob within ``radius_px`` of a point."""
    u0, v0 = np.round(near_uv).astype(int)
    y0, y1 = max(0, v0 - radius_px), min(img.shape[0], v0 + radius_px + 1)
    x0, x1 = max(0, u0 - radius_px), min(img.shape[1], u0 + radius_px + 1)
    win = img[y0:y1, x0:x1].astype(np.float64)
    w = np.clip(win - 160.0, 0, None)
    if w.sum() < 50:
        return None
    n, _labels = cv2.connectedComponents((w > 0).astype(np.uint8))
    if n != 2:  # exactly one blob, or the search window is ambiguous
        return None
    yy, xx = np.mgrid[y0:y1, x0:x1]
    return np.array([(w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()])


ATTITUDES_DEG = [
    (0.0, 0.0, 0.0),
    (7.0, 0.0, 0.0),
    (0.0, 7.0, 90.0),
    (-7.0, 7.0, 217.0),
    (7.0, -7.0, 90.0),
    (5.0, 3.0, 217.0),
]


@pytest.mark.parametrize(("roll", "pitch", "yaw"), ATTITUDES_DEG)
def test_ground_points_and_roofs_render_where_the_camera_projects_them(marker_world, roll, pitch, yaw):
    world, markers = marker_world
    cam = CameraModel.default(300, 300)
    renderer = Renderer(world, cam, effects=SensorEffects.none())
    pose = Pose(1.5, -2.0, -100.0, math.radians(roll), math.radians(pitch), math.radians(yaw))
    img = renderer.render(pose, clean=True)
    found = {"ground": 0, "roof": 0}
    for n, e, h in markers:
        uv = project_ned(cam, pose, np.array([[n, e, -h]]))[0]
        if not (12 <= uv[0] <= 287 and 12 <= uv[1] <= 287):
            continue
        got = _find_blob(img, uv)
        assert got is not None, f"marker at N{n} E{e} h{h} not found near {uv}"
        err = float(np.linalg.norm(got - uv))
        assert err < 1.0, f"marker at N{n} E{e} h{h}: rendered {got}, projected {uv}, error {err:.2f} px"
        found["roof" if h > 0 else "ground"] += 1
    assert found["ground"] >= 2 and found["roof"] >= 2, found


def test_roof_parallax_is_not_a_flat_homography(marker_world):
    """A roof marker 15 m up appears displaced from where its ground footprint would be."""
    world, _ = marker_world
    cam = CameraModel.default(300, 300)
    pose = Pose(0.0, 0.0, -100.0)
    img = Renderer(world, cam, effects=SensorEffects.none()).render(pose, clean=True)
    roof = project_ned(cam, pose, np.array([[22.0, 10.0, -15.0]]))[0]
    flat = project_ned(cam, pose, np.array([[22.0, 10.0, 0.0]]))[0]
    assert np.linalg.norm(roof - flat) > 10.0  # 15 m / 100 m of a 24 m offset: ~18 px
    got = _find_blob(img, roof, radius_px=8)
    assert got is not None
    assert np.linalg.norm(got - roof) < 1.0


def test_yaw_zero_frame_is_north_up_east_right(marker_world):
    world, _ = marker_world
    cam = CameraModel.default(300, 300)
    img = Renderer(world, cam, effects=SensorEffects.none()).render(Pose(0.0, 0.0, -100.0), clean=True)
    # Marker (12 N, -14 E): 60 px up, 70 px left of the centre; marker (-6 N, 3 E): 30 down, 15 right.
    a = _find_blob(img, np.array([149.5 - 70, 149.5 - 60]), radius_px=6)
    b = _find_blob(img, np.array([149.5 + 15, 149.5 + 30]), radius_px=6)
    assert a is not None and np.allclose(a, [79.5, 89.5], atol=0.5)
    assert b is not None and np.allclose(b, [164.5, 179.5], atol=0.5)


def test_walls_hide_what_is_behind_them(marker_world):
    """Looking obliquely past a 15 m block, ground just behind its far wall is occluded."""
    world, _ = marker_world
    cam = CameraModel.default(300, 300)
    r = Renderer(world, cam, effects=SensorEffects.none())
    pose = Pose(-20.0, 17.0, -100.0)  # south of the block N 4..26, E 6..28
    cols, rows, z, wall = r.surface_points(pose)
    assert wall.any()
    # Ground points just north of the block (N 27) are not visible: no pixel lands there at z=0.
    north, east = world.raster.to_ned(cols, rows)
    hidden = (np.abs(north - 27.0) < 0.3) & (east > 8) & (east < 26) & (z < 0.1)
    assert not hidden.any()


def test_sensor_effects_change_exposure_slowly_and_add_noise(marker_world):
    world, _ = marker_world
    cam = CameraModel.default(300, 300)
    r = Renderer(world, cam, seed=5)
    pose = Pose(0.0, 0.0, -100.0)
    clean = r.render(pose, clean=True).astype(np.float64)
    frames = [r.render(pose, t_s=t).astype(np.float64) for t in np.arange(0, 20, 0.5)]
    noise = np.std(frames[0] - frames[1])
    assert 1.5 < noise < 8.0
    means = np.array([f.mean() for f in frames])
    assert np.abs(np.diff(means)).max() < 6.0  # slow: frame to frame
    assert means.max() - means.min() > 1.0  # but it does wander
    assert abs(means.mean() - clean.mean()) < 15.0


def test_motion_blur_smears_along_the_flight_direction(marker_world):
    world, _ = marker_world
    cam = CameraModel.default(300, 300)
    effects = SensorEffects(read_noise_dn=0, shot_noise_gain=0, exposure_wander=0, offset_wander_dn=0,
                            vignetting=0, motion_blur=True, exposure_time_s=0.04)
    r = Renderer(world, cam, effects=effects)
    pose = Pose(0.0, 0.0, -100.0)
    sharp = r.render(pose, t_s=0.0)
    blurred = r.render(pose, t_s=0.0, velocity_ned_m_s=(10.0, 0.0, 0.0))  # 0.4 m: a 2 px smear
    # Smearing along the flight direction (image rows at yaw 0) lowers the row-to-row gradients
    # far more than the column-to-column ones (which fall a little: the texture is averaged).
    gy_s = np.abs(np.diff(sharp.astype(float), axis=0)).mean()
    gy_b = np.abs(np.diff(blurred.astype(float), axis=0)).mean()
    gx_s = np.abs(np.diff(sharp.astype(float), axis=1)).mean()
    gx_b = np.abs(np.diff(blurred.astype(float), axis=1)).mean()
    assert gy_b < 0.6 * gy_s
    assert gy_b / gx_b < 0.8 * gy_s / gx_s


def test_lens_distortion_moves_points_as_the_model_says(marker_world):
    world, markers = marker_world
    cam = CameraModel.default(300, 300, dist=(-0.25, 0.05, 0.0, 0.0, 0.0))
    pose = Pose(0.0, 0.0, -100.0)
    img = Renderer(world, cam, effects=SensorEffects.none()).render(pose, clean=True)
    n, e, h = markers[4]  # far from the centre: distortion is large there
    uv = project_ned(cam, pose, np.array([[n, e, -h]]))[0]
    undistorted = project_ned(CameraModel.default(300, 300), pose, np.array([[n, e, -h]]))[0]
    assert np.linalg.norm(uv - undistorted) > 3.0
    got = _find_blob(img, uv, radius_px=6)
    assert got is not None and np.linalg.norm(got - uv) < 1.0


@pytest.mark.slow
def test_same_seed_same_world_and_frames_other_seed_differs():
    cfg = WorldConfig(seed=11, half_extent_m=70.0, center_north_m=0.0, center_east_m=0.0)
    a, b = generate_world(cfg), generate_world(cfg)
    c = generate_world(WorldConfig(seed=12, half_extent_m=70.0, center_north_m=0.0, center_east_m=0.0))
    assert np.array_equal(a.ortho_bgr, b.ortho_bgr)
    assert np.array_equal(a.height_dm, b.height_dm)
    assert a.metadata() == b.metadata()
    assert not np.array_equal(a.ortho_bgr, c.ortho_bgr)
    cam = CameraModel.default(300, 300)
    pose = Pose(3.0, -4.0, -100.0, 0.05, -0.04, 1.0)
    fa = [Renderer(a, cam, seed=4).render(pose, t_s=t) for t in (0.0, 0.1)]
    fb = [Renderer(b, cam, seed=4).render(pose, t_s=t) for t in (0.0, 0.1)]
    assert all(np.array_equal(x, y) for x, y in zip(fa, fb, strict=True))
    assert not np.array_equal(fa[0], Renderer(a, cam, seed=5).render(pose, t_s=0.0))
