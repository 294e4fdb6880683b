"""The daemon's MAVLink link to the autopilot: what it hears, what it sends, nothing it decides.

Hears: the autopilot's HEARTBEAT (mode, armed), ATTITUDE (AHRS), altitude (GLOBAL_POSITION_INT
relative_alt, or ALTITUDE), SYSTEM_TIME (a time_boot_ms that goes back means a reboot),
COMMAND_ACK, STATUSTEXT, GPS_GLOBAL_ORIGIN, LOCAL_POSITION_NED (the EKF's position and velocity).
Sends: our HEARTBEAT as an onboard computer
(type 18, autopilot 8, the vehicle's sysid), SET_GPS_GLOBAL_ORIGIN, VISION_POSITION_ESTIMATE or
ODOMETRY, SET_POSITION_TARGET_LOCAL_NED (velocity + yaw, type_mask 2503, LOCAL_NED; a hold as
position + yaw, 2552), commands.

Time is the caller's (``now_s``): the daemon passes the wall clock, the simulation its own clock.

Robustness (README "Failure behaviour"): malformed input never raises out of :meth:`poll` (parse
errors arrive as BAD_DATA and are counted in ``state.bad_data``; messages with non-finite values
are dropped and counted in ``state.bad_values``); with a signing key every outgoing frame is
signed and the timestamp is kept near the wall clock; with ``require_signing`` unsigned or wrongly
signed input is dropped and counted in ``state.signature_rejections``. A ``tcp:`` link whose
connection dies (EOF, reset, or no heartbeat for ``tcp_silence_reconnect_s``) is reopened by
:meth:`poll` at most every ``reconnect_period_s``, one non-blocking attempt each time.
"""

from __future__ import annotations

import contextlib
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from streetnavd.core.geometry import rotation_ned_from_body
from streetnavd.core.guidance import Setpoint
from streetnavd.errors import InputError
from streetnavd.log import get_logger
from streetnavd.mavlink.connection import connect_tcp_once, dialect_module, open_link, parse_link_url
from streetnavd.mavlink.constants import (
    MAV_AUTOPILOT_INVALID,
    MAV_TYPE_ONBOARD_CONTROLLER,
    TYPE_MASK_POSITION_YAW,
    TYPE_MASK_VELOCITY_YAW,
    BaseMode,
    CopterMode,
    MavCmd,
)
from streetnavd.mavlink.signing import TIMESTAMP_BUMP_PERIOD_S, keep_timestamp_current
from streetnavd.onboard.attitude_history import AttitudeHistory, AttitudeSample
from streetnavd.onboard.hold_target import EkfPosition

_log = get_logger("streetnavd.onboard.vehicle_link")

#: The least position error the autopilot is told (m, as ArduPilot's posErr; see pose_covariance):
#: on the fake autopilot's EKF3 stand-in, seed 0, 0.2 m (VISO_POS_M_NSE) gave 3.0 m rms and orbits
#: (the EKF's tilt explaining our estimate's wander), 2 m 1.2 m rms, 4 m 1.04 m, 8 m 1.01 m.
DEFAULT_ESTIMATE_ERROR_FLOOR_M = 4.0
MAV_FRAME_LOCAL_NED = 1
#: Float fields that must be finite for a message to be used.
_FLOAT_FIELDS = {"ATTITUDE": ("roll", "pitch", "yaw"), "ALTITUDE": ("altitude_relative",),
                 "LOCAL_POSITION_NED": ("x", "y", "z")}
#: Messages whose time_boot_ms is the autopilot's boot clock (a reboot makes it go back).
_BOOT_CLOCK_MESSAGES = frozenset({"SYSTEM_TIME", "ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"})
MAV_STATE_ACTIVE = 4
#: Messages we ask the autopilot for, and at which rate (Hz).
STREAMS_HZ = {"ATTITUDE": 50.0, "GLOBAL_POSITION_INT": 10.0, "SYSTEM_TIME": 1.0, "LOCAL_POSITION_NED": 10.0}
#: The autopilot's component (MAV_COMP_ID_AUTOPILOT1): its telemetry is the only one believed; a
#: gimbal or another companion on the same system id sends ATTITUDE of its own.
AUTOPILOT_COMPONENT = 1
#: ALTITUDE (PX4 streams it; GLOBAL_POSITION_INT only while its global position is valid) gives
#: the height when GLOBAL_POSITION_INT has not come for this long.
ALTITUDE_FALLBACK_S = 1.0
#: Messages taken from any component of the vehicle's system (the GCS shows every STATUSTEXT).
_ANY_COMPONENT = frozenset({"HEARTBEAT", "STATUSTEXT"})


@dataclass
class AutopilotState:
    """What the link has learnt about the autopilot (never the truth: this is what it reports)."""

    system_id: int | None = None
    last_heartbeat_s: float | None = None
    custom_mode: int | None = None
    armed: bool = False
    alt_m: float | None = None
    alt_t_s: float | None = None
    time_boot_ms: int | None = None
    reboots: int = 0
    origin_acknowledged: bool = False
    #: The last LOCAL_POSITION_NED: the EKF's position and velocity, stamped on the daemon's clock
    #: (onboard.hold_target).
    ekf_position: EkfPosition | None = None
    statustext: deque = field(default_factory=lambda: deque(maxlen=20))
    acks: deque = field(default_factory=lambda: deque(maxlen=20))
    bad_data: int = 0
    #: Of those, bytes outside any frame ("Bad prefix": pymavlink reports up to 8 a time), such as
    #: ArduPilot SITL's console text on SERIAL0 at boot (23 on every SITL flight: harmless).
    bad_prefix: int = 0
    signature_rejections: int = 0
    bad_values: int = 0  # well-formed messages with NaN/inf where numbers belong: dropped
    foreign_component: int = 0  # telemetry from a component other than the autopilot: ignored
    handler_errors: int = 0  # messages that made our handling (or a listener) raise: counted, skipped
    #: Largest time_boot_ms seen since the last boot (any message that carries it).
    boot_ms_high: int | None = None
    autopilot_type: int | None = None  # HEARTBEAT.autopilot (3 ArduPilot, 12 PX4)
    params: dict = field(default_factory=dict)  # PARAM_VALUE answers: name -> value

    @property
    def local_position_ned(self) -> tuple[float, float, float] | None:
        """The last LOCAL_POSITION_NED's position (x, y, z), or None before the first."""
        e = self.ekf_position
        return None if e is None else (e.north_m, e.east_m, e.down_m)

    @property
    def mode_name(self) -> str:
        if self.custom_mode is None:
            return "UNKNOWN"
        try:
            return CopterMode(self.custom_mode).name
        except ValueError:
            return f"MODE{self.custom_mode}"

    @property
    def guided(self) -> bool:
        return self.custom_mode == CopterMode.GUIDED


class VehicleLink:
    """One MAVLink connection to one autopilot (sysid ``system_id``)."""

    #: A dead ``tcp:`` connection is retried at most this often.
    reconnect_period_s = 1.0
    #: A ``tcp:`` link without any autopilot heartbeat for this long is reopened (a half-open socket).
    tcp_silence_reconnect_s = 6.0

    def __init__(self, url: str, system_id: int = 1, component_id: int = 191,
                 estimate: str = "vision_position_estimate", signing_key: bytes | None = None,
                 require_signing: bool = False, estimate_error_floor_m: float = DEFAULT_ESTIMATE_ERROR_FLOOR_M):
        self.url = url
        #: The least error (m) the autopilot's EKF is told our position has (see pose_covariance).
        self.estimate_error_floor_m = estimate_error_floor_m
        #: The last estimate sent: (north_m, east_m, (nn, ne, ee) m^2 as sent, the floor applied),
        #: or None while none was sent or the last was sent as invalid.
        self.last_estimate_sent: tuple[float, float, tuple[float, float, float]] | None = None
        self.system_id = system_id
        self.component_id = component_id
        self.estimate_kind = estimate
        self._signing_key = signing_key
        self._require_signing = require_signing
        self._last_ts_bump_s: float | None = None
        self._tcp = url.startswith("tcp:")
        self._udp = url.startswith(("udpin:", "udpout:"))
        self._rx_queue: deque = deque()
        self._tcp_dead = False
        self._next_reconnect_s = -math.inf
        self._last_rx_s: float | None = None
        self._gpi_t_s: float | None = None  # last GLOBAL_POSITION_INT
        self._connected_at_s = -math.inf  # the current TCP connection was opened then
        self.reconnects = 0
        self.reconnect_failures = 0
        self.conn = _open(url, system_id, component_id)
        self.mav = self.conn.mav
        self._d = dialect_module()
        self._setup_conn(self.conn)
        self.state = AutopilotState()
        self._boot_high_s = 0.0  # when boot_ms_high was seen
        self._attitude = AttitudeHistory()  # stamped by time_boot_ms, with rates (see attitude_history)
        self._last_hb_sent_s: float | None = None
        self._streams_requested = False
        self.reset_counter = 0
        self.sent: dict[str, int] = {}
        #: Called with (msg, now_s) for every message: the simulated camera listens for SIM_STATE.
        self.listeners: list = []
        #: Streams requested on top of STREAMS_HZ (e.g. SIM_STATE for the simulated camera).
        self.extra_streams_hz: dict[str, float] = {}
        #: Called as ``tap(direction, msg)`` with "in"/"out" for every message (the tlog writer).
        self.tap = None
        self.mav.set_send_callback(self._on_send)

    def _setup_conn(self, conn) -> None:
        if self._signing_key is not None:
            from streetnavd.mavlink.signing import setup_link_signing

            setup_link_signing(conn, self._signing_key, self._require_signing)
        if self._tcp:
            # pymavlink's own reconnect blocks for seconds and prints; note the death, reopen in poll().
            conn.handle_eof = conn.handle_disconnect = conn.reconnect = self._on_tcp_death

    def _on_tcp_death(self) -> None:
        self._tcp_dead = True

    @property
    def signing(self):
        """The pymavlink signing state (counters ``reject_count``, ``badsig_count``, ``goodsig_count``)."""
        return self.mav.signing

    def _maybe_reconnect(self, now_s: float) -> None:
        if not self._tcp:
            return
        hb = self.state.last_heartbeat_s
        silent_since = hb if hb is not None else self._last_rx_s
        if silent_since is not None:
            silent_since = max(silent_since, self._connected_at_s)  # a new connection gets its window
        if silent_since is not None and now_s - silent_since > self.tcp_silence_reconnect_s:
            self._tcp_dead = True
        if not self._tcp_dead or now_s < self._next_reconnect_s:
            return
        self._next_reconnect_s = now_s + self.reconnect_period_s
        try:
            conn = connect_tcp_once(parse_link_url(self.url), self.system_id, self.component_id)
        except (OSError, InputError):
            self.reconnect_failures += 1
            return
        old_ts = self.mav.signing.timestamp if self._signing_key is not None else 0
        with contextlib.suppress(OSError):
            self.conn.close()
        self._setup_conn(conn)
        if self._signing_key is not None:  # never reuse a timestamp the peer has seen
            conn.mav.signing.timestamp = max(conn.mav.signing.timestamp, old_ts + 1)
        conn.mav.set_send_callback(self._on_send)
        self.conn, self.mav = conn, conn.mav
        self._tcp_dead = False
        self._last_rx_s = self._connected_at_s = now_s
        self.reconnects += 1

    # ---- receiving ------------------------------------------------------------------------------

    def poll(self, now_s: float) -> list:
        """Read everything waiting; returns the messages (already folded into ``state``)."""
        self._maybe_reconnect(now_s)
        if self._last_rx_s is None:
            self._last_rx_s = now_s
        out = []
        for _ in range(10_000):  # a flood cannot keep the loop here for ever
            try:
                msg = self._recv()
            except (OSError, ValueError):
                self.state.bad_data += 1
                break
            except Exception:  # a parser bug on garbage must not take the daemon down
                self.state.bad_data += 1
                self.state.handler_errors += 1
                continue
            if msg is None:
                break
            self._last_rx_s = now_s
            out.append(msg)
            try:
                if self.tap is not None and msg.get_type() != "BAD_DATA":
                    self.tap("in", msg)
                self._handle(msg, now_s)
                for listener in self.listeners:
                    listener(msg, now_s)
            except Exception as exc:  # a well-formed message we cannot digest: counted, never fatal
                self.state.handler_errors += 1
                if self.state.handler_errors <= 10:
                    _log.warning("message_handling_failed", type=msg.get_type(), error=repr(exc))
        return out

    def _recv(self):
        """The next message. UDP is read a datagram at a time, each parsed on its own: pymavlink's
        stream parser would let a datagram that ends inside a frame swallow the next datagrams
        (a 3-byte header announcing 280 bytes blinds the link for 13 heartbeats), and its UDP
        ``recv_msg`` returns at most one message per datagram."""
        if self._rx_queue:
            return self._rx_queue.popleft()
        if not self._udp:
            return self.conn.recv_msg()
        data = self.conn.recv()
        if not data:
            return None
        mav = self.mav
        self._reset_parser()
        msgs = mav.parse_buffer(data) or []
        if mav.buf_len() > 0:  # the datagram ended inside a frame
            msgs.append(self._d.MAVLink_bad_data(bytearray(data[-mav.buf_len():]), "Truncated frame"))
            self._reset_parser()
        for m in msgs:
            self.conn.post_message(m)
        self._rx_queue.extend(msgs[1:])
        return msgs[0] if msgs else None

    def _reset_parser(self) -> None:
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = self._d.HEADER_LEN_V1 + 2

    def _handle(self, msg, now_s: float) -> None:
        kind = msg.get_type()
        st = self.state
        if kind == "BAD_DATA":
            st.bad_data += 1
            reason = str(getattr(msg, "reason", "")).lower()
            if "signature" in reason:
                st.signature_rejections += 1
            elif "bad prefix" in reason:
                st.bad_prefix += 1
                if st.bad_prefix <= 3:  # say what it is once or twice (console text reads as text)
                    raw = bytes(getattr(msg, "data", b""))
                    _log.info("link_noise", first_bytes=raw[:32].hex(), text=raw[:32].decode("ascii", "replace"))
            return
        src = msg.get_srcSystem()
        if src != self.system_id:
            return
        if kind not in _ANY_COMPONENT and msg.get_srcComponent() != AUTOPILOT_COMPONENT:
            st.foreign_component += 1
            return
        if kind in _FLOAT_FIELDS and not all(math.isfinite(getattr(msg, f)) for f in _FLOAT_FIELDS[kind]):
            st.bad_values += 1
            return
        if kind == "ATTITUDE" and not (abs(msg.roll) <= math.pi and abs(msg.pitch) <= math.pi
                                       and abs(msg.yaw) <= 2 * math.pi):
            st.bad_values += 1  # not an angle: a corrupt or forged message
            return
        boot_ms = getattr(msg, "time_boot_ms", None) if kind in _BOOT_CLOCK_MESSAGES else None
        if boot_ms is not None:
            self._boot_clock(int(boot_ms), now_s)
        if kind == "HEARTBEAT":
            if msg.autopilot == MAV_AUTOPILOT_INVALID or msg.get_srcComponent() != AUTOPILOT_COMPONENT:
                return  # another companion or a GCS: not the autopilot
            st.system_id = src
            st.autopilot_type = int(msg.autopilot)
            st.last_heartbeat_s = now_s
            st.custom_mode = int(msg.custom_mode)
            st.armed = bool(msg.base_mode & BaseMode.SAFETY_ARMED)
        elif kind == "ATTITUDE":
            self._attitude.add(now_s, float(msg.roll), float(msg.pitch), float(msg.yaw),
                               (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)),
                               int(msg.time_boot_ms) / 1000.0)
        elif kind == "GLOBAL_POSITION_INT":
            st.alt_m = msg.relative_alt / 1000.0
            st.alt_t_s = self._gpi_t_s = now_s
        elif kind == "ALTITUDE" and (self._gpi_t_s is None or now_s - self._gpi_t_s > ALTITUDE_FALLBACK_S):
            st.alt_m = float(msg.altitude_relative)
            st.alt_t_s = now_s
        elif kind == "SYSTEM_TIME":
            st.time_boot_ms = int(msg.time_boot_ms)
        elif kind == "GPS_GLOBAL_ORIGIN":
            st.origin_acknowledged = True
        elif kind == "LOCAL_POSITION_NED":
            clock = self._attitude.clock
            t_s = clock.to_local(int(msg.time_boot_ms) / 1000.0) if clock.ready else now_s
            st.ekf_position = EkfPosition(t_s, float(msg.x), float(msg.y), float(msg.z),
                                          float(msg.vx), float(msg.vy), float(msg.vz))
        elif kind == "COMMAND_ACK":
            st.acks.append((now_s, int(msg.command), int(msg.result)))
        elif kind == "STATUSTEXT":
            st.statustext.append((now_s, str(msg.text)))
        elif kind == "PARAM_VALUE":
            name = msg.param_id.decode(errors="replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
            st.params[name.rstrip("\x00")] = float(msg.param_value)

    def _boot_clock(self, boot_ms: int, now_s: float) -> None:
        """A time_boot_ms more than a second behind where the autopilot's clock should be by now
        (the latest one seen, moved on by our own clock): the autopilot rebooted. Reordered
        datagrams are a few milliseconds behind, never a second."""
        st = self.state
        if st.boot_ms_high is not None:
            expected_ms = st.boot_ms_high + 1000.0 * max(0.0, now_s - self._boot_high_s)
            if boot_ms + 1000 < expected_ms and boot_ms < st.boot_ms_high:
                st.reboots += 1
                st.origin_acknowledged = False
                st.boot_ms_high = boot_ms
                self._boot_high_s = now_s
                return
        if st.boot_ms_high is None or boot_ms >= st.boot_ms_high:
            st.boot_ms_high = boot_ms
            self._boot_high_s = now_s

    def connected(self, now_s: float, timeout_s: float) -> bool:
        hb = self.state.last_heartbeat_s
        return hb is not None and now_s - hb <= timeout_s

    def attitude_at(self, t_s: float) -> AttitudeSample | None:
        """AHRS attitude at ``t_s``: interpolated, or extrapolated with the rates past the newest."""
        return self._attitude.at(t_s)

    def use_gyro_heading(self, anchor_yaw_rad: float) -> None:
        """From now on the attitude's yaw is ours: ``anchor_yaw_rad`` carried forward by the gyros
        (ATTITUDE body rates), never the autopilot's reported yaw (streetnavd.onboard.yaw_source)."""
        self._attitude.use_gyro_heading(anchor_yaw_rad)

    def attitude_samples(self):
        """The attitude samples held now (oldest first; a copy): what a recording keeps."""
        return self._attitude.samples()

    def attitude_newest_s(self) -> float | None:
        """When the newest ATTITUDE sample was taken (this clock), or None before the first."""
        return self._attitude.newest_t_s

    def attitudes_at(self, t_s, smooth: int = 0):
        """:meth:`attitude_at` for an array of times: (n, 3) roll, pitch, yaw in rad, or None."""
        return self._attitude.at_many(t_s, smooth)

    # ---- sending --------------------------------------------------------------------------------

    def _on_send(self, msg) -> None:
        if self.tap is not None:
            self.tap("out", msg)

    def _count(self, name: str) -> None:
        self.sent[name] = self.sent.get(name, 0) + 1

    def heartbeat_due(self, now_s: float, period_s: float = 1.0) -> bool:
        return self._last_hb_sent_s is None or now_s - self._last_hb_sent_s >= period_s

    def send_heartbeat(self, now_s: float) -> None:
        if self._signing_key is not None and (self._last_ts_bump_s is None
                                              or now_s - self._last_ts_bump_s >= TIMESTAMP_BUMP_PERIOD_S):
            keep_timestamp_current(self.conn)  # as MAVProxy does: a restarted peer must not see it stale
            self._last_ts_bump_s = now_s
        self.mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)
        self._last_hb_sent_s = now_s
        self._count("HEARTBEAT")

    def request_streams(self) -> None:
        for name, hz in {**STREAMS_HZ, **self.extra_streams_hz}.items():
            msg_id = getattr(self._d, f"MAVLINK_MSG_ID_{name}")
            self.command_long(MavCmd.SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)
        self._streams_requested = True

    def command_long(self, command: int, p1: float = 0, p2: float = 0, p3: float = 0, p4: float = 0, p5: float = 0,
                     p6: float = 0, p7: float = 0) -> None:
        self.mav.command_long_send(self.system_id, 1, int(command), 0, p1, p2, p3, p4, p5, p6, p7)
        self._count("COMMAND_LONG")

    def request_param(self, name: str) -> None:
        """PARAM_REQUEST_READ by name; the answer (PARAM_VALUE) lands in ``state.params``."""
        self.mav.param_request_read_send(self.system_id, 1, name.encode(), -1)
        self._count("PARAM_REQUEST_READ")

    def set_mode(self, mode: CopterMode) -> None:
        self.command_long(MavCmd.DO_SET_MODE, 1, int(mode))

    def arm(self, arm: bool = True) -> None:
        self.command_long(MavCmd.COMPONENT_ARM_DISARM, 1 if arm else 0)

    def takeoff(self, alt_m: float) -> None:
        self.command_long(MavCmd.NAV_TAKEOFF, p7=alt_m)

    def send_origin(self, lat_deg: float, lon_deg: float, alt_m: float, time_usec: int) -> None:
        self.mav.set_gps_global_origin_send(self.system_id, round(lat_deg * 1e7), round(lon_deg * 1e7),
                                            round(alt_m * 1000.0), time_usec)
        self._count("SET_GPS_GLOBAL_ORIGIN")

    def send_estimate(self, usec: int, north_m: float, east_m: float, down_m: float, roll_rad: float,
                      pitch_rad: float, yaw_rad: float, cov_ne_m2: np.ndarray, sigma_down_m: float = 1.0,
                      sigma_att_rad: float = 0.05, valid: bool = True,
                      velocity_ned_m_s: tuple[float, float, float] | None = None,
                      error_floor_m: float | None = None, tilt_floor_m: float = 0.0) -> None:
        """Position estimate in local NED with its covariance (VISION_POSITION_ESTIMATE or ODOMETRY).

        ``error_floor_m``: this message's floor instead of ``estimate_error_floor_m`` (a hold).
        ``tilt_floor_m``: the floor raised to at least this (streetnavd.onboard.tilt_coupling).

        ODOMETRY also carries ``velocity_ned_m_s`` when given, in the body frame (child frame
        BODY_FRD, rotated by the attitude sent with it, as ArduPilot's handle_odometry rotates it
        back): fused with EK3_SRC1_VELXY=6, it gives the EKF a velocity that does not lag."""
        floor_m = max(self.estimate_error_floor_m if error_floor_m is None else error_floor_m, tilt_floor_m)
        if self.estimate_kind == "odometry":
            quality = 0 if not valid else max(1, min(100, round(100 * math.exp(-math.sqrt(
                max(0.0, float(np.trace(cov_ne_m2)) / 2.0)) / 3.0))))
            if not valid:
                quality = -1
            q = _quaternion(roll_rad, pitch_rad, yaw_rad)
            nan = float("nan")
            vb = (nan, nan, nan)
            if velocity_ned_m_s is not None and all(math.isfinite(v) for v in velocity_ned_m_s):
                vb = tuple(float(x) for x in rotation_ned_from_body(roll_rad, pitch_rad, yaw_rad).T
                           @ np.asarray(velocity_ned_m_s, dtype=float))
            pose_cov = pose_covariance(cov_ne_m2, sigma_down_m, sigma_att_rad, floor_m)
            self._remember_sent(north_m, east_m, pose_cov if valid else None)
            self.mav.odometry_send(usec, 20, 12, north_m, east_m, down_m, q, *vb, nan, nan, nan,
                                   pose_cov if valid else [nan] * 21, [nan] * 21, self.reset_counter, 0, quality)
            self._count("ODOMETRY")
            return
        if valid:
            cov = pose_covariance(cov_ne_m2, sigma_down_m, sigma_att_rad, floor_m)
        else:
            cov = [0.0] * 21
            cov[0] = float("nan")  # "unknown" per the MAVLink definition
        self._remember_sent(north_m, east_m, cov if valid else None)
        self.mav.vision_position_estimate_send(usec, north_m, east_m, down_m, roll_rad, pitch_rad, yaw_rad, cov,
                                               self.reset_counter)
        self._count("VISION_POSITION_ESTIMATE")

    def _remember_sent(self, north_m: float, east_m: float, pose_cov: list[float] | None) -> None:
        self.last_estimate_sent = (None if pose_cov is None else
                                   (float(north_m), float(east_m), (pose_cov[0], pose_cov[1], pose_cov[6])))

    def send_setpoint(self, sp: Setpoint, time_boot_ms: int) -> None:
        self.mav.set_position_target_local_ned_send(
            time_boot_ms & 0xFFFFFFFF, self.system_id, 1, MAV_FRAME_LOCAL_NED, TYPE_MASK_VELOCITY_YAW,
            0.0, 0.0, 0.0, sp.vn_m_s, sp.ve_m_s, sp.vd_m_s, 0.0, 0.0, 0.0, sp.yaw_rad, 0.0)
        self._count("SET_POSITION_TARGET_LOCAL_NED")

    def send_position_target(self, north_m: float, east_m: float, down_m: float, yaw_rad: float,
                             time_boot_ms: int) -> None:
        """A position + yaw target in the autopilot's LOCAL_NED frame (a hold over a point)."""
        self.mav.set_position_target_local_ned_send(
            time_boot_ms & 0xFFFFFFFF, self.system_id, 1, MAV_FRAME_LOCAL_NED, TYPE_MASK_POSITION_YAW,
            north_m, east_m, down_m, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_rad, 0.0)
        self._count("SET_POSITION_TARGET_LOCAL_NED")

    def close(self) -> None:
        self.conn.close()


def pose_covariance(cov_ne_m2: np.ndarray, sigma_down_m: float, sigma_att_rad: float,
                    error_floor_m: float = 0.0) -> list[float]:
    """The 21-element pose covariance (row-major upper triangle of the 6x6: x, y, z, roll, pitch,
    yaw; diagonal at 0, 6, 11, 15, 18, 20), its position part raised so that the error ArduPilot
    derives from it, ``posErr = cbrt(c0^2 + c6^2 + c11^2)`` (GCS_MAVLINK::handle_vision_position_
    estimate; the EKF fuses with max(posErr, VISO_POS_M_NSE)), is at least ``error_floor_m``.

    Why a floor: the estimate's error is a few metres that change over seconds (the EKF's own tilt
    error times the height, VO drift, the fixes' corrections). Fused at 20 Hz as independent
    samples with a decimetre's noise, EKF3 explains the wander as a tilt of its attitude, which the
    camera then carries back into the estimate (docs/arducopter.md)."""
    cov = [0.0] * 21
    cov[0], cov[1], cov[6] = float(cov_ne_m2[0, 0]), float(cov_ne_m2[0, 1]), float(cov_ne_m2[1, 1])
    cov[11] = sigma_down_m**2
    cov[15] = cov[18] = cov[20] = sigma_att_rad**2
    if error_floor_m > 0.0:
        # The horizontal variances carry the floor (PX4 reads them per axis): each at least v,
        # with 2 v^2 + c11^2 = floor^3.
        v = math.sqrt(max(0.0, error_floor_m**3 - cov[11] ** 2) / 2.0)
        cov[0], cov[6] = max(cov[0], v), max(cov[6], v)
    return cov


def _quaternion(roll: float, pitch: float, yaw: float) -> list[float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy]


def _open(url: str, system_id: int, component_id: int):
    if url.startswith("serial:"):
        parts = url.split(":")
        if len(parts) != 3 or not parts[2].isdigit():
            raise InputError(f"serial URL must be serial:DEVICE:BAUD, got {url!r}")
        from pymavlink import mavutil

        dialect_module()
        try:
            conn = mavutil.mavlink_connection(parts[1], baud=int(parts[2]), source_system=system_id,
                                              source_component=component_id, dialect="ardupilotmega",
                                              autoreconnect=True)
        except OSError as exc:
            raise InputError(f"link URL {url}: cannot open: {exc}") from exc
        conn.mav.robust_parsing = True
        return conn
    return open_link(url, system_id, component_id)
