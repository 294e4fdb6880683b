"""MAVSDK 4 (a real third-party client) against ``streetnavd fake-autopilot`` over loopback UDP.

The fake runs as a process with two links: MAVSDK is the ground station on the first, and an
:class:`EstimateFeeder` plays the companion computer on the second (origin + vision estimates from
SIM_STATE truth), since with GPS off that is where the position comes from.
"""

from __future__ import annotations

import math
import time

import pytest

from .conftest import EstimateFeeder, fake_process, wait_until

mavsdk = pytest.importorskip("mavsdk")

from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.mission import Mission, MissionError, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.mission_raw import MissionItem as RawItem  # noqa: E402
from mavsdk.plugins.mission_raw import MissionRaw  # noqa: E402
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def vehicle(tmp_path_factory):
    """One fake autopilot process, a feeder and a connected MAVSDK system for the whole module."""
    tmp = tmp_path_factory.mktemp("mavsdk")
    with fake_process(tmp, n_links=2, extra_args=("--param", "WPNAV_SPEED_UP=500", "--seed", "2")) as fp, \
            EstimateFeeder(fp.ports[1]) as feeder:
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            sdk.add_any_connection(f"udpout://127.0.0.1:{fp.ports[0]}")
            system = sdk.first_autopilot(15.0)
            assert system is not None, "MAVSDK did not discover the fake autopilot"
            yield fp, feeder, system
        finally:
            sdk.destroy()


def test_discovers_an_ardupilot_copter(vehicle):
    _, _, system = vehicle
    assert system.get_system_id() == 1
    assert system.has_autopilot()
    assert system.autopilot_type().name == "ARDUPILOT"
    assert 1 in system.component_ids()


def test_telemetry_attitude_position_flight_mode(vehicle):
    _, feeder, system = vehicle
    tel = Telemetry(system)
    wait_until(feeder.origin_confirmed.is_set, 15, "origin acknowledged")
    wait_until(lambda: tel.health().is_global_position_ok, 15, "MAVSDK global position ok")
    # MAVSDK answers NaN until its first ATTITUDE has arrived (the position health can come first).
    wait_until(lambda: math.isfinite(tel.attitude_euler().roll_deg), 10, "MAVSDK attitude")
    att = tel.attitude_euler()
    assert abs(att.roll_deg) < 5 and abs(att.pitch_deg) < 5  # on the ground, small AHRS errors
    # ... and NaN for the position until its first GLOBAL_POSITION_INT (seen once in a loaded CI run).
    wait_until(lambda: math.isfinite(tel.position().latitude_deg), 10, "MAVSDK position")
    pos = tel.position()
    assert pos.latitude_deg == pytest.approx(56.4690, abs=1e-5)
    assert pos.longitude_deg == pytest.approx(84.9480, abs=1e-5)
    assert abs(pos.relative_altitude_m) < 1.0
    assert tel.flight_mode() == FlightMode.STABILIZED  # ArduPilot STABILIZE
    # Armable needs a current position estimate: on a loaded machine the feeder's estimate can be
    # a moment stale when the last SYS_STATUS went out, so wait for the next ones.
    wait_until(lambda: tel.health().is_armable, 10, "MAVSDK armable")


def test_arms_takes_off_to_20_m(vehicle):
    _, feeder, system = vehicle
    tel, act = Telemetry(system), Action(system)
    wait_until(lambda: tel.health().is_armable, 15, "armable")
    act.set_takeoff_altitude(20.0)
    act.arm()  # MAVSDK arms in STABILIZE; takeoff below switches to GUIDED (MAVSDK's "Offboard")
    wait_until(tel.armed, 5, "armed")
    act.takeoff()
    wait_until(lambda: tel.position().relative_altitude_m > 19.5, 20, "20 m reached")
    assert tel.flight_mode() == FlightMode.OFFBOARD
    assert tel.in_air()
    time.sleep(1.0)
    assert tel.position().relative_altitude_m == pytest.approx(20.0, abs=0.6)
    # The truth differs by the barometer error (seeded drift and wander): honest, within metres.
    assert feeder.last_truth_ned is not None and -feeder.last_truth_ned[2] == pytest.approx(20.0, abs=2.0)


def _raw_items(n: int) -> list[RawItem]:
    home = RawItem(0, 0, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, 564690000, 849480000, 120.0, 0)
    items = [home]
    for i in range(n):
        items.append(RawItem(i + 1, 6, 16, 1 if i == 0 else 0, 1, 0.0, 2.0, 0.0, float("nan"),
                             564690000 + 2000 * i, 849480000 + 1000 * i, 20.0 + i, 0))
    return items


def _same(a: RawItem, b: RawItem) -> bool:
    fa, fb = vars(a), vars(b)
    return all(fa[k] == fb[k] or (isinstance(fa[k], float) and math.isnan(fa[k]) and math.isnan(fb[k]))
               for k in fa)


def test_uploads_a_5_item_mission_and_downloads_it_identical(vehicle):
    """MissionRaw, the MAVSDK plugin that speaks ArduPilot's mission layout (item 0 = home)."""
    _, _, system = vehicle
    raw = MissionRaw(system)
    items = _raw_items(5)
    raw.upload_mission(items)
    back = raw.download_mission()
    assert len(back) == 6
    for sent, got in zip(items[1:], back[1:], strict=True):
        assert _same(sent, got), (vars(sent), vars(got))
    # Item 0 is the vehicle's home slot (what ArduPilot returns), not what was sent there.
    assert (back[0].frame, back[0].command) == (0, 16)
    assert back[0].x == pytest.approx(564690000, abs=50) and back[0].y == pytest.approx(849480000, abs=50)


def test_mission_plugin_meets_the_ardupilot_home_slot(vehicle):
    """MAVSDK's PX4-style Mission plugin uploads fine but cannot read item 0 back (GLOBAL frame home),
    exactly as against real ArduPilot; MissionRaw is the way (see the test above)."""
    _, _, system = vehicle
    mission = Mission(system)
    plan = MissionPlan([MissionItem(latitude_deg=56.4690 + 0.0002 * i, longitude_deg=84.9480,
                                    relative_altitude_m=20.0, is_fly_through=True,
                                    camera_action=MissionItem.CameraAction.NONE,
                                    vehicle_action=MissionItem.VehicleAction.NONE) for i in range(5)])
    mission.upload_mission(plan)
    with pytest.raises(MissionError, match="UNSUPPORTED"):
        mission.download_mission()


def test_reads_and_sets_parameters(vehicle):
    _, _, system = vehicle
    param = Param(system)
    assert param.get_param_float("GUID_TIMEOUT") == pytest.approx(3.0)
    assert param.get_param_int("VISO_TYPE") == 3
    param.set_param_float("GUID_TIMEOUT", 4.5)
    assert param.get_param_float("GUID_TIMEOUT") == pytest.approx(4.5)
