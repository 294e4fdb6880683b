"""Kinematic multicopter (streetnavd.sim.vehicle) against its own configuration, on synthetic commands.

Every test here measures the "ideal" model (first-order velocity loop, velocity_t90_s, tilt lag and
rate limit, learned drag), so each configuration pins ``dynamics="ideal"``; the default "arducopter"
model is measured against ArduCopter SITL in test_dynamics_fit.py.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from streetnavd.sim.vehicle import G_M_S2, MotionCommand, Vehicle, VehicleConfig
from streetnavd.sim.vehicle_wind import WindConfig, WindModel

DT = 0.005


def _flying(config: VehicleConfig | None = None, seed: int = 0, yaw_rad: float = 0.0) -> Vehicle:
    v = Vehicle(config or VehicleConfig(dynamics="ideal", vibration_peak_rad=0.0), seed=seed)
    v.place(0.0, 0.0, yaw_rad)
    s = v.state
    s.on_ground = False
    s.motors_on = True
    s.down_m = -50.0
    return v


def _run(v: Vehicle, seconds: float, cmd: MotionCommand, wind=(0.0, 0.0, 0.0), record=None):
    for _ in range(round(seconds / DT)):
        v.step(DT, cmd, wind)
        if record is not None:
            record(v)


def _t90(config: VehicleConfig, step_m_s: float) -> float:
    v = _flying(config)
    t = 0.0
    while v.state.vn_m_s < 0.9 * step_m_s:
        v.step(DT, MotionCommand(velocity_ned_m_s=(step_m_s, 0.0, 0.0)))
        t += DT
        assert t < 30.0
    return t


@pytest.mark.parametrize("t90_s", [0.8, 1.5, 3.0])
def test_small_velocity_step_reaches_90_percent_in_configured_time(t90_s):
    cfg = VehicleConfig(dynamics="ideal", velocity_t90_s=t90_s, vibration_peak_rad=0.0)
    # Small enough that no limit binds: the configured time, to the step.
    assert _t90(cfg, 0.05) == pytest.approx(t90_s, abs=2 * DT)
    # A realistic 1 m/s step at the default response: the jerk and tilt-rate limits add a little.
    # (Faster responses hit the tilt-rate and acceleration limits on 1 m/s and take longer.)
    if t90_s >= 1.5:
        assert _t90(cfg, 1.0) == pytest.approx(t90_s, rel=0.05)


def test_large_step_is_acceleration_limited():
    cfg = VehicleConfig(dynamics="ideal", vibration_peak_rad=0.0)
    accels, demands = [], []

    def record(v):
        accels.append(v.state.an_m_s2)
        demands.append(v.state.an_cmd_m_s2)

    v = _flying(cfg)
    _run(v, 12.0, MotionCommand(velocity_ned_m_s=(10.0, 0.0, 0.0)), record=record)
    assert max(demands) == pytest.approx(cfg.accel_max_m_s2)
    # Drag the loop has not learned yet eats into it, never adds to it.
    assert max(accels) <= cfg.accel_max_m_s2 * 1.01
    assert v.state.vn_m_s == pytest.approx(10.0, abs=0.05)
    # 10 m/s in no less than 10/3 s.
    assert _t90(cfg, 10.0) > 0.9 * 10.0 / cfg.accel_max_m_s2


def test_jerk_limit_and_tilt_rate_limit_hold():
    cfg = VehicleConfig(dynamics="ideal", vibration_peak_rad=0.0)
    v = _flying(cfg)
    prev_cmd, prev_pitch = 0.0, 0.0
    max_jerk = max_rate = 0.0
    for _ in range(round(3.0 / DT)):
        v.step(DT, MotionCommand(velocity_ned_m_s=(8.0, 0.0, 0.0)))
        max_jerk = max(max_jerk, abs(v.state.an_cmd_m_s2 - prev_cmd) / DT)
        max_rate = max(max_rate, abs(v.state.pitch_ctrl_rad - prev_pitch) / DT)
        prev_cmd, prev_pitch = v.state.an_cmd_m_s2, v.state.pitch_ctrl_rad
    assert max_jerk <= cfg.jerk_max_m_s3 * 1.0001
    assert max_rate <= cfg.tilt_rate_max_rad_s * 1.0001


def test_tilt_is_clamped_at_tilt_max():
    cfg = VehicleConfig(dynamics="ideal", vibration_peak_rad=0.0, tilt_max_rad=math.radians(10.0),
                        accel_max_m_s2=20.0)
    v = _flying(cfg)
    pitches = []
    _run(v, 3.0, MotionCommand(velocity_ned_m_s=(15.0, 0.0, 0.0)),
         record=lambda v: pitches.append(v.state.pitch_ctrl_rad))
    assert min(pitches) >= -math.radians(10.0) - 1e-9
    assert min(pitches) <= -math.radians(9.9)


def test_pitch_and_roll_follow_acceleration():
    """pitch ~ -atan(a_forward / g), roll ~ atan(a_right / g), for the force the thrust provides."""
    cfg = VehicleConfig(dynamics="ideal", vibration_peak_rad=0.0, drag_per_s=0.0)
    for yaw_deg in (0.0, 90.0, -135.0):
        yaw = math.radians(yaw_deg)
        v = _flying(cfg, yaw_rad=yaw)
        # Accelerate forward, then sample in the middle of the constant-acceleration phase.
        _run(v, 1.0, MotionCommand(velocity_ned_m_s=(10 * math.cos(yaw), 10 * math.sin(yaw), 0.0), yaw_rad=yaw))
        a_fwd = v.state.an_m_s2 * math.cos(yaw) + v.state.ae_m_s2 * math.sin(yaw)
        assert a_fwd > 2.5
        assert v.state.pitch_ctrl_rad == pytest.approx(-math.atan(a_fwd / G_M_S2), abs=math.radians(0.2))
        assert abs(v.state.roll_ctrl_rad) < math.radians(0.2)
    v = _flying(cfg)
    _run(v, 1.0, MotionCommand(velocity_ned_m_s=(0.0, 10.0, 0.0), yaw_rad=0.0))  # to the right at yaw 0
    assert v.state.roll_ctrl_rad == pytest.approx(math.atan(v.state.ae_m_s2 / G_M_S2), abs=math.radians(0.3))
    assert v.state.roll_ctrl_rad > math.radians(8.0)


def test_cruise_tilts_against_drag_and_hover_tilts_into_the_wind():
    cfg = VehicleConfig(dynamics="ideal", vibration_peak_rad=0.0)
    v = _flying(cfg)
    _run(v, 10.0, MotionCommand(velocity_ned_m_s=(10.0, 0.0, 0.0), yaw_rad=0.0))
    assert v.state.pitch_ctrl_rad == pytest.approx(-math.atan(cfg.drag_per_s * 10.0 / G_M_S2), abs=1e-3)
    v = _flying(cfg)
    wind_from_west = WindConfig(speed_m_s=6.0, from_direction_rad=math.radians(270.0)).mean_ned_m_s()
    assert wind_from_west[1] == pytest.approx(6.0)  # the air moves east
    _run(v, 15.0, MotionCommand(yaw_rad=0.0), wind=wind_from_west)
    assert math.hypot(v.state.vn_m_s, v.state.ve_m_s) < 0.01
    assert v.state.roll_ctrl_rad == pytest.approx(-math.atan(cfg.drag_per_s * 6.0 / G_M_S2), abs=1e-3)


def test_gusts_push_the_vehicle_until_the_loop_learns_them():
    cfg = VehicleConfig(dynamics="ideal", vibration_peak_rad=0.0)
    v = _flying(cfg)
    _run(v, 0.5, MotionCommand(), wind=(0.0, 0.0, 0.0))
    drift = []
    _run(v, 6.0, MotionCommand(), wind=(5.0, 0.0, 0.0), record=lambda v: drift.append(v.state.vn_m_s))
    assert max(drift) > 0.3  # a sudden 5 m/s gust moves it
    assert abs(drift[-1]) < 0.05  # and the integrator takes it out


def test_yaw_target_respects_rate_and_acceleration_limits():
    cfg = VehicleConfig(dynamics="ideal", vibration_peak_rad=0.0)
    v = _flying(cfg)
    rates = []
    _run(v, 5.0, MotionCommand(yaw_rad=math.radians(170.0)), record=lambda v: rates.append(v.state.yaw_rate_rad_s))
    assert max(abs(r) for r in rates) <= cfg.yaw_rate_max_rad_s + 1e-12
    assert max(abs(r) for r in rates) == pytest.approx(cfg.yaw_rate_max_rad_s)
    assert max(abs(b - a) for a, b in itertools.pairwise(rates)) / DT <= cfg.yaw_accel_max_rad_s2 * 1.0001
    assert math.degrees(v.state.yaw_rad) == pytest.approx(170.0, abs=0.1)
    # The short way round: from 170 to -170 deg is +20 deg, not -340.
    _run(v, 2.0, MotionCommand(yaw_rad=math.radians(-170.0)))
    assert math.degrees(v.state.yaw_rad) == pytest.approx(-170.0, abs=0.1)


def test_true_position_is_the_integral_of_true_velocity():
    # Wobble on: it tilts the thrust, so it moves the vehicle a bit.
    v = _flying(VehicleConfig(dynamics="ideal"), seed=4)
    rng = np.random.default_rng(1)
    p0 = np.array([v.state.north_m, v.state.east_m, v.state.down_m])
    integral = np.zeros(3)
    prev = np.array(v.velocity_ned_m_s())
    for k in range(4000):
        if k % 400 == 0:
            vel = tuple(float(x) for x in rng.uniform(-6, 6, 3) * (1, 1, 0.3))
            cmd = MotionCommand(velocity_ned_m_s=vel, yaw_rad=float(rng.uniform(-3, 3)))
        v.step(DT, cmd, (2.0, -1.0, 0.0))
        now = np.array(v.velocity_ned_m_s())
        integral += 0.5 * (prev + now) * DT
        prev = now
    moved = np.array([v.state.north_m, v.state.east_m, v.state.down_m]) - p0
    assert np.linalg.norm(moved) > 5.0
    np.testing.assert_allclose(moved, integral, atol=1e-9)


def test_vibration_reaches_its_peak_and_is_seeded():
    peak = math.radians(7.0)
    cfg = VehicleConfig(dynamics="ideal", vibration_peak_rad=peak)

    def wobble(seed):
        v = _flying(cfg, seed=seed)
        out = []
        for _ in range(12_000):  # 120 s
            v.step(0.01, MotionCommand())
            out.append((v.state.roll_vib_rad, v.state.pitch_vib_rad))
        return np.array(out)

    a, b, c = wobble(1), wobble(1), wobble(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.abs(a).max() <= peak + 1e-12
    assert np.abs(a[:, 0]).max() > 0.85 * peak  # the paper's "up to 7 deg" is reached
    assert np.abs(a[:, 1]).max() > 0.85 * peak
    assert 0.25 * peak < a[:, 0].std() < 0.5 * peak
    # It is in the true pose the camera sees.
    v = _flying(cfg, seed=1)
    _run(v, 3.0, MotionCommand())
    assert v.pose().roll_rad == pytest.approx(v.state.roll_ctrl_rad + v.state.roll_vib_rad)


def test_ground_contact_takeoff_and_falling():
    cfg = VehicleConfig(dynamics="ideal", vibration_peak_rad=0.0)
    v = Vehicle(cfg)
    v.place(3.0, 4.0, 1.0)
    _run(v, 2.0, MotionCommand())  # motors on, no climb: stays put
    assert v.state.on_ground and v.state.down_m == 0.0
    _run(v, 3.0, MotionCommand(velocity_ned_m_s=(0.0, 0.0, -2.0)))
    assert not v.state.on_ground and v.state.down_m < -3.0
    _run(v, 10.0, MotionCommand(motors_on=False))  # motors off in the air: it falls
    assert v.state.on_ground and v.state.down_m == 0.0
    assert (v.state.north_m, v.state.east_m) == (pytest.approx(3.0, abs=0.01), pytest.approx(4.0, abs=0.01))


def test_horizontal_free_drifts_with_the_air():
    v = _flying(VehicleConfig(dynamics="ideal", vibration_peak_rad=0.0))
    _run(v, 30.0, MotionCommand(horizontal_free=True), wind=(0.0, 4.0, 0.0))
    assert v.state.ve_m_s == pytest.approx(4.0, abs=0.01)
    assert abs(v.state.roll_ctrl_rad) < 1e-6


def test_same_seed_same_flight():
    def fly(seed):
        v = _flying(VehicleConfig(dynamics="ideal"), seed=seed)
        _run(v, 5.0, MotionCommand(velocity_ned_m_s=(3.0, 1.0, -0.5), yaw_rad=1.0), wind=(1.0, 2.0, 0.0))
        return v.pose(), v.velocity_ned_m_s()

    assert fly(7) == fly(7)


def test_wind_model_mean_and_gusts():
    wind = WindModel(WindConfig(speed_m_s=3.0, from_direction_rad=math.radians(0.0), gust_std_m_s=1.0,
                                gust_tau_s=2.0), np.random.default_rng(0))
    samples = np.array([wind.step(0.01) for _ in range(100_000)])
    assert samples[:, 0].mean() == pytest.approx(-3.0, abs=0.15)  # from the north: the air moves south
    assert samples[:, 1].std() == pytest.approx(1.0, rel=0.15)
    assert np.all(samples[:, 2] == 0.0)


def test_config_is_checked():
    with pytest.raises(ValueError, match="velocity_t90_s"):
        VehicleConfig(dynamics="ideal", velocity_t90_s=0.0)
    with pytest.raises(ValueError, match="tilt_max_rad"):
        VehicleConfig(dynamics="ideal", tilt_max_rad=math.radians(85))
