"""Position estimator: VO increments and landmark fixes fused by their covariances.

A small Kalman filter on the horizontal position (north, east): VO increments are the process
(the state moves by the measured increment and its covariance grows by the increment's), landmark
fixes are absolute measurements. A slow nuisance term is learnt from the fixes because it makes
VO drift: the AHRS heading offset (a city's magnetic disturbance rotates every increment). The
other, the height above the ground against the barometer (it scales every increment: 1 m at
100 m is 1 % of the distance flown), has its own filter: streetnavd.core.ground_height.

What the autopilot receives is a *continuous* estimate (MAVLINK.md on reset_counter): a fix that
moves the filter by a few metres reaches the autopilot spread over ``blend_tau_s``, so ArduPilot's
EKF fuses it instead of rejecting it or re-anchoring.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from streetnavd.core.error_covariance import FIX_COMMON_TAU_S, ErrorCovariance, ErrorModel
from streetnavd.core.geometry import wrap_angle_rad

#: The vehicle's velocity response to a velocity command, as a first-order lag (s): ArduCopter
#: SITL does 90 % of a 5 m/s step after 2.3 s and of a stop from 10 m/s after 3.9 s; 1.2 s is
#: between the two. Dead reckoning on the commands follows it (NavConfig.vehicle_velocity_tau_s).
VEHICLE_VELOCITY_TAU_S = 1.2


@dataclass(frozen=True)
class EstimatorConfig:
    initial_sigma_m: float = 0.5
    #: Floor on VO process noise per metre flown (m^2 per m): VO's own covariance is optimistic
    #: about what it cannot see (ground that is not flat, wrong attitude).
    vo_noise_m2_per_m: float = 0.06
    #: Growth when VO failed and the position is extrapolated from the last velocity (m^2/s).
    dead_reckoning_noise_m2_s: float = 4.0
    #: Velocity for dead reckoning: the estimate's own motion over this window.
    velocity_window_s: float = 0.6
    #: A landmark the matcher keeps missing because the prediction is too sure of itself: each
    #: such frame widens the covariance by this factor, up to ``max_search_sigma_m``.
    search_widen_factor: float = 1.06
    max_search_sigma_m: float = 6.0
    yaw_offset_gain: float = 0.3  # share of a fix's heading residual taken per fix
    #: The AHRS heading offset learnt is held within this: past the kerbs' widest search
    #: (NavConfig.heading_search_rad, 30 deg) plus the ground alignment. At 20 deg a compass 15 deg
    #: off in flight on top of the fake AHRS's own error (up to 10 deg on the default seeds)
    #: could not be learnt whole (seeds 3, 9: the autopilot 22.5 and 21.3 deg off).
    max_yaw_offset_rad: float = math.radians(40.0)
    blend_tau_s: float = 1.5
    #: A fix that moves the estimate by more than this (m) is sent at once as a new anchor
    #: (VISION_POSITION_ESTIMATE's reset_counter goes up: EKF3 ResetPositionNE) instead of being
    #: blended in: what the EKF would otherwise fuse as its own inertial error is our VO's drift,
    #: and it explains it with lean (streetnavd.onboard.reanchor). Only while
    #: PositionEstimator.reanchor_enabled (the daemon sets it when the autopilot re-anchors on
    #: the counter); 0 blends every correction (blend_tau_s).
    reanchor_jump_m: float = 0.0
    #: VO positions are re-solved against a keyframe every frame: each carries its own noise of
    #: a few decimetres that does not accumulate. The state follows the VO track through a
    #: constant-velocity predictor, taking this share of the difference per frame (1 = raw VO).
    vo_track_gain: float = 0.3
    #: Frames further apart than this are a gap (refused, or none came; the daemon holds the
    #: vehicle after CoreSettings.camera_timeout_s, also 0.5 s): the velocity from before it is
    #: not extrapolated over it. VO's increment spans the gap and is taken as it is; dead
    #: reckoning coasts at most this long (the covariance grows for all of it).
    max_extrapolation_s: float = 0.5
    #: VO's scale error, learnt from the fixes: what the image scale gets wrong between
    #: landmarks (the relief under the track against the barometer, the camera's focal length
    #: against its calibration, and what is left of roof points that VO keeps, which made the
    #: increments 0.3-2.3 % too long before VoConfig.above_ground_cut_px). The first fix after
    #: at least ``scale_baseline_m`` of VO measures it along the distance flown
    #: (noise ``scale_fix_sigma_m``: the fix's own error and the AHRS tilt's change); the
    #: estimate is the information-weighted mean against a zero prior of ``scale_prior_sigma``.
    learn_vo_scale: bool = True
    scale_baseline_m: float = 25.0
    scale_fix_sigma_m: float = 1.0
    scale_prior_sigma: float = 0.02
    max_vo_scale_error: float = 0.05
    #: Correlation time (s) of the error that successive fixes share: the autopilot's roll/pitch
    #: error times the height (LandmarkFix.common_cov_ne_m2), which its EKF moves over seconds,
    #: not from frame to frame (measured on the fake's EKF3 stand-in: see docs/evaluation.md).
    #: Fixes 50 ms apart are not independent; fused as if they were, 20 of them claimed a
    #: tenth of the error they had (seed 0: NEES 37 per dof on fix frames).
    fix_common_tau_s: float = FIX_COMMON_TAU_S
    #: Carry that shared error (a Schmidt consider state) at all. Off by default: over 20 seeds it
    #: makes the covariance honest after fixes (frames outside the 99 % ellipse: median 8.5 % ->
    #: 0 %) but pessimistic on VO legs, and the flights came out no better (rms median 0.978 ->
    #: 1.002 m, max median 2.140 -> 2.219 m; docs/evaluation.md session 11). ``sim --shared-fix-error``.
    model_shared_fix_error: bool = False
    #: The truth model of the error covariance reported and sent (core/error_covariance.py): the
    #: covariance of the error these gains leave, not the tuned one that sets them.
    error_model: ErrorModel = field(default_factory=ErrorModel)


@dataclass
class PositionEstimator:
    north_m: float
    east_m: float
    config: EstimatorConfig = field(default_factory=EstimatorConfig)

    def __post_init__(self) -> None:
        s2 = self.config.initial_sigma_m**2
        self.cov_m2 = np.diag([s2, s2])
        self.yaw_offset_rad = 0.0  # add to AHRS yaw to get true yaw
        self._display_offset = np.zeros(2)  # reported = state + offset, offset decays to 0
        self._last_t: float | None = None
        self.velocity_ne_m_s = np.zeros(2)
        self._dr_velocity: np.ndarray | None = None  # dead-reckoned velocity while VO is out
        self._vo_track = np.array([self.north_m, self.east_m])  # the position VO alone says
        self._history: deque[tuple[float, float, float]] = deque(maxlen=64)
        self.fixes_applied = 0
        #: Corrections sent as a new anchor rather than blended (EstimatorConfig.reanchor_jump_m),
        #: when enabled: the autopilot re-anchors on reset_counter (streetnavd.onboard.reanchor).
        self.reanchor_enabled = False
        self.reanchors = 0
        #: VO increments are (1 + vo_scale_error) times too long; they are divided by it.
        self.vo_scale_error = 0.0
        self._scale_info = 1.0 / self.config.scale_prior_sigma**2
        self._scale_sum = 0.0  # information-weighted sum of the measurements
        self._since_fix_ne = np.zeros(2)  # corrected VO travel since the last fix
        self._since_fix_clean = True  # no dead-reckoned step since the last fix
        self.scale_measurements = 0
        # The fixes' shared error (a Schmidt "consider" state, never estimated: nothing tells it
        # apart from the position): its variance and its cross-covariance with the position error.
        self._common_m2 = 0.0  # per axis, isotropic
        self._cov_pc = np.zeros((2, 2))
        #: The error covariance for the gains used (what is reported): see error_cov_m2.
        self.error = ErrorCovariance(s2, self.config.error_model)

    @property
    def position_ne(self) -> np.ndarray:
        return np.array([self.north_m, self.east_m])

    @property
    def fix_prediction_cov_m2(self) -> np.ndarray:
        """What to add a fix's covariance (its shared part included) to for its innovation's
        covariance: P + X + X^T, with X the position error's cross-covariance with the fixes'
        shared error. Not itself a covariance: once fixes are in, X is negative (the position
        error is minus the shared error), and only this plus the shared variance is one."""
        return self.cov_m2 + self._cov_pc + self._cov_pc.T

    def widen(self, variance_m2: float) -> None:
        """At least ``variance_m2`` (per axis) of position uncertainty: what nothing measured before."""
        v = float(variance_m2)
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"variance must be positive, got {variance_m2}")
        grow = max(0.0, v - float(min(self.cov_m2[0, 0], self.cov_m2[1, 1])))
        self.cov_m2 = self.cov_m2 + np.eye(2) * grow
        self.error.widen(v)

    @property
    def error_cov_m2(self) -> np.ndarray:
        """The covariance of the position error that the gains used leave, against the error
        model (EstimatorConfig.error_model): what the estimate is reported and sent with.
        ``cov_m2`` is the tuned one that sets the gains and the landmark search."""
        return self.error.cov_m2

    def predict_vo(self, delta_ne_m: np.ndarray, cov_ne_m2: np.ndarray, t_s: float) -> None:
        """Process step from a VO increment (already in NED with the corrected yaw)."""
        dt = self._dt(t_s)
        self._dr_velocity = None
        d = np.asarray(delta_ne_m, dtype=np.float64)[:2] / (1.0 + self.vo_scale_error)
        self._since_fix_ne = self._since_fix_ne + d
        self._vo_track = self._vo_track + d
        if dt > self.config.max_extrapolation_s:
            # A gap: what the vehicle did meanwhile (a hold, a turn) is in the increment, not in
            # the velocity from before it. Follow the increment; restart the velocity from it.
            new = self.position_ne + d
            self._history.clear()
            self.velocity_ne_m_s = d / dt
            self._remember(t_s, d)
        else:
            self._remember(t_s, d)
            # Constant-velocity prediction pulled toward the VO track (see vo_track_gain).
            predicted = self.position_ne + self.velocity_ne_m_s * dt
            new = predicted + self.config.vo_track_gain * (self._vo_track - predicted)
        step = new - self.position_ne
        self.north_m, self.east_m = float(new[0]), float(new[1])
        dist = float(np.hypot(step[0], step[1]))
        floor = self.config.vo_noise_m2_per_m * dist
        self.cov_m2 = self.cov_m2 + np.asarray(cov_ne_m2, dtype=np.float64)[:2, :2] + np.eye(2) * floor
        self.error.vo_step(cov_ne_m2, dist)
        self._decay_display(dt)

    def predict_dead_reckoning(self, t_s: float, velocity_scale: float = 1.0,
                               commanded_ne_m_s: tuple[float, float] | None = None,
                               response_tau_s: float = VEHICLE_VELOCITY_TAU_S) -> None:
        """No VO this frame: coast, and admit that we know less.

        Without ``commanded_ne_m_s``: on the recent velocity times ``velocity_scale`` (< 1 while
        the vehicle brakes to a hold). With it (closed loop): the velocity, from the last VO one,
        follows the commanded velocity with the vehicle's first-order lag ``response_tau_s``, as
        the autopilot flies it (a stop ramp is then followed as it is flown).
        """
        dt = self._dt(t_s)
        # Over a gap (no frames: the daemon held the vehicle) coast no further than a short stop.
        dt_move = min(dt, self.config.max_extrapolation_s)
        if commanded_ne_m_s is not None:
            v = self.velocity_ne_m_s if self._dr_velocity is None else self._dr_velocity
            alpha = 1.0 - math.exp(-dt_move / response_tau_s) if response_tau_s > 0 else 1.0
            self._dr_velocity = v + (np.asarray(commanded_ne_m_s, dtype=np.float64) - v) * alpha
            d = self._dr_velocity * dt_move
        else:
            d = self.velocity_ne_m_s * dt_move * velocity_scale
        self.north_m += float(d[0])
        self.east_m += float(d[1])
        self._vo_track = self._vo_track + d
        self._since_fix_clean = False
        self.cov_m2 = self.cov_m2 + np.eye(2) * self.config.dead_reckoning_noise_m2_s * dt
        self.error.coast(dt)
        self._remember(t_s, d)
        self._decay_display(dt)

    def _remember(self, t_s: float, step_ne: np.ndarray) -> None:
        """Velocity over the last ``velocity_window_s`` of motion (fix corrections excluded)."""
        self._history.append((t_s, float(step_ne[0]), float(step_ne[1])))
        t0 = t_s - self.config.velocity_window_s
        steps = [(t, n, e) for t, n, e in self._history if t > t0]
        if len(steps) > 1:  # a velocity needs two time stamps
            span = steps[-1][0] - steps[0][0]
            if span > 0:
                # The first step's motion happened before the window's first time stamp.
                self.velocity_ne_m_s = np.array([sum(s[1] for s in steps[1:]), sum(s[2] for s in steps[1:])]) / span

    def widen_search(self) -> None:
        """The prediction may be more wrong than its covariance says: grow it (bounded)."""
        if self.sigma_m < self.config.max_search_sigma_m:
            self.cov_m2 = self.cov_m2 * self.config.search_widen_factor**2

    def update_fix(self, north_m: float, east_m: float, cov_ne_m2: np.ndarray,
                   common_var_m2: float = 0.0) -> np.ndarray:
        """Kalman update with an absolute fix; returns the correction applied to the state.

        ``cov_ne_m2`` is the fix's whole error covariance; ``common_var_m2`` (per axis) the part of
        it that successive fixes share (the autopilot's tilt error times the height). That part is
        a Schmidt consider state: its variance and cross-covariance with the position are carried,
        it is never estimated. So a burst of fixes averages their own noise away but not the
        shared error: the covariance stops at the shared error, as the position error does.
        """
        z = np.array([north_m, east_m])
        r_all = np.asarray(cov_ne_m2, dtype=np.float64)
        if not self.config.model_shared_fix_error:
            return self._update_independent(z, r_all, common_var_m2)
        c = float(min(max(0.0, common_var_m2), float(np.min(np.diag(r_all)))))
        self._set_common(c)
        r = r_all - np.eye(2) * c  # the fix's own noise, independent from fix to fix
        self._learn_scale(z - self.position_ne)
        # State [position p; shared error b], measurement z = p + b + noise (H = [I I]).
        p4 = np.block([[self.cov_m2, self._cov_pc], [self._cov_pc.T, np.eye(2) * c]])
        h = np.hstack([np.eye(2), np.eye(2)])
        s = h @ p4 @ h.T + r
        k = np.vstack([(self.cov_m2 + self._cov_pc) @ np.linalg.inv(s), np.zeros((2, 2))])  # b not updated
        correction = k[:2] @ (z - self.position_ne)
        self._apply_correction(correction)
        self.error.fix(k[:2], r_all, common_var_m2)
        i_kh = np.eye(4) - k @ h
        p4 = i_kh @ p4 @ i_kh.T + k @ r @ k.T  # Joseph form (valid for any gain): symmetric PSD
        self.cov_m2 = 0.5 * (p4[:2, :2] + p4[:2, :2].T)
        self._cov_pc = p4[:2, 2:]
        return correction

    def _update_independent(self, z: np.ndarray, r: np.ndarray, common_var_m2: float) -> np.ndarray:
        """The plain Kalman update: every fix's error independent of the last one's (the error
        covariance still knows they share ``common_var_m2``)."""
        self._learn_scale(z - self.position_ne)
        s = self.cov_m2 + r
        k = self.cov_m2 @ np.linalg.inv(s)
        correction = k @ (z - self.position_ne)
        self._apply_correction(correction)
        self.error.fix(k, r, common_var_m2)
        i_k = np.eye(2) - k
        self.cov_m2 = i_k @ self.cov_m2 @ i_k.T + k @ r @ k.T  # Joseph form: stays symmetric PSD
        return correction

    def _apply_correction(self, correction: np.ndarray) -> None:
        """Move the state by a fix's correction; the VO track moves with it, the reported estimate
        takes it over blend_tau_s."""
        before = self.position_ne
        self.north_m += float(correction[0])
        self.east_m += float(correction[1])
        self._vo_track = self._vo_track + correction
        self._display_offset += before - self.position_ne
        self.fixes_applied += 1
        jump = self.config.reanchor_jump_m
        if self.reanchor_enabled and jump > 0.0 and float(np.hypot(*self._display_offset)) > jump:
            self._display_offset = np.zeros(2)
            self.reanchors += 1

    def _set_common(self, var_m2: float) -> None:
        """A new level of the shared error (the height changed): keep its correlation with the position."""
        if var_m2 != self._common_m2:
            self._cov_pc = (self._cov_pc * math.sqrt(var_m2 / self._common_m2) if self._common_m2 > 0
                            else np.zeros((2, 2)))
            self._common_m2 = var_m2

    def _learn_scale(self, innovation_ne_m: np.ndarray) -> None:
        """The first fix after a long VO stretch: the innovation along the travel is its scale error."""
        cfg = self.config
        travel = self._since_fix_ne
        dist2 = float(travel @ travel)
        if cfg.learn_vo_scale and self._since_fix_clean and dist2 >= cfg.scale_baseline_m**2:
            residual = -float(innovation_ne_m @ travel) / dist2  # > 0: the travel came out too long
            info = dist2 / cfg.scale_fix_sigma_m**2
            self._scale_sum += info * (self.vo_scale_error + residual)
            self._scale_info += info
            lim = cfg.max_vo_scale_error
            self.vo_scale_error = max(-lim, min(lim, self._scale_sum / self._scale_info))
            self.scale_measurements += 1
        self._since_fix_ne = np.zeros(2)
        self._since_fix_clean = True

    def innovation_m2(self, north_m: float, east_m: float, cov_ne_m2: np.ndarray) -> float:
        """Squared Mahalanobis distance of a candidate fix from the prediction (chi-square, 2 dof)."""
        v = np.array([north_m, east_m]) - self.position_ne
        s = self.fix_prediction_cov_m2 + np.asarray(cov_ne_m2, dtype=np.float64)
        return float(v @ np.linalg.solve(s, v))

    def learn_yaw(self, measured_yaw_rad: float, ahrs_yaw_rad: float, gain: float | None = None) -> None:
        """A fix's yaw (from the street direction) teaches the AHRS heading offset."""
        residual = wrap_angle_rad(measured_yaw_rad - (ahrs_yaw_rad + self.yaw_offset_rad))
        lim = self.config.max_yaw_offset_rad
        k = self.config.yaw_offset_gain if gain is None else gain
        self.yaw_offset_rad = max(-lim, min(lim, self.yaw_offset_rad + k * residual))

    def track_yaw_offset(self, change_rad: float) -> None:
        """VO measured a change of the AHRS heading error: follow it (within the offset limit)."""
        lim = self.config.max_yaw_offset_rad
        self.yaw_offset_rad = max(-lim, min(lim, wrap_angle_rad(self.yaw_offset_rad + change_rad)))

    def reported_ne(self) -> np.ndarray:
        """The continuous estimate for the autopilot: the state plus a decaying correction offset."""
        return self.position_ne + self._display_offset

    @property
    def sigma_m(self) -> float:
        return float(math.sqrt(max(0.0, np.trace(self.cov_m2) / 2.0)))

    def _dt(self, t_s: float) -> float:
        dt = 0.0 if self._last_t is None else max(0.0, t_s - self._last_t)
        self._last_t = t_s
        self.error.elapse(dt)
        if dt > 0 and self._common_m2 > 0:
            # The shared error moves on (Gauss-Markov, fix_common_tau_s): what the position error
            # has in common with the next fix's fades.
            self._cov_pc = self._cov_pc * math.exp(-dt / self.config.fix_common_tau_s)
        return dt

    def _decay_display(self, dt_s: float) -> None:
        if dt_s > 0:
            self._display_offset *= math.exp(-dt_s / self.config.blend_tau_s)
