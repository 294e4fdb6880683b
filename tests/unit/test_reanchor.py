"""Re-anchoring on a large landmark correction (streetnavd.onboard.reanchor, the estimator's side)."""

from __future__ import annotations

import numpy as np
import pytest

from streetnavd.core.estimator import EstimatorConfig, PositionEstimator
from streetnavd.mavlink.constants import MAV_AUTOPILOT_ARDUPILOTMEGA
from streetnavd.onboard.reanchor import ReanchorCheck
from streetnavd.onboard.yaw_source import MAV_AUTOPILOT_PX4


@pytest.mark.parametrize(("value", "enabled"), [(1.0, True), (3.0, False), (0.0, False), (2.0, False)])
def test_only_the_mavlink_backend_re_anchors(value, enabled):
    rc = ReanchorCheck()
    assert rc.step(0.0, MAV_AUTOPILOT_ARDUPILOTMEGA, {}) == "VISO_TYPE"  # asked first
    assert not rc.decided
    assert rc.step(0.1, MAV_AUTOPILOT_ARDUPILOTMEGA, {"VISO_TYPE": value}) is None
    assert rc.enabled is enabled and rc.basis == "param" and rc.param_value == value


def test_no_answer_px4_or_off_blend_as_before():
    rc = ReanchorCheck(max_requests=2)
    asked = [rc.step(t, MAV_AUTOPILOT_ARDUPILOTMEGA, {}) for t in (0.0, 0.5, 1.0, 2.0, 3.0)]
    assert asked == ["VISO_TYPE", None, "VISO_TYPE", None, None]  # once a second, twice
    assert rc.enabled is False and rc.basis == "no_answer"
    px4 = ReanchorCheck()
    assert px4.step(0.0, MAV_AUTOPILOT_PX4, {"VISO_TYPE": 1.0}) is None and px4.enabled is False
    assert px4.basis == "not_ardupilot"
    off = ReanchorCheck(wanted=False)
    assert off.enabled is False and off.basis == "config_off"
    assert off.step(0.0, MAV_AUTOPILOT_ARDUPILOTMEGA, {}) is None
    assert ReanchorCheck().step(0.0, None, {}) is None  # no heartbeat yet: nothing decided


def _fixed(enabled: bool, jump_m: float = 0.5) -> tuple[PositionEstimator, np.ndarray]:
    est = PositionEstimator(0.0, 0.0, EstimatorConfig(initial_sigma_m=3.0, reanchor_jump_m=jump_m))
    est.reanchor_enabled = enabled
    est.update_fix(2.0, -1.0, np.eye(2) * 0.25)
    return est, est.reported_ne()


def test_a_large_correction_goes_out_whole_once_enabled():
    est, reported = _fixed(True)
    assert est.reanchors == 1
    assert np.allclose(reported, est.position_ne)  # the state itself: nothing left to blend
    assert np.hypot(*est.position_ne) > 1.5  # the fix moved it
    blended, reported_b = _fixed(False)
    assert blended.reanchors == 0
    assert np.allclose(reported_b, [0.0, 0.0])  # blended: the reported estimate has not moved yet
    assert np.allclose(blended.position_ne, est.position_ne)  # the filter itself is the same


def test_a_small_correction_is_blended():
    est, reported = _fixed(True, jump_m=5.0)
    assert est.reanchors == 0 and np.allclose(reported, [0.0, 0.0])


class _ParamLink:
    """A scripted ArduPilot link that answers VISO_TYPE with ``viso_type`` (None: never)."""

    def __init__(self, viso_type):
        from tests.unit.test_daemon_core import ScriptedLink

        self._inner = ScriptedLink()
        self.state = self._inner.state
        self.state.autopilot_type = MAV_AUTOPILOT_ARDUPILOTMEGA
        self.viso_type = viso_type
        self.asked: list[str] = []
        self.reset_counter = 0

    def request_param(self, name):
        self.asked.append(name)
        if name == "VISO_TYPE" and self.viso_type is not None:
            self.state.params[name] = float(self.viso_type)

    def __getattr__(self, name):
        return getattr(self._inner, name)


@pytest.mark.parametrize(("viso_type", "enabled", "warned"), [(1, True, False), (3, False, True), (None, False, False)])
def test_the_daemon_asks_and_enables_the_estimator_only_under_viso_type_1(viso_type, enabled, warned):
    from types import SimpleNamespace

    from structlog.testing import capture_logs

    from streetnavd.core.mission import Mission, Origin, Waypoint
    from streetnavd.onboard.daemon import CoreSettings, DaemonCore

    est = SimpleNamespace(reanchor_enabled=False)
    nav = SimpleNamespace(complete=False, estimator=est,
                          config=SimpleNamespace(estimator=EstimatorConfig(reanchor_jump_m=0.5)))
    mission = Mission(name="m", altitude_m=100.0, waypoints=(Waypoint("a", 10.0, 0.0),),
                      origin=Origin(56.0, 84.0, 100.0))
    link = _ParamLink(viso_type)
    link.state.alt_m = 0.0
    core = DaemonCore(mission, nav, link, CoreSettings(setpoint_rate_hz=10.0))
    with capture_logs() as logs:
        for k in range(140):  # 7 s: the retries run out without an answer
            core.tick(0.05 * k)
    assert "VISO_TYPE" in link.asked and core.reanchor.decided
    assert est.reanchor_enabled is enabled and core.reanchor.enabled is enabled
    assert any(e["event"] == "reanchor_unavailable" for e in logs) is warned


def test_a_re_anchored_estimate_goes_out_with_the_counter_raised():
    from streetnavd.core.guidance import Setpoint
    from streetnavd.core.navigator import NavResult
    from streetnavd.onboard.camera.sources import Frame
    from tests.unit.test_safety_core import _flying

    core, link = _flying()
    link.reset_counter = 0

    def res(reanchors):
        return NavResult(t_s=1.0, mode="landmark", waypoint_index=0, north_m=0.0, east_m=0.0, down_m=-50.0,
                         yaw_rad=0.0, cov_ne_m2=np.eye(2), reported_north_m=0.0, reported_east_m=0.0,
                         setpoint=Setpoint(0.0, 0.0, 0.0, 0.0), fix_applied=True, mission_complete=False,
                         vo_ok=True, vo_reason=None, fix_reason=None, reanchors=reanchors)

    frame = Frame(np.zeros((8, 8), np.uint8), 1.0, 1)
    counts = []
    for n, reanchors in enumerate((0, 0, 1, 1, 3)):
        core.publish(frame, res(reanchors), 1.0 + 0.05 * n)
        counts.append(link.reset_counter)
    assert counts == [0, 0, 1, 1, 2]  # raised once per change, on the estimate that carries the jump
