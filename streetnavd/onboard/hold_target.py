"""Holding over a point with the autopilot's own position controller.

A hold flown as our velocity commands closes a position loop through the autopilot's velocity
response (0.5-0.8 s before it moves, 1.5-2 s to rise: ArduCopter SITL) and through its EKF's own
velocity error, which wanders by up to a metre a second when the external position is told to be
uncertain (``estimate_error_floor_m``). A gain that stays stable through that lag (0.3/s) leaves
that error as metres of offset: the fitted fake hovered up to 5 m off the last waypoint.

So a hold is sent as a position target, which the autopilot flies with its position controller on
its own, fresher state (ArduCopter GUIDED: square-root controller on the EKF position, PSC_POSXY_P;
position targets do not time out). The point is in our estimate's frame; the autopilot's position
is its EKF's, which trails ours by that EKF's error. Hence

    target = point + (EKF position - our estimate), both at the frame's exposure time,

and what the autopilot then flies, its target minus its own position, is exactly our estimate's
distance to the point: the loop acts on our estimate, the autopilot supplies the fast inner loop.
Height: the EKF's down plus how far the height above the take-off ground is from the hold's.
"""

from __future__ import annotations

from dataclasses import dataclass

from streetnavd.core.guidance import HoldPoint

#: The EKF position (LOCAL_POSITION_NED, 10 Hz asked) used for a target must be this close in time
#: to the estimate; older, the hold falls back to the velocity command.
MAX_EKF_AGE_S = 0.5


@dataclass(frozen=True)
class EkfPosition:
    """LOCAL_POSITION_NED: the autopilot's EKF position and velocity, at ``t_s`` (the daemon's
    clock: the message's time_boot_ms mapped like ATTITUDE's)."""

    t_s: float
    north_m: float
    east_m: float
    down_m: float
    vn_m_s: float
    ve_m_s: float
    vd_m_s: float


def position_target_ned(hold: HoldPoint, est_north_m: float, est_east_m: float, est_t_s: float,
                        ekf: EkfPosition | None, alt_m: float | None,
                        max_age_s: float = MAX_EKF_AGE_S) -> tuple[float, float, float] | None:
    """The hold point in the autopilot's LOCAL_NED frame, or None when its position is not known
    near the estimate's time ``est_t_s``. ``alt_m``: the height above the take-off ground now (the
    autopilot's GLOBAL_POSITION_INT relative_alt, from the same EKF as ``ekf.down_m``)."""
    if ekf is None or alt_m is None:
        return None
    dt_s = est_t_s - ekf.t_s
    if not abs(dt_s) <= max_age_s:
        return None
    # The EKF's position at the estimate's time: its sample moved on (or back) by its velocity.
    ekf_n = ekf.north_m + ekf.vn_m_s * dt_s
    ekf_e = ekf.east_m + ekf.ve_m_s * dt_s
    return (hold.north_m + ekf_n - est_north_m, hold.east_m + ekf_e - est_east_m,
            ekf.down_m + (alt_m - hold.alt_m))
