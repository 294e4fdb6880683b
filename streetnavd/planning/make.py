"""``landmark make`` end to end: orthophoto + waypoints (or a path) -> templates, mission, preview.

For each waypoint (from ``WPS.csv``, a base mission, or picked along ``--path`` by ``--auto``) a
north-up template is cropped with the same code as the simulator's scenario builder
(:func:`~streetnavd.core.raster.crop_north_up`), rated (:mod:`.scoring`) and, when it has a street
model, written to ``DIR/landmarks/NAME.png``; ``DIR/mission.yaml`` is written with
:func:`~streetnavd.mission.write_mission` and read back with the validator, and ``DIR/preview.png``
shows it all. A waypoint whose score is below ``min_score`` is flown on VO alone (no landmark).
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2

from streetnavd.core.mission import Guidance, Landmark, Mission, Origin, Waypoint
from streetnavd.errors import InputError
from streetnavd.mission import load_mission, write_mission
from streetnavd.planning.orthophoto import Orthophoto, load_orthophoto
from streetnavd.planning.preview import PreviewItem, planning_preview
from streetnavd.planning.scoring import GOOD_SCORE, LandmarkScore, ScoreConfig, score_point
from streetnavd.planning.search import pick_along_path, pick_mapped_junctions, required_margin_m, suggest_nearby
from streetnavd.planning.street_map import read_street_map
from streetnavd.planning.waypoints_csv import PlannedPoint, read_waypoints_csv


@dataclass
class MakeOptions:
    ortho: Path
    out_dir: Path
    waypoints_csv: Path | None = None
    base_mission: Path | None = None  # e.g. from ``mission import``: origin, altitude, guidance, waypoints
    gsd_m_px: float | None = None
    origin_px: tuple[float, float] | None = None
    origin: Origin | None = None
    template_px: int = 100
    template_gsd_m_px: float = 0.2
    suggest: bool = False
    auto: bool = False
    path_ne: list[tuple[float, float]] | None = None
    streets: Path | None = None  # --auto/--suggest: street map (junctions + widths), see planning.street_map
    corridor_m: float = 20.0
    spacing_m: float = 40.0
    count: int | None = None
    min_score: float = GOOD_SCORE
    altitude_m: float | None = None
    name: str | None = None
    #: Also crop and rate a take-off template at the start (mission ``start.landmark``): matched
    #: while climbing, it fixes the position and measures the heading before the first leg.
    start_template: bool = False
    start_template_px: int = 140


@dataclass
class MadeWaypoint:
    name: str
    score: LandmarkScore
    with_landmark: bool
    suggestions: list[LandmarkScore] = field(default_factory=list)


@dataclass
class MakeResult:
    mission: Mission
    mission_path: Path
    preview_path: Path
    waypoints: list[MadeWaypoint]
    ortho: Orthophoto
    candidates: int = 0  # --auto: points rated quickly
    start: MadeWaypoint | None = None  # --start-template: its score (with_landmark: written)

    @property
    def all_good(self) -> bool:
        return all(w.with_landmark for w in self.waypoints) and bool(self.waypoints)


Say = Callable[[str], None]


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _progress(say: Say) -> Callable[[str, int, int], None]:
    last: dict[str, int] = {}

    def report(stage: str, done: int, total: int) -> None:
        step = max(1, total // 4)
        if done == total or done - last.get(stage, 0) >= step:
            last[stage] = done
            say(f"  {stage}: {done}/{total}")

    return report


def make_landmarks(opts: MakeOptions, say: Say = _stderr) -> MakeResult:
    base = load_mission(opts.base_mission) if opts.base_mission is not None else None
    origin = opts.origin or (base.origin if base is not None else None)
    say(f"reading {opts.ortho}")
    ortho = load_orthophoto(opts.ortho, opts.gsd_m_px, opts.origin_px, origin)
    for note in ortho.notes:
        say(f"  {note}")
    origin = origin or ortho.origin
    r = ortho.raster
    say(f"  {r.width_px}x{r.height_px} px at {r.gsd_m_px:.3f} m/px: north {r.north_extent_m[0]:.0f}.."
        f"{r.north_extent_m[1]:.0f} m, east {r.east_extent_m[0]:.0f}..{r.east_extent_m[1]:.0f} m")
    if opts.template_gsd_m_px < r.gsd_m_px * 0.999:
        say(f"  warning: template GSD {opts.template_gsd_m_px:g} m/px is finer than the orthophoto's "
            f"{r.gsd_m_px:.3f} m/px (templates are upsampled)")
    cfg = ScoreConfig(template_px=opts.template_px, template_gsd_m_px=opts.template_gsd_m_px)
    margin = required_margin_m(cfg)
    start = (base.start_north_m, base.start_east_m) if base is not None else (0.0, 0.0)
    junctions = read_street_map(opts.streets) if opts.streets is not None else []

    made: list[MadeWaypoint] = []
    candidates = 0
    if opts.auto:
        path = opts.path_ne or _points_as_path(opts, base, origin, start)
        say(f"auto: picking landmarks within {opts.corridor_m:g} m of a {len(path)}-point path, "
            f"{opts.spacing_m:g} m apart")
        if opts.streets is not None:
            say(f"  {len(junctions)} junctions in {opts.streets}")
            picked, candidates = pick_mapped_junctions(ortho.gray, r, path, junctions, cfg,
                                                       corridor_m=opts.corridor_m, spacing_m=opts.spacing_m,
                                                       count=opts.count, progress=_progress(say))
            say(f"  {candidates} junctions near the path rated, {len(picked)} landmarks picked")
        else:
            say("  no --streets map: searching the imagery for streets (weaker: give a street map if you have one)")
            picked, candidates = pick_along_path(ortho.gray, r, path, cfg, corridor_m=opts.corridor_m,
                                                 spacing_m=opts.spacing_m, count=opts.count,
                                                 progress=_progress(say))
            say(f"  {candidates} junction candidates rated, {len(picked)} landmarks picked")
        if not picked:
            raise InputError(f"{opts.ortho}: no point along the path scores {GOOD_SCORE} or more as a landmark")
        if opts.count is not None and len(picked) < opts.count:
            say(f"  note: only {len(picked)} of the {opts.count} landmarks asked for score well enough this far apart")
        made = [MadeWaypoint(f"lm{i}", s, s.total >= opts.min_score) for i, s in enumerate(picked, start=1)]
    else:
        points = _requested_points(opts, base)
        mapped = junctions if opts.suggest else []
        for k, p in enumerate(points, start=1):
            n, e = p.ned(origin, str(opts.waypoints_csv or opts.base_mission))
            if not ortho.covers(n, e, margin):
                raise InputError(f"{opts.waypoints_csv or opts.base_mission}: line {p.line}: waypoint {p.name} "
                                 f"(N {n:.1f}, E {e:.1f}) is not inside the orthophoto with {margin:.0f} m around it")
            s = score_point(ortho.gray, r, n, e, p.street_width_m, cfg,
                            width_source="csv" if opts.waypoints_csv is not None else "mission")
            say(f"  [{k}/{len(points)}] {p.name}: {s.describe()}")
            for note in s.notes:
                say(f"      {note}")
            mw = MadeWaypoint(p.name, s, s.total >= opts.min_score and s.model is not None)
            if opts.suggest and not mw.with_landmark:
                say(f"      searching for better points near {p.name} ...")
                mw.suggestions = suggest_nearby(ortho.gray, r, n, e, p.street_width_m, cfg, junctions=mapped)
                for q in mw.suggestions:
                    away_m = math.hypot(q.north_m - n, q.east_m - e)
                    say(f"      suggestion: N {q.north_m:.1f} E {q.east_m:.1f} ({away_m:.0f} m away): {q.describe()}")
                if not mw.suggestions:
                    say("      no better point within 20 m")
            made.append(mw)
    for mw in made:
        if opts.auto:
            say(f"  {mw.name}: N {mw.score.north_m:.1f} E {mw.score.east_m:.1f}: {mw.score.describe()}")
    start_made = _rate_start(opts, base, ortho, start, junctions, say) if opts.start_template else None
    return _write(opts, base, origin, start, ortho, made, candidates, say, start_made)


def _rate_start(opts: MakeOptions, base: Mission | None, ortho: Orthophoto, start: tuple[float, float],
                junctions: list, say: Say) -> MadeWaypoint:
    cfg = ScoreConfig(template_px=opts.start_template_px, template_gsd_m_px=opts.template_gsd_m_px)
    margin = required_margin_m(cfg)
    if not ortho.covers(start[0], start[1], margin):
        raise InputError(f"--start-template: the start (N {start[0]:.1f}, E {start[1]:.1f}) is not inside the "
                         f"orthophoto with {margin:.0f} m around it")
    widths: list[float | None] = [None]
    source = "measured"
    if base is not None and base.start_landmark is not None:
        widths, source = [base.start_landmark.street_width_m], "mission"
    else:
        # A junction of the street map at the start: rate it with each of its streets' widths.
        near = [j for j in junctions if math.hypot(j.north_m - start[0], j.east_m - start[1]) < 3.0]
        if near:
            widths, source = sorted(set(near[0].street_widths_m)), "map"
    scores = [score_point(ortho.gray, ortho.raster, start[0], start[1], w, cfg, width_source=source) for w in widths]
    s = max(scores, key=lambda x: x.total)
    ok = s.total >= opts.min_score and s.model is not None
    say(f"  start: {s.describe()} -> {'take-off template' if ok else 'no take-off template (scores too low)'}")
    for note in s.notes:
        say(f"      {note}")
    return MadeWaypoint("start", s, ok)


def _points_as_path(opts: MakeOptions, base: Mission | None, origin: Origin | None,
                    start: tuple[float, float]) -> list[tuple[float, float]]:
    pts = _requested_points(opts, base)
    where = str(opts.waypoints_csv or opts.base_mission)
    return [start, *(p.ned(origin, where) for p in pts)]


def _requested_points(opts: MakeOptions, base: Mission | None) -> list[PlannedPoint]:
    if opts.waypoints_csv is not None:
        return read_waypoints_csv(opts.waypoints_csv)
    if base is not None:
        return [PlannedPoint(w.name, w.north_m, w.east_m, street_width_m=w.landmark.street_width_m
                             if w.landmark else None, line=i) for i, w in enumerate(base.waypoints, start=1)]
    raise InputError("landmark make: give --waypoints WPS.csv, --mission-in FILE, or --auto --path ...")


def _file_stem(name: str, used: set[str]) -> str:
    """A file name for a waypoint's template (its name, made safe and unique)."""
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", name).strip(".") or "wp"
    out, k = stem, 1
    while out.lower() in used:
        k += 1
        out = f"{stem}_{k}"
    used.add(out.lower())
    return out


def _write_template(tpath: Path, s: LandmarkScore, gsd_m_px: float) -> Landmark:
    if not cv2.imwrite(str(tpath), s.template):
        raise InputError(f"{tpath}: cannot write the template")
    return Landmark(tpath.resolve(), gsd_m_px, float(s.street_width_m), s.template)


def _write(opts: MakeOptions, base: Mission | None, origin: Origin | None, start: tuple[float, float],
           ortho: Orthophoto, made: list[MadeWaypoint], candidates: int, say: Say,
           start_made: MadeWaypoint | None = None) -> MakeResult:
    out = opts.out_dir
    lm_dir = out / "landmarks"
    lm_dir.mkdir(parents=True, exist_ok=True)
    waypoints = []
    used: set[str] = set()
    for mw in made:
        s = mw.score
        landmark = None
        if mw.with_landmark and s.template is not None:
            landmark = _write_template(lm_dir / f"{_file_stem(mw.name, used)}.png", s, opts.template_gsd_m_px)
        waypoints.append(Waypoint(mw.name, float(s.north_m), float(s.east_m), landmark))
    start_landmark = base.start_landmark if base is not None else None
    if start_made is not None and start_made.with_landmark and start_made.score.template is not None:
        start_landmark = _write_template(lm_dir / f"{_file_stem('start', used)}.png", start_made.score,
                                         opts.template_gsd_m_px)
    first = waypoints[0]
    yaw = math.atan2(first.east_m - start[1], first.north_m - start[0])
    mission_path = out / "mission.yaml"
    if base is not None:
        mission = replace(base, waypoints=tuple(waypoints), start_landmark=start_landmark, source=mission_path)
        if opts.altitude_m is not None:
            mission = replace(mission, altitude_m=opts.altitude_m)
        if opts.name is not None:
            mission = replace(mission, name=opts.name)
    else:
        mission = Mission(name=opts.name or out.resolve().name, altitude_m=opts.altitude_m or 100.0,
                          waypoints=tuple(waypoints), guidance=Guidance(), origin=origin, start_north_m=start[0],
                          start_east_m=start[1], start_yaw_rad=yaw, start_yaw_known=True,
                          start_landmark=start_landmark, source=mission_path)
    write_mission(mission_path, mission)
    mission = load_mission(mission_path)  # what the daemon will read: must validate
    items = [PreviewItem(mw.name, mw.score, opts.template_px * opts.template_gsd_m_px, tuple(mw.suggestions))
             for mw in made]
    preview_path = out / "preview.png"
    img = planning_preview(ortho.gray, ortho.raster, items, start, opts.path_ne or ())
    if not cv2.imwrite(str(preview_path), img):
        raise InputError(f"{preview_path}: cannot write the preview")
    n_lm = sum(1 for w in made if w.with_landmark)
    say(f"wrote {mission_path} ({len(made)} waypoints, {n_lm} with landmarks), {lm_dir}/, {preview_path}")
    return MakeResult(mission, mission_path, preview_path, made, ortho, candidates, start_made)
