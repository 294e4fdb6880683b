"""What the fake autopilot believes about its position and heading: a small Kalman filter after ArduPilot's EKF3.

The parts of EKF3 (AP_NavEKF3, ArduCopter 4.x) that the daemon's estimate meets, modelled with their
ArduPilot names (MAVLINK.md "Position estimate to the autopilot"):

- **Inertial prediction.** Horizontal position and velocity are propagated with the accelerometer, never
  with the true velocity: the IMU reads the true acceleration in the body frame plus a turn-on bias
  (``accel_bias_std_m_s2``) and white noise (``dead_reckoning_walk_m_s_per_sqrt_s``, the velocity random
  walk), and the filter rotates it to NED with *its own* attitude: its own yaw, and its own tilt. States:
  position, velocity, **lean** (the tilt error) per horizontal axis, and the accelerometer bias in body axes
  as EKF3's delta-velocity bias (EK3_ACC_P_NSE, EK3_GYRO_P_NSE, EK3_ABIAS_P_NSE, EK3_ACC_BIAS_LIM), and
  the x/y gyro bias in body axes as EKF3's delta-angle bias (EK3_GBIAS_P_NSE, its initial 2.5 deg/s, the
  0.5 rad/s limit). Both axes see the same measurements through the same dynamics, but for the yaw that
  turns the body biases into NED: one 5x5 Hermitian covariance over complex north + i east states is the
  whole 10x10 (:func:`predict_ekf_covariance`). On the ground the horizontal bias is not learnt (EKF3's
  dvelBiasAxisInhibit): the tilt alone takes the position corrections there, and the bias is left
  uncorrelated with it for the flight, where yaw turns and the changing lift separate the two. (A bias in
  NED, or one learnt on the ground, stays locked to the tilt: the f1 replay's tilt error then came out
  three times SITL's.)
- **Attitude (tilt) and the INS coupling** (EKF3's quaternion states with ``v_dot = R(q) f_body + g``). The
  filter carries its own attitude = truth + its tilt error, an error-state formulation: the error moves
  with what the true gyros get wrong (``gyro_noise_rad_s_per_sqrt_hz`` white, ``gyro_bias_std_rad_s`` per
  seed: small, real gyros are good) and with the corrections the Kalman gain makes from position (and
  velocity) innovations. The lean ``(lean_n, lean_e)`` is how far the EKF's up axis leans towards north /
  east of the true one (an NED rotation error ``phi = (lean_e, -lean_n, .)``); rotating the specific force
  with that attitude makes an NED acceleration error of ``(g - a_down) * lean`` (:func:`lean_accel_error_ned`):
  a roll error to the right makes the EKF believe an acceleration to the right. So a wandering external
  position is partly explained as tilt (EK3_GYRO_P_NSE 0.015 rad/s per EKF step lets the tilt move), and
  that tilt is what ATTITUDE reports (:meth:`FakeEkf.attitude_error_rad`): the loop a camera that levels its
  images with ATTITUDE closes through the EKF. The tilt starts levelled on the accelerometer (its error is
  ``-bias / g``) with EKF3's initial 0.1 rad uncertainty. The x/y gyro bias state
  learns what the gyros' turn-on bias does to the lean (a tilt that grows while the position aiding is
  weak: the climb, a large reported error). Not modelled: the tilt's coupling into the vertical channel
  through the horizontal specific force (height is not in the filter), and the yaw's share in explaining
  position innovations (the heading below is corrected by its yaw source only).
- **Delayed fusion horizon.** EKF3 runs its filter behind real time, at the oldest sample of its IMU
  buffer (the longest sensor delay: VISO_DELAY_MS or EK3_HGT_DELAY, plus one EKF step), and fuses each
  measurement when the horizon reaches the time it was valid. An external-navigation sample is taken as
  valid at receive time - the link's timestamp correction (``ext_nav_timestamp_lag_s``, ArduPilot's
  jitter/transport-lag correction of the message's usec) - VISO_DELAY_MS - half an EKF step.
- **Output predictor** (EKF3 calcOutputStates). What the autopilot reports and flies on is a current-time
  state integrated from the same IMU and pulled towards the delayed filter by a PI feedback with the time
  constant EK3_TAU_OUTPUT (0.25 s); the attitude (heading and lean) with the gain 0.5 / horizon.
- **External position** (VISION_POSITION_ESTIMATE / ODOMETRY): measurement noise is the reported error
  floored at VISO_POS_M_NSE (GCS_Common's ``posErr``, see :func:`ardupilot_pose_errors`); an innovation
  gate of EK3_POS_I_GATE (500 = 5 sigma) rejects outliers (counted in ``pos_rejected``); after no
  position passed the gate for 7 s (10 s with velocity aiding; EKF3 posRetryTime) the position is reset
  to the measurement (``pos_timeout_resets``). reset_counter: VISO_TYPE 3 absorbs the jump (the VOXL
  backend offsets later samples by it), VISO_TYPE 1 resets the filter's position to the new sample.
- **External velocity** (EK3_SRC1_VELXY=6; ODOMETRY's velocity, VISION_SPEED_ESTIMATE): fused with
  VISO_VEL_M_NSE behind the gate EK3_VEL_I_GATE.
- **Heading** (yaw and a gyro z bias, EK3_GYRO_P_NSE, EK3_GBIAS_P_NSE, the 0.5 rad/s bias limit): the yaw
  is integrated from the gyro and corrected towards the yaw source, the compass/AHRS heading
  (EK3_SRC1_YAW=1, :class:`~streetnavd.sim.sensors.AhrsModel`'s error model) or the external yaw
  (EK3_SRC1_YAW=6, noise VISO_YAW_M_NSE, delayed like the position, gate EK3_YAW_I_GATE). Under source 6
  the yaw is not aligned before the first external yaw (it integrates the gyro from the compass heading
  at boot, and the ATTITUDE flag is off); after that the reported yaw *is* the fused external yaw, so a
  companion that echoes the autopilot's yaw back (plus an offset) makes it run away, as on real
  ArduPilot (the gyro bias state learns the spin).
- **Height** is not part of the filter: the barometer (EK3_SRC1_POSZ=1) through a complementary filter
  with the inertial vertical motion, GPS (3) or external navigation (6) as before.
- External navigation is *healthy* while a message arrived within ``ext_nav_timeout_s`` (300 ms);
  without it the position dead-reckons on the IMU and is declared lost after ``dead_reckoning_limit_s``.

- **Constant-position mode** (EKF3's AID_NONE): from the first IMU sample until the first position, a
  synthetic measurement of the last known position every 200 ms (0.5 m on the ground, EK3_NOAID_M_NSE in
  the air) levels the tilt and starts learning the gyro bias; the first position then resets position
  and velocity only.

Checked against ArduCopter SITL (tools/fit_ekf.py): position rms, velocity lag and gate on the sysid flights
as before; the tilt error with a perfect external position (sysid F2 / F4, 30 deg manoeuvres) 0.03 / 0.05
and 0.03 / 0.06 deg rms roll / pitch (SITL 0.06 / 0.05, 0.07 / 0.08); with the daemon's own estimates of
flight f1 replayed open loop 1.32 / 1.27 deg against SITL's 1.22 / 1.07, correlated with SITL's at 0.96 /
0.95; the gyro bias learnt on the ground as SITL's EKF3 learnt it (sd 2.50 / 1.35 / 0.17 / 0.06 / 0.04 deg/s
at 0.2 / 4 / 9 / 14 / 18 s after external navigation starts, SITL's XKV1 2.47 / 1.43 / 0.23 / 0.07 / 0.04).

Pure: the truth the IMU model needs (acceleration, yaw, gyro, true vertical velocity), the barometer and
the AHRS heading are passed in (the true pitch and yaw also to express the lean as roll/pitch errors);
randomness comes from the generator given at construction. Cheap: one prediction per physics step is about
a hundred float operations.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from streetnavd.core.geometry import wrap_angle_rad
from streetnavd.mavlink.constants import EkfFlags
from streetnavd.sim.autopilot_params import EK3_SRC_BARO, EK3_SRC_COMPASS, EK3_SRC_EXTNAV, EK3_SRC_GPS

#: EKF3's bound on the gyro bias states (GYRO_BIAS_LIMIT, rad/s).
GYRO_BIAS_LIMIT_RAD_S = 0.5
#: GRAVITY_MSS (m/s^2).
GRAVITY_M_S2 = 9.80665
# EKF_STATUS_REPORT flag groups as plain ints (enum arithmetic costs more than the filter, at 200 Hz).
_FLAG_ATTITUDE = int(EkfFlags.ATTITUDE)
_FLAGS_VERTICAL = int(EkfFlags.VELOCITY_VERT | EkfFlags.POS_VERT_ABS)
_FLAGS_HORIZONTAL = int(EkfFlags.VELOCITY_HORIZ | EkfFlags.POS_HORIZ_REL | EkfFlags.PRED_POS_HORIZ_REL)
_FLAGS_ABSOLUTE = int(EkfFlags.POS_HORIZ_ABS | EkfFlags.PRED_POS_HORIZ_ABS)
_FLAG_CONST_POS = int(EkfFlags.CONST_POS_MODE)


@dataclass(frozen=True)
class EkfConfig:
    """The IMU error model and the EKF3 tuning that are not in the parameter table (ArduPilot defaults)."""

    ext_nav_timeout_s: float = 0.3
    dead_reckoning_limit_s: float = 10.0
    #: Accelerometer white noise as a velocity random walk (m/s per sqrt(s)): what makes dead reckoning drift
    #: (vibration included; EK3_ACC_P_NSE assumes about 0.04).
    dead_reckoning_walk_m_s_per_sqrt_s: float = 0.03
    #: Horizontal accelerometer turn-on bias, body frame, drawn once per seed (m/s^2 per axis).
    accel_bias_std_m_s2: float = 0.02
    #: EK3_ACC_P_NSE: accelerometer process noise (m/s^2) per EKF step.
    acc_p_nse_m_s2: float = 0.35
    #: Added to it in quadrature: velocity uncertainty of EKF3 states this filter does not carry. 0.45 was
    #: fitted on SITL sysid F3 (the EKF velocity lag behind a 100 ms late, noisy position) before the filter
    #: had its tilt; with the tilt states the lag comes out as SITL's without it (+55 / +25 ms against +55 /
    #: +30 ms, tools/fit_ekf.py), so 0: the tilt was the missing freedom.
    unmodelled_accel_noise_m_s2: float = 0.0
    #: EK3_ABIAS_P_NSE: accelerometer bias process noise (m/s^3).
    abias_p_nse_m_s3: float = 0.02
    #: EK3_ACC_BIAS_LIM (m/s^2).
    acc_bias_lim_m_s2: float = 1.0
    #: EK3_GYRO_P_NSE (rad/s): gyro process noise per EKF step, on the heading and on the tilt (lean) states;
    #: EK3_GBIAS_P_NSE (rad/s^2), the heading's gyro bias.
    gyro_p_nse_rad_s: float = 0.015
    gbias_p_nse_rad_s2: float = 0.001
    #: The true x/y gyros (what moves the attitude error between corrections): white rate noise as an angle
    #: random walk (rad/s per sqrt(Hz)) and a turn-on bias per seed and axis (rad/s). A MEMS gyro after
    #: calibration; SITL's are perfect (SIM_GYR*_RND 0).
    gyro_noise_rad_s_per_sqrt_hz: float = math.radians(0.005)
    gyro_bias_std_rad_s: float = math.radians(0.01)
    #: EKF3 CovarianceInit: the initial rotation-vector uncertainty (0.1 rad per axis); the tilt starts
    #: levelled on the accelerometer (its error is what the accelerometer bias makes of it).
    tilt_init_std_rad: float = 0.1
    #: EKF3's initial gyro bias uncertainty (InitialGyroBiasUncertainty, 2.5 deg/s), heading and x/y.
    gyro_bias_init_std_rad_s: float = math.radians(2.5)
    #: Learn the x/y gyro bias as EKF3 does (its delta-angle bias states, AP_NavEKF3_GyroBias.cpp; process
    #: noise EK3_GBIAS_P_NSE). False: the x/y gyro errors move the lean with nothing to learn them (the
    #: filter before session 21; ``tools/tilt_sources.py`` compares).
    learn_xy_gyro_bias: bool = True
    #: EKF3's prediction step (EKF_TARGET_DT, 12 ms): its process noises are per step of this length.
    ekf_dt_s: float = 0.012
    #: EK3_POS_I_GATE, EK3_VEL_I_GATE, EK3_YAW_I_GATE (percent of a sigma).
    pos_i_gate: float = 500.0
    vel_i_gate: float = 500.0
    yaw_i_gate: float = 300.0
    #: EK3_GLITCH_RAD (m): the position variance after a timeout reset is (0.5 * this)^2.
    glitch_rad_m: float = 25.0
    #: EK3_TAU_OUTPUT (s): output predictor time constant.
    tau_output_s: float = 0.25
    #: EK3_HGT_DELAY (s): with VISO_DELAY_MS it sets the length of the IMU buffer, i.e. the fusion horizon.
    hgt_delay_s: float = 0.06
    #: posRetryTimeNoVel_ms / posRetryTimeUseVel_ms: position reset after this long without a passed fix.
    pos_retry_no_vel_s: float = 7.0
    pos_retry_use_vel_s: float = 10.0
    #: EKF3's constant-position mode (AID_NONE, before the first position): a synthetic measurement of the
    #: last known position every 200 ms, with 0.5 m noise on the ground and EK3_NOAID_M_NSE (10 m) in the
    #: air (FuseVelPosNED). It is what levels the tilt and learns the gyro bias before external navigation.
    const_pos_interval_s: float = 0.2
    const_pos_noise_ground_m: float = 0.5
    noaid_m_nse_m: float = 10.0
    #: EK3_VELNE_M_NSE: initial velocity uncertainty (m/s); EK3_POSNE_M_NSE: GPS position noise (m).
    velne_m_nse_m_s: float = 0.3
    posne_m_nse_m: float = 0.5
    #: Compass heading fusion (EK3_SRC1_YAW=1): noise of the heading it implies and the fusion interval.
    compass_yaw_noise_rad: float = 0.1
    compass_interval_s: float = 0.1
    #: How much earlier than its receipt ArduPilot takes an external-navigation sample to be, before
    #: VISO_DELAY_MS: GCS_MAVLINK's timestamp jitter and transport-lag correction. 16.6 ms is the median of
    #: the VISP log (CTimeMS against the time of receipt) on SITL's TCP link (sysid F2 and F3).
    ext_nav_timestamp_lag_s: float = 0.0166
    #: A filter that knows the true age of every sample: external navigation is taken as valid when it is
    #: received (no VISO_DELAY_MS, link correction or half step). For tests that feed truth of *now* and
    #: measure the airframe, not the estimator (:meth:`perfect`).
    exact_timing: bool = False
    #: Vertical channel (not part of the filter): velocity error of the baro/inertial height and its
    #: correlation time, and the complementary-filter time constant of baro height.
    velocity_error_std_m_s: float = 0.03
    velocity_error_tau_s: float = 5.0
    baro_tau_s: float = 1.0
    #: EK3_SRC1_POSZ=6: fraction of the external height innovation taken per sample.
    ext_height_gain: float = 0.3

    @classmethod
    def perfect(cls, **overrides) -> EkfConfig:
        """A perfect IMU (no accelerometer or gyro noise or bias, no vertical velocity error) and exact timing."""
        base = {"dead_reckoning_walk_m_s_per_sqrt_s": 0.0, "accel_bias_std_m_s2": 0.0,
                "gyro_noise_rad_s_per_sqrt_hz": 0.0, "gyro_bias_std_rad_s": 0.0,
                "velocity_error_std_m_s": 0.0, "exact_timing": True}
        base.update(overrides)
        return cls(**base)


@dataclass(frozen=True)
class EkfTuning:
    """What the filter reads from the autopilot's parameter table (names as in ArduPilot)."""

    viso_delay_s: float = 0.010  # VISO_DELAY_MS
    viso_pos_noise_m: float = 0.2  # VISO_POS_M_NSE
    viso_yaw_noise_rad: float = 0.2  # VISO_YAW_M_NSE
    viso_vel_noise_m_s: float = 0.1  # VISO_VEL_M_NSE
    posxy_source: int = EK3_SRC_EXTNAV  # EK3_SRC1_POSXY
    velxy_source: int = 0  # EK3_SRC1_VELXY
    yaw_source: int = EK3_SRC_COMPASS  # EK3_SRC1_YAW


@dataclass(frozen=True)
class GeoOrigin:
    """A geodetic origin (WGS84, altitude AMSL in metres) of a local NED frame."""

    lat_deg: float
    lon_deg: float
    alt_m: float

    def to_geo(self, north_m: float, east_m: float, down_m: float) -> tuple[float, float, float]:
        """Local NED -> (lat_deg, lon_deg, alt_m AMSL)."""
        import pymap3d

        lat, lon, alt = pymap3d.ned2geodetic(north_m, east_m, down_m, self.lat_deg, self.lon_deg, self.alt_m)
        return float(lat), float(lon), float(alt)

    def to_ned(self, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_m AMSL) -> local NED."""
        import pymap3d

        n, e, d = pymap3d.geodetic2ned(lat_deg, lon_deg, alt_m, self.lat_deg, self.lon_deg, self.alt_m)
        return float(n), float(e), float(d)


@dataclass(frozen=True)
class EkfSnapshot:
    """What the EKF reports now (LOCAL_POSITION_NED, EKF_STATUS_REPORT)."""

    horizontal_valid: bool
    vertical_valid: bool
    ext_nav_healthy: bool
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    yaw_rad: float
    flags: int
    pos_horiz_variance: float
    #: The reported attitude's tilt error (output predictor): how far its up axis leans towards north / east
    #: of the true one (rad). :func:`euler_error_from_lean` turns it into roll/pitch errors.
    lean_n_rad: float = 0.0
    lean_e_rad: float = 0.0


# ============================================================== pure helpers


def ardupilot_pose_errors(covariance: Sequence[float]) -> tuple[float, float]:
    """(posErr m, angErr rad) as GCS_MAVLINK derives them from a VISION_POSITION_ESTIMATE / ODOMETRY
    covariance (upper triangle of the 6x6, row-major): ``cbrt(c0^2 + c6^2 + c11^2)`` and the same of the
    attitude diagonal (c15, c18, c20); 0 ("use the VISO_*_M_NSE floor") when c0 is NaN or missing."""
    if len(covariance) < 21 or not math.isfinite(float(covariance[0])):
        return 0.0, 0.0
    c = [float(x) for x in covariance]
    pos = math.cbrt(c[0] ** 2 + c[6] ** 2 + c[11] ** 2)
    ang = math.cbrt(c[15] ** 2 + c[18] ** 2 + c[20] ** 2)
    return (pos if math.isfinite(pos) else 0.0), (ang if math.isfinite(ang) else 0.0)


def floored_noise(reported: float | None, floor: float, ceiling: float) -> float:
    """AP_VisualOdom's ``constrain_float(err, VISO_*_M_NSE, ceiling)``; a missing error takes the floor."""
    if reported is None or not math.isfinite(reported):
        return floor
    return min(max(reported, floor), ceiling)


def gate_sigma(gate_percent: float) -> float:
    """EKF3's innovation gate in sigmas: ``max(0.01 * EK3_*_I_GATE, 1)``."""
    return max(0.01 * gate_percent, 1.0)


#: The horizontal states per axis (north + i east; the biases in body axes, forward + i right).
STATES = ("position", "velocity", "lean", "accel_bias", "gyro_bias")
_N = len(STATES)
#: Index of element (i, j), i <= j, of the Hermitian 5x5 in the upper-triangle tuple (row by row).
_UT = tuple(tuple(sum(_N - r for r in range(min(i, j))) + max(i, j) - min(i, j) for j in range(_N))
            for i in range(_N))


def _element(p: tuple[complex, ...], i: int, j: int) -> complex:
    return p[_UT[i][j]] if i <= j else p[_UT[j][i]].conjugate()


def gyro_bias_lean_rate(bias_body_rad_s: complex, yaw_rad: float) -> complex:
    """What x/y gyro rates ``bias_body_rad_s`` (forward + i right) turn the attitude by per second, as lean
    (lean_n + i lean_e): the NED rotation vector phi = exp(i yaw) * rate, and the lean is (-phi_e, phi_n),
    i.e. i * phi (:meth:`FakeEkf._gyro_lean_increment` for the true gyro errors)."""
    return 1j * complex(math.cos(yaw_rad), math.sin(yaw_rad)) * bias_body_rad_s


def predict_ekf_covariance(p: tuple[complex, ...], dt_s: float, lift_m_s2: float, bias_to_ned: complex,
                           q_vel: float, q_lean: float, q_abias: float, q_gbias: float) -> tuple[complex, ...]:
    """P' = F P F^H + Q for the horizontal state (position, velocity, lean, accelerometer bias, gyro bias).

    Both horizontal axes at once as complex numbers (north + i east; the biases in body axes, forward + i
    right): the two axes see the same measurements through the same dynamics except for the yaw that turns
    the body-frame biases into NED, a multiplication by ``bias_to_ned`` = w = exp(i yaw). The errors stay
    circular (no axis is special), so a 5x5 Hermitian ``P`` (the per-axis covariance; imaginary parts are
    the N-E cross terms, ``E[x x^H] / 2``) is the whole 10x10 covariance. F = [[1, dt, L dt^2/2, -w dt^2/2,
    0], [0, 1, L dt, -w dt, 0], [0, 0, 1, 0, -i w dt], [0, 0, 0, 1, 0], [0, 0, 0, 0, 1]] with L =
    ``lift_m_s2`` (the upward specific force, g - a_down: a lean makes an acceleration error L * lean,
    :func:`lean_accel_error_ned`); the accelerometer bias is subtracted from the measured acceleration
    before it is rotated, the gyro bias from the measured rates (:func:`gyro_bias_lean_rate`); the gyro
    bias's second-order effect on velocity and position over one step is left out, as in EKF3's
    first-order state transition. ``p`` and the result are the upper triangle row by row (:data:`_UT`).
    """
    e = [[_element(p, i, j) for j in range(_N)] for i in range(_N)]
    d = dt_s
    h = 0.5 * d * d
    hl, dl = h * lift_m_s2, d * lift_m_s2
    hw, dw = h * bias_to_ned, d * bias_to_ned
    g = -1j * bias_to_ned * d
    # A = F P, row by row (rows 3 and 4 are P's own).
    a0 = [e[0][j] + d * e[1][j] + hl * e[2][j] - hw * e[3][j] for j in range(_N)]
    a1 = [e[1][j] + dl * e[2][j] - dw * e[3][j] for j in range(_N)]
    a2 = [e[2][j] + g * e[4][j] for j in range(_N)]
    rows = (a0, a1, a2, e[3], e[4])
    hwc, dwc, gc = hw.conjugate(), dw.conjugate(), g.conjugate()
    q = (0.0, q_vel, q_lean, q_abias, q_gbias)
    out = []
    for i in range(_N):
        a = rows[i]
        # N = A F^H: column j of F^H is the conjugate of row j of F.
        cols = (a[0] + d * a[1] + hl * a[2] - hwc * a[3], a[1] + dl * a[2] - dwc * a[3], a[2] + gc * a[4],
                a[3], a[4])
        for j in range(i, _N):
            v = cols[j]
            out.append(complex(v.real + q[i], 0.0) if i == j else v)
    return tuple(out)


def fuse_ekf_covariance(p: tuple[complex, ...], index: int, r: float
                        ) -> tuple[tuple[complex, ...], float, tuple[complex, ...]]:
    """A measurement of state ``index`` (0 position, 1 velocity) on both axes, variance ``r`` per axis:
    (Kalman gain over the states, the same for both axes as a complex number; innovation variance per
    axis; updated covariance). Correct with ``state += gain * (innovation north + i innovation east)``."""
    col = tuple(_element(p, j, index) for j in range(_N))
    s = col[index].real + r
    k = tuple(c / s for c in col)
    new = tuple(_element(p, i, j) - col[i] * col[j].conjugate() / s for i in range(_N) for j in range(i, _N))
    return k, s, new


def _reset_states(p: tuple[complex, ...], variances: dict[int, float]) -> tuple[complex, ...]:
    """``p`` with the rows and columns of the states in ``variances`` zeroed and their variances set (EKF3's
    zeroRows / zeroCols before a reset, or its inhibition of a state)."""
    out = list(p)
    for i, var in variances.items():
        for j in range(_N):
            out[_UT[min(i, j)][max(i, j)]] = 0.0
        out[_UT[i][i]] = complex(var, 0.0)
    return tuple(out)


def _diagonal(variances: Sequence[float]) -> tuple[complex, ...]:
    """The upper-triangle tuple of a diagonal covariance."""
    return tuple(complex(variances[i], 0.0) if i == j else 0.0 for i in range(_N) for j in range(i, _N))


def lean_accel_error_ned(lean_n_rad: float, lean_e_rad: float, lift_m_s2: float) -> tuple[float, float]:
    """The horizontal NED acceleration error of rotating the specific force with an attitude whose up axis
    leans ``lean_*`` towards north / east: EKF3's ``R(q) f_body`` with q = truth rotated by the NED rotation
    vector phi = (lean_e, -lean_n, 0) is ``f + phi x f``, horizontally ``-f_down * (lean_n, lean_e)``, and
    ``-f_down`` is the upward specific force ``lift_m_s2`` (g - a_down; g in hover)."""
    return lift_m_s2 * lean_n_rad, lift_m_s2 * lean_e_rad


def lean_from_euler_error(d_roll_rad: float, d_pitch_rad: float, pitch_rad: float, yaw_rad: float
                          ) -> tuple[float, float]:
    """(lean_n, lean_e) of an attitude whose ZYX roll and pitch are ``d_*`` off (small errors) at the true
    ``pitch``/``yaw``: the NED rotation vector of a roll error is along the body x axis (cos(yaw) cos(pitch),
    sin(yaw) cos(pitch), -sin(pitch)), of a pitch error along (-sin(yaw), cos(yaw), 0)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    phi_n = d_roll_rad * c * math.cos(pitch_rad) - d_pitch_rad * s
    phi_e = d_roll_rad * s * math.cos(pitch_rad) + d_pitch_rad * c
    return -phi_e, phi_n


def euler_error_from_lean(lean_n_rad: float, lean_e_rad: float, pitch_rad: float, yaw_rad: float
                          ) -> tuple[float, float]:
    """The inverse of :func:`lean_from_euler_error`: (roll error, pitch error) of a lean at that attitude."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    phi_n, phi_e = lean_e_rad, -lean_n_rad
    cos_pitch = max(math.cos(pitch_rad), 1e-3)
    return (c * phi_n + s * phi_e) / cos_pitch, -s * phi_n + c * phi_e


class _NormalBlock:
    """Standard normal triples (accelerometer x, y, vertical velocity error) drawn in blocks, as plain floats."""

    def __init__(self, rng: np.random.Generator, block: int = 2048):
        self._rng = rng
        self._block = block
        self._rows: list[list[float]] = []
        self._i = 0

    def next(self) -> list[float]:
        if self._i >= len(self._rows):
            self._rows = self._rng.standard_normal((self._block, 3)).tolist()
            self._i = 0
        row = self._rows[self._i]
        self._i += 1
        return row


def body_to_ned_2d(x: float, y: float, yaw_rad: float) -> tuple[float, float]:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return c * x - s * y, s * x + c * y


@dataclass(slots=True)
class _Measurement:
    """One measurement waiting in EKF3's buffer for the fusion horizon to reach ``t_s``."""

    t_s: float
    kind: str  # "pos", "vel", "yaw", "gps", "compass"
    values: tuple[float, ...]
    noise: float
    reset: bool = False


@dataclass(slots=True)
class _ImuSample:
    """One IMU sample in the buffer, with the output state right after it was integrated."""

    t_s: float
    dt_s: float
    fx_m_s2: float  # horizontal specific force, body axes (forward, right)
    fy_m_s2: float
    lift_m_s2: float  # upward specific force (g - a_down)
    gyro_z_rad_s: float
    d_lean_n_rad: float  # what the x/y gyro errors turn the attitude by over dt_s, as lean
    d_lean_e_rad: float
    on_ground: bool  # the vehicle's land detector (EKF3 onGround: no horizontal accelerometer bias learning)
    output: tuple[float, ...]  # (pn, pe, vn, ve, yaw, lean_n, lean_e) at t_s
    corrections: tuple[float, ...]  # cumulative output corrections at t_s


class FakeEkf:
    """Call :meth:`predict` every physics step and :meth:`fuse_external` / :meth:`fuse_gps` on data.

    ``configure`` hands it the parameter-table values (:class:`EkfTuning`) whenever they change.
    """

    def __init__(self, config: EkfConfig, rng: np.random.Generator, tuning: EkfTuning | None = None):
        self.config = config
        self.tuning = tuning or EkfTuning()
        self._rng = rng
        self.origin: GeoOrigin | None = None
        self._normals = _NormalBlock(rng)
        vd_std = config.velocity_error_std_m_s
        self._vd_err_m_s = float(rng.normal(0.0, vd_std)) if vd_std > 0.0 else 0.0
        self._vd_err_dt_s = -1.0
        self._vd_err_ab = (1.0, 0.0)
        std = config.accel_bias_std_m_s2
        self.accel_bias_body_m_s2 = tuple(float(b) for b in rng.normal(0.0, std, 2)) if std > 0 else (0.0, 0.0)
        # The x/y gyros draw from a child generator: adding them leaves the other error sequences of a seed.
        gyro_rng = rng.spawn(1)[0]
        g_std = config.gyro_bias_std_rad_s
        self.gyro_bias_body_rad_s = (tuple(float(b) for b in gyro_rng.normal(0.0, g_std, 2)) if g_std > 0
                                     else (0.0, 0.0))
        self._gyro_normals = _NormalBlock(gyro_rng) if config.gyro_noise_rad_s_per_sqrt_hz > 0 else None
        self._learn_gyro_bias = config.learn_xy_gyro_bias
        self.reset()

    # ----------------------------------------------------------------- lifecycle

    def reset(self) -> None:
        """Power-on state (boot or reboot): no origin, no position, heading from the compass again."""
        self.origin = None
        self._t_s: float | None = None
        self._have_position = False
        #: The delayed filter runs (from the first IMU sample: EKF3 starts in constant-position mode).
        self._running = False
        self._next_const_pos_s = 0.0
        self._last_ext_t_s: float | None = None
        self._last_reset_counter: int | None = None
        self._last_ext_meas: tuple[float, float, float] | None = None
        self._anchor = (0.0, 0.0, 0.0)
        self._imu: deque[_ImuSample] = deque()
        self._pending: list[_Measurement] = []  # sorted by validity time
        # Delayed filter: per axis (position, velocity, lean, accel bias), one covariance for both axes. The
        # lean is the filter's attitude error itself (error-state: its attitude is truth + lean).
        # The accelerometer bias is in body axes (forward, right), as EKF3's delta-velocity bias states.
        # The x/y gyro bias is in body axes too (EKF3's delta-angle bias states 10-11).
        self._x = [0.0] * (2 * _N)  # pn, pe, vn, ve, lean_n, lean_e, bx, by, gx, gy
        self._p: tuple[complex, ...] = _diagonal((1.0, 1.0, 0.01, 0.01, 0.0))
        #: EKF3's on-ground inhibition of the horizontal accelerometer bias: the variance set aside, or None.
        self._bias_var_held: float | None = None
        self._t_h_s: float | None = None
        self._last_pos_pass_t_s: float | None = None
        self._last_vel_fuse_t_s: float | None = None
        # Output predictor (current time) and its PI integrators.
        self._out = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]  # pn, pe, vn, ve, yaw, lean_n, lean_e
        self._corr = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        self._integral = [0.0, 0.0, 0.0, 0.0]
        # Heading filter (delayed): yaw, gyro z bias, covariance.
        self._yaw_started = False
        self._yaw_aligned = False
        self._yaw = 0.0
        self._gyro_bias = 0.0
        self._q = (0.0, 0.0, 0.0)
        self._next_compass_s = 0.0
        # Vertical channel.
        self._baro_down_m: float | None = None
        self._ext_down_m: float | None = None
        self._true_velocity = (0.0, 0.0, 0.0)
        self._gps_ok = False
        self.resets_absorbed = 0
        self.resets_jumped = 0
        self.pos_fused = 0
        self.pos_rejected = 0
        self.pos_timeout_resets = 0
        self.vel_fused = 0
        self.vel_rejected = 0
        self.yaw_fused = 0
        self.yaw_rejected = 0
        #: (t_s, innovation N, innovation E, test ratio, fused) of the last external positions (diagnostics).
        self.pos_innovations: deque[tuple[float, float, float, float, bool]] = deque(maxlen=20_000)

    def configure(self, tuning: EkfTuning) -> None:
        """New parameter values (VISO_*, EK3_SRC1_*); a yaw-source change re-aligns the heading."""
        if tuning.yaw_source != self.tuning.yaw_source:
            self._yaw_aligned = tuning.yaw_source != EK3_SRC_EXTNAV and self._yaw_started
        self.tuning = tuning

    def set_origin(self, origin: GeoOrigin) -> bool:
        """Set the EKF origin once; False (and no change) when it is already set."""
        if self.origin is not None:
            return False
        self.origin = origin
        return True

    # ----------------------------------------------------------------- timing

    @property
    def horizon_s(self) -> float:
        """How far behind real time the filter runs: the IMU buffer EKF3 sizes for its slowest sensor
        (VISO_DELAY_MS or EK3_HGT_DELAY). A sample older than that is fused at the horizon, i.e. late."""
        return max(self.tuning.viso_delay_s, self.config.hgt_delay_s, self.config.ekf_dt_s)

    def ext_nav_assumed_age_s(self) -> float:
        """How old the filter takes an external sample to be when it fuses it: the corrections of
        :meth:`ext_nav_valid_time_s`, but no older than the horizon (EKF3 writeExtNavData: ``MAX(timeStamp_ms,
        imuDataDelayed.time_ms)``), so VISO_DELAY_MS = the true delay is exact when it is the longest delay."""
        return min(1.0 - self.ext_nav_valid_time_s(1.0), self.horizon_s)

    def ext_nav_valid_time_s(self, receive_t_s: float) -> float:
        """When ArduPilot takes an external-navigation sample received at ``receive_t_s`` to be valid."""
        if self.config.exact_timing:
            return receive_t_s
        return receive_t_s - self.config.ext_nav_timestamp_lag_s - self.tuning.viso_delay_s - 0.5 * self.config.ekf_dt_s

    # ----------------------------------------------------------------- measurements

    def _queue(self, m: _Measurement) -> None:
        """Into EKF3's sensor buffers: fused when the horizon reaches ``m.t_s`` (a late one at once)."""
        bisect.insort(self._pending, m, key=lambda x: x.t_s)
        if len(self._pending) > 256:
            del self._pending[0]

    def fuse_external(
        self,
        t_s: float,
        position_ned_m: tuple[float, float, float],
        reset_counter: int | None,
        viso_type: int,
        pos_err_m: float | None = None,
        yaw_rad: float | None = None,
        ang_err_rad: float | None = None,
    ) -> str:
        """An external-navigation position (and yaw) received at ``t_s``. Returns what happened (counters).

        ``"ignored"`` when VISO_TYPE is 0 or no origin is set yet (ArduPilot drops them), ``"init"`` for the
        first one (the filter starts there at once), ``"reset_absorbed"``/``"reset_jump"`` on a reset_counter
        change, else ``"fused"`` (queued for the fusion horizon, where the gate may still reject it).
        ``yaw_rad`` is fused when EK3_SRC1_YAW is 6.
        """
        if viso_type == 0 or self.origin is None:
            return "ignored"
        raw = (float(position_ned_m[0]), float(position_ned_m[1]), float(position_ned_m[2]))
        noise = floored_noise(pos_err_m or None, self.tuning.viso_pos_noise_m, 100.0)
        result = "fused"
        jump = False
        if not self._have_position:
            result = "init"
        elif reset_counter is not None and self._last_reset_counter is not None and (
            reset_counter != self._last_reset_counter
        ):
            if viso_type == 3 and self._last_ext_meas is not None:
                # VOXL backend: offset later samples by the jump, so the estimate does not see it.
                last = self._last_ext_meas
                self._anchor = (last[0] - raw[0], last[1] - raw[1], last[2] - raw[2])
                self.resets_absorbed += 1
                result = "reset_absorbed"
            else:
                self.resets_jumped += 1
                jump = True
                result = "reset_jump"
        meas = (raw[0] + self._anchor[0], raw[1] + self._anchor[1], raw[2] + self._anchor[2])
        self._last_ext_meas = meas
        self._last_reset_counter = reset_counter
        self._last_ext_t_s = t_s
        valid_t = self.ext_nav_valid_time_s(t_s)
        if result == "init":
            self._init_position(t_s, meas, noise)
        else:
            self._queue(_Measurement(valid_t, "pos", meas, noise, reset=jump))
        self._fuse_height(meas[2], init=result == "init")
        if yaw_rad is not None and math.isfinite(yaw_rad) and self.tuning.yaw_source == EK3_SRC_EXTNAV:
            self.fuse_external_yaw(t_s, yaw_rad, ang_err_rad)
        return result

    def fuse_external_yaw(self, t_s: float, yaw_rad: float, ang_err_rad: float | None = None) -> None:
        """External-navigation yaw received at ``t_s`` (EK3_SRC1_YAW=6). The first one aligns the heading.
        Its noise: the reported error floored at VISO_YAW_M_NSE, and at 5 deg (EKF3 writeExtNavData)."""
        noise = max(floored_noise(ang_err_rad or None, self.tuning.viso_yaw_noise_rad, 1.5), math.radians(5.0))
        if not self._yaw_aligned:
            self._align_yaw(wrap_angle_rad(yaw_rad), noise)
            return
        self._queue(_Measurement(self.ext_nav_valid_time_s(t_s), "yaw", (float(yaw_rad),), noise))

    def fuse_external_velocity(self, t_s: float, velocity_ned_m_s: tuple[float, float, float],
                               vel_err_m_s: float | None = None) -> bool:
        """External-navigation NED velocity received at ``t_s`` (ODOMETRY rotated, VISION_SPEED_ESTIMATE).
        Queued when EK3_SRC1_VELXY is 6 and the filter runs; returns whether it was taken."""
        if self.tuning.velxy_source != EK3_SRC_EXTNAV or not self._have_position or self.origin is None:
            return False
        if not all(math.isfinite(v) for v in velocity_ned_m_s[:2]):
            return False
        noise = floored_noise(vel_err_m_s or None, self.tuning.viso_vel_noise_m_s, 5.0)
        noise = max(noise, 0.05)
        self._queue(_Measurement(self.ext_nav_valid_time_s(t_s), "vel",
                                          (float(velocity_ned_m_s[0]), float(velocity_ned_m_s[1])), noise))
        return True

    def fuse_gps(self, position_ned_m: tuple[float, float, float]) -> None:
        """A GPS fix valid now (the fake's receiver has no delay); EK3_POSNE_M_NSE noise."""
        meas = (float(position_ned_m[0]), float(position_ned_m[1]), float(position_ned_m[2]))
        if not self._have_position:
            self._init_position(self._t_s or 0.0, meas, self.config.posne_m_nse_m)
        else:
            self._queue(_Measurement(self._t_s or 0.0, "gps", meas, self.config.posne_m_nse_m))
        self._gps_ok = True

    def gps_lost(self) -> None:
        self._gps_ok = False

    # ----------------------------------------------------------------- prediction

    def wants_compass(self, t_s: float) -> bool:
        """Whether :meth:`predict` at ``t_s`` fuses a compass heading (EK3_SRC1_YAW=1, every
        ``compass_interval_s``; the boot heading is taken from it too): callers compute it only then."""
        if not self._yaw_started:
            return True
        return self.tuning.yaw_source != EK3_SRC_EXTNAV and t_s >= self._next_compass_s

    def predict(
        self,
        dt_s: float,
        true_velocity_ned_m_s: tuple[float, float, float],
        t_s: float,
        baro_alt_m: float,
        *,
        accel_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0),
        gyro_yaw_rate_rad_s: float = 0.0,
        true_yaw_rad: float = 0.0,
        compass_yaw_rad: float | None = None,
        on_ground: bool = False,
    ) -> None:
        """One IMU sample over the ``dt_s`` ending at ``t_s``: output predictor, delayed filter, heading, height.

        ``accel_ned_m_s2`` and ``true_yaw_rad`` are the truth the accelerometer model reads (true
        acceleration in the body frame, plus bias and noise); ``gyro_yaw_rate_rad_s`` is the gyro's yaw rate
        (with its noise); ``compass_yaw_rad`` the AHRS/compass heading (EK3_SRC1_YAW=1); ``on_ground`` the
        vehicle's land detector (on the ground EKF3 does not learn the horizontal accelerometer bias). The true
        velocity only drives the vertical channel and :meth:`velocity_error`; the horizontal state never sees it.
        """
        cfg = self.config
        self._t_s = t_s
        self._true_velocity = (float(true_velocity_ned_m_s[0]), float(true_velocity_ned_m_s[1]),
                               float(true_velocity_ned_m_s[2]))
        if dt_s <= 0.0:
            self._predict_height(0.0, baro_alt_m, 0.0)
            return
        noise = self._normals.next()
        self._predict_height(dt_s, baro_alt_m, noise[2])
        if not self._yaw_started:
            self._start_yaw(true_yaw_rad if compass_yaw_rad is None else compass_yaw_rad)
        if not self._running:
            self._start_filter(t_s)
        if (compass_yaw_rad is not None and self.tuning.yaw_source != EK3_SRC_EXTNAV
                and t_s >= self._next_compass_s):
            self._next_compass_s = t_s + cfg.compass_interval_s
            self._queue(_Measurement(t_s, "compass", (float(compass_yaw_rad),), cfg.compass_yaw_noise_rad))
        fx, fy = self._accelerometer(accel_ned_m_s2, true_yaw_rad, dt_s, noise)
        lift = GRAVITY_M_S2 - float(accel_ned_m_s2[2])
        dln, dle = self._gyro_lean_increment(true_yaw_rad, dt_s)
        self._predict_output(dt_s, fx, fy, lift, gyro_yaw_rate_rad_s, dln, dle)
        self._imu.append(_ImuSample(t_s, dt_s, fx, fy, lift, float(gyro_yaw_rate_rad_s), dln, dle, on_ground,
                                    tuple(self._out), tuple(self._corr)))
        horizon_t = t_s - self.horizon_s
        while self._imu and self._imu[0].t_s <= horizon_t + 1e-9:
            self._advance_delayed(self._imu.popleft())

    def _accelerometer(self, accel_ned_m_s2: tuple[float, float, float], true_yaw_rad: float,
                       dt_s: float, noise: list[float]) -> tuple[float, float]:
        """Horizontal specific force in body axes as the IMU reads it: truth + bias + white noise."""
        c, s = math.cos(true_yaw_rad), math.sin(true_yaw_rad)
        an, ae = float(accel_ned_m_s2[0]), float(accel_ned_m_s2[1])
        fx = c * an + s * ae + self.accel_bias_body_m_s2[0]
        fy = -s * an + c * ae + self.accel_bias_body_m_s2[1]
        walk = self.config.dead_reckoning_walk_m_s_per_sqrt_s
        if walk > 0.0:
            scale = walk / math.sqrt(dt_s)
            fx += noise[0] * scale
            fy += noise[1] * scale
        return fx, fy

    def _gyro_lean_increment(self, true_yaw_rad: float, dt_s: float) -> tuple[float, float]:
        """What the x/y gyro errors (bias + white noise, body axes) turn the attitude by over ``dt_s``, as
        lean: the NED rotation error grows as R * gyro error (level body assumed for this small term)."""
        bx, by = self.gyro_bias_body_rad_s
        ex, ey = bx * dt_s, by * dt_s
        if self._gyro_normals is not None:
            n = self._gyro_normals.next()
            walk = self.config.gyro_noise_rad_s_per_sqrt_hz * math.sqrt(dt_s)
            ex += n[0] * walk
            ey += n[1] * walk
        if ex == 0.0 and ey == 0.0:
            return 0.0, 0.0
        phi_n, phi_e = body_to_ned_2d(ex, ey, true_yaw_rad)
        return -phi_e, phi_n

    def _predict_output(self, dt_s: float, fx: float, fy: float, lift: float, gyro_z: float, dln: float,
                        dle: float) -> None:
        """EKF3's output predictor: integrate the IMU at current time with the filter's bias estimates and
        the output attitude (heading and lean)."""
        o = self._out
        o[4] = wrap_angle_rad(o[4] + (gyro_z - self._gyro_bias) * dt_s)
        if not self._running:
            return
        o[5] += dln
        o[6] += dle
        an, ae = body_to_ned_2d(fx - self._x[6], fy - self._x[7], o[4])
        if self._learn_gyro_bias:
            rate = gyro_bias_lean_rate(complex(self._x[8], self._x[9]), o[4])
            o[5] -= rate.real * dt_s
            o[6] -= rate.imag * dt_s
        an += lift * o[5]
        ae += lift * o[6]
        vn0, ve0 = o[2], o[3]
        o[2] = vn0 + an * dt_s
        o[3] = ve0 + ae * dt_s
        o[0] += 0.5 * (vn0 + o[2]) * dt_s
        o[1] += 0.5 * (ve0 + o[3]) * dt_s

    def _advance_delayed(self, imu: _ImuSample) -> None:
        """The filter at the fusion horizon takes one IMU sample, fuses what became due, then the output
        predictor is corrected towards it."""
        cfg = self.config
        dt = imu.dt_s
        self._t_h_s = imu.t_s
        # Heading.
        self._yaw = wrap_angle_rad(self._yaw + (imu.gyro_z_rad_s - self._gyro_bias) * dt)
        q00, q01, q11 = self._q
        qy = cfg.gyro_p_nse_rad_s**2 * cfg.ekf_dt_s * dt
        qb = cfg.gbias_p_nse_rad_s2**2 * cfg.ekf_dt_s * dt
        self._q = (q00 - 2.0 * dt * q01 + dt * dt * q11 + qy, q01 - dt * q11, q11 + qb)
        # Horizontal: the specific force rotated with the filter's attitude (its yaw and its lean).
        if self._running:
            x = self._x
            lift = imu.lift_m_s2
            an, ae = body_to_ned_2d(imu.fx_m_s2 - x[6], imu.fy_m_s2 - x[7], self._yaw)
            an += lift * x[4]
            ae += lift * x[5]
            x[0] += x[2] * dt + 0.5 * an * dt * dt
            x[1] += x[3] * dt + 0.5 * ae * dt * dt
            x[2] += an * dt
            x[3] += ae * dt
            x[4] += imu.d_lean_n_rad
            x[5] += imu.d_lean_e_rad
            if self._learn_gyro_bias:
                rate = gyro_bias_lean_rate(complex(x[8], x[9]), self._yaw)
                x[4] -= rate.real * dt
                x[5] -= rate.imag * dt
            q_vel = (cfg.acc_p_nse_m_s2**2 + cfg.unmodelled_accel_noise_m_s2**2) * cfg.ekf_dt_s * dt
            q_lean = cfg.gyro_p_nse_rad_s**2 * cfg.ekf_dt_s * dt
            q_bias = cfg.abias_p_nse_m_s3**2 * cfg.ekf_dt_s * dt
            q_gbias = cfg.gbias_p_nse_rad_s2**2 * cfg.ekf_dt_s * dt if self._learn_gyro_bias else 0.0
            self._p = predict_ekf_covariance(self._p, dt, lift, complex(math.cos(self._yaw), math.sin(self._yaw)),
                                             q_vel, q_lean, q_bias, q_gbias)
            self._inhibit_bias_on_ground(imu.on_ground)
            if not self._have_position and imu.t_s + 1e-9 >= self._next_const_pos_s:
                self._fuse_constant_position(imu.on_ground)
        while self._pending and self._pending[0].t_s <= imu.t_s + 1e-9:
            self._fuse(self._pending.pop(0), imu.t_s)
        self._correct_output(imu)

    def _inhibit_bias_on_ground(self, on_ground: bool) -> None:
        """EKF3 CovariancePrediction: on the ground the horizontal accelerometer bias is not observable, so it
        is not learnt: its variance is set aside and its correlations zeroed (no gain), and the variance is
        put back once airborne (dvelBiasAxisInhibit / dvelBiasAxisVarPrev)."""
        if on_ground:
            if self._bias_var_held is None:
                self._bias_var_held = self._p[_UT[3][3]].real
            self._p = _reset_states(self._p, {3: self._bias_var_held})
        elif self._bias_var_held is not None:
            p = list(self._p)
            p[_UT[3][3]] = complex(self._bias_var_held, 0.0)
            self._p = tuple(p)
            self._bias_var_held = None

    def _correct_output(self, imu: _ImuSample) -> None:
        """EKF3 calcOutputStates: PI feedback of (filter - output at the same time) into the output history."""
        cfg = self.config
        dt = imu.dt_s
        corr = self._corr
        past = [imu.output[i] + (corr[i] - imu.corrections[i]) for i in range(7)]
        att_gain = 0.5 / max(self.horizon_s, dt) * dt
        dyaw = wrap_angle_rad(self._yaw - past[4]) * att_gain
        self._out[4] = wrap_angle_rad(self._out[4] + dyaw)
        corr[4] += dyaw
        if not self._running:
            return
        for i in (5, 6):
            c = (self._x[i - 1] - past[i]) * att_gain
            self._out[i] += c
            corr[i] += c
        tau = min(max(cfg.tau_output_s, 0.1), 0.5)
        gain = dt / tau
        for i in range(4):
            err = self._x[i] - past[i]
            self._integral[i] += err * dt
            c = err * gain + self._integral[i] * 0.1 * dt / (tau * tau)
            self._out[i] += c
            corr[i] += c

    # ----------------------------------------------------------------- fusion at the horizon

    def _fuse(self, m: _Measurement, t_h_s: float) -> None:
        if m.kind in ("yaw", "compass"):
            self._fuse_yaw(m.values[0], m.noise)
            return
        if not self._have_position:
            return
        if m.kind == "vel":
            self._fuse_velocity(m.values, m.noise, t_h_s)
            return
        if m.reset:
            self._reset_position(m.values[0], m.values[1], self._p[0].real)
            self._last_pos_pass_t_s = t_h_s
            return
        self._fuse_position(m.values, m.noise, t_h_s)

    def _fuse_position(self, values: tuple[float, ...], noise_m: float, t_h_s: float) -> None:
        """FuseVelPosNED for a horizontal position: gate, fuse, or reset after posRetryTime without a pass."""
        cfg = self.config
        x = self._x
        r = noise_m * noise_m
        inn_n, inn_e = values[0] - x[0], values[1] - x[1]
        var = self._p[0].real + r
        ratio = (inn_n * inn_n + inn_e * inn_e) / (gate_sigma(cfg.pos_i_gate) ** 2 * 2.0 * var)
        passed = ratio < 1.0
        if passed:
            self._last_pos_pass_t_s = t_h_s
        vel_aiding = self._last_vel_fuse_t_s is not None and t_h_s - self._last_vel_fuse_t_s < 1.0
        retry_s = cfg.pos_retry_use_vel_s if vel_aiding else cfg.pos_retry_no_vel_s
        last = self._last_pos_pass_t_s if self._last_pos_pass_t_s is not None else t_h_s
        self.pos_innovations.append((t_h_s, inn_n, inn_e, ratio, passed))
        if not passed and t_h_s - last > retry_s:
            self._reset_position(values[0], values[1], (0.5 * cfg.glitch_rad_m) ** 2)
            self._last_pos_pass_t_s = t_h_s
            self.pos_timeout_resets += 1
            return
        if not passed:
            self.pos_rejected += 1
            return
        k, _, self._p = fuse_ekf_covariance(self._p, 0, r)
        self._apply_gain(k, inn_n, inn_e)
        self.pos_fused += 1

    def _fuse_constant_position(self, on_ground: bool) -> None:
        """AID_NONE: the synthetic measurement of the last known position (EKF3 SelectVelPosFusion, every
        ``const_pos_interval_s``), 0.5 m noise on the ground, EK3_NOAID_M_NSE in the air. A vehicle at rest
        levels the tilt on it and, through the tilt's drift, learns the x/y gyro bias."""
        cfg = self.config
        self._next_const_pos_s += cfg.const_pos_interval_s
        noise_m = cfg.const_pos_noise_ground_m if on_ground else cfg.noaid_m_nse_m
        # The last known position is the start (0, 0): the fake never falls back from absolute aiding.
        inn_n, inn_e = -self._x[0], -self._x[1]
        k, _, self._p = fuse_ekf_covariance(self._p, 0, noise_m * noise_m)
        self._apply_gain(k, inn_n, inn_e)

    def _fuse_velocity(self, values: tuple[float, ...], noise_m_s: float, t_h_s: float) -> None:
        cfg = self.config
        x = self._x
        r = noise_m_s * noise_m_s
        inn_n, inn_e = values[0] - x[2], values[1] - x[3]
        var = self._p[_UT[1][1]].real + r
        ratio = (inn_n * inn_n + inn_e * inn_e) / (gate_sigma(cfg.vel_i_gate) ** 2 * 2.0 * var)
        if ratio >= 1.0:
            self.vel_rejected += 1
            return
        k, _, self._p = fuse_ekf_covariance(self._p, 1, r)
        self._apply_gain(k, inn_n, inn_e)
        self._last_vel_fuse_t_s = t_h_s
        self.vel_fused += 1

    def _apply_gain(self, k: tuple[complex, ...], inn_n: float, inn_e: float) -> None:
        """The correction, both axes as one complex number (:func:`fuse_ekf_covariance`). The lean's share
        is the tilt the innovation is explained by: the filter's attitude error changes by what the
        correction does to its attitude. The bias correction is in body axes."""
        x = self._x
        lim = self.config.acc_bias_lim_m_s2
        inn = complex(inn_n, inn_e)
        for i in range(3):
            c = k[i] * inn
            x[2 * i] += c.real
            x[2 * i + 1] += c.imag
        c = k[3] * inn
        x[6] = min(max(x[6] + c.real, -lim), lim)
        x[7] = min(max(x[7] + c.imag, -lim), lim)
        c = k[4] * inn
        x[8] = min(max(x[8] + c.real, -GYRO_BIAS_LIMIT_RAD_S), GYRO_BIAS_LIMIT_RAD_S)
        x[9] = min(max(x[9] + c.imag, -GYRO_BIAS_LIMIT_RAD_S), GYRO_BIAS_LIMIT_RAD_S)

    def _reset_position(self, north_m: float, east_m: float, variance_m2: float) -> None:
        """ResetPositionNE: the filter jumps to the measurement and the output history moves with it."""
        dn, de = north_m - self._x[0], east_m - self._x[1]
        self._x[0], self._x[1] = north_m, east_m
        self._p = _reset_states(self._p, {0: variance_m2})
        for i, delta in ((0, dn), (1, de)):
            self._out[i] += delta
            self._corr[i] += delta
            self._integral[i] = 0.0

    def _fuse_yaw(self, yaw_rad: float, noise_rad: float) -> None:
        """fuseEulerYaw: one heading measurement against (yaw, gyro bias), with EK3_YAW_I_GATE."""
        r = noise_rad * noise_rad
        q00, q01, q11 = self._q
        inn = wrap_angle_rad(yaw_rad - self._yaw)
        s = q00 + r
        if inn * inn / (gate_sigma(self.config.yaw_i_gate) ** 2 * s) >= 1.0:
            self.yaw_rejected += 1
            return
        k0, k1 = q00 / s, q01 / s
        self._yaw = wrap_angle_rad(self._yaw + k0 * inn)
        self._gyro_bias = min(max(self._gyro_bias + k1 * inn, -GYRO_BIAS_LIMIT_RAD_S), GYRO_BIAS_LIMIT_RAD_S)
        self._q = (q00 - q00 * q00 / s, q01 - q00 * q01 / s, q11 - q01 * q01 / s)
        self.yaw_fused += 1

    # ----------------------------------------------------------------- starting states

    def _start_filter(self, t_s: float) -> None:
        """EKF3 start (InitialiseFilterBootstrap, CovarianceInit): the tilt levelled on the accelerometer
        with 0.1 rad uncertainty, the biases at zero with their initial uncertainties, the position at the
        last known one (0, 0) in constant-position mode."""
        cfg = self.config
        self._running = True
        lean_n, lean_e = self._levelled_lean()
        self._x = [0.0, 0.0, 0.0, 0.0, lean_n, lean_e, 0.0, 0.0, 0.0, 0.0]
        bias0 = 0.2 * cfg.acc_bias_lim_m_s2
        gbias0 = cfg.gyro_bias_init_std_rad_s if self._learn_gyro_bias else 0.0
        self._p = _diagonal((cfg.const_pos_noise_ground_m**2, cfg.velne_m_nse_m_s**2, cfg.tilt_init_std_rad**2,
                             bias0 * bias0, gbias0 * gbias0))
        self._next_const_pos_s = t_s
        self._bias_var_held = None
        self._out[0:4] = [0.0, 0.0, 0.0, 0.0]
        self._out[5:7] = [lean_n, lean_e]
        self._corr[0:4] = [0.0, 0.0, 0.0, 0.0]
        self._corr[5:7] = [0.0, 0.0]
        self._integral = [0.0, 0.0, 0.0, 0.0]

    def _init_position(self, t_s: float, meas: tuple[float, float, float], noise_m: float) -> None:
        """The first position (AID_NONE to AID_ABSOLUTE): position and velocity reset to it at rest (EKF3
        ResetPosition/ResetVelocity: their rows and columns of the covariance zeroed, their variances set);
        the tilt and the biases go on with what the constant-position mode learnt."""
        cfg = self.config
        if not self._running:
            self._start_filter(t_s)
        self._have_position = True
        dn, de = meas[0] - self._x[0], meas[1] - self._x[1]
        self._x[0:4] = [meas[0], meas[1], 0.0, 0.0]
        self._p = _reset_states(self._p, {0: noise_m * noise_m, 1: cfg.velne_m_nse_m_s**2})
        self._out[0:4] = [meas[0], meas[1], 0.0, 0.0]
        self._corr[0:4] = [0.0, 0.0, 0.0, 0.0]
        self._integral = [0.0, 0.0, 0.0, 0.0]
        self._last_pos_pass_t_s = t_s
        # The output history moves with the reset (older samples are compared against the new start).
        for imu in self._imu:
            o, c = imu.output, imu.corrections
            imu.output = (o[0] + dn, o[1] + de, 0.0, 0.0, *o[4:])
            imu.corrections = (0.0, 0.0, 0.0, 0.0, *c[4:])
        self._pending = [m for m in self._pending if m.kind in ("yaw", "compass")]

    def _levelled_lean(self) -> tuple[float, float]:
        """The tilt error of an attitude levelled on the accelerometer at rest (EKF3's alignment, and what its
        constant-position mode holds before the first position): the tilt that cancels the accelerometer
        bias, ``-bias_ned / g``."""
        bn, be = body_to_ned_2d(*self.accel_bias_body_m_s2, self._yaw)
        return -bn / GRAVITY_M_S2, -be / GRAVITY_M_S2

    def _start_yaw(self, yaw_rad: float) -> None:
        """Boot heading: the compass's. Aligned at once unless the yaw source is external navigation."""
        self._yaw_started = True
        self._yaw = self._out[4] = wrap_angle_rad(yaw_rad)
        self._gyro_bias = 0.0
        self._q = (self.config.compass_yaw_noise_rad**2, 0.0, self.config.gyro_bias_init_std_rad_s**2)
        self._yaw_aligned = self.tuning.yaw_source != EK3_SRC_EXTNAV

    def _align_yaw(self, yaw_rad: float, noise_rad: float) -> None:
        """First external yaw (EK3_SRC1_YAW=6): filter and output heading jump to it ("yaw aligned")."""
        delta = wrap_angle_rad(yaw_rad - self._yaw)
        self._yaw = yaw_rad
        self._out[4] = wrap_angle_rad(self._out[4] + delta)
        self._corr[4] += delta
        self._gyro_bias = 0.0
        self._q = (noise_rad * noise_rad, 0.0, self.config.gyro_bias_init_std_rad_s**2)
        self._yaw_started = True
        self._yaw_aligned = True
        self._pending = [m for m in self._pending if m.kind != "yaw"]

    # ----------------------------------------------------------------- height (not in the filter)

    def _predict_height(self, dt_s: float, baro_alt_m: float, normal: float) -> None:
        """Baro height through a complementary filter with the inertial vertical motion, as before.

        The barometer's white noise is smoothed by the inertial prediction (as in the real EKF), its
        drift and bias are not: those are what a vision altitude estimate must cope with. The vertical
        velocity error is a Gauss-Markov process (``velocity_error_std_m_s``, ``velocity_error_tau_s``).
        """
        cfg = self.config
        if dt_s > 0.0 and cfg.velocity_error_std_m_s > 0.0:
            if dt_s != self._vd_err_dt_s:
                a = math.exp(-dt_s / cfg.velocity_error_tau_s)
                self._vd_err_dt_s = dt_s
                self._vd_err_ab = (a, cfg.velocity_error_std_m_s * math.sqrt(1.0 - a * a))
            a, b = self._vd_err_ab
            self._vd_err_m_s = a * self._vd_err_m_s + b * normal
        vd = self._true_velocity[2] + self._vd_err_m_s
        if self._baro_down_m is None:
            self._baro_down_m = -baro_alt_m
        else:
            self._baro_down_m += vd * dt_s
            self._baro_down_m += (-baro_alt_m - self._baro_down_m) * min(1.0, dt_s / self.config.baro_tau_s)
        if self._ext_down_m is not None:
            self._ext_down_m += vd * dt_s

    def _fuse_height(self, down_m: float, init: bool) -> None:
        """EK3_SRC1_POSZ=6: the external height, pulled part of the way per sample."""
        if init or self._ext_down_m is None:
            self._ext_down_m = down_m
        else:
            self._ext_down_m += self.config.ext_height_gain * (down_m - self._ext_down_m)

    # ----------------------------------------------------------------- outputs

    def position_ned_m(self) -> tuple[float, float]:
        """The reported horizontal position (output predictor)."""
        return self._out[0], self._out[1]

    def velocity_ned_m_s(self) -> tuple[float, float, float]:
        """The reported velocity: output predictor horizontally, the baro/inertial channel vertically."""
        vd = self._true_velocity[2] + self._vd_err_m_s
        if not self._have_position:
            return self._true_velocity[0], self._true_velocity[1], vd
        return self._out[2], self._out[3], vd

    def velocity_error(self) -> np.ndarray:
        """EKF velocity minus true velocity (the velocity loop flies on the EKF's belief)."""
        vn, ve, vd = self.velocity_ned_m_s()
        t = self._true_velocity
        return np.array([vn - t[0], ve - t[1], vd - t[2]])

    @property
    def yaw_rad(self) -> float | None:
        """The reported heading (output predictor), None before the first :meth:`predict`."""
        return self._out[4] if self._yaw_started else None

    @property
    def yaw_aligned(self) -> bool:
        return self._yaw_started and self._yaw_aligned

    @property
    def gyro_bias_rad_s(self) -> float:
        return self._gyro_bias

    @property
    def accel_bias_estimate_ned_m_s2(self) -> tuple[float, float]:
        return body_to_ned_2d(self._x[6], self._x[7], self._yaw)

    @property
    def accel_bias_estimate_body_m_s2(self) -> tuple[float, float]:
        return self._x[6], self._x[7]

    @property
    def has_position(self) -> bool:
        """The filter has had its first position (it left the constant-position mode)."""
        return self._have_position

    @property
    def tilt_sd_rad(self) -> float:
        """The filter's own tilt (lean) uncertainty, one sigma per axis."""
        return math.sqrt(self._p[_UT[2][2]].real)

    @property
    def xy_gyro_bias_sd_rad_s(self) -> float:
        """Its x/y gyro bias uncertainty, one sigma per axis."""
        return math.sqrt(self._p[_UT[4][4]].real)

    @property
    def xy_gyro_bias_estimate_body_rad_s(self) -> tuple[float, float]:
        """The learnt x/y gyro bias (forward, right; rad/s); zeros with ``learn_xy_gyro_bias`` off."""
        return self._x[8], self._x[9]

    def lean_rad(self) -> tuple[float, float]:
        """The reported attitude's tilt error (output predictor): how far its up axis leans towards north /
        east of the true one. Before the first IMU sample: the levelled attitude's."""
        if not self._running:
            return self._levelled_lean()
        return self._out[5], self._out[6]

    def attitude_error_rad(self, true_pitch_rad: float, true_yaw_rad: float) -> tuple[float, float]:
        """(roll, pitch) error of the reported attitude (ATTITUDE) at the true pitch and yaw: the lean as ZYX
        Euler errors (:func:`euler_error_from_lean`)."""
        return euler_error_from_lean(*self.lean_rad(), true_pitch_rad, true_yaw_rad)

    def ext_nav_healthy(self, t_s: float) -> bool:
        return self._last_ext_t_s is not None and (t_s - self._last_ext_t_s) <= self.config.ext_nav_timeout_s

    def horizontal_valid(self, t_s: float, posxy_source: int) -> bool:
        if self.origin is None or not self._have_position:
            return False
        if posxy_source == EK3_SRC_GPS:
            return self._gps_ok
        if posxy_source == EK3_SRC_EXTNAV:
            if self._last_ext_t_s is None:
                return False
            return (t_s - self._last_ext_t_s) <= self.config.dead_reckoning_limit_s
        return False

    def snapshot(
        self,
        t_s: float,
        true_velocity_ned_m_s: tuple[float, float, float],
        baro_alt_m: float,
        gps_down_m: float | None,
        ahrs_yaw_rad: float,
        true_yaw_rad: float,
        posxy_source: int,
        posz_source: int,
        yaw_source: int,
    ) -> EkfSnapshot:
        """The report at ``t_s``. ``ahrs_yaw_rad`` is the heading before the first prediction; the true
        velocity and yaw are not used for anything the daemon sees (kept for the callers' signature)."""
        h_valid = self.horizontal_valid(t_s, posxy_source)
        if posz_source == EK3_SRC_EXTNAV and self._have_position and self._ext_down_m is not None:
            down = self._ext_down_m
        elif posz_source == EK3_SRC_GPS and gps_down_m is not None:
            down = gps_down_m
        else:
            down = -baro_alt_m if self._baro_down_m is None else self._baro_down_m
        v_valid = posz_source == EK3_SRC_BARO or (posz_source == EK3_SRC_GPS and gps_down_m is not None) or (
            posz_source == EK3_SRC_EXTNAV and h_valid
        )
        if self._t_s is None:
            self._true_velocity = (float(true_velocity_ned_m_s[0]), float(true_velocity_ned_m_s[1]),
                                   float(true_velocity_ned_m_s[2]))
        vn, ve, vd = self.velocity_ned_m_s()
        yaw = self.yaw_rad
        if yaw is None:
            yaw = ahrs_yaw_rad
        healthy = self.ext_nav_healthy(t_s)
        aligned = self.yaw_aligned if yaw_source == EK3_SRC_EXTNAV else True
        flags = _FLAG_ATTITUDE if aligned else 0
        if v_valid:
            flags |= _FLAGS_VERTICAL
        if h_valid:
            flags |= _FLAGS_HORIZONTAL
            if self.origin is not None:
                flags |= _FLAGS_ABSOLUTE
        elif not self._have_position:
            flags |= _FLAG_CONST_POS
        # Variance grows while dead-reckoning; ArduPilot's failsafe threshold is 0.8.
        if self._last_ext_t_s is not None and posxy_source == EK3_SRC_EXTNAV:
            age_s = max(0.0, t_s - self._last_ext_t_s - self.config.ext_nav_timeout_s)
            variance = min(1.5, 0.1 + age_s / max(self.config.dead_reckoning_limit_s, 1e-3))
        else:
            variance = 0.1 if h_valid else 1.0
        north, east = self.position_ned_m()
        lean_n, lean_e = self.lean_rad()
        return EkfSnapshot(
            horizontal_valid=h_valid,
            vertical_valid=v_valid,
            ext_nav_healthy=healthy,
            north_m=float(north),
            east_m=float(east),
            down_m=float(down),
            vn_m_s=float(vn),
            ve_m_s=float(ve),
            vd_m_s=float(vd),
            yaw_rad=float(yaw),
            flags=int(flags),
            pos_horiz_variance=variance,
            lean_n_rad=float(lean_n),
            lean_e_rad=float(lean_e),
        )
