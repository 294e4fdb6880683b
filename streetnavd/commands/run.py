"""``streetnavd run --config FILE``: the daemon (camera + navigator + MAVLink) until SIGTERM/SIGINT.

Around the core (:mod:`streetnavd.onboard.daemon`) it sets up what operations need (:class:`DaemonServices`):

- a folder per run in ``logging.dir`` (:mod:`streetnavd.logs.logdir`): the ``.tlog`` of both directions
  (:mod:`streetnavd.logs.tlog`, hooked on the link's ``tap``), the per-frame ``track.csv`` + diagnostics,
  both size-rotated, and ``flight.json``; older runs are pruned;
- systemd notifications (:mod:`streetnavd.onboard.sdnotify`) from the main loop's ``on_tick``: ``READY=1``
  once the autopilot's heartbeat is in and the camera delivered a frame (the simulated camera:
  once it has truth to render from; on the ground it renders nothing), ``WATCHDOG=1``,
  ``STATUS=`` with phase, mode, waypoint, navigator mode and fix state; ``STOPPING=1`` at the end;
- a health file for containers (``STREETNAVD_HEALTH_FILE``), written from the same loop;
- the control socket (:mod:`streetnavd.onboard.control`, docs/control.md): ``status``, ``mission.show``,
  ``mission.upload`` served from the same event loop; an accepted mission replaces the core's
  mission and navigator here (:func:`_prepare`), between two ticks.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from typing import Any

NAME = "run"
HELP = "run the navigation daemon (camera + navigator + MAVLink) until SIGTERM/SIGINT"

#: Environment variable naming the health file (the Dockerfile sets it; systemd has its watchdog).
HEALTH_FILE_ENV = "STREETNAVD_HEALTH_FILE"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, required=True, help="daemon configuration (YAML)")
    parser.add_argument("--mavlink", default=None, metavar="URL", help="override mavlink.url")
    parser.add_argument("--mission", type=Path, default=None, help="override the mission file")


class WatchedSource:
    """A frame source that remembers whether it delivered a frame (for READY=1)."""

    def __init__(self, source: Any):
        self.source = source
        self.frames = 0

    def latest(self):
        frame = self.source.latest()
        if frame is not None:
            self.frames += 1
        return frame

    @property
    def ready(self) -> bool:
        # The simulated camera renders nothing on the ground; truth to render from is "up".
        return self.frames > 0 or getattr(self.source, "truth_messages", 0) > 0

    @property
    def alive(self) -> bool:
        return getattr(self.source, "alive", True)

    def close(self) -> None:
        self.source.close()


class DaemonServices:
    """Logs folder, tlog, rotated flight log, systemd notifications and health file of one run."""

    def __init__(self, link: Any, source: Any, mission: Any, logs_dir: Path | None = None, notifier: Any = None,
                 health_file: Path | None = None, tlog_max_bytes: int | None = None,
                 csv_max_bytes: int | None = None):
        from streetnavd.logs.logdir import RotatingFlightLog, new_flight_dir, write_flight_info
        from streetnavd.logs.tlog import TlogWriter
        from streetnavd.onboard.sdnotify import Notifier, ServiceNotifier

        self.link = link
        self.source = source if isinstance(source, WatchedSource) else WatchedSource(source)
        self.notifier = notifier if notifier is not None else Notifier()
        self.flight_dir: Path | None = None
        self.tlog = None
        self.flight_log = None
        if logs_dir is not None:
            self.flight_dir = new_flight_dir(logs_dir)
            write_flight_info(self.flight_dir, mission, {"mavlink_url": link.url})
            self.tlog = TlogWriter(self.flight_dir / "mavlink.tlog",
                                   **({} if tlog_max_bytes is None else {"max_bytes": tlog_max_bytes}))
            link.tap = self.tlog
            self.flight_log = RotatingFlightLog(self.flight_dir / "track.csv",
                                                **({} if csv_max_bytes is None else {"max_bytes": csv_max_bytes}))
        self.service = ServiceNotifier(self.notifier, self.waiting, self.status, health_file=health_file)

    def waiting(self, core: Any, now_s: float) -> str | None:
        """What the daemon still waits for before it is ready, or ``None``."""
        if not core.link.connected(now_s, core.s.heartbeat_timeout_s):
            return f"waiting for the autopilot heartbeat on {core.link.url}"
        if not self.source.ready:
            return "waiting for the first camera frame"
        return None

    def status(self, core: Any, now_s: float) -> str:
        link = "up" if core.link.connected(now_s, core.s.heartbeat_timeout_s) else "LOST"
        return f"{core.status()}; link {link}; frames {core.counters.frames}"

    def on_tick(self, core: Any, now_s: float) -> None:
        self.service.on_tick(core, now_s)

    def close(self) -> None:
        self.service.stopping()
        if self.tlog is not None:
            self.link.tap = None
            self.tlog.close()
        if self.flight_log is not None:
            self.flight_log.close()
        self.notifier.close()


def run(args: argparse.Namespace) -> int:
    from streetnavd.errors import InputError
    from streetnavd.onboard.sdnotify import Notifier

    notifier = Notifier()
    health = os.environ.get(HEALTH_FILE_ENV)
    health_file = Path(health) if health else None
    if health_file is not None:  # before the slow start-up: a daemon wedged there goes stale
        try:
            health_file.write_text("starting\n")
        except OSError:
            health_file = None
    notifier.status("starting: loading configuration, mission and camera")
    try:
        return _run(args, notifier, health_file)
    except InputError as exc:
        notifier.status(f"failed: {exc}".splitlines()[0])
        raise
    finally:
        notifier.close()


def wait_for_serial_device(url: str, notifier, log, poll_s: float = 0.5, settle_s: float = 1.0,
                           exists=os.path.exists, sleep=time.sleep) -> None:
    """A ``serial:`` link whose device is not there yet (an autopilot on USB, powered later):
    wait for it rather than exit (systemd would give up after StartLimitBurst restarts). READY=1
    goes out first, so the boot does not wait with us; the watchdog is fed meanwhile."""
    if not url.startswith("serial:"):
        return
    device = url.split(":")[1]
    if exists(device):
        return
    log.warning("serial_device_missing", device=device,
                hint="waiting for it (an autopilot on USB that is off or not plugged in?)")
    notifier.ready(f"running, waiting for the serial device {device}")
    while not exists(device):
        notifier.watchdog()
        sleep(poll_s)
    sleep(settle_s)  # udev sets the node's group and mode just after it appears
    log.info("serial_device_present", device=device)


def _run(args: argparse.Namespace, notifier, health_file: Path | None) -> int:
    import asyncio
    from dataclasses import replace

    import cv2

    from streetnavd.config import load_config
    from streetnavd.core.navigator import Navigator
    from streetnavd.errors import InputError
    from streetnavd.log import configure_logging, get_logger
    from streetnavd.mission import load_mission
    from streetnavd.onboard.daemon import CoreSettings, DaemonCore, run_daemon, safety_settings
    from streetnavd.onboard.tilt_coupling import TiltCouplingConfig
    from streetnavd.onboard.vehicle_link import VehicleLink

    cfg = load_config(args.config)
    if args.mavlink:
        cfg = replace(cfg, mavlink=replace(cfg.mavlink, url=args.mavlink))
    configure_logging(cfg.logging.level)
    log = get_logger("streetnavd.run")
    cv2.setNumThreads(1)
    mission_path = args.mission or cfg.mission or (cfg.state_dir / "mission.yaml" if cfg.state_dir else None)
    if mission_path is None:
        raise InputError("no mission: give --mission, set mission: in the config, or upload one")
    mission = load_mission(mission_path)
    camera = camera_model_of(cfg)
    key = signing_key_of(cfg)
    wait_for_serial_device(cfg.mavlink.url, notifier, log)
    link = VehicleLink(cfg.mavlink.url, cfg.mavlink.system_id, cfg.mavlink.component_id, cfg.mavlink.estimate,
                       signing_key=key, require_signing=cfg.mavlink.signing.require,
                       estimate_error_floor_m=cfg.mavlink.estimate_error_floor_m)
    services = None
    source = None
    try:
        source = _make_source(cfg, camera, mission, link)
        try:
            services = DaemonServices(link, source, mission, cfg.logging.dir, notifier, health_file)
        except OSError as exc:
            raise InputError(f"logging.dir {cfg.logging.dir}: cannot write logs: {exc}") from exc
        settings = CoreSettings(setpoint_rate_hz=cfg.mavlink.setpoint_rate_hz,
                                heartbeat_timeout_s=cfg.mavlink.heartbeat_timeout_s,
                                yaw_source=cfg.mavlink.yaw_source,
                                auto_takeoff=cfg.flight.auto_takeoff,
                                takeoff_alt_m=cfg.flight.takeoff_alt_m or mission.altitude_m,
                                on_complete=cfg.flight.on_complete or mission.guidance.on_complete,
                                camera_latency_s=cfg.camera.latency_ms / 1000.0,
                                estimate_camera_latency=cfg.camera.estimate_latency,
                                hold_error_floor_m=cfg.mavlink.hold_error_floor_m,
                                tilt_coupling=TiltCouplingConfig(cfg.mavlink.tilt_error_deg,
                                                                 cfg.mavlink.tilt_error_correlation_s),
                                **safety_settings(cfg.safety))
        core = DaemonCore(mission, Navigator(mission, camera, nav_config_of(cfg)), link, settings,
                          services.flight_log)
        log.info("daemon_start", mavlink=cfg.mavlink.url, mission=str(mission_path),
                 waypoints=len(mission.waypoints), camera=cfg.camera.source, auto_takeoff=settings.auto_takeoff,
                 logs=str(services.flight_dir) if services.flight_dir else None,
                 systemd=notifier.enabled, watchdog_s=notifier.watchdog_s)
        control = _control_plane(cfg, core, camera, args.mission or cfg.mission)
        asyncio.run(_serve(run_daemon(core, services.source, on_tick=_ticks(services, control)), control))
    finally:
        if services is not None:
            services.close()
        if source is not None:
            source.close()
        link.close()
    return 0


def _control_plane(cfg, core, camera, started_with: Path | None):
    """The control socket's server and service, or ``None`` when there is nowhere to put the socket."""
    from streetnavd.log import get_logger
    from streetnavd.onboard.control.paths import daemon_socket_path
    from streetnavd.onboard.control.server import ControlServer
    from streetnavd.onboard.control.service import ControlService
    from streetnavd.onboard.control.store import MissionStore

    path = daemon_socket_path(cfg.control.socket, cfg.state_dir)
    if path is None:
        get_logger("streetnavd.run").warning("control_socket_off", reason="no control.socket and no state_dir")
        return None
    store = MissionStore(cfg.state_dir) if cfg.state_dir is not None else None
    service = ControlService(core, store, lambda mission: _prepare(core, cfg, camera, mission),
                             loads_at_start=started_with)
    service.server = ControlServer(path, service.handle, group=cfg.control.group)
    return service


def _prepare(core, cfg, camera, mission):
    """Build a navigator for ``mission`` (in a worker thread) and return what switches the core to it.

    The switch (on the loop, between two ticks) replaces the core's mission and navigator and the
    settings this command derived from the mission (take-off height, what to do at the end).
    """
    from dataclasses import replace

    from streetnavd.core.navigator import Navigator

    navigator = Navigator(mission, camera, nav_config_of(cfg))

    def switch() -> None:
        moved = (mission.start_north_m, mission.start_east_m) != (core.mission.start_north_m,
                                                                 core.mission.start_east_m)
        core.s = replace(core.s, takeoff_alt_m=cfg.flight.takeoff_alt_m or mission.altitude_m,
                         on_complete=cfg.flight.on_complete or mission.guidance.on_complete)
        core.mission = mission
        core.navigator = navigator
        if moved:  # the static estimate (the start point) jumps with it
            core.position_restarted("mission_switched")

    return switch


def _ticks(services, control):
    if control is None:
        return services.on_tick

    def on_tick(core, now_s: float) -> None:
        services.on_tick(core, now_s)
        control.on_tick(now_s)

    return on_tick


async def _serve(daemon, control) -> None:
    """Start the control socket on the daemon's loop, run the daemon, close the socket."""
    if control is None:
        await daemon
        return
    try:
        await control.server.start()
    except BaseException:
        daemon.close()  # never awaited: say so to Python instead of a warning
        raise
    try:
        await daemon
    finally:
        await control.server.close()


def nav_config_of(cfg):
    """The navigator's settings the daemon config chooses (``flight.hold``, ``mavlink.reanchor_jump_m``)."""
    from streetnavd.core.estimator import EstimatorConfig
    from streetnavd.core.navigator import NavConfig

    return NavConfig(hold_by_position=cfg.flight.hold == "position",
                     estimator=EstimatorConfig(reanchor_jump_m=cfg.mavlink.reanchor_jump_m))


def camera_model_of(cfg):
    """The calibrated camera model the config names (the default one for the simulated camera),
    with its rolling shutter (``camera.rolling_shutter_ms``)."""
    from dataclasses import replace

    from streetnavd.core.geometry import CameraModel
    from streetnavd.errors import InputError
    from streetnavd.logs.recording import read_camera_yaml

    readout_s = cfg.camera.rolling_shutter_ms / 1000.0
    if cfg.camera.calibration is not None:
        return replace(read_camera_yaml(cfg.camera.calibration), readout_s=readout_s)
    if cfg.camera.source == "sim":
        return replace(CameraModel.default(), readout_s=readout_s)
    raise InputError(f"{cfg.source}: camera.calibration is required for camera.source {cfg.camera.source}")


def signing_key_of(cfg) -> bytes | None:
    if cfg.mavlink.signing.key_file is None:
        return None
    from streetnavd.mavlink.signing import load_signing_key

    return load_signing_key(cfg.mavlink.signing.key_file)


def _make_source(cfg, camera, mission, link):
    from streetnavd.errors import InputError
    from streetnavd.onboard.camera.sources import FolderSource, OpenCvSource, SimStateCameraSource

    c = cfg.camera
    if c.source == "opencv":
        return OpenCvSource(c.device, width=camera.width_px, height=camera.height_px, fps=c.fps)
    if c.source == "folder":
        return FolderSource(c.folder, fps=c.fps)
    if mission.origin is None:
        raise InputError("camera.source sim needs a mission origin (lat/lon) to place SIM_STATE truth")
    from streetnavd.sim.city import WorldConfig, load_or_generate
    from streetnavd.sim.render import Renderer

    world = load_or_generate(WorldConfig(seed=c.sim_seed))
    src = SimStateCameraSource(Renderer(world, camera, seed=c.sim_seed + 101), mission.origin, fps=c.fps)
    link.listeners.append(src.on_message)
    # The camera stand-in asks for the truth stream it renders from: SIM_STATE (the fake autopilot,
    # newer ArduPilot) and SIMSTATE (ArduPilot SITL), with GLOBAL_POSITION_INT for SIMSTATE's height.
    link.extra_streams_hz["SIM_STATE"] = 50.0
    link.extra_streams_hz["SIMSTATE"] = 50.0
    return src
