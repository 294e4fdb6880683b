"""Push a mission's waypoints to the autopilot with the MAVLink mission protocol (upload side).

MISSION_COUNT -> the autopilot asks MISSION_REQUEST_INT (or the old MISSION_REQUEST) for each seq
-> we answer MISSION_ITEM_INT -> MISSION_ACK. The autopilot drives the transfer: it re-requests
what it did not get and may ask out of order; we answer whatever seq it asks for and resend the
COUNT when it says nothing at all. Only the final ACK says whether the autopilot took the list.

The items are for a ground station to show (the daemon flies in GUIDED, not AUTO): seq 0 is the
home slot (ArduPilot overwrites it with home; the mission origin, frame GLOBAL, altitude AMSL),
then one NAV_WAYPOINT per mission waypoint in GLOBAL_RELATIVE_ALT_INT at the mission altitude,
with the acceptance radius ``guidance.thr2_m``. Lat/lon needs the mission origin.

:class:`MissionPush` is a state machine fed with received messages and a clock, so it runs in
the daemon's loop on the daemon's own link (``VehicleLink.listeners``); :func:`push_mission`
drives it on a pymavlink connection of its own.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from streetnavd.core.mission import Mission
from streetnavd.mavlink.constants import MavCmd, MavFrame, MissionResult, MissionType
from streetnavd.mission import ned_to_geodetic

#: ArduPilot's limit of stored items on most boards (AP_Mission on 2 MB flash is higher).
MAX_ITEMS = 724


class PushError(Exception):
    """The autopilot did not take the mission (why is in the message)."""


@dataclass(frozen=True)
class Item:
    """Fields of one MISSION_ITEM_INT (``x``/``y`` degE7)."""

    seq: int
    frame: int
    command: int
    param2: float
    x: int
    y: int
    z: float


def mission_items(mission: Mission) -> list[Item]:
    """The mission as MAVLink items, home first (raises :class:`PushError` without an origin)."""
    origin = mission.origin
    if origin is None:
        raise PushError(f"mission {mission.name!r} has no origin: waypoints cannot be given as lat/lon")
    if len(mission.waypoints) + 1 > MAX_ITEMS:
        raise PushError(f"{len(mission.waypoints)} waypoints: more than the autopilot stores ({MAX_ITEMS - 1})")
    items = [Item(0, int(MavFrame.GLOBAL), int(MavCmd.NAV_WAYPOINT), 0.0, round(origin.lat_deg * 1e7),
                  round(origin.lon_deg * 1e7), float(origin.alt_m))]
    for wp in mission.waypoints:
        lat, lon = ned_to_geodetic(wp.north_m, wp.east_m, origin)
        items.append(Item(len(items), int(MavFrame.GLOBAL_RELATIVE_ALT_INT), int(MavCmd.NAV_WAYPOINT),
                          float(mission.guidance.thr2_m), round(lat * 1e7), round(lon * 1e7),
                          float(mission.altitude_m)))
    return items


class MissionPush:
    """One upload of ``items`` to (``target_system``, ``target_component``) through ``mav``."""

    def __init__(self, mav: Any, items: list[Item], target_system: int, target_component: int = 1,
                 item_timeout_s: float = 1.5, max_retries: int = 5):
        self.mav = mav
        self.items = items
        self.target = (target_system, target_component)
        self.item_timeout_s = item_timeout_s
        self.max_retries = max_retries
        self.done = False
        self.error: str | None = None
        self.requested: set[int] = set()
        self.items_sent = 0
        self._last_activity_s = 0.0
        self._retries = 0

    @property
    def ok(self) -> bool:
        return self.done and self.error is None

    def start(self, now_s: float) -> None:
        self._send_count()
        self._last_activity_s = now_s

    def _send_count(self) -> None:
        self.mav.mission_count_send(self.target[0], self.target[1], len(self.items), int(MissionType.MISSION))

    def _ours(self, msg: Any) -> bool:
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self.target:
            return False
        # MAVLink 2 targets the request at us; a request for another client's transfer is not ours.
        ts, tc = getattr(msg, "target_system", None), getattr(msg, "target_component", None)
        mine = (getattr(self.mav, "srcSystem", ts), getattr(self.mav, "srcComponent", tc))
        return (ts, tc) == mine and int(getattr(msg, "mission_type", 0)) == int(MissionType.MISSION)

    def on_message(self, msg: Any, now_s: float) -> None:
        if self.done:
            return
        kind = msg.get_type()
        if kind not in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK") or not self._ours(msg):
            return
        self._last_activity_s = now_s
        self._retries = 0
        if kind == "MISSION_ACK":
            self.done = True
            if int(msg.type) != MissionResult.ACCEPTED:
                self.error = f"the autopilot refused the mission: MISSION_ACK {_result_name(int(msg.type))}"
            elif len(self.requested) < len(self.items):
                self.error = (f"the autopilot acknowledged after {len(self.requested)} of {len(self.items)} items")
            return
        seq = int(msg.seq)
        if not 0 <= seq < len(self.items):
            self.done = True
            self.error = f"the autopilot asked for item {seq} of {len(self.items)}"
            self.mav.mission_ack_send(self.target[0], self.target[1], int(MissionResult.INVALID_SEQUENCE),
                                      int(MissionType.MISSION))
            return
        it = self.items[seq]
        self.requested.add(seq)
        self.mav.mission_item_int_send(self.target[0], self.target[1], it.seq, it.frame, it.command,
                                       0, 1, 0.0, it.param2, 0.0, 0.0, it.x, it.y, it.z,
                                       int(MissionType.MISSION))
        self.items_sent += 1

    def tick(self, now_s: float) -> None:
        """Resend the COUNT when the autopilot stays silent; give up after ``max_retries``."""
        if self.done or now_s - self._last_activity_s < self.item_timeout_s:
            return
        if self._retries >= self.max_retries:
            self.done = True
            self.error = (f"no answer from the autopilot for {self.item_timeout_s * (self.max_retries + 1):.1f} s "
                          f"({len(self.requested)} of {len(self.items)} items requested)")
            return
        self._retries += 1
        self._last_activity_s = now_s
        if not self.requested:
            self._send_count()
        # Otherwise the autopilot re-requests on its own timeout; a silent autopilot ends above.


def push_mission(conn: Any, mission: Mission, target_system: int, target_component: int = 1,
                 timeout_s: float = 15.0) -> MissionPush:
    """Push ``mission`` over a pymavlink connection of our own; raises :class:`PushError`."""
    push = MissionPush(conn.mav, mission_items(mission), target_system, target_component)
    push.start(time.monotonic())
    deadline = time.monotonic() + timeout_s
    while not push.done:
        now = time.monotonic()
        if now > deadline:
            raise PushError(f"mission push timed out after {timeout_s:g} s")
        msg = conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], blocking=True,
                              timeout=0.1)
        if msg is not None:
            push.on_message(msg, time.monotonic())
        push.tick(time.monotonic())
    if push.error is not None:
        raise PushError(push.error)
    return push


def _result_name(value: int) -> str:
    try:
        return MissionResult(value).name
    except ValueError:
        return str(value)
