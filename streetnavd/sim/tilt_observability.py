"""How well could the vehicle's dynamics measure the AHRS tilt error that the camera cannot?

A down-looking camera places the vehicle ``h * tilt error`` off (docs/evaluation.md, "the tilt
floor"); no image measurement separates that from a displacement. The one other witness is the
airframe itself: a multicopter accelerates by tilting, so the velocity the camera measures must
follow ``g * tan(true tilt)`` less drag. A reported tilt ``b`` off the true one shows as an
unexplained acceleration ``g * b``, but so does a gust: the drag of the air-relative velocity,
``k * w_gust``. Both are slow random processes; this module computes, per horizontal axis, the
stationary Kalman error of ``b`` given the velocity, i.e. the best any estimator using the
dynamics could do:

    v' = g b + k w + (known: thrust along the reported tilt, drag of the known velocity)
    b  : Gauss-Markov, std sigma_b, correlation tau_b      (the simulator's AHRS bias)
    w  : Gauss-Markov, std sigma_w, correlation tau_w      (the simulator's gusts)
    v measured at ``frame_hz`` with white noise ``velocity_noise_m_s``; the reported attitude's
    white noise enters v' as ``g * noise`` per sample.

Everything else is taken as known (mean wind, drag coefficient, thrust, the camera's own tilt
term during turns), so this is a lower bound on the error, optimistic for the dynamics. A turn
does not help here: with the mean wind known both processes are isotropic, so rotating the bias
with the heading mixes two statistically equal axes.

Pure computation; ``tools/tilt_observability.py`` prints it for the paper scenario.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

G_M_S2 = 9.80665


@dataclass(frozen=True)
class TiltDynamicsModel:
    bias_std_rad: float
    bias_tau_s: float
    gust_std_m_s: float
    gust_tau_s: float
    drag_per_s: float
    frame_hz: float = 20.0
    velocity_noise_m_s: float = 0.0
    attitude_noise_std_rad: float = 0.0
    attitude_hz: float = 50.0

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Discrete (F, Q, H, R) over one frame for the state ``[v, g*b, k*w]`` of one axis."""
        dt = 1.0 / self.frame_hz
        ab = math.exp(-dt / self.bias_tau_s)
        ag = math.exp(-dt / self.gust_tau_s)
        sb = G_M_S2 * self.bias_std_rad
        sg = self.drag_per_s * self.gust_std_m_s
        # The accelerations change over the frame; integrating their exact GM step into v is a
        # second-order refinement that this bound does not need: v += dt * (a_b + a_g).
        f = np.array([[1.0, dt, dt], [0.0, ab, 0.0], [0.0, 0.0, ag]])
        # White attitude noise: each sample's g*noise acts for 1/attitude_hz of the frame.
        q_v = (G_M_S2 * self.attitude_noise_std_rad) ** 2 * dt / self.attitude_hz + 1e-12
        q = np.diag([q_v, sb * sb * (1.0 - ab * ab), sg * sg * (1.0 - ag * ag)])
        h = np.array([[1.0, 0.0, 0.0]])
        r = max(self.velocity_noise_m_s, 1e-6) ** 2
        return f, q, h, r

    def prior_bias_std_m_s2(self) -> float:
        return G_M_S2 * self.bias_std_rad


def stationary_bias_error(model: TiltDynamicsModel, iterations: int = 40000) -> float:
    """Filtered (a posteriori) standard deviation of the tilt error ``b`` (rad) in steady state."""
    f, q, h, r = model.matrices()
    sb = model.prior_bias_std_m_s2()
    p = np.diag([1.0, sb * sb, (model.drag_per_s * model.gust_std_m_s) ** 2 + 1e-12])
    eye = np.eye(3)
    prev = math.inf
    for i in range(iterations):
        p = f @ p @ f.T + q
        s = float((h @ p @ h.T)[0, 0]) + r
        k = p @ h.T / s
        p = (eye - k @ h) @ p
        p = 0.5 * (p + p.T)
        if i % 500 == 0:
            cur = float(p[1, 1])
            if abs(cur - prev) <= 1e-12 * max(cur, 1e-30):
                break
            prev = cur
    return math.sqrt(max(float(p[1, 1]), 0.0)) / G_M_S2


def filter_bias_track(model: TiltDynamicsModel, velocity_m_s: np.ndarray) -> np.ndarray:
    """Run the same Kalman filter over measured velocities (one axis, one per frame): ``b`` (rad)."""
    f, q, h, r = model.matrices()
    sb = model.prior_bias_std_m_s2()
    x = np.array([float(velocity_m_s[0]), 0.0, 0.0])
    p = np.diag([r, sb * sb, (model.drag_per_s * model.gust_std_m_s) ** 2 + 1e-12])
    out = np.empty(len(velocity_m_s))
    for i, z in enumerate(velocity_m_s):
        if i:
            x = f @ x
            p = f @ p @ f.T + q
        s = float((h @ p @ h.T)[0, 0]) + r
        k = (p @ h.T / s).ravel()
        x = x + k * (float(z) - x[0])
        p = p - np.outer(k, h @ p)
        out[i] = x[1] / G_M_S2
    return out
