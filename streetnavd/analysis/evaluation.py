"""Reports (FORMATS.md section 6): errors against truth, fix counts, timing.

Errors are horizontal, in metres, of the navigator's estimate against the true position at the
frame time. "Near landmarks" means frames whose true position lies within thr1 of a waypoint that
has a landmark (the paper's figure of 1.4 m RMS is "near landmarks").

The navigator also runs during the climb to the mission height (VO only, no guidance): those
frames are reported apart (``climb``) and are not in ``rms_error_m`` and its siblings, which are
the mission's, from the first guided frame on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class FrameRecord:
    t_s: float
    est_ne: tuple[float, float]
    truth_ne: tuple[float, float] | None
    mode: str
    fix: bool
    frame_ms: float
    climb: bool = False  # before the mission started (climbing, estimate only)
    fix_ne: tuple[float, float] | None = None  # the accepted landmark fix (measurement) of this frame
    #: Simulator only: the position error that the AHRS roll/pitch error alone makes (NED m).
    tilt_ne: tuple[float, float] | None = None
    #: The navigator's horizontal covariance of ``est_ne`` (m^2): (nn, ne, ee).
    cov_ne_m2: tuple[float, float, float] | None = None
    #: The estimator's tuned covariance that sets its gains (m^2): (nn, ne, ee).
    gain_cov_ne_m2: tuple[float, float, float] | None = None
    #: The estimate the autopilot was sent for this frame: (north_m, east_m, (nn, ne, ee) m^2 with
    #: the error floor applied), or None.
    sent: tuple[float, float, tuple[float, float, float]] | None = None
    #: Height above the ground (m): the navigator's (the baro corrected by what it learnt, which
    #: sets VO's and the matcher's scale) and the truth under the nadir at the exposure.
    agl_est_m: float | None = None
    agl_true_m: float | None = None
    #: An accepted fix's height above the landmark from its image scale, and the truth there (m).
    fix_agl_m: float | None = None
    fix_agl_true_m: float | None = None
    #: The navigator's heading less the true one at the exposure (rad, wrapped), where known.
    yaw_err_rad: float | None = None


@dataclass
class Evaluator:
    landmark_points_ne: list[tuple[float, float]]
    thr1_m: float
    records: list[FrameRecord] = field(default_factory=list)

    def add(self, rec: FrameRecord) -> None:
        self.records.append(rec)

    def _mission(self) -> list[FrameRecord]:
        return [r for r in self.records if not r.climb]

    def errors_m(self, climb: bool = False) -> np.ndarray:
        return np.array([math.hypot(r.est_ne[0] - r.truth_ne[0], r.est_ne[1] - r.truth_ne[1])
                         for r in self.records if r.truth_ne is not None and r.climb == climb])

    def near_landmark_mask(self) -> np.ndarray:
        if not self.landmark_points_ne:
            return np.zeros(0, bool)
        pts = np.array(self.landmark_points_ne)
        truth = np.array([r.truth_ne for r in self._mission() if r.truth_ne is not None])
        if truth.size == 0:
            return np.zeros(0, bool)
        d = np.linalg.norm(truth[:, None, :] - pts[None, :, :], axis=2).min(axis=1)
        return d < self.thr1_m

    def report(self, **extra) -> dict:
        err = self.errors_m()
        ms = np.array([r.frame_ms for r in self.records]) if self.records else np.zeros(0)
        mission = self._mission()
        out: dict = {"frames": len(self.records)}
        if mission:
            out["flight_time_s"] = round(mission[-1].t_s - mission[0].t_s, 3)
            # Flown, not planned (that is mission_path_length_m): the truth's track where there
            # is truth, else the estimate's.
            known = all(r.truth_ne is not None for r in mission)
            track = np.array([r.truth_ne if known else r.est_ne for r in mission], dtype=np.float64)
            out["path_length_m"] = round(float(np.hypot(*np.diff(track, axis=0).T).sum()), 3) if len(track) > 1 else 0.0
            out["path_length_source"] = "truth" if known else "estimate"
        if err.size:
            near = self.near_landmark_mask()
            out["rms_error_m"] = _r(float(np.sqrt(np.mean(err**2))))
            out["max_error_m"] = _r(float(err.max()))
            out["rms_error_near_landmarks_m"] = _r(float(np.sqrt(np.mean(err[near] ** 2)))) if near.any() else None
            out["final_error_m"] = _r(float(err[-1]))
        else:
            out.update(rms_error_m=None, max_error_m=None, rms_error_near_landmarks_m=None, final_error_m=None)
        if ms.size:
            out["frame_ms_p50"] = _r(float(np.percentile(ms, 50)))
            out["frame_ms_p99"] = _r(float(np.percentile(ms, 99)))
        climb = self.errors_m(climb=True)
        n_climb = sum(r.climb for r in self.records)
        out["climb"] = {"frames": n_climb,
                        "rms_error_m": _r(float(np.sqrt(np.mean(climb**2)))) if climb.size else None,
                        "max_error_m": _r(float(climb.max())) if climb.size else None}
        out["fix_error_m"] = self.fix_errors()
        ground = self.ground_height()
        if ground is not None:
            out["height_above_ground"] = ground
        consistency = self.consistency()
        if consistency is not None:
            out["consistency"] = consistency
        budget = self.attitude_budget()
        if budget is not None:
            out["attitude_error_budget"] = budget
        heading = self.heading_error()
        if heading is not None:
            out["heading_error_deg"] = heading
        out.update(extra)
        return plain(out)

    def heading_error(self) -> dict | None:
        """The mission's heading error (deg): rms, max and final of the navigator's heading against
        truth. Every metre VO flies carries sin(error) of cross-track drift."""
        e = np.degrees(np.abs([r.yaw_err_rad for r in self._mission() if r.yaw_err_rad is not None]))
        if not e.size:
            return None
        return {"rms": _r(float(np.sqrt(np.mean(e**2)))), "max": _r(float(e.max())), "final": _r(float(e[-1]))}

    def attitude_budget(self) -> dict | None:
        """The mission's error split into what the AHRS tilt error makes and the rest.

        Every camera-derived position (VO and fixes alike) carries ``h * tilt error``; no image
        measurement can remove it at this field of view, so it is a floor set by the autopilot,
        not by the navigator. ``rest_*`` is the navigator's own error once it is taken out.
        """
        recs = [r for r in self._mission() if r.tilt_ne is not None and r.truth_ne is not None]
        if not recs:
            return None
        tilt = np.array([r.tilt_ne for r in recs])
        err = np.array([(r.est_ne[0] - r.truth_ne[0], r.est_ne[1] - r.truth_ne[1]) for r in recs])
        t = np.hypot(tilt[:, 0], tilt[:, 1])
        rest = np.hypot(*(err - tilt).T)
        return {"tilt_rms_m": _r(float(np.sqrt(np.mean(t**2)))), "tilt_max_m": _r(float(t.max())),
                "rest_rms_m": _r(float(np.sqrt(np.mean(rest**2)))), "rest_max_m": _r(float(rest.max()))}

    def consistency(self) -> dict | None:
        """Is the covariance honest? The mission's normalised estimation error squared against truth.

        NEES = e^T P^-1 e for the horizontal error e and covariance P of each frame; its mean per
        degree of freedom is 1 for an honest filter (above: overconfident), and an honest one has
        1 % of frames outside the 2-D 99 % ellipse (NEES > 9.21, chi-square with 2 dof). Given for
        the navigator's own covariance and, where known, for the one sent to the autopilot (with
        the error floor that the EKF's weighting depends on).
        """
        mission = [r for r in self._mission() if r.truth_ne is not None]
        pairs = {"navigator": [(r.est_ne, r.truth_ne, r.cov_ne_m2) for r in mission if r.cov_ne_m2 is not None],
                 "gains": [(r.est_ne, r.truth_ne, r.gain_cov_ne_m2) for r in mission if r.gain_cov_ne_m2 is not None],
                 "sent": [((r.sent[0], r.sent[1]), r.truth_ne, r.sent[2]) for r in mission if r.sent is not None]}
        out: dict = {}
        for key, rows in pairs.items():
            if not rows:
                continue
            nees = np.array([_nees(*row) for row in rows])
            out[key] = {"frames": len(nees), "nees_per_dof": _r(float(np.mean(nees)) / 2.0),
                        "nees_per_dof_p50": _r(float(np.median(nees)) / 2.0),
                        "outside_99_share": _r(float(np.mean(nees > CHI2_2DOF_99)))}
        return out or None

    def ground_height(self) -> dict | None:
        """The height above the ground against truth: the navigator's over the mission (it scales
        VO and the landmark search) and each accepted fix's from its image scale (Eq. 3, refined
        by the correlation), or None without truth."""
        mission = [r for r in self._mission() if r.agl_est_m is not None and r.agl_true_m is not None]
        fixes = [r for r in self.records if r.fix_agl_m is not None and r.fix_agl_true_m is not None]
        if not mission and not fixes:
            return None
        out: dict = {}
        if mission:
            e = np.array([r.agl_est_m - r.agl_true_m for r in mission])
            out["estimate"] = {"frames": len(e), "rms_m": _r(float(np.sqrt(np.mean(e**2)))),
                               "max_m": _r(float(np.abs(e).max())), "mean_m": _r(float(e.mean()))}
        if fixes:
            e = np.array([r.fix_agl_m - r.fix_agl_true_m for r in fixes])
            out["fixes"] = {"count": len(e), "rms_m": _r(float(np.sqrt(np.mean(e**2)))),
                            "max_m": _r(float(np.abs(e).max())), "mean_m": _r(float(e.mean()))}
        return out

    def fix_errors(self) -> dict:
        """Accepted landmark fixes (the measurements, climb included) against truth at their frame.

        A fix's error sets the error the next VO leg starts from; a mean that is not near zero
        is a bias (geometry, attitude or ground height), not noise.
        """
        d = np.array([(r.fix_ne[0] - r.truth_ne[0], r.fix_ne[1] - r.truth_ne[1]) for r in self.records
                      if r.fix_ne is not None and r.truth_ne is not None]).reshape(-1, 2)
        if not len(d):
            return {"count": 0}
        e = np.hypot(d[:, 0], d[:, 1])
        return {"count": len(e), "p50": _r(float(np.median(e))), "p95": _r(float(np.percentile(e, 95))),
                "max": _r(float(e.max())), "mean_north": _r(float(d[:, 0].mean())),
                "mean_east": _r(float(d[:, 1].mean()))}


#: The 99 % point of the chi-square distribution with 2 degrees of freedom: -2 ln(0.01).
CHI2_2DOF_99 = -2.0 * math.log(0.01)


def _nees(est_ne, truth_ne, cov: tuple[float, float, float]) -> float:
    """e^T P^-1 e of a horizontal error against a 2x2 covariance given as (nn, ne, ee)."""
    en, ee = est_ne[0] - truth_ne[0], est_ne[1] - truth_ne[1]
    pnn, pne, pee = cov
    det = pnn * pee - pne * pne
    if det <= 0.0:
        return math.inf
    return (pee * en * en - 2.0 * pne * en * ee + pnn * ee * ee) / det


def fix_ne_of(result) -> tuple[float, float] | None:
    """The accepted fix of a NavResult (from its diagnostics), or None."""
    d = result.diagnostics
    if not result.fix_applied or d.get("fix_north_m") is None:
        return None
    return float(d["fix_north_m"]), float(d["fix_east_m"])


def tilt_offset_ne(inputs, pose) -> tuple[float, float] | None:
    """Where the AHRS roll/pitch error alone puts a camera-derived position (NED metres).

    A down-looking camera takes the vehicle to be where the image centre's ground point is, less
    the offset that the attitude says the tilt makes: a pitch read ``dp`` too high puts the
    estimate ``h * dp`` behind the vehicle, a roll read ``dr`` too high ``h * dr`` to its right.
    VO and landmark fixes share this error (both use the attitude), so no camera measurement
    removes it; the report gives it apart (``attitude_error_budget``). Truth only: evaluation.
    """
    if inputs is None:
        return None
    roll, pitch = float(inputs[0]), float(inputs[1])
    d_roll = math.remainder(roll - pose.roll_rad, math.tau)
    d_pitch = math.remainder(pitch - pose.pitch_rad, math.tau)
    h = -pose.down_m
    c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    back, right = -h * math.tan(d_pitch), h * math.tan(d_roll)
    return back * c - right * s, back * s + right * c


def _r(v: float) -> float:
    return round(v, 4)


def plain(value):
    """The same data with numpy scalars and arrays turned into JSON-ready Python values."""
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
