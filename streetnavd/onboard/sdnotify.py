"""systemd service notifications (``sd_notify``) over ``$NOTIFY_SOCKET``, without a dependency.

The protocol (sd_notify(3)): newline-separated ``KEY=VALUE`` assignments in one datagram to the
AF_UNIX socket that ``NOTIFY_SOCKET`` names (a path, or ``@name`` in the abstract namespace).

- ``READY=1`` ends the start-up of a ``Type=notify`` service;
- ``WATCHDOG=1`` pets the watchdog that ``WatchdogSec=`` arms; the manager passes its period as
  ``WATCHDOG_USEC`` (meant for the process ``WATCHDOG_PID`` names, when set); a service that
  misses it gets SIGABRT and, with ``Restart=on-failure``, a restart;
- ``STATUS=`` is the one line ``systemctl status`` shows; ``STOPPING=1`` announces shutdown;
- ``EXTEND_TIMEOUT_USEC=`` asks for more start-up time (systemd >= 236).

Outside systemd (no ``NOTIFY_SOCKET``) every call is a no-op that returns ``False``.

:class:`ServiceNotifier` is the daemon's side: its :meth:`~ServiceNotifier.on_tick` runs from
the daemon's main loop (``run_daemon(..., on_tick=...)``), never from a side thread, so a wedged
loop stops the watchdog pings and systemd restarts the service. The same tick keeps an optional
health file fresh, for container health checks that have no systemd.
"""

from __future__ import annotations

import contextlib
import os
import socket
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from streetnavd.log import get_logger

log = get_logger("streetnavd.onboard.sdnotify")


def _address(value: str | None) -> str | bytes | None:
    """``NOTIFY_SOCKET`` as a ``sendto`` address; ``None`` when unset or of a kind we do not speak."""
    if not value:
        return None
    if value.startswith("@"):
        return b"\0" + value[1:].encode()  # abstract namespace
    if value.startswith("/"):
        return value
    # systemd 253+ may also pass vsock:CID:PORT (for VMs); a companion computer never needs it.
    log.warning("notify_socket_unsupported", notify_socket=value)
    return None


def watchdog_period_s(environ: Mapping[str, str], pid: int | None = None) -> float | None:
    """The watchdog period systemd asks for (``WATCHDOG_USEC``), or ``None`` when there is none.

    Like ``sd_watchdog_enabled()``: ignored when ``WATCHDOG_PID`` names another process.
    """
    usec = environ.get("WATCHDOG_USEC")
    if not usec:
        return None
    owner = environ.get("WATCHDOG_PID")
    if owner:
        try:
            if int(owner) != (os.getpid() if pid is None else pid):
                return None
        except ValueError:
            return None
    try:
        value = int(usec)
    except ValueError:
        log.warning("watchdog_usec_invalid", watchdog_usec=usec)
        return None
    return value / 1e6 if value > 0 else None


class Notifier:
    """Sends notifications to the service manager; every method is safe to call without one."""

    def __init__(self, environ: Mapping[str, str] | None = None):
        env = os.environ if environ is None else environ
        self.address = _address(env.get("NOTIFY_SOCKET"))
        self.watchdog_s = watchdog_period_s(env) if self.address is not None else None
        self._sock: socket.socket | None = None
        self.sent = 0
        self.errors = 0

    @property
    def enabled(self) -> bool:
        return self.address is not None

    def notify(self, *assignments: str) -> bool:
        """Send ``KEY=VALUE`` lines in one datagram; ``False`` when there is no manager or it failed."""
        if self.address is None:
            return False
        for a in assignments:
            if "=" not in a or "\n" in a:
                raise ValueError(f"sd_notify assignment must be one KEY=VALUE line, got {a!r}")
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)
            self._sock.sendto("\n".join(assignments).encode(), self.address)
        except OSError as exc:
            # The manager went away or its queue is full: never let that take the daemon down.
            self.errors += 1
            if self.errors == 1 or self.errors % 1000 == 0:
                log.warning("sd_notify_failed", error=str(exc), errors=self.errors)
            return False
        self.sent += 1
        return True

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1", *(() if status is None else (f"STATUS={_one_line(status)}",)))

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={_one_line(text)}")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1", *(() if status is None else (f"STATUS={_one_line(status)}",)))

    def extend_timeout(self, seconds: float) -> bool:
        return self.notify(f"EXTEND_TIMEOUT_USEC={round(seconds * 1e6)}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


class ServiceNotifier:
    """The daemon's notifications, driven by its main loop: ``run_daemon(..., on_tick=sn.on_tick)``.

    - Before ready: ``STATUS=starting: <what we wait for>`` when that changes, and
      ``EXTEND_TIMEOUT_USEC`` while the loop runs, so waiting for an autopilot that boots late is
      fine but a loop that wedges during start-up still hits the start timeout.
    - ``READY=1`` (with a status) the first tick ``waiting(core, now)`` returns ``None``, or after
      ``max_start_wait_s`` of waiting, whichever comes first: multi-user.target waits for the
      units it wants, so a vehicle whose autopilot is off would otherwise hold the boot (and
      ``systemctl enable --now``) for ever. The status then says what is still missing.
    - ``WATCHDOG=1`` every quarter of the watchdog period (systemd wants at most half).
    - ``STATUS=`` with ``status(core, now)`` when it changes, at most once per ``status_period_s``.
    - The health file (if any) gets the status line every ``health_period_s``.
    """

    def __init__(self, notifier: Notifier, waiting: Callable[[Any, float], str | None],
                 status: Callable[[Any, float], str] | None = None, health_file: Path | None = None,
                 status_period_s: float = 1.0, health_period_s: float = 1.0, start_extend_s: float = 30.0,
                 max_start_wait_s: float = 30.0):
        self.notifier = notifier
        self.waiting = waiting
        self.status = status or (lambda core, now_s: core.status())
        self.health_file = Path(health_file) if health_file is not None else None
        self.status_period_s = status_period_s
        self.health_period_s = health_period_s
        self.start_extend_s = start_extend_s
        self.max_start_wait_s = max_start_wait_s
        self._first_tick_s: float | None = None
        self.watchdog_interval_s = None if notifier.watchdog_s is None else max(0.02, notifier.watchdog_s / 4)
        self.is_ready = False
        self.ready_at_s: float | None = None
        self.watchdog_pings = 0
        self._last_wd_s: float | None = None
        self._last_status_s: float | None = None
        self._last_status: str | None = None
        self._last_wait: str | None = None
        self._last_extend_s: float | None = None
        self._last_health_s: float | None = None
        self._health_failed = False

    def on_tick(self, core: Any, now_s: float) -> None:
        if not self.is_ready:
            self._starting(core, now_s)
        if self.watchdog_interval_s is not None and (
                self._last_wd_s is None or now_s - self._last_wd_s >= self.watchdog_interval_s):
            if self.notifier.watchdog():
                self.watchdog_pings += 1
            self._last_wd_s = now_s
        if self.is_ready and (self._last_status_s is None or now_s - self._last_status_s >= self.status_period_s):
            text = self.status(core, now_s)
            if text != self._last_status:
                self.notifier.status(text)
                self._last_status = text
            self._last_status_s = now_s
        if self.health_file is not None and (
                self._last_health_s is None or now_s - self._last_health_s >= self.health_period_s):
            self._write_health(core, now_s)
            self._last_health_s = now_s

    def _starting(self, core: Any, now_s: float) -> None:
        wait = self.waiting(core, now_s)
        if self._first_tick_s is None:
            self._first_tick_s = now_s
        timed_out = wait is not None and now_s - self._first_tick_s >= self.max_start_wait_s
        if wait is None or timed_out:
            text = f"running, still {wait}" if timed_out else self.status(core, now_s)
            self.notifier.ready(text)
            self.is_ready = True
            self.ready_at_s = now_s
            self._last_status, self._last_status_s = text, now_s
            if timed_out:
                log.warning("service_ready_while_waiting", waited_s=round(now_s - self._first_tick_s, 1), waiting=wait)
            else:
                log.info("service_ready", status=text)
            return
        if wait != self._last_wait:
            self.notifier.status(f"starting: {wait}")
            self._last_wait = wait
        if self._last_extend_s is None or now_s - self._last_extend_s >= 1.0:
            self.notifier.extend_timeout(self.start_extend_s)
            self._last_extend_s = now_s

    def _write_health(self, core: Any, now_s: float) -> None:
        text = self.status(core, now_s) if self.is_ready else f"starting: {self._last_wait or ''}"
        tmp = self.health_file.with_name(self.health_file.name + ".tmp")
        try:
            tmp.write_text(text + "\n")
            tmp.replace(self.health_file)
        except OSError as exc:
            if not self._health_failed:
                log.warning("health_file_failed", path=str(self.health_file), error=str(exc))
                self._health_failed = True

    def stopping(self, status: str = "stopping") -> None:
        self.notifier.stopping(status)
        if self.health_file is not None:
            with contextlib.suppress(OSError):
                self.health_file.unlink()


def health_status(path: Path, max_age_s: float, now_unix_s: float | None = None) -> int:
    """Container health check: 0 unless the daemon's health file exists and is older than ``max_age_s``.

    ``streetnavd run`` writes the file before its slow start-up and then once a second from the
    main loop, so a wedged daemon goes stale; commands that are not the daemon write none.
    """
    try:
        mtime = Path(path).stat().st_mtime
    except FileNotFoundError:
        return 0
    except OSError:
        return 1
    age = (time.time() if now_unix_s is None else now_unix_s) - mtime
    return 0 if age <= max_age_s else 1


def main(argv: list[str] | None = None) -> int:
    """``python -m streetnavd.onboard.sdnotify health FILE MAX_AGE_S`` (the Dockerfile's HEALTHCHECK)."""
    import sys

    args = sys.argv[1:] if argv is None else argv
    if len(args) != 3 or args[0] != "health":
        print("usage: python -m streetnavd.onboard.sdnotify health FILE MAX_AGE_S", file=sys.stderr)
        return 2
    return health_status(Path(args[1]), float(args[2]))


__all__ = ["Notifier", "ServiceNotifier", "health_status", "watchdog_period_s"]

if __name__ == "__main__":
    raise SystemExit(main())
