"""``streetnavd plot LOGDIR``: the paper's Figures 7-10 from a daemon or simulator log folder.

LOGDIR is a run's folder (``track.csv`` and its segments, ``track.diagnostics.csv``; what
``streetnavd run`` writes into ``logging.dir/flight-*`` and ``streetnavd sim --log-dir`` writes),
or a logs directory, whose newest ``flight-*`` folder is then used.

The figures compare the estimate with truth. Truth comes from the diagnostics' ``truth_*``
columns (the built-in simulation writes them) or else from the run's ``.tlog``: SIM_STATE (the
fake autopilot) or SIMSTATE (ArduPilot SITL, with GLOBAL_POSITION_INT height), placed with the
origin in ``flight.json``. A real flight has no truth: the command says so and exits 2.
The accepted landmark fixes (the diagnostics' ``fix_north_m``/``fix_east_m``) are marked.
Needs matplotlib (``pip install 'streetnavd[plots]'``).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

NAME = "plot"
HELP = "draw Figures 7-10 (x, y, path, error against truth) from a daemon or sim log folder"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logdir", type=Path, metavar="LOGDIR", help="a run's log folder, or the logs directory")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR", help="where to write (default LOGDIR/plots)")
    parser.add_argument("--mission", type=Path, default=None,
                        help="mission file for the waypoints (default: flight.json of the run)")
    parser.add_argument("--title", default=None)


def resolve_flight_dir(logdir: Path) -> Path:
    from streetnavd.errors import InputError
    from streetnavd.logs.logdir import flight_dirs, track_segments

    if not logdir.is_dir():
        raise InputError(f"{logdir}: not a directory")
    if track_segments(logdir):
        return logdir
    runs = [d for d in flight_dirs(logdir) if track_segments(d)]
    if not runs:
        raise InputError(f"{logdir}: no track.csv here nor in a flight-* folder")
    return runs[-1]


def _tlog_truth(flight_dir: Path, info: dict) -> tuple[list[float], list[float], list[float]] | None:
    """(t_s on the CSV's clock, north_m, east_m) of the simulator's truth in the run's tlogs."""
    if not info.get("origin") or not info.get("clock"):
        return None
    from streetnavd.core.mission import Origin
    from streetnavd.logs.tlog import read_tlog
    from streetnavd.mission import geodetic_to_ned

    origin = Origin(**info["origin"])
    offset = info["clock"]["unix_s"] - info["clock"]["monotonic_s"]  # unix = monotonic + offset
    sim_state: list[tuple[float, float, float]] = []
    simstate: list[tuple[float, float, float]] = []
    for path in sorted(flight_dir.glob("*.tlog")):
        for t_unix, msg in read_tlog(path, {"SIM_STATE", "SIMSTATE"}):
            if msg.get_type() == "SIM_STATE":
                lat = msg.lat_int / 1e7 if getattr(msg, "lat_int", 0) else float(msg.lat)
                lon = msg.lon_int / 1e7 if getattr(msg, "lon_int", 0) else float(msg.lon)
                sim_state.append((t_unix - offset, lat, lon))
            else:
                simstate.append((t_unix - offset, msg.lat / 1e7, msg.lng / 1e7))
    rows = sorted(sim_state or simstate)
    if len(rows) < 2:
        return None
    ts, ns, es = [], [], []
    for t, lat, lon in rows:
        n, e = geodetic_to_ned(lat, lon, origin)
        ts.append(t)
        ns.append(n)
        es.append(e)
    return ts, ns, es


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from streetnavd.analysis.plots import Series, figures
    from streetnavd.errors import InputError
    from streetnavd.logs.logdir import read_flight_rows

    flight_dir = resolve_flight_dir(args.logdir)
    rows = read_flight_rows(flight_dir)
    if len(rows) < 2:
        raise InputError(f"{flight_dir}: the track has {len(rows)} row(s); nothing to plot")
    info_path = flight_dir / "flight.json"
    info = json.loads(info_path.read_text()) if info_path.exists() else {}
    t = np.array([r["t_s"] for r in rows])
    est = Series("streetnavd", t, np.array([r["north_m"] for r in rows]), np.array([r["east_m"] for r in rows]))
    tn = np.array([r.get("truth_north_m", math.nan) for r in rows])
    te = np.array([r.get("truth_east_m", math.nan) for r in rows])
    have = np.isfinite(tn) & np.isfinite(te)
    source = "diagnostics"
    if have.sum() >= 2:
        truth = Series("truth", t[have], tn[have], te[have])
    else:
        tl = _tlog_truth(flight_dir, info)
        if tl is None:
            raise InputError(f"{flight_dir}: no truth to compare with (no truth_* columns in the diagnostics, "
                             "no SIM_STATE/SIMSTATE in a .tlog): Figures 7-10 need a simulated flight")
        truth = Series("truth", np.array(tl[0]), np.array(tl[1]), np.array(tl[2]))
        source = "tlog"
    t0 = float(min(est.t_s[0], truth.t_s[0]))
    est.t_s = est.t_s - t0
    truth.t_s = truth.t_s - t0
    if args.mission is not None:
        from streetnavd.mission import load_mission

        wps = [(w.north_m, w.east_m) for w in load_mission(args.mission).waypoints]
    else:
        wps = [(w["north_m"], w["east_m"]) for w in info.get("waypoints", [])]
    out = args.out or flight_dir / "plots"
    title = args.title or info.get("mission") or flight_dir.name
    fn = np.array([r.get("fix_north_m", math.nan) for r in rows])
    fe = np.array([r.get("fix_east_m", math.nan) for r in rows])
    fixed = np.isfinite(fn) & np.isfinite(fe)  # the accepted fixes (diagnostics), marked on the figures
    fixes = Series("accepted fixes", est.t_s[fixed], fn[fixed], fe[fixed])
    paths = figures(out, truth, est, None, wps or None, title=title, fixes=fixes)
    err = np.hypot(est.north_m - np.interp(est.t_s, truth.t_s, truth.north_m),
                   est.east_m - np.interp(est.t_s, truth.t_s, truth.east_m))
    print(f"plot: {flight_dir}: {len(rows)} frames over {est.t_s[-1] - est.t_s[0]:.1f} s, truth from {source}; "
          f"rms_error_m={float(np.sqrt(np.mean(err**2))):.2f} max_error_m={float(err.max()):.2f}")
    print("plots: " + ", ".join(str(p) for p in paths))
    return 0
