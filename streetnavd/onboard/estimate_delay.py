"""Does the autopilot expect our position estimate as late as it comes?

The autopilot's EKF fuses an external position as of a fixed delay before it arrives: ArduPilot's
``VISO_DELAY_MS`` (default 10 ms), PX4's ``EKF2_EV_DELAY`` (default 0). Our estimate is of the
frame's exposure, so it arrives the camera's latency plus the processing later: 100 ms or more on
a USB camera. ArduPilot corrects a message's own timestamp only for the link's jitter (the
constant part goes into its estimate of the clock offset), so the constant lateness has to be in
that parameter; off by tens of milliseconds, the EKF fuses the position against the inertial state
of another instant (a lag under acceleration). The daemon reads the parameter once it knows its
latency and says, once, what it should be. It does not set it: changing an EKF parameter is the
integrator's call (and ArduPilot wants a reboot).

Pure decisions; the daemon does the asking and the logging.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from streetnavd.mavlink.constants import MAV_AUTOPILOT_ARDUPILOTMEGA
from streetnavd.onboard.param_request import ASK, ParamRequests

MAV_AUTOPILOT_PX4 = 12

#: The parameter holding the external-navigation delay (ms), by HEARTBEAT autopilot type.
DELAY_PARAMS = {MAV_AUTOPILOT_ARDUPILOTMEGA: "VISO_DELAY_MS", MAV_AUTOPILOT_PX4: "EKF2_EV_DELAY"}


@dataclass
class EstimateDelayCheck(ParamRequests):
    tolerance_ms: float = 25.0  # a mismatch smaller than this is not worth a word
    retry_s: float = field(default=2.0, kw_only=True)
    param: str | None = None
    param_ms: float | None = None
    recommended_ms: float | None = None
    processing_ms: float | None = None  # the frame processing time in the recommendation (running mean)
    warned: bool = False

    def step(self, now_s: float, autopilot_type: int | None, params: dict[str, float], latency_s: float,
             processing_ms: float) -> tuple[str | None, dict | None]:
        """(parameter to ask for now or None, a mismatch to report once or None)."""
        name = DELAY_PARAMS.get(autopilot_type) if autopilot_type is not None else None
        if name is None:
            return None, None
        self.param = name
        self.processing_ms = round(float(processing_ms), 1)
        self.recommended_ms = round(latency_s * 1e3 + processing_ms)
        if name not in params:
            return (name if self._pace(now_s) == ASK else None), None
        self.param_ms = float(params[name])
        if self.warned or abs(self.param_ms - self.recommended_ms) <= self.tolerance_ms:
            return None, None
        self.warned = True
        return None, {"param": name, "value_ms": self.param_ms, "recommended_ms": self.recommended_ms}

    def report(self) -> dict:
        return {"param": self.param, "value_ms": self.param_ms, "recommended_ms": self.recommended_ms,
                "processing_ms": self.processing_ms, "mismatch": self.warned}
