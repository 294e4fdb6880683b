#!/usr/bin/env python3
"""The landmark gates measured on real imagery: the OrthoLoC pair (issue 17 items 2-3).

    .venv/bin/python tools/calibrate_real.py [--data DIR] [--trials 200] [--json FILE]

Frames are rendered from the flight day's orthophoto (``urban_residential_DOP.tif``: autumn, soft
light, its own parked cars) through the simulator's camera and sensor model; templates are cut from
the map (``urban_residential_xDOP.tif``: the official survey, summer, hard shadows). The places are
along the tile's main road (a 12.5 m street, see tests/unit/test_planning_real.py) and at its
T-junction. Every gate is open (as in tools/calibrate_gates.py), so that each trial gives a position
and its scores:

- *true* trials: the vehicle within 8 m of a template's place, the prediction 1.5 m (1 sigma) off;
- *wrong* trials: the vehicle over another place of the same road 10-40 m away (a look-alike: the
  same kerbs, other cars and markings) while the prediction says it is at the template's place.

A trial is true when its position is within 1.5 m of the truth and wrong beyond 3 m. Prints both
score distributions and, for a grid of (min_score, max_second_ratio), the true matches accepted and
the wrong ones: the real counterpart of tools/calibrate_gates.py's simulated map gap.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np

from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.core.landmark import LandmarkMatcher
from streetnavd.core.raster import crop_north_up
from streetnavd.planning.orthophoto import load_orthophoto
from streetnavd.sim.city import World
from streetnavd.sim.render import Renderer, SensorEffects

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calibrate_gates import TRUE_M, WRONG_M, open_config, operating_points

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "ortholoc-urban-residential"
MAIN_ROAD_WIDTH_M = 12.5
TEMPLATE_PX, TEMPLATE_GSD_M_PX = 100, 0.2


def road_centre_north_m(east_m: float) -> float:
    """The main road's centre line on both tiles (measured on the map: tests/unit/test_planning_real.py)."""
    return 12.25 + 0.11 * east_m


#: The T-junction (in the side street's mouth) and places along the main road, 3 m either side of
#: its centre line so that a template holds the road and what lines it.
PLACES = [(14.0, 45.8)] + [(road_centre_north_m(e) + dn, e) for e in range(-66, 76, 12) for dn in (-3.0, 3.0)]


def road_yaw_rad(east_m: float) -> float:
    """Flying east along the main road (its centre line rises 0.11 m per metre east)."""
    return math.atan2(1.0, 0.11)


class RealScene:
    """The map, the flight day's world and a camera over it."""

    def __init__(self, data: Path, altitude_m: float = 90.0, seed: int = 0):
        self.map = load_orthophoto(data / "urban_residential_xDOP.tif")
        day = load_orthophoto(data / "urban_residential_DOP.tif")
        self.world = World.from_arrays(day.gray, np.zeros(day.gray.shape, np.uint8), day.raster)
        self.camera = CameraModel.default()
        self.renderer = Renderer(self.world, self.camera, SensorEffects(), seed=seed)
        self.altitude_m = altitude_m

    def template(self, north_m: float, east_m: float) -> np.ndarray:
        return crop_north_up(self.map.gray, self.map.raster, north_m, east_m, TEMPLATE_PX, TEMPLATE_GSD_M_PX)

    def matcher(self, place, config) -> LandmarkMatcher:
        return LandmarkMatcher(self.camera, self.template(*place), TEMPLATE_GSD_M_PX, MAIN_ROAD_WIDTH_M,
                               place[0], place[1], config)


def trial(scene: RealScene, matcher: LandmarkMatcher, place, truth_place, rng: np.random.Generator,
          t_s: float) -> tuple[object, Pose]:
    """One frame over ``truth_place`` (+ up to 8 m) while the prediction puts it over ``place``."""
    off = rng.uniform(-8.0, 8.0, 2)
    alt = scene.altitude_m + rng.uniform(-10.0, 10.0)
    roll, pitch = rng.normal(0.0, math.radians(3.0), 2)
    yaw = road_yaw_rad(truth_place[1]) + rng.normal(0.0, math.radians(5.0))
    pose = Pose(truth_place[0] + off[0], truth_place[1] + off[1], -alt, roll, pitch, yaw)
    img = scene.renderer.render(pose, t_s=t_s)
    pred = np.array([place[0] + off[0], place[1] + off[1]]) + rng.normal(0.0, 1.5, 2)
    ahrs = np.array([roll, pitch, yaw]) + rng.normal(0.0, math.radians(0.3), 3)
    matcher.reset()
    fix = matcher.match(img, *ahrs, alt + rng.normal(0.0, 0.5), pred[0] + (pose.north_m - truth_place[0] - off[0]),
                        pred[1] + (pose.east_m - truth_place[1] - off[1]), np.eye(2) * 1.5**2)
    return fix, pose


def collect(data: Path, trials: int, seed: int = 0) -> list[dict]:
    scene = RealScene(data, seed=seed)
    rng = np.random.default_rng(seed)
    cfg = open_config("orientation")
    matchers = {p: scene.matcher(p, cfg) for p in PLACES}
    rows = []
    for k in range(trials):
        for category in ("true", "look_alike"):
            place = PLACES[rng.integers(len(PLACES))]
            truth_place = place
            if category == "look_alike":
                others = [q for q in PLACES if 10.0 <= abs(q[1] - place[1]) <= 40.0]
                truth_place = others[rng.integers(len(others))]
            fix, pose = trial(scene, matchers[place], place, truth_place, rng, t_s=0.05 * len(rows))
            row = {"category": category, "place": list(place), "reason": fix.reason,
                   "score": float(fix.score), "second": float(fix.second_score), "aligned_by": fix.aligned_by}
            if fix.accepted:
                # The position the correlation gives, against where the vehicle really was.
                row["error_m"] = float(math.hypot(fix.north_m - pose.north_m, fix.east_m - pose.east_m))
            rows.append(row)
        if sys.stderr.isatty():
            print(f"\r{k + 1}/{trials}   ", end="", file=sys.stderr)
    if sys.stderr.isatty():
        print(file=sys.stderr)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the OrthoLoC folder (default: %(default)s)")
    ap.add_argument("--trials", type=int, default=200, help="trials per category (default 200)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None, help="write every trial's scores as JSON")
    args = ap.parse_args()
    if not (args.data / "urban_residential_xDOP.tif").is_file():
        print(f"error: {args.data}: no OrthoLoC tiles there (see ../shared/data/real/)", file=sys.stderr)
        return 2
    cv2.setNumThreads(1)
    rows = collect(args.data, args.trials, args.seed)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    pos = [r for r in rows if "error_m" in r]
    tru = np.array([r["score"] for r in pos if r["error_m"] <= TRUE_M])
    wro = np.array([r["score"] for r in pos if r["error_m"] > WRONG_M])
    print(f"real map gap (OrthoLoC): {len(rows)} trials, {len(pos)} correlated")
    for name, v in (("true (<= 1.5 m)", tru), ("wrong (> 3 m)", wro)):
        if v.size:
            print(f"  {name:16s} n={v.size:4d} score p5 {np.percentile(v, 5):.3f} p50 {np.median(v):.3f} "
                  f"p95 {np.percentile(v, 95):.3f} max {v.max():.3f}")
    for r in rows:  # operating_points counts the categories of tools/calibrate_gates.py
        r["category"] = "true" if r["category"] == "true" else "look_alike"
    pts = operating_points(rows)
    print("  min_score  second/score  true accepted  wrong")
    for p in pts:
        if p[1] in (0.8, 0.9, 1.0) and round(p[0] * 50) % 2 == 0:
            print(f"  {p[0]:9.2f}  {p[1]:12.2f}  {p[2]:13.2f}  {p[3]:5d}")
    reasons: dict[str, int] = {}
    for r in rows:
        reasons[f"{r['category']}:{r['reason']}"] = reasons.get(f"{r['category']}:{r['reason']}", 0) + 1
    print("  outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(reasons.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
