"""DaemonCore and the camera's latency: the navigator is given exposure times, waits (bounded) for
a measured latency, and never gets a frame that goes back in time."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

from streetnavd.core.geometry import CameraModel
from streetnavd.onboard.attitude_history import AttitudeSample, euler_rates
from streetnavd.onboard.camera.sources import Frame
from tests.unit.test_safety_core import H, Nav, RecordingLink, W, _flying


class TimedNav(Nav):
    camera = CameraModel.default(W, H)

    def __init__(self):
        super().__init__()
        self.times = []

    def step(self, image, roll, pitch, yaw, alt, t):
        self.times.append(t)
        return super().step(image, roll, pitch, yaw, alt, t)


class LevelLink(RecordingLink):
    """A vehicle that does not vibrate: the latency cannot be measured."""

    def attitudes_at(self, t, smooth=0):
        return np.zeros((len(t), 3))


def _core(**settings):
    return _flying(TimedNav(), LevelLink(), **settings)


def _frames(core, n, start=1):
    rng = np.random.default_rng(0)
    for k in range(start, start + n):
        core.tick(0.05 * k)
        fr = Frame(rng.integers(40, 200, (H, W), dtype=np.uint8), 0.05 * k, k)
        core.publish(fr, core.process_frame(fr), 0.05 * k)


def test_without_a_measured_latency_the_navigator_waits_then_starts_on_the_configured_one():
    core, _ = _core(camera_latency_s=0.08, camera_latency_wait_s=3.0)
    _frames(core, 100)  # 5 s of frames that give no latency
    nav = core.navigator
    assert core.camera_timing is not None and not core.camera_timing.trusted
    waited = core.counters.frames_waiting_for_camera_timing
    assert waited == 60  # 3 s at 20 Hz
    assert len(nav.times) == 100 - waited
    # The navigator's times are the exposures: the stamps less the configured 80 ms.
    assert np.allclose(nav.times, 0.05 * np.arange(waited + 1, 101) - 0.08)


def test_with_estimation_off_the_configured_latency_is_used_at_once():
    core, _ = _core(camera_latency_s=0.05, estimate_camera_latency=False)
    _frames(core, 20)
    assert not core.latency_from_images  # the measurement only checks it
    assert core.counters.frames_waiting_for_camera_timing == 0
    assert np.allclose(core.navigator.times, 0.05 * np.arange(1, 21) - 0.05)


def test_a_fixed_latency_the_images_contradict_is_warned_about_and_kept():
    core, _ = _core(camera_latency_s=0.07, estimate_camera_latency=False)
    _frames(core, 10)
    assert core.latency_mismatch is None
    core.camera_timing._trusted_s = 0.02  # what the images say (the measurement's own tests: test_time_offset)
    _frames(core, 10, start=11)
    assert core.latency_mismatch == {"configured_ms": 70.0, "measured_ms": 20.0}
    assert np.allclose(core.navigator.times[-5:], 0.05 * np.arange(16, 21) - 0.07)  # fixed means fixed
    ok, _ = _core(camera_latency_s=0.03, estimate_camera_latency=False)
    _frames(ok, 5)
    ok.camera_timing._trusted_s = 0.04  # within 15 ms: no word
    _frames(ok, 5, start=6)
    assert ok.latency_mismatch is None


def test_a_frame_that_would_go_back_in_time_is_skipped():
    core, _ = _core(camera_latency_s=0.0, camera_latency_wait_s=0.0)
    _frames(core, 10)
    core.camera_timing._trusted_s = 0.12  # the latency measured only now, 120 ms: a jump of 2.4 frames
    _frames(core, 10, start=11)
    times = core.navigator.times
    assert core.counters.frames_out_of_order == 2  # 0.55 - 0.12 and 0.60 - 0.12 are before 0.50
    assert all(b > a for a, b in itertools.pairwise(times))
    assert times[10] == 0.05 * 13 - 0.12


class RatesNav(Nav):
    """Keeps the body rates each step was given (``camera.readout_s`` says whether it wants them)."""

    def __init__(self, readout_s: float):
        super().__init__()
        self.camera = dataclasses.replace(CameraModel.default(W, H), readout_s=readout_s)
        self.rates = []

    def step(self, image, roll, pitch, yaw, alt, t, fly=True, **kw):
        self.rates.append(kw.get("body_rates_rad_s", "not given"))
        return super().step(image, roll, pitch, yaw, alt, t, fly)


class TurningLink(LevelLink):
    """Rolled 10 deg and pitched 5, the attitude history's Euler rates (what AttitudeHistory keeps)."""

    ROLL, PITCH = math.radians(10.0), math.radians(5.0)
    P, Q, R = 0.3, -0.2, 0.1  # the gyros, rad/s

    def attitude_at(self, t):
        rates = euler_rates(self.ROLL, self.PITCH, self.P, self.Q, self.R)
        return AttitudeSample(t, self.ROLL, self.PITCH, 0.7, *rates)


def test_with_a_rolling_shutter_the_navigator_gets_the_gyro_rates_at_the_exposure():
    core, _ = _flying(RatesNav(0.02), TurningLink(), camera_latency_s=0.05, estimate_camera_latency=False)
    _frames(core, 5)
    assert len(core.navigator.rates) == 5
    for got in core.navigator.rates:
        assert np.allclose(got, (TurningLink.P, TurningLink.Q, TurningLink.R), atol=1e-12)
    # A global shutter: no rates, the navigator's call as before.
    core, _ = _flying(RatesNav(0.0), TurningLink(), camera_latency_s=0.05, estimate_camera_latency=False)
    _frames(core, 5)
    assert core.navigator.rates == ["not given"] * 5
