"""Daemon decisions on a scripted link: order of messages, GUIDED-only setpoints, take-off, takeover."""

from __future__ import annotations

from streetnavd.core.guidance import HoldPoint, Setpoint
from streetnavd.core.mission import Mission, Origin, Waypoint
from streetnavd.mavlink.constants import CopterMode
from streetnavd.onboard.daemon import (
    PHASE_COMPLETE,
    PHASE_MISSION,
    PHASE_READY,
    PHASE_TAKEOFF,
    CoreSettings,
    DaemonCore,
)
from streetnavd.onboard.hold_target import EkfPosition
from streetnavd.onboard.vehicle_link import AttitudeSample, AutopilotState


class ScriptedLink:
    def __init__(self):
        self.state = AutopilotState()
        self.calls: list[tuple[float, str]] = []
        self.targets: list[tuple[float, float, float, float]] = []
        self.now = 0.0
        self.hb_ok = True

    def poll(self, now_s):
        self.now = now_s
        if self.hb_ok:
            self.state.last_heartbeat_s = now_s

    def heartbeat_due(self, now_s, period_s=1.0):
        return True

    def send_heartbeat(self, now_s):
        pass

    def connected(self, now_s, timeout_s):
        return self.state.last_heartbeat_s is not None and now_s - self.state.last_heartbeat_s <= timeout_s

    def request_streams(self):
        self.calls.append((self.now, "streams"))

    def send_origin(self, *a):
        self.calls.append((self.now, "origin"))

    def send_estimate(self, *a, **k):
        self.calls.append((self.now, "estimate"))

    def send_setpoint(self, sp, t):
        self.calls.append((self.now, "setpoint"))

    def send_position_target(self, n, e, d, yaw, t):
        self.calls.append((self.now, "position"))
        self.targets.append((n, e, d, yaw))

    def set_mode(self, mode):
        self.calls.append((self.now, f"mode:{CopterMode(mode).name}"))

    def arm(self, arm=True):
        self.calls.append((self.now, "arm"))

    def takeoff(self, alt):
        self.calls.append((self.now, "takeoff"))

    def attitude_at(self, t):
        return AttitudeSample(t, 0.0, 0.0, 0.0)


class StubNav:
    complete = False


def _core(auto_takeoff=False):
    mission = Mission(name="m", altitude_m=100.0, waypoints=(Waypoint("a", 10.0, 0.0),),
                      origin=Origin(56.0, 84.0, 100.0))
    link = ScriptedLink()
    link.state.alt_m = 0.0
    core = DaemonCore(mission, StubNav(), link, CoreSettings(auto_takeoff=auto_takeoff, setpoint_rate_hz=10.0))
    return core, link


def _names(link, since=-1.0):
    return [c for t, c in link.calls if t > since]


def test_origin_goes_out_before_any_estimate():
    core, link = _core()
    for k in range(30):
        core.tick(k * 0.05)
    names = _names(link)
    assert names.index("origin") < names.index("estimate")
    assert core.phase == PHASE_READY
    assert "setpoint" not in names and "arm" not in names  # no auto take-off: waits for the pilot


def test_auto_takeoff_sequence_then_mission_when_high_enough():
    core, link = _core(auto_takeoff=True)
    t = 0.0
    for _ in range(200):
        n_before = len(link.calls)
        core.tick(t)
        new = [c for _, c in link.calls[n_before:]]
        if "mode:GUIDED" in new:
            link.state.custom_mode = int(CopterMode.GUIDED)
        if "arm" in new:
            link.state.armed = True
        if core.phase == PHASE_TAKEOFF:
            link.state.alt_m = min(100.0, link.state.alt_m + 1.0)
        t += 0.05
    names = _names(link)
    assert names.index("mode:GUIDED") < names.index("arm") < names.index("takeoff")
    assert names.count("takeoff") == 1
    assert core.phase == PHASE_MISSION


def _flying_core():
    core, link = _core()
    core.tick(-0.05)  # up on the ground first (else this is a start in flight)
    link.state.custom_mode = int(CopterMode.GUIDED)
    link.state.armed = True
    link.state.alt_m = 100.0
    core.tick(0.0)
    assert core.phase == PHASE_MISSION
    core._setpoint = Setpoint(3.0, 0.0, 0.0, 0.0)
    core._nav_started = True
    return core, link


def test_setpoints_are_resent_at_the_configured_rate_while_guided_and_armed():
    core, link = _flying_core()
    for k in range(1, 101):  # 5 s at 20 Hz ticks
        core.tick(k * 0.05)
    n = _names(link).count("setpoint")
    assert 45 <= n <= 51  # 10 Hz


def test_pilot_takeover_stops_setpoints_at_once_and_guided_resumes_them():
    core, link = _flying_core()
    for k in range(1, 21):
        core.tick(k * 0.05)
    link.state.custom_mode = int(CopterMode.LOITER)  # the pilot switched mode
    t_switch = 1.0
    for k in range(21, 81):
        core.tick(k * 0.05)
    assert "setpoint" not in _names(link, since=t_switch)
    assert core.counters.setpoints_withheld > 0
    link.state.custom_mode = int(CopterMode.GUIDED)
    for k in range(81, 101):
        core.tick(k * 0.05)
    assert _names(link, since=4.0).count("setpoint") >= 9


def test_link_loss_stops_setpoints_and_is_counted():
    core, link = _flying_core()
    for k in range(1, 21):
        core.tick(k * 0.05)
    link.hb_ok = False
    for k in range(21, 141):
        core.tick(k * 0.05)
    assert core.counters.link_losses == 1
    sent_after = [t for t, c in link.calls if c == "setpoint" and t > 1.0 + 3.0 + 0.06]
    assert sent_after == []


def test_completion_with_land_asks_for_land_until_the_autopilot_is_in_it():
    core, link = _flying_core()
    core.s = CoreSettings(on_complete="land", setpoint_rate_hz=10.0)
    core.navigator.complete = True
    for k in range(1, 40):  # the first command is lost: the heartbeat still says GUIDED
        core.tick(k * 0.05)
    assert core.phase == PHASE_COMPLETE
    assert _names(link).count("mode:LAND") == 2  # asked again after command_retry_s (1.5 s)
    link.state.custom_mode = int(CopterMode.LAND)
    for k in range(40, 200):
        core.tick(k * 0.05)
    assert _names(link).count("mode:LAND") == 2  # in LAND: never again
    assert "setpoint" not in _names(link, since=0.06)


def test_a_hold_over_a_point_goes_out_as_a_position_target_in_the_autopilots_frame():
    core, link = _flying_core()
    # Holding over (10, 0) at 100 m; our estimate (9, 0.5) at t = 0.9 s; the EKF 3 m north, 0.5 m
    # east of it (its own error) with the vehicle at rest, 0.5 m high.
    core._setpoint = Setpoint(0.3, -0.1, 0.0, 0.5, hold_at=HoldPoint(10.0, 0.0, 100.0))
    core._setpoint_estimate = (9.0, 0.5, 0.9)
    link.state.ekf_position = EkfPosition(0.95, 12.0, 1.0, -100.5, 0.0, 0.0, 0.0)
    link.state.alt_m = 100.5
    core.tick(1.0)
    assert [c for c in _names(link, since=0.99) if c != "origin"] == ["position"]
    n, e, d, yaw = link.targets[-1]
    # The autopilot is asked to move by our distance to the point, from where it believes it is.
    assert (n - 12.0, e - 1.0) == (1.0, -0.5)
    assert d == -100.0 and yaw == 0.5
    assert core.counters.position_holds_sent == 1


def test_a_hold_falls_back_to_its_velocity_without_a_fresh_ekf_position():
    core, link = _flying_core()
    core._setpoint = Setpoint(0.3, -0.1, 0.0, 0.5, hold_at=HoldPoint(10.0, 0.0, 100.0))
    core._setpoint_estimate = (9.0, 0.5, 0.9)
    link.state.ekf_position = EkfPosition(0.2, 12.0, 1.0, -100.5, 0.0, 0.0, 0.0)  # 0.7 s older than the estimate
    core.tick(1.0)
    assert [c for c in _names(link, since=0.99) if c != "origin"] == ["setpoint"]
    assert core.counters.position_holds_sent == 0
