"""Monocular visual odometry over flat ground with the autopilot's attitude and barometric altitude.

Paper section 3 and 5.1: features of an earlier frame are back-projected onto the ground plane
with the known attitude and altitude, giving 3-D points; they are found again in the current
frame and a PnP with RANSAC gives the camera position; the increments are summed in NED.

What is done differently, and why:

* **The rotation is not estimated.** PnP solves for rotation and translation; we take the
  rotation from the AHRS (as the back-projection already does) and solve only the camera
  position, a linear least-squares problem (PnP with known rotation, 3 unknowns, 2 points
  per RANSAC hypothesis). Using one source of attitude at both ends of every increment makes the
  attitude errors cancel: an AHRS roll/pitch error shifts the back-projected points and the
  solved position alike, so the increment error is ``alt * (e_k - e_{k-1})`` and the sum of the
  increments telescopes to ``alt * (e_N - e_0)`` - bounded, not a random walk. With a full PnP the
  image-estimated rotation of frame k meets the AHRS rotation of frame k-1, and every increment
  carries ``alt * (AHRS error - PnP error)`` (0.5 m per frame for a 0.3 deg bias at 100 m). What
  does accumulate is what no single-camera method can see: the heading error (increments rotated
  by it) and the altitude (scale) error.
* **Keyframes.** Points are back-projected once per keyframe and tracked frame to frame
  (pyramidal Lucas-Kanade, started from where the attitude and the last velocity predict them);
  each frame's position is solved against the keyframe's points. Within a keyframe the position
  error does not accumulate, and roof points (flat-ground assumption wrong by up to 15 %) drift
  away from their ground-plane prediction as the baseline grows, so RANSAC drops them. A new
  keyframe starts when the features have moved far, too many were lost, or a frame failed.
* **Nothing is below the ground.** Under vibration a keyframe lasts only a few frames, too short
  a baseline for the symmetric RANSAC threshold to drop points a few metres up, and kept roof,
  tree and car points made the increments 0.3-2.3 % too long (tools/vo_scale.py). A point that
  runs ahead of its ground prediction along the translation's flow is off the ground and is
  dropped (``VoConfig.above_ground_cut_px``); a point behind it is only noise. The cut is
  one-sided inside the tracking noise (0.3 px against ~0.16 px rms), so it has a bias of its own:
  over ground with nothing on it the increments come out ~0.4 % short (a two-sided cut has no such
  bias but leaves the roofs: +0.77 % over the same city; tests/unit/test_vo_scale.py). Over a city
  the two nearly cancel; the estimator learns what is left from the fixes.
* **A rolling shutter** (``CameraModel.readout_s`` > 0, the body rates given to :meth:`step`):
  the rows are exposed one after another, and under vibration the camera turns by tenths of a
  degree during the readout (1.7 m on the ground at 100 m for 0.5 deg), while a single rotation
  per frame was assumed everywhere. Each point then gets the rotation of its row's time, the
  frame's rotation carried on by the body rates to first order (:meth:`_row_rotations`): in the
  keyframe's back-projection, the LK prediction and the position solve (whose two equations per
  point then have their own rotation rows; the above-ground cut and the ground slope use them
  as they are). The camera also travels during the readout: each point's camera is the frame's
  moved by the last measured velocity over its row's time (:meth:`_row_shifts`; without it the
  increments come out v X / ((H - 1) GSD) too long, 0.3 % at 10 m/s, 20 ms, 0.2 m/px). Without
  rates, or with readout 0: one rotation and one camera per frame, the code as before.

Per frame: the NED increment, its covariance, inlier and tracked counts, and a named reason when
there is no increment: ``first_frame`` (no earlier frame to compare with), ``too_little_texture``
(too few corners to start a keyframe), ``tracking_lost`` (too few features followed),
``too_few_inliers``, ``pnp_failed`` (degenerate geometry), ``implausible_motion`` (faster than
the airframe can fly), ``bad_input`` (altitude or time not usable). A failed frame never returns
an increment; it starts a new keyframe so the next frame can be measured.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from streetnavd.core.geometry import (
    R_BODY_FROM_CAM,
    CameraModel,
    rotation_about_down,
    rotation_ned_from_body,
    rotations_from_vectors,
)
from streetnavd.core.vision_geometry import require_grey_frame

FIRST_FRAME = "first_frame"
TOO_LITTLE_TEXTURE = "too_little_texture"
TRACKING_LOST = "tracking_lost"
TOO_FEW_INLIERS = "too_few_inliers"
PNP_FAILED = "pnp_failed"
IMPLAUSIBLE_MOTION = "implausible_motion"
BAD_INPUT = "bad_input"

REASONS = (FIRST_FRAME, TOO_LITTLE_TEXTURE, TRACKING_LOST, TOO_FEW_INLIERS, PNP_FAILED, IMPLAUSIBLE_MOTION,
           BAD_INPUT)

#: Unknowns of the position solve: the camera position (3), with ``solve_yaw`` a heading
#: correction (4), with ``solve_ground_slope`` the ground's slope north and east (6).
UNKNOWNS_WITH_HEADING = 4
#: Fewer inliers than unknowns of the position: nothing to fit.
MIN_FIT_POINTS = 3
#: Depth (m along the optical axis per m of ray) under which a point is at or behind the camera;
#: depths are clamped to it (a ray that does not go down does not reach the ground).
MIN_DEPTH = 1e-3
#: A RANSAC hypothesis whose 4 x m normal matrix has a smaller determinant is degenerate.
MIN_HYPOTHESIS_DET = 1e-12
#: Above this condition number (2-norm) of the least-squares normal matrix: degenerate geometry.
MAX_CONDITION = 1e12
#: A horizontal increment shorter than this (m) has no direction for the along/across errors.
MIN_INCREMENT_M = 1e-9
#: Dimensions of the rotations of a rolling-shutter frame, one per point (n, 3, 3); a global
#: shutter's single rotation is (3, 3).
PER_POINT_NDIM = 3


@dataclass(frozen=True)
class VoConfig:
    """Visual odometry parameters."""

    max_features: int = 100
    min_features: int = 20  # fewer corners than this: too little texture for a keyframe
    corner_quality: float = 0.01  # goodFeaturesToTrack quality level
    corner_min_distance_px: float = 12.0
    corner_block_px: int = 5
    border_px: int = 8  # no corners this close to the frame edge
    detect_half_above_px: int = 160_000  # frames with more pixels: corners found at half resolution
    lk_window_px: int = 11
    lk_levels: int = 2
    lk_iterations: int = 12
    lk_max_error: float = 30.0  # mean absolute LK residual per pixel of the window, grey levels
    min_tracked: int = 12
    min_inliers: int = 10
    min_inlier_ratio: float = 0.35
    ransac_threshold_px: float = 0.8
    ransac_hypotheses: int = 48
    #: Also solve a small heading correction of the AHRS since the keyframe (4 unknowns, see
    #: _solve): the AHRS heading lags and jitters by tenths of a degree while the vehicle turns,
    #: which at 150 px from the centre is more than the RANSAC threshold.
    solve_yaw: bool = True
    max_yaw_correction_rad: float = math.radians(4.0)
    #: With solve_yaw: also solve the ground's slope under the footprint (see _solve), so that
    #: relief is not read as a heading change. Prior: ``ground_slope_sigma`` (rise over run)
    #: against a flow noise of ``flow_sigma_px``. Weak on purpose (tests/unit/test_vo.py): over a
    #: 4 % cross slope the heading drifts 1.35 deg per 99 m flat, 1.07 with 1 %, 0.40 with 3 %, but
    #: 3 % costs position in fast turns (1.15 -> 1.60 % of the distance).
    solve_ground_slope: bool = True
    ground_slope_sigma: float = 0.01
    flow_sigma_px: float = 0.5
    #: Report the heading correction solved at each keyframe change (VoResult.heading_correction_rad)
    #: and start the new keyframe in the corrected heading: the caller adds it to its AHRS heading
    #: offset, so the VO heading follows the image (a visual gyro) instead of the compass, whose
    #: error changes street by street in a city. Landmark fixes anchor it (see rotate_frame).
    track_heading: bool = True
    keyframe_shift_px: float = 60.0  # median feature travel since the keyframe (longer: roofs stand out)
    #: Nothing is below the ground: a point ahead of its ground prediction along the translation's
    #: flow by more than this is off the ground (roof, tree, car) and is dropped, however small
    #: its total residual (see _solve). 0: a symmetric threshold only.
    above_ground_cut_px: float = 0.3
    above_ground_min_flow_px: float = 4.0  # the cut needs this much translation flow since the keyframe
    keyframe_keep_ratio: float = 0.6  # new keyframe when fewer of its features remain inliers
    max_speed_m_s: float = 40.0
    max_vertical_speed_m_s: float = 10.0
    min_alt_m: float = 5.0
    # Uncertainty model of an increment (on top of the least-squares one).
    altitude_sigma_m: float = 1.0  # baro: scale error alt_sigma / alt along the motion
    yaw_sigma_rad: float = math.radians(2.0)  # heading error: across the motion
    seed: int = 0  # RANSAC sampling (deterministic)

    def __post_init__(self) -> None:
        if self.min_inliers < MIN_FIT_POINTS or self.min_tracked < self.min_inliers:
            raise ValueError("need 3 <= min_inliers <= min_tracked")
        if self.max_features < self.min_features:
            raise ValueError("max_features < min_features")


@dataclass(frozen=True)
class VoResult:
    """One frame's visual odometry: the camera's NED increment since the previous frame, or why not."""

    ok: bool
    delta_ned_m: np.ndarray  # (3,), zeros when not ok
    cov_ned_m2: np.ndarray  # (3, 3)
    inliers: int
    tracked: int
    reason: str | None
    keyframe: int = 0  # keyframe counter (a new one starts after a failure or a long baseline)
    new_keyframe: bool = False
    rms_px: float = float("nan")  # reprojection RMS of the inliers
    position_from_keyframe_ned_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    dt_s: float = float("nan")
    #: With track_heading: the AHRS heading error change seen since the last keyframe, to be added
    #: to the heading given on the next frames (0 otherwise, and on frames without a new keyframe).
    heading_correction_rad: float = 0.0


def _not_ok(reason: str, tracked: int = 0, inliers: int = 0, keyframe: int = 0, new_keyframe: bool = False,
            dt_s: float = float("nan")) -> VoResult:
    return VoResult(False, np.zeros(3), np.full((3, 3), np.nan), inliers, tracked, reason, keyframe, new_keyframe,
                    dt_s=dt_s)


class VisualOdometry:
    """Frame-to-keyframe visual odometry over a flat ground plane (see the module docstring)."""

    def __init__(self, camera: CameraModel, config: VoConfig = VoConfig()):
        self.camera = camera
        self.config = config
        self._k = camera.k_matrix
        self._lk_criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, config.lk_iterations, 0.03)
        b = config.border_px
        self._detect_mask = np.zeros((camera.height_px, camera.width_px), np.uint8)
        self._detect_mask[b:-b, b:-b] = 255
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next frame is a first frame."""
        self._rng = np.random.default_rng(self.config.seed)
        self._prev_img: np.ndarray | None = None
        self._prev_t: float | None = None
        self._pts: np.ndarray = np.zeros((0, 2), np.float32)  # tracked positions in the previous frame
        self._pts_kf: np.ndarray = np.zeros((0, 2), np.float32)  # their positions in the keyframe
        self._ground: np.ndarray = np.zeros((0, 3))  # their ground points, keyframe NED (camera at 0, 0, -alt)
        self._n_kf = 0  # features the keyframe started with
        self._c_prev = np.zeros(3)  # previous frame's camera position, keyframe NED
        self._c_kf = np.zeros(3)  # the keyframe camera's position, keyframe NED
        self._vel = np.zeros(3)  # last measured velocity (prediction of the next positions)
        self._vel_ok = False
        self._yaw_corr = 0.0  # heading correction of the AHRS since the keyframe (solve_yaw)
        self._keyframe = 0
        self._row_turn: np.ndarray | None = None  # this frame's camera turn per s of row time (rolling shutter)
        self._kf_shifted = False  # the keyframe was back-projected with the rows' travel (_row_shifts)

    # ---- geometry -------------------------------------------------------------------------------

    @staticmethod
    def _r_ned_from_cam(roll: float, pitch: float, yaw: float) -> np.ndarray:
        return rotation_ned_from_body(roll, pitch, yaw) @ R_BODY_FROM_CAM

    def _normalized(self, uv: np.ndarray) -> np.ndarray:
        return self.camera.normalized_from_pixels(uv)

    def _project(self, ground: np.ndarray, c: np.ndarray, r_ned_from_cam: np.ndarray) -> np.ndarray:
        if r_ned_from_cam.ndim == PER_POINT_NDIM:  # one rotation per point (rolling shutter)
            return self.camera.project_cam(np.einsum("nji,nj->ni", r_ned_from_cam, ground - c))
        p_cam = (ground - c) @ r_ned_from_cam  # rows: R^T (X - C)
        return self.camera.project_cam(p_cam)

    def _set_row_turn(self, body_rates_rad_s: tuple[float, float, float] | None) -> None:
        """This frame's body rates, in the camera frame, for :meth:`_row_rotations`; None without
        a rolling shutter or without rates (one rotation per frame)."""
        self._row_turn = self.camera.row_turn_rad_s(body_rates_rad_s)

    def _row_shifts(self, rows_px: np.ndarray) -> np.ndarray | None:
        """Where the camera was, from the frame's position, when rows ``rows_px`` were exposed:
        (n, 3), moved by the last measured velocity; None for a global shutter (as
        :meth:`_row_rotations`) and through a keyframe started without a measured velocity (its
        points were back-projected from the frame's position: a shift now would not match them)."""
        if self._row_turn is None or not self._kf_shifted:
            return None
        return self.camera.row_time_offsets_s(np.asarray(rows_px).reshape(-1))[:, None] * self._vel[None, :]

    def _row_rotations(self, r_ned_from_cam: np.ndarray, rows_px: np.ndarray) -> np.ndarray:
        """The camera rotation of points seen at image rows ``rows_px``: (n, 3, 3), or the frame's
        own (3, 3) for a global shutter.

        Row v was exposed dt = camera.row_time_offsets_s(v) after the frame's time, when the
        body had turned on by the body rates w (dR_ned_from_body / dt = R [w]x): R_ned_from_cam(dt)
        = R_ned_from_body exp([w dt]x) R_BODY_FROM_CAM = R_ned_from_cam exp([R_BODY_FROM_CAM^T w dt]x),
        the rates held over the readout (first order in the attitude's change)."""
        if self._row_turn is None:
            return r_ned_from_cam
        dt = self.camera.row_time_offsets_s(np.asarray(rows_px).reshape(-1))
        return r_ned_from_cam @ rotations_from_vectors(dt[:, None] * self._row_turn[None, :])

    # ---- keyframes ------------------------------------------------------------------------------

    def _start_keyframe(self, image: np.ndarray, keep_pts: np.ndarray, r_ned_from_cam: np.ndarray,
                        alt_m: float) -> bool:
        """Back-project the kept tracks plus new corners of ``image`` onto the ground plane."""
        cfg = self.config
        pts = keep_pts.reshape(-1, 2).astype(np.float32)
        need = cfg.max_features - len(pts)
        if need > 0:
            mask = self._detect_mask
            if len(pts):
                mask = mask.copy()
                for x, y in pts:
                    cv2.circle(mask, (int(x), int(y)), int(cfg.corner_min_distance_px), 0, -1)
            if image.size > cfg.detect_half_above_px:
                # Large frames: corners from the half-resolution level (4x cheaper). Where exactly a
                # corner sits does not matter: the tracked patch is whatever is around the point.
                small_mask = cv2.resize(mask, (image.shape[1] // 2, image.shape[0] // 2),
                                        interpolation=cv2.INTER_NEAREST)
                new = cv2.goodFeaturesToTrack(cv2.pyrDown(image)[: small_mask.shape[0], : small_mask.shape[1]], need,
                                              cfg.corner_quality, cfg.corner_min_distance_px / 2, mask=small_mask,
                                              blockSize=max(3, cfg.corner_block_px // 2 * 2 - 1))
                new = None if new is None else new * 2.0
            else:
                new = cv2.goodFeaturesToTrack(image, need, cfg.corner_quality, cfg.corner_min_distance_px, mask=mask,
                                              blockSize=cfg.corner_block_px)
            if new is not None:
                pts = np.concatenate([pts, new.reshape(-1, 2).astype(np.float32)])
        if len(pts) < cfg.min_features:
            self._pts = np.zeros((0, 2), np.float32)
            self._ground = np.zeros((0, 3))
            return False
        xy = self._normalized(pts)
        r_pts = self._row_rotations(r_ned_from_cam, pts[:, 1])
        if r_pts.ndim == PER_POINT_NDIM:
            rays = np.einsum("nij,nj->ni", r_pts, np.concatenate([xy, np.ones((len(xy), 1))], axis=1))
        else:
            rays = np.concatenate([xy, np.ones((len(xy), 1))], axis=1) @ r_ned_from_cam.T
        down = rays[:, 2]
        ok = down > MIN_DEPTH
        pts, rays, down = pts[ok], rays[ok], down[ok]
        self._kf_shifted = self._vel_ok
        shifts = self._row_shifts(pts[:, 1])
        if shifts is None:
            t = alt_m / down
            self._ground = np.array([0.0, 0.0, -alt_m]) + rays * t[:, None]
        else:  # each ray from where the camera was at its row's time
            t = (alt_m - shifts[:, 2]) / down
            self._ground = np.array([0.0, 0.0, -alt_m]) + shifts + rays * t[:, None]
        self._pts = pts
        self._pts_kf = pts.copy()
        self._n_kf = len(pts)
        self._c_prev = np.array([0.0, 0.0, -alt_m])
        self._c_kf = self._c_prev.copy()
        self._yaw_corr = 0.0  # a keyframe takes the AHRS heading as it is (no long-term VO yaw drift)
        self._keyframe += 1
        return len(pts) >= cfg.min_features

    # ---- position solve -------------------------------------------------------------------------

    def _equations(self, ground: np.ndarray, xy: np.ndarray, r_cam_from_ned: np.ndarray):
        if r_cam_from_ned.ndim == PER_POINT_NDIM:  # one rotation per point (rolling shutter)
            r1, r2, r3 = r_cam_from_ned[:, 0], r_cam_from_ned[:, 1], r_cam_from_ned[:, 2]
            a1 = r1 - xy[:, 0:1] * r3
            a2 = r2 - xy[:, 1:2] * r3
        else:
            r1, r2, r3 = r_cam_from_ned
            a1 = r1[None, :] - xy[:, 0:1] * r3[None, :]
            a2 = r2[None, :] - xy[:, 1:2] * r3[None, :]
        b1 = np.einsum("ij,ij->i", a1, ground)
        b2 = np.einsum("ij,ij->i", a2, ground)
        return a1, a2, b1, b2

    def _solve(self, ground: np.ndarray, xy: np.ndarray, r_ned_from_cam: np.ndarray, c_guess: np.ndarray,
               yaw_guess_rad: float = 0.0):
        """RANSAC over 2-point hypotheses, then weighted least squares on the inliers.

        Unknowns: the camera position and, with ``solve_yaw``, a small heading correction
        ``delta`` of the AHRS since the keyframe (the true camera rotation is Rz(delta) R_ahrs).
        The pinhole constraint of a ground point X seen at normalized (x, y) is linear in
        C' = Rz(-delta) C and delta after linearizing Rz(-delta) X ~ X + delta w, w = (X_e, -X_n, 0):
        ``(r1 - x r3) . (X + delta w - C') = 0`` and the same with (r2 - y r3).

        ``r_ned_from_cam``: the camera rotation, (3, 3), or one per point, (n, 3, 3) (a rolling
        shutter, :meth:`_row_rotations`: each point's rows r1, r2, r3 are its own).

        Returns (c, delta, inlier mask, cov of c, rms_px) or None when the geometry is degenerate.
        """
        cfg = self.config
        sys_ = self._pinhole_system(ground, xy, r_ned_from_cam, c_guess, yaw_guess_rad)
        found = self._ransac(sys_)
        if found is None:
            return None
        u, inl = found
        if sys_.m == UNKNOWNS_WITH_HEADING and cfg.solve_ground_slope:
            sys_, u = self._with_ground_slope(sys_, ground, u)
        fit = self._reweighted_fit(sys_, u, inl)
        if fit is None:
            return None
        u, inl, ata1, sigma2, rms_px = fit
        cov = sigma2 * np.linalg.inv(ata1)
        if sys_.m >= UNKNOWNS_WITH_HEADING:
            delta = float(u[3])
            if abs(delta) >= cfg.max_yaw_correction_rad:
                return None
            cd, sd = math.cos(delta), math.sin(delta)
            c = np.array([cd * u[0] - sd * u[1], sd * u[0] + cd * u[1], u[2]])  # C = Rz(delta) C'
        else:
            delta = 0.0
            c = u
        return c, delta, inl, cov[:3, :3], rms_px

    def _pinhole_system(self, ground, xy, r_ned_from_cam, c_guess, yaw_guess_rad) -> _System:
        """The two pinhole equations per point (see :meth:`_solve`) and the prediction as unknowns."""
        n = len(ground)
        per_point = r_ned_from_cam.ndim == PER_POINT_NDIM
        r_cam = np.swapaxes(r_ned_from_cam, -1, -2) if per_point else r_ned_from_cam.T
        a1, a2, b1, b2 = self._equations(ground, xy, r_cam)
        r3 = r_cam[:, 2] if per_point else r3_of(r_cam)
        if self.config.solve_yaw:
            w = np.stack([ground[:, 1], -ground[:, 0], np.zeros(n)], axis=1)
            a1 = np.concatenate([a1, -np.einsum("ij,ij->i", a1, w)[:, None]], axis=1)
            a2 = np.concatenate([a2, -np.einsum("ij,ij->i", a2, w)[:, None]], axis=1)
            w_depth = np.einsum("ij,ij->i", w, r3) if per_point else w @ r3
            cg, sg = math.cos(yaw_guess_rad), math.sin(yaw_guess_rad)
            u_guess = np.array([cg * c_guess[0] + sg * c_guess[1], -sg * c_guess[0] + cg * c_guess[1],
                                c_guess[2], yaw_guess_rad])
        else:
            w_depth = np.zeros(n)
            u_guess = c_guess
        ground_depth = np.einsum("ij,ij->i", ground, r3) if per_point else ground @ r3
        return _System(a1, a2, b1, b2, ground_depth, r3, w_depth, u_guess, a1.shape[1])

    def _ransac(self, sys_: _System) -> tuple[np.ndarray, np.ndarray] | None:
        """The hypothesis (a pair of points, or the prediction) with the most inliers, and those."""
        cfg = self.config
        a1, a2, b1, b2, m = sys_.a1, sys_.a2, sys_.b1, sys_.b2, sys_.m
        n = len(b1)
        h = cfg.ransac_hypotheses
        i = self._rng.integers(0, n, h)
        j = (i + 1 + self._rng.integers(0, n - 1, h)) % n
        a = np.stack([a1[i], a2[i], a1[j], a2[j]], axis=1)  # (h, 4, m): 2 points x 2 equations
        b = np.stack([b1[i], b2[i], b1[j], b2[j]], axis=1)  # (h, 4)
        ata = np.einsum("hki,hkj->hij", a, a)
        atb = np.einsum("hki,hk->hi", a, b)
        good = np.abs(np.linalg.det(ata)) > MIN_HYPOTHESIS_DET
        if not good.any():
            return None
        u_h = np.linalg.solve(ata[good] + np.eye(m) * 1e-12, atb[good][..., None])[..., 0]  # (g, m)
        u_h = np.concatenate([u_h, sys_.u_guess[None, :]])  # the prediction is a hypothesis too
        if m == UNKNOWNS_WITH_HEADING:
            u_h = u_h[np.abs(u_h[:, 3]) < cfg.max_yaw_correction_rad]
            if len(u_h) == 0:
                return None
        depth = sys_.depth(u_h)  # (g, n)
        # Reprojection error under the threshold, squared and without the division by the depth;
        # a point at or behind the camera (depth <= MIN_DEPTH) counts, as its error is taken as 0.
        r1 = u_h @ a1.T - b1[None, :]
        r2 = u_h @ a2.T - b2[None, :]
        thr = cfg.ransac_threshold_px / self.camera.fx_px
        inside = (r1 * r1 + r2 * r2 < (thr * thr) * (depth * depth)) | (depth <= MIN_DEPTH)
        best = int(np.argmax(inside.sum(axis=1)))
        return u_h[best], inside[best]

    def _with_ground_slope(self, sys_: _System, ground: np.ndarray, u: np.ndarray) -> tuple[_System, np.ndarray]:
        """Two more unknowns, the ground slope (north, east) since the keyframe's back-projection.

        The ground is not flat: a slope under the footprint makes the flow shear across the
        motion, which a heading-only model reads as a rotation (1.7 % of slope is 0.1 deg per
        12 m keyframe at 100 m, the same sign street after street); with a weak prior
        (``ground_slope_sigma``). A rotation also moves points across the motion, a slope does
        not, so they separate."""
        cfg = self.config
        a1, a2 = sys_.a1, sys_.a2
        rel = ground - self._c_kf  # keyframe rays to the points (keyframe NED)
        depth_kf = np.maximum(rel[:, 2], MIN_DEPTH)
        q_n = -rel * (rel[:, 0] / depth_kf)[:, None]  # dX / d(slope north)
        q_e = -rel * (rel[:, 1] / depth_kf)[:, None]  # dX / d(slope east)
        a1 = np.concatenate([a1, -np.einsum("ij,ij->i", a1[:, :3], q_n)[:, None],
                             -np.einsum("ij,ij->i", a1[:, :3], q_e)[:, None]], axis=1)
        a2 = np.concatenate([a2, -np.einsum("ij,ij->i", a2[:, :3], q_n)[:, None],
                             -np.einsum("ij,ij->i", a2[:, :3], q_e)[:, None]], axis=1)
        lam = (cfg.flow_sigma_px / self.camera.fx_px) / cfg.ground_slope_sigma
        prior = np.zeros((2, 6))
        prior[0, 4] = prior[1, 5] = lam
        return (dataclasses.replace(sys_, a1=a1, a2=a2, m=6, prior=prior),
                np.concatenate([u, np.zeros(2)]))

    def _reweighted_fit(self, sys_: _System, u: np.ndarray, inl: np.ndarray):
        """Least squares on the inliers weighted by 1/depth, inliers re-selected until they settle
        (at most 5 rounds with the above-ground cut, else 3); (u, inliers, normal matrix, residual
        variance, rms px) or None. A point ahead of its ground prediction along the translation's
        flow by more than ``above_ground_cut_px`` is off the ground and is no inlier."""
        cfg = self.config
        f = self.camera.fx_px
        n = len(sys_.b1)
        a_all = np.concatenate([sys_.a1, sys_.a2])  # (2n, m): both equations of every point
        b_all = np.concatenate([sys_.b1, sys_.b2])
        cut = cfg.above_ground_cut_px
        d_all = np.maximum(sys_.depth(u[:UNKNOWNS_WITH_HEADING] if sys_.m >= UNKNOWNS_WITH_HEADING else u), MIN_DEPTH)
        for _ in range(5 if cut > 0 else 3):
            if inl.sum() < MIN_FIT_POINTS:
                return None
            w_used = 1.0 / d_all
            wgt = np.tile(inl * w_used, 2)  # 1/depth on inliers, 0 elsewhere
            aw = a_all * wgt[:, None]
            ata1 = aw.T @ aw
            atb = aw.T @ (b_all * wgt)
            if sys_.prior is not None:
                ata1 = ata1 + sys_.prior.T @ sys_.prior
            if _ill_conditioned(ata1):
                return None
            u = np.linalg.solve(ata1, atb)
            rows_inl = inl
            d_all = np.maximum(sys_.depth(u[:UNKNOWNS_WITH_HEADING] if sys_.m >= UNKNOWNS_WITH_HEADING else u),
                               MIN_DEPTH)
            res = a_all @ u - b_all
            e1, e2 = res[:n] / d_all, res[n:] / d_all
            err = f * np.sqrt(e1 * e1 + e2 * e2)
            new_inl = err < cfg.ransac_threshold_px
            if cut > 0:
                # (e1, e2) is observed minus predicted (normalized). The flow the translation since
                # the keyframe gives a ground point is -(a . dC) / depth; a point above the ground
                # moves further along it (by flow * h / (depth - h)), a point on the ground does not.
                tf = -(a_all[:, :3] @ (u[:3] - self._c_kf))
                tf1, tf2 = tf[:n] / d_all, tf[n:] / d_all
                tfn = np.sqrt(tf1 * tf1 + tf2 * tf2)
                ahead = f * (e1 * tf1 + e2 * tf2) / np.maximum(tfn, 1e-12)
                new_inl &= ~((f * tfn > cfg.above_ground_min_flow_px) & (ahead > cut))
            if (new_inl == inl).all():
                break
            inl = new_inl
        if inl.sum() < MIN_FIT_POINTS:
            return None
        # Residual variance of the last fit: its inlier equations with its weights, and the prior.
        r_fit = np.concatenate([(res[:n] * w_used)[rows_inl], (res[n:] * w_used)[rows_inl]])
        n_rows = 2 * int(rows_inl.sum())
        if sys_.prior is not None:
            r_fit = np.concatenate([r_fit, sys_.prior @ u])
            n_rows += 2
        sigma2 = float(r_fit @ r_fit) / max(1, n_rows - len(u))
        rms_px = float(np.sqrt(np.mean(err[inl] ** 2)))
        return u, inl, ata1, sigma2, rms_px

    # ---- the step -------------------------------------------------------------------------------

    def step(self, image: np.ndarray, roll_rad: float, pitch_rad: float, yaw_rad: float, alt_m: float,
             t_s: float, body_rates_rad_s: tuple[float, float, float] | None = None) -> VoResult:
        """Process one frame taken at ``t_s`` with the autopilot's attitude and barometric altitude.

        ``body_rates_rad_s``: the body rates (p, q, r: FRD, the gyros) at ``t_s``; with a rolling
        shutter (``camera.readout_s`` > 0) each point gets the rotation of its row's time (see the
        module docstring). None, or a global shutter: one rotation for the whole frame."""
        cfg = self.config
        require_grey_frame(image, self.camera)
        self._set_row_turn(body_rates_rad_s)
        if not (math.isfinite(alt_m) and alt_m >= cfg.min_alt_m and math.isfinite(t_s)
                and all(math.isfinite(a) for a in (roll_rad, pitch_rad, yaw_rad))):
            self._prev_img = None
            return _not_ok(BAD_INPUT, keyframe=self._keyframe)
        r_k = self._r_ned_from_cam(roll_rad, pitch_rad, yaw_rad)
        if self._prev_img is None or self._prev_t is None or len(self._pts) == 0:
            started = self._start_keyframe(image, np.zeros((0, 2), np.float32), r_k, alt_m)
            self._remember(image, t_s, started)
            return _not_ok(FIRST_FRAME if started else TOO_LITTLE_TEXTURE, keyframe=self._keyframe,
                           new_keyframe=started)
        dt = t_s - self._prev_t
        if not dt > 0:
            self._prev_img = None
            return _not_ok(BAD_INPUT, keyframe=self._keyframe)
        return self._increment(image, r_k, alt_m, t_s, dt)

    def _increment(self, image: np.ndarray, r_k: np.ndarray, alt_m: float, t_s: float, dt: float) -> VoResult:
        """Track the keyframe's points into this frame, solve the camera position against their
        ground points (PnP with the AHRS rotation), vet the motion; a failure starts a keyframe."""
        cfg = self.config
        c_pred = self._c_prev + (self._vel * dt if self._vel_ok else 0.0)
        nxt, ok = self._track(image, r_k, c_pred)
        tracked = int(ok.sum())
        if tracked < cfg.min_tracked:
            return self._fail(TRACKING_LOST, image, nxt[ok], r_k, alt_m, t_s, tracked, 0, dt)
        ground, pts, pts_kf = self._ground[ok], nxt[ok], self._pts_kf[ok]
        # (A rolling shutter: each point's camera is the frame's moved by its row's shift, the same
        # as the point moved back by it for a camera that stays where the frame's is.)
        shifts = self._row_shifts(pts[:, 1])
        sol = self._solve(ground if shifts is None else ground - shifts, self._normalized(pts),
                          self._row_rotations(r_k, pts[:, 1]), c_pred, self._yaw_corr)
        if sol is None:
            return self._fail(PNP_FAILED, image, pts, r_k, alt_m, t_s, tracked, 0, dt)
        c, _yaw_corr, inl, _cov_c, _rms_px = sol
        n_inl = int(inl.sum())
        if n_inl < cfg.min_inliers or n_inl < cfg.min_inlier_ratio * tracked:
            return self._fail(TOO_FEW_INLIERS, image, pts, r_k, alt_m, t_s, tracked, n_inl, dt)
        delta = c - self._c_prev
        if (math.hypot(delta[0], delta[1]) > cfg.max_speed_m_s * dt
                or abs(delta[2]) > cfg.max_vertical_speed_m_s * dt):
            return self._fail(IMPLAUSIBLE_MOTION, image, pts[inl], r_k, alt_m, t_s, tracked, n_inl, dt)
        return self._accept(image, r_k, alt_m, t_s, dt, sol, (ground, pts, pts_kf), tracked)

    def _track(self, image: np.ndarray, r_k: np.ndarray, c_pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pyramidal Lucas-Kanade from where the keyframe's ground points should appear now (the
        attitude and the predicted position): (positions in this frame, tracked mask)."""
        cfg, cam = self.config, self.camera
        r_pred = rotation_about_down(self._yaw_corr) @ r_k
        if self._row_turn is None:
            guess = self._project(self._ground, c_pred, r_pred).astype(np.float32)
        else:
            # Each point's camera at the row it is predicted at: from its row in the last frame,
            # then once more from the row of that prediction.
            rows = self._pts[:, 1]
            for _ in range(2):
                shifts = self._row_shifts(rows)
                guess = self._project(self._ground if shifts is None else self._ground - shifts, c_pred,
                                      self._row_rotations(r_pred, rows))
                rows = np.where(np.isfinite(guess[:, 1]), guess[:, 1], self._pts[:, 1])
            guess = guess.astype(np.float32)
        bad_guess = ~np.isfinite(guess).all(axis=1)
        guess[bad_guess] = self._pts[bad_guess]
        nxt, status, err = cv2.calcOpticalFlowPyrLK(
            self._prev_img, image, self._pts.reshape(-1, 1, 2), guess.reshape(-1, 1, 2).copy(),
            winSize=(cfg.lk_window_px, cfg.lk_window_px), maxLevel=cfg.lk_levels, criteria=self._lk_criteria,
            flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        nxt = nxt.reshape(-1, 2)
        ok = (status.reshape(-1) == 1) & (err.reshape(-1) < cfg.lk_max_error)
        ok &= (nxt[:, 0] >= 0) & (nxt[:, 0] <= cam.width_px - 1) & (nxt[:, 1] >= 0) & (nxt[:, 1] <= cam.height_px - 1)
        return nxt, ok

    def _accept(self, image: np.ndarray, r_k: np.ndarray, alt_m: float, t_s: float, dt: float, sol: tuple,
                tracks: tuple[np.ndarray, np.ndarray, np.ndarray], tracked: int) -> VoResult:
        """A good increment: keep the inlier tracks, start a new keyframe after a long baseline or
        a large loss (in the solved heading with ``track_heading``), and report the increment."""
        cfg = self.config
        c, yaw_corr, inl, cov_c, rms_px = sol
        ground, pts, pts_kf = tracks
        n_inl = int(inl.sum())
        delta = c - self._c_prev
        cov = self._increment_cov(delta, cov_c, alt_m)
        self._vel = delta / dt
        self._vel_ok = True
        self._c_prev = c
        self._yaw_corr = yaw_corr
        self._pts, self._ground, self._pts_kf = pts[inl], ground[inl], pts_kf[inl]
        travel = float(np.median(np.linalg.norm(self._pts - self._pts_kf, axis=1)))
        new_kf = (travel > cfg.keyframe_shift_px or n_inl < cfg.keyframe_keep_ratio * self._n_kf
                  or n_inl < 2 * cfg.min_inliers)
        position = c - self._c_kf
        kf_id = self._keyframe
        heading_corr = 0.0
        if new_kf:
            if cfg.solve_yaw and cfg.track_heading:
                # The new keyframe in this frame's solved heading; the caller gives it from now on.
                heading_corr = yaw_corr
                self._start_keyframe(image, self._pts, rotation_about_down(yaw_corr) @ r_k, alt_m)
            else:
                self._start_keyframe(image, self._pts, r_k, alt_m)
        self._remember(image, t_s, True)
        return VoResult(True, delta, cov, n_inl, tracked, None, kf_id, new_kf, rms_px, position, dt,
                        heading_correction_rad=heading_corr)

    def rotate_frame(self, d_rad: float) -> None:
        """The caller's heading reference turns by ``d_rad`` (a landmark fix corrected it): turn
        the keyframe's ground points, camera positions and velocity with it, about the current
        camera, so that this keyframe stays consistent with the headings given from now on."""
        if d_rad == 0.0 or len(self._ground) == 0:
            return
        r = rotation_about_down(d_rad)
        pivot = self._c_prev.copy()
        pivot[2] = 0.0
        self._ground = (self._ground - pivot) @ r.T + pivot
        self._c_kf = (self._c_kf - pivot) @ r.T + pivot
        self._vel = r @ self._vel

    # ---- helpers --------------------------------------------------------------------------------

    def _increment_cov(self, delta: np.ndarray, cov_c: np.ndarray, alt_m: float) -> np.ndarray:
        """Least-squares covariance plus the errors that accumulate: scale along, heading across."""
        cfg = self.config
        cov = 2.0 * cov_c  # position now and at the previous frame, both against the keyframe
        dh = float(math.hypot(delta[0], delta[1]))
        if dh > MIN_INCREMENT_M:
            u = np.array([delta[0] / dh, delta[1] / dh, 0.0])
            v = np.array([-u[1], u[0], 0.0])
            s_along = cfg.altitude_sigma_m / alt_m * dh
            s_across = cfg.yaw_sigma_rad * dh
            cov = cov + s_along**2 * np.outer(u, u) + s_across**2 * np.outer(v, v)
        return 0.5 * (cov + cov.T)

    def _remember(self, image: np.ndarray, t_s: float, ok: bool) -> None:
        self._prev_img = image.copy() if ok else None
        self._prev_t = t_s if ok else None
        if not ok:
            self._vel_ok = False

    def _fail(self, reason: str, image: np.ndarray, keep_pts: np.ndarray, r_k: np.ndarray, alt_m: float,
              t_s: float, tracked: int, inliers: int, dt: float) -> VoResult:
        """No increment for this frame; start a keyframe on it so the next frame can be measured."""
        self._vel_ok = False
        started = self._start_keyframe(image, keep_pts, r_k, alt_m)
        self._remember(image, t_s, started)
        return _not_ok(reason, tracked, inliers, self._keyframe, started, dt)


def r3_of(r_cam_from_ned: np.ndarray) -> np.ndarray:
    """The optical axis in NED (third row of R_cam_from_ned): depth = r3 . (X - C)."""
    return r_cam_from_ned[2]


@dataclass(frozen=True)
class _System:
    """The linear pinhole equations of :meth:`VisualOdometry._solve`, two per point (rows of a1, a2)."""

    a1: np.ndarray  # (n, m)
    a2: np.ndarray
    b1: np.ndarray  # (n,)
    b2: np.ndarray
    ground_depth: np.ndarray  # (n,) r3 . X: depth of each point from a camera at the origin
    r3: np.ndarray  # the optical axis in NED, (3,), or each point's, (n, 3) (rolling shutter)
    w_depth: np.ndarray  # (n,) d(depth)/d(delta)
    u_guess: np.ndarray  # the prediction, as unknowns
    m: int  # unknowns: 3 (position), 4 (+ heading), 6 (+ ground slope)
    prior: np.ndarray | None = None  # (2, m) prior rows (ground slope)

    def depth(self, u: np.ndarray) -> np.ndarray:
        """Depth of every point for unknowns ``u`` ((m,) or (g, m)): (n,) or (g, n)."""
        if self.r3.ndim == PER_POINT_NDIM - 1:  # one optical axis per point (rolling shutter)
            d = self.ground_depth - u[..., :3] @ self.r3.T
        else:
            d = self.ground_depth - np.asarray(u[..., :3] @ self.r3)[..., None]
        if u.shape[-1] >= UNKNOWNS_WITH_HEADING:
            d = d + u[..., 3:4] * self.w_depth
        return d


def _ill_conditioned(ata: np.ndarray) -> bool:
    """Condition number (2-norm) of the symmetric normal matrix above MAX_CONDITION: degenerate geometry."""
    ev = np.linalg.eigvalsh(ata)
    return not ev[0] > 0 or ev[-1] / ev[0] > MAX_CONDITION
