"""A compass that goes off once airborne is measured again from the kerbs (issue 17 item 4)."""

from __future__ import annotations

import pytest

from streetnavd.sim.closed_loop import SimOptions, run_simulation
from streetnavd.sim.scenarios import build_scenario

pytestmark = pytest.mark.slow


def test_a_compass_15_deg_off_in_flight_is_found_from_the_kerbs_before_the_first_waypoint():
    # Seed 1: the take-off template gives no fix in the climb, so only the kerbs can measure the
    # heading, and the 15 deg come on top of the ground alignment's own error: 21.4 deg off in the
    # climb. With a +-20 deg search at 10 % per agreeing pair the flight was lost (no fix at all,
    # 70 m rms, 132 m max); at 8 deg the same seed was 61 m off before any wide search. Now
    # (NavConfig.heading_search_rad 30 deg, heading_search_gain 0.5), measured over the first
    # 75 s: the mission's heading error max 0.54 deg, final 0.01 deg; wp1 passed; rms 1.87 m,
    # max 2.52 m, of which the autopilot's own tilt error (its EKF flies on the 15 deg wrong yaw:
    # tilt ~ acceleration x yaw error / g) is 1.39 m rms and the navigator's rest 1.14 / 1.75 m.
    # The tilt error was 2.01 m rms before the guidance limited the acceleration by the learnt
    # heading error (GuidanceParams.heading_error_tilt_budget_m: 0.5 m/s^2 here, not 1.5).
    scenario = build_scenario("paper", 1, map_gap="season")
    res = run_simulation(scenario, SimOptions(seed=1, compass_bias_deg=15.0, max_time_s=96.0))
    r = res.report
    assert r["waypoints_passed"]  # wp1 passed within the 96 s (75 s before the 24.2 s wait to arm)
    assert r["navigation"]["heading_search_frames"] > 0
    assert r["heading_error_deg"]["max"] < 2.0
    assert r["heading_error_deg"]["final"] < 1.0
    rest = r["attitude_error_budget"]
    assert rest["rest_rms_m"] < 1.5 and rest["rest_max_m"] < 3.0  # the navigator's share of the error
    assert rest["tilt_rms_m"] < 1.7  # the autopilot's tilt error, which no image removes: 2.01 m at 1.5 m/s^2
    assert r["rms_error_m"] < 2.5
    # ... and the operator is told: the autopilot flies 16.3 deg off the measured heading (its
    # yaw error against truth: 17.1 deg at 75 s), 3 s into the mission.
    warned = r["autopilot_heading_mismatch"]
    assert warned is not None
    assert abs(warned["autopilot_minus_measured_deg"] - r["autopilot_yaw_error_deg"]) < 2.0
