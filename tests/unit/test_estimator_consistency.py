"""The estimator's covariance against Monte-Carlo truth when fixes share an error (issue 19 item 1).

A landmark gives a burst of fixes at the frame rate, and every one of them carries the same
roll/pitch error of the autopilot times the height. The filter may average their own noise away,
never the shared error: its covariance must then say what the error really is.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.core.estimator import EstimatorConfig, PositionEstimator

COMMON_SIGMA_M = 0.6  # the shared error per axis: 100 m x 0.35 deg
OWN_SIGMA_M = 0.15  # each fix's own noise per axis


def _burst(est: PositionEstimator, truth_ne: np.ndarray, shared_ne: np.ndarray, rng, n: int, t0_s: float,
           common: bool) -> float:
    """``n`` fixes at 20 Hz over a stationary vehicle; returns the time after the burst."""
    r = np.eye(2) * (COMMON_SIGMA_M**2 + OWN_SIGMA_M**2)
    t = t0_s
    for _ in range(n):
        est.predict_vo(np.zeros(3), np.eye(3) * 1e-6, t_s=t)
        z = truth_ne + shared_ne + rng.normal(0.0, OWN_SIGMA_M, 2)
        est.update_fix(float(z[0]), float(z[1]), r, COMMON_SIGMA_M**2 if common else 0.0)
        t += 0.05
    return t


def _nees_after_bursts(common: bool, trials: int = 1000, n: int = 20) -> tuple[float, float]:
    """Mean NEES per dof and mean claimed sigma (per axis) after one burst, over many trials."""
    rng = np.random.default_rng(5)
    nees, sig = [], []
    for _ in range(trials):
        est = PositionEstimator(0.0, 0.0, EstimatorConfig(initial_sigma_m=3.0, fix_common_tau_s=10.0,
                                                          model_shared_fix_error=True))
        truth = rng.normal(0.0, 3.0, 2)  # the prior is honest: N(0, 3 m)
        shared = rng.normal(0.0, COMMON_SIGMA_M, 2)
        _burst(est, truth, shared, rng, n, 0.0, common)
        e = est.position_ne - truth
        nees.append(float(e @ np.linalg.solve(est.cov_m2, e)) / 2.0)
        sig.append(math.sqrt(est.cov_m2[0, 0]))
    return float(np.mean(nees)), float(np.mean(sig))


def test_a_burst_of_fixes_with_a_shared_error_keeps_an_honest_covariance():
    nees, sigma = _nees_after_bursts(common=True)
    assert nees == pytest.approx(1.0, abs=0.15)
    # The covariance stops at the shared error (plus its own noise over 20 fixes), not below.
    assert sigma == pytest.approx(math.sqrt(COMMON_SIGMA_M**2 + OWN_SIGMA_M**2 / 20), rel=0.03)


def test_fused_as_independent_the_same_burst_is_overconfident():
    """What the estimator did before the shared error was modelled: 20 fixes claim a fifth of the error."""
    nees, sigma = _nees_after_bursts(common=False)
    assert nees > 10.0  # measured 20.4
    assert sigma < 0.2


def test_the_shared_error_changes_nothing_of_the_first_fix():
    a = PositionEstimator(10.0, 0.0, EstimatorConfig(initial_sigma_m=3.0))
    b = PositionEstimator(10.0, 0.0, EstimatorConfig(initial_sigma_m=3.0, model_shared_fix_error=True))
    ca = a.update_fix(0.0, 0.0, np.eye(2) * 1.0)
    cb = b.update_fix(0.0, 0.0, np.eye(2) * 1.0, common_var_m2=0.8)
    assert ca == pytest.approx(cb)
    assert a.cov_m2 == pytest.approx(b.cov_m2)
    # ... but the next fix knows it is not independent of the first: it moves the state less far
    # than a fresh measurement would and the innovation's covariance is smaller.
    assert b.fix_prediction_cov_m2[0, 0] < b.cov_m2[0, 0]
    assert b.innovation_m2(3.0, 0.0, np.eye(2) * 1.0) > a.innovation_m2(3.0, 0.0, np.eye(2) * 1.0)


def test_at_the_next_landmark_the_shared_error_is_a_new_one():
    """Long after a burst the cross-covariance has faded: a new place's fixes count again."""
    rng = np.random.default_rng(11)
    errs, sig = [], []
    for _ in range(300):
        est = PositionEstimator(0.0, 0.0, EstimatorConfig(initial_sigma_m=3.0, fix_common_tau_s=5.0,
                                                          model_shared_fix_error=True))
        truth = rng.normal(0.0, 3.0, 2)
        t = _burst(est, truth, rng.normal(0.0, COMMON_SIGMA_M, 2), rng, 20, 0.0, True)
        # 24 s of VO to the next landmark; the shared error there is drawn afresh (24 s >> tau = 5 s).
        step_cov = np.eye(3) * 0.005
        for k in range(60):
            est.predict_vo(np.zeros(3), step_cov, t_s=t + 0.4 * k)
        truth = truth + rng.normal(0.0, math.sqrt(60 * 0.005), 2)  # VO's own drift, as claimed
        t += 24.0  # still >> tau
        _burst(est, truth, rng.normal(0.0, COMMON_SIGMA_M, 2), rng, 20, t, True)
        e = est.position_ne - truth
        errs.append(float(e @ np.linalg.solve(est.cov_m2, e)) / 2.0)
        sig.append(math.sqrt(est.cov_m2[0, 0]))
    assert float(np.mean(errs)) == pytest.approx(1.0, abs=0.2)
    # Two independent looks at the shared error: better than one, still not below it by much.
    assert 0.55 * COMMON_SIGMA_M < float(np.mean(sig)) < COMMON_SIGMA_M


def test_the_covariance_stays_symmetric_and_positive():
    est = PositionEstimator(0.0, 0.0, EstimatorConfig(model_shared_fix_error=True))
    rng = np.random.default_rng(2)
    for k in range(500):
        est.predict_vo(rng.normal(0.0, 0.5, 3), np.eye(3) * 0.01, t_s=0.05 * k)
        if k % 3 == 0:
            est.update_fix(*rng.normal(0.0, 1.0, 2), np.eye(2) * rng.uniform(0.1, 1.0),
                           common_var_m2=float(rng.uniform(0.0, 0.1)))
        p = est.cov_m2
        assert p[0, 1] == pytest.approx(p[1, 0])
        # The position and the shared error together: a covariance, whatever the fixes did.
        assert np.all(np.linalg.eigvalsh(est.fix_prediction_cov_m2 + np.eye(2) * est._common_m2) > -1e-12)
        assert np.all(np.linalg.eigvalsh(p) > 0)


def test_off_by_default_the_update_is_the_plain_one():
    """The default estimator fuses every fix as independent (the shared error ignored)."""
    a = PositionEstimator(10.0, 0.0, EstimatorConfig(initial_sigma_m=3.0))
    for _ in range(5):
        a.update_fix(0.0, 0.0, np.eye(2) * 1.0, common_var_m2=0.8)
    assert a.cov_m2[0, 0] == pytest.approx(1.0 / (1.0 / 9.0 + 5.0))  # five independent looks
    assert np.array_equal(a.fix_prediction_cov_m2, a.cov_m2)


CHI2_99 = -2.0 * math.log(0.01)  # the 2-D 99 % ellipse


def _flight_nees(trials: int = 300, legs: int = 4) -> tuple[float, float, float, float]:
    """Monte-Carlo flights against the error model: VO legs (each increment's own noise plus a
    random walk per metre), then bursts of fixes sharing a Gauss-Markov error (the matcher's
    common variance) and one that stays for the flight (drawn per flight). The estimator keeps
    its tuned gains (fixes fused as independent). Returns the mean NEES per dof of the error
    covariance and of the gain covariance over every frame, and the shares of frames outside the
    99 % ellipse of each."""
    from streetnavd.core.error_covariance import ErrorModel

    model = ErrorModel()
    rng = np.random.default_rng(21)
    dt, speed = 0.05, 5.0
    tau = model.fix_common_tau_s
    a = math.exp(-dt / tau)
    vo_own = 0.01**2  # per increment, per axis
    nees_err, nees_gain, outside = [], [], []

    def sample(est: PositionEstimator, truth: np.ndarray) -> None:
        e = est.position_ne - truth
        n_err = float(e @ np.linalg.solve(est.error_cov_m2, e))
        nees_err.append(n_err / 2.0)
        n_gain = float(e @ np.linalg.solve(est.cov_m2, e))
        nees_gain.append(n_gain / 2.0)
        outside.append((n_err > CHI2_99, n_gain > CHI2_99))

    for _ in range(trials):
        est = PositionEstimator(0.0, 0.0, EstimatorConfig(initial_sigma_m=0.5))
        truth = rng.normal(0.0, 0.5, 2)
        shared = rng.normal(0.0, COMMON_SIGMA_M, 2)
        constant = rng.normal(0.0, COMMON_SIGMA_M * math.sqrt(model.constant_scale), 2)  # for the flight
        t = 0.0
        for leg in range(legs):
            heading = rng.uniform(0, 2 * math.pi)
            step = speed * dt * np.array([math.cos(heading), math.sin(heading)])
            for _k in range(120):  # 6 s, 30 m of VO
                truth = truth + step
                q = vo_own + model.vo_noise_m2_per_m * speed * dt
                meas = step + rng.normal(0.0, math.sqrt(q), 2)
                t += dt
                shared = a * shared + rng.normal(0.0, COMMON_SIGMA_M * math.sqrt(1 - a * a), 2)
                est.predict_vo(np.array([*meas, 0.0]), np.eye(3) * vo_own, t_s=t)
                sample(est, truth)
            for _k in range(20 if leg < legs - 1 else 0):  # a burst over a hovering vehicle
                t += dt
                shared = a * shared + rng.normal(0.0, COMMON_SIGMA_M * math.sqrt(1 - a * a), 2)
                est.predict_vo(np.zeros(3), np.eye(3) * vo_own, t_s=t)
                z = truth + shared + constant + rng.normal(0.0, OWN_SIGMA_M, 2)
                est.update_fix(float(z[0]), float(z[1]), np.eye(2) * (COMMON_SIGMA_M**2 + OWN_SIGMA_M**2),
                               COMMON_SIGMA_M**2)
                sample(est, truth)
    out = np.array(outside, dtype=float).mean(axis=0)
    return float(np.mean(nees_err)), float(np.mean(nees_gain)), float(out[0]), float(out[1])


def test_the_error_covariance_is_honest_for_the_gains_the_estimator_uses():
    """The tuned estimator fuses a burst as independent (its own covariance then claims a fifth of
    the error); the error covariance beside it, propagated with the same gains against the error
    model (core/error_covariance.py), matches the Monte-Carlo error, a part of which stays for the
    flight. Measured over every frame of 300 flights: NEES/dof 1.04, 0.95 % outside the 99 %
    ellipse; the tuned covariance: NEES/dof 3.14, 13 % of the frames outside its ellipse."""
    nees_err, nees_gain, out_err, out_gain = _flight_nees()
    assert nees_err == pytest.approx(1.0, abs=0.15)
    assert 0.003 < out_err < 0.03
    assert nees_gain > 2.0 and out_gain > 0.05


def test_the_error_covariance_leaves_the_estimate_alone():
    """Carrying it changes no gain: the same fixes give the same corrections and the same tuned covariance."""
    from streetnavd.core.error_covariance import ErrorModel

    a = PositionEstimator(10.0, 0.0, EstimatorConfig(initial_sigma_m=3.0))
    other = ErrorModel(vo_noise_m2_per_m=1.0)
    b = PositionEstimator(10.0, 0.0, EstimatorConfig(initial_sigma_m=3.0, error_model=other))
    for k in range(30):
        for est in (a, b):
            est.predict_vo(np.array([0.2, 0.1, 0.0]), np.eye(3) * 1e-4, t_s=0.05 * k)
            est.update_fix(0.2 * k, 0.1 * k, np.eye(2) * 0.5, common_var_m2=0.3)
    assert a.position_ne == pytest.approx(b.position_ne)
    assert a.cov_m2 == pytest.approx(b.cov_m2)
    assert not np.allclose(a.error_cov_m2, b.error_cov_m2)
