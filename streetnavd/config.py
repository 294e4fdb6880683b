"""Daemon configuration (``streetnavd run --config FILE``): typed, validated once, field-path errors.

```yaml
mavlink:
  url: udpout:127.0.0.1:14550      # udpin:/udpout:/tcpin:/tcp:HOST:PORT, or serial:/dev/serial0:921600
  system_id: 1                     # the vehicle's sysid (we heartbeat as this system)
  component_id: 191                # MAV_COMP_ID_ONBOARD_COMPUTER
  estimate: vision_position_estimate   # or odometry
  setpoint_rate_hz: 15
  heartbeat_timeout_s: 3.0
  yaw_source: auto                 # auto (read EK3_SRC1_YAW / EKF2_EV_CTRL) | compass | external
  estimate_error_floor_m: 4.0      # the least position error the EKF is told (see docs/arducopter.md)
  hold_error_floor_m: null         # ... while holding over a point by position target (null: the same)
  signing: {key_file: /etc/streetnavd/mavlink.key, require: false}
camera:
  source: opencv                   # opencv | folder | sim
  device: "0"                      # opencv: index, device path, video file, RTSP URL, GStreamer pipeline
  folder: null                     # folder: directory of images
  fps: 20
  calibration: /etc/streetnavd/camera.yaml   # width/height/fx/fy/cx/cy[/dist] (FORMATS.md section 3)
  sim_seed: 0                      # sim: the synthetic city to render (truth comes as SIM_STATE)
  rolling_shutter_ms: 0            # first row's exposure to the last's (row 0 first); 0: a global shutter
mission: /var/lib/streetnavd/mission.yaml
flight:
  auto_takeoff: false              # arm and take off by itself (only when you mean it)
  takeoff_alt_m: null              # default: the mission altitude
  on_complete: null                # hover | land (default: the mission's)
  hold: position                   # a hold over a point: position (a target the autopilot holds) | velocity (ours)
safety:                            # README "Failure behaviour"
  resume_on_guided: true           # after a pilot takeover, fly on when GUIDED returns (false: stay silent)
  camera_timeout_s: 0.5            # no frame for this long is a camera failure
  camera_fail_timeout_s: 5.0       # camera failed this long (hold meanwhile): camera_fail_action
  camera_fail_action: loiter       # loiter | land | rtl
  camera_recover_frames: 3         # good frames in a row before navigating again
  frozen_frames: 5                 # repeats of one frame in a row: frozen
  frozen_mad_dn: 0.5               # mean abs difference (grey levels) under which a frame repeats
  black_level_dn: 16               # black: 97% of the pixels at or under this level
  saturated_level_dn: 250          # saturated: 97% of the pixels at or over this level
logging:
  dir: /var/log/streetnavd
  level: info
state_dir: /var/lib/streetnavd
control:                           # the local control socket (docs/control.md)
  socket: null                     # null: $RUNTIME_DIRECTORY/control.sock (systemd), else state_dir/control.sock
  group: null                      # group let in besides the daemon's user (null: the daemon's own group)
```
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from streetnavd.errors import ValidationError
from streetnavd.onboard.yaw_source import YAW_SOURCE_CHOICES
from streetnavd.schema import Checker, load_yaml_file

ESTIMATE_KINDS = ("vision_position_estimate", "odometry")
CAMERA_SOURCES = ("opencv", "folder", "sim")
FAIL_ACTIONS = ("loiter", "land", "rtl")
SAFETY_KEYS = ("resume_on_guided", "camera_timeout_s", "camera_fail_timeout_s", "camera_fail_action",
               "camera_recover_frames", "frozen_frames", "frozen_mad_dn", "black_level_dn", "saturated_level_dn")


@dataclass(frozen=True)
class SigningConfig:
    key_file: Path | None = None
    require: bool = False


@dataclass(frozen=True)
class MavlinkConfig:
    url: str = "udpout:127.0.0.1:14550"
    system_id: int = 1
    component_id: int = 191
    estimate: str = "vision_position_estimate"
    setpoint_rate_hz: float = 15.0
    heartbeat_timeout_s: float = 3.0
    #: Where the autopilot's heading comes from (streetnavd.onboard.yaw_source): auto | compass | external.
    yaw_source: str = "auto"
    #: The least position error (m) the autopilot's EKF is told (vehicle_link.pose_covariance).
    estimate_error_floor_m: float = 4.0
    #: While a hold over a point goes out as a position target: that floor instead (None: the same).
    hold_error_floor_m: float | None = None
    #: The floor raised to the estimate's share in the EKF's tilt error (streetnavd.onboard.tilt_coupling):
    #: height x tilt_error_deg x sqrt(tilt_error_correlation_s x estimate rate); 0 s turns it off.
    tilt_error_deg: float = 0.5
    tilt_error_correlation_s: float = 10.0
    #: A landmark correction larger than this (m) is sent at once with reset_counter raised, so that
    #: ArduPilot (VISO_TYPE 1) re-anchors instead of fusing it (streetnavd.onboard.reanchor); 0: blend all.
    reanchor_jump_m: float = 0.5
    signing: SigningConfig = field(default_factory=SigningConfig)


@dataclass(frozen=True)
class CameraConfig:
    source: str = "opencv"
    device: str = "0"
    folder: Path | None = None
    fps: float = 20.0
    calibration: Path | None = None
    sim_seed: int = 0  # camera.source sim: which synthetic city to render
    #: Exposure to stamp (ms): frames are stamped when they arrive. The starting value; with
    #: ``estimate_latency`` the daemon measures it from the images (core/time_offset.py).
    latency_ms: float = 0.0
    estimate_latency: bool = True
    #: A rolling shutter: ms from the first row's exposure to the last's, row 0 first (the
    #: sensor's readout; CameraModel.readout_s). VO then turns each row's points by the gyro
    #: rates. 0: a global shutter.
    rolling_shutter_ms: float = 0.0


@dataclass(frozen=True)
class FlightConfig:
    auto_takeoff: bool = False
    takeoff_alt_m: float | None = None
    on_complete: str | None = None
    #: A hold over a point (waiting for a fix, the hover at the end): "position" sends it as a
    #: position target the autopilot's own controller holds (streetnavd.onboard.hold_target),
    #: "velocity" as our velocity commands. Position since session 23 (docs/arducopter.md 4f).
    hold: str = "position"


@dataclass(frozen=True)
class SafetyConfig:
    """What the daemon does when things go wrong (README "Failure behaviour")."""

    resume_on_guided: bool = True
    camera_timeout_s: float = 0.5
    camera_fail_timeout_s: float = 5.0
    camera_fail_action: str = "loiter"
    camera_recover_frames: int = 3
    frozen_frames: int = 5
    frozen_mad_dn: float = 0.5
    black_level_dn: int = 16
    saturated_level_dn: int = 250


@dataclass(frozen=True)
class LoggingConfig:
    dir: Path | None = None
    level: str = "info"


@dataclass(frozen=True)
class ControlConfig:
    socket: Path | None = None  # None: $RUNTIME_DIRECTORY/control.sock, else state_dir/control.sock
    group: str | None = None  # a group name or number; None: the daemon's own group


@dataclass(frozen=True)
class DaemonConfig:
    mavlink: MavlinkConfig = field(default_factory=MavlinkConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    mission: Path | None = None
    flight: FlightConfig = field(default_factory=FlightConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    state_dir: Path | None = None
    control: ControlConfig = field(default_factory=ControlConfig)
    source: Path | None = None


def load_config(path: str | Path) -> DaemonConfig:
    path = Path(path)
    return parse_config(load_yaml_file(path) or {}, path)


def parse_config(data: Any, source: Path) -> DaemonConfig:
    chk = Checker(str(source))
    base = source.parent
    top = chk.mapping(data, "", set(), {"mavlink", "camera", "mission", "flight", "safety", "logging", "state_dir",
                                               "control"})
    if top is None:
        raise ValidationError(str(source), chk.errors)

    def path_of(value: Any, p: str) -> Path | None:
        if value is None:
            return None
        s = chk.string(value, p)
        if s is None:
            return None
        q = Path(s).expanduser()
        return q if q.is_absolute() else (base / q)

    mav = MavlinkConfig()
    if "mavlink" in top:
        m = chk.mapping(top["mavlink"], "mavlink", set(), {"url", "system_id", "component_id", "estimate",
                                                            "setpoint_rate_hz", "heartbeat_timeout_s", "signing",
                                                            "yaw_source", "estimate_error_floor_m",
                                                            "hold_error_floor_m", "tilt_error_deg",
                                                            "tilt_error_correlation_s", "reanchor_jump_m"})
        if m is not None:
            vals: dict[str, Any] = {}
            if "url" in m and (u := chk.string(m["url"], "mavlink.url")) is not None:
                _check_url(chk, u, "mavlink.url")
                vals["url"] = u
            for key, lo, hi in (("system_id", 1, 254), ("component_id", 1, 255)):
                if key in m and (v := chk.number(m[key], f"mavlink.{key}", minimum=lo, maximum=hi)) is not None:
                    if v != int(v):
                        chk.error(f"mavlink.{key}", "must be a whole number")
                    vals[key] = int(v)
            if "estimate" in m and (e := chk.string(m["estimate"], "mavlink.estimate", choices=ESTIMATE_KINDS)):
                vals["estimate"] = e
            if "setpoint_rate_hz" in m and (v := chk.number(m["setpoint_rate_hz"], "mavlink.setpoint_rate_hz",
                                                            minimum=2.0, maximum=50.0)) is not None:
                vals["setpoint_rate_hz"] = v
            if "heartbeat_timeout_s" in m and (v := chk.number(m["heartbeat_timeout_s"], "mavlink.heartbeat_timeout_s",
                                                               minimum=0.5, maximum=30.0)) is not None:
                vals["heartbeat_timeout_s"] = v
            if "estimate_error_floor_m" in m and (v := chk.number(m["estimate_error_floor_m"],
                                                                  "mavlink.estimate_error_floor_m",
                                                                  minimum=0.0, maximum=100.0)) is not None:
                vals["estimate_error_floor_m"] = v
            if m.get("hold_error_floor_m") is not None and (v := chk.number(m["hold_error_floor_m"],
                                                                            "mavlink.hold_error_floor_m",
                                                                            minimum=0.0, maximum=100.0)) is not None:
                vals["hold_error_floor_m"] = v
            for key, hi in (("tilt_error_deg", 10.0), ("tilt_error_correlation_s", 600.0),
                            ("reanchor_jump_m", 100.0)):
                if key in m and (v := chk.number(m[key], f"mavlink.{key}", minimum=0.0, maximum=hi)) is not None:
                    vals[key] = v
            if "yaw_source" in m and (y := chk.string(m["yaw_source"], "mavlink.yaw_source",
                                                      choices=YAW_SOURCE_CHOICES)):
                vals["yaw_source"] = y
            if "signing" in m:
                sg = chk.mapping(m["signing"], "mavlink.signing", set(), {"key_file", "require"})
                if sg is not None:
                    key = path_of(sg.get("key_file"), "mavlink.signing.key_file")
                    req = chk.boolean(sg["require"], "mavlink.signing.require") if "require" in sg else False
                    if req and key is None:
                        chk.error("mavlink.signing.require", "needs mavlink.signing.key_file")
                    vals["signing"] = SigningConfig(key, bool(req))
            mav = MavlinkConfig(**vals)

    cam = CameraConfig()
    if "camera" in top:
        c = chk.mapping(top["camera"], "camera", set(), {"source", "device", "folder", "fps", "calibration",
                                                         "sim_seed", "latency_ms", "estimate_latency",
                                                         "rolling_shutter_ms"})
        if c is not None:
            vals = {}
            if "source" in c and (s := chk.string(c["source"], "camera.source", choices=CAMERA_SOURCES)):
                vals["source"] = s
            if "device" in c:
                dev = c["device"]
                if isinstance(dev, int) and not isinstance(dev, bool):
                    dev = str(dev)
                if (d := chk.string(dev, "camera.device")) is not None:
                    vals["device"] = d
            if "folder" in c:
                vals["folder"] = path_of(c["folder"], "camera.folder")
            if "fps" in c and (v := chk.number(c["fps"], "camera.fps", minimum=0.5, maximum=240.0)) is not None:
                vals["fps"] = v
            if "calibration" in c:
                vals["calibration"] = path_of(c["calibration"], "camera.calibration")
            if "sim_seed" in c and (v := chk.number(c["sim_seed"], "camera.sim_seed", minimum=0)) is not None:
                vals["sim_seed"] = int(v)
            if "latency_ms" in c and (v := chk.number(c["latency_ms"], "camera.latency_ms", minimum=-40.0,
                                                      maximum=250.0)) is not None:
                vals["latency_ms"] = float(v)
            if "estimate_latency" in c and (b := chk.boolean(c["estimate_latency"],
                                                             "camera.estimate_latency")) is not None:
                vals["estimate_latency"] = b
            if "rolling_shutter_ms" in c and (v := chk.number(c["rolling_shutter_ms"], "camera.rolling_shutter_ms",
                                                              minimum=0.0, maximum=100.0)) is not None:
                vals["rolling_shutter_ms"] = float(v)
            cam = CameraConfig(**vals)
            if cam.source == "folder" and cam.folder is None:
                chk.error("camera.folder", "is required with camera.source: folder")

    flight = FlightConfig()
    legacy_safety: dict[str, tuple[Any, str]] = {}
    if "flight" in top:
        f = chk.mapping(top["flight"], "flight", set(), {"auto_takeoff", "takeoff_alt_m", "on_complete", "hold",
                                                         "camera_fail_action", "camera_fail_timeout_s"})
        if f is not None:
            vals = {}
            if "auto_takeoff" in f and (b := chk.boolean(f["auto_takeoff"], "flight.auto_takeoff")) is not None:
                vals["auto_takeoff"] = b
            if f.get("takeoff_alt_m") is not None and (v := chk.number(f["takeoff_alt_m"], "flight.takeoff_alt_m",
                                                                       positive=True)) is not None:
                vals["takeoff_alt_m"] = v
            if f.get("on_complete") is not None and (o := chk.string(f["on_complete"], "flight.on_complete",
                                                                     choices=("hover", "land"))):
                vals["on_complete"] = o
            if "hold" in f and (h := chk.string(f["hold"], "flight.hold", choices=("position", "velocity"))):
                vals["hold"] = h
            # Older configs had the camera failure keys here; they now live in safety (which wins).
            for key in ("camera_fail_action", "camera_fail_timeout_s"):
                if key in f:
                    legacy_safety[key] = (f[key], f"flight.{key}")
            flight = FlightConfig(**vals)

    safety = _parse_safety(chk, top.get("safety") if "safety" in top else None, legacy_safety)

    logging_cfg = LoggingConfig()
    if "logging" in top:
        lg = chk.mapping(top["logging"], "logging", set(), {"dir", "level"})
        if lg is not None:
            level = chk.string(lg["level"], "logging.level", choices=("debug", "info", "warning", "error")) \
                if "level" in lg else "info"
            logging_cfg = LoggingConfig(path_of(lg.get("dir"), "logging.dir"), level or "info")

    mission = path_of(top.get("mission"), "mission") if "mission" in top else None
    state_dir = path_of(top.get("state_dir"), "state_dir") if "state_dir" in top else None
    control = ControlConfig()
    if "control" in top and top["control"] is not None:
        ct = chk.mapping(top["control"], "control", set(), {"socket", "group"})
        if ct is not None:
            group = ct.get("group")
            if isinstance(group, int) and not isinstance(group, bool):
                group = str(group)  # a gid
            control = ControlConfig(path_of(ct.get("socket"), "control.socket"),
                                    chk.string(group, "control.group") if group is not None else None)
    if chk.errors:
        raise ValidationError(str(source), chk.errors)
    return DaemonConfig(mavlink=mav, camera=cam, mission=mission, flight=flight, safety=safety,
                        logging=logging_cfg, state_dir=state_dir, control=control, source=source)


def _parse_safety(chk: Checker, data: Any, legacy: dict[str, tuple[Any, str]]) -> SafetyConfig:
    """The ``safety`` section; ``legacy`` holds ``flight.camera_fail_*`` values of older configs."""
    items: dict[str, tuple[Any, str]] = dict(legacy)
    if data is not None:
        s = chk.mapping(data, "safety", set(), set(SAFETY_KEYS))
        if s is None:
            return SafetyConfig()
        items.update({k: (v, f"safety.{k}") for k, v in s.items() if k in SAFETY_KEYS})  # others: flagged
    vals: dict[str, Any] = {}
    numbers = {  # key: (minimum, maximum, whole)
        "camera_timeout_s": (0.05, 10.0, False), "camera_fail_timeout_s": (0.5, 120.0, False),
        "camera_recover_frames": (1, 100, True), "frozen_frames": (1, 100, True),
        "frozen_mad_dn": (0.0, 50.0, False), "black_level_dn": (0, 254, True), "saturated_level_dn": (1, 255, True),
    }
    for key, (value, path) in items.items():
        if key == "resume_on_guided":
            if (b := chk.boolean(value, path)) is not None:
                vals[key] = b
        elif key == "camera_fail_action":
            if (a := chk.string(value, path, choices=FAIL_ACTIONS)) is not None:
                vals[key] = a
        else:
            lo, hi, whole = numbers[key]
            if (v := chk.number(value, path, minimum=lo, maximum=hi)) is not None:
                if whole and v != int(v):
                    chk.error(path, "must be a whole number")
                vals[key] = int(v) if whole else v
    cfg = SafetyConfig(**vals)
    if cfg.black_level_dn >= cfg.saturated_level_dn:
        chk.error("safety.black_level_dn", "must be below safety.saturated_level_dn")
    return cfg


def _check_url(chk: Checker, url: str, path: str) -> None:
    if url.startswith("serial:"):
        parts = url.split(":")
        if len(parts) != 3 or not parts[1] or not parts[2].isdigit():
            chk.error(path, f"serial URL must be serial:DEVICE:BAUD (e.g. serial:/dev/serial0:921600), got {url!r}")
        return
    from streetnavd.errors import InputError
    from streetnavd.mavlink.connection import parse_link_url

    try:
        parse_link_url(url)
    except InputError as exc:
        # A host name that only resolves where the daemon runs (a compose service, an mDNS
        # name) is not an error in the file; the link says so at start-up if it still fails.
        if "cannot resolve host" not in str(exc):
            chk.error(path, str(exc))
