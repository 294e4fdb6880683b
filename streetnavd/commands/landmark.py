"""``streetnavd landmark make ORTHO ...``: landmark templates and a mission from an orthophoto.

See docs/planning.md for a walk-through and FORMATS.md section 5 for the contract.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from streetnavd.commands.common import output_dir, positive_float

NAME = "landmark"
HELP = "landmark templates + mission from an orthophoto (make)"


def _pair(text: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected two numbers A,B, got {text!r}") from None
    return a, b


def _path(text: str) -> list[tuple[float, float]]:
    pts = [_pair(p) for p in text.split(":") if p.strip()]
    if len(pts) < 2:
        raise argparse.ArgumentTypeError(f"a path needs at least two points N,E:N,E, got {text!r}")
    return pts


def _origin(text: str):
    from streetnavd.core.mission import Origin

    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) not in (2, 3) or not (-90 <= vals[0] <= 90 and -180 <= vals[1] <= 180):
        raise argparse.ArgumentTypeError(f"expected LAT,LON[,ALT_M] in degrees, got {text!r}")
    return Origin(vals[0], vals[1], vals[2] if len(vals) == 3 else 0.0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="landmark_command", metavar="ACTION", required=True)
    p = sub.add_parser("make", help="rate waypoints as landmarks, write templates + mission.yaml + preview.png",
                       description="Crop north-up templates from an orthophoto at each waypoint, rate them "
                       "(two long parallel kerbs, a unique and sharp NCC peak, texture), and write "
                       "DIR/mission.yaml, DIR/landmarks/*.png and DIR/preview.png. Exit 0 when every waypoint "
                       "got a landmark, 1 when some scored too low (they are flown on VO alone), 2 bad input.")
    p.add_argument("ortho", type=Path, metavar="ORTHO", help="GeoTIFF (georeferenced) or PNG/JPEG with --gsd-m-px")
    p.add_argument("--waypoints", type=Path, default=None, metavar="WPS.csv",
                   help="name,north_m,east_m or name,lat_deg,lon_deg [,street_width_m]")
    p.add_argument("--mission-in", type=Path, default=None, metavar="FILE",
                   help="base mission (e.g. from 'mission import'): its origin, altitude, start and guidance are "
                   "kept, its waypoints are used when --waypoints is not given")
    p.add_argument("--out", type=output_dir, required=True, metavar="DIR")
    p.add_argument("--gsd-m-px", type=positive_float, default=None, help="PNG/JPEG: metres per pixel")
    p.add_argument("--origin-px", type=_pair, default=None, metavar="COL,ROW",
                   help="PNG/JPEG: pixel of NED (0, 0) (default: the top-left pixel)")
    p.add_argument("--origin", type=_origin, default=None, metavar="LAT,LON[,ALT_M]",
                   help="WGS84 of NED (0, 0), the take-off point (GeoTIFF default: the orthophoto centre)")
    p.add_argument("--template-px", type=int, default=100, help="template side in pixels (default 100)")
    p.add_argument("--template-gsd-m-px", type=positive_float, default=0.2, help="template m/px (default 0.2)")
    p.add_argument("--min-score", type=float, default=0.5,
                   help="waypoints scoring below this get no landmark (default 0.5)")
    p.add_argument("--suggest", action="store_true", help="propose better points near badly scoring ones")
    p.add_argument("--auto", action="store_true",
                   help="pick landmark intersections along a path (--path, or the waypoints as a route)")
    p.add_argument("--path", type=_path, default=None, metavar="N,E:N,E[:...]",
                   help="--auto: route in NED metres (default: start, then the --waypoints/--mission-in points)")
    p.add_argument("--streets", type=Path, default=None, metavar="FILE",  # also --start-template: widths
                   help="--auto/--suggest: street map (streets.json as 'streetnavd world' writes it): junctions "
                   "and their streets' widths")
    p.add_argument("--corridor-m", type=positive_float, default=20.0, help="--auto: distance from the path (20)")
    p.add_argument("--spacing-m", type=positive_float, default=40.0,
                   help="--auto: at least this far apart and from the start (40)")
    p.add_argument("--count", type=int, default=None, help="--auto: at most this many landmarks")
    p.add_argument("--altitude-m", type=positive_float, default=None, help="flight height (default 100)")
    p.add_argument("--name", default=None, help="mission name (default: the output folder's name)")
    p.add_argument("--start-template", action="store_true",
                   help="also write a take-off template at the start (mission start.landmark), when it scores well")
    p.add_argument("--start-template-px", type=int, default=140, help="take-off template side in pixels (140)")


def run(args: argparse.Namespace) -> int:
    from streetnavd.errors import InputError
    from streetnavd.planning.make import MakeOptions, make_landmarks

    if args.landmark_command != "make":
        raise AssertionError(args.landmark_command)
    if args.template_px < 16 or args.start_template_px < 16:
        raise InputError("--template-px and --start-template-px must be at least 16")
    if args.auto and args.path is None and args.waypoints is None and args.mission_in is None:
        raise InputError("--auto needs --path N,E:N,E (or --waypoints / --mission-in as the route)")
    if not args.auto and (args.path is not None or args.count is not None):
        raise InputError("--path and --count only go with --auto")
    if args.streets is not None and not (args.auto or args.suggest or args.start_template):
        raise InputError("--streets goes with --auto, --suggest or --start-template")
    if args.count is not None and args.count < 1:
        raise InputError("--count must be at least 1")
    opts = MakeOptions(ortho=args.ortho, out_dir=args.out, waypoints_csv=args.waypoints,
                       base_mission=args.mission_in, gsd_m_px=args.gsd_m_px, origin_px=args.origin_px,
                       origin=args.origin, template_px=args.template_px, template_gsd_m_px=args.template_gsd_m_px,
                       suggest=args.suggest, auto=args.auto, path_ne=args.path, corridor_m=args.corridor_m,
                       spacing_m=args.spacing_m, count=args.count, streets=args.streets, min_score=args.min_score,
                       altitude_m=args.altitude_m, name=args.name, start_template=args.start_template,
                       start_template_px=args.start_template_px)
    res = make_landmarks(opts)
    print(res.mission.summary())
    for w in res.waypoints:
        flag = "landmark" if w.with_landmark else "VO only"
        print(f"  {w.name}: {w.score.describe()} -> {flag}")
    if res.start is not None:
        print(f"  start: {res.start.score.describe()} -> {'take-off template' if res.start.with_landmark else 'none'}")
    print(f"mission: {res.mission_path}\npreview: {res.preview_path}")
    return 0 if res.all_good else 1
