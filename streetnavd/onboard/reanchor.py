"""May a landmark's correction be sent as a new anchor? Only when the autopilot re-anchors on it.

A fix that moves our estimate by metres (the first fixes at a landmark after a VO leg) is a jump
of our frame, not a motion of the vehicle. Blended in (EstimatorConfig.blend_tau_s), the
autopilot's EKF fuses it as an error of its own inertial solution, and with nothing but the
accelerometer to explain a position it did not see coming it explains part of it as lean: on the
fake's EKF3 stand-in the lean grew by 0.5 deg over the seconds after the last landmark's first
fixes, and every estimate, levelled with that attitude, moved by the height times it
(docs/arducopter.md 4f). Sent at once with VISION_POSITION_ESTIMATE's ``reset_counter`` raised,
ArduPilot's EKF3 resets its position to it (``ResetPositionNE`` on ``extNavDataDelayed.posReset``)
and leaves its lean and velocity alone.

That holds for ``VISO_TYPE`` 1 (the MAVLink backend: the reset reaches EKF3). ``VISO_TYPE`` 3
(VOXL) absorbs a reset instead, offsetting later samples so that the EKF never sees the
correction: the autopilot's frame would drift from ours by every correction. PX4's handling of
the counter is not checked here. So the daemon asks for the parameter and re-anchors only under
ArduPilot ``VISO_TYPE`` 1; otherwise (another type, another autopilot, no answer) corrections are
blended as before. Pure decision; the daemon does the asking and logging.
"""

from __future__ import annotations

from dataclasses import dataclass

from streetnavd.mavlink.constants import MAV_AUTOPILOT_ARDUPILOTMEGA
from streetnavd.onboard.param_request import ASK, EXHAUSTED, ParamRequests

PARAM = "VISO_TYPE"
#: ArduPilot VISO_TYPE values: 0 none, 1 MAVLink (resets reach EKF3), 2 IntelT265, 3 VOXL (resets absorbed).
VISO_TYPE_MAVLINK = 1


@dataclass
class ReanchorCheck(ParamRequests):
    """Decides once whether the autopilot re-anchors on reset_counter; :meth:`step` every tick."""

    wanted: bool = True  # the configuration asks for it (mavlink.reanchor_jump_m > 0)
    enabled: bool | None = None  # None until decided
    #: Why: "config_off", "param", "no_answer" or "not_ardupilot".
    basis: str | None = None
    param_value: float | None = None

    def __post_init__(self) -> None:
        if not self.wanted:
            self._decide(False, "config_off")

    @property
    def decided(self) -> bool:
        return self.enabled is not None

    def step(self, now_s: float, autopilot_type: int | None, params: dict[str, float]) -> str | None:
        """The parameter to ask for now, or None. Call it once the autopilot's heartbeat is heard."""
        if self.decided or autopilot_type is None:
            return None
        if autopilot_type != MAV_AUTOPILOT_ARDUPILOTMEGA:
            self._decide(False, "not_ardupilot")
            return None
        if PARAM in params:
            self.param_value = float(params[PARAM])
            self._decide(int(self.param_value) == VISO_TYPE_MAVLINK, "param")
            return None
        pace = self._pace(now_s)
        if pace == EXHAUSTED:
            self._decide(False, "no_answer")
        return PARAM if pace == ASK else None

    def _decide(self, enabled: bool, basis: str) -> None:
        self.enabled, self.basis = enabled, basis

    def report(self) -> dict:
        return {"enabled": self.enabled, "basis": self.basis, "param": PARAM, "param_value": self.param_value}
