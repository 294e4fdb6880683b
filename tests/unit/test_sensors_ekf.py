"""The fake autopilot's EKF (streetnavd.sim.autopilot_ekf) on synthetic inputs: sources, validity, height.

The filter's own behaviour (delay, gate, heading) is in test_autopilot_ekf.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from streetnavd.mavlink.constants import EkfFlags
from streetnavd.sim.autopilot_ekf import EkfConfig, FakeEkf, GeoOrigin
from streetnavd.sim.autopilot_params import EK3_SRC_BARO, EK3_SRC_COMPASS, EK3_SRC_EXTNAV, EK3_SRC_GPS

ORIGIN = GeoOrigin(56.469, 84.948, 120.0)
EXACT = EkfConfig(velocity_error_std_m_s=0.0, dead_reckoning_walk_m_s_per_sqrt_s=0.0, accel_bias_std_m_s2=0.0,
                  gyro_noise_rad_s_per_sqrt_hz=0.0, gyro_bias_std_rad_s=0.0)
DT = 0.005
#: How long the filters below sit still with a steady position before the test: ArduCopter SITL's EKF3 learns
#: its x/y gyro bias from 2.6 to 0.06 deg/s in the first 15 s of external navigation on the ground (flight f1's
#: XKV1; it arms after 18 s of it), the fake's in 14 s; a filter 2 s old still explains a step as tilt.
ALIGN_S = 20.0


def _fly(ekf: FakeEkf, t0_s: float, t1_s: float, meas=None, reset_counter: int = 0, viso_type: int = 3,
         accel=(0.0, 0.0, 0.0)) -> float:
    """Predict at 200 Hz from t0 to t1 (constant acceleration), an external position every 50 ms."""
    t = t0_s
    k = 0
    while t < t1_s - 1e-9:
        t += DT
        k += 1
        ekf.predict(DT, (0.0, 0.0, 0.0), t, 0.0, accel_ned_m_s2=accel)
        if meas is not None and k % 10 == 0:
            ekf.fuse_external(t, meas, reset_counter, viso_type)
    return t


def _snap(ekf: FakeEkf, t_s: float, baro_alt_m: float = 0.0, posz=EK3_SRC_BARO, posxy=EK3_SRC_EXTNAV):
    return ekf.snapshot(t_s, (0.0, 0.0, 0.0), baro_alt_m, None, 0.1, 0.0, posxy, posz, EK3_SRC_COMPASS)


def test_no_position_before_origin_and_first_estimate():
    ekf = FakeEkf(EXACT, np.random.default_rng(0))
    assert ekf.fuse_external(0.0, (1.0, 2.0, -3.0), 0, 3) == "ignored"
    assert not _snap(ekf, 0.0).horizontal_valid
    assert ekf.set_origin(ORIGIN)
    assert not ekf.set_origin(GeoOrigin(0.0, 0.0, 0.0))  # once only
    assert ekf.origin == ORIGIN
    assert not _snap(ekf, 0.1).horizontal_valid
    assert ekf.fuse_external(0.2, (1.0, 2.0, -3.0), 0, 3) == "init"
    s = _snap(ekf, 0.2)
    assert s.horizontal_valid and (s.north_m, s.east_m) == (1.0, 2.0)
    assert s.flags & EkfFlags.POS_HORIZ_ABS and s.flags & EkfFlags.POS_HORIZ_REL
    assert ekf.fuse_external(0.3, (1.0, 2.0, -3.0), 0, 0) == "ignored"  # VISO_TYPE=0: not used


def test_health_window_and_dead_reckoning_limit():
    ekf = FakeEkf(EXACT, np.random.default_rng(0))
    ekf.set_origin(ORIGIN)
    ekf.fuse_external(10.0, (0.0, 0.0, 0.0), 0, 3)
    assert ekf.ext_nav_healthy(10.299)
    assert not ekf.ext_nav_healthy(10.301)
    assert ekf.horizontal_valid(20.0, EK3_SRC_EXTNAV)
    assert not ekf.horizontal_valid(20.01, EK3_SRC_EXTNAV)
    assert _snap(ekf, 15.0).pos_horiz_variance > _snap(ekf, 10.2).pos_horiz_variance


def test_inertial_propagation_between_estimates():
    """Between estimates the position follows the accelerometer (a perfect IMU here), not the true velocity."""
    ekf = FakeEkf(EXACT, np.random.default_rng(0))
    ekf.set_origin(ORIGIN)
    ekf.fuse_external(0.0, (0.0, 0.0, 0.0), 0, 3)
    _fly(ekf, 0.0, 1.0, accel=(2.0, -1.0, 0.0))
    s = _snap(ekf, 1.0)
    assert (s.north_m, s.east_m) == (pytest.approx(1.0, abs=1e-6), pytest.approx(-0.5, abs=1e-6))
    assert (s.vn_m_s, s.ve_m_s) == (pytest.approx(2.0, abs=1e-6), pytest.approx(-1.0, abs=1e-6))


def test_a_small_step_in_the_input_is_followed_smoothly():
    """0.5 m off: not jumped to (the filter weighs it against the IMU, which says it did not move), reached
    within seconds (after a Kalman filter's overshoot, ~20 % and more through the output predictor)."""
    ekf = FakeEkf(EXACT, np.random.default_rng(0))
    ekf.set_origin(ORIGIN)
    ekf.fuse_external(0.0, (0.0, 0.0, 0.0), 0, 3)
    t = _fly(ekf, 0.0, ALIGN_S, (0.0, 0.0, 0.0))
    t = _fly(ekf, t, t + 0.2, (0.5, 0.0, 0.0))
    assert 0.0 < _snap(ekf, t).north_m < 0.4
    t = _fly(ekf, t, t + 1.8, (0.5, 0.0, 0.0))
    assert _snap(ekf, t).north_m > 0.5
    t = _fly(ekf, t, t + 10.0, (0.5, 0.0, 0.0))
    assert _snap(ekf, t).north_m == pytest.approx(0.5, abs=0.01)
    assert ekf.pos_rejected == 0


def test_reset_counter_absorbed_with_viso_type_3_and_jumps_with_1():
    for viso_type, expect_north in ((3, 5.0), (1, 15.0)):
        ekf = FakeEkf(EXACT, np.random.default_rng(0))
        ekf.set_origin(ORIGIN)
        ekf.fuse_external(0.0, (5.0, 0.0, 0.0), 7, viso_type)
        t = _fly(ekf, 0.0, ALIGN_S, (5.0, 0.0, 0.0), 7, viso_type)
        result = ekf.fuse_external(t, (15.0, 0.0, 0.0), 8, viso_type)  # restart, 10 m off
        assert result == ("reset_absorbed" if viso_type == 3 else "reset_jump")
        # The reset reaches the filter at its fusion horizon (VISO_TYPE 1: the position jumps, unsmoothed).
        t = _fly(ekf, t, t + 0.2, (15.0, 0.0, 0.0), 8, viso_type)
        assert _snap(ekf, t).north_m == pytest.approx(expect_north, abs=1e-3)
        # Later estimates are taken relative to the new anchor: moving 1 m moves the estimate 1 m.
        t = _fly(ekf, t, t + 12.0, (16.0, 0.0, 0.0), 8, viso_type)
        assert _snap(ekf, t).north_m == pytest.approx(expect_north + 1.0, abs=0.02)
        assert ekf.pos_rejected == 0


def test_height_sources():
    ekf = FakeEkf(EXACT, np.random.default_rng(0))
    ekf.set_origin(ORIGIN)
    ekf.fuse_external(0.0, (0.0, 0.0, -30.0), 0, 3)
    for k in range(500):
        ekf.predict(0.01, (0.0, 0.0, 0.0), 0.01 * k, 20.0)
    assert _snap(ekf, 5.0, baro_alt_m=20.0, posz=EK3_SRC_BARO).down_m == pytest.approx(-20.0, abs=0.1)
    assert _snap(ekf, 5.0, baro_alt_m=20.0, posz=EK3_SRC_EXTNAV).down_m == pytest.approx(-30.0)
    # The baro filter smooths noise: +-1 m white noise becomes centimetres.
    rng = np.random.default_rng(1)
    downs = []
    for k in range(3000):
        ekf.predict(0.01, (0.0, 0.0, 0.0), 5.0 + 0.01 * k, 20.0 + float(rng.normal(0, 1.0)))
        downs.append(_snap(ekf, 5.0 + 0.01 * k, posz=EK3_SRC_BARO).down_m)
    assert np.std(downs[500:]) < 0.15


def test_gps_source():
    ekf = FakeEkf(EXACT, np.random.default_rng(0))
    ekf.set_origin(ORIGIN)
    assert not ekf.horizontal_valid(0.0, EK3_SRC_GPS)
    ekf.fuse_gps((3.0, 4.0, 0.0))
    assert ekf.horizontal_valid(0.0, EK3_SRC_GPS)
    assert not ekf.horizontal_valid(0.0, EK3_SRC_EXTNAV)  # GPS does not feed an ext-nav source
    ekf.gps_lost()
    assert not ekf.horizontal_valid(0.1, EK3_SRC_GPS)


def test_velocity_error_is_small_while_aided_and_grows_dead_reckoning():
    ekf = FakeEkf(EkfConfig(), np.random.default_rng(2))
    ekf.set_origin(ORIGIN)
    errs = []
    for k in range(3000):
        t = 0.01 * k
        if k % 5 == 0:
            ekf.fuse_external(t, (0.0, 0.0, 0.0), 0, 3)
        ekf.predict(0.01, (0.0, 0.0, 0.0), t, 0.0)
        errs.append(np.linalg.norm(ekf.velocity_error()[:2]))
    assert np.mean(errs) < 0.1
    for k in range(3000, 9000):
        ekf.predict(0.01, (0.0, 0.0, 0.0), 0.01 * k, 0.0)
    assert np.linalg.norm(ekf.velocity_error()[:2]) > np.mean(errs)


@pytest.mark.parametrize("error_m", [4.0, 12.0])
def test_a_jump_fused_makes_the_filter_lean_and_a_reset_does_not(error_m):
    """Why the daemon re-anchors on a large landmark correction (streetnavd.onboard.reanchor): our
    estimate jumping 2 m while the vehicle sits still is, to an EKF that fuses it, an inertial error
    it explains partly as lean (0.41-0.55 deg measured here: 0.7-1 m on the ground from 100 m, which
    every later estimate, levelled with that attitude, carries). Sent with reset_counter raised
    under VISO_TYPE 1 the position resets to it and the lean stays where it was."""
    leans = {}
    for reset in (False, True):
        ekf = FakeEkf(EXACT, np.random.default_rng(0))
        ekf.set_origin(ORIGIN)
        t, k, lean, counter = 0.0, 0, 0.0, 0
        while t < ALIGN_S + 20.0:
            t += DT
            k += 1
            ekf.predict(DT, (0.0, 0.0, 0.0), t, 0.0)
            if k % 10 == 0:
                jumped = t >= ALIGN_S
                counter = 1 if (jumped and reset) else 0
                ekf.fuse_external(t, (2.0 if jumped else 0.0, 0.0, 0.0), counter, 1, error_m)
            if t >= ALIGN_S:
                lean = max(lean, float(np.hypot(*ekf.lean_rad())))
        leans[reset] = np.degrees(lean)
        if reset:
            assert _snap(ekf, t).north_m == pytest.approx(2.0, abs=1e-3)
    assert leans[False] > 0.3, leans
    assert leans[True] < 0.01, leans
