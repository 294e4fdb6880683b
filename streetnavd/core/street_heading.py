"""Heading from any street segment: the kerbs of a mapped street measure the vehicle's heading.

The paper aligns a frame with a landmark template by the slope of the street borders (Eq. 3:
``psi = atan(m2) - atan(m1)``); the template is only there to say which way its street runs. A
street map says that for every street: wherever the camera sees a mapped street's kerbs (Canny,
probabilistic Hough and Algorithm 1, as at the landmarks), the angle between them and the map's
centre line is the heading error, far from any landmark. VO carries the heading between
landmarks and drifts by tenths of a degree per keyframe (the ground is not flat, roofs are not
ground); at 100 m a degree over a 100 m leg is 1.7 m across the track. This measurement has no
drift: a kerb's direction is good to about 0.1 deg (tests/unit/test_borders_rendered.py).

The kerbs' distance apart, against the map's width, is also the image scale there: the height
above that street (``height_from_width_m``, fused with the baro by
streetnavd.core.ground_height). It gives no position: which of the parallel kerbs of a grid is seen is
left to the landmark fixes. The street map is optional (mission ``streets``); a street the map
does not hold, or kerbs that disagree with every mapped street near the estimate by more than
the gate, give no measurement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from streetnavd.core.borders import BorderConfig, extract_borders
from streetnavd.core.geometry import CameraModel, nearest_branch_rad, wrap_angle_rad
from streetnavd.core.street_map import StreetMap, StreetSegment
from streetnavd.core.vision_geometry import (
    LevelView,
    body_level_offset,
    frame_footprint_mask,
    frame_polygon,
)

NO_STREET = "no_street"  # no mapped street in view
NO_BORDERS = "no_borders"  # Algorithm 1 found no kerb pair of a mapped street
OUTSIDE_GATE = "outside_gate"  # kerbs found, but not within the gate of the predicted heading
WIDTH_MISMATCH = "width_mismatch"
AMBIGUOUS = "ambiguous"  # a wide search's kerbs that another mapped street would explain as well


@dataclass(frozen=True)
class StreetHeadingConfig:
    borders: BorderConfig = field(default_factory=BorderConfig)
    #: |measured - predicted heading| above this: not a measurement (another street, a wrong pair).
    gate_rad: float = math.radians(2.5)
    #: Kerbs may be this far (m) beyond the position uncertainty from where the map puts them.
    offset_margin_m: float = 4.0
    #: At most this many (direction, width) candidates are tried per frame, nearest first.
    max_candidates: int = 2
    #: A frame tries this often (every n-th frame handed in).
    every_n_frames: int = 2
    #: Lower than this (m, baro) the footprint holds too little street: no measurement.
    min_alt_m: float = 5.0
    #: The levelled frame's outline, taken this far inside its edge pixels, is masked with a
    #: line this wide (px): the warp's border is itself an edge (as LandmarkConfig's).
    frame_inset_px: float = 1.0
    frame_edge_mask_px: int = 7
    #: Two mapped segments closer than this in direction and in relative width are one candidate.
    same_direction_rad: float = math.radians(1.0)
    same_width_ratio: float = 0.1
    #: The width gate (BorderConfig.width_tol) widens by this many of the height's standard
    #: deviations (measure's ``alt_sigma_m``) relative to the height. 0 (the default): kerbs 12 %
    #: off the predicted width are another pair, not a measurement (a widened gate let a wrong
    #: pair 15 % off in along a whole street; streetnavd.core.ground_height).
    width_sigma_gate: float = 0.0
    max_width_tol: float = 0.25
    #: With a heading search (measure's ``yaw_search_rad``): lines and edge pixels are taken this
    #: much beyond the search (the kerbs' own direction error, as LandmarkConfig.take_off's 2 deg).
    search_pad_rad: float = math.radians(2.0)


@dataclass(frozen=True)
class StreetHeading:
    ok: bool
    reason: str | None
    yaw_rad: float = float("nan")  # the vehicle heading the kerbs imply
    street: str | None = None
    residual_rad: float = float("nan")  # measured minus predicted heading
    #: The height above the street from its kerbs' distance apart and the map's width (m).
    height_from_width_m: float = float("nan")


class StreetHeadingMeter:
    """Measures the heading from mapped streets' kerbs in level frames; see the module docstring."""

    def __init__(self, camera: CameraModel, street_map: StreetMap, config: StreetHeadingConfig | None = None):
        self.camera = camera
        self.map = street_map
        self.config = config or StreetHeadingConfig()
        self._frames = 0
        half_diag_px = 0.5 * math.hypot(camera.width_px, camera.height_px)
        self._reach_factor = half_diag_px / camera.fx_px  # footprint half-diagonal per metre of height

    def due(self) -> bool:
        """Counts the frame; True on every ``every_n_frames``-th."""
        self._frames += 1
        return (self._frames - 1) % max(1, self.config.every_n_frames) == 0

    def measure(self, image: np.ndarray, roll_rad: float, pitch_rad: float, yaw_rad_predicted: float,
                alt_m: float, north_m: float, east_m: float, sigma_m: float,
                alt_sigma_m: float = 0.0,
                body_rates_rad_s: tuple[float, float, float] | None = None,
                view: LevelView | None = None, yaw_search_rad: float = 0.0) -> StreetHeading:
        """``yaw_search_rad`` > 0: the predicted heading may be this far off (a compass not measured
        for a while): the kerbs are looked for within that of the predicted direction, and the
        heading gate is as wide."""
        cam, cfg = self.camera, self.config
        if not (alt_m > cfg.min_alt_m and math.isfinite(yaw_rad_predicted) and math.isfinite(north_m)
                and math.isfinite(east_m)):
            return StreetHeading(False, NO_STREET)
        reach_m = alt_m * self._reach_factor
        near = self.map.near(north_m, east_m, reach_m)
        cands = self._candidates(near)
        if not cands:
            return StreetHeading(False, NO_STREET)
        gsd = alt_m / cam.fx_px
        if view is None:  # lens and rolling shutter: one resampling
            view = LevelView(cam, roll_rad, pitch_rad, body_rates_rad_s)
        h_lvl = view.h_lvl
        level = view.warp(image, np.eye(3), (cam.width_px, cam.height_px), border_mode=cv2.BORDER_REPLICATE)
        mask = frame_footprint_mask(level.shape, frame_polygon(cam, h_lvl, inset_px=cfg.frame_inset_px),
                                    cfg.frame_edge_mask_px)
        reason = NO_BORDERS
        width_tol = min(cfg.max_width_tol, cfg.borders.width_tol + cfg.width_sigma_gate * max(0.0, alt_sigma_m) / alt_m)
        b_cfg = cfg.borders if width_tol == cfg.borders.width_tol else replace(cfg.borders, width_tol=width_tol)
        gate_rad, turn_tol_px = cfg.gate_rad, 0.0
        if yaw_search_rad > 0.0:
            wide = yaw_search_rad + cfg.search_pad_rad
            b_cfg = replace(b_cfg, direction_tol_rad=max(b_cfg.direction_tol_rad, wide),
                            edge_direction_tol_rad=max(b_cfg.edge_direction_tol_rad, wide))
            gate_rad = max(gate_rad, yaw_search_rad)
            # A turned line through the footprint moves along the hint's normal by up to this.
            turn_tol_px = math.sin(yaw_search_rad) * 0.5 * math.hypot(cam.width_px, cam.height_px)
        for seg in cands[: cfg.max_candidates]:
            # Eq. 3 read backwards: a street of azimuth a runs at image angle a - yaw - 90 deg.
            theta = (seg.azimuth_rad - yaw_rad_predicted - math.pi / 2) % math.pi
            d_f = np.array([math.cos(theta), math.sin(theta)])
            n_f = np.array([-d_f[1], d_f[0]])
            fwd, right = body_level_offset(seg.north0_m - north_m, seg.east0_m - east_m, yaw_rad_predicted)
            on_centre = np.array([cam.cx_px + right / gsd, cam.cy_px - fwd / gsd])
            c = float(n_f @ on_centre)
            half_w = 0.5 * seg.width_m / gsd
            tol = (3.0 * sigma_m + cfg.offset_margin_m) / gsd + turn_tol_px
            borders = extract_borders(level, b_cfg, direction_hint_rad=theta,
                                      width_hint_px=seg.width_m / gsd, street_polarity=1,
                                      expected_offsets_px=(c - half_w, c + half_w), offset_tol_px=tol, mask=mask)
            if not borders.ok:
                continue
            if abs(borders.width_px * gsd / seg.width_m - 1.0) > width_tol:
                reason = WIDTH_MISMATCH
                continue
            # Eq. 3: the border slope against the street's azimuth is the heading, modulo pi.
            yaw = nearest_branch_rad(seg.azimuth_rad - math.pi / 2 - borders.angle_rad, yaw_rad_predicted)
            residual = wrap_angle_rad(yaw - yaw_rad_predicted)
            if abs(residual) > gate_rad:
                reason = OUTSIDE_GATE
                continue
            if yaw_search_rad > 0.0 and self._ambiguous(seg, borders.angle_rad, yaw_rad_predicted, gate_rad, near):
                reason = AMBIGUOUS
                continue
            return StreetHeading(True, None, yaw, seg.name, residual, seg.width_m * cam.fx_px / borders.width_px)
        return StreetHeading(False, reason)

    def _ambiguous(self, seg: StreetSegment, angle_rad: float, yaw_rad_predicted: float, gate_rad: float,
                   near: list[StreetSegment]) -> bool:
        """Kerbs at image angle ``angle_rad`` that another mapped street in view, of another
        direction, would explain within the gate as well: with a wide search that is no
        measurement (seed 15, a compass 8 deg off: a diagonal's kerbs taken 17 deg off for the
        crossing avenue's turned the heading 17 deg the wrong way)."""
        for other in near:
            if abs(math.remainder(other.azimuth_rad - seg.azimuth_rad, math.pi)) < self.config.same_direction_rad:
                continue
            yaw = nearest_branch_rad(other.azimuth_rad - math.pi / 2 - angle_rad, yaw_rad_predicted)
            if abs(wrap_angle_rad(yaw - yaw_rad_predicted)) <= gate_rad:
                return True
        return False

    def _candidates(self, segs: list[StreetSegment]) -> list[StreetSegment]:
        """One segment per (direction, width): the nearest of each, nearest first (``segs`` are)."""
        cfg = self.config
        out: list[StreetSegment] = []
        for s in segs:
            same = any(abs(math.remainder(s.azimuth_rad - o.azimuth_rad, math.pi)) < cfg.same_direction_rad
                       and abs(s.width_m / o.width_m - 1.0) < cfg.same_width_ratio for o in out)
            if not same:
                out.append(s)
        return out
