"""``streetnavd replay DIR``: the navigator, open loop, over a recorded flight (FORMATS.md section 3).

The recorded aircraft flew its own path, so no guidance goes anywhere and a waypoint counts as
passed at its closest approach. Writes track.csv (section 4) and, with ``--report``, the report
(section 6; errors only when the recording has truth.csv). An extension of section 3: an optional
``navigator.json`` (``{"start_variance_m2": v}``, written by ``sim --record``) says how uncertain the
navigator started (the climb's drift before it), and the replay starts so too.

Exit status (FORMATS.md section 5): 0 once the whole recording is processed, whether or not every
waypoint was passed (the report says: ``mission_complete``, ``waypoints_passed``,
``waypoint_at_end``); 2 for bad usage or input (an unreadable recording, a frame that cannot be
read: the message names it and the frame); 1 only when it could not finish.

The closest approach is known only once the distance grows again, so a recording that ends at a
waypoint (a flight that stops over its last one) never confirms it frame by frame. At the end of
the recording the closest approach *is* known: the waypoint being flown to then counts as passed
when the estimate came within thr1 of it, as a flown-by waypoint does (``waypoint_at_end`` in the
report says so, with the distances).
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

    from streetnavd.analysis.evaluation import Evaluator, FrameRecord, fix_ne_of
    from streetnavd.core.navigator import NavConfig, Navigator
    from streetnavd.errors import InputError
    from streetnavd.logs.flightlog import FlightLog
    from streetnavd.logs.recording import Recording
    from streetnavd.onboard.daemon import CoreSettings
    from streetnavd.progress import Progress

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
    if rec.start_variance_m2 is not None:  # the navigator started in the climb, that uncertain
        nav.start_uncertainty(rec.start_variance_m2)
    progress = Progress("replay")
    t_wall = time.perf_counter()
    passed = []
    n_frames = len(rec)
    approach = _Approach(mission.waypoints)
    # The climb is reported apart, as sim does: frames before the height first reaches the
    # daemon's mission start (CoreSettings.nav_start_alt_fraction of the mission height).
    start_alt_m = CoreSettings().nav_start_alt_fraction * mission.altitude_m
    climbing = True
    with FlightLog(args.out) as log:
        for frame in rec.frames(latency_s):
            try:
                img = frame.image()
            except InputError as exc:
                raise InputError(f"stopped at frame {frame.index + 1} of {n_frames} ({args.out} holds the "
                                 f"{frame.index} before it): {exc}") from None
            tel = frame.telemetry
            t0 = time.perf_counter()
            r = nav.step(img, tel.roll_rad, tel.pitch_rad, tel.yaw_rad, tel.alt_m, frame.t_s,
                         body_rates_rad_s=frame.body_rates_rad_s)
            ms = (time.perf_counter() - t0) * 1e3
            truth = None if frame.truth is None else (frame.truth.north_m, frame.truth.east_m, frame.truth.down_m)
            log.write(r, ms, truth)
            climbing = climbing and tel.alt_m < start_alt_m
            ev.add(FrameRecord(frame.t_s, (r.north_m, r.east_m), None if truth is None else truth[:2], r.mode,
                               r.fix_applied, ms, climb=climbing, fix_ne=fix_ne_of(r)))
            if r.passed_waypoint:
                passed.append(r.passed_waypoint)
            approach.update(r)
            progress(frame.index + 1, n_frames)
    at_end = None
    complete = nav.complete
    if not complete:
        at_end = approach.at_end(mission.guidance.thr1_m if args.advance == "closest_approach" else None)
        if at_end["passed"]:
            passed.append(at_end["name"])
            complete = nav.waypoint_index + 1 >= len(mission.waypoints)
    accepted = sum(s.accepted for s in nav.landmark_stats)
    rejected = sum(sum(s.rejected.values()) for s in nav.landmark_stats)
    report = ev.report(
        mission_complete=complete,
        mission_path_length_m=round(mission.path_length_m, 3),
        landmark_fixes_accepted=accepted,
        landmark_fixes_rejected=rejected,
        waypoints_passed=passed,
        waypoints_total=len(mission.waypoints),
        waypoint_at_end=at_end,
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
    print(_passed_line(passed, len(mission.waypoints), complete, at_end))
    print(f"track: {args.out}")
    return 0  # the whole recording was processed; whether the mission was flown is in the report


class _Approach:
    """The estimate's closest approach to the waypoint being flown to, over the frames so far."""

    def __init__(self, waypoints):
        self.waypoints = list(waypoints)
        self.index = 0
        self.closest_m = math.inf
        self.last_m = math.inf

    def update(self, r) -> None:
        if r.waypoint_index != self.index:
            self.index, self.closest_m = r.waypoint_index, math.inf
        if self.index < len(self.waypoints):
            wp = self.waypoints[self.index]
            self.last_m = math.hypot(wp.north_m - r.north_m, wp.east_m - r.east_m)
            self.closest_m = min(self.closest_m, self.last_m)

    def at_end(self, radius_m: float | None) -> dict:
        """The waypoint the recording ended on the way to; passed there when its closest approach
        over the recording lies within ``radius_m`` (None: never, as under ``--advance thr2``)."""
        wp = self.waypoints[self.index]
        closest = None if not math.isfinite(self.closest_m) else round(self.closest_m, 3)
        return {"name": wp.name, "closest_approach_m": closest,
                "final_distance_m": None if not math.isfinite(self.last_m) else round(self.last_m, 3),
                "passed": bool(radius_m is not None and closest is not None and closest < radius_m)}


def _passed_line(passed: list[str], total: int, complete: bool, at_end: dict | None) -> str:
    line = f"waypoints passed: {len(passed)} of {total}" + (" (mission complete)" if complete else "")
    if at_end is not None:
        where = f"closest approach {at_end['closest_approach_m']} m, {at_end['final_distance_m']} m at the end"
        if at_end["passed"]:
            line += f"; {at_end['name']} passed at the end of the recording ({where})"
        else:
            line += f"; the recording ended on the way to {at_end['name']} ({where}): not passed"
    return line


def measure_latency(rec):
    """The camera latency of a recording, measured over all its frames as the daemon does in flight:
    the telemetry reaches the attitude history up to each frame's time, the frame goes to the
    estimator (core/time_offset.py)."""
    from streetnavd.core.time_offset import TimeOffsetEstimator
    from streetnavd.onboard.attitude_history import AttitudeHistory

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
