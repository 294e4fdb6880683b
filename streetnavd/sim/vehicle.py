"""Multicopter airframe of the fake autopilot, with ArduCopter's horizontal and attitude control.

Two models, chosen by :attr:`VehicleConfig.dynamics`:

``"arducopter"`` (the default) follows the structure of ArduCopter's controllers as far as it shapes
the response, with their parameter names and SITL defaults, and is fitted to real ArduCopter SITL
(``tools/fit_dynamics.py``, ``docs/images/dynamics-fit.png``):

- AC_PosControl::input_vel_accel_xy: the commanded velocity is shaped by ``shape_vel_accel_xy``
  (square-root controller on the velocity error, acceleration limit WPNAV_ACCEL, jerk limit
  PSC_JERK_XY) into a desired velocity and acceleration; a position target is integrated from them
  (``update_pos_vel_accel_xy``), and neither grows in a direction where the lean limit binds;
- AC_PosControl::update_xy_controller: position error -> velocity correction (PSC_POSXY_P,
  square-root limited), velocity error -> acceleration (AC_PID_2D with PSC_VELXY_P/I/D, IMAX and the
  FLTE/FLTD filters), plus the desired acceleration as feed-forward; limited to the acceleration
  ANGLE_MAX gives (``limit_accel_xy``) and turned into lean angles (``accel_to_lean_angles``);
- AC_AttitudeControl: the attitude target follows the lean angles and the heading through
  ``input_shaping_angle`` (ATC_INPUT_TC, ATC_ACCEL_R/P/Y_MAX, yaw rate ATC_SLEW_YAW); the body
  follows the target through the angle P (ATC_ANG_*_P) and a first-order rate loop whose time
  constants are fitted (the rate PIDs and motors of SITL's airframe);
- WP_YAW_BEHAVIOR: with :attr:`MotionCommand.yaw_follows_travel` the heading target is the direction
  of the *shaped* velocity once it exceeds 5 % of WPNAV_SPEED (AC_PosControl::calculate_yaw_and_rate_yaw),
  so the nose starts turning about 0.6 s after a velocity step, as on ArduCopter;
- the controllers act on what the EKF believes: :meth:`Vehicle.step` takes the EKF's velocity error
  and position error (EKF minus truth), so a wrong estimate moves the true vehicle;
- the air pushes back with linear plus quadratic drag on the air-relative velocity (fitted: 12 deg
  of lean at 5 m/s, 30 deg at 10 m/s), so a 5 -> 10 m/s step saturates the lean as in SITL.

``"ideal"`` is the earlier kinematic stand-in, kept exactly for tests that measure it: horizontal
velocity follows the command through a first-order loop whose small-step 90 % rise time is
``velocity_t90_s``, with acceleration and jerk limits; the tilt that gives the asked-for force
follows its demand with a lag and a rate limit; linear drag, which the loop learns slowly
(``wind_learn_tau_s``); yaw follows a target angle (rate- and acceleration-limited) or a rate.

Common to both:

- a multicopter accelerates by tilting its thrust, so roll and pitch are *outputs*, clamped at
  ``tilt_max_rad`` (ANGLE_MAX); the force that acts comes from the tilt actually reached;
- on top of the controlled attitude sits an attitude wobble (``vibration_peak_rad``, about 7 deg
  by default as in the paper's simulation; SITL has none): a sum of incommensurate sinusoids with
  seeded phases, so it is smooth, deterministic per seed and reaches close to its peak within a minute;
- vertical velocity follows its command with its own lag and acceleration limit; the ground stops
  the vehicle; with the motors off it falls.

Everything here is pure: :meth:`Vehicle.step` advances the state by ``dt_s`` given a command and the
wind, and nothing reads a clock, a socket or a global random state.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np

from streetnavd.core.geometry import Pose, rotation_ned_from_body, wrap_angle_rad

G_M_S2 = 9.80665
LN_10 = math.log(10.0)


#: The values :attr:`VehicleConfig.dynamics` accepts.
DYNAMICS_MODELS = ("arducopter", "ideal")


@dataclass(frozen=True)
class VehicleConfig:
    """Airframe limits and response times; defaults resemble a 2-3 kg quadcopter on ArduPilot.

    Fields named after an ArduPilot parameter are that parameter in SI units with the value real
    ArduCopter SITL (V4.7.0-dev) read back; the ``*_tau_s`` and drag fields of the "arducopter" model
    stand for SITL's airframe and are fitted by ``tools/fit_dynamics.py``.
    """

    #: "arducopter" (AC_PosControl + AC_AttitudeControl structure, fitted to SITL) or "ideal" (the
    #: earlier first-order velocity loop, kept for the tests that measure it).
    dynamics: str = "arducopter"
    #: ("ideal") Time for a small horizontal velocity step (limits inactive) to reach 90 % of its size.
    velocity_t90_s: float = 1.5
    #: The same for vertical velocity (both models: the vertical axis is first-order in both).
    vertical_t90_s: float = 0.8
    #: ("ideal") Horizontal acceleration and jerk limits of the velocity loop.
    accel_max_m_s2: float = 3.0
    jerk_max_m_s3: float = 15.0
    accel_z_max_m_s2: float = 2.5
    #: ArduPilot ANGLE_MAX default (30 deg): the lean limit of both models.
    tilt_max_rad: float = math.radians(30.0)
    #: ("ideal") Tilt rate limit and lag of the attitude loop behind its demand.
    tilt_rate_max_rad_s: float = math.radians(90.0)
    tilt_tau_s: float = 0.1
    #: ArduPilot ATC_SLEW_YAW default (60 deg/s) bounds how fast a yaw target is approached (both).
    yaw_rate_max_rad_s: float = math.radians(60.0)
    #: ("ideal") Yaw acceleration limit and time constant.
    yaw_accel_max_rad_s2: float = math.radians(180.0)
    yaw_tau_s: float = 0.3
    #: Linear drag: acceleration per m/s of air-relative speed (both models; "ideal": 10 m/s cruise ->
    #: ~14 deg of tilt; "arducopter" adds ``drag_quadratic_per_m``).
    drag_per_s: float = 0.25
    #: ("ideal") How fast the velocity loop learns a steady wind (integrator time constant).
    wind_learn_tau_s: float = 1.5
    #: Peak of the roll/pitch wobble added to the controlled attitude while airborne.
    vibration_peak_rad: float = math.radians(7.0)
    #: Frequencies of the wobble components (Hz) for roll; pitch uses them scaled by 1.13.
    vibration_freqs_hz: tuple[float, ...] = (0.37, 0.83, 1.9)
    vibration_weights: tuple[float, ...] = (0.5, 0.3, 0.2)
    #: Height of the ground plane in NED (down is positive, so 0 = the origin's plane).
    ground_down_m: float = 0.0
    fall_speed_max_m_s: float = 25.0

    # ---- "arducopter" dynamics only -----------------------------------------------------------
    #: WPNAV_ACCEL (250 cm/s/s): acceleration limit of the shaped velocity target (GUIDED, AUTO).
    wpnav_accel_m_s2: float = 2.5
    #: PSC_JERK_XY (5 m/s^3): jerk limit of the shaped velocity target.
    psc_jerk_xy_m_s3: float = 5.0
    #: PSC_POSXY_P (1/s): position error -> velocity correction.
    psc_posxy_p_per_s: float = 1.0
    #: PSC_VELXY_P (1/s): velocity error -> acceleration.
    psc_velxy_p_per_s: float = 2.0
    #: PSC_VELXY_I (1/s^2): integral of the velocity error; it learns drag and wind.
    psc_velxy_i_per_s2: float = 1.0
    #: PSC_VELXY_D (dimensionless, s * 1/s): SITL reads back 0.25.
    psc_velxy_d: float = 0.25
    #: PSC_VELXY_IMAX (1000 cm/s/s): bound of the integrator.
    psc_velxy_imax_m_s2: float = 10.0
    #: PSC_VELXY_FLTE (Hz): low-pass on the velocity error.
    psc_velxy_flte_hz: float = 5.0
    #: PSC_VELXY_FLTD (Hz): low-pass on its derivative.
    psc_velxy_fltd_hz: float = 5.0
    #: Shaped speed above which the heading follows the travel direction: 5 % of WPNAV_SPEED
    #: (1000 cm/s), as AC_PosControl::calculate_yaw_and_rate_yaw.
    yaw_follow_min_speed_m_s: float = 0.5
    #: ATC_INPUT_TC (s): time constant of the attitude input shaping.
    atc_input_tc_s: float = 0.15
    #: ATC_ACCEL_R_MAX / ATC_ACCEL_P_MAX (110000 cdeg/s/s): roll/pitch target acceleration limit.
    atc_accel_rp_max_rad_s2: float = math.radians(1100.0)
    #: ATC_ACCEL_Y_MAX (27000 cdeg/s/s): yaw target acceleration limit.
    atc_accel_y_max_rad_s2: float = math.radians(270.0)
    #: ATC_ANG_RLL_P / ATC_ANG_PIT_P / ATC_ANG_YAW_P (1/s): attitude error -> body rate.
    atc_ang_p_per_s: float = 4.5
    #: Lag of the roll/pitch rate loop + motors behind the rate demand (fitted: SITL's dataflash ATT
    #: shows the lean a few hundredths of a second behind its target; the step delays fit at 0.05 s).
    rate_tau_rp_s: float = 0.05
    #: ATC_RAT_YAW_FLTE (Hz): low-pass on the yaw rate error, ahead of the yaw rate loop.
    atc_rat_yaw_flte_hz: float = 2.5
    #: Yaw angular acceleration per rad/s of (filtered) yaw rate error: ATC_RAT_YAW_P times SITL's
    #: yaw authority (fitted with the two below on SITL's yaw steps and turns: 70 deg/s peak against
    #: the 60 deg/s slew, 4.5 % overshoot, the yaw 5-10 deg behind its target while slewing).
    yaw_rate_gain_per_s: float = 4.0
    #: Yaw damping of the airframe (rotor drag against any yaw rotation; 1/s): with it the P-only
    #: rate loop reaches ~70 % of its demand, so the angle error, not the rate, carries the turn.
    yaw_damping_per_s: float = 2.0
    #: The most yaw acceleration the motors give (yaw torque comes from motor drag, so it is small).
    yaw_accel_airframe_max_rad_s2: float = math.radians(230.0)
    #: Quadratic air drag (acceleration per (m/s)^2 of air-relative speed), on top of ``drag_per_s``
    #: (fitted: SITL leans 12 deg at 5 m/s and 29.8 deg at 10 m/s; linear drag alone cannot do both).
    drag_quadratic_per_m: float = 0.031
    #: A step of the EKF's position error larger than this in one physics step is an EKF position
    #: reset (VISO reset, gate timeout, lane switch), not a correction: the position target moves
    #: with it, as AC_PosControl::handle_ekf_xy_reset does (ArduPilot reads the reset's size from the
    #: EKF; the airframe, told only the error, infers it from the jump).
    ekf_reset_jump_m: float = 1.0

    def __post_init__(self) -> None:
        if self.dynamics not in DYNAMICS_MODELS:
            raise ValueError(f"VehicleConfig.dynamics must be one of {DYNAMICS_MODELS}, got {self.dynamics!r}")
        positive = (
            "velocity_t90_s",
            "vertical_t90_s",
            "accel_max_m_s2",
            "jerk_max_m_s3",
            "accel_z_max_m_s2",
            "tilt_max_rad",
            "tilt_rate_max_rad_s",
            "tilt_tau_s",
            "yaw_rate_max_rad_s",
            "yaw_accel_max_rad_s2",
            "yaw_tau_s",
            "wind_learn_tau_s",
            "fall_speed_max_m_s",
            "wpnav_accel_m_s2",
            "psc_jerk_xy_m_s3",
            "psc_velxy_flte_hz",
            "psc_velxy_fltd_hz",
            "atc_input_tc_s",
            "atc_accel_rp_max_rad_s2",
            "atc_accel_y_max_rad_s2",
            "rate_tau_rp_s",
            "atc_rat_yaw_flte_hz",
            "yaw_rate_gain_per_s",
            "yaw_accel_airframe_max_rad_s2",
        )
        non_negative = (
            "psc_posxy_p_per_s",
            "psc_velxy_p_per_s",
            "psc_velxy_i_per_s2",
            "psc_velxy_d",
            "psc_velxy_imax_m_s2",
            "yaw_follow_min_speed_m_s",
            "atc_ang_p_per_s",
            "drag_quadratic_per_m",
            "yaw_damping_per_s",
            "ekf_reset_jump_m",
        )
        for name in non_negative:
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"VehicleConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"VehicleConfig.{name} must be > 0, got {getattr(self, name)!r}")
        if self.drag_per_s < 0.0 or self.vibration_peak_rad < 0.0:
            raise ValueError("VehicleConfig.drag_per_s and vibration_peak_rad must be >= 0")
        if not self.tilt_max_rad < math.radians(80.0):
            raise ValueError("VehicleConfig.tilt_max_rad must be below 80 deg")
        if len(self.vibration_freqs_hz) != len(self.vibration_weights):
            raise ValueError("VehicleConfig.vibration_freqs_hz and vibration_weights differ in length")
        if self.velocity_t90_s <= LN_10 * self.tilt_tau_s:
            raise ValueError("VehicleConfig.velocity_t90_s is too short for the tilt lag tilt_tau_s")

    @property
    def velocity_tau_s(self) -> float:
        """Velocity-loop time constant giving ``velocity_t90_s`` with tilt lag and drag in the loop."""
        return _velocity_tau_for_t90(self.velocity_t90_s, self.tilt_tau_s, self.drag_per_s, self.wind_learn_tau_s)

    @property
    def vertical_tau_s(self) -> float:
        return self.vertical_t90_s / LN_10


@dataclass(frozen=True)
class ParamLink:
    """An ArduPilot parameter that sets a :class:`VehicleConfig` field: ``field = param * scale``.

    ``echo=False``: the field follows the parameter but does not set it (WPNAV_SPEED is the
    autopilot's speed limit; the airframe only takes 5 % of it as its yaw-follow threshold).
    """

    name: str
    field: str
    scale: float
    echo: bool = True


_CDEG = math.radians(0.01)
#: The parameters the "arducopter" model (and ANGLE_MAX / ATC_SLEW_YAW, both models) take from the
#: autopilot's parameter table, in ArduPilot units; see :func:`config_from_params`.
PARAM_LINKS: tuple[ParamLink, ...] = (
    ParamLink("ANGLE_MAX", "tilt_max_rad", _CDEG),
    ParamLink("ATC_SLEW_YAW", "yaw_rate_max_rad_s", _CDEG),
    ParamLink("WPNAV_ACCEL", "wpnav_accel_m_s2", 0.01),
    ParamLink("WPNAV_SPEED", "yaw_follow_min_speed_m_s", 0.01 * 0.05, echo=False),
    ParamLink("PSC_JERK_XY", "psc_jerk_xy_m_s3", 1.0),
    ParamLink("PSC_POSXY_P", "psc_posxy_p_per_s", 1.0),
    ParamLink("PSC_VELXY_P", "psc_velxy_p_per_s", 1.0),
    ParamLink("PSC_VELXY_I", "psc_velxy_i_per_s2", 1.0),
    ParamLink("PSC_VELXY_D", "psc_velxy_d", 1.0),
    ParamLink("PSC_VELXY_IMAX", "psc_velxy_imax_m_s2", 0.01),
    ParamLink("PSC_VELXY_FLTE", "psc_velxy_flte_hz", 1.0),
    ParamLink("PSC_VELXY_FLTD", "psc_velxy_fltd_hz", 1.0),
    ParamLink("ATC_INPUT_TC", "atc_input_tc_s", 1.0),
    ParamLink("ATC_ACCEL_R_MAX", "atc_accel_rp_max_rad_s2", _CDEG),
    ParamLink("ATC_ACCEL_Y_MAX", "atc_accel_y_max_rad_s2", _CDEG),
    ParamLink("ATC_ANG_YAW_P", "atc_ang_p_per_s", 1.0),
    ParamLink("ATC_RAT_YAW_FLTE", "atc_rat_yaw_flte_hz", 1.0),
)


def params_from_config(config: VehicleConfig) -> dict[str, float]:
    """The PARAM_LINKS parameters (ArduPilot units, ``echo`` ones) that say what ``config`` says."""
    return {link.name: getattr(config, link.field) / link.scale for link in PARAM_LINKS if link.echo}


def config_from_params(base: VehicleConfig, get: Callable[[str], float]) -> VehicleConfig:
    """``base`` with every PARAM_LINKS field read from ``get(name)`` (e.g. ``ParamTable.get``).

    A value that would make the configuration invalid (zero where a positive value is needed)
    keeps ``base``'s value, as ArduPilot keeps a sane default for a nonsensical parameter.
    """
    changes = {}
    for link in PARAM_LINKS:
        value = float(get(link.name)) * link.scale
        try:
            replace(base, **{link.field: value})
        except ValueError:
            continue
        changes[link.field] = value
    return replace(base, **changes)


@lru_cache(maxsize=64)
def _velocity_tau_for_t90(t90_s: float, tilt_tau_s: float, drag_per_s: float, wind_learn_tau_s: float) -> float:
    """Solve for the loop time constant whose closed-loop small-step 90 % time is ``t90_s``.

    Inside the loop sit the tilt lag and the drag the loop has not learned yet, so ``t90`` is not
    simply ``ln(10) * tau_v``. The linear closed loop (still air, no limits) is simulated and
    ``tau_v`` bisected; it is done once per configuration.
    """

    def t90_of(tau_v: float) -> float:
        dt = min(tau_v, tilt_tau_s) / 100.0
        v = a_thrust = dist_est = 0.0
        t = 0.0
        while v < 0.9 and t < 100.0 * t90_s:
            dist = -drag_per_s * v
            dist_est += (dist - dist_est) * dt / wind_learn_tau_s
            f_des = (1.0 - v) / tau_v - dist_est
            a_thrust += (f_des - a_thrust) * dt / tilt_tau_s
            v += (a_thrust + dist) * dt
            t += dt
        return t

    lo, hi = 1e-3, t90_s
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if t90_of(mid) < t90_s:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class MotionCommand:
    """What the flight-mode logic asks of the airframe for the next step.

    ``velocity_ned_m_s`` is tracked as the vehicle *perceives* its velocity (truth plus the EKF's
    velocity error passed to :meth:`Vehicle.step`). ``yaw_rad`` (a target angle) wins over
    ``yaw_rate_rad_s``; with neither the yaw rate decays to zero ("ideal") or the heading target is
    held ("arducopter"). ``yaw_follows_travel`` (WP_YAW_BEHAVIOR != 0, no yaw commanded): the
    "arducopter" model points the heading target along its *shaped* velocity once that exceeds
    ``yaw_follow_min_speed_m_s`` and holds it below, ignoring ``yaw_rad``; the "ideal" model ignores
    the flag and uses ``yaw_rad``. ``position_offset_ne_m`` (a position target, as the target minus
    the *believed* position, so it means the same whatever the EKF's error): the "arducopter" model
    flies there along AC_PosControl's jerk-limited path (input_pos_xy, at most ``speed_max_m_s``)
    instead of tracking ``velocity_ned_m_s`` horizontally; the "ideal" model ignores it and tracks
    the velocity (the flight-mode logic's square-root position controller). ``horizontal_free``
    means no horizontal control at all (level attitude, the vehicle drifts with the air, as in
    ALT_HOLD with centred sticks or when the EKF has no position). ``stabilize_position`` False
    (GUIDED with GUID_OPTIONS bit 4, DoNotStabilizePositionXY): the "arducopter" model keeps its
    position target on the believed position while tracking a velocity (AC_PosControl
    stop_pos_xy_stabilisation), so a jump of the EKF's position is not flown back.
    """

    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None
    horizontal_free: bool = False
    motors_on: bool = True
    yaw_follows_travel: bool = False
    position_offset_ne_m: tuple[float, float] | None = None
    speed_max_m_s: float | None = None
    stabilize_position: bool = True


@dataclass
class VehicleState:
    """Mutable truth state; read it through :meth:`Vehicle.pose` and friends."""

    t_s: float = 0.0
    north_m: float = 0.0
    east_m: float = 0.0
    down_m: float = 0.0
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    vd_m_s: float = 0.0
    an_m_s2: float = 0.0
    ae_m_s2: float = 0.0
    ad_m_s2: float = 0.0
    #: Controlled attitude (what the attitude loop reached), without the wobble.
    roll_ctrl_rad: float = 0.0
    pitch_ctrl_rad: float = 0.0
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    #: Wobble currently added to roll and pitch.
    roll_vib_rad: float = 0.0
    pitch_vib_rad: float = 0.0
    #: Body rates (p, q, r) from the attitude change of the last step.
    p_rad_s: float = 0.0
    q_rad_s: float = 0.0
    r_rad_s: float = 0.0
    #: The velocity loop's acceleration demand (jerk-limited) and its learned drag disturbance.
    an_cmd_m_s2: float = 0.0
    ae_cmd_m_s2: float = 0.0
    dist_n_m_s2: float = 0.0
    dist_e_m_s2: float = 0.0
    on_ground: bool = True
    motors_on: bool = False
    airborne_s: float = 0.0


@dataclass
class ControllerState:
    """The "arducopter" model's controller memory: what AC_PosControl and AC_AttitudeControl keep.

    Positions and velocities are in the EKF's frame (what the autopilot believes), not the truth.
    """

    #: False until the horizontal controller runs (on the ground, falling, horizontal_free).
    xy_active: bool = False
    #: The EKF position error of the last step (to tell a reset from a correction).
    ekf_error_n_m: float = 0.0
    ekf_error_e_m: float = 0.0
    #: AC_PosControl _pos_target, _vel_desired, _accel_desired (the shaped kinematic target).
    pos_target_n_m: float = 0.0
    pos_target_e_m: float = 0.0
    vel_desired_n_m_s: float = 0.0
    vel_desired_e_m_s: float = 0.0
    accel_desired_n_m_s2: float = 0.0
    accel_desired_e_m_s2: float = 0.0
    #: _limit_vector: the acceleration demand before the lean limit cut it (zero when it did not).
    limit_n: float = 0.0
    limit_e: float = 0.0
    #: Position error and the velocity PID's filtered error, derivative and integrator.
    pos_error_n_m: float = 0.0
    pos_error_e_m: float = 0.0
    vel_error_n_m_s: float = 0.0
    vel_error_e_m_s: float = 0.0
    vel_error_dot_n_m_s2: float = 0.0
    vel_error_dot_e_m_s2: float = 0.0
    integrator_n_m_s2: float = 0.0
    integrator_e_m_s2: float = 0.0
    pid_reset: bool = True
    #: Heading the autopilot aims for (auto_yaw), and the attitude target with its rates.
    heading_rad: float = 0.0
    att_roll_rad: float = 0.0
    att_pitch_rad: float = 0.0
    att_yaw_rad: float = 0.0
    att_roll_rate_rad_s: float = 0.0
    att_pitch_rate_rad_s: float = 0.0
    att_yaw_rate_rad_s: float = 0.0
    #: Body roll and pitch rates reached by the rate loop; the yaw rate loop's filtered error.
    roll_rate_rad_s: float = 0.0
    pitch_rate_rad_s: float = 0.0
    yaw_rate_error_rad_s: float = 0.0
    yaw_accel_rad_s2: float = 0.0


@dataclass
class Vehicle:
    """The airframe: call :meth:`step` with small ``dt_s`` (<= 0.01 s keeps the lags accurate)."""

    config: VehicleConfig = field(default_factory=VehicleConfig)
    seed: int = 0
    state: VehicleState = field(default_factory=VehicleState)
    controller: ControllerState = field(default_factory=ControllerState)

    def __post_init__(self) -> None:
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x7E41C1E]))
        n = len(self.config.vibration_freqs_hz)
        self._vib_phases_roll = tuple(float(x) for x in rng.uniform(0.0, 2.0 * math.pi, n))
        self._vib_phases_pitch = tuple(float(x) for x in rng.uniform(0.0, 2.0 * math.pi, n))
        total = sum(self.config.vibration_weights) or 1.0
        self._vib_weights = tuple(w / total for w in self.config.vibration_weights)

    # ------------------------------------------------------------------ placement

    def place(self, north_m: float, east_m: float, yaw_rad: float = 0.0) -> None:
        """Put the vehicle at rest on the ground at a position and heading (before flight)."""
        s = self.state
        s.north_m, s.east_m, s.down_m = north_m, east_m, self.config.ground_down_m
        s.vn_m_s = s.ve_m_s = s.vd_m_s = 0.0
        s.yaw_rad = wrap_angle_rad(yaw_rad)
        s.on_ground = True
        self._reset_controller()

    # ------------------------------------------------------------------ the step

    def step(
        self,
        dt_s: float,
        command: MotionCommand,
        wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
        velocity_error_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
        position_error_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        """Advance the truth by ``dt_s``.

        ``velocity_error_ned_m_s`` is the error of the velocity the autopilot believes it has
        (EKF minus truth); the loop drives the *believed* velocity to the command, so the true
        velocity ends up off by that error, as on a real vehicle. ``position_error_ned_m`` is the
        same for the position (EKF minus truth): the "arducopter" model's position loop holds the
        *believed* position on its target (ArduPilot's AC_PosControl reads the EKF, never the
        truth); the "ideal" model has no position loop and ignores it.
        """
        if dt_s <= 0.0:
            return
        cfg = self.config
        s = self.state
        s.motors_on = command.motors_on
        roll0, pitch0, yaw0 = s.roll_ctrl_rad + s.roll_vib_rad, s.pitch_ctrl_rad + s.pitch_vib_rad, s.yaw_rad
        vn0, ve0, vd0 = s.vn_m_s, s.ve_m_s, s.vd_m_s

        if s.on_ground:
            self._step_on_ground(dt_s, command)
        elif not command.motors_on:
            self._step_falling(dt_s, wind_ned_m_s)
        elif cfg.dynamics == "ideal":
            self._step_flying(dt_s, command, wind_ned_m_s, velocity_error_ned_m_s)
        else:
            self._step_flying_arducopter(dt_s, command, wind_ned_m_s, velocity_error_ned_m_s, position_error_ned_m)

        # True position integrates true velocity (trapezoid, so a test can check it exactly).
        s.north_m += 0.5 * (vn0 + s.vn_m_s) * dt_s
        s.east_m += 0.5 * (ve0 + s.ve_m_s) * dt_s
        s.down_m += 0.5 * (vd0 + s.vd_m_s) * dt_s
        s.an_m_s2, s.ae_m_s2, s.ad_m_s2 = (
            (s.vn_m_s - vn0) / dt_s,
            (s.ve_m_s - ve0) / dt_s,
            (s.vd_m_s - vd0) / dt_s,
        )
        ground = cfg.ground_down_m
        if not s.on_ground and (s.down_m > ground or (s.down_m >= ground and s.vd_m_s > 0.0)):
            self._touch_down()
        s.t_s += dt_s

        self._update_vibration(dt_s)
        s.p_rad_s = (s.roll_ctrl_rad + s.roll_vib_rad - roll0) / dt_s
        s.q_rad_s = (s.pitch_ctrl_rad + s.pitch_vib_rad - pitch0) / dt_s
        s.r_rad_s = wrap_angle_rad(s.yaw_rad - yaw0) / dt_s

    def _step_on_ground(self, dt_s: float, command: MotionCommand) -> None:
        s = self.state
        s.vn_m_s = s.ve_m_s = s.vd_m_s = 0.0
        s.an_cmd_m_s2 = s.ae_cmd_m_s2 = 0.0
        s.dist_n_m_s2 = s.dist_e_m_s2 = 0.0
        s.yaw_rate_rad_s = 0.0
        s.airborne_s = 0.0
        self._relax_tilt(dt_s, 0.0, 0.0)
        self._reset_controller()
        climb_wanted = command.velocity_ned_m_s[2] < -0.05
        if command.motors_on and climb_wanted and not command.horizontal_free:
            s.on_ground = False

    def _step_falling(self, dt_s: float, wind_ned_m_s: tuple[float, float, float]) -> None:
        cfg = self.config
        s = self.state
        dn, de = self._drag_m_s2(wind_ned_m_s)
        s.vn_m_s += dn * dt_s
        s.ve_m_s += de * dt_s
        s.vd_m_s = min(cfg.fall_speed_max_m_s, s.vd_m_s + G_M_S2 * dt_s)
        s.airborne_s += dt_s
        self.controller.xy_active = False

    def _drag_m_s2(self, wind_ned_m_s: tuple[float, float, float]) -> tuple[float, float]:
        """Horizontal drag acceleration: linear (both models) plus quadratic ("arducopter")."""
        cfg = self.config
        s = self.state
        rel_n, rel_e = wind_ned_m_s[0] - s.vn_m_s, wind_ned_m_s[1] - s.ve_m_s
        k = cfg.drag_per_s
        if cfg.dynamics != "ideal":
            k += cfg.drag_quadratic_per_m * math.hypot(rel_n, rel_e)
        return k * rel_n, k * rel_e

    def _step_flying(
        self,
        dt_s: float,
        command: MotionCommand,
        wind_ned_m_s: tuple[float, float, float],
        velocity_error_ned_m_s: tuple[float, float, float],
    ) -> None:
        cfg = self.config
        s = self.state
        s.airborne_s += dt_s
        vn_seen = s.vn_m_s + velocity_error_ned_m_s[0]
        ve_seen = s.ve_m_s + velocity_error_ned_m_s[1]
        vd_seen = s.vd_m_s + velocity_error_ned_m_s[2]

        # Vertical: first-order with an acceleration limit; thrust supplies g - a_down.
        ad = _clamp((command.velocity_ned_m_s[2] - vd_seen) / cfg.vertical_tau_s, cfg.accel_z_max_m_s2)
        thrust_m_s2 = max(0.3 * G_M_S2, G_M_S2 - ad)

        # Horizontal: the drag the air exerts now, and what the loop has learned of it.
        k = cfg.drag_per_s
        dist_n = k * (wind_ned_m_s[0] - s.vn_m_s)
        dist_e = k * (wind_ned_m_s[1] - s.ve_m_s)
        learn = min(1.0, dt_s / cfg.wind_learn_tau_s)
        s.dist_n_m_s2 += (dist_n - s.dist_n_m_s2) * learn
        s.dist_e_m_s2 += (dist_e - s.dist_e_m_s2) * learn

        if command.horizontal_free:
            # Level attitude, no loop: the airframe weathervanes with the air mass.
            s.an_cmd_m_s2 = s.ae_cmd_m_s2 = 0.0
            s.dist_n_m_s2 = s.dist_e_m_s2 = 0.0
            fn_des = fe_des = 0.0
        else:
            tau_v = cfg.velocity_tau_s
            an_des = (command.velocity_ned_m_s[0] - vn_seen) / tau_v
            ae_des = (command.velocity_ned_m_s[1] - ve_seen) / tau_v
            an_des, ae_des = _clamp_norm(an_des, ae_des, cfg.accel_max_m_s2)
            dn, de = _clamp_norm(an_des - s.an_cmd_m_s2, ae_des - s.ae_cmd_m_s2, cfg.jerk_max_m_s3 * dt_s)
            s.an_cmd_m_s2 += dn
            s.ae_cmd_m_s2 += de
            fn_des = s.an_cmd_m_s2 - s.dist_n_m_s2
            fe_des = s.ae_cmd_m_s2 - s.dist_e_m_s2

        # The tilt that gives this specific force, then the tilt the airframe actually reaches.
        fn_des, fe_des = _clamp_norm(fn_des, fe_des, thrust_m_s2 * math.tan(cfg.tilt_max_rad))
        cy, sy = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
        f_fwd = cy * fn_des + sy * fe_des
        f_right = -sy * fn_des + cy * fe_des
        pitch_des = -math.atan2(f_fwd, thrust_m_s2)
        roll_des = math.atan2(f_right * math.cos(pitch_des), thrust_m_s2)
        self._relax_tilt(dt_s, roll_des, pitch_des)

        self._step_yaw(dt_s, command)

        # Force from the attitude reached (wobble included: the body really tilts).
        r = rotation_ned_from_body(
            s.roll_ctrl_rad + s.roll_vib_rad, s.pitch_ctrl_rad + s.pitch_vib_rad, s.yaw_rad
        )
        z_n, z_e, z_d = float(r[0, 2]), float(r[1, 2]), float(r[2, 2])
        fn = -thrust_m_s2 * z_n / z_d
        fe = -thrust_m_s2 * z_e / z_d
        s.vn_m_s += (fn + dist_n) * dt_s
        s.ve_m_s += (fe + dist_e) * dt_s
        s.vd_m_s += ad * dt_s

    # ------------------------------------------------------------------ "arducopter" dynamics

    def _step_flying_arducopter(
        self,
        dt_s: float,
        command: MotionCommand,
        wind_ned_m_s: tuple[float, float, float],
        velocity_error_ned_m_s: tuple[float, float, float],
        position_error_ned_m: tuple[float, float, float],
    ) -> None:
        """One step of AC_PosControl (xy) + AC_AttitudeControl + the airframe, on the EKF's belief."""
        cfg = self.config
        s = self.state
        c = self.controller
        s.airborne_s += dt_s
        vn_seen = s.vn_m_s + velocity_error_ned_m_s[0]
        ve_seen = s.ve_m_s + velocity_error_ned_m_s[1]
        vd_seen = s.vd_m_s + velocity_error_ned_m_s[2]
        pn_seen = s.north_m + position_error_ned_m[0]
        pe_seen = s.east_m + position_error_ned_m[1]

        # Vertical: as in the "ideal" model (first-order with an acceleration limit).
        ad = _clamp((command.velocity_ned_m_s[2] - vd_seen) / cfg.vertical_tau_s, cfg.accel_z_max_m_s2)
        thrust_m_s2 = max(0.3 * G_M_S2, G_M_S2 - ad)

        jump_n = position_error_ned_m[0] - c.ekf_error_n_m
        jump_e = position_error_ned_m[1] - c.ekf_error_e_m
        c.ekf_error_n_m, c.ekf_error_e_m = position_error_ned_m[0], position_error_ned_m[1]
        if command.horizontal_free:
            c.xy_active = False
            an_t = ae_t = 0.0
        else:
            if not c.xy_active:
                self._init_xy_controller(pn_seen, pe_seen, vn_seen, ve_seen, thrust_m_s2)
            elif math.hypot(jump_n, jump_e) > cfg.ekf_reset_jump_m:
                # handle_ekf_xy_reset: the target moves with the estimate's reset.
                c.pos_target_n_m += jump_n
                c.pos_target_e_m += jump_e
            an_t, ae_t = self._update_xy_controller(dt_s, command, pn_seen, pe_seen, vn_seen, ve_seen, thrust_m_s2)
        s.an_cmd_m_s2, s.ae_cmd_m_s2 = an_t, ae_t
        s.dist_n_m_s2 = s.dist_e_m_s2 = 0.0
        roll_t, pitch_t = accel_to_lean_angles(an_t, ae_t, s.yaw_rad, thrust_m_s2)
        heading_rate = self._update_heading(dt_s, command)
        self._attitude_control(dt_s, roll_t, pitch_t, heading_rate)

        # Force from the attitude reached (wobble included: the body really tilts), and the air.
        r = rotation_ned_from_body(
            s.roll_ctrl_rad + s.roll_vib_rad, s.pitch_ctrl_rad + s.pitch_vib_rad, s.yaw_rad
        )
        z_n, z_e, z_d = float(r[0, 2]), float(r[1, 2]), float(r[2, 2])
        drag_n, drag_e = self._drag_m_s2(wind_ned_m_s)
        s.vn_m_s += (-thrust_m_s2 * z_n / z_d + drag_n) * dt_s
        s.ve_m_s += (-thrust_m_s2 * z_e / z_d + drag_e) * dt_s
        s.vd_m_s += ad * dt_s

    def _reset_controller(self) -> None:
        """Controller memory for a vehicle at rest: targets on the current attitude and heading."""
        s = self.state
        self.controller = ControllerState(
            heading_rad=s.yaw_rad, att_roll_rad=s.roll_ctrl_rad, att_pitch_rad=s.pitch_ctrl_rad, att_yaw_rad=s.yaw_rad
        )

    def _init_xy_controller(self, pn: float, pe: float, vn: float, ve: float, thrust_m_s2: float) -> None:
        """AC_PosControl::init_xy_controller: targets on the believed state, I term from the lean."""
        c = self.controller
        c.xy_active = True
        c.pos_target_n_m, c.pos_target_e_m = pn, pe
        c.vel_desired_n_m_s, c.vel_desired_e_m_s = vn, ve
        c.accel_desired_n_m_s2 = c.accel_desired_e_m_s2 = 0.0
        c.limit_n = c.limit_e = 0.0
        c.integrator_n_m_s2, c.integrator_e_m_s2 = lean_angles_to_accel(
            c.att_roll_rad, c.att_pitch_rad, self.state.yaw_rad, thrust_m_s2
        )
        c.pid_reset = True

    def _update_xy_controller(
        self, dt_s: float, command: MotionCommand, pn: float, pe: float, vn: float, ve: float, thrust_m_s2: float
    ) -> tuple[float, float]:
        """input_vel_accel_xy / input_pos_xy + update_xy_controller: the acceleration target (NE, m/s^2)."""
        cfg = self.config
        c = self.controller
        # Advance the kinematic target, then shape its acceleration toward the command.
        limit = (c.limit_n, c.limit_e)
        pos, vel = update_pos_vel_accel_xy(
            (c.pos_target_n_m, c.pos_target_e_m), (c.vel_desired_n_m_s, c.vel_desired_e_m_s),
            (c.accel_desired_n_m_s2, c.accel_desired_e_m_s2), dt_s, limit,
            (c.pos_error_n_m, c.pos_error_e_m), (c.vel_error_n_m_s, c.vel_error_e_m_s),
        )
        (c.pos_target_n_m, c.pos_target_e_m), (c.vel_desired_n_m_s, c.vel_desired_e_m_s) = pos, vel
        accel = (c.accel_desired_n_m_s2, c.accel_desired_e_m_s2)
        if command.position_offset_ne_m is not None:
            goal = (pn + command.position_offset_ne_m[0], pe + command.position_offset_ne_m[1])
            accel = shape_pos_vel_accel_xy(
                goal, pos, vel, accel, command.speed_max_m_s or 0.0, cfg.wpnav_accel_m_s2, cfg.psc_jerk_xy_m_s3,
                dt_s,
            )
        else:
            v_cmd = (command.velocity_ned_m_s[0], command.velocity_ned_m_s[1])
            accel = shape_vel_accel_xy(v_cmd, vel, accel, cfg.wpnav_accel_m_s2, cfg.psc_jerk_xy_m_s3, dt_s)
        c.accel_desired_n_m_s2, c.accel_desired_e_m_s2 = accel
        if command.position_offset_ne_m is None and not command.stabilize_position:
            c.pos_target_n_m, c.pos_target_e_m = pn, pe  # stop_pos_xy_stabilisation
        # Position loop (AC_P_2D, square-root limited by the correction acceleration).
        c.pos_error_n_m, c.pos_error_e_m = c.pos_target_n_m - pn, c.pos_target_e_m - pe
        corr_n, corr_e = sqrt_controller_xy(
            c.pos_error_n_m, c.pos_error_e_m, cfg.psc_posxy_p_per_s, cfg.wpnav_accel_m_s2, dt_s
        )
        vt_n, vt_e = c.vel_desired_n_m_s + corr_n, c.vel_desired_e_m_s + corr_e
        # Velocity loop (AC_PID_2D: filtered error, filtered derivative, limited integrator).
        an, ae = self._velocity_pid(dt_s, vt_n - vn, vt_e - ve)
        an += c.accel_desired_n_m_s2
        ae += c.accel_desired_e_m_s2
        # Lean-angle limit (angle_to_accel(ANGLE_MAX)), remembered as the limit vector.
        accel_max = thrust_m_s2 * math.tan(cfg.tilt_max_rad)
        limited_n, limited_e = limit_accel_xy((c.vel_desired_n_m_s, c.vel_desired_e_m_s), (an, ae), accel_max)
        if (limited_n, limited_e) != (an, ae):
            c.limit_n, c.limit_e = an, ae
        else:
            c.limit_n = c.limit_e = 0.0
        return limited_n, limited_e

    def _velocity_pid(self, dt_s: float, err_n: float, err_e: float) -> tuple[float, float]:
        """AC_PID_2D::update_all with PSC_VELXY_*; the integrator does not grow along the limit."""
        cfg = self.config
        c = self.controller
        if c.pid_reset:
            c.pid_reset = False
            c.vel_error_n_m_s, c.vel_error_e_m_s = err_n, err_e
            c.vel_error_dot_n_m_s2 = c.vel_error_dot_e_m_s2 = 0.0
        else:
            a_e = lowpass_alpha(dt_s, cfg.psc_velxy_flte_hz)
            a_d = lowpass_alpha(dt_s, cfg.psc_velxy_fltd_hz)
            last_n, last_e = c.vel_error_n_m_s, c.vel_error_e_m_s
            c.vel_error_n_m_s += (err_n - c.vel_error_n_m_s) * a_e
            c.vel_error_e_m_s += (err_e - c.vel_error_e_m_s) * a_e
            c.vel_error_dot_n_m_s2 += ((c.vel_error_n_m_s - last_n) / dt_s - c.vel_error_dot_n_m_s2) * a_d
            c.vel_error_dot_e_m_s2 += ((c.vel_error_e_m_s - last_e) / dt_s - c.vel_error_dot_e_m_s2) * a_d
        di_n = c.vel_error_n_m_s * cfg.psc_velxy_i_per_s2 * dt_s
        di_e = c.vel_error_e_m_s * cfg.psc_velxy_i_per_s2 * dt_s
        if di_n * c.limit_n + di_e * c.limit_e <= 0.0:
            c.integrator_n_m_s2, c.integrator_e_m_s2 = _clamp_norm(
                c.integrator_n_m_s2 + di_n, c.integrator_e_m_s2 + di_e, cfg.psc_velxy_imax_m_s2
            )
        p, d = cfg.psc_velxy_p_per_s, cfg.psc_velxy_d
        return (
            c.vel_error_n_m_s * p + c.integrator_n_m_s2 + c.vel_error_dot_n_m_s2 * d,
            c.vel_error_e_m_s * p + c.integrator_e_m_s2 + c.vel_error_dot_e_m_s2 * d,
        )

    def _update_heading(self, dt_s: float, command: MotionCommand) -> float:
        """auto_yaw: the heading target (kept in the controller) and its rate feed-forward."""
        cfg = self.config
        c = self.controller
        if command.yaw_follows_travel:
            # WP_YAW_BEHAVIOR: follow the shaped velocity (calculate_yaw_and_rate_yaw), else hold.
            if math.hypot(c.vel_desired_n_m_s, c.vel_desired_e_m_s) > cfg.yaw_follow_min_speed_m_s:
                c.heading_rad = math.atan2(c.vel_desired_e_m_s, c.vel_desired_n_m_s)
            return 0.0
        if command.yaw_rad is not None:
            # AutoYaw FIXED: the heading target slews to the commanded angle at ATC_SLEW_YAW, with
            # no rate feed-forward.
            step = _clamp(wrap_angle_rad(command.yaw_rad - c.heading_rad), cfg.yaw_rate_max_rad_s * dt_s)
            c.heading_rad = wrap_angle_rad(c.heading_rad + step)
            return 0.0
        if command.yaw_rate_rad_s is not None:
            rate = _clamp(command.yaw_rate_rad_s, cfg.yaw_rate_max_rad_s)
            c.heading_rad = wrap_angle_rad(c.heading_rad + rate * dt_s)
            return rate
        return 0.0

    def _attitude_control(self, dt_s: float, roll_t: float, pitch_t: float, heading_rate: float) -> None:
        """AC_AttitudeControl input shaping, then the body following the target (angle P + rate lag)."""
        cfg = self.config
        s = self.state
        c = self.controller
        tc = cfg.atc_input_tc_s
        c.att_roll_rate_rad_s = input_shaping_angle(
            roll_t - c.att_roll_rad, tc, cfg.atc_accel_rp_max_rad_s2, c.att_roll_rate_rad_s, 0.0, 0.0, dt_s
        )
        c.att_pitch_rate_rad_s = input_shaping_angle(
            pitch_t - c.att_pitch_rad, tc, cfg.atc_accel_rp_max_rad_s2, c.att_pitch_rate_rad_s, 0.0, 0.0, dt_s
        )
        c.att_yaw_rate_rad_s = input_shaping_angle(
            wrap_angle_rad(c.heading_rad - c.att_yaw_rad), tc, cfg.atc_accel_y_max_rad_s2, c.att_yaw_rate_rad_s,
            heading_rate, cfg.yaw_rate_max_rad_s, dt_s,
        )
        c.att_roll_rad += c.att_roll_rate_rad_s * dt_s
        c.att_pitch_rad += c.att_pitch_rate_rad_s * dt_s
        c.att_yaw_rad = wrap_angle_rad(c.att_yaw_rad + c.att_yaw_rate_rad_s * dt_s)

        kp = cfg.atc_ang_p_per_s
        a_rp = min(1.0, dt_s / cfg.rate_tau_rp_s)
        c.roll_rate_rad_s += (
            c.att_roll_rate_rad_s + kp * (c.att_roll_rad - s.roll_ctrl_rad) - c.roll_rate_rad_s
        ) * a_rp
        c.pitch_rate_rad_s += (
            c.att_pitch_rate_rad_s + kp * (c.att_pitch_rad - s.pitch_ctrl_rad) - c.pitch_rate_rad_s
        ) * a_rp
        # Yaw: the rate error through ATC_RAT_YAW_FLTE drives the yaw torque (bounded), against the
        # airframe's yaw damping: a slow, second-order yaw that overshoots the slew as SITL's does.
        yaw_rate_demand = c.att_yaw_rate_rad_s + kp * wrap_angle_rad(c.att_yaw_rad - s.yaw_rad)
        c.yaw_rate_error_rad_s += (yaw_rate_demand - s.yaw_rate_rad_s - c.yaw_rate_error_rad_s) * lowpass_alpha(
            dt_s, cfg.atc_rat_yaw_flte_hz
        )
        torque = _clamp(cfg.yaw_rate_gain_per_s * c.yaw_rate_error_rad_s, cfg.yaw_accel_airframe_max_rad_s2)
        c.yaw_accel_rad_s2 = torque - cfg.yaw_damping_per_s * s.yaw_rate_rad_s
        s.yaw_rate_rad_s += c.yaw_accel_rad_s2 * dt_s
        s.roll_ctrl_rad += c.roll_rate_rad_s * dt_s
        s.pitch_ctrl_rad += c.pitch_rate_rad_s * dt_s
        s.yaw_rad = wrap_angle_rad(s.yaw_rad + s.yaw_rate_rad_s * dt_s)

    # ------------------------------------------------------------------ "ideal" dynamics

    def _relax_tilt(self, dt_s: float, roll_des: float, pitch_des: float) -> None:
        cfg = self.config
        s = self.state
        max_step = cfg.tilt_rate_max_rad_s * dt_s
        alpha = min(1.0, dt_s / cfg.tilt_tau_s)
        s.roll_ctrl_rad += _clamp((roll_des - s.roll_ctrl_rad) * alpha, max_step)
        s.pitch_ctrl_rad += _clamp((pitch_des - s.pitch_ctrl_rad) * alpha, max_step)

    def _step_yaw(self, dt_s: float, command: MotionCommand) -> None:
        cfg = self.config
        s = self.state
        if command.yaw_rad is not None:
            rate_des = wrap_angle_rad(command.yaw_rad - s.yaw_rad) / cfg.yaw_tau_s
            # Arrive without overshoot: never faster than the acceleration limit can stop.
            err = abs(wrap_angle_rad(command.yaw_rad - s.yaw_rad))
            rate_des = _clamp(rate_des, math.sqrt(2.0 * cfg.yaw_accel_max_rad_s2 * err))
        elif command.yaw_rate_rad_s is not None:
            rate_des = command.yaw_rate_rad_s
        else:
            rate_des = 0.0
        rate_des = _clamp(rate_des, cfg.yaw_rate_max_rad_s)
        s.yaw_rate_rad_s += _clamp(rate_des - s.yaw_rate_rad_s, cfg.yaw_accel_max_rad_s2 * dt_s)
        s.yaw_rad = wrap_angle_rad(s.yaw_rad + s.yaw_rate_rad_s * dt_s)

    def _touch_down(self) -> None:
        s = self.state
        s.down_m = self.config.ground_down_m
        s.vn_m_s = s.ve_m_s = s.vd_m_s = 0.0
        s.on_ground = True
        s.airborne_s = 0.0
        self._reset_controller()

    def _update_vibration(self, dt_s: float) -> None:
        cfg = self.config
        s = self.state
        if s.on_ground or not s.motors_on or cfg.vibration_peak_rad == 0.0:
            # Decay rather than jump, so the attitude stays continuous at touchdown.
            decay = min(1.0, dt_s / 0.2)
            s.roll_vib_rad -= s.roll_vib_rad * decay
            s.pitch_vib_rad -= s.pitch_vib_rad * decay
            return
        ramp = min(1.0, s.airborne_s / 1.0)
        t = s.t_s
        roll = pitch = 0.0
        for f_hz, w, ph_r, ph_p in zip(
            cfg.vibration_freqs_hz, self._vib_weights, self._vib_phases_roll, self._vib_phases_pitch, strict=True
        ):
            roll += w * math.sin(2.0 * math.pi * f_hz * t + ph_r)
            pitch += w * math.sin(2.0 * math.pi * 1.13 * f_hz * t + ph_p)
        s.roll_vib_rad = ramp * cfg.vibration_peak_rad * roll
        s.pitch_vib_rad = ramp * cfg.vibration_peak_rad * pitch

    # ------------------------------------------------------------------ views

    def pose(self) -> Pose:
        """True pose: NED position and the attitude including the wobble."""
        s = self.state
        return Pose(
            north_m=s.north_m,
            east_m=s.east_m,
            down_m=s.down_m,
            roll_rad=s.roll_ctrl_rad + s.roll_vib_rad,
            pitch_rad=s.pitch_ctrl_rad + s.pitch_vib_rad,
            yaw_rad=s.yaw_rad,
        )

    def velocity_ned_m_s(self) -> tuple[float, float, float]:
        s = self.state
        return (s.vn_m_s, s.ve_m_s, s.vd_m_s)

    def accel_ned_m_s2(self) -> tuple[float, float, float]:
        s = self.state
        return (s.an_m_s2, s.ae_m_s2, s.ad_m_s2)

    def specific_force_body_m_s2(self) -> tuple[float, float, float]:
        """What an accelerometer on the body reads (acceleration minus gravity, body FRD)."""
        s = self.state
        accel = (0.0, 0.0, 0.0) if s.on_ground else (s.an_m_s2, s.ae_m_s2, s.ad_m_s2)
        f_ned = np.array([accel[0], accel[1], accel[2] - G_M_S2])
        r = self.pose().r_ned_from_body()
        f_body = r.T @ f_ned
        return (float(f_body[0]), float(f_body[1]), float(f_body[2]))


def _clamp(x: float, limit: float) -> float:
    return max(-limit, min(limit, x))


def _clamp_norm(x: float, y: float, limit: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if n <= limit or n == 0.0:
        return x, y
    k = limit / n
    return x * k, y * k


# ---------------------------------------------------------------------- ArduPilot's control helpers


def lowpass_alpha(dt_s: float, cutoff_hz: float) -> float:
    """calc_lowpass_alpha_dt: the first-order low-pass step weight."""
    return dt_s / (dt_s + 1.0 / (2.0 * math.pi * cutoff_hz))


def sqrt_controller(error: float, p: float, second_ord_lim: float, dt_s: float) -> float:
    """AP_Math sqrt_controller: linear (gain ``p``) near zero, sqrt(2 a e) beyond, never past zero in one step."""
    if second_ord_lim <= 0.0:
        rate = error * p
    elif p == 0.0:
        rate = math.copysign(math.sqrt(2.0 * second_ord_lim * abs(error)), error)
    else:
        linear_dist = second_ord_lim / (p * p)
        if error > linear_dist:
            rate = math.sqrt(2.0 * second_ord_lim * (error - 0.5 * linear_dist))
        elif error < -linear_dist:
            rate = -math.sqrt(2.0 * second_ord_lim * (-error - 0.5 * linear_dist))
        else:
            rate = error * p
    if dt_s > 0.0:
        return _clamp(rate, abs(error) / dt_s)
    return rate


def sqrt_controller_xy(en: float, ee: float, p: float, second_ord_lim: float, dt_s: float) -> tuple[float, float]:
    """The vector form: sqrt_controller on the length, along the error's direction."""
    length = math.hypot(en, ee)
    if length <= 0.0:
        return 0.0, 0.0
    k = sqrt_controller(length, p, second_ord_lim, dt_s) / length
    return en * k, ee * k


def limit_accel_xy(
    vel: tuple[float, float], accel: tuple[float, float], accel_max: float
) -> tuple[float, float]:
    """AP_Math limit_accel_xy: bound the length, keeping the cross-track part first."""
    an, ae = accel
    if an * an + ae * ae <= accel_max * accel_max:
        return an, ae
    speed = math.hypot(*vel)
    if speed == 0.0:
        return _clamp_norm(an, ae, accel_max)
    un, ue = vel[0] / speed, vel[1] / speed
    along = un * an + ue * ae
    cross_n, cross_e = an - un * along, ae - ue * along
    cross_len = math.hypot(cross_n, cross_e)
    if cross_len >= accel_max:
        cross_n, cross_e = _clamp_norm(cross_n, cross_e, accel_max)
        along = 0.0
    else:
        along = _clamp(along, math.sqrt(max(0.0, accel_max * accel_max - cross_len * cross_len)))
    return cross_n + un * along, cross_e + ue * along


def shape_vel_accel_xy(
    vel_cmd: tuple[float, float],
    vel: tuple[float, float],
    accel: tuple[float, float],
    accel_max: float,
    jerk_max: float,
    dt_s: float,
) -> tuple[float, float]:
    """AP_Math shape_vel_accel_xy (no acceleration feed-forward, correction limited only).

    The acceleration that closes the velocity error is a square-root controller with gain
    jerk/accel and second-order limit jerk, bounded at ``accel_max``; the acceleration moves to it
    at no more than ``jerk_max``. Returns the new acceleration.
    """
    kpa = jerk_max / accel_max
    tn, te = sqrt_controller_xy(vel_cmd[0] - vel[0], vel_cmd[1] - vel[1], kpa, jerk_max, dt_s)
    tn, te = limit_accel_xy(vel, (tn, te), accel_max)
    dn, de = _clamp_norm(tn - accel[0], te - accel[1], jerk_max * dt_s)
    return accel[0] + dn, accel[1] + de


def shape_pos_vel_accel_xy(
    pos_cmd: tuple[float, float],
    pos: tuple[float, float],
    vel: tuple[float, float],
    accel: tuple[float, float],
    vel_max: float,
    accel_max: float,
    jerk_max: float,
    dt_s: float,
) -> tuple[float, float]:
    """AP_Math shape_pos_vel_accel_xy (ArduPilot 4.5 form, no input velocity or acceleration).

    The velocity that closes the position error is a square-root controller (gain jerk/accel,
    limit ``accel_max``), at most ``vel_max`` (0: no limit); it is then reached through
    :func:`shape_vel_accel_xy`. Returns the new acceleration of the kinematic target.
    """
    vn, ve = sqrt_controller_xy(pos_cmd[0] - pos[0], pos_cmd[1] - pos[1], jerk_max / accel_max, accel_max, dt_s)
    if vel_max > 0.0:
        vn, ve = _clamp_norm(vn, ve, vel_max)
    return shape_vel_accel_xy((vn, ve), vel, accel, accel_max, jerk_max, dt_s)


def update_pos_vel_accel_xy(
    pos: tuple[float, float],
    vel: tuple[float, float],
    accel: tuple[float, float],
    dt_s: float,
    limit: tuple[float, float],
    pos_error: tuple[float, float],
    vel_error: tuple[float, float],
) -> tuple[tuple[float, float], tuple[float, float]]:
    """AP_Math update_pos_vel_accel_xy: integrate the kinematic target one step.

    Along a non-zero ``limit`` (the acceleration the lean limit cut), neither the position nor the
    velocity target moves further if that would grow the position or velocity error: the target
    waits for a vehicle that cannot follow.
    """
    dpn = vel[0] * dt_s + 0.5 * accel[0] * dt_s * dt_s
    dpe = vel[1] * dt_s + 0.5 * accel[1] * dt_s * dt_s
    limited = limit[0] != 0.0 or limit[1] != 0.0
    if limited and dpn * limit[0] + dpe * limit[1] > 0.0 and pos_error[0] * limit[0] + pos_error[1] * limit[1] > 0.0:
        dpn = dpe = 0.0
    dvn, dve = accel[0] * dt_s, accel[1] * dt_s
    if (
        limited
        and dvn * limit[0] + dve * limit[1] > 0.0
        and vel_error[0] * limit[0] + vel_error[1] * limit[1] > 0.0
        and vel[0] * limit[0] + vel[1] * limit[1] >= 0.0
    ):
        dvn = dve = 0.0
    return (pos[0] + dpn, pos[1] + dpe), (vel[0] + dvn, vel[1] + dve)


def input_shaping_angle(
    error_rad: float,
    input_tc_s: float,
    accel_max_rad_s2: float,
    target_rate_rad_s: float,
    desired_rate_rad_s: float,
    max_rate_rad_s: float,
    dt_s: float,
) -> float:
    """AC_AttitudeControl::input_shaping_angle: the attitude target's next angular rate.

    A square-root controller (gain 1/ATC_INPUT_TC, limit ATC_ACCEL_*_MAX) on the angle error plus
    the rate feed-forward, bounded at ``max_rate_rad_s`` (ATC_SLEW_YAW for yaw; 0 = none), reached
    at no more than the acceleration limit.
    """
    desired = desired_rate_rad_s + sqrt_controller(error_rad, 1.0 / max(input_tc_s, 0.01), accel_max_rad_s2, dt_s)
    if max_rate_rad_s > 0.0:
        desired = _clamp(desired, max_rate_rad_s)
    return target_rate_rad_s + _clamp(desired - target_rate_rad_s, accel_max_rad_s2 * dt_s)


def accel_to_lean_angles(an: float, ae: float, yaw_rad: float, thrust_m_s2: float = G_M_S2) -> tuple[float, float]:
    """AC_PosControl::accel_to_lean_angles: (roll, pitch) giving a horizontal NE acceleration."""
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    forward = cy * an + sy * ae
    right = -sy * an + cy * ae
    pitch = -math.atan2(forward, thrust_m_s2)
    roll = math.atan2(right * math.cos(pitch), thrust_m_s2)
    return roll, pitch


def lean_angles_to_accel(roll_rad: float, pitch_rad: float, yaw_rad: float,
                         thrust_m_s2: float = G_M_S2) -> tuple[float, float]:
    """The inverse of :func:`accel_to_lean_angles` (AC_PosControl::lean_angles_to_accel_xy)."""
    forward = -thrust_m_s2 * math.tan(pitch_rad)
    right = thrust_m_s2 * math.tan(roll_rad) / max(1e-6, math.cos(pitch_rad))
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    return cy * forward - sy * right, sy * forward + cy * right
