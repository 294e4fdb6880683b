"""A second peak that fits far worse is no rival (LandmarkConfig.min_residual_ratio).

Seed 7's wp5 sits on a crossing whose stripes also correlate with the template about a metre off.
Aligned by the prediction, the raw peaks are close (a ratio over 0.9), which the ratio test alone
calls ambiguous on nearly every frame (the closed loop flew past wp5 with no fix). Both refined,
the true place scores 0.96-0.995 and the rival 0.88-0.91: 1 - NCC, what a match leaves
unexplained, is 0.01-0.04 against 0.09-0.12, and the main peak is a clear winner."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.core.landmark import PEAK_NOT_UNIQUE, LandmarkConfig, LandmarkMatcher
from streetnavd.sim.render import Renderer
from streetnavd.sim.scenarios import build_scenario


def _frames_over(scenario, wp, n: int, seed: int):
    rng = np.random.default_rng(seed)
    cam = CameraModel.default(300, 300)
    rend = Renderer(scenario.world, cam, seed=seed)
    for k in range(n):
        r, a = 6.0 * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
        roll, pitch = rng.normal(0.0, math.radians(2.0), 2)
        pose = Pose(wp.north_m + r * math.cos(a), wp.east_m + r * math.sin(a), -100.0, float(roll), float(pitch),
                    rng.uniform(-math.pi, math.pi))
        pred = np.array([pose.north_m, pose.east_m]) + rng.normal(0.0, 1.0, 2)
        yield cam, pose, rend.render(pose, t_s=0.1 * k), pred


@pytest.mark.slow
def test_a_stripe_shifted_second_peak_does_not_block_the_fix():
    scenario = build_scenario("paper", 7)
    wp = scenario.mission.waypoints[4]  # wp5
    assert wp.name == "wp5" and wp.landmark is not None
    outcome = {}
    # The residual rule is a property of grey-level NCC's peaks (its gates then: 0.88 / 0.93);
    # compared by gradient orientation (the default since issue 17) the stripes are no rival at all.
    grey = {"appearance": "intensity", "min_score": 0.88, "heading_only_min_score": 0.93}
    for name, cfg in (("ratio only", LandmarkConfig(min_residual_ratio=0.0, **grey)),
                      ("residual rule", LandmarkConfig(**grey)), ("default", LandmarkConfig())):
        reasons, errors = Counter(), []
        for cam, pose, img, pred in _frames_over(scenario, wp, 30, seed=3):
            m = LandmarkMatcher(cam, wp.landmark.template, wp.landmark.gsd_m_px, wp.landmark.street_width_m,
                                wp.north_m, wp.east_m, cfg)
            f = m.match(img, pose.roll_rad, pose.pitch_rad, pose.yaw_rad + math.radians(1.0), 100.0,
                        float(pred[0]), float(pred[1]), np.eye(2) * 1.0)
            reasons[f.reason or "accepted"] += 1
            if f.accepted:
                errors.append(math.hypot(f.north_m - pose.north_m, f.east_m - pose.east_m))
        outcome[name] = (reasons, errors)
        print(f"\nseed 7 wp5, 30 frames, {name}: {dict(reasons)}; accepted error max "
              f"{max(errors) if errors else float('nan'):.2f} m")
    ratio_reasons, _ = outcome["ratio only"]
    reasons, errors = outcome["residual rule"]
    assert ratio_reasons[PEAK_NOT_UNIQUE] >= 10  # the ambiguity is real under the ratio test
    assert reasons["accepted"] >= ratio_reasons["accepted"] + 8
    # Exact attitude: what is left is the match itself. No accepted fix sits on the shifted peak.
    assert max(errors) < 0.5
    default, d_errors = outcome["default"]
    assert default["accepted"] >= reasons["accepted"] - 3 and max(d_errors) < 0.5
