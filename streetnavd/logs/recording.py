"""Recorded flights (FORMATS.md section 3): one reader and one writer, shared by sim and replay.

A recording is a directory::

    frames.csv      t_s,file            one row per frame, files relative to the directory
    telemetry.csv   t_s,roll_rad,pitch_rad,yaw_rad,alt_m   AHRS attitude + baro altitude, any rate
    camera.yaml     width, height, fx, fy, cx, cy [, dist: [k1, k2, p1, p2, k3]] [, rolling_shutter_ms]
    rates.csv       t_s,p_rad_s,q_rad_s,r_rad_s   the body rates the navigator was given (optional;
                    with a rolling shutter and without it, the rates come from the telemetry's attitude)
    mission.yaml    the mission (templates beside it)
    truth.csv       t_s,north_m,east_m,down_m,roll_rad,pitch_rad,yaw_rad   (simulator recordings only)

Telemetry may instead come from a MAVLink log (``.tlog``): ATTITUDE for attitude and
GLOBAL_POSITION_INT.relative_alt (or ALTITUDE.altitude_relative) for altitude.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from streetnavd.core.geometry import CameraModel, Pose
from streetnavd.core.mission import Mission
from streetnavd.errors import InputError
from streetnavd.log import get_logger
from streetnavd.mission import write_mission, write_street_map
from streetnavd.schema import Checker, load_yaml_file

_log = get_logger("streetnavd.logs.recording")

#: Optional: the navigator's start (see RecordingWriter.set_start_variance).
NAVIGATOR_FILE = "navigator.json"
FRAMES_HEADER = ["t_s", "file"]
#: Optional: the gyros' body rates at the frame times, for a rolling shutter (camera.yaml's
#: rolling_shutter_ms): what the daemon gave the navigator, so that a replay reproduces it.
RATES_FILE = "rates.csv"
RATES_HEADER = ["t_s", "p_rad_s", "q_rad_s", "r_rad_s"]
#: Without rates.csv: the attitude's rates by central differences over this half-width (s).
RATE_HALF_WINDOW_S = 0.025
#: camera.yaml's rolling_shutter_ms: up to this (ms), as the daemon's camera.rolling_shutter_ms.
MAX_ROLLING_SHUTTER_MS = 100.0
TELEMETRY_HEADER = ["t_s", "roll_rad", "pitch_rad", "yaw_rad", "alt_m"]
TRUTH_HEADER = ["t_s", "north_m", "east_m", "down_m", "roll_rad", "pitch_rad", "yaw_rad"]


@dataclass(frozen=True)
class TelemetrySample:
    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    alt_m: float


@dataclass(frozen=True)
class RecordedFrame:
    index: int
    t_s: float
    path: Path
    telemetry: TelemetrySample  # interpolated to the frame time
    truth: Pose | None
    #: (width, height) that camera.yaml gives, checked against the image.
    size_wh: tuple[int, int] | None = None
    #: The body rates (p, q, r) at the frame time, for a rolling shutter (None: a global shutter).
    body_rates_rad_s: tuple[float, float, float] | None = None

    def image(self) -> np.ndarray:
        img = cv2.imread(str(self.path), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputError(f"{self.path}: not a readable image")
        if self.size_wh is not None and (img.shape[1], img.shape[0]) != tuple(self.size_wh):
            raise InputError(f"{self.path}: {img.shape[1]}x{img.shape[0]} px, but camera.yaml says "
                             f"{self.size_wh[0]}x{self.size_wh[1]}")
        return img


# ---------------------------------------------------------------------------------------------
# Writer


class RecordingWriter:
    """Writes a recording incrementally; rows are flushed as they come so a crash loses little."""

    def __init__(self, directory: Path, camera: CameraModel, mission: Mission | None = None,
                 with_truth: bool = True, image_ext: str = ".png"):
        self.dir = Path(directory)
        frames_dir = self.dir / "frames"
        frames_dir.mkdir(parents=True, exist_ok=True)
        # A recording written here before: its frame images would sit beside the new frames.csv
        # (a folder of 2231 images under a 280-row index). The new recording replaces it whole.
        stale = [f for f in frames_dir.iterdir() if f.is_file() and f.suffix.lower() in (".png", ".jpg", ".jpeg")]
        if stale:
            _log.warning("recording_replaced", dir=str(self.dir), old_frames=len(stale))
            for f in stale:
                f.unlink()
        self.image_ext = image_ext
        self._frames = (self.dir / "frames.csv").open("w", newline="")
        self._frames_w = csv.writer(self._frames)
        self._frames_w.writerow(FRAMES_HEADER)
        self._tel = (self.dir / "telemetry.csv").open("w", newline="")
        self._tel_w = csv.writer(self._tel)
        self._tel_w.writerow(TELEMETRY_HEADER)
        self._truth = None
        if with_truth:
            self._truth = (self.dir / "truth.csv").open("w", newline="")
            self._truth_w = csv.writer(self._truth)
            self._truth_w.writerow(TRUTH_HEADER)
        write_camera_yaml(self.dir / "camera.yaml", camera)
        if mission is not None:
            copy_mission(mission, self.dir)
        self.n_frames = 0
        self._rates = None  # rates.csv, opened with the first add_rates
        stale_rates = self.dir / RATES_FILE
        if stale_rates.exists():
            stale_rates.unlink()

    def add_frame(self, t_s: float, image: np.ndarray) -> Path:
        rel = Path("frames") / f"{self.n_frames:06d}{self.image_ext}"
        if not cv2.imwrite(str(self.dir / rel), image):
            raise OSError(f"cannot write {self.dir / rel}")
        self._frames_w.writerow([_fmt(t_s), rel.as_posix()])
        self.n_frames += 1
        return rel

    def add_telemetry(self, s: TelemetrySample) -> None:
        self._tel_w.writerow([_fmt(s.t_s), _fmt(s.roll_rad), _fmt(s.pitch_rad), _fmt(s.yaw_rad), _fmt(s.alt_m)])

    def add_rates(self, t_s: float, body_rates_rad_s: tuple[float, float, float]) -> None:
        """The body rates the navigator was given with the frame at ``t_s`` (a rolling shutter)."""
        if self._rates is None:
            self._rates = (self.dir / RATES_FILE).open("w", newline="")
            self._rates_w = csv.writer(self._rates)
            self._rates_w.writerow(RATES_HEADER)
        self._rates_w.writerow([_fmt(t_s), *(_fmt(w) for w in body_rates_rad_s)])

    def add_truth(self, t_s: float, pose: Pose) -> None:
        if self._truth is None:
            raise RuntimeError("recording was opened without truth")
        self._truth_w.writerow([_fmt(t_s), _fmt(pose.north_m), _fmt(pose.east_m), _fmt(pose.down_m),
                                _fmt(pose.roll_rad), _fmt(pose.pitch_rad), _fmt(pose.yaw_rad)])

    def set_start_variance(self, variance_m2: float) -> None:
        """The navigator's position variance when it started (m^2 per axis; ``navigator.json``)."""
        (self.dir / NAVIGATOR_FILE).write_text(json.dumps({"start_variance_m2": float(variance_m2)}) + "\n")

    def close(self) -> None:
        for fh in (self._frames, self._tel, self._truth, self._rates):
            if fh is not None:
                fh.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _fmt(v: float) -> str:
    return repr(float(v))


def write_camera_yaml(path: Path, camera: CameraModel) -> None:
    data = {"width": camera.width_px, "height": camera.height_px, "fx": camera.fx_px, "fy": camera.fy_px,
            "cx": camera.cx_px, "cy": camera.cy_px}
    if camera.has_distortion:
        data["dist"] = list(camera.dist)
    if camera.readout_s > 0.0:
        data["rolling_shutter_ms"] = camera.readout_s * 1e3
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def copy_mission(mission: Mission, directory: Path) -> Path:
    """Write the mission into ``directory`` with its templates (the take-off one too) beside it."""
    from dataclasses import replace

    lm_dir = directory / "landmarks"

    def copied(name: str, lm):
        lm_dir.mkdir(parents=True, exist_ok=True)
        dst = lm_dir / f"{name}{lm.template_path.suffix or '.png'}"
        if lm.template_path.is_file():
            if lm.template_path.resolve() != dst.resolve():
                shutil.copyfile(lm.template_path, dst)
        elif not cv2.imwrite(str(dst), lm.template):
            raise OSError(f"cannot write {dst}")
        return replace(lm, template_path=dst.resolve())

    wps = tuple(wp if wp.landmark is None else replace(wp, landmark=copied(wp.name, wp.landmark))
                for wp in mission.waypoints)
    start_lm = mission.start_landmark
    if start_lm is not None:
        # A waypoint may be called "start": keep the take-off template's file name apart.
        start_lm = copied("_start" if any(wp.name == "start" for wp in wps) else "start", start_lm)
    streets_path = None
    if mission.street_map is not None:
        # The street map beside the mission, so that a replay sees what the flight saw.
        streets_path = (directory / "streets.json").resolve()
        if mission.streets_path is None or mission.streets_path.resolve() != streets_path:
            write_street_map(streets_path, mission.street_map)
    out = directory / "mission.yaml"
    write_mission(out, replace(mission, waypoints=wps, start_landmark=start_lm, source=out,
                               streets_path=streets_path))
    return out


# ---------------------------------------------------------------------------------------------
# Reader


def read_camera_yaml(path: Path) -> CameraModel:
    data = load_yaml_file(path)
    chk = Checker(str(path))
    m = chk.mapping(data, "", {"width", "height", "fx", "fy", "cx", "cy"}, {"dist", "rolling_shutter_ms"})
    if m is None or chk.errors:
        raise InputError("; ".join(str(e) for e in chk.errors))
    vals = {k: chk.number(m[k], k, positive=k in ("width", "height", "fx", "fy")) for k in
            ("width", "height", "fx", "fy", "cx", "cy")}
    dist = (0.0, 0.0, 0.0, 0.0, 0.0)
    if "dist" in m:
        d = m["dist"]
        if not isinstance(d, list) or not 4 <= len(d) <= 5:
            chk.error("dist", "must be a list [k1, k2, p1, p2, k3]")
        else:
            nums = [chk.number(x, f"dist[{i}]") for i, x in enumerate(d)]
            if all(n is not None for n in nums):
                dist = tuple([*nums, 0.0][:5])  # type: ignore[assignment]
    readout_s = 0.0
    if "rolling_shutter_ms" in m:
        ms = chk.number(m["rolling_shutter_ms"], "rolling_shutter_ms")
        if ms is not None and not 0.0 <= ms <= MAX_ROLLING_SHUTTER_MS:
            chk.error("rolling_shutter_ms", f"must be within 0-{MAX_ROLLING_SHUTTER_MS:g} ms, got {ms}")
        elif ms is not None:
            readout_s = ms / 1e3
    if chk.errors:
        raise InputError("; ".join(str(e) for e in chk.errors))
    for k in ("width", "height"):
        if vals[k] != int(vals[k]):
            raise InputError(f"{path}: {k}: must be a whole number of pixels")
    return CameraModel(int(vals["width"]), int(vals["height"]), vals["fx"], vals["fy"], vals["cx"], vals["cy"],
                       dist, readout_s=readout_s)  # type: ignore[arg-type]


def _read_csv(path: Path, header: list[str]) -> np.ndarray:
    """Numeric CSV with an exact header; returns (N, len(header)) float64."""
    try:
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc}") from None
    if not rows or [h.strip() for h in rows[0]] != header:
        raise InputError(f"{path}: header must be {','.join(header)}")
    out = np.empty((len(rows) - 1, len(header)))
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise InputError(f"{path}:{i}: expected {len(header)} fields, got {len(row)}")
        try:
            out[i - 2] = [float(x) for x in row]
        except ValueError:
            raise InputError(f"{path}:{i}: not a number in {row}") from None
    if not np.isfinite(out).all():
        raise InputError(f"{path}: contains NaN or infinite values")
    return out


class Telemetry:
    """Attitude and altitude samples, interpolated to any time (yaw unwrapped before interpolation)."""

    def __init__(self, t_s: np.ndarray, roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray, alt: np.ndarray,
                 source: str = "telemetry"):
        order = np.argsort(t_s, kind="stable")
        self.t_s = np.asarray(t_s, dtype=np.float64)[order]
        if self.t_s.size == 0:
            raise InputError(f"{source}: no telemetry samples")
        if np.any(np.diff(self.t_s) <= 0):
            keep = np.concatenate([[True], np.diff(self.t_s) > 0])
            self.t_s = self.t_s[keep]
            order = order[keep]
        self.roll = np.asarray(roll, dtype=np.float64)[order]
        self.pitch = np.asarray(pitch, dtype=np.float64)[order]
        self.yaw_raw = np.asarray(yaw, dtype=np.float64)[order]
        self.yaw_unwrapped = np.unwrap(self.yaw_raw)
        self.alt = np.asarray(alt, dtype=np.float64)[order]

    @classmethod
    def from_csv(cls, path: Path) -> Telemetry:
        a = _read_csv(path, TELEMETRY_HEADER)
        return cls(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], source=str(path))

    @classmethod
    def from_tlog(cls, path: Path) -> Telemetry:
        """ATTITUDE and relative altitude from a MAVLink telemetry log, on the log's own timestamps."""
        from pymavlink import mavutil

        if not path.is_file():
            raise InputError(f"{path}: no such file")
        conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega", robust_parsing=True)
        att: list[tuple[float, float, float, float]] = []
        alt_gpi: list[tuple[float, float]] = []
        alt_alt: list[tuple[float, float]] = []
        try:
            while True:
                msg = conn.recv_match(type=["ATTITUDE", "GLOBAL_POSITION_INT", "ALTITUDE"], blocking=False)
                if msg is None:
                    break
                t = float(getattr(msg, "_timestamp", 0.0))
                kind = msg.get_type()
                if kind == "ATTITUDE":
                    att.append((t, msg.roll, msg.pitch, msg.yaw))
                elif kind == "GLOBAL_POSITION_INT":
                    alt_gpi.append((t, msg.relative_alt / 1000.0))
                else:
                    alt_alt.append((t, float(msg.altitude_relative)))
        finally:
            conn.close()
        alts = alt_gpi or alt_alt
        if not att or not alts:
            raise InputError(f"{path}: needs ATTITUDE and GLOBAL_POSITION_INT or ALTITUDE messages")
        a = np.array(att)
        h = np.array(alts)
        alt_at = np.interp(a[:, 0], h[:, 0], h[:, 1])
        return cls(a[:, 0], a[:, 1], a[:, 2], a[:, 3], alt_at, source=str(path))

    def ground_yaws_before(self, t_s: float, max_alt_m: float = 1.0) -> list[float]:
        """AHRS yaw of the samples before ``t_s`` taken on the ground (for the heading calibration)."""
        keep = (self.t_s < t_s) & (np.abs(self.alt) <= max_alt_m)
        return [float(y) for y in self.yaw_raw[keep]]

    def at(self, t_s: float) -> TelemetrySample:
        i = int(np.searchsorted(self.t_s, t_s))
        if i < self.t_s.size and self.t_s[i] == t_s:  # a sample at that very time: as recorded
            return TelemetrySample(t_s, float(self.roll[i]), float(self.pitch[i]), float(self.yaw_raw[i]),
                                   float(self.alt[i]))

        def f(v: np.ndarray) -> float:
            return float(np.interp(t_s, self.t_s, v))

        yaw = f(self.yaw_unwrapped)
        return TelemetrySample(t_s, f(self.roll), f(self.pitch), math.remainder(yaw, 2 * math.pi), f(self.alt))

    def body_rates_at(self, t_s: float, half_window_s: float = RATE_HALF_WINDOW_S) -> tuple[float, float, float]:
        """The body rates (p, q, r) at ``t_s`` from the attitude's central differences (the
        gyros' rates when a recording has none of its own)."""
        from streetnavd.core.geometry import body_rates_from_euler_rates

        t0, t1 = t_s - half_window_s, t_s + half_window_s
        d = [(float(np.interp(t1, self.t_s, v)) - float(np.interp(t0, self.t_s, v))) / (t1 - t0)
             for v in (self.roll, self.pitch, self.yaw_unwrapped)]
        return body_rates_from_euler_rates(float(np.interp(t_s, self.t_s, self.roll)),
                                           float(np.interp(t_s, self.t_s, self.pitch)), *d)


class Recording:
    """A recorded flight on disk; frames iterate in time order with telemetry at frame times."""

    def __init__(self, directory: Path, telemetry_path: Path | None = None, mission_path: Path | None = None):
        self.dir = Path(directory)
        if not self.dir.is_dir():
            raise InputError(f"{self.dir}: not a directory")
        frames = self.dir / "frames.csv"
        if not frames.is_file():
            raise InputError(f"{self.dir}: frames.csv missing (not a recorded flight?)")
        self._frame_rows = _read_frames_csv(frames)
        self.camera = read_camera_yaml(self.dir / "camera.yaml")
        if telemetry_path is not None:
            tp = Path(telemetry_path)
            self.telemetry = Telemetry.from_tlog(tp) if tp.suffix in (".tlog", ".bin_tlog") else Telemetry.from_csv(tp)
        else:
            self.telemetry = Telemetry.from_csv(self.dir / "telemetry.csv")
        self.mission_path = Path(mission_path) if mission_path is not None else self.dir / "mission.yaml"
        truth = self.dir / "truth.csv"
        self.truth = _read_csv(truth, TRUTH_HEADER) if truth.is_file() else None
        rates = self.dir / RATES_FILE
        self.rates = _read_csv(rates, RATES_HEADER) if rates.is_file() else None
        #: The navigator's position variance when it started (optional ``navigator.json``): what the
        #: climb's drift before it made of the start point (streetnavd.onboard.daemon DaemonCore).
        self.start_variance_m2: float | None = None
        nav_file = self.dir / NAVIGATOR_FILE
        if nav_file.is_file():
            try:
                v = float(json.loads(nav_file.read_text())["start_variance_m2"])
            except (ValueError, KeyError, TypeError) as exc:
                raise InputError(f"{nav_file}: expected {{\"start_variance_m2\": <m^2>}} ({exc})") from None
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{nav_file}: start_variance_m2 must be positive, got {v}")
            self.start_variance_m2 = v

    def __len__(self) -> int:
        return len(self._frame_rows)

    def mission(self) -> Mission:
        from streetnavd.mission import load_mission

        return load_mission(self.mission_path)

    def truth_at(self, t_s: float) -> Pose | None:
        if self.truth is None:
            return None
        tr = self.truth
        vals = [float(np.interp(t_s, tr[:, 0], tr[:, k])) for k in range(1, 6)]
        yaw = float(np.interp(t_s, tr[:, 0], np.unwrap(tr[:, 6])))
        return Pose(*vals, yaw_rad=math.remainder(yaw, 2 * math.pi))

    def body_rates_at(self, t_s: float) -> tuple[float, float, float] | None:
        """The body rates at ``t_s`` for a rolling shutter (camera.yaml's ``rolling_shutter_ms``):
        rates.csv's (as recorded at that time, else interpolated), else the telemetry's attitude
        rates; None for a global shutter."""
        if self.camera.readout_s <= 0.0:
            return None
        if self.rates is None:
            return self.telemetry.body_rates_at(t_s)
        r = self.rates
        i = int(np.searchsorted(r[:, 0], t_s))
        if i < len(r) and r[i, 0] == t_s:
            return float(r[i, 1]), float(r[i, 2]), float(r[i, 3])
        return tuple(float(np.interp(t_s, r[:, 0], r[:, k])) for k in (1, 2, 3))  # type: ignore[return-value]

    def frames(self, latency_s: float = 0.0) -> Iterator[RecordedFrame]:
        """The frames in time order; ``latency_s``: their times are that much after the exposure
        (telemetry, truth and the frame's time are then those of the exposure)."""
        for i, (t, rel) in enumerate(self._frame_rows):
            t_exp = t - latency_s
            yield RecordedFrame(i, t_exp, self.dir / rel, self.telemetry.at(t_exp), self.truth_at(t_exp),
                                (self.camera.width_px, self.camera.height_px), self.body_rates_at(t_exp))


def _read_frames_csv(path: Path) -> list[tuple[float, str]]:
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows or [h.strip() for h in rows[0]] != FRAMES_HEADER:
        raise InputError(f"{path}: header must be {','.join(FRAMES_HEADER)}")
    out = []
    last = -math.inf
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != 2:
            raise InputError(f"{path}:{i}: expected t_s,file")
        try:
            t = float(row[0])
        except ValueError:
            raise InputError(f"{path}:{i}: t_s is not a number: {row[0]!r}") from None
        if not math.isfinite(t) or t <= last:
            raise InputError(f"{path}:{i}: t_s must increase (got {row[0]} after {last})")
        last = t
        out.append((t, row[1]))
    if not out:
        raise InputError(f"{path}: no frames")
    return out
