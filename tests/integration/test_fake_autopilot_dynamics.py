"""Dynamics and external navigation of the fake autopilot, commanded over MAVLink (lockstep, loopback UDP)."""

from __future__ import annotations

import math

import pytest

from streetnavd.mavlink.constants import (
    TYPE_MASK_POSITION,
    TYPE_MASK_VELOCITY,
    TYPE_MASK_VELOCITY_YAW,
    TYPE_MASK_VELOCITY_YAW_RATE,
    CopterMode,
    SysSensor,
)
from streetnavd.sim.fake_autopilot import FakeAutopilotConfig
from streetnavd.sim.vehicle import VehicleConfig
from streetnavd.sim.vehicle_wind import WindConfig


def _velocity(ls, vn: float, ve: float, vd: float = 0.0, yaw: float = 0.0, yaw_rate: float = 0.0,
              mask: int = TYPE_MASK_VELOCITY_YAW, frame: int = 1) -> None:
    ls.send("set_position_target_local_ned", 0, 1, 1, frame, mask, 0, 0, 0, vn, ve, vd, 0, 0, 0, yaw, yaw_rate)


def _position(ls, n: float, e: float, d: float) -> None:
    ls.send("set_position_target_local_ned", 0, 1, 1, 1, TYPE_MASK_POSITION, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0)


def _airborne(ls, alt_m: float = 10.0):
    each = ls.ready_to_fly()
    ls.take_off(alt_m, each)
    ls.run(2.0, each)
    return each


def _ideal_dynamics(**vehicle) -> FakeAutopilotConfig:
    """FakeAutopilotConfig.ideal() on the "ideal" airframe model (first-order velocity loop).

    For the tests below that measure that model's own numbers (velocity_t90_s, a yaw rate that never
    exceeds ATC_SLEW_YAW, tilt = atan(linear drag / g)); the default "arducopter" model responds as
    ArduCopter SITL does instead (test_dynamics_fit.py).
    """
    return FakeAutopilotConfig.ideal(vehicle=VehicleConfig(dynamics="ideal", **{"vibration_peak_rad": 0.0, **vehicle}))


@pytest.mark.parametrize("t90_s", [1.5, 0.8])
def test_velocity_step_reaches_90_percent_in_configured_time(lockstep_factory, t90_s):
    ls = lockstep_factory(_ideal_dynamics(velocity_t90_s=t90_s))  # "ideal": velocity_t90_s is its parameter
    each = _airborne(ls)
    step_m_s = 0.4
    v0 = ls.ap.truth().velocity_ned_m_s[0]
    _velocity(ls, step_m_s, 0.0)
    t0 = ls.t_s
    reached = None
    for k in range(round(3 * t90_s / ls.dt_s)):
        if k and k % 100 == 0:  # resend each second, as a companion does (GUID_TIMEOUT is 3 s)
            _velocity(ls, step_m_s, 0.0)
        ls.run(ls.dt_s, each)
        if reached is None and ls.ap.truth().velocity_ned_m_s[0] - v0 >= 0.9 * step_m_s:
            reached = ls.t_s - t0
    assert reached is not None
    # The loop flies on the EKF's velocity: a Kalman filter fed truth a tick (10 ms) old is a few mm/s off
    # during the step, which moves the 90 % crossing of this first-order approach by a few percent.
    assert reached == pytest.approx(t90_s, rel=0.08)
    # First order: no overshoot to speak of.
    assert ls.ap.truth().velocity_ned_m_s[0] == pytest.approx(step_m_s, abs=0.02)


def test_velocity_commands_expire_after_guid_timeout(lockstep):
    each = _airborne(lockstep)
    yaw0 = lockstep.ap.truth().pose.yaw_rad
    _velocity(lockstep, 0.0, 3.0, yaw=yaw0)
    t0 = lockstep.t_s
    lockstep.run(2.9, each)
    assert lockstep.ap.truth().velocity_ned_m_s[1] > 2.5
    assert lockstep.ap.counters()["guided_timeouts"] == 0
    while lockstep.ap.counters()["guided_timeouts"] == 0:
        assert lockstep.t_s - t0 < 3.2
        lockstep.run(lockstep.dt_s, each)
    assert lockstep.t_s - t0 == pytest.approx(3.0, abs=0.03)
    lockstep.run(4.0, each)
    truth = lockstep.ap.truth()
    assert math.hypot(*truth.velocity_ned_m_s[:2]) < 0.15
    assert abs(math.degrees(truth.pose.yaw_rad - yaw0)) < 0.5


def test_resent_velocity_commands_do_not_expire(lockstep):
    each = _airborne(lockstep)
    for _ in range(8):
        _velocity(lockstep, 2.0, 0.0)
        lockstep.run(1.0, each)
    assert lockstep.ap.counters()["guided_timeouts"] == 0
    assert lockstep.ap.truth().velocity_ned_m_s[0] == pytest.approx(2.0, abs=0.05)


def test_guid_timeout_parameter_is_live(lockstep):
    each = _airborne(lockstep)
    lockstep.send("param_set", 1, 1, b"GUID_TIMEOUT", 1.0, 9)
    _velocity(lockstep, 2.0, 0.0)
    t0 = lockstep.t_s
    while lockstep.ap.counters()["guided_timeouts"] == 0:
        assert lockstep.t_s - t0 < 1.2
        lockstep.run(lockstep.dt_s, each)
    assert lockstep.t_s - t0 == pytest.approx(1.0, abs=0.03)


def test_yaw_rate_limit_holds_on_a_yaw_target(lockstep_factory):
    # "ideal": its yaw rate never exceeds ATC_SLEW_YAW; ArduCopter's (and the default model's) body
    # rate overshoots it to ~70 deg/s while the attitude target slews at 60.
    lockstep = lockstep_factory(_ideal_dynamics())
    each = _airborne(lockstep)
    limit_rad_s = math.radians(60.0)  # ATC_SLEW_YAW default
    _velocity(lockstep, 0.0, 0.0, yaw=math.radians(179.0))
    t0 = lockstep.t_s
    max_rate = 0.0
    reached = None
    prev = lockstep.ap.truth().pose.yaw_rad
    for _ in range(600):
        lockstep.run(lockstep.dt_s, each)
        yaw = lockstep.ap.truth().pose.yaw_rad
        max_rate = max(max_rate, abs(math.remainder(yaw - prev, 2 * math.pi)) / lockstep.dt_s)
        prev = yaw
        if reached is None and abs(math.degrees(math.remainder(yaw - math.radians(179.0), 2 * math.pi))) < 1.0:
            reached = lockstep.t_s - t0
    assert max_rate <= limit_rad_s * 1.005
    assert max_rate >= limit_rad_s * 0.99  # and it is used
    assert reached is not None and 179.0 / 60.0 <= reached <= 179.0 / 60.0 + 1.0


def test_yaw_rate_commands_are_followed_and_clipped(lockstep_factory):
    # "ideal": the clipped rate is read to 1 % after 1.5 s; the default model's yaw loop is still
    # settling from its overshoot then (as SITL's does).
    lockstep = lockstep_factory(_ideal_dynamics())
    each = _airborne(lockstep)
    _velocity(lockstep, 0, 0, yaw_rate=0.3, mask=TYPE_MASK_VELOCITY_YAW_RATE)
    lockstep.run(1.5, each)
    y0, t0 = lockstep.ap.truth().pose.yaw_rad, lockstep.t_s
    lockstep.run(1.0, each)
    rate = math.remainder(lockstep.ap.truth().pose.yaw_rad - y0, 2 * math.pi) / (lockstep.t_s - t0)
    assert rate == pytest.approx(0.3, rel=0.01)
    _velocity(lockstep, 0, 0, yaw_rate=-3.0, mask=TYPE_MASK_VELOCITY_YAW_RATE)
    lockstep.run(1.5, each)
    assert lockstep.ap.truth().body_rates_rad_s[2] == pytest.approx(-math.radians(60.0), rel=0.01)


def test_body_frame_velocity_is_relative_to_heading(lockstep):
    each = _airborne(lockstep)
    _velocity(lockstep, 0, 0, yaw=math.radians(90.0))
    lockstep.run(4.0, each)
    for _ in range(4):
        _velocity(lockstep, 2.0, 0.0, mask=TYPE_MASK_VELOCITY, frame=8)  # forward, in the body frame
        lockstep.run(1.0, each)
    vn, ve, _ = lockstep.ap.truth().velocity_ned_m_s
    assert ve == pytest.approx(2.0, abs=0.1)
    assert abs(vn) < 0.1


@pytest.mark.slow
def test_position_target_is_flown_and_does_not_expire(lockstep):
    each = _airborne(lockstep)
    _position(lockstep, 20.0, 10.0, -15.0)
    lockstep.run(20.0, each)
    p = lockstep.ap.truth().pose
    assert math.hypot(p.north_m - 20.0, p.east_m - 10.0) < 0.3
    assert p.down_m == pytest.approx(-15.0, abs=0.3)
    lockstep.run(10.0, each)
    p = lockstep.ap.truth().pose
    assert math.hypot(p.north_m - 20.0, p.east_m - 10.0) < 0.3
    assert lockstep.ap.counters()["guided_timeouts"] == 0
    # With yaw not commanded, it turned to face where it was going (WP_YAW_BEHAVIOR != 0).
    assert math.degrees(p.yaw_rad) == pytest.approx(math.degrees(math.atan2(10.0, 20.0)), abs=3.0)


def test_true_position_integrates_true_velocity(lockstep_factory):
    ls = lockstep_factory(FakeAutopilotConfig(seed=5))  # wind, gusts, wobble, sensor errors
    each = _airborne(ls)
    _velocity(ls, 4.0, -2.0, yaw=0.5)
    start = ls.ap.truth()
    integrated = [0.0, 0.0, 0.0]
    prev = start
    for k in range(1500):
        if k % 50 == 0:
            _velocity(ls, 4.0 * math.cos(k / 300), -2.0, 0.5 * math.sin(k / 200), yaw=0.5)
        ls.run(ls.dt_s, each)
        now = ls.ap.truth()
        for i in range(3):
            integrated[i] += 0.5 * (prev.velocity_ned_m_s[i] + now.velocity_ned_m_s[i]) * (now.t_s - prev.t_s)
        prev = now
    moved = (now.pose.north_m - start.pose.north_m, now.pose.east_m - start.pose.east_m,
             now.pose.down_m - start.pose.down_m)
    assert math.hypot(*moved[:2]) > 30.0
    for i in range(3):
        assert moved[i] == pytest.approx(integrated[i], abs=0.02)


def test_tilt_follows_acceleration_and_wind(lockstep_factory):
    wind = WindConfig(speed_m_s=5.0, from_direction_rad=math.radians(270.0))  # from the west
    # "ideal": the expected lean is atan(linear drag_per_s * wind / g); the default model adds
    # SITL's quadratic drag.
    ls = lockstep_factory(FakeAutopilotConfig.ideal(wind=wind, vehicle=VehicleConfig(dynamics="ideal",
                                                                                   vibration_peak_rad=0.0)))
    each = _airborne(ls)
    ls.run(8.0, each)
    pose = ls.ap.truth().pose
    # Hovering against a wind that pushes east: lean west, i.e. left wing down at yaw 0.
    expected_roll = -math.atan(0.25 * 5.0 / 9.80665)
    assert pose.roll_rad == pytest.approx(expected_roll, abs=math.radians(0.3))
    assert abs(pose.pitch_rad) < math.radians(0.3)
    # Accelerating north: nose down.
    _velocity(ls, 3.0, 0.0)
    ls.run(0.6, each)
    assert ls.ap.truth().pose.pitch_rad < -math.radians(5.0)


def test_external_nav_health_is_lost_300ms_after_the_last_estimate(lockstep):
    each = _airborne(lockstep)
    p = lockstep.ap.truth().pose
    lockstep.send("vision_position_estimate", 0, p.north_m, p.east_m, p.down_m, 0, 0, 0)
    t_last = lockstep.t_s
    assert lockstep.ap.knowledge().ext_nav_healthy
    lockstep.run(0.28)
    assert lockstep.ap.knowledge().ext_nav_healthy
    lockstep.run(0.04)
    assert not lockstep.ap.knowledge().ext_nav_healthy
    sys_status = lockstep.wait_for("SYS_STATUS", timeout_s=1.5)
    assert sys_status.onboard_control_sensors_enabled & SysSensor.VISION_POSITION
    assert not sys_status.onboard_control_sensors_health & SysSensor.VISION_POSITION
    # The position is still reported (dead reckoning) until the EKF gives up.
    assert lockstep.ap.knowledge().position_valid
    lockstep.run(9.0)
    assert lockstep.ap.knowledge().position_valid
    lockstep.run(1.5)
    assert not lockstep.ap.knowledge().position_valid
    assert lockstep.t_s - t_last > 10.0
    lockstep.run(0.5, each)
    assert lockstep.ap.knowledge().ext_nav_healthy


def _hover_with_estimates(ls, offset_n: list[float], reset: list[int], rate_hz: float = 20.0):
    next_s = [0.0]

    def each():
        if ls.t_s + 1e-9 < next_s[0]:
            return
        next_s[0] = ls.t_s + 1.0 / rate_hz
        p = ls.ap.truth().pose
        ls.client.mav.vision_position_estimate_send(int(ls.t_s * 1e6), p.north_m + offset_n[0], p.east_m,
                                                    p.down_m, 0, 0, p.yaw_rad, [float("nan")] + [0.0] * 20,
                                                    reset[0])
    return each


def test_reset_counter_change_is_absorbed_with_viso_type_3(lockstep):
    offset, reset = [0.0], [0]
    each = lockstep.ready_to_fly(_hover_with_estimates(lockstep, offset, reset))
    lockstep.take_off(10.0, each)
    lockstep.run(2.0, each)
    before = lockstep.ap.knowledge().position_ned_m
    truth_before = lockstep.ap.truth().pose
    offset[0], reset[0] = 10.0, 1  # the estimator restarted 10 m off, and says so
    lockstep.run(3.0, each)
    after = lockstep.ap.knowledge().position_ned_m
    truth_after = lockstep.ap.truth().pose
    assert abs(after[0] - before[0]) < 0.3
    assert abs(truth_after.north_m - truth_before.north_m) < 0.3
    assert lockstep.ap.counters()["ext_nav_resets"] == 1


def test_reset_counter_change_jumps_with_viso_type_1(lockstep_factory):
    ls = lockstep_factory(FakeAutopilotConfig.ideal(params={"VISO_TYPE": 1}))
    offset, reset = [0.0], [0]
    each = ls.ready_to_fly(_hover_with_estimates(ls, offset, reset))
    ls.take_off(10.0, each)
    ls.run(2.0, each)
    before = ls.ap.knowledge().position_ned_m
    offset[0], reset[0] = 10.0, 1
    ls.run(0.1, each)
    assert ls.ap.knowledge().position_ned_m[0] - before[0] == pytest.approx(10.0, abs=0.3)
    # It believes it is 10 m north of where it holds, so it flies 10 m south in truth.
    ls.run(20.0, each)
    assert ls.ap.truth().pose.north_m == pytest.approx(-10.0, abs=0.5)


def test_a_small_jump_without_reset_is_fused_gradually(lockstep):
    offset, reset = [0.0], [0]
    each = lockstep.ready_to_fly(_hover_with_estimates(lockstep, offset, reset))
    lockstep.run(2.0, each)
    before = lockstep.ap.knowledge().position_ned_m
    offset[0] = 0.5
    lockstep.run(0.1, each)
    mid = lockstep.ap.knowledge().position_ned_m[0] - before[0]
    lockstep.run(10.0, each)
    late = lockstep.ap.knowledge().position_ned_m[0] - before[0]
    # The EKF weighs it against its IMU (which says nothing moved): part of the way at first, all of it later
    # (after an overshoot and a swing back through the tilt it takes part of the step as, EKF3's attitude
    # coupling: 0.44 m still at 5 s, 0.5 by 10 s).
    assert 0.0 < mid < 0.35
    assert late == pytest.approx(0.5, abs=0.05)
    assert lockstep.ap.counters()["ext_nav_rejected"] == 0


def test_a_large_jump_without_reset_is_refused_by_the_gate_then_taken_after_the_retry_time(lockstep):
    offset, reset = [0.0], [0]
    each = lockstep.ready_to_fly(_hover_with_estimates(lockstep, offset, reset))
    # On the ground as long as ArduCopter SITL takes to arm (f1: 18 s of external navigation): its EKF3 has
    # learnt the x/y gyro bias by then (2.6 -> 0.04 deg/s). A filter 3 s old is still so unsure of its tilt
    # that its position uncertainty grows past the 20 m within 3 s of refused samples, and it takes the jump.
    lockstep.run(20.0, each)
    before = lockstep.ap.knowledge().position_ned_m
    offset[0] = 20.0
    lockstep.run(6.5, each)
    # EK3_POS_I_GATE (5 sigma; the gate widens as the unfused position grows uncertain, not enough for 20 m):
    # every sample refused, the position stays.
    assert lockstep.ap.knowledge().position_ned_m[0] - before[0] == pytest.approx(0.0, abs=0.05)
    assert lockstep.ap.counters()["ext_nav_rejected"] > 100
    assert lockstep.ap.counters()["ext_nav_timeout_resets"] == 0
    # After 7 s without a position passing the gate, EKF3 resets its position to the measurement.
    lockstep.run(1.0, each)
    assert lockstep.ap.counters()["ext_nav_timeout_resets"] == 1
    assert lockstep.ap.knowledge().position_ned_m[0] - before[0] == pytest.approx(20.0, abs=0.1)


def test_odometry_needs_ardupilot_frames(lockstep):
    lockstep.set_origin()
    q = [1.0, 0.0, 0.0, 0.0]
    nan21 = [float("nan")] * 21
    for _ in range(5):
        lockstep.send("odometry", 0, 1, 12, 1.0, 2.0, 0.0, q, 0, 0, 0, 0, 0, 0, nan21, nan21, 0, 0, 100)  # wrong
    c = lockstep.ap.counters()
    assert c["odometry_bad_frame"] == 5 and c["ext_nav_fused"] == 0
    for _ in range(5):
        lockstep.send("odometry", 0, 20, 12, 1.0, 2.0, 0.0, q, 0, 0, 0, 0, 0, 0, nan21, nan21, 0, 0, 100)
        lockstep.run(0.05)
    assert lockstep.ap.counters()["ext_nav_fused"] == 5
    n, e, _ = lockstep.ap.knowledge().position_ned_m
    assert (n, e) == (pytest.approx(1.0, abs=0.05), pytest.approx(2.0, abs=0.05))
    assert lockstep.ap.knowledge().position_valid


def test_gps_mode_flies_without_external_navigation(lockstep_factory):
    ls = lockstep_factory(FakeAutopilotConfig.ideal(gps=True))
    gps = ls.wait_for("GPS_RAW_INT", timeout_s=1.5)
    assert gps.fix_type == 3
    assert ls.wait_for("GPS_GLOBAL_ORIGIN", timeout_s=6.0).latitude == 564690000
    assert ls.command(176, 1, CopterMode.GUIDED).result == 0
    assert ls.command(400, 1).result == 0
    ls.take_off(10.0, lambda: None)
    _position(ls, 10.0, 0.0, -10.0)
    ls.run(15.0)
    assert ls.ap.truth().pose.north_m == pytest.approx(10.0, abs=0.3)


def test_do_reposition_command_int_flies_to_a_location(lockstep):
    """MAVSDK's goto_location: COMMAND_INT DO_REPOSITION in GLOBAL_INT (altitude AMSL)."""
    from .conftest import ORIGIN

    each = _airborne(lockstep)
    lat, lon, alt = ORIGIN.to_geo(30.0, -20.0, -12.0)
    lockstep.send("command_int", 1, 1, 5, 192, 0, 0, -1.0, 1.0, 0.0, float("nan"), round(lat * 1e7),
                  round(lon * 1e7), alt)
    ack = lockstep.wait_for("COMMAND_ACK", lambda m: m.command == 192, 1.0, each)
    assert ack.result == 0
    lockstep.run(25.0, each)
    p = lockstep.ap.truth().pose
    assert math.hypot(p.north_m - 30.0, p.east_m + 20.0) < 0.3
    assert p.down_m == pytest.approx(-12.0, abs=0.3)


@pytest.mark.parametrize("guid_options", [0, 16])
@pytest.mark.slow
def test_guided_velocity_holds_the_integrated_position_target_unless_guid_options_bit_4(lockstep_factory,
                                                                                       guid_options):
    """ArduCopter GUIDED integrates the velocity target into a position target and holds the EKF's
    position on it (ModeGuided::velaccel_control_run, GUID_OPTIONS 0): when the external position
    is corrected by 1.5 m, the vehicle flies back until the EKF says it is where it was, although
    the velocity commanded is zero. With GUID_OPTIONS bit 4 (DoNotStabilizePositionXY) the target
    follows the EKF's position (stop_pos_xy_stabilisation); the vehicle still moves by what the EKF
    took of the correction as velocity, which the velocity loop cancels."""
    ls = lockstep_factory(FakeAutopilotConfig.ideal(params={"GUID_OPTIONS": guid_options}))
    offset, reset = [0.0], [0]
    each = _hover_with_estimates(ls, offset, reset)
    ls.ready_to_fly(each)
    ls.take_off(10.0, each)

    def hover():
        each()
        _velocity(ls, 0.0, 0.0, mask=TYPE_MASK_VELOCITY)

    ls.run(3.0, hover)
    before_ekf = ls.ap.knowledge().position_ned_m[0]
    offset[0] = 1.5  # our estimate now says 1.5 m further north than before
    ls.run(10.0, hover)
    ekf = ls.ap.knowledge().position_ned_m[0]
    target = ls.ap.vehicle.controller.pos_target_n_m
    if guid_options & 16:
        # On the belief (to the last physics step). The vehicle is flown back all the same, through
        # the velocity loop (here 1.7 m): the EKF takes a correction in partly as velocity. So the
        # option is no cure for corrections; they have to reach the EKF smoothly.
        assert target == pytest.approx(ekf, abs=0.02)
    else:
        assert ekf - before_ekf == pytest.approx(0.0, abs=0.25)  # flown back onto the target
        assert target == pytest.approx(before_ekf, abs=0.05)
