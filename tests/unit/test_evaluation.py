"""Reports against truth: mission errors, the climb apart, and the accepted fixes' own errors."""

from __future__ import annotations

import math

import pytest

from streetnavd.analysis.evaluation import Evaluator, FrameRecord


def _ev() -> Evaluator:
    ev = Evaluator(landmark_points_ne=[(100.0, 0.0)], thr1_m=20.0)
    # Climbing over the start: not a mission frame, but its fix counts as a fix.
    ev.add(FrameRecord(0.0, (0.5, 0.0), (0.0, 0.0), "landmark", True, 1.0, climb=True, fix_ne=(0.3, 0.4)))
    for k in range(10):  # a leg to the landmark, the estimate 1 m east of the truth
        n = 10.0 * k
        ev.add(FrameRecord(1.0 + k, (n, 1.0), (n, 0.0), "vo", False, 2.0))
    # Two fixes at the landmark, both 0.2 m north and 0.1 m west of the truth: a bias.
    ev.add(FrameRecord(11.0, (100.0, 0.0), (100.0, 0.0), "landmark", True, 3.0, fix_ne=(100.2, -0.1)))
    ev.add(FrameRecord(12.0, (100.0, 0.0), (100.0, 0.0), "landmark", True, 3.0, fix_ne=(100.2, -0.1)))
    return ev


def test_mission_errors_leave_the_climb_out():
    r = _ev().report()
    assert r["max_error_m"] == pytest.approx(1.0)
    assert r["rms_error_m"] == pytest.approx(math.sqrt(10 / 12), abs=1e-4)
    assert r["final_error_m"] == pytest.approx(0.0)
    assert r["climb"] == {"frames": 1, "rms_error_m": pytest.approx(0.5), "max_error_m": pytest.approx(0.5)}


def test_fix_errors_are_the_measurements_against_truth_with_their_bias():
    f = _ev().report()["fix_error_m"]
    assert f["count"] == 3
    assert f["max"] == pytest.approx(0.5)  # the climb's fix: (0.3, 0.4) off
    assert f["p50"] == pytest.approx(math.hypot(0.2, 0.1), abs=1e-4)
    assert f["mean_north"] == pytest.approx((0.3 + 0.2 + 0.2) / 3, abs=1e-4)
    assert f["mean_east"] == pytest.approx((0.4 - 0.1 - 0.1) / 3, abs=1e-4)


def test_no_truth_no_fix_errors():
    ev = Evaluator(landmark_points_ne=[], thr1_m=20.0)
    ev.add(FrameRecord(0.0, (0.0, 0.0), None, "landmark", True, 1.0, fix_ne=(1.0, 1.0)))
    assert ev.report()["fix_error_m"] == {"count": 0}


def test_path_length_is_the_flown_one_from_truth_else_from_the_estimate():
    r = _ev().report()
    assert r["path_length_m"] == pytest.approx(100.0) and r["path_length_source"] == "truth"  # climb left out
    ev = Evaluator(landmark_points_ne=[], thr1_m=20.0)
    for k, (n, e) in enumerate(((0.0, 0.0), (3.0, 4.0), (3.0, 10.0))):
        ev.add(FrameRecord(float(k), (n, e), None, "vo", False, 1.0))
    r = ev.report(mission_path_length_m=50.0)
    assert r["path_length_m"] == pytest.approx(11.0) and r["path_length_source"] == "estimate"
    assert r["mission_path_length_m"] == 50.0


def test_the_heading_error_is_over_the_mission_frames_in_degrees():
    ev = Evaluator(landmark_points_ne=[], thr1_m=20.0)
    # The climb's 20 deg is not the mission's; then 3, -4 (the largest by size) and 0 deg.
    ev.add(FrameRecord(0.0, (0.0, 0.0), (0.0, 0.0), "vo", False, 1.0, climb=True, yaw_err_rad=math.radians(20.0)))
    for k, deg in enumerate((3.0, -4.0, 0.0)):
        ev.add(FrameRecord(1.0 + k, (0.0, 0.0), (0.0, 0.0), "vo", False, 1.0, yaw_err_rad=math.radians(deg)))
    h = ev.report()["heading_error_deg"]
    assert h["max"] == pytest.approx(4.0) and h["final"] == pytest.approx(0.0)
    assert h["rms"] == pytest.approx(math.sqrt(25.0 / 3.0), abs=1e-3)
    assert "heading_error_deg" not in _ev().report()  # no heading truth, no key
