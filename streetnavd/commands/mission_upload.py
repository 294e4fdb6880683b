"""``streetnavd mission upload FILE``: send a mission to the running daemon over its control socket.

The file is validated here first (exit 2 with every field error); the daemon validates it again,
stores it atomically in its state directory and makes it active unless a mission is being flown
(refused, exit 1, unless ``--force``). ``--push`` also sends the waypoints to the autopilot
(MAVLink mission protocol) so a ground station shows them. Protocol: docs/control.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from streetnavd.commands.common import positive_float

#: Daemon refusals that mean "your input is bad" (exit 2) rather than "not now" (exit 1).
_INPUT_CODES = ("invalid_mission", "bad_request", "too_large")


def add_parser(sub) -> argparse.ArgumentParser:
    p = sub.add_parser("upload", help="send a mission to the running daemon (validated, stored atomically)")
    p.add_argument("file", type=Path, help="mission YAML (templates relative to it are sent along)")
    p.add_argument("--socket", type=Path, default=None, metavar="PATH",
                   help="the daemon's control socket (default: $STREETNAVD_SOCKET or /run/streetnavd/control.sock)")
    p.add_argument("--force", action="store_true",
                   help="store it even while a mission is being flown (it becomes active at the next start)")
    p.add_argument("--push", action="store_true", help="also push the waypoints to the autopilot (mission protocol)")
    p.add_argument("--by-path", action="store_true",
                   help="send only the file's path; the daemon reads it (and its templates) itself")
    p.add_argument("--timeout", type=positive_float, default=30.0, metavar="S", help="seconds to wait for the daemon")
    return p


def run(args: argparse.Namespace) -> int:
    from streetnavd.onboard.control.bundle import path_request, upload_request
    from streetnavd.onboard.control.client import ControlUnavailable, request
    from streetnavd.onboard.control.paths import client_socket_path

    make = path_request if args.by_path else upload_request
    mission, req = make(args.file, force=args.force, push=args.push)  # field-path errors: exit 2
    path = client_socket_path(args.socket)
    try:
        answer = request(path, req, timeout_s=args.timeout)
    except ControlUnavailable as exc:
        print(f"streetnavd mission upload: {exc}", file=sys.stderr)
        return 1
    if not answer.get("ok"):
        code = answer.get("code", "?")
        print(f"streetnavd mission upload: refused by the daemon ({code}): {answer.get('error')}", file=sys.stderr)
        print("the daemon's stored and active missions are unchanged", file=sys.stderr)
        return 2 if code in _INPUT_CODES else 1
    print(answer.get("summary", mission.summary()))
    if answer.get("active"):
        print(f"stored as {answer['stored']} (version {answer['version']}); active now")
    else:
        print(f"stored as {answer['stored']} (version {answer['version']}); not active yet: {answer['why_not_active']}")
    if answer.get("note"):
        print(f"note: {answer['note']}")
    status = 0
    push = answer.get("push")
    if push is not None:
        if push.get("ok"):
            print(f"pushed to the autopilot: {push['items']} items (home + waypoints)")
        else:
            print(f"streetnavd mission upload: push to the autopilot failed: {push.get('error')}", file=sys.stderr)
            status = 1
    return status
