"""A street map as the navigator uses it: straight centre-line segments with their widths (pure data).

The file format is the ``streets.json`` that ``streetnavd world`` writes and ``landmark make
--streets`` reads (see streetnavd.planning.street_map): ``{"streets": [{"name", "north0_m",
"east0_m", "north1_m", "east1_m", "width_m"}, ...], ...}`` in the mission's NED metres. Real maps
(OpenStreetMap centre lines with their ``width`` tags) convert to it; a curved street is a chain
of straight pieces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

#: A segment shorter than this (m) has no direction: its two ends are the same point.
MIN_SEGMENT_M = 1e-6


@dataclass(frozen=True)
class StreetSegment:
    name: str
    north0_m: float
    east0_m: float
    north1_m: float
    east1_m: float
    width_m: float

    @property
    def azimuth_rad(self) -> float:
        """Direction of the centre line, 0 = north, clockwise, in [0, pi) (a street has no sense)."""
        return math.atan2(self.east1_m - self.east0_m, self.north1_m - self.north0_m) % math.pi


class StreetMap:
    """The streets of a mission's area; :meth:`near` gives those a camera footprint may hold."""

    def __init__(self, segments: list[StreetSegment] | tuple[StreetSegment, ...]):
        self.segments = tuple(segments)
        if self.segments:
            self._a = np.array([[s.north0_m, s.east0_m] for s in self.segments])
            self._d = np.array([[s.north1_m - s.north0_m, s.east1_m - s.east0_m] for s in self.segments])
        else:
            self._a = self._d = np.zeros((0, 2))

    def __len__(self) -> int:
        return len(self.segments)

    def near(self, north_m: float, east_m: float, radius_m: float) -> list[StreetSegment]:
        """Segments whose centre line passes within ``radius_m`` of the point, nearest first."""
        if not self.segments:
            return []
        p = np.array([north_m, east_m]) - self._a
        dd = np.maximum(np.einsum("ij,ij->i", self._d, self._d), 1e-12)
        t = np.clip(np.einsum("ij,ij->i", p, self._d) / dd, 0.0, 1.0)
        dist = np.hypot(*(p - t[:, None] * self._d).T)
        idx = np.flatnonzero(dist <= radius_m)
        return [self.segments[i] for i in idx[np.argsort(dist[idx], kind="stable")]]

    def to_data(self) -> dict:
        """The ``streets.json`` form (streets only)."""
        return {"streets": [{"name": s.name, "north0_m": s.north0_m, "east0_m": s.east0_m, "north1_m": s.north1_m,
                             "east1_m": s.east1_m, "width_m": s.width_m} for s in self.segments]}

    @classmethod
    def from_data(cls, data: Any, where: str = "street map") -> StreetMap:
        """From the parsed ``streets.json``; raises ValueError naming the bad entry."""
        if not isinstance(data, dict) or not isinstance(data.get("streets"), list):
            raise ValueError(f"{where}: needs a list 'streets'")
        out = []
        keys = ("north0_m", "east0_m", "north1_m", "east1_m", "width_m")
        for i, s in enumerate(data["streets"]):
            if not isinstance(s, dict) or "name" not in s or any(k not in s for k in keys):
                raise ValueError(f"{where}: streets[{i}]: needs name, north0_m, east0_m, north1_m, east1_m "
                                 "and width_m")
            nums = {}
            for k in keys:
                try:
                    nums[k] = float(s[k])
                except (TypeError, ValueError):
                    raise ValueError(f"{where}: streets[{i}].{k}: not a number: {s[k]!r}") from None
            seg = StreetSegment(str(s["name"]), *(nums[k] for k in keys))
            vals = (seg.north0_m, seg.east0_m, seg.north1_m, seg.east1_m, seg.width_m)
            if not all(math.isfinite(v) for v in vals) or seg.width_m <= 0:
                raise ValueError(f"{where}: streets[{i}]: coordinates must be finite and width_m positive")
            if math.hypot(seg.north1_m - seg.north0_m, seg.east1_m - seg.east0_m) < MIN_SEGMENT_M:
                raise ValueError(f"{where}: streets[{i}]: the two ends are the same point")
            out.append(seg)
        return cls(out)
