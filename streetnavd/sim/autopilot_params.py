"""The fake autopilot's parameter table: an ArduPilot Copter subset with ArduPilot names and types.

Only parameters the fake models (or that clients commonly read) are here; each one listed under
"live" changes behaviour when set, the rest are stored and echoed. Real ArduPilot needs a reboot
after changing VISO_TYPE, EK3_SRC1_* or GPS1_TYPE; the fake applies them at once (tests set them
before flight, so the difference does not matter there).

Defaults are those of a vehicle set up for GPS-free flight from external navigation
(MAVLINK.md): VISO_TYPE=3, EK3_SRC1_POSXY=6, EK3_SRC1_VELXY=0, EK3_SRC1_POSZ=1 (baro),
EK3_SRC1_VELZ=0, EK3_SRC1_YAW=1 (compass), GPS1_TYPE=0.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from streetnavd.mavlink.params import ParamType, coerce_param_value

# EK3_SRCn_* source values.
EK3_SRC_NONE = 0
EK3_SRC_BARO = 1
EK3_SRC_GPS = 3
EK3_SRC_EXTNAV = 6
EK3_SRC_COMPASS = 1


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    type: ParamType
    #: What it does in the fake ("stored" when it is only echoed).
    doc: str = "stored"


#: Order is the PARAM_VALUE index order.
PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("FORMAT_VERSION", 120, ParamType.INT16),
    ParamSpec("SYSID_THISMAV", 1, ParamType.INT16),
    ParamSpec("SYSID_MYGCS", 255, ParamType.INT16),
    ParamSpec("FRAME_CLASS", 1, ParamType.INT8),
    ParamSpec("FRAME_TYPE", 1, ParamType.INT8),
    ParamSpec("INITIAL_MODE", 0, ParamType.INT8, "mode after boot/reboot"),
    ParamSpec("ARMING_CHECK", 1, ParamType.INT32, "0 skips the pre-arm checks"),
    ParamSpec("DISARM_DELAY", 10, ParamType.INT8, "auto-disarm after this many s landed (0: never)"),
    ParamSpec("GUID_TIMEOUT", 3.0, ParamType.REAL32, "GUIDED velocity/yaw-rate command lifetime (s)"),
    ParamSpec("GUID_OPTIONS", 0, ParamType.INT32,
              "bit 4 (16): velocity targets do not stabilise position (no pull back to the integrated target)"),
    ParamSpec("FS_GCS_ENABLE", 0, ParamType.INT8),
    ParamSpec("FS_GCS_TIMEOUT", 5.0, ParamType.REAL32),
    ParamSpec("FS_EKF_ACTION", 1, ParamType.INT8, "on EKF position loss when armed: 1 LAND, 2 ALT_HOLD"),
    ParamSpec("FS_EKF_THRESH", 0.8, ParamType.REAL32),
    ParamSpec("AHRS_EKF_TYPE", 3, ParamType.INT8),
    ParamSpec("GPS1_TYPE", 0, ParamType.INT8, "0 no GPS, otherwise GPS on"),
    ParamSpec("VISO_TYPE", 3, ParamType.INT8, "0 ignore external nav; 1 resets jump; 3 resets absorbed"),
    ParamSpec("VISO_POS_M_NSE", 0.2, ParamType.REAL32),
    ParamSpec("VISO_YAW_M_NSE", 0.2, ParamType.REAL32),
    ParamSpec("VISO_VEL_M_NSE", 0.1, ParamType.REAL32, "floor of the external velocity noise (m/s)"),
    ParamSpec("VISO_DELAY_MS", 10, ParamType.INT16),
    ParamSpec("EK3_SRC1_POSXY", EK3_SRC_EXTNAV, ParamType.INT8, "3 GPS, 6 external nav"),
    ParamSpec("EK3_SRC1_VELXY", 0, ParamType.INT8, "3 needs GPS"),
    ParamSpec("EK3_SRC1_POSZ", EK3_SRC_BARO, ParamType.INT8, "1 baro, 3 GPS, 6 external nav"),
    ParamSpec("EK3_SRC1_VELZ", 0, ParamType.INT8, "3 needs GPS"),
    ParamSpec("EK3_SRC1_YAW", EK3_SRC_COMPASS, ParamType.INT8, "1 compass, 6 external nav"),
    # EKF3 tuning the fake's filter reads (streetnavd.sim.autopilot_ekf); ArduPilot's defaults.
    ParamSpec("EK3_POS_I_GATE", 500, ParamType.INT16, "position innovation gate (percent of a sigma)"),
    ParamSpec("EK3_VEL_I_GATE", 500, ParamType.INT16, "velocity innovation gate (percent of a sigma)"),
    ParamSpec("EK3_YAW_I_GATE", 300, ParamType.INT16, "yaw innovation gate (percent of a sigma)"),
    ParamSpec("EK3_ACC_P_NSE", 0.35, ParamType.REAL32, "accelerometer process noise (m/s/s)"),
    ParamSpec("EK3_GYRO_P_NSE", 0.015, ParamType.REAL32, "gyro process noise (rad/s): heading and tilt"),
    ParamSpec("EK3_TAU_OUTPUT", 25, ParamType.INT8, "output predictor time constant (cs)"),
    ParamSpec("EK3_HGT_DELAY", 60, ParamType.INT16, "height measurement delay (ms): sets the fusion horizon"),
    ParamSpec("WPNAV_SPEED", 1000.0, ParamType.REAL32, "horizontal speed limit (cm/s)"),
    ParamSpec("WPNAV_SPEED_UP", 250.0, ParamType.REAL32, "climb speed limit (cm/s)"),
    ParamSpec("WPNAV_SPEED_DN", 150.0, ParamType.REAL32, "descent speed limit (cm/s)"),
    ParamSpec("WPNAV_ACCEL", 250.0, ParamType.REAL32, "position-controller acceleration (cm/s/s)"),
    ParamSpec("WPNAV_RADIUS", 200.0, ParamType.REAL32, "waypoint acceptance radius (cm)"),
    ParamSpec("WP_YAW_BEHAVIOR", 2, ParamType.INT8, "0 hold yaw, else face the direction of travel"),
    ParamSpec("LAND_SPEED", 50, ParamType.INT16, "final descent (cm/s)"),
    ParamSpec("LAND_SPEED_HIGH", 0, ParamType.INT16, "descent above LAND_ALT_LOW (cm/s, 0: WPNAV_SPEED_DN)"),
    ParamSpec("LAND_ALT_LOW", 1000, ParamType.INT16, "(cm)"),
    ParamSpec("RTL_ALT", 1500, ParamType.INT32, "(cm)"),
    ParamSpec("RTL_SPEED", 0, ParamType.INT16, "(cm/s, 0: WPNAV_SPEED)"),
    ParamSpec("ANGLE_MAX", 3000, ParamType.INT16, "tilt limit (cdeg)"),
    ParamSpec("ATC_SLEW_YAW", 6000.0, ParamType.REAL32, "yaw rate limit (cdeg/s)"),
    # The airframe's "arducopter" dynamics (streetnavd.sim.vehicle.PARAM_LINKS maps them onto
    # VehicleConfig); defaults as ArduCopter SITL V4.7.0-dev reads them back.
    ParamSpec("PSC_JERK_XY", 5.0, ParamType.REAL32, "jerk limit of the shaped horizontal path (m/s/s/s)"),
    ParamSpec("PSC_POSXY_P", 1.0, ParamType.REAL32, "horizontal position P (1/s)"),
    ParamSpec("PSC_VELXY_P", 2.0, ParamType.REAL32, "horizontal velocity P (1/s)"),
    ParamSpec("PSC_VELXY_I", 1.0, ParamType.REAL32, "horizontal velocity I (1/s/s)"),
    ParamSpec("PSC_VELXY_D", 0.25, ParamType.REAL32, "horizontal velocity D"),
    ParamSpec("PSC_VELXY_IMAX", 1000.0, ParamType.REAL32, "horizontal velocity integrator limit (cm/s/s)"),
    ParamSpec("PSC_VELXY_FLTE", 5.0, ParamType.REAL32, "horizontal velocity error filter (Hz)"),
    ParamSpec("PSC_VELXY_FLTD", 5.0, ParamType.REAL32, "horizontal velocity derivative filter (Hz)"),
    ParamSpec("ATC_INPUT_TC", 0.15, ParamType.REAL32, "attitude input shaping time constant (s)"),
    ParamSpec("ATC_ACCEL_R_MAX", 110000.0, ParamType.REAL32, "roll target acceleration limit (cdeg/s/s)"),
    ParamSpec("ATC_ACCEL_P_MAX", 110000.0, ParamType.REAL32, "pitch target acceleration limit (cdeg/s/s)"),
    ParamSpec("ATC_ACCEL_Y_MAX", 27000.0, ParamType.REAL32, "yaw target acceleration limit (cdeg/s/s)"),
    ParamSpec("ATC_ANG_YAW_P", 4.5, ParamType.REAL32, "attitude angle P (1/s; the model uses it for all axes)"),
    ParamSpec("ATC_RAT_YAW_FLTE", 2.5, ParamType.REAL32, "yaw rate error filter (Hz)"),
    ParamSpec("SIM_WIND_SPD", 0.0, ParamType.REAL32, "mean wind (m/s)"),
    ParamSpec("SIM_WIND_DIR", 270.0, ParamType.REAL32, "direction the wind comes from (deg)"),
    ParamSpec("SIM_WIND_TURB", 0.0, ParamType.REAL32, "gust standard deviation (m/s)"),
)


class ParamTable:
    """Name -> value with ArduPilot types, a stable index order, and change callbacks."""

    def __init__(self, specs: tuple[ParamSpec, ...] = PARAM_SPECS, overrides: dict[str, float] | None = None):
        self._specs = {s.name: s for s in specs}
        self._order = [s.name for s in specs]
        self._values = {s.name: coerce_param_value(float(s.default), s.type) for s in specs}
        self._listeners: list[Callable[[str, float], None]] = []
        for name, value in (overrides or {}).items():
            self.set(name, value, notify=False)

    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, name: str) -> bool:
        return name in self._specs

    def names(self) -> list[str]:
        return list(self._order)

    def spec(self, name: str) -> ParamSpec:
        return self._specs[name]

    def get(self, name: str) -> float:
        return self._values[name]

    def index(self, name: str) -> int:
        return self._order.index(name)

    def by_index(self, index: int) -> str:
        return self._order[index]

    def on_change(self, listener: Callable[[str, float], None]) -> None:
        """Call ``listener(name, value)`` after each set that changes a value."""
        self._listeners.append(listener)

    def set(self, name: str, value: float, notify: bool = True) -> float:
        """Store ``value`` coerced to the parameter's type; returns what was stored.

        Raises ``KeyError`` for an unknown name and ``ValueError`` for a non-finite value.
        """
        spec = self._specs[name]
        if not math.isfinite(value):
            raise ValueError(f"{name}: value {value!r} is not finite")
        stored = coerce_param_value(float(value), spec.type)
        changed = stored != self._values[name]
        self._values[name] = stored
        if notify and changed:
            for listener in self._listeners:
                listener(name, stored)
        return stored
