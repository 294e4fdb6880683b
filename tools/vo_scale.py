#!/usr/bin/env python3
"""VO's own scale error, leg by leg: the paper scenario's path flown on a script, VO given the
*true* attitude and the true height above the ground under the nadir, so that what is left is
the flat-ground assumption (roofs, trees and cars are not on the ground plane).

    .venv/bin/python tools/vo_scale.py --seed 9 [--flat] [--no-buildings]

Prints, per leg, the true distance and VO's error along and across it (positive along: the
increments came out too long). ``--flat`` removes the relief, ``--no-buildings`` the height map
(buildings, trees, cars), which shows where the error comes from. This is the measurement behind
EstimatorConfig.learn_vo_scale (streetnavd/core/estimator.py).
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
    args = ap.parse_args()

    import cv2
    import numpy as np

    from streetnavd.core.geometry import CameraModel
    from streetnavd.core.vo import VisualOdometry
    from streetnavd.sim.render import Renderer
    from streetnavd.sim.scenarios import build_scenario
    from streetnavd.sim.terrain import RELIEF_STD_M, terrain_for
    from streetnavd.sim.trajectory import FlightProfile, fly_waypoints

    cv2.setNumThreads(1)
    sc = build_scenario("paper", args.seed)
    m, g = sc.mission, sc.mission.guidance
    if args.no_buildings:
        sc.world.height_dm[:] = 0
    terrain = terrain_for(sc.world.config.seed, (m.start_north_m, m.start_east_m),
                          std_m=0.0 if args.flat else RELIEF_STD_M)
    cam = CameraModel.default(300, 300)
    profile = FlightProfile(cruise_speed_m_s=g.cruise_speed_m_s, min_speed_m_s=g.min_speed_m_s,
                            thr1_m=g.thr1_m, thr2_m=g.thr2_m)
    wps = [(w.north_m, w.east_m) for w in m.waypoints]
    truth = fly_waypoints(wps, m.altitude_m, (m.start_north_m, m.start_east_m), m.start_yaw_rad, rate_hz=20.0,
                          profile=profile, seed=args.seed)
    renderer = Renderer(sc.world, cam, seed=args.seed + 1, terrain=terrain)
    vo = VisualOdometry(cam)
    points = [(m.start_north_m, m.start_east_m), *wps]
    leg, prev = 0, None
    acc_vo, acc_true = np.zeros(2), np.zeros(2)
    total_true = total_along = 0.0
    for s in truth:
        p = s.pose
        img = renderer.render(p, t_s=s.t_s, velocity_ned_m_s=s.velocity_ned_m_s)
        agl_m = p.alt_m - terrain.height_m(p.north_m, p.east_m)
        r = vo.step(img, p.roll_rad, p.pitch_rad, p.yaw_rad, agl_m, s.t_s)
        here = np.array([p.north_m, p.east_m])
        if prev is not None and r.ok:
            acc_vo += r.delta_ned_m[:2]
            acc_true += here - prev
        prev = here
        a, b = np.array(points[leg]), np.array(points[leg + 1])
        if np.linalg.norm(here - b) < 2.0:
            u = (b - a) / np.linalg.norm(b - a)
            dist = float(np.linalg.norm(acc_true))
            along = float((acc_vo - acc_true) @ u)
            cross = float((acc_vo - acc_true) @ np.array([-u[1], u[0]]))
            print(f"leg {leg}: {dist:6.1f} m  along {along:+.2f} m ({100 * along / dist:+.2f} %)  cross {cross:+.2f} m",
                  flush=True)
            total_true += dist
            total_along += along
            acc_vo[:], acc_true[:] = 0.0, 0.0
            leg += 1
            if leg + 1 >= len(points):
                break
    if total_true:
        print(f"all legs: {total_true:.1f} m, along {total_along:+.2f} m ({100 * total_along / total_true:+.2f} %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
