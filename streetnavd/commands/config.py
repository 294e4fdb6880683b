"""``streetnavd config check FILE...``: validate daemon configuration files (exit 2 when invalid).

Every schema error is printed with its field path (``mavlink.setpoint_rate_hz: must be <= 50``).
Files the configuration points to (mission, camera calibration, signing key, image folder) are
often only on the vehicle, so by default a missing one is a note; ``--strict`` makes it an error
and also loads the mission and the calibration, as ``streetnavd run`` would.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

NAME = "config"
HELP = "daemon configuration files: check"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    c = sub.add_parser("check", help="validate configuration files with field-path errors (exit 2 when invalid)")
    c.add_argument("files", type=Path, nargs="+", metavar="FILE")
    c.add_argument("--strict", action="store_true",
                   help="referenced files must exist here; load the mission and the camera calibration too")


def run(args: argparse.Namespace) -> int:
    if args.config_command != "check":
        raise AssertionError(args.config_command)
    status = 0
    for path in args.files:
        status = max(status, check(path, args.strict))
    return status


def check(path: Path, strict: bool = False) -> int:
    from streetnavd.config import load_config
    from streetnavd.errors import InputError

    try:
        cfg = load_config(path)
    except InputError as exc:
        print(f"streetnavd config check: {exc}", file=sys.stderr)
        return 2
    problems: list[str] = []
    notes: list[str] = []
    refs = {"mission": cfg.mission, "camera.calibration": cfg.camera.calibration,
            "mavlink.signing.key_file": cfg.mavlink.signing.key_file}
    if cfg.camera.source == "folder":
        refs["camera.folder"] = cfg.camera.folder
    for field_path, ref in refs.items():
        if ref is not None and not ref.exists():
            (problems if strict else notes).append(f"{field_path}: {ref} does not exist here")
    if cfg.camera.source in ("opencv", "folder") and cfg.camera.calibration is None:
        # Not a file that may be elsewhere: ``run`` refuses this config, so the check does too.
        problems.append(f"camera.calibration: is required for camera.source {cfg.camera.source} (your camera.yaml, "
                        "FORMATS.md section 3)")
    if strict:
        loaders = []
        if cfg.mission is not None and cfg.mission.exists():
            from streetnavd.mission import load_mission

            loaders.append(("mission", load_mission, cfg.mission))
        if cfg.camera.calibration is not None and cfg.camera.calibration.exists():
            from streetnavd.logs.recording import read_camera_yaml

            loaders.append(("camera.calibration", read_camera_yaml, cfg.camera.calibration))
        for field_path, load, ref in loaders:
            try:
                load(ref)
            except InputError as exc:
                problems.append(f"{field_path}: {exc}")
    if problems:
        lines = "\n".join(f"  {p}" for p in problems)
        print(f"streetnavd config check: {path}: {len(problems)} error(s)\n{lines}", file=sys.stderr)
        return 2
    m, c = cfg.mavlink, cfg.camera
    print(f"{path}: ok: mavlink {m.url} (sysid {m.system_id}, compid {m.component_id}, {m.estimate}, "
          f"signing {'required' if m.signing.require else 'on' if m.signing.key_file else 'off'}); "
          f"camera {c.source}; mission {cfg.mission or '-'}; logs {cfg.logging.dir or 'off'}; "
          f"auto_takeoff {'on' if cfg.flight.auto_takeoff else 'off'}")
    for note in notes:
        print(f"  note: {note}")
    return 0
