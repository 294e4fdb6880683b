"""The report's covariance consistency (NEES) against errors drawn with a known covariance."""

from __future__ import annotations

import numpy as np
import pytest

from streetnavd.analysis.evaluation import CHI2_2DOF_99, Evaluator, FrameRecord


def _evaluator(errors_ne: np.ndarray, cov: tuple[float, float, float], sent_scale: float = 1.0) -> Evaluator:
    ev = Evaluator(landmark_points_ne=[], thr1_m=20.0)
    for i, (en, ee) in enumerate(errors_ne):
        truth = (10.0 + i * 0.1, -5.0)
        est = (truth[0] + en, truth[1] + ee)
        sent_cov = tuple(c * sent_scale for c in cov)
        ev.add(FrameRecord(i * 0.05, est, truth, "vo", False, 5.0, cov_ne_m2=cov, sent=(est[0], est[1], sent_cov)))
    return ev


def _draw(cov: tuple[float, float, float], n: int, seed: int) -> np.ndarray:
    p = np.array([[cov[0], cov[1]], [cov[1], cov[2]]])
    return np.random.default_rng(seed).multivariate_normal([0.0, 0.0], p, size=n)


def test_an_honest_covariance_scores_one_per_dof_and_one_percent_outside():
    cov = (2.0, 0.6, 0.5)  # correlated, unequal axes: the off-diagonal term must be used
    c = _evaluator(_draw(cov, 20000, 1), cov).consistency()["navigator"]
    assert c["nees_per_dof"] == pytest.approx(1.0, abs=0.03)
    assert c["outside_99_share"] == pytest.approx(0.01, abs=0.003)
    assert c["frames"] == 20000


def test_an_overconfident_covariance_is_caught_and_a_floored_one_looks_timid():
    true_cov = (1.0, 0.0, 1.0)
    errors = _draw(true_cov, 5000, 2)
    # The navigator claims a quarter of the variance; the autopilot is sent four times it.
    c = _evaluator(errors, (0.25, 0.0, 0.25), sent_scale=16.0).consistency()
    assert c["navigator"]["nees_per_dof"] == pytest.approx(4.0, rel=0.06)
    # P(chi2_2 > 9.21 / 4) = exp(-9.21 / 8) = 0.316
    assert c["navigator"]["outside_99_share"] == pytest.approx(np.exp(-CHI2_2DOF_99 / 8), abs=0.02)
    assert c["sent"]["nees_per_dof"] == pytest.approx(0.25, rel=0.06)
    assert c["sent"]["outside_99_share"] < 0.001


def test_ignoring_the_cross_covariance_would_be_wrong():
    """Errors along the long axis of a thin, tilted ellipse: honest only with the ne term."""
    cov = (1.0, 0.95, 1.0)
    errors = _draw(cov, 5000, 3)
    honest = _evaluator(errors, cov).consistency()["navigator"]["nees_per_dof"]
    diagonal_only = _evaluator(errors, (1.0, 0.0, 1.0)).consistency()["navigator"]["nees_per_dof"]
    assert honest == pytest.approx(1.0, abs=0.05)
    assert abs(diagonal_only - 1.0) < 0.1  # the trace agrees...
    # ...but the thin axis is 10x overconfident for errors across it:
    across = np.array([[0.3, -0.3]] * 100)
    assert _evaluator(across, (1.0, 0.0, 1.0)).consistency()["navigator"]["nees_per_dof"] < 0.1
    assert _evaluator(across, cov).consistency()["navigator"]["nees_per_dof"] > 1.0
