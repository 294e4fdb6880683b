"""Algorithm 1 and Eq. 3 on rendered frames of the paper's intersections, against simulator truth.

Frames are rendered from the true pose with up to 7 deg of tilt; the matcher levels them with an
AHRS attitude that is 0.3 deg off in roll and pitch, predicts the heading 2 deg off and the
altitude 1 m high, as the autopilot would. Truth: the landmark street's kerb lines projected into
the level view, the true yaw and the true ground scale (height / focal length).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.core.borders import TemplateModel, angle_diff_rad
from streetnavd.core.geometry import CameraModel, Pose, project_ned
from streetnavd.core.landmark import LandmarkMatcher
from streetnavd.sim.render import Renderer

ALT_M = 100.0
YAWS_DEG = list(range(0, 360, 30))


def _true_kerbs_level_px(world, site, pose: Pose, camera: CameraModel, h_lvl: np.ndarray):
    """Both kerb lines of the landmark street as (point, unit direction) in the matcher's level view.

    The kerbs are projected into the real (tilted) frame from the true pose, then through the
    levelling homography the matcher used (built from the biased AHRS attitude).
    """
    st = world.street(site.street)
    base = np.array([st.north0_m, st.east0_m])
    along0, _ = st.local_coords(site.intersection.north_m, site.intersection.east_m)
    out = []
    for side in (-1.0, 1.0):
        ground = np.array([[*(base + (along0 + da) * st.direction + side * st.width_m / 2.0 * st.normal), 0.0]
                           for da in (-25.0, 25.0)])
        uv = project_ned(camera, pose, ground)
        m = np.c_[uv, np.ones(2)] @ h_lvl.T
        pts = m[:, :2] / m[:, 2:3]
        d = pts[1] - pts[0]
        out.append((pts[0], d / np.linalg.norm(d)))
    return out


def _distance_to_line(p: np.ndarray, line: tuple[np.ndarray, np.ndarray]) -> float:
    q, d = line
    r = p - q
    return float(abs(r[0] * d[1] - r[1] * d[0]))


@pytest.fixture(scope="module")
def rendered_alignments(paper):
    """(waypoint index, pose, FrameAlignment) for 12 yaws over each of the 7 waypoints."""
    cam = CameraModel.default(300, 300)
    rend = Renderer(paper.world, cam, seed=21)
    rng = np.random.default_rng(4)
    out = []
    for i, wp in enumerate(paper.mission.waypoints):
        lm = wp.landmark
        m = LandmarkMatcher(cam, lm.template, lm.gsd_m_px, lm.street_width_m, wp.north_m, wp.east_m)
        for k, yaw_deg in enumerate(YAWS_DEG):
            r, a = 8.0 * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
            tilt, ta = math.radians(7.0) * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
            pose = Pose(wp.north_m + r * math.cos(a), wp.east_m + r * math.sin(a), -ALT_M,
                        tilt * math.cos(ta), tilt * math.sin(ta), math.radians(yaw_deg))
            img = rend.render(pose, t_s=0.1 * k)
            err = rng.normal(0.0, 2.0, 2)
            yaw_pred = pose.yaw_rad + math.radians(2.0)
            # Steps 1 and 2 of the matcher: level the frame, then the borders and Eq. 3.
            fa = m._prepare(img, pose.roll_rad + math.radians(0.3), pose.pitch_rad + math.radians(0.3),
                            yaw_pred, ALT_M + 1.0, pose.north_m + err[0], pose.east_m + err[1], np.eye(2) * 4.0)
            if fa.reason is None:
                m._find_borders(fa, yaw_pred)
            out.append((i, pose, fa))
    return cam, out


def test_template_borders_are_the_landmark_street(paper):
    for wp, site in zip(paper.mission.waypoints, paper.sites, strict=True):
        lm = wp.landmark
        tm = TemplateModel.build(lm.template, lm.gsd_m_px, lm.street_width_m)
        st = paper.world.street(site.street)
        true_angle = (st.azimuth_rad - math.pi / 2) % math.pi  # north-up image: x east, y south
        assert tm.ok, wp.name
        err_deg = math.degrees(angle_diff_rad(tm.borders.angle_rad, true_angle))
        assert err_deg < 0.5, f"{wp.name}: template border direction {err_deg:.2f} deg off"
        assert tm.borders.width_px / tm.width_px - 1 == pytest.approx(0.0, abs=0.06), wp.name
        assert tm.borders.polarity == 1, wp.name  # asphalt darker than its kerbs


def _is_true_kerb_pair(paper, cam, i, pose, fa) -> bool:
    """Both borders lie on the landmark street's two true kerbs (ends within 1.5 px, middles 1 px)."""
    kerbs = _true_kerbs_level_px(paper.world, paper.sites[i], pose, cam, fa.h_lvl)
    x0, y0 = fa.roi_origin_px
    which = []
    for b in fa.borders.lines:
        ends = [np.array([b.x1_px + x0, b.y1_px + y0]), np.array([b.x2_px + x0, b.y2_px + y0])]
        mid = np.array(b.midpoint_px) + np.array([x0, y0])
        d = [max(_distance_to_line(e, k) for e in ends) for k in kerbs]
        k = int(np.argmin(d))
        if d[k] > 1.5 or _distance_to_line(mid, kerbs[k]) > 1.0:
            return False
        which.append(k)
    return which[0] != which[1]


@pytest.mark.slow
def test_algorithm1_finds_the_kerbs_of_the_landmark_street_at_many_yaws(paper, rendered_alignments):
    cam, cases = rendered_alignments
    found = [(i, pose, fa) for i, pose, fa in cases if fa.borders is not None and fa.borders.ok]
    wrong = [f"wp{i + 1} yaw {math.degrees(pose.yaw_rad) % 360:.0f}" for i, pose, fa in found
             if not _is_true_kerb_pair(paper, cam, i, pose, fa)]
    n, correct = len(cases), len(found) - len(wrong)
    print(f"\nAlgorithm 1 on {n} rendered frames: borders found in {len(found)}, the true kerbs in {correct}; "
          f"other pairs: {wrong}")
    assert len(found) >= 0.8 * n, f"borders found in only {len(found)} of {n} frames"
    assert correct >= 0.9 * len(found), f"only {correct} of {len(found)} found pairs are the true kerbs: {wrong}"


@pytest.mark.slow
def test_eq3_angle_within_half_a_degree_and_scale_within_2_percent(paper, rendered_alignments):
    cam, cases = rendered_alignments
    rows = []  # (true kerb pair?, |psi error| deg, |scale error|)
    for i, pose, fa in cases:
        if fa.alignment is None:
            continue
        psi = abs(math.degrees(math.remainder(fa.alignment.psi_rad - pose.yaw_rad, 2 * math.pi)))
        rows.append((_is_true_kerb_pair(paper, cam, i, pose, fa), psi,
                     abs(fa.alignment.scale_m_px / (pose.alt_m / cam.fx_px) - 1.0)))
    good = np.array([r[1:] for r in rows if r[0]])
    bad = [(round(r[1], 2), round(100 * r[2], 1)) for r in rows if not r[0]]
    psi_all = np.array([r[1] for r in rows])
    scale_all = np.array([r[2] for r in rows])
    print(f"\nEq. 3 on {len(rows)} frames (tilt <= 7 deg): with the true kerbs ({len(good)}): |psi err| "
          f"p50 {np.median(good[:, 0]):.3f} max {good[:, 0].max():.3f} deg, |scale err| p50 "
          f"{100 * np.median(good[:, 1]):.2f} % max {100 * good[:, 1].max():.2f} %; other pairs (psi deg, "
          f"scale %): {bad}; all frames: {100 * (psi_all <= 0.5).mean():.0f} % within 0.5 deg, "
          f"{100 * (scale_all <= 0.02).mean():.0f} % within 2 %")
    assert len(good) >= 0.8 * len(cases)
    assert good[:, 0].max() <= 0.5
    assert good[:, 1].max() <= 0.02
