"""Visual odometry against simulator truth: 100-frame segments at 100 m with 7 deg vibration.

Frames are rendered from the true pose (parallax of roofs and trees, sensor noise, exposure
wander). The VO gets the attitude and altitude an autopilot would give: roll and pitch 0.3 deg
off, heading 2 deg off, baro 1 m high, plus white noise (0.05 deg, 0.15 m).
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel, pixels_to_ground
from streetnavd.core.vision_geometry import level_from_cam
from streetnavd.core.vo import (
    BAD_INPUT,
    FIRST_FRAME,
    IMPLAUSIBLE_MOTION,
    TOO_LITTLE_TEXTURE,
    VisualOdometry,
    VoConfig,
)
from streetnavd.sim.render import Renderer
from streetnavd.sim.trajectory import straight_segment

RATE_HZ = 10.0
SPEED_M_S = 10.0
ROLL_PITCH_BIAS = math.radians(0.3)
YAW_BIAS = math.radians(2.0)
BARO_BIAS_M = 1.0

SEGMENTS = {
    "straight NE": {"start_ne": (-100.0, 50.0), "heading_rad": 0.3, "yaw_rate_rad_s": 0.0, "seed": 1},
    "straight S": {"start_ne": (20.0, 100.0), "heading_rad": 2.0, "yaw_rate_rad_s": 0.0, "seed": 2},
    "turning left": {"start_ne": (0.0, 0.0), "heading_rad": 1.0, "yaw_rate_rad_s": math.radians(20.0), "seed": 3},
    "turning right": {"start_ne": (100.0, -50.0), "heading_rad": -2.5, "yaw_rate_rad_s": math.radians(-25.0),
                      "seed": 4},
}


def _fly(world, camera, segment, biased: bool, config: VoConfig | None = None):
    traj = straight_segment(segment["start_ne"], segment["heading_rad"], SPEED_M_S, 100, RATE_HZ, 100.0, 7.0,
                            segment["yaw_rate_rad_s"], seed=segment["seed"])
    rend = Renderer(world, camera, seed=segment["seed"])
    rng = np.random.default_rng(segment["seed"] + 100)
    vo = VisualOdometry(camera, VoConfig() if config is None else config)
    rb, yb, ab = (ROLL_PITCH_BIAS, YAW_BIAS, BARO_BIAS_M) if biased else (0.0, 0.0, 0.0)
    results = []
    for s in traj:
        p = s.pose
        img = rend.render(p, t_s=s.t_s, velocity_ned_m_s=s.velocity_ned_m_s)
        n = rng.normal(0.0, math.radians(0.05), 3)
        results.append(vo.step(img, p.roll_rad + rb + n[0], p.pitch_rad + rb + n[1], p.yaw_rad + yb + n[2],
                               p.alt_m + ab + rng.normal(0.0, 0.15), s.t_s))
    return traj, results


def _summed_error(traj, results):
    total = np.sum([r.delta_ned_m for r in results if r.ok], axis=0)
    truth = traj[-1].pose.position_ned() - traj[0].pose.position_ned()
    dist = sum(float(np.linalg.norm(traj[k + 1].pose.position_ned()[:2] - traj[k].pose.position_ned()[:2]))
               for k in range(len(traj) - 1))
    return total, truth, dist


def _vertical_offset(camera, pose) -> np.ndarray:
    """Ground offset from the nadir of the ray an AHRS with the roll/pitch bias takes for vertical."""
    ray = level_from_cam(pose.roll_rad + ROLL_PITCH_BIAS, pose.pitch_rad + ROLL_PITCH_BIAS).T @ np.array([0, 0, 1.0])
    uv = (camera.k_matrix @ (ray / ray[2]))[:2]
    return pixels_to_ground(camera, pose, uv[None, :])[0, :2] - pose.position_ned()[:2]


@pytest.fixture(scope="module")
def camera():
    return CameraModel.default(300, 300)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SEGMENTS))
def test_vo_drift_over_100_frames_with_autopilot_errors(world0, camera, name):
    # The increments as the given attitude makes them (the heading kept as given: heading tracking
    # is tested below, against a compass whose error changes).
    traj, results = _fly(world0, camera, SEGMENTS[name], biased=True, config=VoConfig(track_heading=False))
    reasons = Counter(r.reason for r in results)
    assert results[0].reason == FIRST_FRAME
    assert reasons[None] >= 97, dict(reasons)
    total, truth, dist = _summed_error(traj, results)
    err = float(np.linalg.norm(total[:2] - truth[:2]))
    # What no monocular VO can see: the heading error rotates every increment, the baro error scales
    # them. Remove exactly that and what is left is the VO's own error.
    # The roll/pitch bias does not accumulate: the increments telescope to the difference of where
    # the believed vertical meets the ground at the last and the first frame (bounded by 1.5 m).
    c, s = math.cos(-YAW_BIAS), math.sin(-YAW_BIAS)
    scale = traj[0].pose.alt_m / (traj[0].pose.alt_m + BARO_BIAS_M)
    corrected = scale * np.array([c * total[0] - s * total[1], s * total[0] + c * total[1]])
    tilt_term = _vertical_offset(camera, traj[-1].pose) - _vertical_offset(camera, traj[0].pose)
    own = float(np.linalg.norm(corrected - tilt_term - truth[:2]))
    print(f"\nVO {name}: {dist:.0f} m, summed-increment error {err:.2f} m = {100 * err / dist:.2f} % "
          f"(AHRS/baro biases removed: {own:.2f} m = {100 * own / dist:.2f} %), vertical {total[2] - truth[2]:+.2f} m; "
          f"{dict(reasons)}")
    assert err <= 0.05 * dist  # sin(2 deg) = 3.5 % plus 1 % scale: the bias budget, not more
    assert own <= 0.015 * dist


@pytest.mark.slow
@pytest.mark.parametrize("name", ["straight NE", "turning right"])
def test_vo_drift_with_exact_attitude(world0, camera, name):
    traj, results = _fly(world0, camera, SEGMENTS[name], biased=False)
    total, truth, dist = _summed_error(traj, results)
    err = float(np.linalg.norm(total[:2] - truth[:2]))
    print(f"\nVO {name}, exact attitude/altitude: {100 * err / dist:.2f} % of {dist:.0f} m")
    assert err <= 0.015 * dist
    for r in results[1:]:
        assert r.ok and r.cov_ned_m2.shape == (3, 3)
        assert np.all(np.linalg.eigvalsh(r.cov_ned_m2) > 0)
        assert r.inliers >= VoConfig().min_inliers and r.tracked >= r.inliers


def _fly_through_anomaly(world, camera, segment, track: bool, ramp_rad: float):
    """The AHRS heading error ramps by ``ramp_rad`` over the segment (a magnetic anomaly); the
    caller adds each reported heading correction to the heading it gives, as the navigator does."""
    traj = straight_segment(segment["start_ne"], segment["heading_rad"], SPEED_M_S, 100, RATE_HZ, 100.0, 7.0,
                            segment["yaw_rate_rad_s"], seed=segment["seed"])
    rend = Renderer(world, camera, seed=segment["seed"])
    vo = VisualOdometry(camera, VoConfig(track_heading=track))
    offset, results = 0.0, []
    for k, smp in enumerate(traj):
        p = smp.pose
        img = rend.render(p, t_s=smp.t_s, velocity_ned_m_s=smp.velocity_ned_m_s)
        ahrs_yaw = p.yaw_rad + ramp_rad * k / (len(traj) - 1)
        r = vo.step(img, p.roll_rad, p.pitch_rad, ahrs_yaw + offset, p.alt_m, smp.t_s)
        offset += r.heading_correction_rad
        results.append(r)
    return traj, results, offset


@pytest.mark.slow
@pytest.mark.parametrize("name", ["straight NE", "turning left"])
def test_heading_tracking_follows_the_image_not_the_compass(world0, camera, name):
    ramp = math.radians(4.0)
    traj, plain, off_plain = _fly_through_anomaly(world0, camera, SEGMENTS[name], False, ramp)
    _, tracked, off_tracked = _fly_through_anomaly(world0, camera, SEGMENTS[name], True, ramp)
    e_plain = np.linalg.norm(np.subtract(*_summed_error(traj, plain)[:2])[:2])
    e_tracked = np.linalg.norm(np.subtract(*_summed_error(traj, tracked)[:2])[:2])
    print(f"\n{name}: compass error ramping 4 deg: summed error {e_plain:.2f} m as given, {e_tracked:.2f} m "
          f"tracking the heading (correction {math.degrees(off_tracked):+.2f} deg)")
    assert off_plain == 0.0
    assert math.degrees(off_tracked) == pytest.approx(-4.0, abs=0.8)  # it saw the compass turn away
    assert e_tracked < 0.5 * e_plain


def test_rotate_frame_keeps_the_keyframe_consistent(world0, camera):
    """Turning the heading reference mid-keyframe (a landmark fix): the next increments are in the
    new reference and as small as before, with no jump."""
    seg = SEGMENTS["straight NE"]
    traj = straight_segment(seg["start_ne"], seg["heading_rad"], SPEED_M_S, 12, RATE_HZ, 100.0, 7.0, 0.0,
                            seed=seg["seed"])
    rend = Renderer(world0, camera, seed=seg["seed"])
    vo = VisualOdometry(camera, VoConfig(track_heading=True))
    d = math.radians(3.0)
    errs = []
    for k, smp in enumerate(traj):
        p = smp.pose
        extra = d if k >= 6 else 0.0  # the caller's reference turns by 3 deg at frame 6
        if k == 6:
            vo.rotate_frame(d)
        r = vo.step(rend.render(p, t_s=smp.t_s), p.roll_rad, p.pitch_rad, p.yaw_rad + extra, p.alt_m, smp.t_s)
        if k > 0:
            assert r.ok, r.reason
            truth = p.position_ned()[:2] - traj[k - 1].pose.position_ned()[:2]
            c, sn = math.cos(extra), math.sin(extra)
            want = np.array([c * truth[0] - sn * truth[1], sn * truth[0] + c * truth[1]])  # in the turned frame
            errs.append(float(np.linalg.norm(r.delta_ned_m[:2] - want)))
    assert max(errs) < 0.15


def test_reasons_and_recovery(world0, camera):
    traj = straight_segment((30.0, 30.0), 0.5, SPEED_M_S, 6, RATE_HZ, 100.0, 7.0, seed=5)
    rend = Renderer(world0, camera, seed=5)
    frames = [rend.render(s.pose, t_s=s.t_s) for s in traj]
    vo = VisualOdometry(camera)

    def step(k, img=None, alt=None, t=None):
        p = traj[k].pose
        return vo.step(frames[k] if img is None else img, p.roll_rad, p.pitch_rad, p.yaw_rad,
                       p.alt_m if alt is None else alt, traj[k].t_s if t is None else t)

    first = step(0)
    assert not first.ok and first.reason == FIRST_FRAME and np.all(first.delta_ned_m == 0)
    assert step(1).ok
    bad = step(2, alt=0.0)
    assert bad.reason == BAD_INPUT and np.all(bad.delta_ned_m == 0)
    assert step(3).reason == FIRST_FRAME  # starts again after an unusable frame
    assert step(4, t=traj[3].t_s).reason == BAD_INPUT  # time did not advance
    flat = np.full_like(frames[0], 128)
    vo.reset()
    none = vo.step(flat, 0.0, 0.0, 0.0, 100.0, 0.0)
    assert none.reason == TOO_LITTLE_TEXTURE and not none.ok
    assert vo.step(flat, 0.0, 0.0, 0.0, 100.0, 0.1).reason == TOO_LITTLE_TEXTURE
    vo.reset()
    assert step(4).reason == FIRST_FRAME
    good = step(5)
    assert good.ok
    expected = traj[5].pose.position_ned() - traj[4].pose.position_ned()
    assert np.linalg.norm(good.delta_ned_m[:2] - expected[:2]) < 0.1


def test_faster_than_the_airframe_is_implausible(world0, camera):
    traj = straight_segment((-60.0, 120.0), 1.2, SPEED_M_S, 4, RATE_HZ, 100.0, 7.0, seed=6)
    rend = Renderer(world0, camera, seed=6)
    vo = VisualOdometry(camera, VoConfig(max_speed_m_s=5.0))
    out = [vo.step(rend.render(s.pose, t_s=s.t_s), s.pose.roll_rad, s.pose.pitch_rad, s.pose.yaw_rad,
                   s.pose.alt_m, s.t_s) for s in traj]
    assert [r.reason for r in out[1:]] == [IMPLAUSIBLE_MOTION] * 3
    assert all(np.all(r.delta_ned_m == 0) for r in out)


def test_a_jump_to_another_place_gives_no_increment(world0, camera):
    traj = straight_segment((0.0, 150.0), 0.0, SPEED_M_S, 3, RATE_HZ, 100.0, 7.0, seed=7)
    rend = Renderer(world0, camera, seed=7)
    vo = VisualOdometry(camera)
    for s in traj[:2]:
        vo.step(rend.render(s.pose, t_s=s.t_s), s.pose.roll_rad, s.pose.pitch_rad, s.pose.yaw_rad, 100.0, s.t_s)
    far = traj[2].pose
    elsewhere = type(far)(far.north_m + 45.0, far.east_m - 30.0, far.down_m, far.roll_rad, far.pitch_rad, far.yaw_rad)
    r = vo.step(rend.render(elsewhere, t_s=traj[2].t_s), far.roll_rad, far.pitch_rad, far.yaw_rad, 100.0,
                traj[2].t_s)
    assert not r.ok and np.all(r.delta_ned_m == 0), (r.reason, r.delta_ned_m)


class _CrossSlope:
    """Ground rising 4 % to the east, across a northbound track: the nadir stays at one height."""

    def height_m(self, north_m, east_m):
        return 0.04 * (np.asarray(east_m, dtype=np.float64) - 20.0)


def _heading_drift_over_slope(world, camera, config: VoConfig) -> float:
    traj = straight_segment((-80.0, 20.0), 0.0, SPEED_M_S, 100, RATE_HZ, 100.0, 0.0, 0.0, seed=7)
    rend = Renderer(world, camera, seed=7, terrain=_CrossSlope())
    vo = VisualOdometry(camera, config)
    offset = 0.0
    for smp in traj:
        p = smp.pose
        r = vo.step(rend.render(p, t_s=smp.t_s), p.roll_rad, p.pitch_rad, p.yaw_rad + offset, 100.0, smp.t_s)
        offset += r.heading_correction_rad
    return math.degrees(offset)


@pytest.mark.slow
def test_a_slope_across_the_track_is_not_read_as_a_turn(world0, camera):
    """Exact attitude, height exact above the nadir: any heading the VO tracks is its own error.
    Points on the uphill side are nearer and move faster, which a heading-only model reads as a
    rotation; solving the ground slope (VoConfig.solve_ground_slope) separates the two."""
    flat_model = _heading_drift_over_slope(world0, camera, VoConfig(solve_ground_slope=False))
    default = _heading_drift_over_slope(world0, camera, VoConfig())
    loose = _heading_drift_over_slope(world0, camera, VoConfig(ground_slope_sigma=0.03))
    print(f"\n4 % cross slope, 99 m north: heading drift {flat_model:+.2f} deg assuming flat ground, "
          f"{default:+.2f} deg solving the slope (prior 1 %), {loose:+.2f} deg (prior 3 %)")
    # Measured -1.35 / -1.07 / -0.40 deg. The default prior is weak on purpose: 3 % costs VO
    # position in fast turns (test_vo_drift_with_exact_attitude, turning right: 1.40 -> 1.60 % of
    # the distance); with a street map the kerbs carry the heading (core/street_heading.py).
    assert abs(flat_model) > 1.0  # the slope is read as a turn: the effect is real
    assert abs(default) < 0.9 * abs(flat_model)
    assert abs(loose) < 0.5 * abs(flat_model)
