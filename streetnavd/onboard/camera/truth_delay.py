"""When the simulator's truth was valid: the SIM_STATE camera's own clock.

The stand-in camera for a daemon that runs as its own process (``camera.source: sim``) renders
the city from the simulator's truth, SIM_STATE, which carries no timestamp. Rendered as if it were
of its arrival, every frame is as late as the message was (a socket read by a 50 Hz loop: 3-42 ms,
median 15 ms on real ArduCopter SITL, docs/sitl-forensics.md), and a frame rendered from a late
truth is a camera latency that the daemon has to find without vibration.

ArduPilot sends SIM_STATE in the same batch as the ATTITUDE of that instant: on SITL its content
is the physics state at the batch's ATTITUDE ``time_boot_ms`` (0-0.85 ms later, one physics step;
matched to SITL's own 400 Hz log of the truth to 0.03 mm/s). So the truth's valid time is that
ATTITUDE's boot time, mapped to our clock by the least-delayed message (as the attitude history
maps it). (Matching the truth's attitude against ATTITUDE's instead, the first way this was done,
measured 70-100 ms: ATTITUDE is the EKF's attitude, 1.2 deg off the truth in those flights, and
its error follows the manoeuvres.)

Pure: the caller passes receive times and message fields.
"""

from __future__ import annotations

from streetnavd.onboard.attitude_history import BootClockMap

#: A truth message this long after the last ATTITUDE is of the same batch (s); later ones are
#: stamped with their arrival (a stream without ATTITUDE).
SAME_BATCH_S = 0.02


class TruthClock:
    """Feed every ATTITUDE (:meth:`observe_attitude`); :meth:`valid_time` stamps a truth message."""

    def __init__(self):
        self._clock = BootClockMap()
        self._last: tuple[float, float] | None = None  # (receive time, boot time mapped)
        self.stamped = 0
        self.unstamped = 0

    def observe_attitude(self, recv_s: float, boot_s: float) -> None:
        self._clock.observe(recv_s, boot_s)
        self._last = (recv_s, self._clock.to_local(boot_s))

    def valid_time(self, recv_s: float) -> float:
        """The instant (our clock) the truth received at ``recv_s`` describes."""
        last = self._last
        if last is None or not 0.0 <= recv_s - last[0] <= SAME_BATCH_S:
            self.unstamped += 1
            return recv_s
        self.stamped += 1
        return min(last[1], recv_s)
