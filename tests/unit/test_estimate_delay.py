"""The check of the autopilot's external-navigation delay parameter against our lateness."""

from __future__ import annotations

from streetnavd.onboard.estimate_delay import EstimateDelayCheck


def test_an_unknown_autopilot_is_not_asked():
    check = EstimateDelayCheck()
    assert check.step(0.0, None, {}, 0.1, 5.0) == (None, None)
    assert check.step(0.0, 8, {}, 0.1, 5.0) == (None, None)  # MAV_AUTOPILOT_INVALID: a GCS or companion


def test_ardupilot_is_asked_for_viso_delay_ms_a_few_times_then_told_once():
    check = EstimateDelayCheck()
    asked = [check.step(t * 0.5, 3, {}, 0.1, 8.0)[0] for t in range(40)]  # 20 s without an answer
    assert asked.count("VISO_DELAY_MS") == 5 and asked[0] == "VISO_DELAY_MS" and asked[1] is None
    assert check.step(21.0, 3, {"VISO_DELAY_MS": 10.0}, 0.1, 8.0) == (
        None, {"param": "VISO_DELAY_MS", "value_ms": 10.0, "recommended_ms": 108})
    assert check.step(21.5, 3, {"VISO_DELAY_MS": 10.0}, 0.1, 8.0) == (None, None)  # once
    assert check.report() == {"param": "VISO_DELAY_MS", "value_ms": 10.0, "recommended_ms": 108,
                              "processing_ms": 8.0, "mismatch": True}


def test_a_delay_within_the_tolerance_is_fine_and_px4_has_its_own_name():
    check = EstimateDelayCheck()
    assert check.step(0.0, 12, {}, 0.05, 10.0)[0] == "EKF2_EV_DELAY"
    assert check.step(1.0, 12, {"EKF2_EV_DELAY": 70.0}, 0.05, 10.0) == (None, None)  # 60 recommended, 10 off
    assert check.report()["mismatch"] is False
