"""DaemonCore on a scripted link: a restart in flight, stale telemetry, stream requests, a pilot
mode after a camera action, shutdown while held off, frames the latency measurement must not see."""

from __future__ import annotations

import numpy as np
import pytest

from streetnavd.core.mission import Mission, Origin, Waypoint
from streetnavd.mavlink.constants import CopterMode
from streetnavd.onboard.camera.sources import Frame
from streetnavd.onboard.daemon import (
    PHASE_AIRBORNE_START,
    PHASE_MISSION,
    PHASE_READY,
    PHASE_WAIT_LINK,
    CoreSettings,
    DaemonCore,
)
from tests.unit.test_safety_core import Nav, RecordingLink, _flying, _frame, _run, _sent


class TimedLink(RecordingLink):
    """Telemetry with ages: ATTITUDE stops when ``attitude_until_s`` is passed."""

    def __init__(self):
        super().__init__()
        self.attitude_until_s = float("inf")

    def poll(self, now_s):
        super().poll(now_s)
        if self.state.alt_m is not None and now_s <= self.attitude_until_s:
            self.state.alt_t_s = now_s

    def attitude_newest_s(self):
        return min(self.now, self.attitude_until_s)


def _mission():
    return Mission(name="m", altitude_m=50.0, waypoints=(Waypoint("a", 300.0, 0.0),), origin=Origin(56.0, 84.0, 100.0))


def _airborne_core(link, alt_m):
    link.state.custom_mode = int(CopterMode.GUIDED)
    link.state.armed = True
    link.state.alt_m = alt_m
    return DaemonCore(_mission(), Nav(), link, CoreSettings(setpoint_rate_hz=20.0, takeoff_alt_m=50.0))


def test_a_restart_in_flight_sends_no_estimate_and_no_setpoint_until_disarmed():
    link = TimedLink()
    core = _airborne_core(link, 80.0)
    _run(core, link, [_frame(k) for k in range(1, 101)])  # 5 s of frames
    assert core.phase == PHASE_AIRBORNE_START
    assert _sent(link, -1, "estimate") == [] and _sent(link, -1, "setpoint") == []
    assert core.navigator.images == []  # the navigator never ran: it would start at the start point
    link.state.armed = False
    link.state.alt_m = 0.0
    link.reset_counter = 0
    _run(core, link, [None] * 10, start_k=101)
    assert core.phase == PHASE_READY
    assert link.reset_counter == 1  # the estimate starts again: the EKF re-anchors, it does not fuse a jump
    assert _sent(link, 0.05 * 100, "estimate")  # on the ground again: the start point holds


def test_armed_without_a_height_waits_for_one_before_deciding():
    link = TimedLink()
    core = _airborne_core(link, None)
    _run(core, link, [None] * 5)
    assert core.phase == PHASE_WAIT_LINK and _sent(link, -1, "estimate") == []
    link.state.alt_m = 0.3  # armed on the ground (about to take off): a normal start
    _run(core, link, [None] * 5, start_k=6)
    assert core.phase == PHASE_READY and _sent(link, -1, "estimate")


def test_on_stale_attitude_only_vo_runs_and_nothing_is_sent():
    class FlyNav(Nav):
        def __init__(self):
            super().__init__()
            self.fly = []

        def step(self, image, roll, pitch, yaw, alt, t, fly=True):
            self.fly.append(fly)
            return super().step(image, roll, pitch, yaw, alt, t)

    link = TimedLink()
    core, link = _flying(nav=FlyNav(), link=link)
    _run(core, link, [_frame(k) for k in range(1, 21)])
    assert core.navigator.fly == [True] * 20
    n_est = len(_sent(link, -1, "estimate"))
    link.attitude_until_s = 0.05 * 20  # the receive direction of the link dies
    _run(core, link, [_frame(k) for k in range(21, 61)], start_k=21)
    fresh = core.navigator.fly[20:].count(True)
    # 0.5 s of grace (attitude_max_age_s), then VO only (no fix, no waypoint) and nothing sent.
    assert 8 <= fresh <= 11 and core.navigator.fly[20:] == [True] * fresh + [False] * (40 - fresh)
    assert core.counters.frames_stale_telemetry == 40 - fresh
    assert len(_sent(link, -1, "estimate")) == n_est + fresh
    link.attitude_until_s = float("inf")
    _run(core, link, [_frame(k) for k in range(61, 66)], start_k=61)
    assert core.navigator.fly[-5:] == [True] * 5 and len(_sent(link, -1, "estimate")) == n_est + fresh + 5


def test_stream_requests_are_repeated_while_no_attitude_comes():
    link = TimedLink()
    link.attitude_until_s = -1.0  # never any
    core, link = _flying(link=link)
    _run(core, link, [None] * 200)  # 10 s
    assert 3 <= len(_sent(link, -1, "streams")) <= 5  # every stream_retry_s (3 s)
    link.attitude_until_s = float("inf")
    before = len(_sent(link, -1, "streams"))
    _run(core, link, [None] * 200, start_k=201)
    assert len(_sent(link, -1, "streams")) == before


def test_a_pilot_loiter_after_a_camera_loiter_is_a_takeover():
    core, link = _flying(camera_timeout_s=0.5, camera_fail_timeout_s=0.5, camera_fail_action="loiter",
                         resume_on_guided=False)
    _run(core, link, [_frame(k) for k in range(1, 6)])
    _run(core, link, [None] * 30, start_k=6)  # the camera fails: the daemon asks for LOITER
    assert _sent(link, 0.0, "mode:LOITER")
    link.state.custom_mode = int(CopterMode.LOITER)
    _run(core, link, [_frame(k) for k in range(36, 42)], start_k=36)  # it recovers
    assert core.counters.takeovers == 0 and not core.held_off  # our own LOITER
    link.state.custom_mode = int(CopterMode.GUIDED)  # the pilot hands back ...
    _run(core, link, [_frame(k) for k in range(42, 48)], start_k=42)
    link.state.custom_mode = int(CopterMode.LOITER)  # ... and later takes over in LOITER himself
    _run(core, link, [_frame(k) for k in range(48, 52)], start_k=48)
    assert core.counters.takeovers == 1 and core.held_off


def test_shutdown_while_held_off_sends_nothing():
    core, link = _flying(resume_on_guided=False)
    _run(core, link, [_frame(k) for k in range(1, 6)])
    link.state.custom_mode = int(CopterMode.LOITER)
    _run(core, link, [_frame(k) for k in range(6, 8)], start_k=6)
    link.state.custom_mode = int(CopterMode.GUIDED)  # someone switches back; we stay held off
    _run(core, link, [_frame(k) for k in range(8, 10)], start_k=8)
    n = len(_sent(link, -1, "setpoint"))
    core.stop_commanding()
    assert len(_sent(link, -1, "setpoint")) == n


def test_the_latency_measurement_never_sees_a_refused_frame():
    class Cam:
        width_px, height_px = 80, 60

    class CamNav(Nav):
        camera = Cam()

    core, link = _flying(nav=CamNav())
    seen = []
    core.camera_timing = type("Timing", (), {"trusted": True, "latency_s": 0.0,
                                             "observe": lambda self, img, t, att: seen.append(t)})()
    _run(core, link, [_frame(k) for k in range(1, 6)])
    stuck = _frame(99)
    _run(core, link, [Frame(stuck.image.copy(), 0.05 * k, k) for k in range(6, 12)], start_k=6)
    _run(core, link, [Frame(np.zeros((60, 80), np.uint8), 0.05 * k, k) for k in range(12, 15)], start_k=12)
    assert len(seen) == 5 + 1  # the good frames and the first of the repeats; no copy, no black frame
    assert core.phase == PHASE_MISSION


def test_static_estimates_carry_the_missions_start_heading():
    # The vehicle sits at the start, set down facing 90 deg (the mission says so); its compass
    # reads 85 deg. An autopilot that takes its heading from our estimates must get 90.
    import math
    from dataclasses import replace

    from streetnavd.onboard.vehicle_link import AttitudeSample

    class YawLink(TimedLink):
        def __init__(self):
            super().__init__()
            self.yaws = []

        def attitude_at(self, t):
            return AttitudeSample(t, 0.0, 0.0, math.radians(85.0))

        def send_estimate(self, t_us, n, e, d, roll, pitch, yaw, cov, **kw):
            self.yaws.append(math.degrees(yaw))
            super().send_estimate()

    link = YawLink()
    link.state.alt_m = 0.0
    mission = replace(_mission(), start_yaw_rad=math.radians(90.0), start_yaw_known=True)
    core = DaemonCore(mission, Nav(), link, CoreSettings(takeoff_alt_m=50.0))
    _run(core, link, [None] * 40)  # 2 s on the ground
    assert len(link.yaws) >= 20
    assert link.yaws[0] == pytest.approx(85.0)  # before 10 samples: the compass as it is
    assert link.yaws[-1] == pytest.approx(90.0, abs=1e-6)
    core.mission = replace(mission, start_yaw_known=False)  # no start heading given: the compass
    _run(core, link, [None] * 5, start_k=41)
    assert link.yaws[-1] == pytest.approx(85.0)
