"""Sensor error models (streetnavd.sim.sensors): sizes, time scales and seeding of the errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.sim.sensors import (
    AhrsErrorConfig,
    AhrsModel,
    BaroErrorConfig,
    BaroModel,
    GaussMarkov,
    GpsErrorConfig,
    GpsModel,
)

DT = 0.01


def test_gauss_markov_has_its_std_and_correlation_time():
    gm = GaussMarkov(2.0, 5.0, np.random.default_rng(0))
    dt = 0.05
    xs = np.array([gm.step(dt)[0] for _ in range(60_000)])  # 3000 s = 600 correlation times
    assert xs.std() == pytest.approx(2.0, rel=0.1)
    lag = round(5.0 / dt)
    rho = np.corrcoef(xs[:-lag], xs[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.08)


def _ahrs_errors(config: AhrsErrorConfig, seed: int, seconds: float) -> np.ndarray:
    ahrs = AhrsModel(config, np.random.default_rng(seed))
    out = []
    for _ in range(round(seconds / DT)):
        ahrs.step(DT)
        out.append(ahrs.error_rad())
    return np.array(out)


def test_ahrs_roll_pitch_errors_are_a_few_tenths_of_a_degree_and_mostly_slow():
    errs = np.degrees(_ahrs_errors(AhrsErrorConfig(), seed=1, seconds=600.0))
    for axis in (0, 1):
        assert 0.1 < errs[:, axis].std() < 0.6
        assert np.abs(errs[:, axis]).max() < 2.0
        # White noise is small next to the slow part: step-to-step changes are tiny.
        assert np.diff(errs[:, axis]).std() < 0.15 * errs[:, axis].std() + 0.1


def test_ahrs_heading_is_off_by_a_seeded_offset_of_degrees():
    offsets = [AhrsModel(AhrsErrorConfig(), np.random.default_rng(s)).yaw_offset_rad for s in range(200)]
    assert np.degrees(np.std(offsets)) == pytest.approx(4.0, rel=0.2)
    a = _ahrs_errors(AhrsErrorConfig(), seed=3, seconds=5.0)
    b = _ahrs_errors(AhrsErrorConfig(), seed=3, seconds=5.0)
    np.testing.assert_array_equal(a, b)
    fixed = AhrsModel(AhrsErrorConfig(yaw_offset_rad=math.radians(5.0), yaw_wander_std_rad=0.0,
                                      yaw_noise_std_rad=0.0, yaw_field_std_rad=0.0), np.random.default_rng(0))
    assert fixed.measure(0.0, 0.0, math.radians(178.0))[2] == pytest.approx(math.radians(-177.0))


def test_perfect_ahrs_has_no_error():
    errs = _ahrs_errors(AhrsErrorConfig.perfect(), seed=0, seconds=10.0)
    assert not errs.any()


def test_baro_starts_calibrated_then_drifts():
    drifts = []
    for seed in range(40):
        baro = BaroModel(BaroErrorConfig(), np.random.default_rng(seed))
        e0 = baro.error_m()
        assert abs(e0) < 0.5  # zeroed on the ground at boot (residual offset only)
        for _ in range(round(300.0 / 0.5)):
            baro.step(0.5)
        drifts.append(baro.error_m() - e0)
    # 5 minutes at a drift of 0.3 m/min (1 sigma), plus wander: metres, not centimetres.
    assert np.std(drifts) == pytest.approx(1.6, rel=0.4)


def test_baro_noise_and_recalibration():
    baro = BaroModel(BaroErrorConfig(offset_std_m=0.0, drift_std_m_per_min=0.0, wander_std_m=0.0),
                     np.random.default_rng(0))
    samples = []
    for _ in range(5000):
        baro.step(DT)
        samples.append(baro.measure(100.0))
    assert np.mean(samples) == pytest.approx(100.0, abs=0.01)
    assert np.std(samples) == pytest.approx(0.1, rel=0.1)
    drifting = BaroModel(BaroErrorConfig(noise_std_m=0.0), np.random.default_rng(1))
    for _ in range(6000):
        drifting.step(DT)
    drifting.recalibrate()
    assert abs(drifting.error_m()) < 1e-9


def test_gps_error_is_about_a_metre():
    gps = GpsModel(GpsErrorConfig(), np.random.default_rng(0))
    errs = []
    for _ in range(60_000):
        gps.step(0.1)
        errs.append(gps.error_ned_m())
    errs = np.array(errs)
    assert errs[:, 0].std() == pytest.approx(0.8, rel=0.3)
    assert errs[:, 2].std() == pytest.approx(1.5, rel=0.3)


def test_magnetic_heading_field_is_smooth_zero_mean_and_position_dependent():
    import math

    import numpy as np

    from streetnavd.sim.sensors import AhrsErrorConfig, AhrsModel, MagneticHeadingField

    stds, near, far = [], [], []
    for seed in range(30):
        f = MagneticHeadingField(math.radians(2.5), 60.0, np.random.default_rng(seed))
        grid = np.array([f.at(n, e) for n in range(-300, 300, 15) for e in range(-300, 300, 15)])
        stds.append(grid.std())
        near.append(abs(f.at(10.0, 20.0) - f.at(10.0, 25.0)))
        far.append(abs(f.at(10.0, 20.0) - f.at(10.0, 320.0)))
    assert math.degrees(float(np.mean(stds))) == pytest.approx(2.5, rel=0.3)
    assert np.mean(near) < 0.2 * np.mean(far)  # metres apart: nearly the same; streets apart: not
    ahrs = AhrsModel(AhrsErrorConfig(), np.random.default_rng(1))
    ahrs.step(0.02)
    here, there = ahrs.measure(0.0, 0.0, 1.0, 0.0, 0.0)[2], ahrs.measure(0.0, 0.0, 1.0, 0.0, 150.0)[2]
    assert here != there
    assert AhrsModel(AhrsErrorConfig.perfect(), np.random.default_rng(1)).measure(0.0, 0.0, 1.0, 50.0, 50.0)[2] == 1.0


def test_the_in_flight_compass_bias_appears_only_off_the_ground():
    """sim --compass-bias-deg: aligned on the ground, off by the bias once airborne (ramped in)."""
    import math

    import numpy as np

    from streetnavd.sim.sensors import AhrsErrorConfig, AhrsModel

    cfg = AhrsErrorConfig(flight_bias_rad=math.radians(8.0))
    plain = AhrsModel(AhrsErrorConfig(), np.random.default_rng(3))
    biased = AhrsModel(cfg, np.random.default_rng(3))
    for h, share in ((0.0, 0.0), (5.0, 0.5), (50.0, 1.0)):
        d = biased.error_rad(10.0, 20.0, h)[2] - plain.error_rad(10.0, 20.0, h)[2]
        assert math.degrees(d) == pytest.approx(8.0 * share, abs=1e-9)
