"""Heading from any mapped street's kerbs, against simulator truth (rendered frames, 100 m)."""

from __future__ import annotations

import math
import re
from collections import Counter

import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.core.street_heading import NO_STREET, StreetHeadingMeter
from streetnavd.core.street_map import StreetMap, StreetSegment
from streetnavd.sim.render import Renderer


@pytest.fixture(scope="module")
def street_map(world0) -> StreetMap:
    return StreetMap.from_data(world0.metadata())


def _frames(world, n: int, seed: int, heading_error_deg: tuple[float, float]):
    """Random poses over the city (7 deg-class tilt), frames, and the AHRS-like inputs."""
    cam = CameraModel.default(300, 300)
    rend = Renderer(world, cam, seed=seed)
    rng = np.random.default_rng(seed)
    for k in range(n):
        yaw = rng.uniform(-math.pi, math.pi)
        pose = Pose(rng.uniform(-200, 200), rng.uniform(-200, 200), -100.0, math.radians(rng.normal(0, 3)),
                    math.radians(rng.normal(0, 3)), yaw)
        err = math.radians(rng.uniform(*heading_error_deg)) * rng.choice([-1.0, 1.0])
        inputs = (pose.roll_rad + math.radians(rng.normal(0, 0.3)), pose.pitch_rad + math.radians(rng.normal(0, 0.3)),
                  yaw + err, 100.0 + rng.normal(0, 1.0), pose.north_m + rng.normal(0, 1.5),
                  pose.east_m + rng.normal(0, 1.5), 1.0)
        yield rend.render(pose, t_s=0.1 * k), inputs, pose


def test_kerbs_of_any_mapped_street_measure_the_heading(world0, street_map):
    cam = CameraModel.default(300, 300)
    meter = StreetHeadingMeter(cam, street_map)
    how, err = Counter(), []
    for img, inputs, pose in _frames(world0, 80, 2, (0.0, 1.5)):
        r = meter.measure(img, *inputs)
        how[r.reason or "ok"] += 1
        if r.ok:
            err.append(abs(math.degrees(math.remainder(r.yaw_rad - pose.yaw_rad, 2 * math.pi))))
    err = np.array(err)
    print(f"\n80 frames anywhere over the city, heading predicted up to 1.5 deg off: {dict(how)}; "
          f"heading error p50 {np.median(err):.3f} p90 {np.percentile(err, 90):.3f} max {err.max():.2f} deg")
    assert how["ok"] >= 48  # most frames over a city hold a mapped street's kerbs
    assert np.median(err) < 0.1
    assert np.percentile(err, 90) < 0.3


def test_a_prediction_beyond_the_gate_gives_no_measurement(world0, street_map):
    # 4-6 deg off: the kerbs are found (the direction search is wider) but not taken.
    meter = StreetHeadingMeter(CameraModel.default(300, 300), street_map)
    results = [meter.measure(img, *inputs) for img, inputs, _ in _frames(world0, 30, 3, (4.0, 6.0))]
    assert not any(r.ok for r in results)
    assert any(r.reason == "outside_gate" for r in results)


def test_a_wide_search_measures_a_heading_8_to_15_deg_off(world0, street_map):
    # A compass off in flight (motor currents): with the search +-20 deg the kerbs still measure
    # the heading, to the same few tenths of a degree, and never another street's.
    meter = StreetHeadingMeter(CameraModel.default(300, 300), street_map)
    narrow, err = 0, []
    for img, inputs, pose in _frames(world0, 60, 4, (8.0, 15.0)):
        narrow += meter.measure(img, *inputs).ok
        r = meter.measure(img, *inputs, yaw_search_rad=math.radians(20.0))
        if r.ok:
            err.append(abs(math.degrees(math.remainder(r.yaw_rad - pose.yaw_rad, 2 * math.pi))))
    err = np.array(err)
    print(f"\n60 frames, heading 8-15 deg off: {err.size} measured with the wide search ({narrow} without); "
          f"error p50 {np.median(err):.3f} p90 {np.percentile(err, 90):.3f} max {err.max():.2f} deg")
    assert narrow == 0
    assert err.size >= 30
    # Measured: 38 of 60, p50 0.03 deg, p90 0.14 deg, one pair 1.55 deg off (the navigator takes
    # a wide search's heading only when the next one agrees within 1.5 deg).
    assert np.median(err) < 0.15
    assert np.percentile(err, 90) < 0.3
    assert err.max() < 2.0


def test_no_mapped_street_in_view_is_named(world0):
    far = StreetMap([StreetSegment("far", 5000.0, 5000.0, 5100.0, 5000.0, 10.0)])
    meter = StreetHeadingMeter(CameraModel.default(300, 300), far)
    img, inputs, _ = next(_frames(world0, 1, 4, (0.0, 1.0)))
    assert meter.measure(img, *inputs).reason == NO_STREET


def test_street_map_near_and_validation():
    m = StreetMap([StreetSegment("a", 0.0, 0.0, 100.0, 0.0, 10.0), StreetSegment("b", 0.0, 50.0, 0.0, 150.0, 8.0)])
    assert [s.name for s in m.near(50.0, 20.0, 25.0)] == ["a"]
    assert sorted(s.name for s in m.near(0.0, 30.0, 30.0)) == ["a", "b"]
    assert m.segments[0].azimuth_rad == pytest.approx(0.0)
    assert m.segments[1].azimuth_rad == pytest.approx(math.pi / 2)
    assert StreetMap.from_data(m.to_data()).segments == m.segments
    for bad, msg in [({}, "needs a list 'streets'"),
                     ({"streets": [{"name": "x", "north0_m": 0}]}, "streets[0]: needs"),
                     ({"streets": [{"name": "x", "north0_m": 0, "east0_m": 0, "north1_m": 1, "east1_m": 0,
                                    "width_m": -2}]}, "width_m positive"),
                     ({"streets": [{"name": "x", "north0_m": 0, "east0_m": 0, "north1_m": 0, "east1_m": 0,
                                    "width_m": 5}]}, "same point")]:
        with pytest.raises(ValueError, match=re.escape(msg)):
            StreetMap.from_data(bad, "m.json")


def test_a_bad_street_entry_names_its_field():
    from streetnavd.core.street_map import StreetMap

    good = {"name": "a", "north0_m": 0, "east0_m": 0, "north1_m": 10, "east1_m": 0, "width_m": 12}
    with pytest.raises(ValueError, match=r"streets\[1\]\.east1_m: not a number: 'x'"):
        StreetMap.from_data({"streets": [good, {**good, "east1_m": "x"}]})
    with pytest.raises(ValueError, match=r"streets\[0\]: needs name"):
        StreetMap.from_data({"streets": [{k: v for k, v in good.items() if k != "width_m"}]})
