"""The SIM_STATE camera measures how old its truth is (streetnavd.camera.truth_delay)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.camera.truth_delay import TruthDelayEstimator


def _attitude(t):
    """Manoeuvres like a copter's accelerations (tilts of up to ~25 deg held for seconds, rising in
    one or two: ArduCopter SITL's velocity steps), no vibration."""
    roll = 0.25 * math.tanh(2.0 * math.sin(0.9 * t)) * (0.6 + 0.4 * math.sin(0.13 * t))
    pitch = -0.2 * math.tanh(2.0 * math.sin(0.63 * t + 1.0))
    return roll, pitch


def _feed(delay_s, duration_s, moving=True, ahrs_bias_rad=0.005, seed=0):
    rng = np.random.default_rng(seed)
    est = TruthDelayEstimator()
    boot0 = 1000.0  # the receive clock is not the boot clock
    for k in range(int(duration_s * 50)):
        t = k * 0.02
        roll, pitch = _attitude(t) if moving else (0.001 * rng.normal(), 0.001 * rng.normal())
        recv = boot0 + t + 0.002 + rng.uniform(0.0, 0.004)  # link jitter
        # ATTITUDE: the AHRS's estimate, stamped with its boot time
        est.observe_attitude(recv, t, roll + ahrs_bias_rad + 0.0005 * rng.normal(), pitch - ahrs_bias_rad)
        # SIM_STATE sent in the same burst, with the truth of delay_s ago
        tr, tp = _attitude(t - delay_s) if moving else (0.0, 0.0)
        est.observe_truth(recv + rng.uniform(0.0, 0.002), tr, tp)
    return est


@pytest.mark.parametrize("delay_s", [0.01, 0.058, 0.12])
def test_the_age_of_the_truth_is_found_within_1_ms(delay_s):
    est = _feed(delay_s, 60.0)
    assert est.trusted
    assert est.delay_s == pytest.approx(delay_s + 0.003, abs=0.001)  # + the mean link delay beyond the fastest


def test_a_hover_is_not_enough_to_trust_it():
    est = _feed(0.058, 60.0, moving=False)
    assert not est.trusted
