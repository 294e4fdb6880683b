"""A hold over a point on the fitted fake autopilot (ArduCopter dynamics, the EKF3 stand-in), over
MAVLink: as the daemon sends it (a position target moved into the autopilot's frame with its own
LOCAL_POSITION_NED, streetnavd.onboard.hold_target) against our velocity loop (gain 0.3/s).

Our estimate is the truth plus a slow wander of up to 1.4 m (what the autopilot's attitude error
times the height does to it), sent with the daemon's 4 m error floor. The best a hold on it can do
is to put the estimate on the point: the true distance is then the estimate's error (mean 1.0 m).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from streetnavd.core.guidance import GuidanceParams, HoldPoint, hold_over
from streetnavd.mavlink.constants import TYPE_MASK_POSITION_YAW, TYPE_MASK_VELOCITY_YAW
from streetnavd.onboard.hold_target import EkfPosition, position_target_ned
from streetnavd.onboard.vehicle_link import pose_covariance
from streetnavd.sim.fake_autopilot import FakeAutopilotConfig

pytestmark = pytest.mark.slow

HEIGHT_M = 100.0


def _wander(t_s: float) -> tuple[float, float]:
    return math.sin(2 * math.pi * t_s / 23.0), math.cos(2 * math.pi * t_s / 31.0)


def _hold(ls, mode: str) -> np.ndarray:
    ap = ls.ap
    cov = pose_covariance(np.diag([0.01, 0.01]), 0.5, 0.05, error_floor_m=4.0)
    due = {"estimate": 0.0, "setpoint": 0.0}

    def estimate(t_s: float) -> tuple[float, float]:
        p = ap.truth().pose
        wn, we = _wander(t_s)
        return p.north_m + wn, p.east_m + we

    def stream() -> None:
        if ap.t_s + 1e-9 >= due["estimate"]:
            due["estimate"] = ap.t_s + 0.05
            p = ap.truth().pose
            n, e = estimate(ap.t_s)
            ls.client.mav.vision_position_estimate_send(int(ap.t_s * 1e6), n, e, p.down_m, 0, 0, p.yaw_rad, cov, 0)

    ls.ready_to_fly(stream)
    ls.take_off(HEIGHT_M, stream)
    ls.run(3.0, stream)
    p0 = ap.truth().pose
    point = HoldPoint(p0.north_m, p0.east_m, HEIGHT_M)
    g = GuidanceParams()

    def hold() -> None:
        stream()
        if ap.t_s + 1e-9 < due["setpoint"]:
            return
        due["setpoint"] = ap.t_s + 1.0 / 15.0
        n, e = estimate(ap.t_s)
        if mode == "position":
            lpn = next(m for m in reversed(ls.received) if m.get_type() == "LOCAL_POSITION_NED")
            ekf = EkfPosition(lpn.time_boot_ms / 1000.0, lpn.x, lpn.y, lpn.z, lpn.vx, lpn.vy, lpn.vz)
            tn, te, td = position_target_ned(point, n, e, ap.t_s, ekf, -lpn.z)
            ls.client.mav.set_position_target_local_ned_send(0, 1, 1, 1, TYPE_MASK_POSITION_YAW, tn, te, td,
                                                             0, 0, 0, 0, 0, 0, p0.yaw_rad, 0)
        else:
            sp = hold_over(n, e, HEIGHT_M, HEIGHT_M, point.north_m, point.east_m, p0.yaw_rad, g)
            ls.client.mav.set_position_target_local_ned_send(0, 1, 1, 1, TYPE_MASK_VELOCITY_YAW, 0, 0, 0,
                                                             sp.vn_m_s, sp.ve_m_s, 0, 0, 0, 0, p0.yaw_rad, 0)

    dist = []
    for _ in range(300):  # 30 s
        ls.run(0.1, hold)
        p = ap.truth().pose
        dist.append(math.hypot(p.north_m - point.north_m, p.east_m - point.east_m))
    return np.array(dist[50:])  # after 5 s


def test_the_position_hold_keeps_the_vehicle_where_the_estimate_allows_and_beats_the_velocity_loop(
        lockstep_factory):
    pos = _hold(lockstep_factory(FakeAutopilotConfig(seed=3)), "position")
    vel = _hold(lockstep_factory(FakeAutopilotConfig(seed=3)), "velocity")
    print(f"\ntrue distance from the point, mean / max: position hold {pos.mean():.2f} / {pos.max():.2f} m, "
          f"velocity hold {vel.mean():.2f} / {vel.max():.2f} m")
    # The estimate's own error: mean 1.0 m, max 1.41 m. Measured: 1.18 / 1.87 against 1.65 / 2.52.
    assert pos.mean() < 1.3 and pos.max() < 2.1
    assert vel.mean() > 1.25 * pos.mean() and vel.max() > pos.max()
