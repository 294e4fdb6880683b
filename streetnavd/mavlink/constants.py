"""MAVLink and ArduPilot numbers the daemon and the fake autopilot agree on (MAVLINK.md).

Kept here, not looked up in pymavlink each time, so that code reading a setpoint or a heartbeat
says what it means (``TypeMask.VELOCITY_YAW``) and so the pure core never imports a dialect.
Values are checked against pymavlink's ardupilotmega dialect in the tests.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag

#: The autopilot's own ids (ArduPilot default).
AUTOPILOT_SYSID = 1
AUTOPILOT_COMPID = 1

#: Component ids a companion computer may use (MAVLINK.md "Identity and heartbeat").
COMPID_ONBOARD_COMPUTER = 191
COMPID_VISUAL_INERTIAL_ODOMETRY = 197

# HEARTBEAT fields.
MAV_TYPE_QUADROTOR = 2
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5
MAV_STATE_POWEROFF = 7


class BaseMode(IntFlag):
    """HEARTBEAT.base_mode bits ArduPilot sets."""

    CUSTOM_MODE_ENABLED = 1
    GUIDED_ENABLED = 8
    STABILIZE_ENABLED = 16
    MANUAL_INPUT_ENABLED = 64
    SAFETY_ARMED = 128


class CopterMode(IntEnum):
    """ArduPilot Copter flight modes: HEARTBEAT.custom_mode and MAV_CMD_DO_SET_MODE param2."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21

    @classmethod
    def from_name(cls, name: str) -> CopterMode:
        """``"guided"`` -> ``CopterMode.GUIDED``; raises ``ValueError`` naming the choices."""
        try:
            return cls[name.strip().upper()]
        except KeyError:
            choices = ", ".join(m.name for m in cls)
            raise ValueError(f"unknown Copter mode {name!r} (one of {choices})") from None


class TypeMask(IntFlag):
    """SET_POSITION_TARGET_*.type_mask: a set bit means *ignore* that field."""

    X_IGNORE = 1
    Y_IGNORE = 2
    Z_IGNORE = 4
    VX_IGNORE = 8
    VY_IGNORE = 16
    VZ_IGNORE = 32
    AX_IGNORE = 64
    AY_IGNORE = 128
    AZ_IGNORE = 256
    FORCE_SET = 512
    YAW_IGNORE = 1024
    YAW_RATE_IGNORE = 2048

    POSITION_IGNORE = X_IGNORE | Y_IGNORE | Z_IGNORE
    VELOCITY_IGNORE = VX_IGNORE | VY_IGNORE | VZ_IGNORE
    ACCEL_IGNORE = AX_IGNORE | AY_IGNORE | AZ_IGNORE


#: The combinations streetnavd sends (MAVLINK.md "Velocity + yaw setpoints").
TYPE_MASK_VELOCITY_YAW = 2503
TYPE_MASK_VELOCITY_YAW_RATE = 1479
TYPE_MASK_VELOCITY = 3527
TYPE_MASK_POSITION = 3576
TYPE_MASK_POSITION_YAW = 2552  # a hold over a point (streetnavd.onboard.hold_target)


class MavFrame(IntEnum):
    """MAV_FRAME values that appear on our links."""

    GLOBAL = 0
    LOCAL_NED = 1
    MISSION = 2
    GLOBAL_RELATIVE_ALT = 3
    GLOBAL_INT = 5
    GLOBAL_RELATIVE_ALT_INT = 6
    LOCAL_OFFSET_NED = 7
    BODY_NED = 8
    BODY_OFFSET_NED = 9
    BODY_FRD = 12
    LOCAL_FRD = 20


#: ODOMETRY frames ArduPilot accepts; anything else is dropped silently (MAVLINK.md).
ODOMETRY_FRAME_ID = MavFrame.LOCAL_FRD
ODOMETRY_CHILD_FRAME_ID = MavFrame.BODY_FRD


class Capability(IntFlag):
    """AUTOPILOT_VERSION.capabilities bits (MAV_PROTOCOL_CAPABILITY)."""

    MISSION_FLOAT = 1
    PARAM_FLOAT = 2
    MISSION_INT = 4
    COMMAND_INT = 8
    SET_ATTITUDE_TARGET = 64
    SET_POSITION_TARGET_LOCAL_NED = 128
    SET_POSITION_TARGET_GLOBAL_INT = 256
    FLIGHT_TERMINATION = 2048
    MAVLINK2 = 8192
    MISSION_FENCE = 16384
    MISSION_RALLY = 32768
    PARAM_ENCODE_C_CAST = 131072


#: What ArduPilot Copter advertises (less terrain/FTP, which the fake does not implement).
ARDUPILOT_COPTER_CAPABILITIES = (
    Capability.MISSION_FLOAT
    | Capability.PARAM_FLOAT
    | Capability.MISSION_INT
    | Capability.COMMAND_INT
    | Capability.SET_ATTITUDE_TARGET
    | Capability.SET_POSITION_TARGET_LOCAL_NED
    | Capability.SET_POSITION_TARGET_GLOBAL_INT
    | Capability.FLIGHT_TERMINATION
    | Capability.MAVLINK2
    | Capability.PARAM_ENCODE_C_CAST
)


class MavResult(IntEnum):
    """COMMAND_ACK.result."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class MavCmd(IntEnum):
    """MAV_CMD numbers the fake autopilot answers and the daemon sends."""

    NAV_WAYPOINT = 16
    NAV_LOITER_UNLIM = 17
    NAV_RETURN_TO_LAUNCH = 20
    NAV_LAND = 21
    NAV_TAKEOFF = 22
    CONDITION_YAW = 115
    DO_SET_MODE = 176
    DO_CHANGE_SPEED = 178
    DO_SET_HOME = 179
    DO_REPOSITION = 192
    DO_FLIGHTTERMINATION = 185
    PREFLIGHT_REBOOT_SHUTDOWN = 246
    MISSION_START = 300
    COMPONENT_ARM_DISARM = 400
    GET_HOME_POSITION = 410
    SET_MESSAGE_INTERVAL = 511
    REQUEST_MESSAGE = 512
    REQUEST_AUTOPILOT_CAPABILITIES = 520


#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming or disarming (skips checks).
ARM_FORCE_MAGIC = 21196


class LandedState(IntEnum):
    """EXTENDED_SYS_STATE.landed_state."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class MissionResult(IntEnum):
    """MISSION_ACK.type (MAV_MISSION_RESULT)."""

    ACCEPTED = 0
    ERROR = 1
    UNSUPPORTED_FRAME = 2
    UNSUPPORTED = 3
    NO_SPACE = 4
    INVALID = 5
    INVALID_SEQUENCE = 13
    DENIED = 14
    OPERATION_CANCELLED = 15


class MissionType(IntEnum):
    MISSION = 0
    FENCE = 1
    RALLY = 2
    ALL = 255


class Severity(IntEnum):
    """STATUSTEXT.severity (MAV_SEVERITY)."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class GpsFixType(IntEnum):
    NO_GPS = 0
    NO_FIX = 1
    FIX_2D = 2
    FIX_3D = 3


class EkfFlags(IntFlag):
    """EKF_STATUS_REPORT.flags (EKF_STATUS_FLAGS)."""

    ATTITUDE = 1
    VELOCITY_HORIZ = 2
    VELOCITY_VERT = 4
    POS_HORIZ_REL = 8
    POS_HORIZ_ABS = 16
    POS_VERT_ABS = 32
    POS_VERT_AGL = 64
    CONST_POS_MODE = 128
    PRED_POS_HORIZ_REL = 256
    PRED_POS_HORIZ_ABS = 512
    UNINITIALIZED = 1024


class SysSensor(IntFlag):
    """SYS_STATUS onboard_control_sensors_* bits the fake reports."""

    GYRO = 1
    ACCEL = 2
    MAG = 4
    ABSOLUTE_PRESSURE = 8
    GPS = 32
    VISION_POSITION = 256
    ANGULAR_RATE_CONTROL = 1024
    ATTITUDE_STABILIZATION = 2048
    YAW_POSITION = 4096
    Z_ALTITUDE_CONTROL = 8192
    XY_POSITION_CONTROL = 16384
    MOTOR_OUTPUTS = 32768
    GEOFENCE = 1048576
    AHRS = 2097152
    PREARM_CHECK = 268435456


# Message ids used by rate requests (SET_MESSAGE_INTERVAL, REQUEST_MESSAGE).
MSG_ID = {
    "HEARTBEAT": 0,
    "SYS_STATUS": 1,
    "SYSTEM_TIME": 2,
    "PARAM_VALUE": 22,
    "GPS_RAW_INT": 24,
    "ATTITUDE": 30,
    "LOCAL_POSITION_NED": 32,
    "GLOBAL_POSITION_INT": 33,
    "MISSION_CURRENT": 42,
    "GPS_GLOBAL_ORIGIN": 49,
    "VFR_HUD": 74,
    "SIM_STATE": 108,
    "ALTITUDE": 141,
    "AUTOPILOT_VERSION": 148,
    "SIMSTATE": 164,
    "EKF_STATUS_REPORT": 193,
    "HOME_POSITION": 242,
    "EXTENDED_SYS_STATE": 245,
}
