"""The daemon's logs directory: one folder per run, size-rotated files, old runs pruned.

```
LOGS/flight-YYYYmmdd-HHMMSS/        one per `streetnavd run` (a -N suffix if two start in a second)
    flight.json                     mission name, origin, start, waypoints; the run's clocks
    mavlink.tlog  mavlink-001.tlog  both directions, signatures stripped (streetnavd.logs.tlog)
    track.csv     track-001.csv     FORMATS.md section 4; every segment starts with the header
    track.diagnostics.csv  track-001.diagnostics.csv
```

``flight.json`` holds ``clock.unix_s`` and ``clock.monotonic_s`` read at the same moment: the
CSV's ``t_s`` is the daemon's monotonic clock, the tlog's timestamps are UNIX time, and
``streetnavd plot`` needs both on one axis.

Retention: when a run starts, older ``flight-*`` folders (only folders of exactly that name
pattern, nothing else in LOGS) are deleted oldest first while there are more than
``keep_flights`` or they take more than ``max_total_bytes`` together.
"""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
import time
from pathlib import Path
from typing import Any

from streetnavd.log import get_logger
from streetnavd.logs.flightlog import DIAG_HEADER, TRACK_HEADER, FlightLog

log = get_logger("streetnavd.logs.logdir")

FLIGHT_DIR_RE = re.compile(r"^flight-\d{8}-\d{6}(-\d+)?$")
KEEP_FLIGHTS = 50
MAX_TOTAL_BYTES = 2 * 1024**3
CSV_MAX_BYTES = 32 * 1024**2


def _dir_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def flight_dirs(logs_dir: Path) -> list[Path]:
    """The ``flight-*`` folders of ``logs_dir``, oldest first (their names sort by start time)."""
    logs_dir = Path(logs_dir)
    if not logs_dir.is_dir():
        return []
    return sorted(p for p in logs_dir.iterdir() if p.is_dir() and FLIGHT_DIR_RE.match(p.name))


def prune(logs_dir: Path, keep: Path | None = None, keep_flights: int = KEEP_FLIGHTS,
          max_total_bytes: int = MAX_TOTAL_BYTES) -> list[Path]:
    """Delete the oldest flight folders beyond the limits (never ``keep``); returns what went."""
    dirs = [d for d in flight_dirs(logs_dir) if keep is None or d.resolve() != Path(keep).resolve()]
    sizes = {d: _dir_bytes(d) for d in dirs}
    total = sum(sizes.values()) + (_dir_bytes(Path(keep)) if keep is not None and Path(keep).is_dir() else 0)
    budget_count = keep_flights - (1 if keep is not None else 0)
    removed = []
    for d in dirs:
        if len(dirs) - len(removed) <= max(0, budget_count) and total <= max_total_bytes:
            break
        shutil.rmtree(d, ignore_errors=True)
        total -= sizes[d]
        removed.append(d)
    if removed:
        log.info("logs_pruned", removed=[d.name for d in removed], kept_bytes=total)
    return removed


def new_flight_dir(logs_dir: Path, now_unix_s: float | None = None, keep_flights: int = KEEP_FLIGHTS,
                   max_total_bytes: int = MAX_TOTAL_BYTES) -> Path:
    """Create ``logs_dir/flight-<UTC time>`` for this run and prune older ones."""
    logs_dir = Path(logs_dir)
    logs_dir.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime(time.time() if now_unix_s is None else now_unix_s))
    path = logs_dir / f"flight-{stamp}"
    n = 1
    while True:
        try:
            path.mkdir()
            break
        except FileExistsError:
            path = logs_dir / f"flight-{stamp}-{n}"
            n += 1
    prune(logs_dir, keep=path, keep_flights=keep_flights, max_total_bytes=max_total_bytes)
    return path


def write_flight_info(flight_dir: Path, mission: Any, extra: dict | None = None) -> Path:
    """``flight.json``: what ``streetnavd plot`` needs besides the CSV and the tlog."""
    origin = mission.origin
    info = {
        "mission": mission.name,
        "mission_file": str(mission.source) if getattr(mission, "source", None) else None,
        "origin": None if origin is None else {"lat_deg": origin.lat_deg, "lon_deg": origin.lon_deg,
                                               "alt_m": origin.alt_m},
        "altitude_m": mission.altitude_m,
        "start": {"north_m": mission.start_north_m, "east_m": mission.start_east_m,
                  "yaw_rad": mission.start_yaw_rad},
        "waypoints": [{"name": w.name, "north_m": w.north_m, "east_m": w.east_m,
                       "landmark": w.landmark is not None} for w in mission.waypoints],
        "clock": {"unix_s": time.time(), "monotonic_s": time.monotonic()},
        **(extra or {}),
    }
    path = Path(flight_dir) / "flight.json"
    path.write_text(json.dumps(info, indent=1) + "\n")
    return path


def track_segment_path(first: Path, index: int) -> Path:
    """``track.csv``, ``track-001.csv``, ... (each with its ``.diagnostics.csv`` beside it)."""
    first = Path(first)
    return first if index == 0 else first.with_name(f"{first.stem}-{index:03d}{first.suffix}")


class RotatingFlightLog:
    """:class:`~streetnavd.logs.flightlog.FlightLog` in segments of at most about ``max_bytes`` each.

    Same ``write``/``close`` as FlightLog, so the daemon core takes it as its flight log. A write
    error (a full card) disables it, logged once, and the daemon flies on.
    """

    def __init__(self, track_path: Path, max_bytes: int = CSV_MAX_BYTES):
        self.first_path = Path(track_path)
        self.max_bytes = max_bytes
        self.segments: list[Path] = []
        self.rows = 0
        self.failed = False
        self._log: FlightLog | None = None
        self._open()

    def _open(self) -> None:
        path = track_segment_path(self.first_path, len(self.segments))
        self._log = FlightLog(path)
        self.segments.append(path)

    def _bytes(self) -> int:
        lg = self._log  # FlightLog flushes every row, so the sizes on disk are current
        return lg.track_path.stat().st_size + lg.diagnostics_path.stat().st_size

    def write(self, result, frame_ms: float | None = None, truth_ned=None) -> None:
        if self.failed or self._log is None:
            return
        try:
            if self.rows and self._bytes() > self.max_bytes:
                self._log.close()
                self._open()
                log.info("track_rotated", path=str(self.segments[-1]))
            self._log.write(result, frame_ms, truth_ned)
            self.rows += 1
        except OSError as exc:
            self.failed = True
            log.error("track_write_failed", path=str(self.segments[-1]), error=str(exc))

    def close(self) -> None:
        if self._log is not None:
            try:
                self._log.close()
            except OSError as exc:
                log.error("track_write_failed", path=str(self.segments[-1]), error=str(exc))
            self._log = None


def track_segments(flight_dir: Path) -> list[Path]:
    """The track CSV segments of a log folder in order (``track.csv`` first)."""
    flight_dir = Path(flight_dir)
    out = []
    first = flight_dir / "track.csv"
    if first.exists():
        out.append(first)
    out += sorted(p for p in flight_dir.glob("track-[0-9][0-9][0-9].csv"))
    return out


def _num(text: str) -> float:
    try:
        return float(text) if text != "" else math.nan
    except ValueError:
        return math.nan


def read_flight_rows(flight_dir: Path) -> list[dict[str, Any]]:
    """Track rows of every segment, each joined with its diagnostics row (same order, same t_s)."""
    rows: list[dict[str, Any]] = []
    for seg in track_segments(flight_dir):
        with seg.open(newline="") as fh:
            track = list(csv.DictReader(fh))
        diag_path = seg.with_name(seg.stem + ".diagnostics.csv")
        diag: list[dict[str, str]] = []
        if diag_path.exists():
            with diag_path.open(newline="") as fh:
                diag = list(csv.DictReader(fh))
        for i, tr in enumerate(track):
            row: dict[str, Any] = {k: (tr.get(k, "") if k == "mode" else _num(tr.get(k, ""))) for k in TRACK_HEADER}
            if i < len(diag) and diag[i].get("t_s") == tr.get("t_s"):
                for k in DIAG_HEADER[1:]:
                    if k in ("vo_reason", "fix_reason"):
                        row[k] = diag[i].get(k, "")
                    else:
                        row[k] = _num(diag[i].get(k, ""))
            rows.append(row)
    return rows


__all__ = ["RotatingFlightLog", "flight_dirs", "new_flight_dir", "prune", "read_flight_rows", "track_segments",
           "write_flight_info"]
