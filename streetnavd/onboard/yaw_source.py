"""Where the autopilot's heading comes from, and so where ours may come from.

The daemon sends a heading with every position estimate. An autopilot whose EKF takes its yaw
from the compass (ArduPilot ``EK3_SRC1_YAW=1``) ignores it, and the daemon may build its own
heading on the AHRS yaw (corrected by fixes, kerbs and VO). An autopilot whose EKF takes its yaw
from external navigation (``EK3_SRC1_YAW=6``; PX4 ``EKF2_EV_CTRL`` bit 3) *reports back the heading
we sent*: any heading computed from that report closes a loop through the EKF, and on real
ArduCopter SITL that loop ran away (the yaw spun on the ground, the vehicle crashed 16 s into
the mission: ../shared/data/sitl/f3-yaw6). So the decision is explicit:

- ``compass``: our heading = the AHRS yaw + the offset the navigator learns (as before);
- ``external``: our heading = the mission's start heading carried forward by the gyro (the
  ATTITUDE body rates, integrated: :class:`~streetnavd.onboard.attitude_history.AttitudeHistory`
  ``use_gyro_heading``), + what fixes, kerbs and VO measure. The autopilot's reported yaw is
  never read. It needs ``start.yaw_deg`` in the mission: nothing else says where the nose points;
- anything else (a GPS yaw source on a vehicle without GPS, a start heading missing under
  ``external``) is refused with a reason: no take-off, no mission.

The mode comes from the configuration (``mavlink.yaw_source``: auto | compass | external); with
``auto`` the daemon reads the parameter. Pure decisions; the daemon does the asking and logging.
"""

from __future__ import annotations

from dataclasses import dataclass

from streetnavd.mavlink.constants import MAV_AUTOPILOT_ARDUPILOTMEGA
from streetnavd.onboard.param_request import ASK, EXHAUSTED, ParamRequests

MAV_AUTOPILOT_PX4 = 12

YAW_COMPASS = "compass"
YAW_EXTERNAL = "external"
YAW_SOURCE_CHOICES = ("auto", YAW_COMPASS, YAW_EXTERNAL)

#: The parameter that says where the EKF's yaw comes from, by HEARTBEAT autopilot type.
YAW_PARAMS = {MAV_AUTOPILOT_ARDUPILOTMEGA: "EK3_SRC1_YAW", MAV_AUTOPILOT_PX4: "EKF2_EV_CTRL"}
#: ArduPilot EK3_SRCn_YAW values: 0 none, 1 compass, 2 GPS, 3 GPS with compass fallback,
#: 6 external navigation, 8 GSF.
ARDUPILOT_YAW_COMPASS = 1
ARDUPILOT_YAW_EXTNAV = 6
#: PX4 EKF2_EV_CTRL bit 3: fuse the external-vision yaw.
PX4_EV_CTRL_YAW_BIT = 8


def mode_from_param(autopilot_type: int, value: float) -> tuple[str | None, str | None]:
    """(mode, refusal reason) for a yaw-source parameter value; exactly one of them is None."""
    v = int(value)
    if autopilot_type == MAV_AUTOPILOT_PX4:
        return (YAW_EXTERNAL, None) if v & PX4_EV_CTRL_YAW_BIT else (YAW_COMPASS, None)
    if v == ARDUPILOT_YAW_COMPASS:
        return YAW_COMPASS, None
    if v == ARDUPILOT_YAW_EXTNAV:
        return YAW_EXTERNAL, None
    names = {0: "none", 2: "GPS", 3: "GPS with compass fallback", 8: "GSF (needs GPS velocity)"}
    return None, (f"EK3_SRC1_YAW={v} ({names.get(v, 'unknown')}) is not supported without GPS: "
                  "set 1 (compass) or 6 (external navigation: our heading)")


@dataclass
class YawSourceCheck(ParamRequests):
    """Decides the heading mode once; call :meth:`step` every tick until :attr:`decided`."""

    configured: str = "auto"
    #: The mission gives the heading the vehicle was set down with (start.yaw_deg).
    start_heading_known: bool = False
    mode: str | None = None
    refused: str | None = None
    #: How the decision was made: "config", "param", "no_answer" or "not_ardupilot_px4".
    basis: str | None = None
    param: str | None = None
    param_value: float | None = None

    def __post_init__(self) -> None:
        if self.configured not in YAW_SOURCE_CHOICES:
            raise ValueError(f"yaw_source must be one of {', '.join(YAW_SOURCE_CHOICES)}, got {self.configured!r}")
        if self.configured != "auto":
            self._decide(self.configured, None, "config")

    @property
    def decided(self) -> bool:
        return self.mode is not None or self.refused is not None

    def step(self, now_s: float, autopilot_type: int | None, params: dict[str, float]) -> str | None:
        """The parameter to ask for now, or None. Decides as soon as it can; call it only once the
        autopilot's heartbeat (which says its type) has been heard."""
        if self.decided:
            return None
        # (called once the autopilot's heartbeat is heard, which carries its type)
        name = YAW_PARAMS.get(autopilot_type) if autopilot_type is not None else None
        if name is None:
            self._decide(YAW_COMPASS, None, "not_ardupilot_px4")
            return None
        self.param = name
        if name in params:
            self.param_value = float(params[name])
            mode, reason = mode_from_param(autopilot_type, self.param_value)
            self._decide(mode, reason, "param")
            return None
        pace = self._pace(now_s)
        if pace == EXHAUSTED:
            self.give_up()
        return name if pace == ASK else None

    def give_up(self) -> None:
        """No answer (or no time left to wait): the safe choice. With a start heading our heading
        never reads the autopilot's (right under either source); without one, the compass."""
        if not self.decided:
            self._decide(YAW_EXTERNAL if self.start_heading_known else YAW_COMPASS, None, "no_answer")

    def _decide(self, mode: str | None, reason: str | None, basis: str) -> None:
        self.basis = basis
        if mode == YAW_EXTERNAL and not self.start_heading_known and reason is None:
            if basis == "no_answer":
                mode = YAW_COMPASS
            else:
                reason = ("the autopilot takes its heading from our estimate (external-navigation yaw) and the "
                          "mission gives no start heading to begin it with: set start.yaw_deg (the heading the "
                          "vehicle is set down facing) or use the compass (EK3_SRC1_YAW=1)")
        if reason is not None:
            self.refused, self.mode = reason, None
        else:
            self.mode = mode

    def report(self) -> dict:
        return {"configured": self.configured, "mode": self.mode, "refused": self.refused, "basis": self.basis,
                "param": self.param, "param_value": self.param_value}
