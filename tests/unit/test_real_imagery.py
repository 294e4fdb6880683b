"""Landmark fixes on real imagery: the OrthoLoC pair (issue 17, "Real imagery").

The data (CC BY-NC-SA 4.0, not in the repository) is read from ``../shared/data/real/ortholoc-
urban-residential/`` beside the repository; the tests skip with the reason when it is not there.
``urban_residential_xDOP.tif`` is the **map** (the official survey: summer, hard shadows, few parked
cars), ``urban_residential_DOP.tif`` the **flight day** (autumn, soft light, both kerbs lined with
parked cars), ``urban_residential.jpg`` a real drone frame of that day with its K and pose. Places
are NED metres of the tiles' frame; the main road and its T-junction are described in
tests/unit/test_planning_real.py.

(a) Frames rendered from the flight day's tile through the simulator's camera (sensor noise,
    vignetting, exposure wander) along the main road, matched against templates cut from the map.
(b) The real frame, levelled with its known attitude, matched against a map template.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from streetnavd.core.geometry import R_BODY_FROM_CAM, CameraModel, Pose, euler_from_rotation
from streetnavd.core.landmark import LandmarkConfig, LandmarkMatcher
from streetnavd.core.raster import crop_north_up

DATA = Path(__file__).resolve().parents[3] / "shared" / "data" / "real" / "ortholoc-urban-residential"
MAIN_ROAD_WIDTH_M = 12.5
#: In the side street's mouth, 3.3 m south of the main road's centre line (test_planning_real.py).
T_JUNCTION = (14.0, 45.8)
TEMPLATE_PX, TEMPLATE_GSD_M_PX = 100, 0.2
#: The simulator's AHRS (streetnavd.sim.sensors.AhrsErrorConfig): roll/pitch bias 0.3 deg (1 sigma;
#: here exactly that, in a random direction: 0.47 m on the ground at 90 m), noise 0.05 deg.
AHRS_TILT_BIAS_RAD = math.radians(0.3)
AHRS_TILT_NOISE_RAD = math.radians(0.05)


def road_centre_north_m(east_m: float) -> float:
    return 12.25 + 0.11 * east_m


def _orthophoto(name: str):
    path = DATA / name
    if not path.is_file():
        pytest.skip(f"real imagery not found at {path} (OrthoLoC demo data, see issue 17)")
    pytest.importorskip("rasterio", reason="reading GeoTIFFs needs rasterio (the geo extra)")
    from streetnavd.planning.orthophoto import load_orthophoto

    return load_orthophoto(path)


@pytest.fixture(scope="module")
def real_map():
    return _orthophoto("urban_residential_xDOP.tif")


@pytest.fixture(scope="module")
def flight_day():
    return _orthophoto("urban_residential_DOP.tif")


def _template(real_map, north_m: float, east_m: float, size_px: int = TEMPLATE_PX) -> np.ndarray:
    return crop_north_up(real_map.gray, real_map.raster, north_m, east_m, size_px, TEMPLATE_GSD_M_PX)


def fly_along_main_road(real_map, flight_day, config: LandmarkConfig, seed: int = 0, altitude_m: float = 90.0):
    """Fly east along the main road over the T-junction; every frame matched as the navigator would.

    The prediction is what an estimator between fixes gives: the truth plus a drift that grows to
    2.5 m (VO), with a 2 m (1 sigma) covariance; the AHRS attitude carries the simulator's tilt
    bias and noise, the baro 0.5 m. Returns (accepted fixes with their truth, all outcomes)."""
    from streetnavd.sim.city import World
    from streetnavd.sim.render import Renderer, SensorEffects

    world = World.from_arrays(flight_day.gray, np.zeros(flight_day.gray.shape, np.uint8), flight_day.raster)
    cam = CameraModel.default()
    renderer = Renderer(world, cam, SensorEffects(), seed=seed)
    rng = np.random.default_rng(seed)
    wn, we = T_JUNCTION
    matcher = LandmarkMatcher(cam, _template(real_map, wn, we), TEMPLATE_GSD_M_PX, MAIN_ROAD_WIDTH_M, wn, we,
                              config)
    tilt_dir = rng.uniform(0.0, 2.0 * math.pi)
    tilt_bias = AHRS_TILT_BIAS_RAD * np.array([math.cos(tilt_dir), math.sin(tilt_dir)])
    drift_dir = rng.uniform(0.0, 2.0 * math.pi)
    accepted, outcomes = [], []
    for k, east_m in enumerate(np.arange(we - 30.0, we + 30.0, 0.6)):
        t_s = 0.05 * k
        north_m = road_centre_north_m(east_m) - 1.5 + 1.0 * math.sin(0.05 * k)
        roll, pitch = rng.normal(0.0, math.radians(2.0), 2)
        yaw = math.atan2(1.0, 0.11) + rng.normal(0.0, math.radians(1.0))
        pose = Pose(north_m, east_m, -altitude_m, roll, pitch, yaw)
        frame = renderer.render(pose, t_s=t_s, velocity_ned_m_s=(0.33, 3.0, 0.0))
        drift = 2.5 * min(1.0, k / 60.0) * np.array([math.cos(drift_dir), math.sin(drift_dir)])
        ahrs = np.array([roll, pitch]) + tilt_bias + rng.normal(0.0, AHRS_TILT_NOISE_RAD, 2)
        fix = matcher.match(frame, ahrs[0], ahrs[1], yaw + rng.normal(0.0, math.radians(0.2)),
                            altitude_m + rng.normal(0.0, 0.5), north_m + drift[0], east_m + drift[1],
                            np.eye(2) * 2.0**2)
        outcomes.append(fix.reason or "accepted")
        if fix.accepted:
            accepted.append((fix, pose))
    return accepted, outcomes


def test_a_flight_over_the_flight_day_gets_fixes_from_map_templates(real_map, flight_day):
    # Measured (seeds 0-3 of this flight): 52-57 fixes, every frame with the template in view,
    # scores median 0.51 (at min_score 0.55, calibrated on the simulator alone: none), the worst
    # error 0.57-0.94 m: the AHRS tilt bias (0.47 m) and the tiles' co-registration (0.15 m).
    accepted, outcomes = fly_along_main_road(real_map, flight_day, LandmarkConfig())
    errors = [math.hypot(f.north_m - p.north_m, f.east_m - p.east_m) for f, p in accepted]
    summary = {r: outcomes.count(r) for r in set(outcomes)}
    assert len(accepted) >= 10, f"only {len(accepted)} accepted fixes at the T-junction: {summary}"
    assert max(errors) <= 1.0, f"fix errors {np.round(sorted(errors), 2)} ({summary})"


# ---- (b) the real drone frame -------------------------------------------------------------------

#: The frame's ground: the pose's z is above the tiles' datum, not above the ground. Measured here by
#: reprojecting the flight day's tile through the given K and pose onto planes of several heights:
#: the gradient-orientation correlation with the real frame peaks at 12.9 m below the datum (0.27-0.36
#: in three bands of the frame against 0.00-0.03 at the datum itself), so the camera is 96.1 m above
#: the ground, not 83.2 m.
GROUND_BELOW_DATUM_M = 12.9
#: Places the planner is asked to rate (along the main road, both halves, in the frame's view).
FRAME_CANDIDATES = [(road_centre_north_m(e) + dn, e) for e in range(-50, 31, 8) for dn in (-3.0, 3.0)]


@pytest.fixture(scope="module")
def real_frame():
    import cv2

    from streetnavd.core.geometry import project_ned

    paths = [DATA / n for n in ("urban_residential.jpg", "urban_residential_intrinsics.json",
                                "urban_residential_extrinsics.json")]
    missing = [p for p in paths if not p.is_file()]
    if missing:
        pytest.skip(f"real drone frame not found: {missing[0]} (OrthoLoC demo data, see issue 17)")
    k = np.array(json.loads(paths[1].read_text())["intrinsics"])
    w2c = np.array(json.loads(paths[2].read_text())["pose_w2c"])
    r_w2c, t = w2c[:, :3], w2c[:, 3]
    centre = -r_w2c.T @ t  # x east, y north, z up
    ned_from_world = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    roll, pitch, yaw = euler_from_rotation(ned_from_world @ r_w2c.T @ R_BODY_FROM_CAM.T)
    cam = CameraModel(1024, 768, k[0, 0], k[1, 1], k[0, 2], k[1, 2])
    height_m = float(centre[2]) + GROUND_BELOW_DATUM_M
    pose = Pose(float(centre[1]), float(centre[0]), -height_m, roll, pitch, yaw)
    image = cv2.cvtColor(cv2.imread(str(paths[0])), cv2.COLOR_BGR2GRAY)
    in_view = []
    for n, e in FRAME_CANDIDATES:  # the template and a 10 m search margin inside the frame
        corners = [(n + dn, e + de, 0.0) for dn in (-20.0, 20.0) for de in (-20.0, 20.0)]
        uv = project_ned(cam, pose, np.array(corners))
        if np.all((uv[:, 0] >= 0) & (uv[:, 0] < 1024) & (uv[:, 1] >= 0) & (uv[:, 1] < 768)):
            in_view.append((n, e))
    return image, cam, pose, in_view


def _best_rated_place(real_map, places):
    from streetnavd.planning.scoring import score_point

    scores = [score_point(real_map.gray, real_map.raster, n, e, MAIN_ROAD_WIDTH_M) for n, e in places]
    best = max(range(len(places)), key=lambda i: scores[i].total)
    return places[best], scores[best]


def _locate_real_frame(real_map, real_frame, config: LandmarkConfig, trials: int = 6):
    image, cam, pose, in_view = real_frame
    (wn, we), rating = _best_rated_place(real_map, in_view)
    matcher = LandmarkMatcher(cam, _template(real_map, wn, we), TEMPLATE_GSD_M_PX, MAIN_ROAD_WIDTH_M, wn, we,
                              config)
    rng = np.random.default_rng(0)
    fixes = []
    for _ in range(trials):  # predictions 2 m (1 sigma) off, the heading 0.3 deg
        err = rng.normal(0.0, 2.0, 2)
        matcher.reset()
        fixes.append(matcher.match(image, pose.roll_rad, pose.pitch_rad, pose.yaw_rad + rng.normal(0.0, 0.005),
                                   pose.alt_m, pose.north_m + err[0], pose.east_m + err[1], np.eye(2) * 4.0))
    return (wn, we), rating, fixes, pose


def test_b_the_frame_levelled_through_its_pose_lands_on_the_flight_days_orthophoto(flight_day, real_frame):
    # The geometry the matcher relies on, checked on a real camera: K, the pose turned into the
    # project's ZYX attitude and NED (streetnavd.core.geometry), the ground 12.9 m below the datum.
    # The frame is resampled north-up through project_ned and correlated (the matcher's appearance)
    # with the same day's orthophoto at six places along the road and the sports field, +-3 m
    # around where the pose puts them. Measured: every peak 0.1 m from there, scores 0.36-0.61.
    import cv2

    from streetnavd.core.appearance import represent
    from streetnavd.core.geometry import project_ned

    image, cam, pose, _ = real_frame
    offsets = []
    for n, e in [(7.0, -35.0), (8.0, -20.0), (8.0, -45.0), (9.0, -30.0), (5.0, -10.0), (14.0, 0.0)]:
        size_px, search_px = 100, 15  # 20 m templates, +-3 m
        half = (size_px - 1) / 2 + search_px
        rows, cols = np.mgrid[0:2 * half + 1, 0:2 * half + 1]
        # NED points on the ground (down = 0: the pose's height is above the ground).
        ground = np.stack([(n + (half - rows) * TEMPLATE_GSD_M_PX).ravel(),
                           (e + (cols - half) * TEMPLATE_GSD_M_PX).ravel(), np.zeros(rows.size)], axis=1)
        uv = project_ned(cam, pose, ground).reshape((*rows.shape, 2)).astype(np.float32)
        patch = cv2.remap(image, uv[..., 0], uv[..., 1], cv2.INTER_LINEAR)
        tpl = crop_north_up(flight_day.gray, flight_day.raster, n, e, size_px, TEMPLATE_GSD_M_PX)
        res = cv2.matchTemplate(represent(patch, "orientation"), represent(tpl, "orientation"), cv2.TM_CCORR_NORMED)
        _, _, _, loc = cv2.minMaxLoc(res)
        offsets.append(math.hypot(loc[0] - search_px, loc[1] - search_px) * TEMPLATE_GSD_M_PX)
    assert sum(o <= 0.5 for o in offsets) >= 5, np.round(offsets, 2)


@pytest.mark.xfail(strict=True, reason="issue 17 (b) not met: at the place the planner rates best in the real "
                   "frame's view (12.55, 30.0; 0.61) no fix is accepted and, with every gate open, the "
                   "correlation is 5-7 m off; where it does find the place (e.g. 12.7, -46.0) it scores "
                   "0.26-0.35, below the 0.48 gate that keeps look-alike places out")
def test_b_the_real_frame_gives_an_accepted_fix_within_2_m(real_map, real_frame):
    place, _rating, fixes, pose = _locate_real_frame(real_map, real_frame, LandmarkConfig())
    errors = [math.hypot(f.north_m - pose.north_m, f.east_m - pose.east_m) for f in fixes if f.accepted]
    assert errors and max(errors) <= 2.0, (place, [f.reason for f in fixes], [round(f.score, 2) for f in fixes])
