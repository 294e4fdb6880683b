"""Per-frame flight log: ``track.csv`` exactly as FORMATS.md section 4, plus ``diagnostics.csv``.

Rows are flushed every frame, so a crash or a SIGKILL loses at most the frame being written.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from streetnavd.core.navigator import NavResult

TRACK_HEADER = ["t_s", "north_m", "east_m", "down_m", "yaw_rad", "mode", "fix"]
DIAG_HEADER = [
    "t_s", "waypoint_index", "sigma_m", "reported_north_m", "reported_east_m", "vn_cmd_m_s", "ve_cmd_m_s",
    "vd_cmd_m_s", "yaw_cmd_rad", "vo_ok", "vo_reason", "vo_inliers", "fix_reason", "fix_score", "frame_ms",
    "truth_north_m", "truth_east_m", "truth_down_m", "error_m",
    # The accepted landmark fix of this frame (the measurement, before the filter weighs it).
    "fix_north_m", "fix_east_m",
    # Between landmarks: the mapped street whose kerbs measured the heading, or why none did.
    "street_heading",
]


def _f(v: float | None, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return f"{v:.{digits}f}"


class FlightLog:
    def __init__(self, track_path: Path, diagnostics_path: Path | None = None):
        self.track_path = Path(track_path)
        self.track_path.parent.mkdir(parents=True, exist_ok=True)
        self.diagnostics_path = (self.track_path.with_name(self.track_path.stem + ".diagnostics.csv")
                                 if diagnostics_path is None else Path(diagnostics_path))
        self._track = self.track_path.open("w", newline="")
        self._tw = csv.writer(self._track)
        self._tw.writerow(TRACK_HEADER)
        self._diag = self.diagnostics_path.open("w", newline="")
        self._dw = csv.writer(self._diag)
        self._dw.writerow(DIAG_HEADER)

    def write(self, r: NavResult, frame_ms: float | None = None, truth_ned: tuple[float, float, float] | None = None):
        self._tw.writerow([_f(r.t_s, 6), _f(r.north_m), _f(r.east_m), _f(r.down_m), _f(r.yaw_rad, 6), r.mode,
                           1 if r.fix_applied else 0])
        err = None
        if truth_ned is not None:
            err = math.hypot(r.north_m - truth_ned[0], r.east_m - truth_ned[1])
        sp = r.setpoint
        self._dw.writerow([
            _f(r.t_s, 6), r.waypoint_index, _f(float(np.sqrt(np.trace(r.cov_ne_m2) / 2))),
            _f(r.reported_north_m), _f(r.reported_east_m), _f(sp.vn_m_s, 3), _f(sp.ve_m_s, 3), _f(sp.vd_m_s, 3),
            _f(sp.yaw_rad, 5), int(r.vo_ok), r.vo_reason or "", r.diagnostics.get("vo_inliers", ""),
            r.fix_reason or "", _f(r.diagnostics.get("fix_score"), 3), _f(frame_ms, 3),
            *(("", "", "") if truth_ned is None else (_f(truth_ned[0]), _f(truth_ned[1]), _f(truth_ned[2]))),
            _f(err), _f(r.diagnostics.get("fix_north_m")), _f(r.diagnostics.get("fix_east_m")),
            r.diagnostics.get("street_heading") or "",
        ])
        self._track.flush()
        self._diag.flush()

    def close(self) -> None:
        self._track.close()
        self._diag.close()

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_track(path: Path) -> dict[str, np.ndarray]:
    """track.csv -> columns (mode as a string array)."""
    with Path(path).open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    out: dict[str, np.ndarray] = {}
    for key in TRACK_HEADER:
        vals = [row[key] for row in rows]
        out[key] = np.array(vals) if key == "mode" else np.array([float(v) for v in vals])
    return out
