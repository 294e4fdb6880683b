"""The fake autopilot's default ("arducopter") airframe against real ArduCopter SITL's step responses.

The sysid GUIDED sequence of ``shared/data/sitl/sysid`` (velocity steps 0 -> 5 -> 10 -> 0 m/s, 0 -> 5
east, 0 -> -10, +-90 deg yaw steps, then silence) is replayed through FlightControl + Vehicle and the
metrics of RESULTS.md are compared with SITL's (GitHub issue 16, item 2): delay, rise time, peak
acceleration within 15 %, overshoot within 15 % or 1.5 percentage points, max tilt within 2 deg, the
turn into the travel direction and the yaw steps (t10, t90, peak rate) within 15 %, the stop after
GUID_TIMEOUT within 15 %.

SITL's numbers come from ``tests/data/sitl_step_metrics.json`` (written by ``tools/fit_dynamics.py
--reference`` from flights F2 ``extnav_truth`` and F1 ``gps_steps``, with the sequences as segments), so
this runs without the shared data; when ``../shared/data/sitl/sysid`` is there, SITL's metrics are also
recomputed from its logs and the replay uses the setpoints exactly as they were sent.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import pytest

from streetnavd.sim.autopilot_params import ParamTable
from streetnavd.sim.step_response import (
    compare,
    load_sitl_flight,
    replay,
    sequence_from_dict,
    sequence_metrics,
)
from streetnavd.sim.vehicle import (
    PARAM_LINKS,
    MotionCommand,
    Vehicle,
    VehicleConfig,
    config_from_params,
    params_from_config,
)

REPO = Path(__file__).resolve().parents[2]
REFERENCE = REPO / "tests/data/sitl_step_metrics.json"
SHARED_SYSID = REPO.parent / "shared/data/sitl/sysid"
SITL = VehicleConfig(vibration_peak_rad=0.0)  # SITL has no vibration; the replay has no wind
DT = 0.005


def _reference() -> dict:
    return json.loads(REFERENCE.read_text())


def _failures(sitl: dict, fake: dict) -> list[str]:
    return [f"{c.segment}.{c.metric}: SITL {c.sitl}, fake {c.fake}" for c in compare(sitl, fake) if not c.ok]


@pytest.mark.parametrize("flight", ["F2", "F1"])
def test_fake_responds_as_sitl_did(flight):
    ref = _reference()
    sequence = sequence_from_dict(ref["sequences"][flight])
    fake = sequence_metrics(sequence, replay(sequence, SITL))
    assert _failures(ref["metrics"][flight], fake) == []
    # Everything SITL measured was measured on the fake too (no step it never completed).
    for group, segments in ref["metrics"][flight].items():
        for segment, metrics in segments.items():
            for metric, value in metrics.items():
                assert (value is None) == (fake[group][segment][metric] is None), (segment, metric)


@pytest.mark.skipif(not SHARED_SYSID.is_dir(), reason=f"SITL sysid logs not here ({SHARED_SYSID})")
@pytest.mark.parametrize("flight", ["F2", "F1"])
def test_fake_responds_as_sitl_did_on_the_logs_themselves(flight):
    ref = _reference()
    sequence, truth = load_sitl_flight(SHARED_SYSID / ref["flights"][flight])
    sitl = sequence_metrics(sequence, truth)
    # The committed reference is what the logs say.
    for group, segments in ref["metrics"][flight].items():
        for segment, metrics in segments.items():
            for metric, value in metrics.items():
                assert sitl[group][segment][metric] == pytest.approx(value, abs=1e-3), (segment, metric)
    fake = sequence_metrics(sequence, replay(sequence, SITL))
    assert _failures(sitl, fake) == []


def test_the_old_first_order_model_fails_the_same_comparison():
    """The comparison can fail: the "ideal" model (immediate yaw, no lean saturation) does."""
    ref = _reference()
    sequence = sequence_from_dict(ref["sequences"]["F2"])
    fake = sequence_metrics(sequence, replay(sequence, VehicleConfig(dynamics="ideal", vibration_peak_rad=0.0)))
    failed = {(c.group, c.metric) for c in compare(ref["metrics"]["F2"], fake) if not c.ok}
    assert ("yaw_into_travel", "t10_s") in failed
    assert ("velocity_steps", "delay_s") in failed


# ---------------------------------------------------------------------- the model's pieces


def _hovering(config: VehicleConfig = SITL, yaw_rad: float = 0.0) -> Vehicle:
    v = Vehicle(config)
    v.place(0.0, 0.0, yaw_rad)
    v.state.on_ground, v.state.motors_on, v.state.down_m = False, True, -50.0
    return v


def test_heading_follows_the_shaped_velocity_not_the_command():
    """WP_YAW_BEHAVIOR: the nose turns once the *shaped* speed passes 5 % of WPNAV_SPEED (~0.45 s)."""
    v = _hovering(yaw_rad=math.pi)
    cmd = MotionCommand(velocity_ned_m_s=(5.0, 0.0, 0.0), yaw_rad=math.pi, yaw_follows_travel=True)
    started = None
    for k in range(round(4.0 / DT)):
        v.step(DT, cmd)
        if started is None and abs(math.remainder(v.state.yaw_rad - math.pi, 2 * math.pi)) > math.radians(1.0):
            started = (k + 1) * DT
            assert math.hypot(v.controller.vel_desired_n_m_s, v.controller.vel_desired_e_m_s) > 0.5
    assert started is not None and 0.5 < started < 0.8
    v2 = _hovering(VehicleConfig(dynamics="ideal", vibration_peak_rad=0.0), yaw_rad=math.pi)
    v2.step(DT, replace(cmd, yaw_rad=0.0))
    assert v2.state.yaw_rate_rad_s != 0.0  # the ideal model turns to yaw_rad at once


def test_lean_saturates_at_angle_max_and_drag_slows_the_last_metres_per_second():
    v = _hovering()
    cmd = MotionCommand(velocity_ned_m_s=(10.0, 0.0, 0.0), yaw_rad=0.0)
    tilts, speeds = [], []
    for _ in range(round(10.0 / DT)):
        v.step(DT, cmd)
        tilts.append(math.degrees(math.acos(math.cos(v.state.roll_ctrl_rad) * math.cos(v.state.pitch_ctrl_rad))))
        speeds.append(v.state.vn_m_s)
    assert 29.5 < max(tilts) < 30.6  # ANGLE_MAX 30 deg, as SITL's 30.0-30.6
    t5, t9 = (next(i for i, s in enumerate(speeds) if s >= x) * DT for x in (5.0, 9.0))
    assert (9.0 - 5.0) / (t9 - t5) < 2.0  # the lean is used up against drag (SITL: 1.4 m/s/s from 5 to 10)
    assert speeds[-1] == pytest.approx(10.0, abs=0.1)


def test_the_controllers_hold_the_believed_position_not_the_true_one():
    """A constant EKF position error moves the true vehicle by minus that error (AC_PosControl reads the EKF)."""
    v = _hovering()
    hold = MotionCommand(yaw_rad=0.0, position_offset_ne_m=(0.0, 0.0), speed_max_m_s=10.0)
    for _ in range(round(2.0 / DT)):
        v.step(DT, hold)
    error = (1.5, -0.5, 0.0)  # the EKF thinks it is 1.5 m north and 0.5 m west of the truth
    # The flight-mode logic asks to go back to where the belief started (offset = target - belief).
    for _ in range(round(15.0 / DT)):
        belief_n, belief_e = v.state.north_m + error[0], v.state.east_m + error[1]
        cmd = replace(hold, position_offset_ne_m=(0.0 - belief_n, 0.0 - belief_e))
        v.step(DT, cmd, position_error_ned_m=error)
    assert v.state.north_m == pytest.approx(-1.5, abs=0.05)
    assert v.state.east_m == pytest.approx(0.5, abs=0.05)


def test_an_ekf_position_reset_moves_the_target_not_the_vehicle():
    """handle_ekf_xy_reset: holding a velocity, a 10 m jump of the estimate does not pull the vehicle back."""
    v = _hovering()
    cmd = MotionCommand(velocity_ned_m_s=(3.0, 0.0, 0.0), yaw_rad=0.0)
    for _ in range(round(6.0 / DT)):
        v.step(DT, cmd)
    for _ in range(round(3.0 / DT)):
        v.step(DT, cmd, position_error_ned_m=(10.0, 0.0, 0.0))
    assert v.state.vn_m_s == pytest.approx(3.0, abs=0.05)
    # A slow drift of the estimate is not a reset: the vehicle follows the belief.
    v = _hovering()
    hold = MotionCommand(yaw_rad=0.0)
    for k in range(round(10.0 / DT)):
        v.step(DT, hold, position_error_ned_m=(min(2.0, 0.4 * k * DT), 0.0, 0.0))
    assert v.state.north_m == pytest.approx(-2.0, abs=0.1)


def test_a_commanded_yaw_slews_at_atc_slew_yaw_and_overshoots_a_little():
    v = _hovering()
    cmd = MotionCommand(yaw_rad=math.radians(90.0))
    yaws, rates = [], []
    for _ in range(round(4.0 / DT)):
        v.step(DT, cmd)
        yaws.append(math.degrees(v.state.yaw_rad))
        rates.append(math.degrees(v.state.yaw_rate_rad_s))
    assert math.degrees(v.controller.att_yaw_rate_rad_s) <= 60.0 + 1e-9
    assert 60.0 < max(rates) < 80.0  # the body overshoots the 60 deg/s slew (SITL: 70)
    assert 90.5 < max(yaws) < 96.0  # SITL: 4.5 % overshoot
    assert yaws[-1] == pytest.approx(90.0, abs=0.5)


def test_dynamics_choice_is_checked():
    assert VehicleConfig().dynamics == "arducopter"
    with pytest.raises(ValueError, match="dynamics"):
        VehicleConfig(dynamics="sitl")
    with pytest.raises(ValueError, match="psc_jerk_xy_m_s3"):
        VehicleConfig(psc_jerk_xy_m_s3=0.0)


def test_parameter_defaults_mirror_the_vehicle_config():
    """The parameter table's PSC_* / ATC_* / WPNAV_* defaults are the airframe's defaults, both ways."""
    table = ParamTable()
    for name, value in params_from_config(VehicleConfig()).items():
        assert table.get(name) == pytest.approx(value, rel=1e-6), name
    changed = config_from_params(VehicleConfig(), lambda n: {"WPNAV_ACCEL": 300.0, "PSC_JERK_XY": 0.0}.get(
        n, table.get(n)))
    assert changed.wpnav_accel_m_s2 == pytest.approx(3.0)
    assert changed.psc_jerk_xy_m_s3 == VehicleConfig().psc_jerk_xy_m_s3  # 0 would be invalid: kept
    for link in PARAM_LINKS:
        assert getattr(config_from_params(VehicleConfig(), table.get), link.field) == pytest.approx(
            getattr(VehicleConfig(), link.field), rel=1e-6
        ), link.name
