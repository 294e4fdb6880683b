"""Street borders: Canny + probabilistic Hough + the paper's Algorithm 1, and the Eq. 3 alignment.

Paper section 5.2. The frame (or a template) is turned into edges (Canny), edges into segments
(``cv2.HoughLinesP``), and Algorithm 1 keeps the two long parallel lines that are the street's
kerbs. Eq. 3 then gives the rotation between frame and template from the border directions and
the image scale from the known street width:

    psi   = atan(m2) - atan(m1)            rotation angle (m1 frame slope, m2 template slope)
    l_p   = |c2 - c1| / sqrt(1 + m1^2)     street width in frame pixels (distance of the borders)
    s_est = l_m / l_p                      metres per frame pixel (l_m the known width in metres)

Lines are kept in angle / normal form instead of slope / intercept so that vertical lines work:
``angle_rad`` is the direction ``atan2(dy, dx)`` in image coordinates (x right, y down), folded to
[0, pi); the unit normal is ``(-sin a, cos a)`` and ``offset_px`` is the signed distance of the line
from the image origin along it. ``atan(m)`` of the paper is ``angle_rad`` and ``|c2 - c1| /
sqrt(1 + m^2)`` is ``|offset2 - offset1|``. Algorithm 1's slope test ``|m_i - m_n| < alpha`` becomes
``|tan(a_i - a_n)| < alpha``: the same test for near-horizontal lines (where the paper's slopes are
small), and rotation invariant everywhere else.

What is added to the paper, and why (each optional, all documented at the option; measured on
the simulator in tests/unit/test_borders*.py):

* ``merge_collinear``: a kerb comes out of Hough as several pieces (parked cars, tree canopies and
  side-street mouths break it). Pieces on one line are merged into one line whose length is the
  covered length, so "longest" in Algorithm 1 means the best-supported border, not the longest
  unbroken piece, and two pieces of one kerb cannot pose as a pair. HoughLinesP's own gap is kept
  at 1 px so that the stripe ends of a zebra crossing do not join into a line.
* ``Algorithm1Config.retry_when_no_pair``: the paper retries at 25 px only when no line reaches
  50 px; near a junction one kerb nearly always does while the other is broken into shorter
  pieces, so the product also retries when step 5 finds no pair (off in Algorithm1Config).
* hints from the prediction (``direction_hint_rad``, ``width_hint_px``, ``expected_offsets_px``,
  ``street_polarity``): near a waypoint the prediction says which direction the landmark street
  must have in the frame, how wide it is (baro altitude), where each kerb should run (the
  template's kerbs about its centre, placed where the prediction puts the waypoint) and that the
  carriageway is darker than its kerbs (measured on the template). Lines far from that direction
  are dropped before step 1 (the cross street's kerbs are as long), and a pair is admissible in
  steps 3 and 6 only if it fits: a kerb with the outer edge of its own sidewalk, the two outer
  sidewalk edges, a kerb with a centre line or with the stripe ends of a crossing, a roof edge
  further along are not this street. Without hints Algorithm 1 runs exactly as published.
* sub-pixel refinement of the two selected borders as one parallel pair, from the grey-level
  gradient across each along its whole chord (RANSAC per border, the better supported one sets
  the direction): Hough endpoints are whole pixels, and a 0.5 px error on a 32 px wide street is
  a 1.6 % scale error.
* templates (:class:`TemplateModel`): a 100 px template of a junction shows only pieces of the
  kerbs, so its borders come from a global search for a dark band of the known width (a pair
  Radon transform) with Algorithm 1 as a cross-check, then the direction from all the edges along
  the street and the offsets sub-pixel.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from streetnavd.core.geometry import nearest_branch_rad
from streetnavd.core.vision_geometry import GREY_NDIM

# Reasons (named failures of Algorithm 1 and of the alignment).
NO_LONG_LINES = "no_long_lines"  # Algorithm 1 step 2: still no line after the retry at 25 px
NO_PARALLEL_PAIR = "no_parallel_pair"  # Algorithm 1 step 5: no candidate set with a partner
NOT_ENOUGH_EDGES = "not_enough_edges"  # nothing for Hough to work on


@dataclass(frozen=True)
class Line:
    """A line segment in angle / normal form (pixels of the image it was found in).

    ``angle_rad`` in [0, pi): direction ``atan2(y2 - y1, x2 - x1)`` folded by pi.
    ``offset_px``: signed distance from the image origin along the normal ``(-sin a, cos a)``.
    ``length_px``: supported length (for merged lines the covered length, gaps excluded).
    """

    x1_px: float
    y1_px: float
    x2_px: float
    y2_px: float
    angle_rad: float
    offset_px: float
    length_px: float

    @classmethod
    def from_points(cls, x1: float, y1: float, x2: float, y2: float, length_px: float | None = None) -> Line:
        dx, dy = x2 - x1, y2 - y1
        angle = math.atan2(dy, dx) % math.pi
        if angle >= math.pi:  # rounding of % on -0.0
            angle -= math.pi
        nx, ny = -math.sin(angle), math.cos(angle)
        mx, my = 0.5 * (x1 + x2), 0.5 * (y1 + y2)
        length = math.hypot(dx, dy) if length_px is None else length_px
        return cls(float(x1), float(y1), float(x2), float(y2), angle, nx * mx + ny * my, float(length))

    @property
    def midpoint_px(self) -> tuple[float, float]:
        return 0.5 * (self.x1_px + self.x2_px), 0.5 * (self.y1_px + self.y2_px)

    @property
    def direction(self) -> np.ndarray:
        return np.array([math.cos(self.angle_rad), math.sin(self.angle_rad)])

    @property
    def normal(self) -> np.ndarray:
        return np.array([-math.sin(self.angle_rad), math.cos(self.angle_rad)])

    def shifted(self, dx_px: float, dy_px: float) -> Line:
        """The same line in an image whose origin is at (-dx, -dy) of this one."""
        return Line.from_points(self.x1_px + dx_px, self.y1_px + dy_px, self.x2_px + dx_px, self.y2_px + dy_px,
                                self.length_px)

    def transformed(self, h: np.ndarray) -> Line:
        """The line mapped by a 3x3 homography (endpoints mapped; length scaled with the segment)."""
        pts = cv2.perspectiveTransform(
            np.array([[[self.x1_px, self.y1_px], [self.x2_px, self.y2_px]]], dtype=np.float64), h)[0]
        seg = math.hypot(self.x2_px - self.x1_px, self.y2_px - self.y1_px)
        new_seg = float(np.hypot(*(pts[1] - pts[0])))
        scale = new_seg / seg if seg > 0 else 1.0
        return Line.from_points(pts[0, 0], pts[0, 1], pts[1, 0], pts[1, 1], self.length_px * scale)


def _median(x: np.ndarray) -> float:
    """Median of a small 1-D array (np.median's NaN checks cost more than the sort here)."""
    v = np.sort(np.ravel(x))
    n = v.size
    if n == 0:
        return float("nan")
    return float(v[n // 2]) if n % 2 else 0.5 * float(v[n // 2 - 1] + v[n // 2])


def angle_diff_rad(a_rad, b_rad):
    """Smallest difference of two undirected line angles, in [0, pi/2]: floats give a float,
    arrays the element-wise (broadcast) differences. The one place angles are folded by pi."""
    d = abs(a_rad - b_rad) % math.pi
    return np.minimum(d, math.pi - d) if isinstance(d, np.ndarray) else min(d, math.pi - d)


def line_separation_px(a: Line, b: Line) -> float:
    """Perpendicular distance of two (nearly) parallel lines, Eq. 3's ``l_p``.

    Measured along the normal of their length-weighted mean direction between their midpoints: for
    parallel lines this is exactly ``|c2 - c1| / sqrt(1 + m^2)``; for lines a little off parallel it is
    the distance in the middle of where they were seen.
    """
    ang = mean_angle_rad([a, b])
    n = np.array([-math.sin(ang), math.cos(ang)])
    ma, mb = np.array(a.midpoint_px), np.array(b.midpoint_px)
    return float(abs(n @ (mb - ma)))


def mean_angle_rad(lines: Sequence[Line]) -> float:
    """Length-weighted mean of undirected angles (doubled-angle average), in [0, pi)."""
    c = sum(ln.length_px * math.cos(2 * ln.angle_rad) for ln in lines)
    s = sum(ln.length_px * math.sin(2 * ln.angle_rad) for ln in lines)
    return (0.5 * math.atan2(s, c)) % math.pi


def order_along(a: Line, b: Line, normal: np.ndarray) -> tuple[Line, Line]:
    """The two lines by their offset along ``normal`` (of their midpoints), the smaller first."""
    if normal @ np.array(a.midpoint_px) > normal @ np.array(b.midpoint_px):
        return b, a
    return a, b


def ordered_pair(a: Line, b: Line) -> tuple[Line, Line, float, np.ndarray]:
    """A border pair in the order used everywhere (border1 = the smaller offset along the normal of
    their length-weighted mean direction), that direction and its unit normal."""
    ang = mean_angle_rad([a, b])
    normal = np.array([-math.sin(ang), math.cos(ang)])
    lo, hi = order_along(a, b, normal)
    return lo, hi, ang, normal


# ---------------------------------------------------------------------------------------------
# Algorithm 1


@dataclass(frozen=True)
class Algorithm1Config:
    """Algorithm 1's thresholds (paper section 5.2)."""

    min_length_px: float = 50.0  # "l", initial value
    retry_length_px: float = 25.0  # "l = 25" in step 2
    alpha: float = math.tan(math.radians(3.0))  # slope difference to be parallel
    # Extension (off = the paper): when step 5 finds no pair among the lines of at least 50 px, run
    # steps 1 to 8 again with the 25 px threshold instead of failing. The paper retries only when
    # there are no long lines at all; near an intersection there nearly always are some (a crossing,
    # one unbroken kerb), while the other kerb is broken into shorter pieces.
    retry_when_no_pair: bool = False

    def __post_init__(self) -> None:
        if not 0 < self.retry_length_px <= self.min_length_px:
            raise ValueError("need 0 < retry_length_px <= min_length_px")
        if not 0 < self.alpha < 1:
            raise ValueError("alpha is tan of a small angle")


@dataclass(frozen=True)
class Algorithm1Result:
    """Outcome of Algorithm 1: the two borders, or the step at which it gave up."""

    ok: bool
    reason: str | None
    borders: tuple[Line, Line] | None
    length_threshold_px: float  # the "l" that was used (50, or 25 after the retry)
    retried: bool = False  # step 2 lowered "l"
    long_lines: tuple[Line, ...] = ()  # step 1 output
    candidate_sets: tuple[tuple[int, ...], ...] = ()  # step 3 output (indices into long_lines)
    kept_sets: tuple[tuple[int, ...], ...] = ()  # step 4 output
    set_pairs: tuple[tuple[int, int], ...] = ()  # step 6 output, one pair per kept set


PairPredicate = Callable[[Line, Line], bool]


def algorithm1(
    lines: Sequence[Line],
    config: Algorithm1Config = Algorithm1Config(),
    pair_ok: PairPredicate | None = None,
) -> Algorithm1Result:
    """Algorithm 1 of the paper: pick the street borders among Hough lines.

    ``pair_ok`` (optional) further restricts which two lines may be the two borders of one street
    (used for the width hint); without it this is the published algorithm step by step.
    """
    res = _algorithm1_once(lines, config, pair_ok, config.min_length_px)
    if (not res.ok and res.reason == NO_PARALLEL_PAIR and config.retry_when_no_pair
            and config.retry_length_px < config.min_length_px):
        res2 = _algorithm1_once(lines, config, pair_ok, config.retry_length_px)
        return replace(res2, retried=True)
    return res


def _algorithm1_once(lines: Sequence[Line], config: Algorithm1Config, pair_ok: PairPredicate | None,
                     first_length_px: float) -> Algorithm1Result:
    # Steps 1 and 2: long lines, with one retry at the lower threshold.
    length_l = first_length_px
    long_lines = [ln for ln in lines if ln.length_px >= length_l]
    retried = not long_lines
    if retried:
        length_l = config.retry_length_px
        long_lines = [ln for ln in lines if ln.length_px >= length_l]
        if not long_lines:
            return Algorithm1Result(False, NO_LONG_LINES, None, length_l, retried=True)
    ll = _LongLines.of(long_lines, config.alpha, pair_ok)
    # Step 3: candidate sets.
    candidate_sets = ll.candidate_sets()
    # Step 4: drop the sets with a single line (no partner).
    kept = [(i, s) for i, s in enumerate(candidate_sets) if len(s) > 1]
    # Step 5: nothing left -> no parallel lines.
    if not kept:
        return Algorithm1Result(False, NO_PARALLEL_PAIR, None, length_l, retried, tuple(long_lines), candidate_sets)
    # Step 6: the two longest lines of each set.
    pairs: list[tuple[int, int]] = []
    kept_sets: list[tuple[int, ...]] = []
    for root, members in kept:
        p = ll.best_pair(root, members)
        if p is not None:
            pairs.append(p)
            kept_sets.append(members)
    if not pairs:
        return Algorithm1Result(False, NO_PARALLEL_PAIR, None, length_l, retried, tuple(long_lines), candidate_sets)
    # Step 7: keep the set with the longest lines.
    a, b = min(pairs, key=ll.set_key)
    # Step 8: the remaining pair is the street borders.
    return Algorithm1Result(True, None, (long_lines[a], long_lines[b]), length_l, retried, tuple(long_lines),
                            candidate_sets, tuple(kept_sets), tuple(pairs))


@dataclass(frozen=True)
class _LongLines:
    """Step 1's lines and what steps 3 to 7 compare of them, pair by pair."""

    lines: Sequence[Line]
    length: np.ndarray  # (n,) px
    d: np.ndarray  # (n, n) angle between lines i and k, [0, pi/2]
    parallel: np.ndarray  # (n, n) |tan d| < alpha: the paper's |m_i - m_n| < alpha
    pair_ok: PairPredicate | None

    @classmethod
    def of(cls, lines: Sequence[Line], alpha: float, pair_ok: PairPredicate | None) -> _LongLines:
        ang = np.array([ln.angle_rad for ln in lines])
        d = angle_diff_rad(ang[:, None], ang[None, :])
        return cls(lines, np.array([ln.length_px for ln in lines]), d, np.tan(d) < alpha, pair_ok)

    def admissible(self, i: int, k: int) -> bool:
        return self.pair_ok is None or self.pair_ok(self.lines[i], self.lines[k])

    def candidate_sets(self) -> tuple[tuple[int, ...], ...]:
        """Step 3. Set i holds i itself and the lines parallel to it, except those whose own set
        already holds i (footnote 1: "if A is a candidate to B, the opposite is true too")."""
        n = len(self.lines)
        member = np.zeros((n, n), dtype=bool)
        for i in range(n):
            for k in range(n):
                if self.parallel[i, k] and not member[k, i] and (k == i or self.admissible(i, k)):
                    member[i, k] = True
        return tuple(tuple(int(k) for k in np.flatnonzero(member[i])) for i in range(n))

    def best_pair(self, root: int, members: tuple[int, ...]) -> tuple[int, int] | None:
        """Step 6: the two longest lines of a set; equal lengths are broken by the smallest slope
        difference. With a pair predicate "the two longest" means the longest admissible pair."""
        length, d = self.length, self.d
        best_key, best = None, None
        for ai, a in enumerate(members):
            for b in members[ai + 1 :]:
                if not self.parallel[a, b] or not self.admissible(a, b):
                    continue
                hi, lo = (a, b) if length[a] >= length[b] else (b, a)
                # Longest first, then the longer second line; ties: the most parallel to the root
                # (the paper's Min(|m_i - m_n|)), then to each other, then the lower index.
                key = (-length[hi], -length[lo], d[root, lo] + d[root, hi], d[a, b], hi, lo)
                if best_key is None or key < best_key:
                    best_key, best = key, (hi, lo)
        return best

    def set_key(self, p: tuple[int, int]) -> tuple[float, float, int, int]:
        """Step 7's order: total length of the pair (longest first); ties: the most parallel."""
        a, b = p
        return (-(self.length[a] + self.length[b]), float(self.d[a, b]), a, b)


# ---------------------------------------------------------------------------------------------
# Segment pre-processing


def merge_collinear(lines: Sequence[Line], angle_tol_rad: float = math.radians(1.5),
                    offset_tol_px: float = 2.0) -> list[Line]:
    """Merge segments lying on one line; the merged length is the covered length (gaps excluded).

    Greedy from the longest segment: every segment within ``angle_tol_rad`` whose two endpoints lie
    within ``offset_tol_px`` of the base line joins it; the merged line is the length-weighted
    least-squares line through all endpoints, spanning their extent.
    """
    n = len(lines)
    if n == 0:
        return []
    ang = np.array([ln.angle_rad for ln in lines])
    length = np.array([ln.length_px for ln in lines])
    p1 = np.array([[ln.x1_px, ln.y1_px] for ln in lines])
    p2 = np.array([[ln.x2_px, ln.y2_px] for ln in lines])
    offs = np.array([ln.offset_px for ln in lines])
    normals = np.stack([-np.sin(ang), np.cos(ang)], axis=1)
    # joinable[i, k]: segment k lies on segment i's line (all pairs at once).
    dang = angle_diff_rad(ang[:, None], ang[None, :])
    e1 = np.abs(normals @ p1.T - offs[:, None])
    e2 = np.abs(normals @ p2.T - offs[:, None])
    joinable = (dang <= angle_tol_rad) & (np.maximum(e1, e2) <= offset_tol_px)
    order = np.argsort(-length, kind="stable")
    used = np.zeros(n, dtype=bool)
    out: list[Line] = []
    for i in order.tolist():
        if used[i]:
            continue
        grp = np.flatnonzero(joinable[i] & ~used)
        used[i] = True
        used[grp] = True
        if grp.size <= 1:
            out.append(lines[i])
            continue
        dvec = np.array([normals[i, 1], -normals[i, 0]])
        t1, t2 = p1[grp] @ dvec, p2[grp] @ dvec
        covered = _covered_length(np.minimum(t1, t2), np.maximum(t1, t2))
        out.append(_fitted_line(np.concatenate([p1[grp], p2[grp]]), np.concatenate([length[grp], length[grp]]),
                                covered))
    return out


def _covered_length(lo: np.ndarray, hi: np.ndarray) -> float:
    """Length of the union of the intervals [lo_i, hi_i] (the pieces' extents along their line)."""
    srt = np.argsort(lo)
    covered, cur0, cur1 = 0.0, lo[srt[0]], hi[srt[0]]
    for j in srt[1:].tolist():
        if lo[j] > cur1:
            covered += cur1 - cur0
            cur0, cur1 = lo[j], hi[j]
        elif hi[j] > cur1:
            cur1 = hi[j]
    return covered + (cur1 - cur0)


def _fitted_line(pts: np.ndarray, w: np.ndarray, covered_px: float) -> Line:
    """The weighted least-squares line through the points (closed-form principal axis of their
    scatter), spanning their extent; its length the covered length (at most that extent)."""
    c = (pts * w[:, None]).sum(axis=0) / w.sum()
    q = pts - c
    sxx, syy, sxy = (w * q[:, 0] ** 2).sum(), (w * q[:, 1] ** 2).sum(), (w * q[:, 0] * q[:, 1]).sum()
    phi = 0.5 * math.atan2(2.0 * sxy, sxx - syy)
    dfit = np.array([math.cos(phi), math.sin(phi)])
    ts = q @ dfit
    a, b = c + ts.min() * dfit, c + ts.max() * dfit
    return Line.from_points(a[0], a[1], b[0], b[1], min(covered_px, float(ts.max() - ts.min())))


def hough_lines(edges: np.ndarray, min_length_px: float, max_gap_px: float, votes: int,
                theta_step_rad: float = math.pi / 180.0) -> list[Line]:
    """``cv2.HoughLinesP`` segments as :class:`Line` objects.

    The probabilistic Hough transform visits the edge points in a random order, drawn from a
    generator of its own with a fixed seed (OpenCV's hough.cpp: ``RNG rng((uint64)-1)``), not from
    OpenCV's global one: the segments are a function of the edges alone, whatever ran before.
    Nothing else in streetnavd.core draws from OpenCV's global generator (VO's RANSAC and the
    border refinement's use numpy generators of their own, seeded), so no caller needs to seed it.
    """
    raw = cv2.HoughLinesP(edges, 1.0, theta_step_rad, votes, minLineLength=min_length_px, maxLineGap=max_gap_px)
    segs = np.asarray(raw if raw is not None else [], dtype=np.float64).reshape(-1, 4)
    return [Line.from_points(*s) for s in segs]


def _edge_samples_multi(gray_f32: np.ndarray, lines: Sequence[tuple[np.ndarray, np.ndarray, float, float]],
                        half_width_px: float, step_along_px: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Sub-pixel edge positions across several lines with one image lookup.

    Each line is (foot point, unit direction, t0, t1): the points ``foot + t d`` for t in [t0, t1]
    every ``step_along_px``. For each line returns (t, s, strength): position along it, offset across
    it (along ``(-d_y, d_x)``) of the strongest gradient of the line's dominant polarity
    (parabolic sub-sample), and that gradient. Cross-sections leaving the image or peaking at the
    end of the profile are dropped.
    """
    h, w = gray_f32.shape
    ss = np.arange(-half_width_px, half_width_px + 1e-9, 0.5)
    grids, spans = [], []
    for foot, d, t0, t1 in lines:
        ts = np.arange(t0, t1 + 1e-9, step_along_px)
        nv = np.array([-d[1], d[0]])
        grids.append(foot[None, None, :] + ts[:, None, None] * d[None, None, :] + ss[None, :, None] * nv[None, None, :])
        spans.append(ts)
    empty = (np.zeros(0), np.zeros(0), np.zeros(0))
    total = sum(t.size for t in spans)
    if total == 0:
        return [empty for _ in lines]
    grid = np.concatenate(grids, axis=0)
    mx = np.ascontiguousarray(grid[..., 0], dtype=np.float32)
    my = np.ascontiguousarray(grid[..., 1], dtype=np.float32)
    inside_all = ((mx >= 0) & (mx <= w - 1) & (my >= 0) & (my <= h - 1)).all(axis=1)
    prof_all = cv2.remap(gray_f32, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    grad_all = prof_all[:, 2:] - prof_all[:, :-2]  # per 1 px, at ss[1:-1]
    out = []
    start = 0
    for ts in spans:
        sl = slice(start, start + ts.size)
        start += ts.size
        inside = inside_all[sl]
        grad = grad_all[sl][inside]
        t_in = ts[inside]
        if t_in.size == 0:
            out.append(empty)
            continue
        polarity = 1.0 if _median(grad.max(axis=1)) >= _median(-grad.min(axis=1)) else -1.0
        g = grad * polarity
        k = np.argmax(g, axis=1)
        rows = np.flatnonzero((k > 0) & (k < g.shape[1] - 1))
        kk = k[rows]
        gm, g0, gp = g[rows, kk - 1], g[rows, kk], g[rows, kk + 1]
        den = gm - 2 * g0 + gp
        frac = np.where(den < 0, 0.5 * (gm - gp) / np.where(den < 0, den, -1.0), 0.0)
        out.append((t_in[rows], ss[1:-1][kk] + 0.5 * np.clip(frac, -0.5, 0.5), g0))
    return out


def _fit_parallel(tt: np.ndarray, vv: np.ndarray, is_b: np.ndarray, fix_angle: bool) -> np.ndarray:
    """Least squares of v = rho_a (1 - is_b) + rho_b is_b + slope t: returns (rho_a, rho_b, slope)."""
    wa, wb = 1.0 - is_b, is_b
    if fix_angle:
        return np.array([float((vv * wa).sum() / wa.sum()), float((vv * wb).sum() / wb.sum()), 0.0])
    m = np.array([[wa.sum(), 0.0, (wa * tt).sum()], [0.0, wb.sum(), (wb * tt).sum()],
                  [(wa * tt).sum(), (wb * tt).sum(), (tt * tt).sum()]])
    r = np.array([(wa * vv).sum(), (wb * vv).sum(), (tt * vv).sum()])
    return np.linalg.solve(m, r)


# Sub-pixel refinement of a border pair (refine_pair): its thresholds, each with its reason.
#: A RANSAC hypothesis needs its two samples this far apart along the border (px): closer, the
#: slope through them is noise.
RANSAC_MIN_BASELINE_PX = 3.0
#: A border hypothesis steeper than this against the coarse direction is not the border (Hough's
#: direction is good to a degree or two).
RANSAC_MAX_SLOPE = math.tan(math.radians(4.0))
#: Fewer samples than this: RANSAC has nothing to choose from, all are inliers.
RANSAC_MIN_SAMPLES = 4
#: A cross-section whose gradient peak is below this share of the border's median is too weak
#: to locate the edge (a car, a shadow, a gap in the kerb).
REFINE_MIN_STRENGTH_RATIO = 0.35
#: Samples on one straight border agree to this (px): the sub-pixel peaks' noise, ~0.15 px rms.
REFINE_INLIER_TOL_PX = 0.4
#: Each border needs this many samples for a fit (and the reference one for its slope).
REFINE_MIN_SAMPLES = 5
#: Rounds of the least-squares fit with outlier rejection (it settles in two).
REFINE_ROUNDS = 3
#: Median absolute deviation -> standard deviation of a normal distribution.
MAD_TO_SIGMA = 1.4826
#: Residuals within this (px) are never outliers, however tight the fit (a floor on 3 sigma).
REFINE_MIN_RESID_TOL_PX = 0.3
REFINE_RESID_SIGMAS = 3.0
#: A refined offset may move further than ``max_shift_px`` by this much per unit of slope (a
#: tilted fit moves the offset far from the pivot): 200 px, about the frame's half diagonal.
REFINE_SHIFT_PER_SLOPE_PX = 200.0
#: A refinement that turns the pair by more than this is not a refinement: the inputs stand.
REFINE_MAX_SLOPE = math.tan(math.radians(3.0))
#: Along a border's own extent the first and last samples are this far inside its endpoints (px):
#: Hough endpoints overshoot into the crossing street by a pixel or two.
REFINE_END_INSET_PX = 2.0


def _ransac_line_inliers(t: np.ndarray, v: np.ndarray, tol_px: float, hypotheses: int = 64) -> np.ndarray:
    """Inlier mask of the best straight line v = a + b t through the samples (deterministic RANSAC)."""
    n = t.size
    if n < RANSAC_MIN_SAMPLES:
        return np.ones(n, dtype=bool)
    rng = np.random.default_rng(12345)
    i = rng.integers(0, n, hypotheses)
    k = rng.integers(0, n, hypotheses)
    good = np.abs(t[k] - t[i]) > RANSAC_MIN_BASELINE_PX
    i, k = i[good], k[good]
    if i.size == 0:
        return np.ones(n, dtype=bool)
    slope = (v[k] - v[i]) / (t[k] - t[i])
    flat = np.abs(slope) < RANSAC_MAX_SLOPE
    i, k, slope = i[flat], k[flat], slope[flat]
    if i.size == 0:
        return np.ones(n, dtype=bool)
    icpt = v[i] - slope * t[i]
    resid = np.abs(v[None, :] - (icpt[:, None] + slope[:, None] * t[None, :]))
    inl = resid < tol_px
    best = int(np.argmax(inl.sum(axis=1)))
    return inl[best]


def _consensus_offset_inliers(offsets: np.ndarray, tol_px: float) -> np.ndarray:
    """Inlier mask of the largest group of values within +-tol of a common value."""
    n = offsets.size
    if n == 0:
        return np.zeros(0, dtype=bool)
    srt = np.sort(offsets)
    hi = np.searchsorted(srt, srt + 2 * tol_px, side="right")
    counts = hi - np.arange(n)
    j = int(np.argmax(counts))
    centre = 0.5 * (srt[j] + srt[hi[j] - 1])
    return np.abs(offsets - centre) <= tol_px


@dataclass(frozen=True)
class _PairFrame:
    """The coarse pair's frame: direction ``d`` of their mean angle ``theta0`` and its normal ``nv``."""

    theta0: float
    d: np.ndarray
    nv: np.ndarray

    @classmethod
    def of(cls, a: Line, b: Line) -> _PairFrame:
        theta0 = mean_angle_rad([a, b])
        return cls(theta0, np.array([math.cos(theta0), math.sin(theta0)]),
                   np.array([-math.sin(theta0), math.cos(theta0)]))

    def offset(self, ln: Line) -> float:
        return float(self.nv @ np.array(ln.midpoint_px))


def _pair_samples(gray_f32: np.ndarray, a: Line, b: Line, fr: _PairFrame, half_width_px: float,
                  step_along_px: float, extend_to_image: bool) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each border's strong sub-pixel edge samples as (t along ``fr.d``, offset along ``fr.nv``)."""
    h, w = gray_f32.shape
    specs, rhos = [], []
    for ln in (a, b):
        rho = fr.offset(ln)
        if extend_to_image:
            tc = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], dtype=np.float64) @ fr.d
            t0, t1 = float(tc.min()), float(tc.max())
        else:
            t_ends = np.array([[ln.x1_px, ln.y1_px], [ln.x2_px, ln.y2_px]]) @ fr.d
            t0, t1 = float(t_ends.min()) + REFINE_END_INSET_PX, float(t_ends.max()) - REFINE_END_INSET_PX
        specs.append((rho * fr.nv, fr.d, t0, t1))
        rhos.append(rho)
    samples = []
    for (t, s_, g), rho in zip(_edge_samples_multi(gray_f32, specs, half_width_px, step_along_px), rhos, strict=True):
        strong = g > REFINE_MIN_STRENGTH_RATIO * _median(g) if t.size else np.zeros(0, dtype=bool)
        samples.append((t[strong], s_[strong] + rho))
    return samples


def _pair_inliers(samples: list[tuple[np.ndarray, np.ndarray]], fix_angle: bool) -> list[np.ndarray]:
    """The samples of each border that lie on it.

    Each border on its own first: the largest set of samples on one straight line (RANSAC), so a
    kerb seen over a third of the chord is not dragged by crossing stripes or cars elsewhere. The
    border with more support sets the direction; the other one only has to agree with it (a 1-D
    consensus on its offset), so a short kerb next to crossing stripes cannot tilt the pair.
    """
    inliers = [_ransac_line_inliers(t, v, REFINE_INLIER_TOL_PX) for t, v in samples]
    ref = 0 if inliers[0].sum() >= inliers[1].sum() else 1
    t_r, v_r = samples[ref][0][inliers[ref]], samples[ref][1][inliers[ref]]
    if fix_angle:
        inliers = [_consensus_offset_inliers(v, REFINE_INLIER_TOL_PX) for _t, v in samples]
    elif t_r.size >= REFINE_MIN_SAMPLES:
        tm_ = t_r - t_r.mean()
        slope_ref = float((tm_ * (v_r - v_r.mean())).sum() / max((tm_ * tm_).sum(), 1e-9))
        other = 1 - ref
        t_o, v_o = samples[other]
        inliers[other] = _consensus_offset_inliers(v_o - slope_ref * t_o, REFINE_INLIER_TOL_PX)
    return inliers


def _fit_pair(kept: list[tuple[np.ndarray, np.ndarray]], fix_angle: bool) -> tuple[np.ndarray, float, int] | None:
    """Two parallel lines through both borders' samples by least squares, outliers rejected over
    ``REFINE_ROUNDS``: (rho_a, rho_b, slope) at t_mid, t_mid and the samples kept; None if too few."""
    n_a, n_b = kept[0][0].size, kept[1][0].size
    if n_a < REFINE_MIN_SAMPLES or n_b < REFINE_MIN_SAMPLES:
        return None
    tt = np.concatenate([kept[0][0], kept[1][0]])
    vv = np.concatenate([kept[0][1], kept[1][1]])
    is_b = np.concatenate([np.zeros(n_a), np.ones(n_b)])
    t_mid = _median(tt)
    tt = tt - t_mid
    keep = np.ones(tt.size, dtype=bool)
    coef = np.zeros(3)
    for _ in range(REFINE_ROUNDS):
        if (is_b[keep] == 0).sum() < REFINE_MIN_SAMPLES or (is_b[keep] == 1).sum() < REFINE_MIN_SAMPLES:
            return None
        coef = _fit_parallel(tt[keep], vv[keep], is_b[keep], fix_angle)
        resid = vv - (coef[0] * (1.0 - is_b) + coef[1] * is_b + coef[2] * tt)
        sigma = MAD_TO_SIGMA * _median(np.abs(resid[keep]))
        new_keep = np.abs(resid) < max(REFINE_MIN_RESID_TOL_PX, REFINE_RESID_SIGMAS * sigma)
        if (new_keep == keep).all():
            break
        keep = new_keep
    return coef, t_mid, int(keep.sum())


def refine_pair(gray_f32: np.ndarray, a: Line, b: Line, half_width_px: float = 3.0, step_along_px: float = 2.0,
                extend_to_image: bool = False, max_shift_px: float = 2.0,
                fix_angle: bool = False) -> tuple[Line, Line, int]:
    """Sub-pixel refinement of two parallel borders as one model: a common angle and two offsets.

    Each border is sampled across (gradient peak of its own polarity, sub-pixel) every
    ``step_along_px`` along its extent (the whole chord through the image with ``extend_to_image``),
    weak cross-sections are dropped and two parallel lines are fitted by least squares with
    iterative outlier rejection (``fix_angle``: offsets only, the mean direction of ``a`` and ``b``
    is kept). Returns the refined lines and the number of samples used; the
    inputs are returned unchanged (with 0) when the samples do not support a fit.
    """
    fr = _PairFrame.of(a, b)
    samples = _pair_samples(gray_f32, a, b, fr, half_width_px, step_along_px, extend_to_image)
    inliers = _pair_inliers(samples, fix_angle)
    fit = _fit_pair([(samples[j][0][inliers[j]], samples[j][1][inliers[j]]) for j in (0, 1)], fix_angle)
    if fit is None:
        return a, b, 0
    coef, t_mid, n_used = fit
    rho_a, rho_b, slope = (float(c) for c in coef)
    # Offsets at t_mid; angle theta0 + atan(slope). Reject wild corrections.
    shift_tol = max_shift_px + abs(slope) * REFINE_SHIFT_PER_SLOPE_PX
    if abs(rho_a - fr.offset(a)) > shift_tol or abs(rho_b - fr.offset(b)) > shift_tol:
        return a, b, 0
    if abs(slope) > REFINE_MAX_SLOPE:
        return a, b, 0
    theta = fr.theta0 + math.atan(slope)
    d2 = np.array([math.cos(theta), math.sin(theta)])
    out = []
    for ln, rho_mid in ((a, rho_a), (b, rho_b)):
        # The fitted line passes through t_mid * d + rho_mid * nv (coordinates of the theta0 frame).
        p_mid = t_mid * fr.d + rho_mid * fr.nv
        ends = np.array([[ln.x1_px, ln.y1_px], [ln.x2_px, ln.y2_px]])
        te = (ends - p_mid) @ d2
        q1, q2 = p_mid + te.min() * d2, p_mid + te.max() * d2
        out.append(Line.from_points(q1[0], q1[1], q2[0], q2[1], ln.length_px))
    return out[0], out[1], n_used


def pair_profile_search(gray: np.ndarray, width_px: float, width_tol: float = 0.035,
                        angles_rad: np.ndarray | None = None, bin_px: float = 0.25,
                        blur_sigma_px: float = 0.7, polarity: int = 1) -> tuple[float, float, float, float, float]:
    """Global search for the direction and offsets of a street of known width (a pair Radon transform).

    For each direction the normal component of the grey-level gradient is summed along lines
    (a Radon transform of the gradient, smoothed over 1 px); a street of width ``w`` shows as a
    pair of opposite-sign ridges ``w`` apart. The score of a direction is the largest
    ``|P(rho + w) - P(rho)|`` over offsets and widths within ``width_tol``. Used for templates, whose
    kerbs are too short and broken for Hough (a 100 px template of a street with side streets).

    Returns (angle_rad, offset1_px, offset2_px, score, runner_up_ratio): the runner-up ratio is the
    best score of directions more than 10 deg away over the best (an ambiguity measure).
    """
    pts, h, w = _edge_gradients(gray, blur_sigma_px)
    rmax = math.hypot(h, w) + 2.0
    nb = int(2 * rmax / bin_px) + 2
    box = np.ones(max(1, round(1.0 / bin_px)))
    ks = np.arange(max(1, math.floor(width_px * (1 - width_tol) / bin_px)),
                   math.ceil(width_px * (1 + width_tol) / bin_px) + 1)
    if angles_rad is None:
        angles_rad = np.radians(np.arange(0.0, 180.0, PAIR_SEARCH_STEP_DEG))
    scores = np.zeros(len(angles_rad))
    best = (-1.0, 0.0, 0.0, 0.0)
    for ai, th in enumerate(angles_rad):
        prof = np.convolve(_gradient_radon(pts, th, rmax, bin_px, nb), box, "same")
        top, j, k = _best_band(prof, ks, polarity)
        scores[ai] = top
        if top > best[0]:
            best = (top, float(th), j * bin_px - rmax, (j + k) * bin_px - rmax)
    score, th, r1, r2 = best
    away = np.array([angle_diff_rad(float(a), th) > PAIR_SEARCH_RUNNER_UP_AWAY_RAD for a in angles_rad])
    ratio = float(scores[away].max() / score) if away.any() and score > 0 else 0.0
    return th % math.pi, r1, r2, score, ratio


#: The pair search's directions, every this many degrees over [0, 180).
PAIR_SEARCH_STEP_DEG = 0.5
#: Pixels with a weaker gradient (grey levels per px, Sobel / 8) are not edges for the pair search.
PAIR_SEARCH_MIN_GRADIENT = 0.5
#: The ambiguity of the pair search: the best direction more than this from the best one.
PAIR_SEARCH_RUNNER_UP_AWAY_RAD = math.radians(10.0)


def _edge_gradients(gray: np.ndarray, blur_sigma_px: float) -> tuple[tuple[np.ndarray, ...], int, int]:
    """The edge pixels of an image: ((x, y, gx, gy) of each, image height, width)."""
    g = gray.astype(np.float32)
    if blur_sigma_px > 0:
        g = cv2.GaussianBlur(g, (0, 0), blur_sigma_px)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3).ravel().astype(np.float64) / 8.0
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3).ravel().astype(np.float64) / 8.0
    h, w = g.shape
    yy, xx = np.mgrid[0:h, 0:w]
    xx = xx.ravel().astype(np.float64)
    yy = yy.ravel().astype(np.float64)
    strong = np.hypot(gx, gy) > PAIR_SEARCH_MIN_GRADIENT
    return (xx[strong], yy[strong], gx[strong], gy[strong]), h, w


def _gradient_radon(pts: tuple[np.ndarray, ...], th: float, rmax: float, bin_px: float, nb: int) -> np.ndarray:
    """The gradient's component along the normal of direction ``th``, summed along lines of that
    direction: a profile over the normal offset (bins of ``bin_px`` from ``-rmax``)."""
    xx, yy, gx, gy = pts
    nx, ny = -math.sin(th), math.cos(th)
    rho = (xx * nx + yy * ny + rmax) / bin_px
    gn = gx * nx + gy * ny
    i0 = np.floor(rho).astype(np.int64)
    f = rho - i0
    return np.bincount(i0, gn * (1 - f), nb) + np.bincount(i0 + 1, gn * f, nb)


def _best_band(prof: np.ndarray, ks: np.ndarray, polarity: int) -> tuple[float, int, int]:
    """The strongest pair of opposite-sign ridges of a profile ``k`` bins apart, ``k`` in ``ks``:
    (strength, first bin, k). Both borders must be there with opposite signs (a darker or a brighter
    carriageway); the pair's strength is the sum of the two ridges' magnitudes.

    All ``k`` at once when they are consecutive: row ``i`` holds the pairs ``ks[i]`` bins apart
    (the profile padded with zeros, which make no pair); the first largest row and bin win, as the
    loop over ``ks`` keeping the first strictly larger one (:func:`_best_band_loop`) chooses."""
    nk = len(ks)
    if nk <= 1 or int(ks[-1]) >= len(prof) or int(ks[0]) < 1 or not np.array_equal(np.diff(ks), np.ones(nk - 1)):
        return _best_band_loop(prof, ks, polarity)
    k0 = int(ks[0])
    n = len(prof) - k0  # the pairs of the nearest k; farther ones have fewer (padding)
    padded = np.concatenate([prof, np.zeros(nk - 1, prof.dtype)])
    p2 = np.lib.stride_tricks.as_strided(padded[k0:], shape=(nk, n), strides=(padded.strides[0],) * 2,
                                         writeable=False)
    p1 = prof[:n]
    if polarity > 0:
        pair = np.where((p2 > 0) & (p1 < 0), p2 - p1, 0.0)
    elif polarity < 0:
        pair = np.where((p1 > 0) & (p2 < 0), p1 - p2, 0.0)
    else:
        pair = np.maximum(np.where((p2 > 0) & (p1 < 0), p2 - p1, 0.0), np.where((p1 > 0) & (p2 < 0), p1 - p2, 0.0))
    best_j = np.argmax(pair, axis=1)
    best = pair[np.arange(nk), best_j]
    i = int(np.argmax(best))
    return float(best[i]), int(best_j[i]), int(ks[i])


def _best_band_loop(prof: np.ndarray, ks: np.ndarray, polarity: int) -> tuple[float, int, int]:
    """:func:`_best_band` one ``k`` at a time (the reference, and for ``ks`` that are not consecutive)."""
    top, arg = -1.0, (0, 0)
    for k in ks:
        p1, p2 = prof[:-k], prof[k:]
        dark = np.where((p2 > 0) & (p1 < 0), p2 - p1, 0.0)
        bright = np.where((p1 > 0) & (p2 < 0), p1 - p2, 0.0)
        pair = dark if polarity > 0 else (bright if polarity < 0 else np.maximum(dark, bright))
        j = int(np.argmax(pair))
        if pair[j] > top:
            top, arg = float(pair[j]), (j, int(k))
    return top, arg[0], arg[1]


#: :func:`dominant_orientation_rad` has converged when an iteration moves it less than this.
ORIENTATION_CONVERGED_RAD = 1e-5
#: A line direction component below this is parallel to that image axis.
_AXIS_PARALLEL_EPS = 1e-12


def dominant_orientation_rad(gray: np.ndarray, start_rad: float, blur_sigma_px: float = 1.0,
                             first_window_rad: float = math.radians(4.0), window_rad: float = math.radians(1.5),
                             iterations: int = 8) -> float:
    """Edge direction near ``start_rad`` (mod pi) from the gradient structure of a whole image.

    Iteratively re-weighted mean (doubled angles, weights = squared gradient magnitude) of the edge
    directions within a window around the current estimate: a mean-shift on the orientation
    histogram. In a street scene the edges along a street (kerbs, lane marks, crossing stripes,
    building fronts) share its direction.
    """
    g = gray.astype(np.float32)
    if blur_sigma_px > 0:
        g = cv2.GaussianBlur(g, (0, 0), blur_sigma_px)
    gx = cv2.Scharr(g, cv2.CV_32F, 1, 0)
    gy = cv2.Scharr(g, cv2.CV_32F, 0, 1)
    mag2 = (gx * gx + gy * gy).ravel()
    edge_dir = ((np.arctan2(gy, gx) + math.pi / 2) % math.pi).ravel()
    est = start_rad % math.pi
    for it in range(iterations):
        d = np.abs((edge_dir - est + math.pi / 2) % math.pi - math.pi / 2)
        sel = d < (first_window_rad if it == 0 else window_rad)
        wgt = mag2[sel]
        if wgt.sum() <= 0:
            break
        c = float((wgt * np.cos(2 * edge_dir[sel])).sum())
        s_ = float((wgt * np.sin(2 * edge_dir[sel])).sum())
        new = (0.5 * math.atan2(s_, c)) % math.pi
        if angle_diff_rad(new, est) < ORIENTATION_CONVERGED_RAD:
            est = new
            break
        est = new
    return est


def line_from_normal_form(angle_rad: float, offset_px: float, width_px: int, height_px: int) -> Line:
    """The chord of an infinite line (angle, normal offset) through an image of the given size."""
    d = np.array([math.cos(angle_rad), math.sin(angle_rad)])
    nv = np.array([-math.sin(angle_rad), math.cos(angle_rad)])
    foot = offset_px * nv
    corners = np.array([[0, 0], [width_px - 1, 0], [0, height_px - 1], [width_px - 1, height_px - 1]], float)
    # Clip the line to the image rectangle (Liang-Barsky on t).
    t_lo, t_hi = -1e9, 1e9
    for axis, size in ((0, width_px - 1), (1, height_px - 1)):
        if abs(d[axis]) < _AXIS_PARALLEL_EPS:
            if not 0 <= foot[axis] <= size:
                t_lo, t_hi = 1.0, 0.0
            continue
        ta, tb = (0 - foot[axis]) / d[axis], (size - foot[axis]) / d[axis]
        t_lo, t_hi = max(t_lo, min(ta, tb)), min(t_hi, max(ta, tb))
    if t_hi <= t_lo:
        tc = corners @ d
        t_lo, t_hi = float(tc.min()), float(tc.max())
    p1, p2 = foot + t_lo * d, foot + t_hi * d
    ln = Line.from_points(p1[0], p1[1], p2[0], p2[1])
    return replace(ln, angle_rad=angle_rad % math.pi, offset_px=offset_px)


# ---------------------------------------------------------------------------------------------
# Border extraction


@dataclass(frozen=True)
class BorderConfig:
    """Edge detection, Hough and Algorithm 1 parameters."""

    # The product runs Algorithm 1 with its one extension on (see Algorithm1Config.retry_when_no_pair).
    algorithm1: Algorithm1Config = field(default_factory=lambda: Algorithm1Config(retry_when_no_pair=True))
    blur_sigma_px: float = 1.0
    # Canny thresholds scale with the image contrast (grey-level standard deviation) so a darker or
    # flatter exposure finds the same kerbs: thresholds = ratio * std, within [floor, cap].
    canny_low_ratio: float = 1.6
    canny_high_ratio: float = 4.0
    canny_low_floor: float = 20.0
    canny_high_floor: float = 50.0
    hough_votes: int = 20
    hough_theta_step_rad: float = math.radians(1.0)
    hough_max_gap_px: float = 1.0  # small: crossing stripes must not join into lines; merging bridges kerb gaps
    merge_collinear: bool = True
    merge_angle_tol_rad: float = math.radians(1.5)
    merge_offset_tol_px: float = 2.0
    min_separation_px: float = 4.0  # two borders of one street are never closer than this
    min_border_contrast_dn: float = 4.0  # with a polarity check: each border's step at least this
    direction_tol_rad: float = math.radians(8.0)  # with a direction hint: lines within this
    edge_direction_tol_rad: float = math.radians(25.0)  # with a direction hint: edge pixels within this
    width_tol: float = 0.12  # with a width hint: |l_p / hint - 1| <= width_tol
    refine: bool = True
    refine_blur_sigma_px: float = 0.7
    refine_full_chord: bool = True  # sample the borders along their whole chord through the image
    refine_step_px: float = 3.0  # between cross-sections along a border
    refine_half_width_px: float = 3.0  # cross-section: +- this across the border
    max_lines: int = 60  # the longest N Hough lines go to Algorithm 1 (it is O(N^2))


@dataclass(frozen=True)
class BorderResult:
    """Street borders found in an image (Algorithm 1), or why none were."""

    ok: bool
    reason: str | None
    border1: Line | None = None
    border2: Line | None = None
    angle_rad: float = float("nan")  # length-weighted mean direction of the two borders, [0, pi)
    width_px: float = float("nan")  # l_p: distance between the borders
    length_threshold_px: float = float("nan")  # Algorithm 1's "l" that succeeded or failed last
    n_segments: int = 0  # Hough segments
    n_lines: int = 0  # lines after merging and the direction gate
    algorithm1: Algorithm1Result | None = field(default=None, repr=False)
    polarity: int = 0  # +1 the band between the borders is darker than outside, -1 brighter, 0 neither

    @property
    def lines(self) -> tuple[Line, Line] | None:
        return None if self.border1 is None or self.border2 is None else (self.border1, self.border2)


def canny_edges(gray: np.ndarray, config: BorderConfig = BorderConfig(), mask: np.ndarray | None = None,
                direction_rad: float | None = None) -> np.ndarray:
    """Canny edges of a grey image with contrast-relative thresholds.

    With ``direction_rad`` only edge pixels whose gradient is within ``config.edge_direction_tol_rad``
    of that line direction's normal are kept: Hough then works on the edges that can belong to a
    border of that direction (fewer pixels, fewer accidental lines through crossings and cars).
    """
    img = gray if gray.dtype == np.uint8 else np.clip(gray, 0, 255).astype(np.uint8)
    blurred = cv2.GaussianBlur(img, (0, 0), config.blur_sigma_px) if config.blur_sigma_px > 0 else img
    _, std = cv2.meanStdDev(blurred, mask=mask)
    sd = float(std[0, 0])
    low = max(config.canny_low_floor, config.canny_low_ratio * sd)
    high = max(config.canny_high_floor, config.canny_high_ratio * sd, low * 1.5)
    dx = cv2.Sobel(blurred, cv2.CV_16S, 1, 0, ksize=3)
    dy = cv2.Sobel(blurred, cv2.CV_16S, 0, 1, ksize=3)
    edges = cv2.Canny(dx, dy, low, high, L2gradient=False)
    if mask is not None:
        edges = cv2.bitwise_and(edges, mask)
    if direction_rad is not None:
        # Gradient along the line direction small against the gradient across it.
        c, s_ = math.cos(direction_rad), math.sin(direction_rad)
        fx, fy = dx.astype(np.float32), dy.astype(np.float32)
        along = cv2.absdiff(cv2.addWeighted(fx, c, fy, s_, 0.0), 0.0)
        across = cv2.absdiff(cv2.addWeighted(fx, -s_, fy, c, 0.0), 0.0)
        keep = cv2.compare(along, across * math.tan(config.edge_direction_tol_rad), cv2.CMP_LE)
        edges = cv2.bitwise_and(edges, keep)
    return edges


def _gaussian(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur with a kernel of +-2 sigma (OpenCV's default +-3 sigma costs twice as much)."""
    if sigma_px <= 0:
        return img
    k = 2 * math.ceil(2.0 * sigma_px) + 1
    return cv2.GaussianBlur(img, (k, k), sigma_px)


def _refine_image(gray: np.ndarray, config: BorderConfig) -> np.ndarray:
    """The image the sub-pixel steps sample: lightly smoothed, float (blurred in uint8: faster)."""
    img = gray if gray.dtype == np.uint8 else np.clip(gray, 0, 255).astype(np.uint8)
    return _gaussian(img, config.refine_blur_sigma_px).astype(np.float32)


def extract_borders(
    gray: np.ndarray,
    config: BorderConfig = BorderConfig(),
    *,
    direction_hint_rad: float | None = None,
    width_hint_px: float | None = None,
    street_polarity: int | None = None,
    expected_offsets_px: tuple[float, float] | None = None,
    offset_tol_px: float = float("inf"),
    mask: np.ndarray | None = None,
) -> BorderResult:
    """Street borders of a grey image: Canny, HoughLinesP, Algorithm 1, sub-pixel refinement.

    ``direction_hint_rad``: expected border direction (image angle, mod pi); lines further than
    ``config.direction_tol_rad`` from it are not considered. ``width_hint_px``: expected distance of
    the two borders; pairs off by more than ``config.width_tol`` (relative) are not admissible.
    ``street_polarity``, ``expected_offsets_px``, ``offset_tol_px``: see :func:`borders_from_segments`.
    ``mask`` (uint8, nonzero = usable): edges outside it are ignored (e.g. outside the valid part of
    a warped frame).
    """
    edges = canny_edges(gray, config, mask, direction_hint_rad)
    if cv2.countNonZero(edges) < config.algorithm1.retry_length_px:
        return BorderResult(False, NOT_ENOUGH_EDGES, length_threshold_px=config.algorithm1.retry_length_px)
    segments = hough_lines(edges, config.algorithm1.retry_length_px * 0.5, config.hough_max_gap_px,
                           config.hough_votes, config.hough_theta_step_rad)
    return borders_from_segments(segments, gray, config, direction_hint_rad=direction_hint_rad,
                                 width_hint_px=width_hint_px, street_polarity=street_polarity,
                                 expected_offsets_px=expected_offsets_px, offset_tol_px=offset_tol_px)


def line_contrasts(gray_f32: np.ndarray, lines: Sequence[Line], offset_px: float = 2.0,
                   samples: int = 12) -> np.ndarray:
    """Mean grey level on the +normal side minus the -normal side of each line (DN), sampled along it."""
    if not lines:
        return np.zeros(0)
    t = (np.arange(samples) + 0.5) / samples
    p1 = np.array([[ln.x1_px, ln.y1_px] for ln in lines])
    p2 = np.array([[ln.x2_px, ln.y2_px] for ln in lines])
    nv = np.array([[-math.sin(ln.angle_rad), math.cos(ln.angle_rad)] for ln in lines])
    pts = p1[:, None, :] + t[None, :, None] * (p2 - p1)[:, None, :]
    plus = pts + offset_px * nv[:, None, :]
    minus = pts - offset_px * nv[:, None, :]
    both = np.concatenate([plus, minus], axis=1).astype(np.float32)
    vals = cv2.remap(gray_f32, np.ascontiguousarray(both[..., 0]), np.ascontiguousarray(both[..., 1]),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return vals[:, :samples].mean(axis=1) - vals[:, samples:].mean(axis=1)


def band_polarity(a: Line, b: Line, contrast_a: float, contrast_b: float, min_contrast_dn: float = 0.0) -> int:
    """+1 when the band between two parallel lines is darker than outside (a dark street), -1 when it
    is brighter, 0 when the two edges do not bound a band (same sign, or too faint)."""
    lower, _upper, _ang, nbar = ordered_pair(a, b)
    ca = contrast_a * (1.0 if a.normal @ nbar > 0 else -1.0)
    cb = contrast_b * (1.0 if b.normal @ nbar > 0 else -1.0)
    if lower is not a:
        ca, cb = cb, ca
    if min(abs(ca), abs(cb)) < min_contrast_dn:
        return 0
    # Entering the band across the lower line, leaving it across the upper one.
    if ca < 0 < cb:
        return 1
    if cb < 0 < ca:
        return -1
    return 0


def borders_from_segments(
    segments: Sequence[Line],
    gray: np.ndarray | None = None,
    config: BorderConfig = BorderConfig(),
    *,
    direction_hint_rad: float | None = None,
    width_hint_px: float | None = None,
    street_polarity: int | None = None,
    expected_offsets_px: tuple[float, float] | None = None,
    offset_tol_px: float = float("inf"),
) -> BorderResult:
    """Everything of :func:`extract_borders` after Hough (exposed for tests on synthetic segments).

    ``street_polarity`` (needs ``gray``): +1 the carriageway is darker than its borders, -1 brighter,
    0 either but the two lines must bound a band; None: no check (the paper).
    ``expected_offsets_px`` (needs ``direction_hint_rad``): where the prediction puts the two
    borders, as offsets along the normal ``(-sin h, cos h)`` of the hint direction ``h`` (not folded
    by pi); a pair is admissible only with one line within ``offset_tol_px`` of each. Without it a
    longer pair of parallel edges elsewhere in the window (a sidewalk band, a roof) can win.
    """
    lines = list(segments)
    n_segments = len(lines)
    lines = _gated_lines(lines, config, direction_hint_rad)
    g = _refine_image(gray, config) if gray is not None else None
    contrast: dict[int, float] = {}
    if street_polarity is not None and g is not None:
        contrast = {id(ln): float(c) for ln, c in zip(lines, line_contrasts(g, lines), strict=True)}
    hints = _PairHints.of(config, direction_hint_rad, width_hint_px, street_polarity, expected_offsets_px,
                          offset_tol_px, contrast)
    if hints.normal is not None:
        lines = [ln for ln in lines if hints.near_a_border(ln)]
    res = algorithm1(lines, config.algorithm1, hints.pair_ok)
    if not res.ok or res.borders is None:
        return BorderResult(False, res.reason, length_threshold_px=res.length_threshold_px, n_segments=n_segments,
                            n_lines=len(lines), algorithm1=res)
    b1, b2 = res.borders
    if config.refine and g is not None:
        b1, b2, _ = refine_pair(g, b1, b2, half_width_px=config.refine_half_width_px,
                                step_along_px=config.refine_step_px, extend_to_image=config.refine_full_chord)
    b1, b2, ang, _ = ordered_pair(b1, b2)  # border1 = the smaller offset along the common normal
    polarity = 0
    if g is not None:
        ca, cb = line_contrasts(g, [b1, b2])
        polarity = band_polarity(b1, b2, float(ca), float(cb))
    return BorderResult(True, None, b1, b2, ang, line_separation_px(b1, b2), res.length_threshold_px,
                        n_segments, len(lines), res, polarity)


def _gated_lines(lines: list[Line], config: BorderConfig, direction_hint_rad: float | None) -> list[Line]:
    """Hough's segments as Algorithm 1's input: near the hinted direction, collinear pieces merged,
    the longest ``max_lines``."""
    if direction_hint_rad is not None:  # before merging too: merging is quadratic in the lines
        tol = config.direction_tol_rad + config.merge_angle_tol_rad
        lines = [ln for ln in lines if angle_diff_rad(ln.angle_rad, direction_hint_rad) <= tol]
    if config.merge_collinear:
        lines = merge_collinear(lines, config.merge_angle_tol_rad, config.merge_offset_tol_px)
    if direction_hint_rad is not None:
        lines = [ln for ln in lines if angle_diff_rad(ln.angle_rad, direction_hint_rad) <= config.direction_tol_rad]
    if len(lines) > config.max_lines:
        lines = sorted(lines, key=lambda ln: -ln.length_px)[: config.max_lines]
    return lines


@dataclass(frozen=True)
class _PairHints:
    """Which two lines may be the borders of the predicted street (:func:`borders_from_segments`)."""

    config: BorderConfig
    width_px: float | None
    polarity: int | None
    #: With expected offsets: the normal of the hint direction and the two offsets, ascending.
    normal: np.ndarray | None
    offsets_px: tuple[float, float]
    offset_tol_px: float
    contrast: dict[int, float]  # id(line) -> its contrast (with a polarity check)

    @classmethod
    def of(cls, config: BorderConfig, direction_hint_rad: float | None, width_hint_px: float | None,
           street_polarity: int | None, expected_offsets_px: tuple[float, float] | None, offset_tol_px: float,
           contrast: dict[int, float]) -> _PairHints:
        normal, offsets = None, (math.nan, math.nan)
        if expected_offsets_px is not None and direction_hint_rad is not None:
            normal = np.array([-math.sin(direction_hint_rad), math.cos(direction_hint_rad)])
            lo_off, hi_off = sorted(expected_offsets_px)
            offsets = (lo_off, hi_off)
        return cls(config, width_hint_px, street_polarity, normal, offsets, offset_tol_px, contrast)

    def _near(self, ln: Line, target: float) -> bool:
        return abs(float(self.normal @ np.array(ln.midpoint_px)) - target) <= self.offset_tol_px

    def near_a_border(self, ln: Line) -> bool:
        return self._near(ln, self.offsets_px[0]) or self._near(ln, self.offsets_px[1])

    def pair_ok(self, a: Line, b: Line) -> bool:
        """Far enough apart, of the hinted width, each where the prediction puts a kerb, bounding
        a band of the street's polarity."""
        cfg = self.config
        sep = line_separation_px(a, b)
        if sep < cfg.min_separation_px:
            return False
        if self.width_px is not None and abs(sep / self.width_px - 1.0) > cfg.width_tol:
            return False
        if self.normal is not None:
            lo_l, hi_l = order_along(a, b, self.normal)
            if not (self._near(lo_l, self.offsets_px[0]) and self._near(hi_l, self.offsets_px[1])):
                return False
        if self.contrast:
            pol = band_polarity(a, b, self.contrast[id(a)], self.contrast[id(b)], cfg.min_border_contrast_dn)
            if pol == 0 or (self.polarity and pol != self.polarity):
                return False
        return True


# ---------------------------------------------------------------------------------------------
# Eq. 3


@dataclass(frozen=True)
class TemplateModel:
    """A landmark template with its street borders, extracted once.

    Template kerbs are short and broken (a 100 px template of a street with a side street mouth,
    zebra crossings across it), so Hough + Algorithm 1 alone is unreliable there. The street width
    in template pixels is known exactly, so the borders are found by Algorithm 1 with that width
    hint and by a global parallel-pair search (:func:`pair_profile_search`, which gives the start),
    the direction refined from all edges along the street and the offsets sub-pixel along the whole
    chord. ``source`` says whether Algorithm 1 agreed with the pair search; ``ambiguity`` is the pair
    search's runner-up ratio.
    """

    template: np.ndarray
    gsd_m_px: float
    street_width_m: float
    borders: BorderResult
    source: str = "none"
    ambiguity: float = float("nan")

    #: Template pixels are exact: the measured street width must match the known one this closely.
    WIDTH_TOL = 0.08
    #: Algorithm 1's direction within this of the pair search's: the two agree (``source``).
    AGREE_RAD = math.radians(3.0)
    #: The sub-pixel fit may turn the pair this far from the direction of all the street's edges.
    MAX_FIT_TILT_RAD = math.radians(0.5)
    #: The sub-pixel fit's cross-sections: +- this across each border, every this along it (px):
    #: template pixels are exact, and a template's kerbs are short.
    REFINE_HALF_WIDTH_PX = 1.5
    REFINE_STEP_PX = 1.0

    @property
    def ok(self) -> bool:
        return self.borders.ok

    @property
    def width_px(self) -> float:
        return self.street_width_m / self.gsd_m_px

    def border_offsets_from_centre_px(self) -> tuple[float, float]:
        """The two borders' offsets from the template centre along the normal of ``borders.angle_rad``."""
        b = self.borders
        n = np.array([-math.sin(b.angle_rad), math.cos(b.angle_rad)])
        h, w = self.template.shape
        c = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
        return (float(n @ (np.array(b.border1.midpoint_px) - c)), float(n @ (np.array(b.border2.midpoint_px) - c)))

    @classmethod
    def build(cls, template: np.ndarray, gsd_m_px: float, street_width_m: float,
              config: BorderConfig = BorderConfig(), street_polarity: int = 1) -> TemplateModel:
        """Extract the template's borders; the street width in template pixels is known exactly.

        ``street_polarity``: +1 (default) the carriageway is darker than its kerbs (asphalt against
        kerb stones and pavement, true of nearly every orthophoto), -1 brighter, 0 unknown. It
        keeps a sidewalk's outer edge and the stripe ends of a crossing from posing as a street.
        """
        if template.ndim != GREY_NDIM:
            raise ValueError("template must be a single-channel grey image")
        if not gsd_m_px > 0 or not street_width_m > 0:
            raise ValueError("gsd_m_px and street_width_m must be positive")
        tpl = np.ascontiguousarray(template, dtype=np.uint8).copy()
        tpl.setflags(write=False)
        h, w = tpl.shape
        width_px = street_width_m / gsd_m_px
        if width_px >= math.hypot(h, w) - 2:
            raise ValueError(f"street ({width_px:.0f} px) does not fit in the template ({w}x{h} px)")
        cfg = replace(config, width_tol=cls.WIDTH_TOL, refine=False,
                      algorithm1=replace(config.algorithm1, retry_when_no_pair=True))
        alg1 = extract_borders(tpl, cfg, width_hint_px=width_px, street_polarity=street_polarity)
        # 1. Coarse direction and offsets: Algorithm 1 when it agrees with the global pair search.
        th, _r1, _r2, _score, ratio = pair_profile_search(tpl, width_px, polarity=street_polarity)
        # Algorithm 1 is kept as a cross-check only: starting from its angle instead made the fine
        # step below land 0.9 deg off on one of the seven paper templates (measured).
        source = "pair_search+algorithm1" if alg1.ok and angle_diff_rad(alg1.angle_rad, th) < cls.AGREE_RAD \
            else "pair_search"
        # 2. Fine direction from every edge of about that direction (kerbs, markings along the
        #    street, building fronts): the kerbs alone are too short in a template for 0.1 deg.
        th = dominant_orientation_rad(tpl, th)
        # 3. Offsets at that direction, then a sub-pixel fit of the two borders along the chord.
        th, r1, r2, _score, _ = pair_profile_search(tpl, width_px, angles_rad=np.array([th]),
                                                    polarity=street_polarity)
        a_full = line_from_normal_form(th, r1, w, h)
        b_full = line_from_normal_form(th, r2, w, h)
        g_ref = _refine_image(tpl, config)
        fine = {"half_width_px": cls.REFINE_HALF_WIDTH_PX, "step_along_px": cls.REFINE_STEP_PX, "extend_to_image": True}
        ra, rb, n_used = refine_pair(g_ref, a_full, b_full, **fine)
        if n_used == 0 or angle_diff_rad(mean_angle_rad([ra, rb]), th) > cls.MAX_FIT_TILT_RAD:
            # The sub-pixel fit tilted away from the direction of all the street's edges: a short
            # kerb piece next to crossing stripes. Keep the direction, fit the offsets only.
            ra, rb, n_used = refine_pair(g_ref, a_full, b_full, **fine, fix_angle=True)
        if n_used == 0:
            ra, rb = a_full, b_full
        ra, rb, ang, _ = ordered_pair(ra, rb)
        sep = line_separation_px(ra, rb)
        ca, cb = line_contrasts(g_ref, [ra, rb])
        polarity = band_polarity(ra, rb, float(ca), float(cb))
        ok = abs(sep / width_px - 1.0) <= cls.WIDTH_TOL
        res = BorderResult(ok, None if ok else "template_width_mismatch", ra, rb, ang, sep,
                           alg1.length_threshold_px, alg1.n_segments, alg1.n_lines, alg1.algorithm1, polarity)
        return cls(tpl, float(gsd_m_px), float(street_width_m), res, source, ratio)


@dataclass(frozen=True)
class Alignment:
    """Eq. 3: rotation and scale that align a frame with a north-up template.

    ``psi_rad`` rotates frame image vectors onto template image vectors (positive clockwise on the
    screen, since image y points down): ``angle_template = angle_frame + psi``. For a level camera
    whose image row 0 points to the nose (FORMATS.md section 1) and a north-up template, a ground
    direction at azimuth ``a`` has image angle ``a - yaw - 90 deg`` in the frame and ``a - 90 deg``
    in the template, so **psi is the vehicle yaw** (ZYX, 0 = north, clockwise): that is why the
    180 deg ambiguity of undirected borders is resolved with the predicted yaw.

    ``scale_m_px`` is Eq. 3's ``s_est = l_m / l_p`` in metres per frame pixel; ``template_scale``
    the factor that resizes the frame to the template's ground sample distance.
    """

    ok: bool
    reason: str | None
    psi_rad: float
    scale_m_px: float
    width_px: float
    template_scale: float


def align_to_template(
    frame_borders: BorderResult,
    template_borders: BorderResult | TemplateModel,
    street_width_m: float | None = None,
    template_gsd_m_px: float | None = None,
    predicted_yaw_rad: float = 0.0,
) -> Alignment:
    """Eq. 3 from the two border pairs; the 180 deg ambiguity of psi is resolved by the predicted yaw.

    ``frame_borders`` must come from a level (roll/pitch-rectified) view for the scale to be the
    ground scale at the nadir; the rotation is correct either way.
    """
    if isinstance(template_borders, TemplateModel):
        street_width_m = template_borders.street_width_m if street_width_m is None else street_width_m
        template_gsd_m_px = template_borders.gsd_m_px if template_gsd_m_px is None else template_gsd_m_px
        template_borders = template_borders.borders
    if street_width_m is None or template_gsd_m_px is None:
        raise ValueError("street_width_m and template_gsd_m_px are needed")
    if not frame_borders.ok:
        return Alignment(False, frame_borders.reason or "no_borders", float("nan"), float("nan"), float("nan"),
                         float("nan"))
    if not template_borders.ok:
        return Alignment(False, "template_has_no_borders", float("nan"), float("nan"), float("nan"), float("nan"))
    # psi = atan(m2) - atan(m1), template minus frame, modulo pi; pick the branch nearest the prediction.
    psi = nearest_branch_rad(template_borders.angle_rad - frame_borders.angle_rad, predicted_yaw_rad)
    l_p = frame_borders.width_px
    s_est = street_width_m / l_p
    return Alignment(True, None, psi, s_est, l_p, s_est / template_gsd_m_px)
