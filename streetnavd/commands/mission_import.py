"""``streetnavd mission import FILE.plan|FILE.waypoints``: a QGroundControl mission as a streetnavd mission.

The waypoints become a mission YAML (FORMATS.md section 2) with lat/lon waypoints and the planned
home as the origin, written to ``--out FILE`` (or printed). Landmarks are added afterwards with
``streetnavd landmark make ORTHO --mission-in FILE --out DIR`` (or ``--waypoints`` with the
``--csv WPS.csv`` this command can also write); see docs/planning.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("import", help="QGroundControl .plan / .waypoints -> mission YAML (then: landmark make)",
                       description="Turn a QGroundControl mission (.plan JSON or QGC WPL 110 .waypoints) into a "
                       "streetnavd mission: lat/lon waypoints, origin = the planned home. Add landmarks with "
                       "'streetnavd landmark make ORTHO --mission-in FILE --out DIR'.")
    p.add_argument("file", type=Path, metavar="FILE.plan|FILE.waypoints")
    p.add_argument("--out", type=Path, default=None, metavar="FILE", help="mission YAML to write (default: stdout)")
    p.add_argument("--csv", type=Path, default=None, metavar="WPS.csv",
                   help="also write the waypoints as WPS.csv (name,lat_deg,lon_deg,street_width_m) for landmark make")
    p.add_argument("--name", default=None, help="mission name (default: the file's name)")
    p.add_argument("--altitude-m", type=float, default=None,
                   help="flight height above home (default: the take-off height, else the highest waypoint)")
    return p


def run(args: argparse.Namespace) -> int:
    import yaml

    from streetnavd.errors import InputError
    from streetnavd.mission import parse_mission, write_text_atomic
    from streetnavd.planning.qgc import parse_plan, parse_wpl
    from streetnavd.planning.waypoints_csv import PlannedPoint, write_waypoints_csv

    path: Path = args.file
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read: {exc}") from None
    suffix = path.suffix.lower()
    if suffix == ".plan" or (suffix != ".waypoints" and text.lstrip().startswith("{")):
        imported = parse_plan(text, str(path))
    elif suffix in (".waypoints", ".txt", ".mission") or text.lstrip().startswith("QGC WPL"):
        imported = parse_wpl(text, str(path))
    else:
        raise InputError(f"{path}: not a QGroundControl .plan or .waypoints file")
    altitude = args.altitude_m if args.altitude_m is not None else imported.altitude_m
    if not altitude > 0:
        if args.altitude_m is not None:
            raise InputError(f"--altitude-m {altitude:g}: the flight height above home must be positive")
        raise InputError(f"{path}: flight height {altitude:g} m above home; give --altitude-m")
    data: dict = {
        "name": args.name or path.stem,
        "origin": {"lat_deg": imported.home_lat_deg, "lon_deg": imported.home_lon_deg, "alt_m": imported.home_alt_m},
        "altitude_m": float(altitude),
        "start": {"north_m": 0.0, "east_m": 0.0},
    }
    guidance: dict = {}
    if imported.cruise_speed_m_s is not None:
        guidance["cruise_speed_m_s"] = imported.cruise_speed_m_s
        guidance["min_speed_m_s"] = min(4.0, imported.cruise_speed_m_s)
    if imported.land_at_end:
        guidance["on_complete"] = "land"
    if guidance:
        data["guidance"] = guidance
    data["waypoints"] = [{"name": w.name, "lat_deg": w.lat_deg, "lon_deg": w.lon_deg} for w in imported.waypoints]
    out_source = args.out if args.out is not None else Path(f"{path.stem}.yaml")
    mission = parse_mission(data, source=out_source)  # the same validation as at load time
    text_out = yaml.safe_dump(data, sort_keys=False)
    for note in imported.notes:
        print(f"note: {note}", file=sys.stderr)
    if args.out is not None:
        write_text_atomic(args.out, text_out)
        print(mission.summary(), file=sys.stderr)
        print(f"wrote {args.out}; add landmarks: streetnavd landmark make ORTHO --mission-in {args.out} --out DIR",
              file=sys.stderr)
    else:
        sys.stdout.write(text_out)
    if args.csv is not None:
        write_waypoints_csv(args.csv, [PlannedPoint(w.name, lat_deg=w.lat_deg, lon_deg=w.lon_deg)
                                       for w in imported.waypoints])
        print(f"wrote {args.csv}", file=sys.stderr)
    return 0
