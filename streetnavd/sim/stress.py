"""Wrong-match stress campaign for the landmark matcher (issue 8, item 5).

Every trial renders a frame from a known pose over the synthetic city, hands it to the matcher of
one landmark with a prediction, and checks what the matcher did against the truth. A fix that is
accepted with a position error over ``wrong_m`` (3 m) is a **wrong fix**: the defence is that
there are none, whatever the campaign throws at it. Categories:

- ``true``: frames within 20 m of the landmark, any yaw, up to 7 deg tilt, prediction off by
  ~2 m (sigma 2 m): the control group (these should be accepted, and right);
- ``look_alike``: frames over *another* intersection with a street of the same width, with a
  prediction that puts it where the landmark would be (what a drifted estimate does);
- ``far_prediction``: frames near the landmark, but the prediction 8-15 m off while claiming
  1.5 m sigma: the fix is inconsistent with the filter, the innovation gate must catch it;
- ``lighting``: exposure, gamma, offset and a brightness gradient (cloud edge);
- ``occlusion``: cars, a bus and a tree canopy drawn over the frame, kerbs included;
- ``away``: frames over no intersection at all (mid-block, roofs), predicted at the landmark.

Pure computation over the simulator; the command-line front end is ``tools/stress_landmarks.py``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import cv2
import numpy as np

from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.core.landmark import LandmarkMatcher

CATEGORIES = ("true", "look_alike", "far_prediction", "lighting", "occlusion", "away")
ALT_M = 100.0


@dataclass
class CategoryCounts:
    trials: int = 0
    accepted: int = 0
    wrong: int = 0  # accepted with error > wrong_m
    max_accepted_error_m: float = 0.0
    reasons: Counter = field(default_factory=Counter)

    def as_dict(self) -> dict:
        return {"trials": self.trials, "accepted": self.accepted, "wrong": self.wrong,
                "max_accepted_error_m": round(self.max_accepted_error_m, 3), "rejections": dict(self.reasons)}


@dataclass
class StressReport:
    wrong_m: float
    categories: dict[str, CategoryCounts] = field(default_factory=lambda: {c: CategoryCounts() for c in CATEGORIES})

    @property
    def wrong(self) -> int:
        return sum(c.wrong for c in self.categories.values())

    def as_dict(self) -> dict:
        return {"wrong_fix_threshold_m": self.wrong_m, "wrong_fixes": self.wrong,
                "categories": {k: v.as_dict() for k, v in self.categories.items()}}

    def lines(self) -> list[str]:
        out = [f"{'category':15s} {'trials':>6s} {'accepted':>8s} {'wrong':>5s} {'max err m':>9s}  rejections"]
        for name, c in self.categories.items():
            rej = ", ".join(f"{k} {v}" for k, v in c.reasons.most_common())
            out.append(f"{name:15s} {c.trials:6d} {c.accepted:8d} {c.wrong:5d} {c.max_accepted_error_m:9.2f}  {rej}")
        out.append(f"wrong fixes (accepted with error > {self.wrong_m} m): {self.wrong}")
        return out


def _tilt(rng: np.random.Generator) -> tuple[float, float]:
    t, a = math.radians(7.0) * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
    return t * math.cos(a), t * math.sin(a)


def relit(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Exposure, gamma, offset and a gradient of illumination across the frame (a cloud edge)."""
    f = img.astype(np.float32) / 255.0
    gain, gamma, offset = rng.uniform(0.45, 1.6), rng.uniform(0.6, 1.7), rng.uniform(-30, 30)
    a = rng.uniform(0, 2 * math.pi)
    yy, xx = np.mgrid[0: img.shape[0], 0: img.shape[1]]
    grad = 1.0 + 0.35 * ((xx - img.shape[1] / 2) * math.cos(a) + (yy - img.shape[0] / 2) * math.sin(a)) / (
        img.shape[1] / 2)
    return np.clip(255.0 * f**gamma * gain * grad + offset, 0, 255).astype(np.uint8)


def occluded(img: np.ndarray, rng: np.random.Generator, gsd_m_px: float) -> np.ndarray:
    """Cars (4.5 x 1.8 m), a bus (12 x 2.6 m) and a tree canopy (6-9 m) drawn over the frame."""
    out = img.copy()
    h, w = img.shape

    def box(length_m: float, width_m: float) -> None:
        c = (float(rng.uniform(0, w)), float(rng.uniform(0, h)))
        size = (length_m / gsd_m_px, width_m / gsd_m_px)
        pts = cv2.boxPoints((c, size, float(rng.uniform(0, 180)))).astype(np.int32)
        cv2.fillConvexPoly(out, pts, int(rng.choice([25, 60, 140, 200, 235])))

    for _ in range(int(rng.integers(4, 10))):
        box(4.5, 1.8)
    box(12.0, 2.6)
    r_px = int(rng.uniform(3.0, 4.5) / gsd_m_px)
    canopy = np.zeros_like(out)
    cv2.circle(canopy, (int(rng.uniform(0, w)), int(rng.uniform(0, h))), r_px, 255, -1)
    leaves = rng.normal(70, 18, out.shape).clip(0, 255).astype(np.uint8)
    out[canopy > 0] = leaves[canopy > 0]
    return out


class StressCampaign:
    """Runs the trials of :data:`CATEGORIES` on one scenario (a world and its landmark mission)."""

    def __init__(self, scenario, camera: CameraModel | None = None, render_seed: int = 31,
                 wrong_m: float = 3.0, matcher_factory: Callable | None = None):
        from streetnavd.sim.render import Renderer

        self.scenario = scenario
        self.camera = camera or CameraModel.default(300, 300)
        self.renderer = Renderer(scenario.world, self.camera, seed=render_seed)
        self.wrong_m = wrong_m
        factory = matcher_factory or (lambda cam, wp: LandmarkMatcher(
            cam, wp.landmark.template, wp.landmark.gsd_m_px, wp.landmark.street_width_m, wp.north_m, wp.east_m))
        self.waypoints = [wp for wp in scenario.mission.waypoints if wp.landmark is not None]
        self.matchers = [factory(self.camera, wp) for wp in self.waypoints]
        self._t = 0.0

    # ---- poses ------------------------------------------------------------------------------------

    def _others(self, min_dist_m: float = 40.0):
        world = self.scenario.world
        wps = [(wp.north_m, wp.east_m) for wp in self.waypoints]
        return [x for x in world.intersections if world.raster.contains(x.north_m, x.east_m, margin_m=60)
                and min(math.hypot(x.north_m - n, x.east_m - e) for n, e in wps) > min_dist_m]

    def _near_pose(self, wp, rng) -> Pose:
        r, a = 20.0 * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
        roll, pitch = _tilt(rng)
        return Pose(wp.north_m + r * math.cos(a), wp.east_m + r * math.sin(a), -ALT_M, roll, pitch,
                    rng.uniform(-math.pi, math.pi))

    def _away_pose(self, rng) -> Pose:
        world = self.scenario.world
        pts = np.array([(x.north_m, x.east_m) for x in world.intersections])
        for _ in range(200):
            n, e = rng.uniform(-200, 200, 2)
            if world.raster.contains(n, e, margin_m=60) and np.min(np.hypot(pts[:, 0] - n, pts[:, 1] - e)) > 30:
                roll, pitch = _tilt(rng)
                return Pose(float(n), float(e), -ALT_M, roll, pitch, rng.uniform(-math.pi, math.pi))
        raise RuntimeError("no point far from every intersection")

    # ---- trials -----------------------------------------------------------------------------------

    def _render(self, pose: Pose) -> np.ndarray:
        self._t += 0.1
        return self.renderer.render(pose, t_s=self._t)

    def _match(self, i: int, img: np.ndarray, pose: Pose, pred_ne, pred_yaw: float, sigma_m: float):
        m = self.matchers[i]
        m.reset()
        return m.match(img, pose.roll_rad, pose.pitch_rad, pred_yaw, ALT_M, pred_ne[0], pred_ne[1],
                       np.eye(2) * sigma_m**2)

    def _trial(self, category: str, i: int, rng) -> tuple[object, Pose]:
        wp = self.waypoints[i]
        if category == "look_alike":
            world = self.scenario.world
            width = wp.landmark.street_width_m
            sites = getattr(self.scenario, "sites", None)
            az_l = world.street(sites[i].street).azimuth_rad if sites else 0.0
            same = [(x, s) for x in self._others() for s in x.streets
                    if abs(world.street(s).width_m / width - 1) < 0.1] or [(x, x.streets[0]) for x in self._others()]
            x, s = same[rng.integers(len(same))]
            d_az = math.remainder(az_l - world.street(s).azimuth_rad, math.pi)
            r, a = 8.0 * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
            off = np.array([r * math.cos(a), r * math.sin(a)])
            roll, pitch = _tilt(rng)
            pose = Pose(x.north_m + off[0], x.east_m + off[1], -ALT_M, roll, pitch, rng.uniform(-math.pi, math.pi))
            c, sn = math.cos(d_az), math.sin(d_az)
            pred = (wp.north_m + c * off[0] - sn * off[1], wp.east_m + sn * off[0] + c * off[1])
            return self._match(i, self._render(pose), pose, pred, pose.yaw_rad + d_az, 5.0), pose
        if category == "away":
            pose = self._away_pose(rng)
            e = rng.normal(0.0, 3.0, 2)
            pred = (wp.north_m + e[0], wp.east_m + e[1])
            return self._match(i, self._render(pose), pose, pred, pose.yaw_rad + math.radians(2.0), 5.0), pose
        pose = self._near_pose(wp, rng)
        img = self._render(pose)
        sigma = 2.0
        e = rng.normal(0.0, sigma, 2)
        if category == "far_prediction":
            d, a = rng.uniform(8.0, 15.0), rng.uniform(0, 2 * math.pi)
            e = np.array([d * math.cos(a), d * math.sin(a)])
            sigma = 1.5
        elif category == "lighting":
            img = relit(img, rng)
        elif category == "occlusion":
            img = occluded(img, rng, ALT_M / self.camera.fx_px)
        pred = (pose.north_m + e[0], pose.east_m + e[1])
        return self._match(i, img, pose, pred, pose.yaw_rad + math.radians(2.0), sigma), pose

    def run(self, trials_per_category: int, seed: int = 0, categories: Iterable[str] = CATEGORIES,
            progress: Callable[[int, int], None] | None = None) -> StressReport:
        rng = np.random.default_rng(seed)
        report = StressReport(self.wrong_m)
        cats = list(categories)
        total, done = trials_per_category * len(cats), 0
        for cat in cats:
            counts = report.categories[cat]
            for k in range(trials_per_category):
                fix, pose = self._trial(cat, k % len(self.waypoints), rng)
                counts.trials += 1
                if fix.accepted:
                    err = math.hypot(fix.north_m - pose.north_m, fix.east_m - pose.east_m)
                    counts.accepted += 1
                    counts.max_accepted_error_m = max(counts.max_accepted_error_m, err)
                    counts.wrong += err > self.wrong_m
                else:
                    counts.reasons[fix.reason] += 1
                done += 1
                if progress is not None:
                    progress(done, total)
        report.categories = {c: report.categories[c] for c in cats}
        return report
