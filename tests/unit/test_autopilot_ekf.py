"""The fake autopilot's EKF3 stand-in as a filter, on synthetic data (no SITL logs needed).

A vehicle ramps up to a constant velocity; its accelerometer reads the truth (perfect IMU unless a
test says otherwise); an external position arrives at 20 Hz, 100 ms late, with 0.3 m of white noise per
axis (sysid F3's numbers). The heading tests feed the external yaw the way a companion does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from streetnavd.core.geometry import wrap_angle_rad
from streetnavd.mavlink.constants import EkfFlags
from streetnavd.sim.autopilot_ekf import (
    EkfConfig,
    EkfTuning,
    FakeEkf,
    GeoOrigin,
    ardupilot_pose_errors,
    fuse_pvb_covariance,
    predict_pvb_covariance,
)
from streetnavd.sim.autopilot_params import EK3_SRC_BARO, EK3_SRC_COMPASS, EK3_SRC_EXTNAV

ORIGIN = GeoOrigin(56.469, 84.948, 120.0)
DT = 0.005
VELOCITY = np.array([4.0, -3.0])
RAMP_S = 2.0
TRUE_DELAY_S = 0.100
NOISE_M = 0.3
IMU_PERFECT = EkfConfig(dead_reckoning_walk_m_s_per_sqrt_s=0.0, accel_bias_std_m_s2=0.0, velocity_error_std_m_s=0.0)


def truth_at(t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position, velocity, acceleration) of a ramp to VELOCITY over RAMP_S, then constant."""
    if t_s < RAMP_S:
        a = VELOCITY / RAMP_S
        return 0.5 * a * t_s * t_s, a * t_s, a
    return VELOCITY * (t_s - 0.5 * RAMP_S), VELOCITY.copy(), np.zeros(2)


@dataclass
class Run:
    t_s: np.ndarray
    error_m: np.ndarray  # (n, 2) estimate - truth
    estimate_m: np.ndarray
    ekf: FakeEkf


def fly(viso_delay_s: float, duration_s: float = 40.0, noise_m: float = NOISE_M, seed: int = 1,
        outlier_at_s: float | None = None, config: EkfConfig = IMU_PERFECT) -> Run:
    """The EKF on the ramp trajectory with late, noisy external positions."""
    ekf = FakeEkf(config, np.random.default_rng(seed), EkfTuning(viso_delay_s=viso_delay_s))
    ekf.set_origin(ORIGIN)
    rng = np.random.default_rng(seed + 100)
    ts, errs, ests = [], [], []
    n_steps = round(duration_s / DT)
    for k in range(1, n_steps + 1):
        t = k * DT
        pos, vel, acc = truth_at(t)
        ekf.predict(DT, (vel[0], vel[1], 0.0), t, 0.0, accel_ned_m_s2=(acc[0], acc[1], 0.0),
                    gyro_yaw_rate_rad_s=0.0, true_yaw_rad=0.4, compass_yaw_rad=0.4)
        if k % 10 == 0 and t >= TRUE_DELAY_S:
            z = truth_at(t - TRUE_DELAY_S)[0] + rng.normal(0.0, noise_m, 2)
            if outlier_at_s is not None and abs(t - outlier_at_s) < DT / 2:
                z = z + np.array([20.0, 0.0])
            ekf.fuse_external(t, (float(z[0]), float(z[1]), -10.0), 0, 3)
        n, e = ekf.position_ned_m()
        ts.append(t)
        ests.append((n, e))
        errs.append((n - pos[0], e - pos[1]))
    return Run(np.array(ts), np.array(errs), np.array(ests), ekf)


def assumed_age_s(viso_delay_s: float) -> float:
    return FakeEkf(IMU_PERFECT, np.random.default_rng(0), EkfTuning(viso_delay_s=viso_delay_s)).ext_nav_assumed_age_s()


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(x * x, axis=1))))


def best_low_pass_rms(seed: int = 1, duration_s: float = 40.0) -> float:
    """The best plain low-pass of the same measurements (one gain per sample, held in between)."""
    rng = np.random.default_rng(seed + 100)
    samples = []
    for k in range(1, round(duration_s / DT) + 1):
        t = k * DT
        if k % 10 == 0 and t >= TRUE_DELAY_S:
            samples.append((t, truth_at(t - TRUE_DELAY_S)[0] + rng.normal(0.0, NOISE_M, 2)))
    best = math.inf
    for gain in (0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 1.0):
        x, errs = None, []
        for t, z in samples:
            x = z.copy() if x is None else x + gain * (z - x)
            if t > 10.0:
                errs.append(x - truth_at(t)[0])
        best = min(best, rms(np.array(errs)))
    return best


def position_lag_s(run: Run) -> float:
    """The shift of the estimate against the truth that explains it best (> 0: the estimate lags)."""
    sel = run.t_s > 10.0
    lags = np.arange(-0.05, 0.2001, 0.005)
    costs = []
    for lag in lags:
        ref = np.array([truth_at(t - lag)[0] for t in run.t_s[sel]])
        costs.append(np.mean(np.sum((run.estimate_m[sel] - ref) ** 2, axis=1)))
    return float(lags[int(np.argmin(costs))])


# ============================================================== position


def test_late_noisy_position_is_filtered_well_beyond_a_low_pass():
    run = fly(TRUE_DELAY_S)
    kf = rms(run.error_m[run.t_s > 10.0])
    low_pass = best_low_pass_rms()
    # The inertial prediction carries the motion: the filter is far better than any low-pass of the
    # late samples (which lags 100 ms and more at 5 m/s) and better than one sample's own noise.
    assert kf < 0.5 * low_pass
    assert kf < NOISE_M
    assert run.ekf.pos_rejected == 0


def test_a_single_20_m_outlier_is_rejected_by_the_gate_and_counted():
    clean = fly(TRUE_DELAY_S, duration_s=25.0)
    hit = fly(TRUE_DELAY_S, duration_s=25.0, outlier_at_s=20.0)
    assert hit.ekf.pos_rejected == 1
    assert hit.ekf.pos_fused == clean.ekf.pos_fused - 1
    near = (hit.t_s > 19.5) & (hit.t_s < 22.0)
    assert np.max(np.abs(hit.error_m[near] - clean.error_m[near])) < 0.05


def test_viso_delay_set_right_removes_the_lag_set_wrong_leaves_it():
    # VISO_DELAY_MS = the true delay: the longest delay, so EKF3 fuses the sample exactly that old.
    assert assumed_age_s(TRUE_DELAY_S) == pytest.approx(TRUE_DELAY_S)
    right = fly(TRUE_DELAY_S, noise_m=0.0, duration_s=20.0)
    wrong = fly(0.010, noise_m=0.0, duration_s=20.0)  # ArduPilot's default VISO_DELAY_MS
    assert abs(position_lag_s(right)) <= 0.01
    # 10 ms, plus the link's timestamp correction and half an EKF step: ~33 ms of the 100 ms are taken out.
    assert position_lag_s(wrong) == pytest.approx(TRUE_DELAY_S - assumed_age_s(0.010), abs=0.015)
    assert rms(right.error_m[right.t_s > 10.0]) < 0.2 * rms(wrong.error_m[wrong.t_s > 10.0])


def test_measurements_wait_for_the_fusion_horizon():
    ekf = FakeEkf(IMU_PERFECT, np.random.default_rng(0), EkfTuning(viso_delay_s=0.010))
    ekf.set_origin(ORIGIN)
    assert ekf.horizon_s == pytest.approx(EkfConfig().hgt_delay_s)  # EK3_HGT_DELAY is the longer delay
    ekf.fuse_external(0.0, (0.0, 0.0, 0.0), 0, 3)
    t = 0.0
    for _ in range(400):
        t += DT
        ekf.predict(DT, (0.0, 0.0, 0.0), t, 0.0)
    before = ekf.pos_fused
    ekf.fuse_external(t, (0.1, 0.0, 0.0), 0, 3)
    fused_at = None
    while fused_at is None:
        t += DT
        ekf.predict(DT, (0.0, 0.0, 0.0), t, 0.0)
        if ekf.pos_fused > before:
            fused_at = t
    # Valid at receipt - ~33 ms, fused when the horizon (60 ms behind) gets there: ~27 ms after receipt.
    assert fused_at - 2.0 == pytest.approx(ekf.horizon_s - (2.0 - ekf.ext_nav_valid_time_s(2.0)), abs=2 * DT)


def test_dead_reckoning_drifts_with_the_accelerometer_errors():
    noisy = replace(EkfConfig(), accel_bias_std_m_s2=0.05)
    ekf = FakeEkf(noisy, np.random.default_rng(3))
    ekf.set_origin(ORIGIN)
    t = 0.0
    for k in range(4000):  # 20 s aided at rest
        t += DT
        ekf.predict(DT, (0.0, 0.0, 0.0), t, 0.0)
        if k % 10 == 0:
            ekf.fuse_external(t, (0.0, 0.0, 0.0), 0, 3)
    aided = math.hypot(*ekf.position_ned_m())
    for _ in range(2000):  # 10 s without: the IMU's bias and noise integrate
        t += DT
        ekf.predict(DT, (0.0, 0.0, 0.0), t, 0.0)
    drift = math.hypot(*ekf.position_ned_m())
    assert aided < 0.05
    assert drift > 10 * aided and drift > 0.1


def test_external_velocity_is_fused_only_with_ek3_src1_velxy_6():
    for velxy, taken in ((0, False), (EK3_SRC_EXTNAV, True)):
        ekf = FakeEkf(IMU_PERFECT, np.random.default_rng(0), EkfTuning(velxy_source=velxy))
        ekf.set_origin(ORIGIN)
        assert not ekf.fuse_external_velocity(0.0, (1.0, 0.0, 0.0))  # no position yet
        ekf.fuse_external(0.0, (0.0, 0.0, 0.0), 0, 3)
        t = 0.0
        for k in range(400):
            t += DT
            ekf.predict(DT, (0.0, 0.0, 0.0), t, 0.0)
            if k % 10 == 0:
                assert ekf.fuse_external_velocity(t, (0.5, 0.0, 0.0)) is taken
        assert (ekf.vel_fused > 0) is taken
        # A velocity the IMU does not confirm pulls the estimate (only when it is fused).
        assert (ekf.velocity_ned_m_s()[0] > 0.05) is taken


def test_pose_errors_as_gcs_mavlink_derives_them():
    assert ardupilot_pose_errors([float("nan")] + [0.0] * 20) == (0.0, 0.0)
    cov = [0.0] * 21
    cov[0] = cov[6] = cov[11] = 1.42**2
    cov[15] = cov[18] = cov[20] = 0.05**2
    pos, ang = ardupilot_pose_errors(cov)
    assert pos == pytest.approx(math.cbrt(3.0) * 1.42 ** (4.0 / 3.0))  # not 1.42: a cube root of variances
    assert ang == pytest.approx(math.cbrt(3.0 * 0.05**4))


def test_covariance_helpers_match_matrix_algebra():
    rng = np.random.default_rng(5)
    a = rng.normal(size=(3, 3))
    p = a @ a.T + np.eye(3)
    dt, qv, qb = 0.01, 0.003, 0.0001
    f = np.array([[1.0, dt, -0.5 * dt * dt], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
    expect = f @ p @ f.T + np.diag([0.0, qv, qb])
    got = predict_pvb_covariance((p[0, 0], p[0, 1], p[0, 2], p[1, 1], p[1, 2], p[2, 2]), dt, qv, qb)
    assert got == pytest.approx((expect[0, 0], expect[0, 1], expect[0, 2], expect[1, 1], expect[1, 2], expect[2, 2]))
    for index in (0, 1):
        h = np.zeros((1, 3))
        h[0, index] = 1.0
        s = (h @ p @ h.T).item() + 0.04
        k = (p @ h.T / s).ravel()
        post = p - np.outer(k, k) * s
        gain, s_got, p_got = fuse_pvb_covariance((p[0, 0], p[0, 1], p[0, 2], p[1, 1], p[1, 2], p[2, 2]), index, 0.04)
        assert s_got == pytest.approx(s)
        assert gain == pytest.approx(tuple(k))
        assert p_got == pytest.approx((post[0, 0], post[0, 1], post[0, 2], post[1, 1], post[1, 2], post[2, 2]))


# ============================================================== heading


def _heading_run(feed, duration_s: float, yaw_source: int = EK3_SRC_EXTNAV, gyro_rate=lambda t: 0.0,
                 compass=lambda t: 0.3) -> tuple[list[float], FakeEkf, list[int]]:
    """Unwrapped EKF yaw at 200 Hz with an external yaw from ``feed(t, reported_yaw)`` at 20 Hz."""
    ekf = FakeEkf(IMU_PERFECT, np.random.default_rng(0), EkfTuning(yaw_source=yaw_source))
    ekf.set_origin(ORIGIN)
    yaws, flags = [], []
    prev = unwrapped = None
    for k in range(1, round(duration_s / DT) + 1):
        t = k * DT
        ekf.predict(DT, (0.0, 0.0, 0.0), t, 0.0, gyro_yaw_rate_rad_s=gyro_rate(t), true_yaw_rad=0.0,
                    compass_yaw_rad=compass(t) if ekf.wants_compass(t) else None)
        if k % 10 == 0 and feed is not None:
            ekf.fuse_external(t, (0.0, 0.0, 0.0), 0, 3, None, feed(t, ekf.yaw_rad), None)
        y = ekf.yaw_rad
        unwrapped = y if prev is None else unwrapped + wrap_angle_rad(y - prev)
        prev = y
        yaws.append(unwrapped)
        flags.append(ekf.snapshot(t, (0.0, 0.0, 0.0), 0.0, None, 0.0, 0.0, EK3_SRC_EXTNAV, EK3_SRC_BARO,
                                  yaw_source).flags)
    return yaws, ekf, flags


def test_source_6_echoed_yaw_plus_offset_runs_away_a_true_heading_converges():
    offset = math.radians(-7.2)  # the daemon's learnt AHRS offset in SITL f3-yaw6
    echoed, ekf_echo, _ = _heading_run(lambda t, reported: wrap_angle_rad(reported + offset), 60.0)
    steady, ekf_true, _ = _heading_run(lambda t, reported: 1.0, 60.0)
    # Echoing the autopilot's own yaw: every fix pulls it by the offset, the gyro bias state learns the
    # spin, and the yaw runs away without bound (SITL: the EKF learnt ~23 deg/s and spun on the ground).
    drift = np.abs(np.array(echoed) - echoed[0])
    assert drift[-1] > 4 * math.pi
    assert drift[round(40.0 / DT)] < drift[round(50.0 / DT)] < drift[-1]
    assert abs(math.degrees(ekf_echo.gyro_bias_rad_s)) > 10.0
    # A constant true heading: aligned at the first fix, then it stays there.
    last = np.array(steady[round(20.0 / DT):])
    assert np.max(np.abs(last - 1.0)) < 0.01
    assert abs(ekf_true.gyro_bias_rad_s) < math.radians(0.1)


def test_source_6_is_not_aligned_before_the_first_external_yaw():
    yaws, _, flags = _heading_run(lambda t, reported: 1.0 if t >= 1.0 else math.nan, 2.0,
                                    gyro_rate=lambda t: 0.1 if t < 1.0 else 0.0)
    before = round(0.99 / DT) - 1  # t = 0.99 s
    assert not flags[before] & EkfFlags.ATTITUDE
    # Until then: the compass heading at boot, integrated with the gyro.
    assert yaws[before] == pytest.approx(0.3 + 0.1 * 0.99, abs=0.002)
    assert flags[-1] & EkfFlags.ATTITUDE
    assert yaws[round(1.1 / DT)] == pytest.approx(1.0, abs=0.01)
    assert yaws[-1] == pytest.approx(1.0, abs=0.002)


def test_source_1_follows_the_compass_through_a_turn_on_the_gyro():
    rate = 0.5

    def gyro(t):
        return rate if 10.0 <= t < 14.0 else 0.0

    def heading(t):
        return 0.07 + rate * min(max(t - 10.0, 0.0), 4.0)  # the compass: truth + a 4 deg offset

    yaws, ekf, flags = _heading_run(None, 20.0, yaw_source=EK3_SRC_COMPASS, gyro_rate=gyro, compass=heading)
    assert all(f & EkfFlags.ATTITUDE for f in flags)
    err = [abs(y - heading((i + 1) * DT)) for i, y in enumerate(yaws)]
    assert max(err[round(10.0 / DT):]) < 0.01  # the turn comes from the gyro, not a lagging compass
    assert ekf.yaw_fused > 150


# ============================================================== SIM_STATE on the links


def test_sim_state_carries_the_truth_of_sim_state_delay_s_ago_truth_stays_current():
    from streetnavd.mavlink.constants import CopterMode
    from streetnavd.sim.fake_autopilot import FakeAutopilot, FakeAutopilotConfig
    from streetnavd.sim.fake_messages import BUILDERS

    ap = FakeAutopilot(FakeAutopilotConfig.ideal(seed=1, sim_state_delay_s=0.06))
    assert ap._ekf.set_origin(ORIGIN)

    def fly_s(seconds: float) -> list[tuple[float, float, float]]:
        seen = []
        for _ in range(round(seconds / 0.02)):
            p = ap.truth().pose
            ap._fuse_ext_nav((p.north_m, p.east_m, p.down_m), p.yaw_rad, 0)
            ap.advance(0.02)
            seen.append((ap.t_s, ap.truth().pose.north_m, ap.truth().velocity_ned_m_s[0]))
        return seen

    fly_s(0.5)
    assert ap.control.set_mode(CopterMode.GUIDED, ap._belief()) is None
    assert ap._cmd_arm(True, False, ap._belief()) == 0
    assert ap.control.takeoff(10.0, ap._belief()) is None
    fly_s(8.0)
    ap.control.guided_velocity(ap.t_s, (3.0, 0.0, 0.0), None, None)
    history = fly_s(1.5)  # accelerating north
    msg = BUILDERS["SIM_STATE"](ap._view()).fields
    then = next(rec for rec in history if rec[0] == pytest.approx(ap.t_s - 0.06))
    assert msg["vn"] == pytest.approx(then[2], abs=1e-9)
    assert ap.truth().velocity_ned_m_s[0] - msg["vn"] > 0.02  # in-process truth: now
    assert ap.truth_origin.to_ned(msg["lat"], msg["lon"], msg["alt"])[0] == pytest.approx(then[1], abs=1e-3)
    simstate = BUILDERS["SIMSTATE"](ap._view()).fields
    assert simstate["lat"] == msg["lat_int"]
