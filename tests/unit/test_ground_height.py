"""The height above the ground from image scales, fused with the baro (core/ground_height.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.core.ground_height import GroundHeightConfig, GroundHeightFilter
from streetnavd.core.street_heading import StreetHeadingConfig, StreetHeadingMeter
from streetnavd.core.street_map import StreetMap
from streetnavd.sim.render import Renderer


def test_fixes_over_a_street_below_the_take_off_ground_teach_its_depth():
    """Streets 12 m below the take-off point, 150 m from it, baro 100 m: 50 fixes with 1 % noise
    put the height above the ground within 0.3 m of 112 m, and the variance says so."""
    rng = np.random.default_rng(1)
    f = GroundHeightFilter()
    f.predict(flown_m=150.0, dt_s=30.0)
    accepted = 0
    for _ in range(50):
        f.predict(flown_m=0.5, dt_s=0.05)
        accepted += f.measure(112.0 * (1 + rng.normal(0, 0.01)), 100.0, "fix").accepted
    # 12 m is more than the gate allows after 150 m (sigma 1.8 m): the first few are refused,
    # each refusal widens the gate, then the fixes are taken.
    assert 30 <= accepted < 50
    assert f.height_above_ground_m(100.0) == pytest.approx(112.0, abs=0.3)
    assert f.sigma_m < 0.6


def test_the_variance_grows_with_the_distance_flown_and_the_time():
    c = GroundHeightConfig()
    f = GroundHeightFilter(c)
    f.predict(flown_m=100.0, dt_s=10.0)
    assert f.var_m2 == pytest.approx(c.start_var_m2 + 100.0 * c.terrain_var_m2_per_m + 10.0 * c.baro_var_m2_per_s)


def test_kerbs_are_fused_as_the_median_of_a_window_so_a_wrong_pair_does_not_pull():
    """Seven street heights, two of them a wrong kerb pair 7 % off: what is fused is their
    median, exactly as if the five good ones alone had been seen; nothing before the window is full."""
    f, g = GroundHeightFilter(), GroundHeightFilter()
    for h in (f, g):
        h.predict(flown_m=30.0, dt_s=5.0)  # sigma ~1.8 m: a 12 % outlier alone would pass the gate
    heights = [95.0, 95.2, 88.0, 94.8, 95.1, 88.4, 95.0]
    results = [f.measure_street(h, 100.0) for h in heights]
    assert all(r is None for r in results[:-1])
    assert results[-1] is not None and results[-1].accepted
    assert g.measure(95.0, 100.0, "street").accepted
    assert f.offset_m == pytest.approx(g.offset_m, abs=1e-12)
    assert f.offset_m < 0.0  # toward 95 m
    mean = GroundHeightFilter()
    mean.predict(30.0, 5.0)
    assert mean.measure(float(np.mean(heights)), 100.0, "street").accepted  # averaging: 93.1 m
    assert mean.offset_m < f.offset_m


def test_a_single_far_off_height_is_refused_but_a_real_step_is_taken_after_a_few():
    """A height 25 m off the estimate (sigma 0.5 m) is refused and widens the variance; a height
    10 m off again and again (the ground really stepped down) is taken after a few tries."""
    f = GroundHeightFilter()
    first = f.measure(125.0, 100.0, "fix")
    assert not first.accepted and f.refused["fix"] == 1
    assert f.var_m2 > GroundHeightConfig().start_var_m2
    tries = 1
    while not f.measure(110.0, 100.0, "fix").accepted:
        tries += 1
        assert tries < 30
    assert tries >= 5
    for _ in range(5):
        assert f.measure(110.0, 100.0, "fix").accepted
    assert f.height_above_ground_m(100.0) == pytest.approx(110.0, abs=1.0)


def test_a_height_that_is_no_street_is_refused_however_uncertain():
    f = GroundHeightFilter()
    f.var_m2 = 1e6
    assert not f.measure(250.0, 100.0, "fix").accepted  # 150 m off at 100 m: max_offset_share
    assert not f.measure(math.nan, 100.0, "fix").accepted
    assert f.measure_street(-5.0, 100.0) is None


def test_the_kerbs_of_a_mapped_street_measure_the_height_above_it(world0):
    """Rendered frames 100 m above the streets: the kerbs' width against the map's gives the
    height to a few percent. With the baro saying 86 m (the streets 14 m below the take-off
    ground) the shipped width gate (12 %) finds few kerbs: a pair that far off the predicted
    width is taken for another pair (ground_height's failure mode); a gate widened by the
    height's uncertainty (``width_sigma_gate``) finds them and measures the true height."""
    street_map = StreetMap.from_data(world0.metadata())
    cam = CameraModel.default(300, 300)
    shipped = StreetHeadingMeter(cam, street_map)
    widened = StreetHeadingMeter(cam, street_map, StreetHeadingConfig(width_sigma_gate=3.0))
    rend = Renderer(world0, cam, seed=5)
    rng = np.random.default_rng(5)
    rel = {"known": [], "low": [], "low_widened": []}
    for k in range(40):
        pose = Pose(rng.uniform(-200, 200), rng.uniform(-200, 200), -100.0, math.radians(rng.normal(0, 2)),
                    math.radians(rng.normal(0, 2)), rng.uniform(-math.pi, math.pi))
        img = rend.render(pose, t_s=0.1 * k)
        for key, meter, baro in (("known", shipped, 100.0), ("low", shipped, 86.0), ("low_widened", widened, 86.0)):
            r = meter.measure(img, pose.roll_rad, pose.pitch_rad, pose.yaw_rad, baro, pose.north_m, pose.east_m,
                              1.0, alt_sigma_m=0.0 if key == "known" else 6.0)
            if r.ok:
                rel[key].append(r.height_from_width_m / 100.0 - 1.0)
    for key, values in rel.items():
        v = np.array(values)
        print(f"\n{key}: {len(v)} of 40 frames measured"
              + (f", height error p50 {100 * np.median(v):.2f} %, |e| p90 {100 * np.percentile(np.abs(v), 90):.2f} %"
                 if len(v) else ""))
    for key in ("known", "low_widened"):
        v = np.array(rel[key])
        assert len(v) >= 15
        assert abs(np.median(v)) < 0.02
        assert np.percentile(np.abs(v), 90) < 0.06
    assert len(rel["low"]) < len(rel["low_widened"]) // 3
