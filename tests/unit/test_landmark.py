"""Landmark fixes against simulator truth: accuracy near the waypoints, and no wrong fixes.

Frames are rendered from the true pose (up to 7 deg of tilt, parallax, sensor noise); the
prediction given to the matcher is off by about 2 m (covariance 4 m^2) and its heading by 2 deg,
as after a VO leg.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel, Pose, pixels_to_ground
from streetnavd.core.landmark import (
    BAD_INPUT,
    INNOVATION_GATE,
    NO_BORDERS,
    NOT_IN_VIEW,
    SCALE_IMPLAUSIBLE,
    LandmarkConfig,
    LandmarkMatcher,
    separate_peak,
)
from streetnavd.core.vision_geometry import level_from_cam
from streetnavd.sim.map_gap import MapCapture
from streetnavd.sim.render import Renderer
from streetnavd.sim.scenarios import build_scenario
from tests.conftest import cached_world

ALT_M = 100.0
PRED_SIGMA_M = 2.0
COV = np.eye(2) * PRED_SIGMA_M**2


@pytest.fixture(scope="module")
def setup(paper):
    cam = CameraModel.default(300, 300)
    matchers = [LandmarkMatcher(cam, wp.landmark.template, wp.landmark.gsd_m_px, wp.landmark.street_width_m,
                                wp.north_m, wp.east_m) for wp in paper.mission.waypoints]
    return cam, matchers, Renderer(paper.world, cam, seed=31)


def _tilt(rng):
    t, a = math.radians(7.0) * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
    return t * math.cos(a), t * math.sin(a)


def _near_poses(paper, rng, per_waypoint):
    """Poses within 20 m of each waypoint, yaws spread over 0..360 deg, tilt up to 7 deg."""
    out = []
    for i, wp in enumerate(paper.mission.waypoints):
        for k in range(per_waypoint):
            r, a = 20.0 * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
            yaw = math.radians(360.0 * (k + rng.uniform()) / per_waypoint)
            roll, pitch = _tilt(rng)
            out.append((i, Pose(wp.north_m + r * math.cos(a), wp.east_m + r * math.sin(a), -ALT_M, roll, pitch,
                                math.remainder(yaw, 2 * math.pi))))
    return out


def _match(m, img, pose, rng, att_bias_rad=0.0, pred_ne=None, pred_yaw=None, alt_m=ALT_M, fresh=True):
    """One frame through the matcher; ``fresh``: as the first frame near the landmark (Algorithm 1
    runs; nothing learnt from an earlier, unrelated frame is reused)."""
    if fresh:
        m.reset()
    if pred_ne is None:
        e = rng.normal(0.0, PRED_SIGMA_M, 2)
        pred_ne = (pose.north_m + e[0], pose.east_m + e[1])
    if pred_yaw is None:
        pred_yaw = pose.yaw_rad + math.radians(2.0)
    return m.match(img, pose.roll_rad + att_bias_rad, pose.pitch_rad + att_bias_rad, pred_yaw, alt_m,
                   pred_ne[0], pred_ne[1], COV)


def _error_m(fix, pose) -> float:
    return math.hypot(fix.north_m - pose.north_m, fix.east_m - pose.east_m)


@pytest.mark.slow
def test_fixes_within_20_m_at_any_yaw_are_within_0_3_m(paper, setup):
    _cam, matchers, rend = setup
    rng = np.random.default_rng(41)
    errors, reasons, yaw_err, alt_err = [], Counter(), [], []
    by_prediction = 0
    for k, (i, pose) in enumerate(_near_poses(paper, rng, 10)):
        fix = _match(matchers[i], rend.render(pose, t_s=0.1 * k), pose, rng)
        reasons[fix.reason] += 1
        if fix.accepted:
            errors.append(_error_m(fix, pose))
            by_prediction += fix.aligned_by == "prediction"
            if fix.aligned_by == "prediction":  # no kerbs: the heading is the prediction's, not measured
                assert math.isnan(fix.yaw_rad)
            else:
                yaw_err.append(abs(math.degrees(math.remainder(fix.yaw_rad - pose.yaw_rad, 2 * math.pi))))
            alt_err.append(abs(fix.alt_from_scale_m / pose.alt_m - 1.0))
            assert fix.cov_ne_m2.shape == (2, 2) and np.all(np.linalg.eigvalsh(fix.cov_ne_m2) > 0)
    errors = np.array(errors)
    n = sum(reasons.values())
    print(f"\nfixes within 20 m: {len(errors)} of {n} accepted ({by_prediction} aligned by the prediction: no "
          f"kerbs found), error p50 {np.median(errors):.3f} m "
          f"max {errors.max():.3f} m; yaw error p50 {np.median(yaw_err):.3f} max {max(yaw_err):.3f} deg; "
          f"alt from scale error max {100 * max(alt_err):.2f} %; rejections {dict(reasons)}")
    assert len(errors) >= 0.6 * n, f"only {len(errors)} of {n} frames gave a fix: {dict(reasons)}"
    assert errors.max() <= 0.3
    # The heading is the correlation's rotation (LandmarkConfig.refine_rotation): per frame a
    # little noisier than Eq. 3's psi on these templates (max 0.34 -> 0.59 deg, measured), but not
    # biased by a template's own border direction error (1.3 deg at p90 over the 20 paper seeds;
    # see tests/unit/test_start_landmark.py and the template test below). Learning averages it.
    assert np.median(yaw_err) <= 0.15
    assert max(yaw_err) <= 0.7
    assert max(alt_err) <= 0.02


def test_fix_is_the_nadir_not_the_image_centre(paper, setup):
    """With a 0.3 deg roll and pitch error the fix moves by where that error puts the nadir, no more.

    A tilt of up to 7 deg moves the image centre up to 12 m from the point under the vehicle; the
    matcher levels the frame, so only the AHRS error remains (100 m * tan(0.42 deg) = 0.74 m here).
    """
    cam, matchers, rend = setup
    rng = np.random.default_rng(43)
    bias = math.radians(0.3)
    got, explained = [], []
    for k, (i, pose) in enumerate(_near_poses(paper, rng, 3)):
        fix = _match(matchers[i], rend.render(pose, t_s=0.1 * k), pose, rng, att_bias_rad=bias)
        if not fix.accepted:
            continue
        # The ray the matcher takes for the vertical, traced from the true pose to the ground.
        ray = level_from_cam(pose.roll_rad + bias, pose.pitch_rad + bias).T @ np.array([0.0, 0.0, 1.0])
        uv = (cam.k_matrix @ (ray / ray[2]))[:2]
        g = pixels_to_ground(cam, pose, uv[None, :])[0]
        got.append(_error_m(fix, pose))
        explained.append(math.hypot(fix.north_m - g[0], fix.east_m - g[1]))
    print(f"\nwith a 0.3 deg roll/pitch bias: error to truth p50 {np.median(got):.2f} m; error to the biased "
          f"nadir p50 {np.median(explained):.3f} max {max(explained):.3f} m ({len(got)} fixes)")
    assert len(got) >= 10
    assert max(explained) <= 0.3
    assert np.median(got) == pytest.approx(ALT_M * math.tan(math.hypot(bias, bias)), abs=0.2)


def _relit(img: np.ndarray, rng) -> np.ndarray:
    """Exposure, gamma and a gradient of illumination across the frame (a cloud edge)."""
    f = img.astype(np.float32) / 255.0
    gain, gamma, offset = rng.uniform(0.45, 1.6), rng.uniform(0.6, 1.7), rng.uniform(-30, 30)
    a = rng.uniform(0, 2 * math.pi)
    yy, xx = np.mgrid[0: img.shape[0], 0: img.shape[1]]
    grad = 1.0 + 0.35 * ((xx - img.shape[1] / 2) * math.cos(a) + (yy - img.shape[0] / 2) * math.sin(a)) / (
        img.shape[1] / 2)
    return np.clip(255.0 * f**gamma * gain * grad + offset, 0, 255).astype(np.uint8)


def test_lighting_changes_give_correct_fixes_or_rejections(paper, setup):
    _cam, matchers, rend = setup
    rng = np.random.default_rng(45)
    reasons, errors = Counter(), []
    for k, (i, pose) in enumerate(_near_poses(paper, rng, 8)):
        fix = _match(matchers[i], _relit(rend.render(pose, t_s=0.1 * k), rng), pose, rng)
        reasons[fix.reason] += 1
        if fix.accepted:
            errors.append(_error_m(fix, pose))
    wrong = sum(e > 0.3 for e in errors)
    print(f"\nlighting changes: {len(errors)} accepted (max error {max(errors):.3f} m), {wrong} wrong; "
          f"{dict(reasons)}")
    assert wrong == 0
    assert len(errors) >= 0.5 * sum(reasons.values())


def _other_intersections(paper, min_dist_m=40.0):
    wps = [(wp.north_m, wp.east_m) for wp in paper.mission.waypoints]
    return [x for x in paper.world.intersections if paper.world.raster.contains(x.north_m, x.east_m, margin_m=60)
            and min(math.hypot(x.north_m - n, x.east_m - e) for n, e in wps) > min_dist_m]


def _same_width_streets(scenario, wp, others):
    """(intersection, street) pairs whose street is as wide as the landmark's (within 10 %)."""
    world, width = scenario.world, wp.landmark.street_width_m
    return [(x, s) for x in others for s in x.streets if abs(world.street(s).width_m / width - 1) < 0.1]


def _look_alike_pose(scenario, i, same, rng):
    """A pose over a look-alike intersection and the prediction that puts its street where waypoint
    ``i``'s landmark street would be: (pose, predicted NE, predicted yaw)."""
    world, wp = scenario.world, scenario.mission.waypoints[i]
    az_l = world.street(scenario.sites[i].street).azimuth_rad
    x, s = same[rng.integers(len(same))]
    d_az = math.remainder(az_l - world.street(s).azimuth_rad, math.pi)
    r, a = 8.0 * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
    off = np.array([r * math.cos(a), r * math.sin(a)])
    roll, pitch = _tilt(rng)
    pose = Pose(x.north_m + off[0], x.east_m + off[1], -ALT_M, roll, pitch, rng.uniform(-math.pi, math.pi))
    c, sn = math.cos(d_az), math.sin(d_az)
    pred = (wp.north_m + c * off[0] - sn * off[1], wp.east_m + sn * off[0] + c * off[1])
    return pose, pred, pose.yaw_rad + d_az


def test_look_alike_intersections_are_rejected(paper, setup):
    """Frames over other intersections with a street of the same width (within 10 %), presented as
    the landmark: the prediction puts that street where the landmark's street would be."""
    _cam, matchers, rend = setup
    rng = np.random.default_rng(47)
    others = _other_intersections(paper)
    reasons, accepted = Counter(), 0
    for i, wp in enumerate(paper.mission.waypoints):
        same = _same_width_streets(paper, wp, others)
        for k in range(8):
            pose, pred, pred_yaw = _look_alike_pose(paper, i, same, rng)
            fix = _match(matchers[i], rend.render(pose, t_s=0.1 * k), pose, rng, pred_ne=pred, pred_yaw=pred_yaw)
            reasons[fix.reason] += 1
            accepted += fix.accepted
    print(f"\nlook-alike intersections: {accepted} accepted of {sum(reasons.values())}; {dict(reasons)}")
    assert accepted == 0


@pytest.fixture(scope="module", params=["season", "years"])
def map_capture(request, paper):
    """The paper scenario with its templates cut from another capture of the city (sim/map_gap.py):
    the frames still show the flight day."""
    cached_world(paper.world.config, MapCapture.for_gap(request.param, 0))  # made once for every xdist worker
    return build_scenario("paper", 0, world=paper.world, map_gap=request.param)


@pytest.mark.slow
def test_the_same_place_in_another_capture_is_accepted(map_capture, setup):
    """A real map is another capture: other sun and shadows, parked cars, season, tone, a 0.25-0.3
    m/px JPEG (and for years, new and demolished buildings, a non-true ortho). The same place must
    still give correct fixes (it replaces the test that a re-textured template of the same place
    is refused: for a real map that was the wrong way round)."""
    cam, _matchers, rend = setup
    rng = np.random.default_rng(49)
    reasons, errors = Counter(), []
    for i, pose in _near_poses(map_capture, rng, 4):
        wp = map_capture.mission.waypoints[i]
        m = LandmarkMatcher(cam, wp.landmark.template, wp.landmark.gsd_m_px, wp.landmark.street_width_m,
                            wp.north_m, wp.east_m)
        fix = _match(m, rend.render(pose, t_s=0.0), pose, rng)
        reasons[fix.reason or "accepted"] += 1
        if fix.accepted:
            errors.append(_error_m(fix, pose))
    n_view = sum(reasons.values()) - reasons[NOT_IN_VIEW]
    print(f"\n{map_capture.map_gap}: {len(errors)} accepted of {n_view} in view, error max "
          f"{max(errors, default=float('nan')):.2f} m; {dict(reasons)}")
    assert len(errors) >= 0.7 * n_view  # measured: 21 of 21 in view at both (season, grey-level NCC at 0.88: 7 of 21)
    # Measured on map format 2 (the map's own texture, most cars changed): season 20 of 21, the
    # worst 0.69 m (one fix; the rest within 0.31 m). Format 1, whose map shared the flight day's
    # texture, kept every fix within 0.5 m. The fixes' own budget at 100 m is ~0.5 m (1 sigma of
    # AHRS tilt), so 1.0 m is two of it.
    assert max(errors) < 1.0


@pytest.mark.slow
def test_a_look_alike_place_is_refused_across_the_gap(map_capture, setup):
    """Map-capture templates against frames over other intersections with a street of the same
    width, presented as the landmark (as test_look_alike_intersections_are_rejected)."""
    cam, _matchers, rend = setup
    rng = np.random.default_rng(53)
    others = _other_intersections(map_capture)
    reasons, accepted = Counter(), 0
    for i, wp in enumerate(map_capture.mission.waypoints):
        m = LandmarkMatcher(cam, wp.landmark.template, wp.landmark.gsd_m_px, wp.landmark.street_width_m,
                            wp.north_m, wp.east_m)
        same = _same_width_streets(map_capture, wp, others)
        for k in range(6):
            pose, pred, pred_yaw = _look_alike_pose(map_capture, i, same, rng)
            fix = _match(m, rend.render(pose, t_s=0.1 * k), pose, rng, pred_ne=pred, pred_yaw=pred_yaw)
            reasons[fix.reason] += 1
            accepted += fix.accepted
    print(f"\n{map_capture.map_gap} look-alikes: {accepted} accepted of {sum(reasons.values())}; {dict(reasons)}")
    assert accepted == 0


def test_frames_away_from_every_landmark_are_rejected(paper, setup):
    _cam, matchers, rend = setup
    rng = np.random.default_rng(51)
    wps = [(wp.north_m, wp.east_m) for wp in paper.mission.waypoints]
    reasons, accepted = Counter(), 0
    for i, wp in enumerate(paper.mission.waypoints):
        for k in range(8):
            while True:
                p = rng.uniform(-200, 300, 2)
                if (min(math.hypot(p[0] - n, p[1] - e) for n, e in wps) > 40
                        and paper.world.raster.contains(p[0], p[1], margin_m=60)):
                    break
            roll, pitch = _tilt(rng)
            pose = Pose(p[0], p[1], -ALT_M, roll, pitch, rng.uniform(-math.pi, math.pi))
            # The prediction (VO gone wrong) claims the vehicle is within a few metres of the waypoint.
            pred = (wp.north_m + rng.normal(0, 3), wp.east_m + rng.normal(0, 3))
            fix = _match(matchers[i], rend.render(pose, t_s=0.1 * k), pose, rng, pred_ne=pred)
            reasons[fix.reason] += 1
            accepted += fix.accepted
    print(f"\naway from landmarks: {accepted} accepted of {sum(reasons.values())}; {dict(reasons)}")
    assert accepted == 0


def test_named_rejections(paper, setup):
    cam, matchers, _rend = setup
    wp = paper.mission.waypoints[2]
    pose = Pose(wp.north_m + 3.0, wp.east_m - 2.0, -ALT_M, 0.02, -0.03, 0.7)
    img = Renderer(paper.world, cam, seed=57).render(pose, t_s=0.0)  # independent of the other tests' frames
    m = matchers[2]
    m.reset()
    ok = m.match(img, pose.roll_rad, pose.pitch_rad, pose.yaw_rad, ALT_M, pose.north_m, pose.east_m, COV)
    assert ok.accepted, ok.reason
    m.reset()
    # Baro says 90 m: the street looks 11 % wider than it would from there (Eq. 3, and the
    # correlation's own scale, disagree with the baro by more than the 8 % allowed). Far larger
    # disagreements leave no admissible pair at all and end as no_borders or peak_weak.
    implausible = m.match(img, pose.roll_rad, pose.pitch_rad, pose.yaw_rad, 90.0, pose.north_m, pose.east_m, COV)
    m.reset()
    assert implausible.reason == SCALE_IMPLAUSIBLE
    # Prediction 60 m away: the template is not in the frame where the prediction puts it.
    assert m.match(img, pose.roll_rad, pose.pitch_rad, pose.yaw_rad, ALT_M, pose.north_m + 60, pose.east_m,
                   COV).reason == NOT_IN_VIEW
    # A featureless frame.
    flat = np.full_like(img, 120)
    assert m.match(flat, 0.0, 0.0, pose.yaw_rad, ALT_M, pose.north_m, pose.east_m, COV).reason == NO_BORDERS
    assert m.match(img, 0.0, 0.0, pose.yaw_rad, 0.0, pose.north_m, pose.east_m, COV).reason == BAD_INPUT
    # A prediction 4 m off with a claimed sigma of 0.3 m, searched widely: found, and gated out.
    wide = LandmarkMatcher(cam, wp.landmark.template, wp.landmark.gsd_m_px, wp.landmark.street_width_m, wp.north_m,
                           wp.east_m, LandmarkConfig(search_min_radius_m=8.0))
    fix = wide.match(img, pose.roll_rad, pose.pitch_rad, pose.yaw_rad, ALT_M, pose.north_m + 4.0, pose.east_m,
                     np.eye(2) * 0.09)
    assert fix.reason == INNOVATION_GATE
    assert math.hypot(fix.north_m - pose.north_m, fix.east_m - pose.east_m) < 0.3  # the fix itself was right
    with pytest.raises(ValueError, match="uint8"):
        m.match(img.astype(np.float32), 0.0, 0.0, 0.0, ALT_M, 0.0, 0.0, COV)


def test_second_peak_needs_a_valley():
    yy, xx = np.mgrid[0:41, 0:41].astype(np.float32)

    def bump(cy, cx, h, w):
        return h * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * w * w))

    one = bump(20, 20, 1.0, 6.0)  # a broad single peak: its shoulders are not a second peak
    ripple = one + 0.01 * np.sin(xx * 1.7).astype(np.float32)
    assert separate_peak(ripple, 20, 20, 4)[0] < 0.8
    two = np.maximum(bump(20, 10, 1.0, 2.0), bump(20, 30, 0.9, 2.0))
    assert separate_peak(two, 20, 10, 4)[0] == pytest.approx(0.9, abs=1e-3)


@pytest.mark.slow
def test_fixes_along_the_flight_with_alignment_reuse_and_look_alikes_after_it(paper, setup):
    """The scripted flight through all 7 waypoints at 5 Hz, every frame within 20 m matched.

    Frames after an accepted fix are aligned with the heading offset and scale learnt from it
    (Algorithm 1 runs again every 5th frame and after a rejection). Right after each pass, with
    that calibration fresh, frames over look-alike intersections must still be rejected.
    """
    from streetnavd.sim.trajectory import fly_waypoints

    _cam, matchers, rend = setup
    mission = paper.mission
    wps = [(w.north_m, w.east_m) for w in mission.waypoints]
    traj = fly_waypoints(wps, ALT_M, (mission.start_north_m, mission.start_east_m), mission.start_yaw_rad,
                         rate_hz=50.0, seed=3)[::10]
    rng = np.random.default_rng(53)
    others = _other_intersections(paper)
    errors, modes, reasons = [], Counter(), Counter()
    lookalike_accepted = lookalike_tried = 0
    current, drift = None, np.zeros(2)
    for s in traj:
        d = [math.hypot(s.pose.north_m - n, s.pose.east_m - e) for n, e in wps]
        i = int(np.argmin(d))
        if d[i] >= 20.0:
            if current is not None:  # leaving a landmark: try look-alikes with its calibration fresh
                for _ in range(3):
                    x = others[rng.integers(len(others))]
                    pose = Pose(x.north_m, x.east_m, -ALT_M, s.pose.roll_rad, s.pose.pitch_rad, s.pose.yaw_rad)
                    fix = _match(matchers[current], rend.render(pose, t_s=s.t_s), pose, rng,
                                 pred_ne=(wps[current][0] + rng.normal(0, 2), wps[current][1] + rng.normal(0, 2)),
                                 fresh=False)
                    lookalike_tried += 1
                    lookalike_accepted += fix.accepted
                current = None
            continue
        if current != i:
            matchers[i].reset()
            current = i
        drift = 0.9 * drift + rng.normal(0.0, 0.6, 2)  # a VO prediction error that wanders
        fix = _match(matchers[i], rend.render(s.pose, t_s=s.t_s, velocity_ned_m_s=s.velocity_ned_m_s), s.pose, rng,
                     pred_ne=(s.pose.north_m + drift[0], s.pose.east_m + drift[1]), alt_m=s.pose.alt_m + 1.0,
                     fresh=False)
        reasons[fix.reason] += 1
        if fix.accepted:
            errors.append(_error_m(fix, s.pose))
            modes[fix.aligned_by] += 1
    errors = np.array(errors)
    n = sum(reasons.values())
    print(f"\nflight: {len(errors)} of {n} frames within 20 m gave fixes ({dict(modes)}), error p50 "
          f"{np.median(errors):.3f} max {errors.max():.3f} m; rejections {dict(reasons)}; look-alikes right after a "
          f"pass: {lookalike_accepted} of {lookalike_tried} accepted")
    assert len(errors) >= 0.6 * n
    assert modes["previous_fix"] > 0 and modes["borders"] > 0
    assert errors.max() <= 0.3
    assert lookalike_tried >= 9 and lookalike_accepted == 0


def test_alignment_reuse_with_an_estimator_that_applies_the_fix_yaw(paper, setup):
    """After the first fix the prediction's heading is corrected (as an estimator would do with
    ``yaw_rad``); the learnt AHRS offset must not be applied on top of it."""
    _cam, matchers, rend = setup
    wp = paper.mission.waypoints[4]
    m = matchers[4]
    m.reset()
    rng = np.random.default_rng(55)
    errors, yaw_err, modes = [], [], Counter()
    yaw_pred_bias = math.radians(3.0)  # raw AHRS heading error until the first fix
    for k in range(12):
        pose = Pose(wp.north_m + 8.0 - 1.2 * k, wp.east_m + 2.0, -ALT_M, 0.01 * math.sin(k), -0.02, 1.1)
        fix = _match(m, rend.render(pose, t_s=0.2 * k), pose, rng, pred_yaw=pose.yaw_rad + yaw_pred_bias,
                     fresh=False)
        if fix.accepted:
            errors.append(_error_m(fix, pose))
            yaw_err.append(abs(math.degrees(math.remainder(fix.yaw_rad - pose.yaw_rad, 2 * math.pi))))
            modes[fix.aligned_by] += 1
            yaw_pred_bias = math.remainder(fix.yaw_rad - pose.yaw_rad, 2 * math.pi)  # heading corrected
    print(f"\nheading-correcting estimator: {len(errors)} fixes {dict(modes)}, error max {max(errors):.3f} m, "
          f"yaw error max {max(yaw_err):.2f} deg")
    assert len(errors) >= 9 and modes["previous_fix"] >= 5
    assert max(errors) <= 0.3 and max(yaw_err) <= 0.5


def test_a_template_whose_kerbs_are_off_still_gives_the_true_heading(paper, setup):
    """A template model whose border direction is 1.2 deg off (as measured on some paper templates):
    Eq. 3's psi carries the error, the correlation's rotation refinement removes most of it."""
    import dataclasses

    cam, _matchers, rend = setup
    wp = paper.mission.waypoints[0]
    m = LandmarkMatcher(cam, wp.landmark.template, wp.landmark.gsd_m_px, wp.landmark.street_width_m,
                        wp.north_m, wp.east_m)
    b = m.model.borders
    m.model = dataclasses.replace(m.model, borders=dataclasses.replace(b, angle_rad=b.angle_rad + math.radians(1.2)))
    rng = np.random.default_rng(11)
    yaw_err, eq3_err = [], []
    for k in range(20):
        yaw = rng.uniform(-math.pi, math.pi)
        pose = Pose(wp.north_m + rng.normal(0, 3), wp.east_m + rng.normal(0, 3), -100.0, rng.normal(0, 0.05),
                    rng.normal(0, 0.05), yaw)
        m.reset()
        fix = m.match(rend.render(pose, t_s=0.1 * k), pose.roll_rad, pose.pitch_rad, yaw + math.radians(0.5), 100.0,
                      pose.north_m + rng.normal(0, 1), pose.east_m + rng.normal(0, 1), np.eye(2))
        if fix.accepted and fix.aligned_by == "borders":
            yaw_err.append(math.degrees(math.remainder(fix.yaw_rad - yaw, 2 * math.pi)))
            eq3_err.append(math.degrees(math.remainder(fix.psi_borders_rad - yaw, 2 * math.pi)))
    print(f"\ntemplate kerbs 1.2 deg off: {len(yaw_err)} fixes aligned by kerbs; Eq. 3 psi error median "
          f"{np.median(eq3_err):+.2f} deg, fix heading error median {np.median(yaw_err):+.2f} "
          f"max |{np.abs(yaw_err).max():.2f}| deg")
    assert len(yaw_err) >= 8
    assert abs(np.median(eq3_err)) > 0.9  # Eq. 3 alone is off by the template's error
    # Measured: Eq. 3 +1.11 deg, the fix +0.37 deg (a third of it; the rest is where the
    # correlation's rotation optimum lies at half resolution).
    assert abs(np.median(yaw_err)) < 0.5 * abs(np.median(eq3_err))
