"""Copter flight-mode logic (streetnavd.sim.autopilot_control) flying the kinematic vehicle, no MAVLink."""

from __future__ import annotations

import math

import pytest

from streetnavd.mavlink.constants import CopterMode, LandedState, MavCmd, MavFrame
from streetnavd.sim.autopilot_control import Belief, FlightControl, MissionItem
from streetnavd.sim.autopilot_params import ParamTable
from streetnavd.sim.vehicle import Vehicle, VehicleConfig

DT = 0.01


class Harness:
    """Vehicle + flight control with a perfect EKF (belief = truth)."""

    def __init__(self, dynamics: str = "arducopter", **params: float):
        self.params = ParamTable(overrides=params)
        self.control = FlightControl(self.params)
        self.vehicle = Vehicle(VehicleConfig(dynamics=dynamics, vibration_peak_rad=0.0))
        self.vehicle.place(0.0, 0.0, 0.0)
        self.t_s = 0.0
        self.events = []
        self.position_valid = True

    def belief(self) -> Belief:
        s = self.vehicle.state
        return Belief(self.t_s, s.north_m, s.east_m, s.down_m, s.vn_m_s, s.ve_m_s, s.vd_m_s, s.yaw_rad,
                      self.position_valid, s.on_ground)

    def run(self, seconds: float) -> None:
        for _ in range(round(seconds / DT)):
            cmd = self.control.step(DT, self.belief())
            self.vehicle.step(DT, cmd)
            self.t_s += DT
            self.events += self.control.drain_events()

    def airborne(self, alt_m: float = 10.0) -> None:
        assert self.control.set_mode(CopterMode.GUIDED, self.belief()) is None
        self.control.arm(self.belief())
        assert self.control.takeoff(alt_m, self.belief()) is None
        self.run(alt_m / 2.5 + 4.0)
        assert -self.vehicle.state.down_m == pytest.approx(alt_m, abs=0.3)


def test_armed_on_the_ground_it_stays_there_until_takeoff():
    h = Harness()
    h.control.set_mode(CopterMode.GUIDED, h.belief())
    h.control.arm(h.belief())
    h.control.guided_position(h.t_s, (0.0, 0.0, -20.0), None, None)  # a target above does not lift it
    h.run(3.0)
    assert h.vehicle.state.on_ground
    assert h.control.landed_state(h.belief()) == LandedState.ON_GROUND
    assert h.control.takeoff(15.0, h.belief()) is None
    h.run(0.5)
    assert h.control.landed_state(h.belief()) == LandedState.TAKEOFF
    h.run(10.0)
    assert -h.vehicle.state.down_m == pytest.approx(15.0, abs=0.3)
    assert h.control.landed_state(h.belief()) == LandedState.IN_AIR


def test_takeoff_refusals():
    h = Harness()
    assert h.control.takeoff(10.0, h.belief()) == "not armed"
    h.control.arm(h.belief())
    assert h.control.takeoff(10.0, h.belief()) == "not in GUIDED"
    h.control.set_mode(CopterMode.GUIDED, h.belief())
    assert h.control.takeoff(-1.0, h.belief()) == "bad altitude"


def test_climb_rate_is_wpnav_speed_up():
    h = Harness(WPNAV_SPEED_UP=200.0)
    h.control.set_mode(CopterMode.GUIDED, h.belief())
    h.control.arm(h.belief())
    h.control.takeoff(30.0, h.belief())
    h.run(6.0)
    assert h.vehicle.state.vd_m_s == pytest.approx(-2.0, abs=0.02)


def test_position_modes_need_a_position():
    h = Harness()
    h.position_valid = False
    for mode in (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.AUTO, CopterMode.RTL, CopterMode.BRAKE):
        assert h.control.set_mode(mode, h.belief()) == "requires position"
    assert h.control.set_mode(CopterMode.ALT_HOLD, h.belief()) is None
    assert h.control.set_mode(CopterMode.LAND, h.belief()) is None
    assert h.control.set_mode(CopterMode.ACRO, h.belief()) == "unsupported"


def test_guided_velocity_expires_and_yaw_is_held():
    h = Harness()
    h.airborne()
    h.control.guided_velocity(h.t_s, (0.0, 2.0, 0.0), None, 0.2)  # yaw rate, then it expires
    h.run(2.9)
    assert h.vehicle.state.ve_m_s > 1.8 and h.control.guided_timeouts == 0
    h.run(0.2)
    assert h.control.guided_timeouts == 1
    yaw_at_expiry = h.vehicle.state.yaw_rad
    h.run(5.0)
    assert math.hypot(h.vehicle.state.vn_m_s, h.vehicle.state.ve_m_s) < 0.05
    assert h.vehicle.state.yaw_rate_rad_s == pytest.approx(0.0, abs=1e-6)
    assert abs(h.vehicle.state.yaw_rad - yaw_at_expiry) < math.radians(2.0)  # stopped turning
    assert any(e.kind == "guided_timeout" for e in h.events)


def test_guided_velocity_is_limited_to_wpnav_speeds():
    # "ideal": the speed is read 5 s after the step, where ArduCopter's response still overshoots
    # by ~3 % (as SITL's does); the first-order model has settled, so the limit itself is measured.
    h = Harness(dynamics="ideal", WPNAV_SPEED=500.0, WPNAV_SPEED_DN=100.0)
    h.airborne(20.0)
    for _ in range(5):
        h.control.guided_velocity(h.t_s, (20.0, 0.0, 5.0), 0.0, None)
        h.run(1.0)
    assert h.vehicle.state.vn_m_s == pytest.approx(5.0, abs=0.1)
    assert h.vehicle.state.vd_m_s == pytest.approx(1.0, abs=0.05)


def test_land_descends_at_land_speeds_and_disarms():
    h = Harness(LAND_SPEED=50, LAND_ALT_LOW=500, WPNAV_SPEED_DN=150.0)
    h.airborne(12.0)
    h.control.set_mode(CopterMode.LAND, h.belief())
    h.run(2.5)
    assert h.vehicle.state.vd_m_s == pytest.approx(1.5, abs=0.05)  # above LAND_ALT_LOW
    h.run(8.0)
    assert -h.vehicle.state.down_m < 5.0
    assert h.vehicle.state.vd_m_s == pytest.approx(0.5, abs=0.05)
    h.run(12.0)
    assert h.vehicle.state.on_ground and not h.control.armed
    assert any(e.kind == "disarm" and e.data == ("landed",) for e in h.events)


def test_rtl_climbs_returns_and_lands():
    h = Harness(RTL_ALT=2000)
    h.airborne(10.0)
    h.control.guided_position(h.t_s, (40.0, -30.0, -10.0), None, None)
    h.run(20.0)
    h.control.set_mode(CopterMode.RTL, h.belief())
    h.run(6.0)
    assert -h.vehicle.state.down_m == pytest.approx(20.0, abs=0.5)  # climbed to RTL_ALT first
    h.run(60.0)
    s = h.vehicle.state
    assert s.on_ground and not h.control.armed
    assert math.hypot(s.north_m, s.east_m) < 0.5


def test_auto_disarm_after_disarm_delay():
    h = Harness(DISARM_DELAY=5)
    h.control.set_mode(CopterMode.GUIDED, h.belief())
    h.control.arm(h.belief())
    h.run(4.9)
    assert h.control.armed
    h.run(0.2)
    assert not h.control.armed


def _wp(seq: int, n: float, e: float, alt: float, cmd: int = MavCmd.NAV_WAYPOINT, hold_s: float = 0.0):
    return MissionItem(seq, MavFrame.GLOBAL_RELATIVE_ALT_INT, cmd, 0, 1, hold_s, 0.0, 0.0, 0.0,
                       round(n * 1e7), round(e * 1e7), alt)


def test_auto_flies_the_mission_from_item_1():
    h = Harness(WPNAV_SPEED_UP=400.0)
    # A fake geodesy for the test: "lat/lon" are metres north/east divided by 1e7 scaling in _wp.
    h.control.geo_to_ned = lambda lat, lon, alt: (lat, lon, -alt)
    home = _wp(0, 999.0, 999.0, 0.0)  # home slot: never flown
    mission = [home, _wp(1, 0, 0, 10.0, MavCmd.NAV_TAKEOFF), _wp(2, 20.0, 0.0, 10.0, hold_s=2.0),
               _wp(3, 20.0, 20.0, 15.0), _wp(4, 0, 0, 0, MavCmd.NAV_LAND)]
    h.control.set_mission(mission)
    h.control.arm(h.belief())
    assert h.control.set_mode(CopterMode.AUTO, h.belief()) is None
    h.run(90.0)
    reached = [e.data[0] for e in h.events if e.kind == "mission_item_reached"]
    assert reached == [1, 2, 3, 4]
    s = h.vehicle.state
    assert s.on_ground and not h.control.armed
    # Item 3 counts as reached inside WPNAV_RADIUS (2 m); item 4 lands "here" (lat/lon 0), as ArduPilot does.
    assert math.hypot(s.north_m - 20.0, s.east_m - 20.0) < 2.05
    assert any(e.kind == "statustext" and e.data[1] == "Mission complete" for e in h.events)
