"""The built-in fake autopilot: an ArduPilot-Copter stand-in speaking real MAVLink (issue 3).

It is the same object in-process (closed-loop simulation on a simulated clock) and as its own
process (``streetnavd fake-autopilot``). Physics and I/O are separate:

- :meth:`FakeAutopilot.advance` moves the vehicle, its sensors, its EKF and its flight-mode logic
  by ``dt_s`` of vehicle time. It is deterministic for a given seed and sequence of inputs and
  reads no clock;
- :meth:`FakeAutopilot.poll` reads the links, answers what arrived and sends the telemetry that is
  due on the vehicle clock;
- :meth:`FakeAutopilot.run_realtime` loops both against a :class:`~streetnavd.sim.fake_clock.Clock`
  (the wall clock by default) for the CLI process.

What the vehicle *knows* (EKF, compass, barometer) is what it reports in its ordinary telemetry: ATTITUDE's
roll and pitch are the EKF's attitude (truth + the filter's tilt error, ``autopilot_ekf``), its yaw the
EKF's heading; the truth is :meth:`FakeAutopilot.truth` in-process and SIM_STATE / SIMSTATE on the links, and nothing
of the daemon-facing behaviour reads the truth except through the sensor models.

Behaviour follows ArduPilot Copter where streetnavd depends on it (MAVLINK.md): HEARTBEAT as
sysid 1 compid 1 (type 2, autopilot 3, Copter custom modes), COMMAND_ACK for every command,
pre-arm refusal without a position estimate, GUIDED setpoints with type_mask handling in frames
1/7/8/9, GUID_TIMEOUT, external navigation with ArduPilot's frame checks and 300 ms health,
SET_GPS_GLOBAL_ORIGIN once, reset_counter re-anchoring, mission and parameter protocols, MAVLink 2
signing. See the module docstrings of ``vehicle``, ``sensors``, ``autopilot_ekf`` and
``autopilot_control`` for the models, ``fake_handlers`` for the per-message behaviour.

In-process, on the simulator's clock (the daemon talks to it over loopback UDP)::

    ap = FakeAutopilot(FakeAutopilotConfig(seed=1), links=["udpin:127.0.0.1:0"])
    daemon_url = f"udpout:127.0.0.1:{ap.link_ports()[0]}"
    while flying:
        ap.advance(0.005)              # physics, sensors, EKF, modes: 5 ms of vehicle time
        ap.poll()                      # the daemon's messages in, due telemetry out
        pose = ap.truth().pose         # render the camera frame from the true pose
"""

from __future__ import annotations

import inspect
import math
import select
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from streetnavd.core.geometry import Pose, rotation_ned_from_body
from streetnavd.log import get_logger
from streetnavd.mavlink.connection import LinkUrl, dialect_module
from streetnavd.mavlink.constants import (
    AUTOPILOT_COMPID,
    AUTOPILOT_SYSID,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
    BaseMode,
    CopterMode,
    MissionType,
    Severity,
    SysSensor,
)
from streetnavd.sim.autopilot_control import (
    POSITION_MODES,
    Belief,
    FlightControl,
    MissionItem,
)
from streetnavd.sim.autopilot_ekf import EkfConfig, EkfSnapshot, EkfTuning, FakeEkf, GeoOrigin
from streetnavd.sim.autopilot_mission import MissionServer, Reply
from streetnavd.sim.autopilot_params import EK3_SRC_EXTNAV, PARAM_SPECS, ParamTable
from streetnavd.sim.fake_clock import Clock, MonotonicClock
from streetnavd.sim.fake_faults import Fault
from streetnavd.sim.fake_handlers import AutopilotMessageHandlers, SetpointRecord
from streetnavd.sim.fake_link import FakeLink
from streetnavd.sim.fake_messages import BUILDERS, AutopilotView, TruthView
from streetnavd.sim.fake_telemetry import TelemetrySchedule
from streetnavd.sim.sensors import (
    AhrsErrorConfig,
    AhrsModel,
    BaroErrorConfig,
    BaroModel,
    GpsErrorConfig,
    GpsModel,
    NormalStream,
)
from streetnavd.sim.vehicle import G_M_S2, Vehicle, VehicleConfig
from streetnavd.sim.vehicle_wind import WindConfig, WindModel

log = get_logger("streetnavd.fake_autopilot")

_GYRO_NOISE_RAD_S = math.radians(0.05)
#: Whether the airframe model's position loop can be told the EKF's position error (vehicle.py).
_VEHICLE_TAKES_POSITION_ERROR = "position_error_ned_m" in inspect.signature(Vehicle.step).parameters
#: How much older SITL's SIM_STATE content is than the ATTITUDE sent with it: none to speak of. On the
#: streetnavd flight f1 SIM_STATE reached the daemon ~19 ms (median; yaw and body rates, tools/fit_ekf.py)
#: after the least-delayed ATTITUDE mapping, but ATTITUDE itself arrived 17 ms late there (the daemon's read
#: loop), leaving 1-3 ms for SIM_STATE (sysid observer: ~2 ms; docs/sitl-forensics.md, velocity-matched
#: against SITL's 400 Hz truth: 0.44 ms, less than one physics step here). The read lateness that all
#: messages share is the link's (FakeLink.delay_s), not SIM_STATE's.
SIM_STATE_DELAY_S = 0.0
#: EKF3 tuning parameters the fake reads from its parameter table when the table has them
#: (EK3 name -> EkfConfig field, scale to the field's unit).
_EKF_CONFIG_PARAMS = {
    "EK3_POS_I_GATE": ("pos_i_gate", 1.0),
    "EK3_VEL_I_GATE": ("vel_i_gate", 1.0),
    "EK3_YAW_I_GATE": ("yaw_i_gate", 1.0),
    "EK3_ACC_P_NSE": ("acc_p_nse_m_s2", 1.0),
    "EK3_ABIAS_P_NSE": ("abias_p_nse_m_s3", 1.0),
    "EK3_GYRO_P_NSE": ("gyro_p_nse_rad_s", 1.0),
    "EK3_GBIAS_P_NSE": ("gbias_p_nse_rad_s2", 1.0),
    "EK3_ACC_BIAS_LIM": ("acc_bias_lim_m_s2", 1.0),
    "EK3_GLITCH_RAD": ("glitch_rad_m", 1.0),
    "EK3_TAU_OUTPUT": ("tau_output_s", 0.01),
    "EK3_HGT_DELAY": ("hgt_delay_s", 0.001),
}
_PARAM_NAMES = frozenset(spec.name for spec in PARAM_SPECS)
_GPS_ON_PARAMS = {"GPS1_TYPE": 1.0, "EK3_SRC1_POSXY": 3.0, "EK3_SRC1_VELXY": 3.0, "EK3_SRC1_POSZ": 1.0,
                  "EK3_SRC1_VELZ": 3.0}


@dataclass(frozen=True)
class FakeAutopilotConfig:
    """Everything that makes one fake-autopilot run; defaults are an honest, slightly imperfect vehicle.

    ``origin_*`` is the geodetic point of the truth NED origin (where the vehicle boots, unless
    ``start_*`` moves it); it is what GPS reports in ``gps=True`` runs and what SIM_STATE lat/lon
    are relative to. The daemon's own origin arrives by SET_GPS_GLOBAL_ORIGIN.
    """

    seed: int = 0
    gps: bool = False
    origin_lat_deg: float = 56.4690
    origin_lon_deg: float = 84.9480
    origin_alt_m: float = 120.0
    start_north_m: float = 0.0
    start_east_m: float = 0.0
    start_yaw_rad: float = 0.0
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    wind: WindConfig = field(default_factory=lambda: WindConfig(speed_m_s=2.0, gust_std_m_s=0.7))
    ahrs: AhrsErrorConfig = field(default_factory=AhrsErrorConfig)
    baro: BaroErrorConfig = field(default_factory=BaroErrorConfig)
    gps_errors: GpsErrorConfig = field(default_factory=GpsErrorConfig)
    ekf: EkfConfig = field(default_factory=EkfConfig)
    #: Telemetry rate overrides (Hz) by message name; see fake_telemetry.DEFAULT_RATES_HZ.
    rates_hz: Mapping[str, float] = field(default_factory=dict)
    #: Parameter overrides by ArduPilot name.
    params: Mapping[str, float] = field(default_factory=dict)
    physics_dt_s: float = 0.005
    gps_rate_hz: float = 5.0
    reboot_duration_s: float = 2.0
    faults: tuple[Fault, ...] = ()
    #: UNIX time of vehicle time 0 (SYSTEM_TIME); None = wall clock at construction.
    unix_time_at_start_s: float | None = None
    #: SIM_STATE / SIMSTATE on the links carry the truth of this long ago, older than the ATTITUDE sent with
    #: them (default: as SITL, see SIM_STATE_DELAY_S). ``truth()`` in-process is always current.
    sim_state_delay_s: float = SIM_STATE_DELAY_S
    #: ArduCopter refuses to arm this soon after boot (vehicle time 0), with AP_Arming's IMU consistency
    #: texts: the accelerometers until half of it, the gyros until all of it. SITL f1 (the tlog's
    #: STATUSTEXT): "Arm: Accels inconsistent" until 12.1 s, "Arm: Gyros inconsistent" until 24.2 s after
    #: boot, 18.4 s after its EKF began using external navigation. Meanwhile the EKF sits on the ground on
    #: the start point (learning its tilt and gyro biases). 0 (the default, for quick tests): at once;
    #: ``streetnavd sim`` sets SITL's (streetnavd.sim.closed_loop.SimOptions.arm_after_boot_s).
    arm_after_boot_s: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 < self.physics_dt_s <= 0.02:
            raise ValueError("FakeAutopilotConfig.physics_dt_s must be in (0, 0.02] s")
        if not 0.0 <= self.sim_state_delay_s <= 1.0:
            raise ValueError("FakeAutopilotConfig.sim_state_delay_s must be in [0, 1] s")
        if not -90.0 <= self.origin_lat_deg <= 90.0 or not -180.0 <= self.origin_lon_deg <= 180.0:
            raise ValueError("FakeAutopilotConfig origin latitude/longitude out of range")

    @classmethod
    def ideal(cls, **overrides) -> FakeAutopilotConfig:
        """No wind, no wobble, perfect sensors (and an EKF that knows how old each estimate is): for tests
        that measure the dynamics themselves."""
        base = {
            "vehicle": VehicleConfig(vibration_peak_rad=0.0),
            "wind": WindConfig(),
            "ahrs": AhrsErrorConfig.perfect(),
            "baro": BaroErrorConfig.perfect(),
            "gps_errors": GpsErrorConfig(0.0, 0.0, 30.0, 0.0),
            "ekf": EkfConfig.perfect(),
        }
        base.update(overrides)
        return cls(**base)


@dataclass(frozen=True)
class VehicleTruth:
    """Simulator truth at ``t_s`` (vehicle time): for the camera renderer and the evaluator only."""

    t_s: float
    pose: Pose
    velocity_ned_m_s: tuple[float, float, float]
    accel_ned_m_s2: tuple[float, float, float]
    body_rates_rad_s: tuple[float, float, float]
    wind_ned_m_s: tuple[float, float, float]
    on_ground: bool
    armed: bool


@dataclass(frozen=True)
class VehicleKnowledge:
    """What the autopilot believes and reports at ``t_s`` (AHRS, barometer, EKF)."""

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    baro_alt_m: float
    position_valid: bool
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float]
    ext_nav_healthy: bool
    origin: GeoOrigin | None
    mode: CopterMode
    armed: bool


@dataclass
class AutopilotCounters:
    """Things counted for tests and reports (links add sent/received/dropped/rejected totals)."""

    messages_handled: int = 0
    not_for_us: int = 0
    heartbeats_received: int = 0
    commands_received: int = 0
    commands_accepted: int = 0
    commands_refused: int = 0
    commands_unsupported: int = 0
    arm_refused: int = 0
    setpoints_received: int = 0
    setpoints_applied: int = 0
    setpoints_ignored_not_guided: int = 0
    setpoints_rejected: int = 0
    guided_timeouts: int = 0
    ext_nav_received: int = 0
    ext_nav_fused: int = 0
    ext_nav_ignored: int = 0
    #: External positions the EKF's innovation gate (EK3_POS_I_GATE) refused, and its resets to the
    #: measurement after refusing for posRetryTime; external yaws the yaw gate refused.
    ext_nav_rejected: int = 0
    ext_nav_timeout_resets: int = 0
    ext_yaw_rejected: int = 0
    #: External velocities (ODOMETRY velocity, VISION_SPEED_ESTIMATE): received, queued for fusion
    #: (EK3_SRC1_VELXY=6), refused by the gate.
    ext_vel_received: int = 0
    ext_vel_fused: int = 0
    ext_vel_rejected: int = 0
    odometry_bad_frame: int = 0
    ext_nav_resets: int = 0
    origin_set: int = 0
    origin_ignored: int = 0
    mode_changes: int = 0
    pilot_mode_changes: int = 0
    ekf_failsafes: int = 0
    reboots: int = 0
    params_set: int = 0
    param_unknown: int = 0
    missions_uploaded: int = 0
    statustexts_sent: int = 0


class FakeAutopilot(AutopilotMessageHandlers):
    """ArduPilot-Copter stand-in; see the module docstring. Use as a context manager to close links."""

    def __init__(
        self,
        config: FakeAutopilotConfig | None = None,
        links: Sequence[str | LinkUrl] = (),
        clock: Clock | None = None,
        signing_key: bytes | None = None,
        require_signing: bool = False,
    ):
        self.config = config or FakeAutopilotConfig()
        self._clock = clock or MonotonicClock()
        self._mav = dialect_module()
        if require_signing and signing_key is None:
            raise ValueError("require_signing needs a signing key")
        seeds = np.random.SeedSequence(self.config.seed).spawn(6)
        rngs = [np.random.default_rng(s) for s in seeds]
        self.params = ParamTable(overrides=self._initial_params())
        self._sources_cache: tuple[int, int, int] | None = None
        self.vehicle = Vehicle(self._vehicle_config_from_params(self.config.vehicle), seed=self.config.seed)
        self.vehicle.place(self.config.start_north_m, self.config.start_east_m, self.config.start_yaw_rad)
        self._wind = WindModel(self._wind_config_from_params(), rngs[0])
        self._ahrs = AhrsModel(self.config.ahrs, rngs[1])
        self._baro = BaroModel(self.config.baro, rngs[2])
        self._gps = GpsModel(self.config.gps_errors, rngs[3])
        self._ekf = FakeEkf(self.config.ekf, rngs[4])
        self._configure_ekf()
        self._gyro_noise = NormalStream(rngs[5], 3)
        self.control = FlightControl(self.params)
        self.missions = MissionServer()
        self.missions.on_change = self._on_mission_change
        self.missions.home_provider = self._home_geo
        self._counts = AutopilotCounters()
        #: Every SET_POSITION_TARGET_LOCAL_NED as it arrived (what tests measure the daemon by).
        self.setpoint_log: deque[SetpointRecord] = deque(maxlen=100_000)
        #: Every mode change: (vehicle time s, mode, reason).
        self.mode_log: list[tuple[float, CopterMode, str]] = []
        self.truth_origin = GeoOrigin(self.config.origin_lat_deg, self.config.origin_lon_deg, self.config.origin_alt_m)
        self.params.on_change(self._on_param_change)

        self._t_s = 0.0
        self._boot_t_s = 0.0
        self._rebooting_until_s: float | None = None
        self._unix_at_start_s = (
            time.time() if self.config.unix_time_at_start_s is None else self.config.unix_time_at_start_s
        )
        self._wind_now = self._wind.current()
        self._gyro = (0.0, 0.0, 0.0)
        self._next_gps_s = 0.0
        self._home_locked = False
        self._home_ned: tuple[float, float, float] | None = None
        self._pending: list[Reply] = []
        self._faults = sorted(self.config.faults, key=lambda f: f.at_s)
        self._ekf_snapshot: EkfSnapshot | None = None
        delay_steps = math.ceil(self.config.sim_state_delay_s / self.config.physics_dt_s)
        #: Recent truth for the links' SIM_STATE (t_s, north, east, down, roll, pitch, yaw, vn, ve, vd, p, q, r,
        #: an, ae, ad, on_ground).
        self._truth_history: deque[tuple] = deque(maxlen=delay_steps + 4)
        self._uid = int(np.random.default_rng(self.config.seed).integers(1, 2**62))
        self._last_tick_clock_s: float | None = None
        self._links: list[FakeLink] = []
        for i, url in enumerate(links):
            link_rng = np.random.default_rng(np.random.SeedSequence([self.config.seed, 1000 + i]))
            schedule = TelemetrySchedule(self.config.rates_hz)
            self._links.append(FakeLink(url, AUTOPILOT_SYSID, AUTOPILOT_COMPID, link_rng, schedule,
                                        signing_key=signing_key, require_signing=require_signing, link_id=i))
        if self.gps_enabled:
            self._ekf.set_origin(self.truth_origin)
        self._refresh_snapshot()

    # ================================================================== lifecycle

    def close(self) -> None:
        for link in self._links:
            link.close()

    def __enter__(self) -> FakeAutopilot:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def t_s(self) -> float:
        """Vehicle time (s) since construction; continues through reboots."""
        return self._t_s

    @property
    def time_boot_ms(self) -> int:
        # The epsilon keeps summed float steps (2.9999999 s) from reading a millisecond short.
        return max(0, math.floor((self._t_s - self._boot_t_s) * 1000.0 + 1e-6))

    @property
    def links(self) -> list[FakeLink]:
        return list(self._links)

    def link_ports(self) -> list[int | None]:
        """Bound local ports of the links (useful after listening on port 0)."""
        return [link.port for link in self._links]

    @property
    def mode(self) -> CopterMode:
        return self.control.mode

    @property
    def armed(self) -> bool:
        return self.control.armed

    @property
    def gps_enabled(self) -> bool:
        return self.params.get("GPS1_TYPE") != 0

    @property
    def rebooting(self) -> bool:
        return self._rebooting_until_s is not None

    # ================================================================== truth and knowledge

    def truth(self) -> VehicleTruth:
        s = self.vehicle.state
        return VehicleTruth(
            t_s=self._t_s,
            pose=self.vehicle.pose(),
            velocity_ned_m_s=self.vehicle.velocity_ned_m_s(),
            accel_ned_m_s2=self.vehicle.accel_ned_m_s2(),
            body_rates_rad_s=(s.p_rad_s, s.q_rad_s, s.r_rad_s),
            wind_ned_m_s=self._wind_now,
            on_ground=s.on_ground,
            armed=self.control.armed,
        )

    def knowledge(self) -> VehicleKnowledge:
        e = self._snapshot()
        roll, pitch, _ = self._ekf_attitude_rpy()
        return VehicleKnowledge(
            t_s=self._t_s,
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=e.yaw_rad,
            baro_alt_m=self._baro_alt_m(),
            position_valid=e.horizontal_valid,
            position_ned_m=(e.north_m, e.east_m, e.down_m),
            velocity_ned_m_s=(e.vn_m_s, e.ve_m_s, e.vd_m_s),
            ext_nav_healthy=e.ext_nav_healthy,
            origin=self._ekf.origin,
            mode=self.control.mode,
            armed=self.control.armed,
        )

    def counters(self) -> dict[str, int]:
        """A copy of all counters, with link totals (sent, received, dropped, signature_rejected...)."""
        out = asdict(self._counts)
        out["guided_timeouts"] = self.control.guided_timeouts
        for f in ("sent", "received", "dropped_out", "dropped_in", "bad_data", "signature_rejected"):
            out[f"link_{f}"] = sum(getattr(link.counters, f) for link in self._links)
        out["ext_nav_resets"] = self._ekf.resets_absorbed + self._ekf.resets_jumped + self._counts.ext_nav_resets
        out["ext_nav_rejected"] = self._ekf.pos_rejected
        out["ext_nav_timeout_resets"] = self._ekf.pos_timeout_resets
        out["ext_yaw_rejected"] = self._ekf.yaw_rejected
        out["ext_vel_rejected"] = self._ekf.vel_rejected
        return out

    # ================================================================== physics

    def advance(self, dt_s: float) -> None:
        """Advance vehicle time by ``dt_s`` in physics steps of at most ``config.physics_dt_s``."""
        if dt_s < 0.0:
            raise ValueError(f"advance({dt_s}): time does not go back")
        n = max(1, math.ceil(dt_s / self.config.physics_dt_s - 1e-9)) if dt_s > 0 else 0
        for _ in range(n):
            self._step(dt_s / n)

    def _step(self, h: float) -> None:
        self._run_faults()
        if self._rebooting_until_s is not None and self._t_s >= self._rebooting_until_s:
            self._finish_reboot()
        self._wind_now = self._wind.step(h)
        self._ahrs.step(h)
        self._baro.step(h)
        if self.gps_enabled:
            self._gps.step(h)
        truth_v = self.vehicle.velocity_ned_m_s()
        s = self.vehicle.state
        compass = self._compass_yaw_rad() if self._ekf.wants_compass(self._t_s) else None
        # The IMU the EKF integrates: the last step's acceleration and gyro (with their error models there).
        self._ekf.predict(h, truth_v, self._t_s, self._baro_alt_m(), accel_ned_m_s2=self.vehicle.accel_ned_m_s2(),
                          gyro_yaw_rate_rad_s=self._gyro[2], true_yaw_rad=s.yaw_rad, compass_yaw_rad=compass,
                          on_ground=s.on_ground)
        if self.config.sim_state_delay_s > 0.0:
            self._record_truth()
        if self.gps_enabled and not self.rebooting and self._t_s >= self._next_gps_s:
            self._next_gps_s = self._t_s + 1.0 / self.config.gps_rate_hz
            t = self.vehicle.state
            en, ee, ed = self._gps.error_ned_m()
            self._ekf.fuse_gps((t.north_m + en, t.east_m + ee, t.down_m + ed))
        self._refresh_snapshot()
        belief = self._belief()
        self._check_ekf_failsafe(belief)
        self._update_home(belief)
        command = self.control.step(h, belief)
        if self.rebooting:
            command = type(command)(motors_on=False)
        self._step_vehicle(h, command)
        self._t_s += h
        gx, gy, gz = self._gyro_noise.next() * _GYRO_NOISE_RAD_S
        s = self.vehicle.state
        self._gyro = (s.p_rad_s + float(gx), s.q_rad_s + float(gy), s.r_rad_s + float(gz))
        self._drain_control_events()

    def _step_vehicle(self, h: float, command) -> None:
        """The airframe flies on the EKF's belief: its velocity error, and its position error where the
        airframe model has a position loop."""
        e = self._snapshot()
        s = self.vehicle.state
        vel_err = tuple(float(x) for x in self._ekf.velocity_error())
        if not _VEHICLE_TAKES_POSITION_ERROR:
            self.vehicle.step(h, command, self._wind_now, vel_err)
            return
        pos_err = (0.0, 0.0, 0.0)
        if e.horizontal_valid:
            pos_err = (e.north_m - s.north_m, e.east_m - s.east_m, e.down_m - s.down_m)
        self.vehicle.step(h, command, self._wind_now, vel_err, position_error_ned_m=pos_err)

    def _record_truth(self) -> None:
        s = self.vehicle.state
        p = self.vehicle.pose()
        self._truth_history.append((self._t_s, s.north_m, s.east_m, s.down_m, p.roll_rad, p.pitch_rad, p.yaw_rad,
                                    s.vn_m_s, s.ve_m_s, s.vd_m_s, s.p_rad_s, s.q_rad_s, s.r_rad_s, s.an_m_s2,
                                    s.ae_m_s2, s.ad_m_s2, s.on_ground))

    def _sim_state_truth(self) -> TruthView:
        """What SIM_STATE / SIMSTATE carry: the truth of ``sim_state_delay_s`` ago (the latest sample at or
        before then; the oldest kept when the history is shorter, e.g. just after start)."""
        target = self._t_s - self.config.sim_state_delay_s
        entry = None
        for rec in reversed(self._truth_history):
            entry = rec
            if rec[0] <= target + 1e-9:
                break
        if entry is None:
            return self._current_truth_view()
        (_, n, e, d, roll, pitch, yaw, vn, ve, vd, p, q, r, an, ae, ad, on_ground) = entry
        force = specific_force_body_m_s2(roll, pitch, yaw, (0.0, 0.0, 0.0) if on_ground else (an, ae, ad))
        lat, lon, alt = self.truth_origin.to_geo(n, e, d)
        return TruthView(n, e, d, roll, pitch, yaw, vn, ve, vd, p, q, r, force, lat, lon, alt)

    def _current_truth_view(self) -> TruthView:
        s = self.vehicle.state
        pose = self.vehicle.pose()
        lat, lon, alt = self.truth_origin.to_geo(s.north_m, s.east_m, s.down_m)
        return TruthView(s.north_m, s.east_m, s.down_m, pose.roll_rad, pose.pitch_rad, pose.yaw_rad, s.vn_m_s,
                         s.ve_m_s, s.vd_m_s, s.p_rad_s, s.q_rad_s, s.r_rad_s,
                         self.vehicle.specific_force_body_m_s2(), lat, lon, alt)

    def _refresh_snapshot(self) -> None:
        s = self.vehicle.state
        gps_down = None
        if self.gps_enabled:
            gps_down = s.down_m + self._gps.error_ned_m()[2]
        # The compass heading only matters before the EKF's first prediction (its boot heading).
        ahrs_yaw = self._compass_yaw_rad() if self._ekf.yaw_rad is None else 0.0
        self._ekf_snapshot = self._ekf.snapshot(
            self._t_s,
            self.vehicle.velocity_ned_m_s(),
            self._baro_alt_m(),
            gps_down,
            ahrs_yaw,
            s.yaw_rad,
            *self._sources,
        )

    def _configure_ekf(self) -> None:
        """Hand the EKF the parameter-table values it reads (VISO_*, EK3_SRC1_*, EK3_* tuning if present)."""
        p = self.params
        overrides = {fld: float(p.get(name)) * scale for name, (fld, scale) in _EKF_CONFIG_PARAMS.items()
                     if name in p}
        if overrides:
            self._ekf.config = replace(self.config.ekf, **overrides)
        vel_noise = float(p.get("VISO_VEL_M_NSE")) if "VISO_VEL_M_NSE" in p else EkfTuning.viso_vel_noise_m_s
        self._ekf.configure(EkfTuning(
            viso_delay_s=float(p.get("VISO_DELAY_MS")) / 1000.0,
            viso_pos_noise_m=float(p.get("VISO_POS_M_NSE")),
            viso_yaw_noise_rad=float(p.get("VISO_YAW_M_NSE")),
            viso_vel_noise_m_s=vel_noise,
            posxy_source=int(p.get("EK3_SRC1_POSXY")),
            velxy_source=int(p.get("EK3_SRC1_VELXY")),
            yaw_source=int(p.get("EK3_SRC1_YAW")),
        ))

    @property
    def _sources(self) -> tuple[int, int, int]:
        """(EK3_SRC1_POSXY, EK3_SRC1_POSZ, EK3_SRC1_YAW), cached until a parameter changes."""
        if self._sources_cache is None:
            p = self.params
            self._sources_cache = (int(p.get("EK3_SRC1_POSXY")), int(p.get("EK3_SRC1_POSZ")),
                                   int(p.get("EK3_SRC1_YAW")))
        return self._sources_cache

    def _snapshot(self) -> EkfSnapshot:
        assert self._ekf_snapshot is not None
        return self._ekf_snapshot

    def _belief(self) -> Belief:
        e = self._snapshot()
        return Belief(
            t_s=self._t_s,
            north_m=e.north_m,
            east_m=e.east_m,
            down_m=e.down_m,
            vn_m_s=e.vn_m_s,
            ve_m_s=e.ve_m_s,
            vd_m_s=e.vd_m_s,
            yaw_rad=e.yaw_rad,
            horizontal_valid=e.horizontal_valid,
            landed=self.vehicle.state.on_ground,
        )

    def _compass_yaw_rad(self) -> float:
        """The heading EK3_SRC1_YAW=1 fuses: the AHRS model's compass heading (offset, magnetic field,
        wander, noise; :class:`~streetnavd.sim.sensors.AhrsModel`)."""
        p = self.vehicle.pose()
        return self._ahrs.measure(p.roll_rad, p.pitch_rad, p.yaw_rad, p.north_m, p.east_m, -p.down_m)[2]

    def _ekf_attitude_rpy(self) -> tuple[float, float, float]:
        """What ATTITUDE reports (and what a companion levels its camera with): the EKF's attitude. Roll and
        pitch are the true ones (the gyros follow every motion, vibration included) plus the filter's tilt
        error (:meth:`FakeEkf.attitude_error_rad`, the output predictor's lean); yaw is the EKF's heading.
        The AHRS model's wandering roll/pitch bias is not added: it stood for this error before the EKF had a
        tilt (adding it would count it twice), and the accelerometer errors it also stood for (bias,
        vibration) are in the EKF's IMU model, where they make tilt error through the filter."""
        p = self.vehicle.pose()
        d_roll, d_pitch = self._ekf.attitude_error_rad(p.pitch_rad, p.yaw_rad)
        return p.roll_rad + d_roll, p.pitch_rad + d_pitch, self._snapshot().yaw_rad

    def _baro_alt_m(self) -> float:
        return self._baro.measure(-self.vehicle.state.down_m)

    def _update_home(self, belief: Belief) -> None:
        """ArduPilot sets home from the EKF as soon as it has a position, and again on arming."""
        if not belief.horizontal_valid or self._ekf.origin is None:
            return
        if self.control.armed and not self._home_locked:
            self._home_ned = self.control.home_ned
            self._home_locked = True
        elif self._home_ned is None:
            self._home_ned = (belief.north_m, belief.east_m, belief.down_m)
        if self.control.home_ned is None:
            self.control.home_ned = self._home_ned

    def _check_ekf_failsafe(self, belief: Belief) -> None:
        if not self.control.armed or belief.landed or belief.horizontal_valid:
            return
        if self.control.mode not in POSITION_MODES:
            return
        action = int(self.params.get("FS_EKF_ACTION"))
        target = CopterMode.ALT_HOLD if action == 2 else CopterMode.LAND
        self._counts.ekf_failsafes += 1
        self.control.set_mode(target, belief, reason="ekf failsafe")
        self._statustext(Severity.CRITICAL, f"EKF Failsafe: changed to {target.name} Mode")

    def _drain_control_events(self) -> None:
        for ev in self.control.drain_events():
            if ev.kind == "mode":
                self._counts.mode_changes += 1
                self.mode_log.append((self._t_s, CopterMode(ev.data[0]), str(ev.data[1])))
                # ArduPilot sends a HEARTBEAT at once on every mode change (Copter::set_mode), so a
                # companion learns of a pilot's takeover within a link latency, not a second.
                self._pending.append(BUILDERS["HEARTBEAT"](self._view()))  # type: ignore[arg-type]
                log.info("mode", mode=CopterMode(ev.data[0]).name, reason=ev.data[1], t_s=round(self._t_s, 3))
            elif ev.kind == "disarm":
                self._home_locked = False
                log.info("disarmed", reason=ev.data[0], t_s=round(self._t_s, 3))
            elif ev.kind == "statustext":
                self._statustext(Severity(ev.data[0]), ev.data[1])
            elif ev.kind == "mission_current":
                self._pending.append(BUILDERS["MISSION_CURRENT"](self._view()))  # type: ignore[arg-type]
            elif ev.kind == "mission_item_reached":
                self._pending.append(Reply("mission_item_reached", {"seq": ev.data[0]}))

    # ================================================================== faults

    def _run_faults(self) -> None:
        while self._faults and self._faults[0].at_s <= self._t_s:
            fault = self._faults.pop(0)
            log.info("fault", action=fault.action, value=str(fault.value), t_s=round(self._t_s, 3))
            if fault.action == "reboot":
                self.reboot()
            elif fault.action == "mode":
                assert isinstance(fault.value, CopterMode)
                self.pilot_set_mode(fault.value)
            elif fault.action == "gps":
                self.set_gps(bool(fault.value))
            elif fault.action == "drop":
                self.drop_link(float(fault.value))  # type: ignore[arg-type]
            elif fault.action == "delay":
                self.set_link_delay(float(fault.value) / 1000.0)  # type: ignore[arg-type]
            elif fault.action == "loss":
                self.set_link_loss(float(fault.value))  # type: ignore[arg-type]

    def drop_link(self, duration_s: float, link_index: int | None = None) -> None:
        """Drop everything both ways for ``duration_s`` of vehicle time (all links, or one)."""
        for i, link in enumerate(self._links):
            if link_index is None or i == link_index:
                link.drop(self._t_s, duration_s)

    def set_link_delay(self, delay_s: float, link_index: int | None = None) -> None:
        for i, link in enumerate(self._links):
            if link_index is None or i == link_index:
                link.delay_s = max(0.0, delay_s)

    def set_link_loss(self, fraction: float, link_index: int | None = None) -> None:
        if not 0.0 <= fraction <= 1.0:
            raise ValueError("loss fraction must be in [0, 1]")
        for i, link in enumerate(self._links):
            if link_index is None or i == link_index:
                link.loss_fraction = fraction

    def pilot_set_mode(self, mode: CopterMode) -> bool:
        """A pilot flips the mode switch. Refused (False) like a GCS request when the mode needs a position."""
        refusal = self.control.set_mode(mode, self._belief(), reason="pilot")
        if refusal is None:
            self._counts.pilot_mode_changes += 1
            return True
        self._statustext(Severity.WARNING, f"Mode change failed: {mode.name} {refusal}")
        return False

    def set_gps(self, enabled: bool) -> None:
        """GPS appears or fails; EKF sources follow (GPS on: EK3_SRC1_POSXY=3; off: 6)."""
        if enabled == self.gps_enabled:
            return
        if enabled:
            for name, value in _GPS_ON_PARAMS.items():
                self.params.set(name, value)
        else:
            self.params.set("GPS1_TYPE", 0.0)
            self.params.set("EK3_SRC1_POSXY", float(EK3_SRC_EXTNAV))
            self.params.set("EK3_SRC1_VELXY", 0.0)
            self.params.set("EK3_SRC1_VELZ", 0.0)

    def reboot(self) -> None:
        """Reboot: motors stop (it falls if airborne), links go quiet for ``reboot_duration_s``, then
        the autopilot comes back with time_boot_ms from zero, no origin, no home, INITIAL_MODE."""
        self._counts.reboots += 1
        self.control.disarm("reboot")
        self._drain_control_events()
        self._pending.clear()
        self._rebooting_until_s = self._t_s + self.config.reboot_duration_s
        for link in self._links:
            link.silent = True
        self._ekf.reset()
        self._home_ned = None
        self._home_locked = False
        self.control = FlightControl(self.params)
        self.control.set_mission(self.missions.items())
        self._refresh_snapshot()

    def _finish_reboot(self) -> None:
        self._rebooting_until_s = None
        self._boot_t_s = self._t_s
        self._baro.recalibrate()
        for link in self._links:
            link.silent = False
            # Message rates a GCS asked for do not survive a reboot; streams restart from the defaults.
            link.schedule = TelemetrySchedule(self.config.rates_hz, start_s=self._t_s)
        if self.gps_enabled:
            self._ekf.set_origin(self.truth_origin)
        self._statustext(Severity.INFO, "ArduCopter V4.6.0 (fake)")
        log.info("rebooted", t_s=round(self._t_s, 3))

    # ================================================================== parameters

    def _initial_params(self) -> dict[str, float]:
        p: dict[str, float] = {}
        if self.config.gps:
            p.update(_GPS_ON_PARAMS)
        v = self.config.vehicle
        p["ANGLE_MAX"] = round(math.degrees(v.tilt_max_rad) * 100)
        p["ATC_SLEW_YAW"] = math.degrees(v.yaw_rate_max_rad_s) * 100
        # The EKF3 tuning in the table mirrors the configured filter (ArduPilot's defaults unless the config
        # says otherwise); PARAM_SET changes it live (_configure_ekf).
        for name, (fld, scale) in _EKF_CONFIG_PARAMS.items():
            if name in _PARAM_NAMES:
                p[name] = round(float(getattr(self.config.ekf, fld)) / scale, 6)
        w = self.config.wind
        p["SIM_WIND_SPD"] = w.speed_m_s
        p["SIM_WIND_DIR"] = math.degrees(w.from_direction_rad) % 360.0
        p["SIM_WIND_TURB"] = w.gust_std_m_s
        p.update(self.config.params)
        return p

    def _vehicle_config_from_params(self, base: VehicleConfig) -> VehicleConfig:
        from dataclasses import replace

        return replace(
            base,
            tilt_max_rad=math.radians(float(self.params.get("ANGLE_MAX")) / 100.0),
            yaw_rate_max_rad_s=math.radians(float(self.params.get("ATC_SLEW_YAW")) / 100.0),
        )

    def _wind_config_from_params(self) -> WindConfig:
        from dataclasses import replace

        return replace(
            self.config.wind,
            speed_m_s=float(self.params.get("SIM_WIND_SPD")),
            from_direction_rad=math.radians(float(self.params.get("SIM_WIND_DIR"))),
            gust_std_m_s=float(self.params.get("SIM_WIND_TURB")),
        )

    def _on_param_change(self, name: str, value: float) -> None:
        self._sources_cache = None
        if name.startswith(("VISO_", "EK3_")):
            self._configure_ekf()
        if name in ("ANGLE_MAX", "ATC_SLEW_YAW"):
            self.vehicle.config = self._vehicle_config_from_params(self.vehicle.config)
        elif name.startswith("SIM_WIND_"):
            self._wind.reconfigure(self._wind_config_from_params())
        elif name == "GPS1_TYPE":
            if value == 0:
                self._ekf.gps_lost()
            elif self._ekf.origin is None:
                self._ekf.set_origin(self.truth_origin)

    def _home_geo(self) -> tuple[float, float, float] | None:
        origin = self._ekf.origin
        if origin is None or self._home_ned is None:
            return None
        return origin.to_geo(*self._home_ned)

    def _on_mission_change(self, mission_type: int, items: list[MissionItem]) -> None:
        if mission_type == MissionType.MISSION:
            self._counts.missions_uploaded += 1
            self.control.set_mission(items)

    # ================================================================== I/O

    def poll(self) -> int:
        """Handle what arrived on every link and send what is due. Returns messages handled."""
        handled = 0
        for link in self._links:
            for msg in link.receive(self._t_s):
                self._handle(link, msg)
                handled += 1
        for reply in self.missions.tick(self._t_s):
            self._broadcast_reply(reply)
        if self._pending:
            pending, self._pending = self._pending, []
            for reply in pending:
                self._broadcast_reply(reply)
        view: AutopilotView | None = None
        for link in self._links:
            due = link.schedule.due(self._t_s)
            if due and not link.dropping(self._t_s):
                view = view or self._view()
                for name in due:
                    reply = BUILDERS[name](view)
                    if reply is not None:
                        self._send(link, reply)
            link.flush(self._t_s)
        self._counts.messages_handled += handled
        return handled

    def tick(self) -> None:
        """One real-time iteration: advance by the clock's elapsed time, then poll."""
        now = self._clock.now_s()
        last = self._last_tick_clock_s
        self._last_tick_clock_s = now
        if last is not None:
            # A stalled process (debugger, suspended VM) must not make the physics jump seconds.
            self.advance(min(max(0.0, now - last), 0.25))
        self.poll()

    def run_realtime(self, stop: threading.Event | None = None, duration_s: float | None = None) -> None:
        """Run against the clock until ``stop`` is set (or ``duration_s`` of vehicle time passed)."""
        stop = stop or threading.Event()
        end_s = None if duration_s is None else self._t_s + duration_s
        while not stop.is_set() and (end_s is None or self._t_s < end_s):
            self.tick()
            timeout = self.config.physics_dt_s
            fds = [link.fileno() for link in self._links]
            if fds:
                try:
                    select.select(fds, [], [], timeout)
                except (OSError, ValueError):
                    time.sleep(timeout)
            else:
                time.sleep(timeout)

    def _send(self, link: FakeLink, reply: Reply) -> None:
        encode = getattr(self._mav.MAVLink, f"{reply.name}_encode")
        msg = encode(link.conn.mav, **reply.fields)
        link.send(msg, self._t_s)

    def _broadcast_reply(self, reply: Reply) -> None:
        for link in self._links:
            self._send(link, reply)

    def _reply(self, link: FakeLink, reply: Reply) -> None:
        self._send(link, reply)

    def _statustext(self, severity: Severity, text: str) -> None:
        self._counts.statustexts_sent += 1
        log.info("statustext", text=text)
        self._pending.append(Reply("statustext", {"severity": int(severity), "text": text.encode()[:50],
                                                  "id": 0, "chunk_seq": 0}))

    def _view(self) -> AutopilotView:
        e = self._snapshot()
        s = self.vehicle.state
        origin = self._ekf.origin

        def ekf_geo() -> tuple[float, float, float] | None:
            return origin.to_geo(e.north_m, e.east_m, e.down_m) if origin and e.horizontal_valid else None

        def gps_geo() -> tuple[float, float, float] | None:
            if not self.gps_enabled:
                return None
            en, ee, ed = self._gps.error_ned_m()
            return self.truth_origin.to_geo(s.north_m + en, s.east_m + ee, s.down_m + ed)

        sim_truth = self._sim_state_truth if self.config.sim_state_delay_s > 0.0 else self._current_truth_view

        roll, pitch, _ = self._ekf_attitude_rpy()
        mode = self.control.mode
        base_mode = BaseMode.CUSTOM_MODE_ENABLED | BaseMode.STABILIZE_ENABLED | BaseMode.MANUAL_INPUT_ENABLED
        if mode in POSITION_MODES:
            base_mode |= BaseMode.GUIDED_ENABLED
        if self.control.armed:
            base_mode |= BaseMode.SAFETY_ARMED
        if self._counts.ekf_failsafes and self.control.armed and not e.horizontal_valid:
            status = MAV_STATE_CRITICAL
        elif self.control.armed and not s.on_ground:
            status = MAV_STATE_ACTIVE
        else:
            status = MAV_STATE_STANDBY
        present, enabled, health = self._sensor_bits(e)
        n_items = len(self.control.mission)
        return AutopilotView(
            t_s=self._t_s,
            time_boot_ms=self.time_boot_ms,
            unix_time_us=int((self._unix_at_start_s + self._t_s) * 1e6),
            custom_mode=int(mode),
            base_mode=int(base_mode),
            system_status=status,
            attitude_rpy_rad=(roll, pitch, e.yaw_rad),
            gyro_rad_s=self._gyro,
            ekf=e,
            baro_alt_m=self._baro_alt_m(),
            home_ned=self._home_ned,
            origin=origin,
            landed_state=int(self.control.landed_state(self._belief())),
            gps_enabled=self.gps_enabled,
            sensors_present=present,
            sensors_enabled=enabled,
            sensors_health=health,
            mission_current=self.control.mission_current,
            mission_total=max(0, n_items - 1),
            mission_state=(1 if n_items <= 1 else (3 if mode == CopterMode.AUTO else 2)),
            throttle_pct=(0 if not self.control.armed or s.on_ground else 50),
            uid=self._uid,
            truth_fn=self._current_truth_view,
            sim_truth_fn=sim_truth,
            home_geo_fn=self._home_geo,
            ekf_geo_fn=ekf_geo,
            gps_geo_fn=gps_geo,
        )

    def _sensor_bits(self, e: EkfSnapshot) -> tuple[int, int, int]:
        present = enabled = health = _SENSORS_BASE
        # No fence: ArduPilot still reports the fence bit healthy (MAVProxy says "fence breach" otherwise).
        health |= _SENSOR_GEOFENCE
        if self.gps_enabled:
            present |= _SENSOR_GPS
            enabled |= _SENSOR_GPS
            health |= _SENSOR_GPS
        if int(self.params.get("VISO_TYPE")) != 0:
            present |= _SENSOR_VISION
            enabled |= _SENSOR_VISION
            if e.ext_nav_healthy:
                health |= _SENSOR_VISION
        if self._prearm_failures():
            health &= _SENSOR_NOT_PREARM
        if not e.horizontal_valid:
            health &= _SENSOR_NOT_XY_CONTROL
        return present, enabled, health


#: SYS_STATUS bits as plain ints (built once: IntFlag arithmetic at every message costs).
_SENSORS_BASE = int(SysSensor.GYRO | SysSensor.ACCEL | SysSensor.MAG | SysSensor.ABSOLUTE_PRESSURE | SysSensor.AHRS
                    | SysSensor.ANGULAR_RATE_CONTROL | SysSensor.ATTITUDE_STABILIZATION | SysSensor.YAW_POSITION
                    | SysSensor.Z_ALTITUDE_CONTROL | SysSensor.XY_POSITION_CONTROL | SysSensor.MOTOR_OUTPUTS
                    | SysSensor.PREARM_CHECK)
_SENSOR_GEOFENCE = int(SysSensor.GEOFENCE)
_SENSOR_GPS = int(SysSensor.GPS)
_SENSOR_VISION = int(SysSensor.VISION_POSITION)
_SENSOR_NOT_PREARM = int(~SysSensor.PREARM_CHECK)
_SENSOR_NOT_XY_CONTROL = int(~SysSensor.XY_POSITION_CONTROL)


def specific_force_body_m_s2(roll_rad: float, pitch_rad: float, yaw_rad: float,
                             accel_ned_m_s2: tuple[float, float, float]) -> tuple[float, float, float]:
    """What an accelerometer on the body reads (acceleration minus gravity, body FRD)."""
    f_ned = np.array([accel_ned_m_s2[0], accel_ned_m_s2[1], accel_ned_m_s2[2] - G_M_S2])
    f_body = rotation_ned_from_body(roll_rad, pitch_rad, yaw_rad).T @ f_ned
    return (float(f_body[0]), float(f_body[1]), float(f_body[2]))


#: Names of the autopilot's own counters (``counters()`` adds ``link_*`` totals).
COUNTER_NAMES = tuple(f.name for f in fields(AutopilotCounters))
