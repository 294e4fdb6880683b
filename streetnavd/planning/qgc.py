"""QGroundControl missions: ``.plan`` (JSON) and ``.waypoints`` (QGC WPL 110) parsed to plain data.

Pure parsing of text (no file I/O). What becomes a streetnavd waypoint: position items
(``MAV_CMD_NAV_WAYPOINT`` 16, loiters 17/18/19, spline waypoint 82, a landing 21 with a position),
including those inside survey / corridor-scan / structure-scan complex items of a ``.plan``. The
take-off (22) gives the height when it has one; ``DO_CHANGE_SPEED`` (178) the cruise speed; a final
landing or return-to-launch (20: the planned home is appended as the last waypoint) makes the
mission land when done. Other commands (camera, gimbal, jumps) are skipped and listed in ``notes``.
The planned home is the mission origin (take-off point, NED (0, 0)). Every error names the file
and the line (WPL) or the JSON field path (``mission.items[3].params[4]``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

from streetnavd.errors import InputError

NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME = 16, 17, 18, 19
NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF, NAV_SPLINE_WAYPOINT, DO_CHANGE_SPEED = 20, 21, 22, 82, 178
POSITION_COMMANDS = {NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_SPLINE_WAYPOINT}
FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = 0, 3, 5, 6
FRAME_GLOBAL_TERRAIN_ALT, FRAME_GLOBAL_TERRAIN_ALT_INT = 10, 11
KNOWN_FRAMES = {FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT,
                FRAME_GLOBAL_TERRAIN_ALT, FRAME_GLOBAL_TERRAIN_ALT_INT}
#: Waypoint heights further apart than this are flown at one height: say so.
ALTITUDE_SPREAD_M = 1.0


@dataclass(frozen=True)
class ImportedWaypoint:
    name: str
    lat_deg: float
    lon_deg: float
    alt_rel_m: float  # above the planned home
    where: str  # line or field path, for messages


@dataclass
class ImportedMission:
    home_lat_deg: float
    home_lon_deg: float
    home_alt_m: float  # AMSL
    waypoints: list[ImportedWaypoint]
    takeoff_alt_m: float | None = None
    cruise_speed_m_s: float | None = None
    land_at_end: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def altitude_m(self) -> float:
        """One flight height: the take-off height, else the highest waypoint's."""
        if self.takeoff_alt_m is not None and self.takeoff_alt_m > 0:
            return self.takeoff_alt_m
        return max(w.alt_rel_m for w in self.waypoints)


@dataclass
class _Item:
    command: int
    frame: int
    params: list[float]  # p1..p4, lat, lon, alt
    where: str


def _err(source: str, where: str, msg: str) -> InputError:
    return InputError(f"{source}: {where}: {msg}")


def _finite(v: Any, source: str, where: str, allow_none: bool = False) -> float:
    if v is None and allow_none:
        return float("nan")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise _err(source, where, f"expected a number, got {v!r}")
    return float(v)


def _check_latlon(lat: float, lon: float, source: str, where: str) -> None:
    if not -90 <= lat <= 90:
        raise _err(source, where, f"latitude {lat} is outside -90..90")
    if not -180 <= lon <= 180:
        raise _err(source, where, f"longitude {lon} is outside -180..180")


# ---------------------------------------------------------------------------------------------
# .plan


def parse_plan(text: str, source: str) -> ImportedMission:
    """A QGroundControl ``.plan`` file (JSON, ``fileType: Plan``)."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise _err(source, f"line {exc.lineno}", f"not valid JSON: {exc.msg}") from None
    if not isinstance(doc, dict):
        raise _err(source, "(top level)", "expected a JSON object")
    if doc.get("fileType") != "Plan":
        raise _err(source, "fileType", f"expected 'Plan' (a QGroundControl plan), got {doc.get('fileType')!r}")
    mission = doc.get("mission")
    if not isinstance(mission, dict):
        raise _err(source, "mission", "missing or not an object")
    home = mission.get("plannedHomePosition")
    if not isinstance(home, list) or len(home) < 2:
        raise _err(source, "mission.plannedHomePosition", "expected [lat, lon, alt]")
    h_lat = _finite(home[0], source, "mission.plannedHomePosition[0]")
    h_lon = _finite(home[1], source, "mission.plannedHomePosition[1]")
    h_alt = _finite(home[2], source, "mission.plannedHomePosition[2]") if len(home) > 2 else 0.0
    _check_latlon(h_lat, h_lon, source, "mission.plannedHomePosition")
    items = mission.get("items")
    if not isinstance(items, list):
        raise _err(source, "mission.items", "missing or not a list")
    flat: list[_Item] = []
    notes: list[str] = []
    for i, it in enumerate(items):
        path = f"mission.items[{i}]"
        if not isinstance(it, dict):
            raise _err(source, path, "expected an object")
        kind = it.get("type")
        if kind == "SimpleItem":
            flat.append(_plan_simple(it, source, path))
        elif kind == "ComplexItem":
            inner = (it.get("TransectStyleComplexItem") or {}).get("Items") if isinstance(
                it.get("TransectStyleComplexItem"), dict) else it.get("Items")
            if not isinstance(inner, list):
                notes.append(f"{path}: complex item {it.get('complexItemType')!r} without flight items: skipped")
                continue
            sub = "TransectStyleComplexItem.Items" if "TransectStyleComplexItem" in it else "Items"
            for k, s in enumerate(inner):
                if not isinstance(s, dict):
                    raise _err(source, f"{path}.{sub}[{k}]", "expected an object")
                flat.append(_plan_simple(s, source, f"{path}.{sub}[{k}]"))
        else:
            raise _err(source, f"{path}.type", f"expected 'SimpleItem' or 'ComplexItem', got {kind!r}")
    return _assemble(flat, h_lat, h_lon, h_alt, source, notes)


def _plan_simple(it: dict, source: str, path: str) -> _Item:
    if it.get("type", "SimpleItem") != "SimpleItem":
        raise _err(source, f"{path}.type", f"expected 'SimpleItem', got {it.get('type')!r}")
    if "command" not in it:
        raise _err(source, f"{path}.command", "missing")
    cmd = it["command"]
    if isinstance(cmd, bool) or not isinstance(cmd, int):
        raise _err(source, f"{path}.command", f"expected an integer MAV_CMD, got {cmd!r}")
    frame = it.get("frame", FRAME_GLOBAL_RELATIVE_ALT)
    if isinstance(frame, bool) or not isinstance(frame, int):
        raise _err(source, f"{path}.frame", f"expected an integer MAV_FRAME, got {frame!r}")
    params = it.get("params")
    if not isinstance(params, list) or len(params) != 7:
        raise _err(source, f"{path}.params", "expected a list of 7 numbers (p1..p4, lat, lon, alt)")
    vals = [_finite(v, source, f"{path}.params[{k}]", allow_none=True) for k, v in enumerate(params)]
    return _Item(cmd, frame, vals, path)


# ---------------------------------------------------------------------------------------------
# .waypoints (QGC WPL 110)


def parse_wpl(text: str, source: str) -> ImportedMission:
    """A QGC WPL 110 file: header line, then ``seq current frame command p1 p2 p3 p4 lat lon alt autocontinue``."""
    lines = text.splitlines()
    if not lines or not lines[0].strip().startswith("QGC WPL"):
        raise _err(source, "line 1", "expected the header 'QGC WPL 110'")
    version = lines[0].split()[-1]
    if version != "110":
        raise _err(source, "line 1", f"unsupported WPL version {version!r} (expected 110)")
    rows: list[tuple[int, list[str]]] = [(n, ln.split()) for n, ln in enumerate(lines[1:], start=2) if ln.strip()]
    if not rows:
        raise _err(source, "line 2", "no home row (seq 0)")
    items: list[_Item] = []
    home = None
    for n, f in rows:
        where = f"line {n}"
        if len(f) != 12:
            raise _err(source, where, f"{len(f)} fields, expected 12 (seq current frame command p1 p2 p3 p4 lat lon "
                       "alt autocontinue)")
        try:
            seq, frame, cmd = int(f[0]), int(f[2]), int(f[3])
        except ValueError:
            raise _err(source, where, "seq, frame and command must be integers") from None
        try:
            vals = [float(v) for v in f[4:11]]
        except ValueError:
            raise _err(source, where, "p1..p4, lat, lon, alt must be numbers") from None
        if not all(math.isfinite(v) for v in vals):
            raise _err(source, where, "p1..p4, lat, lon, alt must be finite numbers")
        expected = len(items) + (1 if home is not None else 0)
        if seq != expected:
            raise _err(source, where, f"seq {seq}, expected {expected} (rows must be numbered 0, 1, 2, ...)")
        if seq == 0:
            _check_latlon(vals[4], vals[5], source, where)
            home = (vals[4], vals[5], vals[6])
            continue
        items.append(_Item(cmd, frame, vals, where))
    assert home is not None
    return _assemble(items, home[0], home[1], home[2], source, [])


# ---------------------------------------------------------------------------------------------


def _assemble(items: list[_Item], h_lat: float, h_lon: float, h_alt: float, source: str,
              notes: list[str]) -> ImportedMission:
    out = ImportedMission(h_lat, h_lon, h_alt, [], notes=notes)
    last_nav: int | None = None
    for it in items:
        lat, lon, alt = it.params[4], it.params[5], it.params[6]
        if it.command == NAV_TAKEOFF:
            if math.isfinite(alt):
                out.takeoff_alt_m = _relative(alt, it, h_alt, source, out)
            last_nav = it.command
            continue
        if it.command == DO_CHANGE_SPEED:
            speed = it.params[1]
            if math.isfinite(speed) and speed > 0:
                out.cruise_speed_m_s = speed
            continue
        if it.command in POSITION_COMMANDS or (it.command == NAV_LAND and math.isfinite(lat) and (lat or lon)):
            if not (math.isfinite(lat) and math.isfinite(lon)):
                raise _err(source, it.where, f"command {it.command} has no latitude/longitude")
            if lat == 0 and lon == 0:
                raise _err(source, it.where, f"command {it.command} at latitude 0, longitude 0 (no position)")
            _check_latlon(lat, lon, source, it.where)
            if it.frame not in KNOWN_FRAMES:
                raise _err(source, it.where, f"frame {it.frame} is not a global frame (0, 3, 5, 6, 10, 11)")
            rel = _relative(alt if math.isfinite(alt) else 0.0, it, h_alt, source, out)
            out.waypoints.append(ImportedWaypoint(f"wp{len(out.waypoints) + 1}", lat, lon, rel, it.where))
            last_nav = it.command
            continue
        if it.command in (NAV_LAND, NAV_RETURN_TO_LAUNCH):
            last_nav = it.command
            continue
        out.notes.append(f"{it.where}: command {it.command} skipped (not a position)")
    if not out.waypoints:
        raise _err(source, "(mission)", "no waypoints with a position")
    if last_nav == NAV_RETURN_TO_LAUNCH:
        out.waypoints.append(ImportedWaypoint("home", h_lat, h_lon, out.waypoints[-1].alt_rel_m, "return to launch"))
        out.land_at_end = True
        out.notes.append("return to launch: the planned home is the last waypoint, then land")
    elif last_nav == NAV_LAND:
        out.land_at_end = True
    alts = [w.alt_rel_m for w in out.waypoints]
    if max(alts) - min(alts) > ALTITUDE_SPREAD_M:
        out.notes.append(f"waypoint heights {min(alts):.0f}..{max(alts):.0f} m: streetnavd flies one height, "
                         f"{out.altitude_m:.0f} m")
    return out


def _relative(alt: float, it: _Item, h_alt: float, source: str, out: ImportedMission) -> float:
    if it.frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT):
        return alt - h_alt
    if it.frame in (FRAME_GLOBAL_TERRAIN_ALT, FRAME_GLOBAL_TERRAIN_ALT_INT):
        note = "terrain-relative heights are taken as heights above home"
        if note not in out.notes:
            out.notes.append(note)
    return alt
