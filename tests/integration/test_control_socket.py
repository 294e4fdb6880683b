"""The control socket over real unix sockets: uploads, show, flying refusals, concurrency, who may connect.

The daemon side is the run command's own wiring (``_control_plane``, ``_activate``) around a real
:class:`DaemonCore` whose link points at a port nobody answers; the core's ``phase`` is set by hand
to what the flying daemon would be in. Clients are the ``streetnavd mission`` commands in-process,
raw requests (a client the daemon must not trust), and processes of other users (``nobody``).
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import stat
import subprocess
import tempfile
import threading
from pathlib import Path

import pytest

from streetnavd.cli import main
from streetnavd.commands.run import _control_plane
from streetnavd.config import ControlConfig, DaemonConfig
from streetnavd.core.geometry import CameraModel
from streetnavd.core.navigator import Navigator
from streetnavd.mission import load_mission
from streetnavd.onboard.control.bundle import upload_request
from streetnavd.onboard.control.client import request
from streetnavd.onboard.daemon import CoreSettings, DaemonCore
from streetnavd.onboard.vehicle_link import VehicleLink
from tests.integration.conftest import free_udp_port
from tests.unit.test_control_store import fingerprint, snapshot, template_files, write_mission_dir

SYSTEM_PYTHON = "/usr/bin/python3"  # the venv's interpreter lives under /root (0700): nobody cannot run it
TEST_GID = 4242  # a group nobody is in

CHILD = r"""
import json, socket, sys
s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
s.settimeout(5)
try:
    s.connect(sys.argv[1])
except PermissionError:
    print(json.dumps({"connect": "EACCES"}))
    sys.exit(0)
try:
    s.sendall(sys.argv[2].encode() + b"\n")
except BrokenPipeError:
    pass  # a refused peer is answered and hung up on at once
buf = b""
while not buf.endswith(b"\n"):
    chunk = s.recv(65536)
    if not chunk:
        break
    buf += chunk
print(json.dumps({"connect": "ok", "answer": json.loads(buf) if buf else None}))
"""


class Daemon:
    """A core + the daemon's control wiring, served from an event loop in a thread."""

    def __init__(self, state_dir: Path, socket_path: Path, mission_path: Path, group: str | None = None):
        self.link = VehicleLink(f"udpout:127.0.0.1:{free_udp_port()}")
        mission = load_mission(mission_path)
        self.camera = CameraModel.default()
        self.core = DaemonCore(mission, Navigator(mission, self.camera), self.link,
                               CoreSettings(takeoff_alt_m=mission.altitude_m))
        cfg = DaemonConfig(state_dir=state_dir, control=ControlConfig(socket=socket_path, group=group))
        self.service = _control_plane(cfg, self.core, self.camera, None)
        self.server = self.service.server
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()
        self.call(self.server.start())

    def call(self, coro, timeout: float = 30.0):
        return asyncio.run_coroutine_threadsafe(coro, self.loop).result(timeout)

    def in_loop(self, fn):
        async def run():
            return fn()

        return self.call(run())

    def set_phase(self, phase: str) -> None:
        def change():
            self.core.phase = phase
            self.service.on_tick(0.0)  # what the main loop does after each core tick

        self.in_loop(change)

    def close(self) -> None:
        self.call(self.server.close())
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=5)
        self.loop.close()
        self.link.close()


@pytest.fixture
def world(tmp_path):
    """Two good missions (same origin), a state dir with the first stored, a daemon serving it."""
    a = write_mission_dir(tmp_path / "a", "alpha", seed=1)
    b = write_mission_dir(tmp_path / "b", "bravo", seed=2, n_waypoints=4)
    state = tmp_path / "state"
    sock = tmp_path / "run" / "control.sock"
    assert main(["mission", "validate", str(a)]) == 0
    from streetnavd.onboard.control.store import MissionStore

    stored = MissionStore(state).store_path(a)
    d = Daemon(state, sock, stored.path)
    yield {"a": a, "b": b, "state": state, "sock": sock, "daemon": d}
    d.close()


def test_a_good_upload_becomes_the_daemons_mission_and_show_returns_it(world, capsys):
    d, sock = world["daemon"], world["sock"]
    capsys.readouterr()
    assert main(["mission", "upload", str(world["b"]), "--socket", str(sock)]) == 0
    out = capsys.readouterr().out
    assert "mission 'bravo': 4 waypoints" in out and "active now" in out
    uploaded = load_mission(world["b"])
    assert fingerprint(d.core.mission) == fingerprint(uploaded)
    assert d.core.navigator is not None and d.core.navigator.mission is d.core.mission
    assert d.core.s.takeoff_alt_m == uploaded.altitude_m
    # What the daemon loads at its next start is the same mission, templates byte for byte.
    stored = load_mission(world["state"] / "mission.yaml")
    assert fingerprint(stored) == fingerprint(uploaded) and template_files(stored) == template_files(uploaded)
    assert main(["mission", "show", "--socket", str(sock), "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["mission"]["name"] == "bravo" and len(shown["mission"]["waypoints"]) == 4
    assert [w["north_m"] for w in shown["mission"]["waypoints"]] == [w.north_m for w in uploaded.waypoints]
    assert shown["pending"] is None and shown["version"]
    assert main(["mission", "show", "--socket", str(sock)]) == 0
    assert "mission 'bravo'" in capsys.readouterr().out


def test_a_bad_mission_is_refused_with_the_reason_and_the_previous_one_stays(world, capsys):
    d, sock, state = world["daemon"], world["sock"], world["state"]
    before, active = snapshot(state), d.core.mission
    # The command checks first: a bad file never reaches the daemon.
    bad = world["b"].parent / "bad.yaml"
    bad.write_text(world["b"].read_text().replace("altitude_m: 80.0", "altitude_m: -3"))
    requests_before = d.server.requests
    assert main(["mission", "upload", str(bad), "--socket", str(sock)]) == 2
    assert "altitude_m: must be positive" in capsys.readouterr().err
    assert d.server.requests == requests_before
    # A client that does not check: the daemon refuses by itself, naming the field.
    _, req = upload_request(world["b"])
    req["yaml"] = req["yaml"].replace("gsd_m_px: 0.2", "gsd_m_px: 0", 1)
    answer = request(sock, req)
    assert answer["ok"] is False and answer["code"] == "invalid_mission"
    assert "waypoints[0].landmark.gsd_m_px: must be positive" in answer["error"]
    _, req = upload_request(world["b"])
    req["templates"][next(iter(req["templates"]))] = "bm90IGEgUE5H"  # base64 of "not a PNG"
    answer = request(sock, req)
    assert answer["code"] == "invalid_mission" and "not a readable image" in answer["error"]
    assert snapshot(state) == before
    assert d.core.mission is active
    assert d.in_loop(d.service.status)["control"]["uploads_refused"] == 2


def test_an_upload_is_refused_while_flying_and_stored_but_not_flown_with_force(world, capsys):
    d, sock, state = world["daemon"], world["sock"], world["state"]
    active = d.core.mission
    for phase in ("takeoff", "mission"):
        d.set_phase(phase)
        before = snapshot(state)
        capsys.readouterr()
        assert main(["mission", "upload", str(world["b"]), "--socket", str(sock)]) == 1
        err = capsys.readouterr().err
        assert "(flying)" in err and f"phase {phase}" in err
        assert snapshot(state) == before and d.core.mission is active
    assert main(["mission", "upload", str(world["b"]), "--socket", str(sock), "--force"]) == 0
    assert "not active yet" in capsys.readouterr().out
    assert fingerprint(load_mission(state / "mission.yaml")) == fingerprint(load_mission(world["b"]))
    assert d.core.mission is active  # the navigator in flight is not swapped under the vehicle
    assert main(["mission", "show", "--socket", str(sock)]) == 0
    assert "stored, not active yet: 'bravo'" in capsys.readouterr().out
    d.set_phase("ready")  # e.g. the take-off was abandoned: the navigator has not run
    assert fingerprint(d.core.mission) == fingerprint(load_mission(world["b"]))
    assert d.in_loop(lambda: d.service.pending) is None


@pytest.mark.slow
def test_concurrent_uploads_over_the_socket_leave_one_whole_mission_and_it_is_the_active_one(world):
    d, sock, state = world["daemon"], world["sock"], world["state"]
    reqs = [upload_request(world["a"])[1], upload_request(world["b"])[1]]
    expected = [fingerprint(load_mission(world["a"])), fingerprint(load_mission(world["b"]))]
    answers: list[dict] = []

    def client(k: int) -> None:
        for i in range(4):
            answers.append(request(sock, reqs[(k + i) % 2]))

    threads = [threading.Thread(target=client, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert len(answers) == 16 and all(a["ok"] and a["active"] for a in answers)
    stored = load_mission(state / "mission.yaml")
    assert fingerprint(stored) in expected
    files = template_files(stored)
    assert files in (template_files(load_mission(world["a"])), template_files(load_mission(world["b"])))
    # Uploads are served one at a time, so the last stored is the active one.
    assert fingerprint(d.core.mission) == fingerprint(stored)
    assert len(list((state / "missions").iterdir())) <= 2


def _as_user(sock: Path, uid: int, gid: int, groups: tuple[int, ...] = (), req: dict | None = None) -> dict:
    line = json.dumps(req or {"cmd": "status"})
    r = subprocess.run([SYSTEM_PYTHON, "-I", "-c", CHILD, str(sock), line], user=uid, group=gid,
                       extra_groups=list(groups), capture_output=True, text=True, timeout=20, check=False,
                       cwd="/")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to run clients as other users")
@pytest.mark.skipif(not os.access(SYSTEM_PYTHON, os.X_OK), reason=f"needs {SYSTEM_PYTHON} for the other users")
def test_the_socket_is_0660_and_admits_only_its_owner_and_group():
    base = Path(tempfile.mkdtemp(prefix="sn-ctl-", dir="/tmp"))
    try:
        os.chmod(base, 0o755)  # the directory lets everyone reach the socket: the socket decides
        a = write_mission_dir(base / "a", "alpha", seed=1)
        sock = base / "run" / "control.sock"
        d = Daemon(base / "state", sock, a, group=str(TEST_GID))
        try:
            os.chmod(sock.parent, 0o755)
            st = os.stat(sock)
            assert stat.S_ISSOCK(st.st_mode) and stat.S_IMODE(st.st_mode) == 0o660
            assert (st.st_uid, st.st_gid) == (os.geteuid(), TEST_GID)
            # nobody, not in the group: the file mode keeps it out.
            assert _as_user(sock, 65534, 65534) == {"connect": "EACCES"}
            # In the group (primary or supplementary): admitted.
            assert _as_user(sock, 65534, TEST_GID)["answer"]["ok"] is True
            assert _as_user(sock, 65534, 65534, (TEST_GID,))["answer"]["ok"] is True
            # A group member may upload inline, but not make the daemon read files by path for it.
            by_path = _as_user(sock, 65534, TEST_GID, req={"cmd": "mission.upload", "path": "/etc/shadow"})
            assert by_path["answer"]["code"] == "forbidden" and "by path" in by_path["answer"]["error"]
            assert d.server.refused == 0
            # Someone loosens the mode by hand: the peer check still refuses outsiders, and counts them.
            os.chmod(sock, 0o666)
            got = _as_user(sock, 65534, 65534)
            assert got["connect"] == "ok" and got["answer"]["ok"] is False
            assert got["answer"]["code"] == "forbidden" and "uid 65534" in got["answer"]["error"]
            assert _as_user(sock, 65534, 65534, (TEST_GID,))["answer"]["ok"] is True  # SO_PEERGROUPS
            assert d.server.refused == 1
            assert request(sock, {"cmd": "status"})["control"]["refused_peers"] == 1  # root: the owner here
        finally:
            d.close()
        assert not sock.exists()  # the daemon removes its socket
    finally:
        shutil.rmtree(base, ignore_errors=True)


def test_a_second_daemon_does_not_steal_a_live_socket_and_a_stale_one_is_replaced(world, tmp_path):
    from streetnavd.errors import InputError
    from streetnavd.onboard.control.server import ControlServer

    sock = world["sock"]

    async def handler(req, peer):
        return {"ok": True}

    second = ControlServer(sock, handler)
    with pytest.raises(InputError, match="another daemon is serving it"):
        world["daemon"].call(second.start())
    assert request(sock, {"cmd": "status"})["ok"] is True  # the first one still serves
    stale = tmp_path / "stale.sock"
    import socket as _socket

    s = _socket.socket(_socket.AF_UNIX, _socket.SOCK_STREAM)
    s.bind(str(stale))
    s.close()  # a daemon that died: the file stays, nobody listens
    third = ControlServer(stale, handler)
    world["daemon"].call(third.start())
    assert request(stale, {"cmd": "anything"}) == {"ok": True}
    world["daemon"].call(third.close())
    regular = tmp_path / "file.sock"
    regular.write_text("not a socket")
    with pytest.raises(InputError, match="not a socket"):
        world["daemon"].call(ControlServer(regular, handler).start())
    assert regular.read_text() == "not a socket"


def test_malformed_and_oversized_requests_get_an_answer_not_a_crash(world):
    import socket as _socket

    sock = world["sock"]
    assert request(sock, {"cmd": "reboot"})["code"] == "bad_request"
    with _socket.socket(_socket.AF_UNIX, _socket.SOCK_STREAM) as s:
        s.settimeout(10)
        s.connect(str(sock))
        s.sendall(b"this is not json\n[1, 2]\n" + b'{"cmd": "status"}\n')
        buf = b""
        while buf.count(b"\n") < 3:
            buf += s.recv(65536)
    answers = [json.loads(x) for x in buf.splitlines()]
    assert [a.get("code") for a in answers[:2]] == ["bad_request", "bad_request"] and answers[2]["ok"] is True
    _, req = upload_request(world["b"])
    req["yaml"] = "x" * (2 * 1024 * 1024)
    assert request(sock, req)["code"] == "too_large"
    assert request(sock, {"cmd": "mission.upload", "path": "relative.yaml"})["code"] == "bad_request"
    assert request(sock, {"cmd": "status"})["ok"] is True


def test_after_the_mission_or_with_another_origin_an_upload_is_stored_for_the_next_start(world, capsys):
    d, sock, state = world["daemon"], world["sock"], world["state"]
    active = d.core.mission
    d.set_phase("complete")  # hovering over the last waypoint: not "being flown", but the navigator has run
    assert main(["mission", "upload", str(world["b"]), "--socket", str(sock)]) == 0
    assert "not active yet: the daemon is in phase complete" in capsys.readouterr().out
    assert d.core.mission is active
    assert fingerprint(load_mission(state / "mission.yaml")) == fingerprint(load_mission(world["b"]))
    d.set_phase("ready")
    assert fingerprint(d.core.mission) == fingerprint(load_mission(world["b"]))  # pending, then switched
    active = d.core.mission
    moved = world["b"].parent / "moved.yaml"
    moved.write_text(world["b"].read_text().replace("lat_deg: 56.469", "lat_deg: 56.47"))
    assert main(["mission", "upload", str(moved), "--socket", str(sock)]) == 0
    out = capsys.readouterr().out
    assert "not active yet: its origin differs" in out
    assert d.core.mission is active  # the autopilot's EKF origin cannot move under the running daemon
    assert load_mission(state / "mission.yaml").origin.lat_deg == 56.47


def test_an_upload_during_a_hand_flown_climb_waits_for_the_next_start(world, capsys):
    # Phase "ready" (the pilot climbs by hand, GUIDED comes later) but the navigator already runs
    # on VO above vo_start_alt_m: a new mission would restart it at the start point, mid-air.
    d, sock = world["daemon"], world["sock"]
    active = d.core.mission
    d.in_loop(lambda: setattr(d.core, "_nav_started", True))
    d.set_phase("ready")
    assert main(["mission", "upload", str(world["b"]), "--socket", str(sock)]) == 0
    assert "not active yet: the navigator is running" in capsys.readouterr().out
    d.set_phase("ready")  # the main loop's ticks do not switch it either
    assert d.core.mission is active


def test_a_mission_from_another_start_point_resets_the_estimate(world, capsys):
    # On the ground the daemon streams the start point; a mission that starts elsewhere makes it
    # jump, a real discontinuity: reset_counter goes up (MAVLINK.md). One from the same start: no.
    d, sock = world["daemon"], world["sock"]
    before = d.link.reset_counter
    assert main(["mission", "upload", str(world["b"]), "--socket", str(sock)]) == 0
    assert d.link.reset_counter == before  # bravo starts where alpha did
    moved = world["b"].parent / "moved_start.yaml"
    text = world["b"].read_text()
    assert "start:" not in text
    moved.write_text(text + "start: {north_m: 5.0, east_m: -3.0}\n")
    assert main(["mission", "upload", str(moved), "--socket", str(sock)]) == 0
    assert "active now" in capsys.readouterr().out
    assert d.link.reset_counter == before + 1
