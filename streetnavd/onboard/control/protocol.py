"""Framing of the control protocol: one JSON object per line, UTF-8, both directions.

A request is ``{"cmd": NAME, ...}``; the answer is ``{"ok": true, ...}`` or
``{"ok": false, "code": CODE, "error": MESSAGE}``. One connection may carry several requests,
answered in order. Pure functions, no I/O.
"""

from __future__ import annotations

import json
from typing import Any

#: Longest request line (base64 templates make uploads the largest requests).
MAX_LINE_BYTES = 32 * 1024 * 1024
#: Largest decoded template and the sum of all templates of one upload.
MAX_TEMPLATE_BYTES = 4 * 1024 * 1024
MAX_TEMPLATES_TOTAL_BYTES = 24 * 1024 * 1024
#: Largest mission YAML text.
MAX_MISSION_YAML_BYTES = 1024 * 1024

COMMANDS = ("status", "mission.show", "mission.upload")

# Error codes (the ``code`` of a refusal); docs/control.md lists them.
BAD_REQUEST = "bad_request"
TOO_LARGE = "too_large"
INVALID_MISSION = "invalid_mission"
FLYING = "flying"
NO_STATE_DIR = "no_state_dir"
FORBIDDEN = "forbidden"
PUSH_FAILED = "push_failed"
INTERNAL = "internal"


class ProtocolError(Exception):
    """A request that cannot be served; ``code`` is one of the error codes above."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code
        self.message = message


def encode(message: dict[str, Any]) -> bytes:
    """One message as a line (compact JSON, no newline inside: JSON escapes them in strings)."""
    return json.dumps(message, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode() + b"\n"


def decode(line: bytes) -> dict[str, Any]:
    """Parse one line into a message object; anything else is a :class:`ProtocolError`."""
    if len(line) > MAX_LINE_BYTES:
        raise ProtocolError(TOO_LARGE, f"request is {len(line)} bytes; the limit is {MAX_LINE_BYTES}")
    try:
        obj = json.loads(line.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise ProtocolError(BAD_REQUEST, f"not a JSON line: {exc}") from None
    if not isinstance(obj, dict):
        raise ProtocolError(BAD_REQUEST, f"a request must be a JSON object, got {type(obj).__name__}")
    return obj


def command_of(request: dict[str, Any]) -> str:
    cmd = request.get("cmd")
    if cmd not in COMMANDS:
        raise ProtocolError(BAD_REQUEST, f"unknown cmd {cmd!r} (known: {', '.join(COMMANDS)})")
    return cmd


def ok(**fields: Any) -> dict[str, Any]:
    return {"ok": True, **fields}


def refusal(code: str, message: str, **fields: Any) -> dict[str, Any]:
    return {"ok": False, "code": code, "error": message, **fields}
