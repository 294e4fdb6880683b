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

from streetnavd.core.geometry import rotation_ned_from_body, wrap_angle_rad
from streetnavd.mavlink.constants import EkfFlags
from streetnavd.sim.autopilot_ekf import (
    EkfConfig,
    EkfTuning,
    FakeEkf,
    GeoOrigin,
    ardupilot_pose_errors,
    euler_error_from_lean,
    fuse_ekf_covariance,
    gyro_bias_lean_rate,
    lean_accel_error_ned,
    lean_from_euler_error,
    predict_ekf_covariance,
)
from streetnavd.sim.autopilot_params import EK3_SRC_BARO, EK3_SRC_COMPASS, EK3_SRC_EXTNAV

ORIGIN = GeoOrigin(56.469, 84.948, 120.0)
DT = 0.005
VELOCITY = np.array([4.0, -3.0])
RAMP_S = 2.0
TRUE_DELAY_S = 0.100
NOISE_M = 0.3
IMU_PERFECT = EkfConfig(dead_reckoning_walk_m_s_per_sqrt_s=0.0, accel_bias_std_m_s2=0.0, velocity_error_std_m_s=0.0,
                        gyro_noise_rad_s_per_sqrt_hz=0.0, gyro_bias_std_rad_s=0.0)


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
    aided_errors = []
    for k in range(4000):  # 20 s aided at rest
        t += DT
        ekf.predict(DT, (0.0, 0.0, 0.0), t, 0.0)
        if k % 10 == 0:
            ekf.fuse_external(t, (0.0, 0.0, 0.0), 0, 3)
        if k >= 2000:
            aided_errors.append(math.hypot(*ekf.position_ned_m()))
    aided = float(np.sqrt(np.mean(np.square(aided_errors))))  # rms of the last 10 s: one sample is noise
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


_PAIRS = [(i, j) for i in range(5) for j in range(i, 5)]


def _upper(m: np.ndarray) -> tuple[complex, ...]:
    return tuple(complex(m[i, j]) for i, j in _PAIRS)


def _full(upper: tuple[complex, ...]) -> np.ndarray:
    m = np.zeros((5, 5), dtype=complex)
    for (i, j), v in zip(_PAIRS, upper, strict=True):
        m[i, j], m[j, i] = v, np.conj(v)
    return m


def _real_form(m: np.ndarray) -> np.ndarray:
    """A circular complex covariance / map (north + i east) as the 10x10 real one (re parts, then im parts)."""
    return np.block([[m.real, -m.imag], [m.imag, m.real]])


def test_covariance_helpers_match_the_10x10_real_matrix_algebra():
    """Both horizontal axes as complex numbers: the same as the full 10x10 covariance of (north, east) states
    with the body-frame biases turned into NED by the yaw, and the gyro bias turning the lean."""
    rng = np.random.default_rng(5)
    a = rng.normal(size=(5, 5)) + 1j * rng.normal(size=(5, 5))
    p = a @ a.conj().T + np.eye(5)
    dt, lift, qv, ql, qb, qg, yaw = 0.01, 9.3, 0.003, 2e-6, 0.0001, 3e-8, 0.7
    w = complex(math.cos(yaw), math.sin(yaw))
    h = 0.5 * dt * dt
    f = np.array([[1.0, dt, lift * h, -h * w, 0.0], [0.0, 1.0, lift * dt, -dt * w, 0.0],
                  [0.0, 0.0, 1.0, 0.0, -1j * w * dt], [0.0, 0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0, 1.0]])
    q = np.diag([0.0, qv, ql, qb, qg])
    expect = _real_form(f) @ _real_form(p) @ _real_form(f).T + np.kron(np.eye(2), q)
    got = _full(predict_ekf_covariance(_upper(p), dt, lift, w, qv, ql, qb, qg))
    assert _real_form(got) == pytest.approx(expect)
    for index in (0, 1):
        hm = np.zeros((2, 10))
        hm[0, index], hm[1, 5 + index] = 1.0, 1.0
        sigma = _real_form(p)
        s = hm @ sigma @ hm.T + 0.04 * np.eye(2)
        k_real = sigma @ hm.T @ np.linalg.inv(s)
        post = sigma - k_real @ s @ k_real.T
        gain, s_got, p_got = fuse_ekf_covariance(_upper(p), index, 0.04)
        assert s_got == pytest.approx(s[0, 0])
        k = np.array(gain)
        assert k_real[:, 0] == pytest.approx(np.concatenate([k.real, k.imag]))
        assert k_real[:, 1] == pytest.approx(np.concatenate([-k.imag, k.real]))
        assert _real_form(_full(p_got)) == pytest.approx(post)


def test_the_gyro_bias_lean_rate_is_the_rotation_the_true_gyro_errors_make():
    """The filter takes off its gyro-bias estimate in the same frame the true gyro error turns its attitude."""
    ekf = FakeEkf(EkfConfig(gyro_noise_rad_s_per_sqrt_hz=0.0, gyro_bias_std_rad_s=0.0), np.random.default_rng(0))
    for yaw in (0.0, 0.7, -2.1):
        ekf.gyro_bias_body_rad_s = (0.003, -0.002)
        dln, dle = ekf._gyro_lean_increment(yaw, 0.5)
        rate = gyro_bias_lean_rate(complex(0.003, -0.002), yaw)
        assert (rate.real * 0.5, rate.imag * 0.5) == pytest.approx((dln, dle))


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


# ============================================================== tilt (the attitude error the EKF makes)


def test_a_lean_makes_the_acceleration_error_the_rotation_says():
    """The sign, pinned against the project's rotation: an attitude rolled d too far right believes the
    specific force leans right, an acceleration to the right of about g * d; pitched too far up, one
    backwards. Hover specific force at several true attitudes."""
    f_ned = np.array([0.0, 0.0, -9.80665])
    d = math.radians(1.0)
    for roll, pitch, yaw in ((0.0, 0.0, 0.0), (0.2, -0.3, 1.1), (-0.4, 0.25, -2.5), (0.0, 0.0, math.pi / 2)):
        f_body = rotation_ned_from_body(roll, pitch, yaw).T @ f_ned
        for d_roll, d_pitch in ((d, 0.0), (0.0, d), (-0.5 * d, 0.7 * d)):
            believed = rotation_ned_from_body(roll + d_roll, pitch + d_pitch, yaw) @ f_body
            lean = lean_from_euler_error(d_roll, d_pitch, pitch, yaw)
            assert lean_accel_error_ned(*lean, 9.80665) == pytest.approx(tuple(believed[:2] - f_ned[:2]), abs=2e-3)
            assert euler_error_from_lean(*lean, pitch, yaw) == pytest.approx((d_roll, d_pitch), abs=1e-12)
    # Level, facing north: a roll error to the right is an acceleration to the east (right), a pitch error
    # up one to the south (backwards).
    right = lean_accel_error_ned(*lean_from_euler_error(d, 0.0, 0.0, 0.0), 9.80665)
    up = lean_accel_error_ned(*lean_from_euler_error(0.0, d, 0.0, 0.0), 9.80665)
    assert right[1] == pytest.approx(9.80665 * d, rel=1e-9) and right[0] == 0.0
    assert up[0] == pytest.approx(-9.80665 * d, rel=1e-9) and up[1] == 0.0


PERFECT = EkfConfig.perfect()


def manoeuvre_at(t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(position, velocity, acceleration): sinusoids of 3 m/s^2 on both axes (periods 10 s and 14 s)."""
    w = np.array([2.0 * math.pi / 10.0, 2.0 * math.pi / 14.0])
    amp = 3.0 / w**2
    return amp * np.sin(w * t_s), amp * w * np.cos(w * t_s), -3.0 * np.sin(w * t_s)


def fly_tilt(viso_pos_m_nse: float, wander_m: float, duration_s: float = 200.0, seed: int = 1,
             manoeuvre: bool = True, config: EkfConfig = PERFECT) -> np.ndarray:
    """The reported attitude's roll/pitch error (rad, (n, 2), after 20 s) with a 20 Hz position = truth +
    a Gauss-Markov wander (``wander_m`` per axis, tau 6 s, no feedback into the motion)."""
    ekf = FakeEkf(config, np.random.default_rng(seed), EkfTuning(viso_pos_noise_m=viso_pos_m_nse))
    ekf.set_origin(ORIGIN)
    rng = np.random.default_rng(seed + 100)
    a = math.exp(-0.05 / 6.0)
    wander = rng.normal(0.0, wander_m, 2)
    yaw = 0.4
    errs = []
    for k in range(1, round(duration_s / DT) + 1):
        t = k * DT
        pos, vel, acc = manoeuvre_at(t) if manoeuvre else (np.zeros(2), np.zeros(2), np.zeros(2))
        ekf.predict(DT, (vel[0], vel[1], 0.0), t, 0.0, accel_ned_m_s2=(acc[0], acc[1], 0.0), true_yaw_rad=yaw,
                    compass_yaw_rad=yaw)
        if k % 10 == 0:
            wander = a * wander + wander_m * math.sqrt(1.0 - a * a) * rng.normal(size=2)
            z = pos + wander
            ekf.fuse_external(t, (float(z[0]), float(z[1]), -10.0), 0, 3)
        if t > 20.0:
            # True pitch 10 deg: the manoeuvre's order of tilt (only the roll conversion depends on it).
            errs.append(ekf.attitude_error_rad(math.radians(10.0), yaw))
    return np.array(errs)


def rms_deg(x: np.ndarray) -> float:
    return float(np.degrees(np.sqrt(np.mean(np.sum(x * x, axis=1) / 2.0))))


def test_a_perfect_position_keeps_the_tilt_through_3_m_s2_manoeuvres():
    """SITL's EKF3 with a perfect external position (sysid F2, manoeuvres to 30 deg): 0.06 / 0.05 deg rms.
    The x/y gyro bias states, learning from 2.5 deg/s of initial uncertainty, take the first tens of
    seconds to settle (0.2 deg after 20 s, under 0.08 deg from 40 s); without them 0.03 deg."""
    err = fly_tilt(0.2, 0.0, duration_s=60.0)
    assert rms_deg(err) < 0.1
    assert np.degrees(np.max(np.abs(err))) < 0.3
    assert np.degrees(np.max(np.abs(err[len(err) // 2:]))) < 0.1


@pytest.mark.slow
def test_a_wandering_position_is_partly_explained_as_tilt_less_so_with_more_measurement_noise():
    """EKF3's loop: the filter explains a 1 m wander (tau 6 s) of the external position partly as tilt,
    the more the more it trusts the position (VISO_POS_M_NSE). The scalar [p, v, tilt] experiment with
    EKF3's per-step process noise ((dt * EK3_GYRO_P_NSE)^2 per 12 ms step) gives 0.6 deg at 0.2 m and
    0.3 deg at 1 m; this filter, with the accelerometer bias it also carries, 0.58-0.62 and 0.28-0.32 deg
    (seeds 1-3, with or without the manoeuvres). (The 1.36 / 0.8 deg of a continuous-time Q, i.e.
    EK3_GYRO_P_NSE^2 per second, are not what EKF3 does.)"""
    tight = rms_deg(fly_tilt(0.2, 1.0))
    loose = rms_deg(fly_tilt(1.0, 1.0))
    assert 0.45 < tight < 0.8
    assert 0.2 < loose < 0.45
    assert loose < 0.6 * tight


def test_on_the_ground_the_tilt_takes_the_corrections_the_bias_is_not_learnt():
    """EKF3 dvelBiasAxisInhibit: at rest on the ground the accelerometer bias is not learnt; the attitude
    starts levelled on the accelerometer, i.e. off by -bias / g, and stays there."""
    cfg = replace(EkfConfig.perfect(), accel_bias_std_m_s2=0.05)
    ekf = FakeEkf(cfg, np.random.default_rng(4))
    ekf.set_origin(ORIGIN)
    bias = ekf.accel_bias_body_m_s2
    t = 0.0
    for k in range(4000):
        t += DT
        ekf.predict(DT, (0.0, 0.0, 0.0), t, 0.0, true_yaw_rad=0.0, compass_yaw_rad=0.0, on_ground=True)
        if k % 10 == 0:
            ekf.fuse_external(t, (0.0, 0.0, 0.0), 0, 3)
    assert ekf.accel_bias_estimate_body_m_s2 == (0.0, 0.0)
    assert ekf.lean_rad() == pytest.approx((-bias[0] / 9.80665, -bias[1] / 9.80665), abs=1e-4)
    assert math.hypot(*ekf.position_ned_m()) < 0.01


def test_attitude_reports_the_ekfs_tilt_error_not_the_ahrs_bias():
    """ATTITUDE roll/pitch (and knowledge(), what the daemon levels with) = truth + the EKF's tilt error."""
    from streetnavd.sim.fake_autopilot import FakeAutopilot, FakeAutopilotConfig
    from streetnavd.sim.fake_messages import BUILDERS

    ap = FakeAutopilot(FakeAutopilotConfig.ideal(seed=3, ahrs=FakeAutopilotConfig().ahrs))
    assert ap._ekf.set_origin(ORIGIN)
    for k in range(200):  # 10 s on the ground, the estimate swinging 1 m north and back
        p = ap.truth().pose
        ap._fuse_ext_nav((p.north_m + math.sin(0.6 * k * 0.05), p.east_m, p.down_m), p.yaw_rad, 0)
        ap.advance(0.05)
    pose = ap.truth().pose
    d_roll, d_pitch = ap._ekf.attitude_error_rad(pose.pitch_rad, pose.yaw_rad)
    assert math.hypot(d_roll, d_pitch) > math.radians(0.1)  # the wander made a tilt error
    msg = BUILDERS["ATTITUDE"](ap._view()).fields
    assert msg["roll"] - pose.roll_rad == pytest.approx(d_roll, abs=1e-9)
    assert msg["pitch"] - pose.pitch_rad == pytest.approx(d_pitch, abs=1e-9)
    k = ap.knowledge()
    assert (k.roll_rad, k.pitch_rad) == (pytest.approx(msg["roll"]), pytest.approx(msg["pitch"]))
    assert msg["yaw"] == pytest.approx(ap._snapshot().yaw_rad)
