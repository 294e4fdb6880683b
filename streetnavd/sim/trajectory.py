"""Scripted flights for tests and the fly-over demo: a multicopter-like truth trajectory.

Not the closed loop (that is the fake autopilot flown by the daemon): this flies a mission's
waypoints by itself, with the paper's speed profile (Eq. 4), a first-order velocity response, a
yaw-rate limit, tilt that follows the acceleration, and vibration on roll and pitch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from streetnavd.core.geometry import Pose, wrap_angle_rad

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class TruthSample:
    t_s: float
    pose: Pose
    velocity_ned_m_s: tuple[float, float, float]


@dataclass(frozen=True)
class FlightProfile:
    cruise_speed_m_s: float = 10.0
    min_speed_m_s: float = 4.0
    thr1_m: float = 20.0
    thr2_m: float = 1.0
    velocity_tau_s: float = 0.8
    max_accel_m_s2: float = 3.0
    max_yaw_rate_rad_s: float = math.radians(45.0)
    vibration_deg: float = 7.0  # peak roll/pitch vibration
    altitude_noise_m: float = 0.3


class _Vibration:
    """Roll/pitch vibration: a few incommensurate sines plus filtered noise, peaks near ``peak_rad``."""

    def __init__(self, rng: np.random.Generator, peak_rad: float):
        self.freqs = rng.uniform(0.3, 1.6, size=(2, 3))
        self.phases = rng.uniform(0, 2 * math.pi, size=(2, 3))
        self.amps = peak_rad * np.array([0.45, 0.3, 0.15]) * rng.uniform(0.8, 1.2, size=(2, 3))
        self.noise = np.zeros(2)
        self.rng = rng
        self.peak_rad = peak_rad

    def sample(self, t_s: float, dt_s: float) -> tuple[float, float]:
        a = math.exp(-dt_s / 0.3)
        self.noise = a * self.noise + math.sqrt(1 - a * a) * self.rng.standard_normal(2) * 0.1 * self.peak_rad
        v = (self.amps * np.sin(2 * math.pi * self.freqs * t_s + self.phases)).sum(axis=1) + self.noise
        return float(v[0]), float(v[1])


def fly_waypoints(
    waypoints_ne: list[tuple[float, float]],
    altitude_m: float,
    start_ne: tuple[float, float] = (0.0, 0.0),
    start_yaw_rad: float | None = None,
    rate_hz: float = 50.0,
    profile: FlightProfile = FlightProfile(),
    seed: int = 0,
    max_time_s: float = 600.0,
) -> list[TruthSample]:
    """Fly straight legs through the waypoints; returns truth samples at ``rate_hz``."""
    rng = np.random.default_rng(seed)
    vib = _Vibration(rng, math.radians(profile.vibration_deg))
    dt = 1.0 / rate_hz
    pos = np.array([start_ne[0], start_ne[1]], dtype=np.float64)
    vel = np.zeros(2)
    first = np.array(waypoints_ne[0]) - pos
    yaw = math.atan2(first[1], first[0]) if start_yaw_rad is None else start_yaw_rad
    alt_wander = 0.0
    out: list[TruthSample] = []
    target_i = 0
    prev_wp = pos.copy()
    t = 0.0
    while target_i < len(waypoints_ne) and t < max_time_s:
        target = np.asarray(waypoints_ne[target_i], dtype=np.float64)
        to_target = target - pos
        d = float(np.linalg.norm(to_target))
        if d < profile.thr2_m:
            prev_wp = target
            target_i += 1
            continue
        # Eq. 4: slow down inside thr1, never below the lower bound.
        since = float(np.linalg.norm(pos - prev_wp))
        lam = min(d, since) / profile.thr1_m
        speed = profile.cruise_speed_m_s if lam >= 1 else max(lam * profile.cruise_speed_m_s, profile.min_speed_m_s)
        speed = min(speed, d / max(profile.velocity_tau_s, dt))  # do not overshoot the last metres
        v_cmd = to_target / d * speed
        # First-order response with an acceleration limit.
        acc = (v_cmd - vel) / profile.velocity_tau_s
        a_norm = float(np.linalg.norm(acc))
        if a_norm > profile.max_accel_m_s2:
            acc *= profile.max_accel_m_s2 / a_norm
        vel = vel + acc * dt
        pos = pos + vel * dt
        # Yaw toward the leg heading at a limited rate.
        want = math.atan2(to_target[1], to_target[0])
        err = wrap_angle_rad(want - yaw)
        yaw = wrap_angle_rad(yaw + max(-profile.max_yaw_rate_rad_s * dt, min(profile.max_yaw_rate_rad_s * dt, err)))
        # Tilt follows the acceleration in the body frame (nose down to speed up, roll into turns).
        c, s = math.cos(yaw), math.sin(yaw)
        a_fwd = c * acc[0] + s * acc[1]
        a_right = -s * acc[0] + c * acc[1]
        vr, vp = vib.sample(t, dt)
        pitch = -math.atan2(a_fwd, GRAVITY_M_S2) + vp
        roll = math.atan2(a_right, GRAVITY_M_S2) + vr
        a = math.exp(-dt / 4.0)
        alt_wander = a * alt_wander + math.sqrt(1 - a * a) * profile.altitude_noise_m * float(rng.standard_normal())
        pose = Pose(float(pos[0]), float(pos[1]), -(altitude_m + alt_wander), roll, pitch, yaw)
        out.append(TruthSample(t, pose, (float(vel[0]), float(vel[1]), 0.0)))
        t += dt
    return out


def fly_mission(mission, rate_hz: float, seed: int = 0, altitude_m: float | None = None) -> list[TruthSample]:
    """The mission's path (start, then its waypoints) flown on a script with its guidance speeds
    and thresholds; ``altitude_m`` overrides the mission height."""
    g = mission.guidance
    profile = FlightProfile(cruise_speed_m_s=g.cruise_speed_m_s, min_speed_m_s=g.min_speed_m_s,
                            thr1_m=g.thr1_m, thr2_m=g.thr2_m)
    return fly_waypoints([(w.north_m, w.east_m) for w in mission.waypoints], altitude_m or mission.altitude_m,
                         (mission.start_north_m, mission.start_east_m), mission.start_yaw_rad, rate_hz=rate_hz,
                         profile=profile, seed=seed)


def straight_segment(
    start_ne: tuple[float, float], heading_rad: float, speed_m_s: float, n: int, rate_hz: float,
    altitude_m: float = 100.0, vibration_deg: float = 7.0, yaw_rate_rad_s: float = 0.0, seed: int = 0,
) -> list[TruthSample]:
    """A constant-speed segment (optionally turning at a constant yaw rate) with vibration."""
    rng = np.random.default_rng(seed)
    vib = _Vibration(rng, math.radians(vibration_deg))
    dt = 1.0 / rate_hz
    pos = np.array(start_ne, dtype=np.float64)
    yaw = heading_rad
    out = []
    for k in range(n):
        t = k * dt
        vel = speed_m_s * np.array([math.cos(yaw), math.sin(yaw)])
        vr, vp = vib.sample(t, dt)
        out.append(TruthSample(t, Pose(float(pos[0]), float(pos[1]), -altitude_m, vr, vp, wrap_angle_rad(yaw)),
                               (float(vel[0]), float(vel[1]), 0.0)))
        pos = pos + vel * dt
        yaw += yaw_rate_rad_s * dt
    return out
