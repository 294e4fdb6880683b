"""``streetnavd mission show``: print the running daemon's active mission (over its control socket)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from streetnavd.commands.common import positive_float


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("show", help="print the running daemon's active mission")
    p.add_argument("--socket", type=Path, default=None, metavar="PATH",
                   help="the daemon's control socket (default: $STREETNAVD_SOCKET or /run/streetnavd/control.sock)")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--yaml", action="store_true", help="print the mission as a mission file (YAML)")
    fmt.add_argument("--json", action="store_true", help="print the daemon's whole answer (JSON)")
    p.add_argument("--timeout", type=positive_float, default=10.0, metavar="S", help="seconds to wait for the daemon")
    return p


def run(args: argparse.Namespace) -> int:
    from streetnavd.onboard.control.client import ControlUnavailable, request
    from streetnavd.onboard.control.paths import client_socket_path

    try:
        answer = request(client_socket_path(args.socket), {"cmd": "mission.show"}, timeout_s=args.timeout)
    except ControlUnavailable as exc:
        print(f"streetnavd mission show: {exc}", file=sys.stderr)
        return 1
    if not answer.get("ok"):
        print(f"streetnavd mission show: refused ({answer.get('code')}): {answer.get('error')}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(answer, indent=2))
        return 0
    if args.yaml:
        import yaml

        print(yaml.safe_dump(answer["mission"], sort_keys=False), end="")
        return 0
    print(answer["summary"])
    version = f" (version {answer['version']})" if answer.get("version") else ""
    print(f"  from {answer['source']}{version}; daemon phase {answer['phase']}")
    pending = answer.get("pending")
    if pending:
        print(f"  stored, not active yet: {pending['name']!r} (version {pending['version']}): {pending['why']}")
    return 0
