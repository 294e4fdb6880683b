"""A daemon-written tlog read back with pymavlink: estimates and setpoints, timestamps of the flight.

The wall-clock daemon (``run_daemon`` + the run command's :class:`DaemonServices`) flies against
``streetnavd fake-autopilot`` over loopback UDP: it takes off by itself (GUIDED, arm, take-off to
5 m), then a stub navigator (the real one is tested elsewhere) turns every camera frame into a
scripted estimate and a velocity setpoint. What the tlog holds is compared with what the daemon
did: every estimate and setpoint it sent, in order, on a clock that matches the run's.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from streetnavd.commands.run import DaemonServices
from streetnavd.core.guidance import Setpoint
from streetnavd.core.mission import Mission, Origin, Waypoint
from streetnavd.core.navigator import NavResult
from streetnavd.logs.logdir import read_flight_rows
from streetnavd.logs.tlog import read_tlog
from streetnavd.onboard.camera.sources import Frame, LatestSlot
from streetnavd.onboard.daemon import CoreSettings, DaemonCore, run_daemon
from streetnavd.onboard.sdnotify import Notifier
from streetnavd.onboard.vehicle_link import VehicleLink

from .conftest import free_udp_port, wait_heartbeat

SETPOINT = Setpoint(3.0, 0.5, 0.0, 0.3)


class ScriptedNav:
    """Estimate north = 0.1 m per frame from the start; always the same setpoint."""

    def __init__(self):
        self.complete = False
        self.results: list[NavResult] = []

    def step(self, image, roll, pitch, yaw, alt_m, t_s):
        k = len(self.results)
        r = NavResult(t_s=t_s, mode="vo", waypoint_index=0, north_m=0.1 * k, east_m=-0.05 * k, down_m=-alt_m,
                      yaw_rad=yaw, cov_ne_m2=np.eye(2) * 0.3, reported_north_m=0.1 * k, reported_east_m=-0.05 * k,
                      setpoint=SETPOINT, fix_applied=False, mission_complete=False, vo_ok=True, vo_reason=None,
                      fix_reason=None)
        self.results.append(r)
        return r


class Camera:
    """Frames at 20 Hz from a capture thread into a one-slot buffer."""

    def __init__(self):
        self.slot = LatestSlot()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()

    def _run(self):
        k = 0
        rng = np.random.default_rng(0)
        while not self._stop.wait(0.05):
            # A textured, noisy picture: black or repeated frames are camera failures (camera.health).
            img = rng.integers(40, 200, (60, 80), dtype=np.uint8)
            self.slot.put(Frame(img, time.monotonic(), k))
            k += 1

    def latest(self):
        return self.slot.take()

    def close(self):
        self._stop.set()
        self._thread.join(2)


@pytest.fixture
def fake_autopilot(tmp_path):
    port = free_udp_port()
    with (tmp_path / "fake.log").open("w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "streetnavd", "fake-autopilot", "--listen",
                                 f"udpin:127.0.0.1:{port}", "--param", "WPNAV_SPEED_UP=500", "--wind", "0,0,0"],
                                cwd=tmp_path, stdout=out, stderr=subprocess.STDOUT,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        wait_heartbeat(port)
        yield port
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


@pytest.mark.slow
def test_daemon_tlog_holds_its_estimates_and_setpoints_on_the_flights_clock(tmp_path, fake_autopilot):
    mission = Mission(name="tlog-test", altitude_m=5.0, waypoints=(Waypoint("a", 200.0, 0.0),),
                      origin=Origin(56.4690, 84.9480, 120.0))
    link = VehicleLink(f"udpout:127.0.0.1:{fake_autopilot}", system_id=1, component_id=191)
    camera = Camera()
    nav = ScriptedNav()
    services = DaemonServices(link, camera, mission, logs_dir=tmp_path / "logs", notifier=Notifier(environ={}))
    core = DaemonCore(mission, nav, link, CoreSettings(auto_takeoff=True, takeoff_alt_m=5.0, command_retry_s=0.5,
                                                       setpoint_rate_hz=15.0), services.flight_log)
    t_unix_start = time.time()

    async def main():
        stop = asyncio.Event()
        deadline = time.monotonic() + 40.0

        def on_tick(c, now):
            services.on_tick(c, now)
            if c.counters.setpoints_sent >= 45 or now > deadline:
                stop.set()

        await run_daemon(core, services.source, tick_hz=50.0, stop=stop, on_tick=on_tick)

    try:
        asyncio.run(main())
    finally:
        services.close()
        camera.close()
        link.close()
    t_unix_end = time.time()
    c = core.counters
    assert c.setpoints_sent >= 45, (vars(c), core.phase)

    run_dir = services.flight_dir
    records = read_tlog(run_dir / "mavlink.tlog")
    times = [t for t, _ in records]
    assert all(b > a for a, b in itertools.pairwise(times))
    assert t_unix_start <= times[0] and times[-1] <= t_unix_end

    ours = [(t, m) for t, m in records if m.get_srcSystem() == 1 and m.get_srcComponent() == 191]
    vpe = [(t, m) for t, m in ours if m.get_type() == "VISION_POSITION_ESTIMATE"]
    sp = [(t, m) for t, m in ours if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(vpe) == c.estimates_sent
    assert len(sp) == c.setpoints_sent + 1  # + the zero-velocity hold at shutdown
    for _, m in sp[:-1]:
        assert (m.type_mask, m.coordinate_frame, m.target_system) == (2503, 1, 1)
        assert (m.vx, m.vy, m.vz) == pytest.approx((3.0, 0.5, 0.0)) and m.yaw == pytest.approx(0.3)
    assert (sp[-1][1].vx, sp[-1][1].vy) == (0.0, 0.0)

    # Setpoints only after the autopilot said GUIDED + armed, at the configured rate on the tlog's clock.
    guided_armed = [t for t, m in records if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                    and m.custom_mode == 4 and m.base_mode & 128]
    assert guided_armed and guided_armed[0] < sp[0][0]
    rate = (len(sp) - 2) / (sp[-2][0] - sp[0][0])
    assert rate == pytest.approx(15.0, rel=0.1)

    # The navigator's estimates went out in order, each stamped with its frame time; the tlog's
    # record time of each is that frame time (monotonic) moved to UNIX time by flight.json's clocks.
    info = json.loads((run_dir / "flight.json").read_text())
    offset = info["clock"]["unix_s"] - info["clock"]["monotonic_s"]
    nav_vpe = vpe[len(vpe) - len(nav.results):]
    assert [round(m.x, 4) for _, m in nav_vpe] == [round(r.reported_north_m, 4) for r in nav.results]
    assert [round(m.y, 4) for _, m in nav_vpe] == [round(r.reported_east_m, 4) for r in nav.results]
    assert all(m.x == 0.0 and m.y == 0.0 for _, m in vpe[:len(vpe) - len(nav.results)])  # static start point
    lag = np.array([t - (m.usec / 1e6 + offset) for t, m in nav_vpe])
    assert lag.min() > -0.01 and lag.max() < 0.25  # sent a few ms after the frame was taken
    assert len(nav.results) >= 40

    # The per-frame CSV has one row per navigator frame, on the same frame times.
    rows = read_flight_rows(run_dir)
    assert len(rows) == len(nav.results)
    assert [r["t_s"] for r in rows] == pytest.approx([m.usec / 1e6 for _, m in nav_vpe], abs=2e-6)
    assert not any(math.isnan(r["vn_cmd_m_s"]) for r in rows)
