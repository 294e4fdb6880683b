"""Command line: ``streetnavd COMMAND ...`` (FORMATS.md section 5).

Each command lives in ``streetnavd.commands.<module>`` with ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``. Heavy imports happen inside ``run``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from streetnavd import __version__
from streetnavd.errors import InputError

#: Command modules in the order ``--help`` lists them.
COMMAND_MODULES = [
    "sim",
    "run",
    "fake_autopilot",
    "mission",
    "replay",
    "world",
    "landmark",
    "bench",
    "calibrate_latency",
    "config",
    "plot",
]

EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="streetnavd",
        description="GPS-free drone navigation: visual odometry plus street-intersection landmark fixes, "
        "flown through a MAVLink autopilot.",
    )
    parser.add_argument("--version", action="version", version=f"streetnavd {__version__}")
    parser.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod_name in COMMAND_MODULES:
        mod = importlib.import_module(f"streetnavd.commands.{mod_name}")
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP))
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return EXIT_USAGE
    from streetnavd.log import configure_logging

    configure_logging(args.log_level)
    try:
        return int(args._run(args) or 0)
    except InputError as exc:
        print(f"streetnavd {args.command}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
