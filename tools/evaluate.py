#!/usr/bin/env python3
"""Fly the paper scenario over many seeds, with landmarks and VO-only, and tabulate the reports.

    .venv/bin/python tools/evaluate.py --seeds 0-19 [--jobs 2] [--out out/evaluation]
        [--dynamics arducopter|ideal] [--sitl-like] [--vibration-deg X] [--autopilot-param N=V] ...

Writes one JSON report per run and ``summary.json`` + ``summary.md`` (median and worst of
rms_error_m, max_error_m, rms_error_near_landmarks_m, mission_complete, the path flown over the
route, the hover, and the VO-only max). The simulated vehicle's options are ``streetnavd sim``'s
and are written into the summary. Exit status 1 when a target is missed: every seed completes,
rms <= 1.0 m and max <= 2.0 m on every seed, the path flown <= 1.15 x the route on every seed,
VO-only max >= 5 m (otherwise the simulator is too kind; not checked with --no-vo-only).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

TARGETS = {"rms_error_m": 1.0, "max_error_m": 2.0, "vo_only_max_error_m_min": 5.0, "path_ratio": 1.15}


def parse_seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def fly(seed: int, use_landmarks: bool, out_dir: str, resume: bool = False, ahrs_tilt_bias: bool = True,
        vehicle: dict | None = None, world: dict | None = None) -> dict:
    """One flight of ``seed`` (with or without landmarks); its report is written to ``out_dir``."""
    return fly_seed(seed, (use_landmarks,), out_dir, resume, ahrs_tilt_bias, vehicle, world)[use_landmarks]


def fly_seed(seed: int, variants: tuple[bool, ...], out_dir: str, resume: bool = False, ahrs_tilt_bias: bool = True,
             vehicle: dict | None = None, world: dict | None = None) -> dict[bool, dict]:
    """The flights of ``seed``, one per ``variants`` entry (use_landmarks), over one built scenario:
    the world is loaded and the landmark sites rated once per seed, not once per flight (a flight
    only reads the scenario, so each report is the one a flight of its own would give)."""
    reports: dict[bool, dict] = {}
    todo = []
    for use_landmarks in variants:
        path = _report_path(out_dir, seed, use_landmarks)
        if resume and path.is_file():  # a finished run of an interrupted evaluation is kept
            reports[use_landmarks] = json.loads(path.read_text())
        else:
            todo.append((use_landmarks, path))
    if not todo:
        return reports
    from streetnavd.sim.closed_loop import keep_freed_memory

    keep_freed_memory()  # before the world is built: the heap then keeps what the flights free
    from streetnavd.log import configure_logging

    configure_logging("warning", json=True)
    from streetnavd.sim.closed_loop import SimOptions, run_simulation
    from streetnavd.sim.scenarios import build_scenario

    scenario = build_scenario("paper", seed, **(world or {}))
    for use_landmarks, path in todo:
        res = run_simulation(scenario, SimOptions(seed=seed, use_landmarks=use_landmarks,
                                                  ahrs_tilt_bias=ahrs_tilt_bias, **(vehicle or {})))
        path.write_text(json.dumps(res.report, indent=2) + "\n")
        reports[use_landmarks] = res.report
    return reports


def _report_path(out_dir: str, seed: int, use_landmarks: bool) -> Path:
    tag = "landmarks" if use_landmarks else "vo_only"
    return Path(out_dir) / f"seed{seed:02d}-{tag}.json"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0-19")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("out/evaluation"))
    ap.add_argument("--resume", action="store_true", help="keep the reports of runs already in --out")
    ap.add_argument("--no-ahrs-tilt-bias", action="store_true",
                    help="no effect since issue 16: the roll/pitch error is now the fake EKF's own tilt error "
                         "(docs/arducopter.md), not the AHRS model's bias this switched off")
    ap.add_argument("--no-vo-only", action="store_true", help="skip the VO-only baseline flights (half the time)")
    from streetnavd.commands.sim import add_vehicle_arguments, add_world_arguments, vehicle_options, world_options

    add_world_arguments(ap)
    add_vehicle_arguments(ap)
    args = ap.parse_args()
    vehicle = vehicle_options(args)
    # A second process per flight renders ahead (SimOptions.render_ahead) only where a core is
    # free for it: with every core flying, it measured 6 % slower (the same flights).
    vehicle["render_ahead"] = (os.cpu_count() or 1) > args.jobs
    world = world_options(args)
    seeds = parse_seeds(args.seeds)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    variants = (True,) if args.no_vo_only else (True, False)
    # One job per seed: its flights share the built scenario (the VO-only baseline reuses the world).
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = {s: pool.submit(fly_seed, s, variants, str(args.out), args.resume, not args.no_ahrs_tilt_bias,
                                  vehicle, world) for s in seeds}
        results = {}
        for s, fut in futures.items():
            for lm, r in fut.result().items():
                results[(s, lm)] = r
                print(f"seed {s:2d} {'landmarks' if lm else 'vo-only  '}: complete={r['mission_complete']} "
                      f"rms={r['rms_error_m']} max={r['max_error_m']} near={r['rms_error_near_landmarks_m']} "
                      f"fixes={r['landmark_fixes_accepted']}/{r['landmark_fixes_rejected']} "
                      f"path={r.get('path_ratio')}x wall={r['sim_wall_s']}s",
                      flush=True)
    rows = []
    for s in seeds:
        lm, vo = results[(s, True)], results.get((s, False), {})
        rows.append({"seed": s, "mission_complete": lm["mission_complete"], "rms_error_m": lm["rms_error_m"],
                     "max_error_m": lm["max_error_m"], "rms_error_near_landmarks_m": lm["rms_error_near_landmarks_m"],
                     "final_error_m": lm["final_error_m"], "fixes_accepted": lm["landmark_fixes_accepted"],
                     "fixes_rejected": lm["landmark_fixes_rejected"], "vo_only_max_error_m": vo.get("max_error_m"),
                     "vo_only_complete": vo.get("mission_complete"), "frame_ms_p50": lm["frame_ms_p50"],
                     "path_ratio": lm.get("path_ratio"), "hover_max_m": (lm.get("hover") or {}).get("max_distance_m"),
                     "frame_ms_p99": lm["frame_ms_p99"], "sim_wall_s": lm["sim_wall_s"],
                     "fix_error_p50_m": lm.get("fix_error_m", {}).get("p50"),
                     "camera_latency_true_ms": lm.get("camera_latency_true_ms"),
                     "camera_latency_ms": lm.get("camera_latency_ms"),
                     "heading_max_deg": (lm.get("heading_error_deg") or {}).get("max"),
                     **{k: lm.get("attitude_error_budget", {}).get(k) for k in ("tilt_rms_m", "rest_rms_m",
                                                                                 "rest_max_m")},
                     **_consistency_columns(lm), **_ground_columns(lm)})

    def col(key):
        return [r[key] for r in rows if r[key] is not None]

    summary = {
        "seeds": seeds,
        "ahrs_tilt_bias": not args.no_ahrs_tilt_bias,
        "vehicle": vehicle,
        "all_complete": all(r["mission_complete"] for r in rows),
        "median": {k: round(statistics.median(col(k)), 4)
                   for k in ("rms_error_m", "max_error_m", "rms_error_near_landmarks_m", "vo_only_max_error_m",
                             "frame_ms_p50", "sim_wall_s", "fix_error_p50_m", "tilt_rms_m", "rest_rms_m",
                             "rest_max_m", "path_ratio", "hover_max_m", "heading_max_deg", *CONSISTENCY_KEYS,
                             *GROUND_KEYS)
                   if col(k)},
        "worst": {"rms_error_m": max(col("rms_error_m")), "max_error_m": max(col("max_error_m")),
                  "rms_error_near_landmarks_m": max(col("rms_error_near_landmarks_m")),
                  "vo_only_max_error_m_min": min(col("vo_only_max_error_m")) if col("vo_only_max_error_m") else None,
                  "frame_ms_p99": max(col("frame_ms_p99")),
                  "path_ratio": max(col("path_ratio")) if col("path_ratio") else None,
                  "hover_max_m": max(col("hover_max_m")) if col("hover_max_m") else None,
                  "heading_max_deg": max(col("heading_max_deg")) if col("heading_max_deg") else None,
                  **{k: max(col(k)) for k in (*CONSISTENCY_KEYS, *GROUND_KEYS) if k != "waypoints_with_fix"
                     and col(k)},
                  "waypoints_with_fix_min": min(col("waypoints_with_fix")) if col("waypoints_with_fix") else None},
        # The paper (section 6): 1.4 m rms near landmarks, 2.8 m max.
        "seeds_beating_paper": sum(1 for r in rows if r["rms_error_near_landmarks_m"] is not None
                                   and r["rms_error_near_landmarks_m"] < 1.4 and r["max_error_m"] < 2.8),
        "rows": rows,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    worst = summary["worst"]
    ok = (summary["all_complete"] and worst["rms_error_m"] <= TARGETS["rms_error_m"]
          and worst["max_error_m"] <= TARGETS["max_error_m"]
          and (worst["path_ratio"] is None or worst["path_ratio"] <= TARGETS["path_ratio"])
          and (args.no_vo_only or worst["vo_only_max_error_m_min"] >= TARGETS["vo_only_max_error_m_min"]))
    summary["targets_met"] = ok
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = [f"Simulated world: {json.dumps(world)}; vehicle: {json.dumps(vehicle)}; "
             f"AHRS tilt bias {not args.no_ahrs_tilt_bias}.\n",
             "| seed | complete | rms m | max m | rms near lm m | final m | fixes ok/rej | fix err p50 m "
             "| AHRS tilt rms m | rest rms / max m | VO-only max m | camera latency true / measured ms "
             "| path / route | hover max m | NEES/dof nav / sent | outside 99 % nav / sent "
             "| waypoints with a fix | height above ground rms / max m | fix height rms m | terrain relief m "
             "| heading error max deg |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['seed']} | {r['mission_complete']} | {r['rms_error_m']} | {r['max_error_m']} | "
                     f"{r['rms_error_near_landmarks_m']} | {r['final_error_m']} | {r['fixes_accepted']}/"
                     f"{r['fixes_rejected']} | {r['fix_error_p50_m']} | {r['tilt_rms_m']} | "
                     f"{r['rest_rms_m']} / {r['rest_max_m']} | {r['vo_only_max_error_m']} | "
                     f"{r['camera_latency_true_ms']} / {r['camera_latency_ms']} | {r['path_ratio']} | "
                     f"{r['hover_max_m']} | {r['nees_nav']} / {r['nees_sent']} | "
                     f"{r['out99_nav']} / {r['out99_sent']} | {r['waypoints_with_fix']} | "
                     f"{r['agl_rms_m']} / {r['agl_max_m']} | {r['fix_agl_rms_m']} | {r['terrain_relief_m']} | "
                     f"{r['heading_max_deg']} |")
    med = summary["median"]
    lines.append(f"| **median** | | {med['rms_error_m']} | {med['max_error_m']} | "
                 f"{med['rms_error_near_landmarks_m']} | | | {med.get('fix_error_p50_m')} | {med.get('tilt_rms_m')} | "
                 f"{med.get('rest_rms_m')} / {med.get('rest_max_m')} | {med.get('vo_only_max_error_m')} | | "
                 f"{med.get('path_ratio')} | {med.get('hover_max_m')} | {med.get('nees_nav')} / "
                 f"{med.get('nees_sent')} | {med.get('out99_nav')} / {med.get('out99_sent')} | "
                 f"{med.get('waypoints_with_fix')} | {med.get('agl_rms_m')} / {med.get('agl_max_m')} | "
                 f"{med.get('fix_agl_rms_m')} | | {med.get('heading_max_deg')} |")
    lines.append(f"| **worst** | {summary['all_complete']} | {worst['rms_error_m']} | {worst['max_error_m']} | "
                 f"{worst['rms_error_near_landmarks_m']} | | | | | | {worst['vo_only_max_error_m_min']} (min) | | "
                 f"{worst['path_ratio']} | {worst['hover_max_m']} | {worst.get('nees_nav')} / "
                 f"{worst.get('nees_sent')} | {worst.get('out99_nav')} / {worst.get('out99_sent')} | "
                 f"{worst.get('waypoints_with_fix_min')} (min) | {worst.get('agl_rms_m')} / {worst.get('agl_max_m')} | "
                 f"{worst.get('fix_agl_rms_m')} | | {worst.get('heading_max_deg')} |")
    lines.append(f"\nSeeds beating the paper (near-landmark rms < 1.4 m and max < 2.8 m): "
                 f"{summary['seeds_beating_paper']}/{len(rows)}.")
    (args.out / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"targets met: {ok}  (wall {summary['wall_s']} s)")
    return 0 if ok else 1


#: Per-seed covariance consistency (report key ``consistency``): NEES per degree of freedom and the
#: share of frames outside the 2-D 99 % ellipse, of the navigator's covariance and of the one sent.
CONSISTENCY_KEYS = ("nees_nav", "nees_sent", "out99_nav", "out99_sent")


def _consistency_columns(report: dict) -> dict:
    c = report.get("consistency") or {}
    nav, sent = c.get("navigator") or {}, c.get("sent") or {}
    return {"nees_nav": nav.get("nees_per_dof"), "nees_sent": sent.get("nees_per_dof"),
            "out99_nav": nav.get("outside_99_share"), "out99_sent": sent.get("outside_99_share")}


#: Per-seed height above the ground (report key height_above_ground) and landmark coverage.
GROUND_KEYS = ("agl_rms_m", "agl_max_m", "fix_agl_rms_m", "waypoints_with_fix")


def _ground_columns(report: dict) -> dict:
    g = report.get("height_above_ground") or {}
    est, fixes = g.get("estimate") or {}, g.get("fixes") or {}
    per_wp = report.get("fixes_per_landmark") or {}
    return {"agl_rms_m": est.get("rms_m"), "agl_max_m": est.get("max_m"), "fix_agl_rms_m": fixes.get("rms_m"),
            "waypoints_with_fix": sum(1 for n in per_wp.values() if n) if per_wp else None,
            "terrain_relief_m": report.get("terrain_relief_m")}


if __name__ == "__main__":
    sys.exit(main())
