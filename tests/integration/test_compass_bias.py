"""A compass that goes off once airborne is measured again from the kerbs (issue 17 item 4)."""

from __future__ import annotations

import pytest

from streetnavd.sim.closed_loop import SimOptions, run_simulation
from streetnavd.sim.scenarios import build_scenario

pytestmark = pytest.mark.slow


def test_a_compass_8_deg_off_in_flight_is_found_from_the_kerbs_before_the_first_waypoint():
    # Seed 1: the take-off template gives no fix in the climb, so only the kerbs can measure the
    # heading. Searching them within the usual 8 deg, the flight was 14 m off at wp1 and 61 m at
    # the end (rms 33 m); with the wide search (NavConfig.heading_search_after_s) the heading is
    # found in the climb and at the first legs. Measured over the first 75 s: rms 1.57 m, max
    # 2.64 m, wp1 passed 1.56 m from truth (the whole flight: rms 1.37 m, max 2.64 m).
    scenario = build_scenario("paper", 1, map_gap="season")
    res = run_simulation(scenario, SimOptions(seed=1, compass_bias_deg=8.0, max_time_s=75.0))
    r = res.report
    assert r["waypoints_passed"]  # wp1 passed within the 75 s
    assert r["navigation"]["heading_search_frames"] > 0
    assert r["rms_error_m"] < 2.0
    assert r["max_error_m"] < 3.0  # issue 17's bound for a compass 8 deg off
