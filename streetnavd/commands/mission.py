"""``streetnavd mission ACTION``: mission files.

Each action lives in its own module ``streetnavd.commands.mission_<action>`` with
``add_parser(subparsers)`` (registers itself) and ``run(args) -> int``; this module only dispatches.
"""

from __future__ import annotations

import argparse
import importlib

NAME = "mission"
HELP = "mission files: validate, import, upload, show"

#: Action modules in the order ``--help`` lists them.
ACTION_MODULES = ["validate", "import", "upload", "show"]


def _modules():
    return [importlib.import_module(f"streetnavd.commands.mission_{name}") for name in ACTION_MODULES]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="mission_command", metavar="ACTION", required=True)
    for mod in _modules():
        p = mod.add_parser(sub)
        p.set_defaults(_mission_run=mod.run)


def run(args: argparse.Namespace) -> int:
    return int(args._mission_run(args) or 0)
