"""What the control requests do to the running daemon: status, mission.show, mission.upload.

Runs in the daemon's event loop. File work (decoding, writing, validating a mission and its
PNGs) goes to a worker thread; deciding and switching the active mission happens on the loop,
between two ticks of the core, so the core never sees half a switch.

Upload rules (issue 6.3): refused while a mission is being flown (phase ``takeoff`` or
``mission``) unless ``force``; validated from the stored bytes (the daemon does not trust the
client); stored atomically (:mod:`streetnavd.onboard.control.store`); the previous mission kept when the
new one is bad. A stored mission becomes active at once when the navigator has not started
(phases ``wait_link``, ``ready``) and its origin is the active one's (the autopilot's EKF origin
cannot move once set). Otherwise it is *pending*: active at the next start of the daemon (or
as soon as the daemon is back in ``wait_link``/``ready``). Uploads are served one at a time, so
the stored order is the activation order.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from streetnavd.core.mission import Mission
from streetnavd.log import get_logger
from streetnavd.mission import mission_to_dict
from streetnavd.onboard.control.peercred import PeerCredentials
from streetnavd.onboard.control.protocol import (
    BAD_REQUEST,
    FLYING,
    FORBIDDEN,
    NO_STATE_DIR,
    ProtocolError,
    command_of,
    ok,
)
from streetnavd.onboard.control.push import MissionPush, PushError, mission_items
from streetnavd.onboard.control.store import MissionStore, StoredMission
from streetnavd.onboard.daemon import PHASE_AIRBORNE_START, PHASE_MISSION, PHASE_READY, PHASE_TAKEOFF, PHASE_WAIT_LINK

log = get_logger("streetnavd.onboard.control")

FLYING_PHASES = (PHASE_TAKEOFF, PHASE_MISSION, PHASE_AIRBORNE_START)
#: Phases in which the navigator has not run yet: a new mission can replace the active one.
SWITCHABLE_PHASES = (PHASE_WAIT_LINK, PHASE_READY)
PUSH_TIMEOUT_S = 15.0


class ControlService:
    """Serves control requests for ``core`` (a :class:`streetnavd.onboard.daemon.DaemonCore`).

    ``prepare(mission)`` builds what a mission needs (the run command's wiring: the navigator) and
    returns the function that makes it the core's; ``prepare`` runs in a worker thread, that
    function on the loop. ``store`` is ``None`` when the daemon has no state directory.
    """

    def __init__(self, core: Any, store: MissionStore | None,
                 prepare: Callable[[Mission], Callable[[], None]], loads_at_start: Path | None = None):
        self.core = core
        self.store = store
        self.prepare = prepare
        self.loads_at_start = loads_at_start
        self.pending: StoredMission | None = None
        self.active_version: str | None = None
        if store is not None and core.mission.source is not None:
            try:
                same = Path(core.mission.source).resolve() == store.mission_path.resolve()
            except OSError:
                same = False
            if same:
                self.active_version = store.current_version()
        self.uploads_accepted = 0
        self.uploads_refused = 0
        self.activations = 0
        self.server: Any = None  # the ControlServer, for its counters in status
        self._upload_lock = asyncio.Lock()

    # ------------------------------------------------------------------ dispatch

    async def handle(self, request: dict[str, Any], peer: PeerCredentials) -> dict[str, Any]:
        cmd = command_of(request)
        if cmd == "status":
            return self.status()
        if cmd == "mission.show":
            return self.show()
        try:
            return await self.upload(request, peer)
        except ProtocolError as exc:
            self.uploads_refused += 1
            log.warning("mission_upload_refused", code=exc.code, reason=exc.message.splitlines()[0], uid=peer.uid)
            raise

    @property
    def flying(self) -> bool:
        return self.core.phase in FLYING_PHASES

    def why_not_active(self, mission: Mission) -> str | None:
        """``None`` when ``mission`` can replace the active one now, else why not."""
        core = self.core
        if core.navigator_running:
            return ("the navigator is running (the vehicle is climbing or flying the active mission): the stored "
                    "mission becomes active at the next start of the daemon")
        if core.phase not in SWITCHABLE_PHASES:
            return (f"the daemon is in phase {core.phase} (the navigator has run): the stored mission becomes "
                    "active at the next start of the daemon")
        if mission.origin != core.mission.origin:
            return ("its origin differs from the active mission's (the autopilot's EKF origin cannot move once "
                    "set): restart the daemon (and reboot the autopilot) to fly it")
        return None

    # ------------------------------------------------------------------ requests

    def status(self) -> dict[str, Any]:
        core = self.core
        st = core.link.state
        m = core.mission
        server = self.server
        return ok(
            phase=core.phase, flying=self.flying, status=core.status(),
            link_up=core.link.connected(time.monotonic(), core.s.heartbeat_timeout_s),
            mode=st.mode_name, armed=st.armed, frames=core.counters.frames,
            mission={"name": m.name, "waypoints": len(m.waypoints), "landmarks": m.landmark_count,
                     "path_length_m": round(m.path_length_m, 3), "source": str(m.source),
                     "version": self.active_version},
            pending=self._pending_info(),
            control={"requests": getattr(server, "requests", 0), "connections": getattr(server, "connections", 0),
                     "refused_peers": getattr(server, "refused", 0), "uploads_accepted": self.uploads_accepted,
                     "uploads_refused": self.uploads_refused, "activations": self.activations},
        )

    def show(self) -> dict[str, Any]:
        m = self.core.mission
        return ok(mission=mission_to_dict(m), summary=m.summary(), source=str(m.source), version=self.active_version,
                  phase=self.core.phase, pending=self._pending_info())

    def _pending_info(self) -> dict[str, Any] | None:
        p = self.pending
        if p is None:
            return None
        return {"name": p.mission.name, "version": p.version, "path": str(p.path),
                "why": self.why_not_active(p.mission)}

    async def upload(self, request: dict[str, Any], peer: PeerCredentials) -> dict[str, Any]:
        force, push = request.get("force", False), request.get("push", False)
        if not isinstance(force, bool) or not isinstance(push, bool):
            raise ProtocolError(BAD_REQUEST, "mission.upload: 'force' and 'push' must be true or false")
        if self.store is None:
            raise ProtocolError(NO_STATE_DIR, "the daemon has no state_dir: set state_dir in its configuration")
        has_path, has_yaml = "path" in request, "yaml" in request
        if has_path == has_yaml:
            raise ProtocolError(BAD_REQUEST, "mission.upload needs either 'yaml' (+ 'templates') or 'path'")
        if has_path and peer.uid not in (0, os.geteuid()):
            # The daemon would read a file for a peer who may not read it (and echo parts of it in
            # YAML errors): by path only for the daemon's own user and root.
            raise ProtocolError(FORBIDDEN, "uploads by path are for the daemon's user and root; send the mission "
                                           "inline (the default of streetnavd mission upload)")
        if self.flying and not force:
            raise ProtocolError(FLYING, f"a mission is being flown (phase {self.core.phase}); nothing was stored "
                                        "(--force stores it anyway; it becomes active at the next start)")
        async with self._upload_lock:
            stored = await asyncio.to_thread(self._store, request)
            reason = self.why_not_active(stored.mission)
            if reason is None:
                switch = await asyncio.to_thread(self.prepare, stored.mission)
                # Back on the loop: the phase may have moved on while the threads worked.
                reason = self.why_not_active(stored.mission)
            if reason is None:
                switch()
                self.active_version = stored.version
                self.pending = None
                self.activations += 1
            else:
                self.pending = stored
            self.uploads_accepted += 1
            m = stored.mission
            log.info("mission_uploaded", name=m.name, version=stored.version, waypoints=len(m.waypoints),
                     landmarks=m.landmark_count, active=reason is None, forced=force and self.flying, uid=peer.uid)
            response = ok(stored=str(stored.path), version=stored.version, active=reason is None,
                          why_not_active=reason, summary=m.summary(), phase=self.core.phase)
            if self.loads_at_start is not None and self.loads_at_start.resolve() != stored.path.resolve():
                response["note"] = (f"this daemon was started with the mission {self.loads_at_start} "
                                    "(--mission or mission: in its configuration), not the stored one")
            if push:
                response["push"] = await self.push(m)
        return response

    def _store(self, request: dict[str, Any]) -> StoredMission:
        assert self.store is not None
        if "path" in request:
            path = request["path"]
            if not isinstance(path, str) or not path.startswith("/"):
                raise ProtocolError(BAD_REQUEST, "mission.upload: 'path' must be an absolute path")
            return self.store.store_path(Path(path))
        name = request.get("name", "uploaded mission")
        if not isinstance(name, str):
            raise ProtocolError(BAD_REQUEST, "mission.upload: 'name' must be a string")
        raw = request.get("templates", {})
        if not isinstance(raw, dict) or not all(isinstance(v, str) for v in raw.values()):
            raise ProtocolError(BAD_REQUEST, "mission.upload: 'templates' must map names to base64 strings")
        templates = {}
        for key, text in raw.items():
            try:
                templates[key] = base64.b64decode(text, validate=True)
            except (binascii.Error, ValueError):
                raise ProtocolError(BAD_REQUEST, f"mission.upload: template {key!r} is not base64") from None
        return self.store.store_upload(request["yaml"], templates, name)

    async def push(self, mission: Mission) -> dict[str, Any]:
        """Push the waypoints to the autopilot over the daemon's own link (mission protocol)."""
        link = self.core.link
        if not link.connected(time.monotonic(), self.core.s.heartbeat_timeout_s):
            return {"ok": False, "error": "no autopilot heartbeat: the link is down"}
        try:
            items = mission_items(mission)
        except PushError as exc:
            return {"ok": False, "error": str(exc)}
        target = link.state.system_id or link.system_id
        push = MissionPush(link.mav, items, target, 1)
        link.listeners.append(push.on_message)  # fed from the core's tick, on this loop
        t0 = time.monotonic()
        try:
            push.start(t0)
            while not push.done and time.monotonic() - t0 < PUSH_TIMEOUT_S:
                await asyncio.sleep(0.02)
                push.tick(time.monotonic())
        finally:
            link.listeners.remove(push.on_message)
        if not push.done:
            push.error = f"mission push timed out after {PUSH_TIMEOUT_S:g} s"
        log.info("mission_pushed", ok=push.ok, items=len(items), error=push.error,
                 elapsed_s=round(time.monotonic() - t0, 3))
        return {"ok": push.ok, "items": len(items), "error": push.error}

    def on_tick(self, now_s: float) -> None:
        """From the main loop: a pending mission becomes active as soon as it may."""
        p = self.pending
        if p is not None and self.why_not_active(p.mission) is None:
            self.prepare(p.mission)()  # rare (a take-off abandoned): ~10 ms on the loop is acceptable
            self.active_version = p.version
            self.pending = None
            self.activations += 1
            log.info("mission_activated", name=p.mission.name, version=p.version)

