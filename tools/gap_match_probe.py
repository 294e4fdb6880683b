"""Across the map gap, which image representation lets a flight frame find its map template?

Renders nadir frames (yaw 0, level, 100 m, the waypoint within 6 m of the nadir) over each
waypoint of the ``paper`` scenario of the given seeds, resamples them to the template's GSD and
north-up grid with the true scale and rotation (so only the appearance differs, not the
alignment), and correlates the map template over a +-12 m window with several preprocessings.
Prints per method: the correlation at the true place (p10 / p50), the best peak more than 2 m
from it relative to the true one (p50 / p90: distinctiveness), and how often the best peak is
within 1 m of the truth.

    .venv/bin/python tools/gap_match_probe.py --seeds 0 --map-gap season

Issue 17 items 2-3: the numbers say whether the matcher fails at finding the place or at
accepting it (a gate calibrated on same-image matches).
"""
import argparse
import math

import cv2
import numpy as np

from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.sim.render import Renderer
from streetnavd.sim.scenarios import build_scenario


def lcn(img, sigma_px=6.0):
    f = img.astype(np.float32)
    mu = cv2.GaussianBlur(f, (0, 0), sigma_px)
    d = f - mu
    sd = np.sqrt(cv2.GaussianBlur(d * d, (0, 0), sigma_px)) + 4.0
    return d / sd

def grad_orient(img, sigma=1.0):
    f = cv2.GaussianBlur(img.astype(np.float32), (0, 0), sigma)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1)
    mag = np.sqrt(gx * gx + gy * gy)
    # doubled angle (polarity-free), weighted by a saturating magnitude
    w = mag / (mag + 20.0)
    ang = np.arctan2(gy, gx)
    return np.dstack([w * np.cos(2 * ang), w * np.sin(2 * ang)]).astype(np.float32)

def grad_orient_signed(img, sigma=1.0):
    f = cv2.GaussianBlur(img.astype(np.float32), (0, 0), sigma)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1)
    mag = np.sqrt(gx * gx + gy * gy)
    w = mag / (mag + 20.0)
    return np.dstack([w * gx / (mag + 1e-6), w * gy / (mag + 1e-6)]).astype(np.float32)

def gradmag(img):
    f = cv2.GaussianBlur(img.astype(np.float32), (0, 0), 1.0)
    gx = cv2.Sobel(f, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(f, cv2.CV_32F, 0, 1)
    m = np.sqrt(gx * gx + gy * gy)
    return m / (m + 20.0)

METHODS = {
    "raw": (lambda x: x.astype(np.float32), cv2.TM_CCOEFF_NORMED),
    "lcn": (lcn, cv2.TM_CCOEFF_NORMED),
    "gradmag": (gradmag, cv2.TM_CCOEFF_NORMED),
    "orient2": (grad_orient, cv2.TM_CCORR_NORMED),
    "orient_signed": (grad_orient_signed, cv2.TM_CCORR_NORMED),
}

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--seeds", default="0", help="comma-separated world seeds (default 0)")
ap.add_argument("--map-gap", default="season", choices=("none", "weeks", "season", "years"))
ap.add_argument("--frames-per-waypoint", type=int, default=4)
args = ap.parse_args()
seeds = [int(x) for x in args.seeds.split(",")]
gap = args.map_gap
cam = CameraModel.default(300, 300)
rng = np.random.default_rng(5)
stats = {m: {"true": [], "ratio": [], "err": []} for m in METHODS}
for seed in seeds:
    sc = build_scenario("paper", seed, map_gap=gap)
    rend = Renderer(sc.world, cam, seed=seed + 3)
    for wp in sc.mission.waypoints:
        tpl = wp.landmark.template
        for k in range(args.frames_per_waypoint):
            dn, de = rng.uniform(-6, 6, 2)
            pose = Pose(wp.north_m + dn, wp.east_m + de, -100.0, 0.0, 0.0, 0.0)
            img = rend.render(pose, t_s=1.0 + k)
            gsd = 100.0 / cam.fx_px
            f = gsd / wp.landmark.gsd_m_px
            big = cv2.resize(img, None, fx=f, fy=f, interpolation=cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR)
            # the waypoint in the resized frame: nadir at the centre (yaw 0: x east, y south)
            g_t = wp.landmark.gsd_m_px
            cx, cy = (big.shape[1] - 1) / 2 - de / g_t, (big.shape[0] - 1) / 2 + dn / g_t
            r = 60  # search +-12 m
            th, tw = tpl.shape
            x0, y0 = round(cx - tw / 2 - r), round(cy - th / 2 - r)
            if x0 < 0 or y0 < 0 or x0 + tw + 2 * r > big.shape[1] or y0 + th + 2 * r > big.shape[0]:
                continue
            for name, (prep, mode) in METHODS.items():
                P = prep(big)
                T = prep(tpl)
                patch = P[y0:y0 + th + 2 * r, x0:x0 + tw + 2 * r]
                res = cv2.matchTemplate(patch, T, mode)
                _, mx, _, loc = cv2.minMaxLoc(res)
                # true location: offset r,r (template centre at cx, cy)
                tx, ty = cx - tw / 2 - x0, cy - th / 2 - y0
                err = math.hypot(loc[0] - tx, loc[1] - ty) * wp.landmark.gsd_m_px
                true_v = float(res[round(ty), round(tx)])
                # second peak away from true by > 10 px
                m2 = res.copy()
                yy, xx = np.mgrid[:res.shape[0], :res.shape[1]]
                m2[(yy - ty) ** 2 + (xx - tx) ** 2 < 100] = -1
                second = float(m2.max())
                stats[name]["true"].append(true_v)
                stats[name]["ratio"].append(second / max(true_v, 1e-6))
                stats[name]["err"].append(err)
for name, st in stats.items():
    t, ra, e = np.array(st["true"]), np.array(st["ratio"]), np.array(st["err"])
    print(f"{gap:7s} {name:14s} n={len(t)} true p10/p50 {np.percentile(t, 10):.3f}/{np.median(t):.3f}  "
          f"second/true p50/p90 {np.median(ra):.3f}/{np.percentile(ra, 90):.3f}  "
          f"peak within 1 m {np.mean(e < 1.0):.2f}")
