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
