"""MAVLink 2 signing between the daemon and the fake autopilot (issue 8 item 7), over real UDP.

Both directions: a forger's unsigned or wrongly signed frames are dropped and counted by the
daemon's link and by the fake autopilot; without signing the same forgery works (so the tests
can fail). A signed closed loop completes a short mission; ``streetnavd sim --signing-key`` wires
the key through and refuses a key file others can read.
"""

from __future__ import annotations

import socket

import pytest

from streetnavd.cli import main
from streetnavd.mavlink.connection import dialect_module, local_port, open_link
from streetnavd.mavlink.constants import CopterMode
from streetnavd.mavlink.signing import key_from_passphrase, setup_link_signing, signing_timestamp
from streetnavd.onboard.daemon import PHASE_MISSION
from tests.integration.conftest import SIGNED_FLIGHT_GROUP, SIGNED_FLIGHT_KEY_PASSPHRASE
from tests.integration.test_safety import fly, make_bench, received

KEY = key_from_passphrase("daemon and autopilot share this")
OTHER = key_from_passphrase("the forger guesses this")
MAV = dialect_module()


def _forger(key: bytes | None = None):
    """A pymavlink endpoint that packs frames as the autopilot (sysid 1, compid 1) would."""
    mav = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = signing_timestamp()
        mav.signing.link_id = 7
    return mav


def _forged_loiter_heartbeat(mav) -> bytes:
    msg = MAV.MAVLink_heartbeat_message(2, 3, 1 | 128, int(CopterMode.LOITER), 4, 3)
    buf = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return bytes(buf)


def _daemon_port(bench) -> int:
    port = local_port(bench.link.conn)
    assert port is not None
    return port


@pytest.fixture
def signed_bench():
    made = []

    def make(**kwargs):
        b = make_bench()
        b.close()
        from streetnavd.onboard.daemon import CoreSettings
        from streetnavd.sim.closed_loop import DaemonBench
        from tests.integration.test_safety import CAMERA_SIZE, MISSION, ScriptedNav

        def camera(bench):
            from streetnavd.sim.camera_faults import FaultyCameraSource
            from streetnavd.sim.closed_loop import TextureCamera

            return FaultyCameraSource(TextureCamera(bench, size=CAMERA_SIZE))

        b = DaemonBench(MISSION, ScriptedNav(), CoreSettings(auto_takeoff=True, takeoff_alt_m=MISSION.altitude_m),
                        camera=camera, **kwargs)
        made.append(b)
        return b

    yield make
    for b in made:
        b.close()


@pytest.mark.parametrize("forgery", ["unsigned", "wrong key"])
def test_daemon_rejects_and_counts_forged_autopilot_frames(signed_bench, forgery):
    bench = signed_bench(ap_key=KEY, ap_require_signing=True, daemon_key=KEY, daemon_require_signing=True)
    fly(bench)
    port = _daemon_port(bench)
    mav = _forger(None if forgery == "unsigned" else OTHER)
    rejected = bench.link.signing.reject_count
    t0 = bench.t_s
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _ in range(20):  # "the pilot switched to LOITER", 20 times over 2 s
            s.sendto(_forged_loiter_heartbeat(mav), ("127.0.0.1", port))
            bench.run(0.1)
    assert bench.link.signing.reject_count - rejected == 20
    assert bench.link.state.signature_rejections >= 20
    if forgery == "wrong key":
        assert bench.link.signing.badsig_count >= 20
    # Not believed: still flying the mission, setpoints at 15 Hz, no takeover seen.
    assert bench.link.state.mode_name == "GUIDED"
    assert bench.core.counters.takeovers == 0
    assert len(received(bench, t0)) >= 28
    assert bench.link.signing.goodsig_count > 100  # the real autopilot's frames pass


def test_without_signing_the_same_forgery_takes_the_daemon_over(signed_bench):
    bench = signed_bench()
    fly(bench)
    port = _daemon_port(bench)
    mav = _forger()
    withheld = bench.core.counters.setpoints_withheld
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(_forged_loiter_heartbeat(mav), ("127.0.0.1", port))
    bench.run(0.1)
    # Believed (until the real autopilot's next heartbeat): this is what signing prevents.
    assert bench.core.counters.takeovers == 1
    assert bench.link.state.mode_name == "LOITER"
    assert bench.core.counters.setpoints_withheld > withheld


@pytest.mark.parametrize("forgery", ["unsigned", "wrong key"])
def test_autopilot_rejects_and_counts_forged_commands(signed_bench, forgery):
    bench = signed_bench(ap_key=KEY, ap_require_signing=True, daemon_key=KEY, daemon_require_signing=True)
    fly(bench)
    ap = bench.ap
    before = ap.counters()
    forger = open_link(f"udpout:127.0.0.1:{bench.port}", 255, 190)
    try:
        if forgery == "wrong key":
            setup_link_signing(forger, OTHER, require_signing=False, link_id=5)
        for _ in range(10):
            forger.mav.command_long_send(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)  # force disarm
            forger.mav.set_position_target_local_ned_send(0, 1, 1, 1, 2503, 0, 0, 0, 0, 9.0, 0, 0, 0, 0, 0.0, 0)
            bench.run(0.1)
    finally:
        forger.close()
    after = ap.counters()
    assert after["link_signature_rejected"] - before["link_signature_rejected"] == 20
    assert after["commands_received"] == before["commands_received"]
    assert ap.armed and ap.mode == CopterMode.GUIDED
    assert all(abs(r.velocity_ned_m_s[1]) < 1e-9 for r in ap.setpoint_log)  # no forged 9 m/s east
    assert after["setpoints_received"] - before["setpoints_received"] >= 14  # the daemon's, signed


def test_a_daemon_with_the_wrong_key_gets_nowhere_and_both_sides_count_it(signed_bench):
    bench = signed_bench(ap_key=KEY, ap_require_signing=True, daemon_key=OTHER, daemon_require_signing=True)
    bench.run(8.0)
    # It never hears a valid heartbeat, so all it sends is its own 1 Hz heartbeat: every one refused.
    assert bench.ap.counters()["link_signature_rejected"] >= bench.link.sent["HEARTBEAT"] >= 7
    assert bench.ap.counters()["heartbeats_received"] == 0
    assert bench.ap.counters()["ext_nav_received"] == 0 and not bench.ap.armed
    assert bench.link.signing.reject_count > 100  # the autopilot's telemetry, refused by the daemon
    assert bench.link.state.last_heartbeat_s is None and bench.core.phase != PHASE_MISSION


def test_the_daemon_keeps_its_signing_timestamp_near_the_wall_clock(signed_bench):
    bench = signed_bench(ap_key=KEY, ap_require_signing=True, daemon_key=KEY, daemon_require_signing=True)
    bench.run(1.0)
    sg = bench.link.signing
    now = signing_timestamp()
    assert abs(sg.timestamp - now) < 10 * 100_000
    sg.timestamp -= 120 * 100_000  # two minutes behind, as an idle link drifts
    bench.run(10.5)  # the daemon bumps it at most every 10 s, as MAVProxy does
    assert sg.timestamp >= now
    assert bench.ap.counters()["link_signature_rejected"] == 0  # and the autopilot still accepts it


@pytest.mark.slow
@pytest.mark.xdist_group(SIGNED_FLIGHT_GROUP)  # the flight is shared with test_closed_loop: one worker flies it
def test_a_signed_closed_loop_completes_a_mission(yaw_source_6_signed_flight):
    """The paper mission flown with signing on both ends (and EK3_SRC1_YAW=6, for test_closed_loop's
    heading test: one flight for both; it used to be a 1-waypoint mission of its own)."""
    assert key_from_passphrase(SIGNED_FLIGHT_KEY_PASSPHRASE) == KEY  # the flight's key is this file's
    res, _ = yaw_source_6_signed_flight
    assert res.mission_complete
    sg = res.report["signing"]
    # A whole mission's traffic went signed both ways, none of it refused. Measured: 14351 signed
    # messages good at the daemon, 4223 at the autopilot (the short mission: 976 to the autopilot).
    assert sg["daemon_good"] > 10000 and sg["autopilot_good"] > 3000
    assert sg["daemon_bad"] == sg["daemon_rejected"] == sg["autopilot_rejected"] == 0


def test_sim_command_takes_a_signing_key_and_refuses_one_others_can_read(tmp_path, capsys, monkeypatch, paper):
    key = tmp_path / "sim.key"
    key.write_text("sim passphrase\n")
    key.chmod(0o644)
    assert main(["sim", "--signing-key", str(key)]) == 2
    assert "chmod 600" in capsys.readouterr().err  # refused before anything is built or flown
    key.chmod(0o600)
    # The key reaches the closed loop (which the test above flies signed); skip the slow parts here.
    import streetnavd.sim.closed_loop
    import streetnavd.sim.scenarios
    from streetnavd.sim.closed_loop import SimResult

    seen = {}

    def fake_run(scenario, opts, progress=None):
        seen["key"] = opts.signing_key
        return SimResult(report={"mission_complete": True, "signing": {"daemon_bad": 0}}, evaluator=None)

    monkeypatch.setattr(streetnavd.sim.scenarios, "build_scenario", lambda *a, **k: paper)
    monkeypatch.setattr(streetnavd.sim.closed_loop, "run_simulation", fake_run)
    assert main(["sim", "--signing-key", str(key)]) == 0
    assert seen["key"] == key_from_passphrase("sim passphrase")
    assert "signing: daemon_bad=0" in capsys.readouterr().out


def test_a_forged_future_timestamp_cannot_silence_the_autopilot():
    """pymavlink 2.4.50 records a frame's timestamp before checking its signature: one forged
    frame stamped far in the future makes every later genuine frame of that stream "old". Our
    links check the signature first (signing.harden_signature_check)."""
    import struct

    from streetnavd.mavlink.signing import harden_signature_check

    def poisoned_then_genuine(harden: bool) -> int:
        rx = MAV.MAVLink(None)
        rx.robust_parsing = True
        rx.signing.secret_key = KEY
        rx.signing.timestamp = signing_timestamp()
        rx.signing.allow_unsigned_callback = lambda _mav, _msg_id: False
        if harden:
            harden_signature_check(rx)
        forger = _forger(OTHER)
        forger.signing.link_id = 0
        forger.signing.timestamp = 2**48 - 2  # the far future, signed with the wrong key
        bad = bytearray(_forged_loiter_heartbeat(forger))
        autopilot = _forger(KEY)
        autopilot.signing.link_id = 0
        good = [_forged_loiter_heartbeat(autopilot) for _ in range(5)]
        out = rx.parse_buffer(bytes(bad) + b"".join(good)) or []
        assert struct.unpack("<Q", bytes(bad[-12:-6]) + b"\0\0")[0] == 2**48 - 2
        return sum(1 for m in out if m.get_type() == "HEARTBEAT")

    assert poisoned_then_genuine(harden=False) == 0  # upstream behaviour: the autopilot is silenced
    assert poisoned_then_genuine(harden=True) == 5


def test_key_files_from_systemd_credentials_and_acls(tmp_path, monkeypatch):
    """systemd's LoadCredential= copy may be root-owned 0400 with a user ACL (shows as 0440)."""
    import os

    from streetnavd.errors import InputError
    from streetnavd.mavlink.signing import _acl_readers_besides_us, load_signing_key

    creds = tmp_path / "credentials"
    creds.mkdir()
    key = creds / "mavlink.key"
    key.write_text("credential passphrase\n")
    key.chmod(0o440)
    with pytest.raises(InputError, match="its group"):
        load_signing_key(key)
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(creds))
    assert load_signing_key(key) == key_from_passphrase("credential passphrase")
    me, nobody = os.geteuid(), 65534
    user_obj, user, group_obj, mask, other = (0x01, 0x02, 0x04, 0x10, 0x20)
    systemd_like = [(user_obj, 4, 0), (user, 4, me), (group_obj, 0, 0), (mask, 4, 0), (other, 0, 0)]
    assert _acl_readers_besides_us(systemd_like) == []
    assert _acl_readers_besides_us([*systemd_like[:1], (user, 4, nobody), *systemd_like[2:]]) == [f"user {nobody}"]
    assert _acl_readers_besides_us([*systemd_like[:4], (other, 4, 0)]) == ["others"]
    assert _acl_readers_besides_us([(group_obj, 4, 0), (mask, 0, 0)]) == []  # masked out
    assert _acl_readers_besides_us([(group_obj, 6, 0), (mask, 7, 0)]) == ["its group"]
