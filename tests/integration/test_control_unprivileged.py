"""Issue 8.8: the control plane of a daemon that runs unprivileged (as systemd's DynamicUser would).

A child process imports the daemon's code as root, then drops to ``nobody`` with one supplementary
group (the operators' group) before it opens anything: the run command's own wiring
(``_control_plane``) around a real core serves the socket and stores uploads. Clients: root (here,
the test), an operator (another uid in the group) and an outsider (another uid, not in it).
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from streetnavd.mission import load_mission
from streetnavd.onboard.control.bundle import upload_request
from streetnavd.onboard.control.client import ControlUnavailable, request
from streetnavd.onboard.control.store import MissionStore
from tests.integration.test_control_socket import CHILD, SYSTEM_PYTHON
from tests.unit.test_control_store import fingerprint, write_mission_dir

NOBODY = 65534
OPERATORS = 4243
OPERATOR_UID, OUTSIDER_UID = 65533, 65532

pytestmark = [
    pytest.mark.skipif(os.geteuid() != 0, reason="needs root to drop to another user"),
    pytest.mark.skipif(not os.access(SYSTEM_PYTHON, os.X_OK), reason=f"needs {SYSTEM_PYTHON}"),
]

DAEMON = r"""
import asyncio, concurrent.futures.thread, json, os, signal, sys
from pathlib import Path
import pymap3d  # used lazily by the mission code: load it while the files are readable
from streetnavd.commands.run import _control_plane
from streetnavd.config import ControlConfig, DaemonConfig
from streetnavd.core.geometry import CameraModel
from streetnavd.core.navigator import Navigator
from streetnavd.onboard.daemon import CoreSettings, DaemonCore
from streetnavd.log import configure_logging
from streetnavd.mission import load_mission
from streetnavd.onboard.vehicle_link import VehicleLink
import streetnavd.onboard.control.server, streetnavd.onboard.control.service
import streetnavd.onboard.control.store, streetnavd.onboard.control.push

state, sock, group, port = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], int(sys.argv[4])
configure_logging("info", json=True)
link = VehicleLink(f"udpout:127.0.0.1:{port}")
os.chdir("/")
os.setgroups([int(group)])
os.setgid(65534)
os.setuid(65534)  # from here on: nobody, as the service's transient user would be
assert os.geteuid() == 65534
mission = load_mission(state / "mission.yaml")
camera = CameraModel.default()
core = DaemonCore(mission, Navigator(mission, camera), link, CoreSettings(takeoff_alt_m=mission.altitude_m))
cfg = DaemonConfig(state_dir=state, control=ControlConfig(socket=sock, group=group))
service = _control_plane(cfg, core, camera, None)

async def main():
    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    await service.server.start()
    print(json.dumps({"ready": True, "uid": os.geteuid()}), flush=True)
    await stop.wait()
    print(json.dumps({"mission": core.mission.name, "refused": service.server.refused}), flush=True)
    await service.server.close()

asyncio.run(main())
"""


def _as(sock: Path, uid: int, gid: int, groups: tuple[int, ...] = ()) -> dict:
    r = subprocess.run([SYSTEM_PYTHON, "-I", "-c", CHILD, str(sock), json.dumps({"cmd": "status"})], user=uid,
                       group=gid, extra_groups=list(groups), capture_output=True, text=True, timeout=20,
                       check=False, cwd="/")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_an_unprivileged_daemon_serves_its_group_stores_uploads_as_itself_and_refuses_outsiders():
    from tests.integration.conftest import free_udp_port

    base = Path(tempfile.mkdtemp(prefix="sn-unpriv-", dir="/tmp"))
    daemon = None
    try:
        os.chmod(base, 0o755)
        a = write_mission_dir(base / "a", "alpha", seed=1)
        b = write_mission_dir(base / "b", "bravo", seed=2, n_waypoints=4)
        state, run_dir = base / "state", base / "run"
        MissionStore(state).store_path(a)
        run_dir.mkdir(mode=0o750)
        for p in [state, run_dir, *state.rglob("*")]:  # as systemd's StateDirectory=/RuntimeDirectory= would
            os.chown(p, NOBODY, NOBODY)
        sock = run_dir / "control.sock"
        daemon = subprocess.Popen([sys.executable, "-c", DAEMON, str(state), str(sock), str(OPERATORS),
                                   str(free_udp_port())], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  text=True, cwd="/")
        first = json.loads(daemon.stdout.readline() or "{}")
        assert first.get("ready") and first["uid"] == NOBODY, daemon.stderr.read()[-3000:]

        st = os.stat(sock)
        assert (st.st_uid, st.st_gid, stat.S_IMODE(st.st_mode)) == (NOBODY, OPERATORS, 0o660)
        assert os.stat(run_dir).st_gid == OPERATORS  # its 0750 directory lets the operators through
        # An operator (in the group, not the daemon's user) uploads; the daemon stores as itself.
        assert _as(sock, OPERATOR_UID, OPERATORS)["answer"]["mission"]["name"] == "alpha"
        assert _as(sock, OUTSIDER_UID, OUTSIDER_UID) == {"connect": "EACCES"}
        answer = request(sock, upload_request(b)[1])  # root
        assert answer["ok"] and answer["active"], answer
        assert fingerprint(load_mission(state / "mission.yaml")) == fingerprint(load_mission(b))
        owners = {(p.stat().st_uid, p.name) for p in state.rglob("*") if answer["version"] in str(p)}
        assert owners and {uid for uid, _ in owners} == {NOBODY}
        assert os.stat(state / "mission.yaml").st_uid == NOBODY
        # Someone loosens the socket and its directory by hand: the peer check still keeps the outsider out.
        os.chmod(run_dir, 0o755)
        os.chmod(sock, 0o666)
        assert _as(sock, OUTSIDER_UID, OUTSIDER_UID)["answer"]["code"] == "forbidden"
        daemon.terminate()
        out, err = daemon.communicate(timeout=15)
        last = json.loads(out.strip().splitlines()[-1])
        assert last == {"mission": "bravo", "refused": 1}, err[-3000:]
        assert daemon.returncode == 0, err[-3000:]
        assert not sock.exists()
    finally:
        if daemon is not None and daemon.poll() is None:
            daemon.kill()
            daemon.communicate(timeout=5)
        shutil.rmtree(base, ignore_errors=True)


def test_a_daemon_that_is_not_in_the_control_group_cannot_hand_the_socket_to_it():
    base = Path(tempfile.mkdtemp(prefix="sn-unpriv-", dir="/tmp"))
    try:
        a = write_mission_dir(base / "a", "alpha", seed=1)
        state, run_dir = base / "state", base / "run"
        MissionStore(state).store_path(a)
        run_dir.mkdir()
        for p in [base, state, run_dir, *state.rglob("*")]:
            os.chown(p, NOBODY, NOBODY)
        from tests.integration.conftest import free_udp_port

        script = DAEMON.replace("os.setgroups([int(group)])", "os.setgroups([])")
        r = subprocess.run([sys.executable, "-c", script, str(state), str(run_dir / "control.sock"), str(OPERATORS),
                            str(free_udp_port())], capture_output=True, text=True, timeout=60, check=False, cwd="/")
        assert r.returncode != 0
        assert "must be a member of control.group" in r.stderr
        assert not (run_dir / "control.sock").exists()
        with pytest.raises(ControlUnavailable):
            request(run_dir / "control.sock", {"cmd": "status"}, timeout_s=1.0)
    finally:
        shutil.rmtree(base, ignore_errors=True)
