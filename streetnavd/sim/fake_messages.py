"""Telemetry the fake autopilot sends, built from one snapshot of its state.

:class:`AutopilotView` is taken once per poll; each builder turns it into a :class:`Reply`
(pymavlink message name and fields) or ``None`` when the message has nothing true to say (no
LOCAL_POSITION_NED without a position, no HOME_POSITION before home is set). Builders are pure so
that field mapping and units can be read and tested in one place.

What the vehicle *knows* (EKF, barometer) goes into ATTITUDE (the EKF's attitude: truth + its tilt error,
its heading), LOCAL_POSITION_NED, GLOBAL_POSITION_INT, VFR_HUD, ALTITUDE; simulator *truth* goes only into
SIM_STATE and SIMSTATE, and there as the truth of ``FakeAutopilotConfig.sim_state_delay_s`` ago
(``sim_truth``: SITL sends the truth of the ATTITUDE's instant, so 0 by default; a delay makes it older than
the ATTITUDE sent with it).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

from streetnavd.mavlink.constants import (
    ARDUPILOT_COPTER_CAPABILITIES,
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_TYPE_QUADROTOR,
    GpsFixType,
)
from streetnavd.sim.autopilot_ekf import EkfSnapshot, GeoOrigin
from streetnavd.sim.autopilot_mission import Reply

#: ArduPilot 4.6.0, official release (FIRMWARE_VERSION_TYPE_OFFICIAL = 255).
FLIGHT_SW_VERSION = (4 << 24) | (6 << 16) | (0 << 8) | 255


@dataclass(frozen=True)
class TruthView:
    north_m: float
    east_m: float
    down_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    p_rad_s: float
    q_rad_s: float
    r_rad_s: float
    specific_force_body_m_s2: tuple[float, float, float]
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


@dataclass
class AutopilotView:
    """Everything telemetry needs at one instant (vehicle clock).

    The geodetic fields are computed on first use (pymap3d costs ~0.2 ms a call, and most polls
    send nothing that needs them).
    """

    t_s: float
    time_boot_ms: int
    unix_time_us: int
    custom_mode: int
    base_mode: int
    system_status: int
    #: The EKF's attitude (roll, pitch, yaw): ATTITUDE, and the heading of GLOBAL_POSITION_INT / VFR_HUD.
    attitude_rpy_rad: tuple[float, float, float]
    gyro_rad_s: tuple[float, float, float]
    ekf: EkfSnapshot
    baro_alt_m: float
    home_ned: tuple[float, float, float] | None
    origin: GeoOrigin | None
    landed_state: int
    gps_enabled: bool
    sensors_present: int
    sensors_enabled: int
    sensors_health: int
    mission_current: int
    mission_total: int
    mission_state: int
    throttle_pct: int
    uid: int
    truth_fn: Callable[[], TruthView]
    sim_truth_fn: Callable[[], TruthView]
    home_geo_fn: Callable[[], tuple[float, float, float] | None]
    ekf_geo_fn: Callable[[], tuple[float, float, float] | None]
    gps_geo_fn: Callable[[], tuple[float, float, float] | None]

    @cached_property
    def truth(self) -> TruthView:
        """The truth now (GPS_RAW_INT's ground speed and course)."""
        return self.truth_fn()

    @cached_property
    def sim_truth(self) -> TruthView:
        """The truth SIM_STATE / SIMSTATE carry: delayed as on a real SITL link."""
        return self.sim_truth_fn()

    @cached_property
    def home_geo(self) -> tuple[float, float, float] | None:
        return self.home_geo_fn()

    @cached_property
    def ekf_geo(self) -> tuple[float, float, float] | None:
        return self.ekf_geo_fn()

    @cached_property
    def gps_geo(self) -> tuple[float, float, float] | None:
        return self.gps_geo_fn()


def _cdeg_heading(yaw_rad: float) -> int:
    return round(math.degrees(yaw_rad) % 360.0 * 100) % 36000


def heartbeat(v: AutopilotView) -> Reply:
    return Reply("heartbeat", {"type": MAV_TYPE_QUADROTOR, "autopilot": MAV_AUTOPILOT_ARDUPILOTMEGA,
                               "base_mode": v.base_mode, "custom_mode": v.custom_mode,
                               "system_status": v.system_status, "mavlink_version": 3})


def sys_status(v: AutopilotView) -> Reply:
    return Reply("sys_status", {
        "onboard_control_sensors_present": v.sensors_present,
        "onboard_control_sensors_enabled": v.sensors_enabled,
        "onboard_control_sensors_health": v.sensors_health,
        "load": 250, "voltage_battery": 16200, "current_battery": 1200 if v.throttle_pct else 50,
        "battery_remaining": 80, "drop_rate_comm": 0, "errors_comm": 0,
        "errors_count1": 0, "errors_count2": 0, "errors_count3": 0, "errors_count4": 0,
        "onboard_control_sensors_present_extended": 0, "onboard_control_sensors_enabled_extended": 0,
        "onboard_control_sensors_health_extended": 0,
    })


def system_time(v: AutopilotView) -> Reply:
    return Reply("system_time", {"time_unix_usec": v.unix_time_us, "time_boot_ms": v.time_boot_ms})


def attitude(v: AutopilotView) -> Reply:
    r, p, y = v.attitude_rpy_rad
    gx, gy, gz = v.gyro_rad_s
    return Reply("attitude", {"time_boot_ms": v.time_boot_ms, "roll": r, "pitch": p, "yaw": y,
                              "rollspeed": gx, "pitchspeed": gy, "yawspeed": gz})


def local_position_ned(v: AutopilotView) -> Reply | None:
    e = v.ekf
    if not e.horizontal_valid:
        return None
    return Reply("local_position_ned", {"time_boot_ms": v.time_boot_ms, "x": e.north_m, "y": e.east_m,
                                        "z": e.down_m, "vx": e.vn_m_s, "vy": e.ve_m_s, "vz": e.vd_m_s})


def _relative_alt_m(v: AutopilotView) -> float:
    home_down = v.home_ned[2] if v.home_ned else 0.0
    return home_down - v.ekf.down_m


def global_position_int(v: AutopilotView) -> Reply:
    e = v.ekf
    if v.ekf_geo is not None:
        lat, lon, _ = v.ekf_geo
        lat_e7, lon_e7 = round(lat * 1e7), round(lon * 1e7)
    else:
        lat_e7 = lon_e7 = 0
    base_alt_m = v.origin.alt_m if v.origin else 0.0
    return Reply("global_position_int", {
        "time_boot_ms": v.time_boot_ms, "lat": lat_e7, "lon": lon_e7,
        "alt": round((base_alt_m - e.down_m) * 1000), "relative_alt": round(_relative_alt_m(v) * 1000),
        "vx": round(e.vn_m_s * 100), "vy": round(e.ve_m_s * 100), "vz": round(e.vd_m_s * 100),
        "hdg": _cdeg_heading(v.attitude_rpy_rad[2]),
    })


def vfr_hud(v: AutopilotView) -> Reply:
    e = v.ekf
    speed = math.hypot(e.vn_m_s, e.ve_m_s)
    base_alt_m = v.origin.alt_m if v.origin else 0.0
    return Reply("vfr_hud", {"airspeed": speed, "groundspeed": speed,
                             "heading": round(math.degrees(v.attitude_rpy_rad[2]) % 360.0) % 360,
                             "throttle": v.throttle_pct, "alt": base_alt_m - e.down_m, "climb": -e.vd_m_s})


def altitude(v: AutopilotView) -> Reply:
    base_alt_m = v.origin.alt_m if v.origin else 0.0
    return Reply("altitude", {"time_usec": v.time_boot_ms * 1000, "altitude_monotonic": base_alt_m + v.baro_alt_m,
                              "altitude_amsl": base_alt_m - v.ekf.down_m, "altitude_local": -v.ekf.down_m,
                              "altitude_relative": _relative_alt_m(v), "altitude_terrain": float("nan"),
                              "bottom_clearance": -1.0})


def extended_sys_state(v: AutopilotView) -> Reply:
    return Reply("extended_sys_state", {"vtol_state": 0, "landed_state": v.landed_state})


def home_position(v: AutopilotView) -> Reply | None:
    if v.home_geo is None or v.home_ned is None:
        return None
    lat, lon, alt = v.home_geo
    n, e, d = v.home_ned
    return Reply("home_position", {"latitude": round(lat * 1e7), "longitude": round(lon * 1e7),
                                   "altitude": round(alt * 1000), "x": n, "y": e, "z": d,
                                   "q": [1.0, 0.0, 0.0, 0.0], "approach_x": 0.0, "approach_y": 0.0,
                                   "approach_z": 0.0, "time_usec": v.time_boot_ms * 1000})


def gps_global_origin(v: AutopilotView) -> Reply | None:
    if v.origin is None:
        return None
    o = v.origin
    return Reply("gps_global_origin", {"latitude": round(o.lat_deg * 1e7), "longitude": round(o.lon_deg * 1e7),
                                       "altitude": round(o.alt_m * 1000), "time_usec": v.time_boot_ms * 1000})


def gps_raw_int(v: AutopilotView) -> Reply:
    common = {"time_usec": v.time_boot_ms * 1000, "alt_ellipsoid": 0, "h_acc": 0, "v_acc": 0, "vel_acc": 0,
              "hdg_acc": 0, "yaw": 0}
    if not v.gps_enabled or v.gps_geo is None:
        return Reply("gps_raw_int", {**common, "fix_type": int(GpsFixType.NO_GPS), "lat": 0, "lon": 0, "alt": 0,
                                     "eph": 65535, "epv": 65535, "vel": 65535, "cog": 65535,
                                     "satellites_visible": 0})
    lat, lon, alt = v.gps_geo
    t = v.truth
    speed = math.hypot(t.vn_m_s, t.ve_m_s)
    return Reply("gps_raw_int", {**common, "fix_type": int(GpsFixType.FIX_3D), "lat": round(lat * 1e7),
                                 "lon": round(lon * 1e7), "alt": round(alt * 1000), "eph": 80, "epv": 120,
                                 "vel": round(speed * 100),
                                 "cog": _cdeg_heading(math.atan2(t.ve_m_s, t.vn_m_s)) if speed > 0.5 else 0,
                                 "satellites_visible": 14, "h_acc": 800, "v_acc": 1500, "vel_acc": 100})


def ekf_status_report(v: AutopilotView) -> Reply:
    e = v.ekf
    return Reply("ekf_status_report", {"flags": e.flags, "velocity_variance": 0.1,
                                       "pos_horiz_variance": e.pos_horiz_variance, "pos_vert_variance": 0.1,
                                       "compass_variance": 0.05, "terrain_alt_variance": 0.0,
                                       "airspeed_variance": 0.0})


def mission_current(v: AutopilotView) -> Reply:
    return Reply("mission_current", {"seq": v.mission_current, "total": v.mission_total,
                                     "mission_state": v.mission_state, "mission_mode": 1 if v.custom_mode == 3 else 0})


def _truth_quaternion(t: TruthView) -> tuple[float, float, float, float]:
    cr, sr = math.cos(t.roll_rad / 2), math.sin(t.roll_rad / 2)
    cp, sp = math.cos(t.pitch_rad / 2), math.sin(t.pitch_rad / 2)
    cy, sy = math.cos(t.yaw_rad / 2), math.sin(t.yaw_rad / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def sim_state(v: AutopilotView) -> Reply:
    """SIM_STATE (108): simulator truth (of ``sim_state_delay_s`` ago). lat/lon also as degE7 (the float
    fields are only ~1 m precise)."""
    t = v.sim_truth
    q1, q2, q3, q4 = _truth_quaternion(t)
    fx, fy, fz = t.specific_force_body_m_s2
    return Reply("sim_state", {"q1": q1, "q2": q2, "q3": q3, "q4": q4, "roll": t.roll_rad, "pitch": t.pitch_rad,
                               "yaw": t.yaw_rad, "xacc": fx, "yacc": fy, "zacc": fz, "xgyro": t.p_rad_s,
                               "ygyro": t.q_rad_s, "zgyro": t.r_rad_s, "lat": t.lat_deg, "lon": t.lon_deg,
                               "alt": t.alt_amsl_m, "std_dev_horz": 0.0, "std_dev_vert": 0.0, "vn": t.vn_m_s,
                               "ve": t.ve_m_s, "vd": t.vd_m_s, "lat_int": round(t.lat_deg * 1e7),
                               "lon_int": round(t.lon_deg * 1e7)})


def simstate(v: AutopilotView) -> Reply:
    """ArduPilot SITL's SIMSTATE (164): truth attitude, body accelerations and rates, lat/lng degE7 (delayed
    like SIM_STATE)."""
    t = v.sim_truth
    fx, fy, fz = t.specific_force_body_m_s2
    return Reply("simstate", {"roll": t.roll_rad, "pitch": t.pitch_rad, "yaw": t.yaw_rad, "xacc": fx, "yacc": fy,
                              "zacc": fz, "xgyro": t.p_rad_s, "ygyro": t.q_rad_s, "zgyro": t.r_rad_s,
                              "lat": round(t.lat_deg * 1e7), "lng": round(t.lon_deg * 1e7)})


def autopilot_version(v: AutopilotView) -> Reply:
    return Reply("autopilot_version", {
        "capabilities": int(ARDUPILOT_COPTER_CAPABILITIES), "flight_sw_version": FLIGHT_SW_VERSION,
        "middleware_sw_version": 0, "os_sw_version": 0, "board_version": 0,
        "flight_custom_version": list(b"fakeap\x00\x00"), "middleware_custom_version": [0] * 8,
        "os_custom_version": [0] * 8, "vendor_id": 0, "product_id": 0, "uid": v.uid, "uid2": [0] * 18,
    })


#: Streamed telemetry builders by message name (TelemetrySchedule names).
BUILDERS: dict[str, Callable[[AutopilotView], Reply | None]] = {
    "HEARTBEAT": heartbeat,
    "SYS_STATUS": sys_status,
    "SYSTEM_TIME": system_time,
    "GPS_RAW_INT": gps_raw_int,
    "ATTITUDE": attitude,
    "LOCAL_POSITION_NED": local_position_ned,
    "GLOBAL_POSITION_INT": global_position_int,
    "VFR_HUD": vfr_hud,
    "ALTITUDE": altitude,
    "EXTENDED_SYS_STATE": extended_sys_state,
    "HOME_POSITION": home_position,
    "GPS_GLOBAL_ORIGIN": gps_global_origin,
    "EKF_STATUS_REPORT": ekf_status_report,
    "MISSION_CURRENT": mission_current,
    "SIM_STATE": sim_state,
    "SIMSTATE": simstate,
    "AUTOPILOT_VERSION": autopilot_version,
}
