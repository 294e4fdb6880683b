"""The dynamics bound on the AHRS tilt error (sim/tilt_observability.py), checked by Monte Carlo.

The truth is simulated with the simulator's own Gauss-Markov processes on a 100 Hz step (the bias
as the AHRS model draws it, the gusts as the wind model does); the filter sees only velocities at
the frame rate. Its measured error must match the computed stationary error, in calm air (where
the dynamics do measure the tilt) and in the simulator's gusts (where they barely can).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from streetnavd.sim.sensors import AhrsErrorConfig, GaussMarkov
from streetnavd.sim.tilt_observability import (
    G_M_S2,
    TiltDynamicsModel,
    filter_bias_track,
    stationary_bias_error,
)
from streetnavd.sim.vehicle import VehicleConfig
from streetnavd.sim.vehicle_wind import WindConfig


def _model(gust_std_m_s: float, velocity_noise_m_s: float) -> TiltDynamicsModel:
    ahrs, wind = AhrsErrorConfig(), WindConfig(speed_m_s=2.0, gust_std_m_s=0.7)
    return TiltDynamicsModel(ahrs.roll_pitch_bias_std_rad, ahrs.roll_pitch_bias_tau_s, gust_std_m_s,
                             wind.gust_tau_s, VehicleConfig().drag_per_s, frame_hz=20.0,
                             velocity_noise_m_s=velocity_noise_m_s,
                             attitude_noise_std_rad=ahrs.roll_pitch_noise_std_rad)


@functools.cache
def _monte_carlo(model: TiltDynamicsModel, axes: int = 8, duration_s: float = 800.0, seed: int = 3) -> float:
    rng = np.random.default_rng(seed)
    dt = 0.01
    per_frame = round(1.0 / (model.frame_hz * dt))
    bias = GaussMarkov(model.bias_std_rad, model.bias_tau_s, rng, axes)
    gust = GaussMarkov(max(model.gust_std_m_s, 1e-12), model.gust_tau_s, rng, axes)
    v = np.zeros(axes)
    vs, bs = [], []
    for i in range(round(duration_s / dt)):
        noise = rng.normal(0.0, model.attitude_noise_std_rad, axes) * math.sqrt(dt * model.attitude_hz) \
            if model.attitude_noise_std_rad else 0.0
        v = v + dt * (G_M_S2 * (bias.value + noise) + model.drag_per_s * gust.value)
        bias.step(dt)
        gust.step(dt)
        if i % per_frame == 0:
            vs.append(v + rng.normal(0.0, max(model.velocity_noise_m_s, 1e-9), axes))
            bs.append(bias.value.copy())
    vs, bs = np.array(vs), np.array(bs)
    burn = round(5 * model.bias_tau_s * model.frame_hz)
    errs = [filter_bias_track(model, vs[:, a])[burn:] - bs[burn:, a] for a in range(axes)]
    return float(np.sqrt(np.mean(np.concatenate(errs) ** 2)))


@pytest.mark.parametrize(("gust", "noise"), [(0.0, 0.05), (0.7, 0.05)])
@pytest.mark.slow
def test_bound_matches_monte_carlo(gust, noise):
    model = _model(gust, noise)
    bound = stationary_bias_error(model)
    measured = _monte_carlo(model)
    assert measured == pytest.approx(bound, rel=0.12)


@pytest.mark.slow  # the two Monte Carlo runs of test_bound_matches_monte_carlo (cached if it ran first)
def test_calm_air_measures_the_tilt_gusts_hide_it():
    prior = AhrsErrorConfig().roll_pitch_bias_std_rad
    calm = _monte_carlo(_model(0.0, 0.05))
    gusty = _monte_carlo(_model(0.7, 0.05))
    assert calm < 0.6 * prior  # the dynamics would take out more than 40 % of the tilt error
    assert gusty > 0.9 * prior  # the simulator's 0.7 m/s gusts leave over 90 % of it


def test_tool_prints_the_simulators_row():
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, str(root / "tools" / "tilt_observability.py")], check=True,
                         capture_output=True, text=True, timeout=120).stdout
    row = next(line for line in out.splitlines() if line.endswith("<- the simulator"))
    gust, err_deg, ratio = (float(x) for x in row.split()[:3])
    assert gust == 0.7 and err_deg == pytest.approx(0.281, abs=0.01) and ratio > 0.9
