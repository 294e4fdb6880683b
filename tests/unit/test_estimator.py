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


def test_the_yaw_offset_converges_to_the_truth():
    est = PositionEstimator(0.0, 0.0)
    for _ in range(30):  # gain 0.3: 30 fixes leave under 1 % of the offset
        est.learn_yaw(measured_yaw_rad=1.0 + math.radians(4.0), ahrs_yaw_rad=1.0)
    assert math.degrees(est.yaw_offset_rad) == pytest.approx(4.0, abs=0.01)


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


def _fly_legs(est: PositionEstimator, rng: np.random.Generator, scale: float, legs: int, leg_m: float = 60.0,
              fix_sigma_m: float = 0.5) -> list[float]:
    """Legs in turning directions, VO ``scale`` times too long, one noisy fix at each leg's end;
    returns the along-track error just before each fix."""
    truth = est.position_ne.copy()
    errs, t = [], 0.0
    for leg in range(legs):
        heading = 1.1 * leg
        u = np.array([math.cos(heading), math.sin(heading)])
        for _ in range(round(leg_m / 0.5)):  # 10 m/s at 20 Hz
            t += 0.05
            truth = truth + 0.5 * u
            est.predict_vo(np.append(0.5 * u * scale, 0.0), np.eye(3) * 1e-4, t)
        for _ in range(40):  # hover until the follower has caught up
            t += 0.05
            est.predict_vo(np.zeros(3), np.eye(3) * 1e-4, t)
        errs.append(float((est.position_ne - truth) @ u))
        z = truth + rng.normal(0.0, fix_sigma_m, 2)
        est.update_fix(float(z[0]), float(z[1]), np.eye(2) * fix_sigma_m**2)
    return errs


def test_vo_scale_error_is_learnt_from_the_fixes_along_the_travel():
    """VO 1.5 % too long (roofs over a built-up street), fixes good to 0.5 m at the end of 60 m
    legs: after a few legs the fixes have taught it (10 flights), and what is left along the
    track before a fix is the previous fix's noise, not the 0.9 m a leg adds."""
    learnt, late_on, late_off = [], [], []
    for seed in range(10):
        est = PositionEstimator(0.0, 0.0)
        errs = _fly_legs(est, np.random.default_rng(seed), 1.015, legs=8)
        assert est.scale_measurements == 8
        assert errs[0] == pytest.approx(0.9, abs=0.01)  # the first leg flies with the bias
        learnt.append(est.vo_scale_error)
        late_on += errs[-4:]
        off = PositionEstimator(0.0, 0.0, EstimatorConfig(learn_vo_scale=False))
        late_off += _fly_legs(off, np.random.default_rng(seed), 1.015, legs=8)[-4:]
        assert off.vo_scale_error == 0.0
    # The zero prior (2 %) shrinks 8 legs' estimate by about 8 %: 0.0138 expected.
    assert float(np.mean(learnt)) == pytest.approx(0.0138, abs=0.0015)
    assert max(abs(e - 0.015) for e in learnt) < 0.007
    assert abs(float(np.mean(late_on))) < 0.25
    assert float(np.mean(late_off)) > 0.7


def test_vo_scale_is_not_learnt_from_short_travel_or_dead_reckoning():
    est = PositionEstimator(0.0, 0.0)
    for k in range(1, 31):  # 15 m: shorter than scale_baseline_m
        est.predict_vo(np.array([0.5 * 1.05, 0.0, 0.0]), np.eye(3) * 1e-4, 0.05 * k)
    est.update_fix(14.0, 0.0, np.eye(2) * 0.25)
    assert est.scale_measurements == 0
    for k in range(31, 131):  # 50 m, one frame of it dead-reckoned
        est.predict_vo(np.array([0.5 * 1.05, 0.0, 0.0]), np.eye(3) * 1e-4, 0.05 * k)
        if k == 80:
            est.predict_dead_reckoning(0.05 * k + 0.01)
    est.update_fix(64.0, 0.0, np.eye(2) * 0.25)
    assert est.scale_measurements == 0 and est.vo_scale_error == 0.0


def _cruise(est, frames=60, step_m=0.5, dt_s=0.05):
    for k in range(frames):  # 10 m/s north at 20 Hz
        est.predict_vo(np.array([step_m, 0.0, 0.0]), np.eye(3) * 1e-4, t_s=dt_s * k)
    return dt_s * (frames - 1)


def test_a_frame_gap_is_not_extrapolated_at_the_old_velocity():
    # Frames refused for 5 s while the daemon held the vehicle: VO's increment over the gap
    # says it moved 0.3 m (it braked). The estimate must follow that, not 10 m/s x 5 s.
    est = PositionEstimator(0.0, 0.0)
    t = _cruise(est)
    before = est.position_ne.copy()
    vo_track = before[0] + 0.3
    est.predict_vo(np.array([0.3, 0.0, 0.0]), np.eye(3) * 1e-4, t_s=t + 5.0)
    assert est.position_ne[0] - before[0] == pytest.approx(0.3, abs=0.05)
    for k in range(1, 4):  # hovering afterwards: no leftover of the old velocity
        est.predict_vo(np.zeros(3), np.eye(3) * 1e-4, t_s=t + 5.0 + 0.05 * k)
    assert est.position_ne[0] == pytest.approx(vo_track, abs=0.1)


def test_dead_reckoning_over_a_gap_coasts_no_further_than_a_stop():
    for commanded in (None, (10.0, 0.0)):
        est = PositionEstimator(0.0, 0.0)
        t = _cruise(est)
        before = est.position_ne.copy()
        sigma_before = est.sigma_m
        est.predict_dead_reckoning(t + 5.0, commanded_ne_m_s=commanded)
        moved = est.position_ne[0] - before[0]
        assert 0.0 < moved <= 10.0 * est.config.max_extrapolation_s + 1e-9
        # ... but it admits the whole gap: 4 m^2/s x 5 s.
        assert est.sigma_m**2 >= sigma_before**2 + 0.9 * est.config.dead_reckoning_noise_m2_s * 5.0
