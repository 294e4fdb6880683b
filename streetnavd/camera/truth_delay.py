"""How old the simulator's truth is when it arrives: the SIM_STATE camera's own delay.

The stand-in camera for a daemon that runs as its own process (``camera.source: sim``) renders
the city from the simulator's truth, SIM_STATE, which carries no timestamp. On real ArduCopter
SITL it reaches the daemon tens of milliseconds after the ATTITUDE sent with it was valid
(../shared/data/sitl/README.md: about 58 ms). Rendered as if it were of its arrival, every frame
is that much late, which no latency measurement can find without vibration (SITL has none), and
under a 30 deg manoeuvre the attitude is then degrees off.

The truth's roll and pitch are compared with the autopilot's ATTITUDE (stamped by its
``time_boot_ms``) at candidate delays: the AHRS attitude is within a fraction of a degree of the
truth, so the delay that makes them agree is the truth's age. Sums of squared differences per
candidate, with forgetting, are kept over the flight; the minimum is refined by a parabola and
trusted once the attitude has moved enough to make it sharp. The AHRS's own slow error (a
wandering bias of tenths of a degree) would pull the minimum by its correlation with the
manoeuvres: each candidate's difference is taken less its own running mean (``highpass_tau_s``).

Pure: the caller passes receive times and message values.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from streetnavd.attitude_history import BootClockMap


@dataclass(frozen=True)
class TruthDelayConfig:
    max_delay_s: float = 0.25
    step_s: float = 0.002
    #: Forgetting per truth message (0.999 at 10-50 Hz: a memory of 20-100 s).
    forgetting: float = 0.999
    #: Accumulated attitude motion (rad, |d roll| + |d pitch| between truth messages) before the
    #: estimate is trusted: a few manoeuvres, not the hover's noise.
    min_motion_rad: float = 1.0
    #: ... and the residual must rise this much (rad^2, summed) 20 ms either side of the minimum.
    min_sharpness_rad2: float = 1e-4
    #: Time constant of the running mean taken out of every candidate's difference (s).
    highpass_tau_s: float = 2.0


class TruthDelayEstimator:
    """Feed ATTITUDE (:meth:`observe_attitude`) and truth (:meth:`observe_truth`) messages."""

    def __init__(self, config: TruthDelayConfig | None = None):
        self.config = config or TruthDelayConfig()
        c = self.config
        self.lags_s = np.arange(0.0, c.max_delay_s + 1e-9, c.step_s)
        self._sums = np.zeros(len(self.lags_s))
        self._mean_roll = np.zeros(len(self.lags_s))
        self._mean_pitch = np.zeros(len(self.lags_s))
        self._last_recv_s: float | None = None
        self._att: deque[tuple[float, float, float]] = deque(maxlen=1000)
        self._clock = BootClockMap()
        self._last_truth: tuple[float, float] | None = None
        self.motion_rad = 0.0
        self.truth_messages = 0
        self.delay_s: float | None = None
        self.trusted = False

    def observe_attitude(self, recv_s: float, boot_s: float, roll_rad: float, pitch_rad: float) -> None:
        self._clock.observe(recv_s, boot_s)
        t = self._clock.to_local(boot_s)
        if self._att and t <= self._att[-1][0]:
            if t < self._att[-1][0] - 1.0:
                self._att.clear()  # the autopilot rebooted
            else:
                return
        self._att.append((t, roll_rad, pitch_rad))

    def observe_truth(self, recv_s: float, roll_rad: float, pitch_rad: float) -> None:
        if len(self._att) < 10 or not (math.isfinite(roll_rad) and math.isfinite(pitch_rad)):
            return
        att = np.asarray(self._att)
        t_valid = recv_s - self.lags_s
        if t_valid[-1] < att[0, 0]:
            return  # history too short for the longest candidate
        roll = np.interp(t_valid, att[:, 0], att[:, 1])
        pitch = np.interp(t_valid, att[:, 0], att[:, 2])
        d_roll, d_pitch = roll - roll_rad, pitch - pitch_rad
        if self._last_recv_s is None:
            self._mean_roll, self._mean_pitch = d_roll.copy(), d_pitch.copy()
        else:
            a = min(1.0, max(0.0, recv_s - self._last_recv_s) / self.config.highpass_tau_s)
            self._mean_roll += a * (d_roll - self._mean_roll)
            self._mean_pitch += a * (d_pitch - self._mean_pitch)
        self._last_recv_s = recv_s
        resid = (d_roll - self._mean_roll) ** 2 + (d_pitch - self._mean_pitch) ** 2
        self._sums = self._sums * self.config.forgetting + resid
        if self._last_truth is not None:
            self.motion_rad += abs(roll_rad - self._last_truth[0]) + abs(pitch_rad - self._last_truth[1])
        self._last_truth = (roll_rad, pitch_rad)
        self.truth_messages += 1
        self._update()

    def _update(self) -> None:
        s = self._sums
        i = int(np.argmin(s))
        lag = float(self.lags_s[i])
        if 0 < i < len(s) - 1:
            den = s[i - 1] - 2.0 * s[i] + s[i + 1]
            if den > 0:
                lag += 0.5 * (s[i - 1] - s[i + 1]) / den * self.config.step_s
        self.delay_s = lag
        k = max(1, round(0.02 / self.config.step_s))
        lo, hi = s[max(0, i - k)], s[min(len(s) - 1, i + k)]
        sharp = min(lo, hi) - s[i]
        self.trusted = (self.motion_rad >= self.config.min_motion_rad and sharp >= self.config.min_sharpness_rad2
                        and 0 < i < len(s) - 1)
