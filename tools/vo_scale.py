#!/usr/bin/env python3
"""VO's own scale error, leg by leg: the paper scenario's path flown on a script, VO given the
*true* attitude and the true height above the ground under the nadir, so that what is left is
the flat-ground assumption (roofs, trees and cars are not on the ground plane) and the relief.

    .venv/bin/python tools/vo_scale.py --seed 9 [--flat] [--no-buildings] [--no-ground-cut]

Prints, per leg, the true distance and VO's error along and across it (positive along: the
increments came out too long). ``--flat`` removes the relief, ``--no-buildings`` the height map
(buildings, trees, cars), which shows where the error comes from; ``--no-ground-cut`` switches off
VoConfig.above_ground_cut_px (the VO as it was before session 5). Code: streetnavd/sim/vo_probe.py.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=9)
    ap.add_argument("--flat", action="store_true", help="no ground relief")
    ap.add_argument("--no-buildings", action="store_true", help="empty height map (everything on the ground)")
    ap.add_argument("--no-ground-cut", action="store_true", help="VO without the above-ground cut")
    args = ap.parse_args()

    import cv2

    from streetnavd.core.geometry import CameraModel
    from streetnavd.core.vo import VoConfig
    from streetnavd.sim.scenarios import build_scenario
    from streetnavd.sim.vo_probe import scripted_frames, vo_leg_errors

    cv2.setNumThreads(1)
    camera = CameraModel.default(300, 300)
    scenario = build_scenario("paper", args.seed)
    frames, points = scripted_frames(scenario, camera, args.seed, flat=args.flat, no_buildings=args.no_buildings)
    config = VoConfig(above_ground_cut_px=0.0) if args.no_ground_cut else VoConfig()
    legs = vo_leg_errors(frames, points, camera, config)
    for e in legs:
        print(f"leg {e.leg}: {e.distance_m:6.1f} m  along {e.along_m:+.2f} m ({e.along_pct:+.2f} %)  "
              f"cross {e.cross_m:+.2f} m")
    total = sum(e.distance_m for e in legs)
    along = sum(e.along_m for e in legs)
    if total:
        print(f"all legs: {total:.1f} m, along {along:+.2f} m ({100 * along / total:+.2f} %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
