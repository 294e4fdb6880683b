"""The simulated camera of the compose setup renders from ArduPilot SITL's SIMSTATE (no altitude in it)."""

from __future__ import annotations

import numpy as np
import pytest

from streetnavd.core.mission import Origin
from streetnavd.mavlink.connection import dialect_module
from streetnavd.mission import ned_to_geodetic
from streetnavd.onboard.camera.sources import SimStateCameraSource

MAV = dialect_module()
ORIGIN = Origin(56.4690, 84.9480, 120.0)


class RecordingRenderer:
    def __init__(self):
        self.poses = []

    def render(self, pose, t_s=None, velocity_ned_m_s=None):
        self.poses.append((pose, velocity_ned_m_s))
        return np.zeros((4, 4), np.uint8)


class Clock:
    t = 100.0

    def __call__(self):
        return self.t


def _simstate(north, east, yaw=0.5):
    lat, lon = ned_to_geodetic(north, east, ORIGIN)
    return MAV.MAVLink_simstate_message(0.01, -0.02, yaw, 0, 0, -9.8, 0, 0, 0, round(lat * 1e7), round(lon * 1e7))


def _gpi(rel_alt_m, vn=2.0, ve=-1.0, vd=0.0):
    return MAV.MAVLink_global_position_int_message(0, 0, 0, round((120 + rel_alt_m) * 1000), round(rel_alt_m * 1000),
                                                    round(vn * 100), round(ve * 100), round(vd * 100), 0)


def test_simstate_with_the_reported_height_places_the_camera():
    renderer, clock = RecordingRenderer(), Clock()
    cam = SimStateCameraSource(renderer, ORIGIN, clock=clock, fps=20)
    cam.on_message(_simstate(30.0, -12.0), clock.t)
    assert cam.truth_messages == 0  # no height yet: nothing to render from
    cam.on_message(_gpi(100.0), clock.t)
    cam.on_message(_simstate(30.0, -12.0), clock.t)
    assert cam.truth_messages == 1
    assert cam.latest() is not None
    pose, vel = renderer.poses[-1]
    assert (pose.north_m, pose.east_m, pose.down_m) == pytest.approx((30.0, -12.0, -100.0), abs=0.01)
    assert (pose.roll_rad, pose.pitch_rad, pose.yaw_rad) == pytest.approx((0.01, -0.02, 0.5))
    assert vel == pytest.approx((2.0, -1.0, 0.0))


def test_sim_state_wins_over_simstate_once_seen():
    renderer, clock = RecordingRenderer(), Clock()
    cam = SimStateCameraSource(renderer, ORIGIN, clock=clock, fps=20)
    lat, lon = ned_to_geodetic(5.0, 6.0, ORIGIN)
    full = MAV.MAVLink_sim_state_message(1, 0, 0, 0, 0, 0, 0.2, 0, 0, -9.8, 0, 0, 0, lat, lon, 120.0 + 80.0, 0, 0,
                                         1.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7))
    cam.on_message(full, clock.t)
    cam.on_message(_gpi(100.0), clock.t)
    cam.on_message(_simstate(30.0, -12.0), clock.t)  # ignored: SIM_STATE has the true height
    assert cam.latest() is not None
    pose, _ = renderer.poses[-1]
    assert (pose.north_m, pose.east_m, pose.down_m) == pytest.approx((5.0, 6.0, -80.0), abs=0.01)
