"""The position estimate's error covariance for the gains the estimator really uses (issue 19 item 1).

The estimator's own covariance sets its gains and the landmark search; it is tuned for flying
(VO's noise floor generous, fixes fused as independent or with a consider state, widened when the
matcher keeps missing), not for telling how large the error is. This module carries, beside it,
the covariance of the error that those same gains leave against a truth model of the errors
(a filter's sensitivity analysis: Joseph's form holds for any gain). The error state is

- e, the position error (north, east; e = p - p_est);
- g, the part of the fixes' error that wanders: the autopilot's roll/pitch error times the height
  as it moves over seconds (a Gauss-Markov process of variance c_g per axis, correlation time tau);
- k, the part that stays for the flight: the same tilt error's constant share (the EKF's
  accelerometer biases), variance c_k per axis. No innovation sees it: every landmark's fixes carry
  it alike, so the estimate moves with it and the next landmark agrees. Its variance is what the
  autopilot's tilt accuracy is across vehicles and flights, not what this flight's is.

A fix z = p + g + k + v (v its own noise, independent from fix to fix) fused with gain K (2x2,
position only: g and k are never estimated) maps e to (I - K) e - K (g + k) - K v. Between fixes g
moves on: its cross-covariances decay by exp(-dt / tau). VO increments add their covariance and a
floor per metre, dead reckoning a variance per second. What is reported is the position block.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_E, _G, _K = slice(0, 2), slice(2, 4), slice(4, 6)

#: Correlation time of the fixes' wandering shared error (s), measured on the fake's EKF3 stand-in
#: (autocorrelation 0.66 at 5 s, 0.43 at 10 s on seed 0): the one value for this model and for the
#: estimator's opt-in consider state (EstimatorConfig.fix_common_tau_s).
FIX_COMMON_TAU_S = 10.0


@dataclass(frozen=True)
class ErrorModel:
    """The truth model the error covariance is propagated with (units in the names)."""

    #: VO's error growth beyond its own covariance, per metre flown (m^2/m): what it cannot see
    #: (ground that is not flat, the attitude's error changing along the leg, the heading and
    #: scale that the fixes teach being a little off).
    vo_noise_m2_per_m: float = 0.01
    #: Growth while coasting without VO (m^2/s): the velocity extrapolated.
    dead_reckoning_noise_m2_s: float = 4.0
    #: Correlation time of the fixes' wandering error (s): FIX_COMMON_TAU_S.
    fix_common_tau_s: float = FIX_COMMON_TAU_S
    #: The wandering part's variance is the matcher's (LandmarkFix.common_var_m2, its
    #: attitude_sigma_rad times the height) times this ...
    wander_scale: float = 1.0
    #: ... and the flight-long part's is the matcher's times this: (0.29 deg / 0.3 deg)^2, so that
    #: the two make the 0.41 deg per axis (0.72 m at 100 m) that the fake EKF's tilt error has
    #: over 20 seeds (per seed 0.42-2.49 m rms at 100 m, docs/evaluation.md).
    constant_scale: float = 0.93


class ErrorCovariance:
    """The 6x6 covariance of [e, g, k] (see the module), for a position estimator whose gains
    are chosen elsewhere."""

    def __init__(self, initial_var_m2: float, model: ErrorModel | None = None):
        self.model = ErrorModel() if model is None else model
        self.p6 = np.zeros((6, 6))
        self.p6[_E, _E] = np.eye(2) * float(initial_var_m2)
        self._common_m2 = 0.0  # the matcher's shared variance the blocks were last set for

    @property
    def cov_m2(self) -> np.ndarray:
        """The position error's covariance (m^2)."""
        return self.p6[_E, _E].copy()

    def widen(self, variance_m2: float) -> None:
        """At least ``variance_m2`` per axis: what nothing measured before (the blind climb)."""
        p = self.p6[_E, _E]
        self.p6[_E, _E] = p + np.eye(2) * max(0.0, float(variance_m2) - float(min(p[0, 0], p[1, 1])))

    def elapse(self, dt_s: float) -> None:
        """The wandering error moves on: what the others have in common with it fades."""
        if dt_s > 0.0 and self._common_m2 > 0.0:
            a = math.exp(-dt_s / self.model.fix_common_tau_s)
            for blk in (_E, _K):
                self.p6[blk, _G] *= a
                self.p6[_G, blk] *= a

    def vo_step(self, cov_ne_m2: np.ndarray, distance_m: float) -> None:
        """A VO increment: its own covariance plus the model's floor per metre."""
        self.p6[_E, _E] += (np.asarray(cov_ne_m2, dtype=np.float64)[:2, :2]
                            + np.eye(2) * self.model.vo_noise_m2_per_m * max(0.0, float(distance_m)))

    def coast(self, dt_s: float) -> None:
        """Dead reckoning over ``dt_s``."""
        self.p6[_E, _E] += np.eye(2) * self.model.dead_reckoning_noise_m2_s * max(0.0, float(dt_s))

    def fix(self, gain: np.ndarray, fix_cov_ne_m2: np.ndarray, common_var_m2: float) -> None:
        """A fix fused with ``gain`` (2x2): e' = (I - K) e - K (g + k) - K v (Joseph's form).

        ``fix_cov_ne_m2`` is the matcher's whole covariance of the fix, ``common_var_m2`` (per
        axis) the part of it the matcher says fixes share; the fix's own noise is the rest."""
        r_all = np.asarray(fix_cov_ne_m2, dtype=np.float64)
        common = min(max(0.0, float(common_var_m2)), float(np.min(np.diag(r_all))))
        self._set_common(common)
        r_own = r_all - np.eye(2) * common
        k = np.asarray(gain, dtype=np.float64)
        a = np.eye(6)
        a[_E, _E] -= k
        a[_E, _G] = -k
        a[_E, _K] = -k
        self.p6 = a @ self.p6 @ a.T
        self.p6[_E, _E] += k @ r_own @ k.T
        self.p6 = 0.5 * (self.p6 + self.p6.T)

    def _set_common(self, var_m2: float) -> None:
        """The shared errors' variances for the matcher's ``var_m2`` (the height changed: their
        correlations with e are kept, their sizes follow)."""
        if var_m2 == self._common_m2:
            return
        m = self.model
        ratio = math.sqrt(var_m2 / self._common_m2) if self._common_m2 > 0.0 else 0.0
        for blk, scale in ((_G, m.wander_scale), (_K, m.constant_scale)):
            self.p6[_E, blk] *= ratio
            self.p6[blk, _E] *= ratio
            self.p6[blk, blk] = np.eye(2) * var_m2 * scale
        self.p6[_G, _K] = self.p6[_K, _G] = 0.0
        self._common_m2 = var_m2
