"""``streetnavd replay DIR``: the navigator, open loop, over a recorded flight (FORMATS.md section 3).

The recorded aircraft flew its own path, so no guidance goes anywhere and a waypoint counts as
passed at its closest approach. Writes track.csv (section 4) and, with ``--report``, the report
(section 6; errors only when the recording has truth.csv).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from streetnavd.commands.common import output_file

NAME = "replay"
HELP = "run the navigator over a recorded flight; write track.csv and a report"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", type=Path, help="recorded-flight directory")
    parser.add_argument("--telemetry", type=Path, default=None, help="telemetry CSV or MAVLink .tlog")
    parser.add_argument("--mission", type=Path, default=None, help="mission file (default: DIR/mission.yaml)")
    parser.add_argument("--out", type=output_file, required=True, help="track.csv to write")
    parser.add_argument("--report", type=output_file, default=None, help="JSON report to write")
    parser.add_argument("--no-landmarks", action="store_true", help="VO only (the baseline)")
    parser.add_argument("--camera-latency-ms", default="0", metavar="MS|auto",
                        help="the frames' times are this much after their exposure (0: frames.csv has exposure "
                             "times, as a sim recording does); auto: measure it from the images first, as the "
                             "daemon does (core/time_offset.py)")
    parser.add_argument("--advance", choices=("closest_approach", "thr2"), default="closest_approach",
                        help="how a waypoint is passed: at its closest approach (default: the recorded aircraft "
                             "flew its own path) or by d < thr2 as in the closed loop (to reproduce a sim run)")


def run(args: argparse.Namespace) -> int:
    import cv2

    from streetnavd.core.navigator import NavConfig, Navigator
    from streetnavd.daemon import CoreSettings
    from streetnavd.evaluation import Evaluator, FrameRecord, fix_ne_of
    from streetnavd.flightlog import FlightLog
    from streetnavd.progress import Progress
    from streetnavd.recording import Recording

    cv2.setNumThreads(1)
    latency_arg = str(args.camera_latency_ms).strip().lower()
    if latency_arg != "auto":
        try:
            latency_s = float(latency_arg) / 1000.0
        except ValueError:
            latency_s = math.nan
        if not -1.0 <= latency_s <= 5.0:  # (NaN fails this too)
            print(f"replay: --camera-latency-ms must be auto or a number of ms in -1000..5000, not "
                  f"{args.camera_latency_ms!r}", file=sys.stderr)
            return 2
    rec = Recording(args.dir, telemetry_path=args.telemetry, mission_path=args.mission)
    mission = rec.mission()
    timing = None
    if latency_arg == "auto":
        timing = measure_latency(rec)
        latency_s = timing.latency_s
        print(f"camera latency measured: {latency_s * 1e3:.1f} ms"
              + (f" (std {timing.std_s * 1e3:.1f} ms)" if timing.std_s is not None else "")
              + ("" if timing.trusted else " - NOT trusted (too little vibration?): 0 used"))
    nav = Navigator(mission, rec.camera, NavConfig(use_landmarks=not args.no_landmarks, advance=args.advance))
    ev = Evaluator([(w.north_m, w.east_m) for w in mission.waypoints if w.landmark is not None],
                   mission.guidance.thr1_m)
    first_t = next(iter(rec.frames(latency_s))).t_s if len(rec) else 0.0
    offset = nav.calibrate_heading(rec.telemetry.ground_yaws_before(first_t))
    if offset is not None:
        print(f"heading calibrated on the ground: AHRS offset {math.degrees(offset):.2f} deg")
    progress = Progress("replay")
    t_wall = time.perf_counter()
    passed = []
    # The climb is reported apart, as sim does: frames before the height first reaches the
    # daemon's mission start (CoreSettings.nav_start_alt_fraction of the mission height).
    start_alt_m = CoreSettings().nav_start_alt_fraction * mission.altitude_m
    climbing = True
    with FlightLog(args.out) as log:
        for frame in rec.frames(latency_s):
            img = frame.image()
            tel = frame.telemetry
            t0 = time.perf_counter()
            r = nav.step(img, tel.roll_rad, tel.pitch_rad, tel.yaw_rad, tel.alt_m, frame.t_s)
            ms = (time.perf_counter() - t0) * 1e3
            truth = None if frame.truth is None else (frame.truth.north_m, frame.truth.east_m, frame.truth.down_m)
            log.write(r, ms, truth)
            climbing = climbing and tel.alt_m < start_alt_m
            ev.add(FrameRecord(frame.t_s, (r.north_m, r.east_m), None if truth is None else truth[:2], r.mode,
                               r.fix_applied, ms, climb=climbing, fix_ne=fix_ne_of(r)))
            if r.passed_waypoint:
                passed.append(r.passed_waypoint)
            progress(frame.index + 1, len(rec))
    accepted = sum(s.accepted for s in nav.landmark_stats)
    rejected = sum(sum(s.rejected.values()) for s in nav.landmark_stats)
    report = ev.report(
        mission_complete=nav.complete,
        mission_path_length_m=round(mission.path_length_m, 3),
        landmark_fixes_accepted=accepted,
        landmark_fixes_rejected=rejected,
        waypoints_passed=passed,
        fixes_per_landmark={w.name: s.accepted for w, s in zip(mission.waypoints, nav.landmark_stats, strict=True)},
        rejections={w.name: dict(s.rejected) for w, s in zip(mission.waypoints, nav.landmark_stats, strict=True)},
        vo_failures=dict(nav.vo_failures),
        navigation=nav.health_report(),
        sim_wall_s=round(time.perf_counter() - t_wall, 3),
        **(timing.report() if timing is not None else {"camera_latency_used_ms": round(latency_s * 1e3, 2)}),
    )
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(report, indent=2) + "\n")
    summary = {k: report.get(k) for k in ("frames", "rms_error_m", "max_error_m", "rms_error_near_landmarks_m",
                                          "final_error_m", "landmark_fixes_accepted", "landmark_fixes_rejected",
                                          "frame_ms_p50", "frame_ms_p99")}
    print("replay:", ", ".join(f"{k}={v}" for k, v in summary.items()))
    print(f"track: {args.out}")
    return 0 if nav.complete else 1


def measure_latency(rec):
    """The camera latency of a recording, measured over all its frames as the daemon does in flight:
    the telemetry reaches the attitude history up to each frame's time, the frame goes to the
    estimator (core/time_offset.py)."""
    from streetnavd.attitude_history import AttitudeHistory
    from streetnavd.core.time_offset import TimeOffsetEstimator

    tel = rec.telemetry
    history = AttitudeHistory(maxlen=512)
    timing = TimeOffsetEstimator(rec.camera)
    k = 0
    for frame in rec.frames():
        while k < tel.t_s.size and tel.t_s[k] <= frame.t_s:
            history.add(float(tel.t_s[k]), float(tel.roll[k]), float(tel.pitch[k]), float(tel.yaw_raw[k]))
            k += 1
        timing.observe(frame.image(), frame.t_s, lambda t: history.at_many(t, timing.config.attitude_smoothing))
    return timing
