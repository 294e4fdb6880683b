"""The tilt-coupled error floor (streetnavd.onboard.tilt_coupling) and the daemon sending it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.onboard.tilt_coupling import TiltCouplingConfig, tilt_coupled_floor_m


def test_the_floor_is_the_shared_tilt_error_weighed_as_one_sample_per_correlation_time():
    # 100 m x tan(0.5 deg) = 0.873 m, shared by 10 s x 20 Hz = 200 samples: sqrt(200) x 0.873 m.
    assert tilt_coupled_floor_m(100.0, 20.0) == pytest.approx(100.0 * math.tan(math.radians(0.5)) * math.sqrt(200.0))
    assert tilt_coupled_floor_m(100.0, 20.0) == pytest.approx(12.34, abs=0.01)
    # Proportional to the height (the loop's gain), to the square root of the rate.
    assert tilt_coupled_floor_m(30.0, 20.0) == pytest.approx(0.3 * tilt_coupled_floor_m(100.0, 20.0))
    assert tilt_coupled_floor_m(100.0, 5.0) == pytest.approx(0.5 * tilt_coupled_floor_m(100.0, 20.0))
    # Never less than one sample's share (a rate below 1 / tau), nothing on the ground or when off.
    assert tilt_coupled_floor_m(100.0, 0.01) == pytest.approx(100.0 * math.tan(math.radians(0.5)))
    assert tilt_coupled_floor_m(0.0, 20.0) == 0.0
    assert tilt_coupled_floor_m(-3.0, 20.0) == 0.0
    assert tilt_coupled_floor_m(100.0, 20.0, TiltCouplingConfig(tilt_error_correlation_s=0.0)) == 0.0


def test_a_monte_carlo_of_shared_errors_gives_the_variance_the_floor_claims():
    """The floor's premise: the mean of n = tau * f samples sharing one error of sd s (plus independent
    noise) has the sd s, which a filter fusing them as independent gets only if each claims s * sqrt(n)."""
    rng = np.random.default_rng(0)
    s, n = 0.87, 200
    shared = rng.normal(0.0, s, 4000)
    samples = shared[:, None] + rng.normal(0.0, 0.3, (4000, n))
    sd_of_mean = samples.mean(axis=1).std()
    claimed = tilt_coupled_floor_m(100.0, 20.0) / math.sqrt(n)  # what n independent samples with the floor give
    assert sd_of_mean == pytest.approx(claimed, rel=0.05)


def test_the_daemon_sends_the_floor_at_the_rate_its_estimates_go_out():
    """DaemonCore._tilt_floor_m (VehicleLink.send_estimate sends the larger of it and the configured 4 m):
    the tilt-coupled floor at height, at the smoothed rate (a frame 3 ms after the last does not make it
    300 Hz); low, below the 4 m."""
    from types import SimpleNamespace

    from streetnavd.core.mission import Mission, Origin, Waypoint
    from streetnavd.onboard.daemon import CoreSettings, DaemonCore

    mission = Mission(name="m", altitude_m=100.0, waypoints=(Waypoint("a", 10.0, 0.0),),
                      origin=Origin(56.0, 84.0, 100.0))
    core = DaemonCore(mission, SimpleNamespace(complete=False), SimpleNamespace(), CoreSettings())
    at_100 = SimpleNamespace(height_above_ground_m=100.0, down_m=-100.0)
    t, floors = 0.0, []
    for k in range(200):
        t += 0.003 if k == 120 else 0.05
        floors.append(core._tilt_floor_m(at_100, t))
    assert floors[-1] == pytest.approx(tilt_coupled_floor_m(100.0, 20.0), rel=0.02)
    assert max(floors[100:]) < 1.1 * tilt_coupled_floor_m(100.0, 20.0)
    low = SimpleNamespace(height_above_ground_m=math.nan, down_m=-20.0)  # no scale measured: the baro height
    # 20 m x 0.873 % x sqrt(200) = 2.5 m: the configured 4 m floor is what goes out there.
    assert core._tilt_floor_m(low, t + 0.05) == pytest.approx(2.47, abs=0.02)
