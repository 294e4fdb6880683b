"""Landmark fixes: street borders align the frame with the template, NCC finds it, checks vet it.

Paper section 5.2. Near a waypoint the frame is

1. levelled with the autopilot's roll and pitch (a pure-rotation homography; the level view has a
   single ground scale and its principal point is the nadir, so no tilt correction is left for
   later: the image centre of a tilted frame is *not* the point under the vehicle);
2. searched for the landmark street's borders (Canny + HoughLinesP + Algorithm 1) in the band of
   the level view where the prediction puts the template's kerbs, with the direction and width the
   prediction implies (:mod:`streetnavd.core.borders`); Eq. 3 gives psi (the yaw) and s_est;
3. rotated by psi and scaled by s_est to the template's north-up grid over the search window
   that the predicted covariance implies (one resampling of the raw frame, lens and rolling
   shutter included: :class:`streetnavd.core.vision_geometry.LevelView`);
4. correlated with the template in the appearance both go through (:mod:`streetnavd.core.appearance`:
   gradient orientation, TM_CCORR_NORMED; or grey levels, the paper's NCC), the peak refined to
   sub-pixel, the scale refined by the correlation itself (half resolution, 3-point parabolas);
5. turned into the vehicle's NED position and vetted.

:meth:`LandmarkMatcher._match` is that pipeline, one method per step: ``_prepare`` (predict, level),
``_start_alignment`` (borders + Eq. 3, or the last fix's alignment), ``_ncc_search``,
``_check_peak``, ``_refine_and_rank`` (refinement, uniqueness), ``_vetted_fix`` (integrity gates,
position, innovation gate).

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

from streetnavd.core.appearance import Correlation, represent
from streetnavd.core.appearance import method as appearance_method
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
    GREY_NDIM,
    LevelView,
    body_level_offset,
    frame_footprint_mask,
    frame_polygon,
    points_in_convex_polygon,
    require_grey_frame,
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
    #: Widening (level-view px) of the band searched for kerbs, either side: the support of the
    #: edge operators (Canny's Sobel and hysteresis) reaches this far past a kerb.
    border_band_pad_px: float = 4.0
    #: A border search window narrower than this (level-view px, either side) holds no kerb pair
    #: long enough for the Hough transform: the landmark counts as not in view.
    border_roi_min_px: int = 32
    #: Width (level-view px) of the line masked along the levelled frame's outline: the warp's
    #: border is itself an edge, and Canny/Hough would take it for a kerb.
    frame_edge_mask_px: int = 7
    min_visible_fraction: float = 0.92  # of the template footprint inside the frame
    #: Sample points per side of the grid over the template footprint that ``min_visible_fraction``
    #: counts (5 x 5: a fraction in steps of 4 %).
    visibility_grid: int = 5
    frame_inset_px: float = 1.0  # the frame's outline is taken this far inside its edge pixels
    min_alt_m: float = 1.0  # a baro height below this is no input (the ground scale is alt / f)
    # Integrity checks.
    scale_tol: float = 0.08  # |s_est / s_baro - 1|, with the height above the ground known
    #: ... widened by this many of the height's standard deviations (match's ``alt_sigma_m``, from
    #: streetnavd.core.ground_height): over hills the baro scale is only as good as that height.
    scale_sigma_gate: float = 3.0
    max_scale_tol: float = 0.25  # however uncertain the height: a scale further off is no match
    # Also correlate at the baro scale when Eq. 3 is this far from it and its own peak is weak.
    second_scale_above: float = 0.02
    #: Calibrated on both a simulated and a real map gap, every gate open: tools/calibrate_gates.py
    #: --seeds 0-2 --trials 30 --map-gap season (map format 2: the map's own texture) gives true
    #: matches (within 1.5 m) p5 0.34, p50 0.58 and wrong ones (beyond 3 m: look-alike places, far
    #: from any landmark) at most 0.44; tools/calibrate_real.py --trials 250 (the OrthoLoC pair:
    #: frames rendered from the flight day's tile, templates from the survey map) true p5 0.23,
    #: p50 0.40, look-alikes along the same road at most 0.38. The bar is 0.04 above the worst
    #: wrong match of either (0.55 before, calibrated on the simulator's gentler map format 1,
    #: accepted 4 % of the real true matches; 0.48 accepts 19 % of them, 47 % of the simulated).
    min_score: float = 0.48  # the appearance's peak (after refinement)
    #: With the bar that low a crisp map (``--map-gap none``: templates cut from the very image) lets
    #: look-alike crossings through on uniqueness alone: seed 0's stress campaign, 0.49-0.54 at
    #: second/main 0.86-0.88, 280-400 m off. At 0.8 none passes; true matches lose 1 % (both gaps).
    max_second_ratio: float = 0.8  # separate second peak / main peak
    #: ... unless, both refined, the main peak fits far better: 1 - NCC is the share of the
    #: template's energy a match leaves unexplained, so a second peak leaving this many times
    #: more of it is no rival, however close the raw scores were as a ratio (seed 7's wp5, a
    #: crossing whose stripes also match a metre off: 0.96-0.995 against 0.88-0.91 once both
    #: are refined; tests/unit/test_landmark_uniqueness.py).
    #: Look-alike places (0.86 against 0.83) stay ambiguous. 0: the ratio alone.
    min_residual_ratio: float = 3.0
    #: A rival this close to the peak (m on the ground) is no other place: the template shifted by
    #: one period of a repeated pattern (a zebra crossing's stripes, a row of parking bays). Seed
    #: 8's take-off crossing matches 1.0 m off at 0.45 against 0.53 at every height and prediction,
    #: so it never gave a fix. Such a peak is accepted when no rival further away stands near it,
    #: and its covariance grows by the rival's offset (outer product): the fix may be one period
    #: off, and says so. 0: every close rival rejects, as before.
    near_rival_max_m: float = 1.5
    peak_exclusion_px: int = 4  # template pixels around the peak that belong to it
    gate_chi2: float = 13.8  # 2 dof, 99.9 %
    # Refinement of rotation and scale by the correlation (steps of the 3-point parabola fits).
    refine: bool = True
    refine_rotation_step_rad: float = math.radians(0.75)
    refine_scale_step: float = 0.015
    refine_margin_px: int = 3
    #: Anti-aliasing before the half-resolution trials of the refinement: a Gaussian of this
    #: kernel (px, odd) and sigma (frame px), about the half-band of a 2:1 decimation.
    half_res_blur_px: int = 5
    half_res_blur_sigma_px: float = 1.0
    #: A parabola vertex outside its bracket (the score still climbing) moves the bracket one step
    #: that way at most this many times per coordinate: the start is within a step or two.
    refine_max_moves: int = 1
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
    TAKE_OFF_YAW_SEARCH_RAD = math.radians(30.0)

    @classmethod
    def take_off(cls, **overrides) -> LandmarkConfig:
        """For the take-off template: the heading the vehicle was set down with is known only to
        a few degrees, and a compass is often off in flight by more than on the ground (motor
        currents): frames without kerbs search the heading +-30 deg, and the kerbs are looked for
        as far off the predicted direction. With +-6 deg, an 8 deg in-flight compass error
        (``sim --compass-bias-deg 8``, seed 0) gave no fix at any waypoint and 23 m rms; with
        +-20 deg the climb measures it (learnt offset -9.2 deg) and the flight ends at 1.76 m rms
        (15 deg: 42.5 -> 3.37 m). +-30 deg: at 15 deg the ground alignment's own error came on
        top (seeds 1 and 3: 21.4 and 20.7 deg off in the climb, past +-20)."""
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
    #: The part of ``cov_ne_m2`` (per axis, m^2) that every fix of these seconds shares: the
    #: autopilot's roll/pitch error times the height moves all of them alike (estimator's consider state).
    common_var_m2: float = 0.0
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


#: |vertex offset| (in steps) below which a parabola's vertex counts as inside its bracket
#: (:func:`_parabola_peak` clamps it to +-1).
_VERTEX_INSIDE = 0.999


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
    view: LevelView | None = None  # the raw frame's way into the level view (lens, rolling shutter)
    gsd_baro: float = float("nan")
    scale_tol: float = float("nan")  # |s / s_baro - 1| admitted (LandmarkConfig.scale_tol, widened)
    d_n: float = float("nan")  # waypoint minus predicted position, north (m)
    d_e: float = float("nan")
    radius_m: float = float("nan")  # search window radius
    roi_origin_px: tuple[int, int] = (0, 0)  # of the border search window in the level view
    wp_level_px: tuple[float, float] = (float("nan"), float("nan"))  # predicted waypoint in the level view
    valid_poly: np.ndarray | None = None  # the frame's outline in the level view


@dataclass(frozen=True)
class _KerbBand:
    """Step 2's search area: where the prediction puts the template's kerbs in the level view."""

    direction_rad: float  # expected kerb direction in the level view
    normal: np.ndarray  # unit normal to it
    offsets_px: tuple[float, float]  # expected kerb offsets along ``normal`` (level-view px), ascending
    offset_tol_px: float  # how far each kerb may lie from its expected offset
    corners: np.ndarray  # (4, 2) the band's corners in the level view
    roi: tuple[int, int, int, int]  # x0, y0, x1, y1: the window searched, inside the frame


@dataclass
class _Window:
    """Where step 4 looks: the frame, its levelling, and the window about the predicted template centre."""

    image: np.ndarray
    view: LevelView
    nu_wp: np.ndarray  # predicted template centre, north-up template px from the nadir
    r_px: int  # search radius, template px
    fill: float  # grey level given to what lies outside the frame
    gsd_baro: float  # the baro's ground scale, m per level-view px
    scale_tol: float  # |s / gsd_baro - 1| admitted
    smooth: np.ndarray | None = None  # the frame pre-smoothed for half-resolution trials (once per frame)


@dataclass
class _Start:
    """Steps 2-3: the rotation and scale the window is warped at, and what every fix from it carries."""

    psi: float
    s_est: float
    reuse: bool  # aligned with the last fix's calibration
    info: dict  # LandmarkFix fields common to every outcome from here on


@dataclass
class _Peak:
    """Step 4: the correlation surface over the window and its best peak."""

    window: _Window
    psi: float
    s_warp: float  # the scale the surface was warped at
    score: float
    loc: tuple[int, int]  # (row, column) of the peak in ``res``
    res: np.ndarray | None
    origin: np.ndarray  # of the surface, north-up template px from the nadir


@dataclass(frozen=True)
class _Ranked:
    """Step 5: the refined peak that stands alone."""

    psi: float
    s_est: float
    centre_nu: np.ndarray
    scores: dict
    #: A close rival's offset (north, east m) from the peak (LandmarkConfig.near_rival_max_m), else None.
    rival_ne_m: np.ndarray | None = None


class LandmarkMatcher:
    """Absolute fixes near one waypoint whose landmark is a north-up template (FORMATS.md section 1)."""

    #: A smaller template holds no street with its kerbs (and its half-resolution copy is 8 px).
    MIN_TEMPLATE_PX = 16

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
        if template.ndim != GREY_NDIM or min(template.shape) < self.MIN_TEMPLATE_PX:
            n = self.MIN_TEMPLATE_PX
            raise ValueError(f"template must be a grey image of at least {n}x{n} px")
        self.camera = camera
        self.config = config
        self.model = TemplateModel.build(template, template_gsd_m_px, street_width_m, config.borders)
        self.template = self.model.template
        self._template_half = cv2.pyrDown(self.template)
        self._method = appearance_method(config.appearance)
        self._tpl_repr = represent(self.template, config.appearance)
        self._tpl_half_repr = represent(self._template_half, config.appearance)
        self._correlations: dict[tuple[bool, int, int], Correlation] = {}  # (half, patch h, w): template spectra
        g = np.linspace(-0.5, 0.5, config.visibility_grid)
        gx, gy = np.meshgrid(g * self.template.shape[1], g * self.template.shape[0])
        self._footprint_grid = np.stack([gx.ravel(), gy.ravel()], axis=1)  # template px about its centre
        self.gsd_t = float(template_gsd_m_px)
        self.street_width_m = float(street_width_m)
        self.waypoint_ne = (float(waypoint_north_m), float(waypoint_east_m))
        self.reset()

    # ------------------------------------------------------------------------------------------

    def _prepare(self, image, roll_rad, pitch_rad, yaw_rad_predicted, alt_m, predicted_north_m, predicted_east_m,
                 predicted_cov_ne_m2, alt_sigma_m: float = 0.0,
                 body_rates_rad_s: tuple[float, float, float] | None = None,
                 view: LevelView | None = None) -> FrameAlignment:
        """Step 1: level the frame, place the prediction in it, check the template is in view."""
        cam, cfg = self.camera, self.config
        require_grey_frame(image, cam)
        cov = np.asarray(predicted_cov_ne_m2, dtype=np.float64).reshape(2, 2)
        fa = FrameAlignment(image=image, cov=cov)
        if not (alt_m > cfg.min_alt_m and np.all(np.isfinite(cov)) and math.isfinite(yaw_rad_predicted)
                and math.isfinite(predicted_north_m) and math.isfinite(predicted_east_m)):
            fa.reason = BAD_INPUT
            return fa
        if not self.model.ok:
            fa.reason = TEMPLATE_HAS_NO_BORDERS
            return fa
        cx, cy = cam.cx_px, cam.cy_px
        gsd_baro = alt_m / cam.fx_px
        fa.gsd_baro = gsd_baro
        fa.scale_tol = min(cfg.max_scale_tol,
                           math.hypot(cfg.scale_tol, cfg.scale_sigma_gate * max(0.0, alt_sigma_m) / alt_m))
        fa.view = view if view is not None else LevelView(cam, roll_rad, pitch_rad, body_rates_rad_s)
        fa.h_lvl = h_lvl = fa.view.h_lvl
        valid_poly = frame_polygon(cam, h_lvl, inset_px=cfg.frame_inset_px)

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
        band = self._kerb_band(fa, yaw_rad_predicted)
        x0, y0, x1, y1 = band.roi
        if x1 - x0 < cfg.border_roi_min_px or y1 - y0 < cfg.border_roi_min_px:
            fa.reason = NOT_IN_VIEW
            return
        shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
        roi = fa.view.warp(fa.image, shift, (x1 - x0, y1 - y0), border_mode=cv2.BORDER_REPLICATE)
        mask = self._border_mask(roi.shape, fa.valid_poly, band.corners, x0, y0)
        shift_off = float(band.normal @ np.array([x0, y0]))
        offs = (band.offsets_px[0] - shift_off, band.offsets_px[1] - shift_off)
        # Kerbs at a width off the hint by what the height's uncertainty allows (and the usual tolerance).
        b_cfg = cfg.borders
        if fa.scale_tol > cfg.scale_tol:
            b_cfg = dataclasses.replace(b_cfg, width_tol=b_cfg.width_tol + fa.scale_tol - cfg.scale_tol)
        borders = extract_borders(roi, b_cfg, direction_hint_rad=band.direction_rad,
                                  width_hint_px=self.street_width_m / fa.gsd_baro,
                                  street_polarity=self.model.borders.polarity, expected_offsets_px=offs,
                                  offset_tol_px=band.offset_tol_px, mask=mask)
        fa.roi_origin_px = (x0, y0)
        fa.borders = borders
        if not borders.ok:
            fa.reason = NO_BORDERS
            return
        fa.alignment = align_to_template(borders, self.model, predicted_yaw_rad=yaw_rad_predicted)

    def _kerb_band(self, fa: FrameAlignment, yaw_rad_predicted: float) -> _KerbBand:
        """Where the prediction puts the template's kerbs in the level view, and the window to search.

        Expected direction (Eq. 3 read backwards) and, from the template's kerb offsets about its
        centre, where each kerb should run (level-view offsets along the normal); the position may
        be off by the search radius, so each kerb lies within ``offset_tol_px`` of that. Only the
        band that can hold the two kerbs is searched: the part of the window around the template
        between the two offset ranges (plus ``border_band_pad_px`` for the edge operators).
        """
        cfg = self.config
        u_wp, v_wp = fa.wp_level_px
        valid_poly, gsd_baro, radius_m = fa.valid_poly, fa.gsd_baro, fa.radius_m
        th, tw = self.template.shape
        half_t_m = 0.5 * math.hypot(th, tw) * self.gsd_t
        expected_dir = self.model.borders.angle_rad - yaw_rad_predicted
        d_f = np.array([math.cos(expected_dir), math.sin(expected_dir)])
        n_f = np.array([-d_f[1], d_f[0]])
        scale_t = self.gsd_t / gsd_baro
        base = float(n_f @ np.array([u_wp, v_wp]))
        offs_abs = sorted(base + o * scale_t for o in self.model.border_offsets_from_centre_px())
        offset_tol_px = (radius_m + cfg.border_offset_margin_m) / gsd_baro
        half_roi_px = (half_t_m + radius_m + cfg.border_margin_m) / gsd_baro
        reach = 2.0 * half_roi_px
        pad = cfg.border_band_pad_px
        lo, hi = offs_abs[0] - offset_tol_px - pad, offs_abs[1] + offset_tol_px + pad
        centre_t = float(d_f @ np.array([u_wp, v_wp]))
        band = np.array([o * n_f + t * d_f for o, t in ((lo, centre_t - reach), (lo, centre_t + reach),
                                                         (hi, centre_t + reach), (hi, centre_t - reach))])
        x0 = max(math.floor(u_wp - half_roi_px), math.floor(valid_poly[:, 0].min()), math.floor(band[:, 0].min()))
        y0 = max(math.floor(v_wp - half_roi_px), math.floor(valid_poly[:, 1].min()), math.floor(band[:, 1].min()))
        x1 = min(math.ceil(u_wp + half_roi_px), math.ceil(valid_poly[:, 0].max()), math.ceil(band[:, 0].max()))
        y1 = min(math.ceil(v_wp + half_roi_px), math.ceil(valid_poly[:, 1].max()), math.ceil(band[:, 1].max()))
        return _KerbBand(expected_dir, n_f, (offs_abs[0], offs_abs[1]), offset_tol_px, band, (x0, y0, x1, y1))

    def _border_mask(self, shape: tuple[int, int], valid_poly: np.ndarray, band: np.ndarray, x0: int,
                     y0: int) -> np.ndarray:
        """The pixels of the border search window to look at: inside the frame, off its outline
        (``frame_edge_mask_px``), inside the kerb band."""
        mask = frame_footprint_mask(shape, valid_poly, self.config.frame_edge_mask_px, (x0, y0))
        band_mask = np.zeros(shape, np.uint8)
        cv2.fillConvexPoly(band_mask, np.round((band - [x0, y0]) * 16).astype(np.int32), 255, cv2.LINE_8, 4)
        cv2.bitwise_and(mask, band_mask, dst=mask)
        return mask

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
        alt_sigma_m: float = 0.0,
        body_rates_rad_s: tuple[float, float, float] | None = None,
        view: LevelView | None = None,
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
        :meth:`reset` when a new approach to the landmark starts. ``alt_sigma_m``: how well
        ``alt_m`` (the height above the ground) is known; the scale checks widen with it.
        ``body_rates_rad_s``: the gyros' (p, q, r) at the frame's time, for a rolling shutter
        (``camera.readout_s`` > 0: each row levelled at its own attitude, :class:`LevelView`).
        """
        fix = self._match(image, roll_rad, pitch_rad, yaw_rad_predicted, alt_m, predicted_north_m,
                          predicted_east_m, predicted_cov_ne_m2, alt_sigma_m, body_rates_rad_s, view)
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
               predicted_cov_ne_m2, alt_sigma_m: float = 0.0, body_rates_rad_s=None, view=None) -> LandmarkFix:
        """One frame through the pipeline of paper section 5.2, one method per step."""
        fa = self._prepare(image, roll_rad, pitch_rad, yaw_rad_predicted, alt_m, predicted_north_m,  # predict, level
                           predicted_east_m, predicted_cov_ne_m2, alt_sigma_m, body_rates_rad_s, view)
        if fa.reason is not None:
            return LandmarkFix(False, fa.reason, search_radius_m=fa.radius_m)
        start = self._start_alignment(fa, yaw_rad_predicted)  # borders + Eq. 3 (or the last fix's alignment)
        if isinstance(start, LandmarkFix):
            return start
        peak = self._ncc_search(fa, start, yaw_rad_predicted)  # warp the window, correlate
        rejected, second = self._check_peak(peak, start.info)  # on the window's edge? weak?
        if rejected is not None:
            return rejected
        ranked = self._refine_and_rank(peak, second, start.info)  # refine scale/rotation; unique?
        if isinstance(ranked, LandmarkFix):
            return ranked
        return self._vetted_fix(fa, ranked, start.info, alt_m, predicted_north_m, predicted_east_m)

    def _reuse_due(self) -> bool:
        """Align with the last fix's calibration instead of this frame's borders (see :meth:`match`)?"""
        cfg = self.config
        return (cfg.reuse_alignment and self._calibration is not None and self._since_fix < cfg.reuse_max_frames
                and self._since_borders + 1 < cfg.borders_every)

    def _start_alignment(self, fa: FrameAlignment, yaw_rad_predicted: float) -> _Start | LandmarkFix:
        """Steps 2-3: the rotation psi and the scale s_est the window is warped at.

        From the last fix (AHRS yaw and baro scale corrected by what it measured) while
        :meth:`_reuse_due`; else from this frame's kerbs (Algorithm 1, Eq. 3), Eq. 3's scale checked
        against the baro's; else, no kerbs found, from the prediction (``align_by_prediction``).
        """
        cfg = self.config
        if self._reuse_due():
            yaw_offset, scale_ratio = self._calibration
            self._since_borders += 1
            return _Start(yaw_rad_predicted + yaw_offset, fa.gsd_baro * scale_ratio, True,
                          {"search_radius_m": fa.radius_m, "aligned_by": "previous_fix"})
        self._since_borders = 0
        self._offset_confirmed = False
        self._find_borders(fa, yaw_rad_predicted)
        if fa.alignment is None:
            if not (cfg.align_by_prediction and fa.reason == NO_BORDERS):
                return LandmarkFix(False, fa.reason, search_radius_m=fa.radius_m, borders=fa.borders)
            # No kerbs in this frame (trees, cars, shadow, a wide junction): align with the predicted
            # heading and the baro scale, let the correlation refine both; every check still applies.
            return _Start(yaw_rad_predicted, fa.gsd_baro, False,
                          {"search_radius_m": fa.radius_m, "aligned_by": "prediction", "borders": fa.borders})
        psi, s_est = fa.alignment.psi_rad, fa.alignment.scale_m_px
        f = self.camera.fx_px
        info = {"psi_borders_rad": psi, "scale_m_px": s_est, "width_px": fa.alignment.width_px,
                "alt_from_borders_m": s_est * f, "alt_from_scale_m": s_est * f, "search_radius_m": fa.radius_m,
                "borders": fa.borders, "aligned_by": "borders"}
        if abs(s_est / fa.gsd_baro - 1.0) > fa.scale_tol:
            return LandmarkFix(False, SCALE_IMPLAUSIBLE, yaw_rad=psi, **info)
        return _Start(psi, s_est, False, info)

    def _ncc_search(self, fa: FrameAlignment, start: _Start, yaw_rad_predicted: float) -> _Peak:
        """Step 4: warp the search window to the template grid at (psi, s_est) and correlate.

        Where that answer is weak or in doubt, the correlation also decides between alternatives:
        headings around psi (``prediction_yaw_search_rad``), the baro scale instead of Eq. 3's, the
        bare prediction instead of the learnt heading offset. Sets ``aligned_by`` accordingly.
        """
        cfg, info = self.config, start.info
        win = _Window(fa.image, fa.view, np.array([fa.d_e, -fa.d_n]) / self.gsd_t,
                      math.ceil(fa.radius_m / self.gsd_t), float(cv2.mean(fa.image)[0]), fa.gsd_baro, fa.scale_tol)
        psi = start.psi
        if info["aligned_by"] == "prediction" and cfg.prediction_yaw_search_rad > 0:
            psi, searched = self._search_heading(win, psi, start.s_est)
            if searched:
                info["aligned_by"] = "heading_search"
        peak = _Peak(win, psi, start.s_est, *self._correlate(win, psi, start.s_est))
        if (info["aligned_by"] == "borders" and cfg.prediction_yaw_search_rad > 0 and peak.res is not None
                and peak.score < cfg.min_score):
            # Kerbs found but a weak peak: Eq. 3's psi carries the template's border direction
            # error (a degree or more on wide, striped crossings). Search the heading around it.
            psi_s, searched = self._search_heading(win, psi, start.s_est)
            if searched and self._try_alternative(peak, psi_s, start.s_est):
                info["aligned_by"] = "heading_search"
        if (not start.reuse and abs(start.s_est / fa.gsd_baro - 1.0) > cfg.second_scale_above
                and peak.res is not None and peak.score < cfg.min_score):
            # Borders a few percent off the barometric scale: a kerb and a crossing's stripe ends, or
            # the baro is off. Let the correlation decide between the two scales.
            self._try_alternative(peak, peak.psi, fa.gsd_baro)
        # The learnt heading offset is right if the prediction is the raw AHRS yaw; if the estimator
        # has already applied the last fix's yaw, the prediction itself is. Let the correlation
        # decide once per calibration (no double correction).
        if (start.reuse and not self._offset_confirmed and peak.res is not None
                and abs(peak.psi - yaw_rad_predicted) > cfg.reuse_second_yaw_above_rad
                and not self._try_alternative(peak, yaw_rad_predicted, start.s_est)):
            self._offset_confirmed = True
        return peak

    def _try_alternative(self, peak: _Peak, psi: float, s: float) -> bool:
        """Correlate the window at (psi, s) as well; keep it in ``peak`` if it scores higher."""
        score, loc, res, origin = self._correlate(peak.window, psi, s)
        if res is None or score <= peak.score:
            return False
        peak.psi, peak.s_warp, peak.score, peak.loc, peak.res, peak.origin = psi, s, score, loc, res, origin
        return True

    def _check_peak(self, peak: _Peak, info: dict) -> tuple[LandmarkFix | None, tuple[float, int, int]]:
        """Step 5a: a peak on the window's edge (the landmark may lie beyond) or too weak for any
        refinement to lift over the bar is rejected; else its best separate rival is found."""
        cfg = self.config
        if peak.res is None:
            return LandmarkFix(False, OUTSIDE_SEARCH_WINDOW, yaw_rad=peak.psi, **info), (-1.0, -1, -1)
        iy, ix = peak.loc
        if ix in (0, peak.res.shape[1] - 1) or iy in (0, peak.res.shape[0] - 1):
            return (LandmarkFix(False, OUTSIDE_SEARCH_WINDOW, yaw_rad=peak.psi, score=peak.score, **info),
                    (-1.0, -1, -1))
        second = separate_peak(peak.res, iy, ix, cfg.peak_exclusion_px)
        if peak.score < cfg.min_score - cfg.refine_max_gain:  # refinement cannot lift it over the bar
            return (LandmarkFix(False, PEAK_WEAK, yaw_rad=peak.psi, score=peak.score, second_score=second[0], **info),
                    second)
        return None, second

    def _template_centre(self, peak: _Peak, iy: float, ix: float) -> np.ndarray:
        """Where the template's centre sits (north-up px from the nadir) for a peak at (iy, ix)."""
        th, tw = self.template.shape
        return peak.origin + np.array([ix, iy], dtype=np.float64) + (np.array([tw, th]) - 1) / 2.0

    def _refine_and_rank(self, peak: _Peak, second: tuple[float, int, int],
                         info: dict) -> _Ranked | LandmarkFix:
        """Step 5b: sub-pixel peak, rotation and scale refined by the correlation, and uniqueness.

        A separate rival within ``max_second_ratio`` of the peak is refined too; the peak stays
        unique only if the rival leaves ``min_residual_ratio`` times more of the template
        unexplained. If not, the frame may still measure the heading (``heading_only``).
        """
        cfg, win = self.config, peak.window
        res, (iy, ix), score = peak.res, peak.loc, peak.score
        psi, s_est = peak.psi, peak.s_warp
        dx, _ = _parabola_peak(res[iy, ix - 1], res[iy, ix], res[iy, ix + 1])
        dy, _ = _parabola_peak(res[iy - 1, ix], res[iy, ix], res[iy + 1, ix])
        centre_nu = self._template_centre(peak, iy + dy, ix + dx)
        scores = {"score": score, "second_score": second[0]}
        rival_ne = None
        if second[0] > cfg.max_second_ratio * score:
            second, rival_ne = self._beyond_close_rival(res, iy, ix, second)
            scores["second_score"] = second[0]
        if second[0] > cfg.max_second_ratio * score:
            if not cfg.refine:
                return LandmarkFix(False, PEAK_NOT_UNIQUE, yaw_rad=psi, **scores, **info)
            refined = self._refine(win, psi, s_est, centre_nu, score, rotate=True)
            psi_r, s_r, _c, score_r = refined
            clear = False
            if cfg.min_residual_ratio > 0:
                # Refine the rival too (same start), then compare what each leaves unexplained.
                centre2 = self._template_centre(peak, second[1], second[2])
                scores["second_score"] = second_r = self._refine(win, psi, s_est, centre2, second[0], rotate=True)[3]
                clear = (1.0 - second_r) >= cfg.min_residual_ratio * (1.0 - score_r)
            if not clear:
                if not cfg.heading_from_ambiguous_peak:
                    return LandmarkFix(False, PEAK_NOT_UNIQUE, yaw_rad=psi, **scores, **info)
                # Where is ambiguous, which way is not: the rotation the correlation settles on at
                # the best peak is the heading (the look-alike place has the same street directions).
                ok = (score_r >= cfg.heading_only_min_score
                      and abs(s_r / win.gsd_baro - 1.0) <= win.scale_tol)
                return LandmarkFix(False, PEAK_NOT_UNIQUE, yaw_rad=psi_r if ok else psi, heading_only=ok,
                                   score=score_r, second_score=scores["second_score"], **info)
            psi, s_est, centre_nu, score = refined
        elif cfg.refine:
            psi, s_est, centre_nu, score = self._refine(
                win, psi, s_est, centre_nu, score, rotate=info["aligned_by"] in ("prediction", "heading_search"))
        scores["score"] = score
        return _Ranked(psi, s_est, centre_nu, scores, rival_ne)

    def _beyond_close_rival(self, res: np.ndarray, iy: int, ix: int,
                            second: tuple[float, int, int]) -> tuple[tuple[float, int, int], np.ndarray | None]:
        """A rival within ``near_rival_max_m`` of the peak (one period of a repeated pattern): the
        best separate peak beyond that distance instead, and the close one's offset (north, east m).
        Otherwise ``second`` unchanged and None."""
        cfg = self.config
        d_px = math.hypot(second[1] - iy, second[2] - ix)
        if cfg.near_rival_max_m <= 0 or second[1] < 0 or d_px * self.gsd_t > cfg.near_rival_max_m:
            return second, None
        reach_px = math.ceil(cfg.near_rival_max_m / self.gsd_t)
        far = separate_peak(res, iy, ix, max(cfg.peak_exclusion_px, reach_px))
        offset_ne = np.array([-(second[1] - iy), second[2] - ix], dtype=np.float64) * self.gsd_t
        return far, offset_ne

    def _vetted_fix(self, fa: FrameAlignment, ranked: _Ranked, info: dict, alt_m: float,
                    predicted_north_m: float, predicted_east_m: float) -> LandmarkFix:
        """Steps 6-7: the integrity gates (score, the correlation's scale against the baro), then
        the vehicle's position, its covariance and the innovation gate against the prediction."""
        cfg, f = self.config, self.camera.fx_px
        psi, s_est, scores = ranked.psi, ranked.s_est, ranked.scores
        if scores["score"] < cfg.min_score:
            return LandmarkFix(False, PEAK_WEAK, yaw_rad=psi, **scores, **info)
        info["alt_from_scale_m"] = s_est * f
        if abs(s_est / fa.gsd_baro - 1.0) > fa.scale_tol:  # the correlation's scale disagrees with the baro
            return LandmarkFix(False, SCALE_IMPLAUSIBLE, yaw_rad=psi, **scores, **info)
        north, east, r_fix = self._position(ranked.centre_nu, alt_m)
        if ranked.rival_ne_m is not None:  # it may be one pattern period off (near_rival_max_m)
            r_fix = r_fix + np.outer(ranked.rival_ne_m, ranked.rival_ne_m)
        innov = np.array([north - predicted_north_m, east - predicted_east_m])
        try:
            d2 = float(innov @ np.linalg.solve(fa.cov + r_fix, innov))
        except np.linalg.LinAlgError:
            d2 = float("inf")
        fix = {"north_m": north, "east_m": east, "cov_ne_m2": r_fix, "yaw_rad": psi, "innovation_ne_m": innov,
               "common_var_m2": self._tilt_var_m2(alt_m), "mahalanobis2": d2, **scores, **info}
        if d2 > cfg.gate_chi2:
            return LandmarkFix(False, INNOVATION_GATE, **fix)
        return LandmarkFix(True, None, **fix)

    def _position(self, centre_nu: np.ndarray, alt_m: float) -> tuple[float, float, np.ndarray]:
        """Step 7: the vehicle's (north, east) and covariance; the waypoint sits at ``centre_nu``
        (north-up template px, x east / y south) from the nadir."""
        cfg = self.config
        off_e, off_s = centre_nu * self.gsd_t
        offset_m = math.hypot(off_e, off_s)
        var = ((cfg.match_sigma_px * self.gsd_t) ** 2 + self._tilt_var_m2(alt_m)
               + (offset_m * cfg.scale_sigma) ** 2 + (offset_m * cfg.yaw_sigma_rad) ** 2)
        return self.waypoint_ne[0] + off_s, self.waypoint_ne[1] - off_e, np.eye(2) * var

    def _tilt_var_m2(self, alt_m: float) -> float:
        """The fix variance (per axis) that the autopilot's roll/pitch error makes: shared by the
        fixes of these seconds (LandmarkFix.common_var_m2)."""
        return (alt_m * self.config.attitude_sigma_rad) ** 2

    # ------------------------------------------------------------------------------------------

    def _visible_fraction(self, u: float, v: float, yaw: float, gsd: float, poly: np.ndarray) -> float:
        """Fraction of a ``visibility_grid`` square grid over the template footprint (at the
        predicted place) inside the frame."""
        pts = self._footprint_grid @ (rotation_2d(-yaw).T * (self.gsd_t / gsd)) + (u, v)
        return float(points_in_convex_polygon(pts, poly).mean())

    def _patch_from_level(self, psi: float, scale_m_px: float, origin_nu) -> np.ndarray:
        """Homography level-view px -> patch px: about the nadir, rotated by psi, to template GSD
        (the frame's own way into the level view is the window's :class:`LevelView`)."""
        k = scale_m_px / self.gsd_t
        c, s = k * math.cos(psi), k * math.sin(psi)  # k * rotation_2d(psi) = [[c, -s], [s, c]]
        cx, cy = self.camera.cx_px, self.camera.cy_px
        return np.array([[c, -s, -(c * cx - s * cy) - origin_nu[0]],
                         [s, c, -(s * cx + c * cy) - origin_nu[1]],
                         [0.0, 0.0, 1.0]])

    def _correlation(self, half: bool, shape: tuple[int, int]) -> Correlation:
        """The template's (or its half-resolution version's) correlation with patches of ``shape``."""
        key = (half, shape[0], shape[1])
        corr = self._correlations.get(key)
        if corr is None:
            tpl = self._tpl_half_repr if half else self._tpl_repr
            corr = self._correlations[key] = Correlation(tpl, self.config.appearance, shape)
        return corr

    def _smoothed(self, win: _Window) -> np.ndarray:
        """The frame smoothed for the half-resolution trials (``half_res_blur_px``), once per frame."""
        if win.smooth is None:
            cfg = self.config
            k = cfg.half_res_blur_px
            win.smooth = cv2.GaussianBlur(win.image, (k, k), cfg.half_res_blur_sigma_px)
        return win.smooth

    def _correlate(self, win: _Window, psi: float, s_est: float):
        """The window warped at (psi, s_est) against the template: (score, (row, col), surface, origin)."""
        th, tw = self.template.shape
        size = (tw + 2 * win.r_px, th + 2 * win.r_px)
        origin = win.nu_wp - (np.array(size, dtype=np.float64) - 1) / 2.0
        patch = win.view.warp(win.image, self._patch_from_level(psi, s_est, origin), size, border_value=win.fill)
        res = self._correlation(False, (size[1], size[0]))(represent(patch, self.config.appearance))
        if res.size == 0:
            return -1.0, (0, 0), None, origin
        _, score, _, loc = cv2.minMaxLoc(res)
        return float(score), (loc[1], loc[0]), res, origin

    def _score_at(self, image, win: _Window, psi: float, s: float, centre: tuple[float, float],
                  half: bool = False) -> tuple[float, tuple[float, float]]:
        """Best NCC and its sub-pixel template centre (x, y) with the template near ``centre``
        (within ``refine_margin_px`` steps).

        ``half``: on the half-resolution grid (``image`` must then be pre-smoothed, the template is
        its pyrDown): four times fewer pixels, enough to compare trial rotations and scales.
        """
        th, tw = self.template.shape
        margin = self.config.refine_margin_px
        step = 2.0 if half else 1.0
        tpl_h, tpl_w = (self._template_half if half else self.template).shape
        ox = round(centre[0] - (tw - 1) / 2.0) - margin * step
        oy = round(centre[1] - (th - 1) / 2.0) - margin * step
        size = (tpl_w + 2 * margin, tpl_h + 2 * margin)
        patch = win.view.warp(image, self._patch_from_level(psi, s, (ox, oy)), size, border_value=win.fill,
                              out_scale=0.5 if half else 1.0)
        res = self._correlation(half, (size[1], size[0]))(represent(patch, self.config.appearance))
        _, peak, _, (ix, iy) = cv2.minMaxLoc(res)
        dx = dy = 0.0
        val = peak
        if 0 < ix < res.shape[1] - 1:
            dx, vx = _parabola_peak(float(res[iy, ix - 1]), peak, float(res[iy, ix + 1]))
            val = max(val, vx)
        if 0 < iy < res.shape[0] - 1:
            dy, vy = _parabola_peak(float(res[iy - 1, ix]), peak, float(res[iy + 1, ix]))
            val = max(val, vy)
        return val, (ox + step * (ix + dx) + (tw - 1) / 2.0, oy + step * (iy + dy) + (th - 1) / 2.0)

    def _search_heading(self, win: _Window, psi0: float, s: float) -> tuple[float, bool]:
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
            sc, _peak, res, _origin = self._correlate(win, p, s)
            scores.append(sc if res is not None else -1.0)
        k = int(np.argmax(scores))
        if 0 < k < len(cands) - 1:
            off, _ = _parabola_peak(scores[k - 1], scores[k], scores[k + 1])
            return cands[k] + max(-1.0, min(1.0, off)) * step, True
        return cands[k], False

    def _refine(self, win: _Window, psi, s, centre_nu, score, rotate: bool = False):
        """Scale and rotation from the correlation itself: coordinate steps with 3-point parabolas.

        Each trial warps a patch a few pixels larger than the template at the trial rotation and
        scale and takes its best sub-pixel NCC, on the half-resolution grid (the trials compare
        whole-template agreement, which does not need full resolution). Rotation and scale act
        about the nadir, so a trial also moves the expected template centre. The result is scored
        once more at full resolution for the position. Returns (psi, s, centre_nu, score).
        """
        cfg = self.config
        smooth = self._smoothed(win)
        centre = (float(centre_nu[0]), float(centre_nu[1]))
        cur = (psi, s, *self._score_at(smooth, win, psi, s, centre, half=True))
        stages = [("scale", cfg.refine_scale_step * 2.0)]
        if cfg.refine_rotation or rotate:
            stages.append(("rot", cfg.refine_rotation_step_rad))
        for kind, step in stages:
            cur = self._refine_stage(smooth, win, cur, kind, step)
        cur_psi, cur_s = cur[0], cur[1]
        # Full resolution at the refined rotation and scale; keep the unrefined answer if better.
        final, c_final = self._score_at(win.image, win, cur_psi, cur_s, _moved(centre, cur_psi - psi, cur_s / s))
        if final < score:
            first, c_first = self._score_at(win.image, win, psi, s, centre)
            if first > final:
                return psi, s, np.array(c_first), first
        return cur_psi, cur_s, np.array(c_final), final

    def _refine_stage(self, smooth, win: _Window, cur: tuple, kind: str, step: float) -> tuple:
        """One coordinate of :meth:`_refine` (``kind`` "scale" or "rot"): trials one ``step`` either
        side, the parabola's vertex tried last. A vertex outside its bracket (the score still
        climbing) moves one step that way and brackets again, ``refine_max_moves`` times at most.
        ``cur`` is (psi, s, score, template centre)."""
        cur_psi, cur_s, cur_val, cur_c = cur

        def trial(p: float, sc: float) -> tuple[float, tuple[float, float]]:
            return self._score_at(smooth, win, p, sc, _moved(cur_c, p - cur_psi, sc / cur_s), half=True)

        for _attempt in range(self.config.refine_max_moves + 1):
            if kind == "scale":
                lo, hi = trial(cur_psi, cur_s * (1 - step)), trial(cur_psi, cur_s * (1 + step))
            else:
                lo, hi = trial(cur_psi - step, cur_s), trial(cur_psi + step, cur_s)
            off, _ = _parabola_peak(lo[0], cur_val, hi[0])
            if abs(off) < _VERTEX_INSIDE or max(lo[0], hi[0]) <= cur_val:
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
        return cur_psi, cur_s, cur_val, cur_c


def _moved(centre: tuple[float, float], d_psi: float, ratio: float) -> tuple[float, float]:
    """A template centre (north-up px from the nadir) after rotating the warp by ``d_psi`` and
    scaling it by ``ratio`` (both act about the nadir): ``rotation_2d(d_psi) @ centre * ratio``."""
    c, s = math.cos(d_psi), math.sin(d_psi)
    return (c * centre[0] - s * centre[1]) * ratio, (s * centre[0] + c * centre[1]) * ratio
