"""Navigator state machine in a closed loop with a kinematic vehicle and synthetic VO and fixes.

The vision pieces are replaced by fakes with known errors (VO scale and heading error, fix noise),
so these tests pin the navigator's own logic: modes by thr1, waypoint switching by thr2, fixes
removing drift, offsets learnt, completion.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel
from streetnavd.core.guidance import GuidanceParams
from streetnavd.core.mission import Guidance, Landmark, Mission, Waypoint
from streetnavd.core.navigator import MODE_LANDMARK, MODE_VO, NavConfig, Navigator


@dataclass
class _Vo:
    ok: bool
    delta_ned_m: np.ndarray
    cov_ned_m2: np.ndarray
    reason: str | None
    inliers: int = 100


@dataclass
class _Fix:
    accepted: bool
    north_m: float = 0.0
    east_m: float = 0.0
    cov_ne_m2: np.ndarray | None = None
    reason: str | None = None
    yaw_rad: float | None = None
    alt_from_scale_m: float | None = None
    score: float = 0.9
    heading_only: bool = False
    common_var_m2: float = 0.0  # LandmarkFix: the part of cov_ne_m2 the fixes share


class World:
    """Truth for the fakes: the vehicle state the test integrates."""

    def __init__(self):
        self.pos = np.zeros(2)
        self.prev = np.zeros(2)
        self.yaw = 0.0


class FakeVo:
    """Increments with a 3 % scale error and a heading error the AHRS does not know about."""

    def __init__(self, world: World, heading_err_deg: float = 3.0, scale: float = 1.03,
                 outage_s: tuple[float, float] | None = None):
        self.w = world
        self.err = math.radians(heading_err_deg)
        self.scale = scale
        self.first = True
        self.outage_s = outage_s

    def step(self, image, roll, pitch, yaw, alt, t):
        if self.first:
            self.first = False
            return _Vo(False, np.zeros(3), np.zeros((3, 3)), "first_frame")
        if self.outage_s is not None and self.outage_s[0] <= t < self.outage_s[1]:
            return _Vo(False, np.zeros(3), np.zeros((3, 3)), "too_little_texture", inliers=0)
        d = (self.w.pos - self.w.prev) * self.scale
        c, s = math.cos(self.err), math.sin(self.err)
        d = np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], 0.0])
        return _Vo(True, d, np.eye(3) * 1e-4, None)


class FakeMatcher:
    def __init__(self, world: World, wp: Waypoint, rng: np.random.Generator, blind: bool = False):
        self.w, self.wp, self.rng, self.blind = world, wp, rng, blind

    def match(self, image, roll, pitch, yaw, alt, pn, pe, cov):
        if self.blind:
            return _Fix(False, reason="no_borders")
        if np.hypot(*(self.w.pos - [self.wp.north_m, self.wp.east_m])) > 15.0:
            return _Fix(False, reason="outside_search_window")
        n, e = self.w.pos + self.rng.normal(0, 0.1, 2)
        return _Fix(True, float(n), float(e), np.eye(2) * 0.01, yaw_rad=self.w.yaw, alt_from_scale_m=100.0)


def _mission() -> Mission:
    lm = Landmark(template_path=None, gsd_m_px=0.2, street_width_m=10.0, template=np.zeros((100, 100), np.uint8))
    pts = [(60, 20), (60, 100), (0, 140), (-40, 80)]
    wps = tuple(Waypoint(f"wp{i}", float(n), float(e), lm) for i, (n, e) in enumerate(pts, 1))
    return Mission(name="t", altitude_m=100.0, waypoints=wps, guidance=Guidance())


class AmbiguousMatcher(FakeMatcher):
    """Every frame matches in two places: no position, but the heading (``heading_only``)."""

    def __init__(self, *args, yaw_error_deg: float = 0.0, **kw):
        super().__init__(*args, **kw)
        self.yaw_error_rad = math.radians(yaw_error_deg)

    def match(self, image, roll, pitch, yaw, alt, pn, pe, cov):
        if np.hypot(*(self.w.pos - [self.wp.north_m, self.wp.east_m])) > 15.0:
            return _Fix(False, reason="outside_search_window")
        return _Fix(False, reason="peak_not_unique", heading_only=True,
                    yaw_rad=self.w.yaw + self.yaw_error_rad + float(self.rng.normal(0, 0.002)))


def _fly(use_landmarks: bool, seed: int = 0, ahrs_yaw_bias_deg: float = 0.0,
         vo_outage_s: tuple[float, float] | None = None, blind_waypoint: str | None = None,
         matcher=None):
    world = World()
    rng = np.random.default_rng(seed)
    mission = _mission()
    if matcher is None:
        def matcher(wp):
            return FakeMatcher(world, wp, rng, blind=wp.name == blind_waypoint)
    else:
        matcher = matcher(world, rng)
    nav = Navigator(mission, CameraModel.default(), NavConfig(use_landmarks=use_landmarks),
                    vo=FakeVo(world, outage_s=vo_outage_s), matcher_factory=matcher)
    vel = np.zeros(2)
    dt = 0.05
    log = []
    for k in range(6000):
        r = nav.step(None, 0.0, 0.0, world.yaw + math.radians(ahrs_yaw_bias_deg), 100.0, k * dt)
        log.append((r, world.pos.copy()))
        if r.mission_complete:
            break
        cmd = np.array([r.setpoint.vn_m_s, r.setpoint.ve_m_s])
        vel += (cmd - vel) * (dt / 0.8)
        world.prev = world.pos.copy()
        world.pos = world.pos + vel * dt
        world.yaw = r.setpoint.yaw_rad - math.radians(ahrs_yaw_bias_deg)  # the autopilot flies its AHRS yaw
    return nav, log, mission


def test_closed_loop_with_fixes_completes_near_every_waypoint():
    nav, log, mission = _fly(use_landmarks=True)
    assert nav.complete
    passes = {r.passed_waypoint: truth for r, truth in log if r.passed_waypoint}
    assert list(passes) == [w.name for w in mission.waypoints]
    for wp in mission.waypoints:
        assert np.hypot(*(passes[wp.name] - [wp.north_m, wp.east_m])) < 1.5
    assert all(s.accepted > 0 for s in nav.landmark_stats)
    modes = {r.mode for r, _ in log}
    assert modes == {MODE_VO, MODE_LANDMARK}
    # Landmark mode only inside thr1 of the current waypoint (by the estimate).
    for r, _ in log:
        if r.mode == MODE_LANDMARK:
            # On the frame a waypoint is passed the index has already moved on.
            wp = mission.waypoints[r.waypoint_index - (1 if r.passed_waypoint else 0)]
            assert np.hypot(r.north_m - wp.north_m, r.east_m - wp.east_m) < 20.0 + 1.0


def test_heading_offset_is_learnt_from_the_fixes():
    # The AHRS reads 4 deg too much; fixes measure the true yaw from the street direction.
    nav, _, _ = _fly(use_landmarks=True, ahrs_yaw_bias_deg=4.0)
    assert nav.complete
    assert nav.estimator.fixes_applied > 20
    assert math.degrees(nav.estimator.yaw_offset_rad) == pytest.approx(-4.0, abs=0.2)


def test_ambiguous_matches_teach_the_heading_but_not_the_position():
    # Every landmark matches in two places: the AHRS heading error (4 deg) is learnt from the
    # frames' rotation all the same; the position is not touched (no fix applied).
    nav, _, _ = _fly(use_landmarks=True, ahrs_yaw_bias_deg=4.0,
                     matcher=lambda w, rng: (lambda wp: AmbiguousMatcher(w, wp, rng)))
    assert nav.estimator.fixes_applied == 0
    assert sum(s.heading_only for s in nav.landmark_stats) > 20
    assert math.degrees(nav.estimator.yaw_offset_rad) == pytest.approx(-4.0, abs=0.2)


def test_a_heading_only_measurement_far_from_the_heading_is_ignored():
    # A rotation 10 deg off the current heading is beyond NavConfig.heading_only_gate_rad.
    nav, _, _ = _fly(use_landmarks=True,
                     matcher=lambda w, rng: (lambda wp: AmbiguousMatcher(w, wp, rng, yaw_error_deg=10.0)))
    assert sum(s.heading_only for s in nav.landmark_stats) == 0
    assert abs(math.degrees(nav.estimator.yaw_offset_rad)) < 0.1


def test_vo_only_drifts_and_misses_the_waypoints():
    nav, log, mission = _fly(use_landmarks=False)
    assert nav.complete  # it believes it got there
    _r, truth = log[-1]
    last = mission.waypoints[-1]
    err = np.hypot(*(truth - [last.north_m, last.east_m]))
    assert err > 5.0  # 3 % scale and 3 deg heading over ~330 m


def test_speed_profile_follows_eq4():
    _, log, mission = _fly(use_landmarks=True)
    g = GuidanceParams()
    wp1, wp2 = mission.waypoints[0], mission.waypoints[1]  # the longest leg: 80 m

    def dist(r):
        return np.hypot(r.north_m - wp2.north_m, r.east_m - wp2.east_m)

    def from_prev(r):
        return np.hypot(r.north_m - wp1.north_m, r.east_m - wp1.east_m)

    first_leg = [r for r, _ in log if r.waypoint_index == 1]
    # beyond braking (10 m/s runs on 0.7 s, 7 m, and stops at 1.5 m/s^2 in 33 m) and past thr1
    far = [r for r in first_leg if dist(r) > 42 and from_prev(r) > 25]
    assert far and all(r.diagnostics["speed_target_m_s"] == pytest.approx(10.0) for r in far)
    assert max(r.setpoint.speed_m_s for r in far) > 8.0  # still accelerating at max_accel_m_s2
    # The target speed is Eq. 4 (lambda = d / thr1, lower bound V_min) outside the braking
    # distance, and the braking cap inside it: a speed v (less the 0.3 m/s margin) that, run on
    # for the response lag and then braked at max_decel, stops 0.5 m (thr2 / 2) short of d.
    checked = braking = 0
    for r in first_leg:
        d = dist(r)
        d_eq4 = min(d, from_prev(r))  # the nearer of the next and previous point
        eq4 = 10.0 if d_eq4 > 20.0 else max(d_eq4 / 20.0 * 10.0, 4.0)
        v = r.diagnostics["speed_target_m_s"]
        if d > 1.0:
            if v == pytest.approx(eq4, abs=1e-6):
                run = (eq4 - 0.3) * g.response_lag_s + (eq4 - 0.3) ** 2 / (2 * g.max_decel_m_s2)
                assert run <= d - 0.5 + 1e-6  # Eq. 4 only where it still stops in time
            else:
                vb = v - 0.3
                assert v < eq4
                assert vb * g.response_lag_s + vb**2 / (2 * g.max_decel_m_s2) == pytest.approx(d - 0.5, abs=1e-6)
                braking += 1
            checked += 1
    assert checked > 50 and braking > 10
    # The command follows the target at most max_accel_m_s2 per second.
    for (a, _), (b, _) in itertools.pairwise(log):
        dv = math.hypot(b.setpoint.vn_m_s - a.setpoint.vn_m_s, b.setpoint.ve_m_s - a.setpoint.ve_m_s)
        assert dv <= g.max_accel_m_s2 * (b.t_s - a.t_s) + 1e-9


def test_sustained_vo_failure_holds_then_resumes():
    """VO fails for 3 s mid-leg: dead reckoning for vo_lost_after_s, then a hold (zero velocity),
    counted; the reported estimate never jumps; the flight resumes and completes."""
    _, normal, mission = _fly(use_landmarks=True)
    wp1 = mission.waypoints[0]
    # Mid-leg between wp1 and wp2 (80 m apart): more than thr1 from both, far from any fix.
    t0 = next(r.t_s for r, p in normal if r.waypoint_index == 1 and np.hypot(*(p - [wp1.north_m, wp1.east_m])) > 22)
    outage = (t0, t0 + 3.0)
    nav, log, mission = _fly(use_landmarks=True, vo_outage_s=outage)
    assert nav.complete
    during = [r for r, _ in log if outage[0] <= r.t_s < outage[1]]
    assert {r.health for r in during} == {"vo_degraded", "vo_lost"}
    lost = [r for r in during if r.health == "vo_lost"]
    assert lost[0].t_s == pytest.approx(outage[0] + nav.config.vo_lost_after_s, abs=0.06)
    # The target is a stop; the command ramps down to it at stop_decel_m_s2 (no step: no tilt spike).
    held = [r for r in lost if r.diagnostics["vo_hold"]]  # no landmark fix to carry the position
    assert len(held) > 0.5 * len(lost)
    assert all(r.diagnostics["speed_target_m_s"] == 0.0 for r in held)
    g = GuidanceParams()
    for a, b in itertools.pairwise(held):
        dt = b.t_s - a.t_s
        assert b.setpoint.speed_m_s == pytest.approx(max(0.0, a.setpoint.speed_m_s - g.stop_decel_m_s2 * dt), abs=1e-6)
    assert all(r.health == "ok" for r, _ in log if r.t_s >= outage[1])
    h = nav.health_report()
    assert h["vo_lost_events"] == 1
    assert h["longest_vo_outage_s"] == pytest.approx(3.0, abs=0.06)
    assert h["vo_lost_s"] == pytest.approx(2.0, abs=0.1)
    assert h["vo_failures"] == {"too_little_texture": len(during)}
    # No silent jump: the reported estimate moves at most what the vehicle can fly per frame.
    rep = np.array([(r.reported_north_m, r.reported_east_m) for r, _ in log])
    assert np.max(np.linalg.norm(np.diff(rep, axis=0), axis=1)) < 12.0 * 0.05


def test_a_landmark_that_never_matches_is_passed_after_the_wait_and_counted():
    nav, _, _ = _fly(use_landmarks=True, blind_waypoint="wp2")
    assert nav.complete
    h = nav.health_report()
    assert h["landmarks_passed_without_fix"] == ["wp2"]
    assert h["landmark_waits"] == 1
    # Hovering over it for at least landmark_wait_s (then passed as soon as the estimate is inside thr2).
    assert nav.config.landmark_wait_s <= h["landmark_wait_s"] < nav.config.landmark_wait_s + 5.0
    assert nav.landmark_stats[1].accepted == 0 and nav.landmark_stats[1].rejected["no_borders"] > 0
    assert all(s.accepted > 0 for i, s in enumerate(nav.landmark_stats) if i != 1)
