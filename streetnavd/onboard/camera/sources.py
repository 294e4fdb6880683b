"""Frame sources behind one interface: OpenCV capture, an image folder, the simulated camera.

The navigator wants the newest frame, never a backlog: a capture thread keeps only the latest
frame in a one-slot buffer (older ones are dropped and counted), and ``latest()`` hands it over
once. Real cameras (V4L2 device index or path, GStreamer pipeline, RTSP URL, video file) go
through ``cv2.VideoCapture``; the simulated camera renders from the simulator's truth on demand.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from streetnavd.errors import InputError
from streetnavd.log import get_logger
from streetnavd.onboard.attitude_history import euler_rates

_log = get_logger("streetnavd.onboard.camera")

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")


@dataclass(frozen=True)
class Frame:
    image: np.ndarray  # grey uint8
    t_s: float  # capture time on the caller's clock
    index: int


def to_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return image
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


class LatestSlot:
    """One-slot, thread-safe hand-over: the newest frame wins, taking it empties the slot."""

    def __init__(self):
        self._lock = threading.Lock()
        self._frame: Frame | None = None
        self.dropped = 0

    def put(self, frame: Frame) -> None:
        with self._lock:
            if self._frame is not None:
                self.dropped += 1
            self._frame = frame

    def take(self) -> Frame | None:
        with self._lock:
            f, self._frame = self._frame, None
            return f


class OpenCvSource:
    """``cv2.VideoCapture`` read by a thread into a :class:`LatestSlot`.

    ``spec`` is a device index (``0``), a device path, a video file, an RTSP/HTTP URL, or a
    GStreamer pipeline (``... ! appsink``; opened with the GStreamer backend).
    """

    def __init__(self, spec: str | int, clock: Callable[[], float] = time.monotonic,
                 width: int | None = None, height: int | None = None, fps: float | None = None,
                 loop_file: bool = False):
        self.spec = spec
        self.clock = clock
        self.slot = LatestSlot()
        self.frames_read = 0
        self.errors = 0
        self._loop_file = loop_file
        self._stop = threading.Event()
        self._cap = self._open(spec, width, height, fps)
        self._file_fps = None
        if isinstance(spec, str) and Path(spec).is_file():
            f = self._cap.get(cv2.CAP_PROP_FPS)
            self._file_fps = f if f and f > 0 else 25.0
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()

    @staticmethod
    def _open(spec, width, height, fps) -> cv2.VideoCapture:
        if isinstance(spec, int) or (isinstance(spec, str) and spec.isdigit()):
            cap = cv2.VideoCapture(int(spec))
        elif isinstance(spec, str) and "!" in spec:
            cap = cv2.VideoCapture(spec, cv2.CAP_GSTREAMER)
        else:
            cap = cv2.VideoCapture(str(spec))
        if not cap.isOpened():
            raise InputError(f"camera {spec!r}: cannot open (check the device, URL or pipeline)")
        if width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        if fps:
            cap.set(cv2.CAP_PROP_FPS, fps)
        return cap

    def _run(self) -> None:
        index = 0
        period = 1.0 / self._file_fps if self._file_fps else 0.0
        next_t = time.monotonic()
        while not self._stop.is_set():
            ok, img = self._cap.read()
            if not ok or img is None:
                if self._file_fps and self._loop_file:
                    self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                    continue
                self.errors += 1
                if self._file_fps:  # end of a file: no more frames will come
                    break
                time.sleep(0.05)
                continue
            self.frames_read += 1
            self.slot.put(Frame(to_gray(img), self.clock(), index))
            index += 1
            if period:  # a file plays at its own rate, like a camera would deliver it
                next_t += period
                delay = next_t - time.monotonic()
                if delay > 0:
                    self._stop.wait(delay)

    def latest(self) -> Frame | None:
        return self.slot.take()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._cap.release()


class FolderSource:
    """Images of a folder in name order, one per ``latest()`` call (or paced at ``fps``)."""

    def __init__(self, folder: Path, clock: Callable[[], float] = time.monotonic, fps: float | None = None):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise InputError(f"image folder {self.folder}: not a directory")
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise InputError(f"image folder {self.folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
        self.clock = clock
        self.period_s = 1.0 / fps if fps else 0.0
        self._next = 0
        self._next_t = None
        self.errors = 0
        #: (file name, reason) of every image skipped as truncated or corrupt.
        self.skipped: list[tuple[str, str]] = []

    def latest(self) -> Frame | None:
        if self._next >= len(self.files):
            return None
        now = self.clock()
        if self.period_s:
            if self._next_t is None:
                self._next_t = now
            if now < self._next_t:
                return None
            self._next_t += self.period_s
        path = self.files[self._next]
        self._next += 1
        img, why = _read_image(path)
        if img is None:
            self.errors += 1  # a truncated or corrupt file is skipped, not fatal
            self.skipped.append((path.name, why))
            if self.errors <= 20:
                _log.warning("image_skipped", file=str(path), reason=why)
            return None
        return Frame(img, now, self._next - 1)

    @property
    def alive(self) -> bool:
        return self._next < len(self.files)

    def close(self) -> None:
        pass


def _read_image(path: Path) -> tuple[np.ndarray | None, str]:
    """Decode an image file to grey, or (None, why). A JPEG without its end marker is truncated
    (OpenCV would decode it with the missing part grey); unreadable files are corrupt."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        return None, f"cannot read: {exc.strerror or exc}"
    if path.suffix.lower() in (".jpg", ".jpeg") and not data.rstrip(b"\0").endswith(b"\xff\xd9"):
        return None, "truncated JPEG (no end-of-image marker)"
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        return None, f"cannot decode: {str(exc).strip().splitlines()[-1]}"
    if img is None or img.size == 0:
        return None, "cannot decode (truncated or corrupt)"
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(1.0, float(img.max())))
    return to_gray(img), ""


class _RenderedCamera:
    """What both simulated cameras share: rendering a frame from a true pose, numbering frames."""

    #: Below this height the down-looking camera shows the navigator nothing useful.
    MIN_ALT_M = 2.0

    def __init__(self, renderer):
        self.renderer = renderer
        self._index = 0
        self.errors = 0

    def _frame(self, pose, t_s: float, vel, **render_kw) -> Frame | None:
        """The frame of ``pose``, rendered now (None below :data:`MIN_ALT_M`)."""
        frame = self._frame_soon(pose, t_s, vel, **render_kw)
        return frame.frame() if isinstance(frame, _FrameSoon) else frame

    def _frame_soon(self, pose, t_s: float, vel, **render_kw) -> Frame | _FrameSoon | None:
        """:meth:`_frame`, or with a renderer that renders ahead (``submit``: streetnavd.sim.
        render_ahead) the frame being rendered, collected when it arrives."""
        if -pose.down_m < self.MIN_ALT_M:
            return None
        index = self._index
        self._index += 1
        submit = getattr(self.renderer, "submit", None)
        if submit is None:
            return Frame(self.renderer.render(pose, t_s=t_s, velocity_ned_m_s=vel, **render_kw), t_s, index)
        return _FrameSoon(submit(pose, t_s=t_s, velocity_ned_m_s=vel, **render_kw), t_s, index)

    @property
    def alive(self) -> bool:
        return True

    def close(self) -> None:
        close = getattr(self.renderer, "close", None)
        if close is not None:
            close()


@dataclass(frozen=True)
class _FrameSoon:
    """A frame whose image is still being rendered (``pending.result()`` gives it)."""

    pending: object
    t_s: float
    index: int

    def frame(self) -> Frame:
        return Frame(self.pending.result(), self.t_s, self.index)


class SimCameraSource(_RenderedCamera):
    """Renders a frame of the simulated city from the truth provider when one is due.

    ``truth`` returns (t_s, pose, velocity_ned) of the simulated vehicle; only the renderer sees
    it. Frames are exposed at ``fps`` on the simulation clock and, like a real capture
    pipeline's, reach the caller ``latency_s`` later (plus up to ``jitter_s``), stamped with
    their arrival time as :class:`OpenCvSource` stamps them. The exposure's time and true pose
    stay here (:meth:`exposure_of`, for the simulator's evaluation), not in the frame.

    ``rolling_shutter_s`` > 0: the rows are exposed one after another, row 0 first, over that
    long; the exposure's time (and its true pose) is the middle of the readout, the image's
    centre row, and the latency is counted from there (a frame arrives at least half a readout
    after it, when its last row is read). Each row is rendered from the truth at its own time,
    interpolated in the truth seen at every call (the simulator's 10 ms ticks), so a frame is
    rendered once its last row's time has passed. ``rotation_blur``: the attitude rates over
    the exposure go to the renderer (SensorEffects.rotation_blur), from the same history.

    A renderer with ``submit`` (streetnavd.sim.render_ahead) renders each frame from the moment
    it is due until it arrives, while the caller runs on: the same frames, on a second core.
    :meth:`close` closes the renderer.
    """

    #: Truth kept for the readout (s) beyond the rolling shutter's own span.
    HISTORY_MARGIN_S = 0.1

    def __init__(self, renderer, truth: Callable[[], tuple], fps: float = 20.0, latency_s: float = 0.0,
                 jitter_s: float = 0.0, seed: int = 0, rolling_shutter_s: float = 0.0):
        super().__init__(renderer)
        if rolling_shutter_s < 0.0:
            raise ValueError("rolling_shutter_s must be >= 0")
        self.truth = truth
        self.period_s = 1.0 / fps
        self.latency_s = latency_s
        self.jitter_s = jitter_s
        self.rolling_shutter_s = float(rolling_shutter_s)
        self._rng = np.random.default_rng([seed, 4242])
        self._next_t: float | None = None
        # (arrival, frame, exposure, pose)
        self._in_flight: deque[tuple[float, Frame | _FrameSoon, float, object]] = deque()
        self._last_exposure: tuple[int, float, object] | None = None  # (index, time, pose)
        effects = getattr(renderer, "effects", None)
        self._rotation_blur = bool(getattr(effects, "rotation_blur", False) and getattr(effects, "motion_blur", False))
        self._exposure_time_s = float(getattr(effects, "exposure_time_s", 0.0))
        self._history: deque[tuple[float, tuple[float, ...]]] = deque()  # (t, n, e, d, roll, pitch, yaw)
        self._pending: deque[tuple[float, object, object, float]] = deque()  # (exposure, pose, vel, delay)

    def latest(self) -> Frame | None:
        t_s, pose, vel = self.truth()
        if self.rolling_shutter_s > 0.0 or self._rotation_blur:
            self._remember(t_s, pose)
        self._expose(t_s, pose, vel)
        self._read_out(t_s)
        newest = None
        while self._in_flight and self._in_flight[0][0] <= t_s + 1e-9:
            newest = self._in_flight.popleft()  # the newest arrived frame wins, as in LatestSlot
        if newest is None:
            return None
        arrival, frame, t_exp, pose_exp = newest
        if isinstance(frame, _FrameSoon):
            frame = frame.frame()
        self._last_exposure = (frame.index, t_exp, pose_exp)
        return Frame(frame.image, arrival, frame.index)

    def exposure_of(self, frame: Frame) -> tuple[float, object] | None:
        """(time, true pose) of the exposure of the frame :meth:`latest` returned last."""
        last = self._last_exposure
        return (last[1], last[2]) if last is not None and last[0] == frame.index else None

    def _expose(self, t_s: float, pose, vel) -> None:
        if -pose.down_m < self.MIN_ALT_M:
            return
        if self.rolling_shutter_s > 0.0 and self._history[0][0] > t_s - 0.5 * self.rolling_shutter_s + 1e-9:
            return  # the first rows' truth is not known yet: the camera starts after half a readout
        if self._next_t is None:
            self._next_t = t_s
        if t_s + 1e-9 < self._next_t:
            return
        self._next_t += self.period_s
        if self._next_t < t_s:  # fell behind: skip, as a real camera would not queue
            self._next_t = t_s + self.period_s
        if self.rolling_shutter_s > 0.0:
            delay = self.latency_s + (self._rng.uniform(0.0, self.jitter_s) if self.jitter_s > 0 else 0.0)
            self._pending.append((t_s, pose, vel, delay))  # rendered when its last row is exposed
            return
        frame = self._frame_soon(pose, t_s, vel, **self._rates_kw(t_s))
        if frame is not None:
            delay = self.latency_s + (self._rng.uniform(0.0, self.jitter_s) if self.jitter_s > 0 else 0.0)
            self._in_flight.append((t_s + delay, frame, t_s, pose))

    def _read_out(self, t_s: float) -> None:
        """Render the rolling-shutter frames whose last row has been exposed by ``t_s``."""
        half = 0.5 * self.rolling_shutter_s
        while self._pending and self._pending[0][0] + half <= t_s + 1e-9:
            t_exp, pose, vel, delay = self._pending.popleft()
            frame = self._frame_soon(pose, t_exp, vel, row_poses=self.row_poses(t_exp), **self._rates_kw(t_exp))
            if frame is not None:
                self._in_flight.append((t_exp + max(delay, half), frame, t_exp, pose))

    def _remember(self, t_s: float, pose) -> None:
        if self._history and t_s <= self._history[-1][0] + 1e-12:
            return  # called twice in one tick
        self._history.append((t_s, (pose.north_m, pose.east_m, pose.down_m, pose.roll_rad, pose.pitch_rad,
                                    pose.yaw_rad)))
        keep_s = self.rolling_shutter_s + self._exposure_time_s + self.HISTORY_MARGIN_S
        while len(self._history) > 2 and self._history[1][0] < t_s - keep_s:
            self._history.popleft()

    def poses_at(self, times_s: np.ndarray) -> np.ndarray:
        """The truth (n, 6: north, east, down, roll, pitch, yaw) at ``times_s``, interpolated
        linearly in the remembered truth (held at its ends); yaw unwrapped across +-pi."""
        ts = np.array([h[0] for h in self._history])
        states = np.array([h[1] for h in self._history], np.float64)
        states[:, 5] = np.unwrap(states[:, 5])
        return np.stack([np.interp(times_s, ts, states[:, k]) for k in range(6)], axis=1)

    def row_times(self, t_exp: float) -> np.ndarray:
        """When each image row was exposed: row 0 first, the centre row at ``t_exp``."""
        h = self.renderer.camera.height_px
        return t_exp + (np.arange(h) - (h - 1) / 2.0) * (self.rolling_shutter_s / max(1, h - 1))

    def row_poses(self, t_exp: float) -> np.ndarray:
        """The true pose of every image row (H, 6) for the frame exposed (centre row) at ``t_exp``."""
        return self.poses_at(self.row_times(t_exp))

    def _rates_kw(self, t_exp: float) -> dict:
        """The attitude rates over the exposure for the rotation blur: the truth's change across
        it, or across the last tick when the exposure's end is not yet known (global shutter)."""
        if not self._rotation_blur or len(self._history) < 2:
            return {}
        half = 0.5 * self._exposure_time_s
        t_hi = min(t_exp + half, self._history[-1][0])
        t_lo = min(t_exp - half, t_hi - 0.01)
        a, b = self.poses_at(np.array([t_lo, t_hi]))
        rates = (b[3:6] - a[3:6]) / (t_hi - t_lo)
        return {"attitude_rates_rad_s": tuple(float(r) for r in rates)}


class SimStateCameraSource(_RenderedCamera):
    """The simulated camera for a daemon running as its own process (``camera.source: sim``).

    The simulator's truth arrives as SIM_STATE (fake autopilot) over MAVLink; only this camera
    stand-in reads it, to render what a real camera would see. The navigator never gets it.
    Frames are rendered at ``fps`` on the caller's clock from the newest truth, moved forward by
    its velocity to the frame time.

    ArduPilot SITL's truth is SIMSTATE (164): attitude and lat/lng, but no altitude or velocity.
    While no SIM_STATE has been seen, SIMSTATE is used with the height and velocity the autopilot
    reports in GLOBAL_POSITION_INT (relative_alt: height above home, which is the mission
    origin when the vehicle boots there). That height is the autopilot's barometric estimate, not
    truth; SITL's baro error is a few decimetres.

    SIM_STATE is older than its arrival (a median 15 ms on real SITL, up to 40): it is of the
    instant of the ATTITUDE sent in the same batch, whose ``time_boot_ms`` stamps it
    (streetnavd.onboard.camera.truth_delay), and the frame is rendered for its own instant from there.
    """

    def __init__(self, renderer, origin, clock: Callable[[], float] = time.monotonic, fps: float = 20.0):
        super().__init__(renderer)
        from streetnavd.onboard.camera.truth_delay import TruthClock

        self.truth_clock = TruthClock()
        self.origin = origin
        self.clock = clock
        self.period_s = 1.0 / fps
        self._truth = None  # (t_recv_s, Pose, vel)
        self._next_t: float | None = None
        self.truth_messages = 0
        self._sim_state_seen = False
        self._reported = None  # (height above home m, (vn, ve, vd) m/s) from GLOBAL_POSITION_INT

    def on_message(self, msg, now_s: float) -> None:
        kind = msg.get_type()
        if kind == "ATTITUDE":
            self.truth_clock.observe_attitude(now_s, msg.time_boot_ms / 1000.0)
            return
        if kind == "GLOBAL_POSITION_INT":
            self._reported = (msg.relative_alt / 1000.0, (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0))
            return
        if kind == "SIMSTATE":
            if self._sim_state_seen or self._reported is None:
                return
            height_m, vel = self._reported
            self._set_truth(now_s, msg.lat / 1e7, msg.lng / 1e7, -height_m, msg, vel)
            return
        if kind != "SIM_STATE":
            return
        self._sim_state_seen = True
        lat = msg.lat_int / 1e7 if getattr(msg, "lat_int", 0) else float(msg.lat)
        lon = msg.lon_int / 1e7 if getattr(msg, "lon_int", 0) else float(msg.lon)
        self._set_truth(now_s, lat, lon, -(float(msg.alt) - self.origin.alt_m), msg,
                        (float(msg.vn), float(msg.ve), float(msg.vd)))

    def _set_truth(self, now_s: float, lat_deg: float, lon_deg: float, down_m: float, att, vel) -> None:
        from streetnavd.core.geometry import Pose
        from streetnavd.mission import geodetic_to_ned

        values = (lat_deg, lon_deg, down_m, float(att.roll), float(att.pitch), float(att.yaw), *map(float, vel))
        if not all(math.isfinite(v) for v in values) or abs(lat_deg) > 90.0 or abs(lon_deg) > 180.0:
            self.errors += 1  # a corrupt truth message: keep the last good one
            return
        n, e = geodetic_to_ned(lat_deg, lon_deg, self.origin)
        pose = Pose(n, e, down_m, float(att.roll), float(att.pitch), float(att.yaw))
        rates = tuple(float(getattr(att, k, 0.0)) for k in ("xgyro", "ygyro", "zgyro"))
        if not all(math.isfinite(v) for v in rates):
            rates = (0.0, 0.0, 0.0)
        valid_s = self.truth_clock.valid_time(now_s)
        self._truth = (valid_s, pose, vel, euler_rates(pose.roll_rad, pose.pitch_rad, *rates))
        self.truth_messages += 1

    def latest(self) -> Frame | None:
        if self._truth is None:
            return None
        now = self.clock()
        if self._next_t is None:
            self._next_t = now
        if now + 1e-9 < self._next_t:
            return None
        self._next_t = max(self._next_t + self.period_s, now)
        from dataclasses import replace

        t_valid, pose, vel, rates = self._truth
        # Moved forward to the frame time, attitude too: under vibration the airframe turns tens
        # of degrees a second, and a truth message up to a period old would be a timing jitter
        # that no real camera has.
        dt = max(0.0, min(0.4, now - t_valid))
        pose = replace(pose, north_m=pose.north_m + vel[0] * dt, east_m=pose.east_m + vel[1] * dt,
                       down_m=pose.down_m + vel[2] * dt, roll_rad=pose.roll_rad + rates[0] * dt,
                       pitch_rad=pose.pitch_rad + rates[1] * dt, yaw_rad=pose.yaw_rad + rates[2] * dt)
        return self._frame(pose, now, vel)
