"""The heading the daemon sends never depends on the autopilot's yaw when that yaw is ours.

With EK3_SRC1_YAW=6 ArduPilot's reported yaw is the heading we sent, integrated by its EKF; on
real SITL a daemon that built its heading on it ran away and crashed (../shared/data/sitl/f3-yaw6).
These tests feed the daemon an autopilot yaw that is garbage (offset, wander, and an echo of what
the daemon sent) and check that nothing it sends changes, while with the compass it must.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.core.mission import Mission, Origin, Waypoint
from streetnavd.mavlink.constants import MAV_AUTOPILOT_ARDUPILOTMEGA, CopterMode
from streetnavd.onboard.attitude_history import AttitudeHistory
from streetnavd.onboard.daemon import PHASE_MISSION, PHASE_READY, CoreSettings, DaemonCore
from streetnavd.onboard.yaw_source import YAW_COMPASS, YAW_EXTERNAL, YawSourceCheck, mode_from_param
from tests.unit.test_safety_core import Nav, RecordingLink, _frame

START_YAW = math.radians(35.0)


def test_parameter_values_map_to_a_mode_or_a_refusal():
    assert mode_from_param(MAV_AUTOPILOT_ARDUPILOTMEGA, 1) == (YAW_COMPASS, None)
    assert mode_from_param(MAV_AUTOPILOT_ARDUPILOTMEGA, 6) == (YAW_EXTERNAL, None)
    for v in (0, 2, 3, 8):
        mode, reason = mode_from_param(MAV_AUTOPILOT_ARDUPILOTMEGA, v)
        assert mode is None and f"EK3_SRC1_YAW={v}" in reason
    assert mode_from_param(12, 8 | 1)[0] == YAW_EXTERNAL  # PX4 EKF2_EV_CTRL bit 3
    assert mode_from_param(12, 1)[0] == YAW_COMPASS


def test_external_yaw_without_a_start_heading_is_refused_with_a_reason():
    check = YawSourceCheck("auto", start_heading_known=False)
    assert check.step(0.0, MAV_AUTOPILOT_ARDUPILOTMEGA, {}) == "EK3_SRC1_YAW"
    check.step(0.1, MAV_AUTOPILOT_ARDUPILOTMEGA, {"EK3_SRC1_YAW": 6.0})
    assert check.mode is None and "start.yaw_deg" in check.refused
    with pytest.raises(ValueError):
        YawSourceCheck("magnetometer")


def test_no_answer_gives_the_safe_choice_after_the_retries():
    check = YawSourceCheck("auto", start_heading_known=True, retry_s=1.0, max_requests=3)
    asked = [check.step(t, MAV_AUTOPILOT_ARDUPILOTMEGA, {}) for t in np.arange(0.0, 5.0, 0.25)]
    assert sum(a is not None for a in asked) == 3
    assert check.mode == YAW_EXTERNAL and check.basis == "no_answer"
    blind = YawSourceCheck("auto", start_heading_known=False, max_requests=0)
    blind.step(0.0, MAV_AUTOPILOT_ARDUPILOTMEGA, {})
    assert blind.mode == YAW_COMPASS


def test_gyro_heading_integrates_the_rates_and_ignores_the_reported_yaw():
    hist = AttitudeHistory()
    rate = math.radians(20.0)
    hist.add(0.0, 0.0, 0.0, 1.0, (0.0, 0.0, rate), boot_s=0.0)
    hist.use_gyro_heading(START_YAW)
    rng = np.random.default_rng(1)
    for k in range(1, 101):  # 2 s at 50 Hz; the reported yaw is noise
        hist.add(0.02 * k, 0.0, 0.0, float(rng.uniform(-3, 3)), (0.0, 0.0, rate), boot_s=0.02 * k)
    got = hist.at(2.0).yaw_rad
    assert got == pytest.approx(math.remainder(START_YAW + 2.0 * rate, math.tau), abs=1e-9)


class AttitudeLink(RecordingLink):
    """A scripted ArduPilot with a real attitude history: the gyro says the truth, the reported
    yaw is ``reported(t, true_yaw, last_sent_yaw)``."""

    def __init__(self, yaw_param: float, reported):
        super().__init__()
        self.state.autopilot_type = MAV_AUTOPILOT_ARDUPILOTMEGA
        self.hist = AttitudeHistory()
        self.reported = reported
        self.yaw_param = yaw_param
        self.sent_yaws: list[tuple[str, float]] = []
        self.last_sent = 0.0

    def poll(self, now_s):
        super().poll(now_s)
        rate = math.radians(15.0) * math.sin(0.7 * now_s)  # the vehicle turns about
        true_yaw = START_YAW + math.radians(15.0) / 0.7 * (1.0 - math.cos(0.7 * now_s))
        self.hist.add(now_s, 0.01, -0.02, self.reported(now_s, true_yaw, self.last_sent), (0.0, 0.0, rate),
                      boot_s=now_s)

    def request_param(self, name):
        self.state.params[name] = self.yaw_param

    def attitude_at(self, t):
        return self.hist.at(t)

    def use_gyro_heading(self, anchor):
        self.hist.use_gyro_heading(anchor)

    def send_estimate(self, usec, n, e, d, roll, pitch, yaw, cov, **kw):
        self.sent_yaws.append(("estimate", round(yaw, 12)))
        self.last_sent = yaw
        super().send_estimate()

    def send_setpoint(self, sp, t):
        self.sent_yaws.append(("setpoint", round(sp.yaw_rad, 12)))
        super().send_setpoint(sp, t)


def _fly(yaw_param: float, reported) -> AttitudeLink:
    mission = Mission(name="m", altitude_m=50.0, waypoints=(Waypoint("a", 300.0, 0.0),),
                      origin=Origin(56.0, 84.0, 100.0), start_yaw_rad=START_YAW, start_yaw_known=True)
    link = AttitudeLink(yaw_param, reported)
    core = DaemonCore(mission, Nav(), link, CoreSettings(setpoint_rate_hz=20.0, takeoff_alt_m=50.0))
    link.state.alt_m = 0.0
    for k in range(60):  # 3 s on the ground: static estimates
        core.tick(0.05 * k)
    assert core.phase == PHASE_READY and core.yaw_source.decided
    link.state.custom_mode = int(CopterMode.GUIDED)
    link.state.armed = True
    link.state.alt_m = 50.0
    for k in range(60, 160):  # 5 s of mission: frames, estimates, setpoints
        t = 0.05 * k
        core.tick(t)
        fr = _frame(k)
        fr = type(fr)(fr.image, t, k)
        core.publish(fr, core.process_frame(fr), t)
    assert core.phase == PHASE_MISSION
    return link


def honest(t, true_yaw, sent):
    return math.remainder(true_yaw, math.tau)


def garbage(t, true_yaw, sent):
    # offset, wander, and the echo of what we sent (the EK3_SRC1_YAW=6 loop)
    return math.remainder(true_yaw + math.radians(40.0) + 0.2 * math.sin(0.31 * t) + 0.5 * sent, math.tau)


def test_under_external_yaw_nothing_sent_depends_on_the_autopilots_yaw():
    a = _fly(6.0, honest)
    b = _fly(6.0, garbage)
    assert len(a.sent_yaws) > 100 and {k for k, _ in a.sent_yaws} == {"estimate", "setpoint"}
    assert a.sent_yaws == b.sent_yaws
    # and the heading sent is the true one (the gyro carried the start heading), within the
    # integration error of 50 Hz trapezoids
    true_end = START_YAW + math.radians(15.0) / 0.7 * (1.0 - math.cos(0.7 * 0.05 * 159))
    est = [y for k, y in a.sent_yaws if k == "estimate"]
    assert abs(math.remainder(est[-1] - true_end, math.tau)) < math.radians(0.5)


def test_with_the_compass_the_autopilots_yaw_is_used_so_the_check_above_can_fail():
    a = _fly(1.0, honest)
    b = _fly(1.0, garbage)
    assert a.sent_yaws != b.sent_yaws
