"""The daemon: camera + navigator + MAVLink, as a core that decides and runners that do I/O.

:class:`DaemonCore` holds every decision (when to send the origin, the estimate, setpoints; when
to take off; what to do at the end) on a clock given by its caller. Two runners drive it:

- :func:`run_daemon` (``streetnavd run``): asyncio on the wall clock; frames are processed in a
  worker thread (the latest frame wins), the link is polled and setpoints resent on the loop;
- ``streetnavd.sim.closed_loop`` (``streetnavd sim``): lockstep with the in-process fake autopilot on a
  simulated clock, faster than real time and deterministic.

Failure behaviour (README "Failure behaviour"; keys in the config's ``safety`` section):

- *pilot takeover*: setpoints go out only while the autopilot is in GUIDED and armed. ArduPilot
  heartbeats at once on a mode change, so the next tick after a switch sends nothing more; with
  ``resume_on_guided`` the daemon flies on when GUIDED returns, without it it stays silent until
  the vehicle is disarmed (or :meth:`DaemonCore.resume` is called). Automatic take-off never
  switches an armed vehicle back to GUIDED.
- *link loss* (no autopilot heartbeat for ``heartbeat_timeout_s``): no setpoints; the navigator
  keeps estimating and the estimate keeps going out (a link that fails one way only still
  carries it); the link reconnects by itself (TCP: :class:`~streetnavd.onboard.vehicle_link.VehicleLink`).
  A *reboot* (time_boot_ms goes back) sends the origin and the stream requests again.
- *camera failure* (no frame for ``camera_timeout_s``; a black, saturated, wrong-sized or frozen
  frame, see :mod:`streetnavd.onboard.camera.health`): the frame never reaches the navigator and no
  estimate goes out for it; setpoints become a hold (zero velocity, the last yaw); after
  ``camera_fail_timeout_s`` the daemon asks the autopilot for ``camera_fail_action`` (LOITER, LAND
  or RTL). When ``camera_recover_frames`` good frames in a row arrive it navigates again (a mode
  it changed itself stays as it is: returning to GUIDED is the pilot's decision).
- *restart in flight* (armed and above ``airborne_alt_m`` when the autopilot is first heard):
  the position is unknown, so nothing goes out (phase ``airborne_start``) until a disarm.
- *stale telemetry* (no ATTITUDE for ``attitude_max_age_s`` before a frame's exposure, or no
  height for ``altitude_max_age_s``): VO alone runs on the frame (no fix, no waypoint) and
  nothing is sent for it; the stream requests are repeated every ``stream_retry_s`` while no
  ATTITUDE comes.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from streetnavd.core.geometry import CameraModel, body_rates_from_euler_rates, wrap_angle_rad
from streetnavd.core.guidance import Setpoint
from streetnavd.core.mission import Mission
from streetnavd.core.navigator import NavResult, start_heading_offset_rad
from streetnavd.core.time_offset import TimeOffsetEstimator
from streetnavd.log import get_logger
from streetnavd.mavlink.constants import CopterMode
from streetnavd.onboard.camera.health import FrameHealth, FrameHealthConfig, FrameVerdict
from streetnavd.onboard.camera.sources import Frame
from streetnavd.onboard.estimate_delay import EstimateDelayCheck
from streetnavd.onboard.hold_target import position_target_ned
from streetnavd.onboard.reanchor import ReanchorCheck
from streetnavd.onboard.tilt_coupling import TiltCouplingConfig, tilt_coupled_floor_m
from streetnavd.onboard.yaw_source import YAW_EXTERNAL, YawSourceCheck

log = get_logger("streetnavd.onboard.daemon")

#: A fixed camera latency this far (ms) from the one the images show is worth a warning.
LATENCY_MISMATCH_MS = 15.0
#: The autopilot's heading this far (deg) from the one the streets and fixes measure, for this long
#: (s) in the mission, is worth a warning: its EKF turns every acceleration by that much, so the
#: vehicle circles its targets (ArduCopter's "toilet bowl") and its tilt estimate goes off by about
#: acceleration x error / g (sim --compass-bias-deg 15: 1.5-4 m on the ground at 100 m, paths up to 4.8 x
#: the route), which no image removes. Up to 10 deg came on the default seeds (the fake AHRS's
#: compass error), flown without circling; over 12 deg is worth knowing.
HEADING_MISMATCH_DEG = 12.0
HEADING_MISMATCH_S = 3.0

PHASE_WAIT_LINK = "wait_link"
PHASE_READY = "ready"  # link up, estimate streaming, waiting for the pilot or auto take-off
PHASE_TAKEOFF = "takeoff"
PHASE_MISSION = "mission"
PHASE_COMPLETE = "complete"
#: The daemon came up with the vehicle already in the air (a restart in flight): it does not know
#: where the vehicle is, so it sends no estimate and no setpoint until the vehicle is disarmed.
PHASE_AIRBORNE_START = "airborne_start"


@dataclass(frozen=True)
class CoreSettings:
    setpoint_rate_hz: float = 15.0
    heartbeat_timeout_s: float = 3.0
    auto_takeoff: bool = False
    takeoff_alt_m: float = 100.0
    on_complete: str = "hover"
    #: The navigator starts (VO needs the camera well above the ground) above this height.
    nav_start_alt_fraction: float = 0.95
    #: ... but the navigator (VO only, no guidance) already runs from this height of the climb:
    #: the wind's drift during the climb is then measured, not found at the first landmark.
    vo_start_alt_m: float = 20.0
    origin_resend_s: float = 1.0
    static_estimate_hz: float = 20.0
    command_retry_s: float = 1.5
    #: After a pilot takeover, fly on when GUIDED returns (False: only after a disarm or resume()).
    resume_on_guided: bool = True
    #: No camera frame for this long (while navigating) is a camera failure.
    camera_timeout_s: float = 0.5
    #: A camera failure this long (holding meanwhile) triggers ``camera_fail_action``.
    camera_fail_timeout_s: float = 5.0
    camera_fail_action: str = "loiter"  # loiter | land | rtl
    camera_recover_frames: int = 3
    frame_health: FrameHealthConfig = field(default_factory=FrameHealthConfig)
    #: Exposure to stamp of a frame (s): the configured value, or the start of the measured one.
    camera_latency_s: float = 0.0
    #: While a hold goes out as a position target (streetnavd.onboard.hold_target), the least
    #: position error the EKF is told (None: mavlink.estimate_error_floor_m).
    hold_error_floor_m: float | None = None
    #: The floor raised to what the estimate's share in the EKF's own tilt error is worth
    #: (streetnavd.onboard.tilt_coupling): height x tilt error x sqrt(correlation time x rate).
    tilt_coupling: TiltCouplingConfig = field(default_factory=TiltCouplingConfig)
    #: Measure the latency from the images (streetnavd.core.time_offset) and use it once trusted.
    estimate_camera_latency: bool = True
    #: The navigator waits for that (when it would start: climbing past vo_start_alt_m, or the
    #: mission) at most this long, then starts with the configured latency and a warning.
    camera_latency_wait_s: float = 10.0
    #: A frame is navigated only on telemetry this fresh: the newest ATTITUDE sample at most
    #: ``attitude_max_age_s`` before the exposure, the height at most ``altitude_max_age_s``
    #: before the frame (a link that fails in the receive direction must not freeze them).
    attitude_max_age_s: float = 0.5
    altitude_max_age_s: float = 1.5
    #: No ATTITUDE this long after the stream requests: they are sent again.
    stream_retry_s: float = 3.0
    #: Armed and this high when the daemon first hears the autopilot: a start in flight.
    airborne_alt_m: float = 2.0
    #: Off the ground above this height (m): the static estimate's covariance then grows by
    #: ``climb_drift_m_s`` per second (the drift nothing measures before VO starts).
    liftoff_alt_m: float = 0.5
    climb_drift_m_s: float = 0.5
    #: Where the autopilot's heading comes from (streetnavd.onboard.yaw_source): auto (read EK3_SRC1_YAW /
    #: EKF2_EV_CTRL), compass, or external (it is ours: our heading never reads its yaw).
    yaw_source: str = "auto"


def safety_settings(safety: Any) -> dict[str, Any]:
    """CoreSettings fields from the config's ``safety`` section (a :class:`~streetnavd.config.SafetyConfig`)."""
    return {
        "resume_on_guided": safety.resume_on_guided,
        "camera_timeout_s": safety.camera_timeout_s,
        "camera_fail_timeout_s": safety.camera_fail_timeout_s,
        "camera_fail_action": safety.camera_fail_action,
        "camera_recover_frames": safety.camera_recover_frames,
        "frame_health": FrameHealthConfig(frozen_frames=safety.frozen_frames, frozen_mad_dn=safety.frozen_mad_dn,
                                          black_level_dn=safety.black_level_dn,
                                          saturated_level_dn=safety.saturated_level_dn),
    }


@dataclass
class CoreCounters:
    frames: int = 0
    frames_without_telemetry: int = 0
    frames_stale_telemetry: int = 0  # attitude or height too old for the frame (see CoreSettings)
    frames_waiting_for_camera_timing: int = 0  # the navigator waited for the camera's latency
    frames_out_of_order: int = 0  # exposure time not after the last one's (the latency jumped)
    estimates_sent: int = 0
    setpoints_sent: int = 0
    setpoints_withheld: int = 0  # a setpoint was due but the autopilot was not GUIDED+armed
    link_losses: int = 0
    reboots_seen: int = 0
    origin_sent: int = 0
    takeovers: int = 0  # the autopilot left GUIDED while we flew, not at our request
    setpoints_hold: int = 0  # zero-velocity setpoints sent because the camera failed
    position_holds_sent: int = 0  # of setpoints_sent, holds over a point sent as a position target
    frames_refused: int = 0  # frames the health check kept from the navigator
    estimates_withheld: int = 0  # navigator results not sent (camera failed or recovering)
    camera_failures: int = 0
    camera_recoveries: int = 0
    camera_fail_actions: int = 0
    extra: dict[str, int] = field(default_factory=dict)


class DaemonCore:
    """Decisions of the daemon; call :meth:`tick` often (>= 20 Hz) and :meth:`on_frame` per frame."""

    def __init__(self, mission: Mission, navigator: Any, link: Any, settings: CoreSettings,
                 flight_log: Any = None):
        self.mission = mission
        self.navigator = navigator
        self.link = link
        self.s = settings
        self.flight_log = flight_log
        self.phase = PHASE_WAIT_LINK
        self.counters = CoreCounters()
        self.last_result: NavResult | None = None
        #: (roll, pitch, yaw, alt_m) given to the navigator for the last frame: what a recording keeps.
        self.last_inputs: tuple[float, float, float, float] | None = None
        #: The body rates given with them (a rolling shutter), else None.
        self.last_body_rates: tuple[float, float, float] | None = None
        self._setpoint: Setpoint | None = None
        self._setpoint_estimate: tuple[float, float, float] | None = None  # (north, east, t_s) it came with
        self._holding_by_position = False  # the last setpoint sent was a position target
        self._estimate_interval_s: float | None = None  # between estimates sent (smoothed)
        self._last_estimate_t_s: float | None = None
        self._reanchors = 0  # NavResult.reanchors last seen
        #: The tilt-coupled floor (m) of the last estimate sent (streetnavd.onboard.tilt_coupling).
        self.last_tilt_floor_m = 0.0
        self._last_setpoint_s: float | None = None
        self._origin_sent_s: float | None = None
        self._streams_requested = False
        self._streams_requested_s = -math.inf
        self._stale_logged = False
        self._result_stale = False  # the last processed frame's telemetry was stale
        self._connected = False
        self._reboots_seen = 0
        self._last_cmd_s: float = -math.inf
        self._complete_action_done = False
        self._nav_started = False
        self._last_static_s: float | None = None
        self._liftoff_s: float | None = None  # when the climb left liftoff_alt_m (static estimates)
        #: The navigator's position variance when it started in the climb (m^2 per axis), or None.
        self.start_variance_m2: float | None = None
        #: (t, roll, pitch, yaw, alt) AHRS/baro samples while sitting at the start (heading calibration).
        self.ground_samples: list[tuple[float, float, float, float, float]] = []
        cam = getattr(navigator, "camera", None)
        self.health = FrameHealth(getattr(cam, "width_px", None), getattr(cam, "height_px", None),
                                  settings.frame_health)
        self._verdict: FrameVerdict | None = None  # of the frame process_frame just checked
        #: The camera's latency, measured from the images. Used with ``estimate_camera_latency``;
        #: without it the configured latency is used and only checked against the measurement.
        self.camera_timing = (TimeOffsetEstimator(cam, initial_latency_s=settings.camera_latency_s)
                              if isinstance(cam, CameraModel) else None)
        self._latency_from_images = settings.estimate_camera_latency and self.camera_timing is not None
        #: The measured latency disagreed with the fixed one (ms: configured, measured), once.
        self.latency_mismatch: dict | None = None
        #: The autopilot's heading disagreed with the measured one in flight (HEADING_MISMATCH_DEG), once.
        self.heading_mismatch: dict | None = None
        self._heading_off_since_s: float | None = None
        self._timing_wait_since_s: float | None = None
        self._last_nav_exposure_s: float | None = None  # of the last frame given to the navigator
        self.delay_check = EstimateDelayCheck()
        est_cfg = getattr(getattr(navigator, "config", None), "estimator", None)
        self.reanchor = ReanchorCheck(wanted=getattr(est_cfg, "reanchor_jump_m", 0.0) > 0.0)
        self.yaw_source = YawSourceCheck(settings.yaw_source, mission.start_yaw_known)
        self._yaw_source_applied = False
        self._processing_ms = 0.0  # a running mean of the frame processing time
        self._last_frame_s: float | None = None
        #: Why the camera is failing now (a health verdict or "no_frames"), or None.
        self.camera_fault: str | None = None
        self._camera_bad_since_s: float | None = None
        self._good_run = 0
        self._camera_action_done = False
        self._camera_action_mode: CopterMode | None = None
        self._camera_cmd_s = -math.inf
        self._was_guided = False
        #: True after a takeover when ``resume_on_guided`` is off: no setpoints until disarm/resume().
        self.held_off = False

    # ---- the loop -------------------------------------------------------------------------------

    def tick(self, now_s: float) -> None:
        link = self.link
        link.poll(now_s)
        if link.heartbeat_due(now_s):
            link.send_heartbeat(now_s)
        connected = link.connected(now_s, self.s.heartbeat_timeout_s)
        if connected != self._connected:
            if connected:
                log.info("autopilot_link_up", mode=link.state.mode_name, armed=link.state.armed)
            else:
                self.counters.link_losses += 1
                log.warning("autopilot_link_lost", timeout_s=self.s.heartbeat_timeout_s)
            self._connected = connected
        self._check_camera(now_s)
        if not connected:
            return
        self._watch_takeover()
        if link.state.reboots != self._reboots_seen:  # autopilot rebooted: origin and streams again
            self._reboots_seen = link.state.reboots
            self.counters.reboots_seen += 1
            self._origin_sent_s = None
            self._streams_requested = False
            log.warning("autopilot_rebooted")
        self._request_streams(now_s)
        self._maybe_send_origin(now_s)
        self._check_estimate_delay(now_s)
        self._check_yaw_source(now_s)
        self._check_reanchor(now_s)
        if self.phase == PHASE_WAIT_LINK and not (link.state.armed and link.state.alt_m is None):
            # (armed: the height tells a restart in flight from a start on the ground; wait for it)
            self.phase = PHASE_AIRBORNE_START if self._airborne_at_start() else PHASE_READY
        if self.phase == PHASE_AIRBORNE_START:
            self._wait_for_landing()
            return
        self._fly(now_s)
        if not self._nav_started:
            self._observe_ground_heading(now_s)
            self._send_static_estimate(now_s)
        self._resend_setpoint(now_s)

    def _request_streams(self, now_s: float) -> None:
        """The telemetry streams, once per link-up or reboot; again while no ATTITUDE comes."""
        newest = getattr(self.link, "attitude_newest_s", lambda: None)()
        retry = (self._streams_requested and now_s - self._streams_requested_s >= self.s.stream_retry_s
                 and (newest is None or now_s - newest >= self.s.stream_retry_s))
        if not self._streams_requested or retry:
            if retry:
                self.counters.extra["stream_requests_repeated"] = self.counters.extra.get(
                    "stream_requests_repeated", 0) + 1
            self.link.request_streams()
            self._streams_requested = True
            self._streams_requested_s = now_s

    def _airborne_at_start(self) -> bool:
        """Is the vehicle flying the first time we hear it (the daemon restarted in flight)?

        Then the position is unknown: the start point would be a wrong estimate, possibly
        hundreds of metres off, fused with confidence. Nothing goes out until it is disarmed.
        """
        st = self.link.state
        if not st.armed or st.alt_m is None or st.alt_m < self.s.airborne_alt_m:
            return False
        log.error("started_in_flight", alt_m=round(st.alt_m, 1), mode=st.mode_name,
                  action="no estimate and no setpoint until the vehicle is disarmed; the pilot has it")
        return True

    def _wait_for_landing(self) -> None:
        if not self.link.state.armed:
            self.phase = PHASE_READY  # landed and disarmed: a flight from the start point may begin
            self.position_restarted("airborne_start_cleared")

    def position_restarted(self, reason: str) -> None:
        """The estimate starts again somewhere else (MAVLINK.md: a real discontinuity): the
        estimate's reset_counter goes up, so the EKF re-anchors instead of fusing a jump."""
        if hasattr(self.link, "reset_counter"):
            self.link.reset_counter = (self.link.reset_counter + 1) % 256
        log.info("position_restarted", reason=reason, reset_counter=getattr(self.link, "reset_counter", None))

    def _watch_takeover(self) -> None:
        st = self.link.state
        guided = st.guided and st.armed
        if not st.armed and self.held_off:
            self.held_off = False  # a new flight: the pilot landed and disarmed
            log.info("takeover_cleared", reason="disarmed")
        if self._was_guided and not guided and st.armed and self.phase in (PHASE_MISSION, PHASE_COMPLETE):
            ours = self._camera_action_mode is not None and st.custom_mode == self._camera_action_mode
            if not ours:
                self.counters.takeovers += 1
                if not self.s.resume_on_guided:
                    self.held_off = True
                log.warning("pilot_takeover", mode=st.mode_name, resume_on_guided=self.s.resume_on_guided)
        elif not self._was_guided and guided and self.phase in (PHASE_MISSION, PHASE_COMPLETE):
            log.info("guided_again", resuming=not self.held_off)
        if guided and not self._was_guided:
            self._camera_action_mode = None  # back in GUIDED: the mode we set for a camera failure is over
        self._was_guided = guided

    def resume(self) -> None:
        """Fly on after a takeover when ``resume_on_guided`` is off (e.g. from the control socket)."""
        self.held_off = False

    # ---- camera failure -------------------------------------------------------------------------

    def _camera_watched(self) -> bool:
        # From the navigator's start on (in the climb too): its frames are the estimate.
        return self._nav_started

    def _set_camera_fault(self, reason: str, now_s: float) -> None:
        self._good_run = 0
        if self.camera_fault is None:
            self.counters.camera_failures += 1
            self._camera_bad_since_s = now_s
            self._camera_action_done = False
            log.warning("camera_failed", reason=reason, hold=True, action=self.s.camera_fail_action,
                        action_after_s=self.s.camera_fail_timeout_s)
        elif reason != self.camera_fault:
            log.warning("camera_failure_changed", reason=reason, was=self.camera_fault)
        self.camera_fault = reason

    def _on_frame_checked(self, verdict: FrameVerdict | None, now_s: float) -> None:
        if not self._camera_watched():
            return
        self._last_frame_s = now_s
        if verdict is None:
            return
        if not verdict.usable:
            self.counters.frames_refused += 1
            self.counters.extra[f"frames_{verdict.status}"] = self.counters.extra.get(f"frames_{verdict.status}", 0) + 1
        if verdict.failure:
            self._set_camera_fault(verdict.status, now_s)
        elif not verdict.usable:
            self._good_run = 0  # a repeat: refused, not yet a failure
        else:
            self._good_run += 1
            if self.camera_fault is not None and self._good_run >= self.s.camera_recover_frames:
                log.info("camera_recovered", was=self.camera_fault,
                         failed_s=round(now_s - (self._camera_bad_since_s or now_s), 3),
                         action_taken=self._camera_action_done)
                self.counters.camera_recoveries += 1
                self.camera_fault = None
                self._camera_bad_since_s = None

    def _check_camera(self, now_s: float) -> None:
        if not self._camera_watched():
            return
        if self._last_frame_s is None:
            self._last_frame_s = now_s
        if now_s - self._last_frame_s > self.s.camera_timeout_s and self.camera_fault != "no_frames":
            self._set_camera_fault("no_frames", now_s)
        if self.camera_fault is None or self._camera_action_done or not self._connected:
            return
        assert self._camera_bad_since_s is not None
        if now_s - self._camera_bad_since_s < self.s.camera_fail_timeout_s:
            return
        target = {"loiter": CopterMode.LOITER, "land": CopterMode.LAND, "rtl": CopterMode.RTL}[
            self.s.camera_fail_action]
        st = self.link.state
        if st.custom_mode == target or not st.armed:
            self._camera_action_done = True
            log.warning("camera_fail_action_done", mode=target.name)
            return
        if not st.guided:
            self._camera_action_done = True  # the pilot has it already: not ours to change
            log.warning("camera_fail_action_skipped", mode=st.mode_name)
            return
        if now_s - self._camera_cmd_s >= self.s.command_retry_s:
            self._camera_cmd_s = now_s
            self._camera_action_mode = target
            self.link.set_mode(target)
            self.counters.camera_fail_actions += 1
            log.warning("camera_fail_action", mode=target.name, failed_s=round(now_s - self._camera_bad_since_s, 3))

    # ---- origin, take-off -----------------------------------------------------------------------

    def _maybe_send_origin(self, now_s: float) -> None:
        origin = self.mission.origin
        if origin is None or self.link.state.origin_acknowledged:
            return
        if self._origin_sent_s is None or now_s - self._origin_sent_s >= self.s.origin_resend_s:
            self.link.send_origin(origin.lat_deg, origin.lon_deg, origin.alt_m, int(now_s * 1e6))
            self._origin_sent_s = now_s
            self.counters.origin_sent += 1

    def _fly(self, now_s: float) -> None:
        st = self.link.state
        alt = st.alt_m if st.alt_m is not None else 0.0
        if self.phase == PHASE_READY:
            if st.armed and st.guided and alt >= self.s.nav_start_alt_fraction * self.s.takeoff_alt_m:
                if not self._heading_settled():
                    return  # refused (logged): the pilot has it
                self.phase = PHASE_MISSION  # the pilot took off and handed over in GUIDED
                log.info("mission_start", alt_m=alt)
            elif (self.s.auto_takeoff and self._estimate_streaming() and not (st.armed and not st.guided)
                  and self.yaw_source.decided and self.yaw_source.refused is None):
                # (armed in another mode: a pilot flies it; never switch it to GUIDED from here)
                self._auto_takeoff_step(now_s)
        elif self.phase == PHASE_TAKEOFF:
            if alt >= self.s.nav_start_alt_fraction * self.s.takeoff_alt_m:
                self.phase = PHASE_MISSION
                log.info("mission_start", alt_m=alt)
            elif not (st.guided and st.armed):
                self.phase = PHASE_READY  # disarmed or taken over during the climb: start again
            elif alt < 0.5 and now_s - self._last_cmd_s >= 2 * self.s.command_retry_s:
                self._last_cmd_s = now_s  # still on the ground: the take-off command was lost
                self.link.takeoff(self.s.takeoff_alt_m)
        elif self.phase == PHASE_MISSION and self.navigator.complete:
            self.phase = PHASE_COMPLETE
            log.info("mission_complete", on_complete=self.s.on_complete)
        if self.phase == PHASE_COMPLETE and self.s.on_complete == "land" and not self._complete_action_done:
            if st.custom_mode == CopterMode.LAND or not st.armed:
                self._complete_action_done = True
                log.info("landing", mode=st.mode_name, armed=st.armed)
            elif not st.guided:
                self._complete_action_done = True  # the pilot has it: not ours to change
                log.warning("landing_skipped", mode=st.mode_name)
            elif now_s - self._last_cmd_s >= self.s.command_retry_s:
                self._last_cmd_s = now_s  # again until the heartbeat says LAND (a command can be lost)
                self.link.set_mode(CopterMode.LAND)

    def _observe_ground_heading(self, now_s: float) -> None:
        """Average the AHRS heading while the vehicle sits at the start, before take-off."""
        st = self.link.state
        if st.armed or st.alt_m is None or abs(st.alt_m) > 1.0:
            return
        att = self.link.attitude_at(now_s)
        if att is not None:
            self.ground_samples.append((now_s, att.roll_rad, att.pitch_rad, att.yaw_rad, st.alt_m))
            del self.ground_samples[:-400]  # the last 20 s at the start are enough

    def _start_uncertainty(self, t_s: float, alt_m: float) -> None:
        """The navigator starts as uncertain as the static estimate it takes over from: the climb's
        drift before it (e.g. seed 3: 4.8 m by 34 m up, where a 0.5 m start sigma kept the take-off
        template's search window at 2 m and no fix came)."""
        start = getattr(self.navigator, "start_uncertainty", None)
        if start is not None and self._liftoff_s is not None:
            self.start_variance_m2 = self._static_variance_m2(t_s, alt_m)
            start(self.start_variance_m2)

    def _calibrate_heading(self) -> None:
        """A mission that gives the start heading calibrates the AHRS heading offset (see Mission)."""
        calibrate = getattr(self.navigator, "calibrate_heading", None)
        if calibrate is None:
            return
        offset = calibrate([s[3] for s in self.ground_samples])
        if offset is not None:
            log.info("heading_calibrated", ahrs_offset_deg=round(math.degrees(offset), 2),
                     samples=len(self.ground_samples))

    def _estimate_streaming(self) -> bool:
        return self.counters.estimates_sent >= 10

    def _auto_takeoff_step(self, now_s: float) -> None:
        """GUIDED, arm, take off: one command per retry period until the state says it took."""
        if now_s - self._last_cmd_s < self.s.command_retry_s:
            return
        st = self.link.state
        self._last_cmd_s = now_s
        if not st.guided:
            self.link.set_mode(CopterMode.GUIDED)
        elif not st.armed:
            self.link.arm(True)
        else:
            self.link.takeoff(self.s.takeoff_alt_m)
            self.phase = PHASE_TAKEOFF

    def _hold_target(self, sp: Setpoint) -> tuple[float, float, float] | None:
        """A hold over a point as a position target in the autopilot's frame (onboard.hold_target),
        or None: then the velocity command goes (no point, or no fresh EKF position). A camera
        failure has already made ``sp`` a plain stop."""
        if sp.hold_at is None or self._setpoint_estimate is None:
            return None
        st = self.link.state
        return position_target_ned(sp.hold_at, *self._setpoint_estimate, st.ekf_position, st.alt_m)

    def _resend_setpoint(self, now_s: float) -> None:
        if self._setpoint is None or self.phase not in (PHASE_MISSION, PHASE_COMPLETE):
            return
        period = 1.0 / self.s.setpoint_rate_hz
        if self._last_setpoint_s is not None and now_s < self._last_setpoint_s + period - 1e-6:
            return
        st = self.link.state
        if not (st.guided and st.armed) or self.held_off:
            self.counters.setpoints_withheld += 1
            self._last_setpoint_s = now_s
            return
        if self.phase == PHASE_COMPLETE and self.s.on_complete == "land":
            return
        sp = self._setpoint
        if self.camera_fault is not None:
            sp = Setpoint.hold(sp.yaw_rad)  # no picture: stop where we are, keep the heading
            self.counters.setpoints_hold += 1
        target = self._hold_target(sp)
        if target is not None:
            self.link.send_position_target(*target, sp.yaw_rad, int(now_s * 1000))
            self.counters.position_holds_sent += 1
        else:
            self.link.send_setpoint(sp, int(now_s * 1000))
        self._holding_by_position = target is not None
        self.counters.setpoints_sent += 1
        # Keep the average rate when ticks do not divide the period; restart after a gap.
        last = self._last_setpoint_s
        on_schedule = last is not None and now_s - (last + period) < period
        self._last_setpoint_s = last + period if on_schedule else now_s

    # ---- frames ---------------------------------------------------------------------------------

    def process_frame(self, frame: Frame) -> NavResult | None:
        """Run the navigator on a frame (pure computation; the asyncio runner calls it in a thread).

        The frame was exposed ``camera latency`` before its stamp: the attitude, the navigator's
        time and the estimate sent all refer to that instant (:meth:`exposure_time_s`).
        """
        # Checked on every frame: the latency measurement must not see a frozen or blank frame
        # (no shift, a confident "no rotation") either.
        verdict = self.health.check(frame.image)
        if verdict.usable:
            self._measure_camera_latency(frame)
        t_exp = self.exposure_time_s(frame)
        att = self.link.attitude_at(t_exp)
        alt = self.link.state.alt_m
        if att is None or alt is None:
            self.counters.frames_without_telemetry += 1
            return None
        stale = self._telemetry_stale(frame.t_s, t_exp)
        if stale:
            self.counters.frames_stale_telemetry += 1
        self._result_stale = stale
        flying_mission = self.phase in (PHASE_MISSION, PHASE_COMPLETE)
        if not self._nav_started:
            if stale:
                return None  # never start on old attitude or height
            climbing = (self.phase in (PHASE_READY, PHASE_TAKEOFF) and self.link.state.armed
                        and alt >= self.s.vo_start_alt_m)
            if not (flying_mission or climbing):
                return None
            # Also in the climb, although every second it waits is drift nothing measures (seed 3:
            # 4.8 m by the time the latency was trusted, 14 m above vo_start_alt_m): started at once,
            # VO at 20-35 m on attitudes a latency off under 7 deg of vibration ran away on seed 5
            # (21 m by the end of the climb, rms 12.8 m; seeds 2-4 gained 2-3 m of max error).
            if not self._camera_timing_ready(frame.t_s):
                self.counters.frames_waiting_for_camera_timing += 1
                return None
            if not self._heading_settled():
                return None  # refused: never navigate on a heading that would run away
            self._nav_started = True
            self._calibrate_heading()
            self._start_uncertainty(t_exp, alt)
        self._verdict = verdict
        if not verdict.usable:
            return None  # never navigate on a broken or repeated frame
        if self._last_nav_exposure_s is not None and t_exp <= self._last_nav_exposure_s:
            # The measured latency grew by more than a frame interval (it was first trusted
            # after the navigator started): this frame would go back in time. Skip it.
            self.counters.frames_out_of_order += 1
            return None
        self._last_nav_exposure_s = t_exp
        self.last_inputs = (att.roll_rad, att.pitch_rad, att.yaw_rad, alt)
        args = (frame.image, att.roll_rad, att.pitch_rad, att.yaw_rad, alt, t_exp)
        # A rolling shutter (camera.rolling_shutter_ms): VO turns each row's points by the gyros'
        # rates at the exposure (ATTITUDE's rollspeed/pitchspeed/yawspeed, interpolated as the attitude).
        kw = {}
        if getattr(getattr(self.navigator, "camera", None), "readout_s", 0.0) > 0.0:
            kw["body_rates_rad_s"] = body_rates_from_euler_rates(att.roll_rad, att.pitch_rad, att.roll_rate_rad_s,
                                                                 att.pitch_rate_rad_s, att.yaw_rate_rad_s)
        self.last_body_rates = kw.get("body_rates_rad_s")
        # On stale telemetry VO alone goes on (fly=False: no fix, no waypoint): read on a frozen
        # attitude, the camera's rotation comes out as motion, but the increments telescope, so
        # the error is the attitude's change since the freeze and goes when fresh samples come.
        # Such a result is never sent (publish); a fix on it would stay wrong.
        if flying_mission and not stale:
            return self.navigator.step(*args, **kw)
        return self.navigator.step(*args, fly=False, **kw)

    def _telemetry_stale(self, frame_s: float, exposure_s: float) -> bool:
        newest = getattr(self.link, "attitude_newest_s", lambda: None)()
        alt_t = getattr(self.link.state, "alt_t_s", None)
        att_age = exposure_s - newest if newest is not None else 0.0
        alt_age = frame_s - alt_t if alt_t is not None else 0.0
        stale = att_age > self.s.attitude_max_age_s or alt_age > self.s.altitude_max_age_s
        if stale and not self._stale_logged:
            log.warning("telemetry_stale", attitude_age_s=round(att_age, 3), altitude_age_s=round(alt_age, 3),
                        hint="on old attitude or height only VO runs and no estimate is sent; is the link "
                             "receiving?")
        elif not stale and self._stale_logged:
            log.info("telemetry_fresh")
        self._stale_logged = stale
        return stale

    def _measure_camera_latency(self, frame: Frame) -> None:
        timing = self.camera_timing
        if timing is None or self.link.state.alt_m is None:
            return
        was = timing.trusted
        timing.observe(frame.image, frame.t_s, self._smoothed_attitudes)
        if timing.trusted and not was:
            log.info("camera_latency_measured", latency_ms=round(timing.latency_s * 1e3, 1),
                     std_ms=round(timing.std_s * 1e3, 2), configured_ms=round(self.s.camera_latency_s * 1e3, 1),
                     used=self._latency_from_images)
        if timing.trusted and not self._latency_from_images and self.latency_mismatch is None:
            off_ms = (timing.latency_s - self.s.camera_latency_s) * 1e3
            if abs(off_ms) > LATENCY_MISMATCH_MS:
                self.latency_mismatch = {"configured_ms": round(self.s.camera_latency_s * 1e3, 1),
                                         "measured_ms": round(timing.latency_s * 1e3, 1)}
                log.warning("camera_latency_mismatch", **self.latency_mismatch,
                            hint="camera.latency_ms is fixed (estimate_latency: false) but the images say "
                                 "otherwise: every frame gets the attitude of another instant (h x tilt rate x "
                                 "error on the ground); set it, or let the daemon measure it")

    def _check_autopilot_heading(self, autopilot_yaw_rad: float, result: NavResult, now_s: float) -> None:
        """Warn once when the autopilot flies on a heading far from the measured one (a compass
        disturbed in flight): the daemon's own heading is corrected, the autopilot's is not."""
        if self.heading_mismatch is not None or not result.flying or self.phase != PHASE_MISSION:
            return
        off_deg = math.degrees(wrap_angle_rad(autopilot_yaw_rad - result.yaw_rad))
        if abs(off_deg) < HEADING_MISMATCH_DEG:
            self._heading_off_since_s = None
            return
        if self._heading_off_since_s is None:
            self._heading_off_since_s = now_s
        if now_s - self._heading_off_since_s < HEADING_MISMATCH_S:
            return
        self.heading_mismatch = {"autopilot_minus_measured_deg": round(off_deg, 1), "t_s": round(now_s, 2)}
        if self.yaw_source.mode == YAW_EXTERNAL:
            hint = ("the autopilot's EKF does not follow the heading the daemon sends (EK3_SRC1_YAW 6): are the "
                    "estimates' yaw fused (EK3_SRC1_YAW, the EKF's innovations)?")
        else:
            hint = ("the autopilot's heading is this far off the one measured from the streets: its EKF turns every "
                    "acceleration by it (circling, tilt error). Calibrate the compass with the motors running "
                    "(compassmot) or let the EKF take the daemon's heading (EK3_SRC1_YAW 6 with start.yaw_deg)")
        log.warning("autopilot_heading_off", **self.heading_mismatch, yaw_source=self.yaw_source.mode, hint=hint)

    def _check_estimate_delay(self, now_s: float) -> None:
        """Once the latency is known: is the autopilot's EKF told the estimate is that late?"""
        timing = self.camera_timing
        if self._latency_from_images and not timing.trusted:
            return
        latency_s = timing.latency_s if self._latency_from_images else self.s.camera_latency_s
        st = self.link.state
        ask, mismatch = self.delay_check.step(now_s, st.autopilot_type, st.params, latency_s, self._processing_ms)
        if ask is not None:
            self.link.request_param(ask)
        if mismatch is not None:
            log.warning("estimate_delay_mismatch", **mismatch,
                        hint=f"set {mismatch['param']} to {mismatch['recommended_ms']:.0f} (camera latency + "
                             "processing) so that the EKF fuses the estimate at its time")

    def _camera_timing_ready(self, now_s: float) -> bool:
        """May the navigator start? Not on attitudes a latency off: wait (at most
        ``camera_latency_wait_s``) until the measured latency is trusted."""
        timing = self.camera_timing
        if not self._latency_from_images:
            if self._timing_wait_since_s is None:
                self._timing_wait_since_s = now_s
                log.warning("camera_latency_assumed", using_ms=round(self.s.camera_latency_s * 1e3, 1),
                            hint="fixed by camera.latency_ms (not measured); it is checked against the images "
                                 "when they allow (camera_latency_mismatch); `streetnavd calibrate-latency` "
                                 "measures it on the ground")
            return True
        if timing is None or timing.trusted:
            return True
        if self._timing_wait_since_s is None:
            self._timing_wait_since_s = now_s
        if now_s - self._timing_wait_since_s < self.s.camera_latency_wait_s:
            return False
        log.warning("camera_latency_not_measured", waited_s=round(now_s - self._timing_wait_since_s, 1),
                    using_ms=round(timing.latency_s * 1e3, 1), pairs=timing.pairs,
                    hint="too little rotation to measure it from the images (no vibration?): flying on the "
                         "configured camera.latency_ms; it is used from the moment it is measured; "
                         "`streetnavd calibrate-latency` measures it on the ground")
        return True

    def _smoothed_attitudes(self, t_s):
        return self.link.attitudes_at(t_s, smooth=self.camera_timing.config.attitude_smoothing)

    @property
    def latency_from_images(self) -> bool:
        """Is the latency in use the one measured from the images (else the configured one)?"""
        return self._latency_from_images

    @property
    def navigator_running(self) -> bool:
        """Has the navigator started (climbing past ``vo_start_alt_m``, or the mission)?"""
        return self._nav_started

    def exposure_time_s(self, frame: Frame) -> float:
        """When ``frame`` was exposed: its stamp less the measured (or configured) latency."""
        latency = self.camera_timing.latency_s if self._latency_from_images else self.s.camera_latency_s
        return frame.t_s - latency

    def publish(self, frame: Frame, result: NavResult | None, now_s: float, frame_ms: float | None = None,
                truth_ned: tuple[float, float, float] | None = None) -> None:
        """Send what a processed frame produced: the estimate now; the setpoint at the resend rate."""
        self.counters.frames += 1
        if frame_ms is not None:
            self._processing_ms += 0.05 * (frame_ms - self._processing_ms)
        verdict, self._verdict = self._verdict, None
        self._on_frame_checked(verdict, now_s)
        # Sent while the link is lost too (it may be lost one way only), never before it was up.
        if result is None or self.link.state.last_heartbeat_s is None:
            return
        self.last_result = result
        if result.passed_by_orbit:
            log.warning("waypoint_passed_by_orbit", waypoint=result.passed_waypoint, t_s=round(now_s, 2),
                        hint="the vehicle circled it without reaching it and flies on: an autopilot heading "
                             "that is off (autopilot_heading_off) or a landmark that gave no fix")
        if self.camera_fault is not None or self._result_stale:
            # recovering, or computed on stale telemetry: the navigator runs, nothing goes out
            self.counters.estimates_withheld += 1
            if self.flight_log is not None:
                self.flight_log.write(result, frame_ms, truth_ned)
            return
        t_exp = self.exposure_time_s(frame)
        att = self.link.attitude_at(t_exp)
        # The heading is the navigator's (the AHRS's corrected by what the fixes and the kerbs
        # measured), the frame the positions are in: an autopilot that fuses it (EK3_SRC1_YAW=6)
        # learns the true heading; sent back as it came, it would only confirm its own.
        self._check_autopilot_heading(att.yaw_rad, result, now_s)
        vel = getattr(result, "velocity_ne_m_s", None)
        if result.reanchors != self._reanchors:
            self._reanchors = result.reanchors
            self.position_restarted("landmark_reanchor")
        self.link.send_estimate(int(t_exp * 1e6), result.reported_north_m, result.reported_east_m,
                                result.down_m, att.roll_rad, att.pitch_rad, result.yaw_rad, result.cov_ne_m2,
                                velocity_ned_m_s=None if vel is None else (vel[0], vel[1], 0.0),
                                error_floor_m=self.s.hold_error_floor_m if self._holding_by_position else None,
                                tilt_floor_m=self._tilt_floor_m(result, t_exp))
        self.counters.estimates_sent += 1
        self._setpoint = result.setpoint
        self._setpoint_estimate = (result.north_m, result.east_m, result.t_s)
        if self.flight_log is not None:
            self.flight_log.write(result, frame_ms, truth_ned)

    def _tilt_floor_m(self, result: NavResult, t_exp_s: float) -> float:
        """The least error this estimate is sent with for the EKF tilt error it shares with the others
        (streetnavd.onboard.tilt_coupling), at its height and the rate the estimates go at."""
        if self._last_estimate_t_s is not None and t_exp_s > self._last_estimate_t_s:
            # The interval smoothed, not its inverse: two frames a few ms apart must not read as 300 Hz.
            dt = min(t_exp_s - self._last_estimate_t_s, 2.0)
            self._estimate_interval_s = dt if self._estimate_interval_s is None else (
                self._estimate_interval_s + 0.1 * (dt - self._estimate_interval_s))
        self._last_estimate_t_s = t_exp_s
        height = result.height_above_ground_m
        if not math.isfinite(height):
            height = -result.down_m
        rate_hz = 1.0 / self._estimate_interval_s if self._estimate_interval_s else 0.0
        self.last_tilt_floor_m = tilt_coupled_floor_m(height, rate_hz, self.s.tilt_coupling)
        return self.last_tilt_floor_m

    def _send_static_estimate(self, now_s: float) -> None:
        """Before the navigator runs (on the ground, climbing) the position is the known start point.

        ArduPilot needs a position estimate to arm without GPS, and it must keep coming (300 ms
        health), so it streams at ``static_estimate_hz`` from the loop, not from frames.
        """
        if self._last_static_s is not None and now_s - self._last_static_s < 1.0 / self.s.static_estimate_hz:
            return
        att = self.link.attitude_at(now_s)
        alt = self.link.state.alt_m
        if att is None or alt is None:
            return
        m = self.mission
        self.link.send_estimate(int(now_s * 1e6), m.start_north_m, m.start_east_m, -alt, att.roll_rad,
                                att.pitch_rad, self._ground_heading_rad(att.yaw_rad),
                                np.eye(2) * self._static_variance_m2(now_s, alt))
        self.counters.estimates_sent += 1
        self._last_static_s = now_s

    def _static_variance_m2(self, now_s: float, alt_m: float) -> float:
        """How well the start point still says where the vehicle is (m^2, per axis).

        On the ground: 0.25 (0.5 m). Climbing, before VO starts, nothing measures the drift: a
        start point sent as confidently would pin the autopilot's EKF to it while the wind carries
        the vehicle away (the EKF then cancels a velocity it does not see: 3.7 m off by 25 m on the
        fake autopilot's EKF3 stand-in). Growing with the time off the ground, the EKF leans on its
        accelerometers instead, which do see the drift start.
        """
        if alt_m < self.s.liftoff_alt_m:
            self._liftoff_s = None
            return 0.25
        if self._liftoff_s is None:
            self._liftoff_s = now_s
        return 0.25 + (self.s.climb_drift_m_s * (now_s - self._liftoff_s)) ** 2

    def _ground_heading_rad(self, att_yaw_rad: float) -> float:
        """The heading sent while the vehicle sits at the start (streetnavd.onboard.yaw_source).

        External (the autopilot's heading is ours): the attitude's yaw is already the gyro heading
        anchored at the start heading. Not decided yet: the start heading itself when the mission
        gives it (right under either source). Compass: the AHRS's, calibrated to the start heading
        when known. Refused: the autopilot's own yaw as it came (no offset: under an external yaw
        source anything added would be integrated by its EKF, round after round).
        """
        ys = self.yaw_source
        if ys.mode == YAW_EXTERNAL or ys.refused is not None:
            return att_yaw_rad
        if ys.mode is None and self.mission.start_yaw_known:
            return self.mission.start_yaw_rad
        offset = start_heading_offset_rad(self.mission, [smp[3] for smp in self.ground_samples]) or 0.0
        return math.remainder(att_yaw_rad + offset, math.tau)

    def _check_yaw_source(self, now_s: float) -> None:
        st = self.link.state
        ask = self.yaw_source.step(now_s, st.autopilot_type, st.params)
        if ask is not None:
            self.link.request_param(ask)
        self._apply_yaw_source()

    def _check_reanchor(self, now_s: float) -> None:
        """Does the autopilot re-anchor on reset_counter (streetnavd.onboard.reanchor)? Asked once."""
        rc = self.reanchor
        if rc.decided:
            return
        st = self.link.state
        ask = rc.step(now_s, st.autopilot_type, st.params)
        if ask is not None:
            self.link.request_param(ask)
        if rc.decided:
            est = getattr(self.navigator, "estimator", None)
            if est is not None:
                est.reanchor_enabled = bool(rc.enabled)
            log.info("reanchor", **rc.report(),
                     corrections="sent as a new anchor past the jump" if rc.enabled else "blended")
            if not rc.enabled and rc.basis == "param":
                log.warning("reanchor_unavailable", param=rc.param_value,
                            hint="with VISO_TYPE 1 a large landmark correction resets the EKF's position; "
                                 "under this value it is blended in and the EKF may lean to explain it "
                                 "(docs/deployment.md)")

    def _heading_settled(self) -> bool:
        """The heading mode is needed now (the navigator or the mission starts): decide it if the
        autopilot has not answered yet, apply it; False when refused."""
        self.yaw_source.give_up()
        self._apply_yaw_source()
        return self.yaw_source.refused is None

    def _apply_yaw_source(self) -> None:
        ys = self.yaw_source
        if self._yaw_source_applied or not ys.decided:
            return
        self._yaw_source_applied = True
        if ys.refused is not None:
            log.error("yaw_source_refused", reason=ys.refused, param=ys.param, value=ys.param_value,
                      action="no take-off and no mission")
            return
        if ys.mode == YAW_EXTERNAL:
            use = getattr(self.link, "use_gyro_heading", None)
            if use is not None:
                use(self.mission.start_yaw_rad)
            self.ground_samples.clear()  # AHRS yaws: from now on the samples carry the gyro heading
            if hasattr(self.navigator, "autopilot_heading_is_ours"):
                self.navigator.autopilot_heading_is_ours = True
        log.info("yaw_source", mode=ys.mode, basis=ys.basis, param=ys.param, value=ys.param_value,
                 heading="start heading + gyro + fixes/kerbs/VO" if ys.mode == YAW_EXTERNAL
                 else "AHRS + learnt offset")

    def stop_commanding(self) -> None:
        """Shutdown: one zero-velocity setpoint (if we were flying), then silence."""
        st = self.link.state
        if self._setpoint is not None and st.guided and st.armed and not self.held_off:
            self.link.send_setpoint(Setpoint.hold(self._setpoint.yaw_rad), 0)
        self._setpoint = None

    def status(self) -> str:
        st = self.link.state
        r = self.last_result
        fix = "fix" if r is not None and r.fix_applied else "nofix"
        wp = f"wp {r.waypoint_index}/{len(self.mission.waypoints)}" if r is not None else "wp -"
        alerts = "".join(f" {a}" for a in (f"CAMERA:{self.camera_fault}" if self.camera_fault else "",
                                            "HELD-OFF" if self.held_off else "",
                                            "YAW-SOURCE-REFUSED" if self.yaw_source.refused else "") if a)
        return f"{self.phase} {st.mode_name}{' armed' if st.armed else ''} {wp} {r.mode if r else '-'} {fix}{alerts}"

    def link_counters(self) -> dict[str, int]:
        """The link's counts of bad input (malformed, non-finite, unsigned, handler errors) and reconnects."""
        st = self.link.state
        out = {k: int(getattr(st, k, 0)) for k in ("bad_data", "bad_prefix", "bad_values", "signature_rejections",
                                                   "handler_errors", "foreign_component")}
        out["reconnects"] = int(getattr(self.link, "reconnects", 0))
        return out


# ------------------------------------------------------------------------------------------------
# The wall-clock runner (streetnavd run)


async def run_daemon(core: DaemonCore, source: Any, tick_hz: float = 50.0, stop: asyncio.Event | None = None,
                     on_tick=None) -> None:
    """Drive ``core`` until SIGINT/SIGTERM (or ``stop``); frames in a worker thread, newest wins."""
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    busy = False
    tasks: set[asyncio.Task] = set()

    async def process(frame: Frame) -> None:
        nonlocal busy
        try:
            t0 = time.perf_counter()
            result = await asyncio.to_thread(core.process_frame, frame)
            core.publish(frame, result, time.monotonic(), (time.perf_counter() - t0) * 1e3)
        except Exception:
            log.exception("frame_processing_failed", frame=frame.index)
        finally:
            busy = False

    period = 1.0 / tick_hz
    try:
        while not stop.is_set():
            now = time.monotonic()
            core.tick(now)
            if on_tick is not None:
                on_tick(core, now)
            if not busy:
                try:
                    frame = source.latest()
                except Exception:  # a broken source is a camera failure (no frames), not a crash
                    core.counters.extra["source_errors"] = core.counters.extra.get("source_errors", 0) + 1
                    if core.counters.extra["source_errors"] <= 10:
                        log.exception("camera_source_failed")
                    frame = None
                if frame is not None:
                    busy = True
                    task = asyncio.create_task(process(frame))
                    tasks.add(task)
                    task.add_done_callback(tasks.discard)
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(stop.wait(), timeout=period)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.remove_signal_handler(sig)
        for task in list(tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await asyncio.wait_for(task, timeout=2.0)
        core.stop_commanding()
        log.info("daemon_stopped", **{k: v for k, v in vars(core.counters).items() if k != "extra"},
                 **{f"link_{k}": v for k, v in core.link_counters().items()},
                 **(core.camera_timing.report() if core.camera_timing is not None else {}))


__all__ = ["CoreSettings", "DaemonCore", "run_daemon", "safety_settings"]
