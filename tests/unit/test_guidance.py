"""Eq. 2 heading, Eq. 4 speed profile and the approach to a waypoint."""

from __future__ import annotations

import math

import pytest

from streetnavd.core.guidance import (
    GuidanceParams,
    OrbitWatch,
    heading_error_accel_m_s2,
    heading_rad,
    hold_over,
    passed_waypoint,
    speed_m_s,
    velocity_to_waypoint,
)

P = GuidanceParams()


@pytest.mark.parametrize(("to", "expected_deg"), [((10, 0), 0), ((0, 10), 90), ((-10, 0), 180), ((0, -10), -90),
                                                   ((10, 10), 45)])
def test_eq2_heading(to, expected_deg):
    assert math.degrees(heading_rad(0, 0, *to)) == pytest.approx(expected_deg)


@pytest.mark.parametrize(("d_next", "d_prev", "expected"), [
    (50.0, 50.0, 10.0),   # far from both: V_av
    (10.0, 60.0, 5.0),    # lambda = 10/20 -> 5 m/s
    (4.0, 60.0, 4.0),     # lambda * V_av = 2 < V_min -> 4
    (60.0, 15.0, 7.5),    # leaving a waypoint: recovers at the same ratio
    (20.0, 80.0, 10.0),   # d == thr1
])
def test_eq4_speed(d_next, d_prev, expected):
    assert speed_m_s(d_next, d_prev, P) == pytest.approx(expected)


def test_velocity_points_at_the_waypoint_and_holds_altitude():
    sp = velocity_to_waypoint(0, 0, 98.0, 100.0, 60, 80, -50, -50, P)
    assert sp.speed_m_s == pytest.approx(10.0)
    assert math.atan2(sp.ve_m_s, sp.vn_m_s) == pytest.approx(math.atan2(80, 60))
    assert sp.yaw_rad == pytest.approx(math.atan2(80, 60))
    assert sp.vd_m_s == pytest.approx(-1.2)  # 2 m low: climb at 0.6 m/s per m


def test_braking_only_where_the_vehicle_stops_and_yaw_hold():
    through = velocity_to_waypoint(0.5, 0, 100.0, 100.0, 0, 0, 30, 0, P)
    assert through.speed_m_s == pytest.approx(4.0)  # Eq. 4's lower bound: keep moving through
    stop = velocity_to_waypoint(3.0, 0, 100.0, 100.0, 0, 0, 30, 0, P, stop_there=True)
    v = stop.speed_m_s - 0.3  # run on for the response lag, then brake: stops 2.5 m on (d - thr2/2)
    assert v * P.response_lag_s + v * v / (2 * P.max_decel_m_s2) == pytest.approx(2.5)
    assert v < math.sqrt(2 * 1.5 * 2.5)  # slower than braking at once would allow
    assert stop.yaw_rad == pytest.approx(math.pi)  # the leg heading (south), not the noisy bearing


def test_a_waypoint_is_passed_inside_thr2_or_past_its_square_line_within_the_capture_radius():
    # leg from (0, 0) north to the waypoint at (30, 0)
    assert passed_waypoint(29.5, 0.3, 30, 0, 0, 0, P)  # inside thr2 = 1 m
    assert not passed_waypoint(28.0, 0.0, 30, 0, 0, 0, P)  # 2 m short of it: not yet
    assert passed_waypoint(30.5, 2.0, 30, 0, 0, 0, P)  # past the line, 2.1 m off: no turning back
    assert not passed_waypoint(30.5, 5.0, 30, 0, 0, 0, P)  # past it but beyond the capture radius
    assert not passed_waypoint(29.8, 3.0, 30, 0, 0, 0, P)  # within the radius but short of the line


def test_holding_is_gentle_and_still_inside_the_deadband():
    sp = hold_over(0.2, 0.0, 100.0, 100.0, 0.0, 0.0, 0.0, P)
    assert sp.speed_m_s == 0.0  # 0.2 m: the estimate's own wander
    sp = hold_over(5.0, 0.0, 100.0, 100.0, 0.0, 0.0, 0.0, P)
    assert sp.vn_m_s == pytest.approx(-P.hold_gain_1_s * (5.0 - P.hold_deadband_m))


def test_an_autopilot_heading_error_limits_the_acceleration_to_the_tilt_it_makes():
    p = GuidanceParams()
    free = math.sin(p.heading_error_free_rad)
    # Within the heading error the guidance was tuned with, or within the budget at full
    # acceleration: no limit.
    for err_deg in (0.0, 3.0, -5.0, 6.0):
        assert heading_error_accel_m_s2(p, math.radians(err_deg), 100.0) == p.max_accel_m_s2
    # Where it limits, the EKF's extra tilt error (a (sin(err) - sin(free)) / g) times the height
    # is the budget.
    for err_deg, h in ((8.0, 100.0), (10.0, 80.0), (-9.0, 100.0)):
        a = heading_error_accel_m_s2(p, math.radians(err_deg), h)
        assert p.min_accel_m_s2 < a < p.max_accel_m_s2
        extra = abs(math.sin(math.radians(err_deg))) - free
        assert h * a * extra / 9.80665 == pytest.approx(p.heading_error_tilt_budget_m)
    # Never below the floor (a mission still gets under way), nor for a silly height.
    assert heading_error_accel_m_s2(p, math.radians(15.0), 100.0) == p.min_accel_m_s2
    assert heading_error_accel_m_s2(p, math.radians(10.0), 0.0) == p.max_accel_m_s2


def test_circling_a_waypoint_sweeps_a_turn_flying_at_it_or_braking_past_it_does_not():
    wp = (10.0, -5.0)
    circle = OrbitWatch(radius_m=20.0)
    swept = [circle.update(wp[0] + 6.0 * math.cos(a), wp[1] + 6.0 * math.sin(a), *wp)
             for a in (k * math.tau / 72 for k in range(80))]
    assert swept[72] == pytest.approx(math.tau)  # one orbit, one turn
    assert swept[36] == pytest.approx(math.pi)
    # Flying straight through, 2 m beside it, from 20 m before to 20 m past: under half a turn.
    line = OrbitWatch(radius_m=20.0)
    assert max(line.update(wp[0] - 19.0 + 0.5 * k, wp[1] + 2.0, *wp) for k in range(77)) < math.pi
    # Overshooting by 3 m and coming back to it: half a turn, then none back.
    back = OrbitWatch(radius_m=20.0)
    path = [(wp[0] - 10.0 + 0.5 * k, wp[1] + 0.5) for k in range(27)] + [(wp[0] + 3.0 - 0.5 * k, wp[1] + 0.5)
                                                                            for k in range(6)]
    assert max(back.update(n, e, *wp) for n, e in path) < math.pi + 0.01
    # Leaving the radius starts the count again.
    assert circle.update(wp[0] + 25.0, wp[1], *wp) == 0.0
    assert circle.update(wp[0] + 6.0, wp[1], *wp) == 0.0
