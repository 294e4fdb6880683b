"""The two-mode navigator of the paper (Figure 4 and 6), as one pure, synchronous step per frame.

Mode 1 (d > thr1): visual odometry carries the position; heading by Eq. 2 at cruise speed.
Mode 2 (d < thr1, the waypoint has a landmark): street borders (Algorithm 1), alignment (Eq. 3)
and NCC give an absolute fix that removes the drift; the vehicle servos to the landmark centre at
the Eq. 4 speed and turns to the next waypoint when d < thr2.

``Navigator.step`` takes a frame and the autopilot's attitude and barometric altitude and returns
a :class:`NavResult`: mode, estimate and covariance, the setpoint, and a named reason whenever
something did not work. No clocks, sockets or files: the daemon and the replay tool both drive it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from streetnavd.core.estimator import VEHICLE_VELOCITY_TAU_S, EstimatorConfig, PositionEstimator
from streetnavd.core.geometry import CameraModel, wrap_angle_rad
from streetnavd.core.ground_height import GroundHeightConfig, GroundHeightFilter
from streetnavd.core.guidance import (
    GuidanceParams,
    HoldPoint,
    OrbitWatch,
    Setpoint,
    heading_error_accel_m_s2,
    hold_over,
    passed_waypoint,
    slew_limited,
    velocity_to_waypoint,
)
from streetnavd.core.tracking_trim import TrackingTrim, TrimParams
from streetnavd.core.vision_geometry import LevelView
from streetnavd.core.vo import VisualOdometry, VoResult

if TYPE_CHECKING:  # the mission types only (core never reads files), and the matcher's
    from collections.abc import Callable

    from streetnavd.core.landmark import LandmarkFix, LandmarkMatcher
    from streetnavd.core.mission import Mission, Waypoint
    from streetnavd.core.street_heading import StreetHeadingMeter

MODE_VO = "vo"
MODE_LANDMARK = "landmark"
HEALTH_OK = "ok"
HEALTH_VO_DEGRADED = "vo_degraded"
HEALTH_VO_LOST = "vo_lost"
#: Headings read on the ground before the start heading is calibrated from them (a second at 10 Hz:
#: the AHRS's noise averages out).
MIN_START_HEADING_SAMPLES = 10
#: Rejections that mean "not where the prediction says": the search widens after each.
WIDEN_ON = frozenset({"outside_search_window", "innovation_gate"})


@dataclass(frozen=True)
class NavConfig:
    use_landmarks: bool = True
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    #: Learn the AHRS heading offset and the barometer offset from accepted fixes.
    learn_yaw: bool = True
    learn_altitude: bool = True
    #: Frames whose template matched in two places still measure the heading (LandmarkFix
    #: heading_only): taken when within this of the current heading, at this share per frame.
    heading_only_gate_rad: float = math.radians(4.0)
    heading_only_gain: float = 0.1
    #: With a street map (mission ``streets``): between landmarks, the kerbs of any mapped street
    #: in view measure the heading (streetnavd.core.street_heading); this share per measurement.
    street_heading: bool = True
    street_heading_gain: float = 0.1
    #: No heading measured (fix, kerbs) for this long (s) since the last one, or since the street
    #: heading's first try: the compass may be far off (motor currents, a disturbance), and the
    #: kerbs are searched +-``heading_search_rad`` around it instead of within Algorithm 1's usual
    #: few degrees, as the take-off template does (issue 17 item 4). Seed 1 with the compass 8 deg
    #: off in flight: the climb gave no fix, every kerb search missed, and the flight ended 61 m
    #: off. A heading from the wide search is learnt only when the next one agrees with it
    #: (``heading_search_agree_rad``): one wrong pair of kerbs moves nothing.
    heading_search_after_s: float = 8.0
    #: +-30 deg: a compass 15 deg off in flight came on top of the ground alignment's own error
    #: (seeds 1 and 3: 21.4 and 20.7 deg off in the climb), past a +-20 deg search.
    heading_search_rad: float = math.radians(30.0)
    heading_search_agree_rad: float = math.radians(1.5)
    #: An agreeing wide-search heading outside the usual gate pulls the heading this share of the
    #: way (the usual street_heading_gain once inside): at 10 % a 15 deg error took 17 agreeing
    #: pairs to find, and VO flew sin(15 deg) of every metre across the route meanwhile.
    heading_search_gain: float = 0.5
    #: Their width, known from the map, also gives the height above that street (the paper's
    #: image scale from the known street width, away from any landmark), fused with the baro by
    #: streetnavd.core.ground_height. (Learnt at a fixed 0.05 per frame, before that filter, it
    #: made the 20-seed evaluation worse on the gentle default relief: rms median 0.82 -> 0.88 m.)
    street_height: bool = True
    ground_height: GroundHeightConfig = field(default_factory=GroundHeightConfig)
    #: How a waypoint is passed: "thr2" (the paper: d < thr2, closed loop) or "closest_approach"
    #: (replay of a recorded flight, whose aircraft flew its own path: passed when d, having come
    #: within thr1, grows again by ``pass_hysteresis_m``).
    advance: str = "thr2"
    pass_hysteresis_m: float = 1.0
    #: Closed loop: at a landmark waypoint with no accepted fix yet on this approach, hover over
    #: it up to this long, matching, before passing it on VO alone (0 = the paper: never wait).
    landmark_wait_s: float = 4.0
    #: Closed loop: a waypoint the estimate has circled this many times within thr1 without
    #: reaching it is passed (health ``waypoints_passed_by_orbit``): seed 1 with a compass 15 deg
    #: off circled wp3 for 170 s without a fix (its tilt in the circle kept the landmark out of
    #: view) and never finished. 0: circle on.
    orbit_pass_turns: float = 1.0
    #: A landmark waypoint is passed by crossing it within GuidanceParams.capture_radius_m only once
    #: it gave this many fixes on the approach; before, within thr2 (the paper). Crossing at once,
    #: an auto-made landmark was passed with one fix and 3.8 m off (test_landmark_auto).
    capture_min_fixes: int = 5
    #: Approach every waypoint within the braking distance (see step), not only the last one.
    brake_at_waypoints: bool = True
    #: VO failing on every frame for this long: "vo_lost", the vehicle is told to stop and hold
    #: (zero velocity, yaw and altitude held) until VO or a landmark fix returns; the estimate
    #: coasts to a stop with the vehicle and its covariance keeps growing.
    vo_lost_after_s: float = 1.0
    #: While VO is lost, the dead-reckoned velocity decays with this time constant (the vehicle
    #: brakes on the hold command).
    vo_lost_stop_tau_s: float = 1.0
    #: Closed loop without VO, the vehicle flies the velocity we command: the dead-reckoned
    #: velocity follows the last setpoint with this first-order lag (ArduCopter SITL's velocity
    #: response, see streetnavd.core.estimator.VEHICLE_VELOCITY_TAU_S). Replays (``advance`` other
    #: than "thr2") coast on the recent velocity instead, decaying by ``vo_lost_stop_tau_s``.
    vehicle_velocity_tau_s: float = VEHICLE_VELOCITY_TAU_S
    #: Holding over a point (mission complete, waiting for a fix), the commands are trimmed by the
    #: autopilot's velocity-tracking bias learnt from VO (streetnavd.core.tracking_trim; tau_s 0:
    #: off). Without it the fitted fake drifted up to 5.9 m off the last waypoint in a hover.
    hold_trim: TrimParams = field(default_factory=TrimParams)
    #: Holding over a point, the setpoint also carries the point (Setpoint.hold_at), which the
    #: daemon sends as a position target in the autopilot's frame: the autopilot's own position
    #: controller then holds it, instead of our velocity loop through its lag (docs/arducopter.md
    #: 4c; on since session 23's re-anchoring, 4f: hover within 1.5 m on 14 of 20 seeds against 10
    #: with the velocity hold). False: velocity only.
    hold_by_position: bool = True


@dataclass(frozen=True)
class NavResult:
    t_s: float
    mode: str
    waypoint_index: int  # index of the waypoint being flown to (len(waypoints) when complete)
    north_m: float
    east_m: float
    down_m: float  # NED, of the origin: the baro height (the autopilot's, what altitude_m holds)
    yaw_rad: float
    #: The estimate's error covariance (m^2, north/east): what it is reported and sent with
    #: (PositionEstimator.error_cov_m2, for the gains used against the error model).
    cov_ne_m2: np.ndarray
    reported_north_m: float  # the continuous estimate for the autopilot
    reported_east_m: float
    setpoint: Setpoint  # velocity in NED, yaw in the autopilot's (AHRS) heading frame
    fix_applied: bool
    mission_complete: bool
    vo_ok: bool
    vo_reason: str | None
    fix_reason: str | None
    passed_waypoint: str | None = None  # name of a waypoint passed on this frame
    passed_by_orbit: bool = False  # ... because the vehicle circled it (NavConfig.orbit_pass_turns)
    #: The estimator's tuned covariance, which sets its gains and the landmark search (m^2).
    gain_cov_ne_m2: np.ndarray | None = None
    #: "ok", "vo_degraded" (VO failed on this frame: dead reckoning) or "vo_lost" (failed for
    #: longer than vo_lost_after_s: holding). See Navigator.health_report for the counts.
    health: str = "ok"
    flying: bool = True  # False while climbing to the mission height (estimate only, no guidance)
    diagnostics: dict[str, Any] = field(default_factory=dict)
    #: The estimate's horizontal velocity (NED, m/s; VO's, smoothed) or None: ODOMETRY carries it.
    velocity_ne_m_s: tuple[float, float] | None = None
    #: The height above the ground under the camera (m): the baro corrected by the image scale
    #: (streetnavd.core.ground_height); what VO and the landmark search are scaled by.
    height_above_ground_m: float = math.nan
    #: How many corrections so far were sent as a new anchor (PositionEstimator.reanchors): when it
    #: goes up, the estimate jumped and the autopilot should re-anchor (reset_counter).
    reanchors: int = 0


@dataclass
class HealthCounters:
    """What went wrong during a flight, and what the navigator did about it (for the report)."""

    vo_degraded_frames: int = 0  # frames without a VO increment (dead reckoning)
    vo_lost_events: int = 0  # outages longer than vo_lost_after_s (the vehicle held)
    vo_lost_s: float = 0.0  # time spent holding for lost VO
    longest_vo_outage_s: float = 0.0
    landmark_waits: int = 0  # waypoints where the vehicle hovered for a first fix
    landmark_wait_s: float = 0.0
    landmarks_passed_without_fix: list[str] = field(default_factory=list)
    waypoints_passed_by_orbit: list[str] = field(default_factory=list)  # see NavConfig.orbit_pass_turns
    largest_fix_correction_m: float = 0.0  # biggest position change by one fix (reported smoothly)
    street_heading_frames: int = 0  # cruise frames whose mapped street's kerbs measured the heading
    heading_search_frames: int = 0  # street-heading frames searched wide (NavConfig.heading_search_after_s)

    def as_dict(self) -> dict:
        return {"vo_degraded_frames": self.vo_degraded_frames, "vo_lost_events": self.vo_lost_events,
                "vo_lost_s": round(self.vo_lost_s, 3), "longest_vo_outage_s": round(self.longest_vo_outage_s, 3),
                "landmark_waits": self.landmark_waits, "landmark_wait_s": round(self.landmark_wait_s, 3),
                "landmarks_passed_without_fix": list(self.landmarks_passed_without_fix),
                "waypoints_passed_by_orbit": list(self.waypoints_passed_by_orbit),
                "largest_fix_correction_m": round(self.largest_fix_correction_m, 3),
                "street_heading_frames": self.street_heading_frames,
                "heading_search_frames": self.heading_search_frames}


@dataclass
class LandmarkStats:
    attempts: int = 0
    accepted: int = 0
    rejected: dict[str, int] = field(default_factory=dict)
    heading_only: int = 0  # rejected frames whose heading was learnt (see NavConfig.heading_only_gate_rad)


@dataclass
class _Frame:
    """One frame's inputs as :meth:`Navigator.step` works through them. ``yaw_rad`` and ``alt_m``
    are the AHRS yaw and baro height corrected by the learnt offsets (updated after VO's heading
    correction and after an accepted fix, as the frame teaches them)."""

    image: np.ndarray
    roll_rad: float
    pitch_rad: float
    yaw_ahrs_rad: float
    alt_baro_m: float
    t_s: float
    fly: bool
    body_rates_rad_s: tuple[float, float, float] | None = None
    yaw_rad: float = math.nan
    alt_m: float = math.nan
    diag: dict[str, Any] = field(default_factory=dict)
    _view: LevelView | None = None

    def level_view(self, camera: CameraModel) -> LevelView:
        """The frame's way into the level view (lens, rolling shutter), one per frame for the
        landmark matcher and the street heading: its source map is computed once."""
        if self._view is None:
            self._view = LevelView(camera, self.roll_rad, self.pitch_rad, self.body_rates_rad_s)
        return self._view


@dataclass(frozen=True)
class _LandmarkOutcome:
    """Which mode the frame flew in, what the landmark fix did, and the distance to the waypoint after it."""

    mode: str
    fix_applied: bool
    fix_reason: str | None
    distance_m: float


def start_heading_offset_rad(mission: Mission, ground_ahrs_yaws_rad: list[float]) -> float | None:
    """The AHRS heading offset (add to the AHRS yaw) from headings read at the start, when the
    mission gives the heading the vehicle was set down with; None otherwise (or < 10 samples)."""
    if not mission.start_yaw_known or len(ground_ahrs_yaws_rad) < MIN_START_HEADING_SAMPLES:
        return None
    s = sum(math.sin(y) for y in ground_ahrs_yaws_rad)
    c = sum(math.cos(y) for y in ground_ahrs_yaws_rad)
    return wrap_angle_rad(mission.start_yaw_rad - math.atan2(s, c))


class Navigator:
    """Flies ``mission`` from its start; call :meth:`step` once per processed frame."""

    def __init__(self, mission: Mission, camera: CameraModel, config: NavConfig | None = None,
                 vo: VisualOdometry | None = None,
                 matcher_factory: Callable[[Waypoint], LandmarkMatcher] | None = None):
        self.mission = mission
        self.camera = camera
        self.config = NavConfig() if config is None else config
        g = mission.guidance
        self.guidance = GuidanceParams(cruise_speed_m_s=g.cruise_speed_m_s, min_speed_m_s=g.min_speed_m_s,
                                       thr1_m=g.thr1_m, thr2_m=g.thr2_m)
        self.estimator = PositionEstimator(mission.start_north_m, mission.start_east_m, self.config.estimator)
        self.ground = GroundHeightFilter(self.config.ground_height)
        self._ground_last: tuple[float, float, float] | None = None  # (t_s, north_m, east_m) of its last predict
        if vo is None:
            vo = VisualOdometry(camera)
        self.vo = vo
        if matcher_factory is None:
            matcher_factory = self._default_matcher
        self._matcher_factory = matcher_factory
        self._street_meter: StreetHeadingMeter | None = None
        self._heading_measured_t: float | None = None  # when a heading was last learnt
        self._street_first_t: float | None = None  # the street heading's first try
        self._wide_heading_offset: float | None = None  # the last wide search's AHRS offset (rad)
        if (self.config.street_heading and self.config.use_landmarks
                and mission.street_map is not None and len(mission.street_map)):
            from streetnavd.core.street_heading import StreetHeadingMeter

            self._street_meter = StreetHeadingMeter(camera, mission.street_map)
        self._matchers: dict[int, LandmarkMatcher] = {}
        self.waypoint_index = 0
        self.landmark_stats = [LandmarkStats() for _ in mission.waypoints]
        self.start_stats = LandmarkStats()  # the take-off template (mission.start_landmark)
        self._start_matcher_obj: LandmarkMatcher | None = None
        self.vo_failures: dict[str, int] = {}
        self.frames = 0
        self._last_yaw = mission.start_yaw_rad
        self._closest_m = math.inf
        self._approach_fixes = 0
        self._wait_since_s: float | None = None
        self._orbit = OrbitWatch(self.guidance.thr1_m)
        self._last_setpoint: Setpoint | None = None
        self._last_t_s: float | None = None
        self.health = HealthCounters()
        self._vo_fail_since_s: float | None = None
        self._holding = False  # VO lost: the vehicle was told to stop
        self._last_fix_t_s: float | None = None
        self.trim = TrackingTrim(self.config.hold_trim)
        #: The autopilot takes its heading from our estimates (streetnavd.onboard.yaw_source external): the
        #: yaw given to :meth:`step` is then the gyro heading, and setpoint yaws are in our frame.
        self.autopilot_heading_is_ours = False

    @property
    def complete(self) -> bool:
        return self.waypoint_index >= len(self.mission.waypoints)

    def _default_matcher(self, wp: Waypoint) -> LandmarkMatcher:
        from streetnavd.core.landmark import LandmarkMatcher

        lm = wp.landmark
        return LandmarkMatcher(self.camera, lm.template, lm.gsd_m_px, lm.street_width_m, wp.north_m, wp.east_m)

    def _matcher(self, index: int) -> LandmarkMatcher:
        m = self._matchers.get(index)
        if m is None:
            m = self._matcher_factory(self.mission.waypoints[index])
            self._matchers[index] = m
        return m

    def _previous_point(self) -> tuple[float, float]:
        if self.waypoint_index == 0:
            return self.mission.start_north_m, self.mission.start_east_m
        wp = self.mission.waypoints[min(self.waypoint_index, len(self.mission.waypoints)) - 1]
        return wp.north_m, wp.east_m

    def step(self, image: np.ndarray, roll_rad: float, pitch_rad: float, yaw_rad: float, alt_m: float,
             t_s: float, fly: bool = True, body_rates_rad_s: tuple[float, float, float] | None = None) -> NavResult:
        """One frame. ``fly=False`` (climbing to the mission height): estimate only, the setpoint
        is a hold and no waypoint is matched or passed; VO already carries the position, so the
        drift of the climb is known when the mission starts. ``body_rates_rad_s``: the gyros'
        (p, q, r) at ``t_s``, for VO's rolling-shutter model (``camera.readout_s`` > 0)."""
        self.frames += 1
        frame = _Frame(image, roll_rad, pitch_rad, yaw_rad, alt_m, t_s, fly, body_rates_rad_s)
        self._correct_attitude(frame)
        # Mode 1, on every frame: visual odometry carries the estimate between fixes.
        vo, health = self._odometry(frame)
        self._ground_predict(frame)
        # After the last waypoint the vehicle hovers over it, and keeps matching its landmark.
        target = min(self.waypoint_index, len(self.mission.waypoints) - 1)
        # Mode 2 within thr1 of a landmark waypoint (or over the take-off point): an absolute fix.
        lm = self._landmark_mode(frame, target)
        self._street_heading(frame, lm)
        passed, waiting = self._advance(frame, target, lm.distance_m)
        if lm.fix_applied:
            self._last_fix_t_s = t_s
        fixes_carry = self._last_fix_t_s is not None and t_s - self._last_fix_t_s < self.config.vo_lost_after_s
        frame.diag["vo_hold"] = hold = health == HEALTH_VO_LOST and not fixes_carry
        setpoint = self._setpoint(frame, target, hold, waiting)
        self._last_setpoint, self._last_t_s = setpoint, t_s
        return self._result(frame, vo, health, lm, passed, setpoint)

    def _correct_attitude(self, frame: _Frame) -> None:
        """The AHRS yaw and the baro height with the offsets learnt so far."""
        est = self.estimator
        frame.yaw_rad = frame.yaw_ahrs_rad + est.yaw_offset_rad
        frame.alt_m = self.ground.height_above_ground_m(frame.alt_baro_m)

    def _ground_predict(self, frame: _Frame) -> None:
        """The ground under the vehicle may have changed with the distance flown since the last frame."""
        est = self.estimator
        if self._ground_last is not None:
            t0, n0, e0 = self._ground_last
            self.ground.predict(math.hypot(est.north_m - n0, est.east_m - e0), frame.t_s - t0)
        self._ground_last = (frame.t_s, est.north_m, est.east_m)

    def _odometry(self, frame: _Frame) -> tuple[VoResult, str]:
        """VO's increment moves the estimate; without one, dead reckoning. Returns (VO result, health)."""
        est, t_s = self.estimator, frame.t_s
        if frame.body_rates_rad_s is None:
            vo = self.vo.step(frame.image, frame.roll_rad, frame.pitch_rad, frame.yaw_rad, frame.alt_m, t_s)
        else:
            vo = self.vo.step(frame.image, frame.roll_rad, frame.pitch_rad, frame.yaw_rad, frame.alt_m, t_s,
                              body_rates_rad_s=frame.body_rates_rad_s)
        health = self._vo_health(vo, t_s)
        if vo.ok:
            est.predict_vo(vo.delta_ned_m, vo.cov_ned_m2, t_s)
            # (A VO of another type, a test's stand-in, measures no heading correction.)
            heading_corr = vo.heading_correction_rad if isinstance(vo, VoResult) else 0.0
            if heading_corr and self.config.learn_yaw:
                # VO saw the AHRS heading error change (magnetic disturbance): follow the image.
                est.track_yaw_offset(heading_corr)
                frame.yaw_rad = frame.yaw_ahrs_rad + est.yaw_offset_rad
        else:
            self._dead_reckon(frame, health)
            if vo.reason != "first_frame":
                self.vo_failures[vo.reason] = self.vo_failures.get(vo.reason, 0) + 1
        frame.diag["vo_inliers"] = vo.inliers
        sent = self._last_setpoint if frame.fly and self.config.advance == "thr2" else None
        self.trim.observe(t_s, (float(est.velocity_ne_m_s[0]), float(est.velocity_ne_m_s[1])) if vo.ok else None,
                          None if sent is None else (sent.vn_m_s, sent.ve_m_s))
        frame.diag["trim_ne_m_s"] = tuple(round(b, 3) for b in self.trim.bias_ne_m_s)
        return vo, health

    def _dead_reckon(self, frame: _Frame, health: str) -> None:
        """No VO increment: the estimate follows the commanded velocity (closed loop) or coasts."""
        est, t_s = self.estimator, frame.t_s
        if frame.fly and self.config.advance == "thr2" and self._last_setpoint is not None:
            sp = self._last_setpoint
            est.predict_dead_reckoning(t_s, commanded_ne_m_s=(sp.vn_m_s, sp.ve_m_s),
                                       response_tau_s=self.config.vehicle_velocity_tau_s)
            return
        decay = 1.0
        if health == HEALTH_VO_LOST and self._last_t_s is not None:
            decay = math.exp(-max(0.0, t_s - self._last_t_s) / self.config.vo_lost_stop_tau_s)
        est.predict_dead_reckoning(t_s, velocity_scale=decay)

    def _distance_to(self, index: int) -> float:
        wp, est = self.mission.waypoints[index], self.estimator
        return math.hypot(wp.north_m - est.north_m, wp.east_m - est.east_m)

    def _landmark_mode(self, frame: _Frame, target: int) -> _LandmarkOutcome:
        """Mode 2 (d < thr1 of a waypoint with a landmark, or over the take-off point): borders,
        Eq. 3 and NCC against the template fix the position; else mode 1 (VO) goes on."""
        wp = self.mission.waypoints[target]
        d = self._distance_to(target)
        if frame.fly and self.config.use_landmarks and wp.landmark is not None and d < self.guidance.thr1_m:
            fix_applied, fix_reason = self._try_fix(frame, self._matcher(target), self.landmark_stats[target])
            if fix_applied:
                self._approach_fixes += 1
        elif self._near_start(frame.fly):
            # Over the take-off point (climbing, or leaving it): its template fixes the position
            # and measures the heading before the first leg.
            fix_applied, fix_reason = self._try_fix(frame, self._start_matcher(), self.start_stats, widen=False)
        else:
            return _LandmarkOutcome(MODE_VO, False, None, d)
        return _LandmarkOutcome(MODE_LANDMARK, fix_applied, fix_reason, self._distance_to(target))

    def _street_heading(self, frame: _Frame, lm: _LandmarkOutcome) -> None:
        """Between landmarks, any mapped street's kerbs in view measure the heading.

        Also over the take-off point, where the climb sees the start crossing's kerbs; not on a
        frame that a fix already corrected. Nothing here depends on ``fly``: a replay, which flies
        nothing, must take the same measurements. The frame's corrected yaw stays as it was (the
        result reports the heading the frame was processed with).
        """
        at_start = lm.mode == MODE_LANDMARK and self.waypoint_index == 0 and not lm.fix_applied
        heading = (lm.mode == MODE_VO or at_start) and self.config.learn_yaw
        # Near a landmark that gave no fix this frame the kerbs still measure the height (not the
        # heading: the landmark's own alignment does that).
        height = (self.config.street_height and self.config.learn_altitude
                  and (lm.mode == MODE_VO or not lm.fix_applied))
        if not ((heading or height) and self._street_meter is not None and self._street_meter.due()):
            return
        est = self.estimator
        search = self._heading_search_rad(frame) if heading else 0.0
        sh = self._street_meter.measure(frame.image, frame.roll_rad, frame.pitch_rad, frame.yaw_rad, frame.alt_m,
                                        est.north_m, est.east_m, est.sigma_m, self.ground.sigma_m,
                                        view=frame.level_view(self.camera), yaw_search_rad=search)
        frame.diag["street_heading"] = sh.street if sh.ok else sh.reason
        if sh.ok and height and not search:  # a wide search's pair may be another street's
            self._street_height(frame, sh.height_from_width_m)
        if sh.ok and heading and (not search or self._wide_heading_agrees(frame, sh.yaw_rad)):
            # The heading counts as measured (the search narrows again) once the kerbs agree with
            # it within the usual gate; until then each agreeing pair pulls it half way (heading_search_gain).
            confirms = abs(sh.residual_rad) <= self._street_meter.config.gate_rad
            gain = self.config.street_heading_gain if confirms else self.config.heading_search_gain
            self._learn_heading(frame, sh.yaw_rad, gain, confirms=confirms)
            self.health.street_heading_frames += 1

    def _heading_search_rad(self, frame: _Frame) -> float:
        """How far around the heading the kerbs are searched: 0 (Algorithm 1's usual tolerance)
        while headings come in, ``heading_search_rad`` after ``heading_search_after_s`` without
        one (NavConfig)."""
        cfg = self.config
        since = self._heading_measured_t if self._heading_measured_t is not None else self._street_first_t
        if since is None:
            self._street_first_t = since = frame.t_s
        if frame.t_s - since < cfg.heading_search_after_s:
            return 0.0
        self.health.heading_search_frames += 1
        return cfg.heading_search_rad

    def _wide_heading_agrees(self, frame: _Frame, yaw_rad: float) -> bool:
        """A wide search's heading counts when the previous one (as an AHRS offset) agrees with it."""
        offset = wrap_angle_rad(yaw_rad - frame.yaw_ahrs_rad)
        last, self._wide_heading_offset = self._wide_heading_offset, offset
        return last is not None and abs(wrap_angle_rad(offset - last)) < self.config.heading_search_agree_rad

    def _street_height(self, frame: _Frame, height_m: float) -> None:
        """A street's kerbs (mapped, or a landmark's found by Eq. 3) measured the height above it."""
        h = self.ground.measure_street(height_m, frame.alt_baro_m)
        frame.diag["street_height_m"] = round(height_m, 3)
        if h is not None:
            frame.diag["street_height_accepted"] = h.accepted

    def _advance(self, frame: _Frame, target: int, d_m: float) -> tuple[str | None, bool]:
        """Pass the waypoint when reached (thr2 or its capture line), unless the vehicle is to wait
        over it for a first fix. Returns (name of the waypoint passed or None, waiting)."""
        passed: str | None = None
        waiting = False
        wp = self.mission.waypoints[target]
        if frame.fly and not self.complete and self._passed(d_m, wp):
            if self._should_wait_for_fix(wp, frame.t_s):
                waiting = True
            else:
                passed = wp.name
                self._next_waypoint(wp, frame.t_s)
        elif frame.fly and not self.complete and self._orbited(wp):
            self.health.waypoints_passed_by_orbit.append(wp.name)
            passed = wp.name
            self._next_waypoint(wp, frame.t_s)
        frame.diag["waiting_for_fix"] = waiting
        return passed, waiting

    def _orbited(self, wp: Waypoint) -> bool:
        """Has the estimate circled ``wp`` ``orbit_pass_turns`` times within thr1 (closed loop)?"""
        if self.config.advance != "thr2" or self.config.orbit_pass_turns <= 0:
            return False
        est = self.estimator
        swept = self._orbit.update(est.north_m, est.east_m, wp.north_m, wp.east_m)
        return swept >= self.config.orbit_pass_turns * math.tau

    def _next_waypoint(self, wp: Waypoint, t_s: float) -> None:
        """``wp`` is passed: count the wait and a landmark passed without a fix, fly to the next."""
        if self._wait_since_s is not None:
            self.health.landmark_waits += 1
            self.health.landmark_wait_s += t_s - self._wait_since_s
        if (self.config.use_landmarks and wp.landmark is not None and self._approach_fixes == 0
                and self.config.advance == "thr2"):
            self.health.landmarks_passed_without_fix.append(wp.name)
        self.waypoint_index += 1
        self._closest_m = math.inf
        self._approach_fixes = 0
        self._wait_since_s = None
        self._orbit.reset()

    def _setpoint(self, frame: _Frame, target: int, hold: bool, waiting: bool) -> Setpoint:
        """The command: a hold while climbing, a stop while VO is lost, a hover over the point
        (mission complete, waiting for a fix), else Eq. 2 and Eq. 4 to the waypoint; slew-limited."""
        est = self.estimator
        guidance = self._guidance_for(frame)
        if not frame.fly:
            setpoint = Setpoint.hold(self._last_yaw)
        elif hold:
            # Flying on a dead-reckoned estimate would be flying blind: stop and hold (altitude
            # and yaw kept) until VO or a fix returns; the daemon may act on a long outage. Near a
            # landmark the fixes alone carry the position, and the flight goes on.
            sp = hold_over(est.north_m, est.east_m, frame.alt_baro_m, self.mission.altitude_m, est.north_m, est.east_m,
                           self._last_yaw, guidance)
            setpoint = Setpoint(0.0, 0.0, sp.vd_m_s, sp.yaw_rad)
        elif self.complete or waiting:
            wp = self.mission.waypoints[target]
            sp = hold_over(est.north_m, est.east_m, frame.alt_baro_m, self.mission.altitude_m, wp.north_m, wp.east_m,
                           self._last_yaw, guidance)
            vn, ve = self.trim.trimmed(sp.vn_m_s, sp.ve_m_s)
            hold_at = (HoldPoint(wp.north_m, wp.east_m, self.mission.altitude_m)
                       if self._hold_by_position() else None)
            setpoint = Setpoint(vn, ve, sp.vd_m_s, sp.yaw_rad, hold_at)
        else:
            setpoint = self._to_waypoint(frame, guidance)
        frame.diag["speed_target_m_s"] = setpoint.speed_m_s  # Eq. 4 (and the braking cap), before the slew limit
        return slew_limited(setpoint, self._last_setpoint,
                            frame.t_s - self._last_t_s if self._last_t_s is not None else 0.0, guidance,
                            guidance.stop_decel_m_s2 if hold or self._stopping(setpoint, waiting) else None)

    def _stopping(self, setpoint: Setpoint, waiting: bool) -> bool:
        """Is ``setpoint`` a slow-down where the vehicle must stop (the last waypoint's approach,
        the hover after it, a wait for a fix)? Such a command may fall at ``stop_decel_m_s2``: at
        ``max_accel_m_s2`` a fix that moved the estimate 1.7 m closer to the last waypoint left the
        command 0.9 m/s above the braking profile, the vehicle (1 s behind it) crossed the point at
        4.2 m/s and the hover ran 6.4 m past it (seed 11)."""
        prev = self._last_setpoint
        if prev is None or setpoint.speed_m_s >= prev.speed_m_s:
            return False
        return self.complete or waiting or self._on_last_leg

    @property
    def _on_last_leg(self) -> bool:
        """Is the current waypoint the mission's last?"""
        return self.waypoint_index == len(self.mission.waypoints) - 1

    def _hold_by_position(self) -> bool:
        """A hold goes to the autopilot's position controller (NavConfig.hold_by_position) unless its
        heading is more than ``heading_error_free_rad`` off: it would then accelerate at its own
        limits through that error (ArduCopter's toilet bowl, see :meth:`_guidance_for`), and our
        velocity hold, limited by the heading error, flies it instead."""
        if not self.config.hold_by_position:
            return False
        return (self.autopilot_heading_is_ours
                or abs(self.estimator.yaw_offset_rad) <= self.guidance.heading_error_free_rad)

    def _guidance_for(self, frame: _Frame) -> GuidanceParams:
        """The guidance with its acceleration and braking limited by the autopilot's heading
        error (:func:`~streetnavd.core.guidance.heading_error_accel_m_s2`): the learnt offset is
        how far the autopilot's heading is off, unless the autopilot takes its heading from us."""
        g = self.guidance
        if self.autopilot_heading_is_ours:
            return g
        accel = heading_error_accel_m_s2(g, self.estimator.yaw_offset_rad, frame.alt_m)
        if accel >= g.max_accel_m_s2:
            return g
        frame.diag["accel_limit_m_s2"] = accel
        return replace(g, max_accel_m_s2=accel, max_decel_m_s2=min(g.max_decel_m_s2, accel))

    def _to_waypoint(self, frame: _Frame, guidance: GuidanceParams) -> Setpoint:
        """Eq. 2 heading and Eq. 4 speed to the current waypoint (braking where it must stop)."""
        est = self.estimator
        wp = self.mission.waypoints[self.waypoint_index]
        pn, pe = self._previous_point()
        last = self._on_last_leg
        # Closed loop, every waypoint is approached within the braking distance: at Eq. 4's
        # lower bound the vehicle cannot turn inside thr2 after a fix moves the estimate, and
        # orbits the waypoint (yawing through 360 deg, which also starves VO). Replay flies no
        # guidance, so there it does not matter.
        stop_there = last or (self.config.brake_at_waypoints and self.config.advance == "thr2")
        sp = velocity_to_waypoint(est.north_m, est.east_m, frame.alt_baro_m, self.mission.altitude_m,
                                  wp.north_m, wp.east_m, pn, pe, guidance, stop_there=stop_there)
        # Velocities are in the estimate's NED frame (the one the autopilot's position comes
        # from); the yaw target goes to the autopilot in its own heading frame: the AHRS's, or,
        # when the autopilot takes its heading from us (streetnavd.onboard.yaw_source), ours.
        yaw_sp = sp.yaw_rad if self.autopilot_heading_is_ours else sp.yaw_rad - est.yaw_offset_rad
        setpoint = Setpoint(sp.vn_m_s, sp.ve_m_s, sp.vd_m_s, wrap_angle_rad(yaw_sp))
        self._last_yaw = setpoint.yaw_rad
        return setpoint

    def _result(self, frame: _Frame, vo: VoResult, health: str, lm: _LandmarkOutcome, passed: str | None,
                setpoint: Setpoint) -> NavResult:
        est = self.estimator
        rep = est.reported_ne()
        return NavResult(
            t_s=frame.t_s, mode=lm.mode, waypoint_index=self.waypoint_index,
            north_m=est.north_m, east_m=est.east_m, down_m=-frame.alt_baro_m, yaw_rad=frame.yaw_rad,
            cov_ne_m2=est.error_cov_m2, gain_cov_ne_m2=est.cov_m2.copy(),
            reported_north_m=float(rep[0]), reported_east_m=float(rep[1]),
            setpoint=setpoint, fix_applied=lm.fix_applied, mission_complete=self.complete,
            vo_ok=vo.ok, vo_reason=vo.reason, fix_reason=lm.fix_reason, passed_waypoint=passed, health=health,
            passed_by_orbit=passed is not None and self.health.waypoints_passed_by_orbit[-1:] == [passed],
            flying=frame.fly, diagnostics=frame.diag,
            velocity_ne_m_s=(float(est.velocity_ne_m_s[0]), float(est.velocity_ne_m_s[1])) if vo.ok else None,
            height_above_ground_m=frame.alt_m, reanchors=est.reanchors,
        )

    def _vo_health(self, vo: VoResult, t_s: float) -> str:
        """Track VO outages: "ok", "vo_degraded" (this frame failed) or "vo_lost" (for too long)."""
        h = self.health
        if vo.ok or vo.reason == "first_frame":
            if self._vo_fail_since_s is not None:
                h.longest_vo_outage_s = max(h.longest_vo_outage_s, t_s - self._vo_fail_since_s)
            self._vo_fail_since_s = None
            self._holding = False
            return HEALTH_OK
        h.vo_degraded_frames += 1
        if self._vo_fail_since_s is None:
            self._vo_fail_since_s = t_s
        outage = t_s - self._vo_fail_since_s
        h.longest_vo_outage_s = max(h.longest_vo_outage_s, outage)
        if outage < self.config.vo_lost_after_s:
            return HEALTH_VO_DEGRADED
        if not self._holding:
            self._holding = True
            h.vo_lost_events += 1
        elif self._last_t_s is not None:
            h.vo_lost_s += t_s - self._last_t_s
        return HEALTH_VO_LOST

    def health_report(self) -> dict:
        """Counts of failures and fallbacks for the report (VO outages, landmark misses)."""
        out = self.health.as_dict()
        out["vo_failures"] = dict(self.vo_failures)
        if self.mission.start_landmark is not None:
            out["start_landmark"] = {"attempts": self.start_stats.attempts, "accepted": self.start_stats.accepted,
                                     "rejected": dict(self.start_stats.rejected),
                                     "heading_only": self.start_stats.heading_only}
        out["landmark_heading_only_frames"] = sum(s.heading_only for s in self.landmark_stats)
        return out

    def start_uncertainty(self, variance_m2: float) -> None:
        """The navigator starts in the climb: the drift before it (m^2 per axis) was never measured.

        The estimate starts at the mission's start point; the take-off template's search window
        (3 sigma) must cover where the wind has carried the vehicle since it left the ground."""
        self.estimator.widen(variance_m2)

    def calibrate_heading(self, ground_ahrs_yaws_rad: list[float]) -> float | None:
        """AHRS headings read while the vehicle sat at the start -> the heading offset.

        Only when the mission gives the start heading (the vehicle was set down facing it).
        Returns the offset applied, or None.
        """
        offset = start_heading_offset_rad(self.mission, ground_ahrs_yaws_rad)
        if offset is not None:
            self.estimator.yaw_offset_rad = offset
        return offset

    def _should_wait_for_fix(self, wp: Waypoint, t_s: float) -> bool:
        """Hold over a landmark waypoint that has given no fix on this approach, for a while."""
        if (self.config.advance != "thr2" or not self.config.use_landmarks or wp.landmark is None
                or self._approach_fixes > 0 or self.config.landmark_wait_s <= 0):
            return False
        if self._wait_since_s is None:
            self._wait_since_s = t_s
        return t_s - self._wait_since_s < self.config.landmark_wait_s

    def _passed(self, d_m: float, wp: Waypoint) -> bool:
        if self.config.advance == "closest_approach":
            self._closest_m = min(self._closest_m, d_m)
            return self._closest_m < self.guidance.thr1_m and d_m > self._closest_m + self.config.pass_hysteresis_m
        pn, pe = self._previous_point()
        est = self.estimator
        landmark = self.config.use_landmarks and wp.landmark is not None
        # A landmark waypoint: servo to its centre until it has fixed us (see capture_min_fixes).
        radius = 0.0 if landmark and self._approach_fixes < self.config.capture_min_fixes else None
        return passed_waypoint(est.north_m, est.east_m, wp.north_m, wp.east_m, pn, pe, self.guidance, radius)

    def _near_start(self, fly: bool) -> bool:
        m = self.mission
        if not self.config.use_landmarks or m.start_landmark is None or self.waypoint_index > 0:
            return False
        if not fly:
            return True
        est = self.estimator
        return math.hypot(est.north_m - m.start_north_m, est.east_m - m.start_east_m) < self.guidance.thr1_m

    def _start_matcher(self) -> LandmarkMatcher:
        if self._start_matcher_obj is None:
            from streetnavd.core.mission import Waypoint

            m = self.mission
            start = Waypoint("start", m.start_north_m, m.start_east_m, m.start_landmark)
            if self._matcher_factory == self._default_matcher:
                from streetnavd.core.landmark import LandmarkConfig, LandmarkMatcher

                lm = m.start_landmark
                # The heading the vehicle was set down with is known to a few degrees: search it.
                self._start_matcher_obj = LandmarkMatcher(
                    self.camera, lm.template, lm.gsd_m_px, lm.street_width_m, m.start_north_m, m.start_east_m,
                    LandmarkConfig.take_off())
            else:
                self._start_matcher_obj = self._matcher_factory(start)
        return self._start_matcher_obj

    def _learn_heading(self, frame: _Frame, yaw_measured_rad: float, gain: float | None = None,
                       confirms: bool = True) -> None:
        """A heading measured on ``frame`` teaches the AHRS heading offset; VO's keyframe turns with
        it. ``confirms``: the heading is known now (NavConfig.heading_search_after_s starts again)."""
        if not self.config.learn_yaw or not math.isfinite(yaw_measured_rad):
            return
        est = self.estimator
        before = est.yaw_offset_rad
        est.learn_yaw(yaw_measured_rad, frame.yaw_ahrs_rad, gain=gain)
        if confirms:
            self._heading_measured_t = frame.t_s
            self._wide_heading_offset = None
        if isinstance(self.vo, VisualOdometry):
            self.vo.rotate_frame(est.yaw_offset_rad - before)  # VO's keyframe turns with the heading reference

    def _try_fix(self, frame: _Frame, matcher: LandmarkMatcher, stats: LandmarkStats,
                 widen: bool = True) -> tuple[bool, str | None]:
        """Match the frame against a landmark; an accepted fix updates the estimate and teaches
        the heading and baro offsets (the frame's corrected yaw and height follow)."""
        est = self.estimator
        stats.attempts += 1
        fix = matcher.match(frame.image, frame.roll_rad, frame.pitch_rad, frame.yaw_rad, frame.alt_m,
                            est.north_m, est.east_m, est.fix_prediction_cov_m2, self.ground.sigma_m,
                            view=frame.level_view(self.camera))
        frame.diag["fix_score"] = fix.score
        if not fix.accepted:
            self._rejected_fix(frame, fix, stats, widen)
            return False, fix.reason
        correction = est.update_fix(fix.north_m, fix.east_m, fix.cov_ne_m2, fix.common_var_m2)
        self.health.largest_fix_correction_m = max(self.health.largest_fix_correction_m,
                                                   float(np.hypot(*correction)))
        stats.accepted += 1
        if math.isfinite(fix.yaw_rad):  # NaN: the heading was not measured (aligned by the prediction)
            self._learn_heading(frame, fix.yaw_rad)
        if self.config.learn_altitude and math.isfinite(fix.alt_from_scale_m):
            self.ground.measure(fix.alt_from_scale_m, frame.alt_baro_m, "fix")
        frame.diag["fix_north_m"], frame.diag["fix_east_m"] = fix.north_m, fix.east_m
        frame.diag["fix_alt_from_scale_m"] = fix.alt_from_scale_m
        frame.diag["fix_landmark_ne"] = matcher.waypoint_ne
        self._correct_attitude(frame)
        return True, None

    def _rejected_fix(self, frame: _Frame, fix: LandmarkFix, stats: LandmarkStats, widen: bool) -> None:
        """Count the rejection, widen the search after a miss, learn the heading of an ambiguous peak."""
        est = self.estimator
        stats.rejected[fix.reason] = stats.rejected.get(fix.reason, 0) + 1
        if (fix.aligned_by == "borders" and math.isfinite(fix.alt_from_borders_m) and self.config.street_height
                and self.config.learn_altitude):
            # Eq. 3 found the landmark street's kerbs: their scale is a height, whatever the correlation said.
            self._street_height(frame, fix.alt_from_borders_m)
        if widen and fix.reason in WIDEN_ON:
            est.widen_search()
        if fix.heading_only:
            # Two places match, one heading does: learn it, gently (no position from it).
            yaw_c = frame.yaw_ahrs_rad + est.yaw_offset_rad
            if abs(wrap_angle_rad(fix.yaw_rad - yaw_c)) < self.config.heading_only_gate_rad:
                self._learn_heading(frame, fix.yaw_rad, self.config.heading_only_gain)
                stats.heading_only += 1
