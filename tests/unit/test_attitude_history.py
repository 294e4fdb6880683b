"""Attitude stamping for frames: boot-clock mapping, interpolation, extrapolation with rates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.onboard.attitude_history import AttitudeHistory, BootClockMap, euler_rates


def _wobble(t: float) -> tuple[float, float, float]:
    """A 7 deg, 1.9 Hz roll wobble, a pitch ramp and a yaw turn (rad)."""
    return (math.radians(7.0) * math.sin(2 * math.pi * 1.9 * t), math.radians(3.0) + 0.05 * t, 0.4 * t)


def _wobble_rates(t: float) -> tuple[float, float, float]:
    return (math.radians(7.0) * 2 * math.pi * 1.9 * math.cos(2 * math.pi * 1.9 * t), 0.05, 0.4)


def _body_rates(t: float) -> tuple[float, float, float]:
    """Euler rates -> body rates (inverse of euler_rates) for the wobble."""
    r, p, _ = _wobble(t)
    dr, dp, dy = _wobble_rates(t)
    return (dr - math.sin(p) * dy, math.cos(r) * dp + math.sin(r) * math.cos(p) * dy,
            -math.sin(r) * dp + math.cos(r) * math.cos(p) * dy)


def test_euler_rates_invert_the_body_rates():
    for t in np.linspace(0.0, 2.0, 17):
        r, p, _ = _wobble(t)
        got = euler_rates(r, p, *_body_rates(t))
        assert got == pytest.approx(_wobble_rates(t), abs=1e-9)


def test_boot_clock_map_takes_the_least_delayed_message():
    rng = np.random.default_rng(3)
    m = BootClockMap()
    offset = 1234.5
    for k in range(200):
        boot = 10.0 + 0.02 * k
        m.observe(boot + offset + 0.002 + rng.exponential(0.015), boot)  # link + poll delay >= 2 ms
    assert m.to_local(20.0) - (20.0 + offset) == pytest.approx(0.002, abs=0.001)


def test_boot_clock_map_restarts_after_a_reboot():
    m = BootClockMap()
    for k in range(50):
        m.observe(100.0 + 0.02 * k, 50.0 + 0.02 * k)  # offset 50
    for k in range(5):
        m.observe(102.0 + 0.02 * k, 0.5 + 0.02 * k)  # rebooted: boot time 0.5 at local 102
    assert m.to_local(0.5) == pytest.approx(102.0)


def test_frames_between_and_after_samples_get_the_attitude_of_their_instant():
    """50 Hz ATTITUDE received 0.5-20 ms late, frames at arbitrary instants: error ~0.1 deg, not ~1 deg."""
    rng = np.random.default_rng(7)
    hist = AttitudeHistory()
    errs_new, errs_naive = [], []
    latest = None
    for k in range(300):
        boot = 0.02 * k
        recv = 500.0 + boot + 0.0005 + rng.uniform(0.0, 0.02)  # 0.5 ms transport + polling
        hist.add(recv, *_wobble(boot), _body_rates(boot), boot_s=boot)
        latest = _wobble(boot)
        if k > 50:
            t_frame = boot + rng.uniform(0.0, 0.02)  # exposed after the newest sample (local = boot + 500)
            got = hist.at(500.0 + t_frame)
            want = _wobble(t_frame)
            errs_new.append(max(abs(math.remainder(g - w, 2 * math.pi))
                                for g, w in zip((got.roll_rad, got.pitch_rad, got.yaw_rad), want, strict=True)))
            errs_naive.append(max(abs(g - w) for g, w in zip(latest, want, strict=True)))
    # The newest sample as it is: off by up to rate x 20 ms (83 deg/s peak roll rate: 1.7 deg).
    assert math.degrees(np.percentile(errs_naive, 90)) > 0.5
    # What is left: the 0.5 ms transport delay and the angular acceleration over <= 20 ms of
    # extrapolation (994 deg/s^2 peak: 0.2 deg at 20 ms).
    assert math.degrees(np.percentile(errs_new, 90)) < 0.15
    assert np.percentile(errs_new, 90) < 0.2 * np.percentile(errs_naive, 90)


def test_interpolates_inside_the_history_and_keeps_it_monotonic():
    hist = AttitudeHistory()
    hist.add(10.0, 0.0, 0.0, math.pi - 0.01, boot_s=1.0)
    hist.add(10.1, 0.2, 0.0, -math.pi + 0.01, boot_s=1.1)  # yaw wraps through +-pi
    hist.add(10.05, 9.0, 9.0, 9.0, boot_s=1.05)  # reordered datagram: ignored
    mid = hist.at(10.05)
    assert mid.roll_rad == pytest.approx(0.1)
    assert abs(abs(mid.yaw_rad) - math.pi) < 1e-9
    assert len(hist) == 2


def test_extrapolation_is_bounded():
    hist = AttitudeHistory(max_extrapolation_s=0.1)
    hist.add(0.0, 0.0, 0.0, 0.0, (1.0, 0.0, 0.0))
    assert hist.at(5.0).roll_rad == pytest.approx(0.1)  # 0.1 s at 1 rad/s, not 5 s
    assert hist.at(-1.0).roll_rad == 0.0
    assert AttitudeHistory().at(0.0) is None


def test_boot_clock_map_offset_is_the_window_minimum():
    """The sliding minimum is min() of the last ``window`` offsets, through a reboot and NaNs."""
    rng = np.random.default_rng(3)
    for window in (1, 3, 250):
        clock, kept = BootClockMap(window), []
        boot = 0.0
        for i in range(1500):
            boot = boot - 5.0 if i == 700 else boot + 0.02
            if i == 700:
                kept = []
            offset = float("nan") if i % 97 == 5 else float(rng.choice([3.0, 3.001, 3.0005]) + rng.random() * 1e-3)
            recv = boot + offset
            clock.observe(recv, boot)
            kept = [*kept, recv - boot][-window:]
            expected = boot + min(kept)
            got = clock.to_local(boot)
            assert got == expected or (math.isnan(got) and math.isnan(expected))
