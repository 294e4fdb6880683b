"""``WPS.csv`` (FORMATS.md section 5): the waypoints ``landmark make`` turns into landmarks.

Header ``name,north_m,east_m`` or ``name,lat_deg,lon_deg``, optionally ``street_width_m`` (a known
width wins over the measured one; empty = measure). Every problem names the file, the line and the
column.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

from streetnavd.core.mission import Origin
from streetnavd.errors import InputError
from streetnavd.mission import geodetic_to_ned

NED_COLUMNS = ("name", "north_m", "east_m")
GEO_COLUMNS = ("name", "lat_deg", "lon_deg")
OPTIONAL_COLUMNS = ("street_width_m",)


@dataclass(frozen=True)
class PlannedPoint:
    """One requested waypoint: NED when known, else lat/lon (converted with the mission origin)."""

    name: str
    north_m: float | None = None
    east_m: float | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    street_width_m: float | None = None
    line: int = 0  # in the CSV, for messages

    def ned(self, origin: Origin | None, source: str = "") -> tuple[float, float]:
        if self.north_m is not None and self.east_m is not None:
            return self.north_m, self.east_m
        if origin is None:
            raise InputError(f"{source}: line {self.line}: lat/lon waypoints need a mission origin "
                             "(--origin LAT,LON[,ALT] or a georeferenced orthophoto)")
        if self.lat_deg is None or self.lon_deg is None:
            raise InputError(f"{source}: line {self.line}: waypoint {self.name} has no position")
        return geodetic_to_ned(self.lat_deg, self.lon_deg, origin)


def read_waypoints_csv(path: Path) -> list[PlannedPoint]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read: {exc}") from None
    return parse_waypoints_csv(text, str(path))


def parse_waypoints_csv(text: str, source: str) -> list[PlannedPoint]:
    rows = list(csv.reader(io.StringIO(text)))
    rows = [(i + 1, r) for i, r in enumerate(rows) if r and any(c.strip() for c in r)
            and not r[0].lstrip().startswith("#")]
    if not rows:
        raise InputError(f"{source}: empty; expected a header {','.join(NED_COLUMNS)} or {','.join(GEO_COLUMNS)}")
    header_line, header = rows[0]
    cols = [c.strip() for c in header]
    if len(set(cols)) != len(cols):
        raise InputError(f"{source}: line {header_line}: duplicate column in header {cols}")
    if set(NED_COLUMNS) <= set(cols) and not {"lat_deg", "lon_deg"} & set(cols):
        kind = NED_COLUMNS
    elif set(GEO_COLUMNS) <= set(cols) and not {"north_m", "east_m"} & set(cols):
        kind = GEO_COLUMNS
    else:
        raise InputError(f"{source}: line {header_line}: header must have {','.join(NED_COLUMNS)} or "
                         f"{','.join(GEO_COLUMNS)} (not both), got {','.join(cols)}")
    unknown = [c for c in cols if c not in kind and c not in OPTIONAL_COLUMNS]
    if unknown:
        raise InputError(f"{source}: line {header_line}: unknown column(s) {', '.join(unknown)} "
                         f"(allowed: {', '.join(kind + OPTIONAL_COLUMNS)})")
    idx = {c: i for i, c in enumerate(cols)}
    points: list[PlannedPoint] = []
    seen: dict[str, int] = {}
    for line, row in rows[1:]:
        if len(row) != len(cols):
            raise InputError(f"{source}: line {line}: {len(row)} fields, header has {len(cols)}")
        name = row[idx["name"]].strip()
        if not name:
            raise InputError(f"{source}: line {line}: column name: empty")
        if name in seen:
            raise InputError(f"{source}: line {line}: duplicate name {name!r} (also line {seen[name]})")
        seen[name] = line
        vals = {c: _number(row[idx[c]], source, line, c) for c in kind[1:]}
        if kind is GEO_COLUMNS:
            if not -90 <= vals["lat_deg"] <= 90:
                raise InputError(f"{source}: line {line}: column lat_deg: {vals['lat_deg']} is outside -90..90")
            if not -180 <= vals["lon_deg"] <= 180:
                raise InputError(f"{source}: line {line}: column lon_deg: {vals['lon_deg']} is outside -180..180")
        width = None
        if "street_width_m" in idx and row[idx["street_width_m"]].strip():
            width = _number(row[idx["street_width_m"]], source, line, "street_width_m")
            if not 1.0 <= width <= 100.0:
                raise InputError(f"{source}: line {line}: column street_width_m: {width} m is not a street width "
                                 "(1..100 m)")
        points.append(PlannedPoint(name=name, street_width_m=width, line=line, **vals))
    if not points:
        raise InputError(f"{source}: no waypoints after the header")
    return points


def _number(text: str, source: str, line: int, column: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise InputError(f"{source}: line {line}: column {column}: not a number: {text.strip()!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{source}: line {line}: column {column}: not a finite number: {text.strip()!r}")
    return v


def write_waypoints_csv(path: Path, points: list[PlannedPoint]) -> None:
    """Write points as ``name,lat_deg,lon_deg`` (all have lat/lon) or ``name,north_m,east_m``."""
    geo = all(p.lat_deg is not None and p.lon_deg is not None for p in points)
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow((*(GEO_COLUMNS if geo else NED_COLUMNS), "street_width_m"))
    for p in points:
        a, b = (p.lat_deg, p.lon_deg) if geo else (p.north_m, p.east_m)
        wr.writerow((p.name, repr(float(a)), repr(float(b)), "" if p.street_width_m is None else p.street_width_m))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(buf.getvalue(), encoding="utf-8")
