"""``streetnavd run`` as its own process serves its control socket; the ``mission`` commands as processes.

The daemon starts with no --mission and no ``mission:``: it loads the mission stored in its state
directory (the store's layout). Over its socket it answers ``status`` and ``mission show``, takes
an upload with ``--push``, after which the fake autopilot (its own process) holds the waypoints,
read back by a ground station on a second link. SIGTERM ends it cleanly and removes the socket.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
import yaml

from streetnavd.mavlink.connection import open_link
from streetnavd.mission import load_mission
from streetnavd.onboard.control.client import ControlUnavailable, request
from streetnavd.onboard.control.push import mission_items
from streetnavd.onboard.control.store import MissionStore
from tests.integration.conftest import fake_process
from tests.unit.test_control_store import fingerprint, write_mission_dir

pytestmark = pytest.mark.slow


def _status_when_linked(sock, daemon, timeout_s: float = 60.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        assert daemon.poll() is None, "the daemon exited early"
        try:
            st = request(sock, {"cmd": "status"}, timeout_s=5.0)
        except ControlUnavailable:
            time.sleep(0.2)
            continue
        if st["link_up"] and st["phase"] == "ready":
            return st
        time.sleep(0.2)
    raise AssertionError(f"no linked status on {sock} within {timeout_s} s")


def _download(port: int) -> list:
    """Read the autopilot's mission as a ground station does (REQUEST_LIST, COUNT, REQUEST_INT...)."""
    gcs = open_link(f"udpout:127.0.0.1:{port}", 255, 190)
    try:
        gcs.mav.heartbeat_send(6, 8, 0, 0, 4)
        gcs.mav.mission_request_list_send(1, 1, 0)
        count = gcs.recv_match(type="MISSION_COUNT", blocking=True, timeout=5)
        assert count is not None, "no MISSION_COUNT"
        items = []
        for seq in range(count.count):
            gcs.mav.mission_request_int_send(1, 1, seq, 0)
            it = gcs.recv_match(type="MISSION_ITEM_INT", blocking=True, timeout=5)
            assert it is not None and it.seq == seq
            items.append(it)
        gcs.mav.mission_ack_send(1, 1, 0, 0)
        return items
    finally:
        gcs.close()


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "streetnavd", *args], capture_output=True, text=True,
                          timeout=60, check=False)


def test_the_daemon_process_serves_status_show_and_upload_with_push_on_its_socket(tmp_path):
    a = write_mission_dir(tmp_path / "a", "alpha", seed=1)
    b = write_mission_dir(tmp_path / "b", "bravo", seed=2, n_waypoints=4)
    state = tmp_path / "state"
    first = MissionStore(state).store_path(a)
    sock = tmp_path / "run" / "control.sock"
    with fake_process(tmp_path, n_links=2) as ap:
        cfg = {"mavlink": {"url": f"udpout:127.0.0.1:{ap.ports[0]}"},
               "camera": {"source": "sim", "sim_seed": 0, "fps": 10},
               "logging": {"level": "info"}, "state_dir": str(state), "control": {"socket": str(sock)}}
        cfg_path = tmp_path / "streetnavd.yaml"
        cfg_path.write_text(yaml.safe_dump(cfg))
        env = {k: v for k, v in os.environ.items() if k != "RUNTIME_DIRECTORY"}
        with open(tmp_path / "daemon.log", "w") as log:
            daemon = subprocess.Popen([sys.executable, "-m", "streetnavd", "run", "--config", str(cfg_path)],
                                      stdout=subprocess.DEVNULL, stderr=log, env=env)
        try:
            st = _status_when_linked(sock, daemon)
            assert st["mission"]["name"] == "alpha" and st["mission"]["version"] == first.version
            assert st["mission"]["source"] == str(state / "mission.yaml")
            # On the ground and disarmed the navigator has processed no frame: the simulated camera
            # sees nothing below its minimum height (measured: 0, mode STABILIZE, disarmed).
            assert st["flying"] is False and st["armed"] is False and st["frames"] == 0, st
            assert oct(os.stat(sock).st_mode & 0o777) == "0o660"
            shown = _cli("mission", "show", "--socket", str(sock))
            assert shown.returncode == 0, shown.stderr
            assert "mission 'alpha': 3 waypoints" in shown.stdout and first.version in shown.stdout

            up = _cli("mission", "upload", str(b), "--socket", str(sock), "--push")
            assert up.returncode == 0, up.stdout + up.stderr
            assert "active now" in up.stdout and "pushed to the autopilot: 5 items" in up.stdout
            shown = _cli("mission", "show", "--socket", str(sock))
            assert "mission 'bravo': 4 waypoints" in shown.stdout
            st = request(sock, {"cmd": "status"})
            assert st["mission"]["name"] == "bravo" and st["control"]["activations"] == 1
            assert fingerprint(load_mission(state / "mission.yaml")) == fingerprint(load_mission(b))

            got = _download(ap.ports[1])
            want = mission_items(load_mission(b))
            assert len(got) == len(want) == 5
            assert [(i.x, i.y, i.z, i.frame, i.command) for i in got[1:]] == \
                   [(w.x, w.y, w.z, w.frame, w.command) for w in want[1:]]
        finally:
            if daemon.poll() is None:
                daemon.send_signal(signal.SIGTERM)
            try:
                daemon.wait(15)
            except subprocess.TimeoutExpired:
                daemon.kill()
                daemon.wait(5)
    log_text = (tmp_path / "daemon.log").read_text()
    assert daemon.returncode == 0, log_text[-3000:]
    assert "mission_uploaded" in log_text and "mission_pushed" in log_text
    assert not sock.exists()
