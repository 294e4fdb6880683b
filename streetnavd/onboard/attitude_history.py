"""The autopilot's attitude as a function of time, for stamping camera frames.

A frame needs the attitude at the instant it was exposed. ATTITUDE arrives at 50 Hz while the
airframe rotates at tens of degrees per second (vibration, manoeuvres), so "the newest sample" is
up to 20 ms old: 0.3-0.5 deg of error, 0.5-0.9 m on the ground at 100 m, on every frame. Two
things make it right:

- **Sample time from the autopilot's clock.** ATTITUDE carries ``time_boot_ms``; receive times
  jitter with the link and with how often the caller polls. :class:`BootClockMap` maps boot time
  to the caller's clock by the smallest observed (receive - boot) over a sliding window: the
  least-delayed message bounds the offset, as in NTP's minimum filter.
- **Rates.** ATTITUDE carries the body rates; between samples the attitude is interpolated, and
  past the newest sample it is extrapolated with the Euler rates (at most ``max_extrapolation_s``).

Pure computation: no sockets, no clocks of its own.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AttitudeSample:
    t_s: float  # on the caller's clock (boot time mapped, or receive time when there is none)
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rad_s: float = 0.0  # Euler angle rates (not body rates)
    pitch_rate_rad_s: float = 0.0
    yaw_rate_rad_s: float = 0.0


def euler_rates(roll_rad: float, pitch_rad: float, p_rad_s: float, q_rad_s: float,
                r_rad_s: float) -> tuple[float, float, float]:
    """Body rates (p, q, r) -> Euler angle rates (ZYX: yaw, pitch, roll)."""
    sr, cr = math.sin(roll_rad), math.cos(roll_rad)
    cp = math.cos(pitch_rad)
    if abs(cp) < 1e-3:
        return p_rad_s, q_rad_s, r_rad_s
    tp = math.tan(pitch_rad)
    qr = q_rad_s * sr + r_rad_s * cr
    return p_rad_s + tp * qr, q_rad_s * cr - r_rad_s * sr, qr / cp


class BootClockMap:
    """Autopilot boot time -> the caller's clock, from (receive time, boot time) pairs."""

    def __init__(self, window: int = 250):
        self._window = window
        self._offsets: deque[float] = deque(maxlen=window)
        # The window's minimum kept as it slides (no scan of the window per message): the
        # offsets that can still become the minimum, (number, offset) with increasing offsets.
        self._minima: deque[tuple[int, float]] = deque()
        self._n = 0  # offsets observed since the last clear
        self._last_boot_s: float | None = None

    def observe(self, recv_s: float, boot_s: float) -> None:
        if self._last_boot_s is not None and boot_s + 1.0 < self._last_boot_s:
            self._offsets.clear()  # the autopilot rebooted: a new boot clock
            self._minima.clear()
            self._last_boot_s = boot_s
        else:
            self._last_boot_s = boot_s if self._last_boot_s is None else max(self._last_boot_s, boot_s)
        offset = recv_s - boot_s
        self._offsets.append(offset)
        minima = self._minima
        if not math.isnan(offset):  # (a NaN is never the minimum unless it is the window's oldest: to_local)
            while minima and minima[-1][1] > offset:
                minima.pop()
            minima.append((self._n, offset))
        self._n += 1
        while minima and minima[0][0] < self._n - len(self._offsets):
            minima.popleft()

    @property
    def ready(self) -> bool:
        return len(self._offsets) > 0

    def to_local(self, boot_s: float) -> float:
        """``boot_s`` plus the least offset of the window (its oldest on a tie, as min() gives)."""
        first = self._offsets[0]
        if math.isnan(first) or not self._minima:
            return boot_s + min(self._offsets)
        return boot_s + self._minima[0][1]


class AttitudeHistory:
    """Recent AHRS samples; :meth:`at` interpolates, or extrapolates a little with the rates."""

    def __init__(self, maxlen: int = 256, max_extrapolation_s: float = 0.1):
        self._samples: deque[AttitudeSample] = deque(maxlen=maxlen)
        self.max_extrapolation_s = max_extrapolation_s
        self.clock = BootClockMap()
        #: The gyro heading (see :meth:`use_gyro_heading`) at the newest sample, or None: AHRS yaw.
        self._gyro_yaw_rad: float | None = None

    @property
    def gyro_heading(self) -> bool:
        """Is the yaw of the samples the integrated gyro heading (not the autopilot's)?"""
        return self._gyro_yaw_rad is not None

    def use_gyro_heading(self, anchor_yaw_rad: float) -> None:
        """From now on a sample's yaw is ``anchor_yaw_rad`` carried forward by the body rates.

        For an autopilot whose heading *is* the one we send (ArduPilot EK3_SRC1_YAW=6): its
        reported yaw must not be read at all (streetnavd.onboard.yaw_source). Only the newest sample is
        kept, re-headed to the anchor; the yaw of every later one is the trapezoid integral of the
        Euler yaw rate (from ATTITUDE's rollspeed/pitchspeed/yawspeed, the gyros) between samples.
        """
        newest = self._samples[-1] if self._samples else None
        self._samples.clear()
        self._gyro_yaw_rad = math.remainder(anchor_yaw_rad, 2 * math.pi)
        if newest is not None:
            self._samples.append(AttitudeSample(newest.t_s, newest.roll_rad, newest.pitch_rad, self._gyro_yaw_rad,
                                                newest.roll_rate_rad_s, newest.pitch_rate_rad_s,
                                                newest.yaw_rate_rad_s))

    def __len__(self) -> int:
        return len(self._samples)

    def clear(self) -> None:
        self._samples.clear()

    def samples(self) -> tuple[AttitudeSample, ...]:
        """A copy of the samples held, oldest first (the link's thread may append meanwhile)."""
        return tuple(self._samples)

    @property
    def newest_t_s(self) -> float | None:
        """Time of the newest sample (the caller's clock), or None before the first."""
        samples = self._samples
        return samples[-1].t_s if samples else None

    def add(self, recv_s: float, roll_rad: float, pitch_rad: float, yaw_rad: float,
            body_rates_rad_s: tuple[float, float, float] | None = None, boot_s: float | None = None) -> None:
        """One ATTITUDE message received at ``recv_s`` (with its ``time_boot_ms`` / 1000 if known)."""
        t = recv_s
        if boot_s is not None:
            self.clock.observe(recv_s, boot_s)
            t = self.clock.to_local(boot_s)
        rates = (0.0, 0.0, 0.0)
        if body_rates_rad_s is not None and all(math.isfinite(v) for v in body_rates_rad_s):
            rates = euler_rates(roll_rad, pitch_rad, *body_rates_rad_s)
        if self._samples and t <= self._samples[-1].t_s:
            if t < self._samples[-1].t_s - 1.0:
                self._samples.clear()  # time went back (reboot, clock change): start again
            else:
                return  # a reordered or repeated datagram: keep the history monotonic
        if self._gyro_yaw_rad is not None:
            yaw_rad = self._gyro_yaw_rad
            if self._samples:  # (none after a reboot: the heading holds across the gap)
                prev = self._samples[-1]
                yaw_rad += 0.5 * (prev.yaw_rate_rad_s + rates[2]) * (t - prev.t_s)
            yaw_rad = self._gyro_yaw_rad = math.remainder(yaw_rad, 2 * math.pi)
        self._samples.append(AttitudeSample(t, roll_rad, pitch_rad, yaw_rad, *rates))

    def at(self, t_s: float) -> AttitudeSample | None:
        """The attitude at ``t_s`` (yaw wrapped to [-pi, pi]), or None before the first sample."""
        samples = tuple(self._samples)  # a copy: the link's thread may append meanwhile
        if not samples:
            return None
        last = samples[-1]
        if t_s >= last.t_s or len(samples) == 1:
            dt = min(max(0.0, t_s - last.t_s), self.max_extrapolation_s)
            if dt == 0.0:
                return last
            return AttitudeSample(t_s, last.roll_rad + dt * last.roll_rate_rad_s,
                                  last.pitch_rad + dt * last.pitch_rate_rad_s,
                                  math.remainder(last.yaw_rad + dt * last.yaw_rate_rad_s, 2 * math.pi),
                                  last.roll_rate_rad_s, last.pitch_rate_rad_s, last.yaw_rate_rad_s)
        if t_s <= samples[0].t_s:
            return samples[0]
        i = bisect.bisect_left(samples, t_s, key=_sample_time)  # samples[0].t_s < t_s < last.t_s
        a, b = samples[i - 1], samples[i]
        w = 0.0 if b.t_s == a.t_s else (t_s - a.t_s) / (b.t_s - a.t_s)
        dyaw = math.remainder(b.yaw_rad - a.yaw_rad, 2 * math.pi)
        return AttitudeSample(t_s, a.roll_rad + w * (b.roll_rad - a.roll_rad),
                              a.pitch_rad + w * (b.pitch_rad - a.pitch_rad),
                              math.remainder(a.yaw_rad + w * dyaw, 2 * math.pi),
                              a.roll_rate_rad_s + w * (b.roll_rate_rad_s - a.roll_rate_rad_s),
                              a.pitch_rate_rad_s + w * (b.pitch_rate_rad_s - a.pitch_rate_rad_s),
                              a.yaw_rate_rad_s + w * (b.yaw_rate_rad_s - a.yaw_rate_rad_s))

    def at_many(self, t_s: np.ndarray, smooth: int = 0) -> np.ndarray | None:
        """:meth:`at` for an array of times: (n, 3) roll, pitch, yaw (yaw unwrapped), or None.

        Interpolated between samples, held before the first, extrapolated with the newest rates
        past the last (at most ``max_extrapolation_s``), as :meth:`at` does. ``smooth`` = k > 0:
        through the samples filtered by the zero-phase binomial kernel of width 2k + 1 ((1 2 1)/4,
        (1 4 6 4 1)/16, ...),
        so that the AHRS's white noise is about as large between samples as at them (linear
        interpolation alone halves its variance half-way between samples: a ripple at the sample
        period in anything that compares attitudes over a range of times).
        """
        samples = tuple(self._samples)  # a copy: the link's thread may append meanwhile
        if not samples:
            return None
        t = np.asarray(t_s, dtype=np.float64)
        # Only the samples the times need (and ``smooth`` more for the filter): a walk back.
        i, t_lo = len(samples) - 1, float(t.min())
        while i > 0 and samples[i].t_s > t_lo:
            i -= 1
        samples = samples[max(0, i - smooth):]
        ts = np.fromiter((s.t_s for s in samples), float, len(samples))
        rpy = np.array([(s.roll_rad, s.pitch_rad, s.yaw_rad) for s in samples])
        rpy[:, 2] = np.unwrap(rpy[:, 2])
        if smooth > 0 and len(rpy) > 2 * smooth:
            kernel = np.array([math.comb(2 * smooth, j) for j in range(2 * smooth + 1)]) / 4.0**smooth
            padded = np.concatenate([np.repeat(rpy[:1], smooth, axis=0), rpy, np.repeat(rpy[-1:], smooth, axis=0)])
            rpy = sum(w * padded[j:j + len(rpy)] for j, w in enumerate(kernel))
        out = np.stack([np.interp(t, ts, rpy[:, k]) for k in range(3)], axis=-1)
        last = samples[-1]
        dt = np.clip(t - last.t_s, 0.0, self.max_extrapolation_s)[..., None]
        ahead = (t > last.t_s)[..., None]
        rates = np.array([last.roll_rate_rad_s, last.pitch_rate_rad_s, last.yaw_rate_rad_s])
        return np.where(ahead, rpy[-1] + dt * rates, out)


def _sample_time(sample: AttitudeSample) -> float:
    return sample.t_s
