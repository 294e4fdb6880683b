"""The autopilot's velocity-tracking bias, learnt from our own velocity and taken off a hold's
commands.

An autopilot flying on an external position it is told to trust little (``estimate_error_floor_m``)
keeps its own velocity from the IMU, and that velocity wanders by up to a metre a second (a tenth of a
degree of tilt error is 0.02 m/s^2 of acceleration, integrated). It then flies the velocity it is told
in its own frame: over a hover point the vehicle drifts at that bias while a gentle hold (gain 0.3/s)
asks for a few tenths of a metre a second back (seed 0 on the fitted fake: 3.7 m off with 0.6 m/s
asked for towards the point).

The trim compares the velocity VO measures with what the vehicle would do on the commands it was
sent (a model of the velocity loop: a dead time, a first-order rise, an acceleration limit, as the
ArduCopter SITL step responses show), low-passes the difference into a bias and lets the hold ask for
that much less. It is integral action with a model: the bias is observed in the velocity, not
accumulated from the position error, so it settles in a few seconds without winding up on the
overshoot of an arrival.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class TrimParams:
    #: Low-pass time constant of the bias (s); 0 switches the trim off.
    tau_s: float = 1.0
    #: The largest bias believed (m/s): more than this is a failing autopilot, not a bias.
    max_m_s: float = 1.5
    #: The velocity loop's model: dead time (s) and first-order time constant (s) of the response to
    #: a velocity step, and its acceleration limit (m/s^2). ArduCopter SITL: motion starts 0.5 s
    #: after a step and rises at WPNAV_ACCEL 2.5 m/s^2.
    dead_time_s: float = 0.5
    response_tau_s: float = 0.6
    accel_m_s2: float = 2.5


class TrackingTrim:
    """Feed :meth:`observe` every frame; :meth:`trimmed` a hold command before it is sent."""

    def __init__(self, params: TrimParams | None = None):
        self.params = TrimParams() if params is None else params
        self._sent: deque[tuple[float, float, float]] = deque()  # (t, vn, ve) commands sent
        self._model: tuple[float, float] | None = None  # the modelled vehicle velocity (NE m/s)
        self._t_s: float | None = None
        self.bias_ne_m_s = (0.0, 0.0)

    @property
    def enabled(self) -> bool:
        return self.params.tau_s > 0.0

    def observe(self, t_s: float, measured_ne_m_s: tuple[float, float] | None,
                sent_ne_m_s: tuple[float, float] | None) -> None:
        """One frame: ``measured_ne_m_s`` is VO's velocity (None without VO), ``sent_ne_m_s`` the
        horizontal command sent after the previous frame (None on the ground)."""
        if not self.enabled:
            return
        p = self.params
        dt = 0.0 if self._t_s is None else max(0.0, t_s - self._t_s)
        self._t_s = t_s
        if sent_ne_m_s is None:
            self._reset()
            return
        self._sent.append((t_s, *sent_ne_m_s))
        while len(self._sent) > 1 and self._sent[1][0] <= t_s - p.dead_time_s:
            self._sent.popleft()
        if measured_ne_m_s is None:
            return  # the model coasts on; nothing to learn from
        if self._model is None or dt > 1.0:
            self._model = measured_ne_m_s  # start (or restart after a gap) where the vehicle is
            return
        _, cn, ce = self._sent[0]  # the command the vehicle is answering now
        mn, me = self._model
        alpha = 1.0 - math.exp(-dt / p.response_tau_s)
        dn, de = (cn - mn) * alpha, (ce - me) * alpha
        step = math.hypot(dn, de)
        limit = p.accel_m_s2 * dt
        if step > limit:
            dn, de = dn * limit / step, de * limit / step
        self._model = (mn + dn, me + de)
        # What the vehicle does beyond what it was told: the bias, low-passed and bounded.
        rn, re = measured_ne_m_s[0] - self._model[0], measured_ne_m_s[1] - self._model[1]
        k = 1.0 - math.exp(-dt / p.tau_s)
        bn, be = self.bias_ne_m_s
        bn, be = bn + k * (rn - bn), be + k * (re - be)
        b = math.hypot(bn, be)
        if b > p.max_m_s:
            bn, be = bn * p.max_m_s / b, be * p.max_m_s / b
        self.bias_ne_m_s = (bn, be)

    def trimmed(self, vn_m_s: float, ve_m_s: float) -> tuple[float, float]:
        """The command that makes the vehicle fly (vn, ve) given its learnt bias."""
        bn, be = self.bias_ne_m_s
        return vn_m_s - bn, ve_m_s - be

    def _reset(self) -> None:
        self._sent.clear()
        self._model = None
        self.bias_ne_m_s = (0.0, 0.0)
