"""Mission files (FORMATS.md section 2): loaded and validated once, typed, unknown keys rejected.

Waypoints are given in local NED or as lat/lon (converted through the mission origin, WGS84, with
pymap3d). Landmark templates are resolved relative to the mission file and read at load time, so
a missing or unreadable template is an error on the ground, not in flight.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from streetnavd.core.mission import Guidance, Landmark, Mission, Origin, Waypoint, landmark_slots
from streetnavd.core.street_map import StreetMap
from streetnavd.errors import ValidationError
from streetnavd.schema import Checker, load_yaml_file

__all__ = [
    "Guidance", "Landmark", "Mission", "Origin", "Waypoint", "geodetic_to_ned", "landmark_slots", "load_mission",
    "mission_to_dict", "ned_to_geodetic", "parse_mission", "write_mission", "write_street_map",
]

#: Template sides below this many pixels cannot hold two borders of a street and a texture.
MIN_TEMPLATE_PX = 16
#: Waypoints farther than this from the origin are refused: the mission frame is a flat local
#: NED plane (and no multicopter flies a 50 km mission on one battery).
MAX_RANGE_M = 50_000.0


def load_mission(path: str | os.PathLike) -> Mission:
    """Load and validate a mission file; raises :class:`ValidationError` listing every problem."""
    path = Path(path)
    data = load_yaml_file(path)
    return parse_mission(data, source=path)


def parse_mission(data: Any, source: Path) -> Mission:
    chk = Checker(str(source))
    base_dir = source.parent
    top = chk.mapping(data, "", {"altitude_m", "waypoints"}, {"name", "origin", "start", "guidance", "streets"})
    if top is None:
        raise ValidationError(str(source), chk.errors)

    name = chk.string(top["name"], "name") if "name" in top else source.stem
    altitude = chk.number(top.get("altitude_m"), "altitude_m", positive=True) if "altitude_m" in top else None

    origin = None
    if "origin" in top:
        o = chk.mapping(top["origin"], "origin", {"lat_deg", "lon_deg"}, {"alt_m"})
        if o is not None:
            lat = chk.number(o.get("lat_deg"), "origin.lat_deg", minimum=-90, maximum=90) if "lat_deg" in o else None
            lon = chk.number(o.get("lon_deg"), "origin.lon_deg", minimum=-180, maximum=180) if "lon_deg" in o else None
            alt = chk.number(o["alt_m"], "origin.alt_m") if "alt_m" in o else 0.0
            if lat is not None and lon is not None and alt is not None:
                origin = Origin(lat, lon, alt)

    start_n = start_e = start_yaw = 0.0
    start_yaw_known = False
    start_landmark = None
    if "start" in top:
        s = chk.mapping(top["start"], "start", set(), {"north_m", "east_m", "yaw_deg", "landmark"})
        if s is not None:
            start_n = _num_or(chk, s, "north_m", "start", 0.0)
            start_e = _num_or(chk, s, "east_m", "start", 0.0)
            yaw_deg = _num_or(chk, s, "yaw_deg", "start", 0.0)
            start_yaw = math.radians(yaw_deg)
            start_yaw_known = "yaw_deg" in s
            if "landmark" in s:
                start_landmark = _parse_landmark(chk, s["landmark"], "start.landmark", base_dir)

    guidance = Guidance()
    if "guidance" in top:
        g = chk.mapping(
            top["guidance"], "guidance", set(),
            {"cruise_speed_m_s", "min_speed_m_s", "thr1_m", "thr2_m", "on_complete"},
        )
        if g is not None:
            vals = {}
            for key in ("cruise_speed_m_s", "min_speed_m_s", "thr1_m", "thr2_m"):
                if key in g:
                    v = chk.number(g[key], f"guidance.{key}", positive=True)
                    if v is not None:
                        vals[key] = v
            if "on_complete" in g:
                oc = chk.string(g["on_complete"], "guidance.on_complete", choices=("hover", "land"))
                if oc is not None:
                    vals["on_complete"] = oc
            guidance = Guidance(**vals)
            if guidance.min_speed_m_s > guidance.cruise_speed_m_s:
                chk.error("guidance.min_speed_m_s", "must not exceed guidance.cruise_speed_m_s")
            if guidance.thr2_m >= guidance.thr1_m:
                chk.error("guidance.thr2_m", "must be smaller than guidance.thr1_m")

    street_map = streets_path = None
    if "streets" in top:
        rel = chk.string(top["streets"], "streets")
        if rel is not None:
            streets_path = (base_dir / rel).resolve()
            try:
                street_map = StreetMap.from_data(json.loads(streets_path.read_text(encoding="utf-8")),
                                                 str(streets_path))
            except FileNotFoundError:
                chk.error("streets", f"no such file: {streets_path}")
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                chk.error("streets", f"not a readable JSON street map ({streets_path}): {exc}")
            except ValueError as exc:
                chk.error("streets", str(exc))

    waypoints: list[Waypoint] = []
    wps = top.get("waypoints")
    if "waypoints" in top:
        if not isinstance(wps, list):
            chk.error("waypoints", "must be a list of waypoints")
        elif not wps:
            chk.error("waypoints", "must not be empty")
        else:
            seen: dict[str, int] = {}
            for i, raw in enumerate(wps):
                wp = _parse_waypoint(chk, raw, f"waypoints[{i}]", origin, base_dir, "origin" in top)
                if wp is None:
                    continue
                if wp.name in seen:
                    chk.error(f"waypoints[{i}].name", f"duplicate name {wp.name!r} (also waypoints[{seen[wp.name]}])")
                else:
                    seen[wp.name] = i
                waypoints.append(wp)

    if chk.errors:
        raise ValidationError(str(source), chk.errors)
    if name is None or altitude is None:  # unreachable: both were reported as errors above
        raise ValidationError(str(source), chk.errors)
    return Mission(
        name=name,
        altitude_m=altitude,
        waypoints=tuple(waypoints),
        guidance=guidance,
        origin=origin,
        start_north_m=start_n,
        start_east_m=start_e,
        start_yaw_rad=start_yaw,
        start_yaw_known=start_yaw_known,
        start_landmark=start_landmark,
        source=source,
        street_map=street_map,
        streets_path=streets_path if street_map is not None else None,
    )


def _num_or(chk: Checker, mapping: dict, key: str, path: str, default: float) -> float:
    if key not in mapping:
        return default
    v = chk.number(mapping[key], f"{path}.{key}")
    return default if v is None else v


def _parse_waypoint(
    chk: Checker, raw: Any, path: str, origin: Origin | None, base_dir: Path, origin_given: bool
) -> Waypoint | None:
    w = chk.mapping(raw, path, {"name"}, {"north_m", "east_m", "lat_deg", "lon_deg", "landmark"})
    if w is None:
        return None
    n_errors = len(chk.errors)
    name = chk.string(w["name"], f"{path}.name") if "name" in w else None
    has_ned = "north_m" in w or "east_m" in w
    has_geo = "lat_deg" in w or "lon_deg" in w
    north = east = None
    if has_ned and has_geo:
        chk.error(path, "give north_m/east_m or lat_deg/lon_deg, not both")
    elif has_ned:
        for key in ("north_m", "east_m"):
            if key not in w:
                chk.error(f"{path}.{key}", "is required with " + ("east_m" if key == "north_m" else "north_m"))
        lim = MAX_RANGE_M
        north = chk.number(w["north_m"], f"{path}.north_m", minimum=-lim, maximum=lim) if "north_m" in w else None
        east = chk.number(w["east_m"], f"{path}.east_m", minimum=-lim, maximum=lim) if "east_m" in w else None
    elif has_geo:
        for key in ("lat_deg", "lon_deg"):
            if key not in w:
                chk.error(f"{path}.{key}", "is required with " + ("lon_deg" if key == "lat_deg" else "lat_deg"))
        lat = chk.number(w["lat_deg"], f"{path}.lat_deg", minimum=-90, maximum=90) if "lat_deg" in w else None
        lon = chk.number(w["lon_deg"], f"{path}.lon_deg", minimum=-180, maximum=180) if "lon_deg" in w else None
        if origin is None:
            if not origin_given:
                chk.error(f"{path}.lat_deg", "lat/lon waypoints need a mission origin (origin.lat_deg/lon_deg)")
        elif lat is not None and lon is not None:
            north, east = geodetic_to_ned(lat, lon, origin)
            if math.hypot(north, east) > MAX_RANGE_M:
                chk.error(f"{path}.lat_deg", f"is {math.hypot(north, east) / 1000:.0f} km from the origin (at most "
                                             f"{MAX_RANGE_M / 1000:.0f} km: the local NED frame is flat)")
    else:
        chk.error(path, "needs a position: north_m/east_m or lat_deg/lon_deg")

    landmark = None
    if "landmark" in w:
        landmark = _parse_landmark(chk, w["landmark"], f"{path}.landmark", base_dir)
    if len(chk.errors) > n_errors or name is None or north is None or east is None:
        return None
    return Waypoint(name=name, north_m=north, east_m=east, landmark=landmark)


def _parse_landmark(chk: Checker, raw: Any, path: str, base_dir: Path) -> Landmark | None:
    lm = chk.mapping(raw, path, {"template", "gsd_m_px", "street_width_m"}, set())
    if lm is None:
        return None
    gsd = chk.number(lm["gsd_m_px"], f"{path}.gsd_m_px", positive=True) if "gsd_m_px" in lm else None
    width = (
        chk.number(lm["street_width_m"], f"{path}.street_width_m", positive=True) if "street_width_m" in lm else None
    )
    template = None
    tpath = None
    if "template" in lm:
        rel = chk.string(lm["template"], f"{path}.template")
        if rel is not None:
            tpath = (base_dir / rel).resolve() if not Path(rel).is_absolute() else Path(rel)
            template = _read_template(chk, tpath, f"{path}.template")
    if gsd is None or width is None or template is None or tpath is None:
        return None
    return Landmark(template_path=tpath, gsd_m_px=gsd, street_width_m=width, template=template)


def _read_template(chk: Checker, path: Path, field_path: str) -> np.ndarray | None:
    if not path.is_file():
        chk.error(field_path, f"template file not found: {path}")
        return None
    try:
        buf = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        chk.error(field_path, f"cannot read template {path}: {exc}")
        return None
    img = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE) if buf.size else None
    if img is None:
        chk.error(field_path, f"not a readable image: {path}")
        return None
    if min(img.shape[:2]) < MIN_TEMPLATE_PX:
        chk.error(field_path,
                  f"template is {img.shape[1]}x{img.shape[0]} px; needs at least {MIN_TEMPLATE_PX} px a side")
        return None
    return img


def geodetic_to_ned(lat_deg: float, lon_deg: float, origin: Origin) -> tuple[float, float]:
    """Horizontal NED (m) of a WGS84 point at the origin's height."""
    import pymap3d

    n, e, _d = pymap3d.geodetic2ned(lat_deg, lon_deg, origin.alt_m, origin.lat_deg, origin.lon_deg, origin.alt_m)
    return float(n), float(e)


def ned_to_geodetic(north_m: float, east_m: float, origin: Origin) -> tuple[float, float]:
    import pymap3d

    lat, lon, _h = pymap3d.ned2geodetic(north_m, east_m, 0.0, origin.lat_deg, origin.lon_deg, origin.alt_m)
    return float(lat), float(lon)


# ---------------------------------------------------------------------------------------------
# Writing


def mission_to_dict(mission: Mission, relative_to: Path | None = None) -> dict:
    """Plain data for YAML; template paths are made relative to ``relative_to`` where possible."""
    out: dict[str, Any] = {"name": mission.name}
    if mission.origin is not None:
        out["origin"] = {"lat_deg": mission.origin.lat_deg, "lon_deg": mission.origin.lon_deg,
                         "alt_m": mission.origin.alt_m}
    out["altitude_m"] = mission.altitude_m
    out["start"] = {"north_m": mission.start_north_m, "east_m": mission.start_east_m}
    if mission.start_yaw_known:
        out["start"]["yaw_deg"] = math.degrees(mission.start_yaw_rad)
    if mission.start_landmark is not None:
        out["start"]["landmark"] = _landmark_dict(mission.start_landmark, relative_to)
    g = mission.guidance
    out["guidance"] = {"cruise_speed_m_s": g.cruise_speed_m_s, "min_speed_m_s": g.min_speed_m_s,
                       "thr1_m": g.thr1_m, "thr2_m": g.thr2_m, "on_complete": g.on_complete}
    wps = []
    for w in mission.waypoints:
        # Full precision: a written mission must load back as the same numbers (a replay of a
        # recording must see exactly the waypoints the flight saw).
        item: dict[str, Any] = {"name": w.name, "north_m": float(w.north_m), "east_m": float(w.east_m)}
        if w.landmark is not None:
            item["landmark"] = _landmark_dict(w.landmark, relative_to)
        wps.append(item)
    out["waypoints"] = wps
    if mission.streets_path is not None:
        sp = mission.streets_path
        if relative_to is not None:
            with contextlib.suppress(ValueError):
                sp = Path(os.path.relpath(sp, relative_to))
        out["streets"] = sp.as_posix()
    return out




def landmark_dicts(data: dict[str, Any]) -> list[dict[str, Any]]:
    """The ``landmark`` mappings of :func:`mission_to_dict` output, in :func:`landmark_slots` order."""
    out = [data["start"]["landmark"]] if "landmark" in data.get("start", {}) else []
    return out + [w["landmark"] for w in data["waypoints"] if "landmark" in w]


def _landmark_dict(lm: Landmark, relative_to: Path | None) -> dict[str, Any]:
    tp = lm.template_path
    if relative_to is not None:
        with contextlib.suppress(ValueError):  # another drive on Windows: keep it absolute
            tp = Path(os.path.relpath(tp, relative_to))
    return {"template": tp.as_posix(), "gsd_m_px": lm.gsd_m_px, "street_width_m": float(lm.street_width_m)}


def write_text_atomic(path: Path, text: str) -> None:
    """Write via a temporary file, fsync and rename, so readers never see half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_street_map(path: Path, street_map: StreetMap) -> None:
    """A mission's street map as the ``streets.json`` that ``streets`` names (atomically)."""
    write_text_atomic(path, json.dumps(street_map.to_data(), indent=1) + "\n")


def write_mission(path: Path, mission: Mission) -> None:
    data = mission_to_dict(mission, relative_to=path.parent.resolve())
    write_text_atomic(path, yaml.safe_dump(data, sort_keys=False))
