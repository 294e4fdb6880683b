"""Closed-loop simulation (``streetnavd sim``): fake autopilot + simulated camera + the daemon.

Everything runs in lockstep on one simulated clock, faster than real time and deterministic per
seed: the fake autopilot (the same code as ``streetnavd fake-autopilot``) listens on loopback UDP,
the daemon's :class:`~streetnavd.onboard.daemon.DaemonCore` talks to it over that socket exactly as it
would to ArduPilot, and the camera renders the city from the autopilot's *truth*. The daemon
never sees the truth; only the renderer and the evaluator do.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from streetnavd.analysis.evaluation import Evaluator, FrameRecord, fix_ne_of, tilt_offset_ne
from streetnavd.core.estimator import EstimatorConfig
from streetnavd.core.geometry import CameraModel, wrap_angle_rad
from streetnavd.core.navigator import NavConfig, Navigator
from streetnavd.core.tracking_trim import TrimParams
from streetnavd.log import get_logger
from streetnavd.logs.flightlog import FlightLog
from streetnavd.logs.recording import RecordingWriter, TelemetrySample
from streetnavd.onboard.camera.sources import SimCameraSource
from streetnavd.onboard.daemon import PHASE_COMPLETE, CoreSettings, DaemonCore
from streetnavd.onboard.tilt_coupling import TiltCouplingConfig
from streetnavd.onboard.vehicle_link import VehicleLink
from streetnavd.sim.fake_autopilot import FakeAutopilot, FakeAutopilotConfig
from streetnavd.sim.fake_clock import ManualClock
from streetnavd.sim.lens import (
    CalibrationErrorConfig,
    LensDistortionConfig,
    calibration_error_report,
    true_camera,
    with_lens_distortion,
)
from streetnavd.sim.render import Renderer, SensorEffects
from streetnavd.sim.render_ahead import render_ahead
from streetnavd.sim.scenarios import Scenario
from streetnavd.sim.terrain import relief_for, terrain_for
from streetnavd.sim.vehicle_wind import WindConfig

log = get_logger("streetnavd.sim")


#: What the daemon adds to the camera's latency before its estimate goes out (ms): a frame's
#: processing, p50 5-12 ms here (``estimate_delay.processing_ms`` in the report). With
#: ``SimOptions.match_viso_delay`` the autopilot's VISO_DELAY_MS is the latency plus this.
VISO_PROCESSING_MS = 10.0
#: The guidance as flown against real ArduCopter SITL (main ec9dd12, ../shared/data/sitl): a
#: waypoint passed only inside thr2, braking without the response lag, a stiffer hold. For
#: showing what the fake autopilot does with it (``streetnavd sim --legacy-guidance``).
LEGACY_GUIDANCE = {"capture_radius_m": 0.0, "response_lag_s": 0.0, "hold_gain_1_s": 0.6, "hold_deadband_m": 0.0}


@dataclass
class SimOptions:
    seed: int = 0
    camera_size: tuple[int, int] = (300, 300)
    frame_rate_hz: float = 20.0
    use_landmarks: bool = True
    max_time_s: float = 400.0
    tick_s: float = 0.01
    hover_after_s: float = 2.0
    max_hover_s: float = 20.0
    #: > 0: after the mission completes, hover this long (s) and report how well the vehicle holds
    #: over the last waypoint (report key ``hover``: true distance mean and max).
    hover_measure_s: float = 0.0
    realtime: bool = False
    #: Render each frame in a second process while the loop runs on until the frame arrives (its
    #: latency): the same frames and flight, sooner on two cores (streetnavd.sim.render_ahead).
    render_ahead: bool = True
    record_dir: Path | None = None
    log_dir: Path | None = None
    signing_key: bytes | None = None
    #: Fake-autopilot parameters at boot by ArduPilot name (e.g. {"EK3_SRC1_YAW": 6}).
    autopilot_params: Mapping[str, float] = field(default_factory=dict)
    #: Ground relief under the city (streetnavd.sim.terrain): the baro height is not the height
    #: above the ground. False: flat ground.
    terrain: bool = True
    #: A city on hills (``sim --terrain-relief-m``, streetnavd.sim.terrain.relief_for): the ground
    #: reaches this many metres above or below the take-off point, with a few steps. None: the
    #: default gentle relief (2.5 m standard deviation).
    terrain_relief_m: float | None = None
    motion_blur: bool = True
    start_align_sigma_deg: float = 1.5
    #: The fake autopilot refuses to arm this soon after boot, as ArduCopter SITL did (its IMU
    #: consistency checks: 24.2 s in flight f1, FakeAutopilotConfig.arm_after_boot_s); its EKF sits on
    #: the start point meanwhile. 0: armable at once (before session 21).
    arm_after_boot_s: float = 24.2
    #: The fake EKF learns the x/y gyro bias as EKF3 does (EkfConfig.learn_xy_gyro_bias). False: the
    #: stand-in before session 21 (``sim --ekf-without-gyro-bias``), for comparison.
    ekf_learn_gyro_bias: bool = True
    #: The camera renders with a model slightly off the calibrated one the navigator is given
    #: (streetnavd.sim.lens: focal length, principal point). False: the navigator's model is exact.
    calibration_error: bool = True
    #: A distorting lens (streetnavd.sim.lens.LensDistortionConfig, drawn per seed): the navigator is
    #: given its calibration (and undoes it), the renderer draws through the true lens. On by default
    #: (issue 19 item 3), as on every small drone camera; ``sim --no-lens-distortion``: a pinhole.
    lens_distortion: bool = True
    #: A rolling shutter (s from the first row's exposure to the last's; 0: a global shutter): each
    #: row is rendered from the truth at its own time, the frame's exposure is its centre row
    #: (SimCameraSource). Report key ``rolling_shutter_ms``. 20 ms by default (a small drone
    #: camera's readout; ``sim --rolling-shutter-ms 0``: a global shutter).
    rolling_shutter_s: float = 0.020
    #: With a rolling shutter: the navigator is told its readout (CameraModel.readout_s) and VO
    #: models it with the gyro rates. False: the navigator assumes a global shutter (report key
    #: ``rolling_shutter_model``, present with a rolling shutter).
    rolling_shutter_model: bool = True
    #: Motion blur from the camera's turning during the exposure too (SensorEffects.rotation_blur).
    rotation_blur: bool = False
    #: The estimator carries the error the fixes share (EstimatorConfig.model_shared_fix_error).
    shared_fix_error: bool = False
    #: EstimatorConfig.reanchor_jump_m (mavlink.reanchor_jump_m): a fix correction larger than
    #: this goes out as a new anchor (reset_counter), when the autopilot's VISO_TYPE is 1.
    reanchor_jump_m: float = 0.5
    #: Exposure to arrival of a frame (s): frames reach the daemon this late, stamped on arrival,
    #: as from a real capture pipeline (sensor readout, driver and ISP buffers, decoding). None:
    #: drawn per seed from ``camera_latency_range_s``; 0: frames stamped at their exposure.
    camera_latency_s: float | None = None
    camera_latency_range_s: tuple[float, float] = (0.03, 0.12)
    camera_latency_jitter_s: float = 0.003  # plus up to this much (uniform) per frame
    #: The autopilot told the estimate's delay, as docs/deployment.md asks and the daemon's
    #: ``estimate_delay_mismatch`` hint says: VISO_DELAY_MS = the camera's latency + the frame's
    #: processing (``VISO_PROCESSING_MS``). False: ArduPilot's default (10 ms), an unconfigured
    #: autopilot. An explicit ``autopilot_params`` VISO_DELAY_MS wins.
    match_viso_delay: bool = False
    #: The AHRS model's wandering roll/pitch bias (sim/sensors.py). Since issue 16 the roll and
    #: pitch the fake autopilot reports are its EKF's (truth + the filter's own tilt error, fitted
    #: to ArduCopter SITL) and that bias no longer enters them: False changes nothing any more.
    #: Kept so that old commands run; say so where it is used.
    ahrs_tilt_bias: bool = True
    #: A compass error (deg) that appears in flight, after the ground alignment (AhrsErrorConfig.flight_bias_rad).
    compass_bias_deg: float = 0.0
    #: Camera faults (streetnavd.sim.camera_faults) applied to the rendered frames.
    camera_faults: tuple = ()
    #: CoreSettings fields to override (e.g. the safety settings).
    core_overrides: dict = field(default_factory=dict)
    #: The airframe and its controllers (streetnavd.sim.vehicle): "arducopter" (fitted to
    #: ArduCopter SITL's step responses) or "ideal" (the earlier first-order stand-in).
    dynamics: str = "arducopter"
    #: Peak of the airframe's attitude wobble (deg); None: the vehicle model's default (7 deg, as
    #: in the paper's simulation). ArduPilot SITL has none.
    vibration_deg: float | None = None
    #: Wind (2 m/s mean, 0.7 m/s gusts by default). False: still air, as ArduPilot SITL by default.
    wind: bool = True
    #: What carries the estimate (the config's mavlink.estimate): vision_position_estimate or
    #: odometry (with VO's velocity; fused as velocity with EK3_SRC1_VELXY=6).
    estimate_message: str = "vision_position_estimate"
    #: The least position error the fake autopilot's EKF is told (m; None: the daemon's default).
    estimate_error_floor_m: float | None = None
    #: GuidanceParams fields to override (LEGACY_GUIDANCE: the guidance flown on real SITL).
    guidance_overrides: Mapping[str, float] = field(default_factory=dict)
    #: Trim a hold's commands by the autopilot's learnt velocity bias (NavConfig.hold_trim).
    hold_trim: bool = True
    #: A hold over a point: "position" (a position target the autopilot holds) or "velocity"
    #: (NavConfig.hold_by_position; position since session 23).
    hold: str = "position"
    #: While holding by position target, the least position error the EKF is told (None: the floor).
    hold_error_floor_m: float | None = None
    #: The daemon's tilt-coupled error floor (streetnavd.onboard.tilt_coupling; None: its default).
    tilt_error_deg: float | None = None
    tilt_error_correlation_s: float | None = None


@dataclass
class SimResult:
    report: dict
    evaluator: Evaluator
    truth_track: list[tuple[float, float, float]] = field(default_factory=list)  # t, n, e
    mission_complete: bool = False


def keep_freed_memory() -> bool:
    """Have glibc's malloc keep freed memory for reuse in this process (True if it could be told).

    By default glibc hands the top of the heap back to the system as soon as more than a few MB
    are free there, and maps large blocks afresh: the renderer's frame-sized arrays (a few hundred
    KB each, dozens per frame) were then page-faulted in again frame after frame (over 100 000
    minor faults a flight, a second and more of system time). No effect on any result."""
    try:
        import ctypes

        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3
    ok = mallopt(m_mmap_threshold, 32 << 20)  # blocks under 32 MB from the heap (glibc's most)
    return bool(mallopt(m_trim_threshold, 512 << 20)) and bool(ok)  # and hand back only past 512 MB free


def autopilot_params_for(opts: SimOptions, camera_latency_s: float) -> dict[str, float]:
    """The fake autopilot's parameter overrides: ``opts.autopilot_params``, and with
    ``match_viso_delay`` VISO_DELAY_MS = the camera's latency + ``VISO_PROCESSING_MS`` unless given."""
    params = dict(opts.autopilot_params)
    # What docs/deployment.md and deploy/sitl/streetnavd-sitl.parm set: the MAVLink backend, on
    # which a reset_counter change reaches EKF3 (the fake's own default is 3, VOXL: absorbed).
    params.setdefault("VISO_TYPE", 1.0)
    if opts.match_viso_delay:
        params.setdefault("VISO_DELAY_MS", float(round(camera_latency_s * 1e3 + VISO_PROCESSING_MS)))
    return params


def run_simulation(scenario: Scenario, opts: SimOptions, progress=None) -> SimResult:
    t_wall = time.perf_counter()
    cv2.setNumThreads(1)
    keep_freed_memory()
    mission = scenario.mission
    camera = CameraModel.default(*opts.camera_size)  # the calibrated model: what the navigator knows
    if opts.lens_distortion:
        camera = with_lens_distortion(camera, LensDistortionConfig(), np.random.default_rng([opts.seed, 9002]))
    lens = (true_camera(camera, CalibrationErrorConfig(), np.random.default_rng([opts.seed, 9001]))
            if opts.calibration_error else camera)
    if opts.rolling_shutter_s > 0.0 and opts.rolling_shutter_model:
        # The navigator is told the readout, as by a calibrated camera's data sheet (and given the
        # gyro rates with every frame, streetnavd.onboard.daemon).
        camera = dataclasses.replace(camera, readout_s=opts.rolling_shutter_s)
    clock = ManualClock()
    latency_s = opts.camera_latency_s
    if latency_s is None:
        latency_s = float(np.random.default_rng([opts.seed, 9002]).uniform(*opts.camera_latency_range_s))
    params = autopilot_params_for(opts, latency_s)
    # The vehicle is set down facing the mission's start heading, as well as a person can align it.
    align_err_rad = math.radians(float(np.random.default_rng(opts.seed + 7).normal(0.0, opts.start_align_sigma_deg)))
    ap_cfg = FakeAutopilotConfig(
        seed=opts.seed, origin_lat_deg=mission.origin.lat_deg if mission.origin else 56.469,
        origin_lon_deg=mission.origin.lon_deg if mission.origin else 84.948,
        origin_alt_m=mission.origin.alt_m if mission.origin else 120.0,
        start_north_m=mission.start_north_m, start_east_m=mission.start_east_m,
        start_yaw_rad=mission.start_yaw_rad + align_err_rad,
        unix_time_at_start_s=1_700_000_000.0 + opts.seed,
        params=params,
        arm_after_boot_s=opts.arm_after_boot_s,
    )
    if not opts.wind:
        ap_cfg = dataclasses.replace(ap_cfg, wind=WindConfig())
    if not opts.ekf_learn_gyro_bias:
        ap_cfg = dataclasses.replace(ap_cfg, ekf=dataclasses.replace(ap_cfg.ekf, learn_xy_gyro_bias=False))
    vehicle = dataclasses.replace(ap_cfg.vehicle, dynamics=opts.dynamics)
    if opts.vibration_deg is not None:
        vehicle = dataclasses.replace(vehicle, vibration_peak_rad=math.radians(opts.vibration_deg))
    ap_cfg = dataclasses.replace(ap_cfg, vehicle=vehicle)
    if opts.compass_bias_deg:
        ap_cfg = dataclasses.replace(ap_cfg, ahrs=dataclasses.replace(
            ap_cfg.ahrs, flight_bias_rad=math.radians(opts.compass_bias_deg)))
    if not opts.ahrs_tilt_bias:
        ap_cfg = dataclasses.replace(ap_cfg, ahrs=dataclasses.replace(ap_cfg.ahrs, roll_pitch_bias_std_rad=0.0))
    ap = FakeAutopilot(ap_cfg, links=["udpin:127.0.0.1:0"], clock=clock, signing_key=opts.signing_key,
                       require_signing=opts.signing_key is not None)
    port = ap.link_ports()[0]
    link = VehicleLink(f"udpout:127.0.0.1:{port}", system_id=1, component_id=191, estimate=opts.estimate_message,
                       signing_key=opts.signing_key,
                       **({} if opts.estimate_error_floor_m is None else
                          {"estimate_error_floor_m": opts.estimate_error_floor_m}),
                       require_signing=opts.signing_key is not None)
    nav = Navigator(mission, camera, NavConfig(
        use_landmarks=opts.use_landmarks, **({} if opts.hold_trim else {"hold_trim": TrimParams(tau_s=0.0)}),
        hold_by_position=opts.hold == "position",
        estimator=EstimatorConfig(model_shared_fix_error=opts.shared_fix_error,
                                  reanchor_jump_m=opts.reanchor_jump_m)))
    if opts.guidance_overrides:
        nav.guidance = dataclasses.replace(nav.guidance, **opts.guidance_overrides)
    effects = SensorEffects(motion_blur=opts.motion_blur, rotation_blur=opts.rotation_blur)
    terrain = _terrain(scenario, opts)
    renderer = Renderer(scenario.world, lens, effects=effects, seed=opts.seed + 101, terrain=terrain)
    if opts.render_ahead:
        renderer = render_ahead(renderer)

    def truth():
        tr = ap.truth()
        return tr.t_s, tr.pose, tr.velocity_ned_m_s

    sim_cam = cam = SimCameraSource(renderer, truth, fps=opts.frame_rate_hz, latency_s=latency_s,
                                    jitter_s=opts.camera_latency_jitter_s if latency_s > 0 else 0.0, seed=opts.seed,
                                    rolling_shutter_s=opts.rolling_shutter_s)
    if opts.camera_faults:
        from streetnavd.sim.camera_faults import FaultyCameraSource

        cam = FaultyCameraSource(cam, opts.camera_faults, seed=opts.seed)
    flight_log = FlightLog(opts.log_dir / "track.csv") if opts.log_dir is not None else None
    tilt = {k: v for k, v in (("tilt_error_deg", opts.tilt_error_deg),
                              ("tilt_error_correlation_s", opts.tilt_error_correlation_s)) if v is not None}
    settings = CoreSettings(auto_takeoff=True, takeoff_alt_m=mission.altitude_m,
                            on_complete=mission.guidance.on_complete,
                            hold_error_floor_m=opts.hold_error_floor_m,
                            **({"tilt_coupling": TiltCouplingConfig(**tilt)} if tilt else {}), **opts.core_overrides)
    core = DaemonCore(mission, nav, link, settings, flight_log)
    ev = Evaluator([(w.north_m, w.east_m) for w in mission.waypoints if w.landmark is not None],
                   mission.guidance.thr1_m)
    writer = None
    if opts.record_dir is not None:
        writer = RecordingWriter(opts.record_dir, camera, mission)
    result = SimResult(report={}, evaluator=ev)
    passed: list[str] = []
    complete_at: float | None = None
    settled_since: float | None = None
    mission_start_t: float | None = None
    hover_d: list[float] = []  # true distance from the last waypoint while hovering (hover_measure_s)
    hover_est_d: list[float] = []  # ... the estimate's distance (what the hold steers)
    hover_arrived_d: list[float] = []  # ... true distance once the estimate has first been within thr2
    tilt_deg: list[float] = []  # the true tilt at each navigated mission frame's exposure
    tilt_floor_m: list[float] = []  # the tilt-coupled error floor of each mission estimate sent
    n_ticks = round(opts.max_time_s / opts.tick_s)
    try:
        for k in range(n_ticks):
            t = clock.advance(opts.tick_s) if k else clock.now_s()
            ap.advance(opts.tick_s if k else 0.0)
            ap.poll()
            core.tick(t)
            frame = cam.latest()
            if frame is not None:
                t0 = time.perf_counter()
                link.last_estimate_sent = None  # so that a withheld estimate is not counted as this frame's
                r = core.process_frame(frame)
                ms = (time.perf_counter() - t0) * 1e3
                tr = ap.truth()
                # The estimate is of the vehicle when the frame was exposed: truth then.
                exposure = sim_cam.exposure_of(frame)
                pose_exp = exposure[1] if exposure is not None else tr.pose
                core.publish(frame, r, t, ms, (pose_exp.north_m, pose_exp.east_m, pose_exp.down_m))
                if writer is not None and r is not None and writer.n_frames == 0:
                    for sample in core.ground_samples:  # the heading calibration's input, for replay
                        writer.add_telemetry(TelemetrySample(*sample))
                    if core.start_variance_m2 is not None:  # the climb's drift before the first frame
                        writer.set_start_variance(core.start_variance_m2)
                t_exp = core.exposure_time_s(frame)
                if writer is not None and r is not None:
                    # The recording keeps exactly what the navigator was given, so a replay of it
                    # reproduces this flight's estimates (telemetry rows at the frame times, which
                    # are the exposure times the daemon worked out).
                    writer.add_frame(t_exp, frame.image)
                    writer.add_truth(t_exp, pose_exp)
                    writer.add_telemetry(TelemetrySample(t_exp, *core.last_inputs))
                    if core.last_body_rates is not None:
                        writer.add_rates(t_exp, core.last_body_rates)
                if r is not None:
                    if mission_start_t is None and r.flying:
                        mission_start_t = t
                    if r.flying and link.last_estimate_sent is not None:
                        tilt_floor_m.append(core.last_tilt_floor_m)
                    if r.flying:
                        tilt_deg.append(math.degrees(math.acos(min(1.0, math.cos(pose_exp.roll_rad)
                                                                   * math.cos(pose_exp.pitch_rad)))))
                    ev.add(FrameRecord(t_exp, (r.north_m, r.east_m), (pose_exp.north_m, pose_exp.east_m), r.mode,
                                       r.fix_applied, ms, climb=not r.flying,
                                       fix_ne=fix_ne_of(r), tilt_ne=tilt_offset_ne(core.last_inputs, pose_exp),
                                       cov_ne_m2=_cov3(r.cov_ne_m2),
                                       gain_cov_ne_m2=_cov3(r.gain_cov_ne_m2),
                                       sent=link.last_estimate_sent,
                                       **_ground_truth(r, pose_exp, terrain)))
                    result.truth_track.append((t, tr.pose.north_m, tr.pose.east_m))
                    if r.passed_waypoint:
                        passed.append(r.passed_waypoint)
                        log.info("waypoint_passed", waypoint=r.passed_waypoint, t_s=round(t, 2),
                                 true_error_m=round(_dist_to_wp(mission, r.passed_waypoint, tr.pose), 2))
                    if progress is not None:
                        progress(r.waypoint_index, len(mission.waypoints))
            if core.phase == PHASE_COMPLETE:
                # Hover over the last waypoint until the daemon believes it is there (for
                # hover_after_s), at most max_hover_s: then the true distance is measured.
                complete_at = t if complete_at is None else complete_at
                lr = core.last_result
                last_wp = mission.waypoints[-1]
                if opts.hover_measure_s > 0.0:
                    pose = ap.truth().pose
                    hover_d.append(math.hypot(pose.north_m - last_wp.north_m, pose.east_m - last_wp.east_m))
                    if lr is not None:
                        hover_est_d.append(math.hypot(lr.north_m - last_wp.north_m, lr.east_m - last_wp.east_m))
                        if hover_arrived_d or hover_est_d[-1] < mission.guidance.thr2_m:
                            hover_arrived_d.append(hover_d[-1])
                    if t - complete_at >= opts.hover_measure_s:
                        break
                else:
                    there = lr is not None and math.hypot(lr.north_m - last_wp.north_m,
                                                          lr.east_m - last_wp.east_m) < mission.guidance.thr2_m
                    settled_since = (settled_since or t) if there else None
                    if (settled_since is not None and t - settled_since >= opts.hover_after_s) or \
                            t - complete_at >= opts.max_hover_s:
                        break
            if opts.realtime:
                ahead = (t - (time.perf_counter() - t_wall))
                if ahead > 0:
                    time.sleep(ahead)
    finally:
        if writer is not None:
            writer.close()
        if flight_log is not None:
            flight_log.close()
        sim_cam.close()
        link.close()
        ap.close()
    result.mission_complete = nav.complete
    accepted = sum(s.accepted for s in nav.landmark_stats)
    rejected = sum(sum(s.rejected.values()) for s in nav.landmark_stats)
    tr = ap.truth()
    last = mission.waypoints[-1]
    result.report = ev.report(
        mission_complete=nav.complete,
        mission_path_length_m=round(mission.path_length_m, 3),
        landmark_fixes_accepted=accepted,
        landmark_fixes_rejected=rejected,
        sim_wall_s=round(time.perf_counter() - t_wall, 3),
        seed=opts.seed,
        landmarks_used=opts.use_landmarks,
        waypoints_passed=passed,
        final_true_distance_to_last_waypoint_m=round(math.hypot(tr.pose.north_m - last.north_m,
                                                                tr.pose.east_m - last.east_m), 3),
        # The autopilot's own heading at the end against the truth (EK3_SRC1_YAW: compass, or ours).
        autopilot_yaw_error_deg=round(math.degrees(math.remainder(ap.knowledge().yaw_rad - tr.pose.yaw_rad,
                                                                  math.tau)), 3),
        mission_time_s=None if mission_start_t is None or complete_at is None else round(complete_at -
                                                                                         mission_start_t, 3),
        fixes_per_landmark={w.name: s.accepted for w, s in zip(mission.waypoints, nav.landmark_stats, strict=True)},
        rejections={w.name: dict(s.rejected) for w, s in zip(mission.waypoints, nav.landmark_stats, strict=True)},
        vo_failures=dict(nav.vo_failures),
        navigation=nav.health_report(),
        daemon=dict(vars(core.counters)),
        daemon_link=core.link_counters(),
        autopilot={k: v for k, v in ap.counters().items() if v},
        signing=_signing_report(opts.signing_key, link, ap),
        learnt_yaw_offset_deg=round(math.degrees(nav.estimator.yaw_offset_rad), 3),
        learnt_baro_offset_m=round(nav.ground.offset_m, 3),
        ground_height=nav.ground.report(),
        learnt_vo_scale_error=round(nav.estimator.vo_scale_error, 5),
        camera_calibration_error=calibration_error_report(camera, lens),
        lens_distortion=opts.lens_distortion,
        shared_fix_error=opts.shared_fix_error,
        rolling_shutter_ms=round(opts.rolling_shutter_s * 1e3, 3),
        **({"rolling_shutter_model": opts.rolling_shutter_model} if opts.rolling_shutter_s > 0.0 else {}),
        rotation_blur=opts.rotation_blur,
        camera_latency_true_ms=round(latency_s * 1e3, 2),
        viso_delay_ms=float(ap.params.get("VISO_DELAY_MS")),
        estimate_delay=core.delay_check.report(),
        **(core.camera_timing.report() if core.camera_timing is not None else {}),
        hover=None if not hover_d else {"duration_s": opts.hover_measure_s,
                                        "mean_distance_m": round(float(np.mean(hover_d)), 3),
                                        "max_distance_m": round(float(np.max(hover_d)), 3),
                                        # The hold's own share: how far the estimate strayed.
                                        "estimate_max_distance_m": round(float(np.max(hover_est_d)), 3)
                                        if hover_est_d else None,
                                        # After the arrival (the estimate first within thr2): the hold alone.
                                        "arrived_after_s": round((len(hover_d) - len(hover_arrived_d))
                                                                 / max(1, len(hover_d)) * opts.hover_measure_s, 2),
                                        "arrived_max_distance_m": round(float(np.max(hover_arrived_d)), 3)
                                        if hover_arrived_d else None},
        dynamics=opts.dynamics,
        ekf_learn_gyro_bias=opts.ekf_learn_gyro_bias,
        map_gap=scenario.map_gap,
        compass_bias_deg=opts.compass_bias_deg,
        **_terrain_report(scenario, opts, terrain),
        estimate_message=opts.estimate_message,
        estimate_error_floor_m=link.estimate_error_floor_m,
        # The floor raised to the estimates' share in the EKF's tilt error (streetnavd.onboard.tilt_coupling).
        tilt_coupling={"tilt_error_deg": settings.tilt_coupling.tilt_error_deg,
                       "tilt_error_correlation_s": settings.tilt_coupling.tilt_error_correlation_s,
                       "floor_m": None if not tilt_floor_m else {
                           "p50": round(float(np.percentile(tilt_floor_m, 50)), 2),
                           "max": round(float(np.max(tilt_floor_m)), 2)}},
        # The camera's true tilt over the mission's frames: what the navigator was right at.
        tilt_deg=None if not tilt_deg else {"p50": round(float(np.percentile(tilt_deg, 50)), 2),
                                            "p95": round(float(np.percentile(tilt_deg, 95)), 2),
                                            "max": round(float(np.max(tilt_deg)), 2)},
        guidance_overrides=dict(opts.guidance_overrides),
        hold_trim=opts.hold_trim,
        hold=opts.hold,
        hold_error_floor_m=opts.hold_error_floor_m,
        vibration_deg=(round(math.degrees(ap_cfg.vehicle.vibration_peak_rad), 3)),
        wind_m_s=ap_cfg.wind.speed_m_s, gust_std_m_s=ap_cfg.wind.gust_std_m_s,
        camera_latency_source="measured" if core.latency_from_images else "configured",
        camera_latency_mismatch=core.latency_mismatch,
        autopilot_heading_mismatch=core.heading_mismatch,
        yaw_source=core.yaw_source.report(),
        reanchor={**core.reanchor.report(), "jump_m": opts.reanchor_jump_m, "count": nav.estimator.reanchors,
                  "autopilot_resets": ap.counters().get("ext_nav_resets", 0)},
    )
    _focal_share(result.report, ev, camera, lens)
    flown = result.report.get("path_length_m")
    # The path flown over the planned route: loops and orbits show here first.
    result.report["path_ratio"] = round(flown / mission.path_length_m, 3) if flown and mission.path_length_m else None
    return result


def _terrain(scenario: Scenario, opts: SimOptions):
    """The ground under the city: the default gentle relief, a city on hills, or flat (None)."""
    if not opts.terrain:
        return None
    m, seed = scenario.mission, scenario.world.config.seed
    start = (m.start_north_m, m.start_east_m)
    if opts.terrain_relief_m is None:
        return terrain_for(seed, start)
    return relief_for(seed, start, opts.terrain_relief_m, _mission_box(m))


#: The city on hills reaches its relief within this margin (m) of the mission's waypoints.
RELIEF_MARGIN_M = 50.0


def _mission_box(mission) -> tuple[float, float, float, float]:
    """North min/max, east min/max of the start and waypoints, widened by RELIEF_MARGIN_M."""
    n = [mission.start_north_m] + [w.north_m for w in mission.waypoints]
    e = [mission.start_east_m] + [w.east_m for w in mission.waypoints]
    return (min(n) - RELIEF_MARGIN_M, max(n) + RELIEF_MARGIN_M, min(e) - RELIEF_MARGIN_M, max(e) + RELIEF_MARGIN_M)


def _terrain_report(scenario: Scenario, opts: SimOptions, terrain) -> dict:
    """Report keys terrain_relief_m (the ground's largest height above or below the take-off point
    within RELIEF_MARGIN_M of the mission, as built) and terrain (which relief)."""
    if terrain is None:
        return {"terrain_relief_m": 0.0, "terrain": "flat"}
    n0, n1, e0, e1 = _mission_box(scenario.mission)
    nn, ee = np.meshgrid(np.arange(n0, n1 + 1e-9, 10.0), np.arange(e0, e1 + 1e-9, 10.0))
    top = float(np.abs(terrain.height_m(nn, ee)).max())
    return {"terrain_relief_m": round(top, 2), "terrain": "default" if opts.terrain_relief_m is None else "hills"}


def _cov3(cov_m2) -> tuple[float, float, float] | None:
    """A 2x2 covariance as (nn, ne, ee), or None."""
    return None if cov_m2 is None else (float(cov_m2[0, 0]), float(cov_m2[0, 1]), float(cov_m2[1, 1]))


def _focal_share(report: dict, ev: Evaluator, nominal: CameraModel, true: CameraModel) -> None:
    """How much of the fixes' height error is the camera's focal-length error (simulator truth):
    a scale gives f_model * s = the true height * f_model / f_true, whatever the matcher does."""
    fixes = (report.get("height_above_ground") or {}).get("fixes")
    heights = [r.fix_agl_true_m for r in ev.records if r.fix_agl_m is not None and r.fix_agl_true_m is not None]
    if fixes and heights:
        ratio = nominal.fx_px / true.fx_px - 1.0
        fixes["focal_length_share_mean_m"] = round(float(np.mean(heights)) * ratio, 4)


def _ground_truth(r, pose, terrain) -> dict:
    """FrameRecord's truth fields: the height above the ground (the navigator's and the fix's) and
    the heading error."""
    def ground_m(north_m: float, east_m: float) -> float:
        return 0.0 if terrain is None else float(terrain.height_m(north_m, east_m))

    out = {"agl_est_m": r.height_above_ground_m, "agl_true_m": -pose.down_m - ground_m(pose.north_m, pose.east_m),
           "yaw_err_rad": wrap_angle_rad(r.yaw_rad - pose.yaw_rad)}
    d = r.diagnostics
    if r.fix_applied and d.get("fix_alt_from_scale_m") is not None and math.isfinite(d["fix_alt_from_scale_m"]):
        out["fix_agl_m"] = float(d["fix_alt_from_scale_m"])
        out["fix_agl_true_m"] = -pose.down_m - ground_m(*d["fix_landmark_ne"])
    return out


def _dist_to_wp(mission, name: str, pose) -> float:
    wp = next(w for w in mission.waypoints if w.name == name)
    return math.hypot(pose.north_m - wp.north_m, pose.east_m - wp.east_m)


def _signing_report(key: bytes | None, link: VehicleLink, ap: FakeAutopilot) -> dict | None:
    """Signature counters of both ends (None when the run was not signed)."""
    if key is None:
        return None
    sg = link.signing
    return {"daemon_good": sg.goodsig_count, "daemon_bad": sg.badsig_count, "daemon_rejected": sg.reject_count,
            "autopilot_rejected": ap.counters()["link_signature_rejected"],
            "autopilot_good": sum(link_.conn.mav.signing.goodsig_count for link_ in ap.links)}


# ------------------------------------------------------------------------------------------------
# A lockstep bench for daemon tests: the daemon's core and the fake autopilot on one clock


class TextureCamera:
    """A stand-in camera for daemon tests that do not need the city: a random texture with fresh
    sensor noise on every frame (so it is never "frozen"), at ``fps`` on the bench clock, while the
    vehicle is above ``MIN_ALT_M`` (like the simulated camera)."""

    MIN_ALT_M = 2.0

    def __init__(self, bench: DaemonBench, fps: float = 20.0, size: tuple[int, int] = (160, 120), seed: int = 0,
                 noise_dn: float = 2.0):
        self.bench = bench
        self.period_s = 1.0 / fps
        rng = np.random.default_rng(seed)
        w, h = size
        self._texture = cv2.GaussianBlur(rng.uniform(30, 220, (h, w)).astype(np.float32), (0, 0), 2.0)
        self._rng = rng
        self.noise_dn = noise_dn
        self._next_t: float | None = None
        self._index = 0

    def latest(self):
        from streetnavd.onboard.camera.sources import Frame

        t = self.bench.t_s
        if -self.bench.ap.truth().pose.down_m < self.MIN_ALT_M:
            return None
        if self._next_t is not None and t + 1e-9 < self._next_t:
            return None
        self._next_t = t + self.period_s
        noisy = self._texture + self._rng.normal(0.0, self.noise_dn, self._texture.shape).astype(np.float32)
        frame = Frame(np.clip(noisy, 0, 255).astype(np.uint8), t, self._index)
        self._index += 1
        return frame

    def close(self) -> None:
        pass


class DaemonBench:
    """:class:`DaemonCore` + :class:`VehicleLink` and an in-process :class:`FakeAutopilot` on one
    :class:`ManualClock`, over a real loopback socket (``udp`` or ``tcp``), stepped in lockstep as
    :func:`run_simulation` does. ``camera`` is a frame source or ``camera(bench)`` making one.

    Everything the tests assert is measured on the autopilot's side of the socket
    (``ap.setpoint_log``, ``ap.counters()``) or counted by the daemon.
    """

    def __init__(self, mission, navigator, settings: CoreSettings, ap_config: FakeAutopilotConfig | None = None,
                 camera=None, transport: str = "udp", tick_s: float = 0.01, ap_key: bytes | None = None,
                 ap_require_signing: bool = False, daemon_key: bytes | None = None,
                 daemon_require_signing: bool = False, daemon_url: str | None = None):
        self.clock = ManualClock()
        self.tick_s = tick_s
        scheme = {"udp": "udpin", "tcp": "tcpin"}[transport]
        self.ap = FakeAutopilot(ap_config or FakeAutopilotConfig.ideal(), links=[f"{scheme}:127.0.0.1:0"],
                                clock=self.clock, signing_key=ap_key, require_signing=ap_require_signing)
        port = self.ap.link_ports()[0]
        url = daemon_url or (f"udpout:127.0.0.1:{port}" if transport == "udp" else f"tcp:127.0.0.1:{port}")
        self.port = port
        self.link = VehicleLink(url, system_id=1, component_id=191, signing_key=daemon_key,
                                require_signing=daemon_require_signing)
        self.core = DaemonCore(mission, navigator, self.link, settings)
        self.camera = camera(self) if callable(camera) else camera
        self._k = 0
        #: Called as ``hook(bench)`` after every step.
        self.hooks: list = []

    @property
    def t_s(self) -> float:
        return self.clock.now_s()

    def step(self) -> None:
        t = self.clock.advance(self.tick_s) if self._k else self.clock.now_s()
        self.ap.advance(self.tick_s if self._k else 0.0)
        self.ap.poll()
        self.core.tick(t)
        frame = self.camera.latest() if self.camera is not None else None
        if frame is not None:
            r = self.core.process_frame(frame)
            self.core.publish(frame, r, t)
        self._k += 1
        for hook in self.hooks:
            hook(self)

    def run(self, duration_s: float, until=None) -> bool:
        """Step for ``duration_s`` of bench time, or until ``until(bench)`` is true (then True)."""
        for _ in range(round(duration_s / self.tick_s)):
            self.step()
            if until is not None and until(self):
                return True
        return False

    def close(self) -> None:
        self.link.close()
        self.ap.close()

    def __enter__(self) -> DaemonBench:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
