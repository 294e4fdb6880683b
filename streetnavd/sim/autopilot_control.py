"""Copter flight-mode logic of the fake autopilot: mode + targets + what the EKF believes -> motion.

Pure and synchronous: no MAVLink, no clock. The fake autopilot feeds it decoded commands and, every
physics step, a :class:`Belief` (the EKF's position and velocity, never the truth) and gets back a
:class:`~streetnavd.sim.vehicle.MotionCommand` for the airframe plus events (mode changes, disarm on
landing, mission progress) to report over MAVLink.

Behaviour follows ArduPilot Copter where the daemon depends on it (MAVLINK.md):

- GUIDED: velocity targets (with or without yaw or yaw rate) live for GUID_TIMEOUT seconds, then the
  vehicle stops and holds its yaw; position targets do not expire; with no target it holds the
  stopping point. A yaw that is not commanded follows the direction of travel (WP_YAW_BEHAVIOR != 0)
  or is held;
- TAKEOFF climbs at WPNAV_SPEED_UP to the requested height above home and then holds;
- LAND descends at LAND_SPEED_HIGH (or WPNAV_SPEED_DN) above LAND_ALT_LOW and LAND_SPEED below it,
  holding position if it has one, and disarms on touchdown;
- RTL climbs to RTL_ALT if lower, flies home at RTL_SPEED (or WPNAV_SPEED), then lands;
- LOITER/POSHOLD/BRAKE hold a position; ALT_HOLD/STABILIZE level the airframe (it drifts with the
  wind) and hold height;
- AUTO flies the stored mission from item 1 (item 0 is home, as on ArduPilot): NAV_TAKEOFF,
  NAV_WAYPOINT (hold time, acceptance radius), NAV_LOITER_UNLIM, NAV_LAND, NAV_RETURN_TO_LAUNCH and
  DO_CHANGE_SPEED; other items are skipped; at the end it holds position.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from streetnavd.core.geometry import wrap_angle_rad
from streetnavd.mavlink.constants import CopterMode, LandedState, MavCmd, MavFrame
from streetnavd.sim.autopilot_params import ParamTable
from streetnavd.sim.vehicle import MotionCommand

#: Modes that need a horizontal position estimate (ArduPilot refuses them without one).
POSITION_MODES = frozenset(
    {
        CopterMode.AUTO,
        CopterMode.GUIDED,
        CopterMode.LOITER,
        CopterMode.RTL,
        CopterMode.CIRCLE,
        CopterMode.POSHOLD,
        CopterMode.BRAKE,
        CopterMode.SMART_RTL,
        CopterMode.AVOID_ADSB,
    }
)
#: Modes the fake implements; others are refused with MAV_RESULT_UNSUPPORTED.
SUPPORTED_MODES = frozenset(
    {
        CopterMode.STABILIZE,
        CopterMode.ALT_HOLD,
        CopterMode.AUTO,
        CopterMode.GUIDED,
        CopterMode.LOITER,
        CopterMode.RTL,
        CopterMode.LAND,
        CopterMode.POSHOLD,
        CopterMode.BRAKE,
    }
)
#: Modes ArduPilot Copter arms in (AUTO only with AUTO_OPTIONS, RTL/LAND/BRAKE never).
ARMABLE_MODES = frozenset(
    {CopterMode.STABILIZE, CopterMode.ALT_HOLD, CopterMode.GUIDED, CopterMode.LOITER, CopterMode.POSHOLD}
)

#: GUID_OPTIONS bit 4, DoNotStabilizePositionXY (ModeGuided::stabilizing_pos_xy).
GUID_OPTIONS_NO_POSITION_XY = 16
POS_P_PER_S = 0.8
POS_Z_P_PER_S = 1.0
TAKEOFF_DONE_M = 0.3
YAW_FACE_TRAVEL_MIN_SPEED_M_S = 1.0
YAW_FACE_TARGET_MIN_DIST_M = 2.0


@dataclass(frozen=True)
class Belief:
    """What the autopilot believes at ``t_s`` (EKF output), plus whether it sits on the ground."""

    t_s: float
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    yaw_rad: float
    horizontal_valid: bool
    landed: bool


@dataclass(frozen=True)
class MissionItem:
    """A stored mission item in MISSION_ITEM_INT form."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = 0


@dataclass(frozen=True)
class ControlEvent:
    """Something the MAVLink side should report: ``kind`` with free-form ``data``."""

    kind: str  # "mode", "disarm", "statustext", "mission_current", "mission_item_reached", "guided_timeout"
    data: tuple = ()


@dataclass
class _Target:
    kind: str  # "velocity", "position", "takeoff"
    north_m: float = 0.0
    east_m: float = 0.0
    down_m: float = 0.0
    vn_m_s: float = 0.0
    ve_m_s: float = 0.0
    vd_m_s: float = 0.0
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None
    t_set_s: float = 0.0
    expired: bool = False


class FlightControl:
    """Mode state machine; see the module docstring for what each mode does."""

    def __init__(self, params: ParamTable):
        self.params = params
        self.mode = CopterMode(int(params.get("INITIAL_MODE")))
        self.armed = False
        self.home_ned: tuple[float, float, float] | None = None
        #: Converts (lat_deg, lon_deg, alt_above_home_m) to local NED; set once the origin is known.
        self.geo_to_ned: Callable[[float, float, float], tuple[float, float, float]] | None = None
        self.mission: list[MissionItem] = []
        self.mission_current = 0
        self._events: list[ControlEvent] = []
        self._target: _Target | None = None
        self._hold_yaw_rad: float | None = None
        self._yaw_override: tuple[float, float | None] | None = None  # CONDITION_YAW (target, rate)
        self._land_phase: str | None = None  # RTL: "climb", "return", "land"
        self._landed_s = 0.0
        self._auto_item_started = False
        self._auto_hold_until_s: float | None = None
        self._auto_speed_m_s: float | None = None
        self._taking_off = False
        self.guided_timeouts = 0

    # ------------------------------------------------------------------ queries

    def drain_events(self) -> list[ControlEvent]:
        events, self._events = self._events, []
        return events

    def landed_state(self, belief: Belief) -> LandedState:
        if belief.landed:
            return LandedState.ON_GROUND
        if self.mode == CopterMode.LAND or self._land_phase in ("land", "land_at"):
            return LandedState.LANDING
        if self._taking_off:
            return LandedState.TAKEOFF
        return LandedState.IN_AIR

    def target_velocity_ned(self) -> tuple[float, float, float] | None:
        if self._target is not None and self._target.kind == "velocity" and not self._target.expired:
            return (self._target.vn_m_s, self._target.ve_m_s, self._target.vd_m_s)
        return None

    # ------------------------------------------------------------------ commands

    def set_mode(self, mode: CopterMode, belief: Belief, reason: str = "command") -> str | None:
        """Switch mode; returns a refusal reason or ``None``. Entering a mode resets its targets."""
        if mode not in SUPPORTED_MODES:
            return "unsupported"
        if mode in POSITION_MODES and not belief.horizontal_valid:
            return "requires position"
        previous = self.mode
        self.mode = mode
        self._target = None
        self._yaw_override = None
        self._land_phase = None
        self._taking_off = False
        self._hold_yaw_rad = belief.yaw_rad
        if mode == CopterMode.RTL:
            self._land_phase = "climb"
        if mode in (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.POSHOLD, CopterMode.BRAKE):
            self._hold_at_stopping_point(belief)
        if mode == CopterMode.AUTO:
            self._auto_item_started = False
            self._auto_hold_until_s = None
            self.mission_current = max(1, self.mission_current)
        if previous != mode:
            self._events.append(ControlEvent("mode", (int(mode), reason)))
        return None

    def arm(self, belief: Belief) -> None:
        self.armed = True
        self._landed_s = 0.0
        self.home_ned = (belief.north_m, belief.east_m, belief.down_m)
        self._hold_yaw_rad = belief.yaw_rad

    def disarm(self, reason: str = "command") -> None:
        if self.armed:
            self._events.append(ControlEvent("disarm", (reason,)))
        self.armed = False
        self._target = None
        self._taking_off = False

    def guided_velocity(
        self,
        t_s: float,
        velocity_ned_m_s: tuple[float, float, float],
        yaw_rad: float | None,
        yaw_rate_rad_s: float | None,
    ) -> None:
        self._target = _Target(
            "velocity",
            vn_m_s=velocity_ned_m_s[0],
            ve_m_s=velocity_ned_m_s[1],
            vd_m_s=velocity_ned_m_s[2],
            yaw_rad=yaw_rad,
            yaw_rate_rad_s=yaw_rate_rad_s,
            t_set_s=t_s,
        )
        self._taking_off = False
        self._yaw_override = None

    def guided_position(
        self,
        t_s: float,
        position_ned_m: tuple[float, float, float],
        yaw_rad: float | None,
        yaw_rate_rad_s: float | None,
    ) -> None:
        self._target = _Target(
            "position",
            north_m=position_ned_m[0],
            east_m=position_ned_m[1],
            down_m=position_ned_m[2],
            yaw_rad=yaw_rad,
            yaw_rate_rad_s=yaw_rate_rad_s,
            t_set_s=t_s,
        )
        self._taking_off = False
        self._yaw_override = None

    def guided_stop(self, belief: Belief) -> None:
        """ArduPilot's answer to an unusable setpoint (bad frame or mask): stop and hold."""
        self._hold_at_stopping_point(belief)

    def takeoff(self, alt_m: float, belief: Belief) -> str | None:
        """NAV_TAKEOFF in GUIDED: climb to ``alt_m`` above home. Returns a refusal reason or None."""
        if not self.armed:
            return "not armed"
        if self.mode != CopterMode.GUIDED:
            return "not in GUIDED"
        if not belief.landed:
            return "already flying"
        if not alt_m > 0.0:
            return "bad altitude"
        home = self.home_ned or (belief.north_m, belief.east_m, belief.down_m)
        self._target = _Target(
            "takeoff", north_m=belief.north_m, east_m=belief.east_m, down_m=home[2] - alt_m, t_set_s=belief.t_s
        )
        self._taking_off = True
        return None

    def condition_yaw(self, target_deg: float, rate_deg_s: float, direction: float, relative: bool,
                      belief: Belief) -> None:
        yaw = math.radians(target_deg)
        if relative:
            sign = -1.0 if direction < 0 else 1.0
            yaw = belief.yaw_rad + sign * yaw
        rate = math.radians(rate_deg_s) if rate_deg_s > 0 else None
        self._yaw_override = (wrap_angle_rad(yaw), rate)

    def set_mission(self, items: list[MissionItem]) -> None:
        self.mission = list(items)
        self.mission_current = min(self.mission_current, max(0, len(self.mission) - 1))
        self._auto_item_started = False

    def set_mission_current(self, seq: int) -> bool:
        if not 0 <= seq < max(1, len(self.mission)):
            return False
        self.mission_current = seq
        self._auto_item_started = False
        self._events.append(ControlEvent("mission_current", (seq,)))
        return True

    # ------------------------------------------------------------------ the step

    def step(self, dt_s: float, belief: Belief) -> MotionCommand:
        """Motion for the next ``dt_s`` given what the EKF believes."""
        self._track_landing(dt_s, belief)
        if not self.armed:
            return MotionCommand(motors_on=False)
        if belief.landed and not self._taking_off:
            # On the ground only a takeoff leaves it (ArduPilot keeps motors at ground idle while
            # land_complete, whatever the position controller would like).
            if self.mode == CopterMode.AUTO:
                command = self._step_auto(belief)
                if self._taking_off:
                    return command
            return MotionCommand()
        if self.mode == CopterMode.GUIDED:
            return self._step_guided(belief)
        if self.mode in (CopterMode.LOITER, CopterMode.POSHOLD, CopterMode.BRAKE):
            return self._fly_to_target(belief)
        if self.mode == CopterMode.LAND:
            return self._step_land(belief, None)
        if self.mode == CopterMode.RTL:
            return self._step_rtl(belief)
        if self.mode == CopterMode.AUTO:
            return self._step_auto(belief)
        # STABILIZE / ALT_HOLD with centred sticks: level, hold height, drift with the air.
        if belief.landed:
            return MotionCommand(horizontal_free=True)
        return MotionCommand(horizontal_free=True, yaw_rad=self._hold_yaw(belief))

    def _track_landing(self, dt_s: float, belief: Belief) -> None:
        """Auto-disarm after DISARM_DELAY landed (ArduPilot), and right away when LAND touches down."""
        if not self.armed:
            self._landed_s = 0.0
            return
        if belief.landed and not self._taking_off:
            self._landed_s += dt_s
        else:
            self._landed_s = 0.0
        landing = self.mode == CopterMode.LAND or self._land_phase in ("land", "land_at")
        delay_s = float(self.params.get("DISARM_DELAY"))
        if landing and belief.landed and self._landed_s >= 1.0:
            self.disarm("landed")
            self._events.append(ControlEvent("statustext", (6, "Land complete, disarming")))
        elif delay_s > 0 and self._landed_s >= delay_s:
            self.disarm("auto-disarm")
            self._events.append(ControlEvent("statustext", (6, "Disarming motors (auto disarm)")))

    def _step_guided(self, belief: Belief) -> MotionCommand:
        target = self._target
        if target is None:
            self._hold_at_stopping_point(belief)
            target = self._target
        assert target is not None
        if target.kind == "velocity":
            timeout_s = float(self.params.get("GUID_TIMEOUT"))
            if not target.expired and timeout_s > 0 and belief.t_s - target.t_set_s > timeout_s:
                # ArduPilot: zero the velocity, stop a commanded yaw rate, keep yaw where it is.
                target.expired = True
                target.vn_m_s = target.ve_m_s = target.vd_m_s = 0.0
                if target.yaw_rad is None:
                    target.yaw_rad = belief.yaw_rad
                target.yaw_rate_rad_s = None
                self.guided_timeouts += 1
                self._events.append(ControlEvent("guided_timeout", ()))
            vel = self._limit_velocity(target.vn_m_s, target.ve_m_s, target.vd_m_s)
            if belief.landed and vel[2] >= 0.0:
                return MotionCommand(velocity_ned_m_s=(0.0, 0.0, 0.0))
            yaw, yaw_rate, follow = self._yaw_for(belief, target, travel=(vel[0], vel[1]))
            stabilize = not int(self.params.get("GUID_OPTIONS")) & GUID_OPTIONS_NO_POSITION_XY
            return MotionCommand(velocity_ned_m_s=vel, yaw_rad=yaw, yaw_rate_rad_s=yaw_rate, yaw_follows_travel=follow,
                                 stabilize_position=stabilize)
        if target.kind == "takeoff":
            if abs(belief.down_m - target.down_m) < TAKEOFF_DONE_M:
                self._taking_off = False
                target.kind = "position"
            return self._fly_to_target(belief)
        return self._fly_to_target(belief)

    def _fly_to_target(self, belief: Belief, speed_m_s: float | None = None) -> MotionCommand:
        target = self._target
        if target is None:
            self._hold_at_stopping_point(belief)
            target = self._target
        assert target is not None
        if not belief.horizontal_valid:
            return MotionCommand(horizontal_free=True, yaw_rad=self._hold_yaw(belief))
        vel = self._position_velocity(belief, target.north_m, target.east_m, target.down_m, speed_m_s)
        if belief.landed and vel[2] >= -0.05:
            return MotionCommand(velocity_ned_m_s=(0.0, 0.0, 0.0))
        dn, de = target.north_m - belief.north_m, target.east_m - belief.east_m
        yaw, yaw_rate, follow = self._yaw_for(belief, target, toward=(dn, de))
        return MotionCommand(
            velocity_ned_m_s=vel, yaw_rad=yaw, yaw_rate_rad_s=yaw_rate, yaw_follows_travel=follow,
            position_offset_ne_m=(dn, de), speed_max_m_s=self._speed_max(speed_m_s),
        )

    def _step_land(self, belief: Belief, xy: tuple[float, float] | None) -> MotionCommand:
        if belief.landed:
            return MotionCommand(velocity_ned_m_s=(0.0, 0.0, 0.0))
        home_down = self.home_ned[2] if self.home_ned else 0.0
        height_m = home_down - belief.down_m
        low_m = float(self.params.get("LAND_ALT_LOW")) / 100.0
        if height_m > low_m:
            high = float(self.params.get("LAND_SPEED_HIGH")) / 100.0
            descent = high if high > 0 else float(self.params.get("WPNAV_SPEED_DN")) / 100.0
        else:
            descent = float(self.params.get("LAND_SPEED")) / 100.0
        yaw = self._hold_yaw(belief)
        if not belief.horizontal_valid:
            return MotionCommand(velocity_ned_m_s=(0.0, 0.0, descent), horizontal_free=True, yaw_rad=yaw)
        if xy is None:
            if self._target is None:
                self._hold_at_stopping_point(belief)
            assert self._target is not None
            xy = (self._target.north_m, self._target.east_m)
        vel = self._position_velocity(belief, xy[0], xy[1], belief.down_m, None)
        return MotionCommand(
            velocity_ned_m_s=(vel[0], vel[1], descent), yaw_rad=yaw,
            position_offset_ne_m=(xy[0] - belief.north_m, xy[1] - belief.east_m), speed_max_m_s=self._speed_max(None),
        )

    def _step_rtl(self, belief: Belief) -> MotionCommand:
        home = self.home_ned or (0.0, 0.0, 0.0)
        rtl_alt_m = float(self.params.get("RTL_ALT")) / 100.0
        rtl_speed = float(self.params.get("RTL_SPEED")) / 100.0 or None
        if self._land_phase == "climb":
            target_down = min(belief.down_m, home[2] - rtl_alt_m)
            self._target = _Target("position", north_m=belief.north_m, east_m=belief.east_m, down_m=target_down)
            self._land_phase = "climb_hold"
        if self._land_phase == "climb_hold":
            assert self._target is not None
            if abs(belief.down_m - self._target.down_m) < 0.5:
                self._target = _Target("position", north_m=home[0], east_m=home[1], down_m=self._target.down_m)
                self._land_phase = "return"
            return self._fly_to_target(belief)
        if self._land_phase == "return":
            assert self._target is not None
            if math.hypot(home[0] - belief.north_m, home[1] - belief.east_m) < 1.0:
                self._land_phase = "land"
            return self._fly_to_target(belief, rtl_speed)
        return self._step_land(belief, (home[0], home[1]))

    def _step_auto(self, belief: Belief) -> MotionCommand:
        while self.mission_current < len(self.mission):
            item = self.mission[self.mission_current]
            if not self._auto_item_started:
                if not self._start_item(item, belief):
                    self._advance_item(item, reached=False)
                    continue
                self._auto_item_started = True
            done, command = self._run_item(item, belief)
            if done:
                self._advance_item(item, reached=True)
                continue
            return command
        # Mission complete: hold where we are (ArduPilot loiters at the last waypoint).
        if self._target is None or self._target.kind != "position":
            self._hold_at_stopping_point(belief)
        if belief.landed:
            return MotionCommand(velocity_ned_m_s=(0.0, 0.0, 0.0))
        return self._fly_to_target(belief)

    def _start_item(self, item: MissionItem, belief: Belief) -> bool:
        """Prepare one mission item; False means skip it."""
        cmd = item.command
        home = self.home_ned or (belief.north_m, belief.east_m, belief.down_m)
        self._auto_hold_until_s = None
        if cmd == MavCmd.NAV_TAKEOFF:
            if not belief.landed and belief.down_m < home[2] - item.z + TAKEOFF_DONE_M:
                return False
            self._target = _Target("takeoff", north_m=belief.north_m, east_m=belief.east_m, down_m=home[2] - item.z)
            self._taking_off = True
            return True
        if cmd in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_UNLIM, MavCmd.NAV_LAND):
            n, e, d = self._item_ned(item, belief)
            if cmd == MavCmd.NAV_LAND:
                self._target = _Target("position", north_m=n, east_m=e, down_m=belief.down_m)
                self._land_phase = "land_at"
            else:
                self._target = _Target("position", north_m=n, east_m=e, down_m=d)
            return True
        if cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
            self._land_phase = "climb"
            return True
        if cmd == MavCmd.DO_CHANGE_SPEED:
            if item.param2 > 0:
                self._auto_speed_m_s = float(item.param2)
            return False
        return False

    def _run_item(self, item: MissionItem, belief: Belief) -> tuple[bool, MotionCommand]:
        cmd = item.command
        assert self._target is not None or cmd == MavCmd.NAV_RETURN_TO_LAUNCH
        if cmd == MavCmd.NAV_TAKEOFF:
            command = self._fly_to_target(belief)
            assert self._target is not None
            done = abs(belief.down_m - self._target.down_m) < TAKEOFF_DONE_M
            if done:
                self._taking_off = False
            return done, command
        if cmd == MavCmd.NAV_RETURN_TO_LAUNCH:
            command = self._step_rtl(belief)
            return (belief.landed and self._land_phase == "land"), command
        if cmd == MavCmd.NAV_LAND:
            assert self._target is not None
            command = self._step_land(belief, (self._target.north_m, self._target.east_m))
            return belief.landed, command
        command = self._fly_to_target(belief, self._auto_speed_m_s)
        if cmd == MavCmd.NAV_LOITER_UNLIM:
            return False, command
        assert self._target is not None
        radius_m = item.param2 if item.param2 > 0 else float(self.params.get("WPNAV_RADIUS")) / 100.0
        dist_m = math.hypot(self._target.north_m - belief.north_m, self._target.east_m - belief.east_m)
        if self._auto_hold_until_s is None:
            if dist_m <= radius_m and abs(self._target.down_m - belief.down_m) < 1.0:
                self._auto_hold_until_s = belief.t_s + max(0.0, float(item.param1))
            return False, command
        return belief.t_s >= self._auto_hold_until_s, command

    def _advance_item(self, item: MissionItem, reached: bool) -> None:
        if reached:
            self._events.append(ControlEvent("mission_item_reached", (item.seq,)))
        self.mission_current += 1
        self._auto_item_started = False
        self._land_phase = None if item.command != MavCmd.NAV_RETURN_TO_LAUNCH else self._land_phase
        if self.mission_current < len(self.mission):
            self._events.append(ControlEvent("mission_current", (self.mission_current,)))
        else:
            self._events.append(ControlEvent("statustext", (6, "Mission complete")))

    def _item_ned(self, item: MissionItem, belief: Belief) -> tuple[float, float, float]:
        home = self.home_ned or (belief.north_m, belief.east_m, belief.down_m)
        if item.x == 0 and item.y == 0:
            n, e = belief.north_m, belief.east_m
            d = home[2] - item.z if item.z else belief.down_m
            return n, e, d
        if item.frame in (MavFrame.LOCAL_NED,):
            return item.x / 1e4, item.y / 1e4, item.z
        if self.geo_to_ned is None:
            return belief.north_m, belief.east_m, belief.down_m
        return self.geo_to_ned(item.x / 1e7, item.y / 1e7, item.z)

    # ------------------------------------------------------------------ helpers

    def _hold_at_stopping_point(self, belief: Belief) -> None:
        """Hold where the vehicle can stop from its current velocity (ArduPilot's stopping point).

        AC_PosControl::get_stopping_point_xy_cm: the distance ``stopping_distance(speed, PSC_POSXY_P,
        WPNAV_ACCEL)`` along the velocity, which allows for the position loop's linear region (a
        bare v^2 / 2a is too short for a jerk-limited stop, and the vehicle would come back).
        """
        accel = float(self.params.get("WPNAV_ACCEL")) / 100.0
        speed = math.hypot(belief.vn_m_s, belief.ve_m_s)
        dist = stopping_distance_m(speed, float(self.params.get("PSC_POSXY_P")), accel)
        k = dist / speed if speed > 0 else 0.0
        n = belief.north_m + belief.vn_m_s * k
        e = belief.east_m + belief.ve_m_s * k
        self._target = _Target("position", north_m=n, east_m=e, down_m=belief.down_m, yaw_rad=None)
        self._hold_yaw_rad = belief.yaw_rad

    def _hold_yaw(self, belief: Belief) -> float:
        if self._hold_yaw_rad is None:
            self._hold_yaw_rad = belief.yaw_rad
        return self._hold_yaw_rad

    def _yaw_for(
        self,
        belief: Belief,
        target: _Target,
        travel: tuple[float, float] | None = None,
        toward: tuple[float, float] | None = None,
    ) -> tuple[float | None, float | None, bool]:
        """(yaw target, yaw rate, follow travel) for the airframe: commanded, CONDITION_YAW, or default.

        With WP_YAW_BEHAVIOR != 0 and no yaw commanded the third item is True: the "arducopter"
        airframe then points its heading along its own shaped velocity (as ArduCopter's auto_yaw
        follows AC_PosControl's desired velocity, so the turn starts only once the shaped speed is
        up); the yaw target returned is what the "ideal" airframe uses instead (the commanded
        travel direction or the direction to the target, at once).
        """
        if self._yaw_override is not None:
            return self._yaw_override[0], None, False
        if target.yaw_rad is not None:
            self._hold_yaw_rad = target.yaw_rad
            return target.yaw_rad, None, False
        if target.yaw_rate_rad_s is not None:
            self._hold_yaw_rad = belief.yaw_rad
            return None, target.yaw_rate_rad_s, False
        follow = int(self.params.get("WP_YAW_BEHAVIOR")) != 0
        if follow:
            if travel is not None and math.hypot(*travel) > YAW_FACE_TRAVEL_MIN_SPEED_M_S:
                self._hold_yaw_rad = math.atan2(travel[1], travel[0])
            elif toward is not None and math.hypot(*toward) > YAW_FACE_TARGET_MIN_DIST_M:
                self._hold_yaw_rad = math.atan2(toward[1], toward[0])
        return self._hold_yaw(belief), None, follow

    def _limit_velocity(self, vn: float, ve: float, vd: float) -> tuple[float, float, float]:
        vmax = float(self.params.get("WPNAV_SPEED")) / 100.0
        up = float(self.params.get("WPNAV_SPEED_UP")) / 100.0
        dn = float(self.params.get("WPNAV_SPEED_DN")) / 100.0
        h = math.hypot(vn, ve)
        if h > vmax > 0:
            vn, ve = vn * vmax / h, ve * vmax / h
        return vn, ve, max(-up, min(dn, vd))

    def _speed_max(self, speed_m_s: float | None) -> float:
        """Horizontal speed limit of a position target: the mission's / RTL's, else WPNAV_SPEED."""
        return speed_m_s or float(self.params.get("WPNAV_SPEED")) / 100.0

    def _position_velocity(
        self, belief: Belief, north_m: float, east_m: float, down_m: float, speed_m_s: float | None
    ) -> tuple[float, float, float]:
        """Square-root position controller (as ArduPilot's): linear near the target, braking-limited far."""
        accel = max(0.1, float(self.params.get("WPNAV_ACCEL")) / 100.0)
        vmax = speed_m_s or float(self.params.get("WPNAV_SPEED")) / 100.0
        en, ee = north_m - belief.north_m, east_m - belief.east_m
        dist = math.hypot(en, ee)
        if dist > 1e-6:
            speed = min(vmax, POS_P_PER_S * dist, math.sqrt(2.0 * accel * dist))
            vn, ve = en / dist * speed, ee / dist * speed
        else:
            vn = ve = 0.0
        vd = POS_Z_P_PER_S * (down_m - belief.down_m)
        return self._limit_velocity(vn, ve, vd)


def stopping_distance_m(speed_m_s: float, p_per_s: float, accel_m_s2: float) -> float:
    """AP_Math stopping_distance (inv_sqrt_controller): how far a square-root controller stops from ``speed``."""
    if accel_m_s2 <= 0.0:
        return speed_m_s / p_per_s if p_per_s > 0.0 else 0.0
    if p_per_s <= 0.0:
        return speed_m_s * speed_m_s / (2.0 * accel_m_s2)
    if speed_m_s < accel_m_s2 / p_per_s:
        return speed_m_s / p_per_s
    return 0.5 * accel_m_s2 / (p_per_s * p_per_s) + speed_m_s * speed_m_s / (2.0 * accel_m_s2)
