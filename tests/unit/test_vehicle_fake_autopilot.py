"""The fake autopilot in-process, without sockets: a simulated clock, determinism, truth vs knowledge."""

from __future__ import annotations

import math

import pytest

from streetnavd.mavlink.constants import CopterMode
from streetnavd.sim.fake_autopilot import FakeAutopilot, FakeAutopilotConfig
from streetnavd.sim.fake_clock import ManualClock


def _fly(ap: FakeAutopilot, seconds: float, dt: float = 0.02) -> None:
    """Drive the autopilot's logic directly (what the MAVLink handlers would do), feeding truth as estimates."""
    for _ in range(round(seconds / dt)):
        p = ap.truth().pose
        ap._fuse_ext_nav((p.north_m, p.east_m, p.down_m), p.yaw_rad, 0)
        ap.advance(dt)
        ap.poll()


def _airborne(ap: FakeAutopilot) -> None:
    from streetnavd.sim.autopilot_ekf import GeoOrigin

    assert ap._ekf.set_origin(GeoOrigin(56.469, 84.948, 120.0))
    _fly(ap, 0.5)
    belief = ap._belief()
    assert ap.control.set_mode(CopterMode.GUIDED, belief) is None
    assert ap._cmd_arm(True, False, belief) == 0
    assert ap.control.takeoff(10.0, ap._belief()) is None
    _fly(ap, 8.0)


def test_same_seed_same_run_and_different_seed_different_run():
    def run(seed: int):
        ap = FakeAutopilot(FakeAutopilotConfig(seed=seed))
        _airborne(ap)
        ap.control.guided_velocity(ap.t_s, (3.0, 1.0, 0.0), 0.3, None)
        _fly(ap, 5.0)
        return ap.truth(), ap.knowledge()

    a, b, c = run(11), run(11), run(12)
    assert a == b
    assert a[0].pose != c[0].pose


def test_advance_is_independent_of_how_time_is_sliced():
    def run(dt: float):
        ap = FakeAutopilot(FakeAutopilotConfig.ideal(seed=1))
        _airborne(ap)
        ap.control.guided_velocity(ap.t_s, (2.0, 0.0, 0.0), None, None)
        for _ in range(round(2.0 / dt)):
            ap.advance(dt)
        return ap.truth()

    coarse, fine = run(0.1), run(0.005)  # both are 5 ms physics steps inside
    assert coarse.t_s == pytest.approx(fine.t_s)
    assert coarse.pose.north_m == pytest.approx(fine.pose.north_m, abs=1e-6)


def test_tick_on_a_manual_clock_runs_faster_than_real_time():
    clock = ManualClock()
    ap = FakeAutopilot(FakeAutopilotConfig.ideal(), clock=clock)
    ap.tick()  # first tick only starts the clock
    for _ in range(1000):
        clock.advance(0.01)
        ap.tick()
    assert ap.t_s == pytest.approx(10.0)
    assert ap.time_boot_ms == 10000


def test_truth_and_knowledge_differ_by_the_sensor_errors():
    ap = FakeAutopilot(FakeAutopilotConfig(seed=2))
    _airborne(ap)
    truth, knows = ap.truth(), ap.knowledge()
    assert knows.position_valid and knows.armed and knows.mode == CopterMode.GUIDED
    # Heading: the AHRS is off by the seeded magnetic offset plus the disturbance where it is.
    yaw_err = math.degrees(math.remainder(knows.yaw_rad - truth.pose.yaw_rad, 2 * math.pi))
    here = ap._ahrs.yaw_offset_rad + ap._ahrs.field.at(truth.pose.north_m, truth.pose.east_m)
    assert yaw_err == pytest.approx(math.degrees(here), abs=1.5)
    assert abs(knows.baro_alt_m - truth.pose.alt_m) < 1.5
    assert knows.baro_alt_m != truth.pose.alt_m
    # The attitude includes the wobble (the camera sees it) and the AHRS follows it closely.
    assert abs(math.degrees(knows.roll_rad - truth.pose.roll_rad)) < 1.0


def test_external_nav_yaw_source():
    ap = FakeAutopilot(FakeAutopilotConfig.ideal(params={"EK3_SRC1_YAW": 6}, ahrs=FakeAutopilotConfig().ahrs))
    from streetnavd.sim.autopilot_ekf import GeoOrigin

    ap._ekf.set_origin(GeoOrigin(56.469, 84.948, 120.0))
    for _ in range(100):
        p = ap.truth().pose
        ap._fuse_ext_nav((p.north_m, p.east_m, p.down_m), p.yaw_rad + math.radians(2.0), 0)
        ap.advance(0.05)
    # Yaw now comes from the estimates (2 deg off), not from the compass (its own seeded offset).
    assert math.degrees(ap.knowledge().yaw_rad - ap.truth().pose.yaw_rad) == pytest.approx(2.0, abs=0.05)


def test_reboot_timing_and_state():
    ap = FakeAutopilot(FakeAutopilotConfig.ideal(reboot_duration_s=1.5))
    ap.advance(3.0)
    assert ap.time_boot_ms == 3000
    ap.reboot()
    assert ap.rebooting
    ap.advance(1.0)
    assert ap.rebooting
    ap.advance(0.6)
    assert not ap.rebooting
    assert ap.time_boot_ms == pytest.approx(100, abs=10)
    assert ap.knowledge().origin is None
