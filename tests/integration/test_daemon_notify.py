"""systemd notifications from the daemon to a NOTIFY_SOCKET the test opens.

- ``streetnavd run`` as a process: STATUS while it waits for the autopilot, READY=1 once the
  fake autopilot's heartbeat is in and the camera delivered a frame, WATCHDOG=1 at a quarter of
  WATCHDOG_USEC, STOPPING=1 and exit 0 on SIGTERM.
- The wall-clock runner in-process with a link whose read blocks for 2 s: the pings stop for
  exactly that long while a camera thread keeps producing frames, and every ping comes from the
  event loop's thread.

Loopback only; every wait is bounded.
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from streetnavd.commands.run import DaemonServices
from streetnavd.core.mission import Mission, Origin, Waypoint
from streetnavd.onboard.camera.sources import Frame, LatestSlot
from streetnavd.onboard.daemon import CoreSettings, DaemonCore, run_daemon
from streetnavd.onboard.sdnotify import Notifier
from streetnavd.onboard.vehicle_link import AttitudeSample, AutopilotState

from .conftest import free_udp_port, wait_until

ORIGIN_YAML = "origin: {lat_deg: 56.4690, lon_deg: 84.9480, alt_m: 120.0}\n"


class NotifyListener:
    """A NOTIFY_SOCKET (short path: AF_UNIX paths are limited to 107 bytes) read by a thread."""

    def __init__(self):
        self.dir = tempfile.mkdtemp(prefix="snd-")
        self.path = os.path.join(self.dir, "notify")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.1)
        self.got: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="notify-listener", daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            t = time.monotonic()
            for line in data.decode().split("\n"):
                self.got.append((t, line))

    def lines(self, prefix: str) -> list[tuple[float, str]]:
        return [(t, s) for t, s in list(self.got) if s.startswith(prefix)]

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self.sock.close()
        os.unlink(self.path)
        os.rmdir(self.dir)


@pytest.fixture
def listener():
    lst = NotifyListener()
    yield lst
    lst.close()


def _write_flight_files(tmp_path: Path, port: int) -> Path:
    import cv2

    (tmp_path / "imgs").mkdir()
    rng = np.random.default_rng(1)
    for i in range(200):
        cv2.imwrite(str(tmp_path / "imgs" / f"f{i:03d}.png"), (rng.random((60, 80)) * 255).astype(np.uint8))
    (tmp_path / "camera.yaml").write_text("width: 80\nheight: 60\nfx: 70\nfy: 70\ncx: 40\ncy: 30\n")
    (tmp_path / "mission.yaml").write_text("name: notify-test\n" + ORIGIN_YAML + "altitude_m: 20\n"
                                           "waypoints:\n  - {name: a, north_m: 50, east_m: 0}\n")
    cfg = tmp_path / "daemon.yaml"
    cfg.write_text(f"mavlink: {{url: 'udpout:127.0.0.1:{port}'}}\n"
                   "camera: {source: folder, folder: imgs, fps: 20, calibration: camera.yaml}\n"
                   "mission: mission.yaml\nflight: {auto_takeoff: false}\nlogging: {dir: logs, level: info}\n")
    return cfg


def _stop(proc: subprocess.Popen, timeout_s: float = 15.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            return proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
            raise
    return proc.returncode


@pytest.mark.slow
def test_daemon_process_waits_then_ready_then_watchdog_then_stopping(tmp_path, listener):
    port = free_udp_port()
    cfg = _write_flight_files(tmp_path, port)
    health = tmp_path / "health"
    env = {**os.environ, "NOTIFY_SOCKET": listener.path, "WATCHDOG_USEC": "1000000",
           "STREETNAVD_HEALTH_FILE": str(health), "PYTHONUNBUFFERED": "1"}
    env.pop("WATCHDOG_PID", None)
    daemon_log = tmp_path / "daemon.log"
    fake = None
    with daemon_log.open("w") as out:
        daemon = subprocess.Popen([sys.executable, "-m", "streetnavd", "run", "--config", str(cfg)], cwd=tmp_path,
                                  env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        # No autopilot yet: it says what it waits for, keeps extending the start timeout, is not ready.
        wait_until(lambda: listener.lines("STATUS=starting: waiting for the autopilot"), 30, "the waiting status")
        wait_until(lambda: len(listener.lines("EXTEND_TIMEOUT_USEC=")) >= 2, 10, "start timeout extensions")
        assert not listener.lines("READY=1"), daemon_log.read_text()
        assert "starting" in health.read_text()

        with (tmp_path / "fake.log").open("w") as out:
            fake = subprocess.Popen([sys.executable, "-m", "streetnavd", "fake-autopilot", "--listen",
                                     f"udpin:127.0.0.1:{port}"], cwd=tmp_path, stdout=out, stderr=subprocess.STDOUT)
        t_fake = time.monotonic()
        wait_until(lambda: listener.lines("READY=1"), 30, "READY=1")
        t_ready = listener.lines("READY=1")[0][0]
        assert t_ready > t_fake
        assert len(listener.lines("READY=1")) == 1
        status = [s for t, s in listener.got if s.startswith("STATUS=") and t >= t_ready]
        assert status and "link up" in status[0] and status[0].startswith("STATUS=ready")

        time.sleep(3.0)
        pings = [t for t, _ in listener.lines("WATCHDOG=1") if t > t_ready]
        gaps = np.diff(pings)
        assert len(pings) >= 9, pings  # every 0.25 s
        assert gaps.max() < 0.5  # systemd wants one within half of WatchdogSec
        assert np.median(gaps) == pytest.approx(0.25, abs=0.05)
        assert "ready" in health.read_text()

        assert _stop(daemon) == 0, daemon_log.read_text()
        wait_until(lambda: listener.lines("STOPPING=1"), 2.0, "STOPPING=1")
        assert not health.exists()
    finally:
        _stop(daemon)
        if fake is not None:
            _stop(fake)
    tlogs = list((tmp_path / "logs").glob("flight-*/mavlink.tlog"))
    assert len(tlogs) == 1 and tlogs[0].stat().st_size > 1000


# ----------------------------------------------------------------------------- a blocked loop


class WedgingLink:
    """A connected autopilot whose read blocks once for ``wedge_s`` (a hung serial read, say)."""

    url = "scripted:"

    def __init__(self, wedge_at_s: float, wedge_s: float):
        self.state = AutopilotState()
        self.state.alt_m = 0.0
        self.tap = None
        self.wedge_at_s, self.wedge_s = wedge_at_s, wedge_s
        self.t_start: float | None = None
        self.wedge_window: tuple[float, float] | None = None

    def poll(self, now_s):
        self.t_start = now_s if self.t_start is None else self.t_start
        self.state.last_heartbeat_s = now_s
        if self.wedge_window is None and now_s - self.t_start >= self.wedge_at_s:
            t0 = time.monotonic()
            time.sleep(self.wedge_s)  # blocks the event loop's thread, as a blocking call would
            self.wedge_window = (t0, time.monotonic())
        return []

    def heartbeat_due(self, now_s, period_s=1.0):
        return False

    def connected(self, now_s, timeout_s):
        return True

    def attitude_at(self, t):
        return AttitudeSample(t, 0.0, 0.0, 0.0)

    def request_streams(self):
        pass

    def send_origin(self, *a):
        pass

    def send_estimate(self, *a, **k):
        pass

    def send_setpoint(self, *a):
        pass


class CameraThread:
    """A capture thread filling a one-slot buffer at 100 Hz, like OpenCvSource."""

    def __init__(self):
        self.slot = LatestSlot()
        self.times: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()

    def _run(self):
        k = 0
        img = np.zeros((8, 8), np.uint8)
        while not self._stop.wait(0.01):
            t = time.monotonic()
            self.slot.put(Frame(img, t, k))
            self.times.append(t)
            k += 1

    def latest(self):
        return self.slot.take()

    def close(self):
        self._stop.set()
        self._thread.join(2)


class StubNav:
    complete = False


@pytest.mark.slow
def test_a_blocked_main_loop_stops_the_watchdog_while_other_threads_run(listener):
    mission = Mission(name="wedge", altitude_m=100.0, waypoints=(Waypoint("a", 10.0, 0.0),),
                      origin=Origin(56.469, 84.948, 120.0))
    link = WedgingLink(wedge_at_s=1.0, wedge_s=2.0)
    camera = CameraThread()
    notifier = Notifier(environ={"NOTIFY_SOCKET": listener.path, "WATCHDOG_USEC": "400000"})
    senders: list[tuple[int, str]] = []
    real_notify = notifier.notify

    def recording_notify(*assignments):
        senders.append((threading.get_ident(), assignments[0]))
        return real_notify(*assignments)

    notifier.notify = recording_notify
    services = DaemonServices(link, camera, mission, logs_dir=None, notifier=notifier)
    core = DaemonCore(mission, StubNav(), link, CoreSettings())
    loop_thread: list[int] = []

    async def main():
        loop_thread.append(threading.get_ident())
        stop = asyncio.Event()
        asyncio.get_running_loop().call_later(4.0, stop.set)
        await run_daemon(core, services.source, tick_hz=50.0, stop=stop, on_tick=services.on_tick)

    try:
        asyncio.run(main())
    finally:
        services.close()
        camera.close()
    w0, w1 = link.wedge_window
    assert w1 - w0 >= 1.95
    ready = listener.lines("READY=1")
    assert len(ready) == 1 and ready[0][0] < w0  # link up and a frame delivered before the wedge
    pings = [t for t, _ in listener.lines("WATCHDOG=1")]
    before = [t for t in pings if t < w0]
    during = [t for t in pings if w0 + 0.02 < t < w1 - 0.02]
    after = [t for t in pings if t >= w1]
    assert len(before) >= 7 and len(after) >= 7, pings  # every 0.1 s
    assert during == []
    gaps = np.diff(pings)
    assert gaps.max() >= 1.95  # the wedge
    assert np.sort(gaps)[-2] < 0.3  # and nothing else
    # The camera thread went on producing frames throughout: pings do not come from a side thread.
    assert sum(1 for t in camera.times if w0 < t < w1) >= 100
    assert {tid for tid, a in senders if a == "WATCHDOG=1"} == set(loop_thread)
    # Sent at shutdown, just before this line: give the listener thread a moment to read it.
    wait_until(lambda: listener.lines("STOPPING=1"), 2.0, "STOPPING=1")
