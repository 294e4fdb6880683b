"""DaemonCore's failure decisions on a scripted link and a simulated clock (no sockets)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from streetnavd.core.guidance import Setpoint
from streetnavd.core.mission import Mission, Origin, Waypoint
from streetnavd.core.navigator import NavResult
from streetnavd.mavlink.constants import CopterMode
from streetnavd.onboard.camera.sources import Frame
from streetnavd.onboard.daemon import PHASE_MISSION, CoreSettings, DaemonCore
from tests.unit.test_daemon_core import ScriptedLink

W, H = 80, 60
SP = Setpoint(3.0, 1.0, 0.0, 0.7)


class Nav:
    complete = False
    camera = SimpleNamespace(width_px=W, height_px=H)

    def __init__(self):
        self.images = []

    def step(self, image, roll, pitch, yaw, alt, t, fly=True):
        self.images.append(image)
        return NavResult(t_s=t, mode="vo", waypoint_index=0, north_m=0.0, east_m=0.0, down_m=-alt, yaw_rad=yaw,
                         cov_ne_m2=np.eye(2), reported_north_m=0.0, reported_east_m=0.0, setpoint=SP,
                         fix_applied=False, mission_complete=False, vo_ok=True, vo_reason=None, fix_reason=None)


class RecordingLink(ScriptedLink):
    def send_setpoint(self, sp, t):
        self.calls.append((self.now, ("setpoint", sp.vn_m_s, sp.ve_m_s, sp.yaw_rad)))


def _flying(nav=None, link=None, **settings):
    """A core in the mission phase: GUIDED, armed, at 50 m (``nav``, ``link``: instead of the stubs)."""
    mission = Mission(name="m", altitude_m=50.0, waypoints=(Waypoint("a", 300.0, 0.0),),
                      origin=Origin(56.0, 84.0, 100.0))
    link = RecordingLink() if link is None else link
    core = DaemonCore(mission, Nav() if nav is None else nav, link,
                      CoreSettings(setpoint_rate_hz=20.0, takeoff_alt_m=50.0, **settings))
    link.state.alt_m = 0.0
    core.tick(-0.05)  # the daemon was up on the ground (else this is a start in flight)
    link.state.custom_mode = int(CopterMode.GUIDED)
    link.state.armed = True
    link.state.alt_m = 50.0
    core.tick(0.0)
    assert core.phase == PHASE_MISSION
    return core, link


def _frame(k: int, image=None) -> Frame:
    rng = np.random.default_rng(k)
    return Frame(rng.integers(40, 200, (H, W), dtype=np.uint8) if image is None else image, 0.05 * k, k)


def _run(core, link, frames, start_k: int = 1):
    """One tick and one frame every 50 ms; returns what went out per step."""
    for i, fr in enumerate(frames):
        k = start_k + i
        t = 0.05 * k
        core.tick(t)
        if fr is not None:
            core.publish(fr, core.process_frame(fr), t)


def _sent(link, since: float, kind: str):
    return [c for t, c in link.calls if t > since and (c == kind or (isinstance(c, tuple) and c[0] == kind))]


def test_a_repeated_frame_never_reaches_the_navigator_and_frozen_means_hold():
    core, link = _flying()
    _run(core, link, [_frame(k) for k in range(1, 11)])
    assert len(core.navigator.images) == 10
    stuck = _frame(99)
    n_est = _sent(link, -1, "estimate")
    _run(core, link, [stuck] + [Frame(stuck.image.copy(), 0.05 * k, k) for k in range(12, 21)], start_k=11)
    # The first one is new, the nine copies are refused: no navigator step, no estimate for them.
    assert len(core.navigator.images) == 11
    assert len(_sent(link, -1, "estimate")) == len(n_est) + 1
    assert core.camera_fault == "frozen" and core.counters.frames_refused == 9
    # Until the 5th repeat the navigator's setpoint stands; from then on: hold, same yaw.
    holds = _sent(link, 0.05 * 16 + 1e-9, "setpoint")
    assert holds and all(c[1:] == (0.0, 0.0, SP.yaw_rad) for c in holds)
    assert "CAMERA:frozen" in core.status()
    # Three good frames end it.
    _run(core, link, [_frame(k) for k in range(21, 25)], start_k=21)
    assert core.camera_fault is None and core.counters.camera_recoveries == 1
    assert _sent(link, 0.0, "setpoint")[-1][1:] == (SP.vn_m_s, SP.ve_m_s, SP.yaw_rad)  # flying on


def test_resume_on_guided_off_holds_off_until_disarm():
    core, link = _flying(resume_on_guided=False)
    _run(core, link, [_frame(k) for k in range(1, 6)])
    link.state.custom_mode = int(CopterMode.LOITER)
    _run(core, link, [_frame(k) for k in range(6, 10)], start_k=6)
    assert core.held_off and core.counters.takeovers == 1 and "HELD-OFF" in core.status()
    link.state.custom_mode = int(CopterMode.GUIDED)
    _run(core, link, [_frame(k) for k in range(10, 20)], start_k=10)
    assert _sent(link, 0.05 * 9, "setpoint") == []
    link.state.armed = False  # landed and disarmed: a new flight may use GUIDED again
    _run(core, link, [None], start_k=20)
    assert not core.held_off
    link.state.armed = True
    _run(core, link, [_frame(k) for k in range(21, 26)], start_k=21)
    assert len(_sent(link, 0.05 * 20, "setpoint")) >= 4


def test_no_frames_for_longer_than_the_timeout_is_a_camera_failure():
    core, link = _flying(camera_timeout_s=0.5, camera_fail_timeout_s=1.0, camera_fail_action="land")
    _run(core, link, [_frame(k) for k in range(1, 6)])
    _run(core, link, [None] * 40, start_k=6)  # 2 s without frames
    assert core.camera_fault == "no_frames"
    assert _sent(link, 0.0, "mode:LAND") == ["mode:LAND"]  # once, 0.5 + 1.0 s after the last frame
    t_land = next(t for t, c in link.calls if c == "mode:LAND")
    assert abs(t_land - (0.25 + 0.5 + 1.0)) <= 0.06


def test_a_waypoint_passed_by_orbit_is_a_warning_once():
    from structlog.testing import capture_logs

    class OrbitNav(Nav):
        def step(self, image, roll, pitch, yaw, alt, t, fly=True):
            r = super().step(image, roll, pitch, yaw, alt, t, fly)
            if len(self.images) == 3:  # the third frame passes "a" by orbit
                r = NavResult(**{**r.__dict__, "passed_waypoint": "a", "passed_by_orbit": True})
            return r

    core, link = _flying(nav=OrbitNav())
    with capture_logs() as logs:
        _run(core, link, [_frame(k) for k in range(1, 8)])
    warned = [e for e in logs if e["event"] == "waypoint_passed_by_orbit"]
    assert len(warned) == 1 and warned[0]["waypoint"] == "a" and warned[0]["log_level"] == "warning"
