"""Navigator state machine in a closed loop with a kinematic vehicle and synthetic VO and fixes.

The vision pieces are replaced by fakes with known errors (VO scale and heading error, fix noise),
so these tests pin the navigator's own logic: modes by thr1, waypoint switching by thr2, fixes
removing drift, offsets learnt, completion.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from streetnavd.core.geometry import CameraModel
from streetnavd.core.guidance import GuidanceParams, HoldPoint, OrbitWatch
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
    aligned_by: str | None = None  # LandmarkFix: "borders" when Eq. 3 measured the kerbs (and their scale)
    alt_from_borders_m: float = float("nan")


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
        self.waypoint_ne = (wp.north_m, wp.east_m)

    def match(self, image, roll, pitch, yaw, alt, pn, pe, cov, alt_sigma_m=0.0, **_kw):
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

    def match(self, image, roll, pitch, yaw, alt, pn, pe, cov, alt_sigma_m=0.0, **_kw):
        if np.hypot(*(self.w.pos - [self.wp.north_m, self.wp.east_m])) > 15.0:
            return _Fix(False, reason="outside_search_window")
        return _Fix(False, reason="peak_not_unique", heading_only=True,
                    yaw_rad=self.w.yaw + self.yaw_error_rad + float(self.rng.normal(0, 0.002)))


def _fly(use_landmarks: bool, seed: int = 0, ahrs_yaw_bias_deg: float = 0.0,
         vo_outage_s: tuple[float, float] | None = None, blind_waypoint: str | None = None,
         matcher=None, after_s: float = 0.0, response_rotation_deg: float = 0.0, **config):
    """Fly the mission (and ``after_s`` more of the hold over the last waypoint): the navigator
    and, as truth, the kinematic vehicle it commands (first-order, 0.8 s velocity lag; with
    ``response_rotation_deg`` it flies each command turned by that, as an autopilot whose
    heading is off turns its accelerations). ``config``: NavConfig fields."""
    world = World()
    rng = np.random.default_rng(seed)
    mission = _mission()
    if matcher is None:
        def matcher(wp):
            return FakeMatcher(world, wp, rng, blind=wp.name == blind_waypoint)
    else:
        matcher = matcher(world, rng)
    nav = Navigator(mission, CameraModel.default(), NavConfig(use_landmarks=use_landmarks, **config),
                    vo=FakeVo(world, outage_s=vo_outage_s), matcher_factory=matcher)
    vel = np.zeros(2)
    dt = 0.05
    log = []
    done_at = None
    for k in range(6000):
        r = nav.step(None, 0.0, 0.0, world.yaw + math.radians(ahrs_yaw_bias_deg), 100.0, k * dt)
        log.append((r, world.pos.copy()))
        if r.mission_complete and done_at is None:
            done_at = r.t_s
        if done_at is not None and r.t_s >= done_at + after_s - 1e-9:
            break
        c, s_ = math.cos(math.radians(response_rotation_deg)), math.sin(math.radians(response_rotation_deg))
        cmd = np.array([c * r.setpoint.vn_m_s - s_ * r.setpoint.ve_m_s, s_ * r.setpoint.vn_m_s + c * r.setpoint.ve_m_s])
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


#: Eq. 4 with the default guidance (V_av 10 m/s, thr1 20 m, V_min 4 m/s): V = max(d / thr1 * V_av,
#: V_min) inside thr1, V_av beyond, d from the waypoint just left (the paper: the speed is recovered
#: at the same ratio). (distance m, target m/s), worked by hand.
EQ4_LEAVING = ((2.0, 4.0), (6.0, 4.0), (10.0, 5.0), (12.0, 6.0), (15.0, 7.5), (18.0, 9.0), (21.0, 10.0), (30.0, 10.0))
#: Approaching a waypoint the braking cap instead (in the closed loop every waypoint is approached
#: to stop): the speed v that, run on for the 1 s response lag and then braked at 1.5 m/s^2, stops
#: 0.5 m short, v + v^2 / 3 = d - 0.5, plus 0.3 m/s; worked by hand. Below Eq. 4's V_min near the
#: point; above V_av (so Eq. 4's 10 m/s) beyond 42 m.
BRAKING = ((40.0, 9.789), (30.0, 8.326), (20.0, 6.594), (15.0, 5.564), (10.0, 4.345), (5.0, 2.769), (2.0, 1.398))


def _target_at(leg, dist, d_m: float) -> float:
    """The speed target where the estimate's distance ``dist`` crosses ``d_m`` (first crossing),
    interpolated between the two frames either side of it (0.5 m apart at 10 m/s)."""
    for (a, da), (b, db) in itertools.pairwise(zip(leg, dist, strict=True)):
        if min(da, db) <= d_m <= max(da, db) and da != db:
            va, vb = a.diagnostics["speed_target_m_s"], b.diagnostics["speed_target_m_s"]
            return va + (vb - va) * (d_m - da) / (db - da)
    raise AssertionError(f"the leg never crosses {d_m} m")


def test_speed_profile_follows_eq4_and_brakes_to_arrive():
    g = GuidanceParams()
    assert (g.cruise_speed_m_s, g.thr1_m, g.min_speed_m_s, g.max_decel_m_s2, g.response_lag_s,
            g.max_accel_m_s2) == (10.0, 20.0, 4.0, 1.5, 1.0, 1.5)  # what the numbers above were worked for
    _, log, mission = _fly(use_landmarks=True, after_s=20.0)
    wp1, wp2 = mission.waypoints[0], mission.waypoints[1]  # the longest leg: 80 m
    first_leg = [r for r, _ in log if r.waypoint_index == 1 and not r.mission_complete]
    from_prev = [np.hypot(r.north_m - wp1.north_m, r.east_m - wp1.east_m) for r in first_leg]
    to_next = [np.hypot(r.north_m - wp2.north_m, r.east_m - wp2.east_m) for r in first_leg]
    for d, v in EQ4_LEAVING:
        assert _target_at(first_leg, from_prev, d) == pytest.approx(v, abs=0.02), f"{d} m after wp1"
    for d, v in BRAKING:
        assert _target_at(first_leg, to_next, d) == pytest.approx(v, abs=0.02), f"{d} m before wp2"
    # Mid-leg (over 20 m from wp1, over 42 m from wp2) the cruise speed, and the vehicle (truth)
    # gets up to it: measured 9.58 m/s at most with the 0.8 s lag.
    far = [r for r, a, b in zip(first_leg, from_prev, to_next, strict=True) if a > 21 and b > 43]
    assert far and all(r.diagnostics["speed_target_m_s"] == pytest.approx(10.0) for r in far)
    truth = np.array([p for _, p in log])
    speed = np.hypot(*np.diff(truth, axis=0).T) / 0.05
    assert 9.0 < speed.max() <= 10.0 + 1e-9
    # The command follows the target at most 1.5 m/s^2 (no step: no tilt spike); only a slow-down
    # where the vehicle must stop (the last leg, the hover) may fall at stop_decel_m_s2 (3.0).
    last_leg = len(mission.waypoints) - 1
    for (a, _), (b, _) in itertools.pairwise(log):
        dv = math.hypot(b.setpoint.vn_m_s - a.setpoint.vn_m_s, b.setpoint.ve_m_s - a.setpoint.ve_m_s)
        dt = b.t_s - a.t_s
        if dv > 1.5 * dt + 1e-9:
            assert b.waypoint_index >= last_leg and b.setpoint.speed_m_s < a.setpoint.speed_m_s
            assert dv <= g.stop_decel_m_s2 * dt + 1e-9
    # The vehicle arrives: braked to the last waypoint, it is still doing 2.8 m/s where the mission
    # completes (measured; 0.9 m from it), and 20 s of the hold later it is at rest over it
    # (measured: 0.28 m from it, 0.6 mm/s; the hold's dead band is 0.3 m, the fixes' noise 0.1 m).
    last = mission.waypoints[-1]
    assert speed[-1] < 0.05 and np.hypot(*(truth[-1] - [last.north_m, last.east_m])) < 0.5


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


def _turns_swept(log, mission) -> dict[str, float]:
    """Per waypoint, the most turns the bearing from the true position to it swept within thr1."""
    out = {}
    for wp in mission.waypoints:
        watch, most = OrbitWatch(20.0), 0.0
        for r, truth in log:
            if r.waypoint_index == mission.waypoints.index(wp):
                most = max(most, watch.update(truth[0], truth[1], wp.north_m, wp.east_m))
        out[wp.name] = most / math.tau
    return out


def test_a_waypoint_the_vehicle_circles_is_passed_after_one_turn():
    """An autopilot that turns every command by 30 deg makes the vehicle circle its waypoints
    instead of reaching them; after one turn around a waypoint it is passed and counted."""
    _, log0, mission = _fly(use_landmarks=True, response_rotation_deg=30.0, orbit_pass_turns=0.0)
    circled = _turns_swept(log0, mission)
    # The vehicle as it flies truly circled each waypoint it flies through (1.30-1.48 turns); the
    # last one, where the command may brake at stop_decel_m_s2, it reaches (0.27 turn; 1.45 at 1.5).
    last = mission.waypoints[-1].name
    assert min(v for k, v in circled.items() if k != last) > 1.25
    assert circled[last] < 0.5
    nav, log, _ = _fly(use_landmarks=True, response_rotation_deg=30.0)
    assert nav.complete
    h = nav.health_report()
    assert h["waypoints_passed_by_orbit"]
    assert [r.passed_waypoint for r, _ in log if r.passed_by_orbit] == h["waypoints_passed_by_orbit"]
    assert max(_turns_swept(log, mission).values()) < 1.1  # one turn by the estimate (1.04-1.05 by truth)
    assert log[-1][0].t_s < log0[-1][0].t_s - 10.0
    # Straight lines (no turned response): nothing is passed by orbit.
    straight, _, _ = _fly(use_landmarks=True)
    assert straight.health_report()["waypoints_passed_by_orbit"] == []


class LowGroundMatcher(FakeMatcher):
    """The landmarks' streets lie 12 m below the take-off ground: the fixes' scale says 112 m."""

    def match(self, image, roll, pitch, yaw, alt, pn, pe, cov, alt_sigma_m=0.0, **_kw):
        fix = super().match(image, roll, pitch, yaw, alt, pn, pe, cov, alt_sigma_m)
        return dataclasses.replace(fix, alt_from_scale_m=112.0) if fix.accepted else fix


def test_the_height_above_the_ground_is_learnt_from_the_fixes_and_the_baro_height_is_held():
    """Baro 100 m over streets 12 m low: the fixes' scale teaches the height above the ground
    (what VO and the matcher are scaled by; NavResult.height_above_ground_m), while the vehicle
    keeps the mission's height above the origin as the baro measures it (no climb command:
    mission altitude_m is above the origin, FORMATS.md) and reports that height as its down."""
    nav, log, _ = _fly(use_landmarks=True, matcher=lambda w, rng: (lambda wp: LowGroundMatcher(w, wp, rng)))
    assert nav.complete
    last = log[-1][0]
    assert last.height_above_ground_m == pytest.approx(112.0, abs=0.5)
    assert nav.ground.offset_m == pytest.approx(12.0, abs=0.5)
    assert last.down_m == pytest.approx(-100.0)
    assert max(abs(r.setpoint.vd_m_s) for r, _ in log) < 1e-9


@pytest.mark.parametrize("by_position", [True, False])
def test_a_hold_carries_the_point_it_holds_unless_told_to_fly_it_by_velocity(by_position):
    """Waiting at a landmark that never matches, and hovering at the end: the setpoints carry the
    point (the daemon sends it as a position target, streetnavd.onboard.hold_target); in flight
    to a waypoint they never do (the final approach by position target overshot more, not kept)."""
    nav, log, mission = _fly(use_landmarks=True, blind_waypoint="wp2", after_s=3.0, hold_by_position=by_position)
    assert nav.complete
    wp2, last = mission.waypoints[1], mission.waypoints[-1]
    waiting = [r for r, _ in log if r.waypoint_index == 1 and r.setpoint.hold_at is not None]
    hover = [r for r, _ in log if r.mission_complete]
    flying = [r for r, _ in log if not r.mission_complete and r.setpoint.hold_at is None]
    assert hover and flying
    if not by_position:
        assert not waiting and all(r.setpoint.hold_at is None for r in hover)
        return
    # Not complete and carrying a point: only while waiting at wp2 for its fix.
    assert all(r.waypoint_index == 1 for r, _ in log if r.setpoint.hold_at is not None and not r.mission_complete)
    assert waiting and {(r.setpoint.hold_at.north_m, r.setpoint.hold_at.east_m) for r in waiting} == {
        (wp2.north_m, wp2.east_m)}
    assert all(r.setpoint.hold_at == HoldPoint(last.north_m, last.east_m, mission.altitude_m) for r in hover)


def test_a_hold_is_left_to_our_velocity_loop_when_the_autopilots_heading_is_off():
    """An AHRS 12 deg off (learnt from the fixes): the autopilot would fly its own accelerations
    through that error (the toilet bowl), so the hold stays ours, limited by the heading error."""
    nav, log, _ = _fly(use_landmarks=True, ahrs_yaw_bias_deg=12.0, after_s=3.0, hold_by_position=True)
    assert nav.complete and abs(math.degrees(nav.estimator.yaw_offset_rad)) > 10.0
    hover = [r for r, _ in log if r.mission_complete]
    assert hover and all(r.setpoint.hold_at is None for r in hover)
    nav.autopilot_heading_is_ours = True  # EK3_SRC1_YAW 6: its heading is the one we measure
    assert nav._hold_by_position()
