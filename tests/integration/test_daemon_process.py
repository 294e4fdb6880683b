"""streetnavd run and streetnavd fake-autopilot as separate processes over loopback UDP.

The daemon renders its camera from the SIM_STATE truth the fake autopilot streams (the simulated
camera stand-in), takes off by itself, flies a short mission with one landmark, and the test
reads the vehicle's true position from a second link of the fake autopilot.
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import time
from dataclasses import replace

import pytest
import yaml

from streetnavd.mission import write_mission

pytestmark = pytest.mark.slow


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_daemon_flies_a_short_mission_against_the_fake_autopilot_process(paper, tmp_path):
    from pymavlink import mavutil

    from streetnavd.mavlink.connection import use_mavlink2_dialect
    from streetnavd.mission import geodetic_to_ned

    wp = paper.mission.waypoints[0]
    mission = replace(paper.mission, name="short", altitude_m=60.0, waypoints=(wp,),
                      start_yaw_rad=math.atan2(wp.east_m, wp.north_m))
    mission_path = tmp_path / "mission.yaml"
    write_mission(mission_path, mission)
    ap_port, gcs_port = _free_udp_port(), _free_udp_port()
    cfg = {
        "mavlink": {"url": f"udpout:127.0.0.1:{ap_port}"},
        "camera": {"source": "sim", "sim_seed": 0, "fps": 15},
        "mission": str(mission_path),
        "flight": {"auto_takeoff": True},
        "logging": {"dir": str(tmp_path / "logs"), "level": "info"},
    }
    cfg_path = tmp_path / "streetnavd.yaml"
    cfg_path.write_text(yaml.safe_dump(cfg))
    env = dict(os.environ)
    start_yaw_deg = math.degrees(mission.start_yaw_rad)
    ap = subprocess.Popen([sys.executable, "-m", "streetnavd", "fake-autopilot", "--listen",
                           f"udpin:127.0.0.1:{ap_port}", "--listen", f"udpin:127.0.0.1:{gcs_port}",
                           "--start", f"0,0,{start_yaw_deg:.3f}", "--seed", "3"],
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    daemon = None
    try:
        time.sleep(1.0)
        daemon = subprocess.Popen([sys.executable, "-m", "streetnavd", "run", "--config", str(cfg_path)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
        use_mavlink2_dialect()
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=250, source_component=1,
                                         dialect="ardupilotmega")
        origin = mission.origin
        deadline = time.monotonic() + 150.0
        last_hb = 0.0
        near_since = None
        truth = None
        while time.monotonic() < deadline:
            now = time.monotonic()
            if now - last_hb > 0.5:
                gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
                gcs.mav.command_long_send(1, 1, 511, 0, 108, 200000, 0, 0, 0, 0, 0)  # SIM_STATE at 5 Hz
                last_hb = now
            msg = gcs.recv_match(type="SIM_STATE", blocking=True, timeout=0.2)
            if msg is None:
                assert daemon.poll() is None, "the daemon exited early"
                continue
            n, e = geodetic_to_ned(msg.lat_int / 1e7, msg.lon_int / 1e7, origin)
            alt = msg.alt - origin.alt_m
            truth = (n, e, alt)
            d = math.hypot(n - wp.north_m, e - wp.east_m)
            if d < 2.0 and alt > 50.0:
                near_since = near_since or now
                if now - near_since > 4.0:  # arrived and holding there
                    break
            else:
                near_since = None
        assert truth is not None, "no SIM_STATE from the fake autopilot"
        d = math.hypot(truth[0] - wp.north_m, truth[1] - wp.east_m)
    finally:
        for p in (daemon, ap):
            if p is not None and p.poll() is None:
                p.terminate()
        errors = {}
        for name, p in (("daemon", daemon), ("fake-autopilot", ap)):
            if p is not None:
                try:
                    _, err = p.communicate(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    _, err = p.communicate()
                errors[name] = err.decode(errors="replace")
        if "gcs" in locals():
            gcs.close()
    assert daemon.returncode == 0, errors["daemon"][-3000:]
    # (Checked after the processes have stopped, so that a miss shows what the daemon said: it failed
    # once in a clean-clone CI run in session 23, 2.3 m off, and passed in 8 runs since.)
    notable = [line for line in errors["daemon"].splitlines()
               if any(k in line for k in ('"warning"', '"error"', "mission_complete", "waypoint_passed", "reanchor"))]
    assert d < 2.0, (f"vehicle at N{truth[0]:.1f} E{truth[1]:.1f} alt {truth[2]:.1f}, {d:.1f} m from {wp.name}",
                     notable[-25:])
    # The daemon measured its camera's latency from the frames (in its frame thread, on ATTITUDE
    # over UDP): the sim camera renders the SIM_STATE truth moved to the frame time, so what is
    # left is the link's and the loop's delay, ~10 ms (measured 9.5 on a quiet machine). The
    # first trusted value has a standard deviation up to 8 ms (TimeOffsetConfig.max_std_s; on a
    # loaded CI machine it came at -5.8 +- 8.0 ms): it must lie within 3 of them of the final one,
    # which the daemon logs at its stop over the whole window, and that one near the truth.
    events = [json.loads(line) for line in errors["daemon"].splitlines() if line.startswith("{")]
    measured = [e for e in events if e.get("event") == "camera_latency_measured"]
    stopped = [e for e in events if e.get("event") == "daemon_stopped"]
    assert measured and stopped, (measured, stopped)
    final_ms, first = stopped[-1]["camera_latency_ms"], measured[0]
    assert -5.0 <= final_ms <= 40.0, stopped[-1]
    assert abs(first["latency_ms"] - final_ms) <= 3.0 * first["std_ms"], (first, final_ms)
    tracks = list((tmp_path / "logs").glob("*/track.csv"))
    assert tracks and tracks[0].read_text().count("\n") > 50
