"""Street network of the synthetic city: geometry only (centre lines, widths, intersections).

Streets are straight segments with a carriageway width (kerb to kerb) and a sidewalk on each side.
The plan is a rotated grid of avenues with staggered local streets between them (so there are
T-junctions as well as crossings, as in real cities) plus diagonal streets at other angles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class Street:
    name: str
    north0_m: float
    east0_m: float
    north1_m: float
    east1_m: float
    width_m: float  # carriageway, kerb to kerb
    sidewalk_m: float
    kind: str  # "avenue" | "local" | "lane" | "diagonal"

    @cached_property
    def length_m(self) -> float:
        return math.hypot(self.north1_m - self.north0_m, self.east1_m - self.east0_m)

    @cached_property
    def direction(self) -> np.ndarray:
        """Unit vector (north, east) from end 0 to end 1."""
        d = np.array([self.north1_m - self.north0_m, self.east1_m - self.east0_m])
        return d / np.linalg.norm(d)

    @cached_property
    def normal(self) -> np.ndarray:
        """Unit vector (north, east) to the right of the direction."""
        dn, de = self.direction
        return np.array([-de, dn])

    @cached_property
    def azimuth_rad(self) -> float:
        dn, de = self.direction
        return math.atan2(de, dn)

    def corners(self, half_width_m: float, extend_m: float = 0.0) -> np.ndarray:
        """Rectangle (4, 2) of (north, east) around the centre line, ``half_width_m`` each side."""
        p0 = np.array([self.north0_m, self.east0_m]) - extend_m * self.direction
        p1 = np.array([self.north1_m, self.east1_m]) + extend_m * self.direction
        off = half_width_m * self.normal
        return np.array([p0 - off, p1 - off, p1 + off, p0 + off])

    def local_coords(self, north_m, east_m) -> tuple[np.ndarray, np.ndarray]:
        """(along, across) coordinates of points relative to end 0 (arrays accepted)."""
        dn = np.asarray(north_m) - self.north0_m
        de = np.asarray(east_m) - self.east0_m
        d = self.direction
        n = self.normal
        return dn * d[0] + de * d[1], dn * n[0] + de * n[1]

    def covers(self, north_m, east_m, margin_m: float = 0.0, extend_m: float = 0.0) -> np.ndarray:
        """True where points lie on this street's carriageway (grown by ``margin_m``)."""
        along, across = self.local_coords(north_m, east_m)
        return (
            (along >= -extend_m - margin_m)
            & (along <= self.length_m + extend_m + margin_m)
            & (np.abs(across) <= self.width_m / 2.0 + margin_m)
        )


@dataclass(frozen=True)
class Intersection:
    name: str
    north_m: float
    east_m: float
    streets: tuple[str, ...]
    kind: str  # "X" (crossing), "T" (one street ends on the other)
    angle_deg: float  # smallest angle between the two streets


def _segment_intersection(a: Street, b: Street) -> tuple[float, float, float, float] | None:
    """Intersection of two centre lines as (north, east, t_a, t_b), t in [0, 1] along each."""
    p = np.array([a.north0_m, a.east0_m])
    r = np.array([a.north1_m - a.north0_m, a.east1_m - a.east0_m])
    q = np.array([b.north0_m, b.east0_m])
    s = np.array([b.north1_m - b.north0_m, b.east1_m - b.east0_m])
    denom = r[0] * s[1] - r[1] * s[0]
    if abs(denom) < 1e-9:
        return None
    qp = q - p
    t = (qp[0] * s[1] - qp[1] * s[0]) / denom
    u = (qp[0] * r[1] - qp[1] * r[0]) / denom
    tol_a = 0.5 / a.length_m
    tol_b = 0.5 / b.length_m
    if -tol_a <= t <= 1 + tol_a and -tol_b <= u <= 1 + tol_b:
        pt = p + t * r
        return float(pt[0]), float(pt[1]), float(t), float(u)
    return None


def find_intersections(streets: list[Street]) -> list[Intersection]:
    out: list[Intersection] = []
    for i, a in enumerate(streets):
        for b in streets[i + 1 :]:
            hit = _segment_intersection(a, b)
            if hit is None:
                continue
            north, east, t, u = hit
            ends_a = min(t, 1 - t) * a.length_m < 1.0
            ends_b = min(u, 1 - u) * b.length_m < 1.0
            if ends_a and ends_b:
                continue  # two dead ends touching: not a junction anyone would call one
            kind = "T" if (ends_a or ends_b) else "X"
            cosang = abs(float(np.dot(a.direction, b.direction)))
            angle = math.degrees(math.acos(min(1.0, cosang)))
            out.append(
                Intersection(
                    name=f"{a.name}/{b.name}",
                    north_m=north,
                    east_m=east,
                    streets=(a.name, b.name),
                    kind=kind,
                    angle_deg=angle,
                )
            )
    return out


def plan_streets(rng: np.random.Generator, half_extent_m: float, center_ne: tuple[float, float]) -> list[Street]:
    """A rotated avenue grid with staggered local streets and two diagonals.

    The avenue crossing nearest ``(0, 0)`` of the grid is placed at NED (0, 0): the takeoff point.
    """
    theta = math.radians(rng.uniform(-12.0, 12.0))
    axis_a = np.array([math.cos(theta), math.sin(theta)])  # "north-ish" grid axis
    axis_b = np.array([-math.sin(theta), math.cos(theta)])  # "east-ish" grid axis
    cn, ce = center_ne
    reach = half_extent_m * 1.5

    def to_ne(u: float, v: float) -> np.ndarray:
        return u * axis_a + v * axis_b

    spacing = 130.0
    lo = -math.ceil((half_extent_m - cn) / spacing) - 1
    hi = math.ceil((half_extent_m + cn) / spacing) + 1
    av_u = [k * spacing + (rng.uniform(-8, 8) if k else 0.0) for k in range(lo, hi + 1)]
    av_v = [k * spacing + (rng.uniform(-8, 8) if k else 0.0) for k in range(lo, hi + 1)]

    streets: list[Street] = []

    def add(name: str, p0: np.ndarray, p1: np.ndarray, width: float, sidewalk: float, kind: str) -> None:
        streets.append(
            Street(name, float(p0[0]), float(p0[1]), float(p1[0]), float(p1[1]), width, sidewalk, kind)
        )

    u_min, u_max = av_u[0] - 40, av_u[-1] + 40
    v_min, v_max = av_v[0] - 40, av_v[-1] + 40
    for i, v in enumerate(av_v):  # avenues along axis a
        add(f"A{i}", to_ne(u_min, v), to_ne(u_max, v), rng.uniform(14, 22), rng.uniform(3, 5), "avenue")
    for j, u in enumerate(av_u):  # avenues along axis b
        add(f"B{j}", to_ne(u, v_min), to_ne(u, v_max), rng.uniform(14, 22), rng.uniform(3, 5), "avenue")

    # Local streets, staggered block by block so many junctions are T-shaped.
    n = 0
    for i in range(len(av_v) - 1):
        for j in range(len(av_u) - 1):
            v_mid = 0.5 * (av_v[i] + av_v[i + 1]) + rng.uniform(-22, 22)
            if rng.random() < 0.85:  # along axis a, from avenue B_j to B_{j+1}
                add(f"L{n}", to_ne(av_u[j], v_mid), to_ne(av_u[j + 1], v_mid),
                    rng.uniform(6, 12), rng.uniform(2, 3.5), "local")
                n += 1
            u_mid = 0.5 * (av_u[j] + av_u[j + 1]) + rng.uniform(-22, 22)
            if rng.random() < 0.6:  # along axis b, from avenue A_i to A_{i+1}
                add(f"L{n}", to_ne(u_mid, av_v[i]), to_ne(u_mid, av_v[i + 1]),
                    rng.uniform(6, 12), rng.uniform(2, 3.5), "local")
                n += 1

    # Dead-end lanes off the local streets: the T-junctions that make good landmarks (one kerb
    # of the through street unbroken, the other broken only by a narrow mouth).
    locals_ = [st for st in streets if st.kind == "local"]
    m = 0
    for st in locals_:
        for _ in range(int(rng.integers(1, 4))):
            a = rng.uniform(25.0, st.length_m - 25.0) if st.length_m > 60 else None
            if a is None:
                break
            side = rng.choice([-1.0, 1.0])
            length = rng.uniform(25.0, 45.0)
            p0 = np.array([st.north0_m, st.east0_m]) + a * st.direction
            p1 = p0 + side * length * st.normal
            add(f"S{m}", p0, p1, rng.uniform(6, 8), rng.uniform(1.5, 2.5), "lane")
            m += 1

    # Diagonals at angles well away from the grid's.
    for k, rel_deg in enumerate((rng.uniform(25, 40), rng.uniform(105, 122))):
        ang = theta + math.radians(rel_deg)
        d = np.array([math.cos(ang), math.sin(ang)])
        through = np.array([cn, ce]) + rng.uniform(-60, 60, size=2)
        add(f"D{k}", through - reach * d, through + reach * d, rng.uniform(9, 16), rng.uniform(2.5, 4), "diagonal")

    return streets


def border_visibility_m(
    street: Street, all_streets: list[Street], center_ne: tuple[float, float], box_half_m: float
) -> tuple[float, float]:
    """Longest unbroken run (m) of each kerb line of ``street`` inside a north-up box.

    A kerb is broken where another street's carriageway joins it (the mouth of a side street).
    This is the geometric part of a landmark's quality: Algorithm 1 needs two long parallel borders.
    """
    step = 0.1
    a_center, _ = street.local_coords(center_ne[0], center_ne[1])
    reach = box_half_m * 1.5 + street.width_m
    along = np.arange(max(0.0, float(a_center) - reach), min(street.length_m, float(a_center) + reach), step)
    index = StreetIndex(all_streets)
    base = np.array([street.north0_m, street.east0_m])
    runs = []
    for side in (-1.0, 1.0):
        offset = side * (street.width_m / 2.0 + 0.15)
        pts = base + along[:, None] * street.direction + offset * street.normal
        inside = (np.abs(pts[:, 0] - center_ne[0]) <= box_half_m) & (np.abs(pts[:, 1] - center_ne[1]) <= box_half_m)
        visible = inside.copy()  # the carriageway test only where it matters (the box holds a part)
        visible[inside] = ~index.on_other(pts[inside], street, margin_m=0.2)
        runs.append(_longest_run(visible) * step)
    return runs[0], runs[1]


def _longest_run(mask: np.ndarray) -> int:
    if not mask.any():
        return 0
    padded = np.concatenate([[0], mask.astype(np.int8), [0]])
    diff = np.diff(padded)
    starts = np.flatnonzero(diff == 1)
    ends = np.flatnonzero(diff == -1)
    return int((ends - starts).max())


class StreetIndex:
    """Vectorised point-on-carriageway queries over all streets."""

    def __init__(self, streets: list[Street]):
        self.streets = streets
        self.p0 = np.array([[s.north0_m, s.east0_m] for s in streets])
        self.dirs = np.array([s.direction for s in streets])
        self.normals = np.array([s.normal for s in streets])
        self.lengths = np.array([s.length_m for s in streets])
        self.half_widths = np.array([s.width_m / 2.0 for s in streets])
        self.index = {s.name: i for i, s in enumerate(streets)}

    def covering(self, points_ne: np.ndarray, margin_m: float = 0.0) -> np.ndarray:
        """Boolean (N, S): point n lies on street s's carriageway grown by ``margin_m``."""
        rel = np.asarray(points_ne, dtype=np.float64).reshape(-1, 1, 2) - self.p0[None]
        along = np.einsum("nsk,sk->ns", rel, self.dirs)
        across = np.einsum("nsk,sk->ns", rel, self.normals)
        return (
            (along >= -margin_m)
            & (along <= self.lengths[None] + margin_m)
            & (np.abs(across) <= self.half_widths[None] + margin_m)
        )

    def on_other(self, points_ne: np.ndarray, street: Street, margin_m: float = 0.0) -> np.ndarray:
        cov = self.covering(points_ne, margin_m)
        cov[:, self.index[street.name]] = False
        return cov.any(axis=1)

    def nearest(self, point_ne: np.ndarray) -> int:
        rel = np.asarray(point_ne, dtype=np.float64)[None] - self.p0
        t = np.clip(np.einsum("sk,sk->s", rel, self.dirs), 0, self.lengths)
        dist = np.linalg.norm(rel - t[:, None] * self.dirs, axis=1) - self.half_widths
        return int(np.argmin(dist))
