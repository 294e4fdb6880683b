"""``streetnavd mission validate FILE``: check a mission file and print its summary (exit 2 when invalid)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("validate", help="check a mission file and print its summary (exit 2 when invalid)")
    p.add_argument("file", type=Path)
    return p


def run(args: argparse.Namespace) -> int:
    from streetnavd.mission import load_mission

    mission = load_mission(args.file)
    print(mission.summary())
    return 0
