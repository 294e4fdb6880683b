"""Simulation scenarios: a world, a mission over it and its landmark templates.

Scenario ``paper`` mirrors the paper's experiment (section 5): 7 waypoints at street intersections
whose 20 m templates show two long parallel street borders, a path of about 425 m, altitude 100 m,
100x100 px templates at 0.2 m/px (north-up orthophoto crops).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from streetnavd.core.mission import Guidance, Landmark, Mission, Origin, Waypoint
from streetnavd.core.raster import crop_north_up
from streetnavd.core.street_map import StreetMap
from streetnavd.errors import InputError
from streetnavd.mission import write_mission, write_street_map
from streetnavd.sim.city import World, WorldConfig, load_or_generate
from streetnavd.sim.map_gap import MapCapture
from streetnavd.sim.streets import Intersection, border_visibility_m

SCENARIOS = ("paper",)

#: Where the paper's mission is flown (Tomsk, near the authors' university).
PAPER_ORIGIN = Origin(lat_deg=56.4690, lon_deg=84.9480, alt_m=120.0)


@dataclass(frozen=True)
class LandmarkSite:
    """An intersection rated as a landmark: its best street and how long its kerbs stay unbroken."""

    intersection: Intersection
    street: str
    street_width_m: float
    border_runs_m: tuple[float, float]

    @property
    def score_m(self) -> float:
        return min(self.border_runs_m)


@dataclass
class Scenario:
    name: str
    world: World  # the flight day's city: what the camera sees
    mission: Mission
    sites: list[LandmarkSite]
    #: The map survey the templates were cut from (streetnavd.sim.map_gap); ``world`` itself when
    #: ``map_gap`` is "none".
    map_world: World | None = None
    map_gap: str = "none"

    @property
    def map(self) -> World:
        return self.world if self.map_world is None else self.map_world


def rate_sites(world: World, template_m: float = 20.0, margin_m: float = 70.0,
               intersections=None) -> list[LandmarkSite]:
    """Rate every intersection (or those given) by the shorter unbroken kerb of its best street
    inside the template."""
    sites = []
    for inter in world.intersections if intersections is None else intersections:
        if not world.raster.contains(inter.north_m, inter.east_m, margin_m=margin_m):
            continue
        if inter.angle_deg < 35:
            continue  # very acute junctions smear the two streets into one wedge
        best = None
        for name in inter.streets:
            street = world.street(name)
            runs = border_visibility_m(street, world.streets, (inter.north_m, inter.east_m), template_m / 2)
            cand = LandmarkSite(inter, name, street.width_m, runs)
            if best is None or cand.score_m > best.score_m:
                best = cand
        if best is not None:
            sites.append(best)
    return sites


def choose_paper_path(
    sites: list[LandmarkSite],
    rng: np.random.Generator,
    n_waypoints: int = 7,
    target_length_m: float = 425.0,
    min_score_m: float = 5.0,
    leg_m: tuple[float, float] = (35.0, 110.0),
) -> list[LandmarkSite]:
    """A path from (0, 0) through ``n_waypoints`` good sites, as close as possible to the target length."""
    good = [s for s in sites
            if s.score_m >= min_score_m and math.hypot(s.intersection.north_m, s.intersection.east_m) > 1]
    if len(good) < n_waypoints:
        raise InputError(f"world has only {len(good)} usable landmark sites; need {n_waypoints}")
    pos = np.array([[s.intersection.north_m, s.intersection.east_m] for s in good])
    # Distances from the start (row -1) and between sites, computed once rather than in every attempt.
    froms = (*pos, np.zeros(2))
    rel_m = np.array([pos - p for p in froms])
    dist_m = np.array([np.linalg.norm(pos - p, axis=1) for p in froms])
    dist_floor_m = np.maximum(dist_m, 1e-9)
    min_cos = math.cos(math.radians(120))
    in_leg = (dist_m >= leg_m[0]) & (dist_m <= leg_m[1])
    apart = dist_m[:-1] > 30.0
    best: tuple[float, list[int]] | None = None
    tol_m = 10.0
    for _attempt in range(4000):
        path: list[int] = []
        at = -1  # the row of dist_m of where the path is: the start, then its last site
        heading = None
        length = 0.0
        for k in range(n_waypoints):
            cur = pos[at] if path else np.zeros(2)
            d = dist_m[at]
            left = n_waypoints - k - 1  # legs after this one
            ok = in_leg[at].copy()
            # Keep the target length reachable with the legs that remain.
            ok &= (length + d + left * leg_m[0] <= target_length_m + tol_m)
            ok &= (length + d + left * leg_m[1] >= target_length_m - tol_m)
            for j in path:
                ok &= apart[j]
            if heading is not None:
                cosang = (rel_m[at] @ heading) / dist_floor_m[at]
                ok &= cosang > min_cos
            idx = np.flatnonzero(ok)
            if idx.size == 0:
                break
            j = int(rng.choice(idx))
            heading = (pos[j] - cur) / d[j]
            length += float(d[j])
            at = j
            path.append(j)
        if len(path) < n_waypoints:
            continue
        # Length first; among paths of about the right length prefer longer unbroken kerbs.
        cost = abs(length - target_length_m) - 0.5 * float(np.mean([good[j].score_m for j in path]))
        if best is None or cost < best[0]:
            best = (cost, path)
    if best is None:
        raise InputError("no path through the landmark sites satisfies the leg constraints")
    return [good[j] for j in best[1]]


def make_template(world: World, north_m: float, east_m: float, size_px: int = 100, gsd_m_px: float = 0.2) -> np.ndarray:
    """North-up grey template centred on a point; the same crop as ``landmark make`` uses."""
    return crop_north_up(world.ortho_gray, world.raster, north_m, east_m, size_px, gsd_m_px)


#: Relative error of the street map's widths (1 sigma): measured on a 0.2 m/px orthophoto, a
#: 10-20 m street is good to a couple of decimetres. OpenStreetMap width tags are far worse.
MAP_WIDTH_ERROR = 0.015


def build_scenario(
    name: str = "paper",
    seed: int = 0,
    out_dir: Path | None = None,
    altitude_m: float = 100.0,
    template_px: int = 100,
    template_gsd_m_px: float = 0.2,
    world: World | None = None,
    map_gap: str = "none",
) -> Scenario:
    """Generate (or load) the world and the scenario's mission; with ``out_dir`` also write them.

    ``map_gap`` (streetnavd.sim.map_gap): the templates are cut from another capture of the world
    than the one the camera renders; "none" cuts them from the very same image."""
    if name not in SCENARIOS:
        raise InputError(f"unknown scenario {name!r} (known: {', '.join(SCENARIOS)})")
    try:
        capture = MapCapture.for_gap(map_gap, seed)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    world = load_or_generate(WorldConfig(seed=seed)) if world is None else world
    map_world = world if capture is None else load_or_generate(world.config, capture=capture)
    rng = np.random.default_rng(seed + 7919)
    rated = rate_sites(world, template_m=template_px * template_gsd_m_px)
    # Some street plans have no 425 m chain of good junctions under the strict constraints: relax
    # the leg lengths, never the kerb length (5 m = Algorithm 1's 25 px retry length).
    for min_score_m, leg_m in ((5.0, (35.0, 110.0)), (5.0, (30.0, 130.0)), (5.0, (25.0, 150.0))):
        try:
            sites = choose_paper_path(rated, rng, min_score_m=min_score_m, leg_m=leg_m)
            break
        except InputError:
            continue
    else:
        raise InputError(f"seed {seed}: no 7-waypoint path of about 425 m through good landmark sites")
    waypoints = []
    lm_dir = (out_dir / "landmarks") if out_dir is not None else None
    if lm_dir is not None:
        lm_dir.mkdir(parents=True, exist_ok=True)
    for i, site in enumerate(sites, start=1):
        n, e = site.intersection.north_m, site.intersection.east_m
        tpl = make_template(map_world, n, e, template_px, template_gsd_m_px)
        tpath = (lm_dir / f"wp{i}.png") if lm_dir is not None else Path(f"landmarks/wp{i}.png")
        if lm_dir is not None and not cv2.imwrite(str(tpath), tpl):
            raise OSError(f"cannot write {tpath}")
        landmark = Landmark(template_path=tpath.resolve() if lm_dir is not None else tpath,
                            gsd_m_px=template_gsd_m_px, street_width_m=site.street_width_m, template=tpl)
        waypoints.append(Waypoint(name=f"wp{i}", north_m=n, east_m=e, landmark=landmark))
    first = waypoints[0]
    start_landmark = _start_landmark(world, map_world, lm_dir, template_gsd_m_px)
    # The street map a user would take from OpenStreetMap: centre lines, and widths measured on
    # the orthophoto (MAP_WIDTH_ERROR: a map is not the world, see docs/reference.md).
    data = world.metadata()
    wrng = np.random.default_rng([seed, 4099])
    for st in data["streets"]:
        st["width_m"] = round(float(st["width_m"]) * (1.0 + MAP_WIDTH_ERROR * float(wrng.normal())), 2)
    street_map = StreetMap.from_data(data, f"world seed {world.config.seed}")
    streets_path = None
    if out_dir is not None:
        streets_path = (out_dir / "streets.json").resolve()
        write_street_map(streets_path, street_map)
    mission = Mission(
        name=f"{name}-seed{seed}",
        altitude_m=altitude_m,
        waypoints=tuple(waypoints),
        guidance=Guidance(),
        origin=PAPER_ORIGIN,
        start_north_m=0.0,
        start_east_m=0.0,
        start_yaw_rad=math.atan2(first.east_m, first.north_m),
        start_yaw_known=True,
        start_landmark=start_landmark,
        source=(out_dir / "mission.yaml") if out_dir is not None else None,
        street_map=street_map,
        streets_path=streets_path,
    )
    if out_dir is not None:
        write_mission(out_dir / "mission.yaml", mission)
    return Scenario(name=name, world=world, mission=mission, sites=sites,
                    map_world=None if capture is None else map_world, map_gap=map_gap)


#: The take-off template is larger than the waypoints' (the start is the main avenue crossing,
#: whose carriageway alone is ~20 m wide): matched while climbing over it, from ~70 m up.
START_TEMPLATE_PX = 140


def _start_landmark(world: World, map_world: World, lm_dir: Path | None, gsd_m_px: float) -> Landmark | None:
    """A template of the take-off point (0, 0) when it is an intersection, rated like the waypoints
    (cut from the map survey ``map_world``)."""
    at_start = [x for x in world.intersections if math.hypot(x.north_m, x.east_m) < 1.0]
    if not at_start:
        return None
    sites = rate_sites(world, template_m=START_TEMPLATE_PX * gsd_m_px, margin_m=0.0, intersections=at_start)
    width = sites[0].street_width_m if sites else max(world.street(n).width_m for n in at_start[0].streets)
    tpl = make_template(map_world, 0.0, 0.0, START_TEMPLATE_PX, gsd_m_px)
    tpath = (lm_dir / "start.png") if lm_dir is not None else Path("landmarks/start.png")
    if lm_dir is not None and not cv2.imwrite(str(tpath), tpl):
        raise OSError(f"cannot write {tpath}")
    return Landmark(template_path=tpath.resolve() if lm_dir is not None else tpath, gsd_m_px=gsd_m_px,
                    street_width_m=width, template=tpl)
