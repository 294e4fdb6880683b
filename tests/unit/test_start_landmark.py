"""The take-off template: matched while climbing, it fixes the position and measures the heading.

The vehicle is set down facing the mission's start heading only as well as a person can align
it (a few degrees): the matcher searches the heading around the prediction when the kerbs do not
give it, and the fix's heading is a measurement either way.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.core.landmark import LandmarkConfig, LandmarkMatcher
from streetnavd.mission import load_mission, write_mission
from streetnavd.sim.render import Renderer
from streetnavd.sim.scenarios import START_TEMPLATE_PX, build_scenario

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def seed1(tmp_path_factory):
    return build_scenario("paper", 1, out_dir=tmp_path_factory.mktemp("seed1"))


def test_scenario_writes_a_start_template_that_loads_back(seed1):
    lm = seed1.mission.start_landmark
    assert lm is not None and lm.template.shape == (START_TEMPLATE_PX, START_TEMPLATE_PX)
    again = load_mission(seed1.mission.source)
    assert again.start_landmark is not None
    assert np.array_equal(again.start_landmark.template, lm.template)
    assert again.start_landmark.street_width_m == lm.street_width_m
    out = seed1.mission.source.parent / "copy.yaml"
    write_mission(out, again)
    assert load_mission(out).start_landmark.template_path == lm.template_path


def _take_off_frames(scenario, render_seed: int, rng_seed: int, n: int = 40):
    """Frames over the take-off point at 70-100 m, any yaw, the heading predicted up to 4 deg off
    (set down by eye, a compass in a city), matched with the take-off matcher: (pose, fix)."""
    lm = scenario.mission.start_landmark
    cam = CameraModel.default(300, 300)
    m = LandmarkMatcher(cam, lm.template, lm.gsd_m_px, lm.street_width_m, 0.0, 0.0, LandmarkConfig.take_off())
    rend = Renderer(scenario.world, cam, seed=render_seed)
    rng = np.random.default_rng(rng_seed)
    for k in range(n):
        yaw, alt = rng.uniform(-math.pi, math.pi), rng.uniform(70.0, 100.0)
        pose = Pose(rng.normal(0, 2), rng.normal(0, 2), -alt, rng.normal(0, 0.05), rng.normal(0, 0.05), yaw)
        m.reset()
        heading_err = math.radians(rng.uniform(-4.0, 4.0))
        fix = m.match(rend.render(pose, t_s=0.1 * k), pose.roll_rad, pose.pitch_rad, yaw + heading_err, alt,
                      pose.north_m + rng.normal(0, 1), pose.east_m + rng.normal(0, 1), np.eye(2))
        yield pose, fix


def test_start_fixes_while_climbing_measure_position_and_heading(seed1):
    how, pos_err, yaw_err = Counter(), [], []
    for pose, fix in _take_off_frames(seed1, render_seed=3, rng_seed=0):
        yaw = pose.yaw_rad
        how[fix.aligned_by if fix.accepted else fix.reason] += 1
        if fix.accepted:
            pos_err.append(math.hypot(fix.north_m - pose.north_m, fix.east_m - pose.east_m))
            assert math.isfinite(fix.yaw_rad)
            yaw_err.append(abs(math.degrees(math.remainder(fix.yaw_rad - yaw, 2 * math.pi))))
    print(f"\nstart template, 40 frames at 70-100 m, heading predicted up to 4 deg off: {dict(how)}; "
          f"position error max {max(pos_err):.2f} m, heading error p50 {np.median(yaw_err):.2f} "
          f"max {max(yaw_err):.2f} deg")
    assert len(pos_err) >= 30
    assert how["heading_search"] >= 3  # frames without kerbs: the heading came from the search
    assert max(pos_err) < 0.3
    assert max(yaw_err) < 0.6


@pytest.fixture(scope="module")
def seed10():
    return build_scenario("paper", 10)


def test_a_symmetric_start_crossing_still_measures_the_heading(seed10):
    """Seed 10's take-off crossing matches in two places (its template is symmetric enough that
    most frames give no unique peak), and its template's kerbs are 1.2 deg off the street: Eq. 3
    alone would give a heading a degree off. The heading search around the kerbs' psi and the
    rotation at the best peak give the heading anyway: flagged ``heading_only`` (no position) on
    frames that score well enough (LandmarkConfig.heading_only_min_score), or as a fix on the
    frames where, both peaks refined, the main one leaves a third or less of what the rival leaves
    unexplained (LandmarkConfig.min_residual_ratio; 0.97-0.98 against 0.85-0.92). Those fixes must
    be right. Since session 15 the rival, a stripe period off (within
    LandmarkConfig.near_rival_max_m), no longer rejects: the fix comes with its covariance grown by
    the rival's offset, and it must still be right."""
    how, yaw_err, eq3_err, pos_err, widened = Counter(), [], [], [], 0
    for pose, fix in _take_off_frames(seed10, render_seed=5, rng_seed=1):
        yaw = pose.yaw_rad
        how["accepted" if fix.accepted else ("heading_only" if fix.heading_only else fix.reason)] += 1
        if fix.accepted:
            pos_err.append(math.hypot(fix.north_m - pose.north_m, fix.east_m - pose.east_m))
            # A close rival's offset is in the covariance: its long axis is more than the
            # isotropic match + tilt variance (about 0.3 m^2 at this height) by a stripe period.
            eig = np.linalg.eigvalsh(fix.cov_ne_m2)
            widened += bool(eig[-1] - eig[0] > 0.25)
        if fix.heading_only or fix.accepted:
            yaw_err.append(abs(math.degrees(math.remainder(fix.yaw_rad - yaw, 2 * math.pi))))
        if math.isfinite(fix.psi_borders_rad):
            eq3_err.append(abs(math.degrees(math.remainder(fix.psi_borders_rad - yaw, 2 * math.pi))))
    yaw_err = np.array(yaw_err)
    print(f"\nseed-10 start, 40 frames: {dict(how)}; heading error of the measuring frames p50 "
          f"{np.median(yaw_err):.3f} p90 {np.percentile(yaw_err, 90):.3f} max {yaw_err.max():.2f} deg; "
          f"Eq. 3 alone p50 {np.median(eq3_err):.2f} deg")
    print(f"accepted fixes' position error max {max(pos_err, default=float('nan')):.2f} m")
    # Compared by grey level (the paper's NCC) the position was ambiguous on most frames (26 of
    # 40) and 6 fixes came; by gradient orientation (LandmarkConfig.appearance, since issue 17)
    # the crossing is far less symmetric: measured 23 fixes, 10 heading-only, 4 not unique; with
    # the close rival taken for what it is (a stripe period, near_rival_max_m): 37 fixes of the
    # 37 frames with the template in view.
    assert how["accepted"] >= 30
    print(f"fixes with a close rival in their covariance: {widened}")
    assert widened >= 10  # measured 16: the fixes that had a close rival say so in their covariance
    assert max(pos_err, default=0.0) < 0.3  # measured: 0.16 m at worst
    assert how["heading_only"] + how["accepted"] >= 20
    assert np.median(eq3_err) > 0.7  # the template's kerbs are off: Eq. 3 alone is not enough
    # The heading from the correlation: p50 0.04 deg, max 0.87 deg measured (grey-level NCC: max
    # under 0.3 deg on its 7 measuring frames, and no fix at all across a map gap).
    assert np.median(yaw_err) < 0.1
    assert yaw_err.max() < 1.0
