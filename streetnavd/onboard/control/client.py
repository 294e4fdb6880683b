"""A blocking client for the control socket (what ``streetnavd mission upload|show`` use)."""

from __future__ import annotations

import contextlib
import socket
from pathlib import Path
from typing import Any

from streetnavd.onboard.control.protocol import MAX_LINE_BYTES, ProtocolError, decode, encode


class ControlUnavailable(Exception):
    """No daemon answers on the socket (not running, wrong path, no permission)."""


class ControlClient:
    def __init__(self, path: Path, timeout_s: float = 30.0):
        self.path = Path(path)
        self.timeout_s = timeout_s
        self._sock: socket.socket | None = None
        self._buf = b""

    def __enter__(self) -> ControlClient:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def connect(self) -> None:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(self.timeout_s)
        try:
            sock.connect(str(self.path))
        except FileNotFoundError:
            sock.close()
            raise ControlUnavailable(f"{self.path}: no control socket (is streetnavd running? --socket PATH)") from None
        except PermissionError:
            sock.close()
            raise ControlUnavailable(f"{self.path}: permission denied (the socket admits its owner and "
                                     "group only)") from None
        except OSError as exc:
            sock.close()
            raise ControlUnavailable(f"{self.path}: cannot connect: {exc}") from None
        self._sock = sock

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def request(self, message: dict[str, Any]) -> dict[str, Any]:
        """Send one request and wait for its answer."""
        if self._sock is None:
            self.connect()
        assert self._sock is not None
        try:
            # A refused peer gets one answer and a closed socket: read the answer anyway.
            with contextlib.suppress(BrokenPipeError, ConnectionResetError):
                self._sock.sendall(encode(message))
            return self._read_answer()
        except TimeoutError:
            raise ControlUnavailable(f"{self.path}: no answer within {self.timeout_s:g} s") from None
        except OSError as exc:
            raise ControlUnavailable(f"{self.path}: connection failed: {exc}") from None

    def _read_answer(self) -> dict[str, Any]:
        assert self._sock is not None
        while b"\n" not in self._buf:
            chunk = self._sock.recv(65536)
            if not chunk:
                raise ControlUnavailable(f"{self.path}: the daemon closed the connection without an answer")
            self._buf += chunk
            if len(self._buf) > MAX_LINE_BYTES:
                raise ProtocolError("too_large", "answer too long")
        line, _, self._buf = self._buf.partition(b"\n")
        return decode(line + b"\n")


def request(path: Path, message: dict[str, Any], timeout_s: float = 30.0) -> dict[str, Any]:
    """One request on a fresh connection."""
    with ControlClient(path, timeout_s) as client:
        return client.request(message)
