"""The least position error to tell the autopilot's EKF so that its tilt error cannot run away through us.

Every camera position the daemon sends is levelled with the autopilot's own attitude (ATTITUDE), so an
error ``b`` in the EKF's roll/pitch moves the estimate by ``h * b`` (``h`` the height above the ground),
in the direction the EKF then explains as a tilt of the same sign: its position innovation grows with its
own tilt error. Fused as independent samples at the estimate rate ``f``, with the little noise the fixes
really have, that loop is unstable on ArduCopter's EKF3 (it learns the x/y gyro bias, a second integrator):
the vehicle wanders by metres in a hover and flies loops at lower floors (docs/arducopter.md section 4e).

What the samples share is that tilt error: about ``h * sigma_tilt`` with the correlation time ``tau`` of
the EKF's tilt error. ``n = tau * f`` samples carrying one error are worth one sample, so the honest noise
of each (the usual inflation for correlated measurement noise fused as white) is
``h * sigma_tilt * sqrt(tau * f)``. With 0.5 deg, a 10 s correlation and 20 Hz that is about 12 m at
100 m, 4 m at 30 m. 0.5 deg lies between what EKF3 believes of its tilt in flight (0.31 deg, the median
sd of ArduCopter SITL's XKV1 in flight f1, 0.46-0.52 in its first minute; ``tools/fit_ekf.py``) and what
it was (ATTITUDE - truth 1.22 / 1.07 deg rms on f1, with the daemon of then); the fake EKF's is 0.3-1 deg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class TiltCouplingConfig:
    #: The autopilot EKF's roll/pitch error, one sigma (deg): between EKF3's own belief in flight (0.31)
    #: and its error on SITL f1 (1.1-1.2).
    tilt_error_deg: float = 0.5
    #: How long that error stays the same (s): the EKF tilt error of the closed-loop flights changes over
    #: 5-15 s (docs/arducopter.md 4e). 0 turns the term off (the fixed floor alone).
    tilt_error_correlation_s: float = 10.0


def tilt_coupled_floor_m(height_m: float, rate_hz: float, cfg: TiltCouplingConfig = TiltCouplingConfig()) -> float:
    """``h * tan(sigma_tilt) * sqrt(max(1, tau * f))``: the per-sample error that weighs ``tau * f``
    samples sharing one tilt error as one measurement; 0 below the ground or with the term off."""
    if height_m <= 0.0 or cfg.tilt_error_correlation_s <= 0.0 or cfg.tilt_error_deg <= 0.0:
        return 0.0
    n = max(1.0, cfg.tilt_error_correlation_s * max(rate_hz, 0.0))
    return height_m * math.tan(math.radians(cfg.tilt_error_deg)) * math.sqrt(n)
