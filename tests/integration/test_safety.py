"""Failure behaviour of the daemon (issue 8 items 1-3), measured on the fake autopilot's side of the socket.

The daemon's core and the in-process fake autopilot run in lockstep on one simulated clock over
loopback UDP or TCP (:class:`~streetnavd.sim.closed_loop.DaemonBench`), 10 ms ticks. What reaches the
autopilot (``ap.setpoint_log``: every SET_POSITION_TARGET_LOCAL_NED with its arrival time and the
mode it arrived in; ``ap.counters()``; ``ap.mode_log``) is what the assertions read. A scripted
navigator stands in for the real one (the real one is tested elsewhere): it always asks for
2 m/s north at yaw 0.5 rad, so a hold (zero velocity, same yaw) is easy to tell apart.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from streetnavd.core.guidance import Setpoint
from streetnavd.core.mission import Mission, Origin, Waypoint
from streetnavd.core.navigator import NavResult
from streetnavd.mavlink.constants import CopterMode
from streetnavd.onboard.daemon import PHASE_MISSION, CoreSettings
from streetnavd.onboard.vehicle_link import STREAMS_HZ
from streetnavd.sim.camera_faults import CameraFault, FaultyCameraSource
from streetnavd.sim.closed_loop import DaemonBench, TextureCamera
from streetnavd.sim.fake_autopilot import FakeAutopilot

SETPOINT = Setpoint(2.0, 0.0, 0.0, 0.5)
CAMERA_SIZE = (160, 120)


class ScriptedNav:
    """Always the same setpoint; the estimate moves 0.1 m north per frame."""

    def __init__(self):
        self.complete = False
        self.steps = 0
        self.camera = SimpleNamespace(width_px=CAMERA_SIZE[0], height_px=CAMERA_SIZE[1])

    def step(self, image, roll, pitch, yaw, alt_m, t_s, fly=True):
        self.steps += 1
        n = 0.1 * self.steps
        return NavResult(t_s=t_s, mode="vo", waypoint_index=0, north_m=n, east_m=0.0, down_m=-alt_m, yaw_rad=yaw,
                         cov_ne_m2=np.eye(2) * 0.3, reported_north_m=n, reported_east_m=0.0, setpoint=SETPOINT,
                         fix_applied=False, mission_complete=False, vo_ok=True, vo_reason=None, fix_reason=None)


MISSION = Mission(name="safety", altitude_m=10.0, waypoints=(Waypoint("far", 500.0, 0.0),),
                  origin=Origin(56.4690, 84.9480, 120.0))


def make_bench(faults=(), transport="udp", bench_kwargs: dict | None = None, **settings) -> DaemonBench:
    settings.setdefault("auto_takeoff", True)
    s = CoreSettings(takeoff_alt_m=MISSION.altitude_m, **settings)

    def camera(bench):
        return FaultyCameraSource(TextureCamera(bench, size=CAMERA_SIZE), faults)

    return DaemonBench(MISSION, ScriptedNav(), s, camera=camera, transport=transport, **(bench_kwargs or {}))


def fly(bench: DaemonBench, settle_s: float = 1.0) -> None:
    """Auto take-off until the daemon is on its mission and setpoints arrive, then ``settle_s`` more."""
    assert bench.run(60.0, until=lambda b: b.core.phase == PHASE_MISSION and len(b.ap.setpoint_log) > 5), \
        "the daemon did not get airborne"
    bench.run(settle_s)


def received(bench, since_s: float, until_s: float = math.inf) -> list:
    return [r for r in bench.ap.setpoint_log if since_s < r.t_s <= until_s]


def is_hold(r) -> bool:
    return r.velocity_ned_m_s == (0.0, 0.0, 0.0) and r.yaw_rad == pytest.approx(SETPOINT.yaw_rad)


@pytest.fixture
def bench_factory():
    made: list[DaemonBench] = []

    def make(*args, **kwargs):
        b = make_bench(*args, **kwargs)
        made.append(b)
        return b

    yield make
    for b in made:
        b.close()


# ------------------------------------------------------------------------------------------ 1. takeover


@pytest.mark.parametrize("resume", [True, False])
def test_pilot_takeover_stops_setpoints_within_100_ms_and_guided_resumes_as_configured(bench_factory, resume):
    bench = bench_factory(resume_on_guided=resume)
    fly(bench)
    t_switch = bench.ap.t_s
    before = received(bench, t_switch - 1.0, t_switch)
    assert len(before) >= 14 and all(r.mode == CopterMode.GUIDED and not is_hold(r) for r in before)  # 15 Hz
    assert bench.ap.pilot_set_mode(CopterMode.LOITER)
    bench.run(3.0)
    after = received(bench, t_switch)
    # Measured at the autopilot: nothing arrives later than 100 ms after the switch (here: within a tick).
    assert all(r.t_s <= t_switch + 0.1 for r in after), [round(r.t_s - t_switch, 3) for r in after]
    assert bench.core.counters.takeovers == 1
    assert bench.ap.counters()["setpoints_ignored_not_guided"] <= 1
    t_back = bench.ap.t_s
    assert bench.ap.pilot_set_mode(CopterMode.GUIDED)
    bench.run(2.0)
    back = received(bench, t_back)
    if resume:
        assert len(back) >= 28 and min(r.t_s for r in back) - t_back < 0.15
        assert all(r.mode == CopterMode.GUIDED for r in back)
    else:
        assert back == []  # stays silent until disarmed or told to resume
        bench.core.resume()
        bench.run(1.0)
        assert len(received(bench, t_back)) >= 13


def test_auto_takeoff_never_switches_a_pilot_flown_vehicle_back_to_guided(bench_factory):
    bench = bench_factory()
    assert bench.run(60.0, until=lambda b: b.ap.armed and -b.ap.truth().pose.down_m > 3.0)  # climbing
    assert bench.ap.pilot_set_mode(CopterMode.ALT_HOLD)
    t_switch = bench.ap.t_s
    bench.run(5.0)
    assert bench.ap.mode == CopterMode.ALT_HOLD
    assert [m for t, m, _ in bench.ap.mode_log if t >= t_switch] == [CopterMode.ALT_HOLD]  # nothing after
    assert received(bench, t_switch + 0.1) == []


# ------------------------------------------------------------------------------------------ 2. link


def test_link_loss_stops_setpoints_stops_estimating_on_stale_attitude_and_recovers(bench_factory):
    bench = bench_factory()
    fly(bench)
    core, ap = bench.core, bench.ap
    t0 = ap.t_s
    ap.drop_link(6.0)  # both directions, 6 s
    steps_0, est_0 = core.navigator.steps, core.counters.estimates_sent
    bench.run(0.4)  # within attitude_max_age_s (0.5 s) the frames are still navigated and sent ...
    assert core.navigator.steps - steps_0 >= 6 and core.counters.estimates_sent - est_0 >= 6
    assert ap.counters()["link_dropped_in"] >= 6  # (to the socket: lost in the outage)
    bench.run(3.1 - 0.4)  # heartbeat timeout 3 s
    assert core.counters.link_losses == 1
    sent_lost, est_lost, steps_lost = core.counters.setpoints_sent, core.counters.estimates_sent, core.navigator.steps
    bench.run(2.8)  # still inside the outage
    assert core.counters.setpoints_sent == sent_lost  # no setpoints while the link is down
    # ... and then no estimate: VO on a frozen attitude reads the vehicle's rotation as motion
    # (1 deg is 1.7 m at 100 m), wrong with confidence. It still runs (VO only), to keep track.
    assert core.counters.estimates_sent == est_lost and core.counters.frames_stale_telemetry >= 50
    assert core.navigator.steps - steps_lost >= 50
    bench.run(2.0)
    t_end = t0 + 6.0
    back = received(bench, t_end)
    assert len(back) >= 10 and all(not is_hold(r) for r in back)  # heartbeat seen again: flying on
    assert ap.counters()["ext_nav_received"] > 0 and ap.knowledge().ext_nav_healthy


def test_reboot_resends_origin_and_stream_requests(bench_factory):
    bench = bench_factory(auto_takeoff=False)
    ap = bench.ap
    assert bench.run(10.0, until=lambda b: b.link.state.origin_acknowledged and b.ap.knowledge().position_valid)
    cmds = ap.counters()["commands_received"]
    assert ap.counters()["origin_set"] == 1
    ap.reboot()
    t_reboot = ap.t_s
    assert not ap.knowledge().position_valid
    assert bench.run(10.0, until=lambda b: b.ap.knowledge().position_valid)
    assert bench.core.counters.reboots_seen == 1
    assert bench.core.counters.link_losses == 0  # a 2 s reboot is shorter than the heartbeat timeout
    assert ap.counters()["origin_set"] == 2
    assert ap.counters()["commands_received"] - cmds == len(STREAMS_HZ)  # SET_MESSAGE_INTERVAL again
    assert ap.t_s - t_reboot < 5.0


def _drop_tcp_client(ap: FakeAutopilot) -> None:
    conn = ap.links[0].conn  # the autopilot side (pymavlink tcpin) closes the accepted connection
    conn.port.close()
    conn.port = None
    conn.fd = conn.listen.fileno()


def test_tcp_link_reconnects_after_the_connection_dies_and_after_the_autopilot_restarts(bench_factory):
    bench = bench_factory(transport="tcp", auto_takeoff=False)
    assert bench.run(10.0, until=lambda b: b.link.state.origin_acknowledged)
    hb_before = bench.ap.counters()["heartbeats_received"]
    _drop_tcp_client(bench.ap)
    t_drop = bench.t_s
    bench.run(3.0)
    assert bench.link.reconnects == 1
    assert bench.link.state.last_heartbeat_s > t_drop + 1.0  # hearing the autopilot again
    assert bench.ap.counters()["heartbeats_received"] - hb_before >= 1  # and it hears us
    assert bench.core.counters.link_losses == 0
    # The autopilot process dies and a new one listens on the same port: connection refused for a
    # while, then reconnected; its boot clock starts again, so the origin goes out again.
    # Down for longer than the link's silence limit (6 s): the new connection must still get its
    # own window to hear a heartbeat, not be torn down at once for the old silence.
    port = bench.port
    bench.ap.close()
    bench.run(7.0)
    assert bench.link.reconnect_failures >= 2
    bench.ap = FakeAutopilot(bench.ap.config, links=[f"tcpin:127.0.0.1:{port}"], clock=bench.clock)
    assert bench.run(15.0, until=lambda b: b.ap.counters()["origin_set"] >= 1 and b.ap.knowledge().position_valid)
    bench.run(3.0)
    assert bench.link.reconnects == 2
    assert bench.core.counters.reboots_seen == 1


# ------------------------------------------------------------------------------------------ 3. camera


#: Kind -> how long after the fault starts the daemon may still send the navigator's setpoint.
DETECTION_S = {"freeze": 0.31, "jitter": 0.31, "black": 0.06, "saturate": 0.06, "resize": 0.06, "stop": 0.56}


@pytest.mark.parametrize("kind", list(DETECTION_S))
def test_camera_failure_holds_sends_no_estimate_and_recovers(bench_factory, kind):
    bench = bench_factory()
    fly(bench, settle_s=0.0)
    t0 = bench.ap.t_s + 2.0
    bench.camera.faults = (CameraFault(kind, t0, t0 + 2.5),)
    bench.run(2.0 - 0.005)
    est_at = {}
    bench.hooks.append(lambda b: est_at.setdefault(round(b.t_s, 2), b.ap.counters()["ext_nav_received"]))
    bench.run(2.5)
    t1 = t0 + 2.5
    core = bench.core
    assert core.counters.camera_failures == 1
    assert core.camera_fault == ("no_frames" if kind == "stop" else
                                 {"freeze": "frozen", "jitter": "frozen", "saturate": "saturated",
                                  "resize": "wrong_size"}.get(kind, kind))
    # No estimate reached the autopilot during the fault (one may be on its way at the start).
    assert est_at[round(t1 - 0.01, 2)] - est_at[round(t0 + 0.02, 2)] == 0
    during = received(bench, t0 + DETECTION_S[kind], t1)
    assert len(during) >= 15 * (t1 - t0 - DETECTION_S[kind]) - 1  # 15 Hz, all of them a hold:
    assert all(is_hold(r) for r in during)  # zero velocity, the same yaw
    # And the vehicle did stop, on what its EKF believes: the scripted estimate does not follow the truth, so
    # the EKF (which integrates the IMU) carries a velocity error of ~1 m/s into the dead reckoning.
    assert math.hypot(*bench.ap.knowledge().velocity_ned_m_s[:2]) < 0.6
    bench.run(1.0)
    assert core.camera_fault is None and core.counters.camera_recoveries == 1
    resumed = received(bench, t1 + 0.3)
    assert len(resumed) >= 10 and not any(is_hold(r) for r in resumed)
    assert bench.ap.counters()["ext_nav_received"] > est_at[round(t1 - 0.01, 2)]
    assert bench.ap.mode == CopterMode.GUIDED  # recovered before the fail action was due


@pytest.mark.parametrize(("action", "mode"), [("land", CopterMode.LAND), ("loiter", CopterMode.LOITER),
                                              ("rtl", CopterMode.RTL)])
def test_camera_failure_for_longer_than_the_timeout_asks_for_the_configured_action(bench_factory, action, mode):
    bench = bench_factory(camera_fail_timeout_s=2.0, camera_fail_action=action)
    fly(bench, settle_s=0.0)
    t0 = bench.ap.t_s + 0.5
    bench.camera.faults = (CameraFault("black", t0),)
    bench.run(4.0)
    changes = [(t, m, why) for t, m, why in bench.ap.mode_log if t > t0]
    assert [m for _, m, _ in changes] == [mode]
    assert changes[0][0] - t0 == pytest.approx(2.0, abs=0.1)
    assert bench.core.counters.takeovers == 0  # our own mode change is not a takeover
    assert received(bench, changes[0][0] + 0.1) == []  # not GUIDED any more: silent
    bench.camera.faults = ()  # the camera comes back: estimates again, the mode stays the pilot's to change
    est = bench.ap.counters()["ext_nav_received"]
    bench.run(1.0)
    assert bench.ap.counters()["ext_nav_received"] - est >= 15
    assert bench.ap.mode == mode and received(bench, changes[0][0] + 0.1) == []
