"""The simulated autopilot's parameters: an autopilot told the estimate's delay (sim --match-viso-delay)."""

import pytest

from streetnavd.sim.closed_loop import VISO_PROCESSING_MS, SimOptions, autopilot_params_for


def test_the_delay_told_is_the_camera_latency_plus_the_processing():
    params = autopilot_params_for(SimOptions(match_viso_delay=True), 0.0874)
    # (and VISO_TYPE 1, what docs/deployment.md sets: resets reach EKF3, streetnavd.onboard.reanchor)
    assert params == {"VISO_DELAY_MS": pytest.approx(87.4 + VISO_PROCESSING_MS, abs=0.5), "VISO_TYPE": 1.0}
    assert float(params["VISO_DELAY_MS"]).is_integer()  # a parameter in whole milliseconds


def test_an_explicit_parameter_wins_and_an_unconfigured_autopilot_keeps_its_default():
    told = autopilot_params_for(SimOptions(match_viso_delay=True, autopilot_params={"VISO_DELAY_MS": 10.0}), 0.1)
    assert told == {"VISO_DELAY_MS": 10.0, "VISO_TYPE": 1.0}
    assert autopilot_params_for(SimOptions(autopilot_params={"VISO_TYPE": 3.0}), 0.1)["VISO_TYPE"] == 3.0
    assert "VISO_DELAY_MS" not in autopilot_params_for(SimOptions(match_viso_delay=False), 0.1)
    other = autopilot_params_for(SimOptions(match_viso_delay=True, autopilot_params={"EK3_SRC1_YAW": 6.0}), 0.05)
    assert other["EK3_SRC1_YAW"] == 6.0 and other["VISO_DELAY_MS"] == 60.0


def test_the_sim_and_evaluate_options_reach_the_flight():
    from streetnavd.cli import build_parser
    from streetnavd.commands.sim import vehicle_options

    p = build_parser()
    assert vehicle_options(p.parse_args(["sim", "--match-viso-delay"]))["match_viso_delay"] is True
    assert vehicle_options(p.parse_args(["sim"]))["match_viso_delay"] is SimOptions().match_viso_delay
