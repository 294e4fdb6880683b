"""A hold over a point as a position target in the autopilot's frame (streetnavd.onboard.hold_target)."""

from __future__ import annotations

import pytest

from streetnavd.core.guidance import GuidanceParams, HoldPoint, Setpoint, slew_limited
from streetnavd.onboard.hold_target import MAX_EKF_AGE_S, EkfPosition, position_target_ned

HOLD = HoldPoint(north_m=50.0, east_m=-20.0, alt_m=100.0)


def _ekf(t_s=10.0, n=53.0, e=-18.0, d=-101.0, vn=0.0, ve=0.0):
    return EkfPosition(t_s, n, e, d, vn, ve, 0.0)


def test_the_target_moves_the_autopilot_by_our_distance_to_the_point():
    # Our estimate 2 m north of the point; the EKF 1.5 m north-east of our estimate (its own error).
    est_n, est_e = 52.0, -20.0
    ekf = _ekf(n=53.0, e=-18.5)
    n, e, d = position_target_ned(HOLD, est_n, est_e, 10.0, ekf, alt_m=101.0)
    # What the autopilot flies: its target minus its own position = the point minus our estimate.
    assert (n - ekf.north_m, e - ekf.east_m) == pytest.approx((HOLD.north_m - est_n, HOLD.east_m - est_e))
    # 1 m above the hold's height: the target is 1 m below the EKF's height.
    assert d == pytest.approx(ekf.down_m + 1.0)


def test_the_ekf_sample_is_carried_to_the_estimate_time_by_its_velocity():
    # The vehicle moves north at 2 m/s; the EKF sample is 0.1 s older than the estimate's exposure.
    # Both then describe the same instant, and the target does not move with the vehicle.
    ekf = _ekf(t_s=9.9, n=53.0, vn=2.0)
    target_a = position_target_ned(HOLD, 52.0, -20.0, 10.0, ekf, alt_m=100.0)
    later = _ekf(t_s=10.0, n=53.2, vn=2.0)
    target_b = position_target_ned(HOLD, 52.0, -20.0, 10.0, later, alt_m=100.0)
    assert target_a == pytest.approx(target_b)


@pytest.mark.parametrize(("ekf", "alt"), [(None, 100.0), (_ekf(), None),
                                          (_ekf(t_s=10.0 - MAX_EKF_AGE_S - 0.01), 100.0),
                                          (_ekf(t_s=10.0 + MAX_EKF_AGE_S + 0.01), 100.0)])
def test_no_target_without_a_fresh_ekf_position_and_a_height(ekf, alt):
    assert position_target_ned(HOLD, 52.0, -20.0, 10.0, ekf, alt) is None


def test_the_slew_limit_keeps_the_hold_point():
    prev = Setpoint(3.0, 0.0, 0.0, 0.0)
    sp = Setpoint(0.0, 0.0, 0.0, 0.0, hold_at=HOLD)
    limited = slew_limited(sp, prev, 0.05, GuidanceParams())
    assert limited.vn_m_s == pytest.approx(3.0 - GuidanceParams().max_accel_m_s2 * 0.05)
    assert limited.hold_at == HOLD
