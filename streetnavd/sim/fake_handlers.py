"""How the fake autopilot answers each incoming MAVLink message (a mixin of FakeAutopilot).

Kept apart from the physics and scheduling in ``fake_autopilot`` so the ArduPilot behaviour per
message reads in one place: COMMAND_LONG/INT (ACK for every command), SET_MODE, setpoints with
type_mask and frame handling, external navigation with ArduPilot's frame checks and error derivation
(VISION_POSITION_ESTIMATE, ODOMETRY, VISION_SPEED_ESTIMATE), the origin,
parameters, the mission protocol, data-stream requests, TIMESYNC and a NAK for MAVLink FTP.

The mixin uses the FakeAutopilot state it documents there (``_t_s``, ``control``, ``params``,
``missions``, ``_ekf``, ``_counts``...) and its helpers (``_belief``, ``_reply``, ``_statustext``...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from streetnavd.core.geometry import wrap_angle_rad
from streetnavd.log import get_logger
from streetnavd.mavlink.constants import (
    ARM_FORCE_MAGIC,
    AUTOPILOT_COMPID,
    AUTOPILOT_SYSID,
    ODOMETRY_CHILD_FRAME_ID,
    ODOMETRY_FRAME_ID,
    BaseMode,
    CopterMode,
    MavCmd,
    MavFrame,
    MavResult,
    Severity,
    TypeMask,
)
from streetnavd.mavlink.params import decode_param_id
from streetnavd.sim.autopilot_control import ARMABLE_MODES, Belief, MissionItem
from streetnavd.sim.autopilot_ekf import GeoOrigin, ardupilot_pose_errors
from streetnavd.sim.autopilot_mission import Reply, item_from_float
from streetnavd.sim.autopilot_params import EK3_SRC_GPS
from streetnavd.sim.fake_link import FakeLink
from streetnavd.sim.fake_messages import BUILDERS
from streetnavd.sim.fake_telemetry import NAME_BY_ID

log = get_logger("streetnavd.fake_autopilot")

#: Messages for these (target) components are for us.
_FOR_US_COMPONENTS = (0, AUTOPILOT_COMPID)
_FTP_ERR_FILE_NOT_FOUND = 10


def rotate_by_quaternion(q_wxyz: tuple[float, float, float, float],
                         v: tuple[float, float, float]) -> tuple[float, float, float]:
    """``q * v`` (body to earth for a body-to-NED attitude quaternion), as ArduPilot's Quaternion * Vector3f."""
    w, x, y, z = q_wxyz
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    vx, vy, vz = v
    # v' = v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
    cx, cy, cz = y * vz - z * vy, z * vx - x * vz, x * vy - y * vx
    ccx, ccy, ccz = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    return (vx + 2.0 * (w * cx + ccx), vy + 2.0 * (w * cy + ccy), vz + 2.0 * (w * cz + ccz))


@dataclass(frozen=True)
class SetpointRecord:
    """A SET_POSITION_TARGET_LOCAL_NED as the fake autopilot received it."""

    t_s: float  # vehicle time of receipt
    mode: CopterMode  # flight mode when it arrived
    type_mask: int
    velocity_ned_m_s: tuple[float, float, float]
    yaw_rad: float


class AutopilotMessageHandlers:
    """Incoming-message handlers; see the module docstring."""

    def _handle(self, link: FakeLink, msg) -> None:
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            self._counts.heartbeats_received += 1
            return
        handler = HANDLERS.get(mtype)
        if handler is None:
            return
        target_sys = getattr(msg, "target_system", None)
        if target_sys is not None and target_sys not in (0, AUTOPILOT_SYSID):
            self._counts.not_for_us += 1
            return
        target_comp = getattr(msg, "target_component", None)
        if target_comp is not None and target_comp not in _FOR_US_COMPONENTS:
            self._counts.not_for_us += 1
            return
        handler(self, link, msg)

    @staticmethod
    def _peer(msg) -> tuple[int, int]:
        return (msg.get_srcSystem(), msg.get_srcComponent())

    # ------------------------------------------------------------------ commands

    def _ack(self, link: FakeLink, msg, command: int, result: MavResult) -> None:
        if result == MavResult.ACCEPTED:
            self._counts.commands_accepted += 1
        elif result == MavResult.UNSUPPORTED:
            self._counts.commands_unsupported += 1
        else:
            self._counts.commands_refused += 1
        src_sys, src_comp = self._peer(msg)
        self._reply(link, Reply("command_ack", {"command": command, "result": int(result), "progress": 0,
                                                "result_param2": 0, "target_system": src_sys,
                                                "target_component": src_comp}))

    def _on_command_long(self, link: FakeLink, msg) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(link, msg, int(msg.command), params, frame=None)

    def _on_command_int(self, link: FakeLink, msg) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(link, msg, int(msg.command), params, frame=int(msg.frame))

    def _command(self, link: FakeLink, msg, command: int, p: tuple, frame: int | None) -> None:
        self._counts.commands_received += 1
        belief = self._belief()
        result = MavResult.UNSUPPORTED
        after: list[Reply] = []
        if command == MavCmd.COMPONENT_ARM_DISARM:
            result = self._cmd_arm(p[0] > 0.5, round(p[1]) == ARM_FORCE_MAGIC, belief)
        elif command == MavCmd.DO_SET_MODE:
            result = self._set_mode_request(int(p[0]), int(p[1]), belief)
        elif command == MavCmd.NAV_TAKEOFF:
            refusal = self.control.takeoff(float(p[6]), belief)
            if refusal is not None:
                self._statustext(Severity.WARNING, f"Takeoff refused: {refusal}")
            result = MavResult.ACCEPTED if refusal is None else MavResult.FAILED
        elif command == MavCmd.NAV_LAND:
            result = self._mode_result(CopterMode.LAND, belief)
        elif command == MavCmd.NAV_RETURN_TO_LAUNCH:
            result = self._mode_result(CopterMode.RTL, belief)
        elif command == MavCmd.NAV_LOITER_UNLIM:
            result = self._mode_result(CopterMode.LOITER, belief)
        elif command == MavCmd.CONDITION_YAW:
            if self.control.mode in (CopterMode.GUIDED, CopterMode.AUTO):
                self.control.condition_yaw(float(p[0]), float(p[1]), float(p[2]), p[3] > 0.5, belief)
                result = MavResult.ACCEPTED
            else:
                result = MavResult.FAILED
        elif command == MavCmd.DO_CHANGE_SPEED:
            if p[1] > 0:
                self.params.set("WPNAV_SPEED", float(p[1]) * 100.0)
                result = MavResult.ACCEPTED
            else:
                result = MavResult.FAILED
        elif command == MavCmd.DO_REPOSITION:
            result = self._cmd_reposition(p, frame, belief)
        elif command == MavCmd.DO_SET_HOME:
            result = self._cmd_set_home(p, belief)
        elif command == MavCmd.MISSION_START:
            if self.control.armed and len(self.control.mission) > 1:
                self.control.set_mission_current(max(1, int(p[0])))
                result = self._mode_result(CopterMode.AUTO, belief)
            else:
                result = MavResult.FAILED
        elif command == 224:  # MAV_CMD_DO_SET_MISSION_CURRENT
            result = MavResult.ACCEPTED if self.control.set_mission_current(int(p[0])) else MavResult.FAILED
        elif command == MavCmd.DO_FLIGHTTERMINATION:
            if p[0] > 0.5:
                self.control.disarm("flight termination")
                result = MavResult.ACCEPTED
            else:
                result = MavResult.FAILED
        elif command == MavCmd.PREFLIGHT_REBOOT_SHUTDOWN:
            if int(p[0]) == 1 and not self.control.armed:
                self._ack(link, msg, command, MavResult.ACCEPTED)
                self.reboot()
                return
            result = MavResult.FAILED if int(p[0]) == 1 else MavResult.UNSUPPORTED
        elif command == MavCmd.SET_MESSAGE_INTERVAL:
            ok = link.schedule.set_message_interval(int(p[0]), float(p[1]), self._t_s)
            result = MavResult.ACCEPTED if ok else MavResult.UNSUPPORTED
        elif command in (MavCmd.REQUEST_MESSAGE, MavCmd.REQUEST_AUTOPILOT_CAPABILITIES, MavCmd.GET_HOME_POSITION):
            msg_id = {MavCmd.REQUEST_AUTOPILOT_CAPABILITIES: 148, MavCmd.GET_HOME_POSITION: 242}.get(
                MavCmd(command), int(p[0]))
            result, reply = self._requested_message(link, msg_id)
            if reply is not None:
                after.append(reply)
        self._ack(link, msg, command, result)
        for reply in after:
            self._reply(link, reply)

    def _requested_message(self, link: FakeLink, msg_id: int) -> tuple[MavResult, Reply | None]:
        name = NAME_BY_ID.get(msg_id)
        if name is None or name not in BUILDERS:
            return MavResult.UNSUPPORTED, None
        reply = BUILDERS[name](self._view())
        if reply is None:
            return MavResult.FAILED, None
        return MavResult.ACCEPTED, reply

    def _prearm_failures(self) -> list[str]:
        if int(self.params.get("ARMING_CHECK")) == 0:
            return []
        failures = []
        if not self.gps_enabled:
            gps_sources = [n for n in ("EK3_SRC1_POSXY", "EK3_SRC1_VELXY", "EK3_SRC1_POSZ", "EK3_SRC1_VELZ")
                           if int(self.params.get(n)) == EK3_SRC_GPS]
            if gps_sources:
                failures.append("PreArm: AHRS: EK3 sources require GPS")
        if not self._snapshot().horizontal_valid:
            failures.append("PreArm: Need Position Estimate")
        settle_s = self.config.arm_after_boot_s
        if self._t_s < 0.5 * settle_s:
            failures.append("Arm: Accels inconsistent")
        elif self._t_s < settle_s:
            failures.append("Arm: Gyros inconsistent")
        return failures

    def _cmd_arm(self, arm: bool, force: bool, belief: Belief) -> MavResult:
        if not arm:
            if not self.control.armed:
                return MavResult.ACCEPTED
            if not belief.landed and not force:
                self._statustext(Severity.CRITICAL, "Disarm refused: flying")
                return MavResult.FAILED
            self.control.disarm("command")
            return MavResult.ACCEPTED
        if self.control.armed:
            return MavResult.ACCEPTED
        if self.rebooting:
            return MavResult.TEMPORARILY_REJECTED
        if not force:
            failures = self._prearm_failures()
            if self.control.mode not in ARMABLE_MODES:
                failures.append("Arm: Mode not armable")
            if failures:
                self._counts.arm_refused += 1
                for text in failures:
                    self._statustext(Severity.CRITICAL, text)
                return MavResult.FAILED
        self.control.arm(belief)
        self._home_locked = False
        log.info("armed", mode=self.control.mode.name, t_s=round(self._t_s, 3))
        return MavResult.ACCEPTED

    def _set_mode_request(self, base_mode: int, custom_mode: int, belief: Belief) -> MavResult:
        if not base_mode & BaseMode.CUSTOM_MODE_ENABLED:
            return MavResult.UNSUPPORTED
        try:
            mode = CopterMode(custom_mode)
        except ValueError:
            return MavResult.UNSUPPORTED
        return self._mode_result(mode, belief)

    def _mode_result(self, mode: CopterMode, belief: Belief) -> MavResult:
        if self.rebooting:
            return MavResult.TEMPORARILY_REJECTED
        refusal = self.control.set_mode(mode, belief)
        if refusal is None:
            return MavResult.ACCEPTED
        if refusal == "unsupported":
            return MavResult.UNSUPPORTED
        self._statustext(Severity.WARNING, f"Mode change failed: {mode.name} {refusal}")
        return MavResult.FAILED

    def _cmd_reposition(self, p: tuple, frame: int | None, belief: Belief) -> MavResult:
        origin = self._ekf.origin
        if origin is None or not belief.horizontal_valid:
            return MavResult.FAILED
        if self.control.mode != CopterMode.GUIDED:
            if int(p[1]) & 1:  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
                if self._mode_result(CopterMode.GUIDED, belief) != MavResult.ACCEPTED:
                    return MavResult.FAILED
            else:
                return MavResult.FAILED
        lat, lon = (p[4] / 1e7, p[5] / 1e7) if frame is not None else (p[4], p[5])
        alt = float(p[6])
        if frame in (MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT):
            home_alt = (origin.alt_m - self._home_ned[2]) if self._home_ned else origin.alt_m
            alt = home_alt + alt
        n, e, d = origin.to_ned(lat, lon, alt)
        yaw = None if math.isnan(p[3]) else float(p[3])
        self.control.guided_position(self._t_s, (n, e, d), yaw, None)
        return MavResult.ACCEPTED

    def _cmd_set_home(self, p: tuple, belief: Belief) -> MavResult:
        origin = self._ekf.origin
        if origin is None or not belief.horizontal_valid:
            return MavResult.FAILED
        if p[0] > 0.5:
            self._home_ned = (belief.north_m, belief.east_m, belief.down_m)
        else:
            self._home_ned = origin.to_ned(float(p[4]), float(p[5]), float(p[6]))
        self.control.home_ned = self._home_ned
        return MavResult.ACCEPTED

    def _on_set_mode(self, link: FakeLink, msg) -> None:
        self._counts.commands_received += 1
        result = self._set_mode_request(int(msg.base_mode), int(msg.custom_mode), self._belief())
        # ArduPilot acknowledges SET_MODE with COMMAND_ACK whose command is the message id (11).
        self._ack(link, msg, 11, result)

    # ------------------------------------------------------------------ setpoints

    def _on_set_position_target_local_ned(self, link: FakeLink, msg) -> None:
        self._counts.setpoints_received += 1
        self.setpoint_log.append(SetpointRecord(self._t_s, self.control.mode, int(msg.type_mask),
                                                (float(msg.vx), float(msg.vy), float(msg.vz)), float(msg.yaw)))
        if self.control.mode != CopterMode.GUIDED:
            self._counts.setpoints_ignored_not_guided += 1
            return
        belief = self._belief()
        frame = int(msg.coordinate_frame)
        mask = int(msg.type_mask)
        if frame not in (MavFrame.LOCAL_NED, MavFrame.LOCAL_OFFSET_NED, MavFrame.BODY_NED, MavFrame.BODY_OFFSET_NED):
            self._reject_setpoint(belief)
            return
        pos_ignore = bool(mask & TypeMask.POSITION_IGNORE)
        vel_ignore = bool(mask & TypeMask.VELOCITY_IGNORE)
        acc_ignore = bool(mask & TypeMask.ACCEL_IGNORE)
        yaw_ignore = bool(mask & TypeMask.YAW_IGNORE)
        rate_ignore = bool(mask & TypeMask.YAW_RATE_IGNORE)
        if (mask & TypeMask.FORCE_SET) and not acc_ignore:
            self._reject_setpoint(belief)
            return
        body = frame in (MavFrame.BODY_NED, MavFrame.BODY_OFFSET_NED)
        cy, sy = math.cos(belief.yaw_rad), math.sin(belief.yaw_rad)

        def to_earth(x: float, y: float) -> tuple[float, float]:
            return (cy * x - sy * y, sy * x + cy * y) if body else (x, y)

        yaw = None
        if not yaw_ignore:
            yaw = wrap_angle_rad(msg.yaw + (belief.yaw_rad if body else 0.0))
        rate = None if rate_ignore else float(msg.yaw_rate)
        values = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.yaw, msg.yaw_rate)
        if not all(math.isfinite(v) for v in values):
            self._reject_setpoint(belief)
            return
        if pos_ignore and not vel_ignore:
            vn, ve = to_earth(msg.vx, msg.vy)
            self.control.guided_velocity(self._t_s, (vn, ve, float(msg.vz)), yaw, rate)
        elif not pos_ignore and vel_ignore and acc_ignore:
            if not belief.horizontal_valid and frame != MavFrame.LOCAL_NED:
                self._reject_setpoint(belief)
                return
            n, e = to_earth(msg.x, msg.y)
            d = float(msg.z)
            if frame != MavFrame.LOCAL_NED:
                n, e, d = n + belief.north_m, e + belief.east_m, d + belief.down_m
            self.control.guided_position(self._t_s, (n, e, d), yaw, rate)
        elif not pos_ignore and not vel_ignore:
            # Position + velocity: fly to the position (the fake does not feed the velocity forward).
            n, e = to_earth(msg.x, msg.y)
            d = float(msg.z)
            if frame != MavFrame.LOCAL_NED:
                n, e, d = n + belief.north_m, e + belief.east_m, d + belief.down_m
            self.control.guided_position(self._t_s, (n, e, d), yaw, rate)
        else:
            # Acceleration-only or nothing usable: ArduPilot stops (guided init).
            self._reject_setpoint(belief)
            return
        self._counts.setpoints_applied += 1

    def _reject_setpoint(self, belief: Belief) -> None:
        self._counts.setpoints_rejected += 1
        self.control.guided_stop(belief)

    def _on_set_position_target_global_int(self, link: FakeLink, msg) -> None:
        self._counts.setpoints_received += 1
        if self.control.mode != CopterMode.GUIDED:
            self._counts.setpoints_ignored_not_guided += 1
            return
        belief = self._belief()
        mask = int(msg.type_mask)
        yaw = None if mask & TypeMask.YAW_IGNORE else float(msg.yaw)
        rate = None if mask & TypeMask.YAW_RATE_IGNORE else float(msg.yaw_rate)
        origin = self._ekf.origin
        if not mask & TypeMask.POSITION_IGNORE:
            if origin is None:
                self._reject_setpoint(belief)
                return
            alt = float(msg.alt)
            if int(msg.coordinate_frame) in (MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT):
                home_down = self._home_ned[2] if self._home_ned else 0.0
                alt = origin.alt_m - home_down + alt
            n, e, d = origin.to_ned(msg.lat_int / 1e7, msg.lon_int / 1e7, alt)
            self.control.guided_position(self._t_s, (n, e, d), yaw, rate)
        elif not mask & TypeMask.VELOCITY_IGNORE:
            self.control.guided_velocity(self._t_s, (float(msg.vx), float(msg.vy), float(msg.vz)), yaw, rate)
        else:
            self._reject_setpoint(belief)
            return
        self._counts.setpoints_applied += 1

    # ------------------------------------------------------------------ external navigation

    def _on_set_gps_global_origin(self, link: FakeLink, msg) -> None:
        origin = GeoOrigin(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        if self._ekf.set_origin(origin):
            self._counts.origin_set += 1
            log.info("origin set", lat_deg=origin.lat_deg, lon_deg=origin.lon_deg, alt_m=origin.alt_m)
            self._pending.append(BUILDERS["GPS_GLOBAL_ORIGIN"](self._view()))  # type: ignore[arg-type]
        else:
            self._counts.origin_ignored += 1

    def _on_vision_position_estimate(self, link: FakeLink, msg) -> None:
        self._counts.ext_nav_received += 1
        reset = int(getattr(msg, "reset_counter", 0))
        pos_err, ang_err = ardupilot_pose_errors(list(getattr(msg, "covariance", ()) or ()))
        self._fuse_ext_nav((float(msg.x), float(msg.y), float(msg.z)), float(msg.yaw), reset, pos_err, ang_err)

    def _on_odometry(self, link: FakeLink, msg) -> None:
        """ODOMETRY as GCS_MAVLINK::handle_odometry: the pose as a vision position, the body-FRD velocity
        rotated to NED by the message's own quaternion as a vision speed (fused with EK3_SRC1_VELXY=6)."""
        self._counts.ext_nav_received += 1
        if int(msg.frame_id) != ODOMETRY_FRAME_ID or int(msg.child_frame_id) != ODOMETRY_CHILD_FRAME_ID:
            # ArduPilot drops other frames silently (MAVLINK.md).
            self._counts.odometry_bad_frame += 1
            return
        if int(getattr(msg, "quality", 0)) < 0:
            self._counts.ext_nav_ignored += 1
            return
        w, x, y, z = (float(c) for c in msg.q)
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        pos_err, ang_err = ardupilot_pose_errors(list(msg.pose_covariance))
        self._fuse_ext_nav((float(msg.x), float(msg.y), float(msg.z)), yaw, int(msg.reset_counter), pos_err, ang_err)
        body_vel = (float(msg.vx), float(msg.vy), float(msg.vz))
        if all(math.isfinite(v) for v in body_vel):
            self._fuse_ext_velocity(rotate_by_quaternion((w, x, y, z), body_vel))

    def _on_vision_speed_estimate(self, link: FakeLink, msg) -> None:
        """VISION_SPEED_ESTIMATE: a NED velocity; ArduPilot uses VISO_VEL_M_NSE, not the covariance."""
        vel = (float(msg.x), float(msg.y), float(msg.z))
        if all(math.isfinite(v) for v in vel):
            self._fuse_ext_velocity(vel)

    def _fuse_ext_velocity(self, vel_ned: tuple[float, float, float]) -> None:
        self._counts.ext_vel_received += 1
        if self._ekf.fuse_external_velocity(self._t_s, vel_ned):
            self._counts.ext_vel_fused += 1

    def _fuse_ext_nav(self, pos: tuple[float, float, float], yaw: float, reset_counter: int,
                      pos_err_m: float = 0.0, ang_err_rad: float = 0.0) -> None:
        if self.gps_enabled and int(self.params.get("EK3_SRC1_POSXY")) == EK3_SRC_GPS:
            self._counts.ext_nav_ignored += 1
            return
        if not all(math.isfinite(v) for v in pos):
            self._counts.ext_nav_ignored += 1
            return
        # The EKF takes the yaw when EK3_SRC1_YAW is 6 (its tuning says so).
        result = self._ekf.fuse_external(self._t_s, pos, reset_counter, int(self.params.get("VISO_TYPE")),
                                         pos_err_m, yaw if math.isfinite(yaw) else None, ang_err_rad)
        if result == "ignored":
            self._counts.ext_nav_ignored += 1
            return
        self._counts.ext_nav_fused += 1
        if result == "init":
            log.info("external navigation in use", t_s=round(self._t_s, 3))
            self._statustext(Severity.INFO, "EKF3 IMU0 is using external nav data")
        self._refresh_snapshot()

    # ------------------------------------------------------------------ parameters

    def _param_value(self, name: str) -> Reply:
        spec = self.params.spec(name)
        return Reply("param_value", {"param_id": name.encode(), "param_value": self.params.get(name),
                                     "param_type": int(spec.type), "param_count": len(self.params),
                                     "param_index": self.params.index(name)})

    def _on_param_request_list(self, link: FakeLink, msg) -> None:
        for name in self.params.names():
            self._reply(link, self._param_value(name))

    def _on_param_request_read(self, link: FakeLink, msg) -> None:
        if int(msg.param_index) >= 0:
            if int(msg.param_index) >= len(self.params):
                self._counts.param_unknown += 1
                return
            name = self.params.by_index(int(msg.param_index))
        else:
            name = decode_param_id(msg.param_id)
        if name not in self.params:
            # ArduPilot stays silent for unknown names; the client times out.
            self._counts.param_unknown += 1
            return
        self._reply(link, self._param_value(name))

    def _on_param_set(self, link: FakeLink, msg) -> None:
        name = decode_param_id(msg.param_id)
        if name not in self.params:
            self._counts.param_unknown += 1
            return
        try:
            self.params.set(name, float(msg.param_value))
        except ValueError:
            return
        self._counts.params_set += 1
        log.info("param set", name=name, value=self.params.get(name))
        # Echo to every link, as ArduPilot does, so all GCSs see the change.
        self._broadcast_reply(self._param_value(name))

    # ------------------------------------------------------------------ missions

    def _on_mission_count(self, link: FakeLink, msg) -> None:
        for r in self.missions.handle_count(self._t_s, self._peer(msg), int(msg.count), int(msg.mission_type)):
            self._reply(link, r)

    def _on_mission_item_int(self, link: FakeLink, msg) -> None:
        item = MissionItem(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current), int(msg.autocontinue),
                           float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4), int(msg.x),
                           int(msg.y), float(msg.z), int(msg.mission_type))
        for r in self.missions.handle_item(self._t_s, self._peer(msg), item):
            self._reply(link, r)

    def _on_mission_item(self, link: FakeLink, msg) -> None:
        item = item_from_float(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current),
                               int(msg.autocontinue), (float(msg.param1), float(msg.param2), float(msg.param3),
                                                       float(msg.param4)), float(msg.x), float(msg.y),
                               float(msg.z), int(msg.mission_type))
        for r in self.missions.handle_item(self._t_s, self._peer(msg), item):
            self._reply(link, r)

    def _on_mission_request_list(self, link: FakeLink, msg) -> None:
        for r in self.missions.handle_request_list(self._peer(msg), int(msg.mission_type)):
            self._reply(link, r)

    def _on_mission_request_int(self, link: FakeLink, msg) -> None:
        for r in self.missions.handle_request(self._peer(msg), int(msg.seq), int(msg.mission_type), True):
            self._reply(link, r)

    def _on_mission_request(self, link: FakeLink, msg) -> None:
        for r in self.missions.handle_request(self._peer(msg), int(msg.seq), int(msg.mission_type), False):
            self._reply(link, r)

    def _on_mission_clear_all(self, link: FakeLink, msg) -> None:
        for r in self.missions.handle_clear_all(self._peer(msg), int(msg.mission_type)):
            self._reply(link, r)

    def _on_mission_set_current(self, link: FakeLink, msg) -> None:
        if not self.control.set_mission_current(int(msg.seq)):
            self._reply(link, Reply("mission_ack", {"target_system": msg.get_srcSystem(),
                                                    "target_component": msg.get_srcComponent(), "type": 5,
                                                    "mission_type": 0}))

    # ------------------------------------------------------------------ streams and time

    def _on_request_data_stream(self, link: FakeLink, msg) -> None:
        link.schedule.request_data_stream(int(msg.req_stream_id), float(msg.req_message_rate),
                                          bool(msg.start_stop), self._t_s)

    def _on_file_transfer_protocol(self, link: FakeLink, msg) -> None:
        """No MAVLink FTP here: NAK every request at once, so clients (MAVProxy fetching
        ``@PARAM/param.pck``) fall back to the parameter protocol instead of timing out."""
        payload = bytes(msg.payload)
        if len(payload) < 12:
            return
        seq = int.from_bytes(payload[0:2], "little")
        session, opcode = payload[2], payload[3]
        if opcode in (128, 129):  # an ACK/NAK is not a request
            return
        header = (
            ((seq + 1) % 65536).to_bytes(2, "little")
            + bytes([session, 129, 1, opcode, 0, 0])
            + (0).to_bytes(4, "little")
        )
        body = header + bytes([_FTP_ERR_FILE_NOT_FOUND])
        self._reply(link, Reply("file_transfer_protocol", {
            "target_network": 0, "target_system": msg.get_srcSystem(), "target_component": msg.get_srcComponent(),
            "payload": list(body.ljust(251, b"\x00")),
        }))

    def _on_timesync(self, link: FakeLink, msg) -> None:
        if int(msg.tc1) == 0:
            now_ns = int((self._t_s - self._boot_t_s) * 1e9)
            self._reply(link, Reply("timesync", {"tc1": now_ns, "ts1": int(msg.ts1)}))



HANDLERS = {
    "COMMAND_LONG": AutopilotMessageHandlers._on_command_long,
    "COMMAND_INT": AutopilotMessageHandlers._on_command_int,
    "SET_MODE": AutopilotMessageHandlers._on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": AutopilotMessageHandlers._on_set_position_target_local_ned,
    "SET_POSITION_TARGET_GLOBAL_INT": AutopilotMessageHandlers._on_set_position_target_global_int,
    "SET_GPS_GLOBAL_ORIGIN": AutopilotMessageHandlers._on_set_gps_global_origin,
    "VISION_POSITION_ESTIMATE": AutopilotMessageHandlers._on_vision_position_estimate,
    "ODOMETRY": AutopilotMessageHandlers._on_odometry,
    "VISION_SPEED_ESTIMATE": AutopilotMessageHandlers._on_vision_speed_estimate,
    "PARAM_REQUEST_LIST": AutopilotMessageHandlers._on_param_request_list,
    "PARAM_REQUEST_READ": AutopilotMessageHandlers._on_param_request_read,
    "PARAM_SET": AutopilotMessageHandlers._on_param_set,
    "MISSION_COUNT": AutopilotMessageHandlers._on_mission_count,
    "MISSION_ITEM_INT": AutopilotMessageHandlers._on_mission_item_int,
    "MISSION_ITEM": AutopilotMessageHandlers._on_mission_item,
    "MISSION_REQUEST_LIST": AutopilotMessageHandlers._on_mission_request_list,
    "MISSION_REQUEST_INT": AutopilotMessageHandlers._on_mission_request_int,
    "MISSION_REQUEST": AutopilotMessageHandlers._on_mission_request,
    "MISSION_CLEAR_ALL": AutopilotMessageHandlers._on_mission_clear_all,
    "MISSION_SET_CURRENT": AutopilotMessageHandlers._on_mission_set_current,
    "REQUEST_DATA_STREAM": AutopilotMessageHandlers._on_request_data_stream,
    "TIMESYNC": AutopilotMessageHandlers._on_timesync,
    "FILE_TRANSFER_PROTOCOL": AutopilotMessageHandlers._on_file_transfer_protocol,
}
