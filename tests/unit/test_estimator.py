"""The position filter: increments accumulate, fixes pull toward truth by their covariances."""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.core.estimator import EstimatorConfig, PositionEstimator


def test_increments_accumulate_and_covariance_grows():
    est = PositionEstimator(0.0, 0.0)
    for k in range(60):  # 1 m north, 0.5 m east per frame at 20 Hz
        est.predict_vo(np.array([1.0, 0.5, 0.0]), np.eye(3) * 0.01, t_s=0.05 * k)
    # The constant-velocity follower has caught up with the VO track.
    assert est.position_ne == pytest.approx([60.0, 30.0], abs=0.2)
    assert est.cov_m2[0, 0] > 0.25 + 60 * 0.01


def test_frame_to_frame_vo_noise_is_smoothed_without_drift():
    rng = np.random.default_rng(0)
    est = PositionEstimator(0.0, 0.0)
    noise_prev = np.zeros(2)
    errs = []
    for k in range(1, 400):
        truth = np.array([0.5 * k, 0.0])  # 10 m/s north at 20 Hz
        noise = rng.normal(0.0, 0.5, 2)  # each VO position carries its own, non-accumulating error
        est.predict_vo(np.array([0.5 + noise[0] - noise_prev[0], noise[1] - noise_prev[1], 0.0]),
                       np.eye(3) * 0.01, t_s=0.05 * k)
        noise_prev = noise
        if k > 100:
            errs.append(np.hypot(*(est.position_ne - truth)))
    rms = float(np.sqrt(np.mean(np.square(errs))))
    assert rms < 0.6 * np.sqrt(2) * 0.5  # about half the raw VO position noise (0.71 m rms)
    assert abs(est.position_ne[0] - 0.5 * 399) < 0.6  # and no drift from the smoothing


def test_fix_weighting_follows_the_covariances():
    est = PositionEstimator(10.0, 0.0, EstimatorConfig(initial_sigma_m=3.0))
    corr = est.update_fix(0.0, 0.0, np.eye(2) * 1.0)
    # P = 9, R = 1: gain 0.9.
    assert corr == pytest.approx([-9.0, 0.0])
    assert est.cov_m2[0, 0] == pytest.approx(0.9)
    assert est.innovation_m2(3.0, 0.0, np.eye(2) * 0.1) == pytest.approx(4.0)


def test_reported_estimate_blends_a_jump_over_time():
    est = PositionEstimator(10.0, 0.0, EstimatorConfig(initial_sigma_m=10.0, blend_tau_s=1.0))
    est.predict_vo(np.zeros(3), np.zeros((3, 3)), t_s=0.0)
    est.update_fix(0.0, 0.0, np.eye(2) * 0.01)
    assert est.reported_ne()[0] == pytest.approx(10.0, abs=0.01)  # no jump sent at once
    for k in range(1, 31):
        est.predict_vo(np.zeros(3), np.zeros((3, 3)), t_s=0.1 * k)
    assert est.reported_ne()[0] == pytest.approx(10.0 * math.exp(-3.0), abs=0.05)
    assert est.position_ne[0] == pytest.approx(0.0, abs=0.01)


def test_yaw_and_baro_offsets_converge_to_the_truth():
    est = PositionEstimator(0.0, 0.0)
    for _ in range(30):  # gains 0.3 and 0.2: 30 fixes leave under 1 % of the offsets
        est.learn_yaw(measured_yaw_rad=1.0 + math.radians(4.0), ahrs_yaw_rad=1.0)
        est.learn_altitude(alt_from_scale_m=100.0, baro_alt_m=101.5)
    assert math.degrees(est.yaw_offset_rad) == pytest.approx(4.0, abs=0.01)
    assert est.baro_offset_m == pytest.approx(-1.5, abs=0.01)


def test_dead_reckoning_on_the_command_follows_a_stop_ramp_as_the_vehicle_flies_it():
    """VO out at 8 m/s north, the hold command ramps to zero at 3 m/s^2: the estimate's path
    must be the one a first-order vehicle (tau 0.65 s) flies on that command, not a coast."""
    est = PositionEstimator(0.0, 0.0)
    dt = 0.05
    for k in range(1, 21):  # 1 s of VO at 8 m/s
        est.predict_vo(np.array([8.0 * dt, 0.0]), np.eye(2) * 1e-4, k * dt)
    start_n = est.north_m
    v_true, n_true, cmd = 8.0, 0.0, 8.0
    tau = 0.65
    for k in range(21, 21 + 100):  # 5 s without VO
        cmd = max(0.0, cmd - 3.0 * dt)
        v_true += (cmd - v_true) * (1 - math.exp(-dt / tau))
        n_true += v_true * dt
        est.predict_dead_reckoning(k * dt, commanded_ne_m_s=(cmd, 0.0), response_tau_s=tau)
    assert est.north_m - start_n == pytest.approx(n_true, abs=0.05)
    # Coasting on the last velocity would have put it 8 m/s * 5 s = 40 m on.
    assert n_true < 20.0
    assert est.sigma_m > 0.5  # it knows it knows less
    # VO back: the dead-reckoned velocity is forgotten, VO's own is used again.
    est.predict_vo(np.array([0.0, 0.0]), np.eye(2) * 1e-4, 121 * dt)
    assert est._dr_velocity is None
