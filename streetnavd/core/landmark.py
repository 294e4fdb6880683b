"""Landmark fixes: street borders align the frame with the template, NCC finds it, checks vet it.

Paper section 5.2. Near a waypoint the frame is

1. levelled with the autopilot's roll and pitch (a pure-rotation homography; the level view has a
   single ground scale and its principal point is the nadir, so no tilt correction is left for
   later: the image centre of a tilted frame is *not* the point under the vehicle);
2. searched for the landmark street's borders (Canny + HoughLinesP + Algorithm 1) in the band of
   the level view where the prediction puts the template's kerbs, with the direction and width the
   prediction implies (:mod:`streetnavd.core.borders`); Eq. 3 gives psi (the yaw) and s_est;
3. rotated by psi and scaled by s_est to the template's north-up grid over the search window
   that the predicted covariance implies (one ``warpPerspective``);
4. correlated with the template (``cv2.matchTemplate``, TM_CCOEFF_NORMED), the peak refined to
   sub-pixel, the scale refined by the correlation itself (half resolution, 3-point parabolas);
5. turned into the vehicle's NED position and vetted.

After an accepted fix the next frames may be aligned with what that fix measured (heading offset
of the AHRS, scale against the baro) instead of their own borders; Algorithm 1 runs again every
few frames and after any rejection (``LandmarkConfig.reuse_alignment``, :meth:`LandmarkMatcher.match`).

Every rejection is named (``LandmarkFix.reason``): ``no_borders``, ``scale_implausible`` (Eq. 3
scale, or the refined one, against the barometric altitude), ``peak_weak``, ``peak_not_unique`` (a
separate second peak too close to the first, and, both refined, not leaving at least
``min_residual_ratio`` times as much of the template unexplained), ``innovation_gate`` (too far from the prediction for
the combined covariance), ``outside_search_window`` (the peak on the window's edge: the landmark
may lie beyond the window, so the navigator widens the search), ``not_in_view`` (the predicted
template footprint is not (enough) in the frame: nothing to search, nothing to widen),
``template_has_no_borders`` and ``bad_input``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from streetnavd.core.appearance import method as appearance_method
from streetnavd.core.appearance import represent
from streetnavd.core.borders import (
    Alignment,
    BorderConfig,
    BorderResult,
    TemplateModel,
    align_to_template,
    extract_borders,
)
from streetnavd.core.geometry import CameraModel
from streetnavd.core.vision_geometry import (
    body_level_offset,
    frame_polygon,
    levelling_homography,
    points_in_convex_polygon,
    rotation_2d,
)

NO_BORDERS = "no_borders"
SCALE_IMPLAUSIBLE = "scale_implausible"
PEAK_WEAK = "peak_weak"
PEAK_NOT_UNIQUE = "peak_not_unique"
INNOVATION_GATE = "innovation_gate"
OUTSIDE_SEARCH_WINDOW = "outside_search_window"
NOT_IN_VIEW = "not_in_view"
TEMPLATE_HAS_NO_BORDERS = "template_has_no_borders"
BAD_INPUT = "bad_input"

REASONS = (NO_BORDERS, SCALE_IMPLAUSIBLE, PEAK_WEAK, PEAK_NOT_UNIQUE, INNOVATION_GATE, OUTSIDE_SEARCH_WINDOW,
           NOT_IN_VIEW, TEMPLATE_HAS_NO_BORDERS, BAD_INPUT)


@dataclass(frozen=True)
class LandmarkConfig:
    """Landmark matcher parameters (distances in metres on the ground unless named ``_px``)."""

    borders: BorderConfig = field(default_factory=BorderConfig)
    #: What template and frame are compared by (streetnavd.core.appearance): "orientation" (of the
    #: gradient: survives a map capture's other tone curve, sun and sensor) or "intensity" (the
    #: paper's NCC of grey levels; its gates were min_score 0.88, heading_only_min_score 0.93,
    #: calibrated on same-image matches). The score gates below are for "orientation".
    appearance: str = "orientation"
    # Search window: k sigma of the predicted position, within [min, max].
    search_sigma: float = 3.0
    search_min_radius_m: float = 2.0
    search_max_radius_m: float = 16.0
    border_margin_m: float = 6.0  # extra ground around the template + window for the border search
    border_offset_margin_m: float = 2.0  # kerbs may lie this much beyond the search radius from prediction
    min_visible_fraction: float = 0.92  # of the template footprint inside the frame
    # Integrity checks.
    scale_tol: float = 0.08  # |s_est / s_baro - 1|
    # Also correlate at the baro scale when Eq. 3 is this far from it and its own peak is weak.
    second_scale_above: float = 0.02
    #: Calibrated across the map gap (tools/calibrate_gates.py --seeds 0 --trials 30 --map-gap
    #: season: the stress campaign's frames against map-capture templates, every gate open): true
    #: matches (within 1.5 m) score p5 0.66, p50 0.80; wrong ones (beyond 3 m: look-alike places,
    #: far from any landmark) at most 0.41. With intensity the two overlapped (true p5 0.57, wrong
    #: max 0.74). The bar sits between, 0.14 above the worst wrong match.
    min_score: float = 0.55  # the appearance's peak (after refinement)
    max_second_ratio: float = 0.9  # separate second peak / main peak
    #: ... unless, both refined, the main peak fits far better: 1 - NCC is the share of the
    #: template's energy a match leaves unexplained, so a second peak leaving this many times
    #: more of it is no rival, however close the raw scores were as a ratio (seed 7's wp5, a
    #: crossing whose stripes also match a metre off: 0.96-0.995 against 0.88-0.91 once both
    #: are refined; tests/unit/test_landmark_uniqueness.py).
    #: Look-alike places (0.86 against 0.83) stay ambiguous. 0: the ratio alone.
    min_residual_ratio: float = 3.0
    peak_exclusion_px: int = 4  # template pixels around the peak that belong to it
    gate_chi2: float = 13.8  # 2 dof, 99.9 %
    # Refinement of rotation and scale by the correlation (steps of the 3-point parabola fits).
    refine: bool = True
    refine_rotation_step_rad: float = math.radians(0.75)
    refine_scale_step: float = 0.015
    refine_margin_px: int = 3
    #: A rotation step as well. Eq. 3's psi carries the template's own border direction error
    #: (measured on the 160 templates of the 20 paper seeds: median 0.1 deg, but 1.3 deg at p90),
    #: the correlation's rotation does not: seed 10's accepted fixes, heading error p90 0.65 ->
    #: 0.12 deg with it.
    refine_rotation: bool = True
    #: A peak that is not unique (two places match) still measures the heading: refine the
    #: rotation at the best peak and report it as ``heading_only`` when it scores at least
    #: ``heading_only_min_score``. The bar is higher than for a fix: with no uniqueness to guard
    #: it, a look-alike place matched 2.4 deg off at 0.88-0.89 (seed 10's take-off crossing),
    #: the true heading at 0.97-0.98.
    heading_from_ambiguous_peak: bool = True
    heading_only_min_score: float = 0.70
    refine_fine_scale: bool = False  # a third, finer scale step (measured: no gain in fix error)
    refine_max_gain: float = 0.25  # below min_score by more than this before refining: weak at once
    # After an accepted fix, align the next frames with the AHRS yaw and baro scale corrected by it
    # (see LandmarkMatcher.match); Algorithm 1 still runs on every borders_every-th frame.
    reuse_alignment: bool = True
    #: No borders found: align with the predicted heading and the baro scale (refined by the
    #: correlation) instead of giving up. The paper needs the kerbs for the alignment; the
    #: autopilot's heading, corrected by the fixes, is good to a degree or so.
    align_by_prediction: bool = True
    #: ... and correlate over headings within this of the prediction (0: only the prediction).
    #: The take-off template searches (see take_off). Waypoints do not: searching +-3 deg made
    #: the stress campaign's fixes without kerbs better (seed 1 "true" frames, 2 deg heading
    #: error: max 0.86 -> 0.28 m, 60 -> 72 accepted) but the 20-seed closed loop no better (rms
    #: median 0.82 -> 0.87 m, max median 1.87 -> 1.92 m; seed 7 3.3 -> 5.5 m), in flight the
    #: predicted heading is good to a few tenths of a degree.
    prediction_yaw_search_rad: float = 0.0
    prediction_yaw_step_rad: float = math.radians(1.5)
    borders_every: int = 5
    reuse_max_frames: int = 10
    reuse_second_yaw_above_rad: float = math.radians(0.3)  # see LandmarkMatcher._match
    # Fix uncertainty model.
    match_sigma_px: float = 0.6  # correlation peak, template pixels
    attitude_sigma_rad: float = math.radians(0.3)  # roll/pitch error -> nadir error alt * sigma
    scale_sigma: float = 0.01  # relative, on the offset from the nadir
    yaw_sigma_rad: float = math.radians(0.3)  # on the offset from the nadir

    def __post_init__(self) -> None:
        if not 0 < self.min_score < 1 or not 0 < self.max_second_ratio <= 1:
            raise ValueError("min_score and max_second_ratio are correlation ratios in (0, 1)")
        if self.search_min_radius_m > self.search_max_radius_m:
            raise ValueError("search_min_radius_m > search_max_radius_m")

    #: The take-off template's heading search (see :meth:`take_off`).
    TAKE_OFF_YAW_SEARCH_RAD = math.radians(20.0)

    @classmethod
    def take_off(cls, **overrides) -> LandmarkConfig:
        """For the take-off template: the heading the vehicle was set down with is known only to
        a few degrees, and a compass is often off in flight by more than on the ground (motor
        currents): frames without kerbs search the heading +-20 deg, and the kerbs are looked for
        as far off the predicted direction. With +-6 deg, an 8 deg in-flight compass error
        (``sim --compass-bias-deg 8``, seed 0) gave no fix at any waypoint and 23 m rms; with
        +-20 deg the climb measures it (learnt offset -9.2 deg) and the flight ends at 1.76 m rms
        (15 deg: 42.5 -> 3.37 m)."""
        search = cls.TAKE_OFF_YAW_SEARCH_RAD
        return cls(**{"prediction_yaw_search_rad": search,
                      "borders": BorderConfig(direction_tol_rad=search + math.radians(2.0)), **overrides})


@dataclass(frozen=True)
class LandmarkFix:
    """An absolute position of the vehicle from one frame, or the reason there is none."""

    accepted: bool
    reason: str | None
    north_m: float = float("nan")  # vehicle (the nadir, not the image centre)
    east_m: float = float("nan")
    cov_ne_m2: np.ndarray = field(default_factory=lambda: np.full((2, 2), np.nan))
    yaw_rad: float = float("nan")  # vehicle yaw implied by the alignment (Eq. 3 psi, refined by NCC)
    alt_from_scale_m: float = float("nan")  # height above the landmark from the image scale (Eq. 3, NCC-refined)
    alt_from_borders_m: float = float("nan")  # the same from Eq. 3's s_est alone
    score: float = float("nan")  # NCC peak
    second_score: float = float("nan")  # best NCC outside the peak's exclusion zone
    psi_borders_rad: float = float("nan")  # Eq. 3 psi from the borders alone
    scale_m_px: float = float("nan")  # Eq. 3 s_est (metres per level-view pixel)
    width_px: float = float("nan")  # Eq. 3 l_p
    search_radius_m: float = float("nan")
    innovation_ne_m: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    mahalanobis2: float = float("nan")
    aligned_by: str | None = None  # "borders" (Algorithm 1 + Eq. 3 on this frame) or "previous_fix"
    borders: BorderResult | None = field(default=None, repr=False)
    #: A rejected frame whose rotation is still a measurement: the template matched well in two
    #: places (a symmetric crossing, a look-alike), and both agree on the street directions, so
    #: ``yaw_rad`` (refined by the correlation) is the vehicle heading even though the position
    #: is not known. See LandmarkConfig.heading_from_ambiguous_peak.
    heading_only: bool = False

    @property
    def position_ne_m(self) -> np.ndarray:
        return np.array([self.north_m, self.east_m])


def separate_peak(res: np.ndarray, iy: int, ix: int, exclusion_px: int, valley: float = 0.9,
                  candidates: int = 8) -> tuple[float, int, int]:
    """Highest *separate* peak of a correlation surface besides the main one at (iy, ix):
    (value, row, column), value -1 if there is none. Used in flight and by planning's scores.

    A separate peak is a local maximum outside ``exclusion_px`` of the main peak with a valley
    between them: somewhere on the straight path from the main peak the correlation drops below
    ``valley`` times the candidate's value. Ripples on the main peak's shoulder or along its ridge
    (a street correlates with itself when shifted along its kerbs) are not separate peaks; a
    repeated structure (a second crossing, a stripe pattern shifted by one stripe) is.
    """
    local_max = cv2.compare(res, cv2.dilate(res, np.ones((3, 3), np.uint8)), cv2.CMP_GE)
    local_max[max(0, iy - exclusion_px): iy + exclusion_px + 1, max(0, ix - exclusion_px): ix + exclusion_px + 1] = 0
    ys, xs = np.nonzero(local_max)
    if ys.size == 0:
        return -1.0, -1, -1
    vals = res[ys, xs]
    order = np.argsort(-vals)[:candidates]
    for k in order:
        y, x, v = int(ys[k]), int(xs[k]), float(vals[k])
        n = max(abs(y - iy), abs(x - ix)) + 1
        py = np.rint(np.linspace(iy, y, n)).astype(int)
        px = np.rint(np.linspace(ix, x, n)).astype(int)
        if float(res[py, px].min()) < valley * v:
            return v, y, x
    return -1.0, -1, -1


def _parabola_peak(ym: float, y0: float, yp: float) -> tuple[float, float]:
    """Vertex (offset in steps, value) of the parabola through (-1, ym), (0, y0), (1, yp)."""
    den = ym - 2.0 * y0 + yp
    if den >= 0:
        return 0.0, y0
    off = 0.5 * (ym - yp) / den
    off = max(-1.0, min(1.0, off))
    return off, y0 - 0.25 * (ym - yp) * off


@dataclass
class FrameAlignment:
    """Steps 1-2 of a match (levelled frame, borders, Eq. 3), or the reason they stopped."""

    image: np.ndarray
    cov: np.ndarray
    reason: str | None = None
    alignment: Alignment | None = None
    borders: BorderResult | None = None
    h_lvl: np.ndarray | None = None
    gsd_baro: float = float("nan")
    d_n: float = float("nan")  # waypoint minus predicted position, north (m)
    d_e: float = float("nan")
    radius_m: float = float("nan")  # search window radius
    roi_origin_px: tuple[int, int] = (0, 0)  # of the border search window in the level view
    wp_level_px: tuple[float, float] = (float("nan"), float("nan"))  # predicted waypoint in the level view
    valid_poly: np.ndarray | None = None  # the frame's outline in the level view


class LandmarkMatcher:
    """Absolute fixes near one waypoint whose landmark is a north-up template (FORMATS.md section 1)."""

    def __init__(
        self,
        camera: CameraModel,
        template: np.ndarray,
        template_gsd_m_px: float,
        street_width_m: float,
        waypoint_north_m: float,
        waypoint_east_m: float,
        config: LandmarkConfig = LandmarkConfig(),
    ):
        if template.ndim != 2 or template.shape[0] < 16 or template.shape[1] < 16:
            raise ValueError("template must be a grey image of at least 16x16 px")
        self.camera = camera
        self.config = config
        self.model = TemplateModel.build(template, template_gsd_m_px, street_width_m, config.borders)
        self.template = self.model.template
        self._template_half = cv2.pyrDown(self.template)
        self._method = appearance_method(config.appearance)
        self._tpl_repr = represent(self.template, config.appearance)
        self._tpl_half_repr = represent(self._template_half, config.appearance)
        g = np.linspace(-0.5, 0.5, 5)
        gx, gy = np.meshgrid(g * self.template.shape[1], g * self.template.shape[0])
        self._footprint_grid = np.stack([gx.ravel(), gy.ravel()], axis=1)  # template px about its centre
        self.gsd_t = float(template_gsd_m_px)
        self.street_width_m = float(street_width_m)
        self.waypoint_ne = (float(waypoint_north_m), float(waypoint_east_m))
        self.reset()
        self._undistort_maps = None
        if camera.has_distortion:
            k = camera.k_matrix
            self._undistort_maps = cv2.initUndistortRectifyMap(
                k, np.asarray(camera.dist, dtype=np.float64), None, k, (camera.width_px, camera.height_px),
                cv2.CV_16SC2)

    # ------------------------------------------------------------------------------------------

    def align(
        self,
        image: np.ndarray,
        roll_rad: float,
        pitch_rad: float,
        yaw_rad_predicted: float,
        alt_m: float,
        predicted_north_m: float,
        predicted_east_m: float,
        predicted_cov_ne_m2: np.ndarray,
    ) -> FrameAlignment:
        """Steps 1 and 2: level the frame, find the landmark street's borders, Eq. 3."""
        fa = self._prepare(image, roll_rad, pitch_rad, yaw_rad_predicted, alt_m, predicted_north_m,
                           predicted_east_m, predicted_cov_ne_m2)
        if fa.reason is None:
            self._find_borders(fa, yaw_rad_predicted)
        return fa

    def _prepare(self, image, roll_rad, pitch_rad, yaw_rad_predicted, alt_m, predicted_north_m, predicted_east_m,
                 predicted_cov_ne_m2) -> FrameAlignment:
        """Step 1: level the frame, place the prediction in it, check the template is in view."""
        cam, cfg = self.camera, self.config
        if image.ndim != 2 or image.shape != (cam.height_px, cam.width_px) or image.dtype != np.uint8:
            raise ValueError(f"expected a {cam.width_px}x{cam.height_px} uint8 grey frame, got {image.shape} "
                             f"{image.dtype}")
        cov = np.asarray(predicted_cov_ne_m2, dtype=np.float64).reshape(2, 2)
        fa = FrameAlignment(image=image, cov=cov)
        if not (alt_m > 1.0 and np.all(np.isfinite(cov)) and math.isfinite(yaw_rad_predicted)
                and math.isfinite(predicted_north_m) and math.isfinite(predicted_east_m)):
            fa.reason = BAD_INPUT
            return fa
        if not self.model.ok:
            fa.reason = TEMPLATE_HAS_NO_BORDERS
            return fa
        if self._undistort_maps is not None:
            fa.image = cv2.remap(image, self._undistort_maps[0], self._undistort_maps[1], cv2.INTER_LINEAR)
        cx, cy = cam.cx_px, cam.cy_px
        gsd_baro = alt_m / cam.fx_px
        fa.gsd_baro = gsd_baro
        fa.h_lvl = h_lvl = levelling_homography(cam, roll_rad, pitch_rad)
        valid_poly = frame_polygon(cam, h_lvl, inset_px=1.0)

        # Where the prediction puts the waypoint in the level view, and how far it may be off.
        fa.d_n = self.waypoint_ne[0] - predicted_north_m
        fa.d_e = self.waypoint_ne[1] - predicted_east_m
        fwd, right = body_level_offset(fa.d_n, fa.d_e, yaw_rad_predicted)
        u_wp, v_wp = cx + right / gsd_baro, cy - fwd / gsd_baro
        sigma_m = math.sqrt(max(0.0, float(np.linalg.eigvalsh(0.5 * (cov + cov.T))[-1])))
        fa.radius_m = min(cfg.search_max_radius_m, max(cfg.search_min_radius_m, cfg.search_sigma * sigma_m))

        # The template footprint (rotated by the predicted yaw) must be in view.
        if self._visible_fraction(u_wp, v_wp, yaw_rad_predicted, gsd_baro, valid_poly) < cfg.min_visible_fraction:
            fa.reason = NOT_IN_VIEW
        fa.wp_level_px = (u_wp, v_wp)
        fa.valid_poly = valid_poly
        return fa

    def _find_borders(self, fa: FrameAlignment, yaw_rad_predicted: float) -> None:
        """Step 2: the landmark street's borders in the level view (Algorithm 1 with hints), Eq. 3."""
        cfg = self.config
        u_wp, v_wp = fa.wp_level_px
        valid_poly, gsd_baro, h_lvl, radius_m = fa.valid_poly, fa.gsd_baro, fa.h_lvl, fa.radius_m
        th, tw = self.template.shape
        half_t_m = 0.5 * math.hypot(th, tw) * self.gsd_t
        # 2. Borders in the level view around the predicted template (Algorithm 1 with hints).
        # Expected direction (Eq. 3 read backwards) and, from the template's kerb offsets about its
        # centre, where each kerb should run (level-view offsets along the normal n_f); the
        # position may be off by the search radius, so each kerb lies within offset_tol of that.
        expected_dir = self.model.borders.angle_rad - yaw_rad_predicted
        d_f = np.array([math.cos(expected_dir), math.sin(expected_dir)])
        n_f = np.array([-d_f[1], d_f[0]])
        scale_t = self.gsd_t / gsd_baro
        base = float(n_f @ np.array([u_wp, v_wp]))
        offs_abs = sorted(base + o * scale_t for o in self.model.border_offsets_from_centre_px())
        offset_tol_px = (radius_m + cfg.border_offset_margin_m) / gsd_baro
        # Only the band that can hold the two kerbs is searched: the part of the window around
        # the template between the two offset ranges (plus a few pixels for the edge operators).
        half_roi_px = (half_t_m + radius_m + cfg.border_margin_m) / gsd_baro
        reach = 2.0 * half_roi_px
        lo, hi = offs_abs[0] - offset_tol_px - 4.0, offs_abs[1] + offset_tol_px + 4.0
        centre_t = float(d_f @ np.array([u_wp, v_wp]))
        band = np.array([o * n_f + t * d_f for o, t in ((lo, centre_t - reach), (lo, centre_t + reach),
                                                         (hi, centre_t + reach), (hi, centre_t - reach))])
        x0 = max(math.floor(u_wp - half_roi_px), math.floor(valid_poly[:, 0].min()), math.floor(band[:, 0].min()))
        y0 = max(math.floor(v_wp - half_roi_px), math.floor(valid_poly[:, 1].min()), math.floor(band[:, 1].min()))
        x1 = min(math.ceil(u_wp + half_roi_px), math.ceil(valid_poly[:, 0].max()), math.ceil(band[:, 0].max()))
        y1 = min(math.ceil(v_wp + half_roi_px), math.ceil(valid_poly[:, 1].max()), math.ceil(band[:, 1].max()))
        if x1 - x0 < 32 or y1 - y0 < 32:
            fa.reason = NOT_IN_VIEW
            return
        shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
        roi = cv2.warpPerspective(fa.image, shift @ h_lvl, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                  borderMode=cv2.BORDER_REPLICATE)
        mask = np.zeros(roi.shape, np.uint8)
        poly_roi = np.round((valid_poly - [x0, y0]) * 16).astype(np.int32)
        cv2.fillConvexPoly(mask, poly_roi, 255, cv2.LINE_8, 4)
        cv2.polylines(mask, [poly_roi], True, 0, 7, cv2.LINE_8, 4)
        band_mask = np.zeros(roi.shape, np.uint8)
        cv2.fillConvexPoly(band_mask, np.round((band - [x0, y0]) * 16).astype(np.int32), 255, cv2.LINE_8, 4)
        cv2.bitwise_and(mask, band_mask, dst=mask)
        shift_off = float(n_f @ np.array([x0, y0]))
        offs = (offs_abs[0] - shift_off, offs_abs[1] - shift_off)
        borders = extract_borders(roi, cfg.borders, direction_hint_rad=expected_dir,
                                  width_hint_px=self.street_width_m / gsd_baro,
                                  street_polarity=self.model.borders.polarity, expected_offsets_px=offs,
                                  offset_tol_px=offset_tol_px, mask=mask)
        fa.roi_origin_px = (x0, y0)
        fa.borders = borders
        if not borders.ok:
            fa.reason = NO_BORDERS
            return
        fa.alignment = align_to_template(borders, self.model, predicted_yaw_rad=yaw_rad_predicted)

    def reset(self) -> None:
        """Forget the alignment learnt from the last fix (the next frame runs Algorithm 1)."""
        self._calibration: tuple[float, float] | None = None  # (yaw offset rad, scale / baro scale)
        self._since_borders = 0
        self._since_fix = 0
        self._offset_confirmed = False  # the learnt heading offset beat the bare prediction once

    def match(
        self,
        image: np.ndarray,
        roll_rad: float,
        pitch_rad: float,
        yaw_rad_predicted: float,
        alt_m: float,
        predicted_north_m: float,
        predicted_east_m: float,
        predicted_cov_ne_m2: np.ndarray,
    ) -> LandmarkFix:
        """One frame -> a vetted fix or a named rejection (see the module docstring).

        After an accepted fix the matcher keeps what it learnt about the autopilot: the heading
        offset (fix yaw minus predicted yaw) and the ratio of the image scale to the baro scale.
        With ``config.reuse_alignment`` the next frames are aligned with those (AHRS yaw and baro
        corrected by the last fix) instead of their own borders, and Algorithm 1 + Eq. 3 runs again
        on every ``borders_every``-th frame, after any rejection, and once the last fix is more than
        ``reuse_max_frames`` frames old. Every frame still passes all correlation checks. The
        prediction may be the raw AHRS yaw or an estimator's heading that already applies the fixes'
        yaw: when they differ the correlation picks (see ``reuse_second_yaw_above_rad``). Call
        :meth:`reset` when a new approach to the landmark starts.
        """
        fix = self._match(image, roll_rad, pitch_rad, yaw_rad_predicted, alt_m, predicted_north_m,
                          predicted_east_m, predicted_cov_ne_m2)
        yaw_aligned = fix.yaw_rad
        if fix.aligned_by in ("prediction", "heading_search"):
            if not fix.accepted and fix.reason in (OUTSIDE_SEARCH_WINDOW, PEAK_WEAK):
                # Nothing matched without kerbs to align on: the kerbs were the problem, not the
                # prediction (no widening of the search for this).
                fix = dataclasses.replace(fix, reason=NO_BORDERS)
            elif fix.accepted and fix.aligned_by == "prediction":
                # A heading started from the prediction is not a measurement of it: not for learning.
                fix = dataclasses.replace(fix, yaw_rad=float("nan"))
        if fix.accepted:
            self._calibration = (math.remainder(yaw_aligned - yaw_rad_predicted, 2 * math.pi),
                                 fix.alt_from_scale_m / alt_m)
            self._since_fix = 0
        else:
            self._since_fix += 1
            if fix.aligned_by == "previous_fix":
                self._calibration = None  # a calibrated frame failed: measure the borders again
        return fix

    def _match(self, image, roll_rad, pitch_rad, yaw_rad_predicted, alt_m, predicted_north_m, predicted_east_m,
               predicted_cov_ne_m2) -> LandmarkFix:
        cfg = self.config
        fa = self._prepare(image, roll_rad, pitch_rad, yaw_rad_predicted, alt_m, predicted_north_m,
                           predicted_east_m, predicted_cov_ne_m2)
        if fa.reason is not None:
            return LandmarkFix(False, fa.reason, search_radius_m=fa.radius_m)
        image, h_lvl, gsd_baro, cov = fa.image, fa.h_lvl, fa.gsd_baro, fa.cov
        d_n, d_e, radius_m = fa.d_n, fa.d_e, fa.radius_m
        f = self.camera.fx_px
        th, tw = self.template.shape
        reuse = (cfg.reuse_alignment and self._calibration is not None and self._since_fix < cfg.reuse_max_frames
                 and self._since_borders + 1 < cfg.borders_every)
        if reuse:
            yaw_offset, scale_ratio = self._calibration
            psi, s_est = yaw_rad_predicted + yaw_offset, gsd_baro * scale_ratio
            self._since_borders += 1
            common = {"search_radius_m": radius_m, "aligned_by": "previous_fix"}
        else:
            self._since_borders = 0
            self._offset_confirmed = False
            self._find_borders(fa, yaw_rad_predicted)
            if fa.alignment is None and not (cfg.align_by_prediction and fa.reason == NO_BORDERS):
                return LandmarkFix(False, fa.reason, search_radius_m=fa.radius_m, borders=fa.borders)
        if not reuse and fa.alignment is None:
            # No kerbs in this frame (trees, cars, shadow, a wide junction): align with the predicted
            # heading and the baro scale, let the correlation refine both; every check still applies.
            psi, s_est = yaw_rad_predicted, gsd_baro
            common = {"search_radius_m": radius_m, "aligned_by": "prediction", "borders": fa.borders}
        elif not reuse:
            psi, s_est = fa.alignment.psi_rad, fa.alignment.scale_m_px
            common = {"psi_borders_rad": psi, "scale_m_px": s_est, "width_px": fa.alignment.width_px,
                      "alt_from_borders_m": s_est * f, "alt_from_scale_m": s_est * f, "search_radius_m": radius_m,
                      "borders": fa.borders, "aligned_by": "borders"}
            if abs(s_est / gsd_baro - 1.0) > cfg.scale_tol:
                return LandmarkFix(False, SCALE_IMPLAUSIBLE, yaw_rad=psi, **common)

        # 3-4. Warp to the template grid over the search window and correlate.
        r_px = math.ceil(radius_m / self.gsd_t)
        nu_wp = np.array([d_e, -d_n]) / self.gsd_t  # predicted template centre, north-up px from the nadir
        fill = float(cv2.mean(image)[0])
        if common["aligned_by"] == "prediction" and cfg.prediction_yaw_search_rad > 0:
            psi, searched = self._search_heading(image, h_lvl, psi, s_est, nu_wp, r_px, fill)
            if searched:
                common["aligned_by"] = "heading_search"
        score, peak, res, origin = self._correlate(image, h_lvl, psi, s_est, nu_wp, r_px, fill)
        if (common["aligned_by"] == "borders" and cfg.prediction_yaw_search_rad > 0 and res is not None
                and score < cfg.min_score):
            # Kerbs found but a weak peak: Eq. 3's psi carries the template's border direction
            # error (a degree or more on wide, striped crossings). Search the heading around it.
            psi_s, searched = self._search_heading(image, h_lvl, psi, s_est, nu_wp, r_px, fill)
            if searched:
                alt = self._correlate(image, h_lvl, psi_s, s_est, nu_wp, r_px, fill)
                if alt[2] is not None and alt[0] > score:
                    score, peak, res, origin = alt
                    psi = psi_s
                    common["aligned_by"] = "heading_search"
        s_warp = s_est
        if (not reuse and abs(s_est / gsd_baro - 1.0) > cfg.second_scale_above and res is not None
                and score < cfg.min_score):
            # Borders a few percent off the barometric scale: a kerb and a crossing's stripe ends, or
            # the baro is off. Let the correlation decide between the two scales.
            alt = self._correlate(image, h_lvl, psi, gsd_baro, nu_wp, r_px, fill)
            if alt[2] is not None and alt[0] > score:
                score, peak, res, origin = alt
                s_warp = gsd_baro
        if (reuse and not self._offset_confirmed and abs(psi - yaw_rad_predicted) > cfg.reuse_second_yaw_above_rad
                and res is not None):
            # The learnt heading offset is right if the prediction is the raw AHRS yaw; if the
            # estimator has already applied the last fix's yaw, the prediction itself is. Let the
            # correlation decide once per calibration (no double correction).
            alt = self._correlate(image, h_lvl, yaw_rad_predicted, s_est, nu_wp, r_px, fill)
            if alt[2] is not None and alt[0] > score:
                score, peak, res, origin = alt
                psi = yaw_rad_predicted
            else:
                self._offset_confirmed = True
        if res is None:
            return LandmarkFix(False, OUTSIDE_SEARCH_WINDOW, yaw_rad=psi, **common)
        iy, ix = peak
        if ix in (0, res.shape[1] - 1) or iy in (0, res.shape[0] - 1):
            return LandmarkFix(False, OUTSIDE_SEARCH_WINDOW, yaw_rad=psi, score=score, **common)
        second, iy2, ix2 = separate_peak(res, iy, ix, cfg.peak_exclusion_px)
        scores = {"score": score, "second_score": second}
        if score < cfg.min_score - cfg.refine_max_gain:  # refinement cannot lift it over the bar
            return LandmarkFix(False, PEAK_WEAK, yaw_rad=psi, **scores, **common)
        s_est = s_warp
        dx, _ = _parabola_peak(res[iy, ix - 1], res[iy, ix], res[iy, ix + 1])
        dy, _ = _parabola_peak(res[iy - 1, ix], res[iy, ix], res[iy + 1, ix])
        centre_nu = origin + np.array([ix + dx, iy + dy]) + (np.array([tw, th]) - 1) / 2.0
        refined = None
        if second > cfg.max_second_ratio * score:
            if not cfg.refine:
                return LandmarkFix(False, PEAK_NOT_UNIQUE, yaw_rad=psi, **scores, **common)
            refined = self._refine(image, h_lvl, psi, s_est, centre_nu, fill, score, rotate=True)
            psi_r, s_r, _c, score_r = refined
            clear = False
            if cfg.min_residual_ratio > 0:
                # Refine the rival too (same start), then compare what each leaves unexplained.
                centre2 = origin + np.array([ix2, iy2], dtype=np.float64) + (np.array([tw, th]) - 1) / 2.0
                second_r = self._refine(image, h_lvl, psi, s_est, centre2, fill, second, rotate=True)[3]
                scores["second_score"] = second_r
                clear = (1.0 - second_r) >= cfg.min_residual_ratio * (1.0 - score_r)
            if not clear:
                if not cfg.heading_from_ambiguous_peak:
                    return LandmarkFix(False, PEAK_NOT_UNIQUE, yaw_rad=psi, **scores, **common)
                # Where is ambiguous, which way is not: the rotation the correlation settles on at
                # the best peak is the heading (the look-alike place has the same street directions).
                ok = score_r >= cfg.heading_only_min_score and abs(s_r / gsd_baro - 1.0) <= cfg.scale_tol
                return LandmarkFix(False, PEAK_NOT_UNIQUE, yaw_rad=psi_r if ok else psi, heading_only=ok,
                                   score=score_r, second_score=scores["second_score"], **common)

        if refined is not None:
            psi, s_est, centre_nu, score = refined
        elif cfg.refine:
            psi, s_est, centre_nu, score = self._refine(image, h_lvl, psi, s_est, centre_nu, fill, score,
                                                        rotate=common["aligned_by"] in ("prediction",
                                                                                         "heading_search"))
        scores["score"] = score
        if score < cfg.min_score:
            return LandmarkFix(False, PEAK_WEAK, yaw_rad=psi, **scores, **common)
        if abs(s_est / gsd_baro - 1.0) > cfg.scale_tol:  # the correlation's scale disagrees with the baro
            common.update(alt_from_scale_m=s_est * f)
            return LandmarkFix(False, SCALE_IMPLAUSIBLE, yaw_rad=psi, **scores, **common)
        # 5. Vehicle position: the waypoint sits at centre_nu (north-up px, x east / y south) from the nadir.
        off_e, off_s = centre_nu * self.gsd_t
        north = self.waypoint_ne[0] + off_s
        east = self.waypoint_ne[1] - off_e
        offset_m = math.hypot(off_e, off_s)
        var = ((cfg.match_sigma_px * self.gsd_t) ** 2 + (alt_m * cfg.attitude_sigma_rad) ** 2
               + (offset_m * cfg.scale_sigma) ** 2 + (offset_m * cfg.yaw_sigma_rad) ** 2)
        r_fix = np.eye(2) * var
        innov = np.array([north - predicted_north_m, east - predicted_east_m])
        s_mat = cov + r_fix
        try:
            d2 = float(innov @ np.linalg.solve(s_mat, innov))
        except np.linalg.LinAlgError:
            d2 = float("inf")
        common.update(alt_from_scale_m=s_est * f)
        fix = {"north_m": north, "east_m": east, "cov_ne_m2": r_fix, "yaw_rad": psi, "innovation_ne_m": innov,
               "mahalanobis2": d2, **scores, **common}
        fix["score"] = score
        if d2 > cfg.gate_chi2:
            return LandmarkFix(False, INNOVATION_GATE, **fix)
        return LandmarkFix(True, None, **fix)

    # ------------------------------------------------------------------------------------------

    def _visible_fraction(self, u: float, v: float, yaw: float, gsd: float, poly: np.ndarray) -> float:
        """Fraction of a 5x5 grid over the template footprint (at the predicted place) inside the frame."""
        pts = self._footprint_grid @ (rotation_2d(-yaw).T * (self.gsd_t / gsd)) + (u, v)
        return float(points_in_convex_polygon(pts, poly).mean())

    def _warp(self, psi: float, scale_m_px: float, origin_nu: np.ndarray, h_lvl: np.ndarray) -> np.ndarray:
        """Homography frame px -> patch px: level view, about the nadir, rotated by psi, to template GSD."""
        cam = self.camera
        a = np.eye(3)
        a[:2, :2] = (scale_m_px / self.gsd_t) * rotation_2d(psi)
        a[:2, 2] = -a[:2, :2] @ np.array([cam.cx_px, cam.cy_px]) - origin_nu
        return a @ h_lvl

    def _correlate(self, image, h_lvl, psi, s_est, nu_wp, r_px, fill):
        th, tw = self.template.shape
        size = (tw + 2 * r_px, th + 2 * r_px)
        origin = nu_wp - (np.array(size, dtype=np.float64) - 1) / 2.0
        patch = cv2.warpPerspective(image, self._warp(psi, s_est, origin, h_lvl), size, flags=cv2.INTER_LINEAR,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=fill)
        res = cv2.matchTemplate(represent(patch, self.config.appearance), self._tpl_repr, self._method)
        if res.size == 0:
            return -1.0, (0, 0), None, origin
        _, score, _, loc = cv2.minMaxLoc(res)
        return float(score), (loc[1], loc[0]), res, origin

    def _score_at(self, image, h_lvl, psi, s, centre_nu, fill, margin, half: bool = False) -> tuple[float, np.ndarray]:
        """Best NCC and its sub-pixel template centre with the template near ``centre_nu``.

        ``half``: on the half-resolution grid (``image`` must then be pre-smoothed, the template is
        its pyrDown): four times fewer pixels, enough to compare trial rotations and scales.
        """
        th, tw = self.template.shape
        step = 2.0 if half else 1.0
        tpl = self._template_half if half else self.template
        tpl_repr = self._tpl_half_repr if half else self._tpl_repr
        origin = np.round(centre_nu - (np.array([tw, th]) - 1) / 2.0) - margin * step
        size = (tpl.shape[1] + 2 * margin, tpl.shape[0] + 2 * margin)
        h = self._warp(psi, s, origin, h_lvl)
        if half:
            h = np.diag([0.5, 0.5, 1.0]) @ h
        patch = cv2.warpPerspective(image, h, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                    borderValue=fill)
        res = cv2.matchTemplate(represent(patch, self.config.appearance), tpl_repr, self._method)
        _, score, _, loc = cv2.minMaxLoc(res)
        ix, iy = loc
        dx = dy = 0.0
        val = float(score)
        if 0 < ix < res.shape[1] - 1:
            dx, vx = _parabola_peak(res[iy, ix - 1], res[iy, ix], res[iy, ix + 1])
            val = max(val, vx)
        if 0 < iy < res.shape[0] - 1:
            dy, vy = _parabola_peak(res[iy - 1, ix], res[iy, ix], res[iy + 1, ix])
            val = max(val, vy)
        return val, origin + step * np.array([ix + dx, iy + dy]) + (np.array([tw, th]) - 1) / 2.0

    def _search_heading(self, image, h_lvl, psi0, s, nu_wp, r_px, fill) -> tuple[float, bool]:
        """Correlate over headings psi0 +- prediction_yaw_search_rad; the best by a parabola.

        Returns (heading, True) when the best lies inside the range (a measurement of the
        heading), else (the best of the range, False).
        """
        cfg = self.config
        step = cfg.prediction_yaw_step_rad
        n = max(1, round(cfg.prediction_yaw_search_rad / step))
        cands = [psi0 + k * step for k in range(-n, n + 1)]
        scores = []
        for p in cands:
            sc, _peak, res, _origin = self._correlate(image, h_lvl, p, s, nu_wp, r_px, fill)
            scores.append(sc if res is not None else -1.0)
        k = int(np.argmax(scores))
        if 0 < k < len(cands) - 1:
            off, _ = _parabola_peak(scores[k - 1], scores[k], scores[k + 1])
            return cands[k] + max(-1.0, min(1.0, off)) * step, True
        return cands[k], False

    def _refine(self, image, h_lvl, psi, s, centre_nu, fill, score, rotate: bool = False):
        """Scale and rotation from the correlation itself: coordinate steps with 3-point parabolas.

        Each trial warps a patch a few pixels larger than the template at the trial rotation and
        scale and takes its best sub-pixel NCC, on the half-resolution grid (the trials compare
        whole-template agreement, which does not need full resolution). Rotation and scale act
        about the nadir, so a trial also moves the expected template centre. A step whose parabola
        vertex falls outside its bracket moves one step that way and tries again. The result is
        scored once more at full resolution for the position.
        """
        cfg = self.config
        m = cfg.refine_margin_px
        smooth = cv2.GaussianBlur(image, (5, 5), 1.0)
        cur_val, cur_c = self._score_at(smooth, h_lvl, psi, s, centre_nu, fill, m, half=True)
        cur_psi, cur_s = psi, s

        def trial(p: float, sc: float) -> tuple[float, np.ndarray]:
            c_pred = rotation_2d(p - cur_psi) @ cur_c * (sc / cur_s)
            return self._score_at(smooth, h_lvl, p, sc, c_pred, fill, m, half=True)

        stages = [("scale", cfg.refine_scale_step * 2.0)]
        if cfg.refine_rotation or rotate:
            stages.append(("rot", cfg.refine_rotation_step_rad))
        if cfg.refine_fine_scale:
            stages.append(("scale", cfg.refine_scale_step * 0.6))
        for kind, step in stages:
            for _attempt in range(2):
                if kind == "scale":
                    lo, hi = trial(cur_psi, cur_s * (1 - step)), trial(cur_psi, cur_s * (1 + step))
                else:
                    lo, hi = trial(cur_psi - step, cur_s), trial(cur_psi + step, cur_s)
                off, _ = _parabola_peak(lo[0], cur_val, hi[0])
                if abs(off) < 0.999 or max(lo[0], hi[0]) <= cur_val:
                    new_psi = cur_psi + (off * step if kind == "rot" else 0.0)
                    new_s = cur_s * (1 + off * step) if kind == "scale" else cur_s
                    val, c = trial(new_psi, new_s)
                    if val >= cur_val:
                        cur_psi, cur_s, cur_val, cur_c = new_psi, new_s, val, c
                    break
                # Still climbing: move to the better neighbour and bracket again.
                better = hi if hi[0] > lo[0] else lo
                sign = 1.0 if better is hi else -1.0
                if kind == "scale":
                    cur_s = cur_s * (1 + sign * step)
                else:
                    cur_psi = cur_psi + sign * step
                cur_val, cur_c = better
        # Full resolution at the refined rotation and scale; keep the unrefined answer if better.
        c_pred = rotation_2d(cur_psi - psi) @ centre_nu * (cur_s / s)
        final, c_final = self._score_at(image, h_lvl, cur_psi, cur_s, c_pred, fill, m)
        first, c_first = self._score_at(image, h_lvl, psi, s, centre_nu, fill, m) if final < score else (-1.0, None)
        if c_first is not None and first > final:
            return psi, s, c_first, first
        return cur_psi, cur_s, c_final, final
