"""VO's own error leg by leg, with everything else exact (tools/vo_scale.py, tests/unit/test_vo_scale.py).

The scenario's path is flown on a script and rendered; VO is given the *true* attitude and the
true height above the ground under the nadir, so what it gets wrong is its own: the flat-ground
assumption (roofs, trees and cars are not on the ground plane) and the relief under the footprint.
The frames are rendered once and can be run through several VO configurations.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from streetnavd.core.geometry import CameraModel
from streetnavd.core.vo import VisualOdometry, VoConfig
from streetnavd.sim.render import Renderer
from streetnavd.sim.scenarios import Scenario
from streetnavd.sim.terrain import RELIEF_STD_M, terrain_for
from streetnavd.sim.trajectory import TruthSample, fly_mission


@dataclass(frozen=True)
class ScriptedFrame:
    truth: TruthSample
    agl_m: float  # true height above the ground under the nadir
    image: np.ndarray
    leg: int  # index of the leg being flown (0: start to the first waypoint)


@dataclass(frozen=True)
class LegError:
    leg: int
    distance_m: float
    along_m: float  # VO minus truth along the leg (> 0: the increments came out too long)
    cross_m: float

    @property
    def along_pct(self) -> float:
        return 100.0 * self.along_m / self.distance_m if self.distance_m > 0 else float("nan")


def scripted_frames(scenario: Scenario, camera: CameraModel, seed: int, flat: bool = False,
                    no_buildings: bool = False, rate_hz: float = 20.0, max_legs: int | None = None,
                    progress: Callable[[int], None] | None = None) -> tuple[list[ScriptedFrame], list[tuple]]:
    """Render the scenario's path; returns the frames and the leg end points (start first).

    ``no_buildings`` empties the world's height map in place (the caller's world is changed)."""
    m = scenario.mission
    if no_buildings:
        scenario.world.height_dm[:] = 0
    terrain = terrain_for(scenario.world.config.seed, (m.start_north_m, m.start_east_m),
                          std_m=0.0 if flat else RELIEF_STD_M)
    points = [(m.start_north_m, m.start_east_m)] + [(w.north_m, w.east_m) for w in m.waypoints]
    n_legs = len(points) - 1 if max_legs is None else min(max_legs, len(points) - 1)
    truth = fly_mission(m, rate_hz=rate_hz, seed=seed)
    renderer = Renderer(scenario.world, camera, seed=seed + 1, terrain=terrain)
    frames: list[ScriptedFrame] = []
    leg = 0
    for s in truth:
        p = s.pose
        here = np.array([p.north_m, p.east_m])
        frames.append(ScriptedFrame(s, p.alt_m - float(terrain.height_m(p.north_m, p.east_m)),
                                    renderer.render(p, t_s=s.t_s, velocity_ned_m_s=s.velocity_ned_m_s), leg))
        if progress is not None:
            progress(len(frames))
        if np.linalg.norm(here - np.array(points[leg + 1])) < 2.0:
            leg += 1
            if leg >= n_legs:
                break
    return frames, points[: n_legs + 1]


def vo_leg_errors(frames: list[ScriptedFrame], points: list[tuple], camera: CameraModel,
                  config: VoConfig | None = None) -> list[LegError]:
    """Run VO over the frames (exact attitude and height); its error on each leg."""
    vo = VisualOdometry(camera, VoConfig() if config is None else config)
    acc_vo, acc_true = np.zeros(2), np.zeros(2)
    prev = None
    out: list[LegError] = []
    for k, fr in enumerate(frames):
        p = fr.truth.pose
        r = vo.step(fr.image, p.roll_rad, p.pitch_rad, p.yaw_rad, fr.agl_m, fr.truth.t_s)
        here = np.array([p.north_m, p.east_m])
        if prev is not None and r.ok:
            acc_vo += r.delta_ned_m[:2]
            acc_true += here - prev
        prev = here
        if k + 1 == len(frames) or frames[k + 1].leg != fr.leg:
            a, b = np.array(points[fr.leg]), np.array(points[fr.leg + 1])
            u = (b - a) / np.linalg.norm(b - a)
            err = acc_vo - acc_true
            out.append(LegError(fr.leg, float(np.linalg.norm(acc_true)), float(err @ u),
                                float(err @ np.array([-u[1], u[0]]))))
            acc_vo, acc_true = np.zeros(2), np.zeros(2)
    return out
