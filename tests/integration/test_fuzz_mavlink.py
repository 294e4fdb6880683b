"""Malformed MAVLink on the daemon's port (issue 8 item 6): no crash, counted, the link still works.

The normal suite runs about 10k datagrams straight into the parser + the daemon's handling, 5k
over a real UDP socket into a VehicleLink (plain and signing-required), hypothesis on top, and a
storm against a flying daemon whose logs and mission must survive. ``tools/fuzz_mavlink.py`` runs
the same at 100k and more (figures in the README "Failure behaviour").
"""

from __future__ import annotations

import hashlib
import socket

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from streetnavd.logs.tlog import read_tlog
from streetnavd.mavlink.connection import dialect_module, local_port
from streetnavd.mavlink.signing import key_from_passphrase
from streetnavd.mission import write_mission
from streetnavd.sim.mavlink_fuzz import FrameFuzzer, daemon_handler, fuzz_link_over_udp, fuzz_parser
from tests.integration.test_safety import MISSION, fly, make_bench, received

MAV = dialect_module()


@pytest.mark.slow
def test_parser_and_daemon_handling_survive_10k_fuzzed_datagrams():
    handle, link = daemon_handler()
    try:
        stats = fuzz_parser(10_000, seed=11, handle=handle)
    finally:
        link.close()
    assert stats.exceptions == {}
    assert stats.datagrams == 10_000
    assert set(stats.by_kind) == {"valid", "mutated", "random"} and min(stats.by_kind.values()) > 1500
    assert stats.parsed["BAD_DATA"] > 4000  # most mutations are caught (CRC, prefix, length, flags)...
    assert stats.parsed["HEARTBEAT"] > 100 and stats.parsed["ATTITUDE"] > 100  # ...valid ones decoded
    assert link.state.bad_values > 50  # NaN/inf attitudes and positions dropped, never used


def test_a_vehicle_link_under_a_udp_storm_keeps_working(tmp_path):
    res = fuzz_link_over_udp(5_000, seed=12)
    assert res.stats.exceptions == {}
    assert res.heartbeat_after_storm and res.mode_after_storm == "GUIDED"
    assert res.link_bad_data == res.stats.parsed["BAD_DATA"] > 2000
    assert res.link_handler_errors == 0


def test_a_signing_link_under_a_udp_storm_rejects_the_forgeries_and_still_hears_the_autopilot():
    res = fuzz_link_over_udp(3_000, seed=13, signing_key=key_from_passphrase("storm"))
    assert res.heartbeat_after_storm
    # Every frame that decodes is unsigned or signed with the fuzzer's key: all refused.
    assert res.link_signature_rejections > 600
    assert res.stats.parsed.get("HEARTBEAT", 0) == 0 and res.stats.parsed.get("ATTITUDE", 0) == 0


def test_one_truncated_datagram_does_not_swallow_the_next_ones():
    """A 3-byte header announcing a 280-byte frame: pymavlink's stream parser would wait for it and
    eat the following heartbeats; the link parses each datagram on its own."""
    from streetnavd.onboard.vehicle_link import VehicleLink

    link = VehicleLink("udpin:127.0.0.1:0")
    port = local_port(link.conn)
    mav = MAV.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = bytes(MAV.MAVLink_heartbeat_message(2, 3, 129, 4, 4, 3).pack(mav))
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            tx.sendto(b"\xfd\xff\x01", ("127.0.0.1", port))
            tx.sendto(hb, ("127.0.0.1", port))
            tx.sendto(hb + b"\x00junk\x01" + hb, ("127.0.0.1", port))  # two frames with junk between
        seen = []
        for k in range(200):
            seen += [m.get_type() for m in link.poll(0.01 * k)]
            if seen.count("HEARTBEAT") >= 3:
                break
        assert seen.count("HEARTBEAT") == 3 and link.state.guided and link.state.armed
        assert link.state.bad_data >= 2
    finally:
        link.close()


_VALID = FrameFuzzer(seed=3)
_FRAMES = [_VALID.valid_frame() for _ in range(64)]


@pytest.fixture(scope="module")
def handler():
    handle, link = daemon_handler()
    yield handle
    link.close()


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(frame=st.sampled_from(_FRAMES), edits=st.lists(st.tuples(st.integers(0, 300), st.integers(0, 255)),
                                                     max_size=6),
       cut=st.integers(0, 300), junk=st.binary(max_size=64))
@pytest.mark.slow
def test_hypothesis_mutations_never_raise(handler, frame, edits, cut, junk):
    b = bytearray(frame)
    for i, v in edits:
        if b:
            b[i % len(b)] = v
    data = bytes(b[:cut]) + junk
    mav = MAV.MAVLink(None)
    mav.robust_parsing = True
    for m in mav.parse_buffer(data) or []:
        handler(m)  # raises on a bug: hypothesis shrinks it


STORM_KEY = key_from_passphrase("flying storm")


@pytest.mark.parametrize("storm", ["line noise", "forgeries, signed link"])
@pytest.mark.slow
def test_a_flying_daemon_under_a_storm_keeps_flying_and_its_logs_and_mission_survive(tmp_path, storm):
    """Line noise (broken frames, other systems' frames) on a plain link; forgeries (frames as the
    autopilot, CRC fixed, arbitrary values) on a signed link: unsigned, such frames *are* the
    autopilot to anyone, which is what signing is for."""
    from streetnavd.commands.run import DaemonServices
    from streetnavd.onboard.sdnotify import Notifier

    mission_path = tmp_path / "mission.yaml"
    write_mission(mission_path, MISSION)
    digest = hashlib.sha256(mission_path.read_bytes()).hexdigest()
    signed = storm != "line noise"
    keys = {"ap_key": STORM_KEY, "ap_require_signing": True, "daemon_key": STORM_KEY,
            "daemon_require_signing": True} if signed else {}
    bench = make_bench(bench_kwargs=keys)
    services = DaemonServices(bench.link, bench.camera, MISSION, logs_dir=tmp_path / "logs",
                              notifier=Notifier(environ={}))
    bench.core.flight_log = services.flight_log
    try:
        fly(bench)
        port = local_port(bench.link.conn)
        fz = FrameFuzzer(seed=21, forge=signed)
        t0 = bench.t_s
        sent = 0
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for _ in range(300):  # 3 s, ~1000 fuzz datagrams a second into the daemon's port
                for _ in range(10):
                    _, data = fz.datagram()
                    if data:
                        tx.sendto(data, ("127.0.0.1", port))
                        sent += 1
                bench.run(0.01)
        bench.run(1.0)
        st_ = bench.link.state
        assert sent > 2500 and st_.bad_data > 1000
        if signed:
            assert st_.signature_rejections > 300
        assert bench.core.counters.link_losses == 0
        # Still flying its mission: setpoints at the autopilot through and after the storm.
        assert len(received(bench, t0 + 3.0)) >= 12
        assert bench.ap.mode.name == "GUIDED" and bench.ap.armed
    finally:
        services.close()
        bench.close()
    run_dir = services.flight_dir
    records = read_tlog(run_dir / "mavlink.tlog")
    assert sum(1 for _, m in records if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED") >= 60
    assert (run_dir / "track.csv").stat().st_size > 1000
    assert hashlib.sha256(mission_path.read_bytes()).hexdigest() == digest
