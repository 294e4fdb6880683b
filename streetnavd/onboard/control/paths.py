"""Where the control socket lives.

The daemon: ``control.socket`` from the configuration; else ``$RUNTIME_DIRECTORY/control.sock``
when systemd gives the service a runtime directory (``RuntimeDirectory=streetnavd``); else
``<state_dir>/control.sock``; else no socket. The client: ``--socket``, else
``$STREETNAVD_SOCKET``, else the systemd location ``/run/streetnavd/control.sock``.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

SOCKET_NAME = "control.sock"
#: Where the systemd unit's socket is (RuntimeDirectory=streetnavd).
SYSTEMD_SOCKET = Path("/run/streetnavd") / SOCKET_NAME
CLIENT_SOCKET_ENV = "STREETNAVD_SOCKET"


def daemon_socket_path(configured: Path | None, state_dir: Path | None,
                       environ: Mapping[str, str] | None = None) -> Path | None:
    env = os.environ if environ is None else environ
    if configured is not None:
        return configured
    runtime = env.get("RUNTIME_DIRECTORY", "")
    if runtime:
        # Several RuntimeDirectory= entries arrive colon-separated; ours is the first.
        return Path(runtime.split(":")[0]) / SOCKET_NAME
    if state_dir is not None:
        return state_dir / SOCKET_NAME
    return None


def client_socket_path(given: Path | None, environ: Mapping[str, str] | None = None) -> Path:
    env = os.environ if environ is None else environ
    if given is not None:
        return given
    if env.get(CLIENT_SOCKET_ENV):
        return Path(env[CLIENT_SOCKET_ENV])
    return SYSTEMD_SOCKET
