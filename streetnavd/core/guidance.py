"""Guidance laws of the paper (section 5.1 and 5.3): heading by Eq. 2, speed by Eq. 4.

Pure functions of positions and distances; the navigator decides which waypoint is current.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from streetnavd.core.geometry import wrap_angle_rad

#: Closer than this (m) the vehicle is at the point: there is no direction to fly.
AT_POINT_M = 1e-6
STANDARD_GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class GuidanceParams:
    cruise_speed_m_s: float = 10.0  # V_av
    min_speed_m_s: float = 4.0  # the lower bound of Eq. 4
    thr1_m: float = 20.0
    thr2_m: float = 1.0
    #: A waypoint is also passed once the estimate crosses the line through it square to the leg
    #: within this distance: a real copter answers 0.5-0.9 s late (ArduCopter SITL) and the
    #: estimate wanders a few metres with the manoeuvres, so a 1 m circle is often missed, and
    #: turning back for it is how the SITL flights looped (docs/sitl-forensics.md: 2-13 passes a
    #: waypoint, 1 253 m flown for 425 m).
    capture_radius_m: float = 4.0
    #: The vehicle's response lag to a velocity command (s): braking starts this much earlier
    #: (ArduCopter SITL: 10 % of a step after 0.55-0.9 s; a falling ramp it follows about 1 s
    #: behind, so at 0.7 s the fitted fake still did 2.1 m/s when the command was 0.85 over the
    #: last waypoint, and ran 1.5 m past it).
    response_lag_s: float = 1.0
    #: Within this distance of the waypoint the yaw is held at the leg heading: the bearing to a
    #: point a metre away swings wildly with every centimetre of estimate, and so would the camera.
    yaw_hold_radius_m: float = 8.0  # and a fix that moves the estimate past it must not spin the vehicle
    #: Altitude hold from the barometer: vertical speed per metre of error, and its limit.
    alt_gain_1_s: float = 0.6
    max_climb_m_s: float = 2.0
    #: Never command more speed than stops the vehicle at the waypoint with this deceleration.
    max_decel_m_s2: float = 1.5
    #: ... plus this: the braking speed falls to 0 at half thr2 from the point, and the vehicle
    #: must still arrive (within thr2) rather than creep towards it.
    brake_speed_margin_m_s: float = 0.3
    #: Commanded horizontal velocity changes at most this fast (a step at a waypoint would tilt
    #: a copter by 20+ deg: the camera looks 40 m ahead and VO loses its features).
    max_accel_m_s2: float = 1.5
    #: ... except when stopping because the navigation is lost (VO outage), or slowing down where
    #: the vehicle must stop (the last leg, the hover, a wait for a fix: Navigator._stopping):
    #: brake harder. The autopilot itself then brakes at its own limit (2.5 m/s^2 on ArduCopter).
    stop_decel_m_s2: float = 3.0
    #: An autopilot whose heading is off (a compass disturbed in flight) takes part of every
    #: acceleration for tilt (:func:`heading_error_accel_m_s2`). Up to ``heading_error_free_rad``
    #: off (what a compass-aided AHRS wanders by anyway: the 1.5 m/s^2 above were tuned with it)
    #: nothing changes; beyond, the acceleration is limited so that the camera's ground point
    #: moves by at most ``heading_error_tilt_budget_m`` more than at that error, never below
    #: ``min_accel_m_s2``: 1.1 m/s^2 at 8 deg, 0.5 from 12 deg (100 m up). Seed 3 at a compass
    #: 15 deg off (23 deg learnt), 0.5 m/s^2: EKF tilt error 3.70 -> 1.33 m rms, path 3.68 -> 1.27 x.
    heading_error_free_rad: float = math.radians(5.0)
    heading_error_tilt_budget_m: float = 0.6
    min_accel_m_s2: float = 0.5
    #: Holding over a point (mission complete, waiting for a fix): speed per metre, and its cap.
    #: With the vehicle's lag (above) in the loop a proportional hold rings at higher gains (0.6
    #: orbited 10 m on SITL with a wandering estimate); 0.3 keeps 60+ deg of phase margin.
    hold_gain_1_s: float = 0.3
    hold_max_speed_m_s: float = 3.0
    #: ... and within this of the point it commands nothing (the estimate's own wander).
    hold_deadband_m: float = 0.3


@dataclass(frozen=True)
class HoldPoint:
    """A point to hold over: north/east in the estimate's frame, height above the take-off ground."""

    north_m: float
    east_m: float
    alt_m: float


@dataclass(frozen=True)
class Setpoint:
    """Velocity (NED) + yaw, as sent with SET_POSITION_TARGET_LOCAL_NED type_mask 2503.

    ``hold_at`` (holding over a point): the daemon sends a position target there instead, moved
    into the autopilot's own position frame (streetnavd.onboard.hold_target), so that the
    autopilot's position controller holds it; the velocity is what is sent when it cannot."""

    vn_m_s: float
    ve_m_s: float
    vd_m_s: float
    yaw_rad: float
    hold_at: HoldPoint | None = None

    @property
    def speed_m_s(self) -> float:
        return math.hypot(self.vn_m_s, self.ve_m_s)

    @classmethod
    def hold(cls, yaw_rad: float) -> Setpoint:
        return cls(0.0, 0.0, 0.0, yaw_rad)


def slew_limited(sp: Setpoint, prev: Setpoint | None, dt_s: float, p: GuidanceParams,
                 accel_m_s2: float | None = None) -> Setpoint:
    """Limit the change of the horizontal velocity command to ``max_accel_m_s2`` (or
    ``accel_m_s2``); the yaw and vertical commands pass unchanged."""
    if prev is None or not dt_s > 0:
        return sp
    dvn, dve = sp.vn_m_s - prev.vn_m_s, sp.ve_m_s - prev.ve_m_s
    dv = math.hypot(dvn, dve)
    limit = (p.max_accel_m_s2 if accel_m_s2 is None else accel_m_s2) * dt_s
    if dv <= limit:
        return sp
    k = limit / dv
    return replace(sp, vn_m_s=prev.vn_m_s + k * dvn, ve_m_s=prev.ve_m_s + k * dve)


def heading_error_accel_m_s2(p: GuidanceParams, heading_error_rad: float, height_m: float) -> float:
    """The acceleration (and braking) limit for an autopilot whose heading is ``heading_error_rad``
    off the true one: it turns the acceleration a it flies by that angle, its EKF sees a·sin(err)
    across the track that the external position does not confirm and absorbs it as a tilt of
    a·sin(err)/g (ArduCopter's "toilet bowl"), and the levelled frame's ground point moves by the
    height times that. The part beyond ``heading_error_free_rad`` is held within
    ``heading_error_tilt_budget_m``."""
    s = abs(math.sin(heading_error_rad)) - math.sin(p.heading_error_free_rad)
    if not (s > 0.0 and height_m > 0.0):
        return p.max_accel_m_s2
    a = STANDARD_GRAVITY_M_S2 * p.heading_error_tilt_budget_m / (height_m * s)
    return max(min(p.min_accel_m_s2, p.max_accel_m_s2), min(p.max_accel_m_s2, a))


def heading_rad(from_north_m: float, from_east_m: float, to_north_m: float, to_east_m: float) -> float:
    """Eq. 2: Y_UAV = atan2(y2 - y1, x2 - x1) with x north and y east (yaw 0 = north, clockwise)."""
    return math.atan2(to_east_m - from_east_m, to_north_m - from_north_m)


def speed_m_s(d_next_m: float, d_prev_m: float, p: GuidanceParams) -> float:
    """Eq. 4: V_av far from landmarks, max(lambda * V_av, V_min) inside thr1 with lambda = d / thr1.

    The paper slows down approaching a waypoint and "recovers the average speed at the same ratio"
    leaving it, so d is the distance to the nearer of the next and the previous waypoint.
    """
    d = min(d_next_m, d_prev_m)
    if d > p.thr1_m:
        return p.cruise_speed_m_s
    lam = d / p.thr1_m
    return max(lam * p.cruise_speed_m_s, p.min_speed_m_s)


def braking_speed_m_s(d_m: float, p: GuidanceParams) -> float:
    """The speed that still stops within ``d_m``: it runs on for ``response_lag_s`` before
    braking at ``max_decel_m_s2`` (v * lag + v^2 / 2a = d)."""
    a, lag = p.max_decel_m_s2, p.response_lag_s
    return a * (math.sqrt(lag * lag + 2.0 * d_m / a) - lag)


def passed_waypoint(north_m: float, east_m: float, wp_north_m: float, wp_east_m: float, prev_north_m: float,
                    prev_east_m: float, p: GuidanceParams, capture_radius_m: float | None = None) -> bool:
    """Within thr2 of the waypoint (the paper), or past the line through it square to the leg
    within ``capture_radius_m`` (default: GuidanceParams'; 0: thr2 only)."""
    dn, de = north_m - wp_north_m, east_m - wp_east_m
    d = math.hypot(dn, de)
    if d < p.thr2_m:
        return True
    if d >= (p.capture_radius_m if capture_radius_m is None else capture_radius_m):
        return False
    ln, le = wp_north_m - prev_north_m, wp_east_m - prev_east_m
    return ln * dn + le * de > 0.0  # beyond the waypoint along the leg


@dataclass
class OrbitWatch:
    """How far the bearing from the estimate to a waypoint has turned (rad, signed) while within
    ``radius_m`` of it: a vehicle that circles its waypoint instead of reaching it sweeps a full
    turn per orbit (an autopilot whose heading is off turns every correction: the toilet bowl),
    one that flies at it or brakes past it sweeps at most half a turn."""

    radius_m: float
    swept_rad: float = 0.0
    _bearing_rad: float | None = field(default=None, repr=False)

    def reset(self) -> None:
        self.swept_rad, self._bearing_rad = 0.0, None

    def update(self, north_m: float, east_m: float, wp_north_m: float, wp_east_m: float) -> float:
        """The turns swept so far (rad, absolute); outside the radius it starts again."""
        dn, de = wp_north_m - north_m, wp_east_m - east_m
        if math.hypot(dn, de) >= self.radius_m:
            self.reset()
            return 0.0
        bearing = math.atan2(de, dn)
        if self._bearing_rad is not None:
            self.swept_rad += wrap_angle_rad(bearing - self._bearing_rad)
        self._bearing_rad = bearing
        return abs(self.swept_rad)


def hold_over(north_m: float, east_m: float, alt_m: float, target_alt_m: float, wp_north_m: float,
              wp_east_m: float, yaw_rad: float, p: GuidanceParams) -> Setpoint:
    """Hover over a point: a gentle proportional pull back to it, yaw held, altitude held."""
    dn, de = wp_north_m - north_m, wp_east_m - east_m
    d = math.hypot(dn, de)
    v = min(p.hold_gain_1_s * max(0.0, d - p.hold_deadband_m), p.hold_max_speed_m_s)
    vn, ve = (v * dn / d, v * de / d) if d > AT_POINT_M else (0.0, 0.0)
    climb = max(-p.max_climb_m_s, min(p.max_climb_m_s, p.alt_gain_1_s * (target_alt_m - alt_m)))
    return Setpoint(vn, ve, -climb, yaw_rad)


def velocity_to_waypoint(
    north_m: float, east_m: float, alt_m: float, target_alt_m: float,
    wp_north_m: float, wp_east_m: float, prev_north_m: float, prev_east_m: float,
    p: GuidanceParams, stop_there: bool = False,
) -> Setpoint:
    """Fly toward the waypoint at the Eq. 4 speed with the Eq. 2 heading; hold altitude.

    ``stop_there`` (the last waypoint, or one where the vehicle will wait for a fix) also caps
    the speed by the braking distance, so the vehicle stops over it instead of overshooting.

    In mode 2 the estimate is the landmark fix, so this is servoing to the landmark centre: the
    vector to the waypoint is the paper's image-centre to template-centre offset, in metres.
    """
    dn, de = wp_north_m - north_m, wp_east_m - east_m
    d_next = math.hypot(dn, de)
    d_prev = math.hypot(north_m - prev_north_m, east_m - prev_east_m)
    v = speed_m_s(d_next, d_prev, p)
    if stop_there:
        # Eq. 4's lower bound keeps the vehicle moving through waypoints; where it must stop, the
        # approach respects a braking distance, the response lag's run included.
        v = min(v, braking_speed_m_s(max(0.0, d_next - p.thr2_m / 2), p) + p.brake_speed_margin_m_s)
    if d_next < AT_POINT_M:
        vn = ve = 0.0
    else:
        vn, ve = v * dn / d_next, v * de / d_next
    if d_next > p.yaw_hold_radius_m:
        yaw = heading_rad(north_m, east_m, wp_north_m, wp_east_m)
    else:
        yaw = heading_rad(prev_north_m, prev_east_m, wp_north_m, wp_east_m)
    climb = max(-p.max_climb_m_s, min(p.max_climb_m_s, p.alt_gain_1_s * (target_alt_m - alt_m)))
    return Setpoint(vn, ve, -climb, yaw)
