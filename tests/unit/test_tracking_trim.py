"""The hold's velocity trim (streetnavd.core.tracking_trim) against a vehicle that flies its
commands late, accel-limited and with a velocity bias of its own (an autopilot's EKF velocity
error), as the fitted fake and ArduCopter SITL do."""

from __future__ import annotations

import math

import pytest

from streetnavd.core.guidance import GuidanceParams, hold_over
from streetnavd.core.tracking_trim import TrackingTrim, TrimParams

DT_S = 0.05  # 20 Hz frames


class LaggyVehicle:
    """Dead time, then a first-order rise at most ``accel`` m/s^2 towards the command plus ``bias``.
    Deliberately not the trim's own model: a longer dead time and time constant, a lower accel."""

    def __init__(self, bias_ne_m_s=(0.0, 0.0), dead_time_s=0.7, tau_s=0.6, accel_m_s2=2.0):
        self.bias = bias_ne_m_s
        self.dead_steps = round(dead_time_s / DT_S)
        self.tau_s, self.accel = tau_s, accel_m_s2
        self.queue: list[tuple[float, float]] = []
        self.v = [0.0, 0.0]
        self.pos = [0.0, 0.0]

    def step(self, cmd_ne):
        self.queue.append(cmd_ne)
        c = self.queue[0] if len(self.queue) > self.dead_steps else (0.0, 0.0)
        if len(self.queue) > self.dead_steps:
            self.queue.pop(0)
        target = (c[0] + self.bias[0], c[1] + self.bias[1])
        a = 1.0 - math.exp(-DT_S / self.tau_s)
        dn, de = (target[0] - self.v[0]) * a, (target[1] - self.v[1]) * a
        s, lim = math.hypot(dn, de), self.accel * DT_S
        if s > lim:
            dn, de = dn * lim / s, de * lim / s
        self.v = [self.v[0] + dn, self.v[1] + de]
        self.pos = [self.pos[0] + self.v[0] * DT_S, self.pos[1] + self.v[1] * DT_S]


def fly_hold(bias, trim_on: bool, seconds=30.0, start_v=(2.0, 0.0)):
    """Hover over (0, 0) from passing it at ``start_v``; returns the distances over the last 10 s."""
    p = GuidanceParams()
    trim = TrackingTrim(TrimParams() if trim_on else TrimParams(tau_s=0.0))
    veh = LaggyVehicle(bias)
    veh.v = [start_v[0] + bias[0], start_v[1] + bias[1]]
    veh.queue = [start_v] * veh.dead_steps
    sent = start_v
    tail = []
    n = round(seconds / DT_S)
    for k in range(n):
        t = k * DT_S
        trim.observe(t, tuple(veh.v), sent)
        sp = hold_over(veh.pos[0], veh.pos[1], 100.0, 100.0, 0.0, 0.0, 0.0, p)
        sent = trim.trimmed(sp.vn_m_s, sp.ve_m_s)
        veh.step(sent)
        if t >= seconds - 10.0:
            tail.append(math.hypot(*veh.pos))
    return tail, trim


def test_without_a_bias_the_trim_learns_none_through_a_stop():
    # The arrival (2 m/s to a hold) is the model's transient, not a bias.
    tail, trim = fly_hold((0.0, 0.0), trim_on=True)
    assert math.hypot(*trim.bias_ne_m_s) < 0.1
    assert max(tail) < 0.5


@pytest.mark.parametrize("bias", [(0.8, 0.0), (-0.5, 0.6)])
def test_a_biased_vehicle_is_held_over_the_point(bias):
    untrimmed, _ = fly_hold(bias, trim_on=False)
    trimmed, trim = fly_hold(bias, trim_on=True)
    # Proportional hold alone: it stands off by bias / gain (+ the deadband), 1.9-3 m here.
    b = math.hypot(*bias)
    assert min(untrimmed) > b / GuidanceParams().hold_gain_1_s - 0.2
    # With the trim it holds within half a metre, and it learnt the bias.
    assert max(trimmed) < 0.5
    assert trim.bias_ne_m_s == pytest.approx(bias, abs=0.1)


def test_the_bias_is_bounded_and_reset_on_the_ground():
    trim = TrackingTrim(TrimParams(tau_s=0.5, max_m_s=1.0))
    for k in range(200):
        trim.observe(k * DT_S, (5.0, 0.0), (0.0, 0.0))  # flies 5 m/s on a zero command: a failure
    assert math.hypot(*trim.bias_ne_m_s) == pytest.approx(1.0, abs=1e-6)
    trim.observe(10.0, (0.0, 0.0), None)  # landed / not flying
    assert trim.bias_ne_m_s == (0.0, 0.0)
    assert trim.trimmed(0.3, -0.2) == (0.3, -0.2)
