"""Error models of what the fake autopilot measures: AHRS attitude, barometric altitude, GPS.

Each model is pure and seeded: :meth:`step` advances its error processes by ``dt_s`` (drawing from
its own ``numpy.random.Generator``), :meth:`measure` applies the current error to a true value.
Errors are mostly slow, because that is what real ones are (DESIGN.md):

- AHRS roll/pitch: a bias wandering by a few tenths of a degree over tens of seconds (accelerometer
  misalignment, vibration rectification) plus a little white noise. A stand-in for an estimator's tilt
  error where there is no estimator (the scripted fly-over). The fake autopilot does **not** add it: its
  ATTITUDE is its EKF's attitude, whose tilt error the filter makes itself from its IMU errors and the
  position it fuses (``autopilot_ekf``); adding this bias would count that error twice. There only the
  heading of this model is used (the compass, EK3_SRC1_YAW=1);
- AHRS heading: a fixed offset of several degrees (magnetic disturbance in a city, drawn once per
  seed), a **field that depends on where the vehicle is** (steel, cables and cars bend the
  magnetic field street by street: a smooth random field of a few degrees, tens of metres in
  correlation length, :class:`MagneticHeadingField`), a slow wander in time, plus noise;
- barometer: calibrated to zero on the ground at boot, then a linear drift (weather, temperature),
  a correlated wander (propwash, gusts) and white noise;
- GPS: a slowly wandering position error of the order of a metre.

The slow parts are first-order Gauss-Markov processes (:class:`GaussMarkov`), which start from
their stationary distribution so that a run does not begin suspiciously perfect.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from streetnavd.core.geometry import wrap_angle_rad


class NormalStream:
    """Standard normal vectors of one size from a generator, drawn in blocks.

    Physics steps need a few normals each; asking numpy for three numbers at a time costs more
    than the model itself. Blocks keep the sequence a pure function of the seed.
    """

    def __init__(self, rng: np.random.Generator, size: int, block: int = 1024):
        self._rng = rng
        self._size = size
        self._block = block
        self._buf = np.empty((0, size))
        self._i = 0

    def next(self) -> np.ndarray:
        if self._i >= len(self._buf):
            self._buf = self._rng.standard_normal((self._block, self._size))
            self._i = 0
        row = self._buf[self._i]
        self._i += 1
        return row


class GaussMarkov:
    """First-order Gauss-Markov (Ornstein-Uhlenbeck) process with exact discretisation.

    ``std`` is the stationary standard deviation and ``tau_s`` the correlation time.
    """

    def __init__(self, std: float, tau_s: float, rng: np.random.Generator, size: int = 1):
        if std < 0.0 or not tau_s > 0.0:
            raise ValueError("GaussMarkov needs std >= 0 and tau_s > 0")
        self.std = std
        self.tau_s = tau_s
        self._normals = NormalStream(rng, size)
        self.value = rng.normal(0.0, std, size) if std > 0.0 else np.zeros(size)
        self._dt_s = -1.0
        self._a = self._b = 0.0

    def step(self, dt_s: float) -> np.ndarray:
        if self.std > 0.0 and dt_s > 0.0:
            if dt_s != self._dt_s:
                self._dt_s = dt_s
                self._a = math.exp(-dt_s / self.tau_s)
                self._b = self.std * math.sqrt(1.0 - self._a * self._a)
            self.value = self._a * self.value + self._b * self._normals.next()
        return self.value


@dataclass(frozen=True)
class AhrsErrorConfig:
    roll_pitch_bias_std_rad: float = math.radians(0.3)
    roll_pitch_bias_tau_s: float = 20.0
    roll_pitch_noise_std_rad: float = math.radians(0.05)
    #: Standard deviation of the fixed heading offset drawn per seed ("several degrees in a city").
    yaw_offset_std_rad: float = math.radians(4.0)
    #: Or a fixed offset instead of a drawn one.
    yaw_offset_rad: float | None = None
    yaw_wander_std_rad: float = math.radians(1.0)
    yaw_wander_tau_s: float = 60.0
    yaw_noise_std_rad: float = math.radians(0.1)
    #: Position-dependent heading disturbance (magnetic anomalies along the streets).
    yaw_field_std_rad: float = math.radians(2.5)
    yaw_field_length_m: float = 60.0
    #: A compass error that appears in flight and not on the ground, where the heading is
    #: aligned: the motors' currents (what ArduPilot's compassmot measures) or a badly placed
    #: compass. Ramped in over the first ``flight_bias_ramp_m`` of height (``sim --compass-bias-deg``).
    flight_bias_rad: float = 0.0
    flight_bias_ramp_m: float = 10.0

    @classmethod
    def perfect(cls) -> AhrsErrorConfig:
        return cls(0.0, 20.0, 0.0, 0.0, 0.0, 0.0, 60.0, 0.0, 0.0)


class MagneticHeadingField:
    """A smooth, zero-mean random field of heading error over the ground (radians).

    A sum of plane waves with random directions, phases and wavelengths around
    ``2 pi * length_m`` (random Fourier features of a Gaussian-like covariance), scaled to the
    stationary ``std_rad``: the error a compass-aided AHRS shows when it flies through the
    magnetic anomalies of a city, changing over tens of metres. Drawn once per seed.
    """

    def __init__(self, std_rad: float, length_m: float, rng: np.random.Generator, waves: int = 24):
        self.std_rad = std_rad
        k = rng.normal(0.0, 1.0 / length_m, (waves, 2))  # wave vectors (rad/m)
        self._k = k
        self._phase = rng.uniform(0.0, 2.0 * math.pi, waves)
        self._amp = std_rad * math.sqrt(2.0 / waves)

    def at(self, north_m: float, east_m: float) -> float:
        if self.std_rad == 0.0:
            return 0.0
        arg = self._k[:, 0] * north_m + self._k[:, 1] * east_m + self._phase
        return float(self._amp * np.cos(arg).sum())


class AhrsModel:
    """Attitude as an AHRS reports it: the fly-over's ATTITUDE; for the fake autopilot, the compass heading
    only (its roll/pitch are the EKF's, see the module docstring)."""

    def __init__(self, config: AhrsErrorConfig, rng: np.random.Generator):
        self.config = config
        self._rng = rng
        self._rp_bias = GaussMarkov(config.roll_pitch_bias_std_rad, config.roll_pitch_bias_tau_s, rng, 2)
        self._yaw_wander = GaussMarkov(config.yaw_wander_std_rad, config.yaw_wander_tau_s, rng, 1)
        if config.yaw_offset_rad is not None:
            self.yaw_offset_rad = config.yaw_offset_rad
        else:
            self.yaw_offset_rad = float(rng.normal(0.0, config.yaw_offset_std_rad))
        # Its own generator: adding the field does not change the other error sequences of a seed.
        field_rng = np.random.default_rng(rng.integers(0, 2**63 - 1) if config.yaw_field_std_rad else 0)
        self.field = MagneticHeadingField(config.yaw_field_std_rad, config.yaw_field_length_m, field_rng)
        self._noise = np.zeros(3)
        self._normals = NormalStream(rng, 3)
        self._noise_std = np.array(
            [config.roll_pitch_noise_std_rad, config.roll_pitch_noise_std_rad, config.yaw_noise_std_rad]
        )

    def step(self, dt_s: float) -> None:
        self._rp_bias.step(dt_s)
        self._yaw_wander.step(dt_s)
        self._noise = self._normals.next() * self._noise_std

    def error_rad(self, north_m: float = 0.0, east_m: float = 0.0,
                  height_m: float = 0.0) -> tuple[float, float, float]:
        """Current (roll, pitch, yaw) error at that position and height above the take-off
        ground: estimate minus truth."""
        b = self._rp_bias.value
        c = self.config
        in_flight = 0.0
        if c.flight_bias_rad:
            in_flight = c.flight_bias_rad * min(1.0, max(0.0, height_m / c.flight_bias_ramp_m))
        return (
            float(b[0] + self._noise[0]),
            float(b[1] + self._noise[1]),
            float(self.yaw_offset_rad + self.field.at(north_m, east_m) + self._yaw_wander.value[0]
                  + self._noise[2] + in_flight),
        )

    def measure(self, roll_rad: float, pitch_rad: float, yaw_rad: float, north_m: float = 0.0,
                east_m: float = 0.0, height_m: float = 0.0) -> tuple[float, float, float]:
        er, ep, ey = self.error_rad(north_m, east_m, height_m)
        return (roll_rad + er, pitch_rad + ep, wrap_angle_rad(yaw_rad + ey))


@dataclass(frozen=True)
class BaroErrorConfig:
    #: Residual offset right after the ground calibration at boot.
    offset_std_m: float = 0.1
    #: Linear drift rate drawn per seed (weather, sensor warming up).
    drift_std_m_per_min: float = 0.3
    wander_std_m: float = 0.4
    wander_tau_s: float = 15.0
    noise_std_m: float = 0.1

    @classmethod
    def perfect(cls) -> BaroErrorConfig:
        return cls(0.0, 0.0, 0.0, 15.0, 0.0)


class BaroModel:
    """Altitude above the boot point as the barometer reports it (relative_alt, VFR_HUD.alt)."""

    def __init__(self, config: BaroErrorConfig, rng: np.random.Generator):
        self.config = config
        self._rng = rng
        self._wander = GaussMarkov(config.wander_std_m, config.wander_tau_s, rng, 1)
        self._offset_m = float(rng.normal(0.0, config.offset_std_m)) if config.offset_std_m > 0 else 0.0
        self._drift_m_s = float(rng.normal(0.0, config.drift_std_m_per_min)) / 60.0
        self._elapsed_s = 0.0
        self._noise_m = 0.0
        self._normals = NormalStream(rng, 1)
        # The wander is part of what the ground calibration removes.
        self._calibration_m = float(self._wander.value[0])

    def step(self, dt_s: float) -> None:
        self._elapsed_s += dt_s
        self._wander.step(dt_s)
        if self.config.noise_std_m:
            self._noise_m = float(self._normals.next()[0]) * self.config.noise_std_m

    def error_m(self) -> float:
        return (
            self._offset_m
            + self._drift_m_s * self._elapsed_s
            + float(self._wander.value[0])
            - self._calibration_m
            + self._noise_m
        )

    def measure(self, true_alt_m: float) -> float:
        return true_alt_m + self.error_m()

    def recalibrate(self) -> None:
        """Zero at boot (a reboot re-calibrates on the spot, as ArduPilot does on the ground)."""
        self._elapsed_s = 0.0
        self._calibration_m = float(self._wander.value[0])
        self._offset_m = 0.0


@dataclass(frozen=True)
class GpsErrorConfig:
    horizontal_std_m: float = 0.8
    vertical_std_m: float = 1.5
    tau_s: float = 30.0
    noise_std_m: float = 0.1


class GpsModel:
    """Position error of a consumer GNSS receiver: slow wander of about a metre plus noise."""

    def __init__(self, config: GpsErrorConfig, rng: np.random.Generator):
        self.config = config
        self._rng = rng
        self._h = GaussMarkov(config.horizontal_std_m, config.tau_s, rng, 2)
        self._v = GaussMarkov(config.vertical_std_m, config.tau_s, rng, 1)
        self._noise = np.zeros(3)
        self._normals = NormalStream(rng, 3)

    def step(self, dt_s: float) -> None:
        self._h.step(dt_s)
        self._v.step(dt_s)
        self._noise = self._normals.next() * self.config.noise_std_m

    def error_ned_m(self) -> tuple[float, float, float]:
        return (
            float(self._h.value[0] + self._noise[0]),
            float(self._h.value[1] + self._noise[1]),
            float(self._v.value[0] + self._noise[2]),
        )
