"""sd_notify over a NOTIFY_SOCKET the test opens; the service notifier on a manual clock; health file."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from streetnavd.onboard.sdnotify import Notifier, ServiceNotifier, health_status, watchdog_period_s


@pytest.fixture
def notify_socket(tmp_path):
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.setblocking(False)
    yield path, sock
    sock.close()


@pytest.fixture
def make_notifier():
    made: list[Notifier] = []

    def make(environ):
        n = Notifier(environ=environ)
        made.append(n)
        return n

    yield make
    for n in made:
        n.close()


def _drain(sock) -> list[str]:
    out = []
    while True:
        try:
            out.append(sock.recv(4096).decode())
        except BlockingIOError:
            return out


def test_without_notify_socket_everything_is_a_quiet_no_op(make_notifier):
    n = make_notifier({})
    assert not n.enabled
    assert n.ready("x") is False and n.watchdog() is False and n.status("y") is False
    assert n.watchdog_s is None and n.sent == 0 and n.errors == 0


def test_messages_arrive_as_one_datagram_of_key_value_lines(notify_socket, make_notifier):
    path, sock = notify_socket
    n = make_notifier({"NOTIFY_SOCKET": str(path)})
    assert n.ready("ready GUIDED armed\nwp 1/7") is True
    assert n.watchdog() and n.extend_timeout(30.0) and n.stopping()
    assert _drain(sock) == ["READY=1\nSTATUS=ready GUIDED armed wp 1/7", "WATCHDOG=1",
                            "EXTEND_TIMEOUT_USEC=30000000", "STOPPING=1"]
    with pytest.raises(ValueError):
        n.notify("STATUS=two\nlines")


def test_abstract_namespace_socket(make_notifier):
    name = f"streetnavd-test-{os.getpid()}-{time.monotonic_ns()}"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(b"\0" + name.encode())
    sock.settimeout(2.0)
    try:
        n = make_notifier({"NOTIFY_SOCKET": "@" + name})
        assert n.watchdog()
        assert sock.recv(100) == b"WATCHDOG=1"
    finally:
        sock.close()


def test_a_vanished_manager_is_counted_not_raised(tmp_path, make_notifier):
    n = make_notifier({"NOTIFY_SOCKET": str(tmp_path / "gone.sock")})
    assert n.enabled
    assert n.watchdog() is False
    assert n.errors == 1


def test_watchdog_period_follows_sd_watchdog_enabled_rules(make_notifier):
    me = os.getpid()
    assert watchdog_period_s({"WATCHDOG_USEC": "5000000"}) == 5.0
    assert watchdog_period_s({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": str(me)}) == 5.0
    assert watchdog_period_s({"WATCHDOG_USEC": "5000000", "WATCHDOG_PID": str(me + 1)}) is None
    assert watchdog_period_s({"WATCHDOG_USEC": "0"}) is None
    assert watchdog_period_s({"WATCHDOG_USEC": "soon"}) is None
    assert watchdog_period_s({}) is None
    # No manager, no watchdog, whatever the variable says.
    assert make_notifier({"WATCHDOG_USEC": "5000000"}).watchdog_s is None


class FakeCore:
    def __init__(self):
        self.text = "ready STABILIZE wp - - nofix"

    def status(self):
        return self.text


def test_service_notifier_start_ready_watchdog_status(notify_socket, tmp_path, make_notifier):
    path, sock = notify_socket
    n = make_notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "2000000"})
    state = {"wait": "waiting for the autopilot heartbeat"}
    health = tmp_path / "health"
    sn = ServiceNotifier(n, lambda core, now: state["wait"], health_file=health)
    assert sn.watchdog_interval_s == 0.5
    core = FakeCore()
    t = 0.0
    msgs: list[str] = []
    for _ in range(100):  # 2 s of 50 Hz ticks, still waiting
        sn.on_tick(core, t)
        msgs += _drain(sock)  # the kernel queues only about 10 datagrams per socket
        t += 0.02
    assert "READY=1" not in "\n".join(msgs)
    assert msgs.count("STATUS=starting: waiting for the autopilot heartbeat") == 1
    assert 2 <= msgs.count("EXTEND_TIMEOUT_USEC=30000000") <= 3  # once a second while waiting
    assert msgs.count("WATCHDOG=1") == 4  # every 0.5 s
    assert health.read_text() == "starting: waiting for the autopilot heartbeat\n"

    state["wait"] = None
    sn.on_tick(core, t)
    msgs = _drain(sock)
    assert msgs[0] == "READY=1\nSTATUS=ready STABILIZE wp - - nofix"
    assert sn.is_ready and sn.ready_at_s == pytest.approx(t)

    # Ten seconds of ticks: watchdog every 0.5 s, status only when it changes and at most once a second.
    msgs = []
    for k in range(1, 501):
        if k == 250:
            core.text = "mission GUIDED armed wp 1/7 vo nofix"
        if k == 260:
            core.text = "mission GUIDED armed wp 1/7 landmark fix"  # within a second of the last: held back
        sn.on_tick(core, t + k * 0.02)
        msgs += _drain(sock)
    assert msgs.count("WATCHDOG=1") == 20
    statuses = [m for m in msgs if m.startswith("STATUS=")]
    assert statuses == ["STATUS=mission GUIDED armed wp 1/7 vo nofix",
                        "STATUS=mission GUIDED armed wp 1/7 landmark fix"]
    assert health.read_text() == "mission GUIDED armed wp 1/7 landmark fix\n"
    sn.stopping()
    assert _drain(sock) == ["STOPPING=1\nSTATUS=stopping"]
    assert not health.exists()


def test_no_watchdog_pings_without_a_watchdog(notify_socket, make_notifier):
    path, sock = notify_socket
    n = make_notifier({"NOTIFY_SOCKET": str(path)})
    sn = ServiceNotifier(n, lambda core, now: None)
    msgs = []
    for k in range(200):
        sn.on_tick(FakeCore(), k * 0.02)
        msgs += _drain(sock)
    assert msgs and "WATCHDOG=1" not in msgs


def test_health_status_missing_fresh_stale(tmp_path):
    f = tmp_path / "health"
    assert health_status(f, 10) == 0  # not the daemon: nothing to judge
    f.write_text("ok\n")
    now = f.stat().st_mtime
    assert health_status(f, 10, now + 5) == 0
    assert health_status(f, 10, now + 11) == 1
    os.utime(f, (now - 60, now - 60))
    r = subprocess.run([sys.executable, "-m", "streetnavd.onboard.sdnotify", "health", str(f), "10"], check=False,
                       capture_output=True, timeout=60)
    assert r.returncode == 1
    r = subprocess.run([sys.executable, "-m", "streetnavd.onboard.sdnotify", "health", str(Path(tmp_path / "none")),
                        "10"], check=False, capture_output=True, timeout=60)
    assert r.returncode == 0


def test_ready_after_max_start_wait_even_without_an_autopilot(notify_socket, make_notifier):
    # The autopilot is off: READY=1 still comes (boot and `systemctl enable --now` must not hang),
    # with a status that says what is missing; the watchdog runs on.
    path, sock = notify_socket
    n = make_notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "2000000"})
    sn = ServiceNotifier(n, lambda core, now: "waiting for the autopilot heartbeat on serial:/dev/ttyACM0:115200",
                         max_start_wait_s=30.0)
    msgs = []
    t = 0.0
    while t < 31.0:
        sn.on_tick(FakeCore(), t)
        msgs += _drain(sock)
        t += 0.02
    ready = [m for m in msgs if m.startswith("READY=1")]
    assert ready == ["READY=1\nSTATUS=running, still waiting for the autopilot heartbeat on serial:/dev/ttyACM0:115200"]
    assert sn.is_ready and sn.ready_at_s == pytest.approx(30.0, abs=0.03)
    assert msgs[-1] == "WATCHDOG=1" or "WATCHDOG=1" in msgs[-5:]
