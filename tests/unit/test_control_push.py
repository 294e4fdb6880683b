"""The mission push state machine against the fake autopilot's mission server (no sockets).

The autopilot side is :class:`streetnavd.sim.autopilot_mission.MissionServer`, the same code the
fake autopilot process runs; messages go between the two as plain objects on a test clock, so
lost items, re-requests and silence are exact.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from streetnavd.mavlink.constants import MavFrame, MissionResult
from streetnavd.mission import geodetic_to_ned, load_mission
from streetnavd.onboard.control.push import MissionPush, PushError, mission_items
from streetnavd.sim.autopilot_control import MissionItem
from streetnavd.sim.autopilot_mission import MissionServer
from tests.unit.test_control_store import write_mission_dir

US, AP = (1, 191), (1, 1)


class Mav:
    """Records what the push sends (pymavlink's ``*_send`` calls)."""

    srcSystem, srcComponent = US  # pymavlink's attribute names

    def __init__(self):
        self.sent: list[tuple[str, tuple]] = []

    def mission_count_send(self, *a):
        self.sent.append(("count", a))

    def mission_item_int_send(self, *a):
        self.sent.append(("item", a))

    def mission_ack_send(self, *a):
        self.sent.append(("ack", a))


def msg(kind: str, src=AP, **fields):
    return SimpleNamespace(get_type=lambda: kind, get_srcSystem=lambda: src[0], get_srcComponent=lambda: src[1],
                           target_system=US[0], target_component=US[1], mission_type=0, **fields)


def to_reply_msgs(replies):
    out = []
    for r in replies:
        f = r.fields
        if r.name == "mission_request_int":
            out.append(msg("MISSION_REQUEST_INT", seq=f["seq"]))
        elif r.name == "mission_ack":
            out.append(msg("MISSION_ACK", type=f["type"]))
    return out


def run(push: MissionPush, mav: Mav, server: MissionServer, drop_items: set[int] = frozenset(),
        duration_s: float = 20.0, dt_s: float = 0.05) -> None:
    """Deliver the push's messages to the server and back until it is done; drop listed items once."""
    t, done_sent = 0.0, 0
    dropped: set[int] = set()
    push.start(t)
    while not push.done and t < duration_s:
        replies = []
        for kind, a in mav.sent[done_sent:]:
            if kind == "count":
                replies += server.handle_count(t, US, a[2], a[3])
            elif kind == "item":
                seq = a[2]
                if seq in drop_items and seq not in dropped:
                    dropped.add(seq)
                    continue
                item = MissionItem(seq, a[3], a[4], a[5], a[6], a[7], a[8], a[9], a[10], a[11], a[12], a[13], a[14])
                replies += server.handle_item(t, US, item)
        done_sent = len(mav.sent)
        replies += server.tick(t)
        for m in to_reply_msgs(replies):
            push.on_message(m, t)
        t += dt_s
        push.tick(t)


@pytest.fixture
def mission(tmp_path):
    return load_mission(write_mission_dir(tmp_path, "push", seed=5, n_waypoints=3))


def test_items_are_home_then_the_waypoints_at_mission_altitude(mission):
    items = mission_items(mission)
    o = mission.origin
    assert len(items) == len(mission.waypoints) + 1
    assert (items[0].x, items[0].y, items[0].z) == (round(o.lat_deg * 1e7), round(o.lon_deg * 1e7), o.alt_m)
    for it, wp in zip(items[1:], mission.waypoints, strict=True):
        assert it.frame == MavFrame.GLOBAL_RELATIVE_ALT_INT and it.command == 16 and it.z == mission.altitude_m
        n, e = geodetic_to_ned(it.x / 1e7, it.y / 1e7, o)
        assert abs(n - wp.north_m) < 0.02 and abs(e - wp.east_m) < 0.02  # degE7 is ~1 cm
        assert it.param2 == mission.guidance.thr2_m


def test_a_mission_without_origin_cannot_be_pushed(tmp_path):
    m = load_mission(write_mission_dir(tmp_path, "ned-only", seed=1, origin=False))
    with pytest.raises(PushError, match="no origin"):
        mission_items(m)


def test_the_autopilot_stores_exactly_the_pushed_items_even_when_items_are_lost(mission):
    mav, server = Mav(), MissionServer()
    push = MissionPush(mav, mission_items(mission), *AP)
    run(push, mav, server, drop_items={0, 2})
    assert push.ok, push.error
    stored = server.items()[1:]  # item 0 is the autopilot's home slot
    assert [(s.x, s.y, s.z, s.frame) for s in stored] == [(i.x, i.y, i.z, i.frame) for i in push.items[1:]]
    assert push.items_sent == len(push.items) + 2  # the two lost items were asked for again and resent
    assert server.uploads_completed == 1


def test_a_refusing_autopilot_is_reported():
    mav = Mav()
    items = [SimpleNamespace(seq=0, frame=0, command=16, param2=0.0, x=0, y=0, z=0.0)]
    push = MissionPush(mav, items, *AP)
    push.start(0.0)
    push.on_message(msg("MISSION_ACK", type=int(MissionResult.NO_SPACE)), 0.1)
    assert push.done and not push.ok and "NO_SPACE" in push.error


def test_a_silent_autopilot_gets_the_count_again_then_the_push_gives_up(mission):
    mav = Mav()
    push = MissionPush(mav, mission_items(mission), *AP, item_timeout_s=1.5, max_retries=3)
    push.start(0.0)
    t = 0.0
    while not push.done and t < 30:
        t += 0.1
        push.tick(t)
    assert push.done and not push.ok and "no answer" in push.error
    assert [k for k, _ in mav.sent] == ["count"] * 4
    assert 5.9 < t < 6.2  # 1.5 s per try, four tries


def test_requests_for_another_client_are_not_answered(mission):
    mav = Mav()
    push = MissionPush(mav, mission_items(mission), *AP)
    push.start(0.0)
    other = msg("MISSION_REQUEST_INT", seq=0)
    other.target_component = 190  # a ground station's transfer
    push.on_message(other, 0.1)
    push.on_message(msg("MISSION_REQUEST_INT", src=(2, 1), seq=0), 0.1)  # another vehicle
    assert [k for k, _ in mav.sent] == ["count"]
