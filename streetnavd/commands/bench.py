"""``streetnavd bench``: per-stage timing of the vision pipeline (issue 4, FORMATS.md sections 5 and 6).

Frames of the paper scenario (seed-0 city) are rendered first, along the scripted flight from
the first approach to a landmark on, at 10 Hz; then, on one OpenCV thread, every frame goes
through the visual odometry and every frame within ``thr1`` (20 m) of a waypoint also through
the landmark matcher, with an autopilot-like attitude (0.3 deg roll/pitch, 2 deg heading and
1 m baro errors) and a prediction 1.5 m off, in flight order (so the matcher reuses the alignment
of its last fix and runs Algorithm 1 on every 5th frame, as in flight; landmark p99 is the cost of
a frame with Algorithm 1). ``frame`` is VO plus, where it runs, the landmark step: the time the
navigator's vision needs for that frame. ``street`` is the heading from a mapped street's kerbs
(streetnavd.core.street_heading), timed on every frame apart from ``frame``: in flight it runs
on every second frame between landmarks, not with the landmark step. Rendering is not timed.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

from streetnavd.commands.common import seed, size_wxh

NAME = "bench"
HELP = "per-stage timing of the vision pipeline on rendered frames (one thread)"

RATE_HZ = 10.0
NEAR_M = 20.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--size", type=size_wxh, default=(300, 300), metavar="WxH",
                        help="camera image size (default 300x300; focal length 500 px)")
    parser.add_argument("--frames", type=int, default=200, help="frames to time (default 200)")
    parser.add_argument("--seed", type=seed, default=0, help="world and scenario seed")
    parser.add_argument("--json", action="store_true", help="print one JSON object (FORMATS.md section 6)")
    parser.add_argument("--lens-k1", type=float, default=0.0, metavar="K1",
                        help="a barrel lens (radial k1, e.g. -0.2; k2 0.02): the frames are rendered through it "
                             "and VO, the landmark matcher and the street heading undo it from the calibration "
                             "(default 0: a pinhole camera)")
    parser.add_argument("--profile", type=int, default=0, metavar="N",
                        help="also profile the frame's stages (cProfile: camera timing, VO, landmark; not the "
                             "street heading) and print their top N functions to stderr")


def _percentile(values: list[float], q: float) -> float:
    import numpy as np

    return round(float(np.percentile(values, q)), 3) if values else float("nan")


def run(args: argparse.Namespace) -> int:
    import cv2

    from streetnavd.sim.scenarios import build_scenario

    if args.frames < 2:
        print("bench: --frames must be at least 2", file=sys.stderr)
        return 2
    cv2.setNumThreads(1)
    scenario = build_scenario("paper", args.seed)
    profiler = None
    if args.profile:
        import cProfile

        profiler = cProfile.Profile()
    if not -0.5 <= args.lens_k1 <= 0.0:
        print("bench: --lens-k1 must be within [-0.5, 0] (a barrel lens)", file=sys.stderr)
        return 2
    report = measure(scenario, args.size, args.frames, args.seed, profiler, lens_k1=args.lens_k1)
    if profiler is not None:
        import pstats

        pstats.Stats(profiler, stream=sys.stderr).sort_stats("tottime").print_stats(args.profile)
    if args.json:
        print(json.dumps(report))
    else:
        print(f"bench {report['size']}, {report['frames']} frames ({report['landmark_frames']} within "
              f"{NEAR_M:.0f} m of a landmark), {report['threads']} thread")
        for stage in ("camera_timing", "vo", "landmark", "frame", "street"):
            print(f"  {stage:13s} p50 {report[f'{stage}_ms_p50']:7.2f} ms   p99 {report[f'{stage}_ms_p99']:7.2f} ms")
        print(f"  VO increments {report['vo_ok_frames']}/{report['frames']}, landmark fixes accepted "
              f"{report['landmark_fixes_accepted']}/{report['landmark_frames']}, street headings "
              f"{report['street_heading_frames']}/{report['frames']}")
    return 0


def measure(scenario, size: tuple[int, int], frames: int, seed: int = 0, profiler=None,
            lens_k1: float = 0.0) -> dict:
    """Render ``frames`` frames of ``scenario``'s flight and time the vision stages on them
    (``lens_k1`` < 0: through a barrel lens that the vision undoes)."""
    import cv2
    import numpy as np

    from streetnavd.core.geometry import CameraModel
    from streetnavd.core.landmark import LandmarkMatcher
    from streetnavd.core.street_heading import StreetHeadingMeter
    from streetnavd.core.time_offset import TimeOffsetEstimator
    from streetnavd.core.vo import VisualOdometry
    from streetnavd.onboard.attitude_history import AttitudeHistory
    from streetnavd.sim.render import Renderer
    from streetnavd.sim.trajectory import fly_waypoints

    width, height = size
    mission = scenario.mission
    cam = CameraModel.default(width, height, dist=(lens_k1, 0.02 if lens_k1 else 0.0, 0.0, 0.0, 0.0))
    wps = [(w.north_m, w.east_m) for w in mission.waypoints]
    traj = fly_waypoints(wps, mission.altitude_m, (mission.start_north_m, mission.start_east_m),
                         mission.start_yaw_rad, rate_hz=50.0, seed=seed)
    traj = traj[:: round(50.0 / RATE_HZ)]

    def nearest(s) -> tuple[int, float]:
        d = [math.hypot(s.pose.north_m - n, s.pose.east_m - e) for n, e in wps]
        i = int(np.argmin(d))
        return i, d[i]

    first = next((k for k, s in enumerate(traj) if nearest(s)[1] < NEAR_M), 0)
    samples = [traj[(first + k) % len(traj)] for k in range(frames)]
    rend = Renderer(scenario.world, cam, seed=seed)
    images = [rend.render(s.pose, t_s=s.t_s, velocity_ned_m_s=s.velocity_ned_m_s) for s in samples]
    matchers: dict[int, LandmarkMatcher] = {}
    for s in samples:  # built before timing: templates are prepared once per mission
        i, d = nearest(s)
        if d < NEAR_M and i not in matchers:
            w = mission.waypoints[i]
            matchers[i] = LandmarkMatcher(cam, w.landmark.template, w.landmark.gsd_m_px, w.landmark.street_width_m,
                                          w.north_m, w.east_m)
    rng = np.random.default_rng(seed + 1)
    bias_rp, bias_yaw, bias_alt = math.radians(0.3), math.radians(2.0), 1.0
    cov = np.eye(2) * 4.0
    vo = VisualOdometry(cam)
    street = StreetHeadingMeter(cam, mission.street_map) if mission.street_map is not None else None
    timing = TimeOffsetEstimator(cam)  # the daemon's camera-latency measurement, on every frame
    history = AttitudeHistory()
    vo_ms, lm_ms, frame_ms, street_ms, timing_ms = [], [], [], [], []
    vo_ok = lm_tried = lm_accepted = street_ok = 0
    t_offset = samples[0].t_s
    for k, (s, img) in enumerate(zip(samples, images, strict=True)):
        p = s.pose
        roll, pitch = p.roll_rad + bias_rp, p.pitch_rad + bias_rp
        yaw, alt = p.yaw_rad + bias_yaw, p.alt_m + bias_alt
        t_s = k / RATE_HZ + t_offset  # monotonic even where the sample list wraps around
        history.add(t_s, roll, pitch, yaw)
        if profiler is not None:
            profiler.enable()
        tt = time.perf_counter()
        timing.observe(img, t_s, lambda t: history.at_many(t, timing.config.attitude_smoothing))
        t0 = time.perf_counter()
        timing_ms.append(1e3 * (t0 - tt))
        r = vo.step(img, roll, pitch, yaw, alt, t_s)
        t1 = time.perf_counter()
        vo_ms.append(1e3 * (t1 - t0))
        vo_ok += r.ok
        i, d = nearest(s)
        total = t1 - tt
        if d < NEAR_M:
            e = rng.normal(0.0, 1.5, 2)
            t2 = time.perf_counter()
            fix = matchers[i].match(img, roll, pitch, yaw, alt, p.north_m + e[0], p.east_m + e[1], cov)
            t3 = time.perf_counter()
            lm_ms.append(1e3 * (t3 - t2))
            lm_tried += 1
            lm_accepted += fix.accepted
            total += t3 - t2
        if profiler is not None:
            profiler.disable()
        frame_ms.append(1e3 * total)
        if street is not None:
            e = rng.normal(0.0, 1.5, 2)
            t4 = time.perf_counter()
            sh = street.measure(img, roll, pitch, p.yaw_rad + rng.normal(0.0, 0.01), alt, p.north_m + e[0],
                                p.east_m + e[1], 1.5)
            street_ms.append(1e3 * (time.perf_counter() - t4))
            street_ok += sh.ok
    return {
        "size": f"{width}x{height}",
        "lens_k1": lens_k1,
        "frames": len(frame_ms),
        "vo_ms_p50": _percentile(vo_ms, 50),
        "vo_ms_p99": _percentile(vo_ms, 99),
        "landmark_ms_p50": _percentile(lm_ms, 50),
        "landmark_ms_p99": _percentile(lm_ms, 99),
        "frame_ms_p50": _percentile(frame_ms, 50),
        "frame_ms_p99": _percentile(frame_ms, 99),
        "landmark_frames": lm_tried,
        "landmark_fixes_accepted": lm_accepted,
        "street_ms_p50": _percentile(street_ms, 50),
        "street_ms_p99": _percentile(street_ms, 99),
        "street_heading_frames": street_ok,
        "camera_timing_ms_p50": _percentile(timing_ms, 50),
        "camera_timing_ms_p99": _percentile(timing_ms, 99),
        "vo_ok_frames": vo_ok,
        "threads": cv2.getNumThreads(),
    }
