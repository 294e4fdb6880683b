"""The mission's vocabulary (FORMATS.md section 2): waypoints, landmarks, guidance, as typed values.

Pure data: the navigator, planning and the simulator speak these types. Reading, validating and
writing mission files is :mod:`streetnavd.mission`'s work, not the core's.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from streetnavd.core.street_map import StreetMap


@dataclass(frozen=True)
class Origin:
    lat_deg: float
    lon_deg: float
    alt_m: float


@dataclass(frozen=True)
class Guidance:
    """Guidance parameters; defaults are the paper's (section 5.3)."""

    cruise_speed_m_s: float = 10.0  # V_av
    min_speed_m_s: float = 4.0  # lower bound of Eq. 4
    thr1_m: float = 20.0  # start landmark search and slow down
    thr2_m: float = 1.0  # waypoint reached: turn to the next one
    on_complete: str = "hover"  # after the last waypoint: "hover" or "land"


@dataclass(frozen=True, eq=False)
class Landmark:
    template_path: Path
    gsd_m_px: float
    street_width_m: float
    template: np.ndarray = field(repr=False)  # grey uint8, north-up, centre = waypoint

    @property
    def size_m(self) -> tuple[float, float]:
        h, w = self.template.shape[:2]
        return w * self.gsd_m_px, h * self.gsd_m_px


@dataclass(frozen=True)
class Waypoint:
    name: str
    north_m: float
    east_m: float
    landmark: Landmark | None = None


@dataclass(frozen=True)
class Mission:
    name: str
    altitude_m: float
    waypoints: tuple[Waypoint, ...]
    guidance: Guidance = Guidance()
    origin: Origin | None = None
    start_north_m: float = 0.0
    start_east_m: float = 0.0
    start_yaw_rad: float = 0.0
    #: True when the file gives start.yaw_deg: the vehicle is set down facing that heading, which
    #: then calibrates the AHRS heading before take-off (a city's magnetic field bends compasses).
    start_yaw_known: bool = False
    #: A template of the take-off point (optional): matched while the vehicle climbs over it, it
    #: fixes the position and, above all, measures the heading before the first leg.
    start_landmark: Landmark | None = None
    source: Path | None = None
    #: A street map of the area (optional, mission ``streets``: a streets.json file): between
    #: landmarks any mapped street's kerbs measure the heading (streetnavd.core.street_heading).
    street_map: StreetMap | None = field(default=None, compare=False, repr=False)
    streets_path: Path | None = None

    @property
    def path_length_m(self) -> float:
        pts = [(self.start_north_m, self.start_east_m)] + [(w.north_m, w.east_m) for w in self.waypoints]
        return float(sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(pts)))

    @property
    def landmark_count(self) -> int:
        return sum(1 for w in self.waypoints if w.landmark is not None)

    def summary(self) -> str:
        lines = [
            f"mission {self.name!r}: {len(self.waypoints)} waypoints, path {self.path_length_m:.1f} m, "
            f"{self.landmark_count} landmarks, altitude {self.altitude_m:g} m",
            f"  start  N {self.start_north_m:8.1f}  E {self.start_east_m:8.1f}  "
            f"yaw {math.degrees(self.start_yaw_rad):.0f} deg"
            + (f"  landmark {self.start_landmark.template.shape[1]}x{self.start_landmark.template.shape[0]} px"
               if self.start_landmark is not None else ""),
        ]
        for w in self.waypoints:
            lm = w.landmark
            extra = (
                f"  landmark {lm.template.shape[1]}x{lm.template.shape[0]} px @ {lm.gsd_m_px:g} m/px, "
                f"street {lm.street_width_m:g} m"
                if lm
                else "  (VO only)"
            )
            lines.append(f"  {w.name:<8} N {w.north_m:8.1f}  E {w.east_m:8.1f}{extra}")
        g = self.guidance
        lines.append(
            f"  guidance: cruise {g.cruise_speed_m_s:g} m/s, min {g.min_speed_m_s:g} m/s, "
            f"thr1 {g.thr1_m:g} m, thr2 {g.thr2_m:g} m, then {g.on_complete}"
        )
        return "\n".join(lines)


def landmark_slots(mission: Mission) -> list[tuple[str, Landmark]]:
    """Every landmark of a mission in file order: ("start", ...) first if any, then per waypoint."""
    out = [("start", mission.start_landmark)] if mission.start_landmark is not None else []
    return out + [(w.name, w.landmark) for w in mission.waypoints if w.landmark is not None]
