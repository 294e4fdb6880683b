#!/usr/bin/env python3
"""Calibrate the landmark matcher's acceptance gates on matches across the map gap (issue 17 item 3).

    .venv/bin/python tools/calibrate_gates.py --seeds 0-2 --trials 60 --map-gap season \
        --appearance orientation [--json FILE]

Runs the wrong-match stress campaign's trials (streetnavd/sim/stress.py: frames near the landmark
with a 2 m prediction error, under relighting and occlusion, with a far prediction, at look-alike
places and far from any) against templates cut from the *map* capture, with every score gate open
(min_score 0.01, no uniqueness ratio, no innovation gate), so that each correlated trial gives a
position and its scores. A trial is *true* when its position is within 1.5 m of the truth and
*wrong* beyond 3 m. Prints the score distributions of both and, for a grid of (min_score,
max_second_ratio) pairs, the share of true matches accepted and the number of wrong ones: the
operating point is the most permissive pair that accepts no wrong match, with a margin.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np

from streetnavd.core.landmark import LandmarkConfig, LandmarkMatcher
from streetnavd.sim.map_gap import GAPS
from streetnavd.sim.scenarios import build_scenario
from streetnavd.sim.stress import CATEGORIES, StressCampaign

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluate import parse_seeds  # tools/evaluate.py: the seed-range syntax, defined once

TRUE_M, WRONG_M = 1.5, 3.0


def open_config(appearance: str) -> LandmarkConfig:
    return LandmarkConfig(appearance=appearance, min_score=0.01, refine_max_gain=0.0, max_second_ratio=1.0,
                          min_residual_ratio=0.0, gate_chi2=1e9, heading_from_ambiguous_peak=False)


def collect(seed: int, gap: str, appearance: str, trials: int, categories: list[str]) -> list[dict]:
    scenario = build_scenario("paper", seed, map_gap=gap)
    cfg = open_config(appearance)
    camp = StressCampaign(scenario, matcher_factory=lambda cam, wp: LandmarkMatcher(
        cam, wp.landmark.template, wp.landmark.gsd_m_px, wp.landmark.street_width_m, wp.north_m, wp.east_m, cfg))
    rng = np.random.default_rng(seed)
    rows = []
    for cat in categories:
        for k in range(trials):
            fix, pose = camp._trial(cat, k % len(camp.waypoints), rng)
            row = {"seed": seed, "category": cat, "landmark": k % len(camp.waypoints), "reason": fix.reason,
                   "score": None if fix.score is None else float(fix.score),
                   "second": None if fix.second_score is None else float(fix.second_score),
                   "aligned_by": fix.aligned_by, "search_radius_m": float(fix.search_radius_m)}
            if fix.accepted:
                row["error_m"] = float(math.hypot(fix.north_m - pose.north_m, fix.east_m - pose.east_m))
            rows.append(row)
            if sys.stderr.isatty():
                print(f"\rseed {seed} {cat}: {k + 1}/{trials}   ", end="", file=sys.stderr)
    if sys.stderr.isatty():
        print(file=sys.stderr)
    return rows


def operating_points(rows: list[dict]) -> list[tuple[float, float, float, int, int]]:
    """(min_score, max_second_ratio, true accepted share, wrong accepted, true total) over a grid."""
    pos = [r for r in rows if "error_m" in r and r["score"] is not None]
    n_true_all = sum(1 for r in rows if r["category"] in ("true", "lighting", "occlusion", "far_prediction"))
    out = []
    for ms in np.arange(0.30, 0.96, 0.02):
        for ratio in (0.6, 0.7, 0.8, 0.85, 0.9, 1.0):
            acc = [r for r in pos if r["score"] >= ms and (r["second"] or 0.0) <= ratio * r["score"]]
            good = sum(1 for r in acc if r["error_m"] <= TRUE_M
                       and r["category"] in ("true", "lighting", "occlusion", "far_prediction"))
            wrong = sum(1 for r in acc if r["error_m"] > WRONG_M)
            out.append((round(float(ms), 2), ratio, good / max(1, n_true_all), wrong, n_true_all))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--trials", type=int, default=60, help="frames per category and seed (default 60)")
    ap.add_argument("--map-gap", default="season", choices=GAPS)
    ap.add_argument("--appearance", default="orientation", choices=("intensity", "orientation"))
    ap.add_argument("--categories", default=",".join(CATEGORIES))
    ap.add_argument("--json", type=Path, default=None, help="write every trial's scores as JSON")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    cats = [c for c in args.categories.split(",") if c]
    rows: list[dict] = []
    for seed in parse_seeds(args.seeds):
        rows += collect(seed, args.map_gap, args.appearance, args.trials, cats)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    pos = [r for r in rows if "error_m" in r]
    tru = np.array([r["score"] for r in pos if r["error_m"] <= TRUE_M])
    wro = np.array([r["score"] for r in pos if r["error_m"] > WRONG_M])
    print(f"map gap {args.map_gap}, appearance {args.appearance}: {len(rows)} trials, {len(pos)} correlated")
    for name, v in (("true (<= 1.5 m)", tru), ("wrong (> 3 m)", wro)):
        if v.size:
            print(f"  {name:16s} n={v.size:4d} score p5 {np.percentile(v, 5):.3f} p50 {np.median(v):.3f} "
                  f"p95 {np.percentile(v, 95):.3f} max {v.max():.3f}")
    pts = operating_points(rows)
    safe = [p for p in pts if p[3] == 0]
    best = max(safe, key=lambda p: (p[2], -p[0])) if safe else None
    print("  min_score  second/score  true accepted  wrong")
    for p in pts:
        if p[1] in (0.8, 0.9, 1.0) and round(p[0] * 50) % 2 == 0:
            print(f"  {p[0]:9.2f}  {p[1]:12.2f}  {p[2]:13.2f}  {p[3]:5d}")
    if best is not None:
        print(f"most permissive pair with no wrong match: min_score {best[0]}, max_second_ratio {best[1]}: "
              f"{best[2]:.0%} of {best[4]} true-category trials accepted within {TRUE_M} m")
    per_cat = {}
    for r in rows:
        c = per_cat.setdefault(r["category"], {"n": 0, "correlated": 0})
        c["n"] += 1
        c["correlated"] += "error_m" in r
    print("  correlated per category: " + ", ".join(f"{k} {v['correlated']}/{v['n']}" for k, v in per_cat.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
