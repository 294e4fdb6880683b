"""``streetnavd sim``: the main job, a closed-loop flight over the synthetic city.

The built-in fake autopilot (the same code as ``streetnavd fake-autopilot``) listens on loopback
UDP; the daemon's core talks MAVLink to it; the simulated camera renders frames from the
autopilot's truth. Faster than real time on a simulated clock, deterministic per seed.
``--flyover`` instead flies the path on a scripted trajectory and only renders and records
(no navigator): a way to look at the world.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from streetnavd.commands.common import (
    bounded_float,
    output_dir,
    output_file,
    param_assignment,
    positive_float,
    seed,
    size_wxh,
)

NAME = "sim"
HELP = "closed-loop flight: fake autopilot + simulated camera + the daemon, with a report"

REPORT_KEYS = ("mission_complete", "frames", "flight_time_s", "path_length_m", "rms_error_m", "max_error_m",
               "rms_error_near_landmarks_m", "final_error_m", "landmark_fixes_accepted", "landmark_fixes_rejected",
               "frame_ms_p50", "frame_ms_p99", "path_ratio", "sim_wall_s")
#: What ``--sitl-like`` sets: the conditions of the flights against real ArduCopter SITL
#: (../shared/data/sitl, docs/sitl-forensics.md): no vibration, still air, frames 15 ms late
#: (the SIM_STATE camera rendered each frame from a truth that old, the median on arrival).
SITL_LIKE = {"vibration_deg": 0.0, "wind": False, "camera_latency_ms": 15.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="paper", help="scenario name (default: paper)")
    parser.add_argument("--mission", type=Path, default=None, metavar="FILE",
                        help="fly this mission file over the seeded world instead of the scenario's "
                        "(e.g. from 'landmark make' on 'world' output; docs/planning.md)")
    parser.add_argument("--seed", type=seed, default=0, help="world, vehicle and noise seed (default: 0)")
    parser.add_argument("--no-landmarks", action="store_true", help="VO only: the baseline")
    parser.add_argument("--altitude-m", type=positive_float, default=None, help="flight height (default: 100)")
    parser.add_argument("--camera", type=size_wxh, default=(300, 300), metavar="WxH", help="frame size (300x300)")
    parser.add_argument("--frame-rate-hz", type=positive_float, default=20.0, help="camera rate (default: 20)")
    parser.add_argument("--report", type=output_file, default=None, metavar="FILE", help="write the JSON report")
    parser.add_argument("--plots", type=output_dir, default=None, metavar="DIR",
                        help="write Figures 7-10 (also flies the VO-only baseline for comparison) and "
                             "fig11_covariance.png (the error against the covariance, navigator and sent)")
    parser.add_argument("--record", type=output_dir, default=None, metavar="DIR",
                        help="write the recorded-flight format")
    parser.add_argument("--log-dir", type=output_dir, default=None, metavar="DIR", help="write track.csv + diagnostics")
    parser.add_argument("--realtime", action="store_true", help="pace the simulation to the wall clock")
    parser.add_argument("--max-time-s", type=positive_float, default=400.0, help="give up after this much sim time")
    parser.add_argument("--flyover", action="store_true",
                        help="scripted fly-over only: render and record (into --record DIR, default "
                             "out/flyover-SCENARIO-seedN), no navigator")
    parser.add_argument("--signing-key", type=Path, default=None, metavar="FILE",
                        help="MAVLink 2 signing key file (mode 600): both ends sign and require signatures")
    add_world_arguments(parser)
    add_vehicle_arguments(parser)


#: The simulated camera's readout (issue 19 item 3: a small drone camera's rolling shutter).
DEFAULT_ROLLING_SHUTTER_MS = 20.0


def add_world_arguments(parser: argparse.ArgumentParser) -> None:
    """The simulated world's options (also tools/evaluate.py's)."""
    from streetnavd.sim.map_gap import DEFAULT_MAP_GAP, GAPS

    g = parser.add_argument_group("simulated world")
    g.add_argument("--map-gap", choices=GAPS, default=DEFAULT_MAP_GAP,
                   help="how the map the templates are cut from differs from the flight day the camera sees: "
                        "weeks (cars moved, another sun and tone, a 0.25-0.3 m/px JPEG map), season (also "
                        "canopies, grass, worn markings), years (also buildings, resurfaced streets, a "
                        "non-true orthophoto), none (the very same image: flattering, for comparison). "
                        f"Default: {DEFAULT_MAP_GAP}")
    g.add_argument("--terrain-relief-m", type=bounded_float(0.0, 60.0), default=None, metavar="X",
                   help="a city on hills: streets up to X m above or below the take-off ground (smooth hills "
                        "and a few steps); the barometer does not see it, the image scale does (default: a "
                        "gentle relief of 2.5 m standard deviation)")


def world_options(args: argparse.Namespace) -> dict:
    """build_scenario keywords from :func:`add_world_arguments`' options."""
    return {"map_gap": args.map_gap}


def add_vehicle_arguments(parser: argparse.ArgumentParser) -> None:
    """The simulated vehicle's options (also tools/evaluate.py's)."""
    g = parser.add_argument_group("simulated vehicle (and the guidance flying it)")
    g.add_argument("--dynamics", choices=("arducopter", "ideal"), default="arducopter",
                   help="airframe and controllers: arducopter (fitted to ArduCopter SITL: 0.5-0.9 s delay, "
                        "2.5 m/s^2, 30 deg lean; default) or ideal (the earlier first-order stand-in)")
    g.add_argument("--vibration-deg", type=bounded_float(0.0, 20.0), default=None,
                   help="peak attitude wobble (default 7, as in the paper's simulation; SITL has 0)")
    g.add_argument("--no-wind", action="store_true", help="still air (default: 2 m/s wind, 0.7 m/s gusts)")
    g.add_argument("--camera-latency-ms", type=bounded_float(0.0, 500.0), default=None,
                   help="exposure to arrival of a frame (default: drawn per seed in 30-120 ms)")
    g.add_argument("--assumed-latency-ms", type=bounded_float(0.0, 500.0), default=None,
                   help="the daemon's camera.latency_ms (default 0: it measures the latency)")
    g.add_argument("--no-latency-estimation", action="store_true",
                   help="the daemon's camera.estimate_latency: false (the assumed latency is used, only checked)")
    g.add_argument("--autopilot-param", type=param_assignment, action="append", default=[], metavar="NAME=VALUE",
                   help="fake autopilot parameter at boot, e.g. EK3_SRC1_YAW=6 (repeatable)")
    g.add_argument("--hover-s", type=bounded_float(0.0, 300.0), default=0.0,
                   help="after the mission, hover this long and report how well it holds (report key hover)")
    g.add_argument("--estimate", choices=("vision_position_estimate", "odometry"), default="vision_position_estimate",
                   help="what carries the estimate (mavlink.estimate); odometry also carries VO's velocity, "
                        "fused with --autopilot-param EK3_SRC1_VELXY=6")
    g.add_argument("--estimate-error-floor-m", type=bounded_float(0.0, 100.0), default=None,
                   help="the least position error the EKF is told (mavlink.estimate_error_floor_m; default 4)")
    g.add_argument("--legacy", action="store_true",
                   help="the daemon as flown on real SITL before issue 16 (a waypoint passed only inside thr2, "
                        "braking without the vehicle's lag, hold gain 0.6; the estimate's own covariance, no "
                        "floor; the start point as sure in the climb as on the ground): to see the loops it made")
    g.add_argument("--compass-bias-deg", type=bounded_float(-45.0, 45.0), default=0.0,
                   help="a compass error that appears in flight, after the heading is aligned on the ground "
                        "(motor currents, a badly placed compass): added to the AHRS heading above 10 m")
    g.add_argument("--no-hold-trim", action="store_true",
                   help="hold over a point without trimming the commands by the autopilot's velocity bias "
                        "learnt from VO (streetnavd.core.tracking_trim)")
    g.add_argument("--hold", choices=("position", "velocity"), default="position",
                   help="how a hold over a point is flown: a position target in the autopilot's frame, which its "
                        "own position controller holds (streetnavd.onboard.hold_target; the default since session "
                        "23), or our velocity commands (flight.hold)")
    g.add_argument("--match-viso-delay", action="store_true",
                   help="the autopilot is told the estimate's delay, as docs/deployment.md asks: VISO_DELAY_MS = "
                        "the camera's latency + 10 ms of processing (default: ArduPilot's 10 ms, an unconfigured "
                        "autopilot; --autopilot-param VISO_DELAY_MS=N wins); report key viso_delay_ms")
    g.add_argument("--hold-error-floor-m", type=bounded_float(0.0, 100.0), default=None,
                   help="while holding by position target, the least position error the EKF is told "
                        "(mavlink.hold_error_floor_m; default: the estimate's floor)")
    g.add_argument("--tilt-error-deg", type=bounded_float(0.0, 10.0), default=None,
                   help="the autopilot EKF's tilt error the estimates share (mavlink.tilt_error_deg; default 0.5): "
                        "the EKF is told at least height x it x sqrt(correlation x rate)")
    g.add_argument("--tilt-error-correlation-s", type=bounded_float(0.0, 600.0), default=None,
                   help="how long that error lasts (mavlink.tilt_error_correlation_s; default 10; 0: the fixed "
                        "floor alone, as before session 22)")
    g.add_argument("--reanchor-jump-m", type=bounded_float(0.0, 100.0), default=None,
                   help="a landmark correction larger than this goes out at once with the estimate's reset_counter "
                        "raised, so that the autopilot (VISO_TYPE 1) re-anchors instead of fusing it as a lean "
                        "(mavlink.reanchor_jump_m; default 0.5; 0: every correction blended, as before session 23)")
    g.add_argument("--ekf-without-gyro-bias", action="store_true",
                   help="the fake autopilot's EKF without EKF3's x/y gyro bias states (the stand-in before "
                        "session 21, for comparison; docs/arducopter.md 4e)")
    g.add_argument("--lens-distortion", dest="lens_distortion", action="store_true", default=True,
                   help="a distorting lens (barrel, k1 -0.1..-0.3 drawn per seed): the navigator is given its "
                        "calibration and undoes it (the default)")
    g.add_argument("--no-lens-distortion", dest="lens_distortion", action="store_false",
                   help="a distortion-free (pinhole) lens")
    g.add_argument("--rolling-shutter-ms", type=bounded_float(0.0, 100.0), default=DEFAULT_ROLLING_SHUTTER_MS,
                   metavar="X",
                   help="a rolling shutter: the rows are exposed one after another over X ms, row 0 first, each "
                        "seen from the vehicle's true pose at its time; the frame's exposure time is the centre "
                        f"row's (default {DEFAULT_ROLLING_SHUTTER_MS:g}; 0: a global shutter); the navigator is "
                        "told X, and VO and the level views of the landmark matcher and the street heading model "
                        "it with the gyro rates")
    g.add_argument("--no-rolling-shutter-model", action="store_true",
                   help="with --rolling-shutter-ms: the navigator is not told, and assumes a global shutter")
    g.add_argument("--rotation-blur", action="store_true",
                   help="motion blur from the camera's turning during the 4 ms exposure too, not only from its "
                        "travel (the flow at the image centre)")
    g.add_argument("--shared-fix-error", action="store_true",
                   help="the estimator carries the error a landmark's fixes share (the autopilot's tilt times "
                        "the height) as a consider state: an honest covariance after fixes (report key "
                        "consistency), not yet better flights (docs/evaluation.md session 11)")
    g.add_argument("--sitl-like", action="store_true",
                   help="the conditions of the real-SITL flights: no vibration, no wind, 15 ms camera latency "
                        "(what the options above do not set themselves)")


def vehicle_options(args: argparse.Namespace) -> dict:
    """SimOptions fields from :func:`add_vehicle_arguments`' options."""
    preset = SITL_LIKE if args.sitl_like else {}
    vib = args.vibration_deg if args.vibration_deg is not None else preset.get("vibration_deg")
    latency = args.camera_latency_ms if args.camera_latency_ms is not None else preset.get("camera_latency_ms")
    core: dict = {}
    if args.assumed_latency_ms is not None:
        core["camera_latency_s"] = args.assumed_latency_ms / 1000.0
    if args.no_latency_estimation:
        core["estimate_camera_latency"] = False
    floor = args.estimate_error_floor_m
    tilt_corr = args.tilt_error_correlation_s
    reanchor = args.reanchor_jump_m
    if args.legacy:
        reanchor = 0.0 if reanchor is None else reanchor
        core["climb_drift_m_s"] = 0.0
        floor = 0.0 if floor is None else floor
        tilt_corr = 0.0 if tilt_corr is None else tilt_corr
    from streetnavd.sim.closed_loop import LEGACY_GUIDANCE

    return {"dynamics": args.dynamics, "guidance_overrides": dict(LEGACY_GUIDANCE) if args.legacy else {},
            "vibration_deg": vib, "wind": not args.no_wind and preset.get("wind", True),
            "camera_latency_s": None if latency is None else latency / 1000.0,
            "autopilot_params": dict(args.autopilot_param), "hover_measure_s": args.hover_s,
            "core_overrides": core, "estimate_message": args.estimate,
            "estimate_error_floor_m": floor, "hold_trim": not (args.no_hold_trim or args.legacy),
            "hold": "velocity" if args.legacy else args.hold, "hold_error_floor_m": args.hold_error_floor_m,
            "match_viso_delay": args.match_viso_delay,
            "ekf_learn_gyro_bias": not args.ekf_without_gyro_bias,
            "tilt_error_deg": args.tilt_error_deg, "tilt_error_correlation_s": tilt_corr,
            **({} if reanchor is None else {"reanchor_jump_m": reanchor}),
            "compass_bias_deg": args.compass_bias_deg, "lens_distortion": args.lens_distortion,
            "shared_fix_error": args.shared_fix_error,
            "rolling_shutter_s": args.rolling_shutter_ms / 1000.0, "rotation_blur": args.rotation_blur,
            "rolling_shutter_model": not args.no_rolling_shutter_model,
            # A world option (add_world_arguments), but the ground is built with the flight, not the city.
            "terrain_relief_m": args.terrain_relief_m}


def run(args: argparse.Namespace) -> int:
    from streetnavd.sim.closed_loop import keep_freed_memory
    from streetnavd.sim.scenarios import build_scenario

    keep_freed_memory()  # before the world is built: the heap then keeps what the flight frees

    args.signing_key_bytes = None
    if getattr(args, "signing_key", None) is not None:  # a bad key file is refused before the slow start
        from streetnavd.mavlink.signing import load_signing_key

        args.signing_key_bytes = load_signing_key(args.signing_key)

    if getattr(args, "plots", None) is not None:
        from streetnavd.analysis.plots import require_matplotlib

        require_matplotlib()
    if args.mission is not None:
        scenario = _mission_scenario(args)
    else:
        scenario = build_scenario(args.scenario, args.seed, altitude_m=args.altitude_m or 100.0,
                                  **world_options(args))
    w = scenario.world
    print(f"world seed {args.seed}: {len(w.streets)} streets, {len(w.intersections)} intersections, "
          f"{len(w.buildings)} buildings ({w.generation_s:.1f} s)")
    print(scenario.mission.summary())
    if args.flyover:
        return _flyover(args, scenario)
    return _closed_loop(args, scenario)


def _mission_scenario(args: argparse.Namespace):
    """A scenario from a mission file over the seeded world (what ``build_scenario`` carries, minus sites).

    The world's NED frame is the paper scenario's (origin ``PAPER_ORIGIN``); a mission with another
    origin is moved into it (waypoints and start shifted by the origins' NED offset).
    """
    from dataclasses import replace

    from streetnavd.errors import InputError
    from streetnavd.mission import geodetic_to_ned, load_mission
    from streetnavd.sim.city import WorldConfig, load_or_generate
    from streetnavd.sim.scenarios import PAPER_ORIGIN, Scenario

    mission = load_mission(args.mission)
    if args.altitude_m is not None:
        mission = replace(mission, altitude_m=args.altitude_m)
    world = load_or_generate(WorldConfig(seed=args.seed))
    if mission.origin is not None:
        dn, de = geodetic_to_ned(mission.origin.lat_deg, mission.origin.lon_deg, PAPER_ORIGIN)
        if abs(dn) > 0.01 or abs(de) > 0.01:
            print(f"mission origin is N {dn:.1f} m, E {de:.1f} m from the simulated world's origin: moving it there")
            mission = replace(mission, waypoints=tuple(replace(w, north_m=w.north_m + dn, east_m=w.east_m + de)
                                                       for w in mission.waypoints),
                              start_north_m=mission.start_north_m + dn, start_east_m=mission.start_east_m + de)
    mission = replace(mission, origin=PAPER_ORIGIN)
    for w in ((None, mission.start_north_m, mission.start_east_m),
              *((wp.name, wp.north_m, wp.east_m) for wp in mission.waypoints)):
        if not world.raster.contains(w[1], w[2], margin_m=30.0):
            raise InputError(f"{args.mission}: {w[0] or 'start'} (N {w[1]:.1f}, E {w[2]:.1f}) is outside the "
                             f"simulated world (seed {args.seed}) with 30 m to spare")
    return Scenario(name=mission.name, world=world, mission=mission, sites=[])


def _closed_loop(args: argparse.Namespace, scenario) -> int:
    from streetnavd.progress import Progress
    from streetnavd.sim.closed_loop import SimOptions, run_simulation

    opts = SimOptions(seed=args.seed, camera_size=args.camera, frame_rate_hz=args.frame_rate_hz,
                      use_landmarks=not args.no_landmarks, max_time_s=args.max_time_s, realtime=args.realtime,
                      record_dir=args.record, log_dir=args.log_dir, signing_key=args.signing_key_bytes,
                      **vehicle_options(args))
    res = run_simulation(scenario, opts, progress=Progress("waypoints"))
    rep = res.report
    print("sim: " + ", ".join(f"{k}={rep.get(k)}" for k in REPORT_KEYS))
    if rep.get("signing"):
        print("signing: " + ", ".join(f"{k}={v}" for k, v in rep["signing"].items()))
    fixes, budget = rep.get("fix_error_m") or {}, rep.get("attitude_error_budget")
    if fixes.get("count"):
        print(f"fixes against truth: {fixes['count']} accepted, error p50 {fixes['p50']} m, p95 {fixes['p95']} m, "
              f"max {fixes['max']} m")
    if budget:
        print(f"error budget: the autopilot's attitude error alone {budget['tilt_rms_m']} m rms (every camera "
              f"position carries it), the rest {budget['rest_rms_m']} m rms, {budget['rest_max_m']} m max")
    if args.report is not None:
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(rep, indent=2) + "\n")
        print(f"report: {args.report}")
    if args.plots is not None:
        _plots(args, scenario, res, opts)
    return 0 if rep["mission_complete"] else 1


def _plots(args, scenario, res, opts) -> None:
    from dataclasses import replace

    import numpy as np

    from streetnavd.analysis.plots import (
        Series,
        covariance_figure,
        covariance_series,
        figures,
        run_errors,
        waypoints_without_fix,
    )
    from streetnavd.sim.closed_loop import run_simulation

    def believed(result, label):
        recs = [r for r in result.evaluator.records if r.truth_ne is not None]
        return Series(label, np.array([r.t_s for r in recs]), np.array([r.est_ne[0] for r in recs]),
                      np.array([r.est_ne[1] for r in recs]))

    def flown(result, label):  # each run's own truth: the VO-only run flies another path
        recs = [r for r in result.evaluator.records if r.truth_ne is not None]
        return Series(label, np.array([r.t_s for r in recs]), np.array([r.truth_ne[0] for r in recs]),
                      np.array([r.truth_ne[1] for r in recs]))

    name = "streetnavd" if opts.use_landmarks else "VO only"
    truth, est = flown(res, f"truth ({name})"), believed(res, name)
    fix_recs = [r for r in res.evaluator.records if r.fix_ne is not None]
    fixes = Series("accepted fixes", np.array([r.t_s for r in fix_recs]), np.array([r.fix_ne[0] for r in fix_recs]),
                   np.array([r.fix_ne[1] for r in fix_recs]))
    missed = (waypoints_without_fix(scenario.mission.waypoints, res.report.get("fixes_per_landmark") or {})
              if opts.use_landmarks else [])
    vo = vo_truth = None
    if opts.use_landmarks:
        base = run_simulation(scenario, replace(opts, use_landmarks=False, record_dir=None, log_dir=None))
        vo, vo_truth = believed(base, "VO only"), flown(base, "truth (VO only)")
        drawn = run_errors(truth, est, vo, vo_truth)[1].horizontal_m
        print(f"VO-only baseline: max_error_m={base.report.get('max_error_m')}, "
              f"rms_error_m={base.report.get('rms_error_m')} (drawn against its own truth: max "
              f"{float(drawn.max()):.2f} m, climb included)")
    if missed:
        print("no fix at: " + ", ".join(m[0] for m in missed))
    paths = figures(args.plots, truth, est, vo, [(w.north_m, w.east_m) for w in scenario.mission.waypoints],
                    title=f"{args.scenario} seed {args.seed}", vo_truth=vo_truth, fixes=fixes,
                    no_fix_waypoints=missed)
    nav_cov = covariance_series(res.evaluator.records, sent=False)
    if nav_cov is not None:
        paths.append(covariance_figure(args.plots, nav_cov, covariance_series(res.evaluator.records, sent=True),
                                       title=f"{args.scenario} seed {args.seed}", fix_t_s=fixes.t_s))
    print("plots: " + ", ".join(str(p) for p in paths))


def _flyover(args: argparse.Namespace, scenario) -> int:
    from streetnavd.core.geometry import CameraModel
    from streetnavd.progress import Progress
    from streetnavd.sim.flyover import run_flyover

    out = args.record if args.record is not None else Path("out") / f"flyover-{args.scenario}-seed{args.seed}"
    out.mkdir(parents=True, exist_ok=True)
    camera = CameraModel.default(*args.camera)
    res = run_flyover(scenario, camera, out, frame_rate_hz=args.frame_rate_hz, seed=args.seed,
                      altitude_m=args.altitude_m, progress=Progress("rendering"))
    print(f"flew {res.path_length_m:.0f} m in {res.flight_time_s:.1f} s simulated, {res.frames} frames "
          f"{camera.width_px}x{camera.height_px}; render p50 {res.percentile_ms(50):.1f} ms, "
          f"p99 {res.percentile_ms(99):.1f} ms; wall {res.wall_s:.1f} s")
    print(f"recording: {out}  (contact sheet: {out / 'contact_sheet.png'}, world: {out / 'world_preview.png'})")
    if args.report is not None:
        report = {"mode": "flyover", "frames": res.frames, "flight_time_s": round(res.flight_time_s, 3),
                  "path_length_m": round(res.path_length_m, 3), "render_ms_p50": round(res.percentile_ms(50), 3),
                  "render_ms_p99": round(res.percentile_ms(99), 3), "sim_wall_s": round(res.wall_s, 3)}
        args.report.parent.mkdir(parents=True, exist_ok=True)
        args.report.write_text(json.dumps(report, indent=2) + "\n")
    return 0
